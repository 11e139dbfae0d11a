"""The rig's topology, in one table: every topic, its message type, who sends and who receives it.

A topic's key is `evcatcher/<rig>/<path>` (`Keys.of(topic)`, shared/keys.py). The services
wire themselves from this table (`runtime.subscribe(topic, handler)`,
`runtime.publisher(topic)`, shared/runtime.py), so no call site pairs a key with a message
type by hand; the routers' access policy (shared/session.py `protected_keys`), the keys a
replay sends by default and the ones it sends only when named (evcatcher/commands/replay.py),
and the table in docs/services.md (`markdown_table`, checked by tests/test_topology.py) are
read from it too.

Identities are the service names (shared/config/network.py SERVICE_NAMES) and `operator`,
the tools an operator runs (`evcatcher demo`, `estop`, `record`, `replay`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, Literal, TypeVar

from shared.messages import (
    Behi,
    Estimate,
    EStop,
    FireShot,
    Heartbeat,
    Prediction,
    RailCommand,
    RailState,
    RailTable,
    ShotResult,
    ShotStart,
    ShotTruth,
    Track,
)
from shared.wire import Message

# Covariant: a Topic[Behi] is a Topic[Message] (the table holds every topic).
M_co = TypeVar("M_co", bound=Message, covariant=True)

# The identity of the tools an operator runs (an e-stop button, a console, the demo).
OPERATOR = "operator"


@dataclass(frozen=True)
class Topic(Generic[M_co]):
    """One key of a rig: the message on it, who publishes it and who receives it.

    receivers: None for a key open to every identity of the rig; else the key is protected,
    and on a secured rig (docs/security.md) only `publishers` may put on it and only
    `receivers` may receive it (a subscriber outside them is refused silently).
    """

    path: str
    message: type[M_co]
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    what: str
    receivers: tuple[str, ...] | None = None
    # Its messages move hardware (the rail, its watchdog, the launcher): a replay sends them
    # only when named, never through a wildcard.
    actuator: bool = False
    # Its messages exist only in the simulator (the true flight, the judge's verdict).
    simulated: bool = False
    # "put": published and subscribed; "query": a queryable the publisher serves and the
    # subscribers ask.
    pattern: Literal["put", "query"] = "put"
    # Published at real-time priority with express (no batching); off for the high-rate
    # state and the dashboard's estimate, which must not delay the command path.
    express: bool = True

    @property
    def protected(self) -> bool:
        """Whether the access policy keeps this key to its publishers and receivers."""
        return self.receivers is not None


SHOT_START = Topic(
    "sensor/shot_start",
    ShotStart,
    publishers=("sensor",),
    subscribers=("estimate", "viz"),
    what="a shot's trigger: opens the estimate's shot",
)
BEHI = Topic(
    "sensor/behi",
    Behi,
    publishers=("sensor",),
    subscribers=("infer", "viz"),
    what="one binary event history image of a shot",
)
TRACK = Topic(
    "sensor/track",
    Track,
    publishers=("sensor",),
    subscribers=("estimate",),
    what="the ball's flight fitted to its image so far: impact time and x (`[track]`)",
)
PREDICTION = Topic(
    "infer/prediction",
    Prediction,
    publishers=("infer",),
    subscribers=("estimate", "viz"),
    what="the network's ball x and time to contact for one BEHI",
)
ESTIMATE = Topic(
    "estimate/estimate",
    Estimate,
    publishers=("estimate",),
    subscribers=("viz", OPERATOR),
    what="the running impact estimate",
    express=False,
)
RAIL_COMMAND = Topic(
    "actuate/command",
    RailCommand,
    publishers=("estimate",),
    subscribers=("actuate", "viz", OPERATOR),
    receivers=("actuate",),
    actuator=True,
    what="the one rail move of a shot (or a safe hold / centre)",
)
HEARTBEAT = Topic(
    "actuate/heartbeat",
    Heartbeat,
    publishers=("estimate",),
    subscribers=("actuate",),
    receivers=("actuate",),
    actuator=True,
    what="the commander is alive: the actuator's watchdog holds the rail without it",
)
ESTOP = Topic(
    "actuate/estop",
    EStop,
    publishers=("estimate", "viz", OPERATOR),
    subscribers=("actuate",),
    receivers=("actuate",),
    actuator=True,
    what="halt the rail, or release it",
)
RAIL_STATE = Topic(
    "actuate/state",
    RailState,
    publishers=("actuate",),
    subscribers=("sensor", "viz", OPERATOR),
    what="the carriage position (the sensor records it with each shot under [record])",
    express=False,
)
RAIL_TABLE = Topic(
    "actuate/table",
    RailTable,
    publishers=("actuate",),
    subscribers=("estimate", "viz"),
    pattern="query",
    what="the position records and their move times",
)
FIRE = Topic(
    "sim/fire",
    FireShot,
    publishers=(OPERATOR,),
    subscribers=("sensor",),
    actuator=True,
    simulated=True,
    what="fire the simulated launcher",
)
TRUTH = Topic(
    "sim/truth",
    ShotTruth,
    publishers=("sensor",),
    subscribers=("actuate", "viz", OPERATOR),
    simulated=True,
    what="the simulated shot's true flight (never seen by infer or estimate)",
)
RESULT = Topic(
    "sim/result",
    ShotResult,
    publishers=("actuate",),
    subscribers=("sensor", "viz", OPERATOR),
    simulated=True,
    what="the simulated rail's verdict on a shot: caught or missed, and by how much",
)

# Every topic of a rig, in the order of a shot.
TOPICS: tuple[Topic[Message], ...] = (
    SHOT_START,
    BEHI,
    TRACK,
    PREDICTION,
    ESTIMATE,
    RAIL_COMMAND,
    HEARTBEAT,
    ESTOP,
    RAIL_STATE,
    RAIL_TABLE,
    FIRE,
    TRUTH,
    RESULT,
)


def topic_at(path: str) -> Topic[Message] | None:
    """The topic at a path below the rig root (`sensor/behi`), or None."""
    return next((t for t in TOPICS if t.path == path), None)


def actuator_topics() -> tuple[Topic[Message], ...]:
    """The topics whose messages move hardware."""
    return tuple(t for t in TOPICS if t.actuator)


def sensor_data_topics() -> tuple[Topic[Message], ...]:
    """What the sensor measures (its triggers and BEHIs): what a replay sends by default."""
    return tuple(
        t for t in TOPICS if t.publishers == ("sensor",) and not t.simulated and not t.actuator
    )


def _names(names: tuple[str, ...], *, receivers: tuple[str, ...] | None) -> str:
    return ", ".join(
        name if receivers is None or name in receivers else f"{name} (not on a secured rig)"
        for name in names
    )


def markdown_table() -> str:
    """The topology as the Markdown table of docs/services.md (one row per topic)."""
    rows = [
        "| key (`evcatcher/<rig>/...`) | message | published by | received by | |",
        "|---|---|---|---|---|",
    ]
    for t in TOPICS:
        notes = [t.what]
        if t.protected:
            notes.append("protected")
        if t.actuator:
            notes.append("actuator: replayed only when named")
        if t.pattern == "query":
            notes.append("a query, served by its publisher")
        rows.append(
            f"| `{t.path}` | `{t.message.__name__}` | {_names(t.publishers, receivers=None)} "
            f"| {_names(t.subscribers, receivers=t.receivers)} | {'; '.join(notes)} |"
        )
    return "\n".join(rows)
