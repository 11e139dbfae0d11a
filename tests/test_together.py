"""Several services in one process (services/together.py) and the serving they share."""

from __future__ import annotations

import argparse
import gc
import signal
import threading

import pytest

from services.together import main as together_main
from services.together import service_list
from shared.errors import EvcatcherError
from shared.runtime import ServiceRuntime, Serving, run_servings, stop_on_signals


def test_services_are_taken_in_their_start_order() -> None:
    assert service_list("sensor, infer,estimate") == ["estimate", "infer", "sensor"]
    for bad, named in [
        ("viz", "viz is not one"),
        ("infer,infer", "at most once"),
        (" , ", "name each"),
    ]:
        with pytest.raises(argparse.ArgumentTypeError, match=named):
            service_list(bad)


def test_an_unknown_host_is_an_error_before_any_session() -> None:
    with pytest.raises(EvcatcherError, match="host 'nowhere' is not in the configuration"):
        together_main(["--services", "estimate", "--host", "nowhere"])


class _Runtime:
    """What serve_all and run_servings use of a ServiceRuntime."""

    def __init__(self, stop: threading.Event, log: list[str], name: str) -> None:
        self.stop_event = stop
        self._log = log
        self._name = name

    def announce(self) -> None:
        self._log.append(f"announce {self._name}")
        # While serving, what start-up made is out of the garbage collector's full passes.
        self._log.append(f"frozen {gc.get_freeze_count() > 0}")

    def publish_stats(self) -> None:
        pass

    def _launcher_gone(self) -> bool:
        return False

    def close(self) -> None:
        self._log.append(f"close runtime {self._name}")


def _serving(stop: threading.Event, log: list[str], name: str, *, fails: bool = False) -> Serving:
    def close() -> None:
        log.append(f"close {name}")
        if fails:
            raise RuntimeError(f"{name} failed")

    ticks = 0

    def tick() -> None:
        nonlocal ticks
        ticks += 1
        if name == "a" and ticks == 3:
            stop.set()  # a service that stops the process (its source ended, a camera lost)

    runtime: ServiceRuntime = _Runtime(stop, log, name)  # type: ignore[assignment]
    return Serving(runtime, tick=tick, tick_s=0.01, close=close)


def test_serving_together_stops_all_when_one_stops_and_closes_every_one() -> None:
    stop = threading.Event()
    log: list[str] = []
    servings = [
        _serving(stop, log, "a"),
        _serving(stop, log, "b", fails=True),
        _serving(stop, log, "c"),
    ]
    with pytest.raises(RuntimeError, match="b failed"):
        run_servings(servings)
    assert log == [
        "announce a",
        "frozen True",
        "announce b",
        "frozen True",
        "announce c",
        "frozen True",
        "close runtime c",
        "close runtime b",
        "close runtime a",
        # Every service's close runs, the last started first, though b's raised.
        "close c",
        "close b",
        "close a",
    ]
    assert gc.get_freeze_count() == 0  # thawed once the services stopped


def test_the_services_of_one_process_share_one_stop_event() -> None:
    log: list[str] = []
    servings = [_serving(threading.Event(), log, "a"), _serving(threading.Event(), log, "b")]
    with pytest.raises(ValueError, match="share one stop event"):
        run_servings(servings)


def test_a_signal_that_lands_inside_the_stop_events_wait_stops_instead_of_hanging() -> None:
    """A handler runs between two bytecodes of the main thread, which may be inside
    `stop.wait()` holding the event's lock; setting the event right there would wait for that
    lock forever (a service hung so on its launcher's SIGTERM)."""
    stop = threading.Event()
    before = signal.getsignal(signal.SIGTERM)
    with stop_on_signals(stop):
        handler = signal.getsignal(signal.SIGTERM)
        assert callable(handler)

        def interrupted_wait() -> None:
            with stop._cond:  # type: ignore[attr-defined]  # what an interrupted wait holds
                handler(signal.SIGTERM, None)

        waiter = threading.Thread(target=interrupted_wait, daemon=True)
        waiter.start()
        waiter.join(2.0)
        assert not waiter.is_alive(), "the handler waited for the lock its own thread held"
        assert stop.wait(2.0)
    assert signal.getsignal(signal.SIGTERM) is before


def test_services_on_one_session_pass_a_sample_on_in_the_publishers_thread() -> None:
    """On a shared session a service's handler runs inside the put that delivers its sample:
    no thread to wake between the services of one process (a plain zenoh subscriber on that
    session gets it on a thread of zenoh's)."""
    import zenoh

    from shared import topology
    from shared.config import RigConfig
    from shared.messages import Heartbeat
    from shared.session import now_ns

    session = zenoh.open(zenoh.Config())
    try:
        config, stop = RigConfig(), threading.Event()
        receiver, sender = (
            ServiceRuntime(config, service=name, host="local", session=session, stop_event=stop)
            for name in ("actuate", "estimate")
        )
        threads: dict[str, int] = {}
        got = threading.Barrier(2, timeout=2.0)

        def on_heartbeat(message: Heartbeat) -> None:
            threads["service"] = threading.get_ident()

        def plain(sample: object) -> None:
            threads["plain"] = threading.get_ident()
            got.wait()

        receiver.subscribe(topology.HEARTBEAT, on_heartbeat)
        declared = session.declare_subscriber(receiver.keys.heartbeat, plain)
        sender.publisher(topology.HEARTBEAT).put(Heartbeat(sender="test", wall_ns=now_ns()))
        assert threads.get("service") == threading.get_ident()  # before the put returned
        got.wait()
        assert threads["plain"] != threading.get_ident()
        declared.undeclare()
    finally:
        session.close()
