"""`evcatcher train` with one more augmentation of the binary inputs, after the recipe's
thickness one (services/infer/train.py `vary_thickness`), to see whether the TTC stops moving
with the sensor when the network cannot read the ball's blob as it does now
(experiments/generalise/blob_cues.py):

- recent: SHARE of the inputs with the recent channel alone (the second of a two-channel
  BEHI) drawn a pixel thicker (dilated 3x3, the BEHI lit there too) or thinner (each edge
  pixel dropped with probability 1/2), half each way;
- density: SHARE of the inputs with each lit pixel dropped with probability p ~ U(0, 0.5) (one
  draw per pixel for both channels), or both channels closed 3x3 (their holes filled), half
  each way.

    .venv/bin/python experiments/generalise/augment.py recent|density SHARE TRAIN_ARGS...

Draws from torch's global RNG, as the recipe's augmentation does.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import services.infer.train as training
from evcatcher.cli import main as cli_main

_RECIPE = training.vary_thickness
_MAX_DROP = 0.5


def _split(n: int, share: float) -> tuple[torch.Tensor, torch.Tensor]:
    draw = torch.rand(n)
    return draw < share / 2, (draw >= share / 2) & (draw < share)


def vary_recent(inputs: torch.Tensor, share: float) -> torch.Tensor:
    """The recent channel alone a pixel thicker or thinner (module docstring)."""
    grow, thin = _split(int(inputs.shape[0]), share)
    out = inputs.clone()
    if bool(grow.any()):
        grown = torch.nn.functional.max_pool2d(inputs[grow, 1:2], 3, stride=1, padding=1)
        out[grow, 1:2] = grown
        out[grow, 0:1] = torch.maximum(inputs[grow, 0:1], grown)
    if bool(thin.any()):
        out[thin, 1:2] = training.drop_edge_pixels(inputs[thin, 1:2])
    return out


def vary_density(inputs: torch.Tensor, share: float) -> torch.Tensor:
    """Lit pixels dropped at a drawn rate, or holes filled (module docstring)."""
    drop, fill = _split(int(inputs.shape[0]), share)
    out = inputs.clone()
    if bool(drop.any()):
        k = int(drop.sum())
        rate = torch.rand(k) * _MAX_DROP
        keep = torch.rand((k, 1, *inputs.shape[2:])) >= rate[:, None, None, None]
        out[drop] = inputs[drop] * keep.to(inputs.dtype)
    if bool(fill.any()):
        x = inputs[fill]
        closed = -torch.nn.functional.max_pool2d(
            -torch.nn.functional.max_pool2d(x, 3, stride=1, padding=1), 3, stride=1, padding=1
        )
        closed = torch.maximum(closed, x)
        closed[:, 1:2] = torch.minimum(closed[:, 1:2], closed[:, 0:1])
        out[fill] = closed
    return out


def main() -> int:
    if len(sys.argv) < 3 or sys.argv[1] not in ("recent", "density"):
        print(__doc__, file=sys.stderr)
        return 2
    extra = vary_recent if sys.argv[1] == "recent" else vary_density
    share = float(sys.argv[2])

    def augmented(inputs: torch.Tensor, thickness: float) -> torch.Tensor:
        return extra(_RECIPE(inputs, thickness), share)

    training.vary_thickness = augmented  # type: ignore[assignment]
    return cli_main(["train", *sys.argv[3:]])


if __name__ == "__main__":
    sys.exit(main())
