"""The generalisation gap of `evcatcher eval --compare NAME=SAMPLES.npz`.

A model is judged on its own test set (the `--samples` beside its `--model`) and on each
`--compare` set (e.g. shots of the independent emulator, `evcatcher dataset emulate`), with
the same estimator and trigger policies; the gap of a figure is its value on the other set
over its value on the own set (> 1: worse there).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evcatcher.evaluate import (
    DEADLINE_S,
    Metrics,
    Predictions,
    evaluate,
    label_predictions,
    predict_all,
)
from evcatcher.uncertainty import Coverage, percent, sigma_coverage
from services.infer.runtime import Predictor
from shared.config import RigConfig
from shared.errors import EvcatcherError
from shared.sampleset import SampleSet, load_sampleset

# TTC bias is read over the inputs of this span after the trigger (s): the last BEHIs
# before the decision deadline, the ones a hardware-mode commit leans on.
BIAS_SPAN_S = (0.100, DEADLINE_S)
# The net catches a ball whose centre is within this of the rail's target in x (m): half the
# net's width (0.24 m) less the ball's radius (services/actuate/judge.py).
_CATCH_MM = 100.0
# A TTC bias within this (ms) of zero counts as held where the sensor changes: the bound the
# generalisation work holds every sensor range end to (docs/results.md, "Generalisation").
BIAS_BOUND_MS = 15.0


@dataclass(frozen=True)
class GapFigures:
    """One model's figures on one sample set (means; committed = shots with an estimate)."""

    ball_mm: float
    ttc_ms: float
    ttc_bias_ms: float
    hardware_mm: float
    hardware_committed: tuple[int, int]
    hardware_within: float
    deadline_drag_mm: float
    deadline_committed: tuple[int, int]
    floor_mm: float
    coverage: Coverage


def parse_compare(text: str) -> tuple[str, Path]:
    """`NAME=FILE` of --compare; EvcatcherError naming the option when malformed."""
    name, equals, path = text.partition("=")
    if not equals or not name.strip() or not path.strip():
        raise EvcatcherError(f"--compare must be NAME=SAMPLES.npz, got {text!r}")
    return name.strip(), Path(path.strip())


def ttc_bias_ms(samples: SampleSet, predictions: Predictions) -> float:
    """Mean signed TTC error (predicted - true, ms) of the inputs in BIAS_SPAN_S; NaN if none.

    Negative: the network expects the ball too early.
    """
    lo, hi = BIAS_SPAN_S
    span = (samples.t_s >= lo) & (samples.t_s <= hi)
    if not span.any():
        return float("nan")
    return float(np.mean(predictions.ttc_s[span] - samples.ttc_s[span]) * 1e3)


def gap_figures(
    base: RigConfig,
    samples: SampleSet,
    predictions: Predictions,
    *,
    move_s: Callable[[float], float],
) -> GapFigures:
    """The figures of the gap table for one model's predictions on one sample set."""

    def replayed(mode: str, chosen: Predictions, model: str | None = None) -> Metrics:
        update: dict[str, object] = {"mode": mode}
        if model is not None:
            update["motion_model"] = model
        config = base.model_copy(update={"estimate": base.estimate.model_copy(update=update)})
        return evaluate(config, samples, chosen, rail_move_s=move_s)

    def impact(metrics: Metrics) -> tuple[float, int, float]:
        errors = metrics.impact_mm
        if errors.size == 0:
            return float("nan"), 0, float("nan")
        return float(errors.mean()), int(errors.size), float(np.mean(errors <= _CATCH_MM))

    # The hardware replay gives the per-input figures too (its inputs up to DEADLINE_S).
    early = replayed("hardware", predictions)
    hw_mm, hw_n, hw_within = impact(early)
    dd_mm, dd_n, _ = impact(replayed("deadline", predictions, "drag"))
    floor_mm, _, _ = impact(replayed("deadline", label_predictions(samples), "drag"))
    shots = int(samples.impact_x_m.shape[0])
    return GapFigures(
        ball_mm=float(early.ball_mm.mean()),
        ttc_ms=float(early.ttc_ms.mean()),
        ttc_bias_ms=ttc_bias_ms(samples, predictions),
        hardware_mm=hw_mm,
        hardware_committed=(hw_n, shots),
        hardware_within=hw_within,
        deadline_drag_mm=dd_mm,
        deadline_committed=(dd_n, shots),
        floor_mm=floor_mm,
        coverage=sigma_coverage(samples, predictions),
    )


def _ratio(other: float, own: float) -> str:
    if not (np.isfinite(other) and np.isfinite(own)) or own == 0:
        return "-"
    return f"{abs(other) / abs(own):.2f}x"


def gap_rows(name: str, own: GapFigures, other: GapFigures, *, label: str) -> list[str]:
    """Markdown rows: each figure on the own set, on the other set `label`, and the gap."""

    def committed(figures: tuple[int, int]) -> str:
        return f"{figures[0]}/{figures[1]}"

    rows = [
        ("ball x per input <= 160 ms (mm)", own.ball_mm, other.ball_mm, ".1f"),
        ("TTC per input <= 160 ms (ms)", own.ttc_ms, other.ttc_ms, ".1f"),
        ("TTC bias at 100-160 ms (ms, signed)", own.ttc_bias_ms, other.ttc_bias_ms, "+.1f"),
        ("hardware: impact error (mm)", own.hardware_mm, other.hardware_mm, ".1f"),
        ("deadline + drag: impact error (mm)", own.deadline_drag_mm, other.deadline_drag_mm, ".1f"),
        ("deadline + drag, true x and TTC (mm)", own.floor_mm, other.floor_mm, ".1f"),
    ]
    out = [
        f"| {name} | {figure} | {a:{fmt}} | {b:{fmt}} | {_ratio(b, a)} |"
        for figure, a, b, fmt in rows
    ]
    out.append(
        f"| {name} | hardware: shots committed, error <= 100 mm | "
        f"{committed(own.hardware_committed)}, {own.hardware_within:.0%} | "
        f"{committed(other.hardware_committed)}, {other.hardware_within:.0%} | - |"
    )
    out.append(
        f"| {name} | deadline + drag: shots committed | {committed(own.deadline_committed)} | "
        f"{committed(other.deadline_committed)} | - |"
    )
    # Whether the sigmas still know their errors on shots unlike the ones they were
    # calibrated on (every flight input; `-`: the model gives no TTC sigma).
    for part, own_share, other_share in (
        ("x", own.coverage.x, other.coverage.x),
        ("TTC", own.coverage.ttc, other.coverage.ttc),
    ):
        out.append(
            f"| {name} | sigma coverage: {part} within 1 / 2 sigma (68.3 / 95.4 % if calibrated) | "
            f"{percent(own_share[0])} / {percent(own_share[1])} | "
            f"{percent(other_share[0])} / {percent(other_share[1])} | - |"
        )
    return out


def bias_summary(name: str, biases_ms: list[float]) -> str:
    """One line: a model's TTC bias over its own set and every compared one (NaN: a set
    with no inputs in the span, left out)."""
    held = [b for b in biases_ms if np.isfinite(b)]
    if not held:
        return f"- {name}: no set has inputs at 100-160 ms"
    lo, hi = min(held), max(held)
    within = sum(abs(b) <= BIAS_BOUND_MS for b in held)
    return (
        f"- {name}: {lo:+.1f} .. {hi:+.1f} ms (spread {hi - lo:.1f} ms), {within} of"
        f" {len(held)} sets within +-{BIAS_BOUND_MS:.0f} ms"
    )


def gap_table(rows: list[str], *, own_label: str, labels: list[str]) -> list[str]:
    """The report section around the rows of every model and compared set."""
    return [
        "## Generalisation: the same model on other shots (`--compare NAME=SAMPLES.npz`)",
        "",
        f"Own set: each model's `--samples` ({own_label}); other sets: {', '.join(labels)}."
        " Gap = the figure there / on the own set (TTC bias: of its size). Impact errors are"
        " means over the committed shots.",
        "",
        "| model | figure | own set | other set | gap |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ]


class GapReport:
    """The gap rows of `evcatcher eval --compare`, gathered model by model.

    compare: the option's `NAME=SAMPLES.npz` texts; the sets are loaded once, here.
    """

    def __init__(self, compare: list[str]) -> None:
        self.sets = [
            (name, path, load_sampleset(path)) for name, path in map(parse_compare, compare)
        ]
        self.rows: list[str] = []
        self.summaries: list[str] = []

    def add(
        self,
        base: RigConfig,
        predictor: Predictor,
        samples: SampleSet,
        predictions: Predictions,
        *,
        name: str,
        move_s: Callable[[float], float],
    ) -> None:
        """One model: its figures on its own set against those on each compared set."""
        if not self.sets:
            return
        own = gap_figures(base, samples, predictions, move_s=move_s)
        biases = [own.ttc_bias_ms]
        for label, _, other in self.sets:
            theirs = gap_figures(base, other, predict_all(predictor, other), move_s=move_s)
            self.rows += gap_rows(f"{name}, {label}", own, theirs, label=label)
            biases.append(theirs.ttc_bias_ms)
        self.summaries.append(bias_summary(name, biases))

    def table(self, own_paths: list[Path]) -> list[str]:
        """The report section (none without --compare)."""
        if not self.sets:
            return []
        return [
            *gap_table(
                self.rows,
                own_label=", ".join(path.name for path in own_paths),
                labels=[f"{label} ({path.name})" for label, path, _ in self.sets],
            ),
            "TTC bias at 100-160 ms after the trigger over the own set and every compared one:",
            "",
            *self.summaries,
            "",
        ]
