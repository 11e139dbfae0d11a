"""`evcatcher record`: write a rig's zenoh traffic to an MCAP file, until Ctrl-C or --duration.

It joins the rig as a client of the host's router (`--host`), subscribes to the chosen key
expressions (every key of the rig by default) and writes each payload as it arrives
(evcatcher/recording.py). Ctrl-C (or SIGTERM) finishes the file: summary, footer.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from evcatcher.peer import add_timeout_option, check_timeout, network_of
from shared.cli import add_peer_options, config_from_args
from shared.errors import EvcatcherError
from shared.keys import Keys
from shared.runtime import stop_on_signals

if TYPE_CHECKING:  # mcap is imported only by the commands that use it
    from evcatcher.recording import RecordingWriter


def key_expressions(keys: Keys, chosen: list[str] | None) -> list[str]:
    """The zenoh key expressions to record: each chosen one, relative ones (`sensor/*`) under
    the rig's root; the whole rig when none is chosen."""
    import zenoh

    expressions = []
    for text in chosen or [keys.all]:
        expression = text if text.startswith("evcatcher/") else f"{keys.root}/{text.strip('/')}"
        try:
            zenoh.KeyExpr(expression)
        except Exception as error:  # zenoh raises ZError with the parser's message
            raise EvcatcherError(f"--keys {text!r} is not a key expression: {error}") from None
        expressions.append(expression)
    return expressions


def _flush_until(
    writer: RecordingWriter, stop: threading.Event, *, duration_s: float | None
) -> None:
    """Flush the file twice a second until `stop` or duration_s."""
    deadline = None if duration_s is None else time.monotonic() + duration_s
    while not stop.wait(
        0.5 if deadline is None else max(0.0, min(0.5, deadline - time.monotonic()))
    ):
        writer.flush()
        if deadline is not None and time.monotonic() >= deadline:
            return


def run(args: argparse.Namespace) -> int:
    from evcatcher.recording import RecordingWriter
    from shared.session import client_config, now_ns, open_session

    config = config_from_args(args)
    keys = Keys(config.name)
    expressions = key_expressions(keys, args.keys)
    if args.duration_s is not None and args.duration_s <= 0:
        raise EvcatcherError(f"--duration must be positive, got {args.duration_s}")
    check_timeout(args.timeout_s)
    output: Path = args.output or Path(
        time.strftime(f"evcatcher-{config.name}-%Y%m%d-%H%M%S.mcap", time.gmtime())
    )
    network = network_of(config, args.host)
    metadata = {
        "rig": config.name,
        "host": args.host,
        "keys": " ".join(expressions),
        "started_ns": str(now_ns()),
    }
    session = open_session(
        client_config(network, host=args.host, connect_timeout_s=args.timeout_s),
        what=f"the router of host {args.host}",
    )
    try:
        writer = RecordingWriter(output, metadata=metadata)
    except BaseException:
        session.close()
        raise
    subscribers: list[Any] = []
    stop = threading.Event()
    try:

        def on_sample(sample: Any) -> None:
            import zenoh

            if sample.kind == zenoh.SampleKind.PUT:
                writer.write(str(sample.key_expr), sample.payload.to_bytes())

        with stop_on_signals(stop):
            subscribers = [session.declare_subscriber(e, on_sample) for e in expressions]
            until = "" if args.duration_s is None else f" for {args.duration_s:g} s"
            print(
                f"recording {', '.join(expressions)} to {output}{until}; Ctrl-C to stop",
                file=sys.stderr,
                flush=True,
            )
            _flush_until(writer, stop, duration_s=args.duration_s)
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
        writer.close()
        session.close()
    span_s = 0.0 if writer.first_ns is None else ((writer.last_ns or 0) - writer.first_ns) / 1e9
    print(
        f"{output}: {writer.messages} messages on {len(writer.keys)} keys over {span_s:.1f} s",
        flush=True,
    )
    return 0


def register(parser: argparse.ArgumentParser) -> None:
    add_peer_options(parser)
    parser.add_argument(
        "--keys",
        nargs="+",
        default=None,
        metavar="KEYEXPR",
        help="key expressions to record, relative to the rig (sensor/*) or whole "
        "(evcatcher/sim/**); default: every key of the rig",
    )
    parser.add_argument(
        "--duration",
        dest="duration_s",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop after this long (default: at Ctrl-C)",
    )
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        default=None,
        help="the MCAP file (default: evcatcher-<rig>-<UTC time>.mcap)",
    )
    add_timeout_option(parser)
    parser.set_defaults(run=run)
