"""One side of the bare zenoh hop of bench/common.py: `send` or `receive`, with the sessions
the services open (shared/session.py `service_config`) on the host whose router listens at
ENDPOINT, linked as LINKS says (network.links: peer, router or auto).

    python bench/zenoh_hop.py receive ENDPOINT LINKS COUNT        prints the one-way ms as JSON
    python bench/zenoh_hop.py send ENDPOINT LINKS COUNT PERIOD_S

The receiver declares a liveliness token once subscribed; the sender waits for it, then puts
COUNT stamped messages (express, real-time priority, as the services publish) one PERIOD_S
apart. Both run on one host, so the receiver's clock minus the stamp is the one-way time.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import threading
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from shared.config import NetworkSettings
from shared.session import service_config

KEY = "evcatcher-bench/hop"
TOKEN = "evcatcher-bench/hop-ready"


def _session(endpoint: str, links: str) -> zenoh.Session:
    network = NetworkSettings.model_validate({"listen": [endpoint], "links": links})
    return zenoh.open(service_config(network, identity="bench"))


def receive(endpoint: str, links: str, count: int) -> int:
    latencies: list[float] = []
    done = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        received = time.time_ns()
        (sent,) = struct.unpack("<q", sample.payload.to_bytes()[:8])
        latencies.append((received - sent) / 1e6)
        if len(latencies) >= count:
            done.set()

    with _session(endpoint, links) as session:
        subscriber = session.declare_subscriber(KEY, on_sample)
        token = session.liveliness().declare_token(TOKEN)
        done.wait(timeout=30 + count * 0.01)
        token.undeclare()
        subscriber.undeclare()
    print(json.dumps(latencies))
    return 0


def send(endpoint: str, links: str, count: int, period_s: float) -> int:
    ready = threading.Event()
    with _session(endpoint, links) as session:
        watcher = session.liveliness().declare_subscriber(
            TOKEN, lambda sample: ready.set(), history=True
        )
        if not ready.wait(timeout=20):
            print("no receiver came up", file=sys.stderr)
            return 1
        publisher = session.declare_publisher(KEY, express=True, priority=zenoh.Priority.REAL_TIME)
        padding = bytes(56)  # a prediction-sized payload
        for _ in range(count):
            publisher.put(struct.pack("<q", time.time_ns()) + padding)
            time.sleep(period_s)
        watcher.undeclare()
        publisher.undeclare()
    return 0


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    roles = parser.add_subparsers(dest="role", required=True)
    for role in ("receive", "send"):
        side = roles.add_parser(role)
        side.add_argument("endpoint", help="the host's router, e.g. tcp/127.0.0.1:7447")
        side.add_argument("links", choices=("peer", "router", "auto"))
        side.add_argument("count", type=int)
        if role == "send":
            side.add_argument("period_s", type=float)
    args = parser.parse_args(argv)
    if args.role == "receive":
        return receive(args.endpoint, args.links, args.count)
    return send(args.endpoint, args.links, args.count, args.period_s)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
