"""Where the sensor service's events and shot starts come from."""

from __future__ import annotations

import re
from typing import Literal

from pydantic import Field, field_validator, model_validator

from shared.config.base import KindRegistry, Settings, TaggedSettings

DvxplorerReadoutFps = Literal[
    "CONSTANT_100",
    "CONSTANT_200",
    "CONSTANT_500",
    "CONSTANT_1000",
    "CONSTANT_LOSSY_2000",
    "CONSTANT_LOSSY_5000",
    "CONSTANT_LOSSY_10000",
    "VARIABLE_2000",
    "VARIABLE_5000",
    "VARIABLE_10000",
    "VARIABLE_15000",
]


class SourceSettings(TaggedSettings):
    """Where the sensor's events come from (services/sensor/sources/, docs/sources.md).

    `[source]` is one table of the kind `kind` names; each kind's class below holds its own
    settings and is registered in SOURCE_SETTINGS (a new camera: its class and one
    register line, beside its driver in services/sensor/sources/). Every source delivers events on
    the host's wall clock in microseconds (the rig clock of every `*_us` field); a source
    with its own clock maps it.
    """

    # sim: the simulated launcher and camera (FireShot requests); dataset: the shots of an
    # `evcatcher dataset` directory or one shot file, back to back; aedat4: a DV recording;
    # dvxplorer: a live camera through dv-processing; file: a recording in another camera's
    # format (docs/sources.md).
    kind: str = "sim"


SOURCE_SETTINGS: KindRegistry[SourceSettings] = KindRegistry(
    SourceSettings, table="source", tag="kind", default="sim", members="source kinds"
)


@SOURCE_SETTINGS.register
class SimSourceSettings(SourceSettings):
    """The simulated launcher and camera: shots come from [launcher], [camera] and [events]."""

    kind: Literal["sim"] = "sim"


class ReplaySettings(SourceSettings):
    """What every replay of a file shares: the file, the pace and when the replay starts."""

    # The dataset directory, shot file or recording.
    path: str = Field(min_length=1)
    # recorded: replay on the wall clock at the recorded pace; fast: as fast as the sensor
    # can read (event times then run ahead of the wall clock, see docs/sources.md).
    pace: Literal["recorded", "fast"] = "recorded"
    # The replay starts once a liveliness token of each of these is up
    # (`evcatcher/<rig>/alive/<name>/*`, e.g. ["infer", "estimate"]), so no shot is played to
    # a service still loading; after replay_wait_s it starts anyway, with a warning.
    replay_after: tuple[str, ...] = ()
    replay_wait_s: float = Field(60.0, ge=0, le=3600.0)

    @field_validator("replay_after")
    @classmethod
    def _names(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for name in value:
            if not re.match(r"^[A-Za-z0-9_-]+$", name):
                raise ValueError(f"replay_after: {name!r} must be letters, digits, '-' or '_'")
        return value


@SOURCE_SETTINGS.register
class DatasetSourceSettings(ReplaySettings):
    """The shots of an `evcatcher dataset` directory or one shot file, back to back."""

    kind: Literal["dataset"] = "dataset"
    # The pause between one shot's last event and the next shot's first.
    shot_gap_s: float = Field(0.5, ge=0, le=60.0)


@SOURCE_SETTINGS.register
class Aedat4SourceSettings(ReplaySettings):
    """A DV (AEDAT4) recording of the rig's own camera size."""

    kind: Literal["aedat4"] = "aedat4"


class RecordingFitSettings(Settings):
    """How a recording of another camera is fitted into [camera] (services/sensor/reframe.py).

    The file source's settings, and what `evcatcher dataset convert` / `import` fit by.
    """

    # A recording whose sensor size is not [camera]'s is fitted into it, not refused.
    # "centre": one recorded pixel per rig pixel, centres aligned, the rest cropped or padded;
    # "scale": the whole view scaled to fit. The calibration of the fitted events follows.
    reframe: Literal["centre", "scale"] = "centre"
    # The recording's sensor size (width, height) where its file does not state it (a `.raw`
    # without a geometry line); None: the size the file states, else the sensor a Prophesee
    # file's plugin name names, else the events' extent.
    recorded_size_px: tuple[int, int] | None = None
    # The recording camera's intrinsics at its own size, for the fitted calibration; None:
    # the rig's focal length and the recorded sensor's centre.
    recorded_focal_px: float | None = Field(None, gt=0)
    recorded_principal_px: tuple[float, float] | None = None

    @field_validator("recorded_size_px")
    @classmethod
    def _size(cls, size: tuple[int, int] | None) -> tuple[int, int] | None:
        if size is not None and not (1 <= size[0] <= 65535 and 1 <= size[1] <= 65535):
            raise ValueError(f"recorded_size_px {size} must be two sizes in 1 .. 65535 px")
        return size


@SOURCE_SETTINGS.register
class FileSourceSettings(ReplaySettings, RecordingFitSettings):
    """A recording in another camera's format (Prophesee EVT 2.0 / 3.0 `.raw`, `.dat`, Event
    Stream `.es`, AEDAT4, HDF5), read through faery or h5py and fitted into [camera]."""

    kind: Literal["file"] = "file"

    def fit(self) -> RecordingFitSettings:
        """The fitting part of these settings."""
        return RecordingFitSettings.model_validate(
            self.model_dump(include=set(RecordingFitSettings.model_fields))
        )


@SOURCE_SETTINGS.register
class DvxplorerSourceSettings(SourceSettings):
    """A live iniVation DVXplorer through dv-processing (None: the camera's own default)."""

    kind: Literal["dvxplorer"] = "dvxplorer"
    # The camera's serial number (None: the first camera found).
    camera_serial: str | None = Field(None, min_length=1, max_length=64)
    contrast_threshold_on: int | None = Field(None, ge=1, le=255)
    contrast_threshold_off: int | None = Field(None, ge=1, le=255)
    readout_fps: DvxplorerReadoutFps | None = None
    flip_horizontal: bool = False
    flip_vertical: bool = False
    # Timestamp the SIGNAL_IN line's rising edges (the photoresistor wired to the camera's
    # sync connector) as the source's own trigger.
    signal_in_trigger: bool = True
    # The camera clock is mapped onto the host's with the minimum of (arrival - event time)
    # over this long (follows the crystals' drift).
    clock_window_s: float = Field(2.0, gt=0, le=600.0)


def recording_fit(source: SourceSettings) -> RecordingFitSettings:
    """How recordings are fitted into [camera]: a file source's settings, else the defaults."""
    if isinstance(source, FileSourceSettings):
        return source.fit()
    return RecordingFitSettings()


class TriggerSettings(TaggedSettings):
    """Where the sensor's shot start comes from (services/sensor/triggers/).

    `[trigger]` is one table of the kind `kind` names, like `[source]`: each kind's class
    below holds its own settings and is registered in TRIGGER_SETTINGS.
    """

    # "source": the source's own trigger (the simulated pulse, a recording's trigger stream,
    # the camera's SIGNAL_IN); "gpio": the photoresistor on a GPIO line; "activity": a
    # software trigger from event activity, for rigs without a photoresistor.
    kind: str = "source"


TRIGGER_SETTINGS: KindRegistry[TriggerSettings] = KindRegistry(
    TriggerSettings, table="trigger", tag="kind", default="source", members="trigger kinds"
)


@TRIGGER_SETTINGS.register
class SourceTriggerSettings(TriggerSettings):
    """The source's own trigger: nothing to set here."""

    kind: Literal["source"] = "source"


@TRIGGER_SETTINGS.register
class ActivityTriggerSettings(TriggerSettings):
    """A software trigger from the events' activity (services/sensor/triggers/activity.py)."""

    kind: Literal["activity"] = "activity"
    # Events are counted per square cell of this size inside the region (x0, y0, width,
    # height; None: the whole sensor), in 1 ms bins.
    activity_cell_px: int = Field(16, ge=1, le=512)
    activity_region_px: tuple[int, int, int, int] | None = None
    # A shot fires when one cell counts at least activity_events in the last activity_window_s
    # after that cell stayed below activity_quiet_events per window for activity_quiet_s.
    activity_window_s: float = Field(0.003, ge=0.001, le=0.1)
    activity_events: int = Field(8, ge=1, le=1_000_000)
    activity_quiet_events: int = Field(5, ge=1, le=1_000_000)
    activity_quiet_s: float = Field(0.05, ge=0, le=10.0)
    # No second shot this long after one fired (a flight lasts up to ~0.5 s).
    activity_holdoff_s: float = Field(1.0, ge=0, le=60.0)

    @model_validator(mode="after")
    def _activity(self) -> ActivityTriggerSettings:
        if self.activity_quiet_events > self.activity_events:
            raise ValueError("activity_quiet_events is above activity_events")
        region = self.activity_region_px
        if region is not None and (min(region[:2]) < 0 or min(region[2:]) < 1):
            raise ValueError(
                f"activity_region_px {region} must be (x0 >= 0, y0 >= 0, width >= 1, height >= 1)"
            )
        return self


@TRIGGER_SETTINGS.register
class GpioTriggerSettings(TriggerSettings):
    """The launcher's photoresistor pulse on a GPIO line (libgpiod v2), see docs/wiring.md.

    The line has no default: a rig that uses `trigger.kind = "gpio"` names its line (find it
    with `gpioinfo`), so an unconfigured rig cannot listen on some other device's pin.
    """

    kind: Literal["gpio"] = "gpio"
    chip_path: str = Field("/dev/gpiochip0", min_length=1)
    line_offset: int | None = Field(None, ge=0, le=4095)
    # The comparator's output edge that marks the ball leaving the launcher.
    edge: Literal["rising", "falling", "both"] = "rising"
    # Invert the line in the kernel (an open-collector comparator pulls the line low).
    active_low: bool = False
    bias: Literal["as_is", "disabled", "pull_up", "pull_down"] = "as_is"
    # Edges closer than this to the previous edge are contact/comparator bounce (software
    # debounce on the kernel's raw edge timestamps, so the leading edge keeps its time).
    debounce_s: float = Field(0.002, ge=0, le=1.0)
    # At most one trigger this close together: one shot, one trigger.
    holdoff_s: float = Field(0.100, ge=0, le=60.0)
    # The kernel's timestamp clock; monotonic timestamps are mapped onto the wall clock.
    event_clock: Literal["monotonic", "realtime"] = "monotonic"


class RecordSettings(Settings):
    """`[record]`: the sensor service writes every shot it streams into a dataset, with the
    rail's state and the judge's verdict, while the stack catches it (docs/bringup.md)."""

    # The dataset directory, appended to (None: nothing is recorded).
    dir: str | None = Field(None, min_length=1, max_length=4096)
    # Seconds of events kept after each trigger (and events.lead_s before it).
    window_s: float = Field(0.8, ge=0.05, le=5.0)
    # For a shot with a judge (a simulated one: its truth came with it), how long past the
    # window to wait for the verdict before writing the shot without one.
    verdict_wait_s: float = Field(1.0, ge=0.0, le=10.0)
    # Stop recording once the dataset holds this many shots (None: no limit).
    shots: int | None = Field(None, ge=1, le=1_000_000)
