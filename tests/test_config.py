"""Settings: defaults are valid, and every kind of bad value is named in the error."""

from __future__ import annotations

from pathlib import Path
from typing import get_args

import pytest

from shared.config import (
    TRIGGER_MODES,
    ActuateSettings,
    BehiSettings,
    ConfigError,
    DatasetSourceSettings,
    DvxplorerSourceSettings,
    EstimateSettings,
    FestoSettings,
    GpioTriggerSettings,
    RigConfig,
    SimActuateSettings,
    SimSourceSettings,
    SourceSettings,
    SourceTriggerSettings,
    TriggerMode,
    behis_per_shot,
    load_config,
    parse_config,
)


def test_defaults_are_valid_and_frozen() -> None:
    config = load_config()
    assert config == RigConfig()
    assert config.launcher.speed_max_mps == 13.0
    with pytest.raises(ValueError, match="frozen"):
        config.launcher.speed_max_mps = 20.0  # type: ignore[misc]


def test_unknown_setting_is_named() -> None:
    with pytest.raises(ConfigError, match=r"launcher\.speed_top_mps: unknown setting"):
        parse_config({"launcher": {"speed_top_mps": 9.0}})


def test_negative_speed_is_named() -> None:
    with pytest.raises(ConfigError, match=r"launcher\.speed_min_mps"):
        parse_config({"launcher": {"speed_min_mps": -3.0}})


def test_speed_above_twenty_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"launcher\.speed_max_mps"):
        load_config(overrides=["launcher.speed_max_mps=25"])


def test_inverted_speed_range_is_explained() -> None:
    with pytest.raises(ConfigError, match=r"speed_min_mps .* is above speed_max_mps"):
        load_config(overrides=["launcher.speed_min_mps=12", "launcher.speed_max_mps=8"])


def test_overrides_take_toml_values(tmp_path: Path) -> None:
    path = tmp_path / "rig.toml"
    path.write_text('name = "lab"\n[launcher]\nspeed_max_mps = 15.0\n')
    config = load_config(path, ["events.scene=background_motion", "rail.half_span_m=0.25"])
    assert config.name == "lab"
    assert config.launcher.speed_max_mps == 15.0
    assert config.events.scene == "background_motion"
    assert config.rail.half_span_m == 0.25


def test_bad_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[launcher\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(broken)


def test_bad_override_syntax() -> None:
    with pytest.raises(ConfigError, match=r"section\.key=value"):
        load_config(overrides=["launcher.speed_max_mps"])
    with pytest.raises(ConfigError, match=r"events\.scene"):
        load_config(overrides=["events.scene=fog"])


# -- the tables of a kind: [source] by kind, [actuate] by driver ---------------------------


def test_a_source_table_holds_the_settings_of_its_kind() -> None:
    config = load_config(overrides=['source.kind="dvxplorer"', 'source.camera_serial="DXA0042"'])
    assert isinstance(config.source, DvxplorerSourceSettings)
    assert config.source.camera_serial == "DXA0042"
    # --set reaches the kind's field; one of another kind is refused naming that kind.
    with pytest.raises(
        ConfigError,
        match=r"source: source\.camera_serial is a setting of source\.kind 'dvxplorer', "
        r"not of source\.kind 'sim'",
    ):
        load_config(overrides=['source.camera_serial="DXA0042"'])
    with pytest.raises(
        ConfigError, match=r"source\.shot_gap_s is a setting of source\.kind 'dataset'"
    ):
        parse_config({"source": {"kind": "file", "path": "x.raw", "shot_gap_s": 2.0}})
    # Each kind's fields keep their bounds and units, and a needed one is named.
    with pytest.raises(ConfigError, match=r"source\.clock_window_s"):
        parse_config({"source": {"kind": "dvxplorer", "clock_window_s": 0.0}})
    with pytest.raises(ConfigError, match=r"source\.path: needed, not set"):
        parse_config({"source": {"kind": "dataset"}})
    with pytest.raises(ConfigError, match=r"source\.bogus: unknown setting"):
        parse_config({"source": {"kind": "dataset", "path": "d", "bogus": 1}})
    with pytest.raises(ConfigError, match=r"source\.kind 'usb' is not known \(known: sim, "):
        parse_config({"source": {"kind": "usb"}})
    # What a rig writes (a dataset manifest) reads back as the same settings.
    assert parse_config(config.model_dump(mode="json")) == config
    # The base class is no kind: it validates a table into its kind's class, never stands alone.
    assert isinstance(SourceSettings.model_validate({"kind": "dvxplorer"}), DvxplorerSourceSettings)
    with pytest.raises(TypeError, match="base of the source kinds"):
        SourceSettings(kind="dvxplorer")
    with pytest.raises(TypeError, match="base of the rail drivers"):
        ActuateSettings()


def test_a_flat_source_table_of_every_kind_still_loads() -> None:
    # Every kind's field at once, each at its default (None where a kind needs it).
    flat: dict[str, object] = {
        "kind": "dataset",
        "path": "shots",
        "reframe": "centre",
        "recorded_size_px": None,
        "pace": "fast",
        "shot_gap_s": 0.25,
        "replay_after": [],
        "camera_serial": None,
        "flip_horizontal": False,
        "clock_window_s": 2.0,
    }
    source = parse_config({"source": flat}).source
    assert isinstance(source, DatasetSourceSettings)
    assert (source.path, source.pace, source.shot_gap_s) == ("shots", "fast", 0.25)
    assert isinstance(
        parse_config(
            {"source": flat | {"kind": "sim", "path": None, "pace": "recorded", "shot_gap_s": 0.5}}
        ).source,
        SimSourceSettings,
    )
    with pytest.raises(
        ConfigError, match=r"source\.flip_horizontal is a setting of source\.kind 'dvxplorer'"
    ):
        parse_config({"source": flat | {"flip_horizontal": True}})


def test_the_festo_settings_are_the_festo_drivers_actuate_table() -> None:
    config = parse_config(
        {
            "actuate": {
                "driver": "festo",
                "start_line": 15,
                "record_bit_lines": [1, 2],
                "watchdog_s": 0.2,
            }
        }
    )
    assert isinstance(config.actuate, FestoSettings)
    assert (config.actuate.start_line, config.actuate.watchdog_s) == (15, 0.2)
    # A [festo] table is read as part of [actuate].
    legacy = parse_config({"actuate": {"driver": "festo"}, "festo": {"start_line": 15}})
    assert (
        legacy.actuate == parse_config({"actuate": {"driver": "festo", "start_line": 15}}).actuate
    )
    # With the simulated rail, festo fields at their defaults are dropped, others refused.
    assert isinstance(
        parse_config({"festo": {"start_line": None, "startup": "home"}}).actuate, SimActuateSettings
    )
    with pytest.raises(
        ConfigError,
        match=r"actuate\.start_line is a setting of actuate\.driver 'festo', not of actuate\.driver 'sim'",
    ):
        parse_config({"festo": {"start_line": 15}})
    with pytest.raises(ConfigError, match=r"festo and actuate both set start_line"):
        parse_config({"actuate": {"driver": "festo", "start_line": 1}, "festo": {"start_line": 2}})
    with pytest.raises(ConfigError, match=r"actuate: .*enable_line and start_line are both line 3"):
        load_config(
            overrides=['actuate.driver="festo"', "actuate.start_line=3", "actuate.enable_line=3"]
        )
    with pytest.raises(
        ConfigError, match=r"actuate\.driver 'servo' is not known \(known: sim, festo\)"
    ):
        parse_config({"actuate": {"driver": "servo"}})


def test_a_trigger_table_holds_the_settings_of_its_kind() -> None:
    config = load_config(overrides=['trigger.kind="gpio"', "trigger.line_offset=7"])
    assert isinstance(config.trigger, GpioTriggerSettings)
    assert config.trigger.line_offset == 7
    # A [gpio_trigger] table is read as part of [trigger].
    legacy = parse_config({"trigger": {"kind": "gpio"}, "gpio_trigger": {"line_offset": 7}})
    assert legacy.trigger == config.trigger
    with pytest.raises(
        ConfigError,
        match=r"trigger\.activity_events is a setting of trigger\.kind 'activity', "
        r"not of trigger\.kind 'gpio'",
    ):
        load_config(overrides=['trigger.kind="gpio"', "trigger.activity_events=20"])
    with pytest.raises(ConfigError, match=r"activity_quiet_events is above activity_events"):
        load_config(overrides=['trigger.kind="activity"', "trigger.activity_quiet_events=20"])
    assert isinstance(RigConfig().trigger, SourceTriggerSettings)


def test_every_deploy_file_loads() -> None:
    files = sorted((Path(__file__).resolve().parents[1] / "deploy").glob("*.toml"))
    assert {"local.toml", "jetson-laptop.toml", "rig.toml"} <= {path.name for path in files}
    for path in files:
        load_config(path)


def test_the_real_rigs_file_drives_the_hardware_from_the_jetson_behind_tls() -> None:
    path = Path(__file__).resolve().parents[1] / "deploy" / "rig.toml"
    config = load_config(path)
    assert isinstance(config.source, DvxplorerSourceSettings)
    assert isinstance(config.trigger, GpioTriggerSettings)
    assert isinstance(config.actuate, FestoSettings)
    assert {host: set(h.services) for host, h in config.hosts.items()} == {
        "jetson": {"sensor", "estimate", "actuate"},
        "laptop": {"infer", "viz"},
    }
    for host in config.hosts.values():
        network = host.network
        assert network.access_control
        assert network.tls is not None
        assert network.auth is not None
        assert all(endpoint.startswith("tls/") for endpoint in network.listen + network.connect)
    # Every GPIO line is set, each on its own offset, and marked for the lab to replace.
    lines = {**config.actuate.lines(), "trigger.line_offset": config.trigger.line_offset}
    assert len(config.actuate.record_bit_lines) == 5
    assert None not in lines.values()
    assert len(set(lines.values())) == len(lines)
    text = path.read_text()
    for key in ("line_offset", "record_bit_lines", "start_line", "enable_line", "stop_line"):
        line = next(row for row in text.splitlines() if row.startswith(f"{key} ="))
        assert "PLACEHOLDER" in line, line


def test_the_trigger_modes_are_listed_once_and_say_how_many_behis_a_shot_gets() -> None:
    assert (
        TRIGGER_MODES
        == get_args(TriggerMode)
        == get_args(EstimateSettings.model_fields["mode"].annotation)
    )
    behi = BehiSettings(count=12, stream_count=60)
    assert {mode: behis_per_shot(mode, behi) for mode in TRIGGER_MODES} == {
        "hardware": 12,
        "network_ttc": 60,
        "confidence": 60,
        "deadline": 60,
    }


def test_one_process_groups_the_decision_path_and_leaves_viz_alone() -> None:
    each = load_config().hosts["local"]
    assert each.processes == (("sensor",), ("infer",), ("estimate",), ("actuate",), ("viz",))
    one = load_config(overrides=["hosts.local.one_process=true"]).hosts["local"]
    # In start order: each after those it waits for (estimate asks actuate for its table).
    assert one.processes == (("actuate", "estimate", "infer", "sensor"), ("viz",))
    split = load_config(
        overrides=["hosts.local.one_process=true", 'hosts.local.services=["viz", "estimate"]']
    ).hosts["local"]
    assert split.processes == (("estimate",), ("viz",))


def test_one_process_is_refused_on_a_secured_host() -> None:
    secured = [
        "hosts.local.one_process=true",
        'hosts.local.network.listen=["tls/127.0.0.1:7447"]',
        'hosts.local.network.tls={ca_certificate_file="ca.pem", certificates_dir="pki"}',
    ]
    with pytest.raises(ConfigError, match=r"one_process .* one login"):
        load_config(overrides=secured)
    load_config(overrides=secured[1:])  # the same host, one process per service
