"""Whether the launcher's known x, a fixed point of the flight at the launch (w = 0), makes
the impact estimate better: per sample set and trigger mode, each shot through `eval`'s
replay with the motion model as it ships and with the launcher's x added to its fit as one
more point of the given stds, mean impact error (committed shots).

    .venv/bin/python experiments/generalise/launcher_anchor.py [--model models/behi.pt] \
        [--motion-model drag|curve] [--stds 0.001 0.002 0.005] [--true-x] \
        --samples runs/model/test.npz ...
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from evcatcher.evaluate import evaluate, predict_all
from services.actuate.records import PositionRecords
from services.estimate import wls
from services.estimate.curve import CurveImpactEstimator
from services.estimate.policy import rail_move_time
from services.infer.runtime import load_predictor
from shared.config import TRIGGER_MODES, load_config
from shared.sampleset import load_sampleset

# The anchor the patched estimate adds: the launcher's x (m) and its std (m; None: off).
ANCHOR: dict[str, float | None] = {"x_m": 0.0, "std_m": None}
_SHIPPED = wls.DragImpactEstimator.estimate
_SHIPPED_CURVE = CurveImpactEstimator.estimate


def _anchored(self: wls.DragImpactEstimator) -> wls.ImpactEstimate:
    """The shipped estimate, its x read from the line refitted with the launcher's point.

    Refitted here rather than by adding a row: the drag estimator's refit takes its impact
    time from its rows' t + ttc, which the point would move."""
    estimate = _SHIPPED(self)
    std = ANCHOR["std_m"]
    if std is None:
        return estimate
    impact_s = estimate.t_impact_s
    w = [self._warp.at(t, impact_s) for t, *_ in self._rows] + [0.0]
    x = [row[1] for row in self._rows] + [ANCHOR["x_m"]]
    sigma = np.array([row[2] for row in self._rows] + [std])
    design = np.stack([np.ones(len(w)), np.asarray(w)], axis=1) / sigma[:, None]
    b0, b1 = np.linalg.lstsq(design, np.asarray(x) / sigma, rcond=None)[0]
    return dataclasses.replace(
        estimate, x_impact_m=float(b0 + b1 * impact_s), b0_m=float(b0), b1_mps=float(b1)
    )


def _anchored_curve(self: CurveImpactEstimator) -> wls.ImpactEstimate:
    """The curve fitted with the launcher's point as one more row at t = 0 (the impact time
    is the line's own, which the rows do not set)."""
    std = ANCHOR["std_m"]
    if std is None:
        return _SHIPPED_CURVE(self)
    assert ANCHOR["x_m"] is not None
    self._rows.append((0.0, ANCHOR["x_m"], std, 0.0, None))
    try:
        return _SHIPPED_CURVE(self)
    finally:
        self._rows.pop()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("models/behi.pt"))
    parser.add_argument("--stds", type=float, nargs="+", default=[0.001, 0.002, 0.005])
    parser.add_argument("--motion-model", default="drag", choices=("drag", "curve"))
    parser.add_argument("--true-x", action="store_true", help="the labels' x, the model's TTC")
    parser.add_argument("--samples", type=Path, action="append", required=True)
    args = parser.parse_args()
    base = load_config()
    ANCHOR["x_m"] = base.launcher.position_m[0]
    wls.DragImpactEstimator.estimate = _anchored  # type: ignore[method-assign]
    CurveImpactEstimator.estimate = _anchored_curve  # type: ignore[method-assign]
    move_s = rail_move_time(PositionRecords(base.rail).table())
    predictor = load_predictor(args.model, "torch", 2)
    for path in args.samples:
        samples = load_sampleset(path).flights()
        predictions = predict_all(predictor, samples)
        if args.true_x:
            predictions = dataclasses.replace(predictions, x_m=samples.x_m.astype(np.float64))
        for mode in TRIGGER_MODES:
            cells = []
            for std in [None, *args.stds]:
                ANCHOR["std_m"] = std
                settings = base.estimate.model_copy(
                    update={"mode": mode, "motion_model": args.motion_model}
                )
                config = base.model_copy(update={"estimate": settings})
                impact = evaluate(config, samples, predictions, rail_move_s=move_s).impact_mm
                name = "as shipped" if std is None else f"anchor {std * 1e3:g} mm"
                cells.append(f"{name} {impact.mean():.1f} mm ({impact.size})")
            print(f"{path.name} {mode}: " + ", ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
