"""`evcatcher up CONFIG --host NAME`: start the services placed on this host, until Ctrl-C."""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

from shared.cli import config_from_args
from shared.runtime import stop_on_signals


def run(args: argparse.Namespace) -> int:
    from evcatcher.launch import Host

    config = config_from_args(args)
    config_args = ["--config", str(args.config), *[f"--set={o}" for o in args.overrides]]
    stop = threading.Event()
    supervise = not args.no_supervise
    with (
        stop_on_signals(stop),
        Host(
            config, host=args.host, config_args=config_args, log_dir=args.logs, supervise=supervise
        ) as host,
    ):
        print(
            f"{args.host}: {', '.join(host.services)} up (rig {config.name}); Ctrl-C to stop",
            file=sys.stderr,
        )
        while not stop.wait(0.5):
            if supervise:
                dead = sorted(host.given_up)  # the rest are restarted by the supervisor
            else:
                dead = [name for name, p in host.processes.items() if p.poll() is not None]
            if dead:
                print(f"{', '.join(dead)} exited; stopping the host", file=sys.stderr)
                return 1
            if host.strangers:
                # Two services of one name on one host: whose commands the rail takes is
                # anyone's guess.
                print(f"{host.describe_strangers()}; stopping the host", file=sys.stderr)
                return 1
    return 0


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=Path, help="deployment configuration (deploy/*.toml)")
    parser.add_argument(
        "--host", default="local", help="this machine's name in the configuration's [hosts]"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one setting (repeatable)",
    )
    parser.add_argument("--logs", type=Path, default=None, help="write each service's log here")
    parser.add_argument(
        "--no-supervise",
        action="store_true",
        help="stop the host when a service dies instead of restarting it (with a back-off)",
    )
    parser.set_defaults(run=run)
