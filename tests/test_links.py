"""How a host's services link to each other (network.links): peer to peer or via the router."""

from __future__ import annotations

import threading
import time

import pytest
from pydantic import ValidationError

from evcatcher.testing.stack import free_port
from shared.config import NetworkSettings
from shared.session import open_session, router_config, service_config


def _network(port: int, links: str) -> NetworkSettings:
    return NetworkSettings.model_validate(
        {"listen": [f"tcp/127.0.0.1:{port}"], "links": links, "connect_timeout_s": 5}
    )


def _linked(links: str) -> tuple[bool, bool, list[bytes]]:
    """Two services and a tool on one host: whether the services hold a direct link to each
    other, whether the tool (a client of the router) still receives, and what the second
    service got of the first's ten numbered puts (after its probes)."""
    network = _network(free_port(), links)
    got: list[bytes] = []
    tool_got = threading.Event()
    ten = threading.Event()

    def on_sample(sample: object) -> None:
        payload = sample.payload.to_bytes()  # type: ignore[attr-defined]
        got.append(payload)
        if sum(len(p) == 1 for p in got) >= 10:
            ten.set()

    with (
        open_session(router_config(network), what="router") as router,
        open_session(service_config(network, identity="sensor"), what="sensor") as sensor,
        open_session(service_config(network, identity="infer"), what="infer") as infer,
    ):
        subscriber = infer.declare_subscriber("test/behi", on_sample)
        watcher = router.declare_subscriber("test/behi", lambda sample: tool_got.set())
        direct = False
        for _ in range(30):  # gossip links the peers within moments of their opening
            direct = str(infer.info.zid()) in {str(z) for z in sensor.info.peers_zid()}
            if direct:
                break
            time.sleep(0.1)
        for _ in range(50):  # until both subscriptions are known at the publisher
            sensor.put("test/behi", b"probe")
            if got and tool_got.is_set():
                break
            time.sleep(0.1)
        for n in range(10):
            sensor.put("test/behi", bytes([n]))
        ten.wait(5.0)
        time.sleep(0.3)  # a duplicate would arrive by now
        subscriber.undeclare()
        watcher.undeclare()
    return direct, tool_got.is_set(), [p for p in got if p != b"probe"]


def test_peer_links_connect_the_services_directly_and_deliver_each_sample_once() -> None:
    direct, tool_got, received = _linked("auto")
    assert direct
    assert tool_got
    assert received == [bytes([n]) for n in range(10)]


def test_router_links_keep_every_message_on_the_router() -> None:
    direct, tool_got, received = _linked("router")
    assert not direct
    assert tool_got
    assert received == [bytes([n]) for n in range(10)]


def test_auto_links_are_the_router_on_a_secured_host_and_peer_is_refused_there() -> None:
    assert NetworkSettings().peer_links
    assert not NetworkSettings(links="router").peer_links
    with pytest.raises(ValidationError, match='secured host needs links = "router"'):
        NetworkSettings.model_validate(
            {"links": "peer", "auth": {"credentials_file": "credentials.txt"}}
        )
    with pytest.raises(ValidationError, match="links"):
        NetworkSettings.model_validate({"links": "direct"})
