"""The estimate service's own logic, driven through a stand-in runtime (no zenoh)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from services.estimate.service import EstimateService
from shared.config import RigConfig, parse_config
from shared.keys import Keys
from shared.messages import Estimate, Heartbeat, Prediction, RailCommand, RailTable, ShotStart
from shared.topology import Topic
from shared.wire import Message


class _Publisher:
    def __init__(self, sent: list[Any]) -> None:
        self.sent = sent

    def put(self, message: Any) -> None:
        self.sent.append(message)


class FakeRuntime:
    """What EstimateService (and InferService) use of a ServiceRuntime: config, keys,
    publishers, handlers, counters, the stop event."""

    def __init__(self, config: RigConfig) -> None:
        self.config = config
        self.keys = Keys(config.name)
        self.host = "local"
        self.sent: list[Any] = []
        self.handlers: dict[str, Callable[[Any], None]] = {}
        self.stop_event = threading.Event()
        self.counts: dict[str, int] = {}
        self.latencies: dict[str, list[float]] = {}

    def publisher(self, topic: Topic[Message]) -> _Publisher:
        return _Publisher(self.sent)

    def subscribe(self, topic: Topic[Message], handler: Callable[[Any], None]) -> None:
        self.handlers[self.keys.of(topic)] = handler

    def count(self, kind: str, key: str, n: int = 1) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + n

    def record_latency(self, stage: str, ms: float) -> None:
        self.latencies.setdefault(stage, []).append(ms)


def _prediction(
    shot_id: int, index: int, trigger_us: int, *, vx_mps: float = 0.5, sigma_m: float = 0.01
) -> Prediction:
    """Prediction `index` (10 ms apart from the trigger on) of a straight shot x = 0.01 +
    vx_mps t (t since trigger_us) whose impact is 0.3 s after the trigger."""
    elapsed_s = (index + 1) * 0.01
    return Prediction(
        shot_id=shot_id,
        index=index,
        t_us=trigger_us + (index + 1) * 10_000,
        elapsed_s=elapsed_s,
        x_m=0.01 + vx_mps * elapsed_s,
        sigma_m=sigma_m,
        ttc_s=0.3 - elapsed_s,
    )


def _predict(runtime: FakeRuntime, shot_id: int, trigger_us: int) -> None:
    """The 12 predictions of a straight shot x = 0.01 + 0.5 t (t since trigger_us)."""
    for index in range(12):
        runtime.handlers[runtime.keys.prediction](_prediction(shot_id, index, trigger_us))


def _shot(runtime: FakeRuntime, shot_id: int, trigger_us: int) -> RailCommand:
    runtime.handlers[runtime.keys.shot_start](
        ShotStart(shot_id=shot_id, trigger_us=trigger_us, source="sim", wall_ns=0)
    )
    _predict(runtime, shot_id, trigger_us)
    commands = [m for m in runtime.sent if isinstance(m, RailCommand) and m.shot_id == shot_id]
    assert len(commands) == 1
    return commands[0]


def test_one_absurd_time_costs_no_later_shot_its_precision() -> None:
    line = parse_config({"estimate": {"motion_model": "line"}})  # reads the straight shot exactly
    runtime = FakeRuntime(line)
    EstimateService(runtime, rail_table=None)  # type: ignore[arg-type]
    now_us = 1_765_000_000_000_000
    # A forged trigger far in the future opens (and loses) a shot of its own...
    runtime.handlers[runtime.keys.shot_start](
        ShotStart(shot_id=0, trigger_us=2**62, source="sim", wall_ns=0)
    )
    # ...and the next real shot is estimated as precisely as on a fresh service.
    command = _shot(runtime, 1, now_us)
    fresh = FakeRuntime(line)
    EstimateService(fresh, rail_table=None)  # type: ignore[arg-type]
    reference = _shot(fresh, 1, now_us)
    assert command.target_x_m == pytest.approx(0.01 + 0.5 * 0.3, abs=1e-6)
    assert command.target_x_m == pytest.approx(reference.target_x_m, abs=1e-9)
    assert command.issued_us == reference.issued_us


def test_a_commit_sends_the_rail_command_before_the_committed_estimate() -> None:
    # The rail waits on the command; the committed estimate is for the dashboard and the
    # operator, so its publish must not sit on the path to the rail.
    runtime = FakeRuntime(RigConfig())
    EstimateService(runtime, rail_table=None)  # type: ignore[arg-type]
    command = _shot(runtime, 1, time.time_ns() // 1000)
    at = runtime.sent.index(command)
    committed = [i for i, m in enumerate(runtime.sent) if isinstance(m, Estimate) and m.committed]
    assert committed == [at + 1]
    assert runtime.sent[at + 1].stamps.estimate_ns == command.stamps.estimate_ns > 0


def test_the_curve_in_the_hardware_mode_warns_at_start(caplog: pytest.LogCaptureFixture) -> None:
    # 12 predictions of the shipped model leave the curve's impact x std at 127-178 mm, above
    # max_x_std_m: every shot would be held, so the operator is told when the service starts.
    curve = parse_config({"estimate": {"motion_model": "curve"}})
    with caplog.at_level(logging.WARNING, logger="evcatcher.estimate"):
        EstimateService(FakeRuntime(curve), rail_table=None)  # type: ignore[arg-type]
    assert "too uncertain" in caplog.text
    caplog.clear()
    drag = parse_config({"estimate": {"motion_model": "drag"}})
    streaming = parse_config({"estimate": {"mode": "network_ttc", "motion_model": "curve"}})
    with caplog.at_level(logging.WARNING, logger="evcatcher.estimate"):
        EstimateService(FakeRuntime(drag), rail_table=None)  # type: ignore[arg-type]
        EstimateService(FakeRuntime(streaming), rail_table=None)  # type: ignore[arg-type]
    assert caplog.text == ""


def test_a_late_prediction_of_a_finished_shot_does_not_reopen_it() -> None:
    # network_ttc commits on predictions alone. Shot 1 commits; a forged trigger (shot 2,
    # stamped far ahead) opens a shot the next tick gives up; then a straggler of shot 1
    # arrives late (another key, so out of order). It must not reopen shot 1: were it open,
    # every prediction of the next untriggered shot would be dropped as an older shot's.
    config = RigConfig()
    config = config.model_copy(
        update={"estimate": config.estimate.model_copy(update={"mode": "network_ttc"})}
    )
    runtime = FakeRuntime(config)
    service = EstimateService(runtime, rail_table=None)  # type: ignore[arg-type]
    now_us = time.time_ns() // 1000
    _shot(runtime, 1, now_us)
    # It commits at the 9th prediction (TTC 0.21 s); the three after it publish nothing more,
    # so the dashboard's last estimate of the shot is the committed one.
    assert [m.committed for m in runtime.sent if isinstance(m, Estimate)][-1]
    runtime.handlers[runtime.keys.shot_start](
        ShotStart(shot_id=2, trigger_us=now_us + 3600 * 10**6, source="sim", wall_ns=0)
    )
    service.tick()  # gives the forged shot up
    assert [m.shot_id for m in runtime.sent if isinstance(m, RailCommand)] == [1, 2]
    straggler = _prediction(1, 11, now_us)  # t 120 ms, x 70 mm, TTC 0.18 s
    runtime.handlers[runtime.keys.prediction](straggler)
    assert service.policy.state == "idle"
    # The next shot, with no trigger seen, still commits on its own predictions.
    _predict(runtime, 3, now_us + 500_000)
    assert [m.shot_id for m in runtime.sent if isinstance(m, RailCommand)] == [1, 2, 3]
    # A restarted sensor counts its shots from the start again: a trigger makes an id live.
    runtime.handlers[runtime.keys.shot_start](
        ShotStart(shot_id=3, trigger_us=now_us + 1_000_000, source="sim", wall_ns=0)
    )
    _predict(runtime, 3, now_us + 1_000_000)
    assert [m.shot_id for m in runtime.sent if isinstance(m, RailCommand)] == [1, 2, 3, 3]


def _wait_for(condition: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def test_the_timer_thread_gives_a_quiet_shot_up_and_beats_without_polling() -> None:
    # Nothing calls tick(): the timer thread alone sends the heartbeats and gives up a shot
    # whose predictions stopped, and it wakes only for those, not every few milliseconds.
    runtime = FakeRuntime(RigConfig())
    service = EstimateService(runtime, rail_table=None)  # type: ignore[arg-type]
    ticks: list[float] = []
    on_tick = service.policy.on_tick

    def counted(now_s: float) -> Any:
        ticks.append(now_s)
        return on_tick(now_s)

    service.policy.on_tick = counted  # type: ignore[method-assign]
    thread = service.start_timers()
    try:
        now_us = time.time_ns() // 1000
        runtime.handlers[runtime.keys.shot_start](
            ShotStart(shot_id=7, trigger_us=now_us, source="sim", wall_ns=0)
        )
        runtime.handlers[runtime.keys.prediction](_prediction(7, 0, now_us))
        started = time.monotonic()
        assert _wait_for(lambda: any(isinstance(m, RailCommand) for m in runtime.sent), 2.0)
        waited_s = time.monotonic() - started
        (command,) = [m for m in runtime.sent if isinstance(m, RailCommand)]
        assert command.shot_id == 7
        assert command.kind == runtime.config.actuate.safe_action
        assert "no prediction" in command.reason
        # Given up one prediction timeout (0.3 s) after the last input, not much later.
        assert waited_s < runtime.config.estimate.prediction_timeout_s + 0.25
        time.sleep(0.3)
        beats = [m for m in runtime.sent if isinstance(m, Heartbeat)]
        assert len(beats) >= 4  # every 0.1 s
    finally:
        runtime.stop_event.set()
        thread.join(timeout=2.0)
    assert not thread.is_alive()
    # About one wake per heartbeat plus the timeout: a 5 ms poll would have ticked ~120 times.
    assert len(ticks) < 30, len(ticks)


def test_the_timer_commits_a_deadline_shot_at_its_deadline() -> None:
    # Deadline mode, predictions only until well before the deadline: nothing but the timer
    # thread can commit, and it does so within a few milliseconds of the deadline.
    config = RigConfig()
    config = config.model_copy(
        update={"estimate": config.estimate.model_copy(update={"mode": "deadline"})}
    )
    table = RailTable(
        targets_m=[0.0, 0.1, 0.2, 0.3],
        move_s=[0.0, 0.05, 0.07, 0.09],
        command_latency_s=0.0005,
        half_span_m=0.3,
        net_width_m=0.24,
    )
    runtime = FakeRuntime(config)
    service = EstimateService(runtime, rail_table=table)
    thread = service.start_timers()
    try:
        now_us = time.time_ns() // 1000
        runtime.handlers[runtime.keys.shot_start](
            ShotStart(shot_id=3, trigger_us=now_us, source="sim", wall_ns=0)
        )
        # Five predictions stamped 10-50 ms after the trigger, of an impact 0.3 s after it:
        # the deadline is ~0.3 - 0.05 - margin s after the trigger, after the last of them.
        for index in range(5):
            prediction = _prediction(3, index, now_us, vx_mps=0.3, sigma_m=0.005)
            runtime.handlers[runtime.keys.prediction](prediction)
        assert not [m for m in runtime.sent if isinstance(m, RailCommand)]
        assert _wait_for(lambda: any(isinstance(m, RailCommand) for m in runtime.sent), 1.0)
    finally:
        runtime.stop_event.set()
        thread.join(timeout=2.0)
    (command,) = [m for m in runtime.sent if isinstance(m, RailCommand)]
    assert command.kind == "catch"
    assert command.reason.startswith("deadline")
    (late_ms,) = runtime.latencies["deadline->command"]
    assert 0.0 <= late_ms < 5.0, late_ms  # the 5 ms tick loop it replaces: up to 5 ms late
    # The command carries its deadline, after the last prediction it was made from.
    assert command.stamps.due_ns > command.stamps.predict_ns
    assert (command.stamps.command_ns - command.stamps.due_ns) / 1e6 == pytest.approx(late_ms)
