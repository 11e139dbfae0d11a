"""Start a host's services as separate processes behind the host's zenoh router.

`evcatcher up` and `evcatcher demo` both use this: one router session in this process
(listening on the host's endpoints, connecting to other hosts'), one child process per
service placed on the host, start-up confirmed by the services' liveliness tokens (never by
sleeping), shutdown by SIGINT with a SIGKILL fallback. With `supervise=True` a service that
dies after start-up is started again, after a back-off that doubles while it keeps dying
(`RESTART_BACKOFF_S`), each restart logged.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

import zenoh

from shared.cli import USER_ERROR_EXIT
from shared.config import RigConfig
from shared.errors import EvcatcherError
from shared.keys import Keys
from shared.session import open_session, router_config, wait_for_liveliness

log = logging.getLogger("evcatcher.launch")

# The module each service runs as (`python -m MODULE`).
SERVICE_MODULES = {
    "sensor": "services.sensor.service",
    "infer": "services.infer.service",
    "estimate": "services.estimate.service",
    "actuate": "services.actuate.service",
    "viz": "services.viz.service",
}


# Supervision: the first restart waits this long, each further one twice as long, at most
# the maximum; a service that stayed up RESTART_RESET_S starts again from the first.
RESTART_BACKOFF_S = 0.5
RESTART_BACKOFF_MAX_S = 8.0
RESTART_RESET_S = 30.0


class LaunchError(EvcatcherError):
    """A service did not come up, or died during start-up."""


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
        for service in self.services:
            self._spawn(service, append=False)
        self.wait_until_up()
        if self._supervise:
            self._supervisor = threading.Thread(
                target=self._supervise_loop, name=f"supervise-{self.host}", daemon=True
            )
            self._supervisor.start()

    def _spawn(self, service: str, *, append: bool) -> None:
        """Start one service process; a restarted one appends to its log."""
        command = [
            sys.executable,
            "-m",
            SERVICE_MODULES[service],
            "--host",
            self.host,
            *self._config_args,
            *self._extra_args.get(service, []),
        ]
        output = subprocess.DEVNULL
        if self._log_dir is not None:
            self._log_dir.mkdir(parents=True, exist_ok=True)
            mode = "ab" if append else "wb"
            output = (self._log_dir / f"{service}.log").open(mode)  # type: ignore[assignment]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.processes[service] = subprocess.Popen(
            command, stdout=output, stderr=subprocess.STDOUT, env=env
        )
        self._spawned_s[service] = time.monotonic()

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
                        self._log_hint([service]),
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
            raise LaunchError(f"{', '.join(dead())} exited during start-up{self._log_hint(dead())}")
        missing = sorted(s for s in self.services if self.keys.alive_of(s, self.host) not in seen)
        raise LaunchError(
            f"{', '.join(missing)} did not come up within {self._startup_timeout_s:.0f} s{self._log_hint(missing)}"
        )

    def _log_hint(self, services: Sequence[str]) -> str:
        if self._log_dir is None:
            return ""
        return " (see " + ", ".join(str(self._log_dir / f"{s}.log") for s in services) + ")"

    def stop(self, timeout_s: float = 10.0) -> None:
        self._stopping.set()
        if self._supervisor is not None:
            self._supervisor.join()
            self._supervisor = None
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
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
