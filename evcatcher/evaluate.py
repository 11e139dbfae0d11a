"""The paper's evaluation: per-frame and per-shot errors of a model on a held-out sample set.

Metrics (paper section V-A, table I), each as mean +- std:
- ball location (mm): |x_pred - x_true| per input before the decision deadline (160 ms);
- TTC (ms): |ttc_pred - ttc_true| per input before the deadline;
- impact location (mm): |x_impact - x_true_impact| per shot, from the weighted least squares
  over the predictions the trigger policy committed on;
- collision time (ms): |t_impact - t_true_impact| per shot.
The trigger policy is the estimate service's own (`services.estimate.policy`), driven as the
service drives it (`replay_shot`: the trigger at t = 0, the predictions in order, a tick
whenever the policy falls due, the first outcome ending the shot), so the table measures what
the rig would do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from services.estimate.policy import (
    DUE_SLACK_S,
    Decision,
    GiveUp,
    Prediction,
    ShotPolicy,
    make_policy,
)
from services.infer.runtime import Predictor
from shared.config import RigConfig
from shared.sampleset import SampleSet

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
DEADLINE_S = 0.160


@dataclass
class Predictions:
    """The network's outputs for every input of a sample set (each (N,) float64).

    sigma_ttc_s and presence are None for a model without a presence head.
    """

    x_m: FloatArray
    sigma_m: FloatArray
    ttc_s: FloatArray
    sigma_ttc_s: FloatArray | None = None
    presence: FloatArray | None = None


def predict_all(predictor: Predictor, samples: SampleSet, *, batch: int = 64) -> Predictions:
    """Run the predictor over every input of `samples`, in batches."""
    parts = [
        predictor.predict_full(
            samples.inputs[start : start + batch], samples.elapsed_s[start : start + batch]
        )
        for start in range(0, len(samples), batch)
    ]
    has_head = predictor.spec.settings.presence_head
    return Predictions(
        np.concatenate([p.x_m for p in parts]),
        np.concatenate([p.sigma_m for p in parts]),
        np.concatenate([p.ttc_s for p in parts]),
        sigma_ttc_s=np.concatenate([p.sigma_ttc_s for p in parts]) if has_head else None,
        presence=np.concatenate([p.presence for p in parts]) if has_head else None,
    )


def label_predictions(samples: SampleSet, *, sigma_m: float = 0.001) -> Predictions:
    """Perfect perception: the labels as predictions, one sigma for all (equal weights).

    Fed through the same estimator and trigger policy, they give the error the motion model
    and the trigger leave on their own, the floor of an unbiased network (a biased one can
    land below it on a biased estimator, by luck of the signs).
    """
    return Predictions(
        samples.x_m.astype(np.float64),
        np.full(len(samples), sigma_m),
        samples.ttc_s.astype(np.float64),
    )


@dataclass
class ShotOutcome:
    """The committed estimate of one shot (NaN when the policy never committed)."""

    x_impact_m: float
    t_impact_s: float
    commit_s: float
    n: int
    reason: str
    # The estimate's own stds at the commit (what the confidence mode and max_x_std_m read).
    x_std_m: float = float("nan")
    t_std_s: float = float("nan")


@dataclass
class Metrics:
    """One row of the evaluation table (errors in mm and ms, per frame and per shot)."""

    ball_mm: FloatArray
    ttc_ms: FloatArray
    impact_mm: FloatArray
    collision_ms: FloatArray
    commit_ms: FloatArray
    outcomes: list[ShotOutcome] = field(default_factory=list)
    # Each committed shot's impact x error over the estimate's x_std, and its impact time
    # error over t_std: 68 % / 95 % within 1 / 2 for an estimate that knows its error.
    impact_z: FloatArray = field(default_factory=lambda: np.zeros(0))
    collision_z: FloatArray = field(default_factory=lambda: np.zeros(0))

    def std_coverage(self) -> str:
        """Shares of committed shots within 1 and 2 of the estimate's own std, x then time."""
        if self.impact_z.size == 0:
            return "-"
        x1, x2 = np.mean(self.impact_z <= 1), np.mean(self.impact_z <= 2)
        t1, t2 = np.mean(self.collision_z <= 1), np.mean(self.collision_z <= 2)
        return f"{x1:.0%} / {x2:.0%}; {t1:.0%} / {t2:.0%}"

    @staticmethod
    def _fmt(values: FloatArray) -> str:
        if values.size == 0:
            return "-"
        return f"{values.mean():.1f} +- {values.std():.1f}"

    def row(self) -> list[str]:
        return [
            self._fmt(self.ball_mm),
            self._fmt(self.ttc_ms),
            self._fmt(self.impact_mm),
            self._fmt(self.collision_ms),
        ]


def replay_shot(
    policy: ShotPolicy, t_s: FloatArray, predictions: Predictions, rows: IntArray
) -> Decision | GiveUp | None:
    """One shot through `policy` as the estimate service drives it: the trigger at t = 0, the
    shot's predictions (`rows` of `t_s` and `predictions`, in time order) and, between and
    after them, a tick whenever the policy falls due (its deadline, its timeouts), taken
    `DUE_SLACK_S` after that time as the service's timer takes it. The first outcome ends the
    shot, as the service takes no more predictions of a shot it committed or gave up. None:
    the shot was still open with nothing due (a policy without timeouts)."""
    policy.reset()
    policy.on_trigger(0.0)
    for i in rows:
        outcome = _tick_until(policy, float(t_s[i]))
        if outcome is None:
            outcome = policy.on_prediction(
                Prediction(
                    t_s=float(t_s[i]),
                    x_m=float(predictions.x_m[i]),
                    sigma_m=float(predictions.sigma_m[i]),
                    ttc_s=float(predictions.ttc_s[i]),
                    presence=1.0
                    if predictions.presence is None
                    else float(predictions.presence[i]),
                    sigma_ttc_s=None
                    if predictions.sigma_ttc_s is None
                    else float(predictions.sigma_ttc_s[i]),
                )
            )
        if outcome is not None:
            return outcome
    return _tick_until(policy, math.inf)


def _tick_until(policy: ShotPolicy, until_s: float) -> Decision | GiveUp | None:
    """Tick `policy` at each time it falls due up to until_s: the first outcome, else None."""
    last_s = -math.inf
    while policy.state == "open":
        due_s = policy.next_due_s()
        if due_s is None:
            return None
        # A tick that ended nothing at its due time is taken again a slack later, not forever.
        at_s = max(due_s + DUE_SLACK_S, last_s + DUE_SLACK_S)
        if at_s > until_s:
            return None
        outcome = policy.on_tick(at_s)
        if outcome is not None:
            return outcome
        last_s = at_s
    return None


def shot_rows(samples: SampleSet) -> list[IntArray]:
    """Each shot's (or window's) rows of `samples`, in time order."""
    rows = []
    for shot in range(samples.impact_x_m.shape[0]):
        index = np.flatnonzero(samples.shot == shot)
        rows.append(index[np.argsort(samples.t_s[index], kind="stable")])
    return rows


def run_policy(
    config: RigConfig,
    samples: SampleSet,
    predictions: Predictions,
    *,
    rail_move_s: object = None,
) -> list[ShotOutcome]:
    """Each shot's predictions through the configured trigger policy (`replay_shot`)."""
    policy = make_policy(config, rail_move_s=rail_move_s)  # type: ignore[arg-type]
    outcomes = []
    for rows in shot_rows(samples):
        outcome = replay_shot(policy, samples.t_s, predictions, rows)
        if isinstance(outcome, Decision):
            outcomes.append(
                ShotOutcome(
                    outcome.x_impact_m,
                    outcome.t_impact_s,
                    outcome.commit_time_s,
                    outcome.n_predictions,
                    outcome.reason,
                    outcome.x_std_m,
                    outcome.t_std_s,
                )
            )
        else:
            reason = "no commit" if outcome is None else outcome.reason
            outcomes.append(ShotOutcome(float("nan"), float("nan"), float("nan"), 0, reason))
    return outcomes


def evaluate(
    config: RigConfig,
    samples: SampleSet,
    predictions: Predictions,
    *,
    rail_move_s: object = None,
    deadline_s: float = DEADLINE_S,
) -> Metrics:
    """The four metrics of the paper for one model, sample set and trigger policy."""
    early = samples.t_s <= deadline_s
    outcomes = run_policy(config, samples, predictions, rail_move_s=rail_move_s)
    x_impact = np.array([o.x_impact_m for o in outcomes])
    t_impact = np.array([o.t_impact_s for o in outcomes])
    commit = np.array([o.commit_s for o in outcomes])
    done = np.isfinite(x_impact)
    x_std = np.array([o.x_std_m for o in outcomes])[done]
    t_std = np.array([o.t_std_s for o in outcomes])[done]
    x_err = np.abs(x_impact[done] - samples.impact_x_m[done])  # m
    t_err = np.abs(t_impact[done] - samples.impact_t_s[done])  # s
    with np.errstate(divide="ignore", invalid="ignore"):
        # An exact estimate is within any std, a wrong one claiming none within no multiple.
        impact_z = np.where(x_err == 0, 0.0, np.where(x_std > 0, x_err / x_std, np.inf))
        collision_z = np.where(t_err == 0, 0.0, np.where(t_std > 0, t_err / t_std, np.inf))
    return Metrics(
        ball_mm=np.abs(predictions.x_m[early] - samples.x_m[early]) * 1e3,
        ttc_ms=np.abs(predictions.ttc_s[early] - samples.ttc_s[early]) * 1e3,
        impact_mm=x_err * 1e3,
        collision_ms=t_err * 1e3,
        commit_ms=commit[done] * 1e3,
        outcomes=outcomes,
        impact_z=impact_z,
        collision_z=collision_z,
    )
