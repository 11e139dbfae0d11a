"""When to commit the one-shot rail command: the trigger policies, as pure logic.

The rail takes one command per shot (a position index over GPIO), so a policy decides once
when the impact estimate is good enough, or can wait no longer. Four modes
(`EstimateSettings.mode`):

- `hardware` (the paper): the launcher's photoresistor trigger opens the shot; commit at the
  `behi.count`-th prediction after it (12 BEHIs = the first 120 ms). Predictions without a
  trigger are ignored.
- `network_ttc` (the paper): every BEHI is predicted; commit at the first prediction whose
  TTC is <= `ttc_commit_s`, once `min_predictions` predictions are in. The first prediction
  opens the shot when no trigger came.
- `confidence` (ours): commit as soon as the estimate's x_std_m is below `commit_std_m` with
  at least `min_predictions` predictions, or when the rail's deadline arrives, whichever is
  first. The deadline is the latest commit that still lets the rail reach the estimated
  impact from the centre in time: t_impact - rail_move_s(|x_impact|) - margin_s, with the
  latest estimate of at least `min_predictions` predictions. The first prediction opens the
  shot when no trigger came.
- `deadline` (ours): commit at that deadline, never before: every prediction the rail can
  still wait for goes into the estimate.

Both deadline modes commit at the last prediction before the deadline, when the next one
(its BEHI one `behi.period_s` later, as late to arrive as the shot's latest) would come
after it: the commit at the deadline would send the same estimate, later. A deadline reached
with no prediction in that last period (a BEHI dropped, a late one) commits when it falls due.

The contract: each call that lets something happen (`on_prediction`, `on_tick`) returns the
shot's outcome, if it has one: a `Decision` (commit: send the rail there, with the estimate
it rests on), a `GiveUp` (the shot is over without a move, with the reason for the safe
command), or None (nothing yet). The caller never has to read the policy's state to learn
what happened. A mode is one class and one line of `TRIGGER_POLICIES`.

One clock: every `t_s` / `now_s` / `received_s` passed in, and every time in a Decision, is
in seconds on the rig clock, counted from whatever epoch the caller picks (the estimate
service: the current shot's trigger or first prediction, converted from the rig's
microseconds once, as they come in; offline callers: the trigger at 0). A prediction's `t_s`
is its BEHI's time (its last event); `received_s` is when it reached the caller (default: its
`t_s`). The estimator works in time since the shot opened (the trigger, else the first
prediction), which keeps its sums well conditioned; `current_estimate()` gives those, with
`origin_s` to put them back on the clock. In `on_prediction` the prediction's own time stands
for "now": `margin_s` covers the inference latency between the two.

With the rail's reach given (`RailReach` of shared/reach.py, the rule actuate applies too), a
decision whose impact estimate lies more than a net's width beyond the soft limit is refused
(the shot is abandoned, counted in `n_out_of_reach`: no command comes from an estimate that
absurd), and one beyond the soft limit is sent to the soft limit (the decision's
`target_x_m`; its `x_impact_m` stays the estimate). A decision whose predictions scatter by
more than `max_x_std_m` in the impact x (the estimate's `x_scatter_std_m`) is refused the same
way (counted in `n_uncertain`): predictions that disagree by more than the net are a guess,
not an estimate; so is one whose impact is not after the commit (counted
in `n_past`, unless `drop_late_decisions` is off): no move catches a ball that is already
there, and what makes such estimates is an input that is not an incoming ball (a still scene
read as a ball at the rail). Nor, in a shot a trigger opened, one whose impact comes sooner
after the trigger than the fastest flight the rig's launcher can fire reaches the rail
(`soonest_impact_s`, counted in `n_too_soon`; off with `drop_late_decisions` too).

A prediction whose `presence` (the network's probability that it sees an incoming ball) is
below `min_presence` is taken but left out of the estimate. A shot where half or more of the
predictions showed no ball, or fewer than `min_predictions` showed one, never commits: it is
given up, its `GiveUp` flagged `no_ball` with a reason that starts "no ball seen" (the
service then sends the safe command with it).

A shot commits at most once. After the commit, predictions are ignored until `reset()` or
a new trigger (a trigger always opens a new shot, dropping an open one without an outcome:
the caller moves on to the new shot). The policy owns the shot's timeouts: a shot still open
`timeout_s` after it opened is given up, as is one opened more than `timeout_s` ahead of the
clock `on_tick` reads, one with no input (trigger or prediction, by `received_s`) for
`prediction_timeout_s` by `on_tick`'s clock, and one whose predictions give no estimate at the
hardware count; each counts in `n_abandoned`, and the policy then waits for the next shot. In
the modes a prediction opens, a prediction that comes after its shot's `timeout_s` opens a
new shot at once (the old one counted in `n_abandoned`, with no outcome of its own).
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, Literal, Protocol, Self

import numpy as np

from services.estimate.curve import CurveImpactEstimator
from services.estimate.wls import (
    DragImpactEstimator,
    DragWarp,
    EstimateError,
    ImpactEstimate,
    OnlineImpactEstimator,
    TrackFix,
)
from shared.config import ConfigError, EstimateSettings, RigConfig, TriggerMode, behis_per_shot
from shared.messages import RailTable
from shared.reach import RailReach

ShotState = Literal["idle", "open", "committed"]
Reason = Literal["count", "ttc", "confident", "deadline"]


class PredictionLike(Protocol):
    """One network prediction for one BEHI (any message with these fields will do)."""

    @property
    def t_s(self) -> float: ...
    @property
    def x_m(self) -> float: ...
    @property
    def sigma_m(self) -> float: ...
    @property
    def ttc_s(self) -> float: ...
    @property
    def index(self) -> int: ...
    @property
    def presence(self) -> float: ...
    @property
    def sigma_ttc_s(self) -> float | None: ...


@dataclass(frozen=True, slots=True)
class Prediction:
    """A BEHI's time (rig clock), the ball's x, its sigma and the time to collision.

    `index` is the BEHI's number in its shot (0, 1, ...), -1 when unknown; `presence` the
    probability that the BEHI shows an incoming ball (1 from a model without a presence head);
    `sigma_ttc_s` the TTC's sigma (None from a model without one).
    """

    t_s: float
    x_m: float
    sigma_m: float
    ttc_s: float
    index: int = -1
    presence: float = 1.0
    sigma_ttc_s: float | None = None


@dataclass(frozen=True, slots=True)
class Decision:
    """The committed rail command: where and when the ball arrives, and how sure we are.

    `t_impact_s`, `commit_time_s` and `due_s` (when the decision fell due: the deadline for
    a commit at the deadline, else the commit itself, the last prediction before the deadline
    included) are on the rig clock; `n_predictions` counts the accepted predictions the
    estimate rests on. `x_impact_m` is the estimate itself (what the
    evaluation scores), `target_x_m` where the rail is sent: the estimate clipped to the
    rail's span.
    """

    x_impact_m: float
    t_impact_s: float
    commit_time_s: float
    reason: Reason
    n_predictions: int
    x_std_m: float
    t_std_s: float
    target_x_m: float
    due_s: float


@dataclass(frozen=True, slots=True)
class GiveUp:
    """The open shot is over without a move: `reason` is what the safe command says.

    `no_ball` when the shot's predictions showed no incoming ball (the reason then starts
    "no ball seen").
    """

    reason: str
    no_ball: bool = False


# What a call tells the caller: commit (the Decision), give up (why), or nothing yet (None).
Outcome = Decision | GiveUp | None

# How long after a due time (`next_due_s`) its tick is taken: the timeouts are strict, so a
# tick exactly on one finds nothing due. The service's timer wakes this late (and sleeps at
# least this long between looks at its stop event); offline replays tick as late.
DUE_SLACK_S = 2e-4


class TriggerPolicy(Protocol):
    """What the estimate service drives: events in, at most one outcome per shot out."""

    @property
    def state(self) -> ShotState: ...
    def on_trigger(self, t_s: float, *, received_s: float | None = None) -> None: ...
    def on_prediction(
        self, pred: PredictionLike, *, received_s: float | None = None
    ) -> Outcome: ...
    def on_tick(self, now_s: float) -> Outcome: ...
    def next_due_s(self) -> float | None: ...
    def reset(self) -> None: ...
    @property
    def origin_s(self) -> float: ...
    def current_estimate(self) -> ImpactEstimate | None: ...
    def on_track(self, fix: TrackFix) -> None: ...


def _estimator(
    settings: EstimateSettings, warp: DragWarp | None
) -> OnlineImpactEstimator | DragImpactEstimator | CurveImpactEstimator:
    """The estimator of settings.motion_model: the line without a warp, else on its clock."""
    ttc_weighted = settings.ttc_weights == "sigma"
    if settings.motion_model == "curve":
        if warp is None:
            raise TypeError('estimate.motion_model "curve" needs the drag clock (warp)')
        return CurveImpactEstimator(
            warp,
            curve_accel_std_mps2=settings.curve_accel_std_mps2,
            weighted=settings.weighted,
            impact_window=settings.impact_window,
            ttc_weighted=ttc_weighted,
        )
    if warp is None:
        return OnlineImpactEstimator(
            weighted=settings.weighted,
            impact_window=settings.impact_window,
            ttc_weighted=ttc_weighted,
        )
    return DragImpactEstimator(
        warp,
        weighted=settings.weighted,
        impact_window=settings.impact_window,
        ttc_weighted=ttc_weighted,
    )


class ShotPolicy(ABC):
    """The shot's life cycle shared by every mode; a mode decides in `_after_*`."""

    # Whether a prediction with no trigger before it opens a shot.
    _opens_on_prediction: ClassVar[bool] = True
    # Whether the mode commits by the rail's deadline, so needs its move times (rail_move_s).
    needs_rail_move: ClassVar[bool] = False

    @classmethod
    @abstractmethod
    def for_rig(
        cls,
        config: RigConfig,
        *,
        reach: RailReach | None,
        warp: DragWarp | None,
        rail_move_s: Callable[[float], float] | None,
        soonest_impact_s: float = 0.0,
    ) -> Self:
        """The mode's policy for this rig (what `make_policy` calls through the registry)."""

    def __init__(
        self,
        settings: EstimateSettings,
        *,
        reach: RailReach | None = None,
        warp: DragWarp | None = None,
        soonest_impact_s: float = 0.0,
    ) -> None:
        self._settings = settings
        self._reach = reach
        self._soonest_impact_s = soonest_impact_s
        self._estimator = _estimator(settings, warp)
        self._n_ignored = 0
        self._n_abandoned = 0
        self._n_out_of_reach = 0
        self._n_uncertain = 0
        self._n_past = 0
        self._n_too_soon = 0
        self._n_no_ball = 0
        self.reset()

    def reset(self) -> None:
        """Forget the current shot; the next trigger (or prediction) opens a new one."""
        self._state: ShotState = "idle"
        self._origin_s = 0.0
        # Whether a trigger (the launch) opened the shot, so that its origin is the launch.
        self._triggered = False
        # When the open shot's latest input (its trigger or a prediction) reached the caller.
        self._last_input_s = 0.0
        self._n_received = 0
        self._n_absent = 0
        self._gave_up: GiveUp | None = None
        self._estimator.reset()
        self._track: TrackFix | None = None
        self._last_t_s = -math.inf  # the latest accepted prediction's time (since the origin)

    @property
    def state(self) -> ShotState:
        return self._state

    @property
    def n_predictions(self) -> int:
        """Accepted predictions in the current shot."""
        return self._estimator.n

    @property
    def n_ignored(self) -> int:
        """Predictions ignored so far: no open shot, after the commit, or before the trigger."""
        return self._n_ignored

    @property
    def n_rejected(self) -> int:
        """Predictions of the current shot the estimator rejected (non-finite, sigma <= 0)."""
        return self._estimator.n_rejected

    @property
    def n_out_of_reach(self) -> int:
        """Decisions refused because the estimate lay beyond the net's reach (or not finite)."""
        return self._n_out_of_reach

    @property
    def n_uncertain(self) -> int:
        """Decisions refused because the estimate's x_std was above max_x_std_m."""
        return self._n_uncertain

    @property
    def n_past(self) -> int:
        """Decisions refused because the estimated impact was not after the commit."""
        return self._n_past

    @property
    def n_too_soon(self) -> int:
        """Decisions refused because the estimated impact came sooner after the trigger than
        the fastest flight reaches the rail (`soonest_impact_s`)."""
        return self._n_too_soon

    @property
    def n_no_ball(self) -> int:
        """Shots given up because their predictions showed no incoming ball."""
        return self._n_no_ball

    @property
    def no_ball_seen(self) -> bool:
        """Whether half or more of the open shot's predictions, or all but
        min_predictions - 1 of them, showed no incoming ball (presence below min_presence).
        Half is enough: a network that cannot tell is no ground for a move (a still scene's
        window whose presence hovered at 0.5 tied 14 to 14 at its deadline)."""
        if self._n_absent == 0:
            return False
        present = self._n_received - self._n_absent
        return 2 * self._n_absent >= self._n_received or present < self._settings.min_predictions

    @property
    def n_abandoned(self) -> int:
        """Shots dropped without a commit (timeout, a new trigger, no estimate possible)."""
        return self._n_abandoned

    def on_trigger(self, t_s: float, *, received_s: float | None = None) -> None:
        """The launcher fired at t_s (the message reached the caller at received_s): open a
        new shot, dropping any open one."""
        if self._state == "open":
            self._n_abandoned += 1
        self.reset()
        self._open(t_s, t_s if received_s is None else received_s)
        self._triggered = True

    def on_prediction(self, pred: PredictionLike, *, received_s: float | None = None) -> Outcome:
        """Take one prediction (it reached the caller at received_s, default its t_s): the
        Decision if it commits the shot, a GiveUp if it ends it without a move, else None."""
        self._gave_up = None
        received = pred.t_s if received_s is None else received_s
        self._expire(pred.t_s)
        if self._state == "idle" and self._opens_on_prediction:
            self._open(pred.t_s, received)
        if self._state == "open":
            self._last_input_s = received
        if self._state != "open" or pred.t_s < self._origin_s:
            self._n_ignored += 1
            return self._outcome(None)
        self._n_received += 1
        if not pred.presence >= self._settings.min_presence:  # `not >=`: NaN is no ball either
            self._n_absent += 1
            return self._outcome(self._after_prediction(pred, accepted=False))
        accepted = self._estimator.add(
            pred.t_s - self._origin_s,
            pred.x_m,
            pred.sigma_m,
            pred.ttc_s,
            pred.sigma_ttc_s,
        )
        if accepted:
            self._last_t_s = pred.t_s - self._origin_s
        return self._outcome(self._after_prediction(pred, accepted=accepted))

    def on_track(self, fix: TrackFix) -> None:
        """The sensor's latest track of the open shot (times on the caller's clock, as
        predictions'); the drag estimate fuses it while it is recent (`_usable_track`)."""
        if self._state == "open":
            self._track = dataclasses.replace(
                fix,
                as_of_s=fix.as_of_s - self._origin_s,
                t_impact_s=fix.t_impact_s - self._origin_s,
            )

    def on_tick(self, now_s: float) -> Outcome:
        """Let time pass to now_s (deadlines, timeouts): the Decision or GiveUp if one is due."""
        self._gave_up = None
        self._expire(now_s)
        if self._state == "open" and self._origin_s - now_s >= self._settings.timeout_s:
            # A trigger stamped further ahead than a shot may last (a bad clock, a forged
            # message) would never time out and would hold off every shot until the next one.
            self._abandon(self._timed_out())
        if self._state != "open":
            return self._outcome(None)
        decision = self._after_tick(now_s)
        if decision is None and self._state == "open":
            quiet_s = now_s - self._last_input_s
            if quiet_s > self._settings.prediction_timeout_s:
                # Infer or the sensor gone, or the link lost: nothing more will come.
                current = self.current_estimate()
                self._abandon(
                    f"estimate timed out: no prediction for {quiet_s * 1e3:.0f} ms "
                    f"({0 if current is None else current.n} usable)"
                )
        return self._outcome(decision)

    def next_due_s(self) -> float | None:
        """The earliest time by the caller's clock at which `on_tick` may end the open shot
        (its timeout, its prediction timeout, the mode's own deadline); None with no shot
        open. The caller need not tick before it: nothing ticks due until then, except a shot
        opened more than `timeout_s` ahead, which the next tick gives up whenever it comes."""
        if self._state != "open":
            return None
        due_s = min(
            self._origin_s + self._settings.timeout_s,
            self._last_input_s + self._settings.prediction_timeout_s,
        )
        own_s = self._due_s()
        return due_s if own_s is None else min(due_s, own_s)

    def _due_s(self) -> float | None:
        """When the mode's own clock (a deadline) may commit the open shot; None: never."""
        return None

    def _outcome(self, decision: Decision | None) -> Outcome:
        """The call's outcome: its Decision, else the give-up it ended the shot with."""
        if decision is not None:
            return decision
        return self._gave_up if self._state != "open" else None

    def _timed_out(self) -> str:
        return f"estimate timed out: no commit within {self._settings.timeout_s:.1f} s"

    @abstractmethod
    def _after_prediction(self, pred: PredictionLike, *, accepted: bool) -> Decision | None:
        """Decide after a prediction of the open shot was taken (accepted or rejected)."""

    def _after_tick(self, now_s: float) -> Decision | None:
        return None

    def _open(self, t_s: float, received_s: float) -> None:
        self._state = "open"
        self._origin_s = t_s
        self._last_input_s = received_s

    def _expire(self, now_s: float) -> None:
        if self._state == "open" and now_s - self._origin_s >= self._settings.timeout_s:
            self._abandon(self._timed_out())

    def _abandon(self, why: str) -> None:
        """Give the open shot up: why, unless its predictions showed no ball (that first)."""
        no_ball = self.no_ball_seen
        if no_ball:
            self._n_no_ball += 1
            seen = (
                f"no ball seen: {self._n_absent} of {self._n_received} predictions showed no "
                "incoming ball"
            )
            # A shot that ran out of predictions says so too; any other reason follows from
            # the missing ball, so the ball is all the reason says.
            why = f"{seen}; {why}" if why.startswith("estimate timed out: no prediction") else seen
        self._n_abandoned += 1
        self.reset()
        self._gave_up = GiveUp(why, no_ball=no_ball)

    @property
    def origin_s(self) -> float:
        """Where the current shot opened (rig clock): the estimator's times count from here."""
        return self._origin_s

    def current_estimate(self) -> ImpactEstimate | None:
        """The current estimate (times since origin_s), or None while none can be made; the
        drag estimate with the sensor's track where one is usable."""
        if not self._estimator.ready:
            return None
        try:
            track = self._usable_track()
            if track is not None and isinstance(self._estimator, DragImpactEstimator):
                return self._estimator.estimate(track)
            return self._estimator.estimate()
        except EstimateError:
            return None

    def _usable_track(self) -> TrackFix | None:
        """The latest track, if it saw the events up to track_max_age_s before the latest
        prediction and its impact is still to come (a fit older than about 10 ms has lost
        most of its gain; one whose impact is past has lost the ball)."""
        track = self._track
        if track is None:
            return None
        if track.as_of_s < self._last_t_s - self._settings.track_max_age_s:
            return None
        return track if track.t_impact_s > self._last_t_s else None

    def _commit(
        self, estimate: ImpactEstimate, now_s: float, reason: Reason, *, due_s: float | None = None
    ) -> Decision | None:
        if self.no_ball_seen:
            # Whatever the estimate says, it rests on inputs the network did not take for a
            # flight: no move, a hold with the reason.
            self._abandon("no ball seen")
            return None
        # The predictions' own scatter (not the TTC sigmas' floor, which every fast shot has):
        # `not <=`, so that NaN is refused too.
        if not estimate.x_scatter_std_m <= self._settings.max_x_std_m:
            self._n_uncertain += 1
            self._abandon(
                f"estimate too uncertain: impact x std {estimate.x_scatter_std_m * 1e3:.0f} mm "
                f"is above {self._settings.max_x_std_m * 1e3:.0f} mm"
            )
            return None
        t_impact_s = self._origin_s + estimate.t_impact_s
        if self._settings.drop_late_decisions and not t_impact_s > now_s:  # NaN is late too
            # The estimate says the ball is already there: no move can catch it. No commit
            # of the flight sets comes to this; a still scene read as a ball at the rail
            # does (docs/results.md, "Refusal").
            self._n_past += 1
            self._abandon(
                f"estimate past: its impact was due {(now_s - t_impact_s) * 1e3:.0f} ms before "
                "the commit, no move can catch it"
            )
            return None
        soon = self._triggered and not estimate.t_impact_s >= self._soonest_impact_s
        if self._settings.drop_late_decisions and soon:
            # No ball flies from the launcher to the rail that fast: what reads so is an
            # input that is not this launch's ball (a real camera's still scene read as a
            # ball near the rail just after a trigger; docs/results.md, "Refusal").
            self._n_too_soon += 1
            self._abandon(
                f"estimate too soon: its impact {estimate.t_impact_s * 1e3:.0f} ms after the "
                f"trigger is sooner than the fastest flight reaches the rail "
                f"({self._soonest_impact_s * 1e3:.0f} ms)"
            )
            return None
        x_m = target_m = estimate.x_impact_m
        if self._reach is not None:
            # Beyond the net's reach the ball cannot be caught and the predictions are
            # suspect: moving would only leave the centre for nothing.
            if self._reach.refuses(x_m):
                self._n_out_of_reach += 1
                self._abandon(
                    f"estimate gave up: impact estimate {x_m * 1e3:.0f} mm is beyond the "
                    f"rail's reach ({self._reach.refused_beyond_m * 1e3:.0f} mm)"
                )
                return None
            target_m = self._reach.clip_m(x_m)
        self._state = "committed"
        return Decision(
            x_impact_m=x_m,
            target_x_m=target_m,
            t_impact_s=t_impact_s,
            commit_time_s=now_s,
            reason=reason,
            n_predictions=estimate.n,
            x_std_m=estimate.x_std_m,
            t_std_s=estimate.t_std_s,
            due_s=now_s if due_s is None else due_s,
        )


class HardwarePolicy(ShotPolicy):
    """The paper's hardware trigger: commit at the behi_count-th prediction after it.

    The count includes rejected predictions: the sensor sends exactly behi_count BEHIs per
    trigger, so waiting for behi_count accepted ones could wait for a BEHI that never comes.
    """

    _opens_on_prediction: ClassVar[bool] = False

    def __init__(
        self,
        settings: EstimateSettings,
        *,
        behi_count: int,
        reach: RailReach | None = None,
        warp: DragWarp | None = None,
        soonest_impact_s: float = 0.0,
    ) -> None:
        if behi_count < 2:
            raise ConfigError(
                f"behi.count is {behi_count}; the hardware trigger mode needs at least 2 "
                "BEHIs per shot to fit the ball's line"
            )
        self._behi_count = behi_count
        super().__init__(settings, reach=reach, warp=warp, soonest_impact_s=soonest_impact_s)

    @classmethod
    def for_rig(
        cls,
        config: RigConfig,
        *,
        reach: RailReach | None,
        warp: DragWarp | None,
        rail_move_s: Callable[[float], float] | None,
        soonest_impact_s: float = 0.0,
    ) -> Self:
        behis = behis_per_shot("hardware", config.behi)
        return cls(
            config.estimate,
            behi_count=behis,
            reach=reach,
            warp=warp,
            soonest_impact_s=soonest_impact_s,
        )

    def _after_prediction(self, pred: PredictionLike, *, accepted: bool) -> Decision | None:
        # The batch is complete with its last BEHI, even if infer dropped one before it
        # (a backlog): waiting for a count that never comes would lose the whole shot.
        if self._n_received < self._behi_count and pred.index < self._behi_count - 1:
            return None
        estimate = self.current_estimate()
        if estimate is None:
            self._abandon("estimate gave up: no estimate from the predictions")
            return None
        return self._commit(estimate, pred.t_s, "count")


class NetworkTtcPolicy(ShotPolicy):
    """The paper's network trigger: commit once the latest predicted TTC is short enough."""

    @classmethod
    def for_rig(
        cls,
        config: RigConfig,
        *,
        reach: RailReach | None,
        warp: DragWarp | None,
        rail_move_s: Callable[[float], float] | None,
        soonest_impact_s: float = 0.0,
    ) -> Self:
        return cls(config.estimate, reach=reach, warp=warp, soonest_impact_s=soonest_impact_s)

    def _after_prediction(self, pred: PredictionLike, *, accepted: bool) -> Decision | None:
        if not accepted or pred.ttc_s > self._settings.ttc_commit_s:
            return None
        if self._estimator.n < self._settings.min_predictions:
            return None
        estimate = self.current_estimate()
        if estimate is None:
            return None
        return self._commit(estimate, pred.t_s, "ttc")


class ConfidencePolicy(ShotPolicy):
    """Commit when the estimate is tight enough (`_commits_when_confident`), or at the rail's
    deadline (at the last prediction before it, given `period_s`, the BEHIs' period).

    rail_move_s(distance_m) is the rail's rest-to-rest move time from the centre over
    distance_m (the actuate service's closed-form S-curve time); it should clip the
    distance to the rail's reach, as the actuate service clips its targets.
    """

    needs_rail_move: ClassVar[bool] = True
    # False: the deadline mode, which never commits before the deadline.
    _commits_when_confident: ClassVar[bool] = True

    def __init__(
        self,
        settings: EstimateSettings,
        *,
        rail_move_s: Callable[[float], float],
        reach: RailReach | None = None,
        warp: DragWarp | None = None,
        period_s: float | None = None,
        soonest_impact_s: float = 0.0,
    ) -> None:
        self._rail_move_s = rail_move_s
        self._period_s = period_s
        super().__init__(settings, reach=reach, warp=warp, soonest_impact_s=soonest_impact_s)

    @classmethod
    def for_rig(
        cls,
        config: RigConfig,
        *,
        reach: RailReach | None,
        warp: DragWarp | None,
        rail_move_s: Callable[[float], float] | None,
        soonest_impact_s: float = 0.0,
    ) -> Self:
        if rail_move_s is None:
            raise TypeError(
                f"estimate.mode {config.estimate.mode!r} needs the rail's move time (rail_move_s)"
            )
        return cls(
            config.estimate,
            rail_move_s=rail_move_s,
            reach=reach,
            warp=warp,
            period_s=config.behi.period_s,
            soonest_impact_s=soonest_impact_s,
        )

    def reset(self) -> None:
        super().reset()
        self._latest: ImpactEstimate | None = None
        self._deadline_s: float | None = None
        # The longest a prediction of this shot took from its BEHI's close to the policy.
        self._lag_s = 0.0

    @property
    def deadline_s(self) -> float | None:
        """The current shot's deadline on the rig clock (None until an estimate exists)."""
        return self._deadline_s

    def _after_prediction(self, pred: PredictionLike, *, accepted: bool) -> Decision | None:
        # Fewer than min_predictions neither commit nor set the deadline: a line through
        # the first two or three noisy points can extrapolate metres off and call "too late".
        enough = self._estimator.n >= self._settings.min_predictions
        # At most a period: a later one says the clocks disagree or the stream is behind,
        # and waiting no longer than a period loses no more than one prediction.
        self._lag_s = min(max(self._lag_s, self._last_input_s - pred.t_s), self._period_s or 0.0)
        estimate = self.current_estimate() if accepted and enough else None
        if estimate is not None:
            self._latest = estimate
            self._deadline_s = self._deadline(estimate)
            if self._commits_when_confident and estimate.x_std_m < self._settings.commit_std_m:
                return self._commit(estimate, pred.t_s, "confident")
        return self._at_deadline(pred.t_s, on_message=True)

    def _after_tick(self, now_s: float) -> Decision | None:
        return self._at_deadline(now_s, on_message=False)

    def _due_s(self) -> float | None:
        return None if self._latest is None else self._deadline_s

    def _at_deadline(self, now_s: float, *, on_message: bool) -> Decision | None:
        if self._latest is None or self._deadline_s is None:
            return None
        if now_s < self._deadline_s:
            if on_message and self._last_before_deadline(now_s, self._deadline_s):
                # No prediction can come in before the deadline: the commit at the deadline
                # would send this same estimate, so it goes now, and the rail has that time more.
                return self._commit(self._latest, now_s, "deadline", due_s=now_s)
            return None
        # A tick commits a deadline that fell due at its time; a prediction that moves the
        # deadline to before itself makes the commit due when that prediction's BEHI closed.
        due_s = max(self._deadline_s, now_s) if on_message else self._deadline_s
        return self._commit(self._latest, now_s, "deadline", due_s=due_s)

    def _last_before_deadline(self, now_s: float, deadline_s: float) -> bool:
        """Whether the next prediction is due after the deadline: its BEHI closes one period
        after this one's (now_s) and reaches the policy as late after its close as the
        latest of this shot's predictions did (`received_s`)."""
        if self._period_s is None:
            return False
        return now_s + self._period_s + self._lag_s >= deadline_s

    def _deadline(self, estimate: ImpactEstimate) -> float:
        distance_m = abs(estimate.x_impact_m)
        move_s = self._rail_move_s(distance_m)
        if not (math.isfinite(move_s) and move_s >= 0):
            raise EstimateError(
                f"rail_move_s({distance_m:.4f} m) returned {move_s}; a move time must be "
                "finite and non-negative"
            )
        return self._origin_s + estimate.t_impact_s - move_s - self._settings.margin_s


class DeadlinePolicy(ConfidencePolicy):
    """Commit at the rail's deadline, never before: every prediction the rail can still wait
    for goes into the estimate."""

    _commits_when_confident: ClassVar[bool] = False


# The trigger modes (EstimateSettings.mode): a new mode is its ShotPolicy class and a line here.
TRIGGER_POLICIES: dict[TriggerMode, type[ShotPolicy]] = {
    "hardware": HardwarePolicy,
    "network_ttc": NetworkTtcPolicy,
    "confidence": ConfidencePolicy,
    "deadline": DeadlinePolicy,
}

# The modes that commit by the rail's deadline, so need its move times (`rail_move_s`).
RAIL_DEADLINE_MODES: tuple[TriggerMode, ...] = tuple(
    mode for mode, policy in TRIGGER_POLICIES.items() if policy.needs_rail_move
)


def rail_move_time(table: RailTable) -> Callable[[float], float]:
    """The rail's move time (s) from the centre to the record nearest a distance, clipped to
    the span, plus the command latency: what ConfidencePolicy's deadline needs."""
    targets = np.asarray(table.targets_m)
    moves = np.asarray(table.move_s)

    def move_s(distance_m: float) -> float:
        index = int(np.argmin(np.abs(targets - min(distance_m, table.half_span_m))))
        return float(moves[index] + table.command_latency_s)

    return move_s


def make_policy(
    config: RigConfig, *, rail_move_s: Callable[[float], float] | None = None
) -> ShotPolicy:
    """The policy config.estimate.mode names (`TRIGGER_POLICIES`), refusing impacts beyond
    the rig's reach (`RailReach.of(config)`, as actuate); the confidence and deadline modes
    need rail_move_s."""
    settings = config.estimate
    reach = RailReach.of(config)
    warp = (
        DragWarp.of(config.ball, config.launcher)
        if settings.motion_model in ("drag", "curve")
        else None
    )
    policy = TRIGGER_POLICIES[settings.mode]
    return policy.for_rig(
        config,
        reach=reach,
        warp=warp,
        rail_move_s=rail_move_s,
        soonest_impact_s=soonest_impact_s(config),
    )


def soonest_impact_s(config: RigConfig) -> float:
    """The soonest a ball can reach the rail plane after the trigger: its flight under drag
    (`DragWarp.flight_s`) at `estimate.soonest_speed_factor` times the launcher's top speed."""
    speed_mps = config.estimate.soonest_speed_factor * config.launcher.speed_max_mps
    return DragWarp.of(config.ball, config.launcher).flight_s(speed_mps)
