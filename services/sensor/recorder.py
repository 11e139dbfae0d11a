"""`[record]`: the sensor service writes every shot it streams into a dataset, as it completes.

`evcatcher collect` holds the camera itself, so it cannot see what the stack did with a shot.
The recorder runs inside the sensor service instead, beside the BEHI pipeline: it keeps the
events from `events.lead_s` before each trigger to `record.window_s` after it, the carriage's
position as actuate reports it (`RailState`) over the same span, and the judge's verdict
(`ShotResult`, from a simulated rail; a shot whose truth came with it waits up to
`record.verdict_wait_s` past its window for one; the simulator plays each shot for the
window, not only for its BEHIs). Each completed shot goes to a writer thread,
so the sensor's loop only hands over references to the event chunks it already holds; the
thread writes it through `ShotLog` (services/sensor/collect.py): the same unlabelled shot and
`collect.json` line as `evcatcher collect`, with the rail and the verdict, resumable.

Threads: `on_events` and `on_trigger` are called by the sensor's loop; `on_rail_state`,
`on_result` and `on_truth` by zenoh's (they take the lock); the writer thread writes.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

from services.sensor.collect import Answer, RailTrace, ShotLog, ShotWindows
from services.sensor.events import Events
from services.sensor.sources.base import ShotTrigger
from shared.config import RecordSettings, RigConfig
from shared.messages import RailState, ShotResult, ShotTruth

log = logging.getLogger("evcatcher.sensor.record")

# Shots completed but not yet written; beyond this the oldest is written late, not dropped
# (put blocks the sensor's loop only when the disk falls this far behind).
_QUEUE_SHOTS = 8


@dataclass(frozen=True)
class _Shot:
    """A completed shot, as the writer thread receives it."""

    trigger: ShotTrigger
    chunks: list[Events]
    truth: ShotTruth | None
    result: ShotResult | None
    rail: list[RailState]


class ShotRecorder:
    """Collects the shots the sensor service streams into `settings.dir` (module docstring)."""

    def __init__(self, config: RigConfig, settings: RecordSettings) -> None:
        if settings.dir is None:
            raise ValueError("record.dir is not set")
        self.settings = settings
        self._log = ShotLog(settings.dir, config=config)
        self._windows = ShotWindows(
            lead_us=round(config.events.lead_s * 1e6), window_us=round(settings.window_s * 1e6)
        )
        self._wait_us = round(settings.verdict_wait_s * 1e6)
        self._lock = threading.Lock()
        self._rail: deque[RailState] = deque()
        self._results: dict[int, ShotResult] = {}
        self._truths: dict[int, ShotTruth] = {}
        self._queued = len(self._log)
        self._queue: queue.Queue[_Shot | None] = queue.Queue(maxsize=_QUEUE_SHOTS)
        self.written = 0
        self._thread = threading.Thread(target=self._write_loop, name="record", daemon=True)
        self._thread.start()
        log.info("recording shots into %s (%d there already)", settings.dir, len(self._log))

    @property
    def full(self) -> bool:
        """The dataset holds (or will, once written) `record.shots` shots."""
        return self.settings.shots is not None and self._queued >= self.settings.shots

    # Zenoh's threads.
    def on_rail_state(self, state: RailState) -> None:
        with self._lock:
            self._rail.append(state)

    def on_result(self, result: ShotResult) -> None:
        with self._lock:
            self._results[result.shot_id] = result

    def on_truth(self, truth: ShotTruth) -> None:
        with self._lock:
            self._truths[truth.shot_id] = truth

    # The sensor's loop.
    def on_trigger(self, trigger: ShotTrigger, shot_id: int) -> None:
        """A shot opened at trigger.t_us with the sensor's number shot_id."""
        if not self.full:
            self._windows.open(ShotTrigger(t_us=trigger.t_us, shot_id=shot_id, kind=trigger.kind))

    def on_events(self, events: Events, until_us: int) -> None:
        """A batch of the source (every event before until_us delivered): keep, complete."""
        self._windows.feed(events)
        while (shot := self._windows.due(until_us)) is not None:
            assert shot.shot_id is not None
            with self._lock:
                judged = shot.shot_id in self._truths
                verdict_in = shot.shot_id in self._results
            end_us = self._windows.span_us(shot)[1]
            if judged and not verdict_in and until_us < end_us + self._wait_us:
                break  # the judge's verdict may still come
            self._complete()
        self._trim(until_us)

    def _complete(self) -> None:
        """Hand the oldest open shot to the writer thread."""
        shot, chunks = self._windows.take()
        assert shot.shot_id is not None
        lo, hi = self._windows.span_us(shot)
        with self._lock:
            truth = self._truths.pop(shot.shot_id, None)
            result = self._results.pop(shot.shot_id, None)
            rail = [s for s in self._rail if lo <= s.t_us < hi]
        self._queued += 1
        self._queue.put(_Shot(shot, chunks, truth, result, rail))

    def _trim(self, until_us: int) -> None:
        """Drop the events and rail states no pending or later shot can need."""
        keep_from = self._windows.trim(until_us)
        with self._lock:
            while self._rail and self._rail[0].t_us < keep_from:
                self._rail.popleft()
            # A truth comes before its trigger, a verdict after it: keep the truths of the last
            # 10 s, and only the verdicts of open shots (no other shot will want one).
            for i in [i for i, t in self._truths.items() if t.trigger_us < keep_from - 10**7]:
                del self._truths[i]
            open_ids = {shot.shot_id for shot in self._windows.pending}
            for i in [i for i in self._results if i not in open_ids]:
                del self._results[i]

    def close(self) -> None:
        """Write every shot, those still open with the events they have, and stop the writer.

        Called once the sensor's loop has stopped: a shot whose window had not passed (the
        stack stopped right after its last shot) keeps what the source delivered of it.
        """
        while self._windows.pending:
            shot = self._windows.pending[0]
            log.info("shot %s: recorded with its window cut short at the stop", shot.shot_id)
            self._complete()
        self._queue.put(None)
        self._thread.join(timeout=30.0)

    # The writer thread.
    def _write_loop(self) -> None:
        while True:
            shot = self._queue.get()
            if shot is None:
                return
            try:
                self._write(shot)
            except Exception:
                log.exception("shot %s: could not be recorded", shot.trigger.shot_id)

    def _write(self, shot: _Shot) -> None:
        events = self._windows.events_of(shot.trigger, shot.chunks)
        rail = RailTrace(
            t_us=np.array([s.t_us for s in shot.rail], dtype=np.int64),
            x_m=np.array([s.x_m for s in shot.rail], dtype=np.float64),
        )
        answer: Answer = "none"
        if shot.result is not None:
            answer = "caught" if shot.result.caught else "missed"
        record = self._log.add(events, shot.trigger, truth=shot.truth, answer=answer, rail=rail)
        self.written += 1
        log.info(
            "shot %d recorded as %s/%05d: %d events, %d rail states, %s",
            shot.trigger.shot_id,
            self.settings.dir,
            record.index,
            events.shape[0],
            rail.t_us.shape[0],
            answer,
        )
