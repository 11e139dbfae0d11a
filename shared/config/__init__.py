"""Every setting of a rig, one module per domain, all importable from here.

`rig.py` holds the whole rig (`RigConfig`, `load_config`); each other module holds the
tables of one part: `physics` (ball, launcher, flight), `camera`, `sim` (the simulated
sensor), `behi`, `sensor` (sources and triggers), `infer`, `estimate`, `actuate` (rail and
its drivers), `network` (hosts and their links).
"""

from __future__ import annotations

from shared.config.actuate import (
    RAIL_DRIVER_SETTINGS,
    ActuateSettings,
    FestoSettings,
    RailSettings,
    SimActuateSettings,
)
from shared.config.base import ConfigError, KindRegistry, Settings, Vec3, settings_as
from shared.config.behi import BehiSettings
from shared.config.camera import CameraSettings
from shared.config.estimate import TRIGGER_MODES, EstimateSettings, TriggerMode, behis_per_shot
from shared.config.infer import InferSettings, ModelSettings, TrainSettings
from shared.config.network import (
    ONE_PROCESS_SERVICES,
    SERVICE_NAMES,
    AuthSettings,
    DashboardSettings,
    HostSettings,
    NetworkSettings,
    ServiceName,
    TlsSettings,
)
from shared.config.physics import BallSettings, FlightSettings, LauncherSettings
from shared.config.rig import (
    RigConfig,
    apply_overrides,
    load_config,
    parse_config,
    parse_stored_config,
)
from shared.config.sensor import (
    SOURCE_SETTINGS,
    TRIGGER_SETTINGS,
    ActivityTriggerSettings,
    Aedat4SourceSettings,
    DatasetSourceSettings,
    DvxplorerReadoutFps,
    DvxplorerSourceSettings,
    FileSourceSettings,
    GpioTriggerSettings,
    RecordingFitSettings,
    RecordSettings,
    ReplaySettings,
    SimSourceSettings,
    SourceSettings,
    SourceTriggerSettings,
    TriggerSettings,
    recording_fit,
)
from shared.config.sim import (
    EmulateSettings,
    EventSettings,
    FrameSettings,
    MocapSettings,
    SensorRangeSettings,
)
from shared.config.track import TrackSettings

__all__ = [
    "ONE_PROCESS_SERVICES",
    "RAIL_DRIVER_SETTINGS",
    "SERVICE_NAMES",
    "SOURCE_SETTINGS",
    "TRIGGER_MODES",
    "TRIGGER_SETTINGS",
    "ActivityTriggerSettings",
    "ActuateSettings",
    "Aedat4SourceSettings",
    "AuthSettings",
    "BallSettings",
    "BehiSettings",
    "CameraSettings",
    "ConfigError",
    "DashboardSettings",
    "DatasetSourceSettings",
    "DvxplorerReadoutFps",
    "DvxplorerSourceSettings",
    "EmulateSettings",
    "EstimateSettings",
    "EventSettings",
    "FestoSettings",
    "FileSourceSettings",
    "FlightSettings",
    "FrameSettings",
    "GpioTriggerSettings",
    "HostSettings",
    "InferSettings",
    "KindRegistry",
    "LauncherSettings",
    "MocapSettings",
    "ModelSettings",
    "NetworkSettings",
    "RailSettings",
    "RecordSettings",
    "RecordingFitSettings",
    "ReplaySettings",
    "RigConfig",
    "SensorRangeSettings",
    "ServiceName",
    "Settings",
    "SimActuateSettings",
    "SimSourceSettings",
    "SourceSettings",
    "SourceTriggerSettings",
    "TlsSettings",
    "TrackSettings",
    "TrainSettings",
    "TriggerMode",
    "TriggerSettings",
    "Vec3",
    "apply_overrides",
    "behis_per_shot",
    "load_config",
    "parse_config",
    "parse_stored_config",
    "recording_fit",
    "settings_as",
]
