"""`evcatcher collect`: simulated shots fired, cut around their trigger, resumable; a dead rig named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from evcatcher.cli import main
from services.sensor.collect import CollectError, ShotLog, collect_shots
from services.sensor.dataset.format import open_dataset
from services.sensor.dataset.generate import simulate_shot
from services.sensor.events import empty_events
from services.sensor.sim.camera import Camera
from services.sensor.sources.base import EventSource, SourceBatch
from services.sensor.triggers.base import TriggerInput
from shared.config import RigConfig

FAST = ["--set", "launcher.speed_min_mps=15", "--set", "launcher.speed_max_mps=15"]


def test_collect_fires_cuts_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "shots"
    args = ["collect", str(out), "--seed", "4", "--window-s", "0.5", *FAST]
    assert main([*args, "--shots", "1"]) == 0
    assert main([*args, "--shots", "2"]) == 0
    assert "holds 2 shots (1 collected by this run)" in capsys.readouterr().out
    dataset = open_dataset(out)
    assert len(dataset) == 2
    assert dataset.manifest["created_by"] == "evcatcher collect"
    report = json.loads((out / "collect.json").read_text())["shots"]
    assert [e["index"] for e in report] == [0, 1]
    assert all(e["verdict"] == "none" and "truth" in e for e in report)
    rig = dataset.rig
    camera = Camera.from_settings(rig.camera, rig_seed=rig.seed)
    for index in range(2):
        got = dataset.shot(index)
        assert np.isnan(got.fit_coeffs).all()
        assert got.impact_t_us == -1
        # The simulated launcher fired shot (seed 4, index): the same events, on the wall clock.
        want = simulate_shot(rig, camera, seed=4, index=index)
        t = want.events["t_us"] - want.trigger_us
        kept = want.events[(t >= -50_000) & (t < 500_000)]
        assert got.events.shape == kept.shape
        np.testing.assert_array_equal(got.events["x"], kept["x"])
        offset = got.trigger_us - want.trigger_us
        np.testing.assert_array_equal(got.events["t_us"] - offset, kept["t_us"])
        truth = report[index]["truth"]
        assert want.truth is not None
        assert truth["impact_us"] - offset == want.truth.impact_t_us


class _Silent(EventSource):
    width_px, height_px = 640, 480

    def read(self, timeout_s: float) -> SourceBatch:
        return SourceBatch(events=empty_events(), until_us=0)

    def close(self) -> None:
        pass


class _NoTrigger(TriggerInput):
    def poll(self, batch: SourceBatch) -> list:  # type: ignore[type-arg]
        return []

    def close(self) -> None:
        pass


def test_a_rig_that_sends_nothing_is_named(tmp_path: Path) -> None:
    with pytest.raises(CollectError, match="no events or trigger"):
        collect_shots(
            tmp_path / "out",
            config=RigConfig(),
            source=_Silent(),
            trigger=_NoTrigger(),
            shots=1,
            window_s=0.5,
            progress=False,
            stall_s=0.3,
        )


def test_a_corrupt_report_is_named_and_left_alone(tmp_path: Path) -> None:
    out = tmp_path / "shots"
    assert (
        main(["collect", str(out), "--seed", "4", "--window-s", "0.3", "--shots", "1", *FAST]) == 0
    )
    report = out / "collect.json"
    report.write_text('{"shots": [')
    with pytest.raises(CollectError, match=r"collect\.json is corrupt"):
        ShotLog(out, config=open_dataset(out).rig)
    assert report.read_text() == '{"shots": ['
    assert len(open_dataset(out)) == 1
