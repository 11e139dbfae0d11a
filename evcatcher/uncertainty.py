"""What `evcatcher eval` reports on uncertainty: sigma coverage and refusal of non-flights.

- Coverage: over the test flights' inputs, the share of errors within 1 sigma and within
  2 sigma, for x (sigma_m) and for TTC (sigma_ttc_s, models with a presence head); a
  calibrated model gives about 68 % and 95 % (services/infer/calibrate.py).
- Refusal: each negative window (no ball, a still or noisy scene, a ball crossing the view,
  people walking by; services/sensor/sim/negatives.py) is fed to every trigger mode as the
  estimate service would feed it (evcatcher/evaluate.py `replay_shot`): the trigger at t = 0,
  the window's predictions in order, the policy ticked whenever it falls due, and after the
  last prediction the clock runs on until the policy ends the shot (its deadline, or its
  timeouts: `prediction_timeout_s` after the last prediction, `timeout_s` after the
  trigger). A window ends in a rail move (a commit), a hold "no ball seen", or another
  give-up (no estimate, timed out). Like the service, a shot given up takes no more
  predictions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from evcatcher.evaluate import DEADLINE_S, Predictions, predict_all, replay_shot, shot_rows
from services.estimate.policy import Decision, GiveUp, make_policy
from services.infer.calibrate import coverage
from services.infer.runtime import Predictor
from shared.config import TRIGGER_MODES, RigConfig, TriggerMode
from shared.sampleset import SampleSet, load_sampleset

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Coverage:
    """Shares of errors within 1 and 2 sigma (nan when the model gives no such sigma)."""

    inputs: int
    x: tuple[float, float]
    ttc: tuple[float, float]


def sigma_coverage(
    samples: SampleSet, predictions: Predictions, *, deadline_s: float | None = None
) -> Coverage:
    """Coverage over the flight inputs of `samples` (those at t_s <= deadline_s if given).

    predictions: the model's outputs for every input of `samples` (same order).
    """
    keep = samples.presence().copy()
    if deadline_s is not None:
        keep &= samples.t_s <= deadline_s
    x = coverage(predictions.x_m[keep] - samples.x_m[keep], predictions.sigma_m[keep])
    ttc: tuple[float, float] = (float("nan"), float("nan"))
    if predictions.sigma_ttc_s is not None and np.isfinite(predictions.sigma_ttc_s[keep]).all():
        ttc = coverage(predictions.ttc_s[keep] - samples.ttc_s[keep], predictions.sigma_ttc_s[keep])
    return Coverage(inputs=int(keep.sum()), x=x, ttc=ttc)


@dataclass(frozen=True)
class WindowOutcomes:
    """How the windows of one negative kind ended in one trigger mode."""

    windows: int
    rail_moves: int
    no_ball_seen: int
    other_give_ups: int


def _verdict(outcome: Decision | GiveUp | None) -> str:
    """How a window ended: "move", "no ball" or "gave up"."""
    if isinstance(outcome, Decision):
        return "move"
    return "no ball" if outcome is not None and outcome.no_ball else "gave up"


def negative_outcomes(
    config: RigConfig,
    negatives: SampleSet,
    predictions: Predictions,
    *,
    mode: TriggerMode,
    rail_move_s: Callable[[float], float] | None,
) -> WindowOutcomes:
    """Every window of `negatives` through the `mode` policy (module docstring)."""
    settings = config.estimate.model_copy(update={"mode": mode})
    rig = config.model_copy(update={"estimate": settings})
    policy = make_policy(rig, rail_move_s=rail_move_s)
    counts = {"move": 0, "no ball": 0, "gave up": 0}
    windows = shot_rows(negatives)
    for rows in windows:
        counts[_verdict(replay_shot(policy, negatives.t_s, predictions, rows))] += 1
    return WindowOutcomes(
        windows=len(windows),
        rail_moves=counts["move"],
        no_ball_seen=counts["no ball"],
        other_give_ups=counts["gave up"],
    )


def percent(share: float) -> str:
    """A share as `12.3 %`; `-` when there is none (NaN)."""
    return "-" if not np.isfinite(share) else f"{100 * share:.1f} %"


def coverage_rows(name: str, samples: SampleSet, predictions: Predictions) -> list[str]:
    """Markdown rows: coverage over every flight input, and over those before 160 ms."""
    rows = []
    for label, deadline in (("all inputs", None), (f"<= {DEADLINE_S * 1e3:.0f} ms", DEADLINE_S)):
        c = sigma_coverage(samples, predictions, deadline_s=deadline)
        rows.append(
            f"| {name} | {label} | {c.inputs} | {percent(c.x[0])} | {percent(c.x[1])} | "
            f"{percent(c.ttc[0])} | {percent(c.ttc[1])} |"
        )
    return rows


COVERAGE_HEADER = [
    "| model | inputs | n | x within 1 sigma | x within 2 sigma | TTC within 1 sigma | TTC within 2 sigma |",
    "|---|---|---|---|---|---|---|",
]


def refusal_rows(
    name: str,
    config: RigConfig,
    negatives: SampleSet,
    predictions: Predictions,
    *,
    rail_move_s: Callable[[float], float] | None,
) -> list[str]:
    """Markdown rows, one per negative kind: presence and rail moves per trigger mode."""
    rows = []
    kinds = negatives.shot_kinds()
    presence = predictions.presence if predictions.presence is not None else None
    for kind in sorted(set(kinds)):
        windows = [i for i, k in enumerate(kinds) if k == kind]
        subset = negatives.subset(windows)
        keep = np.isin(negatives.shot, windows)
        sub_predictions = Predictions(
            predictions.x_m[keep],
            predictions.sigma_m[keep],
            predictions.ttc_s[keep],
            sigma_ttc_s=None if predictions.sigma_ttc_s is None else predictions.sigma_ttc_s[keep],
            presence=None if presence is None else presence[keep],
        )
        flagged = (
            "-"
            if presence is None
            else percent(float(np.mean(presence[keep] < config.estimate.min_presence)))
        )
        cells = []
        for mode in TRIGGER_MODES:
            out = negative_outcomes(
                config, subset, sub_predictions, mode=mode, rail_move_s=rail_move_s
            )
            cells.append(f"{out.rail_moves} ({out.no_ball_seen} no ball seen)")
        rows.append(f"| {name} | {kind} | {len(windows)} | {flagged} | " + " | ".join(cells) + " |")
    return rows


REFUSAL_HEADER = [
    "| model | negative kind | windows | BEHIs flagged no ball | "
    + " | ".join(f"{mode}: rail moves" for mode in TRIGGER_MODES)
    + " |",
    "|---|---|---|---|" + "---|" * len(TRIGGER_MODES),
]


class UncertaintyReport:
    """The two sections `evcatcher eval` writes: coverage per model, refusal per kind."""

    def __init__(
        self,
        config: RigConfig,
        *,
        negatives_path: Path | None,
        rail_move_s: Callable[[float], float] | None,
    ) -> None:
        self.config = config
        self.negatives_path = negatives_path
        self.negatives = (
            load_sampleset(negatives_path).negatives() if negatives_path is not None else None
        )
        self.rail_move_s = rail_move_s
        self.coverage: list[str] = []
        self.refusal: list[str] = []

    def add(
        self, name: str, samples: SampleSet, predictions: Predictions, predictor: Predictor
    ) -> None:
        """One model's rows: its test flights (and predictions), the negatives through it."""
        self.coverage += coverage_rows(name, samples, predictions)
        if self.negatives is not None:
            self.refusal += refusal_rows(
                name,
                self.config,
                self.negatives,
                predict_all(predictor, self.negatives),
                rail_move_s=self.rail_move_s,
            )

    def lines(self) -> list[str]:
        """The markdown of both sections (refusal only with negatives)."""
        out = [
            "## Uncertainty: sigma coverage on the test flights",
            "",
            "Share of errors within 1 and 2 sigma (a calibrated model: 68.3 % and 95.4 %); TTC"
            " only for models with a presence head (`-`: the model gives no TTC sigma).",
            "",
            *COVERAGE_HEADER,
            *self.coverage,
            "",
        ]
        if self.negatives is None or self.negatives_path is None:
            return out
        return [
            *out,
            f"## Refusal: windows with no incoming ball ({self.negatives_path.name})",
            "",
            "Each window (a trigger, then its BEHIs) through every trigger mode as the estimate"
            " service runs it: a rail move is a commit; every other window is given up with a"
            " hold, `no ball seen` where the network flagged its BEHIs (presence below"
            f" {self.config.estimate.min_presence}).",
            "",
            *REFUSAL_HEADER,
            *self.refusal,
            "",
        ]
