"""The rerun sink: everything on the rig's keys, live, in one recording.

It subscribes to every message the services exchange and logs the dashboard a user watches
(services/viz/layout.py lays it out):

- the x-t plot of the current shot: each prediction as a circle of radius sigma at (time
  since trigger, x), the estimator's line with its 1-sigma band, the estimate at the impact
  with its std, the rail's deadline and the commit as vertical lines, and after the shot the
  true impact with the verdict;
- the BEHI the network took, with the ball where the prediction puts it (x and TTC through
  the flight model and the camera calibration, services/viz/geometry.py; a circle of
  sigma) and, for simulated shots, where the true impact puts it;
- the carriage and the ball's impact along the rail, the per-stage latency, and a text log
  of triggers, commits and verdicts (verdict, reason, errors).

A trigger clears the plot and the image marks, so one shot shows at a time; the timelines
keep every shot (`wall_time`, `shot` = the shot id, `shot_time` = time since its trigger),
so scrubbing back shows an earlier shot as it was. rerun's time is per thread and zenoh runs
handlers on several threads, so every handler sets all of its times before it logs.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
from pathlib import Path
from typing import Any

import numpy as np

from services.viz.geometry import (
    FloatArray,
    Pinhole,
    ball_row,
    behi_pixels,
    drag_per_m,
    flight_positions,
    line_band_mm,
    rail_move_s,
)
from services.viz.layout import (
    BEHI_CLASSES,
    CAUGHT_RGB,
    CIRCLE_SIGMAS,
    COMMIT_RGB,
    DEADLINE_RGB,
    FIT_RGB,
    LEFT_OUT_RGB,
    PREDICTION_RGB,
    RUNNING_FIT_RGB,
    TRUTH_RGB,
    PlotFrame,
    blueprint,
)
from shared import topology
from shared.cli import add_service_options, config_from_args, follow_launcher, setup_logging
from shared.config import DashboardSettings, RigConfig
from shared.messages import (
    Behi,
    Estimate,
    Prediction,
    RailCommand,
    RailState,
    RailTable,
    ShotResult,
    ShotStart,
    ShotTruth,
)
from shared.runtime import ServiceRuntime, stop_on_signals
from shared.session import now_ns, wait_for_liveliness
from shared.wire import WireError, decode

log = logging.getLogger("evcatcher.viz")

APP_ID = "evcatcher"

# Per-shot state kept for the plots: the latest shots only, a bounded number of points each
# (a shot streams ~60 predictions; a flood of shot ids or predictions must not grow memory).
MAX_SHOTS = 32
MAX_POINTS_PER_SHOT = 256
# Points along the fit's band (its edges are curves: the line's std grows away from the data).
_BAND_POINTS = 24
# The viz process's niceness (0 normal, 19 lowest): below every control-path service.
VIZ_NICE = 10
# The rail table comes from actuate; viz waits for it this long in the background.
_RAIL_TABLE_TIMEOUT_S = 60.0

_SHOT = "xt/shot"  # everything of the current shot on the x-t plot; cleared on a trigger
_MARKS = "camera/marks"  # the ball markers on the BEHI; cleared on a trigger


class VizSink:
    """Logs rig traffic to a rerun recording stream."""

    def __init__(self, runtime: ServiceRuntime, recording: Any) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = recording
        self.runtime = runtime
        config: RigConfig = runtime.config
        self.config = config
        self.frame = PlotFrame.of(config)
        self.camera = Pinhole.of(config.camera)
        self._drag_per_m = drag_per_m(config.ball)
        self._launch_m = np.asarray(config.launcher.position_m, dtype=np.float64)
        # The network predicts x and TTC, not the height: its ball is drawn at the middle of
        # the launcher's aim (where its impacts are drawn from).
        launcher = config.launcher
        self._aim_z_m = 0.5 * (launcher.impact_z_min_m + launcher.impact_z_max_m)
        self._lock = threading.Lock()
        self._trigger_us: dict[int, int] = {}
        self._trigger_wall_ns: dict[int, int] = {}
        # (time since trigger ms, x mm, sigma mm, presence) per prediction.
        self._predictions: dict[int, list[tuple[float, float, float, float]]] = {}
        self._truths: dict[int, ShotTruth] = {}
        # The latest estimate's line per shot (t0 ms, x0 mm, t1 ms, x1 mm): its band is drawn
        # again when a prediction arrives after it (keys reach viz in no fixed order).
        self._lines: dict[int, tuple[float, float, float, float]] = {}
        # The row of the ball's newest events on the shot's latest BEHI (ball_row).
        self._ball_rows: dict[int, float] = {}
        self._rail_table: RailTable | None = None
        runtime.subscribe(topology.SHOT_START, self.on_start)
        runtime.subscribe(topology.BEHI, self.on_behi)
        runtime.subscribe(topology.PREDICTION, self.on_prediction)
        runtime.subscribe(topology.ESTIMATE, self.on_estimate)
        runtime.subscribe(topology.RAIL_COMMAND, self.on_command)
        runtime.subscribe(topology.RAIL_STATE, self.on_rail)
        runtime.subscribe(topology.TRUTH, self.on_truth)
        runtime.subscribe(topology.RESULT, self.on_result)
        self._log_static()

    def _log_static(self) -> None:
        rr, rec = self.rr, self.rec
        self.frame.log_axes(rr, rec, entity="xt/axes")
        rr.log(
            "camera",
            rr.AnnotationContext([(i, label, color) for i, label, color in BEHI_CLASSES]),
            static=True,
            recording=rec,
        )
        for stage, color in (
            ("event->behi", [230, 120, 30]),
            ("behi->predict", [40, 140, 220]),
            ("predict->command", [60, 180, 60]),
        ):
            rr.log(
                f"latency/{stage.replace('->', '_to_')}",
                rr.SeriesLines(colors=[color], names=[stage]),
                static=True,
                recording=rec,
            )
        rr.log(
            "rail/carriage",
            rr.SeriesLines(colors=[[150, 150, 150]], names=["carriage"]),
            static=True,
            recording=rec,
        )
        rr.log(
            "rail/ball",
            rr.SeriesPoints(
                colors=[TRUTH_RGB], names=["ball impact"], markers=["cross"], marker_sizes=[6]
            ),
            static=True,
            recording=rec,
        )

    def set_rail_table(self, table: RailTable) -> None:
        """The rail's move times, for the deadline line (from actuate's queryable)."""
        with self._lock:
            self._rail_table = table

    # -- bookkeeping --------------------------------------------------------------------
    def _remember_trigger(self, shot_id: int, trigger_us: int, *, replace: bool) -> None:
        """Keep shot_id's trigger time, forgetting the oldest shots beyond MAX_SHOTS."""
        if shot_id in self._trigger_us and not replace:
            return
        self._trigger_us.pop(shot_id, None)
        self._trigger_us[shot_id] = trigger_us  # dicts keep insertion order: newest last
        while len(self._trigger_us) > MAX_SHOTS:
            oldest = next(iter(self._trigger_us))
            del self._trigger_us[oldest]
            self._predictions.pop(oldest, None)
            self._truths.pop(oldest, None)
            self._lines.pop(oldest, None)
            self._ball_rows.pop(oldest, None)
            self._trigger_wall_ns.pop(oldest, None)

    def _at(self, shot_id: int | None, *, t_us: int | None, wall_ns: int | None) -> None:
        """Set this thread's times for what it logs next (and only those: the thread may
        have logged another shot, with other times, in its previous callback)."""
        rr, rec = self.rr, self.rec
        rr.reset_time(recording=rec)
        if wall_ns:
            rr.set_time("wall_time", timestamp=wall_ns / 1e9, recording=rec)
        if shot_id is not None:
            rr.set_time("shot", sequence=shot_id, recording=rec)
            trigger = self._trigger_us.get(shot_id)
            if trigger is not None and t_us is not None:
                rr.set_time("shot_time", duration=(t_us - trigger) / 1e6, recording=rec)

    def _ms(self, shot_id: int, t_us: int) -> float:
        return (t_us - self._trigger_us[shot_id]) / 1e3

    def _launch_s(self, shot_id: int, t_us: int) -> float:
        """Time since the ball left the launcher (the trigger fires trigger_latency_s after)."""
        return (t_us - self._trigger_us[shot_id]) / 1e6 + self.config.launcher.trigger_latency_s

    def _behi_mark(self, shot_id: int, point_m: FloatArray, radius_m: float) -> tuple[Any, float]:
        """BEHI pixel centre (1, 2) and radius of a ball at point_m (1, 3) of radius_m, on
        the row of the ball's newest events (ball_row), else the flight model's."""
        uv, depth = self.camera.project(point_m)
        behi = self.config.behi
        px = behi_pixels(uv, crop_px=behi.crop_px, size_px=behi.input_size_px)
        row = self._ball_rows.get(shot_id)
        if row is not None and np.isfinite(px).all():
            px[0, 1] = row
        scale = behi.input_size_px / behi.crop_px[2]
        radius = radius_m * self.camera.focal_px / max(float(depth[0]), 1e-6) * scale
        return px, radius

    def _on_image(self, px: FloatArray) -> bool:
        """Whether BEHI pixel positions (N, 2) all lie on the BEHI."""
        size = self.config.behi.input_size_px
        return bool(np.isfinite(px).all() and (px >= 0).all() and (px <= size).all())

    # -- handlers -----------------------------------------------------------------------
    def on_start(self, start: ShotStart) -> None:
        rr = self.rr
        with self._lock:
            self._remember_trigger(start.shot_id, start.trigger_us, replace=True)
            self._trigger_wall_ns[start.shot_id] = start.wall_ns
            self._predictions[start.shot_id] = []
            self._lines.pop(start.shot_id, None)
            self._ball_rows.pop(start.shot_id, None)
            self._at(start.shot_id, t_us=start.trigger_us, wall_ns=start.wall_ns)
            rr.log(_SHOT, rr.Clear(recursive=True), recording=self.rec)
            rr.log(_MARKS, rr.Clear(recursive=True), recording=self.rec)
            rr.log(
                "log",
                rr.TextLog(f"shot {start.shot_id}: trigger ({start.source})", level="DEBUG"),
                recording=self.rec,
            )

    def on_behi(self, behi: Behi) -> None:
        rr = self.rr
        images = behi.images()
        names = self.config.behi.channel_names
        # The youngest recent channel ("recent", or "recent_<age>ms" first); another rig's
        # BEHIs (other channels): the first channel only.
        ages = [i for i, name in enumerate(names) if name.startswith("recent")]
        recent = images[ages[0]] if len(names) == behi.channels and ages else None
        classes = images[0].astype(np.uint8)
        row = None
        if recent is not None:
            classes[recent > 0] = 2
            row = ball_row(*np.nonzero(recent))
        with self._lock:
            if row is None:
                self._ball_rows.pop(behi.shot_id, None)
            else:
                self._ball_rows[behi.shot_id] = row
            self._at(behi.shot_id, t_us=behi.end_us, wall_ns=behi.stamps.behi_ns)
            rr.log("camera/behi", rr.SegmentationImage(classes), recording=self.rec)
            truth = self._truths.get(behi.shot_id)
            if truth is not None and behi.shot_id in self._trigger_us:
                self._log_true_ball(truth, behi.t_us)
            if behi.stamps.event_ns:
                rr.log(
                    "latency/event_to_behi",
                    rr.Scalars((behi.stamps.behi_ns - behi.stamps.event_ns) / 1e6),
                    recording=self.rec,
                )

    def _log_true_ball(self, truth: ShotTruth, t_us: int) -> None:
        """The ball where the true impact's flight has it at t_us (simulated shots)."""
        rr = self.rr
        impact_m = np.array([truth.impact_x_m, 0.0, truth.impact_z_m])
        flight_s = (truth.impact_us - truth.trigger_us) / 1e6
        flight_s += self.config.launcher.trigger_latency_s
        at = flight_positions(
            self._launch_m,
            impact_m,
            [self._launch_s(truth.shot_id, t_us)],
            flight_s=flight_s,
            drag_per_m=self._drag_per_m,
            gravity_mps2=self.config.ball.gravity_mps2,
        )
        px, _ = self._behi_mark(truth.shot_id, at, self.config.ball.radius_m)
        if not self._on_image(px):  # out of the crop: the last mark on it stays
            return
        rr.log(
            f"{_MARKS}/true_ball",
            # Radii below zero are UI points: a marker that stays visible on a 128 px image.
            rr.Points2D(px, radii=[-3.0], colors=[TRUTH_RGB], labels=["true x"]),
            recording=self.rec,
        )

    def on_prediction(self, pred: Prediction) -> None:
        rr = self.rr
        with self._lock:
            trigger = self._trigger_us.get(pred.shot_id)
            if trigger is None:
                return
            points = self._predictions.setdefault(pred.shot_id, [])
            if len(points) >= MAX_POINTS_PER_SHOT:
                self.runtime.count("dropped", self.runtime.keys.prediction)
                return
            points.append(
                ((pred.t_us - trigger) / 1e3, pred.x_m * 1e3, pred.sigma_m * 1e3, pred.presence)
            )
            self._at(pred.shot_id, t_us=pred.t_us, wall_ns=pred.stamps.predict_ns)
            array = np.array(points)
            centres = self.frame.point(array[:, 0], array[:, 1])
            # The policy leaves out predictions that see no ball: grey.
            kept = array[:, 3] >= self.config.estimate.min_presence
            colors = np.where(kept[:, None], PREDICTION_RGB, LEFT_OUT_RGB).astype(np.uint8)
            rr.log(
                f"{_SHOT}/predictions",
                rr.Ellipses2D(
                    centers=centres,
                    half_sizes=np.repeat(array[:, 2:3] * CIRCLE_SIGMAS, 2, axis=1),
                    colors=colors,
                    line_radii=[1.2],
                ),
                rr.Points2D(centres, radii=[2.5], colors=colors),
                recording=self.rec,
            )
            self._log_predicted_ball(pred)
            line = self._lines.get(pred.shot_id)
            if line is not None:  # a prediction that came after the estimate it went into
                self._log_band(pred.shot_id, *line)
            if pred.stamps.behi_ns:
                rr.log(
                    "latency/behi_to_predict",
                    rr.Scalars((pred.stamps.predict_ns - pred.stamps.behi_ns) / 1e6),
                    recording=self.rec,
                )

    def _log_predicted_ball(self, pred: Prediction) -> None:
        """The ball on the BEHI where the prediction's x and TTC put it, sigma as a circle."""
        rr = self.rr
        t_s = self._launch_s(pred.shot_id, pred.t_us)
        flight_s = t_s + pred.ttc_s
        if not flight_s > t_s > 0:
            return
        impact_m = np.array([pred.x_m, 0.0, self._aim_z_m])
        at = flight_positions(
            self._launch_m,
            impact_m,
            [t_s],
            flight_s=flight_s,
            drag_per_m=self._drag_per_m,
            gravity_mps2=self.config.ball.gravity_mps2,
        )
        px, radius = self._behi_mark(pred.shot_id, at, pred.sigma_m * CIRCLE_SIGMAS)
        # Once the ball has left the crop, the last mark on it stays, at the trail's end: the
        # BEHI keeps the whole trail since the trigger.
        if not self._on_image(px):
            return
        rr.log(
            f"{_MARKS}/predicted_ball",
            # The ring: CIRCLE_SIGMAS sigma at the ball's distance, at least 3 px to be seen.
            rr.Ellipses2D(
                centers=px,
                half_sizes=[[min(max(radius, 3.0), self.config.behi.input_size_px / 4)] * 2],
                colors=[PREDICTION_RGB],
                line_radii=[-1.5],
            ),
            rr.Points2D(px, radii=[-2.5], colors=[PREDICTION_RGB], labels=["predicted x"]),
            recording=self.rec,
        )

    def on_estimate(self, estimate: Estimate) -> None:
        rr = self.rr
        with self._lock:
            trigger = self._trigger_us.get(estimate.shot_id)
            if trigger is None:
                return
            self._at(estimate.shot_id, t_us=estimate.origin_us, wall_ns=estimate.stamps.estimate_ns)
            t0_ms = (estimate.origin_us - trigger) / 1e3
            t1_ms = (estimate.t_impact_us - trigger) / 1e3
            x0_mm, x1_mm = estimate.b0_m * 1e3, estimate.x_impact_m * 1e3
            color = FIT_RGB if estimate.committed else RUNNING_FIT_RGB
            rr.log(
                f"{_SHOT}/fit",
                rr.LineStrips2D(
                    [self.frame.point([t0_ms, t1_ms], [x0_mm, x1_mm])],
                    colors=[color],
                    radii=[1.5],
                ),
                recording=self.rec,
            )
            self._lines[estimate.shot_id] = (t0_ms, x0_mm, t1_ms, x1_mm)
            self._log_band(estimate.shot_id, t0_ms, x0_mm, t1_ms, x1_mm)
            rr.log(
                f"{_SHOT}/estimate",
                rr.Ellipses2D(
                    centers=self.frame.point(t1_ms, x1_mm),
                    half_sizes=[[max(estimate.std_m * 1e3 * CIRCLE_SIGMAS, 1.0)] * 2],
                    colors=[color],
                    line_radii=[2.0],
                    labels=[f"estimate {x1_mm:+.0f} mm, std {estimate.std_m * 1e3:.0f} mm"],
                    show_labels=True,
                ),
                recording=self.rec,
            )
            table = self._rail_table
            if table is not None:
                distance_m = min(abs(estimate.x_impact_m), table.half_span_m)
                move_s = rail_move_s(table.targets_m, table.move_s, distance_m)
                lead_ms = (move_s + table.command_latency_s + self.config.estimate.margin_s) * 1e3
                deadline_ms = t1_ms - lead_ms
                rr.log(
                    f"{_SHOT}/deadline",
                    rr.LineStrips2D(
                        [self.frame.vertical(deadline_ms)], colors=[DEADLINE_RGB], radii=[1.5]
                    ),
                    rr.Points2D(
                        self.frame.bottom(deadline_ms),
                        radii=[0.1],
                        colors=[DEADLINE_RGB],
                        labels=[f"deadline {deadline_ms:.0f} ms"],
                        show_labels=True,
                    ),
                    recording=self.rec,
                )

    def _log_band(
        self, shot_id: int, t0_ms: float, x0_mm: float, t1_ms: float, x1_mm: float
    ) -> None:
        """The fit's 1-sigma band, from the first prediction to the impact."""
        points = self._predictions.get(shot_id)
        if not points or len(points) < 2:
            return
        array = np.array(points)
        array = array[array[:, 3] >= self.config.estimate.min_presence]
        if len(array) < 2:
            return
        start_ms = min(float(array[:, 0].min()), t0_ms)
        at_ms = np.linspace(start_ms, t1_ms, _BAND_POINTS)
        half_mm = CIRCLE_SIGMAS * line_band_mm(array[:, 0], array[:, 1], array[:, 2], at_ms)
        if not np.isfinite(half_mm).all() or t1_ms <= t0_ms:
            return
        line_mm = x0_mm + (x1_mm - x0_mm) * (at_ms - t0_ms) / (t1_ms - t0_ms)
        self.rr.log(
            f"{_SHOT}/fit_band",
            self.rr.LineStrips2D(
                [
                    self.frame.point(at_ms, line_mm + half_mm),
                    self.frame.point(at_ms, line_mm - half_mm),
                ],
                colors=[RUNNING_FIT_RGB],
                radii=[0.8],
            ),
            recording=self.rec,
        )

    def on_command(self, command: RailCommand) -> None:
        rr = self.rr
        with self._lock:
            trigger = self._trigger_us.get(command.shot_id)
            if trigger is None:
                return
            self._at(command.shot_id, t_us=command.issued_us, wall_ns=command.stamps.command_ns)
            t_ms = (command.issued_us - trigger) / 1e3
            rr.log(
                f"{_SHOT}/commit",
                rr.LineStrips2D([self.frame.vertical(t_ms)], colors=[COMMIT_RGB], radii=[2.0]),
                rr.Points2D(
                    self.frame.top(t_ms),
                    radii=[0.1],
                    colors=[COMMIT_RGB],
                    labels=[f"{command.kind} at {t_ms:.0f} ms"],
                    show_labels=True,
                ),
                recording=self.rec,
            )
            stages = command.stamps.latencies_ms()
            if "predict->estimate" in stages and "estimate->command" in stages:
                rr.log(
                    "latency/predict_to_command",
                    rr.Scalars(stages["predict->estimate"] + stages["estimate->command"]),
                    recording=self.rec,
                )
            rr.log(
                "log",
                rr.TextLog(
                    f"shot {command.shot_id}: {command.kind} {command.target_x_m * 1e3:+.0f} mm "
                    f"at {t_ms:.0f} ms ({command.reason})"
                ),
                recording=self.rec,
            )

    def on_rail(self, state: RailState) -> None:
        rr = self.rr
        with self._lock:
            # RailState's time is the rig clock; the dashboard's wall_time is when it came.
            self._at(None, t_us=None, wall_ns=now_ns())
            rr.log("rail/carriage", rr.Scalars(state.x_m * 1e3), recording=self.rec)

    def on_truth(self, truth: ShotTruth) -> None:
        """Kept until the verdict: the dashboard shows the true impact after the shot."""
        with self._lock:
            self._remember_trigger(truth.shot_id, truth.trigger_us, replace=False)
            if truth.shot_id in self._trigger_us:
                self._truths[truth.shot_id] = truth

    def on_result(self, result: ShotResult) -> None:
        rr = self.rr
        with self._lock:
            truth = self._truths.get(result.shot_id)
            known = result.shot_id in self._trigger_us
            impact_us = truth.impact_us if truth is not None and known else None
            self._at(result.shot_id, t_us=impact_us, wall_ns=now_ns())
            verdict = "caught" if result.caught else "missed"
            errors = [f"carriage {abs(result.carriage_x_m - result.impact_x_m) * 1e3:.0f} mm off"]
            if result.estimate_x_m is not None:
                error_mm = abs(result.estimate_x_m - result.impact_x_m) * 1e3
                errors.insert(0, f"estimate error {error_mm:.0f} mm")
            # The judge's reason starts with the verdict ("caught", "missed: carriage ...").
            reason = result.reason.removeprefix(verdict).removeprefix(": ")
            rr.log(
                "log",
                rr.TextLog(
                    f"shot {result.shot_id}: {verdict.upper()}"
                    + (f": {reason}" if reason else "")
                    + "; "
                    + ", ".join(errors),
                    level="INFO" if result.caught else "WARN",
                ),
                recording=self.rec,
            )
            if impact_us is None:
                return
            t_ms = self._ms(result.shot_id, impact_us)
            color = CAUGHT_RGB if result.caught else TRUTH_RGB
            rr.log(
                f"{_SHOT}/truth",
                rr.Points2D(
                    self.frame.point(t_ms, result.impact_x_m * 1e3),
                    radii=[6.0],
                    colors=[color],
                    labels=[f"true impact {result.impact_x_m * 1e3:+.0f} mm: {verdict}"],
                    show_labels=True,
                ),
                rr.Boxes2D(
                    centers=self.frame.point(t_ms, result.carriage_x_m * 1e3),
                    sizes=[[6.0, self.config.rail.net_width_m * 1e3]],
                    colors=[color],
                ),
                recording=self.rec,
            )
            wall = self._trigger_wall_ns.get(result.shot_id)
            if wall:
                assert truth is not None
                self._at(None, t_us=None, wall_ns=wall + (impact_us - truth.trigger_us) * 1000)
                rr.log("rail/ball", rr.Scalars(result.impact_x_m * 1e3), recording=self.rec)


def fetch_rail_table(runtime: ServiceRuntime, sink: VizSink) -> None:
    """Wait for actuate, ask for its rail table, hand it to the sink (a background thread:
    the dashboard runs without the deadline line until it comes)."""
    keys = runtime.keys
    if not wait_for_liveliness(
        runtime.session,
        f"{keys.root}/alive/actuate/*",
        timeout_s=_RAIL_TABLE_TIMEOUT_S,
        give_up=runtime.stop_event.is_set,
    ):
        log.info("viz: no actuate service: the plot has no deadline line")
        return
    for reply in runtime.session.get(keys.rail_table, timeout=5.0):
        if reply.ok is None:
            continue
        try:
            sink.set_rail_table(decode(reply.ok.payload.to_bytes(), RailTable))
            return
        except WireError as error:
            log.warning("viz: actuate answered with a bad rail table: %s", error)
            return
    log.info("viz: actuate gave no rail table: the plot has no deadline line")


def open_recording(
    args: argparse.Namespace,
    recording_id: str,
    *,
    config: RigConfig | None = None,
    dashboard: DashboardSettings | None = None,
) -> tuple[Any, Any]:
    """A recording stream with the sinks the flags name (save, connect, serve, spawn), and
    the web dashboard's server when serving (else None)."""
    import rerun as rr

    from services.viz.serve import DashboardServer

    if not (args.save or args.connect or args.serve or args.spawn):
        # Without a sink rerun would buffer the whole session in memory (+134 MiB per 2,000
        # BEHIs, measured). So: off, and say how to watch.
        log.warning(
            "viz: no sink given (--spawn, --connect URL, --serve, --save F.rrd): the dashboard "
            "is off; `evcatcher viz --serve` on this host shows it"
        )
        return rr.RecordingStream(APP_ID, recording_id=recording_id, default_enabled=False), None
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    sinks: list[Any] = []
    server = None
    if args.serve:
        server = DashboardServer(dashboard or DashboardSettings())
        sinks.append(rr.GrpcSink(server.sink_url))
        print(server.announce(), flush=True)
    if args.save:
        Path(args.save).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(args.save)))
    if args.connect:
        sinks.append(rr.GrpcSink(args.connect))
    if sinks:
        rec.set_sinks(*sinks)
    if args.spawn:
        rec.spawn()
    rec.send_blueprint(blueprint(config or RigConfig()))
    return rec, server


def serve_saved(path: Path, dashboard: DashboardSettings) -> int:
    """Serve a saved recording on the web dashboard until SIGINT or SIGTERM."""
    from services.viz.serve import DashboardServer

    if not path.is_file():
        from services.viz.serve import DashboardError

        raise DashboardError(f"no recording at {path}")
    stop = threading.Event()
    server = DashboardServer(dashboard, recording=path)
    try:
        with stop_on_signals(stop):
            print(server.announce(), flush=True)
            while not stop.wait(0.2):
                if not server.running():
                    log.error("viz: the rerun server exited")
                    return 1
    finally:
        server.stop()
    return 0


def add_viewer_options(parser: argparse.ArgumentParser) -> None:
    """rerun's usual sink flags."""
    parser.add_argument("--save", type=Path, default=None, help="write the recording to this .rrd")
    parser.add_argument(
        "--connect", default=None, help="stream to a running viewer (rerun+http://HOST:9876/proxy)"
    )
    parser.add_argument(
        "--serve",
        action="store_true",
        help="serve the web dashboard where hosts.<host>.network.dashboard says (loopback by "
        "default) and print its URL",
    )
    parser.add_argument("--spawn", action="store_true", help="spawn a native viewer")
    parser.add_argument(
        "--recording-id", default=None, help="merge into this recording (default: the rig name)"
    )
    parser.add_argument(
        "--open",
        type=Path,
        default=None,
        metavar="F.rrd",
        help="with --serve: serve this saved recording instead of the live rig",
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of the viz process (`evcatcher viz`)."""
    parser = argparse.ArgumentParser(
        prog="evcatcher-viz", description="The evcatcher rerun dashboard."
    )
    add_service_options(parser)
    add_viewer_options(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    # The dashboard runs beside the control path (sensor, infer, estimate, actuate) on a
    # single host: it takes the CPU only when they leave it (and so does its rerun server,
    # which inherits this). bench/bench_dashboard.py measures what it costs them.
    os.nice(VIZ_NICE)
    if args.launcher_pid is not None:
        follow_launcher(args.launcher_pid)
    config = config_from_args(args)
    if args.host not in config.hosts:
        raise ValueError(f"host {args.host!r} is not in the configuration ({sorted(config.hosts)})")
    dashboard = config.hosts[args.host].network.dashboard
    if args.open is not None:
        if not args.serve:
            parser.error("--open needs --serve (a native viewer opens it as `rerun F.rrd`)")
        return serve_saved(args.open, dashboard)
    rec, server = open_recording(
        args, args.recording_id or f"evcatcher-{config.name}", config=config, dashboard=dashboard
    )
    try:
        runtime = ServiceRuntime(config, service="viz", host=args.host)
        sink = VizSink(runtime, rec)
        threading.Thread(
            target=fetch_rail_table, args=(runtime, sink), name="viz-rail-table", daemon=True
        ).start()
        runtime.serve(tick_s=0.1)
    finally:
        rec.flush()
        if server is not None:
            server.stop()
    return 0


if __name__ == "__main__":
    import sys

    from shared.cli import run_main

    sys.exit(run_main(main, service="viz"))
