"""How much of a sample set's impact error is its TTC bias, and how much the launcher's speed
range would take back: per set and trigger mode, each shot through `eval`'s replay (drag
clock) with the model's predictions as they are, with the set's mean TTC bias at 100-160 ms
removed (an oracle: it reads the labels), and with every prediction's impact time t + ttc
clipped to the flight times of the given launch speeds (the drag clock's T = (e^(kY) - 1) /
(k v)), widened by each margin. Mean impact error over the committed shots.

    .venv/bin/python experiments/generalise/speed_prior.py [--model models/behi.pt] \
        [--margins 0 0.05 0.1] runs/model/test-fast.npz:13:20 runs/model/test.npz:7:13 ...
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from evcatcher.evaluate import DEADLINE_S, Predictions, evaluate, predict_all
from services.actuate.records import PositionRecords
from services.estimate.policy import rail_move_time
from services.estimate.wls import DragWarp
from services.infer.runtime import load_predictor
from shared.config import TRIGGER_MODES, load_config
from shared.sampleset import SampleSet, load_sampleset


def flight_time_s(warp: DragWarp, speed_mps: float) -> float:
    """The drag clock's impact time of a launch at speed_mps: (e^(kY) - 1) / (k v)."""
    k = warp.drag_per_m
    return (
        math.expm1(k * warp.distance_m) / (k * speed_mps) if k > 0 else warp.distance_m / speed_mps
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("models/behi.pt"))
    parser.add_argument("--margins", type=float, nargs="+", default=[0.0, 0.05, 0.1])
    parser.add_argument("sets", nargs="+", help="SAMPLES.npz:MIN_MPS:MAX_MPS")
    args = parser.parse_args()
    base = load_config()
    move_s = rail_move_time(PositionRecords(base.rail).table())
    warp = DragWarp.of(base.ball, base.launcher)
    predictor = load_predictor(args.model, "torch", 2)
    for spec in args.sets:
        path, low, high = spec.rsplit(":", 2)
        samples = load_sampleset(Path(path)).flights()
        predictions = predict_all(predictor, samples)
        window = (samples.t_s >= 0.100) & (samples.t_s <= DEADLINE_S)
        bias_s = float(np.mean((predictions.ttc_s - samples.ttc_s)[window]))
        variants = {
            "as is": predictions,
            "bias removed": dataclasses.replace(predictions, ttc_s=predictions.ttc_s - bias_s),
        }
        impact_s = samples.t_s + predictions.ttc_s
        for margin in args.margins:
            earliest = flight_time_s(warp, float(high)) / (1 + margin)
            latest = flight_time_s(warp, float(low)) * (1 + margin)
            clipped = np.clip(impact_s, earliest, latest) - samples.t_s
            variants[f"clipped, margin {margin:g}"] = dataclasses.replace(
                predictions, ttc_s=clipped
            )
        print(
            f"{Path(path).name}: TTC bias at 100-160 ms {bias_s * 1e3:+.1f} ms; true impact"
            f" times {samples.impact_t_s.min():.3f}-{samples.impact_t_s.max():.3f} s, {low}-{high} m/s"
            f" gives {flight_time_s(warp, float(high)):.3f}-{flight_time_s(warp, float(low)):.3f}"
        )
        for name, variant in variants.items():
            print(f"  {name}: {_errors(base, samples, variant, move_s)}", flush=True)
    return 0


def _errors(base, samples: SampleSet, predictions: Predictions, move_s) -> str:  # type: ignore[no-untyped-def]
    cells = []
    for mode in TRIGGER_MODES:
        settings = base.estimate.model_copy(update={"mode": mode, "motion_model": "drag"})
        config = base.model_copy(update={"estimate": settings})
        impact = evaluate(config, samples, predictions, rail_move_s=move_s).impact_mm
        cells.append(f"{mode} {impact.mean():.1f} mm ({impact.size})")
    return ", ".join(cells)


if __name__ == "__main__":
    sys.exit(main())
