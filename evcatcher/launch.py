"""Start a host's services as separate processes behind the host's zenoh router.

`evcatcher up` and `evcatcher demo` both use this: one router session in this process
(listening on the host's endpoints, connecting to other hosts'), one child process per
service placed on the host (or, with the host's `one_process`, one for its sensor, infer,
estimate and actuate together, services/together.py: a process is named by its services,
`actuate+estimate+infer+sensor`, in `processes`, `restarts` and its log), start-up
confirmed by the services' liveliness tokens (never by sleeping), shutdown by SIGTERM with a
SIGKILL fallback. With `supervise=True` a service that
dies after start-up is started again, after a back-off that doubles while it keeps dying
(`RESTART_BACKOFF_S`), each restart logged.

No service outlives its launcher: each is started with `--launcher-pid`, which has the kernel
end it when the launcher dies (shared/cli.py), and each runs in its own process group, so a
Ctrl-C at the terminal reaches the launcher alone, which stops them in order. No launcher
adopts services it did not start: it refuses to start beside live tokens of its rig on its
router, and any service whose stats say another launcher (or none) started it is a stranger
(`Host.strangers`), logged as an error; `demo` and `up` stop on one. A service that dies
during start-up is reported with its own one-line reason.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

import zenoh

from shared.cli import USER_ERROR_EXIT
from shared.config import RigConfig
from shared.errors import EvcatcherError
from shared.keys import Keys
from shared.messages import ServiceStats
from shared.session import open_session, router_config, wait_for_liveliness
from shared.wire import WireError, decode

log = logging.getLogger("evcatcher.launch")

# The module each service runs as (`python -m MODULE`).
SERVICE_MODULES = {
    "sensor": "services.sensor.service",
    "infer": "services.infer.service",
    "estimate": "services.estimate.service",
    "actuate": "services.actuate.service",
    "viz": "services.viz.service",
}
# The module a process of several services runs, and its name in its errors.
TOGETHER_MODULE = "services.together"
TOGETHER_PROGRAM = "together"


# Supervision: the first restart waits this long, each further one twice as long, at most
# the maximum; a service that stayed up RESTART_RESET_S starts again from the first.
RESTART_BACKOFF_S = 0.5
RESTART_BACKOFF_MAX_S = 8.0
RESTART_RESET_S = 30.0
# How long the launcher asks its new router for tokens already there (a local query).
_STRANGER_QUERY_S = 0.5
# Lines of a service's output kept when it has no log file: enough for its last error.
_TAIL_LINES = 40


class LaunchError(EvcatcherError):
    """A service did not come up, or died during start-up."""


def failure_reason(service: str, lines: Sequence[str]) -> str | None:
    """The one-line reason a service gave for exiting, from the end of its output.

    A service's own error line (`evcatcher-<service>: error: ...`, shared/cli.py) wins; else
    the last line of a traceback (`SomeError: ...`); else None.
    """
    prefix = f"evcatcher-{service}: error: "
    text = [line.rstrip() for line in lines if line.strip()]
    for line in reversed(text):
        if line.startswith(prefix):
            return line.removeprefix(prefix)
    if any(line.startswith("Traceback") for line in text):
        return text[-1]
    return None


class Host:
    """The router and service processes of one host, as a context manager."""

    def __init__(
        self,
        config: RigConfig,
        *,
        host: str,
        config_args: Sequence[str],
        services: Sequence[str] | None = None,
        extra_args: dict[str, list[str]] | None = None,
        log_dir: Path | None = None,
        startup_timeout_s: float = 60.0,
        supervise: bool = False,
    ) -> None:
        if host not in config.hosts:
            raise LaunchError(
                f"host {host!r} is not in the configuration (hosts: {', '.join(sorted(config.hosts))})"
            )
        self.config = config
        self.host = host
        self.keys = Keys(config.name)
        placed = config.hosts[host].services
        self.services = list(placed if services is None else [s for s in services if s in placed])
        # Each process by its name: the services it runs.
        self.units: dict[str, tuple[str, ...]] = {}
        for members in config.hosts[host].processes:
            kept = tuple(service for service in members if service in self.services)
            if kept:
                self.units["+".join(kept)] = kept
        self._unit_of = {service: unit for unit, kept in self.units.items() for service in kept}
        self._config_args = list(config_args)
        self._extra_args = extra_args or {}
        self._log_dir = log_dir
        self._startup_timeout_s = startup_timeout_s
        self.router: zenoh.Session | None = None
        self.processes: dict[str, subprocess.Popen[bytes]] = {}
        # Supervision: restarts per service, and the thread that does them.
        self.restarts: dict[str, int] = {}
        self._supervise = supervise
        # Services the supervisor stopped restarting (they exited with a configuration error).
        self.given_up: set[str] = set()
        self._stopping = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._spawned_s: dict[str, float] = {}
        # Services of this host seen publishing stats although this launcher did not start
        # them: (service, pid) -> the pid of the launcher that did (0: none).
        self.strangers: dict[tuple[str, int], int] = {}
        self._stats_sub: object | None = None
        # The last lines of each service's output, where it has no log file.
        self._tails: dict[str, deque[str]] = {}

    def __enter__(self) -> Host:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        self.stop()

    def start(self) -> None:
        network = self.config.hosts[self.host].network
        self.router = open_session(
            router_config(network, host=self.host, rig=self.config), what=f"router of {self.host}"
        )
        self._refuse_strangers()
        self._stats_sub = self.router.declare_subscriber(self.keys.stats, self._on_stats)
        for unit in self.units:
            self._spawn(unit, append=False)
        self.wait_until_up()
        if self._supervise:
            self._supervisor = threading.Thread(
                target=self._supervise_loop, name=f"supervise-{self.host}", daemon=True
            )
            self._supervisor.start()

    def _refuse_strangers(self) -> None:
        """Refuse to start beside services of this host already on the new router: they were
        started by someone else (a launcher on another terminal, services started by hand)
        and would take the place of the ones this launcher starts."""
        assert self.router is not None
        present = []
        # This host's tokens only: another host's services (a split rig) belong there.
        mine = f"{self.keys.root}/alive/*/{self.host}"
        for reply in self.router.liveliness().get(mine, timeout=_STRANGER_QUERY_S):
            if reply.ok is not None:
                present.append(str(reply.ok.key_expr).removeprefix(f"{self.keys.root}/alive/"))
        if present:
            listen = ", ".join(self.config.hosts[self.host].network.listen)
            raise LaunchError(
                f"services of rig {self.config.name} not started by this launcher are already "
                f"on the router at {listen}: {', '.join(sorted(present))}; stop them, or "
                "listen on another port (--set hosts.<host>.network.listen=[...])"
            )

    def _on_stats(self, sample: object) -> None:
        """Note every service of this host whose stats say this launcher did not start it."""
        try:
            stats = decode(sample.payload.to_bytes(), ServiceStats)  # type: ignore[attr-defined]
        except WireError:
            return
        if stats.host != self.host or stats.launcher_pid == os.getpid():
            return
        key = (stats.service, stats.pid)
        if key not in self.strangers:
            self.strangers[key] = stats.launcher_pid
            log.error("%s: %s", self.host, self.describe_strangers([key]))

    def describe_strangers(self, keys: Sequence[tuple[str, int]] | None = None) -> str:
        """`a sensor (pid 123, started by pid 45) that this launcher did not start ...`."""
        items = sorted(self.strangers if keys is None else keys)

        def one(service: str, pid: int) -> str:
            by = self.strangers.get((service, pid), 0)
            return f"{service} (pid {pid}, " + (
                f"started by launcher pid {by})" if by else "started by hand)"
            )

        listen = ", ".join(self.config.hosts[self.host].network.listen)
        return (
            f"services this launcher did not start joined its router at {listen}: "
            + ", ".join(one(service, pid) for service, pid in items)
            + " (their messages mix with this host's; stop them)"
        )

    def _spawn(self, unit: str, *, append: bool) -> None:
        """Start one process (a service, or several together); a restarted one appends to its
        log."""
        members = self.units[unit]
        module = [SERVICE_MODULES[unit]] if len(members) == 1 else [TOGETHER_MODULE]
        command = [
            sys.executable,
            "-m",
            *module,
            *([] if len(members) == 1 else ["--services", ",".join(members)]),
            "--host",
            self.host,
            "--launcher-pid",
            str(os.getpid()),
            *self._config_args,
            *(arg for service in members for arg in self._extra_args.get(service, [])),
        ]
        output: int | object = subprocess.PIPE
        if self._log_dir is not None:
            self._log_dir.mkdir(parents=True, exist_ok=True)
            mode = "ab" if append else "wb"
            output = (self._log_dir / f"{unit}.log").open(mode)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        # Its own process group: a Ctrl-C at the terminal reaches the launcher, which stops
        # the services in order, not services half-way through their start-up. The kernel's
        # parent-death signal follows the thread that forks: the thread that calls start()
        # must outlive the host (the supervisor's does).
        process = subprocess.Popen(
            command,
            stdout=output,  # type: ignore[arg-type]
            stderr=subprocess.STDOUT,
            env=env,
            process_group=0,
        )
        self.processes[unit] = process
        self._spawned_s[unit] = time.monotonic()
        if process.stdout is not None:
            tail = self._tails[unit] = deque(maxlen=_TAIL_LINES)
            threading.Thread(
                target=_drain, args=(process.stdout, tail), name=f"output-{unit}", daemon=True
            ).start()

    def reason(self, unit: str) -> str | None:
        """The one-line reason a process that exited gave, from its log or its output
        (`unit`: its name, a service's or several's, or a service it runs)."""
        unit = self._unit_of.get(unit, unit)
        if self._log_dir is not None:
            try:
                with (self._log_dir / f"{unit}.log").open("rb") as stream:
                    stream.seek(0, os.SEEK_END)
                    stream.seek(max(0, stream.tell() - 16384))
                    lines = stream.read().decode(errors="replace").splitlines()
            except OSError:
                return None
        else:
            lines = list(self._tails.get(unit, ()))
        program = unit if len(self.units.get(unit, ())) <= 1 else TOGETHER_PROGRAM
        return failure_reason(program, lines)

    def _why(self, services: Sequence[str]) -> str:
        """`: infer: model file not found ... (see LOG)`, each service's reason where known."""
        reasons = [f"{s}: {r}" for s in services if (r := self.reason(s)) is not None]
        return (": " + "; ".join(reasons) if reasons else "") + self._log_hint(services)

    def _supervise_loop(self) -> None:
        """Restart every service that died after start-up, with a doubling back-off."""
        due: dict[str, float] = {}
        streak: dict[str, int] = {}
        while not self._stopping.wait(0.1):
            now = time.monotonic()
            for service, process in list(self.processes.items()):
                code = process.poll()
                if code is None or service in self.given_up:
                    continue
                if code == USER_ERROR_EXIT:
                    # A configuration error (a bad model path, a missing device) comes back on
                    # every restart: say so once and leave the service down.
                    self.given_up.add(service)
                    log.error(
                        "%s: %s exited with a configuration error; not restarting it%s",
                        self.host,
                        service,
                        self._why([service]),
                    )
                    continue
                if service not in due:
                    lived_s = now - self._spawned_s.get(service, now)
                    streak[service] = 0 if lived_s > RESTART_RESET_S else streak.get(service, 0)
                    delay_s = min(RESTART_BACKOFF_MAX_S, RESTART_BACKOFF_S * 2 ** streak[service])
                    streak[service] += 1
                    due[service] = now + delay_s
                    log.warning(
                        "%s: %s exited (code %s) after %.1f s; restarting in %.1f s%s",
                        self.host,
                        service,
                        code,
                        lived_s,
                        delay_s,
                        self._log_hint([service]),
                    )
                elif now >= due[service] and not self._stopping.is_set():
                    del due[service]
                    self._spawn(service, append=True)
                    self.restarts[service] = self.restarts.get(service, 0) + 1
                    log.warning(
                        "%s: %s restarted (restart %d, pid %d)",
                        self.host,
                        service,
                        self.restarts[service],
                        self.processes[service].pid,
                    )

    def alive_keys(self) -> set[str]:
        return {self.keys.alive_of(service, self.host) for service in self.services}

    def wait_until_up(self) -> None:
        assert self.router is not None
        expected = self.alive_keys()

        def dead() -> list[str]:
            return [name for name, p in self.processes.items() if p.poll() is not None]

        seen = wait_for_liveliness(
            self.router,
            self.keys.alive,
            expected,
            timeout_s=self._startup_timeout_s,
            give_up=lambda: bool(dead()),
        )
        if expected <= seen:
            log.info("%s: %s up", self.host, ", ".join(self.services))
            return
        if dead():
            raise LaunchError(f"{', '.join(dead())} exited during start-up{self._why(dead())}")
        missing = sorted(s for s in self.services if self.keys.alive_of(s, self.host) not in seen)
        raise LaunchError(
            f"{', '.join(missing)} did not come up within {self._startup_timeout_s:.0f} s{self._log_hint(missing)}"
        )

    def _log_hint(self, names: Sequence[str]) -> str:
        """` (see LOG, ...)`: the logs of the processes named, or of those running the
        services named."""
        if self._log_dir is None:
            return ""
        units = dict.fromkeys(self._unit_of.get(name, name) for name in names)
        return " (see " + ", ".join(str(self._log_dir / f"{u}.log") for u in units) + ")"

    def stop(self, timeout_s: float = 10.0) -> None:
        self._stopping.set()
        if self._supervisor is not None:
            self._supervisor.join()
            self._supervisor = None
        if self._stats_sub is not None:
            self._stats_sub.undeclare()  # type: ignore[attr-defined]
            self._stats_sub = None
        # SIGTERM: a service already serving stops as on SIGINT; one still starting up ends
        # without a KeyboardInterrupt traceback in its log.
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for process in self.processes.values():
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        self.processes.clear()
        if self.router is not None:
            self.router.close()
            self.router = None


def _drain(stream: object, tail: deque[str]) -> None:
    """Keep the last lines of a service's output (a pipe) until it closes."""
    for raw in iter(stream.readline, b""):  # type: ignore[attr-defined]
        tail.append(raw.decode(errors="replace"))
