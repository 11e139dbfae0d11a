"""The emulator's own flight: drag, Magnus lift with a tilted spin axis, spin decay (scipy).

Written apart from services/sensor/sim/flight.py and sharing nothing with it but the world
frame (x along the rail, y towards the launcher, z up; the rail plane is y = 0): an adaptive
Runge-Kutta (scipy's DOP853) instead of a fixed step, lift from the spin factor
S = r w / v as C_L = 1 / (2 + 1 / S) (Sawicki, Hubbard and Stronge) instead of a capped
linear law, a spin that decays, and a spin axis that need not be horizontal, so the Magnus
force has a sideways part and the flight leaves its vertical plane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.integrate import solve_ivp
from scipy.optimize import root

from shared.errors import EvcatcherError

FloatArray = npt.NDArray[np.float64]

# Integrate this long past the rail plane, so the motion capture still sees the ball there.
_PAST_RAIL_S = 0.05
_MAX_FLIGHT_S = 3.0
_RTOL = 1e-9
_ATOL = 1e-10
# The aim is solved to this distance on the rail plane.
_AIM_TOL_M = 1e-5


class EmulatedFlightError(EvcatcherError):
    """A drawn flight cannot reach its target, or never crosses the rail plane."""


@dataclass(frozen=True)
class Aero:
    """One shot's ball and air: radius_m, mass_kg, drag coefficient, air density, gravity;
    spin_rps (launch) with its unit axis relative to pure backspin given as a tilt about the
    launch direction (tilt_deg), decaying with time constant spin_decay_s."""

    radius_m: float
    mass_kg: float
    drag_coefficient: float
    air_density_kgpm3: float
    gravity_mps2: float
    spin_rps: float
    tilt_deg: float
    spin_decay_s: float


def spin_axis(direction: FloatArray, tilt_deg: float) -> FloatArray:
    """Unit spin axis (3,) for a launch direction (3,): backspin (the axis d x z, so that
    w x v points up), turned by tilt_deg about d; positive tilt curves the ball to +x for a
    flight towards -y."""
    d = direction / np.linalg.norm(direction)
    back = np.cross(d, np.array([0.0, 0.0, 1.0]))
    back /= np.linalg.norm(back)
    a = math.radians(tilt_deg)
    # Rodrigues about d (back is perpendicular to d). The sign makes (w x v).x > 0 for a
    # positive tilt when d points along -y.
    axis = back * math.cos(a) - np.cross(d, back) * math.sin(a)
    out: FloatArray = axis / np.linalg.norm(axis)
    return out


def _rhs(aero: Aero, axis: FloatArray) -> Any:
    area = math.pi * aero.radius_m**2
    k = 0.5 * aero.air_density_kgpm3 * area / aero.mass_kg
    w0 = 2.0 * math.pi * aero.spin_rps

    def rhs(t: float, state: FloatArray) -> FloatArray:
        v = state[3:]
        speed = float(np.linalg.norm(v))
        acc = np.array([0.0, 0.0, -aero.gravity_mps2])
        if speed > 0.0:
            acc -= k * aero.drag_coefficient * speed * v
            w = w0 * math.exp(-t / aero.spin_decay_s)
            if w > 0.0:
                s = aero.radius_m * w / speed
                lift = 1.0 / (2.0 + 1.0 / s)
                acc += k * lift * speed * np.cross(axis, v)
        return np.concatenate([v, acc])

    return rhs


@dataclass(frozen=True)
class EmulatedFlight:
    """A flight from launch (t = 0) to _PAST_RAIL_S past the rail plane.

    impact_t_s, impact_m (3,): when and where the ball centre crosses y = 0.
    launch_m (3,), launch_vel_mps (3,), axis (3,): the launch state and spin axis.
    """

    solution: Any
    impact_t_s: float
    impact_m: FloatArray
    launch_m: FloatArray
    launch_vel_mps: FloatArray
    axis: FloatArray
    end_t_s: float

    def state_at(self, t_s: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Positions (K, 3) and velocities (K, 3) at times t_s (K,) in [0, end_t_s];
        before the launch the ball rests at the launcher."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        inside = np.clip(t, 0.0, self.end_t_s)
        y = self.solution(inside).T
        pos: FloatArray = np.where((t < 0)[:, None], self.launch_m, y[:, :3])
        vel: FloatArray = np.where((t < 0)[:, None], 0.0, y[:, 3:])
        return pos, vel


def _crossing(t: float, state: FloatArray) -> float:
    return float(state[1])


_crossing.direction = -1  # type: ignore[attr-defined]


def fly_emulated(launch_m: FloatArray, velocity_mps: FloatArray, aero: Aero) -> EmulatedFlight:
    """Integrate one flight from launch_m (3,) with velocity_mps (3,) until past the rail."""
    axis = spin_axis(velocity_mps, aero.tilt_deg)
    state0 = np.concatenate([launch_m, velocity_mps]).astype(np.float64)
    first = solve_ivp(
        _rhs(aero, axis),
        (0.0, _MAX_FLIGHT_S),
        state0,
        method="DOP853",
        rtol=_RTOL,
        atol=_ATOL,
        events=_crossing,
    )
    if not first.t_events[0].size:
        raise EmulatedFlightError("the emulated flight never reaches the rail plane")
    impact_t_s = float(first.t_events[0][0])
    end_t_s = impact_t_s + _PAST_RAIL_S
    full = solve_ivp(
        _rhs(aero, axis),
        (0.0, end_t_s),
        state0,
        method="DOP853",
        rtol=_RTOL,
        atol=_ATOL,
        dense_output=True,
    )
    impact_m = np.asarray(first.y_events[0][0][:3], dtype=np.float64)
    return EmulatedFlight(
        solution=full.sol,
        impact_t_s=impact_t_s,
        impact_m=impact_m,
        launch_m=np.asarray(launch_m, dtype=np.float64),
        launch_vel_mps=np.asarray(velocity_mps, dtype=np.float64),
        axis=axis,
        end_t_s=end_t_s,
    )


def _impact_only(launch_m: FloatArray, velocity_mps: FloatArray, aero: Aero) -> FloatArray:
    axis = spin_axis(velocity_mps, aero.tilt_deg)
    result = solve_ivp(
        _rhs(aero, axis),
        (0.0, _MAX_FLIGHT_S),
        np.concatenate([launch_m, velocity_mps]),
        method="DOP853",
        rtol=1e-8,
        atol=1e-9,
        events=_crossing,
    )
    if not result.t_events[0].size:
        return np.array([np.nan, 0.0, np.nan])
    out: FloatArray = np.asarray(result.y_events[0][0][:3], dtype=np.float64)
    return out


def _velocity(speed_mps: float, angles: FloatArray) -> FloatArray:
    """Launch velocity (3,) from (azimuth, elevation) in rad; azimuth 0 points along -y."""
    azimuth, elevation = float(angles[0]), float(angles[1])
    direction = np.array(
        [
            math.sin(azimuth) * math.cos(elevation),
            -math.cos(azimuth) * math.cos(elevation),
            math.sin(elevation),
        ],
        dtype=np.float64,
    )
    velocity: FloatArray = speed_mps * direction
    return velocity


def aim(launch_m: FloatArray, target_m: FloatArray, speed_mps: float, aero: Aero) -> FloatArray:
    """Launch velocity (3,) at speed_mps that puts the ball on target_m (3,) (y = 0).

    Solves for the two launch angles with the full model (drag, lift, sidespin), starting
    from the straight line lifted by the drop of a vacuum flight of the same duration.
    """
    offset = target_m - launch_m
    distance = float(np.linalg.norm(offset))
    duration = distance / speed_mps
    lifted = offset + np.array([0.0, 0.0, 0.5 * aero.gravity_mps2 * duration**2])
    guess = np.array(
        [math.atan2(lifted[0], -lifted[1]), math.atan2(lifted[2], math.hypot(*lifted[:2]))]
    )

    def residual(angles: FloatArray) -> FloatArray:
        hit = _impact_only(launch_m, _velocity(speed_mps, angles), aero)
        miss: FloatArray = np.array([hit[0] - target_m[0], hit[2] - target_m[2]])
        return np.where(np.isfinite(miss), miss, 10.0)

    solution = root(residual, guess, method="hybr", options={"xtol": 1e-10})
    miss = residual(solution.x)
    if not np.all(np.abs(miss) < _AIM_TOL_M):
        raise EmulatedFlightError(
            f"cannot reach ({target_m[0]:+.3f}, {target_m[2]:.3f}) m at {speed_mps:.2f} m/s "
            f"(missed by {np.abs(miss).max() * 1e3:.1f} mm)"
        )
    return _velocity(speed_mps, solution.x)
