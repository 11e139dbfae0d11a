"""The flags every evcatcher program shares: --config, --set, and for services --host."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from shared.config import RigConfig, load_config
from shared.errors import EvcatcherError


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """Add `--config PATH` and repeatable `--set section.key=value`."""
    parser.add_argument(
        "--config", type=Path, default=None, help="rig TOML file (default: built-in defaults)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one setting, e.g. --set launcher.speed_max_mps=20 (repeatable)",
    )


def add_peer_options(parser: argparse.ArgumentParser) -> None:
    """The options of a tool that joins a running rig (status, record, replay, estop):
    configuration, and the host whose router it joins."""
    add_config_options(parser)
    parser.add_argument(
        "--host", default="local", help="the host whose router to join (default: local)"
    )


def config_from_args(args: argparse.Namespace) -> RigConfig:
    """The rig configuration named by --config and --set."""
    config: RigConfig = load_config(args.config, list(args.overrides))
    return config


def add_service_options(parser: argparse.ArgumentParser) -> None:
    """The options of every service process: configuration, host, log level."""
    add_config_options(parser)
    parser.add_argument(
        "--host", default="local", help="this machine's name in [hosts] (default: local)"
    )
    parser.add_argument(
        "--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"]
    )


def setup_logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level),
        format="%(asctime)s.%(msecs)03d %(name)s %(levelname)s %(message)s",
        datefmt="%H:%M:%S",
    )


def service_arguments(
    service: str, argv: Sequence[str] | None
) -> tuple[argparse.Namespace, RigConfig]:
    """Parse a service's command line, set up logging, and load the configuration."""
    parser = argparse.ArgumentParser(
        prog=f"evcatcher-{service}", description=f"The evcatcher {service} service."
    )
    add_service_options(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    return args, config_from_args(args)


# A service's exit code for a user error: a bad setting, model file, endpoint or device.
USER_ERROR_EXIT = 2


def run_main(main: Callable[[], int], *, service: str) -> int:
    """Run a service's main: a user error (bad setting, model file, endpoint) is one clear
    line and exit code 2, not a traceback."""
    try:
        return main()
    except EvcatcherError as error:
        print(f"evcatcher-{service}: error: {error}", file=sys.stderr)
        return USER_ERROR_EXIT
