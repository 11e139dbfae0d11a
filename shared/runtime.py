"""What every service process shares: its session, liveliness token, counters and shutdown.

A service subclasses nothing: it builds a `ServiceRuntime`, declares its subscribers through
`runtime.subscribe(topic, handler)` (which decodes as the topic's message type, validates and
counts every payload, so a malformed one is logged and counted and the service keeps
serving), publishes through `runtime.publisher(topic)`, and calls `runtime.serve()` which
blocks until SIGINT/SIGTERM. The topics, with their message types, are shared/topology.py.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from types import FrameType
from typing import Any, Generic, TypeVar

import zenoh

from shared.cli import launcher_pid
from shared.config import RigConfig
from shared.keys import Keys
from shared.messages import ServiceStats
from shared.session import now_ns, open_session, service_config
from shared.topology import Topic
from shared.wire import MAX_PAYLOAD_BYTES, Message, WireError, decode, encode

M = TypeVar("M", bound=Message)
log = logging.getLogger("evcatcher")

MSGPACK = "application/msgpack"


class Publisher(Generic[M]):
    """A declared zenoh publisher that encodes messages and counts what it sends."""

    def __init__(self, runtime: ServiceRuntime, key: str, *, express: bool) -> None:
        self._runtime = runtime
        self.key = key
        self._pub = runtime.session.declare_publisher(
            key,
            encoding=zenoh.Encoding(MSGPACK),
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME if express else zenoh.Priority.DATA,
            express=express,
        )

    def put(self, message: M) -> None:
        self._pub.put(encode(message))
        self._runtime.count("published", self.key)


class ServiceRuntime:
    """One service process's session, liveliness token, counters and stop flag."""

    def __init__(
        self,
        config: RigConfig,
        *,
        service: str,
        host: str,
        session: zenoh.Session | None = None,
        stop_event: threading.Event | None = None,
    ) -> None:
        """`session` and `stop_event` given: the service shares them with others in its process
        (services/together.py), which closes the session once they have all stopped, and its
        handlers run in the thread that delivers each sample (`subscribe`)."""
        if host not in config.hosts:
            raise ValueError(
                f"host {host!r} is not in the configuration (hosts: {sorted(config.hosts)})"
            )
        self.config = config
        self.service = service
        self.host = host
        self.keys = Keys(config.name)
        self._owns_session = session is None
        self.session = (
            open_session(
                service_config(config.hosts[host].network, identity=service, host=host),
                what=service,
            )
            if session is None
            else session
        )
        self.stop_event = threading.Event() if stop_event is None else stop_event
        self._lock = threading.Lock()
        self._counters: dict[str, Counter[str]] = {
            "received": Counter(),
            "published": Counter(),
            "malformed": Counter(),
            "dropped": Counter(),
        }
        self._latency_ms: dict[str, deque[float]] = {}
        self._keep: list[Any] = []
        self._stats_pub: Publisher[ServiceStats] = Publisher(
            self, self.keys.stats_of(service), express=False
        )
        self._token: Any = None
        self._launcher_pid = launcher_pid()

    # -- counters -----------------------------------------------------------------------
    def count(self, kind: str, key: str, n: int = 1) -> None:
        with self._lock:
            self._counters[kind][key] += n

    def counts(self, kind: str) -> dict[str, int]:
        with self._lock:
            return dict(self._counters[kind])

    def record_latency(self, stage: str, ms: float) -> None:
        with self._lock:
            self._latency_ms.setdefault(stage, deque(maxlen=500)).append(ms)

    # -- wiring -------------------------------------------------------------------------
    def publisher(self, topic: Topic[M]) -> Publisher[M]:
        """A publisher on the topic's key, at the topic's priority."""
        return Publisher(self, self.keys.of(topic), express=topic.express)

    def subscribe(self, topic: Topic[M], handler: Callable[[M], None]) -> None:
        """Decode every sample on the topic's key as its message type and pass it to
        `handler` (a zenoh thread).

        A payload that does not decode is counted as malformed and logged (rate-limited);
        a handler that raises is logged and counted, and the subscriber keeps running.
        """
        key, kind = self.keys.of(topic), topic.message
        last_log = [0.0]

        def on_sample(sample: Any) -> None:
            self.count("received", key)
            try:
                # Size first: to_bytes() copies, and a hostile payload may be huge.
                size = len(sample.payload)
                if size > MAX_PAYLOAD_BYTES:
                    raise WireError(
                        f"{kind.schema_name}: payload of {size} bytes exceeds {MAX_PAYLOAD_BYTES}"
                    )
                message = decode(sample.payload.to_bytes(), kind)
            except WireError as error:
                self.count("malformed", key)
                if time.monotonic() - last_log[0] > 1.0:
                    last_log[0] = time.monotonic()
                    log.warning("%s: malformed payload on %s: %s", self.service, key, error)
                return
            try:
                handler(message)
            except Exception:
                self.count("malformed", key)
                log.exception("%s: handler for %s failed", self.service, key)

        self._keep.append(
            self.session.declare_subscriber(
                key, on_sample if self._owns_session else _in_delivering_thread(on_sample)
            )
        )

    # -- lifetime -----------------------------------------------------------------------
    def announce(self) -> None:
        """Declare the liveliness token: the service is ready (once; again: nothing)."""
        if self._token is not None:
            return
        self._token = self.session.liveliness().declare_token(
            self.keys.alive_of(self.service, self.host)
        )
        log.info("%s on %s is up (rig %s)", self.service, self.host, self.config.name)

    def publish_stats(self) -> None:
        with self._lock:
            latency = {
                stage: float(sorted(values)[len(values) // 2])
                for stage, values in self._latency_ms.items()
                if values
            }
            counters = {kind: dict(c) for kind, c in self._counters.items()}
        self._stats_pub.put(
            ServiceStats(
                service=self.service,
                host=self.host,
                wall_ns=now_ns(),
                latency_ms_p50=latency,
                pid=os.getpid(),
                launcher_pid=self._launcher_pid or 0,
                **counters,
            )
        )

    def serve(self, *, tick: Callable[[], None] | None = None, tick_s: float = 0.005) -> None:
        """Announce, then run until SIGINT/SIGTERM, calling `tick` every tick_s seconds."""
        serve_all([Serving(self, tick=tick, tick_s=tick_s)])

    def _launcher_gone(self) -> bool:
        """Whether the launcher that started this service died (the process was handed to
        another parent): where the kernel's parent-death signal (shared/cli.py) does not
        exist, this is what ends the service within a second of its launcher."""
        if self._launcher_pid is None or os.getppid() == self._launcher_pid:
            return False
        log.warning("%s: its launcher (pid %d) is gone; stopping", self.service, self._launcher_pid)
        return True

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        self._keep.clear()
        if self._owns_session:
            self.session.close()
        log.info("%s on %s stopped", self.service, self.host)


def _in_delivering_thread(callback: Callable[[Any], None]) -> Any:
    """`callback`, run by zenoh in the thread that delivers the sample (zenoh's default hands
    each sample to a Python thread to wake). For a publisher on the one zenoh session, that is
    the one in its put: the services of one process pass a sample on with no wake-up (a bare
    put -> callback at one message per 10 ms: 46 us p50, 82 with the hand-off). From another
    process it is zenoh's receive thread. The services' handlers hold their own lock at most
    while they publish to another (estimate's, into actuate's handler), and none publishes
    back: no lock order inverts."""
    try:
        return zenoh.handlers.Callback(callback, indirect=False)
    except TypeError:  # a zenoh-python without the option: its own thread hand-off
        return callback


# What ends a serving process (the launcher sends SIGTERM, a terminal SIGINT).
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@dataclass(frozen=True)
class Serving:
    """A service built on its runtime: what `serve_all` runs for it, and how it ends."""

    runtime: ServiceRuntime
    # Called every tick_s seconds while serving (None: nothing to do on a clock).
    tick: Callable[[], None] | None = None
    tick_s: float = 0.25
    # Called once the runtime has closed: joins the service's threads, releases its devices,
    # and raises what made the service stop, if anything did.
    close: Callable[[], None] | None = None


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """While inside, SIGINT and SIGTERM set `stop`; the previous handlers come back after
    (only the main thread may install handlers: elsewhere nothing changes).

    The handler sets the event from a thread of its own. A handler runs in the main thread
    between two of its bytecodes, which may be inside `stop.wait` holding the event's lock:
    `stop.set()` right there would wait for that lock forever (a service hung so on its
    launcher's SIGTERM). The thread takes the lock once the interrupted wait lets it go.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum: int, frame: FrameType | None) -> None:
        threading.Thread(target=stop.set, name="stop", daemon=True).start()

    previous = {signum: signal.signal(signum, on_signal) for signum in _STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextmanager
def frozen_start_up() -> Iterator[None]:
    """Keep what start-up made (modules, the model, the session) out of Python's full
    garbage collections while serving (gc.freeze; thawed on leaving).

    The collector runs inside whichever handler allocates when its count is passed: in one
    process (bench_pipeline.py --one-process, 60 shots) one full collection of 63-66 ms
    would stall the shot it fell in; frozen, the full collection scans only what came after
    and takes 0.7-0.8 ms. The young collections (0.1-0.2 ms, about every fourth BEHI) stay.
    """
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def serve_all(servings: Sequence[Serving]) -> None:
    """Announce each service, then run until SIGINT/SIGTERM or until a service sets its stop
    event: each one's tick every its tick_s, each one's stats once a second; then close every
    runtime, the last started first. The services of one process share one stop event."""
    stop = servings[0].runtime.stop_event
    if any(serving.runtime.stop_event is not stop for serving in servings):
        raise ValueError("the services of one process must share one stop event")

    with stop_on_signals(stop), frozen_start_up():
        for serving in servings:
            serving.runtime.announce()
        start = time.monotonic()
        due = [start + serving.tick_s for serving in servings]
        next_stats = start + 1.0
        while not stop.wait(min(serving.tick_s for serving in servings)):
            now = time.monotonic()
            for i, serving in enumerate(servings):
                if serving.tick is not None and now >= due[i]:
                    due[i] = now + serving.tick_s
                    serving.tick()
            if now >= next_stats:
                next_stats += 1.0
                for serving in servings:
                    serving.runtime.publish_stats()
                if servings[0].runtime._launcher_gone():
                    break
        for serving in reversed(servings):
            serving.runtime.close()


def run_servings(servings: Sequence[Serving]) -> None:
    """`serve_all`, then the stop event set and each service's own close, the last started
    first (every one, even when an earlier one raises: the first error is raised after)."""
    error: BaseException | None = None
    try:
        serve_all(servings)
    finally:
        servings[0].runtime.stop_event.set()  # every thread of the services ends now
        for serving in reversed(servings):
            if serving.close is None:
                continue
            try:
                serving.close()
            except BaseException as raised:  # re-raised below, after the others closed
                error = error or raised
    if error is not None:
        raise error
