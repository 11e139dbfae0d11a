"""The flags every evcatcher program shares: --config, --set, and for services --host."""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import logging
import os
import signal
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
    parser.add_argument(
        "--launcher-pid",
        type=int,
        default=None,
        metavar="PID",
        help="the launcher that started this service (evcatcher up/demo): stop when it goes",
    )


def setup_logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level),
        format="%(asctime)s.%(msecs)03d %(name)s %(levelname)s %(message)s",
        datefmt="%H:%M:%S",
    )


def service_arguments(
    service: str,
    argv: Sequence[str] | None,
    *,
    description: str | None = None,
    add_options: Callable[[argparse.ArgumentParser], None] | None = None,
) -> tuple[argparse.Namespace, RigConfig]:
    """Parse a service's command line (with the options `add_options` adds), set up logging,
    and load the configuration."""
    parser = argparse.ArgumentParser(
        prog=f"evcatcher-{service}",
        description=description or f"The evcatcher {service} service.",
    )
    add_service_options(parser)
    if add_options is not None:
        add_options(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    if args.launcher_pid is not None:
        follow_launcher(args.launcher_pid)
    return args, config_from_args(args)


# prctl(2) option: the signal this process gets when the thread that forked it exits.
_PR_SET_PDEATHSIG = 1
# The launcher this process follows (set by follow_launcher; empty when started by hand).
_launcher: list[int] = []


def launcher_pid() -> int | None:
    """The pid of the launcher that started this service, None when started otherwise."""
    return _launcher[0] if _launcher else None


def follow_launcher(pid: int) -> None:
    """Make this process end with its launcher: the kernel sends SIGTERM when the launcher
    dies (Linux), and a launcher already gone ends it now.

    The runtime also checks its parent once a second while serving (shared/runtime.py),
    which covers systems without the parent-death signal.
    """
    _launcher[:] = [pid]
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
            logging.getLogger("evcatcher").warning(
                "prctl(PR_SET_PDEATHSIG) failed (errno %d): the service checks its launcher "
                "once a second instead",
                ctypes.get_errno(),
            )
    # The launcher may have died before the death signal was set: then this process was
    # already handed to init (or a subreaper) and must not go on alone.
    if os.getppid() != pid:
        raise LauncherGoneError(f"the launcher (pid {pid}) that started this service is gone")


class LauncherGoneError(EvcatcherError):
    """The launcher that started a service is gone: the service must not run on alone."""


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
    except KeyboardInterrupt:
        # Stopped before serve() took over the signals (still starting up): nothing to say.
        return 130
