"""Bad input against the real services: every key fuzzed, the stack still up and still right.

`bad_payloads` draws invalid payloads for a message type from a seeded generator, in
categories (random bytes, msgpack of the wrong shape, wrong schema names and versions, NaN
and inf in every float field, values out of range, wrong types, missing and extra fields,
deep nesting, payloads past the size limit). Every one of them must be refused by
`shared.wire.decode`, so a service's malformed counter accounts for each one it received.
`fuzz_stack` publishes them on every key of the rig (and sends malformed queries to the
rail table) against running services; bench/bench_fuzz.py runs the same with 10,000 per key.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import annotated_types
import msgpack
import numpy as np
import pytest
import zenoh

from evcatcher.launch import Host
from services.estimate.policy import HardwarePolicy, Prediction, RailReach
from shared.config import EstimateSettings, RailSettings, load_config
from shared.keys import Keys
from shared.messages import (
    Behi,
    Estimate,
    EStop,
    FireShot,
    Heartbeat,
    RailCommand,
    RailState,
    RailTable,
    ServiceStats,
    ShotResult,
    ShotStart,
    ShotTruth,
    Stamps,
)
from shared.messages import Prediction as PredictionMessage
from shared.session import wait_for_liveliness
from shared.wire import MAX_PAYLOAD_BYTES, Message, WireError, decode, encode
from tests.conftest import TINY_SIZE_PX, free_port

pytestmark = pytest.mark.slow

# A message of each kind that decodes: the base every mutation starts from.
_S = Stamps(event_ns=1, behi_ns=2, predict_ns=3)
EXAMPLES: dict[str, Message] = {
    "shot_start": ShotStart(shot_id=1, trigger_us=1_000, source="sim", wall_ns=5),
    "behi": Behi(
        shot_id=1,
        index=0,
        start_us=0,
        end_us=10_000,
        t_us=9_999,
        elapsed_s=0.01,
        n_events=3,
        width_px=TINY_SIZE_PX,
        height_px=TINY_SIZE_PX,
        bits=bytes(TINY_SIZE_PX * TINY_SIZE_PX // 8),
        stamps=_S,
    ),
    "prediction": PredictionMessage(
        shot_id=1, index=0, t_us=10_000, elapsed_s=0.01, x_m=0.1, sigma_m=0.01, ttc_s=0.3
    ),
    "estimate": Estimate(
        shot_id=1,
        x_impact_m=0.1,
        t_impact_us=400_000,
        origin_us=0,
        b0_m=0.0,
        b1_mps=0.5,
        std_m=0.01,
        n_predictions=3,
        committed=False,
        reason="running",
        mode="hardware",
        stamps=_S,
    ),
    "rail_command": RailCommand(
        shot_id=1, target_x_m=0.1, issued_us=1, issued_ns=1, reason="fuzz", stamps=_S
    ),
    "rail_state": RailState(t_us=1, x_m=0.0, v_mps=0.0, moving=False),
    "heartbeat": Heartbeat(sender="fuzz", wall_ns=1),
    "estop": EStop(reason="fuzz", sender="fuzz", wall_ns=1),
    "fire": FireShot(shot_id=1, seed=1),
    "truth": ShotTruth(
        shot_id=1, speed_mps=10.0, impact_x_m=0.1, impact_z_m=0.2, impact_us=2, trigger_us=1
    ),
    "result": ShotResult(
        shot_id=1,
        caught=True,
        reason="fuzz",
        carriage_x_m=0.1,
        impact_x_m=0.1,
        target_x_m=0.1,
        estimate_x_m=0.1,
    ),
    "stats": ServiceStats(
        service="fuzz",
        host="fuzz",
        wall_ns=1,
        received={"k": 1},
        published={},
        malformed={},
        dropped={},
        latency_ms_p50={"a->b": 1.0},
    ),
}
_NAME_OF = {type(m): n for n, m in EXAMPLES.items()}
CATEGORIES = (
    "random_bytes",
    "wrong_shape",
    "wrong_schema",
    "wrong_version",
    "non_finite",
    "out_of_range",
    "wrong_type",
    "missing_or_extra_field",
    "deep_nesting",
)


def key_of(keys: Keys, name: str) -> str:
    """The key expression a fuzzed message of EXAMPLES[name] goes to."""
    return keys.stats_of("fuzz") if name == "stats" else str(getattr(keys, name))


def _envelope(schema: Any, version: Any, body: Any) -> bytes:
    packed: bytes = msgpack.packb({"schema": schema, "v": version, "body": body})
    return packed


def _body(message: Message) -> dict[str, Any]:
    return message.model_dump(mode="python")


def _random_value(rng: np.random.Generator, depth: int = 0) -> Any:
    """A random msgpack-able value: ints, floats, strings, bytes, None/bools, lists, maps."""
    kind = int(rng.integers(0, 7 if depth < 3 else 5))
    n = int(rng.integers(0, 64))
    scalars: list[Any] = [
        int(rng.integers(-(2**63), 2**63 - 1)),
        float(rng.normal() * 10 ** float(rng.integers(-5, 300))),
        rng.bytes(n).hex(),
        rng.bytes(n),
        [None, True, False][n % 3],
    ]
    if kind < len(scalars):
        return scalars[kind]
    if kind == 5:
        return [_random_value(rng, depth + 1) for _ in range(n % 5)]
    return {str(i): _random_value(rng, depth + 1) for i in range(n % 5)}


def _wrong_value(current: Any, rng: np.random.Generator) -> Any:
    """A value of another type than `current` that pydantic's lax mode does not coerce."""
    if isinstance(current, bool | int | float) or current is None:
        choices: list[Any] = [[current], {"a": 1}, "text"]
    elif isinstance(current, str | bytes):
        choices = [None, [1], {"a": 1}, 12.5]
    else:  # a nested model or a map of counters
        choices = [[1], "text", 12]
    return choices[int(rng.integers(0, len(choices)))]


def _violations(kind: type[Message], rng: np.random.Generator) -> list[tuple[str, Any]]:
    """(field, value) pairs that break a declared bound: negative ids, too large, too long."""
    out: list[tuple[str, Any]] = []
    for name, info in kind.model_fields.items():
        for bound in info.metadata:
            limit: Any = getattr(bound, "ge", getattr(bound, "gt", getattr(bound, "le", None)))
            if isinstance(bound, annotated_types.Ge):
                out.append((name, limit - 1))
            elif isinstance(bound, annotated_types.Gt):
                out.append((name, limit - float(rng.random())))
            elif isinstance(bound, annotated_types.Le) and info.annotation is int:
                out.append((name, int(limit) + 1 + int(rng.integers(0, 10**6))))
            elif isinstance(bound, annotated_types.Le):
                out.append((name, limit + 1 + float(rng.random()) * 1e6))
            elif isinstance(bound, annotated_types.MaxLen):
                out.append((name, "x" * (bound.max_length + 1)))
    if kind is Behi:  # sizes past the limit, bits that do not match the size, windows reversed
        out += [("width_px", 4097), ("height_px", 0), ("bits", b"\x00" * 3)]
        out += [("start_us", 10**12)]
    return out


def _nested(depth: int) -> Any:
    value: Any = 0
    for _ in range(depth):
        value = [value]
    return value


def _raw_payload(
    category: str, i: int, kind: type[Message], rng: np.random.Generator
) -> bytes | None:
    """A payload that is wrong before its body is looked at, or None for a body mutation."""
    body = _body(EXAMPLES[_NAME_OF[kind]])
    if category == "random_bytes":
        payload = rng.bytes(int(rng.integers(0, 512)))
        # A leading map of three could start an envelope: keep the bytes garbage.
        return b"\xc1" + payload if payload[:1] in (b"\x83", b"\xde") else payload
    if category == "wrong_shape":
        value = _random_value(rng)
        wrapped = [value] if isinstance(value, dict) else value  # a map could be a valid body
        return bytes(msgpack.packb(value)) if i % 2 else _envelope(kind.schema_name, 1, wrapped)
    if category == "wrong_schema":
        others = [m for m in EXAMPLES.values() if type(m) is not kind]
        other = others[int(rng.integers(0, len(others)))]
        schema = other.schema_name if i % 3 else "x" * int(rng.integers(0, 10_000))
        return _envelope(schema, other.schema_version, _body(other))
    if category == "wrong_version":
        versions: list[Any] = [0, 2, -1, 99, True, 1.0, "1", None, 2**40, [1]]
        return _envelope(kind.schema_name, versions[i % len(versions)], body)
    if category == "deep_nesting" and i % 2:
        return b"\x91" * 2000 + b"\x00"  # beyond msgpack's stack
    return None


def _mutated_body(
    category: str, i: int, kind: type[Message], rng: np.random.Generator
) -> dict[str, Any]:
    """The example's body with one field broken the way `category` says."""
    body = _body(EXAMPLES[_NAME_OF[kind]])
    mutated = dict(body)
    floats = [n for n, f in kind.model_fields.items() if f.annotation in (float, float | None)]
    if category == "non_finite" and floats:
        mutated[floats[i % len(floats)]] = [math.nan, math.inf, -math.inf][i % 3]
    elif category == "non_finite":  # no float field: NaN and fractions where ints go
        ints = [n for n, f in kind.model_fields.items() if f.annotation is int]
        mutated[ints[i % len(ints)]] = [math.nan, math.inf, 0.5][i % 3]
    elif category == "out_of_range":
        violations = _violations(kind, rng)
        field_name, value = violations[i % len(violations)]
        mutated[field_name] = value
    elif category == "wrong_type":
        field_name = list(body)[i % len(body)]
        mutated[field_name] = _wrong_value(body[field_name], rng)
    elif category == "missing_or_extra_field" and i % 2:
        mutated[f"extra_{int(rng.integers(0, 1000))}" + "y" * (i % 50) * 100] = 1
    elif category == "missing_or_extra_field":
        required = [n for n, f in kind.model_fields.items() if f.is_required()]
        del mutated[required[i % len(required)]]
    else:  # deep_nesting as a field's value
        mutated[next(iter(body))] = _nested(400)
    return mutated


def bad_payloads(
    name: str, rng: np.random.Generator, count: int, *, huge: int = 0
) -> Iterator[tuple[str, bytes]]:
    """`count` invalid payloads for EXAMPLES[name] as (category, bytes), categories in turn,
    then `huge` payloads past MAX_PAYLOAD_BYTES (category "huge")."""
    kind = type(EXAMPLES[name])
    for i in range(count):
        category = CATEGORIES[i % len(CATEGORIES)]
        payload = _raw_payload(category, i, kind, rng)
        if payload is None:
            payload = _envelope(kind.schema_name, 1, _mutated_body(category, i, kind, rng))
        yield category, payload
    for j in range(huge):
        size = MAX_PAYLOAD_BYTES + 1 + j
        if name == "behi" and j % 2 == 0:
            body = dict(_body(EXAMPLES[name]), width_px=4096, height_px=4096, bits=bytes(size))
            yield "huge", _envelope(kind.schema_name, 1, body)
        else:
            yield "huge", bytes(size)


@dataclass
class FuzzReport:
    """What was sent: payloads per key and category, queries to the rail table."""

    sent: dict[str, Counter[str]] = field(default_factory=dict)
    queries: int = 0
    query_replies_ok: int = 0
    seconds: float = 0.0

    def total(self, key: str) -> int:
        return sum(self.sent.get(key, Counter()).values())

    def delivered(self, key: str) -> int:
        """The payloads a service can see: zenoh's transport refuses the huge ones
        (`transport/link/rx/max_message_size` is the wire's MAX_PAYLOAD_BYTES)."""
        return self.total(key) - self.sent.get(key, Counter())["huge"]


def fuzz_stack(
    session: zenoh.Session, keys: Keys, *, per_key: int, huge_per_key: int, seed: int
) -> FuzzReport:
    """Publish `per_key` (+ `huge_per_key`) invalid payloads on every key of `keys`, blocking
    on congestion so none is lost on the way, and send malformed queries to the rail table."""
    rng = np.random.default_rng(seed)
    report = FuzzReport()
    started = time.monotonic()
    for name in EXAMPLES:
        key = key_of(keys, name)
        publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        counts: Counter[str] = Counter()
        for category, payload in bad_payloads(name, rng, per_key, huge=huge_per_key):
            publisher.put(payload)
            counts[category] += 1
        report.sent[key] = counts
        publisher.undeclare()
    for i in range(max(10, per_key // 100)):
        selector = keys.rail_table + ["", "?x=1", "?;;;===&&", "?" + "z" * 2000][i % 4]
        query_payload = rng.bytes(int(rng.integers(0, 4096))) if i % 2 else None
        report.queries += 1
        for reply in session.get(selector, payload=query_payload, timeout=5.0):
            if reply.ok is not None:
                decode(reply.ok.payload.to_bytes(), RailTable)
                report.query_replies_ok += 1
    report.seconds = time.monotonic() - started
    return report


def rss_kib(pid: int) -> int:
    """A process's resident set size (VmRSS of /proc/PID/status), in KiB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for process {pid}")


class Watch:
    """Every valid message on a key (invalid ones, e.g. our own fuzz, are skipped)."""

    def __init__(self, session: zenoh.Session, key: str, kind: type[Message]) -> None:
        self.items: list[Any] = []
        self._kind = kind
        self._changed = threading.Condition()
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: Any) -> None:
        try:
            message = decode(sample.payload.to_bytes(), self._kind)
        except WireError:
            return
        with self._changed:
            self.items.append(message)
            self._changed.notify_all()

    def wait(self, condition: Any, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not condition(self.items):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(remaining)
            return True


class StatsWatch:
    """The latest ServiceStats of every service."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.latest: dict[str, ServiceStats] = {}
        self._changed = threading.Condition()
        self._sub = session.declare_subscriber(keys.stats, self._on)

    def _on(self, sample: Any) -> None:
        try:
            stats = decode(sample.payload.to_bytes(), ServiceStats)
        except WireError:
            return  # our own fuzz on the stats key
        with self._changed:
            self.latest[stats.service] = stats
            self._changed.notify_all()

    def wait(self, condition: Any, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not condition(self.latest):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(remaining)
            return True


def malformed_accounted(
    before: dict[str, ServiceStats], after: dict[str, ServiceStats], report: FuzzReport
) -> dict[tuple[str, str], tuple[int, int]]:
    """(service, key) -> (malformed counted during the fuzz, payloads delivered) for every key
    a service subscribes to and the fuzz covered."""
    out = {}
    for service, stats in after.items():
        for key in stats.received:
            if key in report.sent:
                was = before[service].malformed.get(key, 0) if service in before else 0
                out[(service, key)] = (stats.malformed.get(key, 0) - was, report.delivered(key))
    return out


# Which service must have counted the fuzz of a key (at least these; viz takes most keys).
SUBSCRIBERS = {
    "shot_start": {"estimate", "viz"},
    "behi": {"infer", "viz"},
    "prediction": {"estimate", "viz"},
    "estimate": {"viz"},
    "rail_command": {"actuate", "viz"},
    "rail_state": {"viz"},
    "fire": {"sensor"},
    "truth": {"actuate", "viz"},
    "result": {"viz"},
}


def stack_overrides(port: int, model: Path) -> list[str]:
    return [
        f'hosts.local.network.listen=["tcp/127.0.0.1:{port}"]',
        'hosts.local.services=["sensor", "infer", "estimate", "actuate", "viz"]',
        f'infer.model_path="{model}"',
        f"behi.input_size_px={TINY_SIZE_PX}",
    ]


# A simulated shot whose ball arrives 9 mm from the centre: the tiny model's noisy x still
# puts the net on it, so "caught" checks the plumbing, not the model.
CATCHABLE = FireShot(shot_id=2, seed=0)


def fire_and_judge(
    session: zenoh.Session, keys: Keys, results: Watch, commands: Watch
) -> tuple[ShotResult, RailCommand]:
    n_results, n_commands = len(results.items), len(commands.items)
    session.declare_publisher(keys.fire).put(encode(CATCHABLE))
    assert commands.wait(lambda items: len(items) > n_commands, 30.0), "no rail command"
    assert results.wait(lambda items: len(items) > n_results, 30.0), "no shot result"
    return results.items[-1], commands.items[-1]


def test_every_generated_payload_is_refused_by_the_codec() -> None:
    rng = np.random.default_rng(1)
    for name, example in EXAMPLES.items():
        kind = type(example)
        assert decode(encode(example), kind) == example
        seen: Counter[str] = Counter()
        for category, payload in bad_payloads(name, rng, 3 * len(CATEGORIES), huge=1):
            with pytest.raises(WireError):
                decode(payload, kind)
            seen[category] += 1
        assert set(seen) == {*CATEGORIES, "huge"}, name


def test_error_messages_stay_short_on_hostile_names() -> None:
    payload = _envelope("s" * 1_000_000, 1, {})
    with pytest.raises(WireError) as error:
        decode(payload, Heartbeat)
    assert len(str(error.value)) < 200
    extra = _envelope("heartbeat", 1, dict(_body(EXAMPLES["heartbeat"]), **{"k" * 10**6: 1}))
    with pytest.raises(WireError) as error:
        decode(extra, Heartbeat)
    assert len(str(error.value)) < 200
    with pytest.raises(WireError, match="schema version True"):
        decode(_envelope("heartbeat", True, _body(EXAMPLES["heartbeat"])), Heartbeat)


def test_the_policy_refuses_an_impact_a_net_beyond_the_span_and_clips_to_the_span() -> None:
    reach = RailReach.of(RailSettings())  # half span 0.30 m, net 0.24 m: refused past 0.54 m
    cases = ((5.0, None), (-0.6, None), (0.35, 0.30), (-0.41, -0.30), (0.5, 0.30), (0.2, 0.2))
    for x_m, expected in cases:
        policy = HardwarePolicy(EstimateSettings(), behi_count=12, reach=reach)
        policy.on_trigger(0.0)
        decision = None
        for k in range(12):
            t_s = (k + 1) * 0.01
            decision = policy.on_prediction(Prediction(t_s=t_s, x_m=x_m, sigma_m=0.01, ttc_s=0.4))
        if expected is None:
            assert decision is None
            assert policy.n_out_of_reach == 1
            assert policy.state == "idle"
        else:
            assert decision is not None
            assert decision.target_x_m == pytest.approx(expected, abs=1e-9)
            assert decision.x_impact_m == pytest.approx(x_m, abs=1e-9)  # the estimate itself


def test_fuzzing_every_key_leaves_the_stack_up_counting_and_still(
    tmp_path: Path, tiny_onnx: Path
) -> None:
    overrides = stack_overrides(free_port(), tiny_onnx)
    config = load_config(overrides=overrides)
    keys = Keys(config.name)
    with Host(
        config,
        host="local",
        config_args=[f"--set={o}" for o in overrides],
        extra_args={"viz": ["--save", str(tmp_path / "fuzz.rrd")]},
        log_dir=tmp_path / "logs",
        startup_timeout_s=120,
    ) as host:
        assert host.router is not None
        session = host.router
        stats = StatsWatch(session, keys)
        results = Watch(session, keys.result, ShotResult)
        commands = Watch(session, keys.rail_command, RailCommand)
        states = Watch(session, keys.rail_state, RailState)
        # A real shot first: routes warm, the model loaded, the reference answer.
        before_result, before_command = fire_and_judge(session, keys, results, commands)
        assert before_result.caught, before_result.reason
        assert stats.wait(lambda latest: set(host.processes) <= set(latest), 10.0)
        # Let the last shot's state settle and the rail come back before fuzzing.
        assert states.wait(lambda items: bool(items) and not items[-1].moving, 10.0)
        time.sleep(1.5)  # stats are published once a second: take a fresh baseline
        before = dict(stats.latest)
        rss_before = {s: rss_kib(p.pid) for s, p in host.processes.items()}
        n_commands, n_states = len(commands.items), len(states.items)

        report = fuzz_stack(session, keys, per_key=270, huge_per_key=1, seed=3)

        # Every service still alive and announced.
        assert all(p.poll() is None for p in host.processes.values())
        alive = host.alive_keys()
        assert alive <= wait_for_liveliness(session, keys.alive, alive, timeout_s=10.0)

        def counted(latest: dict[str, ServiceStats]) -> bool:
            accounted = malformed_accounted(before, latest, report)
            return all(got >= sent for got, sent in accounted.values())

        assert stats.wait(counted, 30.0), malformed_accounted(before, stats.latest, report)
        accounted = malformed_accounted(before, stats.latest, report)
        assert all(got == sent for got, sent in accounted.values()), accounted
        rss_after = {s: rss_kib(p.pid) for s, p in host.processes.items()}
        print(f"fuzz: {sum(map(report.total, report.sent))} payloads in {report.seconds:.1f} s")
        print("RSS KiB before/after:", {s: (rss_before[s], rss_after[s]) for s in rss_after})
        for name, services in SUBSCRIBERS.items():
            for service in services:
                assert (service, key_of(keys, name)) in accounted, (service, name)
        # No command came from the fuzz, and the rail stayed at the centre.
        assert len(commands.items) == n_commands, commands.items[n_commands:]
        assert len(states.items) > n_states
        assert all(abs(s.x_m) < 1e-9 and not s.moving for s in states.items[n_states:])
        assert report.query_replies_ok == report.queries
        # Memory: one copy of the largest payload at most stays behind.
        for service, kib in rss_after.items():
            assert kib - rss_before[service] < 96 * 1024, (service, rss_before, rss_after)

        # Still serving, and exactly as before: the same shot, the same command.
        after_result, after_command = fire_and_judge(session, keys, results, commands)
        assert after_result.caught, after_result.reason
        # Same events, same model: the same target (the rig-clock origin moved, hence 1e-9).
        assert after_command.target_x_m == pytest.approx(before_command.target_x_m, abs=1e-9)


def _line_shot(shot_id: int, trigger_us: int, x_of_t: Any, n: int = 12) -> list[PredictionMessage]:
    return [
        PredictionMessage(
            shot_id=shot_id,
            index=k,
            t_us=trigger_us + (k + 1) * 10_000,
            elapsed_s=(k + 1) * 0.01,
            x_m=float(np.clip(x_of_t((k + 1) * 0.01), -10, 10)),  # as far as a valid one goes
            sigma_m=0.01,
            ttc_s=0.41 - (k + 1) * 0.01,
        )
        for k in range(n)
    ]


@pytest.mark.parametrize("mode", ["hardware", "network_ttc"])
def test_well_formed_but_absurd_predictions_never_command_outside_the_span(
    tmp_path: Path, mode: str
) -> None:
    """Valid messages with absurd values: a ShotStart flood, shots flying to +-9 m, random
    predictions, a trigger an hour ahead. Every catch command stays inside the rail's span;
    a real shot still commits, on its trigger or (network_ttc) on its predictions alone."""
    port = free_port()
    overrides = [
        f'hosts.local.network.listen=["tcp/127.0.0.1:{port}"]',
        'hosts.local.services=["estimate", "actuate"]',
        f'estimate.mode="{mode}"',
        # The real shots below are exact lines in time: the paper's model reads them exactly.
        'estimate.motion_model="line"',
    ]
    n_per_shot = 12 if mode == "hardware" else 30  # network_ttc commits at ttc <= 0.21 s
    config = load_config(overrides=overrides)
    keys = Keys(config.name)
    half_span_m = config.rail.half_span_m
    rng = np.random.default_rng(5)
    with Host(
        config,
        host="local",
        config_args=[f"--set={o}" for o in overrides],
        log_dir=tmp_path / "logs",
        startup_timeout_s=90,
    ) as host:
        assert host.router is not None
        session = host.router
        commands = Watch(session, keys.rail_command, RailCommand)
        block = zenoh.CongestionControl.BLOCK
        start_pub = session.declare_publisher(keys.shot_start, congestion_control=block)
        pred_pub = session.declare_publisher(keys.prediction, congestion_control=block)
        now_us = time.time_ns() // 1000
        # A flood of triggers, ids and times anywhere a valid message allows.
        for _ in range(2000):
            start_pub.put(
                encode(
                    ShotStart(
                        shot_id=int(rng.integers(0, 2**62)),
                        trigger_us=now_us + int(rng.integers(-(10**9), 10**9)),
                        source="sim",
                        wall_ns=int(rng.integers(0, 2**62)),
                    )
                )
            )
        # Whole shots whose line leaves the rail: far out, fast, or random every BEHI.
        shapes = [
            lambda t: 9.0,
            lambda t: -9.0 + 0.0 * t,
            lambda t: 0.5 + 40.0 * t,
            lambda t: 0.0 - 60.0 * t,
            lambda t: float(rng.uniform(-10, 10)),
        ]
        for shot in range(100):
            trigger_us = time.time_ns() // 1000
            start_pub.put(
                encode(ShotStart(shot_id=shot, trigger_us=trigger_us, source="sim", wall_ns=1))
            )
            shape = shapes[shot % len(shapes)]
            for prediction in _line_shot(shot, trigger_us, shape, n_per_shot):
                pred_pub.put(encode(prediction))
        # Then a real shot: the line x = 0.5 t, impact at 0.41 s, x = 0.205 m.
        trigger_us = time.time_ns() // 1000
        start_pub.put(
            encode(ShotStart(shot_id=9999, trigger_us=trigger_us, source="sim", wall_ns=1))
        )
        for prediction in _line_shot(9999, trigger_us, lambda t: 0.5 * t, n_per_shot):
            time.sleep(0.005)  # paced like BEHIs: the trigger (another key) arrives first
            pred_pub.put(encode(prediction))
        assert commands.wait(lambda items: any(c.shot_id == 9999 for c in items), 10.0)
        if mode == "network_ttc":
            # A trigger an hour ahead opens a shot that would never time out; a shot with no
            # trigger (predictions only) must still commit once the estimate's clock sees it.
            far_us = time.time_ns() // 1000 + 3600 * 10**6
            start_pub.put(
                encode(ShotStart(shot_id=5000, trigger_us=far_us, source="sim", wall_ns=1))
            )
            trigger_us = time.time_ns() // 1000
            for prediction in _line_shot(10000, trigger_us, lambda t: 0.5 * t, n_per_shot):
                time.sleep(0.005)
                pred_pub.put(encode(prediction))
            assert commands.wait(lambda items: any(c.shot_id == 10000 for c in items), 10.0)
        catches = [c for c in commands.items if c.kind == "catch"]
        assert all(abs(c.target_x_m) <= half_span_m for c in catches), catches
        print(
            f"{mode}: catch commands from absurd shots:",
            [(c.shot_id, round(c.target_x_m, 3)) for c in catches if c.shot_id < 9999],
        )
        for shot_id in (9999, 10000) if mode == "network_ttc" else (9999,):
            real = [c for c in catches if c.shot_id == shot_id]
            assert len(real) == 1
            assert real[0].target_x_m == pytest.approx(0.205, abs=1e-6)
        assert all(p.poll() is None for p in host.processes.values())


class _CountingRuntime:
    """What VizSink needs of a ServiceRuntime, without a session: keys and counters."""

    def __init__(self) -> None:
        self.keys = Keys("sim")
        self.counters: Counter[tuple[str, str]] = Counter()

    def subscribe(self, key: str, kind: type[Message], handler: Any) -> None:
        pass

    def count(self, kind: str, key: str, n: int = 1) -> None:
        self.counters[(kind, key)] += n


def test_the_dashboard_keeps_bounded_state_over_a_long_session(tmp_path: Path) -> None:
    import rerun as rr

    from services.viz.service import MAX_POINTS_PER_SHOT, MAX_SHOTS, VizSink

    runtime = _CountingRuntime()
    recording = rr.RecordingStream("evcatcher-test", recording_id="fuzz")
    recording.save(str(tmp_path / "viz.rrd"))
    sink = VizSink(runtime, recording)  # type: ignore[arg-type]
    for shot in range(10 * MAX_SHOTS):
        sink.on_start(ShotStart(shot_id=shot, trigger_us=shot * 1000, source="sim", wall_ns=1))
        sink.on_truth(
            ShotTruth(
                shot_id=10**6 + shot,
                speed_mps=1.0,
                impact_x_m=0.0,
                impact_z_m=0.0,
                impact_us=1,
                trigger_us=0,
            )
        )
    last = 10 * MAX_SHOTS - 1
    flood = 2 * MAX_POINTS_PER_SHOT
    for k in range(flood):
        sink.on_prediction(
            PredictionMessage(
                shot_id=last, index=k, t_us=k, elapsed_s=0.01, x_m=0.0, sigma_m=0.01, ttc_s=0.1
            )
        )
    recording.flush()
    assert len(sink._trigger_us) <= MAX_SHOTS
    assert set(sink._predictions) <= set(sink._trigger_us)
    assert len(sink._predictions[last]) == MAX_POINTS_PER_SHOT
    assert runtime.counters[("dropped", runtime.keys.prediction)] == flood - MAX_POINTS_PER_SHOT
