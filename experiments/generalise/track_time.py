"""Whether the impact time read from the ball's image track, not from the network's TTC,
makes the impact estimate better and holds across sensors: per shot and input, the physical
flight that `dataset autolabel` fits (services/sensor/dataset/autolabel.py: blobs, their
track, gravity + drag + Magnus from the launcher at the trigger's launch time, through the
camera's calibration), fitted to the shot's events up to that input only (causal; autolabel's
checks, which judge a whole flight, left out); then each shot through `eval`'s replay (drag
clock) with the impact time as shipped (the network's TTC), the track's, or the two fused by
their stds, and the labels' x beside them; then with the fused impact time and the impact x
the fit's own ("track's x") or the fit's and the line's fused by their stds ("fused x").
Prints the track's TTC bias at 100-160 ms after the trigger (eval's window) beside the
network's, and per trigger mode the mean impact error and impact time error (committed
shots).

    .venv/bin/python experiments/generalise/track_time.py [--model models/behi.pt] \
        [--gate none|past|std] [--radius-sigma 0.15] runs/model/test:runs/model/test.npz ...   (DATASET:SAMPLES.npz)
    ... --physics-only 200 runs/emulate/emu40:runs/emulate/emu40.npz   (the physics alone)
    ... --blob-count runs/emulate/emu40:runs/emulate/emu40.npz   (blobs)

--motion-model curve [--curve-accel-std A]: the replay on the sideways-curving flight
(`estimate.motion_model = "curve"`), fitted at the same impact times.

--warm: each input's fit started from the previous input's (one least squares, no multiple
starts: what an online fit would cost), printing its cost; cached as SAMPLES.track-warm.npy.

--particles NFEV: the multi-start's fits carried from input to input, each refitted with at
most NFEV evaluations, the lowest cost taken (an online fit that keeps the starts), printing
the updates' cost; cached as SAMPLES.track-pNFEV.npy.

--fresh NFEV [--no-previous]: autolabel's starts made afresh at each input from the track
through the blobs near the previous input's flight (no track search), each at most NFEV
evaluations, the best refitted to convergence, and (unless --no-previous) the previous
flight too; cached as SAMPLES.track-freshNFEV[-nop].npy.

--hybrid PERIOD: a full fit every PERIOD inputs, available PERIOD inputs later, and at each
input one least squares from the latest available; cached as SAMPLES.track-hPERIOD.npy.

--spins N: every fit tries only the first N of autolabel's starting spins (and the track's).

--lag-ms L: each estimate uses the fit of the input L ms before it (a fit that takes L ms).

--t-std-scale A, --x-std-scale B: the track's impact-time and impact-x stds times A and B
where they are fused (the stack's one `track.std_scale` scales both).

--path [--bend-scale C]: each fit's x is also kept at every input time of its shot (cached
as SAMPLES.track-...-path.npy), and a last column "fused T, bent x": the line at the fused
time shifted (times C) by how far the fit's impact x lies from the same line fitted through
the fit's own x at the inputs' times: the fit's sideways curve alone on the network's x.

--gate: which fits the replay may use: all (none), those whose impact is not already past
(past, the default), those also within autolabel's poor-fit limit of 30 ms (3 sigma) (std).

The fits are slow (a few hundred ms per input on these cores, 10-20 min per 60-shot set) and
are kept beside the sample set as SAMPLES.track.npy, which a rerun reads.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import evcatcher.evaluate as replay
from evcatcher.evaluate import Predictions, evaluate, predict_all
from evcatcher.generalise import BIAS_SPAN_S, ttc_bias_ms
from services.actuate.records import PositionRecords
from services.estimate import wls
from services.estimate.curve import CurveImpactEstimator
from services.estimate.policy import rail_move_time
from services.infer.runtime import load_predictor
from services.sensor.dataset import autolabel
from services.sensor.dataset.flightfit import FitResult, FlightModel, Observations, fit_flight
from services.sensor.dataset.format import open_dataset
from services.sensor.dataset.track import Blobs, best_per_window, gate_px, solve_track
from services.sensor.sim.camera import Camera
from shared.config import TRIGGER_MODES, load_config
from shared.errors import EvcatcherError
from shared.sampleset import SampleSet, load_sampleset

# Inputs this early after the trigger (s) have too little track to fit.
FIRST_S = 0.06
# Columns of the table: shot, t_s, impact time (s after the trigger), its std (s), impact x
# (m), its std (m); the stds autolabel's (the covariance's times SIGMA_SCALE).
_SHOT, _T, _IMPACT, _STD, _X, _X_STD = range(6)
_COLUMNS = 6
# With --path, then the fitted flight's x (m) at each of the shot's input times (NaN-padded):
# what the fit says the line through those inputs should bend by ("bent x").
_PATH_N = 60

_SHIPPED = wls.DragImpactEstimator.estimate
_SHIPPED_CURVE = CurveImpactEstimator.estimate
_REPLAY = replay.replay_shot
STATE: dict[str, Any] = {
    "use": "network",
    "gate": "past",
    "estimate": {"motion_model": "drag"},
    "shot": -1,
    "shots": None,
    "table": {},
    "lag_s": 0.0,
    "t_std_scale": 1.0,
    "path_times": None,
    "x_std_scale": 1.0,
}


def _open_unchecked(dataset_path: Path):  # type: ignore[no-untyped-def]
    """The dataset, its camera and rig, with autolabel's whole-flight checks off: a cut
    flight is not a whole one, and the checks that judge a whole flight do not apply."""
    dataset = open_dataset(dataset_path)
    autolabel._checked = _unchecked
    autolabel._check_verdict = lambda *_, **__: None
    return dataset, Camera.from_dict(dataset.camera), dataset.rig


def _full_fit(record, events: np.ndarray, *, rig, camera: Camera) -> FitResult | None:  # type: ignore[no-untyped-def]
    """autolabel's fit of `record` cut to `events`; None if it finds no flight."""
    try:
        cut = dataclasses.replace(record, events=events)
        return autolabel.label_shot(cut, rig=rig, camera=camera).fit
    except autolabel.AutolabelError:
        return None


def _row(shot: int, t_s: float, fit: FitResult | None, latency_s: float) -> tuple[float, ...]:
    """One row of the table (the columns above); NaN where there is no fit."""
    if fit is None:
        return (shot, t_s, *([np.nan] * (_columns() - 2)))
    path: tuple[float, ...] = ()
    if STATE["path_times"] is not None:
        times = STATE["path_times"][shot]
        x = fit.flight.position_at(times + latency_s)[0, :, 0]
        path = tuple(np.pad(x, (0, _PATH_N - x.size), constant_values=np.nan))
    return (
        shot,
        t_s,
        fit.impact_t_s - latency_s,  # launch -> trigger time origin
        autolabel.SIGMA_SCALE * float(fit.impact_sigma[2]),
        float(fit.impact_m[0]),
        autolabel.SIGMA_SCALE * float(fit.impact_sigma[0]),
        *path,
    )


def _columns() -> int:
    return _COLUMNS + (_PATH_N if STATE["path_times"] is not None else 0)


def fit_table(dataset_path: Path, samples: SampleSet) -> np.ndarray:
    """(R, 6) per input from FIRST_S on: the flight fitted to the events before it."""
    dataset, camera, rig = _open_unchecked(dataset_path)
    rows = []
    for shot in range(len(dataset)):
        record = dataset.shot(shot)
        for i in np.flatnonzero((samples.shot == shot) & (samples.t_s >= FIRST_S)):
            cut_us = int(record.trigger_us + samples.t_s[i] * 1e6)
            events = record.events[record.events["t_us"] < cut_us]
            fit = _full_fit(record, events, rig=rig, camera=camera)
            rows.append(_row(shot, samples.t_s[i], fit, rig.launcher.trigger_latency_s))
        print(f"  shot {shot + 1}/{len(dataset)} fitted", file=sys.stderr, flush=True)
    return np.array(rows, dtype=np.float64).reshape(-1, _columns())


def _carried_table(dataset_path: Path, samples: SampleSet, starts, update, what: str) -> np.ndarray:  # type: ignore[no-untyped-def]
    """fit_table's rows from fits carried from input to input: the first input's full fit
    gives `starts(fit)`, the parameter rows carried; each later input's `update(blobs,
    carried, model=, camera=, rig=)` gives (fit, carried), or (None, []) where it loses the
    ball, and then the full fit is made again. Prints the updates' cost (their blobs not
    counted: an online track finds each window's blobs once, as the window closes)."""
    dataset, camera, rig = _open_unchecked(dataset_path)
    rows, costs_s = [], []
    for shot in range(len(dataset)):
        record = dataset.shot(shot)
        t_launch_us = autolabel.launch_us_of(record, rig)
        carried: list[np.ndarray] = []
        for i in np.flatnonzero((samples.shot == shot) & (samples.t_s >= FIRST_S)):
            cut_us = int(record.trigger_us + samples.t_s[i] * 1e6)
            events = record.events[record.events["t_us"] < cut_us]
            fit = None
            if carried:
                blobs, model = _cut_context(
                    events, camera=camera, rig=rig, t0_us=t_launch_us, t1_us=cut_us
                )
                start = time.perf_counter()
                fit, carried = update(blobs, carried, model=model, camera=camera, rig=rig)
                costs_s.append(time.perf_counter() - start)
            if fit is None:
                fit = _full_fit(record, events, rig=rig, camera=camera)
                carried = [] if fit is None else starts(fit)
            rows.append(_row(shot, samples.t_s[i], fit, rig.launcher.trigger_latency_s))
        print(f"  shot {shot + 1}/{len(dataset)} fitted", file=sys.stderr, flush=True)
    _print_cost(dataset_path, what, costs_s)
    return np.array(rows, dtype=np.float64).reshape(-1, _columns())


def _cut_context(  # type: ignore[no-untyped-def]
    events: np.ndarray, *, camera: Camera, rig, t0_us: int, t1_us: int
) -> tuple[Blobs, FlightModel]:
    """The blobs of a flight cut at t1_us (launched at t0_us) and the flight model to fit."""
    blobs = autolabel.shot_blobs(events, camera, t0_us=t0_us, t1_us=t1_us)
    p0 = np.asarray(rig.launcher.position_m, dtype=np.float64)
    return blobs, FlightModel(rig.ball, p0, duration_s=(t1_us - t0_us) * 1e-6 + 0.5)


def _print_cost(dataset_path: Path, what: str, costs_s: list[float]) -> None:
    """The updates' median and p95 cost, if any were timed."""
    if costs_s:
        cost_ms = np.array(costs_s) * 1e3
        print(
            f"{dataset_path}: {what} {np.median(cost_ms):.1f} ms median,"
            f" p95 {np.percentile(cost_ms, 95):.1f} ms ({cost_ms.size} updates)",
            flush=True,
        )


def _gated(
    blobs: Blobs, params: np.ndarray, *, model: FlightModel, camera: Camera
) -> np.ndarray | None:
    """The blobs (at most one per window) near the flight of params; None if too few."""
    predicted = autolabel._predict_all(model, camera, params, blobs)
    inliers = best_per_window(blobs, predicted, gate_px(blobs, base_px=3.0, per_radius=0.25))
    return inliers if inliers.size >= autolabel.MIN_WINDOWS else None


def _refits(blobs: Blobs, carried, *, model: FlightModel, camera: Camera, rig, nfev: int):  # type: ignore[no-untyped-def]
    """Every carried row refitted from where it was (at most nfev evaluations) on the blobs
    near the first one's flight; the fits, lowest cost first, or [] if the ball is lost."""
    inliers = _gated(blobs, carried[0], model=model, camera=camera)
    if inliers is None:
        return []
    obs = autolabel._observations(blobs, inliers)
    return _fit_each(carried, obs, model=model, camera=camera, rig=rig, nfev=nfev)


def _fit_each(rows, obs: Observations, *, model: FlightModel, camera: Camera, rig, nfev: int = 60):  # type: ignore[no-untyped-def]
    """autolabel's fit from each parameter row (at most nfev evaluations), lowest cost first."""
    fits = [
        fit_flight(
            model,
            camera,
            obs,
            params,
            launch_sigma_ms=autolabel.launch_sigma_ms_of(rig),
            radius_rel_sigma=autolabel.RADIUS_REL_SIGMA,
            max_nfev=nfev,
        )
        for params in rows
    ]
    return sorted(fits, key=lambda f: f.cost)


def fit_table_warm(dataset_path: Path, samples: SampleSet) -> np.ndarray:
    """fit_table's rows, each input's fit started from the previous input's (one least
    squares on the blobs gated to the previous flight) once a first full fit is there."""

    def update(blobs, carried, **context):  # type: ignore[no-untyped-def]
        fits = _refits(blobs, carried, nfev=60, **context)
        return (fits[0], [fits[0].params]) if fits else (None, [])

    return _carried_table(dataset_path, samples, lambda fit: [fit.params], update, "warm fit")


def fit_table_fresh(
    dataset_path: Path, samples: SampleSet, nfev: int, *, previous: bool = True
) -> np.ndarray:
    """fit_table's rows with the full fit's starts made afresh at every input, but not its
    track search: on the blobs near the previous input's flight, the constant-acceleration
    track through them gives autolabel's starting points, each fitted with at most `nfev`
    evaluations; the best of them refitted to convergence (autolabel's 60), and, with
    `previous`, the previous input's flight too; the lower cost taken."""

    def update(blobs, carried, *, model, camera, rig):  # type: ignore[no-untyped-def]
        inliers = _gated(blobs, carried[0], model=model, camera=camera)
        if inliers is None:
            return None, []
        track = solve_track(
            camera,
            blobs.t_s[inliers],
            blobs.uv_px[inliers],
            p0_m=np.asarray(rig.launcher.position_m, dtype=np.float64),
            drag_per_m=autolabel._drag_per_m(rig),
        )
        obs = autolabel._observations(blobs, inliers)
        sigma_ms = autolabel.launch_sigma_ms_of(rig)
        converge = [carried[0]] if previous else []
        if track is not None:
            initial = autolabel._initial(track.v_mps, track.a_mps2, rig)
            converge.append(
                autolabel._best_start(
                    model, camera, obs, initial, launch_sigma_ms=sigma_ms, max_nfev=nfev
                )
            )
        fits = _fit_each(converge, obs, model=model, camera=camera, rig=rig)
        return (fits[0], [fits[0].params]) if fits else (None, [])

    return _carried_table(dataset_path, samples, lambda fit: [fit.params], update, "fresh starts")


def fit_table_hybrid(dataset_path: Path, samples: SampleSet, period: int) -> np.ndarray:
    """fit_table's rows from a full fit made every `period` inputs, each available only
    `period` inputs later (a worker that takes that long per fit), and at every input one
    least squares started from the latest available full fit on the blobs near its flight:
    the full fit's choice of minimum, kept current. No fit before the first is available."""
    dataset, camera, rig = _open_unchecked(dataset_path)
    rows, costs_s = [], []
    for shot in range(len(dataset)):
        record = dataset.shot(shot)
        t_launch_us = autolabel.launch_us_of(record, rig)
        inputs = np.flatnonzero((samples.shot == shot) & (samples.t_s >= FIRST_S))
        made: dict[int, FitResult | None] = {}
        for n, i in enumerate(inputs):
            cut_us = int(record.trigger_us + samples.t_s[i] * 1e6)
            events = record.events[record.events["t_us"] < cut_us]
            if n % period == 0:
                made[n] = _full_fit(record, events, rig=rig, camera=camera)
            ready = [fit for k, fit in made.items() if k + period <= n and fit is not None]
            fit = None
            if ready:
                blobs, model = _cut_context(
                    events, camera=camera, rig=rig, t0_us=t_launch_us, t1_us=cut_us
                )
                start = time.perf_counter()
                fits = _refits(
                    blobs, [ready[-1].params], model=model, camera=camera, rig=rig, nfev=60
                )
                costs_s.append(time.perf_counter() - start)
                fit = fits[0] if fits else None
            rows.append(_row(shot, samples.t_s[i], fit, rig.launcher.trigger_latency_s))
        print(f"  shot {shot + 1}/{len(dataset)} fitted", file=sys.stderr, flush=True)
    _print_cost(dataset_path, "hybrid update", costs_s)
    return np.array(rows, dtype=np.float64).reshape(-1, _columns())


def fit_table_particles(dataset_path: Path, samples: SampleSet, nfev: int) -> np.ndarray:
    """fit_table's rows from a set of fits carried from input to input: the first input's full
    fit (autolabel's) and the same flight from autolabel's other starting spins; at each
    later input every one of them refitted from where it was (at most `nfev` evaluations) on
    the blobs gated to the best one's flight, and the lowest cost taken."""

    def update(blobs, carried, **context):  # type: ignore[no-untyped-def]
        fits = _refits(blobs, carried, nfev=nfev, **context)
        return (fits[0], [f.params for f in fits]) if fits else (None, [])

    return _carried_table(
        dataset_path,
        samples,
        lambda fit: autolabel.starting_points(fit.params),
        update,
        "particle update",
    )


def _unchecked(
    fit: FitResult, blobs: Blobs, inliers: np.ndarray, *, camera: Camera, t_launch_us: int
) -> autolabel.ShotLabel:
    """autolabel's label of a fit, without its checks."""
    times = blobs.t_s[inliers]
    return autolabel.ShotLabel(
        fit=fit,
        t_launch_us=t_launch_us,
        windows=int(inliers.size),
        coverage=1.0,
        first_t_s=float(times.min()),
        last_t_s=float(times.max()),
    )


def _replay_shot(policy, t_s, predictions, rows):  # type: ignore[no-untyped-def]
    STATE["shot"] = int(STATE["shots"][rows[0]]) if len(rows) else -1
    return _REPLAY(policy, t_s, predictions, rows)


def _track_row(shot: int, t_s: float) -> np.ndarray | None:
    """The latest fit of `shot` at or before t_s less the lag (`--lag-ms`: the fit of an input
    that long ago, as a fit that takes that long would give it); None if none or it failed,
    and by the gate:
    "past" if its impact is already past, "std" also if its impact time's std (3 sigma) is
    beyond autolabel's poor-fit limit."""
    table = STATE["table"].get(shot)
    if table is None:
        return None
    at = int(np.searchsorted(table[:, _T], t_s - STATE["lag_s"] + 1e-9)) - 1
    if at < 0 or not np.isfinite(table[at, _IMPACT]):
        return None
    if STATE["gate"] != "none" and table[at, _IMPACT] <= t_s:
        return None
    if STATE["gate"] == "std" and table[at, _STD] > autolabel.MAX_IMPACT_SIGMA_S:
        return None
    row: np.ndarray = table[at]
    return row


def _impact_s(t_s: float, own: wls.ImpactEstimate) -> float | None:
    """The impact time to use at t_s instead of the network's (`own`'s): the track's, or the
    track's and the network's fused by their stds; None where the network's stands."""
    row = None if STATE["use"] == "network" else _track_row(STATE["shot"], t_s)
    if row is None:
        return None
    impact_s = float(row[_IMPACT])
    if STATE["use"] != "track":
        t_std_s = STATE["t_std_scale"] * float(row[_STD])
        impact_s, _ = wls.fuse(impact_s, t_std_s, own.t_impact_s, own.t_std_s)
    return impact_s


def _estimate(self: wls.DragImpactEstimator) -> wls.ImpactEstimate:
    """The shipped estimate, its line refitted at the track's (or the fused) impact time."""
    estimate = _SHIPPED(self)
    impact_s = _impact_s(self._rows[-1][0], estimate)
    if impact_s is None:
        return estimate
    refit = self._refit
    refit.reset()
    for t, x, sigma, _, sigma_ttc in self._rows:
        warped = self._warp.at(t, impact_s)
        refit.add(warped, x, sigma, impact_s - warped, sigma_ttc)
    moved = refit.estimate()
    if STATE["use"] == "bent x":
        return _bent(self, moved, impact_s)
    return _with_track_x(moved, self._rows[-1][0])


def _bent(
    self: wls.DragImpactEstimator, moved: wls.ImpactEstimate, impact_s: float
) -> wls.ImpactEstimate:
    """`moved` (the line at the fused impact time) shifted by how far the track's fitted
    flight ends from the same line fitted through its own x at the inputs' times, with the
    inputs' weights: the sideways bend the line cannot follow, without the fit's own x."""
    row = _track_row(STATE["shot"], self._rows[-1][0])
    if row is None or not np.isfinite(row[_X]):
        return moved
    times = STATE["path_times"][STATE["shot"]]
    path = row[_COLUMNS : _COLUMNS + times.size]
    refit = self._refit
    refit.reset()
    for t, _, sigma, _, sigma_ttc in self._rows:
        warped = self._warp.at(t, impact_s)
        refit.add(warped, float(np.interp(t, times, path)), sigma, impact_s - warped, sigma_ttc)
    bend_m = float(row[_X]) - refit.estimate().x_impact_m
    return dataclasses.replace(moved, x_impact_m=moved.x_impact_m + STATE["bend_scale"] * bend_m)


def _with_track_x(estimate: wls.ImpactEstimate, t_s: float) -> wls.ImpactEstimate:
    """`estimate` with its impact x the track's ("track x") or the track's and its own fused
    by their stds ("fused x"); unchanged for the other uses."""
    if STATE["use"] not in ("track x", "fused x"):
        return estimate
    row = _track_row(STATE["shot"], t_s)
    if row is None or not np.isfinite(row[_X]):
        return estimate
    x_m, std_m = float(row[_X]), max(STATE["x_std_scale"] * float(row[_X_STD]), 1e-4)
    if STATE["use"] == "fused x":
        x_m, std_m = wls.fuse(x_m, std_m, estimate.x_impact_m, estimate.x_std_m)
    return dataclasses.replace(estimate, x_impact_m=x_m, x_std_m=std_m)


def _curve_estimate(self: CurveImpactEstimator) -> wls.ImpactEstimate:
    """The shipped curve's estimate, fitted at the track's (or the fused) impact time: its
    online line's estimate stands in with that time for the network's."""
    line = self._line.estimate()
    impact_s = _impact_s(self._rows[-1][0], line)
    if impact_s is None:
        return _SHIPPED_CURVE(self)
    moved = dataclasses.replace(line, t_impact_s=impact_s)
    self._line.estimate = lambda: moved  # type: ignore[method-assign]
    try:
        return _with_track_x(_SHIPPED_CURVE(self), self._rows[-1][0])
    finally:
        del self._line.estimate


def _track_bias_ms(samples: SampleSet, table: np.ndarray) -> tuple[float, int, int]:
    """The track's TTC bias over eval's window, and how many of its inputs had a fit."""
    lo, hi = BIAS_SPAN_S
    window = (table[:, _T] >= lo) & (table[:, _T] <= hi)
    ok = window & np.isfinite(table[:, _IMPACT])
    shots = table[ok, _SHOT].astype(int)
    error_s = table[ok, _IMPACT] - samples.impact_t_s[shots]
    return float(np.mean(error_s) * 1e3) if ok.any() else np.nan, int(ok.sum()), int(window.sum())


def physics_only(dataset_path: Path, lead_s: float) -> str:
    """The flight model fitted to each shot's labelled positions (mocap or simulated truth)
    projected through the calibration, perfect centres and radii, up to lead_s before its
    impact: the impact time error (median, mean, bias) that the fit's physics alone leaves."""
    dataset = open_dataset(dataset_path)
    camera = Camera.from_dict(dataset.camera)
    rig = dataset.rig
    p0 = np.asarray(rig.launcher.position_m, dtype=np.float64)
    launch_sigma_ms = autolabel.launch_sigma_ms_of(rig)
    errors_ms = []
    for shot in range(len(dataset)):
        record = dataset.shot(shot)
        launch_us = autolabel.launch_us_of(record, rig)
        keep = record.mocap_valid & (record.mocap_t_us > launch_us)
        keep &= record.mocap_t_us < record.impact_t_us - lead_s * 1e6
        t_s = ((record.mocap_t_us[keep] - launch_us) * 1e-6).astype(np.float64)
        uv, depth = camera.project(record.mocap_pos_m[keep])
        seen = (depth > 0.05) & camera.in_image(np.nan_to_num(uv, nan=-1e6), margin_px=0.0)
        obs = Observations(
            t_s=t_s[seen],
            uv_px=uv[seen],
            radius_px=camera.focal_px * rig.ball.radius_m / depth[seen],
            sigma_px=np.full(int(seen.sum()), autolabel.SIGMA_FLOOR_PX),
        )
        early = min(5, obs.t_s.size - 1)
        velocity = (record.mocap_pos_m[keep][seen][early] - p0) / max(obs.t_s[early], 1e-3)
        model = FlightModel(rig.ball, p0, duration_s=float(obs.t_s.max()) + 1.0)
        start = autolabel._initial(velocity, np.array([0.0, 0.0, -rig.ball.gravity_mps2]), rig)
        params = autolabel._best_start(model, camera, obs, start, launch_sigma_ms=launch_sigma_ms)
        fit = fit_flight(
            model,
            camera,
            obs,
            params,
            launch_sigma_ms=launch_sigma_ms,
            radius_rel_sigma=autolabel.RADIUS_REL_SIGMA,
        )
        errors_ms.append((launch_us + fit.impact_t_s * 1e6 - record.impact_t_us) * 1e-3)
    e = np.array(errors_ms)
    return (
        f"{dataset_path}: the flight model on perfect centres up to {lead_s * 1e3:.0f} ms before"
        f" impact: impact time off by {np.median(np.abs(e)):.1f} ms median,"
        f" {np.mean(np.abs(e)):.1f} mean, {np.mean(e):+.1f} bias ({e.size} shots)"
    )


def blob_count(dataset_path: Path, *, shots: int = 10) -> str:
    """Blobs per 2 ms window while the ball is in view (its labelled position projected), and
    how often one lies within its radius + 3 px of it, over the first `shots` shots."""
    dataset = open_dataset(dataset_path)
    camera = Camera.from_dict(dataset.camera)
    rig = dataset.rig
    windows = found = blobs = 0
    for shot in range(min(shots, len(dataset))):
        record = dataset.shot(shot)
        launch_us = autolabel.launch_us_of(record, rig)
        seen = autolabel.shot_blobs(
            record.events, camera, t0_us=launch_us, t1_us=record.impact_t_us, whole=False
        )
        valid = record.mocap_valid
        mocap_s = (record.mocap_t_us[valid] - launch_us) * 1e-6
        centre_s = (np.arange(seen.windows) + 0.5) * seen.window_s
        pos = np.stack(
            [np.interp(centre_s, mocap_s, record.mocap_pos_m[valid][:, a]) for a in range(3)], 1
        )
        uv, depth = camera.project(pos)
        inside = (depth > 0.05) & camera.in_image(np.nan_to_num(uv, nan=-1e6), margin_px=5.0)
        for w in np.flatnonzero(inside):
            here = seen.window == w
            windows += 1
            blobs += int(here.sum())
            reach = 3.0 + camera.focal_px * rig.ball.radius_m / depth[w]
            found += bool(here.any() and np.hypot(*(seen.uv_px[here] - uv[w]).T).min() < reach)
    return (
        f"{dataset_path}: {blobs / max(windows, 1):.1f} blobs per 2 ms window with the ball in view,"
        f" the ball among them in {100 * found / max(windows, 1):.0f} % ({windows} windows)"
    )


def _dataset_and_samples(text: str) -> tuple[Path, Path]:
    """DATASET:SAMPLES.npz as two paths; a usage error if either is missing."""
    dataset, colon, samples = text.partition(":")
    if not colon or not dataset or not samples:
        raise argparse.ArgumentTypeError(f"expected DATASET:SAMPLES.npz, got {text!r}")
    return Path(dataset), Path(samples)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("models/behi.pt"))
    parser.add_argument("--gate", choices=("none", "past", "std"), default="past")
    parser.add_argument(
        "--path",
        action="store_true",
        help="also store each fit's x at the shot's input times (cached as SAMPLES.track-...-path.npy)"
        " and replay the line bent by the fit's sideways curve ('fused T, bent x')",
    )
    parser.add_argument("--bend-scale", type=float, default=1.0, help="the bend times this")
    parser.add_argument(
        "--t-std-scale",
        type=float,
        default=1.0,
        help="the track's impact-time std times this where it is fused (track.std_scale)",
    )
    parser.add_argument(
        "--x-std-scale",
        type=float,
        default=1.0,
        help="the track's impact-x std times this where it is fused (track.std_scale)",
    )
    parser.add_argument(
        "--radius-sigma",
        type=float,
        default=autolabel.RADIUS_REL_SIGMA,
        help="the fit's relative sigma of the blob radius, its depth cue (0: not used)",
    )
    parser.add_argument(
        "--blob-count",
        action="store_true",
        help="only count the blob detector's blobs per window on each DATASET's first 10 shots",
    )
    parser.add_argument(
        "--physics-only",
        type=float,
        metavar="LEAD_MS",
        help="only fit each DATASET's labelled positions, perfect centres, up to LEAD_MS before impact",
    )
    parser.add_argument(
        "--warm",
        action="store_true",
        help="start each input's fit from the previous input's (one least squares; online cost)",
    )
    parser.add_argument(
        "--particles",
        type=int,
        metavar="NFEV",
        help="carry autolabel's starts from input to input, each refitted with at most NFEV"
        " evaluations (online cost); cached as SAMPLES.track-pNFEV.npy",
    )
    parser.add_argument(
        "--fresh",
        type=int,
        metavar="NFEV",
        help="autolabel's starts (at most NFEV evaluations each) made afresh at each input from"
        " the track through the blobs near the previous flight (no track search), the best"
        " refitted; cached as SAMPLES.track-freshNFEV.npy",
    )
    parser.add_argument(
        "--no-previous",
        action="store_true",
        help="with --fresh: only the fresh starts, not the previous input's flight",
    )
    parser.add_argument(
        "--spins",
        type=int,
        metavar="N",
        help="only the first N of autolabel's starting spins besides the track's own, in every"
        " fit; cached as SAMPLES.track-...-sN.npy",
    )
    parser.add_argument(
        "--hybrid",
        type=int,
        metavar="PERIOD",
        help="a full fit every PERIOD inputs, available PERIOD inputs later, and at each input"
        " one least squares from the latest; cached as SAMPLES.track-hPERIOD.npy",
    )
    parser.add_argument(
        "--motion-model",
        choices=("drag", "curve"),
        default="drag",
        help="the replay's motion model (curve: the sideways-curving flight on the drag clock)",
    )
    parser.add_argument(
        "--curve-accel-std",
        type=float,
        help="estimate.curve_accel_std_mps2 for --motion-model curve (default: the config's)",
    )
    parser.add_argument(
        "--lag-ms",
        type=float,
        default=0.0,
        help="use the track's fit of the input this long before each estimate (a fit's cost)",
    )
    parser.add_argument("sets", nargs="+", type=_dataset_and_samples, help="DATASET:SAMPLES.npz")
    return parser


def _fitted(args: argparse.Namespace, dataset_path: Path, samples: SampleSet) -> np.ndarray:
    """The fit table the arguments ask for (fit_table's rows)."""
    if args.fresh is not None:
        return fit_table_fresh(dataset_path, samples, args.fresh, previous=not args.no_previous)
    if args.hybrid:
        return fit_table_hybrid(dataset_path, samples, args.hybrid)
    if args.particles:
        return fit_table_particles(dataset_path, samples, args.particles)
    return (fit_table_warm if args.warm else fit_table)(dataset_path, samples)


def main() -> int:
    parser = _parser()
    args = parser.parse_args()
    if args.blob_count:
        for dataset_path, _ in args.sets:
            print(blob_count(dataset_path), flush=True)
        return 0
    if args.physics_only is not None:
        for dataset_path, _ in args.sets:
            print(physics_only(dataset_path, args.physics_only * 1e-3), flush=True)
        return 0
    STATE["gate"] = args.gate
    STATE["lag_s"] = args.lag_ms * 1e-3
    suffix = "" if args.radius_sigma == autolabel.RADIUS_REL_SIGMA else f"-r{args.radius_sigma:g}"
    suffix += "-warm" if args.warm else ""
    suffix += f"-p{args.particles}" if args.particles else ""
    suffix += f"-h{args.hybrid}" if args.hybrid else ""
    suffix += f"-fresh{args.fresh}" if args.fresh is not None else ""
    suffix += "-nop" if args.no_previous else ""
    suffix += "-path" if args.path else ""
    if args.spins is not None:
        autolabel.STARTING_SPINS = autolabel.STARTING_SPINS[: args.spins]
        suffix += f"-s{args.spins}"
    autolabel.RADIUS_REL_SIGMA = args.radius_sigma
    base = load_config()
    move_s = rail_move_time(PositionRecords(base.rail).table())
    predictor = load_predictor(args.model, "torch", 2)
    wls.DragImpactEstimator.estimate = _estimate  # type: ignore[method-assign]
    CurveImpactEstimator.estimate = _curve_estimate  # type: ignore[method-assign]
    STATE["estimate"] = {"motion_model": args.motion_model}
    STATE["t_std_scale"], STATE["x_std_scale"] = args.t_std_scale, args.x_std_scale
    STATE["bend_scale"] = args.bend_scale
    if args.curve_accel_std is not None:
        STATE["estimate"]["curve_accel_std_mps2"] = args.curve_accel_std
    replay.replay_shot = _replay_shot
    for dataset_path, samples_path in args.sets:
        cache = samples_path.with_suffix(f".track{suffix}.npy")
        try:
            samples = load_sampleset(samples_path).flights()
            if args.path:
                STATE["path_times"] = {
                    int(shot): samples.t_s[samples.shot == shot] for shot in np.unique(samples.shot)
                }
            table = np.load(cache) if cache.exists() else None
            # A cache of another layout (an older script's) is refitted.
            if table is None or table.shape[1] != _columns():
                table = _fitted(args, dataset_path, samples)
                np.save(cache, table)
        except EvcatcherError as error:
            parser.error(str(error))
        STATE["table"] = {int(s): table[table[:, _SHOT] == s] for s in np.unique(table[:, _SHOT])}
        STATE["shots"] = samples.shot
        predictions = predict_all(predictor, samples)
        bias, fitted, inputs = _track_bias_ms(samples, table)
        print(
            f"{samples_path.name}: TTC bias at 100-160 ms: network {ttc_bias_ms(samples, predictions):+.1f} ms,"
            f" track {bias:+.1f} ms ({fitted} of {inputs} inputs fitted)",
            flush=True,
        )
        true_x = dataclasses.replace(predictions, x_m=samples.x_m.astype(np.float64))
        for mode in TRIGGER_MODES:
            cells = [
                f"{name} {_mean_mm(base, mode, samples, p, move_s=move_s, use=use)}"
                for name, p, use in (
                    ("network T", predictions, "network"),
                    ("track T", predictions, "track"),
                    ("fused", predictions, "fused"),
                    ("labels' x + network T", true_x, "network"),
                    ("labels' x + fused", true_x, "fused"),
                    ("fused T, track's x", predictions, "track x"),
                    ("fused T, fused x", predictions, "fused x"),
                    *([("fused T, bent x", predictions, "bent x")] if args.path else []),
                )
            ]
            print(f"  {mode}: " + ", ".join(cells), flush=True)
    return 0


def _mean_mm(  # type: ignore[no-untyped-def]
    base, mode: str, samples: SampleSet, predictions: Predictions, *, move_s, use: str
) -> str:
    STATE["use"] = use
    settings = base.estimate.model_copy(update={"mode": mode, **STATE["estimate"]})
    config = base.model_copy(update={"estimate": settings})
    metrics = evaluate(config, samples, predictions, rail_move_s=move_s)
    impact, time_ms = metrics.impact_mm, metrics.collision_ms.mean()
    return f"{impact.mean():.1f} mm, {time_ms:.1f} ms ({impact.size})"


if __name__ == "__main__":
    sys.exit(main())
