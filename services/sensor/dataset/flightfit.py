"""A physical flight fitted through a calibrated camera: the offline labels of a shot.

The flight is the simulator's physics (services/sensor/sim/flight.py): gravity, quadratic
drag and Magnus lift with the Sawicki lift law, capped, spin constant over the flight. The
ball leaves the launcher's known position (`launcher.position_m`) at the estimated launch
time; what is fitted is the launch velocity (3), the spin as backspin and sidespin about the
axes the launcher uses (services/sensor/sim/launcher.py: b, and b x d, which curves the ball
sideways), and a small launch time offset. Observations are the ball's image centre per time
window and, as a weak cue, its image radius (the ball's known radius gives its depth).

Many flights are integrated at once (the Jacobian's columns) with a fixed-step RK4. With
numba (the sensor extra) the flights, their sampling and projection and the least squares
itself run compiled (flightkernels: scipy's algorithm, the same fit to rounding); without
it, numpy and scipy.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from services.sensor.dataset import flightkernels
from services.sensor.sim.camera import Camera
from shared.config import BallSettings

FloatArray = npt.NDArray[np.float64]

# RK4 step: 1 ms moves the impact by well under a micrometre against the simulator's 0.5 ms
# (the forces change on the scale of the whole flight), at half the cost.
STEP_S = 0.001
# Parameters: launch velocity (m/s, 3), backspin and sidespin (rev/s), launch offset (ms);
# then how the events see the ball: the offset of their centre from the ball's (u, v, in ball
# radii: an overhead light makes the top of the ball fire, not its shadowed bottom) and the
# log of their radius over the ball's (the radius cue carries depth ratios, not scale).
PARAM_NAMES = (
    "v0_x_mps",
    "v0_y_mps",
    "v0_z_mps",
    "spin_back_rps",
    "spin_side_rps",
    "launch_offset_ms",
    "centre_offset_u",
    "centre_offset_v",
    "log_radius_scale",
)
N_PARAMS = len(PARAM_NAMES)
# Finite-difference steps of the Jacobian, per parameter (same order).
_DIFF_STEPS = np.array([1e-3, 1e-3, 1e-3, 0.05, 0.05, 0.01, 1e-3, 1e-3, 1e-3])
# Prior standard deviations of the observation parameters: the centre offset u, v is held
# near zero (a circle through the rim events has no lighting bias; left free it trades with
# the flight), the log radius scale is free.
_OBS_PRIOR = np.array([0.01, 0.01, 0.5])
# Residuals beyond this many sigmas count less than squared (soft-L1): an outlier blob does
# not drag the flight.
F_SCALE = 2.0
# The least squares' parameter scales (same order): velocity 1 m/s, spin 10 rev/s, launch
# offset 1 ms, observation parameters 0.1.
_X_SCALE = np.array([1.0, 1.0, 1.0, 10.0, 10.0, 1.0, 0.1, 0.1, 0.1])


def _derivative_py(state: FloatArray, omega: FloatArray, consts: FloatArray) -> FloatArray:
    """d/dt of states (P, 6) for spins omega (P, 3) rad/s; consts = (g, drag, lift, cap, r)."""
    g, drag, lift, cap, radius = consts
    v = state[:, 3:]
    speed = np.sqrt(np.sum(v * v, axis=1))
    w = np.sqrt(np.sum(omega * omega, axis=1))
    acc = -drag * speed[:, None] * v
    acc[:, 2] -= g
    s = np.where(speed > 0, radius * w / np.maximum(speed, 1e-12), 0.0)
    c_l = np.minimum(np.where(s < 0.1, 1.5 * s, 0.09 + 0.6 * s), cap)
    axis = omega / np.maximum(w, 1e-300)[:, None]
    acc += (lift * c_l * speed)[:, None] * np.cross(axis, v)
    return np.concatenate([v, acc], axis=1)


def _integrate_py(
    start: FloatArray, omega: FloatArray, consts: FloatArray, h: float, steps: int
) -> FloatArray:
    """RK4 of states start (P, 6); returns (P, steps + 1, 6)."""
    out = np.empty((start.shape[0], steps + 1, 6))
    s = start.copy()
    out[:, 0] = s
    for i in range(steps):
        k1 = _derivative_py(s, omega, consts)
        k2 = _derivative_py(s + 0.5 * h * k1, omega, consts)
        k3 = _derivative_py(s + 0.5 * h * k2, omega, consts)
        k4 = _derivative_py(s + h * k3, omega, consts)
        s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out[:, i + 1] = s
    return out


_integrate: Any = flightkernels.integrate or _integrate_py


def spin_axes(v0_mps: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Backspin axis b (P, 3) and the sidespin axis b x d (P, 3) of launch velocities (P, 3).

    The launcher's convention (services/sensor/sim/launcher.py): azimuth psi from -y towards
    +x, elevation phi; b = (-cos psi, -sin psi, 0), b x d = (-sin psi sin phi, cos psi sin phi,
    cos phi); + sidespin curves the ball towards +x.
    """
    psi = np.arctan2(v0_mps[:, 0], -v0_mps[:, 1])
    phi = np.arctan2(v0_mps[:, 2], np.hypot(v0_mps[:, 0], v0_mps[:, 1]))
    back = np.stack([-np.cos(psi), -np.sin(psi), np.zeros_like(psi)], axis=1)
    side = np.stack([-np.sin(psi) * np.sin(phi), np.cos(psi) * np.sin(phi), np.cos(phi)], axis=1)
    return back, side


@dataclass(frozen=True)
class Flights:
    """P integrated flights from the launcher, sampled every step_s from their launch.

    t0_s: (P,) launch times (s, in the shot's time base); states: (P, S, 6) position and
    velocity; impact_t_s (P,) and impact_m (P, 3): the first crossing of y = 0 (NaN if none).
    """

    t0_s: FloatArray
    states: FloatArray
    impact_t_s: FloatArray
    impact_m: FloatArray
    step_s: float = STEP_S

    def position_at(self, t_s: FloatArray) -> FloatArray:
        """Ball centres (P, K, 3) at shot times t_s (K,), cubic Hermite between samples.

        Before its launch a ball sits at the launch point; past the last sample it stays there.
        """
        n = self.states.shape[1]
        h = self.step_s
        local = (t_s[None, :] - self.t0_s[:, None]) / h
        local = np.clip(local, 0.0, n - 1.0)
        i = np.minimum(local.astype(np.int64), n - 2)
        s = (local - i)[..., None]
        rows = np.arange(self.states.shape[0])[:, None]
        a, b = self.states[rows, i], self.states[rows, i + 1]
        h00 = 2 * s**3 - 3 * s**2 + 1
        h10 = s**3 - 2 * s**2 + s
        h01 = -2 * s**3 + 3 * s**2
        h11 = s**3 - s**2
        out: FloatArray = (
            h00 * a[..., :3] + h10 * h * a[..., 3:] + h01 * b[..., :3] + h11 * h * b[..., 3:]
        )
        return out


class FlightModel:
    """The rig's ball and launcher as a function from parameters to flights."""

    def __init__(
        self,
        ball: BallSettings,
        launch_m: FloatArray,
        *,
        duration_s: float,
        step_s: float = STEP_S,
    ) -> None:
        area_m2 = math.pi * ball.radius_m**2
        half_rho_a_per_m = 0.5 * ball.air_density_kgpm3 * area_m2 / ball.mass_kg
        self.consts = np.array(
            [
                ball.gravity_mps2,
                half_rho_a_per_m * ball.drag_coefficient,
                half_rho_a_per_m,
                ball.lift_coefficient,
                ball.radius_m,
            ]
        )
        self.launch_m = np.asarray(launch_m, dtype=np.float64)
        self.step_s = step_s
        self.steps = max(2, math.ceil(duration_s / step_s))
        # The flight as the kernels take it (flightkernels): launch point, consts, step.
        self.packed = np.concatenate([self.launch_m, self.consts, [step_s]])

    def steps_until(self, until_s: float) -> int:
        """The RK4 steps that reach until_s after launch (at most the model's duration)."""
        return min(self.steps, max(2, math.ceil(until_s / self.step_s) + 1))

    def fly(self, params: FloatArray, *, until_s: float | None = None) -> Flights:
        """Flights of parameter rows (P, 6) (PARAM_NAMES order).

        until_s: integrate only that long after launch (`steps_until`) and leave the impact
        NaN: the positions a fit compares with its observations, at a fraction of the cost
        where the observations end long before the impact.
        """
        params = np.atleast_2d(params)
        v0 = params[:, :3]
        back, side = spin_axes(v0)
        omega = 2.0 * math.pi * (params[:, 3:4] * back + params[:, 4:5] * side)
        start = np.concatenate([np.broadcast_to(self.launch_m, v0.shape), v0], axis=1)
        steps = self.steps if until_s is None else self.steps_until(until_s)
        states = _integrate(np.ascontiguousarray(start), omega, self.consts, self.step_s, steps)
        t0 = params[:, 5] * 1e-3
        if until_s is not None:
            nan = np.full(v0.shape[0], np.nan)
            return Flights(
                t0_s=t0,
                states=states,
                impact_t_s=nan,
                impact_m=np.full(v0.shape, np.nan),
                step_s=self.step_s,
            )
        impact_t, impact_m = _crossings(states, self.step_s)
        return Flights(
            t0_s=t0,
            states=states,
            impact_t_s=t0 + impact_t,
            impact_m=impact_m,
            step_s=self.step_s,
        )


def _crossings(states: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
    """First crossing of y = 0 of each flight (P, S, 6) sampled every h s: time since launch
    (P,), point (P, 3).

    Newton on the cubic Hermite of y inside the step where y changes sign; NaN if none.
    """
    y = states[:, :, 1]
    behind = y <= 0.0
    has = behind.any(axis=1)
    i = np.maximum(np.argmax(behind, axis=1) - 1, 0)
    rows = np.arange(states.shape[0])
    a, b = states[rows, i], states[rows, i + 1]
    span = np.where(a[:, 1] - b[:, 1] != 0, a[:, 1] - b[:, 1], 1.0)
    s = np.clip(a[:, 1] / span, 0.0, 1.0)
    for _ in range(8):
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        f = h00 * a[:, 1] + h10 * h * a[:, 4] + h01 * b[:, 1] + h11 * h * b[:, 4]
        d = (
            (6 * s**2 - 6 * s) * a[:, 1]
            + (3 * s**2 - 4 * s + 1) * h * a[:, 4]
            + (-6 * s**2 + 6 * s) * b[:, 1]
            + (3 * s**2 - 2 * s) * h * b[:, 4]
        )
        s = np.clip(s - f / np.where(d != 0, d, -1.0), 0.0, 1.0)
    ss = s[:, None]
    h00, h10 = 2 * ss**3 - 3 * ss**2 + 1, ss**3 - 2 * ss**2 + ss
    h01, h11 = -2 * ss**3 + 3 * ss**2, ss**3 - ss**2
    point = h00 * a[:, :3] + h10 * h * a[:, 3:] + h01 * b[:, :3] + h11 * h * b[:, 3:]
    t = (i + s) * h
    t = np.where(has, t, np.nan)
    point[~has] = np.nan
    return t, point


@dataclass(frozen=True)
class Observations:
    """The ball seen in K windows: t_s (K,) shot time, uv_px (K, 2) centre, radius_px (K,),
    sigma_px (K,) the centre's standard error (px)."""

    t_s: FloatArray
    uv_px: FloatArray
    radius_px: FloatArray
    sigma_px: FloatArray


@dataclass(frozen=True)
class FitResult:
    """The fitted flight: params (6,), their covariance (6, 6), the flight, residuals.

    impact_t_s, impact_m (3,): the crossing of y = 0; impact_sigma (3,): standard errors of
    impact x (m), z (m) and time (s) from the covariance; rms_px: RMS centre residual.
    residual_px: (K,) centre residual of each observation.
    """

    params: FloatArray
    covariance: FloatArray
    flight: Flights
    impact_t_s: float
    impact_m: FloatArray
    impact_sigma: FloatArray
    rms_px: float
    residual_px: FloatArray
    cost: float = 0.0


def predict(
    model: FlightModel, camera: Camera, params: FloatArray, obs: Observations
) -> tuple[FloatArray, FloatArray]:
    """Centres (P, K, 2) and radii (P, K) the events show for parameter rows (P, 9), from
    flights integrated only as far as the last observation."""
    until_s = float(np.max(obs.t_s) - np.min(params[:, 5]) * 1e-3) if obs.t_s.size else 0.0
    until_s += model.step_s
    if flightkernels.observe is None:
        return _predict_py(model, camera, params, obs.t_s, until_s)
    uv, radius = flightkernels.observe(
        np.ascontiguousarray(params, dtype=np.float64),
        model.packed,
        model.steps_until(until_s),
        np.ascontiguousarray(obs.t_s, dtype=np.float64),
        _packed_camera(camera),
    )
    return uv, radius


def _packed_camera(camera: Camera) -> FloatArray:
    """The camera as the kernels take it (flightkernels): rotation, position, lens."""
    return np.concatenate(
        [
            np.asarray(camera.rotation, dtype=np.float64).ravel(),
            np.asarray(camera.position_m, dtype=np.float64),
            [camera.focal_px, *camera.principal_px, *camera.distortion_k],
        ]
    )


def _predict_py(
    model: FlightModel, camera: Camera, params: FloatArray, t_s: FloatArray, until_s: float
) -> tuple[FloatArray, FloatArray]:
    """predict without numba: the flights' states, sampled and projected in numpy."""
    flights = model.fly(params[:, :6], until_s=until_s)
    pos = flights.position_at(t_s)
    shape = pos.shape
    uv, depth = camera.project(pos.reshape(-1, 3))
    radius = camera.focal_px * float(model.consts[4]) / np.maximum(depth, 1e-3)
    uv = np.where(np.isfinite(uv), uv, 1e4).reshape(shape[0], shape[1], 2)
    radius = radius.reshape(shape[0], shape[1])
    uv = uv + radius[..., None] * params[:, None, 6:8]
    return uv, radius * np.exp(params[:, 8:9])


def residuals(
    model: FlightModel,
    camera: Camera,
    obs: Observations,
    rows: FloatArray,
    *,
    launch_sigma_ms: float,
    radius_rel_sigma: float,
) -> FloatArray:
    """(P, R) the fit's residuals for parameter rows (P, 9): centre (u, v) over sigma_px;
    radius over radius_rel_sigma of the predicted radius (the weak depth cue; 0 turns it off);
    the launch offset over launch_sigma_ms; the observation parameters over their priors."""
    uv, radius = predict(model, camera, rows, obs)
    centre = (uv - obs.uv_px[None]) / obs.sigma_px[None, :, None]
    parts = [centre.reshape(rows.shape[0], -1)]
    if radius_rel_sigma > 0:
        parts.append((radius - obs.radius_px[None]) / (radius_rel_sigma * radius))
    parts.append((rows[:, 5:6]) / launch_sigma_ms)
    parts.append(rows[:, 6:9] / _OBS_PRIOR)
    return np.concatenate(parts, axis=1)


def _jacobian(
    residuals_of: Callable[[FloatArray], FloatArray], theta: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The residuals at theta (R,) and their forward-difference Jacobian (R, N_PARAMS), from
    one evaluation of N_PARAMS + 1 rows."""
    rows = np.repeat(theta[None], N_PARAMS + 1, axis=0)
    rows[1:] += np.diag(_DIFF_STEPS)
    r = residuals_of(rows)
    return r[0], ((r[1:] - r[0]) / _DIFF_STEPS[:, None]).T


def _residuals_of(
    model: FlightModel,
    camera: Camera,
    obs: Observations,
    launch_sigma_ms: float,
    radius_rel_sigma: float,
) -> Callable[[FloatArray], FloatArray]:
    """`residuals` of parameter rows for one fit's flight, camera, observations and priors."""
    return functools.partial(
        residuals,
        model,
        camera,
        obs,
        launch_sigma_ms=launch_sigma_ms,
        radius_rel_sigma=radius_rel_sigma,
    )


def refine(
    model: FlightModel,
    camera: Camera,
    obs: Observations,
    initial: FloatArray,
    *,
    launch_sigma_ms: float,
    radius_rel_sigma: float,
    max_nfev: int = 60,
) -> tuple[FloatArray, float, FloatArray]:
    """The least squares of fit_flight alone: the parameters (9,), their cost (`residuals`,
    robust soft-L1 with scale F_SCALE on all of them) and residuals, after at most max_nfev
    evaluations from `initial` (6 or 9 parameters)."""
    if initial.shape[0] == 6:
        initial = np.concatenate([initial, np.zeros(3)])
    if flightkernels.solve is not None and obs.t_s.size:
        problem = (
            model.packed,
            _packed_camera(camera),
            np.column_stack([obs.t_s, obs.uv_px, obs.radius_px, obs.sigma_px]).astype(np.float64),
            np.array([radius_rel_sigma, launch_sigma_ms, *_OBS_PRIOR, F_SCALE]),
        )
        x, cost, residual = flightkernels.solve(
            np.ascontiguousarray(initial, dtype=np.float64),
            max_nfev,
            model.steps,
            problem,
            np.stack([_X_SCALE, _DIFF_STEPS]),
        )
        return x, float(cost), residual
    residuals_of = _residuals_of(model, camera, obs, launch_sigma_ms, radius_rel_sigma)

    def fun(theta: FloatArray) -> FloatArray:
        out: FloatArray = residuals_of(theta[None])[0]
        return out

    result = least_squares(
        fun,
        initial,
        jac=lambda theta: _jacobian(residuals_of, theta)[1],
        loss="soft_l1",
        f_scale=F_SCALE,
        x_scale=_X_SCALE,
        max_nfev=max_nfev,
    )
    return result.x, float(result.cost), result.fun


def fit_flight(
    model: FlightModel,
    camera: Camera,
    obs: Observations,
    initial: FloatArray,
    *,
    launch_sigma_ms: float,
    radius_rel_sigma: float,
    max_nfev: int = 60,
) -> FitResult:
    """Least-squares flight through the observations (`refine`), with its covariance, impact
    and the impact's standard errors."""
    residuals_of = _residuals_of(model, camera, obs, launch_sigma_ms, radius_rel_sigma)
    theta, cost, fun = refine(
        model,
        camera,
        obs,
        initial,
        launch_sigma_ms=launch_sigma_ms,
        radius_rel_sigma=radius_rel_sigma,
        max_nfev=max_nfev,
    )
    n = N_PARAMS
    _, jm = _jacobian(residuals_of, theta)
    dof = max(1, jm.shape[0] - jm.shape[1])
    chi2 = float(np.sum(fun**2)) / dof
    try:
        covariance = np.linalg.inv(jm.T @ jm) * max(chi2, 1.0)
    except np.linalg.LinAlgError:
        covariance = np.full((n, n), np.inf)
    rows = np.repeat(theta[None], n + 1, axis=0)
    rows[1:] += np.diag(_DIFF_STEPS)
    flights = model.fly(rows[:, :6])
    impact = np.column_stack([flights.impact_m[:, 0], flights.impact_m[:, 2], flights.impact_t_s])
    grad = (impact[1:] - impact[0]) / _DIFF_STEPS[:, None]
    impact_sigma = np.sqrt(np.maximum(np.einsum("ia,ij,ja->a", grad, covariance, grad), 0.0))
    # The centre residuals are refine's first 2 K, over each observation's sigma.
    residual_px = np.hypot(fun[0 : 2 * obs.t_s.size : 2], fun[1 : 2 * obs.t_s.size : 2])
    residual_px *= obs.sigma_px
    best = Flights(
        step_s=flights.step_s,
        t0_s=flights.t0_s[:1],
        states=flights.states[:1],
        impact_t_s=flights.impact_t_s[:1],
        impact_m=flights.impact_m[:1],
    )
    return FitResult(
        params=theta,
        covariance=covariance,
        flight=best,
        impact_t_s=float(flights.impact_t_s[0]),
        impact_m=flights.impact_m[0].copy(),
        impact_sigma=impact_sigma,
        rms_px=float(np.sqrt(np.mean(residual_px**2))),
        residual_px=residual_px,
        cost=cost,
    )
