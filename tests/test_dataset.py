"""Shot datasets: write and read back, reproducible generation, refused files, the CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from evcatcher.cli import main
from services.sensor.dataset.format import (
    FORMAT_VERSION,
    DatasetError,
    DatasetWriter,
    ShotRecord,
    ShotTruth,
    labels_at,
    open_dataset,
    read_shot,
    records_equal,
    write_shot,
)
from services.sensor.dataset.generate import simulate_shot
from services.sensor.events import EVENT_DTYPE, make_events
from services.sensor.sim.camera import Camera
from shared.config import RigConfig, load_config

FAST = ["--set", "events.background_activity_hz=0", "--set", "events.hot_pixel_fraction=0"]


def hand_made_shot(*, frames: bool = True) -> ShotRecord:
    """A shot whose fit is x = 0.1 + 0.5 t, y = 3.4 - 10 t, z = 0.2 + t - 4.905 t^2."""
    rng = np.random.default_rng(7)
    n = 1000
    events = make_events(
        np.sort(rng.integers(900_000, 1_400_000, n)),
        rng.integers(0, 640, n),
        rng.integers(0, 480, n),
        rng.integers(0, 2, n),
    )
    mocap_t_us = 1_000_000 + 5_000 * np.arange(69, dtype=np.int64)
    t_s = (mocap_t_us - 1_000_000) * 1e-6
    coeffs = np.array([[0.0, 0.5, 0.1], [0.0, -10.0, 3.4], [-4.905, 1.0, 0.2]])
    pos = np.stack([np.polyval(c, t_s) for c in coeffs], axis=1)
    valid = np.ones(69, dtype=bool)
    valid[10:14] = False
    pos[~valid] = np.nan
    truth_t_us = 1_000_000 + 1_000 * np.arange(341, dtype=np.int64)
    return ShotRecord(
        index=0,
        source="sim",
        events=events,
        t_launch_us=1_000_000,
        trigger_us=1_001_000,
        mocap_t_us=mocap_t_us,
        mocap_pos_m=pos,
        mocap_valid=valid,
        fit_coeffs=coeffs,
        impact_t_us=1_340_000,
        impact_x_m=0.27,
        impact_z_m=0.0,
        truth=ShotTruth(
            t_us=truth_t_us,
            pos_m=rng.normal(size=(341, 3)),
            vel_mps=rng.normal(size=(341, 3)),
            impact_t_us=1_340_100,
            impact_m=np.array([0.27, 0.0, 0.01]),
            speed_mps=10.05,
            spin_rps=12.5,
            target_m=np.array([0.27, 0.0, 0.0]),
        ),
        frames_t_us=np.array([1_010_000, 1_023_000], dtype=np.int64) if frames else None,
        frames=rng.integers(0, 256, (2, 48, 64), dtype=np.uint8) if frames else None,
    )


def test_shot_round_trip_and_labels(tmp_path: Path) -> None:
    record = hand_made_shot()
    path = write_shot(tmp_path, record)
    assert path == tmp_path / "shots" / "shot_00000.npz"
    back = read_shot(path)
    assert records_equal(back, record)
    assert back.events.dtype == EVENT_DTYPE
    assert back.truth is not None
    assert back.truth.spin_rps == 12.5
    # Known answer: x = 0.1 + 0.5 t (t since launch), TTC = 1.34 s - t on the rig clock.
    x_m, ttc_s = labels_at(back, np.array([1_000_000, 1_100_000, 1_340_000]))
    np.testing.assert_allclose(x_m, [0.1, 0.15, 0.27], atol=1e-12)
    np.testing.assert_allclose(ttc_s, [0.34, 0.24, 0.0], atol=1e-12)
    # A shot without frames or truth (a recording) round-trips as well.
    bare = dataclasses.replace(
        record, source="recording", truth=None, frames=None, frames_t_us=None
    )
    again = read_shot(write_shot(tmp_path / "bare", bare))
    assert records_equal(again, bare)
    assert again.truth is None
    assert again.frames is None
    assert not records_equal(again, record)


def test_writer_refuses_inconsistent_shots(tmp_path: Path) -> None:
    record = hand_made_shot()
    wrong = dataclasses.replace(record, mocap_valid=record.mocap_valid[:-1])
    with pytest.raises(DatasetError, match=r"mocap_valid has shape \(68,\), expected \(69,\)"):
        write_shot(tmp_path, wrong)
    # A truth without its velocities names what is missing and where sizes disagree.
    assert record.truth is not None
    short_truth = dataclasses.replace(record.truth, vel_mps=record.truth.vel_mps[:, :2])
    with pytest.raises(
        DatasetError, match=r"truth_vel_mps has shape \(341, 2\), expected \(341, 3\)"
    ):
        write_shot(tmp_path, dataclasses.replace(record, truth=short_truth))
    floats = np.zeros(3, dtype=[("t", "<f8"), ("x", "<f8")])
    with pytest.raises(DatasetError, match="events has dtype"):
        write_shot(tmp_path, dataclasses.replace(record, events=floats))
    assert not (tmp_path / "shots" / "shot_00000.npz").exists()


def test_damaged_shot_files_are_named(tmp_path: Path) -> None:
    path = write_shot(tmp_path, hand_made_shot())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=r"shot_00000\.npz is corrupt or truncated"):
        read_shot(path)
    # A file with the right keys but other event fields.
    arrays = dict(np.load(write_shot(tmp_path / "b", hand_made_shot()), allow_pickle=False))
    arrays["events"] = np.zeros(4, dtype=[("t", "<f8"), ("x", "<i2"), ("y", "<i2"), ("p", "i1")])
    other = tmp_path / "other.npz"
    np.savez(other, **arrays)
    with pytest.raises(DatasetError, match=r"other\.npz: events has dtype"):
        read_shot(other)
    arrays["format_version"] = np.array(FORMAT_VERSION + 1)
    np.savez(other, **arrays)
    with pytest.raises(DatasetError, match=rf"other\.npz has format version {FORMAT_VERSION + 1}"):
        read_shot(other)
    np.savez(other, events=arrays["events"])
    with pytest.raises(
        DatasetError,
        match=r"other\.npz is not a shot file: missing format_version, index, t_launch_us",
    ):
        read_shot(other)


def _writer(path: Path, **kwargs: bool) -> DatasetWriter:
    return DatasetWriter(
        path, rig=RigConfig(), camera={"focal_px": 500.0}, seed=3, created_by="test", **kwargs
    )


def test_unfinished_run_is_not_a_dataset(tmp_path: Path) -> None:
    out = tmp_path / "run"
    writer = _writer(out)
    writer.add(hand_made_shot())
    (out / "shots" / "shot_00001.npz.partial").write_bytes(b"half a shot")
    # The writer was never closed: no manifest, so the directory is not taken for a dataset.
    with pytest.raises(
        DatasetError, match=r"no manifest\.json: an unfinished run left 1 finished and 1 partial"
    ):
        open_dataset(out)
    with pytest.raises(DatasetError, match=r"is not empty \(an unfinished run\?\); pass --force"):
        _writer(out)
    writer = _writer(out, force=True)
    writer.add(hand_made_shot())
    dataset = writer.close()
    assert len(dataset) == 1
    assert not list((out / "shots").glob("*.partial"))
    with pytest.raises(DatasetError, match="holds a dataset; pass --force"):
        _writer(out)


def test_appending_keeps_the_rig(tmp_path: Path) -> None:
    out = tmp_path / "real"
    for _ in range(2):
        writer = _writer(out, append=True)
        writer.add(hand_made_shot())
        dataset = writer.close()
    assert len(dataset) == 2
    assert [r.index for r in dataset] == [0, 1]
    assert dataset.manifest["seed"] == 3
    with pytest.raises(DatasetError, match="has other rig settings; use a new dataset"):
        DatasetWriter(
            out,
            rig=load_config(overrides=["seed=5"]),
            camera={"focal_px": 500.0},
            seed=None,
            created_by="test",
            append=True,
        )


def test_corrupt_manifest_is_named(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    writer = _writer(out)
    writer.add(hand_made_shot())
    writer.close()
    manifest = out / "manifest.json"
    good = manifest.read_text()
    manifest.write_text(good[: len(good) // 2])
    with pytest.raises(DatasetError, match=r"manifest\.json is corrupt"):
        open_dataset(out)
    data = json.loads(good)
    data["version"] = 99
    manifest.write_text(json.dumps(data))
    with pytest.raises(DatasetError, match=r"manifest\.json: format version 99"):
        open_dataset(out)
    data = json.loads(good)
    data["rig"]["launcher"]["speed_max_mps"] = 99.0
    manifest.write_text(json.dumps(data))
    with pytest.raises(DatasetError, match=r"launcher\.speed_max_mps"):
        open_dataset(out)
    data = json.loads(good)
    data["shot_count"] = 2
    manifest.write_text(json.dumps(data))
    with pytest.raises(DatasetError, match="shot_count is 2 but 1 shots are listed"):
        open_dataset(out)
    manifest.write_text(good)
    (out / "shots" / "shot_00000.npz").unlink()
    with pytest.raises(DatasetError, match=r"lists shots/shot_00000\.npz, which is missing"):
        open_dataset(out)


def test_a_dataset_of_an_earlier_version_still_opens(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A manifest holding a setting this version no longer has (one renamed since) opens,
    naming what it left out; a bad value of a setting it has is still refused."""
    out = tmp_path / "ds"
    writer = _writer(out)
    writer.add(hand_made_shot())
    writer.close()
    manifest = out / "manifest.json"
    data = json.loads(manifest.read_text())
    data["rig"]["events"]["retired_setting_hz"] = 3.0
    data["rig"]["launcher"]["speed_of_old"] = 1.0
    manifest.write_text(json.dumps(data))
    with caplog.at_level("WARNING", logger="evcatcher.dataset"):
        dataset = open_dataset(out)
    assert dataset.rig.launcher.speed_max_mps == RigConfig().launcher.speed_max_mps
    assert "events.retired_setting_hz" in caplog.text
    assert "launcher.speed_of_old" in caplog.text
    data["rig"]["launcher"]["speed_max_mps"] = 99.0
    manifest.write_text(json.dumps(data))
    with pytest.raises(DatasetError, match=r"launcher\.speed_max_mps"):
        open_dataset(out)


def _generate(out: Path, shots: int, *extra: str) -> int:
    return main(
        ["dataset", "generate", str(out), "--shots", str(shots), "--seed", "5", *FAST, *extra]
    )


def test_generate_is_reproducible_per_shot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _generate(tmp_path / "three", 3) == 0
    assert "wrote 3 shots" in capsys.readouterr().out
    assert _generate(tmp_path / "two", 2) == 0
    three, two = open_dataset(tmp_path / "three"), open_dataset(tmp_path / "two")
    assert len(three) == 3
    assert three.manifest["shot_count"] == 3
    assert three.seed == 5
    assert three.rig.events.background_activity_hz == 0
    for i in range(2):
        assert records_equal(two.shot(i), three.shot(i))
    # What was read back is what the simulator made.
    camera = Camera.from_dict(three.camera)
    assert records_equal(simulate_shot(three.rig, camera, seed=5, index=2), three.shot(2))
    shots = list(three)
    assert not records_equal(shots[0], shots[1])
    for record in shots:
        assert record.source == "sim"
        assert record.events.size > 1000
        assert record.truth is not None
        assert 7.0 <= record.truth.speed_mps <= 13.0
        # The quadratic fit of a flight with drag lands within 2 mm and 5 ms of the truth.
        assert abs(record.impact_x_m - float(record.truth.impact_m[0])) < 2e-3
        assert abs(record.impact_t_us - record.truth.impact_t_us) < 5_000
        assert record.t_launch_us < record.trigger_us < record.impact_t_us
    # Two processes make the same dataset, in the same order.
    assert _generate(tmp_path / "jobs", 3, "--jobs", "2") == 0
    parallel = open_dataset(tmp_path / "jobs")
    assert parallel.summaries == three.summaries
    for i in range(3):
        assert records_equal(parallel.shot(i), three.shot(i))
    assert _generate(tmp_path / "none", 1, "--jobs", "0") == 2
    assert "--jobs must be at least 1, got 0" in capsys.readouterr().err
    # Without --force an existing dataset is left alone.
    assert _generate(tmp_path / "two", 1) == 2
    assert "pass --force" in capsys.readouterr().err
    assert len(open_dataset(tmp_path / "two")) == 2
    assert _generate(tmp_path / "two", 1, "--force") == 0
    assert len(open_dataset(tmp_path / "two")) == 1


def test_show_writes_a_png(tmp_path: Path) -> None:
    assert _generate(tmp_path / "ds", 1) == 0
    png = tmp_path / "shot.png"
    assert main(["dataset", "show", str(tmp_path / "ds"), "--shot", "0", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000
    assert main(["dataset", "show", str(tmp_path / "ds"), "--shot", "4", "--out", str(png)]) == 2


def test_cli_names_bad_values(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _generate(tmp_path / "a", -2) == 2
    assert "--shots must be at least 1, got -2" in capsys.readouterr().err
    code = main(
        ["dataset", "generate", str(tmp_path / "b"), "--shots", "1", "--set", "events.speed=3"]
    )
    assert code == 2
    assert "events.speed: unknown setting" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    assert not (tmp_path / "b").exists()
    assert (
        main(["dataset", "show", str(tmp_path / "nothing"), "--out", str(tmp_path / "x.png")]) == 2
    )
    assert "dataset not found" in capsys.readouterr().err


def test_the_rail_and_the_verdict_round_trip_and_bad_ones_are_named(tmp_path: Path) -> None:
    record = dataclasses.replace(
        hand_made_shot(),
        rail_t_us=np.array([1_000_000, 1_010_000, 1_020_000], dtype=np.int64),
        rail_x_m=np.array([0.0, 0.05, 0.12]),
        verdict="missed",
    )
    back = read_shot(write_shot(tmp_path, record))
    assert records_equal(back, record)
    assert back.verdict == "missed"
    np.testing.assert_array_equal(back.rail_x_m, [0.0, 0.05, 0.12])
    assert record.summary("f")["verdict"] == "missed"
    # Without them a shot reads as before.
    plain = read_shot(write_shot(tmp_path / "plain", hand_made_shot()))
    assert plain.verdict is None
    assert plain.rail_t_us is None
    with pytest.raises(DatasetError, match=r"rail_x_m has shape \(2,\), expected \(3,\)"):
        write_shot(tmp_path / "c", dataclasses.replace(record, rail_x_m=np.zeros(2)))
    arrays = dict(np.load(write_shot(tmp_path / "d", record), allow_pickle=False))
    arrays["verdict"] = np.array("maybe")
    other = tmp_path / "other.npz"
    np.savez(other, **arrays)
    with pytest.raises(DatasetError, match=r"verdict is 'maybe', expected one of caught, missed"):
        read_shot(other)
