"""Bad input against the real services: every key fuzzed, the stack still up and still right
(the payload generator and the watchers are in evcatcher/testing/fuzzing.py; bench/bench_fuzz.py runs the
same with 10,000 payloads per key).
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from evcatcher.launch import Host
from evcatcher.testing.fuzzing import (
    CATEGORIES,
    EXAMPLES,
    SUBSCRIBERS,
    StatsWatch,
    bad_payloads,
    body_of,
    envelope,
    fire_and_judge,
    fuzz_stack,
    key_of,
    malformed_accounted,
    stack_overrides,
)
from evcatcher.testing.stack import Collector, free_port, rss_kib
from services.estimate.policy import Decision, GiveUp, HardwarePolicy, Prediction
from shared.config import EstimateSettings, RigConfig, load_config
from shared.keys import Keys
from shared.messages import (
    Heartbeat,
    RailCommand,
    RailState,
    ServiceStats,
    ShotResult,
    ShotStart,
    ShotTruth,
)
from shared.messages import Prediction as PredictionMessage
from shared.reach import RailReach
from shared.session import wait_for_liveliness
from shared.topology import Topic
from shared.wire import Message, WireError, decode, encode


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
    payload = envelope("s" * 1_000_000, 1, {})
    with pytest.raises(WireError) as error:
        decode(payload, Heartbeat)
    assert len(str(error.value)) < 200
    extra = envelope("heartbeat", 1, dict(body_of(EXAMPLES["heartbeat"]), **{"k" * 10**6: 1}))
    with pytest.raises(WireError) as error:
        decode(extra, Heartbeat)
    assert len(str(error.value)) < 200
    with pytest.raises(WireError, match="schema version True"):
        decode(envelope("heartbeat", True, body_of(EXAMPLES["heartbeat"])), Heartbeat)


def test_the_policy_refuses_an_impact_a_net_beyond_the_span_and_clips_to_the_span() -> None:
    reach = RailReach.of(RigConfig())  # half span 0.30 m, net 0.24 m: refused past 0.54 m
    cases = ((5.0, None), (-0.6, None), (0.35, 0.30), (-0.41, -0.30), (0.5, 0.30), (0.2, 0.2))
    for x_m, expected in cases:
        policy = HardwarePolicy(EstimateSettings(), behi_count=12, reach=reach)
        policy.on_trigger(0.0)
        decision = None
        for k in range(12):
            t_s = (k + 1) * 0.01
            decision = policy.on_prediction(Prediction(t_s=t_s, x_m=x_m, sigma_m=0.01, ttc_s=0.4))
        if expected is None:
            assert isinstance(decision, GiveUp)
            assert "beyond the rail's reach" in decision.reason
            assert policy.n_out_of_reach == 1
            assert policy.state == "idle"
        else:
            assert isinstance(decision, Decision)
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
        results = Collector(session, keys.result, ShotResult)
        commands = Collector(session, keys.rail_command, RailCommand)
        states = Collector(session, keys.rail_state, RailState)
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


def _line_shot(
    shot_id: int, trigger_us: int, x_of_t: Any, n: int = 12, *, sigma_m: float = 0.01
) -> list[PredictionMessage]:
    return [
        PredictionMessage(
            shot_id=shot_id,
            index=k,
            t_us=trigger_us + (k + 1) * 10_000,
            elapsed_s=(k + 1) * 0.01,
            x_m=float(np.clip(x_of_t((k + 1) * 0.01), -10, 10)),  # as far as a valid one goes
            sigma_m=sigma_m,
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
        commands = Collector(session, keys.rail_command, RailCommand)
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
        # Then a real shot: the line x = 0.5 t, impact at 0.41 s, x = 0.205 m, each prediction
        # sure to 2 mm (an estimate on the few a shot opened late keeps, below
        # estimate.max_x_std_m).
        trigger_us = time.time_ns() // 1000
        start_pub.put(
            encode(ShotStart(shot_id=9999, trigger_us=trigger_us, source="sim", wall_ns=1))
        )
        for prediction in _line_shot(
            9999, trigger_us, lambda t: 0.5 * t, n_per_shot, sigma_m=0.002
        ):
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
            for prediction in _line_shot(
                10000, trigger_us, lambda t: 0.5 * t, n_per_shot, sigma_m=0.002
            ):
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
    """What VizSink needs of a ServiceRuntime, without a session: config, keys, counters."""

    def __init__(self) -> None:
        from shared.config import RigConfig

        self.config = RigConfig()
        self.keys = Keys("sim")
        self.counters: Counter[tuple[str, str]] = Counter()

    def subscribe(self, topic: Topic[Message], handler: Any) -> None:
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
