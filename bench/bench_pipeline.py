"""Pipeline overhead over zenoh, inference excluded: last event of a window -> rail command.

The real processes run on loopback with the host's router: the sensor (simulated camera, events
played on the wall clock), infer, estimate and actuate, in the hardware trigger mode. To
leave inference out, infer serves a tiny network on 16 x 16 BEHIs (about 0.05 ms per BEHI,
printed below): everything else — closing the 12th window, building, packing and publishing
the BEHI, the hop to infer, publishing the prediction, the estimate and policy, the command —
is the real path. For each of >= 200 shots this script times from the close of the 12th
window (the instant its last event was delivered) to the rail command arriving at a
subscriber on the command key, the hop the actuate service listens on.
The services link to each other as network.links says (`--links`: peer to peer by default,
or through the router). In the same run a bare zenoh put between two processes linked the same
way (bench/common.py `bare_hop_ms`) is timed at two paces: one message every 10 ms, the pace
of the BEHI stream each stage serves, and one every 2 ms. Each stage is printed as a ratio to
the hop at the stream's pace, so the figures mean something on a loaded machine: a process
woken once per 10 ms runs slower than one kept busy (its caches are cold), the hop as much as
the services' own code. The end-to-end path is three such hops (sensor -> infer -> estimate ->
the subscriber), printed beside it. Targets (docs/services.md): <= 1 ms p50, <= 2 ms p99 end
to end; each stage's overhead <= 3x a bare hop.

`--one-process` runs the four services in one process on one zenoh session (the host's
`one_process`, services/together.py), where the hops between them are deliveries inside the
session; the command still crosses to this script's subscriber, and actuate's own p50 from
the command to its handler is printed beside it.

The run fails (exit 1) when fewer than 95 % of the shots reached a timed rail command.

    .venv/bin/python bench/bench_pipeline.py [--shots 200] [--links peer|router] [--one-process] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import bare_hop_ms, free_port, percentiles, require, run
from evcatcher.launch import Host
from services.infer.smoke import SMOKE_ESTIMATE, smoke_model
from shared.config import load_config
from shared.keys import Keys
from shared.messages import FireShot, RailCommand, ServiceStats
from shared.session import now_ns
from shared.wire import decode, encode

SHOTS = 200
QUICK_SHOTS = 10
HOP_MESSAGES = 500
# The paces the bare hop is timed at (s between messages): the BEHI stream's, and a busy one.
STREAM_PACE_S = 0.010
BUSY_PACE_S = 0.002
# Hops on the timed path: sensor -> infer -> estimate -> the command's subscriber.
PATH_HOPS = 3
# Per-stage latencies of every command (ms), from its stamps.
stages: dict[str, list[float]] = {}
SIZE_PX = 16
# Last event -> the command's publication (its stamp), per timed command (ms).
published: list[float] = []
# Reasons of the hold / centre commands the estimate sent instead of a catch.
safe_commands: list[str] = []


def measure(
    model: Path,
    *,
    shots: int,
    hop_messages: int,
    links: str,
    one_process: bool = False,
    extra: Sequence[str] = (),
) -> tuple[np.ndarray, dict[str, float], dict[float, np.ndarray]]:
    """Latencies (ms) of the timed shots, the services' own p50s (infer's and actuate's), and
    the bare hop's latencies (ms) at each pace (s between messages)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    overrides = [
        f'hosts.local.network.listen=["{endpoint}"]',
        f'hosts.local.network.links="{links}"',
        'hosts.local.services=["sensor", "infer", "estimate", "actuate"]',
        f"hosts.local.one_process={str(one_process).lower()}",
        f'infer.model_path="{model}"',
        f"behi.input_size_px={SIZE_PX}",
        "estimate.mode='hardware'",
        # Time every decision, late or unsure (the smoke model's TTCs and sigmas are noise).
        *(f"{key}={value}" for key, value in SMOKE_ESTIMATE.items()),
        *extra,
    ]
    config = load_config(overrides=overrides)
    keys = Keys(config.name)
    latencies: list[float] = []
    published.clear()
    safe_commands.clear()
    own_ms: dict[str, float] = {}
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
        published.append((command.stamps.command_ns - command.stamps.event_ns) / 1e6)
        for stage, ms in {
            **command.stamps.latencies_ms(),
            "command->received": (received - command.stamps.command_ns) / 1e6,
        }.items():
            stages.setdefault(stage, []).append(ms)
        got.set()

    def on_stats(sample: Any) -> None:
        own_ms.update(decode(sample.payload.to_bytes(), ServiceStats).latency_ms_p50)

    with Host(config, host="local", config_args=[f"--set={o}" for o in overrides]) as host:
        assert host.router is not None
        subscribers = [
            host.router.declare_subscriber(keys.rail_command, on_command),
            host.router.declare_subscriber(keys.stats_of("infer"), on_stats),
            host.router.declare_subscriber(keys.stats_of("actuate"), on_stats),
        ]
        fire = host.router.declare_publisher(keys.fire)
        hop = {
            pace: bare_hop_ms(endpoint, links=links, count=hop_messages, period_s=pace)
            for pace in (STREAM_PACE_S, BUSY_PACE_S)
        }
        for shot in range(shots + 5):
            got.clear()
            fire.put(encode(FireShot(shot_id=shot, seed=7)))
            if not got.wait(5.0):
                print(f"shot {shot}: no command", file=sys.stderr)
            # The sensor plays one shot at a time; its next shot starts after this one's events.
            time.sleep(0.3)
        time.sleep(1.2)  # the services' last stats, once a second
        for subscriber in subscribers:
            subscriber.undeclare()
    return np.array(latencies[5:]), own_ms, hop  # the first shots warm the routes up


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shots", type=int, default=SHOTS, help="timed shots")
    parser.add_argument(
        "--quick", action="store_true", help=f"{QUICK_SHOTS} shots: checks the bench still runs"
    )
    parser.add_argument(
        "--links",
        choices=("peer", "router"),
        default="peer",
        help="network.links of the services: peer to peer (the default of an unsecured host) "
        "or through the router (a secured host's)",
    )
    parser.add_argument(
        "--one-process",
        action="store_true",
        help="sensor, infer, estimate and actuate in one process (hosts.<host>.one_process)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override for the services (e.g. infer.threads=1), repeatable",
    )
    args = parser.parse_args()
    shots = QUICK_SHOTS if args.quick else args.shots
    with tempfile.TemporaryDirectory() as folder:
        model = smoke_model(Path(folder), size_px=SIZE_PX, behis_per_shot=16)
        latency, own_ms, hop = measure(
            model,
            shots=shots,
            hop_messages=50 if args.quick else HOP_MESSAGES,
            links=args.links,
            one_process=args.one_process,
            extra=args.set,
        )
    require(
        latency.size >= 0.95 * shots,
        f"only {latency.size} of {shots} shots reached a timed rail command "
        f"({len(safe_commands)} given up: {safe_commands[:3]})",
    )
    hop_p50, hop_p99 = percentiles(hop[STREAM_PACE_S])
    busy_p50, busy_p99 = percentiles(hop[BUSY_PACE_S])
    layout = "in one process" if args.one_process else "one process each"
    print(
        f"services {layout}, linked "
        f"{'peer to peer' if args.links == 'peer' else 'through the router'}; "
        f"a bare zenoh hop between two processes linked so, {hop[STREAM_PACE_S].size} messages "
        f"one every {STREAM_PACE_S * 1e3:.0f} ms (the BEHI stream's pace): "
        f"p50 {hop_p50:.3f} ms, p99 {hop_p99:.3f} ms; one every {BUSY_PACE_S * 1e3:.0f} ms: "
        f"p50 {busy_p50:.3f} ms, p99 {busy_p99:.3f} ms"
    )
    print(
        f"last event of the 12th window -> rail command at a subscriber, {latency.size} shots: "
        f"p50 {np.percentile(latency, 50):.2f} ms, p99 {np.percentile(latency, 99):.2f} ms, "
        f"max {latency.max():.2f} ms (target <= 1 ms p50, <= 2 ms p99); "
        f"its {PATH_HOPS} bare hops alone: {PATH_HOPS * hop_p50:.2f} ms"
    )
    sent = np.array(published[5:])
    print(
        f"last event of the 12th window -> rail command published (its stamp): "
        f"p50 {np.percentile(sent, 50):.2f} ms, p99 {np.percentile(sent, 99):.2f} ms "
        "(in one process, actuate's handler runs inside that publication: its own p50 below)"
    )
    if safe_commands:
        print(f"  ({len(safe_commands)} shots given up instead, not timed: {safe_commands[:3]})")
    for stage, values in stages.items():
        p50, p99 = percentiles(values)
        print(
            f"  {stage:>20}: p50 {p50:.2f} ms, p99 {p99:.2f} ms, "
            f"p50 = {p50 / hop_p50:.1f}x a bare hop at the stream's pace (target <= 3x), "
            f"{p50 / busy_p50:.1f}x at {BUSY_PACE_S * 1e3:.0f} ms"
        )
    print(
        "of which queue + inference of the tiny model (p50 per BEHI): "
        f"{own_ms.get('queue+infer', float('nan')):.3f} ms; "
        f"command -> actuate's handler (its own p50): {own_ms.get('command->actuate', float('nan')):.3f} ms"
    )


if __name__ == "__main__":
    sys.exit(run(main))
