"""Pipeline overhead over zenoh, inference excluded: last event of a window -> rail command.

The real processes run on loopback behind a router: the sensor (simulated camera, events
played on the wall clock), infer, estimate and actuate, in the hardware trigger mode. To
leave inference out, infer serves a tiny network on 16 x 16 BEHIs (about 0.05 ms per BEHI,
printed below): everything else — closing the 12th window, building, packing and publishing
the BEHI, the hop to infer, publishing the prediction, the estimate and policy, the command —
is the real path. For each of >= 200 shots this script times from the close of the 12th
window (the instant its last event was delivered) to the rail command arriving at a
subscriber on the command key, the hop the actuate service listens on.
Target on this 2-core machine: <= 2 ms p50, <= 5 ms p99.
"""

from __future__ import annotations

import socket
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from evcatcher.launch import Host
from services.infer.smoke import smoke_model
from shared.config import load_config
from shared.keys import Keys
from shared.messages import FireShot, RailCommand, ServiceStats
from shared.session import now_ns
from shared.wire import decode, encode

SHOTS = 200
# Per-stage latencies of every command (ms), from its stamps.
stages: dict[str, list[float]] = {}
SIZE_PX = 16
# Reasons of the hold / centre commands the estimate sent instead of a catch.
safe_commands: list[str] = []


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def measure(model: Path) -> tuple[np.ndarray, dict[str, float]]:
    overrides = [
        f'hosts.local.network.listen=["tcp/127.0.0.1:{_free_port()}"]',
        'hosts.local.services=["sensor", "infer", "estimate", "actuate"]',
        f'infer.model_path="{model}"',
        f"behi.input_size_px={SIZE_PX}",
        "estimate.mode='hardware'",
        # The tiny model's TTCs are noise: time every decision, late or not.
        "estimate.drop_late_decisions=false",
    ]
    config = load_config(overrides=overrides)
    keys = Keys(config.name)
    latencies: list[float] = []
    safe_commands.clear()
    infer_ms: dict[str, float] = {}
    got = threading.Event()
    stages.clear()

    def on_command(sample: Any) -> None:
        received = now_ns()
        command = decode(sample.payload.to_bytes(), RailCommand)
        if command.kind != "catch":
            # A shot the estimate gave up (a hold or centre command) carries no event stamp.
            safe_commands.append(command.reason)
            got.set()
            return
        latencies.append((received - command.stamps.event_ns) / 1e6)
        for stage, ms in {
            **command.stamps.latencies_ms(),
            "command->received": (received - command.stamps.command_ns) / 1e6,
        }.items():
            stages.setdefault(stage, []).append(ms)
        got.set()

    def on_stats(sample: Any) -> None:
        infer_ms.update(decode(sample.payload.to_bytes(), ServiceStats).latency_ms_p50)

    with Host(config, host="local", config_args=[f"--set={o}" for o in overrides]) as host:
        assert host.router is not None
        subscribers = [
            host.router.declare_subscriber(keys.rail_command, on_command),
            host.router.declare_subscriber(keys.stats_of("infer"), on_stats),
        ]
        fire = host.router.declare_publisher(keys.fire)
        for shot in range(SHOTS + 5):
            got.clear()
            fire.put(encode(FireShot(shot_id=shot, seed=7)))
            if not got.wait(5.0):
                print(f"shot {shot}: no command", file=sys.stderr)
            # The sensor plays one shot at a time; its next shot starts after this one's events.
            time.sleep(0.3)
        for subscriber in subscribers:
            subscriber.undeclare()
    return np.array(latencies[5:]), infer_ms  # the first shots warm the routes up


def main() -> int:
    with tempfile.TemporaryDirectory() as folder:
        latency, infer_ms = measure(smoke_model(Path(folder), size_px=SIZE_PX, behis_per_shot=16))
    print(
        f"last event of the 12th window -> rail command at a subscriber, {latency.size} shots: "
        f"p50 {np.percentile(latency, 50):.2f} ms, p99 {np.percentile(latency, 99):.2f} ms, "
        f"max {latency.max():.2f} ms (target <= 2 ms p50, <= 5 ms p99)"
    )
    if safe_commands:
        print(f"  ({len(safe_commands)} shots given up instead, not timed: {safe_commands[:3]})")
    for stage, values in stages.items():
        print(
            f"  {stage:>20}: p50 {np.percentile(values, 50):.2f} ms, p99 {np.percentile(values, 99):.2f} ms"
        )
    print(
        f"of which queue + inference of the tiny model (p50 per BEHI): {infer_ms.get('queue+infer', float('nan')):.3f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
