"""How far auto-labels get when the launch speed and spin are known: an upper bound for
labelling shots in groups of one launcher setting (shots of one setting share their speed
and spin to the launcher's repeatability).

Each simulated shot of DATASET is labelled as `evcatcher dataset autolabel` labels it
(services/sensor/dataset/autolabel.py `label_shot`), with two more residuals in every least
squares of its fit: the fitted launch speed against the shot's TRUE speed over
--speed-rel-sigma of it, and the fitted spin (backspin and sidespin together) against the
TRUE spin over --spin-sigma rev/s: an oracle, which no group of real shots gives better.
Prints per shot and the median / p95 impact point error, |x| and |time| against the truth.

    .venv/bin/python experiments/bringup/launch_prior.py DATASET [--shots N] \
        [--speed-rel-sigma 0.02 --spin-sigma 2]      (0: no prior, autolabel as it ships)

The priors go through the fit's numpy / scipy path (`flightkernels.solve` left out), which
fits as the compiled one does.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from services.sensor.dataset import autolabel, flightfit, flightkernels
from services.sensor.dataset.format import open_dataset
from services.sensor.sim.camera import Camera

# The prior of the shot being labelled: speed (m/s), its relative sigma, spin (rev/s), sigma.
_PRIOR: dict[str, float] = {}
_residuals = flightfit.residuals


def _with_prior(*args: Any, **kwargs: Any) -> Any:
    """flightfit.residuals with the prior's two rows appended."""
    r = _residuals(*args, **kwargs)
    if not _PRIOR:
        return r
    rows = args[3]
    speed = np.linalg.norm(rows[:, 0:3], axis=1)
    spin = np.hypot(rows[:, 3], rows[:, 4])
    speed_row = (speed - _PRIOR["speed"]) / (_PRIOR["speed_rel_sigma"] * _PRIOR["speed"])
    spin_row = (spin - _PRIOR["spin"]) / _PRIOR["spin_sigma"]
    return np.concatenate([r, speed_row[:, None], spin_row[:, None]], axis=1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--shots", type=int, default=None, help="the first N (default all)")
    parser.add_argument("--speed-rel-sigma", type=float, default=0.02)
    parser.add_argument("--spin-sigma", type=float, default=2.0)
    args = parser.parse_args()
    flightfit.residuals = _with_prior
    flightkernels.solve = None
    dataset = open_dataset(args.dataset)
    camera = Camera.from_dict(dataset.camera)
    errors, refused = [], 0
    for i, record in enumerate(dataset):
        if args.shots is not None and i >= args.shots:
            break
        truth = record.truth
        if truth is None:
            print(f"shot {i}: no truth (not simulated)")
            continue
        _PRIOR.clear()
        if args.speed_rel_sigma > 0 and args.spin_sigma > 0:
            _PRIOR.update(
                speed=truth.speed_mps,
                speed_rel_sigma=args.speed_rel_sigma,
                spin=truth.spin_rps,
                spin_sigma=args.spin_sigma,
            )
        try:
            label = autolabel.label_shot(
                record, rig=dataset.rig, camera=camera, seed=dataset.seed or 0
            )
        except autolabel.AutolabelError as error:
            refused += 1
            print(f"shot {i}: refused, {error}")
            continue
        fit = label.fit
        dx, dz = 1e3 * (fit.impact_m[[0, 2]] - truth.impact_m[[0, 2]])
        dt = 1e-3 * (label.t_launch_us - truth.impact_t_us) + 1e3 * fit.impact_t_s
        errors.append((float(np.hypot(dx, dz)), abs(float(dx)), abs(float(dt))))
        print(
            f"shot {i}: speed {truth.speed_mps:.2f} -> {np.linalg.norm(fit.params[:3]):.2f} m/s, "
            f"spin {truth.spin_rps:.1f} -> {np.hypot(*fit.params[3:5]):.1f} rev/s, "
            f"impact point {errors[-1][0]:.1f} mm (x {dx:+.1f}, z {dz:+.1f}), time {dt:+.1f} ms"
        )
    if not errors:
        print("no shot labelled")
        return 1
    e = np.array(errors)
    print(
        f"{len(e)} labelled, {refused} refused: impact point median {np.median(e[:, 0]):.1f} / "
        f"p95 {np.percentile(e[:, 0], 95):.1f} mm, |x| {np.median(e[:, 1]):.1f} / "
        f"{np.percentile(e[:, 1], 95):.1f} mm, |time| {np.median(e[:, 2]):.1f} / "
        f"{np.percentile(e[:, 2], 95):.1f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
