"""Every benchmark still runs and measures what it prints: each in its quick mode.

A bench asserts its own preconditions (bench/common.py `require`) and exits 1 when they do
not hold, so a bench whose messages were refused or whose shots never ran fails here, in
the suite, instead of printing figures of nothing. Timing targets are not checked here.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bench.common import timed_ms

ROOT = Path(__file__).resolve().parent.parent

QUICK = {
    "bench_pipeline.py": ["--quick"],
    "bench_dashboard.py": ["--quick"],
    "bench_load.py": ["--quick"],
    "bench_fuzz.py": ["--rounds", "1", "--per-key", "30"],
    "bench_gpu.py": ["--runs", "2", "--warmup", "1"],
    "bench_infer.py": ["--runs", "2", "--warmup", "1", "--sizes", "32", "--samples", "64"],
    "bench_estimate.py": [],
    "bench_planner.py": [],
    "bench_behi.py": [],
    "bench_events.py": [],
    "bench_sensor_ranges.py": ["--quick"],
}


def _run(script: str, args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(ROOT / "bench" / script), *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        check=False,
    )


def test_every_bench_is_covered() -> None:
    """A new bench gets its quick mode here too."""
    benches = {path.name for path in (ROOT / "bench").glob("bench_*.py")}
    assert benches == set(QUICK)


@pytest.mark.slow
@pytest.mark.parametrize("script", sorted(QUICK))
def test_bench_quick_mode_passes(script: str) -> None:
    result = _run(script, QUICK[script])
    assert result.returncode == 0, (
        f"{script} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    )
    assert "FAIL" not in result.stdout
    assert result.stdout.strip(), f"{script} printed nothing"


def test_a_bench_fails_when_its_precondition_does_not_hold() -> None:
    """bench/common.py's run() turns a failed require() into exit status 1 and a FAIL line."""
    code = (
        "import sys; sys.path.insert(0, '.');"
        "from bench.common import require, run;"
        "sys.exit(run(lambda: require(False, 'infer answered 0 of 5000 BEHIs')))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=False
    )
    assert result.returncode == 1
    assert "FAIL: infer answered 0 of 5000 BEHIs" in result.stderr


def test_the_hop_helper_refuses_missing_arguments_with_its_usage() -> None:
    """bench/zenoh_hop.py is run by bench/common.py; by hand without its arguments it says
    which are missing instead of raising."""
    result = _run("zenoh_hop.py", ["send", "tcp/127.0.0.1:7447"])
    assert result.returncode == 2
    assert "required: links, count, period_s" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.slow
def test_the_pipeline_bench_runs_the_services_in_one_process() -> None:
    result = _run("bench_pipeline.py", ["--quick", "--one-process"])
    assert result.returncode == 0, f"{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    assert result.stdout.startswith("services in one process"), result.stdout
    # Actuate's own figure came back through its stats: it took the commands in that process.
    handler = result.stdout.rsplit("command -> actuate's handler (its own p50): ", 1)[-1]
    assert float(handler.split()[0]) > 0, result.stdout


def test_a_paced_timing_with_a_warm_lead_makes_one_untimed_call_before_each_timed_one() -> None:
    calls: list[float] = []
    samples = timed_ms(
        lambda: calls.append(time.monotonic()), runs=3, warmup=2, pace_s=0.01, warm_lead_s=0.004
    )
    assert samples.shape == (3,)
    assert len(calls) == 2 + 2 * 3
    # Each timed call comes the lead after its untimed one, and the pace after the last call.
    paced = np.diff(calls[2:])
    assert np.all(paced[0::2] >= 0.004)
    assert np.all(paced[1::2] >= 0.006)
    plain: list[float] = []
    timed_ms(lambda: plain.append(0.0), runs=3, warmup=2, pace_s=0.004)
    assert len(plain) == 2 + 3
