"""Event sources, triggers, and an AEDAT4 recording replayed through the whole stack."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Literal

import numpy as np
import pytest
from pydantic import Field

from evcatcher.testing.stack import TINY_SIZE_PX, free_port
from services.infer.smoke import SMOKE_ESTIMATE
from services.sensor.dataset.aedat import write_aedat4
from services.sensor.dataset.format import ShotRecord, open_dataset
from services.sensor.dataset.generate import generate_dataset, simulate_shot
from services.sensor.events import Events, empty_events, make_events
from services.sensor.sim.camera import Camera
from services.sensor.sources.aedat4 import AedatSource
from services.sensor.sources.base import EventSource, ShotTrigger, SourceBatch, SourceError
from services.sensor.sources.dataset import DatasetSource, shots_timeline
from services.sensor.sources.dvxplorer import ClockMapper, DvxplorerSource
from services.sensor.triggers.activity import ActivityTrigger
from shared.config import (
    SOURCE_SETTINGS,
    ActivityTriggerSettings,
    ConfigError,
    RigConfig,
    SourceSettings,
    load_config,
    parse_config,
    settings_as,
)
from shared.topology import Topic
from shared.wire import Message

W, H = 640, 480


class FakeClock:
    """A host clock that moves only when slept on (us)."""

    def __init__(self, start_us: int = 1_700_000_000_000_000) -> None:
        self.now_us = start_us

    def __call__(self) -> int:
        return self.now_us

    def sleep(self, seconds: float) -> None:
        self.now_us += max(1, round(seconds * 1e6))


def drain(
    source: EventSource,
    *,
    timeout_s: float = 0.002,
    clock: FakeClock | None = None,
    limit: int = 100_000,
) -> list[SourceBatch]:
    """Read until the source ends; with `clock`, check nothing came before its time."""
    batches = []
    for _ in range(limit):
        batch = source.read(timeout_s)
        batches.append(batch)
        if clock is not None and not batch.ended:
            assert batch.until_us <= clock.now_us
        if batch.ended:
            return batches
    raise AssertionError("the source never ended")


def joined(batches: list[SourceBatch]) -> Events:
    return np.concatenate([b.events for b in batches] + [empty_events()])


def check_watermarks(batches: list[SourceBatch]) -> None:
    """Every event comes at or after the previous watermark, and before its own."""
    previous = -(2**62)
    for batch in batches:
        if batch.events.size:
            assert int(batch.events["t_us"][0]) >= previous
            assert int(batch.events["t_us"][-1]) <= batch.until_us
        assert batch.until_us >= previous
        previous = batch.until_us


@pytest.fixture(scope="module")
def shots() -> list[ShotRecord]:
    rig = RigConfig()
    camera = Camera.from_settings(rig.camera, rig_seed=rig.seed)
    return [simulate_shot(rig, camera, seed=5, index=i) for i in range(3)]


# -- the clock mapping of a live camera ------------------------------------------------------


def test_clock_mapper_follows_offset_and_drift_under_jittery_arrivals() -> None:
    rng = np.random.default_rng(1)
    mapper = ClockMapper(window_us=2_000_000)
    host_start = 1_700_000_000_000_000
    errors, late = [], []
    for k in range(20_000):  # 20 s of 1 ms batches
        host_us = host_start + k * 1000
        # The camera's crystal runs 50 ppm fast and started from its own zero.
        camera_us = 123_456 + round(k * 1000 * (1 + 50e-6))
        # USB and the driver add 150 us at least, often more, sometimes much more.
        latency = 150 + int(rng.exponential(400)) + (20_000 if rng.random() < 0.01 else 0)
        mapper.observe(arrival_us=host_us + latency, camera_us=camera_us)
        mapped = mapper.to_host(camera_us)
        assert mapped <= host_us + latency  # never later than it arrived
        if k > 2000:
            errors.append(mapped - host_us)
        late.append(latency)
    errors_us = np.asarray(errors)
    # The smallest latency (150 us) plus at most the drift within one window (100 us);
    # measured: 150-167 us.
    assert errors_us.min() >= 150 - 100
    assert errors_us.max() <= 150 + 100
    assert np.median(late) > 400  # the jitter was real


# -- the activity trigger --------------------------------------------------------------------


def feed(trigger: ActivityTrigger, events: Events, *, step_us: int = 2000) -> list[int]:
    """Feed events in step_us batches (watermark at each batch end); the fire times."""
    t = events["t_us"]
    fired = []
    start_us = int(t[0])
    end_us = int(t[-1]) + step_us
    for lo in range(start_us, end_us, step_us):
        a, b = np.searchsorted(t, [lo, lo + step_us], side="left")
        batch = SourceBatch(events=events[a:b], until_us=lo + step_us)
        fired += [f.t_us for f in trigger.poll(batch)]
    return fired


def test_activity_trigger_fires_once_per_shot_near_the_launch(shots: list[ShotRecord]) -> None:
    trigger = ActivityTrigger(ActivityTriggerSettings(), width_px=W, height_px=H)
    # The shots of a session, 10 s apart on the rig clock, as one stream.
    fired = feed(trigger, np.concatenate([shot.events for shot in shots]))
    launches = [shot.t_launch_us for shot in shots]
    assert len(fired) == len(shots), (fired, launches)
    for fire_us, launch_us in zip(fired, launches, strict=True):
        assert abs(fire_us - launch_us) <= 3000, fire_us - launch_us


def test_activity_trigger_stays_silent_on_sensor_noise() -> None:
    rng = np.random.default_rng(2)
    span_us = 3_000_000
    # Background activity at 5x the simulator's rate, and 30 hot pixels at 100 Hz.
    n = rng.poisson(W * H * 0.5 * span_us / 1e6)
    hot = rng.integers(0, [W, H], size=(30, 2))
    n_hot = rng.poisson(100 * span_us / 1e6, size=30)
    t = np.concatenate([rng.integers(0, span_us, n)] + [rng.integers(0, span_us, k) for k in n_hot])
    x = np.concatenate(
        [rng.integers(0, W, n)] + [np.full(k, hx) for k, (hx, _) in zip(n_hot, hot, strict=True)]
    )
    y = np.concatenate(
        [rng.integers(0, H, n)] + [np.full(k, hy) for k, (_, hy) in zip(n_hot, hot, strict=True)]
    )
    order = np.argsort(t, kind="stable")
    events = make_events(t[order], x[order], y[order], np.ones(t.size, dtype=np.int8))
    trigger = ActivityTrigger(ActivityTriggerSettings(), width_px=W, height_px=H)
    assert feed(trigger, events) == []
    # The same trigger does fire on a burst in one cell after the quiet (it is listening).
    burst = make_events(
        np.arange(10) * 100 + span_us + 10_000, np.full(10, 100), np.full(10, 100), np.ones(10)
    )
    assert feed(trigger, burst, step_us=1000) == [span_us + 10_000]


def test_activity_region_outside_the_sensor_is_refused() -> None:
    settings = ActivityTriggerSettings(activity_region_px=(600, 0, 100, 100))
    with pytest.raises(SourceError, match="activity_region_px"):
        ActivityTrigger(settings, width_px=W, height_px=H)


# -- replays: AEDAT4 and dataset shots -------------------------------------------------------


def aedat_config(path: Path, pace: str = "recorded") -> RigConfig:
    return parse_config({"source": {"kind": "aedat4", "path": str(path), "pace": pace}})


def test_aedat4_recording_replays_events_and_triggers(
    tmp_path: Path, shots: list[ShotRecord]
) -> None:
    events, triggers = shots_timeline(shots[:2], gap_us=300_000)
    path = tmp_path / "two.aedat4"
    write_aedat4(path, events, triggers_us=triggers, width_px=W, height_px=H)
    first_us = int(events["t_us"][0])
    for pace in ("fast", "recorded"):
        clock = FakeClock()
        source = AedatSource(aedat_config(path, pace), clock=clock, sleep=clock.sleep)
        assert source.has_trigger
        start_us = clock.now_us
        batches = drain(source, timeout_s=0.005, clock=clock if pace == "recorded" else None)
        check_watermarks(batches)
        replayed = joined(batches)
        # Shifted by (wall time at the start - first timestamp), otherwise untouched.
        offset_us = start_us - first_us
        assert np.array_equal(replayed["t_us"], events["t_us"] + offset_us)
        assert np.array_equal(replayed[["x", "y", "p"]], events[["x", "y", "p"]])
        assert [t.t_us for b in batches for t in b.triggers] == [t + offset_us for t in triggers]
        if pace == "recorded":
            # Paced (drain checked every watermark against the clock): the replay took as
            # long on the host clock as the recording spans, in many small batches.
            assert clock.now_us >= int(replayed["t_us"][-1])
            assert len(batches) > 100
        else:
            assert clock.now_us == start_us  # fast: never waited


def test_dataset_source_plays_shots_back_to_back(tmp_path: Path) -> None:
    rig = load_config(overrides=["events.background_activity_hz=0.0"])
    generate_dataset(tmp_path / "ds", rig=rig, shots=2, seed=3, progress=False)
    records = list(open_dataset(tmp_path / "ds"))
    config = parse_config(
        {
            "source": {
                "kind": "dataset",
                "path": str(tmp_path / "ds"),
                "pace": "fast",
                "shot_gap_s": 0.25,
            }
        }
    )
    clock = FakeClock()
    truths: list[Any] = []
    source = DatasetSource(config, clock=clock, sleep=clock.sleep)
    source.on_truth = truths.append
    batches = drain(source)
    check_watermarks(batches)
    expected, triggers = shots_timeline(records, gap_us=250_000, start_us=clock.now_us)
    assert np.array_equal(joined(batches), expected)
    fired = [t for b in batches for t in b.triggers]
    assert [(t.t_us, t.shot_id, t.kind) for t in fired] == [
        (triggers[0], 0, "sim"),
        (triggers[1], 1, "sim"),
    ]
    assert [t.shot_id for t in truths] == [0, 1]
    assert truths[1].trigger_us == triggers[1]


def test_replay_inputs_are_refused_with_the_file_named(
    tmp_path: Path, shots: list[ShotRecord]
) -> None:
    with pytest.raises(ConfigError, match=r"source\.path: needed, not set"):
        parse_config({"source": {"kind": "aedat4"}})
    with pytest.raises(SourceError, match=r"absent\.aedat4 does not exist"):
        AedatSource(aedat_config(tmp_path / "absent.aedat4"))
    with pytest.raises(SourceError, match=r"no-such-dir does not exist"):
        DatasetSource(
            parse_config({"source": {"kind": "dataset", "path": str(tmp_path / "no-such-dir")}})
        )
    path = tmp_path / "shot.aedat4"
    events, triggers = shots_timeline(shots[:1], gap_us=0)
    write_aedat4(path, events, triggers_us=triggers, width_px=W, height_px=H)
    data = path.read_bytes()
    truncated = tmp_path / "truncated.aedat4"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(
        SourceError, match=r"truncated\.aedat4 is not a readable AEDAT4 recording.*truncated"
    ):
        AedatSource(aedat_config(truncated))
    small = parse_config(
        {
            "source": {"kind": "aedat4", "path": str(path)},
            "camera": {"width_px": 320, "height_px": 240},
        }
    )
    with pytest.raises(
        SourceError,
        match=r"640x480 px, the rig's camera is 320x240.*source\.kind = \"file\" fits it",
    ):
        AedatSource(small)


def test_sensor_process_refuses_a_missing_recording_before_joining_the_rig(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from services.sensor.service import main
    from shared.cli import run_main

    missing = tmp_path / "gone.aedat4"
    argv = ["--set", 'source.kind="aedat4"', "--set", f'source.path="{missing}"']
    assert run_main(lambda: main(argv), service="sensor") == 2
    assert f"{missing} does not exist" in capsys.readouterr().err


class FakeRuntime:
    """The parts of ServiceRuntime the sensor uses, recording what it publishes."""

    def __init__(self, config: RigConfig) -> None:
        from shared.keys import Keys

        self.config = config
        self.keys = Keys(config.name)
        self.stop_event = threading.Event()
        self.published: dict[str, list[Any]] = {}

    def publisher(self, topic: Topic[Message]) -> Any:
        return SimpleNamespace(put=self.published.setdefault(self.keys.of(topic), []).append)

    def subscribe(self, *args: Any) -> None: ...

    def count(self, *args: Any) -> None: ...

    def record_latency(self, *args: Any) -> None: ...


def test_sensor_opens_shots_at_the_activity_trigger_with_the_events_before_it(
    tmp_path: Path,
) -> None:
    from services.sensor.service import SensorService

    rig = load_config(overrides=["events.background_activity_hz=0.0"])
    generate_dataset(tmp_path / "ds", rig=rig, shots=2, seed=4, progress=False)
    config = parse_config(
        {
            # Shots further apart than the trigger's hold-off (1 s).
            "source": {
                "kind": "dataset",
                "path": str(tmp_path / "ds"),
                "pace": "fast",
                "shot_gap_s": 1.0,
            },
            "trigger": {"kind": "activity"},
        }
    )
    runtime = FakeRuntime(config)
    service = SensorService(runtime)  # type: ignore[arg-type]
    deadline = time.monotonic() + 30
    while not service._ended and time.monotonic() < deadline:
        time.sleep(0.01)  # the sensor's own thread plays the replay; poll for its end
    runtime.stop_event.set()
    service.close()
    assert service.error is None
    starts = runtime.published[runtime.keys.shot_start]
    behis = runtime.published[runtime.keys.behi]
    truths = runtime.published[runtime.keys.truth]
    assert [s.shot_id for s in starts] == [0, 1]
    assert {s.source for s in starts} == {"software"}
    records = list(open_dataset(tmp_path / "ds"))
    for start, truth, record in zip(starts, truths, records, strict=True):
        launch_us = truth.trigger_us - (record.trigger_us - record.t_launch_us)
        assert abs(start.trigger_us - launch_us) <= 3000
        shot = [b for b in behis if b.shot_id == start.shot_id]
        assert [b.index for b in shot] == list(range(config.behi.count))
        assert shot[0].start_us == start.trigger_us
        # The trigger fired ms after its time: every event since then is still in the BEHIs.
        t_us = record.events["t_us"] + (truth.trigger_us - record.trigger_us)
        for behi in (shot[0], shot[-1]):
            in_window = (t_us >= start.trigger_us) & (t_us < behi.end_us)
            assert behi.n_events == int(in_window.sum()) > 0


# -- a live camera ---------------------------------------------------------------------------


class FakeCamera:
    """What `dv.io.camera.open()` returns, enough for the source: batches and settings."""

    def __init__(self, batches: list[Any]) -> None:
        self.batches = batches
        self.calls: list[tuple[str, Any]] = []

    def __getattr__(self, name: str) -> Any:
        if name.startswith("set"):
            return lambda value: self.calls.append((name, value))
        raise AttributeError(name)

    def getCameraName(self) -> str:
        return "DVXplorer_FAKE"

    def isEventStreamAvailable(self) -> bool:
        return True

    def getEventResolution(self) -> tuple[int, int]:
        return (W, H)

    def isRunning(self) -> bool:
        return True

    def getNextEventBatch(self) -> Any:
        return self.batches.pop(0) if self.batches else None

    def getNextTriggerBatch(self) -> Any:
        return None


def fake_dv(
    devices: list[str], camera: FakeCamera | None = None, error: Exception | None = None
) -> Any:
    def open_camera(*args: Any) -> FakeCamera:
        if error is not None:
            raise error
        assert camera is not None
        return camera

    readout = SimpleNamespace(VARIABLE_5000="VARIABLE_5000")
    camera_module = SimpleNamespace(
        discover=lambda: [SimpleNamespace(serialNumber=d) for d in devices],
        open=open_camera,
        DVXplorer=SimpleNamespace(ReadoutFPS=readout),
    )
    return SimpleNamespace(io=SimpleNamespace(camera=camera_module))


class FakeStore:
    def __init__(self, t_us: list[int]) -> None:
        self.t_us = t_us

    def __len__(self) -> int:
        return len(self.t_us)

    def numpy(self) -> Any:
        raw = np.zeros(
            len(self.t_us),
            dtype=[("timestamp", "<i8"), ("x", "<i2"), ("y", "<i2"), ("polarity", "i1")],
        )
        raw["timestamp"], raw["x"], raw["y"], raw["polarity"] = self.t_us, 3, 4, 1
        return raw


def test_no_camera_and_a_camera_that_will_not_open_are_clear_errors() -> None:
    config = parse_config({"source": {"kind": "dvxplorer", "camera_serial": "DXA0042"}})
    with pytest.raises(SourceError, match="no event camera found"):
        DvxplorerSource(config, dv_module=fake_dv([]))
    with pytest.raises(
        SourceError, match=r"cannot open camera 'DXA0042' \(cameras found: DXA0007\)"
    ):
        DvxplorerSource(
            config, dv_module=fake_dv(["DXA0007"], error=RuntimeError("not found\n trace"))
        )
    # And dv-processing itself, on this machine (no camera, or none with that serial).
    with pytest.raises(SourceError, match=r"no event camera found|cannot open camera 'NO-SUCH'"):
        DvxplorerSource(parse_config({"source": {"kind": "dvxplorer", "camera_serial": "NO-SUCH"}}))


def test_dvxplorer_settings_are_applied_and_events_mapped_to_the_host_clock() -> None:
    config = parse_config(
        {
            "source": {
                "kind": "dvxplorer",
                "contrast_threshold_on": 20,
                "readout_fps": "VARIABLE_5000",
                "flip_vertical": True,
            }
        }
    )
    camera = FakeCamera([FakeStore([1000, 1500, 2000]), None, FakeStore([2500, 3000])])
    clock = FakeClock(start_us=5_000_000)
    source = DvxplorerSource(
        config, dv_module=fake_dv(["DXA0007"], camera), clock=clock, sleep=clock.sleep
    )
    assert ("setContrastThresholdOn", 20) in camera.calls
    assert ("setReadoutFPS", "VARIABLE_5000") in camera.calls
    assert ("setFlipVertical", True) in camera.calls
    assert ("setDetectorRunning", True) in camera.calls
    first = source.read(0.01)
    # Arrived at 5 s on the host: the newest event (camera 2000 us) maps to 5 s.
    assert first.events["t_us"].tolist() == [4_999_000, 4_999_500, 5_000_000]
    assert first.until_us == 5_000_000
    clock.now_us += 100_000  # the next batch comes later than its events (USB latency)
    second = source.read(0.01)
    assert second.events["t_us"].tolist() == [5_000_500, 5_001_000]  # the minimum still holds


# -- a camera kind the project does not have -------------------------------------------------


class ScriptedSettings(SourceSettings):
    """The new kind's settings class, as shared/config/sensor.py would hold it."""

    kind: Literal["scripted"] = "scripted"
    # Events per millisecond at the one pixel.
    events_per_ms: int = Field(10, ge=1, le=100)


class ScriptedCamera(EventSource):
    """A new camera kind as its driver file would hold it: a burst of events at one pixel
    every millisecond, its own trigger on the first read, nothing after `span_us`."""

    name = "scripted"
    has_trigger = True

    def __init__(self, config: RigConfig, *, span_us: int) -> None:
        settings = settings_as(config.source, ScriptedSettings, table="source")
        self.width_px, self.height_px = config.camera.width_px, config.camera.height_px
        self.step_us = 1000 // settings.events_per_ms
        self.start_us = 1_000_000
        self.span_us = span_us
        self.until_us = self.start_us

    def read(self, timeout_s: float) -> SourceBatch:
        first = self.until_us == self.start_us
        t = np.arange(self.until_us, self.until_us + 1000, self.step_us)
        events = make_events(t, np.full(t.size, 100), np.full(t.size, 200), np.ones(t.size))
        self.until_us += 1000
        triggers = [ShotTrigger(self.start_us, None, "hardware")] if first else []
        ended = self.until_us >= self.start_us + self.span_us
        return SourceBatch(events, self.until_us, triggers, ended=ended)

    def close(self) -> None:
        """Nothing to release."""


def test_a_registered_camera_kind_runs_the_sensor_without_touching_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from services.sensor import service as sensor_service
    from services.sensor.sources import registry

    # Copies of both tables, so the kind is gone after this test.
    monkeypatch.setattr(registry, "_OPENERS", dict(registry._OPENERS))
    monkeypatch.setattr(SOURCE_SETTINGS, "_classes", dict(SOURCE_SETTINGS._classes))
    opened: list[int] = []

    def open_scripted(config: RigConfig, *, play_us: int) -> EventSource:
        opened.append(play_us)
        return ScriptedCamera(config, span_us=play_us + 20_000)

    # The kind is its settings class and its opener, each registered in one line.
    SOURCE_SETTINGS.register(ScriptedSettings)
    registry.register_source("scripted", open_scripted)
    assert "scripted" in registry.source_kinds()
    with pytest.raises(ValueError, match="'scripted' is already registered"):
        registry.register_source("scripted", open_scripted)
    with pytest.raises(ValueError, match=r"source\.kind 'scripted' is already registered"):
        SOURCE_SETTINGS.register(ScriptedSettings)
    # Its table is validated by its class, bounds and all, like any shipped kind's.
    with pytest.raises(ConfigError, match=r"source\.events_per_ms"):
        load_config(overrides=['source.kind="scripted"', "source.events_per_ms=0"])
    with pytest.raises(
        ConfigError, match=r"source\.events_per_ms is a setting of source\.kind 'scripted'"
    ):
        load_config(overrides=["source.events_per_ms=5"])
    config = load_config(overrides=['source.kind="scripted"', "source.events_per_ms=5"])
    runtime = FakeRuntime(config)
    service = sensor_service.SensorService(runtime)  # type: ignore[arg-type]
    deadline = time.monotonic() + 30
    while not service._ended and time.monotonic() < deadline:
        time.sleep(0.01)
    runtime.stop_event.set()
    service.close()
    assert opened == [sensor_service.play_span_us(config)]
    assert service.error is None
    starts = runtime.published[runtime.keys.shot_start]
    assert [(s.shot_id, s.trigger_us, s.source) for s in starts] == [(0, 1_000_000, "hardware")]
    behis = runtime.published[runtime.keys.behi]
    assert [b.index for b in behis] == list(range(config.behi.count))
    # Five events per millisecond since the trigger, all of them in every window.
    assert [b.n_events for b in behis] == [5 * (b.end_us - 1_000_000) // 1000 for b in behis]
    # A kind with settings but no driver is refused with the known ones listed.
    monkeypatch.setattr(registry, "_OPENERS", {"sim": registry._OPENERS["sim"]})
    with pytest.raises(SourceError, match=r"source\.kind 'scripted' is not a known source.*sim"):
        registry.open_source(config, play_us=1000)


def test_the_registries_open_exactly_the_kinds_the_settings_allow() -> None:
    from services.sensor.sources.registry import source_kinds
    from services.sensor.triggers.registry import trigger_kinds
    from shared.config import TRIGGER_SETTINGS

    assert set(source_kinds()) == set(SOURCE_SETTINGS.kinds())
    assert set(trigger_kinds()) == set(TRIGGER_SETTINGS.kinds()) == {"source", "activity", "gpio"}


def test_sources_and_triggers_import_no_circle_and_no_other_service() -> None:
    import ast

    root = Path(__file__).resolve().parents[1]
    graph: dict[str, set[str]] = {}
    for package in ("sources", "triggers"):
        for path in (root / "services" / "sensor" / package).glob("*.py"):
            name = f"services.sensor.{package}.{path.stem}".removesuffix(".__init__")
            graph[name] = {
                node.module
                for node in ast.walk(ast.parse(path.read_text()))
                if isinstance(node, ast.ImportFrom) and node.module
            }
    assert {"services.sensor.sources.registry", "services.sensor.triggers.gpio"} <= set(graph)
    for name, imports in graph.items():
        others = {m for m in imports if m.startswith("services.") and "services.sensor" not in m}
        assert not others, (name, others)

    def reaches(start: str, target: str) -> bool:
        """Whether importing `start` imports `target` again, through any chain."""
        seen: set[str] = set()
        todo = list(graph.get(start, set()))
        while todo:
            module = todo.pop()
            if module == target:
                return True
            if module not in seen:
                seen.add(module)
                todo += graph.get(module, set())
        return False

    circles = [name for name in graph if reaches(name, name)]
    assert circles == []
    # The base modules know no implementation: the registries are the only place that does.
    assert not any(
        ".sources." in m and "base" not in m for m in graph["services.sensor.sources.base"]
    )


# -- the headline: a recording through the whole stack = the same events from memory --------


@pytest.mark.slow
def test_aedat4_replay_gives_the_commands_of_the_same_shots_from_memory(
    tmp_path: Path, tiny_onnx: Path
) -> None:
    import zenoh

    from evcatcher.testing.stack import Collector
    from shared.keys import Keys
    from shared.messages import RailCommand
    from tests.test_services import local_overrides, running

    rig = RigConfig()
    generate_dataset(tmp_path / "ds", rig=rig, shots=3, seed=11, progress=False)
    records = list(open_dataset(tmp_path / "ds"))
    gap_s = 0.3
    events, triggers = shots_timeline(records, gap_us=round(gap_s * 1e6))
    recording = tmp_path / "three.aedat4"
    write_aedat4(recording, events, triggers_us=triggers, width_px=W, height_px=H)

    def commands_of(source: dict[str, str]) -> list[RailCommand]:
        settings = {
            "infer.model_path": f'"{tiny_onnx}"',
            "behi.input_size_px": str(TINY_SIZE_PX),
            "estimate.mode": '"hardware"',
            **SMOKE_ESTIMATE,  # keep every command, late or unsure
            "source.replay_after": '["infer", "estimate", "actuate", "collector"]',
            **source,
        }
        overrides = local_overrides(
            free_port(), ["sensor", "infer", "estimate", "actuate"], **settings
        )
        with running(overrides, tmp_path=tmp_path / source["source.kind"].strip('"')) as host:
            assert isinstance(host.router, zenoh.Session)
            keys = Keys("sim")
            commands = Collector(host.router, keys.rail_command, RailCommand)
            # The replay starts once this collector is listening.
            token = host.router.liveliness().declare_token(keys.alive_of("collector", "test"))
            try:
                assert commands.wait(lambda items: len(items) >= 3, 60.0), commands.items
            finally:
                token.undeclare()
            return sorted(commands.items, key=lambda c: c.shot_id)

    replayed = commands_of({"source.kind": '"aedat4"', "source.path": f'"{recording}"'})
    from_memory = commands_of(
        {
            "source.kind": '"dataset"',
            "source.path": f'"{tmp_path / "ds"}"',
            "source.shot_gap_s": str(gap_s),
        }
    )
    assert [c.shot_id for c in replayed] == [c.shot_id for c in from_memory] == [0, 1, 2]
    for a, b in zip(replayed, from_memory, strict=True):
        assert a.target_x_m == pytest.approx(b.target_x_m, abs=1e-6)
