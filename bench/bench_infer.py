"""Latency of the prediction network per runtime, variant and input size, and training cost.

For each variant (paper, light) x input size (250 and the light variant's 128 by default)
x runtime (torch eager, onnxruntime) it times `Predictor.predict` (numpy in, numpy out, input
checks included) on one BEHI and on a batch of 12 (the hardware-trigger batch): median and
p90 over --runs runs after --warmup runs. It then times one training step (batch 16,
forward + backward + Adam) per variant and size and turns it into the time of an epoch over
--samples samples. Weights are untrained: latency does not depend on them.

    .venv/bin/python bench/bench_infer.py [--threads 2] [--runs 50] [--sizes 250 128]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Literal

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import timed_ms
from services.infer.checkpoint import Checkpoint, save_checkpoint
from services.infer.export import export_onnx
from services.infer.loss import catcher_loss
from services.infer.model import build_model, count_parameters, make_spec
from services.infer.runtime import load_predictor
from shared.config import ModelSettings, TrainSettings

VARIANTS: tuple[Literal["paper", "light"], ...] = ("paper", "light")
RUNTIMES: tuple[Literal["torch", "onnx"], ...] = ("torch", "onnx")
TRIGGER_BATCH = 12
TRAIN_BATCH = 16
# The default streaming model must answer one BEHI within this on this CPU.
TARGET_MS = 8.0


def _times_ms(call: Callable[[], object], *, runs: int, warmup: int) -> tuple[float, float]:
    """Median and p90 wall time of `call` in milliseconds."""
    samples = timed_ms(call, runs=runs, warmup=warmup)
    return float(np.median(samples)), float(np.percentile(samples, 90))


def _behis(batch: int, size_px: int, seed: int) -> np.ndarray:
    """(batch, 1, S, S) uint8 images with a sparse trail of set bits, like a BEHI."""
    rng = np.random.default_rng(seed)
    images = np.zeros((batch, 1, size_px, size_px), dtype=np.uint8)
    rows = rng.integers(size_px // 4, 3 * size_px // 4, size=(batch, 40))
    cols = rng.integers(size_px // 4, 3 * size_px // 4, size=(batch, 40))
    images[np.arange(batch)[:, None], 0, rows, cols] = 1
    return images


def _model_files(
    folder: Path, variant: Literal["paper", "light"], size_px: int
) -> tuple[Path, Path]:
    spec = make_spec(
        ModelSettings(variant=variant), representation="behi", in_channels=1, input_size_px=size_px
    )
    torch.manual_seed(0)
    model = build_model(spec)
    checkpoint = folder / f"{variant}_{size_px}.pt"
    save_checkpoint(
        checkpoint, Checkpoint(spec=spec, train=TrainSettings(), model_state=model.state_dict())
    )
    return checkpoint, export_onnx(checkpoint, folder / f"{variant}_{size_px}.onnx")


def _train_step_ms(variant: Literal["paper", "light"], size_px: int, *, threads: int) -> float:
    spec = make_spec(
        ModelSettings(variant=variant), representation="behi", in_channels=1, input_size_px=size_px
    )
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build_model(spec).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-4)
    inputs = torch.from_numpy(_behis(TRAIN_BATCH, size_px, seed=1).astype(np.float32))
    x_m, ttc_s = torch.zeros(TRAIN_BATCH), torch.full((TRAIN_BATCH,), 0.2)

    def step() -> None:
        terms = catcher_loss(model(inputs), x_m, ttc_s, x_scale_m=0.4, ttc_scale_s=0.4)
        optimizer.zero_grad(set_to_none=True)
        terms.total.backward()  # type: ignore[no-untyped-call]
        optimizer.step()

    runs = 5 if size_px >= 200 and variant == "paper" else 20
    median, _ = _times_ms(step, runs=runs, warmup=2)
    return median


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--sizes", type=int, nargs="+", default=[250, 128])
    parser.add_argument(
        "--samples", type=int, default=4000, help="training set size for epoch times"
    )
    parser.add_argument(
        "--epochs", type=int, default=30, help="epochs for the training-time estimate"
    )
    args = parser.parse_args()

    print(f"prediction latency, {args.threads} threads, median / p90 over {args.runs} runs (ms)")
    print(
        f"{'variant':8} {'size':>4} {'params':>8} {'runtime':8} {'1 BEHI':>15} {'batch of 12':>17} {'per BEHI in 12':>15}"
    )
    with tempfile.TemporaryDirectory() as folder:
        for variant in VARIANTS:
            for size_px in args.sizes:
                checkpoint, onnx_path = _model_files(Path(folder), variant, size_px)
                params = count_parameters(
                    build_model(
                        make_spec(
                            ModelSettings(variant=variant),
                            representation="behi",
                            in_channels=1,
                            input_size_px=size_px,
                        )
                    )
                )
                for runtime in RUNTIMES:
                    predictor = load_predictor(
                        checkpoint if runtime == "torch" else onnx_path, runtime, args.threads
                    )
                    one, twelve = _behis(1, size_px, seed=2), _behis(TRIGGER_BATCH, size_px, seed=3)
                    m1, p1 = _times_ms(
                        partial(predictor.predict, one), runs=args.runs, warmup=args.warmup
                    )
                    m12, p12 = _times_ms(
                        partial(predictor.predict, twelve), runs=args.runs, warmup=args.warmup
                    )
                    flag = "" if m1 <= TARGET_MS else f"  (> {TARGET_MS:.0f} ms target)"
                    print(
                        f"{variant:8} {size_px:4d} {params:8,d} {runtime:8} {m1:7.2f} / {p1:6.2f}"
                        f" {m12:8.2f} / {p12:6.2f} {m12 / TRIGGER_BATCH:15.2f}{flag}"
                    )

    steps = -(-args.samples // TRAIN_BATCH)
    print(
        f"\ntraining, {args.threads} threads, batch {TRAIN_BATCH}; epoch = {steps} steps ({args.samples} samples)"
    )
    print(
        f"{'variant':8} {'size':>4} {'step (ms)':>10} {'epoch (s)':>10} {f'{args.epochs} epochs (min)':>16}"
    )
    for variant in VARIANTS:
        for size_px in args.sizes:
            step_ms = _train_step_ms(variant, size_px, threads=args.threads)
            epoch_s = step_ms * steps / 1e3
            print(
                f"{variant:8} {size_px:4d} {step_ms:10.1f} {epoch_s:10.1f} {epoch_s * args.epochs / 60:16.1f}"
            )


if __name__ == "__main__":
    main()
