"""What the benchmarks share: ports, process memory, preconditions, and a bare zenoh hop.

A benchmark states what must have happened for its figures to mean something (the shots ran,
the messages were accepted) with `require`; `run` turns a failed precondition into a FAIL
line and exit status 1, so a bench that did not measure what it prints fails instead.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

# Shared with the tests (evcatcher/testing/stack.py); the benchmarks import them from here.
from evcatcher.testing.stack import free_port, rss_kib

__all__ = [
    "HOP_SCRIPT",
    "ROOT",
    "BenchError",
    "bare_hop_ms",
    "free_port",
    "percentiles",
    "require",
    "rss_kib",
    "run",
    "timed_ms",
]

ROOT = Path(__file__).resolve().parent.parent
HOP_SCRIPT = Path(__file__).resolve().parent / "zenoh_hop.py"


class BenchError(Exception):
    """A benchmark's precondition did not hold: what it would print is not a measurement."""


def require(condition: bool, message: str) -> None:
    """Fail the benchmark with `message` unless `condition` holds."""
    if not condition:
        raise BenchError(message)


def run(main: Callable[[], None]) -> int:
    """Run a benchmark's main: 0 when every precondition held, 1 (and a FAIL line) if not."""
    try:
        main()
    except BenchError as failure:
        print(f"FAIL: {failure}", file=sys.stderr)
        return 1
    return 0


def percentiles(values: npt.ArrayLike) -> tuple[float, float]:
    """(p50, p99) of values."""
    array = np.asarray(values, dtype=np.float64)
    return float(np.percentile(array, 50)), float(np.percentile(array, 99))


def timed_ms(
    call: Callable[[], object],
    *,
    runs: int,
    warmup: int,
    pace_s: float = 0.0,
    warm_lead_s: float = 0.0,
) -> npt.NDArray[np.float64]:
    """Wall time (ms, shape (runs,)) of each of `runs` calls, after `warmup` untimed ones.

    pace_s > 0 sleeps that long before each timed call, as a live stream spaces its calls
    (one BEHI every 10 ms): a call after an idle gap finds its caches cold, and on a shared
    2-core machine that makes it up to 3x slower than the same call back to back.
    warm_lead_s > 0 (with pace_s) makes one untimed call that long before each timed one: the
    same gap with the caches warm.
    """
    for _ in range(warmup):
        call()
    samples = np.empty(runs)
    for i in range(runs):
        if pace_s > 0 and warm_lead_s > 0:
            time.sleep(max(0.0, pace_s - warm_lead_s))
            call()
            time.sleep(warm_lead_s)
        elif pace_s > 0:
            time.sleep(pace_s)
        start = time.perf_counter()
        call()
        samples[i] = (time.perf_counter() - start) * 1e3
    return samples


def bare_hop_ms(
    endpoint: str, *, links: str, count: int, period_s: float = 0.002
) -> npt.NDArray[np.float64]:
    """One-way latency (ms, shape (count,)) of a bare zenoh put between two processes with the
    services' sessions on the host whose router listens on `endpoint` (e.g.
    "tcp/127.0.0.1:7447"), linked as network.links = `links` says: the same path a message
    takes between two services (peer to peer, or through the router), without their code.
    """
    receiver = subprocess.Popen(
        [sys.executable, str(HOP_SCRIPT), "receive", endpoint, links, str(count)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        sender = subprocess.run(
            [sys.executable, str(HOP_SCRIPT), "send", endpoint, links, str(count), str(period_s)],
            timeout=60 + count * period_s,
            check=False,
        )
        out, _ = receiver.communicate(timeout=30)
    finally:
        if receiver.poll() is None:
            receiver.kill()
            receiver.wait()
    require(sender.returncode == 0, f"the zenoh hop sender exited with {sender.returncode}")
    require(receiver.returncode == 0, f"the zenoh hop receiver exited with {receiver.returncode}")
    latencies = np.asarray(json.loads(out), dtype=np.float64)
    require(
        latencies.size >= count * 0.9,
        f"the bare zenoh hop delivered {latencies.size} of {count} messages",
    )
    return latencies
