"""What the operator's tools that join a rig's router share (record, replay, status): the
host's network settings, the `--timeout` option, and Ctrl-C / SIGTERM as a stop."""

from __future__ import annotations

import argparse

from shared.config import NetworkSettings, RigConfig
from shared.errors import EvcatcherError


def network_of(config: RigConfig, host: str) -> NetworkSettings:
    """The network settings of the host whose router a tool joins."""
    if host not in config.hosts:
        raise EvcatcherError(
            f"--host {host!r} is not in the configuration (hosts: {', '.join(sorted(config.hosts))})"
        )
    return config.hosts[host].network


def add_timeout_option(parser: argparse.ArgumentParser) -> None:
    """`--timeout SECONDS`: how long a tool waits for its host's router before it gives up."""
    parser.add_argument(
        "--timeout",
        dest="timeout_s",
        type=float,
        default=3.0,
        metavar="SECONDS",
        help="wait this long for the host's router (default 3)",
    )


def check_timeout(timeout_s: float) -> None:
    if not timeout_s > 0:
        raise EvcatcherError(f"--timeout must be positive, got {timeout_s}")
