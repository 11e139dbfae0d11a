"""The simulated rail's timeline, the catch judge's edges, and the two baselines."""

from __future__ import annotations

import numpy as np
import pytest

from services.actuate.baselines import oracle_target_index, random_target_index
from services.actuate.judge import judge_shot
from services.actuate.rails.base import RailBusyError
from services.actuate.rails.plan import SHOT_HISTORY
from services.actuate.rails.sim import SimRail
from services.actuate.records import PositionRecords, RecordIndexError
from shared.catch import judge
from shared.config import BallSettings, RailSettings
from shared.errors import EvcatcherError

RAIL = RailSettings()
BALL = BallSettings()
# Defaults: net 0.24 m wide, ball radius 0.02 m -> the centre may be 0.10 m off the
# carriage; bottom edge at z = 0, 0.40 m high -> the centre may lie in [0.02, 0.38] m.
X_LIMIT_M = 0.10
Z_LOW_M = 0.02
Z_HIGH_M = 0.38


@pytest.fixture(scope="module")
def records() -> PositionRecords:
    return PositionRecords(RAIL)


def _at(rail: SimRail, t_s: float) -> float:
    return float(rail.position_at(np.array([t_s]))[0])


def test_rail_rests_at_centre_before_a_command(records: PositionRecords) -> None:
    rail = SimRail(RAIL, records)
    t_s = np.linspace(-1.0, 5.0, 101)
    pos, vel, acc = rail.state_at(t_s)
    assert not pos.any()
    assert not vel.any()
    assert not acc.any()
    rail.command(records.index_for(0.2), 1.0)
    assert not rail.position_at(np.linspace(0.0, 1.0 + RAIL.command_latency_s, 50)).any()


def test_rail_reaches_the_target_at_the_planned_time(records: PositionRecords) -> None:
    rail = SimRail(RAIL, records)
    index = records.index_for(0.2)
    shot = rail.command(index, 1.0)
    arrive_t_s = 1.0 + RAIL.command_latency_s + records.move(index).duration_s
    assert shot.arrive_t_s == arrive_t_s
    assert shot.target_x_m == pytest.approx(0.2, abs=1e-12)
    pos, vel, _ = rail.state_at(np.array([arrive_t_s - 0.01, arrive_t_s, arrive_t_s + 0.1]))
    assert 0.19 < pos[0] < shot.target_x_m
    assert vel[0] > 0
    assert pos[1] == shot.target_x_m
    assert pos[2] == shot.target_x_m
    assert vel[1] == 0.0
    # The paper's rail: 200 mm from rest in 170.67 ms at 1300 m/s^3 and 50 m/s^2.
    assert records.move(index).duration_s == pytest.approx(0.170671, abs=1e-6)


def test_rail_refuses_a_second_command_until_back_at_centre(records: PositionRecords) -> None:
    rail = SimRail(RAIL, records)
    shot = rail.command(records.index_for(-0.3), 0.0)
    for t_s in (0.05, shot.arrive_t_s + 0.01, shot.return_t_s + 0.01):
        with pytest.raises(RailBusyError, match="rail busy"):
            rail.command(records.index_for(0.1), t_s)
    assert rail.shots == (shot,)
    again = rail.command(records.index_for(0.1), shot.done_t_s)
    assert list(rail.shots) == [shot, again]
    assert _at(rail, 0.5 * (shot.arrive_t_s + shot.return_t_s)) == -0.3
    assert _at(rail, again.arrive_t_s) == pytest.approx(0.1, abs=1e-12)


def test_rail_returns_to_centre(records: PositionRecords) -> None:
    rail = SimRail(RAIL, records)
    shot = rail.command(records.index_for(0.24), 0.0)
    assert shot.return_t_s == pytest.approx(shot.arrive_t_s + RAIL.return_delay_s)
    assert shot.return_move.duration_s == pytest.approx(shot.move.duration_s, abs=1e-9)
    pos = rail.position_at(np.array([shot.return_t_s, shot.return_t_s + 0.05, shot.done_t_s]))
    assert pos[0] == pytest.approx(0.24, abs=1e-12)
    assert 0.0 < pos[1] < 0.24
    assert pos[2] == 0.0
    assert rail.busy_until_s == shot.done_t_s


def test_rail_holds_the_target_until_the_ball_is_due(records: PositionRecords) -> None:
    # A slow ball: the move ends long before the expected impact 0.55 s after the command.
    rail = SimRail(RAIL, records)
    shot = rail.command(records.index_for(-0.12), 1.0, hold_s=0.55)
    assert shot.arrive_t_s < 1.3
    assert shot.return_t_s == pytest.approx(1.55 + RAIL.return_delay_s)
    pos = rail.position_at(np.array([shot.arrive_t_s + RAIL.return_delay_s + 0.01, 1.55]))
    np.testing.assert_allclose(pos, -0.12, atol=1e-12)  # without hold_s it would be returning
    # A hold shorter than the move changes nothing.
    rail = SimRail(RAIL, records)
    quick = rail.command(records.index_for(-0.12), 1.0, hold_s=0.01)
    assert quick.return_t_s == pytest.approx(quick.arrive_t_s + RAIL.return_delay_s)


def test_centre_on_command(records: PositionRecords) -> None:
    rail = SimRail(RAIL, records)
    shot = rail.command(records.index_for(0.1), 0.0)
    with pytest.raises(RailBusyError, match="cannot be interrupted"):
        rail.centre(shot.arrive_t_s - 0.01)
    rail.centre(shot.arrive_t_s + 0.02)
    early = rail.shots[0]
    assert early.return_t_s == shot.arrive_t_s + 0.02 + RAIL.command_latency_s
    assert _at(rail, early.done_t_s) == 0.0
    assert early.done_t_s < shot.done_t_s
    # Once the return has begun, a later request changes nothing.
    rail.centre(early.done_t_s + 1.0)
    assert rail.shots[0] == early
    rail.reset()
    assert rail.shots == ()
    assert rail.busy_until_s == -np.inf


def test_carriage_stays_within_the_soft_limits(records: PositionRecords) -> None:
    rail = SimRail(RAIL, records)
    for index in range(records.count):
        rail.command(index, 2.0 * index)
    pos = rail.position_at(np.linspace(-0.5, 2.0 * records.count, 200001))
    assert np.abs(pos).max() == RAIL.half_span_m


def test_bad_commands_raise(records: PositionRecords) -> None:
    rail = SimRail(RAIL, records)
    for index in (records.count, -1):
        with pytest.raises(RecordIndexError, match="outside the table"):
            rail.command(index, 0.0)
    assert rail.shots == ()
    rail.command(3, 10.0)
    with pytest.raises(EvcatcherError, match="earlier than the previous"):
        rail.command(3, 9.0)
    with pytest.raises(EvcatcherError, match="finite"):
        rail.command(3, float("inf"))
    for hold_s in (-0.1, float("nan")):
        with pytest.raises(EvcatcherError, match="hold_s must be finite and >= 0"):
            rail.command(3, 20.0, hold_s=hold_s)
    assert len(rail.shots) == 1  # the refused commands left no shot behind


def _ball(x_m: float, z_m: float = 0.2) -> np.ndarray:
    return np.array([x_m, 0.0, z_m])


@pytest.mark.parametrize("carriage_x_m", [0.0, 0.137, -0.3])
def test_judge_on_and_beyond_the_rim_limit(carriage_x_m: float) -> None:
    for sign in (1.0, -1.0):
        on = judge(
            ball_impact_m=_ball(carriage_x_m + sign * X_LIMIT_M),
            impact_t_s=0.4,
            carriage_x_m=carriage_x_m,
            rail=RAIL,
            ball=BALL,
        )
        assert on.caught
        assert on.reason == "caught"
        assert on.offset_x_m == pytest.approx(sign * X_LIMIT_M)
        beyond = judge(
            ball_impact_m=_ball(carriage_x_m + sign * (X_LIMIT_M + 0.001)),
            impact_t_s=0.4,
            carriage_x_m=carriage_x_m,
            rail=RAIL,
            ball=BALL,
        )
        assert not beyond.caught
        side = "left" if sign > 0 else "right"
        assert beyond.reason == f"missed: carriage 101 mm {side} of the ball"


def test_judge_height() -> None:
    def verdict(z_m: float) -> str:
        return judge(
            ball_impact_m=_ball(0.05, z_m), impact_t_s=0.4, carriage_x_m=0.0, rail=RAIL, ball=BALL
        ).reason

    assert verdict(Z_HIGH_M) == "caught"
    assert verdict(Z_LOW_M) == "caught"
    assert verdict(Z_HIGH_M + 0.001) == "missed: ball above the net"
    assert verdict(Z_LOW_M - 0.001) == "missed: ball below the net"
    assert verdict(-0.5) == "missed: ball below the net"
    both = judge(
        ball_impact_m=_ball(0.3, 0.5), impact_t_s=0.4, carriage_x_m=0.168, rail=RAIL, ball=BALL
    )
    assert both.reason == "missed: ball above the net; carriage 132 mm left of the ball"
    # A raised net moves the opening with it.
    raised = RailSettings(net_bottom_z_m=0.1)
    assert judge(
        ball_impact_m=_ball(0.0, 0.11), impact_t_s=0.4, carriage_x_m=0.0, rail=raised, ball=BALL
    ).reason == ("missed: ball below the net")


def test_judge_rejects_bad_input() -> None:
    with pytest.raises(EvcatcherError, match="shape"):
        judge(ball_impact_m=[0.0, 0.2], impact_t_s=0.4, carriage_x_m=0.0, rail=RAIL, ball=BALL)
    with pytest.raises(EvcatcherError, match="finite"):
        judge(
            ball_impact_m=[np.nan, 0.0, 0.2],
            impact_t_s=0.4,
            carriage_x_m=0.0,
            rail=RAIL,
            ball=BALL,
        )


def test_judge_uses_the_moving_carriage(records: PositionRecords) -> None:
    rail = SimRail(RAIL, records)
    index = records.index_for(0.28)
    shot = rail.command(index, 0.0)
    # Midway through the move the carriage has done half the distance (the profile is
    # symmetric): 140 mm, so a ball at 0.20 m is inside the net while it still moves.
    mid_t_s = shot.start_t_s + shot.move.duration_s / 2.0
    pos, vel, _ = rail.state_at(np.array([mid_t_s]))
    assert pos[0] == pytest.approx(0.14, abs=1e-9)
    assert vel[0] > 1.0
    moving = judge_shot(rail=rail, ball_impact_m=_ball(0.20), impact_t_s=mid_t_s, ball=BALL)
    assert moving.caught
    assert moving.carriage_x_m == pytest.approx(0.14, abs=1e-9)
    # A ball at the target itself, 140 mm ahead of the carriage: a miss, although the
    # target alone (0.28 m) would have said "caught".
    early = judge_shot(rail=rail, ball_impact_m=_ball(0.28), impact_t_s=mid_t_s, ball=BALL)
    assert early.reason == "missed: carriage 140 mm left of the ball"
    late = judge_shot(rail=rail, ball_impact_m=_ball(0.28), impact_t_s=shot.arrive_t_s, ball=BALL)
    assert late.caught
    assert late.offset_x_m == pytest.approx(0.0, abs=1e-12)


def test_oracle_catches_everything_on_the_span(records: PositionRecords) -> None:
    rng = np.random.default_rng(5)
    rail = SimRail(RAIL, records)
    for x_m in rng.uniform(-0.4, 0.4, 200):
        index = oracle_target_index(records, float(x_m))
        assert index == int(np.abs(records.targets_m - x_m).argmin())
        rail.reset()
        shot = rail.command(index, 0.0)
        # The ball arrives 250 ms after the command: every record is reached by then.
        result = judge_shot(rail=rail, ball_impact_m=_ball(x_m), impact_t_s=0.25, ball=BALL)
        assert result.caught, (x_m, shot.target_x_m, result.reason)


def test_random_baseline_catch_rate(records: PositionRecords) -> None:
    # Impacts uniform over the rail's span, a uniformly random record: of the 31 records,
    # 21 (|x| <= 0.2 m) cover 0.2 m of the span, the 10 outer ones 0.18 .. 0.10 m, so the
    # rate is (21 * 0.2 + 2 * 0.70) / (31 * 0.6) = 30.1 % (the paper quotes 28.5 %).
    rng = np.random.default_rng(2022)
    rail = SimRail(RAIL, records)
    shots = 3000
    caught = 0
    for x_m in rng.uniform(-0.3, 0.3, shots):
        rail.reset()
        rail.command(random_target_index(records, rng), 0.0)
        caught += judge_shot(rail=rail, ball_impact_m=_ball(x_m), impact_t_s=0.25, ball=BALL).caught
    # Binomial standard error at 3000 shots is 0.84 %.
    assert caught / shots == pytest.approx(5.6 / 18.6, abs=0.025)
    picks = [random_target_index(records, np.random.default_rng(seed)) for seed in range(400)]
    assert min(picks) == 0
    assert max(picks) == records.count - 1


def test_a_long_running_rail_keeps_a_bounded_history() -> None:
    rail = SimRail(RailSettings())
    t_s = 0.0
    for k in range(3 * SHOT_HISTORY):
        shot = rail.command(rail.records.index_for(0.1 if k % 2 else -0.1), t_s)
        t_s = shot.done_t_s + 0.01
    assert len(rail.shots) == SHOT_HISTORY
    # The latest shots still answer: the carriage at the last target after its arrival.
    last = rail.shots[-1]
    assert rail.position_at(np.array([last.arrive_t_s]))[0] == pytest.approx(last.target_x_m)
