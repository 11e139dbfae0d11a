"""How well the drag estimate's own impact-time std says its error: every estimate the
deadline mode's replay makes (`evcatcher eval`'s, evcatcher/evaluate.py) 100-300 ms after
the trigger, its impact time error against the shot's label over its t_std. The std the
sensor's track is fused against (services/estimate/wls.py, `DragImpactEstimator.estimate`).

    .venv/bin/python experiments/generalise/estimate_coverage.py [--model models/behi.pt] \
        runs/model/test.npz runs/emulate/sim40.npz runs/emulate/emu40.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import evcatcher.evaluate as replay
from evcatcher.evaluate import evaluate, predict_all
from services.actuate.records import PositionRecords
from services.estimate import wls
from services.estimate.policy import rail_move_time
from services.infer.runtime import load_predictor
from shared.config import load_config
from shared.sampleset import load_sampleset

_SHIPPED = wls.DragImpactEstimator.estimate
_REPLAY = replay.replay_shot
# (shot, t_s, t_impact_s, t_std_s) of every estimate, and the shot being replayed.
STATE: dict[str, Any] = {"rows": [], "shot": -1, "shots": None}


def _estimate(
    self: wls.DragImpactEstimator, track: wls.TrackFix | None = None
) -> wls.ImpactEstimate:
    estimate = _SHIPPED(self, track)
    STATE["rows"].append((STATE["shot"], self._rows[-1][0], estimate.t_impact_s, estimate.t_std_s))
    return estimate


def _replay_shot(policy, t_s, predictions, rows):  # type: ignore[no-untyped-def]
    STATE["shot"] = int(STATE["shots"][rows[0]]) if len(rows) else -1
    return _REPLAY(policy, t_s, predictions, rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("models/behi.pt"))
    parser.add_argument("samples", type=Path, nargs="+")
    args = parser.parse_args()
    base = load_config()
    move_s = rail_move_time(PositionRecords(base.rail).table())
    predictor = load_predictor(args.model, "torch", 2)
    wls.DragImpactEstimator.estimate = _estimate  # type: ignore[method-assign]
    replay.replay_shot = _replay_shot
    config = base.model_copy(
        update={"estimate": base.estimate.model_copy(update={"mode": "deadline"})}
    )
    for path in args.samples:
        samples = load_sampleset(path).flights()
        STATE["shots"], STATE["rows"] = samples.shot, []
        evaluate(config, samples, predict_all(predictor, samples), rail_move_s=move_s)
        rows = np.array(STATE["rows"], dtype=np.float64).reshape(-1, 4)
        rows = rows[(rows[:, 1] >= 0.1) & (rows[:, 1] <= 0.3)]
        error = rows[:, 2] - samples.impact_t_s[rows[:, 0].astype(int)]
        z = np.abs(error) / rows[:, 3]
        print(
            f"{path}: {len(z)} estimates 100-300 ms after the trigger: impact time within 1 std"
            f" {np.mean(z <= 1):.0%}, within 2 {np.mean(z <= 2):.0%}; |error| median"
            f" {np.median(np.abs(error)) * 1e3:.1f} ms, t_std median {np.median(rows[:, 3]) * 1e3:.1f} ms",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
