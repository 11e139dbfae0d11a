"""The topology table (shared/topology.py) is what the services, the access policy, replay and
docs/services.md say: each is checked against it."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from evcatcher.commands.replay import DEFAULT_KEYS, actuator_keys, chosen
from shared import topology
from shared.config import SERVICE_NAMES
from shared.keys import Keys
from shared.session import protected_keys
from shared.topology import OPERATOR, TOPICS, markdown_table

ROOT = Path(__file__).resolve().parents[1]


def _docs_rows() -> list[str]:
    text = (ROOT / "docs" / "services.md").read_text()
    found = re.search(r"<!-- topology:[^>]*-->\n(.*?)\n<!-- /topology -->", text, re.S)
    assert found, "docs/services.md has no topology table"
    return found.group(1).splitlines()


def test_the_docs_table_is_the_topology_row_by_row() -> None:
    rows = _docs_rows()
    expected = markdown_table().splitlines()
    assert len(rows) == len(expected) == len(TOPICS) + 2
    for row, want in zip(rows, expected, strict=True):
        assert row == want


def _wiring(service: str) -> tuple[set[str], set[str]]:
    """The topics a service's module subscribes to and publishes on (`runtime.subscribe(
    topology.X, ...)`, `runtime.publisher(topology.X)`), by topic path."""
    tree = ast.parse((ROOT / "services" / service / "service.py").read_text())
    subscribed: set[str] = set()
    published: set[str] = set()
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
            continue
        if node.func.attr not in ("subscribe", "publisher") or not node.args:
            continue
        first = node.args[0]
        assert isinstance(first, ast.Attribute), f"{service}: {ast.unparse(node)} names no topic"
        assert isinstance(first.value, ast.Name), ast.unparse(node)
        assert first.value.id == "topology", ast.unparse(node)
        path = getattr(topology, first.attr).path
        (subscribed if node.func.attr == "subscribe" else published).add(path)
    return subscribed, published


def test_every_service_subscribes_and_publishes_what_the_topology_says() -> None:
    for service in SERVICE_NAMES:
        subscribed, published = _wiring(service)
        puts = [t for t in TOPICS if t.pattern == "put"]
        assert subscribed == {t.path for t in puts if service in t.subscribers}, service
        # A topic with one publisher is published by it; a protected key may allow more
        # publishers than publish it (the e-stop: any of estimate, viz, operator).
        assert published <= {t.path for t in puts if service in t.publishers}, service
        assert published >= {t.path for t in puts if t.publishers == (service,)}, service
    identities = {*SERVICE_NAMES, OPERATOR}
    for t in TOPICS:
        assert {*t.publishers, *t.subscribers} <= identities, t.path
        assert t.receivers is None or set(t.receivers) <= set(t.subscribers), t.path
        assert Keys("sim").of(t) == f"evcatcher/sim/{t.path}"


def test_the_access_policy_protects_the_topics_that_move_the_rail() -> None:
    keys = Keys("lab")
    protected = {p.key: (p.publishers, p.receivers) for p in protected_keys(keys)}
    assert protected == {
        keys.rail_command: (("estimate",), ("actuate",)),
        keys.heartbeat: (("estimate",), ("actuate",)),
        keys.estop: (("estimate", "viz", OPERATOR), ("actuate",)),
    }


def test_replay_sends_the_sensor_data_by_default_and_actuator_keys_only_when_named() -> None:
    keys = Keys("sim")
    assert DEFAULT_KEYS == ("sensor/shot_start", "sensor/behi", "sensor/track")
    assert actuator_keys(keys) == {keys.rail_command, keys.heartbeat, keys.estop, keys.fire}
    every = [keys.of(t) for t in TOPICS]
    assert [k for k in every if chosen(k, root=keys.root, patterns=None)] == [
        keys.shot_start,
        keys.behi,
        keys.of(topology.TRACK),
    ]
    wildcard = [k for k in every if chosen(k, root=keys.root, patterns=["*"])]
    assert keys.rail_command not in wildcard
    assert keys.truth in wildcard
    assert chosen(keys.rail_command, root=keys.root, patterns=["actuate/command"])
