"""The shipped model per execution provider: onnxruntime TensorRT / CUDA / CPU, torch CUDA / CPU.

The laptop-GPU placement's one prepared script. For the shipped model (models/behi.onnx and
its checkpoint models/behi.pt) it times one BEHI and a batch of 12 (the hardware-trigger
batch) on every provider this machine's onnxruntime offers (infer's own `OnnxPredictor`,
asked for that provider alone, then checked to hold it; its input checks and calibration
included) and on torch's CUDA device where torch has one, and on the CPU in both for the
ratio, measured in the same run: median and p99 over --runs runs, back to back and, for one
BEHI, paced as the live stream calls it (one every --pace-ms, 10 by default: after each idle
gap caches, and a GPU's clocks, start cold), and paced with one untimed call --warm-lead-ms
before each (how much of the paced cost is the cold caches). Inputs are the network's raw inputs, numpy in
and numpy out (host -> device copies included).

    .venv/bin/python bench/bench_gpu.py [--runs 200] [--require-gpu]

--require-gpu fails (exit 1) where no GPU provider or CUDA device was found, so a GPU run
that fell back to the CPU does not print CPU figures as if they were the GPU's.
"""

from __future__ import annotations

import argparse
import copy
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import onnxruntime
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import ROOT, percentiles, require, run, timed_ms
from services.infer.checkpoint import load_checkpoint, load_weights
from services.infer.model import build_model
from services.infer.runtime import OnnxPredictor

ONNX_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
TRIGGER_BATCH = 12


def _inputs(
    batch: int, channels: int, size_px: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """(batch, C, S, S) sparse BEHI-like bits and each input's elapsed seconds."""
    rng = np.random.default_rng(batch)
    images = (rng.random((batch, channels, size_px, size_px)) < 0.02).astype(np.float32)
    return images, np.full(batch, 0.1, dtype=np.float32)


Runner = Callable[[npt.NDArray[np.float32], npt.NDArray[np.float32]], object]


def _torch_runner(model: torch.nn.Module, device: str) -> Runner:
    model = copy.deepcopy(model).eval().to(device)

    def call(images: npt.NDArray[np.float32], elapsed: npt.NDArray[np.float32]) -> object:
        with torch.inference_mode():
            out = model(torch.from_numpy(images).to(device), torch.from_numpy(elapsed).to(device))
            return out.cpu().numpy()  # the copy back synchronises the device

    return call


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", type=Path, default=ROOT / "models" / "behi.onnx")
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "models" / "behi.pt")
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2, help="CPU threads")
    parser.add_argument(
        "--pace-ms", type=float, default=10.0, help="gap before each paced call (the BEHI period)"
    )
    parser.add_argument(
        "--warm-lead-ms",
        type=float,
        default=1.0,
        help="an untimed call this long before each paced one: the warmed column",
    )
    parser.add_argument("--require-gpu", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    checkpoint = load_checkpoint(args.checkpoint)
    model = build_model(checkpoint.spec)
    load_weights(model, checkpoint, args.checkpoint)
    shape = (checkpoint.spec.in_channels, checkpoint.spec.input_size_px)
    available = set(onnxruntime.get_available_providers())
    # (name, on a GPU, call): the service's own predictor per provider, numpy in and out.
    runners: list[tuple[str, bool, Runner]] = []
    for provider in ONNX_PROVIDERS:
        if provider not in available:
            print(f"onnxruntime {onnxruntime.__version__}: no {provider}")
            continue
        predictor = OnnxPredictor(args.model, threads=args.threads, providers=[provider])
        held = predictor.providers
        require(held[0] == provider, f"onnxruntime asked for {provider} and gave {held}")
        name = provider.removesuffix("ExecutionProvider")
        runners.append((f"onnxruntime {name}", name != "CPU", predictor.predict_full))
    if not torch.cuda.is_available():
        print(f"torch {torch.__version__}: no CUDA device")
    for device in ["cuda", "cpu"] if torch.cuda.is_available() else ["cpu"]:
        runners.append((f"torch {device}", device == "cuda", _torch_runner(model, device)))
    if args.require_gpu:
        require(
            any(gpu for _, gpu, _ in runners),
            "--require-gpu: no GPU provider in onnxruntime and no CUDA in torch",
        )

    print(
        f"{args.model.name}: {shape[0]} x {shape[1]} x {shape[1]} inputs; median / p99 over "
        f"{args.runs} runs (ms), CPU with {args.threads} threads"
    )
    paced = f"1 every {args.pace_ms:g} ms"
    warmed = f"warmed {args.warm_lead_ms:g} ms before"
    print(
        f"{'runtime':28} {'1 BEHI':>17} {paced:>17} {warmed:>21} {'batch of 12':>17} "
        f"{'per BEHI in 12':>15}"
    )
    one, twelve = _inputs(1, *shape), _inputs(TRIGGER_BATCH, *shape)

    def median_p99(
        call: Runner,
        inputs: tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]],
        pace_ms: float = 0.0,
        warm_lead_ms: float = 0.0,
    ) -> tuple[float, float]:
        samples = timed_ms(
            lambda: call(*inputs),
            runs=args.runs,
            warmup=args.warmup,
            pace_s=pace_ms / 1e3,
            warm_lead_s=warm_lead_ms / 1e3,
        )
        return percentiles(samples)

    for name, _, call in runners:
        m1, p1 = median_p99(call, one)
        mp, pp = median_p99(call, one, args.pace_ms)
        mw, pw = median_p99(call, one, args.pace_ms, args.warm_lead_ms)
        m12, p12 = median_p99(call, twelve)
        print(
            f"{name:28} {m1:8.3f} / {p1:6.3f} {mp:8.3f} / {pp:6.3f} {mw:12.3f} / {pw:6.3f} "
            f"{m12:8.3f} / {p12:6.3f} "
            f"{m12 / TRIGGER_BATCH:15.3f}"
        )


if __name__ == "__main__":
    sys.exit(run(main))
