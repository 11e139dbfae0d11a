"""What in a BEHI moves the network's TTC: the TTC bias at 100-160 ms after the trigger (eval's
window) when the inputs are changed one way at a time (the recent channel alone, the BEHI
alone, or both, dilated 3x3 or thinned: each edge pixel dropped with probability 1/2), and
how the range ends' inputs differ from the nominal sensor's on the same flights (the ball's
blob in the recent channel: its area, and where the pixels only one of them has lie from the
blob's centre, in blob radii).

    .venv/bin/python experiments/generalise/blob_cues.py [--model models/behi.pt] \
        [--nominal runs/model/test.npz] SET.npz ...

The range-end sets of experiments/sensor_ranges/extremes.sh share the nominal test set's
flights (seed 3000), so each input has its nominal twin.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from evcatcher.evaluate import predict_all
from evcatcher.generalise import BIAS_SPAN_S, ttc_bias_ms
from services.infer.runtime import load_predictor
from shared.sampleset import SampleSet, load_sampleset

# Radii of the rings the differing pixels are counted in (blob radii): inside the blob, its
# rim, the trail near it, the rest of the image.
_RINGS = ((0.0, 1.0), (1.0, 2.0), (2.0, 4.0), (4.0, np.inf))


def _dilated(images: np.ndarray) -> np.ndarray:
    out = torch.nn.functional.max_pool2d(
        torch.from_numpy(images[:, None].astype(np.float32)), 3, 1, 1
    )
    grown: np.ndarray = out[:, 0].numpy().astype(images.dtype)
    return grown


def _thinned(images: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    lit = images > 0
    p = np.pad(lit, ((0, 0), (1, 1), (1, 1)))
    inside = lit & p[:, :-2, 1:-1] & p[:, 2:, 1:-1] & p[:, 1:-1, :-2] & p[:, 1:-1, 2:]
    keep = inside | (rng.random(images.shape) >= 0.5)
    thin: np.ndarray = (images * (lit & keep)).astype(images.dtype)
    return thin


def sensitivity(predictor, samples: SampleSet) -> str:  # type: ignore[no-untyped-def]
    """The TTC bias as it is, and its shift under each change of the inputs."""
    base = ttc_bias_ms(samples, predict_all(predictor, samples))
    cells = [f"bias {base:+.1f} ms"]
    rng = np.random.default_rng(0)
    for name, channels, grow in (
        ("recent dilated", (1,), True),
        ("recent thinned", (1,), False),
        ("BEHI dilated", (0,), True),
        ("BEHI thinned", (0,), False),
        ("both dilated", (0, 1), True),
        ("both thinned", (0, 1), False),
    ):
        x = samples.inputs.copy()
        for c in channels:
            x[:, c] = _dilated(x[:, c]) if grow else _thinned(x[:, c], rng)
        x[:, 1] *= x[:, 0] > 0  # the recent channel stays within the BEHI
        changed = dataclasses.replace(samples, inputs=x)
        cells.append(f"{name} {ttc_bias_ms(changed, predict_all(predictor, changed)) - base:+.1f}")
    return ", ".join(cells)


def _twins(nominal: SampleSet, samples: SampleSet) -> list[tuple[int, int]]:
    """(nominal index, index) of the inputs of both at the same shot and time in eval's window."""
    lo, hi = BIAS_SPAN_S
    at = {
        (int(s), round(float(t), 4)): i
        for i, (s, t) in enumerate(zip(nominal.shot, nominal.t_s, strict=True))
    }
    return [
        (at[key], j)
        for j, key in enumerate(
            (int(s), round(float(t), 4)) for s, t in zip(samples.shot, samples.t_s, strict=True)
        )
        if key in at and lo <= samples.t_s[j] <= hi
    ]


def differences(nominal: SampleSet, samples: SampleSet) -> str:
    """The recent channel's ball blob area, nominal against this set, and per input the pixels
    only this set (+) or only the nominal (-) has, per ring around the nominal blob."""
    pairs = _twins(nominal, samples)
    if not pairs:
        return "no inputs at the nominal set's shots and times"
    plus, minus = np.zeros((2, len(_RINGS))), np.zeros((2, len(_RINGS)))
    areas = []
    rows, cols = np.mgrid[0 : nominal.inputs.shape[2], 0 : nominal.inputs.shape[3]]
    for i, j in pairs:
        recent = nominal.inputs[i, 1] > 0
        labels, n = ndimage.label(recent)
        if n == 0:
            continue
        sizes = ndimage.sum(recent, labels, range(1, n + 1))
        k = int(np.argmax(sizes)) + 1
        cy, cx = ndimage.center_of_mass(labels == k)
        radius = max(float(np.sqrt(sizes[k - 1] / np.pi)), 1.0)
        other, _ = ndimage.label(samples.inputs[j, 1] > 0)
        here = other[round(cy), round(cx)]
        areas.append((sizes[k - 1], float((other == here).sum()) if here else 0.0))
        ring = np.hypot(rows - cy, cols - cx) / radius
        for c in (0, 1):
            a, b = nominal.inputs[i, c] > 0, samples.inputs[j, c] > 0
            for r, (lo, hi) in enumerate(_RINGS):
                inside = (ring >= lo) & (ring < hi)
                plus[c, r] += (b & ~a & inside).sum()
                minus[c, r] += (a & ~b & inside).sum()
    area = np.array(areas).mean(axis=0)
    per = len(pairs)

    def counts(c: int) -> str:
        return " / ".join(
            f"+{p / per:.1f} -{m / per:.1f}" for p, m in zip(plus[c], minus[c], strict=True)
        )

    return (
        f"recent blob {area[1]:.1f} px against {area[0]:.1f} nominal ({area[1] / area[0] - 1:+.0%});"
        f" pixels per input at < 1 / 1-2 / 2-4 / > 4 blob radii: recent {counts(1)}, BEHI {counts(0)}"
        f" ({per} inputs)"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("models/behi.pt"))
    parser.add_argument("--nominal", type=Path, default=Path("runs/model/test.npz"))
    parser.add_argument("sets", nargs="+", type=Path, help="sample sets (.npz)")
    args = parser.parse_args()
    predictor = load_predictor(args.model, "torch", 2)
    nominal = load_sampleset(args.nominal).flights()
    print(f"{args.nominal.stem}: {sensitivity(predictor, nominal)}", flush=True)
    for path in args.sets:
        samples = load_sampleset(path).flights()
        print(f"{path.stem}: {sensitivity(predictor, samples)}", flush=True)
        print(f"  {differences(nominal, samples)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
