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
from services.sensor.events import EVENT_DTYPE, Events, empty_events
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


def _events_between(t0_us: int, t1_us: int, every_us: int = 1000) -> Events:
    t = np.arange(t0_us, t1_us, every_us, dtype=np.int64)
    events = np.zeros(t.shape, dtype=EVENT_DTYPE)
    events["t_us"], events["x"], events["y"], events["p"] = t, 10, 20, 1
    return events


def test_the_recorder_waits_for_a_verdict_and_writes_what_is_open_at_the_end(
    tmp_path: Path,
) -> None:
    from services.sensor.recorder import ShotRecorder
    from services.sensor.sources.base import ShotTrigger
    from shared.config import RecordSettings
    from shared.messages import RailState, ShotResult, ShotTruth

    out = tmp_path / "rec"
    settings = RecordSettings(dir=str(out), window_s=0.1, verdict_wait_s=0.2)
    recorder = ShotRecorder(RigConfig(), settings)
    t0 = 10_000_000
    truth = ShotTruth(
        shot_id=5, speed_mps=10.0, impact_x_m=0.1, impact_z_m=0.2, impact_us=t0, trigger_us=t0
    )
    recorder.on_truth(truth)
    recorder.on_trigger(ShotTrigger(t_us=t0), shot_id=5)
    for k in range(12):
        recorder.on_rail_state(
            RailState(t_us=t0 - 60_000 + 20_000 * k, x_m=0.01 * k, v_mps=0.0, moving=False)
        )
    # The window (100 ms) has passed, the verdict not yet come: the judged shot waits.
    recorder.on_events(_events_between(t0 - 100_000, t0 + 150_000), t0 + 150_000)
    assert recorder.written == 0
    recorder.on_result(
        ShotResult(
            shot_id=5,
            caught=False,
            reason="missed",
            carriage_x_m=0.0,
            impact_x_m=0.1,
            target_x_m=None,
            estimate_x_m=None,
        )
    )
    recorder.on_events(_events_between(t0 + 150_000, t0 + 160_000), t0 + 160_000)
    # An unjudged shot (no truth) opens and the stack stops before its window has passed.
    recorder.on_trigger(ShotTrigger(t_us=t0 + 200_000), shot_id=6)
    recorder.on_events(_events_between(t0 + 160_000, t0 + 240_000), t0 + 240_000)
    recorder.close()
    assert recorder.written == 2
    dataset = open_dataset(out)
    first, second = dataset.shot(0), dataset.shot(1)
    assert first.verdict == "missed"
    assert first.trigger_us == t0
    # events.lead_s (50 ms) before the trigger to the window's end, one event per ms.
    assert first.events["t_us"].min() == t0 - 50_000
    assert first.events["t_us"].max() == t0 + 99_000
    assert first.rail_t_us is not None
    np.testing.assert_array_equal(first.rail_t_us, t0 - 40_000 + 20_000 * np.arange(7))
    assert second.verdict is None
    assert second.events["t_us"].max() == t0 + 239_000  # cut at the stop
    report = json.loads((out / "collect.json").read_text())["shots"]
    assert [e["verdict"] for e in report] == ["missed", "none"]
    assert report[0]["truth"]["speed_mps"] == 10.0
