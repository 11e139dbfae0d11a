"""Several services in one process, on one zenoh session (a host's `one_process = true`).

Each service is built as in its own process (its module's `serving`) and keeps its own
runtime: its liveliness token, counters, stats and log name. They share the process's
session and stop event, so a message from one to another is delivered inside the session
(no socket, no other process to wake) and still goes out to every subscriber elsewhere:
the services talk only through their zenoh keys, as when apart. They start in
ONE_PROCESS_SERVICES order, each announced before the next is built (estimate asks actuate
for its rail table, a replaying sensor waits for the others), and stop together: a signal,
any service setting the stop event, or the launcher gone.

    python -m services.together --services sensor,infer,estimate,actuate [--host H] [...]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import sys
import threading

from shared.cli import service_arguments
from shared.config import ONE_PROCESS_SERVICES
from shared.errors import EvcatcherError
from shared.runtime import Serving, run_servings
from shared.session import open_session, service_config

# The process's name in its errors (`evcatcher-together: error: ...`) and its zenoh identity.
NAME = "together"


def service_list(text: str) -> list[str]:
    """`sensor,infer` -> the services in their start order; unknown or repeated names refused."""
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in ONE_PROCESS_SERVICES]
    if unknown or not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(
            f"{text!r}: name each of {', '.join(ONE_PROCESS_SERVICES)} at most once"
            + (f" ({', '.join(unknown)} is not one)" if unknown else "")
        )
    return [name for name in ONE_PROCESS_SERVICES if name in names]


def main(argv: list[str] | None = None) -> int:
    """Entry point of a process of several services."""

    def services_option(parser: argparse.ArgumentParser) -> None:
        parser.add_argument(
            "--services",
            type=service_list,
            required=True,
            help=f"comma-separated, any of {', '.join(ONE_PROCESS_SERVICES)}",
        )

    args, config = service_arguments(
        NAME,
        argv,
        description="Several evcatcher services in one process.",
        add_options=services_option,
    )
    if args.host not in config.hosts:
        raise EvcatcherError(
            f"host {args.host!r} is not in the configuration (hosts: {sorted(config.hosts)})"
        )
    session = open_session(
        service_config(config.hosts[args.host].network, identity=NAME, host=args.host),
        what=f"{NAME} ({', '.join(args.services)})",
    )
    stop = threading.Event()
    servings: list[Serving] = []
    try:
        for name in args.services:
            module = importlib.import_module(f"services.{name}.service")
            serving: Serving = module.serving(config, args.host, session=session, stop_event=stop)
            serving.runtime.announce()
            servings.append(serving)
    except BaseException:
        # One failed to build (its error is the process's): stop the ones already built.
        stop.set()
        for serving in reversed(servings):
            serving.runtime.close()
            if serving.close is not None:
                with contextlib.suppress(Exception):
                    serving.close()
        session.close()
        raise
    try:
        run_servings(servings)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    from shared.cli import run_main

    sys.exit(run_main(main, service=NAME))
