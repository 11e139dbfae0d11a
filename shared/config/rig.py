"""A whole rig: every part's settings in one validated model, read from TOML with overrides.

A rig is described by one TOML file whose tables mirror the settings models
(`[launcher]`, `[camera]`, ...). Unknown keys, wrong types and out-of-range values
are rejected with an error that names the offending setting.
"""

from __future__ import annotations

import copy
import re
import tomllib
from pathlib import Path
from typing import Any

from pydantic import Field, SerializeAsAny, ValidationError, model_validator

from shared.config.actuate import (
    ActuateSettings,
    RailSettings,
    SimActuateSettings,
)
from shared.config.base import ConfigError, Settings
from shared.config.behi import BehiSettings
from shared.config.camera import CameraSettings
from shared.config.estimate import EstimateSettings
from shared.config.infer import InferSettings
from shared.config.network import HostSettings
from shared.config.physics import BallSettings, FlightSettings, LauncherSettings
from shared.config.sensor import (
    RecordSettings,
    SimSourceSettings,
    SourceSettings,
    SourceTriggerSettings,
    TriggerSettings,
)
from shared.config.sim import (
    EventSettings,
    FrameSettings,
    MocapSettings,
    SensorRangeSettings,
)
from shared.config.track import TrackSettings


class RigConfig(Settings):
    """One rig: its name (scopes its zenoh keys), seed, and every part's settings."""

    name: str = Field("sim", pattern=r"^[A-Za-z0-9_-]+$")
    seed: int = Field(0, ge=0)
    ball: BallSettings = BallSettings()
    launcher: LauncherSettings = LauncherSettings()
    flight: FlightSettings = FlightSettings()
    camera: CameraSettings = CameraSettings()
    events: EventSettings = EventSettings()
    sensor_ranges: SensorRangeSettings = SensorRangeSettings()
    frames: FrameSettings = FrameSettings()
    mocap: MocapSettings = MocapSettings()
    behi: BehiSettings = BehiSettings()
    rail: RailSettings = RailSettings()
    infer: InferSettings = InferSettings()
    estimate: EstimateSettings = EstimateSettings()
    track: TrackSettings = TrackSettings()
    # The tables of a kind (shared/config/base.py KindRegistry): `[actuate]` holds the
    # settings of the rail driver it names, `[source]` and `[trigger]` those of their kind.
    actuate: SerializeAsAny[ActuateSettings] = SimActuateSettings()
    source: SerializeAsAny[SourceSettings] = SimSourceSettings()
    trigger: SerializeAsAny[TriggerSettings] = SourceTriggerSettings()
    record: RecordSettings = RecordSettings()
    hosts: dict[str, HostSettings] = Field(default_factory=lambda: {"local": HostSettings()})

    @model_validator(mode="before")
    @classmethod
    def _driver_tables(cls, data: Any) -> Any:
        # A `[festo]` or `[gpio_trigger]` table (a driver's settings in a table of their own,
        # as rig files and dataset manifests may hold them) is read as part of `[actuate]` /
        # `[trigger]`: with that driver or kind they are its settings; with another, their
        # fields at their defaults are dropped and any other is refused naming the kind.
        if not isinstance(data, dict):
            return data
        data = dict(data)
        for old, table in (("festo", "actuate"), ("gpio_trigger", "trigger")):
            if old not in data:
                continue
            moved, into = data.pop(old), data.get(table, {})
            if not isinstance(moved, dict) or not isinstance(into, dict):
                raise ValueError(f"{old} and {table} must be tables")
            both = sorted(set(moved) & set(into))
            if both:
                raise ValueError(
                    f"{old} and {table} both set {', '.join(both)}: keep them in {table}"
                )
            data[table] = {**into, **moved}
        return data

    @model_validator(mode="after")
    def _placement(self) -> RigConfig:
        placed: dict[str, str] = {}
        for host, settings in self.hosts.items():
            if not re.match(r"^[A-Za-z0-9_-]+$", host):
                raise ValueError(f"host name {host!r} must be letters, digits, '-' or '_'")
            for service in settings.services:
                if service in placed:
                    raise ValueError(
                        f"service {service!r} is placed on both {placed[service]!r} and {host!r}"
                    )
                placed[service] = host
        return self


def _describe(error: ValidationError, source: str) -> str:
    lines = [f"invalid configuration in {source}:"]
    for item in error.errors():
        where = ".".join(str(part) for part in item["loc"]) or "(top level)"
        message = item["msg"]
        if item["type"] == "extra_forbidden":
            message = "unknown setting"
        elif item["type"] == "missing":
            message = "needed, not set"
        lines.append(f"  {where}: {message}")
    return "\n".join(lines)


def parse_config(data: dict[str, Any], *, source: str = "<dict>") -> RigConfig:
    """Validate a nested mapping of settings; raise ConfigError naming each bad setting."""
    try:
        return RigConfig.model_validate(data)
    except ValidationError as error:
        raise ConfigError(_describe(error, source)) from None


def parse_stored_config(
    data: dict[str, Any], *, source: str = "<dict>"
) -> tuple[RigConfig, list[str]]:
    """A rig stored by an earlier version (a dataset's manifest, a checkpoint): validated as
    parse_config does, except that settings this version no longer has are left out rather
    than refused. Returns the rig and the dotted names left out; any other bad value (a
    wrong type, out of range) is still a ConfigError naming it.
    """
    dropped: list[str] = []
    data = copy.deepcopy(data)
    while True:
        try:
            return RigConfig.model_validate(data), dropped
        except ValidationError as error:
            unknown = [item["loc"] for item in error.errors() if item["type"] == "extra_forbidden"]
            if not unknown or len(unknown) < len(error.errors()):
                raise ConfigError(_describe(error, source)) from None
            for loc in unknown:
                node: Any = data
                try:
                    for part in loc[:-1]:
                        node = node[part]
                    del node[loc[-1]]
                except (KeyError, IndexError, TypeError):
                    raise ConfigError(_describe(error, source)) from None
                dropped.append(".".join(str(part) for part in loc))


def _parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"override {text!r} is not of the form section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word: let the model decide whether a string fits
    return key.strip().split("."), value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply `section.key=value` overrides (TOML values) to a nested mapping, in place."""
    for text in overrides:
        path, value = _parse_override(text)
        node = data
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {text!r}: {part!r} is not a table")
        node[path[-1]] = value
    return data


def load_config(path: Path | str | None = None, overrides: list[str] | None = None) -> RigConfig:
    """Read a rig TOML file (or the defaults when path is None) and apply overrides."""
    data: dict[str, Any] = {}
    source = "defaults"
    if path is not None:
        path = Path(path)
        source = str(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"configuration file not found: {path}") from None
        except tomllib.TOMLDecodeError as error:
            raise ConfigError(f"{path} is not valid TOML: {error}") from None
    apply_overrides(data, overrides or [])
    if overrides:
        source += " with the --set overrides"
    return parse_config(data, source=source)
