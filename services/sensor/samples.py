"""Shot datasets -> sample sets: the network inputs of each shot and their labels.

BEHIs go through the same `BehiPipeline` as the live sensor, so a model is trained on
exactly what it is served. Per shot, one input per BEHI period after the trigger, up to
`count` of them, stopping before the window that would end after the (fitted) impact.

`negative_sampleset` makes the other half of what a model must see: windows after a trigger
with no incoming ball (services/sensor/sim/negatives.py), `count` BEHIs each, marked not
present. Window i of a seed draws from (seed, i) alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from services.sensor.dataset.format import (
    Dataset,
    DatasetError,
    ShotRecord,
    labels_at,
    open_dataset,
)
from services.sensor.dataset.recordings import fit_recording
from services.sensor.events import Events
from services.sensor.framestack import frame_stack
from services.sensor.pipeline import BehiPipeline
from services.sensor.sim.camera import Camera
from services.sensor.sim.negatives import NEGATIVE_KINDS, NegativeError, simulate_negative
from services.sensor.sim.ranges import shot_sensor
from services.sensor.volume import event_volume
from shared.config import BehiSettings, RigConfig
from shared.sampleset import SampleSet

Representation = Literal["behi", "behi_sliding", "volume", "frames"]
REPRESENTATIONS: tuple[Representation, ...] = ("behi", "behi_sliding", "volume", "frames")
# Negative window k is triggered at FIRST_WINDOW_US + k * WINDOW_SPACING_US on the rig clock.
FIRST_WINDOW_US = 1_000_000
WINDOW_SPACING_US = 10_000_000

if TYPE_CHECKING:
    from services.sensor.sim.negatives import NegativeKind


def _behi_settings(config: RigConfig, representation: Representation, size_px: int) -> BehiSettings:
    window = "sliding" if representation == "behi_sliding" else "since_trigger"
    return config.behi.model_copy(update={"window": window, "input_size_px": size_px})


def shot_inputs(
    record: ShotRecord,
    *,
    config: RigConfig,
    representation: Representation,
    size_px: int,
    count: int,
) -> tuple[npt.NDArray[np.generic], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """One shot's inputs: (K, C, S, S), their times t_us (K,) (last event) and elapsed_s (K,).

    K <= count: windows ending after the fitted impact are left out.
    """
    camera = config.camera
    settings = _behi_settings(config, representation, size_px)
    period_us = round(settings.period_s * 1e6)
    n = int(min(count, max(0, (record.impact_t_us - record.trigger_us) // period_us)))
    pipeline = BehiPipeline(
        settings, width_px=camera.width_px, height_px=camera.height_px, max_count=n
    )
    pipeline.trigger(record.index, record.trigger_us, record.events)
    pipeline.feed(record.events[record.events["t_us"] >= record.trigger_us])
    frames = pipeline.advance(record.trigger_us + n * period_us)
    t_us = np.array([f.t_us for f in frames], dtype=np.int64)
    elapsed_s = np.array([f.elapsed_s for f in frames], dtype=np.float64)
    if representation in ("behi", "behi_sliding"):
        inputs: npt.NDArray[np.generic] = (
            np.stack([f.images for f in frames])
            if frames
            else np.zeros((0, settings.channels, size_px, size_px), np.uint8)
        )
        return inputs, t_us, elapsed_s
    if representation == "volume":
        volumes = []
        for f in frames:
            window = record.events[
                (record.events["t_us"] >= f.start_us) & (record.events["t_us"] < f.end_us)
            ]
            volumes.append(
                event_volume(
                    window, width_px=camera.width_px, height_px=camera.height_px, size_px=size_px
                )
            )
        stacked = (
            np.stack(volumes).astype(np.float16)
            if volumes
            else np.zeros((0, 20, size_px, size_px), np.float16)
        )
        return stacked, t_us, elapsed_s
    if record.frames is None or record.frames_t_us is None:
        raise DatasetError(f"shot {record.index} has no grayscale frames (generate with --frames)")
    stacks = [
        frame_stack(record.frames, record.frames_t_us, f.end_us, size_px=size_px) for f in frames
    ]
    frame_inputs = np.stack(stacks) if stacks else np.zeros((0, 8, size_px, size_px), np.uint8)
    return frame_inputs, t_us, elapsed_s


def _window_inputs(
    events: Events, *, settings: BehiSettings, config: RigConfig, trigger_us: int, count: int
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """The `count` BEHIs (count, C, S, S) after trigger_us, their t_us and elapsed_s (count,)."""
    camera = config.camera
    period_us = round(settings.period_s * 1e6)
    pipeline = BehiPipeline(
        settings, width_px=camera.width_px, height_px=camera.height_px, max_count=count
    )
    pipeline.trigger(0, trigger_us, events)
    pipeline.feed(events[events["t_us"] >= trigger_us])
    frames = pipeline.advance(trigger_us + count * period_us)
    return (
        np.stack([f.images for f in frames]),
        np.array([f.t_us for f in frames], dtype=np.int64),
        np.array([f.elapsed_s for f in frames], dtype=np.float64),
    )


def negative_sampleset(
    kinds: Sequence[NegativeKind],
    *,
    windows: int,
    seed: int,
    config: RigConfig,
    representation: Representation = "behi",
    size_px: int | None = None,
    count: int = 30,
    progress: bool = True,
) -> SampleSet:
    """`windows` negative windows of each kind (in turn), `count` BEHIs each, not present.

    Window k draws its sensor from [sensor_ranges] when they are on (as shot k would).
    Labels are 0 (x, TTC, impact) and speeds NaN; meta `shot_kinds` names each window's kind.
    """

    if representation not in ("behi", "behi_sliding"):
        raise NegativeError(f"negative windows are made as BEHIs, not {representation!r}")
    unknown = [kind for kind in kinds if kind not in NEGATIVE_KINDS]
    if unknown or not kinds:
        raise NegativeError(f"negative kinds must be some of {NEGATIVE_KINDS}, got {list(kinds)}")
    if windows < 1 or count < 1:
        raise NegativeError(f"need at least one window and one BEHI, got {windows} and {count}")
    size = size_px if size_px is not None else config.behi.input_size_px
    settings = _behi_settings(config, representation, size)
    camera = Camera.from_settings(config.camera, rig_seed=config.seed)
    duration_s = (count + 1) * settings.period_s
    order = [kind for _ in range(windows) for kind in kinds]
    made = _NegativeWindows(settings, config=config, count=count, representation=representation)
    for k, kind in enumerate(tqdm(order, desc="negative windows", disable=not progress)):
        rng = np.random.default_rng(np.random.SeedSequence([seed, k]))
        trigger_us = FIRST_WINDOW_US + k * WINDOW_SPACING_US
        # With [sensor_ranges] on, each window draws its sensor and true camera as a shot
        # does: a negative must not be told apart by its sensor.
        drawn = shot_sensor(config, camera, seed=seed, index=k)
        events = simulate_negative(
            kind,
            camera=camera if drawn is None else drawn.camera,
            events=config.events if drawn is None else drawn.events,
            ball=config.ball,
            rng=rng,
            trigger_us=trigger_us,
            duration_s=duration_s,
            scene_seed=config.seed,
            region_px=settings.crop_px,
        )
        made.add(kind, events, trigger_us)
    return made.sampleset(dataset=f"negatives seed {seed}")


def recording_negative_sampleset(
    paths: Sequence[Path | str],
    *,
    config: RigConfig,
    count: int = 30,
    step_s: float = 0.02,
    progress: bool = True,
) -> SampleSet:
    """Negative windows from real recordings of another camera, fitted into the rig's camera
    (`fit_recording`: reframe, calibration): a trigger every `step_s` from each recording's
    first event while a window of `count` BEHIs still starts inside it, not present.

    For judging refusal on events no simulator made (a real sensor's blobs, streaks and
    noise), not for training on. Each window's kind is "recording:<file name>".
    """
    if not paths:
        raise NegativeError("name at least one recording")
    if count < 1 or not step_s > 0:
        raise NegativeError(f"need at least one BEHI and a step > 0, got {count} and {step_s}")
    settings = _behi_settings(config, "behi", config.behi.input_size_px)
    step_us = round(step_s * 1e6)
    made = _NegativeWindows(settings, config=config, count=count, representation="behi")
    for path in tqdm(paths, desc="recordings", disable=not progress):
        events = fit_recording(path, rig=config).events
        if events.shape[0] == 0:
            raise NegativeError(f"{path}: no events fall inside the rig's camera")
        first_us, last_us = int(events["t_us"][0]), int(events["t_us"][-1])
        for trigger_us in range(first_us, last_us + 1, step_us):
            made.add(f"recording:{Path(path).name}", events, trigger_us)
    return made.sampleset(dataset="recordings " + ", ".join(Path(p).name for p in paths))


class _NegativeWindows:
    """Negative windows collected one by one into one sample set: labels 0, speeds NaN,
    nothing present, meta `shot_kinds` naming each window's kind."""

    def __init__(
        self,
        settings: BehiSettings,
        *,
        config: RigConfig,
        count: int,
        representation: Representation,
    ) -> None:
        self.settings, self.config = settings, config
        self.count, self.representation = count, representation
        self.inputs: list[npt.NDArray[np.uint8]] = []
        self.t_s: list[npt.NDArray[np.generic]] = []
        self.elapsed_s: list[npt.NDArray[np.float64]] = []
        self.shot: list[npt.NDArray[np.int32]] = []
        self.kinds: list[str] = []

    def add(self, kind: str, events: Events, trigger_us: int) -> None:
        """The `count` BEHIs after trigger_us of `events` as the next window, of `kind`."""
        images, t_us, elapsed_s = _window_inputs(
            events,
            settings=self.settings,
            config=self.config,
            trigger_us=trigger_us,
            count=self.count,
        )
        self.inputs.append(images)
        self.t_s.append((t_us - trigger_us) * 1e-6)
        self.elapsed_s.append(elapsed_s)
        self.shot.append(np.full(t_us.shape, len(self.kinds), np.int32))
        self.kinds.append(kind)

    def sampleset(self, *, dataset: str) -> SampleSet:
        n = sum(part.shape[0] for part in self.inputs)
        shots = len(self.kinds)
        return SampleSet(
            inputs=np.concatenate(self.inputs),
            t_s=np.concatenate(self.t_s),
            elapsed_s=np.concatenate(self.elapsed_s),
            x_m=np.zeros(n),
            ttc_s=np.zeros(n),
            shot=np.concatenate(self.shot),
            impact_x_m=np.zeros(shots),
            impact_t_s=np.zeros(shots),
            speed_mps=np.full(shots, np.nan),
            present=np.zeros(n, dtype=bool),
            meta={
                "representation": self.representation,
                "scene": self.config.events.scene,
                "input_size_px": self.settings.input_size_px,
                "count": self.count,
                "dataset": dataset,
                "shot_kinds": list(self.kinds),
                "behi": self.settings.model_dump(),
            },
        )


def build_sampleset(
    dataset: Dataset | Path | str,
    *,
    config: RigConfig | None = None,
    representation: Representation = "behi",
    size_px: int | None = None,
    count: int = 30,
    shots: list[int] | None = None,
    progress: bool = True,
) -> SampleSet:
    """Inputs and labels of every (or the chosen) shot of a dataset, as one SampleSet."""
    if representation not in REPRESENTATIONS:
        raise DatasetError(
            f"unknown representation {representation!r}; expected one of {REPRESENTATIONS}"
        )
    data = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    rig = config if config is not None else data.rig
    size = size_px if size_px is not None else rig.behi.input_size_px
    indices = list(range(len(data))) if shots is None else shots
    # Inputs go straight into one array sized for `count` per shot: np.empty leaves the pages
    # no shot fills untouched, so the peak is the inputs once (an event volume set is
    # gigabytes), not the per-shot pieces plus their concatenation.
    inputs_all: npt.NDArray[np.generic] | None = None
    filled = 0
    parts: list[tuple[npt.NDArray[np.generic], ...]] = []
    impact_x, impact_t, speeds = [], [], []
    for k, index in enumerate(
        tqdm(indices, desc=f"{representation} inputs", disable=not progress, unit="shot")
    ):
        record = data.shot(index)
        inputs, t_us, elapsed_s = shot_inputs(
            record, config=rig, representation=representation, size_px=size, count=count
        )
        if inputs_all is None:
            inputs_all = np.empty((len(indices) * count, *inputs.shape[1:]), inputs.dtype)
        inputs_all[filled : filled + inputs.shape[0]] = inputs
        filled += inputs.shape[0]
        x_m, ttc_s = labels_at(record, t_us)
        t_s = (t_us - record.trigger_us).astype(np.float64) * 1e-6
        parts.append((t_s, elapsed_s, x_m, ttc_s, np.full(t_us.shape, k, np.int32)))
        impact_x.append(record.impact_x_m)
        impact_t.append((record.impact_t_us - record.trigger_us) * 1e-6)
        speeds.append(float("nan") if record.truth is None else record.truth.speed_mps)
    columns = list(zip(*parts, strict=True)) if parts else [[] for _ in range(5)]
    return SampleSet(
        inputs=inputs_all[:filled]
        if inputs_all is not None
        else np.zeros((0, 1, size, size), np.uint8),
        t_s=np.concatenate(columns[0]),
        elapsed_s=np.concatenate(columns[1]),
        x_m=np.concatenate(columns[2]),
        ttc_s=np.concatenate(columns[3]),
        shot=np.concatenate(columns[4]),
        impact_x_m=np.asarray(impact_x, dtype=np.float64),
        impact_t_s=np.asarray(impact_t, dtype=np.float64),
        speed_mps=np.asarray(speeds, dtype=np.float64),
        meta={
            "representation": representation,
            "scene": rig.events.scene,
            "input_size_px": size,
            "count": count,
            "dataset": str(data.path),
            "shots": indices,
            "behi": _behi_settings(rig, representation, size).model_dump(),
        },
    )
