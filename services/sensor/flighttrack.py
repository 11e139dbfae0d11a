"""The ball's flight fitted online to its events as a shot goes on: the sensor's track stage
(`[track]`, shared/config/track.py).

The fit is `dataset autolabel`'s (services/sensor/dataset/autolabel.py), made causal: the
ball's blobs per 2 ms window as each window closes (hot pixels from the events before the
shot), the whole fit once (`fit_blobs`: RANSAC track, multi-start, gates narrowed; 0.1-0.2 s)
and from then on its cheap update at every BEHI (`refresh`: about 10 ms with numba), the fit
made again where the update loses the ball. What it gives per BEHI is a `Track`: the impact
time and x of the fitted flight with their standard errors (the covariance's, times
autolabel.SIGMA_SCALE, as the labels' sigmas). No whole-flight checks: a cut flight is not a
whole one; the estimate judges a track by its stds and its age.

`TrackStage` runs a tracker in a process of its own beside the sensor loop: the loop hands
it the shot's events and each BEHI's end, it fits the latest BEHI it has (one behind another
is skipped: an old fit is worth little) and publishes.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.context
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from services.sensor.dataset import autolabel
from services.sensor.dataset.autolabel import AutolabelError
from services.sensor.dataset.flightfit import (
    FitResult,
    FlightModel,
    Observations,
    fit_flight,
    predict,
)
from services.sensor.dataset.track import Blobs, hot_pixels
from services.sensor.events import Events, empty_events
from services.sensor.sim.camera import Camera
from shared.config import RigConfig
from shared.config.track import TrackSettings
from shared.messages import Track
from shared.session import now_ns

log = logging.getLogger("evcatcher.sensor.track")

_NO_BLOBS = Blobs(
    window=np.zeros(0, dtype=np.int64),
    t_s=np.zeros(0),
    uv_px=np.zeros((0, 2)),
    radius_px=np.zeros(0),
    events=np.zeros(0, dtype=np.int64),
    window_s=autolabel.WINDOW_US * 1e-6,
    windows=0,
)


@dataclass
class _Shot:
    shot_id: int
    trigger_us: int
    launch_us: int
    hot: npt.NDArray[np.bool_]
    pending: list[Events]  # events not yet in a closed window
    done_us: int  # blobs found up to here (a window boundary)
    blobs: Blobs
    fit: FitResult | None = None


class FlightTracker:
    """One shot at a time: `trigger`, `feed` its events in time order, `update` per BEHI."""

    def __init__(self, rig: RigConfig, camera: Camera, settings: TrackSettings) -> None:
        self.rig = rig
        self.camera = camera
        self.settings = settings
        self._shot: _Shot | None = None
        self._rng = np.random.default_rng(rig.seed)

    @property
    def shot_id(self) -> int | None:
        return None if self._shot is None else self._shot.shot_id

    def trigger(self, shot_id: int, trigger_us: int, before: Events) -> None:
        """Open a shot; `before`: the events before its trigger the sensor still holds (its
        hot pixels come from them; those after the launch are the shot's own)."""
        launch_us = trigger_us - round(self.rig.launcher.trigger_latency_s * 1e6)
        camera = self.camera
        self._shot = _Shot(
            shot_id=shot_id,
            trigger_us=trigger_us,
            launch_us=launch_us,
            hot=hot_pixels(before, width_px=camera.width_px, height_px=camera.height_px),
            pending=[],
            done_us=launch_us,
            blobs=_NO_BLOBS,
        )
        self.feed(before)

    def feed(self, events: Events) -> None:
        """Add events (time sorted, after the previous batch); those before the launch are
        dropped."""
        shot = self._shot
        if shot is None or events.size == 0 or int(events["t_us"][-1]) < shot.done_us:
            return
        first = int(np.searchsorted(events["t_us"], shot.done_us, side="left"))
        shot.pending.append(events[first:])

    def update(self, until_us: int, *, fit: bool = True) -> Track | None:
        """The flight fitted to the windows closed by until_us; None before settings.first_s,
        while no flight holds, once the fitted flight has reached the rail, with no shot
        open, or without `fit` (the windows' blobs are found all the same)."""
        shot = self._shot
        if shot is None:
            return None
        self._close_windows(shot, until_us)
        if not fit or until_us - shot.trigger_us < self.settings.first_s * 1e6:
            return None
        if len(shot.blobs) < autolabel.MIN_WINDOWS:
            return None
        if shot.fit is not None and until_us > shot.launch_us + shot.fit.impact_t_s * 1e6:
            return None  # the ball is past the rail: no estimate waits for it any more
        span_s = (shot.done_us - shot.launch_us) * 1e-6
        flight = None
        if shot.fit is not None:
            flight = autolabel.refresh(
                shot.blobs,
                shot.fit,
                rig=self.rig,
                camera=self.camera,
                span_s=span_s,
                step_s=autolabel.ONLINE_STEP_S,
            )
        if flight is None:
            try:
                flight, _ = autolabel.fit_blobs(
                    shot.blobs,
                    rig=self.rig,
                    camera=self.camera,
                    span_s=span_s,
                    rng=self._rng,
                    step_s=autolabel.ONLINE_STEP_S,
                )
            except AutolabelError:
                return None
        shot.fit = flight
        return self._message(shot, flight, until_us)

    def _close_windows(self, shot: _Shot, until_us: int) -> None:
        """The blobs of every window that closed by until_us, appended to the shot's."""
        window_us = autolabel.WINDOW_US
        end_us = shot.launch_us + (until_us - shot.launch_us) // window_us * window_us
        if end_us <= shot.done_us:
            return
        events = np.concatenate(shot.pending) if shot.pending else empty_events()
        split = int(np.searchsorted(events["t_us"], end_us, side="left")) if events.size else 0
        new = autolabel.shot_blobs(
            events[:split], self.camera, t0_us=shot.done_us, t1_us=end_us, hot=shot.hot
        )
        offset = (shot.done_us - shot.launch_us) // window_us
        blobs = shot.blobs
        shot.blobs = Blobs(
            window=np.concatenate([blobs.window, new.window + offset]),
            t_s=np.concatenate([blobs.t_s, new.t_s + (shot.done_us - shot.launch_us) * 1e-6]),
            uv_px=np.concatenate([blobs.uv_px, new.uv_px]),
            radius_px=np.concatenate([blobs.radius_px, new.radius_px]),
            events=np.concatenate([blobs.events, new.events]),
            window_s=blobs.window_s,
            windows=int((end_us - shot.launch_us) // window_us),
        )
        shot.pending = [events[split:]] if events.size > split else []
        shot.done_us = end_us

    def _message(self, shot: _Shot, fit: FitResult, until_us: int) -> Track | None:
        sigma = self.settings.std_scale * autolabel.SIGMA_SCALE * fit.impact_sigma
        values = (fit.impact_t_s, float(fit.impact_m[0]), float(sigma[0]), float(sigma[2]))
        if not np.all(np.isfinite(values)) or abs(values[1]) > 10:
            return None
        return Track(
            shot_id=shot.shot_id,
            as_of_us=until_us,
            t_impact_us=shot.launch_us + round(fit.impact_t_s * 1e6),
            t_std_s=float(np.clip(sigma[2], 1e-4, 10.0)),
            x_impact_m=float(fit.impact_m[0]),
            x_std_m=float(np.clip(sigma[0], 1e-4, 10.0)),
            windows=int(fit.residual_px.size),
            rms_px=fit.rms_px,
            wall_ns=now_ns(),
        )


# How long the sensor waits for its track stage to start (imports, the kernels compiled).
READY_TIMEOUT_S = 60.0
# What the stage's worker is sent: ("trigger", shot_id, trigger_us, events before it),
# ("events", 0, 0, events), ("behi", shot_id, end_us, None), ("stop", 0, 0, None).
_Item = tuple[str, int, int, Events | None]


class TrackStage:
    """A FlightTracker in a process of its own beside the sensor loop (the fit is CPU-bound
    Python and numpy between its compiled parts: on the loop's thread it would hold the GIL
    for milliseconds at a time and delay every BEHI). `trigger`, `feed` and `behi` only
    queue; each Track the worker makes is handed to `publish` from a thread of this process.
    """

    def __init__(
        self,
        rig: RigConfig,
        camera: Camera,
        publish: Callable[[Track], None],
        *,
        context: multiprocessing.context.SpawnContext | None = None,
    ) -> None:
        context = context or multiprocessing.get_context("spawn")
        self._inbox: multiprocessing.Queue[_Item] = context.Queue()
        self._outbox: multiprocessing.Queue[Track | None] = context.Queue()
        self._worker = context.Process(
            target=_work,
            args=(rig, camera, self._inbox, self._outbox),
            name="sensor-track",
            daemon=True,
        )
        self._worker.start()
        # Its first message says it is ready: its imports and the fit's kernels take seconds,
        # and a shot played before then would be fitted late, or not at all.
        try:
            self._outbox.get(timeout=READY_TIMEOUT_S)
        except queue.Empty:
            log.warning("the track stage is not ready after %.0f s", READY_TIMEOUT_S)
        self._publish = publish
        self._thread = threading.Thread(target=self._forward, name="sensor-track", daemon=True)
        self._thread.start()

    def trigger(self, shot_id: int, trigger_us: int, before: Events) -> None:
        self._inbox.put(("trigger", shot_id, trigger_us, before))

    def feed(self, events: Events) -> None:
        if events.size:
            self._inbox.put(("events", 0, 0, events))

    def behi(self, shot_id: int, end_us: int) -> None:
        self._inbox.put(("behi", shot_id, end_us, None))

    def close(self) -> None:
        self._inbox.put(("stop", 0, 0, None))
        self._worker.join(timeout=2.0)
        if self._worker.is_alive():
            self._worker.terminate()
            self._outbox.put(None)
        self._thread.join(timeout=2.0)

    def _forward(self) -> None:
        while (track := self._outbox.get()) is not None:
            try:
                self._publish(track.model_copy(update={"wall_ns": now_ns()}))
            except Exception:
                log.exception("the track stage could not publish a track")


def _work(
    rig: RigConfig,
    camera: Camera,
    inbox: multiprocessing.Queue[_Item],
    outbox: multiprocessing.Queue[Track | None],
) -> None:  # pragma: no cover - runs in the stage's own process (tests drive it through TrackStage)
    """The stage's process: every queued item in order, the fit only at the latest BEHI of
    the open shot (one with a later BEHI queued behind it is skipped: an old fit is worth
    little), until "stop"."""
    tracker = FlightTracker(rig, camera, rig.track)
    warm_up(rig, camera)
    outbox.put(None)  # ready
    try:
        while True:
            items = [inbox.get()]
            while True:
                try:
                    items.append(inbox.get_nowait())
                except queue.Empty:
                    break
            if _handle(tracker, items, outbox):
                return
    finally:
        outbox.put(None)


def _handle(
    tracker: FlightTracker, items: list[_Item], outbox: multiprocessing.Queue[Track | None]
) -> bool:
    """The items in order; True at "stop"."""
    last = max((i for i, item in enumerate(items) if item[0] == "behi"), default=-1)
    for i, (kind, shot_id, t_us, events) in enumerate(items):
        if kind == "stop":
            return True
        try:
            if kind == "trigger" and events is not None:
                tracker.trigger(shot_id, t_us, events)
            elif kind == "events" and events is not None:
                tracker.feed(events)
            elif kind == "behi" and i == last and shot_id == tracker.shot_id:
                # A BEHI the fit could only reach late is left unfitted (its windows' blobs
                # are found): the estimate would not use its fit, and the time goes to
                # catching up.
                late_s = (now_ns() // 1000 - t_us) * 1e-6
                track = tracker.update(t_us, fit=late_s <= tracker.settings.max_lag_s)
                if track is not None:
                    outbox.put(track)
        except Exception:
            log.exception("the track stage failed on %s", kind)
    return False


def warm_up(rig: RigConfig, camera: Camera) -> None:
    """Compile the fit's kernels (numba, cached on disk) on a small flight of the rig, so
    that the first shot's fit does not wait for them."""
    model = FlightModel(
        rig.ball,
        np.asarray(rig.launcher.position_m),
        duration_s=0.5,
        step_s=autolabel.ONLINE_STEP_S,
    )
    truth = np.array([0.0, -10.0, 2.0, 30.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    t = np.linspace(0.02, 0.2, 20)
    obs = Observations(t_s=t, uv_px=np.zeros((20, 2)), radius_px=np.ones(20), sigma_px=np.ones(20))
    uv, radius = predict(model, camera, truth[None], obs)
    obs = Observations(t_s=t, uv_px=uv[0], radius_px=radius[0], sigma_px=np.ones(20))
    fit_flight(model, camera, obs, truth, launch_sigma_ms=1.0, radius_rel_sigma=0.15)
