"""Other cameras' recordings: real Prophesee and Event Stream files, the HDF5 layouts, fitting
another sensor size into the rig's camera (calibration included), the file source, and the
dataset commands on them."""

from __future__ import annotations

import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from evcatcher.cli import main
from services.sensor.dataset.format import open_dataset
from services.sensor.dataset.generate import generate_dataset
from services.sensor.dataset.importer import MocapSamples, import_recording, write_mocap_csv
from services.sensor.dataset.recordings import RecordingError, fit_recording, read_recording
from services.sensor.events import Events, make_events
from services.sensor.reframe import fit_reframe, fitted_camera
from services.sensor.sources.base import SourceBatch, SourceError
from services.sensor.sources.file import FileSource
from shared.config import (
    CameraSettings,
    ConfigError,
    RecordingFitSettings,
    RigConfig,
    load_config,
    parse_config,
)
from tests.test_sources import FakeClock, check_watermarks, drain, joined

# The real recordings beside the repository (../shared/samples from its root; CI lays a copy
# of shared/ beside its clone too).
SAMPLES = (Path(__file__).resolve().parents[1] / ".." / "shared" / "samples").resolve()
EVT2 = "prophesee-gen3-evt2.raw"
EVT3 = "prophesee-evt3.raw"
ES = "davis-dvs.es"


def sample(name: str) -> Path:
    """A sample recording; a missing folder fails the test, saying where it was looked for."""
    path = SAMPLES / name
    if not path.is_file():
        pytest.fail(
            f"the real recordings are missing: {path.resolve()} (expected ../shared/samples "
            "beside the repository, with its README.md)"
        )
    return path


@pytest.fixture(scope="module")
def evt2() -> Events:
    return read_recording(sample(EVT2)).events


# -- reading real files ------------------------------------------------------------------


def test_real_prophesee_and_event_stream_files_are_read() -> None:
    gen3 = read_recording(sample(EVT2))
    # The README's figures: a Gen3 sensor, 640x480, 96 ms, about 521 k events.
    assert gen3.format == "Prophesee EVT 2.0"
    # No geometry line: the size of the sensor its plugin name (hal_plugin_gen3_fx3) names.
    assert (gen3.width_px, gen3.height_px, gen3.size_from) == (640, 480, "plugin")
    assert gen3.events.shape[0] == 521_252
    span_us = int(gen3.events["t_us"][-1]) - int(gen3.events["t_us"][0])
    assert 95_000 < span_us < 97_000
    evt3 = read_recording(sample(EVT3))
    assert evt3.format == "Prophesee EVT 3.0"
    assert (evt3.width_px, evt3.height_px, evt3.size_from) == (1280, 720, "plugin")  # Gen4.1
    assert evt3.events.shape[0] == 219_596
    es = read_recording(sample(ES))
    assert (es.format, es.width_px, es.height_px, es.size_from) == (
        "Event Stream",
        320,
        240,
        "file",
    )
    assert es.events.shape[0] == 473_225
    for recording in (gen3, evt3, es):
        on = float(recording.events["p"].mean())
        assert 0.0 < on < 1.0  # both polarities decoded
        assert np.all(np.diff(recording.events["t_us"]) >= 0)
    assert "640x480 px (from its plugin name), 521252 events over 95.9 ms" in gen3.describe()


def test_a_stated_size_is_used_and_a_wrong_one_refused() -> None:
    gen3 = read_recording(sample(EVT2), size_px=(640, 480))
    assert gen3.size_from == "setting"
    with pytest.raises(
        RecordingError,
        match=r"prophesee-gen3-evt2\.raw is not a readable Prophesee EVT 2\.0 file: .*overflow",
    ):
        read_recording(sample(EVT2), size_px=(320, 240))


def _with_header(tmp_path: Path, plugin: bytes | None, *, body_bytes: int) -> Path:
    """The EVT 2.0 sample's header with its plugin line replaced (None: dropped) and the
    first body_bytes of its events (whole 4-byte words)."""
    data = sample(EVT2).read_bytes()
    lines, rest = [], data
    while rest.startswith(b"%"):
        line, rest = rest.split(b"\n", 1)
        lines.append(line)
    header = [
        line if not line.startswith(b"% plugin_name") else b"% plugin_name " + plugin
        for line in lines
        if plugin is not None or not line.startswith(b"% plugin_name")
    ]
    path = tmp_path / f"{(plugin or b'none').decode()}.raw"
    path.write_bytes(b"\n".join(header) + b"\n" + rest[: body_bytes // 4 * 4])
    return path


def test_a_prophesee_file_without_geometry_takes_its_plugins_sensor_size(tmp_path: Path) -> None:
    # A short recording's events do not reach the sensor's edges: the extent would be short.
    short = _with_header(tmp_path, b"hal_plugin_gen3_fx3", body_bytes=100_000)
    without = _with_header(tmp_path, None, body_bytes=100_000)
    by_events = read_recording(without)
    assert by_events.size_from == "events"
    assert by_events.width_px < 640 or by_events.height_px < 480
    recording = read_recording(short)
    assert (recording.width_px, recording.height_px, recording.size_from) == (640, 480, "plugin")
    assert recording.events.shape == by_events.events.shape
    # An HD plugin's name gives 1280x720 to the same VGA events; the setting comes first.
    hd = read_recording(_with_header(tmp_path, b"hal_plugin_imx636_evk4", body_bytes=100_000))
    assert (hd.width_px, hd.height_px, hd.size_from) == (1280, 720, "plugin")
    stated = read_recording(short, size_px=(800, 600))
    assert (stated.width_px, stated.height_px, stated.size_from) == (800, 600, "setting")
    # A plugin not in the table, or one naming a sensor the events do not fit: the extent.
    unknown = read_recording(_with_header(tmp_path, b"hal_plugin_new_sensor", body_bytes=100_000))
    assert (unknown.width_px, unknown.height_px, unknown.size_from) == (
        by_events.width_px,
        by_events.height_px,
        "events",
    )
    small = read_recording(_with_header(tmp_path, b"hal_plugin_genx320_mp", body_bytes=100_000))
    assert small.size_from == "events"


def test_unreadable_recordings_are_refused_with_the_file_named(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"recording not found: .*absent\.raw"):
        read_recording(tmp_path / "absent.raw")
    garbage = tmp_path / "garbage.es"
    garbage.write_bytes(b"not an event stream" * 10)
    with pytest.raises(RecordingError, match=r"garbage\.es is not a readable Event Stream file"):
        read_recording(garbage)
    empty = tmp_path / "empty.raw"
    empty.write_bytes(b"% evt 2.0\n% end\n")
    with pytest.raises(RecordingError, match=r"empty\.raw holds no events"):
        read_recording(empty)
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(RecordingError, match=r"notes\.h5 is not a readable HDF5 recording"):
        read_recording(text)
    with pytest.raises(RecordingError, match=r"not a recording this reads"):
        read_recording(tmp_path / "clip.mp4")


# -- HDF5 layouts, filled with the real Gen3 events ---------------------------------------


def _write_layouts(path: Path, events: Events, layout: str) -> None:
    t, x, y, p = events["t_us"], events["x"], events["y"], events["p"]
    with h5py.File(path, "w") as handle:
        if layout == "dsec":
            group = handle.create_group("events")
            offset = int(t[0])
            group["t"], group["x"], group["y"], group["p"] = t - offset, x, y, p
            handle["t_offset"] = offset
        elif layout == "event_utils":
            group = handle.create_group("events")
            group["ts"], group["xs"], group["ys"] = t / 1e6, x, y
            group["ps"] = np.where(p > 0, 1, -1).astype(np.int8)
            handle.attrs["sensor_resolution"] = (480, 640)
        elif layout == "prophesee":
            dtype = np.dtype([("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
            table = np.empty(events.shape[0], dtype=dtype)
            table["x"], table["y"], table["p"], table["t"] = x, y, p, t
            handle.create_group("CD").create_dataset("events", data=table)
            handle["CD"].attrs["geometry"] = "640x480"
        elif layout == "mvsec":
            data = np.stack([x, y, t / 1e6, np.where(p > 0, 1.0, -1.0)], axis=1)
            handle.create_dataset("davis/left/events", data=data)
        else:
            handle["t"], handle["x"], handle["y"], handle["polarity"] = t, x, y, p


@pytest.mark.parametrize("layout", ["dsec", "event_utils", "prophesee", "mvsec", "root"])
def test_hdf5_layouts_give_the_same_events(tmp_path: Path, evt2: Events, layout: str) -> None:
    path = tmp_path / f"{layout}.h5"
    _write_layouts(path, evt2, layout)
    recording = read_recording(path)
    assert (recording.width_px, recording.height_px) == (640, 480)
    assert recording.size_from == ("events" if layout in ("dsec", "mvsec", "root") else "file")
    assert np.array_equal(recording.events[["x", "y", "p"]], evt2[["x", "y", "p"]])
    # Times in seconds (float64) come back to the microsecond.
    assert np.max(np.abs(recording.events["t_us"] - evt2["t_us"])) <= (
        1 if layout in ("event_utils", "mvsec") else 0
    )


def test_an_unknown_hdf5_layout_lists_the_known_ones(tmp_path: Path) -> None:
    path = tmp_path / "frames.h5"
    with h5py.File(path, "w") as handle:
        handle["images"] = np.zeros((2, 4, 4))
    with pytest.raises(RecordingError, match=r"no events in a known HDF5 layout.*CD/events"):
        read_recording(path)


# -- another sensor size into the rig's camera --------------------------------------------


def test_centre_crops_and_pads_one_pixel_per_pixel() -> None:
    crop = fit_reframe((1280, 720), (640, 480), "centre")
    assert crop.offset_px == (-320.0, -120.0)
    events = make_events([1, 2, 3, 4], [320, 319, 959, 960], [120, 120, 599, 300], [1, 0, 1, 1])
    out = crop.apply(events)
    assert out[["t_us", "x", "y"]].tolist() == [(1, 0, 0), (3, 639, 479)]
    pad = fit_reframe((320, 240), (640, 480), "centre")
    assert pad.apply(make_events([5], [0], [239], [0]))[["x", "y", "p"]].tolist() == [(160, 359, 0)]


def test_scale_merges_or_repeats_pixels_and_keeps_the_order() -> None:
    down = fit_reframe((1280, 720), (640, 480), "scale")
    assert (down.scale, down.offset_px) == (0.5, (0.0, 60.0))
    out = down.apply(make_events([1, 2, 3], [0, 1, 1279], [0, 1, 719], [1, 1, 0]))
    assert out[["x", "y"]].tolist() == [(0, 60), (0, 60), (639, 419)]
    up = fit_reframe((320, 240), (640, 480), "scale")
    out = up.apply(make_events([7, 9], [10, 319], [5, 239], [1, 0]))
    # Each recorded pixel covers 2 x 2 rig pixels: one event on each, in time order.
    assert out["t_us"].tolist() == [7] * 4 + [9] * 4
    assert sorted(out[["x", "y"]].tolist()[:4]) == [(20, 10), (20, 11), (21, 10), (21, 11)]
    assert sorted(out[["x", "y"]].tolist()[4:]) == [(638, 478), (638, 479), (639, 478), (639, 479)]
    # A ratio that is not an integer: each rig pixel whose centre lies on the scaled view
    # gets exactly one event of a filled sensor, the others none.
    odd = fit_reframe((346, 260), (640, 480), "scale")
    xx, yy = np.meshgrid(np.arange(346), np.arange(260))
    full = odd.apply(make_events(np.zeros(xx.size), xx.ravel(), yy.ravel(), np.ones(xx.size)))
    covered = np.zeros((480, 640), dtype=np.int64)
    np.add.at(covered, (full["y"], full["x"]), 1)
    (ox, oy), s = odd.offset_px, odd.scale
    cols = (np.arange(640) + 0.5 >= ox) & (np.arange(640) + 0.5 < ox + s * 346)
    rows = (np.arange(480) + 0.5 >= oy) & (np.arange(480) + 0.5 < oy + s * 260)
    assert np.array_equal(covered, np.outer(rows, cols).astype(np.int64))
    assert cols.sum() > 630
    assert rows.sum() > 470


@pytest.mark.parametrize("mode", ["centre", "scale"])
@pytest.mark.parametrize("size", [(1280, 720), (346, 260), (320, 240)])
def test_the_fitted_calibration_projects_where_the_events_land(
    mode: str, size: tuple[int, int]
) -> None:
    rig = CameraSettings()
    reframe = fit_reframe(size, (rig.width_px, rig.height_px), mode)  # type: ignore[arg-type]
    focal, principal = 1.7 * rig.focal_px, (size[0] * 0.52, size[1] * 0.47)
    camera = fitted_camera(rig, reframe, recorded_focal_px=focal, recorded_principal_px=principal)
    assert (camera.width_px, camera.height_px) == (640, 480)
    assert camera.position_m == rig.position_m
    rng = np.random.default_rng(3)
    for x_m, y_m, z_m in rng.uniform([-0.3, -0.2, 1.0], [0.3, 0.2, 4.0], size=(20, 3)):
        # A point seen by the recording camera, and where its pixel goes on the rig's grid.
        u, v = principal[0] + focal * x_m / z_m, principal[1] + focal * y_m / z_m
        fitted = reframe.point(u, v)
        expected = (
            camera.principal_px[0] + camera.focal_px * x_m / z_m,
            camera.principal_px[1] + camera.focal_px * y_m / z_m,
        )
        assert fitted == pytest.approx(expected, abs=1e-9)
    # Without the recording's intrinsics: the rig's focal length, the sensor's centre.
    assumed = fitted_camera(rig, reframe)
    assert assumed.focal_px == pytest.approx(rig.focal_px * reframe.scale)
    if mode == "centre" and size == (1280, 720):
        assert assumed.principal_px == (319.5, 239.5)


# -- the file source -------------------------------------------------------------------------


def file_config(path: Path, **source: object) -> RigConfig:
    return parse_config({"source": {"kind": "file", "path": str(path), **source}})


def test_file_source_replays_a_larger_sensor_cropped_into_the_rig() -> None:
    path = sample(EVT3)
    recording = read_recording(path)
    for pace in ("fast", "recorded"):
        clock = FakeClock()
        source = FileSource(file_config(path, pace=pace), clock=clock, sleep=clock.sleep)
        assert not source.has_trigger
        assert (source.width_px, source.height_px) == (640, 480)
        start_us = clock.now_us
        batches = drain(source, timeout_s=0.001, clock=clock if pace == "recorded" else None)
        check_watermarks(batches)
        replayed = joined(batches)
        t, x, y = (recording.events[k].astype(np.int64) for k in ("t_us", "x", "y"))
        inside = (x >= 320) & (x < 960) & (y >= 120) & (y < 600)
        assert replayed.shape[0] == int(inside.sum()) > 10_000
        assert np.array_equal(replayed["t_us"], t[inside] - t[0] + start_us)
        assert np.array_equal(replayed["x"], x[inside] - 320)
        assert np.array_equal(replayed["y"], y[inside] - 120)
        if pace == "recorded":
            assert clock.now_us >= int(replayed["t_us"][-1])
        else:
            assert clock.now_us == start_us


def test_file_source_is_opened_by_kind_and_refuses_bad_files(tmp_path: Path) -> None:
    from services.sensor.sources.registry import open_source

    source = open_source(file_config(sample(ES), reframe="scale", pace="fast"), play_us=120_000)
    assert isinstance(source, FileSource)
    assert source.reframe.scale == 2.0
    assert source.camera.focal_px == 1000.0
    # Fast: the 1 s recording is handed over 10 ms at a time, as a camera would deliver it.
    batch: SourceBatch = source.read(0.0)
    first_us = int(batch.events["t_us"][0])
    assert batch.events.size > 0
    assert (batch.until_us - first_us, batch.ended) == (10_000, False)
    with pytest.raises(ConfigError, match=r"source\.path: needed, not set"):
        parse_config({"source": {"kind": "file"}})
    with pytest.raises(SourceError, match=r"source\.path: recording not found: .*gone\.raw"):
        FileSource(file_config(tmp_path / "gone.raw"))
    garbage = tmp_path / "bad.es"
    garbage.write_bytes(b"x" * 64)
    with pytest.raises(SourceError, match=r"bad\.es is not a readable Event Stream file"):
        FileSource(file_config(garbage))


def test_sensor_process_refuses_an_unreadable_recording_before_joining_the_rig(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from services.sensor.service import main as sensor_main
    from shared.cli import run_main

    garbage = tmp_path / "bad.es"
    garbage.write_bytes(b"x" * 64)
    argv = ["--set", 'source.kind="file"', "--set", f'source.path="{garbage}"']
    argv += ["--set", 'trigger.kind="activity"']
    assert run_main(lambda: sensor_main(argv), service="sensor") == 2
    assert "bad.es is not a readable Event Stream file" in capsys.readouterr().err


# -- the dataset commands ------------------------------------------------------------------


def test_convert_fits_a_real_recording_and_stores_its_calibration(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "evt3.npz"
    assert main(["dataset", "convert", str(sample(EVT3)), str(out), "--reframe", "scale"]) == 0
    printed = capsys.readouterr().out
    assert "Prophesee EVT 3.0, 1280x720 px" in printed
    assert "fitted into 640x480 by 'scale'" in printed
    assert "focal_px = 250.00, principal_px = [319.50, 239.50]" in printed
    with np.load(out) as data:
        assert (int(data["width_px"]), int(data["height_px"])) == (640, 480)
        assert float(data["focal_px"]) == 250.0
        assert data["events"].shape[0] == 219_596  # shrinking keeps every event
        assert int(data["events"]["y"].min()) >= 60  # padded above and below
    # And on to AEDAT4, which the aedat4 source replays.
    aedat = tmp_path / "evt3.aedat4"
    assert main(["dataset", "convert", str(out), str(aedat)]) == 0
    hdf5 = tmp_path / "gen3.h5"
    _write_layouts(hdf5, read_recording(sample(EVT2)).events, "prophesee")
    assert main(["dataset", "convert", str(hdf5), str(tmp_path / "gen3.aedat4")]) == 0
    assert main(["dataset", "convert", str(sample(ES)), str(tmp_path / "x.mp4")]) == 2


def test_import_of_a_recording_at_twice_the_resolution_keeps_labels_and_calibration(
    tmp_path: Path,
) -> None:
    rig = load_config(overrides=["events.background_activity_hz=0", "events.hot_pixel_fraction=0"])
    generate_dataset(tmp_path / "sim", rig=rig, shots=1, seed=7, progress=False)
    original = open_dataset(tmp_path / "sim").shot(0)
    # The same shot as a 1280x960 camera with twice the focal length would record it.
    events = original.events.copy()
    events["x"] *= 2
    events["y"] *= 2
    hdf5 = tmp_path / "big.h5"
    with h5py.File(hdf5, "w") as handle:
        for name in ("t_us", "x", "y", "p"):
            handle[f"events/{name.removesuffix('_us')}"] = events[name]
        handle.attrs["width"], handle.attrs["height"] = 1280, 960
    csv = tmp_path / "ball.csv"
    write_mocap_csv(
        csv,
        MocapSamples(
            t_s=(original.mocap_t_us * 1e-6).astype(np.float64),
            pos_m=original.mocap_pos_m,
            valid=original.mocap_valid,
        ),
    )
    cx, cy = rig.camera.principal_px
    big = RecordingFitSettings(
        reframe="scale",
        recorded_focal_px=2 * rig.camera.focal_px,
        recorded_principal_px=(2 * cx + 0.5, 2 * cy + 0.5),
    )
    assert fit_recording(hdf5, rig=rig, fit=big).reframe.scale == 0.5
    dataset, record = import_recording(
        tmp_path / "real",
        recording=hdf5,
        mocap_csv=csv,
        offset_s=0.0,
        trigger_us=original.trigger_us,
        rig=rig,
        fit=big,
    )
    # Back on the rig's grid, the same events; the calibration is the rig's own again.
    t = original.events["t_us"]
    start_us = record.t_launch_us - round(rig.events.lead_s * 1e6)
    end_us = record.impact_t_us + round(rig.events.tail_s * 1e6)
    np.testing.assert_array_equal(record.events, original.events[(t >= start_us) & (t <= end_us)])
    assert dataset.rig.camera.focal_px == rig.camera.focal_px
    assert dataset.rig.camera.principal_px == rig.camera.principal_px
    assert abs(record.impact_x_m - original.impact_x_m) < 1e-5
    # Without the recording's intrinsics the dataset states the assumed ones.
    assumed, _ = import_recording(
        tmp_path / "assumed",
        recording=hdf5,
        mocap_csv=csv,
        offset_s=0.0,
        trigger_us=original.trigger_us,
        rig=rig,
        fit=RecordingFitSettings(reframe="scale"),
    )
    assert assumed.rig.camera.focal_px == rig.camera.focal_px / 2


def test_a_recording_at_twice_the_resolution_gives_the_sensor_the_same_behis(
    tmp_path: Path,
) -> None:
    """The file kind through the sensor service: shots recorded by a 1280x960 camera, scaled
    into the rig's 640x480, start at the same activity triggers and give the same BEHIs as
    the same shots from memory."""
    from services.sensor.service import SensorService
    from services.sensor.sources.dataset import DatasetSource, shot_span_us, shots_timeline
    from tests.test_sources import FakeRuntime

    rig = load_config(overrides=["events.background_activity_hz=0", "events.hot_pixel_fraction=0"])
    generate_dataset(tmp_path / "ds", rig=rig, shots=2, seed=11, progress=False)
    records = list(open_dataset(tmp_path / "ds"))
    gap_s = 1.2  # beyond the activity trigger's 1 s hold-off
    events, _ = shots_timeline(records, gap_us=round(gap_s * 1e6))
    recording = tmp_path / "big.h5"
    with h5py.File(recording, "w") as handle:
        handle["events/t"] = events["t_us"]
        handle["events/x"] = events["x"].astype(np.int64) * 2
        handle["events/y"] = events["y"].astype(np.int64) * 2
        handle["events/p"] = events["p"]
        handle.attrs["width"], handle.attrs["height"] = 1280, 960

    def behis_of(source: dict[str, object], *, start_us: int) -> tuple[list[object], list[object]]:
        config = parse_config(
            {
                "source": {"pace": "fast", **source},
                "trigger": {"kind": "activity"},
            }
        )
        clock = FakeClock(start_us)
        opened = (
            FileSource(config, clock=clock, sleep=clock.sleep)
            if source["kind"] == "file"
            else DatasetSource(config, clock=clock, sleep=clock.sleep)
        )
        runtime = FakeRuntime(config)
        service = SensorService(runtime, source=opened)  # type: ignore[arg-type]
        deadline = time.monotonic() + 30
        while not service._ended and time.monotonic() < deadline:
            time.sleep(0.01)
        runtime.stop_event.set()
        service.close()
        assert service.error is None
        return runtime.published[runtime.keys.shot_start], runtime.published[runtime.keys.behi]

    # Both replays put the same event at the same host time: the dataset source starts at a
    # shot's first time (its trigger may come before its first event), the file at its first
    # event.
    start_us = 1_700_000_000_000_000
    first_event_us = start_us + int(records[0].events["t_us"][0]) - shot_span_us(records[0])[0]
    starts, behis = behis_of(
        {"kind": "file", "path": str(recording), "reframe": "scale"}, start_us=first_event_us
    )
    memory_starts, memory_behis = behis_of(
        {"kind": "dataset", "path": str(tmp_path / "ds"), "shot_gap_s": gap_s}, start_us=start_us
    )
    assert [(s.shot_id, s.trigger_us) for s in starts] == [
        (s.shot_id, s.trigger_us) for s in memory_starts
    ]
    assert len(starts) == 2
    assert len(behis) == len(memory_behis) == 2 * rig.behi.count
    for a, b in zip(behis, memory_behis, strict=True):
        assert (a.shot_id, a.index, a.end_us, a.n_events) == (
            b.shot_id,
            b.index,
            b.end_us,
            b.n_events,
        )
        assert a.n_events > 0
        assert a.bits == b.bits


# -- real recordings as negatives ----------------------------------------------------------


def test_real_recordings_give_negative_windows_in_the_rigs_behis() -> None:
    from services.sensor.samples import recording_negative_sampleset

    config = RigConfig()
    events = read_recording(sample(EVT2)).events
    span_us = int(events["t_us"][-1] - events["t_us"][0])
    built = recording_negative_sampleset(
        [sample(EVT2)], config=config, count=12, step_s=0.02, progress=False
    )
    windows = span_us // 20_000 + 1  # a trigger every 20 ms from the first event
    assert built.shot_kinds() == [f"recording:{EVT2}"] * windows
    size = config.behi.input_size_px
    assert built.inputs.shape == (windows * 12, config.behi.channels, size, size)
    assert not built.present.any()
    # The streaks of the Prophesee clip reach the crop: these are not empty images.
    assert built.inputs[:12].reshape(12, -1).sum(axis=1).min() > 0
    assert np.allclose(built.elapsed_s[:12], np.arange(1, 13) * config.behi.period_s)


def test_recording_negatives_refuse_nothing_to_read(tmp_path: Path) -> None:
    from services.sensor.samples import recording_negative_sampleset
    from services.sensor.sim.negatives import NegativeError

    with pytest.raises(NegativeError, match="at least one recording"):
        recording_negative_sampleset([], config=RigConfig(), progress=False)
    broken = tmp_path / "broken.raw"
    broken.write_bytes(b"% evt 3.0\n% end\n\x00\x01")
    with pytest.raises(RecordingError, match=r"broken\.raw"):
        recording_negative_sampleset([broken], config=RigConfig(), progress=False)


def test_dataset_negatives_writes_a_recordings_windows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from shared.sampleset import load_sampleset

    out = tmp_path / "real.npz"
    argv = ["dataset", "negatives", str(out), "--recording", str(sample(EVT3)), "--count", "5"]
    assert main(argv) == 0
    assert f"to {out}" in capsys.readouterr().out
    written = load_sampleset(out)
    assert set(written.shot_kinds()) == {f"recording:{EVT3}"}
    assert len(written) == 5 * len(written.shot_kinds())
