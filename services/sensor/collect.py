"""`evcatcher collect`: shots from a rig (or the simulator) straight into a dataset, to label later.

The collector opens the configured event source and trigger input (services/sensor/sources,
services/sensor/triggers: the same a sensor service opens, so it runs instead of the sensor
service, which would hold the camera), fires shots where the source is the simulated launcher
(or waits for the launcher's trigger on a rig), and writes each shot as it completes: the
events from `events.lead_s` before the trigger to `window_s` after it, the trigger, and the
verdict given for it (an operator's caught / missed, or none). The labels are left unset
(NaN fit, impact time -1): `evcatcher dataset autolabel` fills them.

Resumable: the manifest is rewritten after every shot, so an interrupted collection is a
dataset of the shots finished so far, and running the command again appends until it holds
the number asked for. OUT/collect.json keeps each shot's trigger, verdict and, for
simulated shots, the simulator's truth (impact point and time, speed).
"""

from __future__ import annotations

import json
import math
import sys
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from services.sensor.dataset.format import DatasetWriter, ShotRecord
from services.sensor.events import Events, empty_events
from services.sensor.sim.camera import Camera
from services.sensor.sources.base import EventSource, ShotTrigger
from services.sensor.triggers.base import TriggerInput
from shared.config import RigConfig
from shared.errors import EvcatcherError
from shared.messages import ShotTruth

REPORT_NAME = "collect.json"
# The operator's answer: a verdict, or "none" for no answer.
Answer = Literal["caught", "missed", "none"]
# A read that delivers nothing for this long while a shot is awaited ends the collection.
_STALL_S = 30.0


class CollectError(EvcatcherError):
    """Shots cannot be collected: no trigger comes, or the output is not this rig's."""


@dataclass(frozen=True)
class CollectSummary:
    """What a collect run did."""

    path: Path
    shots: int
    added: int

    def describe(self) -> str:
        """One line for the terminal."""
        return f"{self.path} holds {self.shots} shots ({self.added} collected by this run)"


@dataclass(frozen=True)
class RailTrace:
    """The carriage during one shot: t_us (R,) int64 rig clock, x_m (R,) float64."""

    t_us: npt.NDArray[np.int64]
    x_m: npt.NDArray[np.float64]


class ShotLog:
    """A dataset that shots are collected into, and its OUT/collect.json.

    Both are rewritten after every shot, so an interrupted collection keeps the shots it
    finished, and a new ShotLog on the same directory appends to them (`len` counts them).
    """

    def __init__(self, out: Path | str, *, config: RigConfig) -> None:
        self.path = Path(out)
        self.config = config
        camera = Camera.from_settings(config.camera, rig_seed=config.seed)
        self._writer = DatasetWriter(
            self.path,
            rig=config,
            camera=camera.to_dict(),
            seed=None,
            created_by="evcatcher collect",
            append=True,
        )
        self._entries = read_report(self.path)[: len(self._writer)]
        self.already = len(self._writer)

    def __len__(self) -> int:
        return len(self._writer)

    def add(
        self,
        events: Events,
        trigger: ShotTrigger,
        *,
        truth: ShotTruth | None = None,
        answer: Answer = "none",
        rail: RailTrace | None = None,
    ) -> ShotRecord:
        """Write one shot (unlabelled: `dataset autolabel` labels it) and its report line."""
        latency_us = round(self.config.launcher.trigger_latency_s * 1e6)
        record = self._writer.add(
            ShotRecord(
                index=len(self._writer),
                source="recording",
                events=events,
                t_launch_us=trigger.t_us - latency_us,
                trigger_us=trigger.t_us,
                mocap_t_us=np.zeros(0, dtype=np.int64),
                mocap_pos_m=np.zeros((0, 3)),
                mocap_valid=np.zeros(0, dtype=bool),
                fit_coeffs=np.full((3, 3), math.nan),
                impact_t_us=-1,
                impact_x_m=math.nan,
                impact_z_m=math.nan,
                rail_t_us=None if rail is None else rail.t_us,
                rail_x_m=None if rail is None else rail.x_m,
                verdict=None if answer == "none" else answer,
            )
        )
        self._writer.close()  # the manifest after every shot: an interruption keeps them
        entry: dict[str, Any] = {
            "index": record.index,
            "trigger_us": trigger.t_us,
            "events": int(events.shape[0]),
            "verdict": answer,
        }
        if rail is not None:
            entry["rail_samples"] = int(rail.t_us.shape[0])
        if truth is not None:
            entry["truth"] = {
                "impact_x_m": truth.impact_x_m,
                "impact_z_m": truth.impact_z_m,
                "impact_us": truth.impact_us,
                "speed_mps": truth.speed_mps,
            }
        self._entries.append(entry)
        (self.path / REPORT_NAME).write_text(json.dumps({"shots": self._entries}, indent=1))
        return record


def read_report(directory: Path | str) -> list[dict[str, Any]]:
    """The shots of DIRECTORY/collect.json, one entry each (none if there is no file)."""
    report = Path(directory) / REPORT_NAME
    if not report.is_file():
        return []
    try:
        shots = json.loads(report.read_text())["shots"]
    except (ValueError, KeyError, TypeError) as error:
        raise CollectError(
            f"{report} is corrupt ({error}): move it away to collect into this dataset"
        ) from None
    if not isinstance(shots, list):
        raise CollectError(f"{report} is corrupt: 'shots' is not a list")
    return shots


class ShotWindows:
    """The event chunks that triggered shots need, and those shots once their window passed.

    A shot spans `lead_us` before its trigger to `window_us` after it. `feed` keeps a batch,
    `open` adds a trigger, `due` is the oldest shot whose window the watermark has passed,
    `take` removes it with the chunks that overlap it (`events_of` cuts them, off any hot path),
    `trim` drops the chunks no open or later shot can need.
    """

    def __init__(self, *, lead_us: int, window_us: int) -> None:
        self.lead_us, self.window_us = lead_us, window_us
        self.pending: list[ShotTrigger] = []
        self._chunks: deque[Events] = deque()

    def feed(self, events: Events) -> None:
        if events.size:
            self._chunks.append(events)

    def open(self, trigger: ShotTrigger) -> None:
        self.pending.append(trigger)

    def span_us(self, trigger: ShotTrigger) -> tuple[int, int]:
        """[first, end) of the shot's events, rig-clock microseconds."""
        return trigger.t_us - self.lead_us, trigger.t_us + self.window_us

    def due(self, until_us: int) -> ShotTrigger | None:
        if self.pending and until_us >= self.span_us(self.pending[0])[1]:
            return self.pending[0]
        return None

    def take(self) -> tuple[ShotTrigger, list[Events]]:
        trigger = self.pending.pop(0)
        lo, hi = self.span_us(trigger)
        chunks = [c for c in self._chunks if int(c["t_us"][-1]) >= lo and int(c["t_us"][0]) < hi]
        return trigger, chunks

    def events_of(self, trigger: ShotTrigger, chunks: list[Events]) -> Events:
        lo, hi = self.span_us(trigger)
        events = np.concatenate(chunks) if chunks else empty_events()
        t = events["t_us"]
        out: Events = events[(t >= lo) & (t < hi)]
        return out

    def trim(self, until_us: int) -> int:
        """Drop what no open or later shot can need; the first time still kept (us)."""
        keep_from = (self.pending[0].t_us if self.pending else until_us) - self.lead_us
        while self._chunks and int(self._chunks[0]["t_us"][-1]) < keep_from:
            self._chunks.popleft()
        return keep_from


def collect_shots(
    out: Path | str,
    *,
    config: RigConfig,
    source: EventSource,
    trigger: TriggerInput,
    shots: int,
    window_s: float,
    seed: int = 0,
    verdict: Callable[[int], Answer] = lambda _: "none",
    progress: bool = True,
    stall_s: float = _STALL_S,
) -> CollectSummary:
    """Collect shots into `out` until it holds `shots` (module docstring).

    verdict(index) is asked as each shot completes, before it is written (an operator's
    answer, or "none").
    """
    if shots < 1:
        raise CollectError(f"shots must be at least 1, got {shots}")
    log = ShotLog(out, config=config)
    truths: dict[int, ShotTruth] = {}
    source.on_truth = lambda truth: truths.__setitem__(truth.shot_id, truth)
    windows = ShotWindows(
        lead_us=round(config.events.lead_s * 1e6), window_us=round(window_s * 1e6)
    )
    fired = False
    idle_s = 0.0
    bar = tqdm(
        total=shots,
        initial=log.already,
        desc="shots",
        unit="shot",
        file=sys.stderr,
        disable=not progress,
    )
    try:
        while len(log) < shots:
            if source.can_fire and not fired and not windows.pending:
                fired = source.fire(len(log), seed)
            batch = source.read(0.1)
            idle_s = 0.0 if batch.events.size or batch.triggers else idle_s + 0.1
            if idle_s > stall_s:
                raise CollectError(
                    f"no events or trigger for {stall_s:.0f} s: is the camera running and the "
                    f"trigger ({config.trigger.kind}) wired?"
                )
            windows.feed(batch.events)
            for shot_trigger in trigger.poll(batch):
                windows.open(shot_trigger)
            while len(log) < shots and windows.due(batch.until_us) is not None:
                shot_trigger, chunks = windows.take()
                truth = (
                    None if shot_trigger.shot_id is None else truths.pop(shot_trigger.shot_id, None)
                )
                events = windows.events_of(shot_trigger, chunks)
                log.add(events, shot_trigger, truth=truth, answer=verdict(len(log)))
                fired = False
                bar.update(1)
            windows.trim(batch.until_us)
    finally:
        bar.close()
    return CollectSummary(path=log.path, shots=len(log), added=len(log) - log.already)
