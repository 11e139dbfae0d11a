"""Whether averaging several models' predictions moves the impact error: each model alone and
their average (x and TTC the mean, each sigma the root of the mean variance plus the models'
spread, presence the mean), judged by `evcatcher eval`'s replay on each sample set.

    .venv/bin/python experiments/generalise/ensemble.py MODEL.pt [MODEL.pt ...] --samples SET.npz ...

Prints per set and model: deadline + drag, hardware + drag and hardware + line impact error
(mm, shots committed), ball x per BEHI before 160 ms (mm) and the TTC bias at 100-160 ms (ms).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from evcatcher.evaluate import DEADLINE_S, Predictions, evaluate, predict_all
from services.actuate.records import PositionRecords
from services.estimate.policy import rail_move_time
from services.infer.runtime import load_predictor
from shared.config import RigConfig, load_config
from shared.sampleset import SampleSet, load_sampleset

JUDGED = (("deadline", "drag"), ("hardware", "drag"), ("hardware", "line"))


def average(predictions: list[Predictions]) -> Predictions:
    """The models' mean, with sigmas that hold both their own spread and the models'."""
    x = np.stack([p.x_m for p in predictions])
    ttc = np.stack([p.ttc_s for p in predictions])
    sigma = np.sqrt(np.mean(np.stack([p.sigma_m for p in predictions]) ** 2, 0) + x.var(0))
    sigmas_ttc = [p.sigma_ttc_s for p in predictions]
    sigma_ttc = None
    if all(s is not None for s in sigmas_ttc):
        sigma_ttc = np.sqrt(np.mean(np.stack(sigmas_ttc) ** 2, 0) + ttc.var(0))  # type: ignore[arg-type]
    presences = [p.presence for p in predictions]
    presence = np.mean(np.stack(presences), 0) if all(p is not None for p in presences) else None  # type: ignore[arg-type]
    return Predictions(x.mean(0), sigma, ttc.mean(0), sigma_ttc, presence)


def judge(base: RigConfig, samples: SampleSet, predictions: Predictions) -> str:
    move_s = rail_move_time(PositionRecords(base.rail).table())
    cells = []
    for mode, motion in JUDGED:
        settings = base.estimate.model_copy(update={"mode": mode, "motion_model": motion})
        config = base.model_copy(update={"estimate": settings})
        impact = evaluate(config, samples, predictions, rail_move_s=move_s).impact_mm
        cells.append(f"{mode} + {motion} {impact.mean():.1f} mm ({impact.size})")
    early = samples.t_s <= DEADLINE_S
    late = early & (samples.t_s >= 0.100)
    x_mm = np.abs(predictions.x_m[early] - samples.x_m[early]).mean() * 1e3
    bias_ms = np.mean(predictions.ttc_s[late] - samples.ttc_s[late]) * 1e3
    return ", ".join(cells) + f", x {x_mm:.1f} mm, TTC bias {bias_ms:+.1f} ms"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+", type=Path)
    parser.add_argument("--samples", type=Path, action="append", required=True)
    args = parser.parse_args()
    base = load_config()
    for path in args.samples:
        samples = load_sampleset(path).flights()
        predictions = [
            predict_all(load_predictor(model, "torch", 2), samples) for model in args.models
        ]
        for model, p in zip(args.models, predictions, strict=True):
            print(f"{path.name} {model}: {judge(base, samples, p)}")
        print(
            f"{path.name} average of {len(args.models)}: {judge(base, samples, average(predictions))}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
