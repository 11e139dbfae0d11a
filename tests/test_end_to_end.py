"""The whole stack as a user runs it: `evcatcher demo` with the shipped model."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from evcatcher.testing.stack import free_port

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
ENTITIES = {
    "/camera/behi",
    "/xt/shot/predictions",
    "/xt/shot/fit",
    "/xt/shot/fit_band",
    "/xt/shot/estimate",
    "/xt/shot/commit",
    "/xt/shot/truth",
    "/camera/marks/predicted_ball",
    "/camera/marks/true_ball",
    "/rail/carriage",
    "/latency/event_to_behi",
    "/latency/behi_to_predict",
    "/log",
}


def _demo(logs: Path, *args: str) -> str:
    """`evcatcher demo --seed 1` with `args` on a free port, logs in `logs`: its output."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "evcatcher.cli",
            "demo",
            "--seed",
            "1",
            "--logs",
            str(logs),
            "--set",
            f'hosts.local.network.listen=["{endpoint}"]',
            *args,
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def test_demo_catches_seeded_shots_and_records_them(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    recording = tmp_path / "demo.rrd"
    stdout = _demo(tmp_path / "logs", "--shots", "4", "--save", str(recording))
    caught = re.search(r"caught (\d+)/(\d+)", stdout)
    assert caught is not None, stdout
    assert caught.group(1) == caught.group(2) == "4", stdout
    assert "lost" not in stdout.split("caught")[1]
    # The total and each stage of the committing BEHI are reported.
    assert re.search(r"latency last event -> command: p50 [\d.]+ ms", stdout)
    stages = dict(re.findall(r"(\w+->\w+) ([\d.]+) ms", stdout))
    assert set(stages) == {"event->behi", "behi->predict", "predict->estimate", "estimate->command"}
    assert all(float(ms) > 0 for ms in stages.values()), stages
    paths = {str(chunk.entity_path) for chunk in RrdReader(recording).stream()}
    assert paths >= ENTITIES, f"missing {sorted(ENTITIES - paths)}"


def test_one_process_catches_the_same_shots_with_the_same_estimates(tmp_path: Path) -> None:
    """The host's `one_process` changes where the services run, not what they decide."""
    apart = _demo(tmp_path / "apart", "--shots", "3")
    together = _demo(tmp_path / "together", "--shots", "3", "--set", "hosts.local.one_process=true")
    rows = re.compile(r"^\s+(\d+)\s+[\d.]+\s+-?\d+mm\s+(-?\d+)mm", re.MULTILINE)
    assert len(rows.findall(apart)) == 3, apart
    assert rows.findall(together) == rows.findall(apart), (apart, together)
    assert "caught 3/3" in together, together
    assert (tmp_path / "together" / "actuate+estimate+infer+sensor.log").exists()
    assert not (tmp_path / "together" / "infer.log").exists()
