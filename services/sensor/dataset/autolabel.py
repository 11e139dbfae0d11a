"""`evcatcher dataset autolabel`: labels for every shot from its own events, no motion capture.

Per shot (offline, non-causal: the whole flight is known):

1. blobs per 2 ms window and the ball's track among them (services/sensor/dataset/track.py);
2. a physical flight (services/sensor/dataset/flightfit.py: gravity, drag, Magnus lift with
   backspin and sidespin) from the launcher's known position at the trigger's launch time,
   fitted through the dataset's camera calibration to the track's image centres (radius as
   a weak depth cue); the blobs are re-gated with the fitted flight's prediction and the
   flight refitted until the inliers settle;
3. checks, each of which refuses the shot with its reason: the ball not found or lost before
   it leaves the view, a gap in the middle of the track (occlusion), a second ball-sized blob
   beside the ball in many windows (two balls), a track missing the ball in many of the
   windows it was in view (ball faint), a poor fit, and for a shot recorded with the rail's
   positions and the judge's verdict (`[record]`), a label the verdict contradicts;
4. the labels as the generator writes them: `fit_coeffs` the least-squares parabola per axis
   through the fitted flight from launch to impact, `impact_*` the fitted flight's own
   crossing of the rail plane; the fit itself (`autolabel_t_us`, `autolabel_pos_m`) and its
   parameters and quality figures (`autolabel_names` / `autolabel_values`) beside them.

The shot keeps its events, trigger, motion capture (if any) and truth (if simulated), so
`dataset samples` and training read an auto-labelled dataset unchanged, and the truth is
there to judge the labels by. OUT/autolabel.json lists every input shot: its quality, or why
it was refused, and for simulated shots the errors against the truth.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from services.sensor.collect import REPORT_NAME as COLLECT_REPORT
from services.sensor.collect import read_report
from services.sensor.dataset.flightfit import (
    PARAM_NAMES,
    STEP_S,
    FitResult,
    FlightModel,
    Observations,
    fit_flight,
    predict,
    refine,
    spin_axes,
)
from services.sensor.dataset.format import (
    DatasetError,
    DatasetWriter,
    ShotRecord,
    open_dataset,
)
from services.sensor.dataset.track import (
    Blobs,
    best_per_window,
    detect_blobs,
    gate_px,
    ransac_track,
    solve_track,
)
from services.sensor.events import Events
from services.sensor.sim.camera import Camera
from services.sensor.sim.mocap import MocapTrack, fit_trajectory
from shared.catch import judge
from shared.config import RigConfig
from shared.errors import EvcatcherError

FloatArray = npt.NDArray[np.float64]

REPORT_NAME = "autolabel.json"
WINDOW_US = 2000
MIN_BLOB_EVENTS = 5
LABEL_RATE_HZ = 1000.0
# A track needs this many windows with the ball.
MIN_WINDOWS = 12
# The ball is lost when the track ends this long before the fitted ball leaves the view.
LOST_GAP_S = 0.03
# A gap in the middle of the track this long is an occlusion (the far ball may fade out for a
# few windows at a high threshold; a person or an object covers it for longer).
OCCLUSION_GAP_S = 0.045
# A track that holds the ball in fewer of the windows it was in view than this is refused:
# on 90 simulated shots with sensor ranges the three below 0.7 missed by 110-180 mm, the
# others by a median of 34.
MIN_COVERAGE = 0.7
# A recorded verdict contradicts a label only by more than this (m, on every side of the net):
# the label's own error (median |x| 7-12 mm) and the rail trace's sampling.
VERDICT_MARGIN_M = 0.02
# Two balls: a second blob of the ball's size, away from it, in this share of its windows.
SECOND_BALL_SHARE = 0.3
# A fit whose impact is this uncertain (1 sigma, m or s) or whose RMS residual is this large
# (px) is refused.
MAX_IMPACT_SIGMA_M = 0.09
MAX_IMPACT_SIGMA_S = 0.03
# The impact sigmas reported are the fit covariance's times this: on 45 simulated shots at
# 7-20 m/s with sensor ranges, 68 % of the errors lay within 2.6 (x), 3.2 (z) and 3.5 (time)
# covariance sigmas (biases of the blob centres and of the flight that the covariance, which
# sees only the scatter, does not know).
SIGMA_SCALE = 3.0
MAX_RMS_PX = 4.0
# Centre noise per observation: a floor, and a share of the blob radius (a large blob's
# centroid depends more on which part of its rim fired).
SIGMA_FLOOR_PX = 0.7
SIGMA_PER_RADIUS = 0.08
RADIUS_REL_SIGMA = 0.15


class AutolabelError(EvcatcherError):
    """A shot cannot be labelled from its events; the message says why."""


@dataclass(frozen=True)
class ShotLabel:
    """What autolabel made of one shot: the fit, its inliers, the quality figures."""

    fit: FitResult
    t_launch_us: int
    windows: int
    coverage: float
    first_t_s: float
    last_t_s: float

    def quality(self) -> dict[str, float]:
        """The quality figures by name (stored with the shot and in autolabel.json)."""
        sigma = SIGMA_SCALE * self.fit.impact_sigma
        return {
            "rms_px": self.fit.rms_px,
            "windows": float(self.windows),
            "coverage": self.coverage,
            "first_ms": 1e3 * self.first_t_s,
            "last_ms": 1e3 * self.last_t_s,
            "sigma_impact_x_mm": 1e3 * float(sigma[0]),
            "sigma_impact_z_mm": 1e3 * float(sigma[1]),
            "sigma_impact_t_ms": 1e3 * float(sigma[2]),
        }


def _drag_per_m(rig: RigConfig) -> float:
    ball = rig.ball
    return (
        0.5 * ball.air_density_kgpm3 * math.pi * ball.radius_m**2 / ball.mass_kg
    ) * ball.drag_coefficient


def _observations(blobs: Blobs, index: npt.NDArray[np.int64]) -> Observations:
    chosen = blobs.take(index)
    return Observations(
        t_s=chosen.t_s,
        uv_px=chosen.uv_px,
        radius_px=chosen.radius_px,
        sigma_px=SIGMA_FLOOR_PX + SIGMA_PER_RADIUS * chosen.radius_px,
    )


def _initial(track_v: FloatArray, track_a: FloatArray, rig: RigConfig) -> FloatArray:
    """Parameters from the constant-acceleration track: its v, and spin from its a's lift."""
    back, side = spin_axes(track_v[None])
    speed = max(float(np.linalg.norm(track_v)), 1.0)
    lift_acc = track_a + np.array([0.0, 0.0, rig.ball.gravity_mps2])
    # Magnus acceleration is along w x v: up for backspin, towards +x for + sidespin.
    up = np.cross(back[0], track_v / speed)
    lateral = np.cross(side[0], track_v / speed)
    per_rps = 0.5 * rig.ball.air_density_kgpm3 * math.pi * rig.ball.radius_m**2 / rig.ball.mass_kg
    # C_L ~ 0.09 + 0.6 S, S = r 2 pi n / v: acceleration per rev/s about 0.6 r 2 pi v per_rps.
    gain = max(0.6 * rig.ball.radius_m * 2 * math.pi * speed * per_rps, 1e-6)
    spin_b = float(np.clip(np.dot(lift_acc, up) / gain, -60.0, 80.0))
    spin_s = float(np.clip(np.dot(lift_acc, lateral) / gain, -60.0, 60.0))
    return np.array([*track_v, spin_b, spin_s, 0.0])


def launch_us_of(record: ShotRecord, rig: RigConfig) -> int:
    """The launch's rig-clock time the fit starts from: the trigger less its latency."""
    return int(record.trigger_us) - round(rig.launcher.trigger_latency_s * 1e6)


def launch_sigma_ms_of(rig: RigConfig) -> float:
    """The fit's prior on the launch time's offset from the trigger's (ms): the trigger's
    jitter and half a millisecond."""
    return 1e3 * rig.launcher.trigger_jitter_s + 0.5


def shot_blobs(
    events: Events,
    camera: Camera,
    *,
    t0_us: int,
    t1_us: int,
    whole: bool = True,
    hot: npt.NDArray[np.bool_] | None = None,
) -> Blobs:
    """The blobs the fit sees in [t0_us, t1_us): per WINDOW_US window, of at least
    MIN_BLOB_EVENTS events; with `whole`, only those a radius and 3 px inside the image (a
    ball cut by the image border has its centre pulled inwards: not a measurement). hot: the
    pixels to drop (detect_blobs: by default those of `events`)."""
    blobs = detect_blobs(
        events,
        width_px=camera.width_px,
        height_px=camera.height_px,
        t0_us=t0_us,
        t1_us=t1_us,
        window_us=WINDOW_US,
        min_events=MIN_BLOB_EVENTS,
        hot=hot,
    )
    if not whole:
        return blobs
    return blobs.take(camera.in_image(blobs.uv_px, margin_px=0.0) & _inside(blobs, camera))


def label_shot(record: ShotRecord, *, rig: RigConfig, camera: Camera, seed: int = 0) -> ShotLabel:
    """Fit the flight of one shot from its events; AutolabelError with the reason if not."""
    t_launch_us = launch_us_of(record, rig)
    end_us = int(record.events["t_us"][-1]) + 1 if record.events.size else t_launch_us + 1
    blobs = shot_blobs(record.events, camera, t0_us=t_launch_us, t1_us=end_us)
    rng = np.random.default_rng(np.random.SeedSequence([seed, record.index]))
    fit, inliers = fit_blobs(
        blobs, rig=rig, camera=camera, span_s=max((end_us - t_launch_us) * 1e-6, 0.01), rng=rng
    )
    label = _checked(fit, blobs, inliers, camera=camera, t_launch_us=t_launch_us)
    _check_verdict(label, record, rig)
    return label


def fit_blobs(
    blobs: Blobs,
    *,
    rig: RigConfig,
    camera: Camera,
    span_s: float,
    rng: np.random.Generator,
    step_s: float = STEP_S,
) -> tuple[FitResult, npt.NDArray[np.int64]]:
    """The flight through a shot's blobs (times since the launch, span_s of them): the track
    found among them (RANSAC), the fit from its best start, its gates narrowed; the fit and
    its inlier blobs. AutolabelError if no track holds MIN_WINDOWS windows. step_s: the
    flight's integration step (FlightModel)."""
    p0 = np.asarray(rig.launcher.position_m, dtype=np.float64)
    track, inliers = ransac_track(camera, blobs, p0_m=p0, drag_per_m=_drag_per_m(rig), rng=rng)
    if track is None or inliers.size < MIN_WINDOWS:
        raise AutolabelError(
            f"ball not found: {0 if track is None else inliers.size} windows with a track "
            f"(need {MIN_WINDOWS}) among {len(blobs)} blobs"
        )
    model = FlightModel(rig.ball, p0, duration_s=span_s + 0.5, step_s=step_s)
    launch_sigma_ms = launch_sigma_ms_of(rig)
    params = _best_start(
        model,
        camera,
        _observations(blobs, inliers),
        _initial(track.v_mps, track.a_mps2, rig),
        launch_sigma_ms=launch_sigma_ms,
    )
    fit: FitResult | None = None
    for base, per in ((6.0, 0.5), (4.0, 0.35), (3.0, 0.25), (3.0, 0.25)):
        fit = fit_flight(
            model,
            camera,
            _observations(blobs, inliers),
            params,
            launch_sigma_ms=launch_sigma_ms,
            radius_rel_sigma=RADIUS_REL_SIGMA,
        )
        params = fit.params
        predicted = _predict_all(model, camera, params, blobs)
        regated = best_per_window(blobs, predicted, gate_px(blobs, base_px=base, per_radius=per))
        if regated.size < MIN_WINDOWS:
            break
        inliers = regated
    assert fit is not None
    fit = fit_flight(
        model,
        camera,
        _observations(blobs, inliers),
        params,
        launch_sigma_ms=launch_sigma_ms,
        radius_rel_sigma=RADIUS_REL_SIGMA,
    )
    return fit, inliers


def refresh(
    blobs: Blobs,
    previous: FitResult,
    *,
    rig: RigConfig,
    camera: Camera,
    span_s: float,
    step_s: float = STEP_S,
) -> FitResult | None:
    """The flight through a shot's blobs so far, from the fit of fewer of them (`previous`):
    the blobs near its flight (one per window), the track through them, the starts from it
    (ONLINE_SPINS) given two evaluations each and the best fitted to convergence; None if
    fewer than MIN_WINDOWS blobs lie near it or they give no track (then `fit_blobs` again).
    An online track's update: 10 ms where `fit_blobs` takes 0.1-0.2 s (docs/results.md)."""
    p0 = np.asarray(rig.launcher.position_m, dtype=np.float64)
    model = FlightModel(rig.ball, p0, duration_s=span_s + 0.5, step_s=step_s)
    predicted = _predict_all(model, camera, previous.params, blobs)
    inliers = best_per_window(blobs, predicted, gate_px(blobs, base_px=3.0, per_radius=0.25))
    if inliers.size < MIN_WINDOWS:
        return None
    track = solve_track(
        camera, blobs.t_s[inliers], blobs.uv_px[inliers], p0_m=p0, drag_per_m=_drag_per_m(rig)
    )
    if track is None:
        return None
    obs = _observations(blobs, inliers)
    launch_sigma_ms = launch_sigma_ms_of(rig)
    params = _best_start(
        model,
        camera,
        obs,
        _initial(track.v_mps, track.a_mps2, rig),
        launch_sigma_ms=launch_sigma_ms,
        max_nfev=2,
        spins=ONLINE_SPINS,
    )
    return fit_flight(
        model,
        camera,
        obs,
        params,
        launch_sigma_ms=launch_sigma_ms,
        radius_rel_sigma=RADIUS_REL_SIGMA,
    )


def _inside(blobs: Blobs, camera: Camera) -> npt.NDArray[np.bool_]:
    """(B,) whether each blob lies a radius and 3 px inside the image."""
    margin = blobs.radius_px + 3.0
    u, v = blobs.uv_px[:, 0], blobs.uv_px[:, 1]
    out: npt.NDArray[np.bool_] = (
        (u >= margin)
        & (u <= camera.width_px - 1 - margin)
        & (v >= margin)
        & (v <= camera.height_px - 1 - margin)
    )
    return out


# The starting spins (backspin, sidespin, rev/s) tried besides the track's own estimate.
STARTING_SPINS: tuple[tuple[float, float], ...] = (
    (0.0, 0.0),
    (25.0, 0.0),
    (50.0, 0.0),
    (25.0, 10.0),
    (25.0, -10.0),
)


# The online track's (`refresh`): the first two do as well as all five at each input
# (docs/results.md, "The impact time from the ball's track").
ONLINE_SPINS = STARTING_SPINS[:2]
# Its integration step: the forces change on the scale of the whole flight, so 4 ms RK4
# steps put the impact within a micrometre of 1 ms ones, at a quarter of the cost.
ONLINE_STEP_S = 0.004


def starting_points(
    initial: FloatArray, spins: tuple[tuple[float, float], ...] | None = None
) -> list[FloatArray]:
    """The fit's starts: `initial` (the track's velocity and spin) and the same velocity with
    each of `spins` (STARTING_SPINS by default)."""
    starts = [initial.copy()]
    for spin_back, spin_side in STARTING_SPINS if spins is None else spins:
        start = initial.copy()
        start[3], start[4] = spin_back, spin_side
        starts.append(start)
    return starts


def _best_start(
    model: FlightModel,
    camera: Camera,
    obs: Observations,
    initial: FloatArray,
    *,
    launch_sigma_ms: float,
    max_nfev: int = 60,
    spins: tuple[tuple[float, float], ...] | None = None,
) -> FloatArray:
    """The parameters of the lowest-cost fit from `initial` and from other spins (each fit at
    most max_nfev evaluations).

    Speed and backspin trade against each other along the line of sight, so a fit can settle
    in a neighbouring valley; a few starting spins (rev/s) find the deepest one.
    """
    fits = [
        refine(
            model,
            camera,
            obs,
            start,
            launch_sigma_ms=launch_sigma_ms,
            radius_rel_sigma=RADIUS_REL_SIGMA,
            max_nfev=max_nfev,
        )
        for start in starting_points(initial, spins)
    ]
    params, _, _ = min(fits, key=lambda fit: fit[1])
    return params


def _predict_all(
    model: FlightModel, camera: Camera, params: FloatArray, blobs: Blobs
) -> FloatArray:
    """(B,) distance of every blob from where the fitted flight puts the ball at its time."""
    uv, _ = predict(model, camera, params[None], _observations(blobs, np.arange(len(blobs))))
    out: FloatArray = np.hypot(*(uv[0] - blobs.uv_px).T)
    return out


def _visible_until_s(fit: FitResult, camera: Camera) -> float:
    """When the fitted ball centre leaves the image (s, shot time), or its impact."""
    t = np.arange(0.0, fit.impact_t_s, 1e-3)
    if t.size == 0:
        return fit.impact_t_s
    uv, depth = camera.project(fit.flight.position_at(t)[0])
    seen = (depth > 0.05) & camera.in_image(np.nan_to_num(uv, nan=-1e6))
    if not seen.any():
        return 0.0
    return float(t[np.flatnonzero(seen)[-1]])


def _checked(
    fit: FitResult,
    blobs: Blobs,
    inliers: npt.NDArray[np.int64],
    *,
    camera: Camera,
    t_launch_us: int,
) -> ShotLabel:
    """The shot's label, or AutolabelError naming why it cannot be trusted."""
    if not np.isfinite(fit.impact_t_s):
        raise AutolabelError("poor fit: the fitted flight does not reach the rail plane")
    times = np.sort(blobs.t_s[inliers])
    first, last = float(times[0]), float(times[-1])
    gaps = np.diff(times)
    if gaps.size and float(gaps.max()) > OCCLUSION_GAP_S:
        at = int(np.argmax(gaps))
        raise AutolabelError(
            f"occlusion: the ball is missing from {1e3 * times[at]:.0f} to "
            f"{1e3 * times[at + 1]:.0f} ms after launch"
        )
    leaves_s = _visible_until_s(fit, camera)
    if leaves_s - last > LOST_GAP_S:
        raise AutolabelError(
            f"ball lost: last seen {1e3 * last:.0f} ms after launch, but in view until "
            f"{1e3 * leaves_s:.0f} ms"
        )
    _check_second_ball(blobs, inliers)
    windows_seen = int(np.round((min(leaves_s, last) - first) / blobs.window_s)) + 1
    coverage = float(min(1.0, inliers.size / max(windows_seen, 1)))
    if coverage < MIN_COVERAGE:
        raise AutolabelError(
            f"ball faint: seen in {100 * coverage:.0f} % of the {windows_seen} windows it was "
            f"in view (need {100 * MIN_COVERAGE:.0f} %)"
        )
    sigma = SIGMA_SCALE * fit.impact_sigma
    if (
        fit.rms_px > MAX_RMS_PX
        or max(float(sigma[0]), float(sigma[1])) > MAX_IMPACT_SIGMA_M
        or float(sigma[2]) > MAX_IMPACT_SIGMA_S
    ):
        raise AutolabelError(
            f"poor fit: RMS residual {fit.rms_px:.1f} px, impact sigma x {1e3 * sigma[0]:.1f} mm, "
            f"z {1e3 * sigma[1]:.1f} mm, t {1e3 * sigma[2]:.1f} ms"
        )
    return ShotLabel(
        fit=fit,
        t_launch_us=t_launch_us,
        windows=int(inliers.size),
        coverage=coverage,
        first_t_s=first,
        last_t_s=last,
    )


def _check_verdict(label: ShotLabel, record: ShotRecord, rig: RigConfig) -> None:
    """AutolabelError if the shot's recorded verdict contradicts the label.

    A shot recorded while the stack caught it (`[record]`) holds the carriage's positions and
    the judge's verdict: the labelled impact, judged against the carriage where it was at the
    labelled impact time by the judge's own rule (shared/catch.py), must give that verdict
    with the net VERDICT_MARGIN_M larger on every side for a catch (smaller for a miss): a
    label a few millimetres off a ball that grazed the rim is no contradiction.
    """
    if record.verdict is None or record.rail_t_us is None or record.rail_x_m is None:
        return
    if record.rail_t_us.size == 0:
        return
    impact_us = label.t_launch_us + label.fit.impact_t_s * 1e6
    carriage_x_m = float(np.interp(impact_us, record.rail_t_us, record.rail_x_m))
    caught = record.verdict == "caught"
    margin = VERDICT_MARGIN_M if caught else -VERDICT_MARGIN_M
    net = rig.rail.model_copy(
        update={
            "net_width_m": rig.rail.net_width_m + 2 * margin,
            "net_height_m": rig.rail.net_height_m + 2 * margin,
            "net_bottom_z_m": rig.rail.net_bottom_z_m - margin,
        }
    )
    result = judge(
        ball_impact_m=label.fit.impact_m,
        impact_t_s=impact_us * 1e-6,
        carriage_x_m=carriage_x_m,
        rail=net,
        ball=rig.ball,
    )
    if result.caught != caught:
        x_mm, z_mm = 1e3 * label.fit.impact_m[0], 1e3 * label.fit.impact_m[2]
        raise AutolabelError(
            f"contradicts the verdict: the shot was {record.verdict}, but the labelled impact "
            f"(x {x_mm:.0f} mm, z {z_mm:.0f} mm) with the carriage at "
            f"{1e3 * carriage_x_m:.0f} mm is {result.reason}"
        )


def _check_second_ball(blobs: Blobs, inliers: npt.NDArray[np.int64]) -> None:
    """AutolabelError if a second ball-sized blob sits apart from the ball in many windows."""
    ball_window = blobs.window[inliers]
    slot = np.full(blobs.windows, -1, dtype=np.int64)
    slot[ball_window] = inliers
    owner = slot[blobs.window]
    others = np.flatnonzero((owner >= 0) & (np.arange(len(blobs)) != owner))
    if others.size == 0:
        return
    ball = owner[others]
    apart = (
        np.hypot(*(blobs.uv_px[others] - blobs.uv_px[ball]).T)
        > 3.0 * (blobs.radius_px[ball] + blobs.radius_px[others]) + 4.0
    )
    similar = (blobs.events[others] >= 0.3 * blobs.events[ball]) & (
        blobs.radius_px[others] <= 2.5 * blobs.radius_px[ball] + 2.0
    )
    windows = np.unique(blobs.window[others[apart & similar]])
    if windows.size >= SECOND_BALL_SHARE * inliers.size:
        raise AutolabelError(
            f"two balls: a second ball-sized blob in {windows.size} of the ball's "
            f"{inliers.size} windows"
        )


def labelled_record(record: ShotRecord, label: ShotLabel) -> ShotRecord:
    """The shot with the auto-labels in place of its fit and impact labels."""
    fit = label.fit
    t0_s = float(fit.flight.t0_s[0])
    # The fit's time origin is the fitted launch, whole microseconds.
    t_launch_us = label.t_launch_us + round(t0_s * 1e6)
    origin_s = (t_launch_us - label.t_launch_us) * 1e-6
    samples_s = np.arange(0.0, fit.impact_t_s - origin_s, 1.0 / LABEL_RATE_HZ) + origin_s
    pos = fit.flight.position_at(samples_s)[0]
    track = MocapTrack(
        t_s=np.append(samples_s - origin_s, fit.impact_t_s - origin_s),
        pos_m=np.vstack([pos, fit.impact_m]),
        valid=np.ones(samples_s.size + 1, dtype=bool),
    )
    poly = fit_trajectory(track)
    names = [*PARAM_NAMES, *label.quality()]
    values = [*(float(v) for v in fit.params), *label.quality().values()]
    return dataclasses.replace(
        record,
        t_launch_us=t_launch_us,
        fit_coeffs=poly.coeffs,
        impact_t_us=label.t_launch_us + round(fit.impact_t_s * 1e6),
        impact_x_m=float(fit.impact_m[0]),
        impact_z_m=float(fit.impact_m[2]),
        autolabel_t_us=label.t_launch_us + np.round(samples_s * 1e6).astype(np.int64),
        autolabel_pos_m=pos,
        autolabel=dict(zip(names, values, strict=True)),
    )


@dataclass(frozen=True)
class AutolabelSummary:
    """What an autolabel run did: per input shot, its entry of autolabel.json."""

    path: Path
    entries: list[dict[str, Any]]
    elapsed_s: float

    def describe(self) -> str:
        """The terminal summary: labelled and refused shots, errors against any truth."""
        labelled = [e for e in self.entries if e["status"] == "labelled"]
        refused = [e for e in self.entries if e["status"] == "refused"]
        lines = [
            f"labelled {len(labelled)} of {len(self.entries)} shots into {self.path} in "
            f"{self.elapsed_s:.1f} s ({self.elapsed_s / max(len(self.entries), 1):.2f} s per shot)"
        ]
        if refused:
            kinds: dict[str, int] = {}
            for entry in refused:
                kind = str(entry["reason"]).split(":")[0]
                kinds[kind] = kinds.get(kind, 0) + 1
            share = 100.0 * len(refused) / len(self.entries)
            lines.append(
                f"refused {len(refused)} ({share:.1f} %): "
                + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items()))
            )
            lines += [f"  shot {e['input_index']}: {e['reason']}" for e in refused[:20]]
        judged = [e for e in labelled if "error" in e]
        if judged:
            lines.append(_error_table(judged))
        return "\n".join(lines)


def _error_table(entries: list[dict[str, Any]]) -> str:
    point = np.array([e["error"]["impact_point_mm"] for e in entries])
    timing = np.array([abs(e["error"]["impact_t_ms"]) for e in entries])
    x = np.array([abs(e["error"]["impact_x_mm"]) for e in entries])
    z = np.array([abs(e["error"]["impact_z_mm"]) for e in entries])
    rows = [
        ("impact point (mm)", point),
        ("  |x| (mm)", x),
        ("  |z| (mm)", z),
        ("impact time |dt| (ms)", timing),
    ]
    out = [f"against the truth, {len(entries)} shots:   median    p95    max"]
    for name, values in rows:
        out.append(
            f"  {name:<24} {np.median(values):8.2f} {np.percentile(values, 95):6.2f} "
            f"{values.max():6.2f}"
        )
    return "\n".join(out)


def _entry(
    record: ShotRecord,
    label: ShotLabel | None,
    reason: str | None,
    truth: tuple[float, float, int, float] | None = None,
) -> dict[str, Any]:
    """The shot's line of autolabel.json; truth (x m, z m, impact us, speed m/s) if known."""
    entry: dict[str, Any] = {"input_index": record.index}
    if label is None:
        return entry | {"status": "refused", "reason": reason}
    entry |= {"status": "labelled", "quality": label.quality()}
    if record.truth is not None:
        truth = (
            float(record.truth.impact_m[0]),
            float(record.truth.impact_m[2]),
            int(record.truth.impact_t_us),
            float(record.truth.speed_mps),
        )
    if truth is not None:
        impact = label.fit.impact_m
        t_us = label.t_launch_us + label.fit.impact_t_s * 1e6
        dx, dz = float(impact[0]) - truth[0], float(impact[2]) - truth[1]
        entry["error"] = {
            "impact_x_mm": 1e3 * dx,
            "impact_z_mm": 1e3 * dz,
            "impact_point_mm": 1e3 * float(np.hypot(dx, dz)),
            "impact_t_ms": 1e-3 * float(t_us - truth[2]),
            "speed_mps": truth[3],
        }
    return entry


def _collected_truths(path: Path) -> dict[int, tuple[float, float, int, float]]:
    """The simulator's truth of collected shots (IN/collect.json of `evcatcher collect`)."""
    shots = read_report(path)
    try:
        return {
            int(e["index"]): (
                float(e["truth"]["impact_x_m"]),
                float(e["truth"]["impact_z_m"]),
                int(e["truth"]["impact_us"]),
                float(e["truth"]["speed_mps"]),
            )
            for e in shots
            if "truth" in e
        }
    except (ValueError, KeyError, TypeError) as error:
        raise DatasetError(f"{path / COLLECT_REPORT} is corrupt: {error}") from None


def autolabel_dataset(
    source: Path | str,
    out: Path | str,
    *,
    rig: RigConfig | None = None,
    force: bool = False,
    progress: bool = True,
    shots: list[int] | None = None,
) -> AutolabelSummary:
    """Label every shot of `source` from its events into a new dataset `out`.

    `rig` replaces the dataset's rig settings for the launcher and ball (its camera is the
    dataset's calibration either way); refused shots are left out of `out` and listed, with
    their reasons, in OUT/autolabel.json.
    """
    started = time.perf_counter()
    dataset = open_dataset(source)
    config = dataset.rig if rig is None else rig
    camera = Camera.from_dict(dataset.camera)
    writer = DatasetWriter(
        out,
        rig=dataset.rig,
        camera=dataset.camera,
        seed=dataset.seed,
        created_by="evcatcher dataset autolabel",
        force=force,
    )
    indices = list(range(len(dataset))) if shots is None else [i for i in shots if i < len(dataset)]
    entries: list[dict[str, Any]] = []
    truths = _collected_truths(Path(source))
    for index in tqdm(indices, desc="shots", unit="shot", file=sys.stderr, disable=not progress):
        record = dataset.shot(index)
        try:
            label = label_shot(record, rig=config, camera=camera, seed=dataset.seed or 0)
        except AutolabelError as error:
            entries.append(_entry(record, None, str(error)))
            continue
        written = writer.add(labelled_record(record, label))
        entry = _entry(record, label, None, truths.get(index))
        entries.append(entry | {"index": written.index})
    if len(writer) == 0:
        raise DatasetError(
            f"no shot of {source} could be labelled; reasons: "
            + "; ".join(f"shot {e['input_index']}: {e['reason']}" for e in entries[:5])
        )
    writer.close()
    report = {"source": str(source), "shots": entries}
    (Path(out) / REPORT_NAME).write_text(json.dumps(report, indent=1))
    return AutolabelSummary(
        path=Path(out), entries=entries, elapsed_s=time.perf_counter() - started
    )
