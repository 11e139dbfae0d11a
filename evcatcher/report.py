"""The report of `evcatcher eval`: the paper's tables for one or more models on held-out sets.

The markdown holds the four metrics per model beside the paper's numbers, the uncertainty
ablation (weighted vs equal weights), the motion-model table (with the labels themselves as a
row: what the estimator leaves with perfect perception) and the trigger-mode table (hardware,
network TTC, confidence, deadline), then the gap to other sets (evcatcher/generalise.py) and
coverage and refusal (evcatcher/uncertainty.py). Next to it go PNG plots: predictions with
their uncertainty circles over time for a few shots, and error histograms.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from evcatcher.evaluate import Metrics, Predictions, evaluate, label_predictions, predict_all
from evcatcher.generalise import GapReport
from evcatcher.uncertainty import UncertaintyReport
from services.actuate.records import PositionRecords
from services.estimate.policy import rail_move_time
from services.infer.runtime import load_predictor
from shared.config import TRIGGER_MODES, RigConfig
from shared.sampleset import SampleSet, load_sampleset

# The paper's results table (docs/paper.md, "Its results"): ball location (mm), TTC (ms),
# impact location (mm), collision time (ms), per input representation.
PAPER_RESULTS = {
    "behi": ("7.809 +- 4.208", "8.990 +- 7.310", "19.000 +- 14.878", "7.950 +- 6.920"),
    "volume": ("18.340 +- 5.523", "39.380 +- 12.453", "21.600 +- 14.34", "39.380 +- 10.654"),
    "frames": ("32.639 +- 17.311", "57.047 +- 22.242", "94.099 +- 49.154", "56.792 +- 14.849"),
}
# The same table's rows with background motion in the scene.
PAPER_RESULTS_BACKGROUND = {
    "behi": ("20.554 +- 10.010", "14.437 +- 12.709", "59.586 +- 53.165", "12.292 +- 11.371"),
    "volume": ("19.296 +- 8.441", "36.214 +- 12.478", "74.754 +- 49.308", "36.214 +- 10.102"),
}
# The BEHI impact location (mm) below that table: with the uncertainty weights (the table's
# own figure) and without; per trigger mode, the hardware pulse or the network's TTC.
PAPER_WEIGHTED_BEHI = PAPER_RESULTS["behi"][2]
PAPER_UNWEIGHTED_BEHI = "30.078 +- 31.378"
PAPER_TRIGGER = {"hardware": PAPER_WEIGHTED_BEHI, "network_ttc": "22.755 +- 21.728"}
HEADER = "| model | ball location (mm) | TTC (ms) | impact location (mm) | collision time (ms) |"


def eval_report(
    base: RigConfig,
    pairs: list[tuple[Path, Path]],
    *,
    out: Path,
    compare: list[str],
    negatives: Path | None,
    threads: int,
) -> str:
    """The markdown report of each (checkpoint or .onnx, held-out sample set) in `pairs`.

    out: the report's path; the plots are written beside it (`<stem>-<n>-<repr>-*.png`).
    compare: `NAME=SAMPLES.npz` sets each model is also judged on (evcatcher/generalise.py).
    negatives: negative windows whose rail moves are counted per kind and mode, or None.
    """
    # The deadline of the live confidence mode: actuate's own table, as estimate fetches it.
    move_s = rail_move_time(PositionRecords(base.rail).table())
    lines = [
        "# Evaluation",
        "",
        "Deadline for per-frame metrics: 160 ms after the trigger. Errors are mean +- std.",
        f"Estimator (`[estimate]`): motion_model = {base.estimate.motion_model!r} (the motion-model"
        f" table shows both), impact_window = {base.estimate.impact_window} (0: every prediction,"
        f" the paper), margin_s = {base.estimate.margin_s}.",
        "",
    ]
    main_rows = [HEADER, "|---|---|---|---|---|"]
    ablation: list[str] = []
    motion_rows: list[str] = []
    budget_rows: list[str] = []
    flight_rows: list[str] = []
    trigger_rows: list[str] = []
    images: list[str] = []
    floors_done: set[tuple[bytes, bytes, bytes]] = set()  # shots whose label rows are written
    uncertainty = UncertaintyReport(base, negatives_path=negatives, rail_move_s=move_s)
    gap = GapReport(compare)
    for model_path, samples_path in pairs:
        # A set joined with negatives: the paper's tables are on its flights.
        samples = load_sampleset(samples_path).flights()
        predictor = load_predictor(
            model_path, "onnx" if model_path.suffix == ".onnx" else "torch", threads
        )
        predictions = predict_all(predictor, samples)
        name = f"{samples.representation} ({Path(model_path).name})"
        uncertainty.add(name, samples, predictions, predictor)
        gap.add(base, predictor, samples, predictions, name=name, move_s=move_s)
        per_mode = _per_mode(base, samples, predictions, move_s=move_s)
        hw = per_mode[("hardware", True)]
        main_rows.append(f"| {name}, ours | " + " | ".join(hw.row()) + " |")
        key = "behi" if samples.representation.startswith("behi") else samples.representation
        background = samples.meta.get("scene") == "background_motion"
        paper = PAPER_RESULTS_BACKGROUND if background else PAPER_RESULTS
        if background:
            name = f"{name}, background motion"
        if key in paper:
            label = f"{key}, background motion" if background else key
            main_rows.append(f"| {label}, paper | " + " | ".join(paper[key]) + " |")
        # The paper's ablation and trigger figures are of BEHIs without background motion.
        paper_behi = key == "behi" and not background
        unweighted = per_mode[("hardware", False)]
        ablation.append(
            f"| {name} | {hw.row()[2]} | {unweighted.row()[2]} | "
            + (f"{PAPER_WEIGHTED_BEHI} | {PAPER_UNWEIGHTED_BEHI} |" if paper_behi else "- | - |")
        )
        motion_rows += _motion_rows(base, samples, predictions, name=name, move_s=move_s)
        motion_rows += _floor_rows(base, samples, samples_path, floors_done, move_s=move_s)
        budget_rows += _budget_rows(base, samples, predictions, per_mode, name=name, move_s=move_s)
        flight_rows += _flight_rows(samples, predictions, name=name)
        trigger_rows += _trigger_rows(samples, per_mode, name=name, paper_behi=paper_behi)
        images += _plots(
            out, f"{len(images) // 2 + 1}-{samples.representation}", samples, predictions, hw
        )
    lines += [
        "## Perception (hardware trigger, 12 BEHIs)",
        "",
        *main_rows,
        "",
        "## Uncertainty ablation (impact location, mm)",
        "",
        "| model | weighted | equal weights | paper weighted | paper equal weights |",
        "|---|---|---|---|---|",
        *ablation,
        "",
    ]
    lines += [
        "## Motion model (impact location, mm): the paper's line in time, on the drag clock,"
        " or the drag clock's sideways curve",
        "",
        "Rows `true x and TTC` feed the labels of each set of shots through the same estimator"
        " (one sigma for all): what the motion model and the trigger cost with perfect"
        " perception (a model's own bias can push it either way).",
        "",
        '| model | mode | line (`estimate.motion_model = "line"`) | drag (ours) | curve (ours) |',
        "|---|---|---|---|---|",
        *motion_rows,
        "",
        "## Where the impact error comes from (impact location, mm)",
        "",
        f"The configured motion model ({base.estimate.motion_model!r}); each column swaps the"
        " network's x or TTC for the labels' (the network's sigmas kept): a column close to the"
        " first says that part costs little, one close to the last says it is the error.",
        "",
        "| model | mode | network's x and TTC | true TTC (network's x) | true x (network's TTC)"
        " | true x and TTC |",
        "|---|---|---|---|---|---|",
        *budget_rows,
        "",
        "## Through the flight (per input, by time after the trigger)",
        "",
        "The per-frame errors above stop at 160 ms; the commits of the deadline modes come"
        " later. x scale: the slope of the x error against the true x, in percent (+: the"
        " ball read further from the centre than it is). Where the camera looks along the"
        " flight, x comes from the ball's image offset times its range, so a scale off zero is"
        " the range misread.",
        "",
        "| model | after the trigger (ms) | inputs | ball x (mm) | x scale | TTC (ms) | TTC bias"
        " (ms, signed) | median sigma x (mm) |",
        "|---|---|---|---|---|---|---|---|",
        *flight_rows,
        "",
        "## Trigger modes",
        "",
        "| model | mode | impact location (mm) | collision time (ms) | commit after trigger (ms, median) | shots committed | impact error <= 100 mm | within 1 / 2 of the estimate's std: x; time | paper impact (mm) |",
        "|---|---|---|---|---|---|---|---|---|",
        *trigger_rows,
        "",
        "Plots: " + ", ".join(f"![]({image})" for image in images),
        "",
        *gap.table([samples_path for _, samples_path in pairs]),
        *uncertainty.lines(),  # coverage, and refusal with --negatives
    ]
    return "\n".join(lines)


def _trigger_rows(
    samples: SampleSet,
    per_mode: dict[tuple[str, bool], Metrics],
    *,
    name: str,
    paper_behi: bool,
) -> list[str]:
    """One row per trigger mode (weighted): its errors, when it commits and how often."""
    rows = []
    for mode in TRIGGER_MODES:
        metrics = per_mode[(mode, True)]
        commit = f"{np.median(metrics.commit_ms):.0f}" if metrics.commit_ms.size else "-"
        committed = f"{metrics.impact_mm.size}/{samples.impact_x_m.shape[0]}"
        within = f"{np.mean(metrics.impact_mm <= 100):.0%}" if metrics.impact_mm.size else "-"
        rows.append(
            f"| {name} | {mode} | {metrics.row()[2]} | {metrics.row()[3]} | {commit} | {committed} | {within} | "
            + f"{metrics.std_coverage()} | "
            + (PAPER_TRIGGER.get(mode, "-") if paper_behi else "-")
            + " |"
        )
    return rows


def _plots(
    out: Path, name: str, samples: SampleSet, predictions: Predictions, metrics: Metrics
) -> list[str]:
    """Write the predictions and error plots beside `out`; their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    written = []
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6), sharey=False)
    for ax, shot in zip(axes, range(min(4, samples.impact_x_m.shape[0])), strict=False):
        index = np.flatnonzero(samples.shot == shot)
        t_ms = samples.t_s[index] * 1e3
        ax.plot(t_ms, samples.x_m[index] * 1e3, "k-", lw=1, label="true x")
        for t, x, s in zip(
            t_ms, predictions.x_m[index] * 1e3, predictions.sigma_m[index] * 1e3, strict=True
        ):
            ax.add_patch(Circle((t, x), s, color="tab:green", alpha=0.25))
        ax.plot(
            t_ms, predictions.x_m[index] * 1e3, "o", ms=3, color="tab:green", label="predicted x"
        )
        outcome = metrics.outcomes[shot]
        ax.plot(
            [samples.impact_t_s[shot] * 1e3],
            [samples.impact_x_m[shot] * 1e3],
            "rx",
            ms=9,
            label="true impact",
        )
        if np.isfinite(outcome.x_impact_m):
            ax.plot(
                [outcome.t_impact_s * 1e3],
                [outcome.x_impact_m * 1e3],
                "b+",
                ms=11,
                label="estimate",
            )
            ax.axvline(outcome.commit_s * 1e3, color="tab:blue", lw=0.8, ls="--", label="commit")
        ax.set_title(f"shot {shot}, {samples.speed_mps[shot]:.1f} m/s")
        ax.set_xlabel("time since trigger (ms)")
    axes[0].set_ylabel("x (mm)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path = out.with_name(f"{out.stem}-{name}-predictions.png")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path.name)

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for ax, values, label in zip(
        axes,
        (metrics.ball_mm, metrics.ttc_ms, metrics.impact_mm),
        ("ball location error (mm)", "TTC error (ms)", "impact location error (mm)"),
        strict=True,
    ):
        ax.hist(values, bins=30, color="tab:gray")
        ax.set_xlabel(label)
    fig.tight_layout()
    path = out.with_name(f"{out.stem}-{name}-errors.png")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path.name)
    return written


def _motion_rows(
    base: RigConfig,
    samples: SampleSet,
    predictions: Predictions,
    *,
    name: str,
    move_s: Callable[[float], float],
) -> list[str]:
    """One row per trigger mode: the impact error with the paper's line, the drag clock and
    the drag clock's sideways curve."""
    rows = []
    for mode in TRIGGER_MODES:
        cells = []
        for model in ("line", "drag", "curve"):
            settings = base.estimate.model_copy(update={"mode": mode, "motion_model": model})
            config = base.model_copy(update={"estimate": settings})
            errors = evaluate(config, samples, predictions, rail_move_s=move_s).impact_mm
            cells.append(
                "-"
                if errors.size == 0
                else f"{errors.mean():.1f} +- {errors.std():.1f} (median {np.median(errors):.0f}, "
                f"<= 100 mm {np.mean(errors <= 100):.0%}, {errors.size} shots)"
            )
        rows.append(f"| {name} | {mode} | " + " | ".join(cells) + " |")
    return rows


def _budget_rows(
    base: RigConfig,
    samples: SampleSet,
    predictions: Predictions,
    per_mode: dict[tuple[str, bool], Metrics],
    *,
    name: str,
    move_s: Callable[[float], float],
) -> list[str]:
    """One row per trigger mode: the impact error with the network's predictions (`per_mode`'s,
    at the configured weighting), then with its TTC, its x or both swapped for the labels'."""
    labels = label_predictions(samples)
    swapped = (
        dataclasses.replace(predictions, ttc_s=labels.ttc_s),
        dataclasses.replace(predictions, x_m=labels.x_m),
        dataclasses.replace(predictions, x_m=labels.x_m, ttc_s=labels.ttc_s),
    )
    rows = []
    for mode in TRIGGER_MODES:
        config = base.model_copy(
            update={"estimate": base.estimate.model_copy(update={"mode": mode})}
        )
        errors = [per_mode[(mode, base.estimate.weighted)].impact_mm] + [
            evaluate(config, samples, variant, rail_move_s=move_s).impact_mm for variant in swapped
        ]
        cells = ["-" if e.size == 0 else f"{e.mean():.1f} ({e.size})" for e in errors]
        rows.append(f"| {name} | {mode} | " + " | ".join(cells) + " |")
    return rows


# The bins of the through-the-flight table (s after the trigger; the last one is open).
FLIGHT_BINS_S = (0.0, 0.100, 0.160, 0.220, 0.280, 0.340)


def _flight_rows(samples: SampleSet, predictions: Predictions, *, name: str) -> list[str]:
    """Per bin of `FLIGHT_BINS_S`: the inputs' mean |x| and |TTC| errors, the x scale, the
    signed TTC bias and the median x sigma."""
    x_err = predictions.x_m - samples.x_m
    ttc_err = predictions.ttc_s - samples.ttc_s
    rows = []
    for low, high in zip(FLIGHT_BINS_S, (*FLIGHT_BINS_S[1:], np.inf), strict=True):
        inside = (samples.t_s >= low) & (samples.t_s < high)
        if not inside.any():
            continue
        span = f"{low * 1e3:.0f}-{high * 1e3:.0f}" if np.isfinite(high) else f">= {low * 1e3:.0f}"
        x_true = samples.x_m[inside]
        # The slope of the error against x (least squares with an intercept); none where every
        # input of the bin has one x.
        spread = float(np.var(x_true))
        scale = (
            f"{np.cov(x_true, x_err[inside], bias=True)[0, 1] / spread * 100:+.1f} %"
            if spread > 0
            else "-"
        )
        rows.append(
            f"| {name} | {span} | {int(inside.sum())} | {np.abs(x_err[inside]).mean() * 1e3:.1f}"
            f" | {scale} | {np.abs(ttc_err[inside]).mean() * 1e3:.1f}"
            f" | {ttc_err[inside].mean() * 1e3:+.1f} | {np.median(predictions.sigma_m[inside]) * 1e3:.1f} |"
        )
    return rows


def _floor_rows(
    base: RigConfig,
    samples: SampleSet,
    path: Path,
    done: set[tuple[bytes, bytes, bytes]],
    *,
    move_s: Callable[[float], float],
) -> list[str]:
    """The motion-model rows of the labels themselves, once per set of shots (`done`)."""
    shots = (samples.impact_x_m.tobytes(), samples.impact_t_s.tobytes(), samples.t_s.tobytes())
    if shots in done:
        return []
    done.add(shots)
    return _motion_rows(
        base,
        samples,
        label_predictions(samples),
        name=f"true x and TTC ({path.name})",
        move_s=move_s,
    )


def _per_mode(
    base: RigConfig,
    samples: SampleSet,
    predictions: Predictions,
    *,
    move_s: Callable[[float], float],
) -> dict[tuple[str, bool], Metrics]:
    """The metrics of every trigger mode, with the uncertainty weights and without."""
    per_mode: dict[tuple[str, bool], Metrics] = {}
    for mode in TRIGGER_MODES:
        for weighted in (True, False):
            settings = base.estimate.model_copy(update={"mode": mode, "weighted": weighted})
            config = base.model_copy(update={"estimate": settings})
            per_mode[(mode, weighted)] = evaluate(config, samples, predictions, rail_move_s=move_s)
    return per_mode
