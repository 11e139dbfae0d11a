"""Event sources behind one interface: the simulator, shot files, AEDAT4 replay, a DVXplorer.

A source hands the sensor service `SourceBatch`es: events and the source's own triggers, all
on the host's wall clock in microseconds (the rig clock of every `*_us` on the wire), and a
watermark `until_us` before which every event has been delivered (so BEHI windows that end by
then can close). Each source maps its clock onto the host's:

- sim: shot i is simulated when asked (`fire`) and launched 20 ms later on the wall clock;
- dataset: the shots of a dataset (or one shot file), back to back, `shot_gap_s` apart;
- aedat4 (aedat_source.py): a recording shifted by (wall time at playback start - first
  timestamp);
- dvxplorer: a live camera (dvxplorer.py), mapped by `ClockMapper` (a running minimum of
  arrival - event time).

The replays (dataset, aedat4) run at the recorded pace on the wall clock, or with
`pace = "fast"` as fast as they can be read: the same mapping at start, then no pacing, so the
event clock runs ahead of the wall clock (docs/sources.md says what that means downstream).
"""

from __future__ import annotations

import logging
import queue
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from services.sensor.dataset.format import DatasetError, ShotRecord, open_dataset, read_shot
from services.sensor.events import EVENT_DTYPE, Events, empty_events, validate_events
from shared.config import RigConfig, SourceSettings
from shared.errors import EvcatcherError
from shared.messages import ShotTruth

log = logging.getLogger("evcatcher.sensor")

TriggerKind = Literal["hardware", "software", "sim"]
# A fired simulated shot launches this long after its events are ready, so playback is on time.
LAUNCH_LEAD_US = 20_000
# The watermark of a finished fast replay: every window may close.
END_OF_TIME_US = 2**62
# Trigger types of a recording or camera that mark the launcher's pulse.
PULSE_TYPES = ("EXTERNAL_SIGNAL_RISING_EDGE", "EXTERNAL_SIGNAL_PULSE")


class SourceError(EvcatcherError):
    """An event source cannot start or stopped: no camera, a missing or truncated file."""


def wall_us() -> int:
    """The host's wall clock in microseconds (the clock of every `*_us` on the wire)."""
    return time.time_ns() // 1000


@dataclass(frozen=True)
class ShotTrigger:
    """A shot starts at t_us (host clock); shot_id None lets the sensor number it."""

    t_us: int
    shot_id: int | None = None
    kind: TriggerKind = "hardware"


@dataclass(frozen=True)
class SourceBatch:
    """Events ((n,) EVENT_DTYPE, host clock, time sorted, none before the previous batch's
    until_us), the source's triggers among them, and the watermark: every event before
    until_us has been delivered. `ended`: a replay has nothing more to give."""

    events: Events
    until_us: int
    triggers: list[ShotTrigger] = field(default_factory=list)
    ended: bool = False


class EventSource(ABC):
    """Where the sensor's events come from; `read` is called in a loop by one thread."""

    width_px: int
    height_px: int
    # Whether the source delivers triggers of its own (trigger.kind = "source").
    has_trigger: bool = False
    name: str = "source"
    # A replay (dataset, aedat4): the sensor may hold its first read until the rig is up.
    is_replay: bool = False
    # Where a source that knows a shot's truth (sim, a simulated dataset) sends it.
    on_truth: Callable[[ShotTruth], None] | None = None

    @abstractmethod
    def read(self, timeout_s: float) -> SourceBatch:
        """The next batch, waiting at most timeout_s (less when a trigger of its own is due)."""

    @abstractmethod
    def close(self) -> None:
        """Release the device or file."""


def from_dv(raw: Any) -> Events:
    """Events (EVENT_DTYPE) from a `dv.EventStore.numpy()` array (timestamp, x, y, polarity)."""
    events = np.empty(raw.shape[0], dtype=EVENT_DTYPE)
    events["t_us"] = raw["timestamp"]
    events["x"] = raw["x"]
    events["y"] = raw["y"]
    events["p"] = raw["polarity"] != 0
    return events


def dv_message(error: BaseException) -> str:
    # dv-processing appends a C++ stack trace; its first line says what failed.
    lines = str(error).strip().splitlines()
    text = lines[0] if lines else type(error).__name__
    if "truncated" in str(error) or "End-Of-File" in str(error):
        text = f"the file is truncated or corrupt ({text})"
    return text


# The last stretch of a paced wait is spun rather than slept (see _Timeline.wait).
_SPIN_US = 300


class _Timeline:
    """Host-clock events and triggers released by a clock: the paced part of every replay."""

    def __init__(self, clock: Callable[[], int], sleep: Callable[[float], None]) -> None:
        self.clock = clock
        self.sleep = sleep
        self.events = empty_events()
        self.triggers: list[ShotTrigger] = []
        self.released = 0
        self.until_us = 0

    def load(self, events: Events, triggers: list[ShotTrigger]) -> None:
        """Queue the next stretch (host clock, after everything queued so far)."""
        self.events = np.concatenate([self.events[self.released :], events])
        self.released = 0
        self.triggers = sorted(self.triggers + triggers, key=lambda t: t.t_us)

    @property
    def last_event_us(self) -> int:
        """The latest event time queued, or -1."""
        return int(self.events["t_us"][-1]) if self.events.size else -1

    def wait(self, timeout_s: float, *, end_us: int | None = None) -> None:
        """Sleep at most timeout_s, waking for the next trigger (or end_us) on the clock."""
        now = self.clock()
        wake = now + round(timeout_s * 1e6)
        if self.triggers:
            wake = min(wake, self.triggers[0].t_us + 1)  # released once the clock passes it
        if end_us is not None:
            wake = min(wake, end_us)
        if wake <= now:
            return
        if self.sleep is not time.sleep:
            self.sleep((wake - now) / 1e6)  # an injected clock moves only when slept on
            return
        # The OS wakes a sleeper ~90 us late (timer slack, p99 ~230 us on this 2-core box):
        # sleep to just before the wake-up and spin the rest, so a window closes on time.
        # At one window per 10 ms the spin costs <= 3 % of a core.
        coarse_us = wake - now - _SPIN_US
        if coarse_us > 0:
            time.sleep(coarse_us / 1e6)
        spin_until = time.perf_counter() + _SPIN_US / 1e6
        while self.clock() < wake and time.perf_counter() < spin_until:
            pass  # the busy wait itself: sleeping here would wake late again

    def release(self, upto_us: int) -> SourceBatch:
        """Every queued event and trigger before upto_us; the watermark moves to upto_us."""
        upto_us = max(upto_us, self.until_us)
        stop = int(np.searchsorted(self.events["t_us"], upto_us, side="left"))
        events = self.events[self.released : stop]
        self.released = stop
        due = [t for t in self.triggers if t.t_us < upto_us]
        self.triggers = self.triggers[len(due) :]
        self.until_us = upto_us
        return SourceBatch(events=events, until_us=upto_us, triggers=due)


def check_size(what: str, size: tuple[int, int], config: RigConfig) -> tuple[int, int]:
    expected = (config.camera.width_px, config.camera.height_px)
    if tuple(size) != expected:
        raise SourceError(
            f"{what} is {size[0]}x{size[1]} px, the rig's camera is {expected[0]}x{expected[1]}"
            " (camera.width_px, camera.height_px)"
        )
    return expected


class SimSource(EventSource):
    """The simulated launcher and camera: `fire` draws a shot, `read` plays it on the wall clock.

    A shot plays from its first event to `play_us` after its trigger (the BEHIs a shot needs),
    then the next requested shot is simulated; each shot's truth goes to `on_truth` first.
    """

    has_trigger = True
    name = "sim"

    def __init__(
        self,
        config: RigConfig,
        *,
        play_us: int,
        on_truth: Callable[[ShotTruth], None] | None = None,
        clock: Callable[[], int] = wall_us,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        from services.sensor.sim.camera import Camera

        self.config = config
        self.width_px, self.height_px = config.camera.width_px, config.camera.height_px
        self.camera = Camera.from_settings(config.camera, rig_seed=config.seed)
        self.play_us = play_us
        self.on_truth = on_truth
        self._requests: queue.Queue[tuple[int, int]] = queue.Queue(maxsize=8)
        self._timeline = _Timeline(clock, sleep)
        self._end_us: int | None = None

    def close(self) -> None:
        self._end_us = None

    def fire(self, shot_id: int, seed: int) -> bool:
        """Queue shot (seed, shot_id); False when eight are already waiting."""
        try:
            self._requests.put_nowait((shot_id, seed))
        except queue.Full:
            return False
        return True

    def _prepare(self, shot_id: int, seed: int) -> None:
        from services.sensor.dataset.generate import simulate_shot

        record = simulate_shot(self.config, self.camera, seed=seed, index=shot_id)
        offset_us = self._timeline.clock() + LAUNCH_LEAD_US - record.t_launch_us
        events = record.events.copy()
        events["t_us"] += offset_us
        trigger_us = record.trigger_us + offset_us
        assert record.truth is not None
        if self.on_truth is not None:
            self.on_truth(
                ShotTruth(
                    shot_id=shot_id,
                    speed_mps=record.truth.speed_mps,
                    impact_x_m=float(record.truth.impact_m[0]),
                    impact_z_m=float(record.truth.impact_m[2]),
                    impact_us=record.truth.impact_t_us + offset_us,
                    trigger_us=trigger_us,
                )
            )
        self._timeline.load(events, [ShotTrigger(trigger_us, shot_id, "sim")])
        self._end_us = trigger_us + self.play_us

    def read(self, timeout_s: float) -> SourceBatch:
        timeline = self._timeline
        if self._end_us is None:
            try:
                shot_id, seed = self._requests.get(timeout=timeout_s)
            except queue.Empty:
                return timeline.release(timeline.clock())
            try:
                self._prepare(shot_id, seed)
            except EvcatcherError as error:
                log.error("shot %d could not be simulated: %s", shot_id, error)
                return timeline.release(timeline.clock())
        assert self._end_us is not None
        timeline.wait(timeout_s, end_us=self._end_us)
        now_us = timeline.clock()
        if now_us < self._end_us:
            return timeline.release(now_us)
        batch = timeline.release(self._end_us)
        # The rest of the flight is not played: the shot has its BEHIs.
        timeline.events, timeline.released, timeline.triggers = empty_events(), 0, []
        self._end_us = None
        return batch


def shot_span_us(record: ShotRecord) -> tuple[int, int]:
    """(first, end) of a shot on its own clock: its first event or trigger, and one past the
    last (the stretch a replay plays)."""
    times = [record.trigger_us]
    if record.events.size:
        times += [int(record.events["t_us"][0]), int(record.events["t_us"][-1])]
    return min(times), max(times) + 1


def place_shot(record: ShotRecord, start_us: int) -> tuple[Events, ShotTrigger, int]:
    """A shot moved so that its first time is start_us: its events ((n,) EVENT_DTYPE),
    trigger, and end (one past its last time), all on the new clock."""
    first_us, end_us = shot_span_us(record)
    offset_us = start_us - first_us
    events = record.events.copy()
    events["t_us"] += offset_us
    kind: TriggerKind = "sim" if record.source == "sim" else "hardware"
    return (
        events,
        ShotTrigger(record.trigger_us + offset_us, record.index, kind),
        end_us + offset_us,
    )


def shots_timeline(
    records: list[ShotRecord], *, gap_us: int, start_us: int | None = None
) -> tuple[Events, list[int]]:
    """Shots back to back as one recording: events ((N,) EVENT_DTYPE) and trigger times.

    Shot k starts gap_us after shot k-1 ends (shot 0 at start_us, or its own first time);
    the dataset source plays its shots with the same rule.
    """
    parts, triggers = [], []
    cursor = shot_span_us(records[0])[0] if start_us is None else start_us
    for record in records:
        events, trigger, end_us = place_shot(record, cursor)
        parts.append(events)
        triggers.append(trigger.t_us)
        cursor = end_us + gap_us
    return np.concatenate(parts), triggers


class DatasetSource(EventSource):
    """The shots of a dataset directory (or one shot file) in index order, back to back.

    The "from memory" events: each shot's events exactly as stored, moved onto the host's
    clock (shot k starts `shot_gap_s` after shot k-1 ends) with its stored trigger.
    """

    has_trigger = True
    name = "dataset"
    is_replay = True

    def __init__(
        self,
        config: RigConfig,
        *,
        on_truth: Callable[[ShotTruth], None] | None = None,
        clock: Callable[[], int] = wall_us,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        settings = config.source
        assert settings.path is not None
        path = Path(settings.path)
        if not path.exists():
            raise SourceError(f"source.path: {path} does not exist")
        try:
            if path.is_dir():
                dataset = open_dataset(path)
                self._paths = [dataset.shot_path(i) for i in range(len(dataset))]
                size = (dataset.rig.camera.width_px, dataset.rig.camera.height_px)
                check_size(f"dataset {path}", size, config)
            else:
                read_shot(path)  # a corrupt file is refused at start-up, not mid-replay
                self._paths = [path]
        except DatasetError as error:
            raise SourceError(f"source.path: {error}") from None
        if not self._paths:
            raise SourceError(f"source.path: dataset {path} holds no shots")
        self.width_px, self.height_px = config.camera.width_px, config.camera.height_px
        self.fast = settings.pace == "fast"
        self.gap_us = round(settings.shot_gap_s * 1e6)
        self.on_truth = on_truth
        self._timeline = _Timeline(clock, sleep)
        self._next = 0
        self._cursor_us: int | None = None
        self._end_us = 0

    def close(self) -> None:
        self._next = len(self._paths)

    def _load_next(self) -> None:
        path = self._paths[self._next]
        self._next += 1
        try:
            record = read_shot(path)
        except DatasetError as error:
            raise SourceError(f"source.path: {error}") from None
        try:
            validate_events(record.events, width_px=self.width_px, height_px=self.height_px)
        except ValueError as error:
            raise SourceError(f"source.path: {path}: {error}") from None
        now_us = self._timeline.clock()
        if self._cursor_us is None:
            self._cursor_us = now_us
        elif not self.fast:
            self._cursor_us = max(self._cursor_us, now_us)  # never start a shot in the past
        events, trigger, end_us = place_shot(record, self._cursor_us)
        self._timeline.load(events, [trigger])
        self._end_us = end_us
        self._cursor_us = end_us + self.gap_us
        if self.on_truth is not None and record.truth is not None:
            offset_us = trigger.t_us - record.trigger_us
            self.on_truth(
                ShotTruth(
                    shot_id=record.index,
                    speed_mps=record.truth.speed_mps,
                    impact_x_m=float(record.truth.impact_m[0]),
                    impact_z_m=float(record.truth.impact_m[2]),
                    impact_us=record.truth.impact_t_us + offset_us,
                    trigger_us=trigger.t_us,
                )
            )
        log.info("dataset: playing %s (%d events)", path.name, record.events.shape[0])

    def read(self, timeout_s: float) -> SourceBatch:
        timeline = self._timeline
        if timeline.until_us >= self._end_us:
            if self._next >= len(self._paths):
                upto = END_OF_TIME_US if self.fast else timeline.clock()
                if not self.fast:
                    timeline.wait(timeout_s)
                batch = timeline.release(max(upto, timeline.clock()))
                return SourceBatch(batch.events, batch.until_us, batch.triggers, ended=True)
            self._load_next()
        if self.fast:
            return timeline.release(self._end_us)
        # Paced: the gap before a shot passes in short waits like any other stretch.
        timeline.wait(timeout_s)
        return timeline.release(min(timeline.clock(), self._end_us))


def open_source(config: RigConfig, *, play_us: int) -> EventSource:
    """The source `config.source.kind` names; a missing file or camera raises SourceError.

    play_us: how long the simulator plays a shot after its trigger (the BEHIs a shot needs).
    """
    settings: SourceSettings = config.source
    if settings.kind == "sim":
        return SimSource(config, play_us=play_us)
    if settings.kind == "dataset":
        return DatasetSource(config)
    if settings.kind == "aedat4":
        from services.sensor.aedat_source import AedatSource

        return AedatSource(config)
    from services.sensor.dvxplorer import DvxplorerSource

    return DvxplorerSource(config)
