"""The sensor process: events in, a trigger and a BEHI every period out.

Events come from the configured source (`[source]`, services/sensor/sources/) and shots
start at the configured trigger (`[trigger]`, services/sensor/triggers/), all on the host's
wall clock. A trigger opens a shot on the BEHI pipeline at its time (events since then are
kept, so a trigger that is known a little late loses nothing); each BEHI is published as soon
as the source's watermark passes the end of its window.

With the simulated source it is also the launcher: a `FireShot` request draws shot
(seed, shot_id) exactly as `evcatcher dataset generate` would, simulates its events ahead of
time, then plays them on the wall clock as a camera would deliver them: the trigger pulse at
its time, and each BEHI as soon as its window has closed.

With `[record]` set, every shot is also written into a dataset as it completes, with the
rail's state and the judge's verdict (services/sensor/recorder.py). With `[track]` enabled,
the ball's flight is fitted to the shot's events in a process of its own and published
after each BEHI (services/sensor/flighttrack.py).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import numpy as np
import zenoh

from services.sensor.events import Events, empty_events
from services.sensor.flighttrack import TrackStage
from services.sensor.pipeline import BehiFrame, BehiPipeline
from services.sensor.recorder import ShotRecorder
from services.sensor.sim.camera import Camera
from services.sensor.sources.base import EventSource, ShotTrigger, SourceBatch, SourceError
from services.sensor.sources.registry import open_source
from services.sensor.triggers.base import TriggerInput
from services.sensor.triggers.registry import open_trigger
from shared import topology
from shared.cli import service_arguments
from shared.config import ReplaySettings, RigConfig, behis_per_shot, settings_as
from shared.messages import FireShot, ShotStart, ShotTruth, Stamps
from shared.runtime import ServiceRuntime, Serving, run_servings
from shared.session import now_ns, wait_for_liveliness

log = logging.getLogger("evcatcher.sensor")

# Events are kept this long, for a trigger that is known after the events it starts at (the
# activity trigger fires a few ms after its time, a GPIO edge may lag the camera's batches),
# and for the noise gate's look back before a trigger (behi.noise_gate_s, at most this long).
_HISTORY_US = 200_000
# How long a read may wait while no shot is open; with one open, until its next window ends.
_IDLE_WAIT_S = 0.01
_MAX_WAIT_S = 0.002


def play_span_us(config: RigConfig) -> int:
    """How long after its trigger the simulator plays a shot: its BEHIs' span, or the
    recorder's window (`[record]`) if that is longer."""
    span_us = behis_per_shot(config.estimate.mode, config.behi) * round(config.behi.period_s * 1e6)
    if config.record.dir is not None:
        span_us = max(span_us, round(config.record.window_s * 1e6))
    return span_us


class SensorService:
    """Reads the source, opens shots at the trigger's times, streams their BEHIs."""

    def __init__(
        self,
        runtime: ServiceRuntime,
        *,
        source: EventSource | None = None,
        trigger: TriggerInput | None = None,
    ) -> None:
        self.runtime = runtime
        config = runtime.config
        self.pipeline = BehiPipeline(
            config.behi,
            width_px=config.camera.width_px,
            height_px=config.camera.height_px,
            max_count=behis_per_shot(config.estimate.mode, config.behi),
        )
        self._behi_pub = runtime.publisher(topology.BEHI)
        self._start_pub = runtime.publisher(topology.SHOT_START)
        self._truth_pub = runtime.publisher(topology.TRUTH)
        self.source = source or open_source(config, play_us=play_span_us(config))
        self.source.on_truth = self._on_truth
        self.trigger = trigger or open_trigger(config, self.source)
        # `[record]`: every shot written into a dataset with the rail's state and the verdict.
        self.recorder = ShotRecorder(config, config.record) if config.record.dir else None
        if self.recorder is not None:
            runtime.subscribe(topology.RAIL_STATE, self.recorder.on_rail_state)
            runtime.subscribe(topology.RESULT, self.recorder.on_result)
        self.track: TrackStage | None = None
        if config.track.enabled:
            camera = Camera.from_settings(config.camera, rig_seed=config.seed)
            self.track = TrackStage(config, camera, runtime.publisher(topology.TRACK).put)
        self.error: SourceError | None = None
        self._history: deque[Events] = deque()
        self._next_shot_id = 0
        self._ended = False
        if self.source.can_fire:
            runtime.subscribe(topology.FIRE, self.on_fire)
        self._thread = threading.Thread(target=self._run, name="sensor", daemon=True)
        self._thread.start()

    def on_fire(self, request: FireShot) -> None:
        if not self.source.fire(request.shot_id, request.seed):
            self.runtime.count("dropped", self.runtime.keys.fire)
            log.warning("shot %d: the launcher is busy, request dropped", request.shot_id)

    def _on_truth(self, truth: ShotTruth) -> None:
        if self.recorder is not None:
            self.recorder.on_truth(truth)
        self._truth_pub.put(truth)

    def _publish(self, frame: BehiFrame) -> None:
        stamps = Stamps(event_ns=max(frame.end_us, 0) * 1000, behi_ns=now_ns())
        self._behi_pub.put(frame.message(stamps))
        self.runtime.record_latency("event->behi", (stamps.behi_ns - stamps.event_ns) / 1e6)
        if self.track is not None:
            self.track.behi(frame.shot_id, frame.end_us)

    def _advance(self, until_us: int) -> None:
        for frame in self.pipeline.advance(until_us):
            self._publish(frame)

    def _remember(self, events: Events, until_us: int) -> None:
        if events.size:
            self._history.append(events)
        while self._history and int(self._history[0]["t_us"][-1]) < until_us - _HISTORY_US:
            self._history.popleft()

    def _open_shot(self, trigger: ShotTrigger, until_us: int) -> None:
        """Open a shot at the trigger's time and feed it the kept events since then."""
        self._advance(min(trigger.t_us, until_us))  # the previous shot's windows before it
        shot_id = self._next_shot_id if trigger.shot_id is None else trigger.shot_id
        self._next_shot_id = shot_id + 1
        # The kept events around the trigger: the noise gate (behi.noise_filter_min_hz) reads
        # those before it, the track the hot pixels there.
        kept: Events | None = None
        if self.track is not None or self.pipeline.gated:
            kept = np.concatenate(self._history) if self._history else empty_events()
        self.pipeline.trigger(shot_id, trigger.t_us, kept)
        if self.pipeline.activity_hz is not None:
            log.info(
                "shot %d: background activity %.3f Hz per pixel before the trigger, noise "
                "filter %s",
                shot_id,
                self.pipeline.activity_hz,
                "on" if self.pipeline.filtering else "off",
            )
        self._start_pub.put(
            ShotStart(
                shot_id=shot_id, trigger_us=trigger.t_us, source=trigger.kind, wall_ns=now_ns()
            )
        )
        if self.recorder is not None:
            self.recorder.on_trigger(trigger, shot_id)
        if self.track is not None and kept is not None:
            self.track.trigger(shot_id, trigger.t_us, kept)
        for events in self._history:
            if int(events["t_us"][-1]) >= trigger.t_us:
                first = int(np.searchsorted(events["t_us"], trigger.t_us, side="left"))
                self.pipeline.feed(events[first:])

    def _wait_s(self) -> float:
        next_us = self.pipeline.next_end_us()
        if next_us is None:
            return _IDLE_WAIT_S
        return min(max((next_us - now_ns() // 1000) / 1e6, 0.0), _MAX_WAIT_S)

    def step(self) -> SourceBatch:
        """Read one batch from the source and act on it (the loop's body)."""
        batch = self.source.read(self._wait_s())
        self._remember(batch.events, batch.until_us)
        triggers = self.trigger.poll(batch)
        for trigger in triggers:
            self._open_shot(trigger, batch.until_us)
        if not triggers and self.pipeline.open:
            self.pipeline.feed(batch.events)
            if self.track is not None:
                self.track.feed(batch.events)
        self._advance(batch.until_us)
        if self.recorder is not None:
            self.recorder.on_events(batch.events, batch.until_us)
        if batch.ended and not self._ended:
            self._ended = True
            log.info("%s: the replay has ended", self.source.name)
        return batch

    def _wait_for_rig(self) -> None:
        """Hold a replay until the services named in source.replay_after are alive."""
        settings = settings_as(self.runtime.config.source, ReplaySettings, table="source")
        keys = self.runtime.keys
        deadline = time.monotonic() + settings.replay_wait_s
        for name in settings.replay_after:
            alive = wait_for_liveliness(
                self.runtime.session,
                f"{keys.root}/alive/{name}/*",
                timeout_s=max(0.0, deadline - time.monotonic()),
                give_up=self.runtime.stop_event.is_set,
            )
            if not alive and not self.runtime.stop_event.is_set():
                log.warning(
                    "%s is not up after %.0f s: replaying anyway", name, settings.replay_wait_s
                )
        log.info("%s: replay starts", self.source.name)

    def _run(self) -> None:
        if self.source.is_replay:
            self._wait_for_rig()
        while not self.runtime.stop_event.is_set():
            try:
                self.step()
            except SourceError as error:
                # A camera unplugged, a recording unreadable half-way: the service stops.
                self.error = error
                self.runtime.stop_event.set()
            except Exception:
                if self.runtime.stop_event.is_set():
                    return  # the session closed under a shot being played: shutting down
                log.exception("the sensor loop failed on a batch")

    def close(self) -> None:
        self._thread.join(timeout=2.0)
        if self.track is not None:
            self.track.close()
        if self.recorder is not None:
            self.recorder.close()
        self.trigger.close()
        self.source.close()


def serving(
    config: RigConfig,
    host: str,
    *,
    session: zenoh.Session | None = None,
    stop_event: threading.Event | None = None,
) -> Serving:
    """The sensor service with its source and trigger open and its loop running, ready to
    serve (`session`, `stop_event`: shared with the other services of its process,
    services/together.py). Its close raises what stopped the loop, if anything did."""
    # The source and trigger first: no camera, a missing or truncated recording is refused
    # before the process joins the rig.
    source = open_source(config, play_us=play_span_us(config))
    trigger = open_trigger(config, source)
    runtime = ServiceRuntime(
        config, service="sensor", host=host, session=session, stop_event=stop_event
    )
    service = SensorService(runtime, source=source, trigger=trigger)

    def close() -> None:
        service.close()
        if service.error is not None:
            raise service.error

    return Serving(runtime, tick_s=0.05, close=close)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the sensor process."""

    args, config = service_arguments("sensor", argv)
    run_servings([serving(config, args.host)])
    return 0


if __name__ == "__main__":
    import sys

    from shared.cli import run_main

    sys.exit(run_main(main, service="sensor"))
