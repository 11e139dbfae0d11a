"""`evcatcher status`: the live services of a rig, their hosts, rates, latencies and drops.

Services are found from their liveliness tokens (`alive/<service>/<host>`, with history, so
ones already up answer at once) and described by the `ServiceStats` each publishes once a
second: messages per second from two successive stats, the p50 latency of each stage it
measures, and its malformed and dropped counts. It waits until every live service has sent
two stats (or --timeout), prints one row per service, and exits 1 when no service answered.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from evcatcher.peer import network_of
from shared.cli import add_peer_options, config_from_args
from shared.keys import Keys
from shared.messages import ServiceStats
from shared.runtime import stop_on_signals


@dataclass
class ServiceRow:
    """What status knows of one service on one host."""

    service: str
    host: str
    up: bool | None = None  # None: stats seen, no liveliness token yet
    stats: list[ServiceStats] = field(default_factory=list)  # the last two

    def rates(self) -> tuple[float, float] | None:
        """Messages received and published per second between the last two stats."""
        if len(self.stats) < 2:
            return None
        old, new = self.stats[-2:]
        span_s = (new.wall_ns - old.wall_ns) / 1e9
        if span_s <= 0:
            return None
        received = sum(new.received.values()) - sum(old.received.values())
        published = sum(new.published.values()) - sum(old.published.values())
        return received / span_s, published / span_s


class StatusWatcher:
    """Follows a rig's liveliness tokens and stats on a session (zenoh threads call in)."""

    def __init__(self, session: Any, keys: Keys) -> None:
        from shared.wire import WireError, decode

        self._keys = keys
        self._changed = threading.Condition()
        self.rows: dict[tuple[str, str], ServiceRow] = {}

        def on_token(sample: Any) -> None:
            import zenoh

            parts = str(sample.key_expr).removeprefix(f"{keys.root}/alive/").split("/")
            if len(parts) != 2:
                return
            with self._changed:
                self._row(parts[0], parts[1]).up = sample.kind == zenoh.SampleKind.PUT
                self._changed.notify_all()

        def on_stats(sample: Any) -> None:
            try:
                stats = decode(sample.payload.to_bytes(), ServiceStats)
            except WireError:
                return
            with self._changed:
                row = self._row(stats.service, stats.host)
                # Rates come from two stats of one process: another one's counters (a
                # restart, or a stranger of the same name) start the pair again.
                same = row.stats and row.stats[-1].pid == stats.pid
                row.stats = [*row.stats[-1:], stats] if same else [stats]
                self._changed.notify_all()

        self._subscribers = [
            session.liveliness().declare_subscriber(keys.alive, on_token, history=True),
            session.declare_subscriber(keys.stats, on_stats),
        ]

    def _row(self, service: str, host: str) -> ServiceRow:
        return self.rows.setdefault((service, host), ServiceRow(service, host))

    def wait_until_described(self, timeout_s: float) -> None:
        """Until some service answered and every live one has two stats, or timeout_s."""
        deadline = time.monotonic() + timeout_s

        def described() -> bool:
            live = [row for row in self.rows.values() if row.up is not False]
            return bool(live) and all(len(row.stats) >= 2 for row in live)

        with self._changed:
            while not described():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                self._changed.wait(remaining)

    def snapshot(self) -> list[ServiceRow]:
        with self._changed:
            rows = [ServiceRow(r.service, r.host, r.up, list(r.stats)) for r in self.rows.values()]
        return sorted(rows, key=lambda row: (row.service, row.host))

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def format_table(rows: list[ServiceRow], *, rig: str) -> str:
    """The status table: one line per service."""
    header = (
        f"{'SERVICE':<10} {'HOST':<12} {'UP':<4} {'IN/S':>8} {'OUT/S':>8} "
        f"{'MALFORMED':>9} {'DROPPED':>7}  P50 LATENCY (ms)"
    )
    lines = [f"rig {rig}: {len(rows)} service{'s' if len(rows) != 1 else ''}", header]
    for row in rows:
        up = {True: "yes", False: "no", None: "?"}[row.up]
        rates = row.rates()
        rate_in, rate_out = ("-", "-") if rates is None else (f"{rates[0]:.1f}", f"{rates[1]:.1f}")
        latest = row.stats[-1] if row.stats else None
        malformed = "-" if latest is None else str(sum(latest.malformed.values()))
        dropped = "-" if latest is None else str(sum(latest.dropped.values()))
        latency = (
            "-"
            if latest is None or not latest.latency_ms_p50
            else ", ".join(f"{k} {v:.2f}" for k, v in sorted(latest.latency_ms_p50.items()))
        )
        lines.append(
            f"{row.service:<10} {row.host:<12} {up:<4} {rate_in:>8} {rate_out:>8} "
            f"{malformed:>9} {dropped:>7}  {latency}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from shared.errors import EvcatcherError
    from shared.session import client_config, open_session

    config = config_from_args(args)
    if not args.timeout_s > 0:
        raise EvcatcherError(f"--timeout must be positive, got {args.timeout_s}")
    if not args.interval_s > 0:
        raise EvcatcherError(f"--interval must be positive, got {args.interval_s}")
    keys = Keys(config.name)
    stop = threading.Event()
    network = network_of(config, args.host)
    # One budget for reaching the router and hearing the services.
    deadline = time.monotonic() + args.timeout_s
    with (
        stop_on_signals(stop),
        open_session(
            client_config(network, host=args.host, connect_timeout_s=args.timeout_s),
            what=f"the router of host {args.host}",
        ) as session,
    ):
        watcher = StatusWatcher(session, keys)
        try:
            watcher.wait_until_described(max(0.0, deadline - time.monotonic()))
            rows = watcher.snapshot()
            if not rows and not args.watch:
                print(
                    f"no service of rig {config.name} answered within {args.timeout_s:g} s "
                    f"(is the rig up, and {args.host}'s router reachable?)",
                    file=sys.stderr,
                )
                return 1
            clear = "\033[H\033[J" if args.watch and sys.stdout.isatty() else ""
            print(clear + format_table(rows, rig=config.name), flush=True)
            while args.watch and not stop.wait(args.interval_s):
                rows = watcher.snapshot()
                print(clear + format_table(rows, rig=config.name), flush=True)
        finally:
            watcher.close()
    return 0 if rows else 1


def register(parser: argparse.ArgumentParser) -> None:
    add_peer_options(parser)
    parser.add_argument(
        "--timeout",
        dest="timeout_s",
        type=float,
        default=3.0,
        metavar="SECONDS",
        help="wait this long for the router and the services' stats (default 3: two come a "
        "second apart)",
    )
    parser.add_argument("--watch", action="store_true", help="refresh until Ctrl-C")
    parser.add_argument(
        "--interval",
        dest="interval_s",
        type=float,
        default=1.0,
        metavar="SECONDS",
        help="refresh period with --watch (default 1)",
    )
    parser.set_defaults(run=run)
