"""Whether the impact time from the latest K predictions (`estimate.impact_window = K`) beats
the mean over all of them (0, the default) for a model: per sample set and trigger mode, each
shot through `eval`'s replay both ways, the mean impact error and the mean per-shot change
with its standard error.

    .venv/bin/python experiments/generalise/impact_window.py [--model models/behi.pt] \
        [--window 5] [--motion-model drag] --samples runs/model/val.npz ...
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from evcatcher.evaluate import predict_all, run_policy
from services.actuate.records import PositionRecords
from services.estimate.policy import rail_move_time
from services.infer.runtime import load_predictor
from shared.config import TRIGGER_MODES, load_config
from shared.sampleset import load_sampleset


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("models/behi.pt"))
    parser.add_argument("--window", type=int, default=5)
    parser.add_argument("--motion-model", default="drag", choices=("line", "drag", "curve"))
    parser.add_argument("--samples", type=Path, action="append", required=True)
    args = parser.parse_args()
    base = load_config()
    move_s = rail_move_time(PositionRecords(base.rail).table())
    predictor = load_predictor(args.model, "torch", 2)
    for path in args.samples:
        samples = load_sampleset(path).flights()
        predictions = predict_all(predictor, samples)
        for mode in TRIGGER_MODES:
            errors = []
            for window in (0, args.window):
                settings = base.estimate.model_copy(
                    update={
                        "mode": mode,
                        "motion_model": args.motion_model,
                        "impact_window": window,
                    }
                )
                config = base.model_copy(update={"estimate": settings})
                outcomes = run_policy(config, samples, predictions, rail_move_s=move_s)
                x = np.array([o.x_impact_m for o in outcomes])
                errors.append(np.abs(x - samples.impact_x_m) * 1e3)
            change = errors[1] - errors[0]
            both = np.isfinite(change)
            print(
                f"{path.name} {mode}: {np.nanmean(errors[0]):.1f} -> {np.nanmean(errors[1]):.1f} mm"
                f" at K = {args.window}, per shot {change[both].mean():+.2f} +-"
                f" {change[both].std() / np.sqrt(both.sum()):.2f} mm ({both.sum()} committed both ways)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
