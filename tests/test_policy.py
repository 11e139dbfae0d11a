"""The trigger policies on scripted prediction streams: each commits once, at the right moment."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from services.estimate.policy import (
    RAIL_DEADLINE_MODES,
    TRIGGER_POLICIES,
    ConfidencePolicy,
    DeadlinePolicy,
    Decision,
    GiveUp,
    HardwarePolicy,
    NetworkTtcPolicy,
    Prediction,
    TriggerPolicy,
    make_policy,
    soonest_impact_s,
)
from services.estimate.wls import estimate_impact
from shared.config import TRIGGER_MODES, ConfigError, EstimateSettings, TriggerMode, parse_config

TRIGGER_S = 1_000.0  # rig clock: far from zero on purpose
PERIOD_S = 0.010
IMPACT_S = 0.355  # after the trigger; TTCs stay clear of the 0.210 s threshold
X0_M, VX_MPS = 0.05, 0.6  # impact at x = 0.263 m; a line in time (estimate.motion_model "line")


def _rail_move_s(distance_m: float) -> float:
    """Stand-in for the S-curve move time: 60 ms plus 0.4 s per metre, over a 0.3 m reach."""
    return 0.06 + 0.4 * min(distance_m, 0.3)


def _stream(n: int, *, sigma_m: float, seed: int = 0, scatter: float = 1.0) -> list[Prediction]:
    """n predictions, one per BEHI after the trigger, with x noise scatter * sigma."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        t = (i + 1) * PERIOD_S
        x = X0_M + VX_MPS * t + scatter * sigma_m * rng.standard_normal()
        out.append(Prediction(TRIGGER_S + t, x, sigma_m, IMPACT_S - t))
    return out


def _feed(policy: TriggerPolicy, preds: list[Prediction]) -> list[tuple[int, Decision]]:
    decisions = []
    for i, pred in enumerate(preds):
        decision = policy.on_prediction(pred)
        if isinstance(decision, Decision):
            decisions.append((i, decision))
    return decisions


def _state(policy: TriggerPolicy) -> str:
    # A call, so that the type checker does not carry one answer over to the next.
    return policy.state


def test_hardware_commits_on_the_last_behi_when_one_was_dropped() -> None:
    policy = HardwarePolicy(EstimateSettings(), behi_count=12)
    policy.on_trigger(TRIGGER_S)
    preds = [dataclasses.replace(p, index=i) for i, p in enumerate(_stream(12, sigma_m=0.01))]
    del preds[5]  # infer dropped BEHI 5 under a backlog
    decisions = _feed(policy, preds)
    assert [(i, d.n_predictions) for i, d in decisions] == [(10, 11)]
    assert decisions[0][1].x_impact_m == pytest.approx(X0_M + VX_MPS * IMPACT_S, abs=0.02)


def test_hardware_commits_at_the_twelfth_prediction() -> None:
    policy = HardwarePolicy(EstimateSettings(), behi_count=12)
    preds = _stream(20, sigma_m=0.01)
    assert _feed(policy, preds) == []  # no trigger, no shot
    assert _state(policy) == "idle"
    assert policy.n_ignored == 20

    policy.on_trigger(TRIGGER_S)
    early = Prediction(TRIGGER_S - 0.005, 0.0, 0.01, 0.4)  # a BEHI from before the trigger
    assert policy.on_prediction(early) is None
    decisions = _feed(policy, preds)
    assert [i for i, _ in decisions] == [11]
    decision = decisions[0][1]
    assert decision.reason == "count"
    assert decision.n_predictions == 12
    assert decision.commit_time_s == preds[11].t_s
    expected = estimate_impact(
        [p.t_s - TRIGGER_S for p in preds[:12]],
        [p.x_m for p in preds[:12]],
        [p.sigma_m for p in preds[:12]],
        [p.ttc_s for p in preds[:12]],
    )
    assert decision.x_impact_m == pytest.approx(expected.x_impact_m, abs=1e-12)
    assert decision.x_std_m == pytest.approx(expected.x_std_m, rel=1e-12)
    assert decision.t_impact_s == pytest.approx(TRIGGER_S + IMPACT_S, abs=1e-9)
    assert decision.x_impact_m == pytest.approx(X0_M + VX_MPS * IMPACT_S, abs=0.05)
    assert _state(policy) == "committed"
    assert policy.on_tick(TRIGGER_S + 0.2) is None
    assert policy.n_ignored == 20 + 1 + 8


@pytest.mark.parametrize("mode", TRIGGER_MODES)
def test_every_mode_weighs_the_impact_time_by_the_ttc_sigma(mode: TriggerMode) -> None:
    # The first eight TTCs 80 ms late and unsure (sigma 120 ms), then exact and sure (8 ms).
    def stream() -> list[Prediction]:
        out = []
        for i, pred in enumerate(_stream(30, sigma_m=0.005)):
            late, sigma_ttc = (0.080, 0.120) if i < 8 else (0.0, 0.008)
            out.append(dataclasses.replace(pred, ttc_s=pred.ttc_s + late, sigma_ttc_s=sigma_ttc))
        return out

    def decision(weights: str) -> Decision:
        config = parse_config({"estimate": {"mode": mode, "ttc_weights": weights}})
        policy = make_policy(config, rail_move_s=_rail_move_s)
        outcomes = [d for d in _run_out(policy, stream()) if isinstance(d, Decision)]
        assert len(outcomes) == 1
        return outcomes[0]

    sigma, equal = decision("sigma"), decision("equal")
    true_s = TRIGGER_S + IMPACT_S
    assert abs(sigma.t_impact_s - true_s) < 0.25 * abs(equal.t_impact_s - true_s)
    assert abs(sigma.t_impact_s - true_s) < 0.010


def test_hardware_counts_rejected_predictions() -> None:
    policy = HardwarePolicy(EstimateSettings(), behi_count=12)
    preds = _stream(12, sigma_m=0.01)
    preds[4] = Prediction(preds[4].t_s, math.nan, 0.01, 0.3)
    policy.on_trigger(TRIGGER_S)
    decisions = _feed(policy, preds)
    assert [i for i, _ in decisions] == [11]
    assert decisions[0][1].n_predictions == 11


def _run_out(policy: TriggerPolicy, preds: list[Prediction]) -> list[Decision | GiveUp]:
    """Feed preds to a triggered policy, then tick it until its shot is over."""
    policy.on_trigger(TRIGGER_S)
    outcomes = [policy.on_prediction(p) for p in preds]
    now = preds[-1].t_s
    while policy.state == "open":
        now += 0.01
        outcomes.append(policy.on_tick(now))
    return [o for o in outcomes if o is not None]


@pytest.mark.parametrize("mode", TRIGGER_MODES)
def test_a_wide_ttc_sigma_widens_the_estimate_but_holds_no_consistent_flight(
    mode: TriggerMode,
) -> None:
    """The TTC sigma floors the impact time's std (a shot's TTC errors are one error), so an
    unsure TTC on a ball moving sideways makes x_std wide; the "too uncertain" rule reads the
    predictions' own scatter, and a consistent flight still commits in every mode."""
    config = parse_config({"estimate": {"mode": mode, "motion_model": "line"}})
    policy = make_policy(config, rail_move_s=_rail_move_s)
    sideways = [
        dataclasses.replace(p, x_m=p.x_m - 1.0 * (p.t_s - TRIGGER_S), sigma_ttc_s=0.3)
        for p in _stream(30, sigma_m=0.005, seed=5)
    ]
    committed = [o for o in _run_out(policy, sideways) if isinstance(o, Decision)]
    assert len(committed) == 1
    # 0.3 s of TTC sigma times the line's slope (0.6 - 1.0 m/s) is above the net's 0.1 m.
    assert committed[0].x_std_m > 0.11
    assert policy.n_uncertain == 0


@pytest.mark.parametrize("mode", TRIGGER_MODES)
def test_no_mode_commits_an_estimate_wider_than_the_net(mode: TriggerMode) -> None:
    # Predictions each unsure by 0.2 m (and scattered by it): the fit's impact x std is far
    # above max_x_std_m in every mode, which holds with the reason instead of sending the
    # rail to a guess.
    config = parse_config({"estimate": {"mode": mode}})
    policy = make_policy(config, rail_move_s=_rail_move_s)
    # (The modes a prediction opens open a new shot on the next one, and hold again.)
    ends = _run_out(policy, _stream(30, sigma_m=0.2, seed=5))
    assert ends
    assert not any(isinstance(o, Decision) for o in ends)
    first = ends[0]
    assert isinstance(first, GiveUp)
    assert not first.no_ball
    assert re.fullmatch(
        r"estimate too uncertain: impact x std \d+ mm is above 100 mm", first.reason
    )
    assert policy.n_uncertain >= 1
    # The same predictions at the sigma of a seen flight commit.
    policy = make_policy(config, rail_move_s=_rail_move_s)
    tight = _stream(30, sigma_m=0.005, seed=5)
    committed = [o for o in _run_out(policy, tight) if isinstance(o, Decision)]
    assert len(committed) == 1
    assert committed[0].x_std_m <= 0.10


@pytest.mark.parametrize("mode", TRIGGER_MODES)
def test_no_mode_commits_an_impact_already_past(mode: TriggerMode) -> None:
    # What a still scene of a real camera gave: a ball read at the rail, its TTC below zero
    # from the first BEHI (the impact 50 ms before the trigger). Every mode holds with the
    # reason; the same predictions with the flight's TTCs commit.
    config = parse_config({"estimate": {"mode": mode}})
    stream = _stream(30, sigma_m=0.005, seed=5)
    past = [dataclasses.replace(p, ttc_s=-0.05 - (p.t_s - TRIGGER_S)) for p in stream]
    policy = make_policy(config, rail_move_s=_rail_move_s)
    ends = _run_out(policy, past)
    assert ends
    assert not any(isinstance(o, Decision) for o in ends)
    first = ends[0]
    assert isinstance(first, GiveUp)
    assert not first.no_ball
    match = re.fullmatch(
        r"estimate past: its impact was due (\d+) ms before the commit, no move can catch it",
        first.reason,
    )
    assert match is not None, first.reason
    assert int(match.group(1)) >= 50
    assert policy.n_past >= 1
    policy = make_policy(config, rail_move_s=_rail_move_s)
    committed = [o for o in _run_out(policy, stream) if isinstance(o, Decision)]
    assert len(committed) == 1
    assert committed[0].t_impact_s > committed[0].commit_time_s
    assert policy.n_past == 0
    # With `drop_late_decisions` off (the benches of untrained models) the past stream commits.
    lenient = parse_config({"estimate": {"mode": mode, "drop_late_decisions": False}})
    policy = make_policy(lenient, rail_move_s=_rail_move_s)
    committed = [o for o in _run_out(policy, past) if isinstance(o, Decision)]
    assert len(committed) == 1
    assert committed[0].t_impact_s <= committed[0].commit_time_s
    assert policy.n_past == 0


@pytest.mark.parametrize("mode", TRIGGER_MODES)
def test_no_mode_commits_an_impact_sooner_than_the_fastest_flight(mode: TriggerMode) -> None:
    # What a real camera's still scene gave just after a trigger: a ball read near the rail,
    # its impact due 140 ms after the launch, where a ball at twice the launcher's top speed
    # (26 m/s, under drag) needs 159 ms to fly the 3.4 m. Every mode holds with the reason;
    # the same stream due at 180 ms commits, and so does it in a shot that a prediction
    # opened (no trigger: its origin need not be the launch).
    config = parse_config({"estimate": {"mode": mode}})
    soonest = soonest_impact_s(config)
    assert soonest == pytest.approx(0.159, abs=0.001)

    def due(impact_s: float) -> list[Prediction]:
        stream = _stream(30, sigma_m=0.005, seed=5)
        return [dataclasses.replace(p, ttc_s=impact_s - (p.t_s - TRIGGER_S)) for p in stream]

    policy = make_policy(config, rail_move_s=_rail_move_s)
    ends = _run_out(policy, due(0.14))
    # (The modes a prediction opens open a new shot on the next prediction, with no trigger;
    # the service drops the rest of a shot it gave up.)
    first = ends[0]
    assert isinstance(first, GiveUp)
    assert not first.no_ball
    assert re.fullmatch(
        r"estimate too soon: its impact 140 ms after the trigger is sooner than the fastest "
        r"flight reaches the rail \(159 ms\)",
        first.reason,
    ), first.reason
    assert policy.n_too_soon >= 1
    assert policy.n_past == 0
    policy = make_policy(config, rail_move_s=_rail_move_s)
    committed = [o for o in _run_out(policy, due(0.18)) if isinstance(o, Decision)]
    assert len(committed) == 1
    assert committed[0].t_impact_s == pytest.approx(TRIGGER_S + 0.18, abs=0.01)
    assert policy.n_too_soon == 0
    # A faster launcher moves the bound: at 20 m/s (x 2) it is 103 ms.
    fast = parse_config({"estimate": {"mode": mode}, "launcher": {"speed_max_mps": 20.0}})
    assert soonest_impact_s(fast) == pytest.approx(0.103, abs=0.001)
    policy = make_policy(fast, rail_move_s=_rail_move_s)
    assert len([o for o in _run_out(policy, due(0.14)) if isinstance(o, Decision)]) == 1
    if mode != "hardware":  # the hardware mode needs its trigger
        policy = make_policy(config, rail_move_s=_rail_move_s)
        decisions = _feed(policy, due(0.14))
        assert len(decisions) == 1
        assert policy.n_too_soon == 0


def test_network_ttc_commits_at_first_short_ttc() -> None:
    policy = NetworkTtcPolicy(EstimateSettings(ttc_commit_s=0.210))
    preds = _stream(25, sigma_m=0.01)  # ttc = 0.345, 0.335, ...: 0.205 at index 14
    first_short = next(i for i, p in enumerate(preds) if p.ttc_s <= 0.210)
    assert first_short == 14
    decisions = _feed(policy, preds)  # no trigger: the first prediction opens the shot
    assert [i for i, _ in decisions] == [first_short]
    decision = decisions[0][1]
    assert decision.reason == "ttc"
    assert decision.n_predictions == 15
    assert decision.t_impact_s == pytest.approx(TRIGGER_S + IMPACT_S, abs=1e-9)
    assert policy.n_ignored == 25 - 15


def test_network_ttc_waits_for_min_predictions() -> None:
    policy = NetworkTtcPolicy(EstimateSettings(min_predictions=3))
    preds = [Prediction(TRIGGER_S + 0.01 * i, 0.1 * i, 0.01, 0.15 - 0.01 * i) for i in range(6)]
    assert [i for i, _ in _feed(policy, preds)] == [2]


def _confidence(**settings: float) -> ConfidencePolicy:
    return ConfidencePolicy(EstimateSettings(**settings), rail_move_s=_rail_move_s)


def test_confidence_commits_early_when_predictions_are_tight() -> None:
    settings = {"commit_std_m": 0.015, "min_predictions": 3, "margin_s": 0.02}
    policy = _confidence(**settings)
    preds = _stream(30, sigma_m=0.002, seed=1)
    policy.on_trigger(TRIGGER_S)
    decisions = _feed(policy, preds)
    assert len(decisions) == 1
    index, decision = decisions[0]
    # The known answer: the first prefix whose batch estimate is tighter than 15 mm.
    expected = next(
        n
        for n in range(3, 31)
        if estimate_impact(
            [p.t_s - TRIGGER_S for p in preds[:n]],
            [p.x_m for p in preds[:n]],
            [p.sigma_m for p in preds[:n]],
            [p.ttc_s for p in preds[:n]],
        ).x_std_m
        < 0.015
    )
    assert index == expected - 1
    assert decision.reason == "confident"
    assert decision.x_std_m < 0.015
    deadline = TRIGGER_S + IMPACT_S - _rail_move_s(X0_M + VX_MPS * IMPACT_S) - 0.02
    assert decision.commit_time_s < deadline - 0.05  # well before the rail must go


def test_confidence_commits_at_the_deadline_when_predictions_are_noisy() -> None:
    policy = _confidence(commit_std_m=0.015, min_predictions=3, margin_s=0.02)
    preds = _stream(30, sigma_m=0.05, seed=2)
    policy.on_trigger(TRIGGER_S)
    decision: Decision | None = None
    fed: list[Prediction] = []
    # Ticks every millisecond between the 10 ms predictions.
    for step in range(1, 400):
        now_s = TRIGGER_S + step * 0.001
        if step % 10 == 0:
            fed.append(preds[step // 10 - 1])
            decision = policy.on_prediction(fed[-1])
        else:
            decision = policy.on_tick(now_s)
        if decision is not None:
            break
    assert decision is not None
    assert decision.reason == "deadline"
    expected = estimate_impact(
        [p.t_s - TRIGGER_S for p in fed],
        [p.x_m for p in fed],
        [p.sigma_m for p in fed],
        [p.ttc_s for p in fed],
    )
    assert expected.x_std_m > 0.015  # the premise: never confident enough
    deadline_s = TRIGGER_S + expected.t_impact_s - _rail_move_s(abs(expected.x_impact_m)) - 0.02
    assert policy.deadline_s == pytest.approx(deadline_s, abs=1e-12)
    assert 0.0 <= decision.commit_time_s - deadline_s < 0.001 + 1e-9
    assert decision.x_impact_m == pytest.approx(expected.x_impact_m, abs=1e-12)
    assert decision.n_predictions == len(fed)
    assert policy.on_tick(decision.commit_time_s + 0.01) is None
    assert policy.on_prediction(preds[len(fed)]) is None


def test_deadline_mode_waits_for_the_deadline_however_tight_the_estimate() -> None:
    config = parse_config(
        {"estimate": {"mode": "deadline", "margin_s": 0.02, "motion_model": "line"}}
    )
    policy = make_policy(config, rail_move_s=_rail_move_s)
    preds = _stream(30, sigma_m=0.002, seed=1)  # confident after a few (the test above)
    policy.on_trigger(TRIGGER_S)
    decisions = _feed(policy, preds)
    assert len(decisions) == 1
    index, decision = decisions[0]
    assert decision.reason == "deadline"
    deadline = TRIGGER_S + IMPACT_S - _rail_move_s(X0_M + VX_MPS * IMPACT_S) - 0.02
    # The deadline of the (noisy) estimate is within a millisecond of the true one, and the
    # last prediction before it commits (the next BEHI closes after it), on every prediction
    # before it.
    assert isinstance(policy, ConfidencePolicy)
    assert policy.deadline_s == pytest.approx(deadline, abs=0.001)
    assert preds[index].t_s < policy.deadline_s <= preds[index].t_s + PERIOD_S
    assert decision.commit_time_s == decision.due_s == preds[index].t_s
    assert decision.n_predictions == index + 1


@pytest.mark.parametrize("mode", ["deadline", "confidence"])
def test_the_last_prediction_before_the_deadline_sends_what_the_deadline_would(mode: str) -> None:
    # Predictions that never make the confidence mode confident: both modes wait for the
    # deadline. The tick at the deadline (a policy that does not know the BEHIs' period)
    # commits the same estimate as the last prediction before it, only later.
    settings = EstimateSettings(mode=mode, margin_s=0.02, motion_model="line", commit_std_m=1e-6)
    preds = _stream(30, sigma_m=0.01, seed=4)
    early = TRIGGER_POLICIES[mode](settings, rail_move_s=_rail_move_s, period_s=PERIOD_S)
    late = TRIGGER_POLICIES[mode](settings, rail_move_s=_rail_move_s)
    assert isinstance(early, ConfidencePolicy)
    assert isinstance(late, ConfidencePolicy)
    early.on_trigger(TRIGGER_S)
    late.on_trigger(TRIGGER_S)
    [(index, sent)] = _feed(early, preds)
    assert _feed(late, preds[: index + 1]) == []  # the deadline has not come yet
    assert late.deadline_s is not None
    assert late.deadline_s == early.deadline_s
    at_deadline = late.on_tick(late.deadline_s)
    assert isinstance(at_deadline, Decision)
    assert sent.reason == at_deadline.reason == "deadline"
    assert (sent.x_impact_m, sent.n_predictions) == (at_deadline.x_impact_m, index + 1)
    assert late.deadline_s - PERIOD_S <= sent.commit_time_s < at_deadline.commit_time_s


def test_a_prediction_that_arrived_late_expects_the_next_as_late() -> None:
    # Predictions that reach the policy 9.9 ms after their BEHI closed (all of them, or only
    # the shot's first): the next one may come 19.9 ms after this one's close, so the commit
    # comes one prediction earlier than with predictions that arrive as their BEHI closes.
    settings = EstimateSettings(mode="deadline", margin_s=0.02, motion_model="line")
    preds = _stream(30, sigma_m=0.002, seed=1)
    commits = {}
    for name, lags_s in (
        ("on time", [0.0] * len(preds)),
        ("late", [0.0099] * len(preds)),
        ("first late", [0.0099] + [0.0] * (len(preds) - 1)),
    ):
        policy = DeadlinePolicy(settings, rail_move_s=_rail_move_s, period_s=PERIOD_S)
        policy.on_trigger(TRIGGER_S)
        for index, (pred, lag_s) in enumerate(zip(preds, lags_s, strict=True)):
            outcome = policy.on_prediction(pred, received_s=pred.t_s + lag_s)
            if outcome is not None:
                assert isinstance(outcome, Decision)
                assert policy.deadline_s is not None
                assert pred.t_s < policy.deadline_s <= pred.t_s + PERIOD_S + max(lags_s)
                commits[name] = index
                break
    assert commits["late"] == commits["first late"] == commits["on time"] - 1


def test_confidence_deadline_without_ticks() -> None:
    # A prediction that arrives past the deadline commits at once.
    # Three predictions spread 0.7 m at the impact: let max_x_std_m pass them (it is tested
    # on its own below).
    policy = _confidence(commit_std_m=0.001, min_predictions=3, margin_s=0.3, max_x_std_m=1.0)
    preds = _stream(10, sigma_m=0.01, seed=3)
    policy.on_trigger(TRIGGER_S)
    decisions = _feed(policy, preds)
    assert [i for i, _ in decisions] == [2]  # the first estimate already says "too late"
    assert decisions[0][1].reason == "deadline"
    # Its deadline had passed before the prediction that set it: due when that one came.
    assert isinstance(policy, ConfidencePolicy)
    assert policy.deadline_s is not None
    assert policy.deadline_s < preds[2].t_s
    assert decisions[0][1].due_s == preds[2].t_s


@pytest.mark.parametrize("mode", TRIGGER_MODES)
def test_each_mode_commits_once_per_shot_and_reset_starts_a_new_one(mode: str) -> None:
    config = parse_config({"estimate": {"mode": mode}})
    policy = make_policy(config, rail_move_s=_rail_move_s)
    for shot in range(3):
        policy.on_trigger(TRIGGER_S)
        decisions = _feed(policy, _stream(30, sigma_m=0.003, seed=shot))
        assert len(decisions) == 1, f"shot {shot}"
        assert decisions[0][1].t_impact_s == pytest.approx(TRIGGER_S + IMPACT_S, abs=1e-9)
        assert _state(policy) == "committed"
        policy.reset()
        assert _state(policy) == "idle"


def test_trigger_during_open_shot_starts_over_and_timeout_drops_a_shot() -> None:
    # The prediction timeout past the shot's, so that the shot's is what ends the shot.
    settings = EstimateSettings(timeout_s=0.5, prediction_timeout_s=1.0)
    policy = HardwarePolicy(settings, behi_count=12)
    preds = _stream(12, sigma_m=0.01)
    policy.on_trigger(TRIGGER_S - 1.0)
    policy.on_trigger(TRIGGER_S)  # a second ball before the first committed
    assert policy.n_abandoned == 1
    assert [i for i, _ in _feed(policy, preds)] == [11]

    policy.on_trigger(TRIGGER_S + 10.0)
    assert policy.on_tick(TRIGGER_S + 10.4) is None
    assert _state(policy) == "open"
    assert isinstance(policy.on_tick(TRIGGER_S + 10.5), GiveUp)  # the timeout gives it up
    assert (_state(policy), policy.n_abandoned) == ("idle", 2)

    ttc = NetworkTtcPolicy(settings)
    ttc.on_prediction(Prediction(TRIGGER_S, 0.0, 0.01, 0.4))
    # Predictions stopped; the next one, a second later, opens a fresh shot.
    ttc.on_prediction(Prediction(TRIGGER_S + 1.0, 0.0, 0.01, 0.4))
    assert (ttc.state, ttc.n_predictions, ttc.n_abandoned) == ("open", 1, 1)


def test_the_registry_has_a_policy_for_exactly_the_settings_modes() -> None:
    assert list(TRIGGER_POLICIES) == list(TRIGGER_MODES)
    assert set(RAIL_DEADLINE_MODES) == {"confidence", "deadline"}
    for mode, policy in TRIGGER_POLICIES.items():
        config = parse_config({"estimate": {"mode": mode}})
        assert type(make_policy(config, rail_move_s=_rail_move_s)) is policy
    assert isinstance(
        make_policy(parse_config({"estimate": {"mode": "deadline"}}), rail_move_s=_rail_move_s),
        DeadlinePolicy,
    )


def test_each_give_up_is_an_outcome_with_its_reason() -> None:
    settings = EstimateSettings(timeout_s=0.5, prediction_timeout_s=0.3)
    # The shot's timeout, on a tick.
    policy = NetworkTtcPolicy(settings)
    assert policy.on_prediction(Prediction(TRIGGER_S, 0.0, 0.01, 0.4), received_s=TRIGGER_S) is None
    assert policy.on_tick(TRIGGER_S + 0.29) is None
    policy.on_prediction(Prediction(TRIGGER_S + 0.28, 0.0, 0.01, 0.4))  # keeps it alive
    assert policy.on_tick(TRIGGER_S + 0.49) is None
    assert policy.on_tick(TRIGGER_S + 0.5) == GiveUp("estimate timed out: no commit within 0.5 s")
    # No input for prediction_timeout_s, counted from when the last one came in.
    policy.on_trigger(TRIGGER_S, received_s=TRIGGER_S + 0.05)
    assert policy.on_tick(TRIGGER_S + 0.34) is None
    assert policy.on_tick(TRIGGER_S + 0.36) == GiveUp(
        "estimate timed out: no prediction for 310 ms (0 usable)"
    )
    assert policy.n_abandoned == 2
    assert policy.on_tick(TRIGGER_S + 0.4) is None  # one outcome per shot
    # No estimate at the hardware count.
    hardware = HardwarePolicy(settings, behi_count=2)
    hardware.on_trigger(TRIGGER_S)
    nan = Prediction(TRIGGER_S + 0.01, math.nan, 0.01, 0.3)
    assert hardware.on_prediction(nan) is None
    assert hardware.on_prediction(nan) == GiveUp(
        "estimate gave up: no estimate from the predictions"
    )
    assert _state(hardware) == "idle"


def test_make_policy_picks_the_mode() -> None:
    default = parse_config({})
    assert isinstance(make_policy(default), HardwarePolicy)
    ttc = parse_config({"estimate": {"mode": "network_ttc"}})
    assert isinstance(make_policy(ttc), NetworkTtcPolicy)
    confidence = parse_config({"estimate": {"mode": "confidence"}})
    assert isinstance(make_policy(confidence, rail_move_s=_rail_move_s), ConfidencePolicy)
    with pytest.raises(TypeError, match="rail_move_s"):
        make_policy(confidence)
    deadline = parse_config({"estimate": {"mode": "deadline"}})
    with pytest.raises(TypeError, match="'deadline' needs the rail's move time"):
        make_policy(deadline)


@pytest.mark.parametrize(
    ("estimate", "named"),
    [
        ({"mode": "kalman"}, "estimate.mode"),
        ({"min_predictions": 1}, "estimate.min_predictions"),
        ({"ttc_commit_s": 0.0}, "estimate.ttc_commit_s"),
        ({"commit_std_m": -0.01}, "estimate.commit_std_m"),
        ({"margin_s": -0.1}, "estimate.margin_s"),
        ({"timeout_s": 0}, "estimate.timeout_s"),
        ({"impact_window": -1}, "estimate.impact_window"),
        ({"behi_count": 12}, "estimate.behi_count: unknown setting"),
    ],
)
def test_bad_settings_raise_config_error(estimate: dict[str, object], named: str) -> None:
    with pytest.raises(ConfigError, match=named):
        parse_config({"estimate": estimate})


def test_hardware_needs_two_behis() -> None:
    config = parse_config({"behi": {"count": 1}})
    with pytest.raises(ConfigError, match=r"behi\.count is 1"):
        make_policy(config)


def test_next_due_is_the_deadline_or_the_earliest_timeout_and_ticking_then_ends_the_shot() -> None:
    config = parse_config({"estimate": {"mode": "deadline", "margin_s": 0.02}})
    policy = make_policy(config, rail_move_s=_rail_move_s)
    assert policy.next_due_s() is None  # no shot open: nothing to wake for
    policy.on_trigger(TRIGGER_S, received_s=TRIGGER_S)
    settings = config.estimate
    # Before any estimate only the timeouts are due; the quiet one comes first.
    assert policy.next_due_s() == pytest.approx(TRIGGER_S + settings.prediction_timeout_s)
    preds = _stream(8, sigma_m=0.002, seed=1)
    for pred in preds:
        assert policy.on_prediction(pred) is None
    assert isinstance(policy, ConfidencePolicy)
    assert policy.deadline_s is not None
    due = policy.next_due_s()
    assert due == pytest.approx(
        min(policy.deadline_s, preds[-1].t_s + settings.prediction_timeout_s)
    )
    assert due == pytest.approx(policy.deadline_s)  # the deadline, before the quiet timeout
    # Nothing is due just before it; a tick at it commits.
    assert policy.on_tick(due - 1e-4) is None
    decision = policy.on_tick(due)
    assert isinstance(decision, Decision)
    assert decision.reason == "deadline"
    # It fell due at the deadline, whenever the tick came.
    assert decision.due_s == pytest.approx(due)
    assert decision.commit_time_s == due
    assert policy.next_due_s() is None


def test_next_due_of_a_quiet_shot_gives_it_up_when_ticked_just_after() -> None:
    config = parse_config({"estimate": {"mode": "hardware"}})
    policy = make_policy(config)
    policy.on_trigger(TRIGGER_S, received_s=TRIGGER_S)
    pred = _stream(1, sigma_m=0.01)[0]
    policy.on_prediction(pred, received_s=pred.t_s)
    due = policy.next_due_s()
    assert due == pytest.approx(pred.t_s + config.estimate.prediction_timeout_s)
    assert policy.on_tick(due - 1e-3) is None
    outcome = policy.on_tick(due + 1e-4)
    assert isinstance(outcome, GiveUp)
    assert "no prediction" in outcome.reason


def test_the_drag_estimate_fuses_the_latest_track_while_it_is_recent() -> None:
    from services.estimate.wls import TrackFix, fuse

    config = parse_config(
        {"estimate": {"mode": "deadline", "motion_model": "drag", "track_max_age_s": 0.03}}
    )
    policy = make_policy(config, rail_move_s=_rail_move_s)
    policy.on_trigger(TRIGGER_S)
    preds = _stream(12, sigma_m=0.01)
    assert not _feed(policy, preds)
    own = policy.current_estimate()
    assert own is not None
    last_s = preds[-1].t_s
    # On the caller's clock, as predictions: seen up to the latest prediction, impact 20 ms
    # before the network's, sure of it.
    sure = TrackFix(
        as_of_s=last_s,
        t_impact_s=TRIGGER_S + own.t_impact_s - 0.02,
        t_std_s=1e-4,
        x_impact_m=own.x_impact_m + 0.03,
        x_std_m=1e-4,
    )
    policy.on_track(sure)
    fused = policy.current_estimate()
    assert fused is not None
    # Fused by the stds (the network's here as sure as the track's: exact predictions).
    want_s, _ = fuse(own.t_impact_s - 0.02, 1e-4, own.t_impact_s, own.t_std_s)
    assert fused.t_impact_s == pytest.approx(want_s, abs=1e-6)
    assert own.t_impact_s - 0.02 <= fused.t_impact_s < own.t_impact_s - 1e-3
    assert own.x_impact_m < fused.x_impact_m <= own.x_impact_m + 0.03
    # Older than track_max_age_s before the latest prediction, or its impact already past:
    # the network's estimate stands.
    for stale in (
        dataclasses.replace(sure, as_of_s=last_s - 0.031),
        dataclasses.replace(sure, t_impact_s=last_s - 0.001),
    ):
        policy.on_track(stale)
        again = policy.current_estimate()
        assert again is not None
        assert again.t_impact_s == own.t_impact_s
    # A new shot forgets the track.
    policy.on_track(sure)
    policy.on_trigger(TRIGGER_S + 2.0)
    assert not _feed(policy, [dataclasses.replace(p, t_s=p.t_s + 2.0) for p in preds])
    after = policy.current_estimate()
    assert after is not None
    assert after.t_impact_s == pytest.approx(own.t_impact_s, abs=1e-9)
