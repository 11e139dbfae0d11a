"""The shipped model per execution provider: onnxruntime TensorRT / CUDA / CPU, torch CUDA / CPU.

The laptop-GPU placement's one prepared script. For the shipped model (models/behi.onnx and
its checkpoint models/behi.pt) it times one BEHI and a batch of 12 (the hardware-trigger
batch) on every provider this machine's onnxruntime offers (each session asked for that
provider alone, then checked to hold it) and on torch's CUDA device where torch has one, and
on the CPU in both for the ratio, measured in the same run: median and p99 over --runs runs.
Inputs are the network's raw inputs, numpy in and numpy out, as infer feeds them
(host -> device copies included).

    .venv/bin/python bench/bench_gpu.py [--runs 200] [--require-gpu]

--require-gpu fails (exit 1) where no GPU provider or CUDA device was found, so a GPU run
that fell back to the CPU does not print CPU figures as if they were the GPU's.
"""

from __future__ import annotations

import argparse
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
from services.infer.runtime import ELAPSED_NAME, INPUT_NAME, OUTPUT_NAME, load_predictor

ONNX_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
TRIGGER_BATCH = 12


def _inputs(
    batch: int, channels: int, size_px: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """(batch, C, S, S) sparse BEHI-like bits and each input's elapsed seconds."""
    rng = np.random.default_rng(batch)
    images = (rng.random((batch, channels, size_px, size_px)) < 0.02).astype(np.float32)
    return images, np.full(batch, 0.1, dtype=np.float32)


def _onnx_runner(
    onnx_path: Path, provider: str, threads: int
) -> tuple[Callable[[npt.NDArray[np.float32], npt.NDArray[np.float32]], object], list[str]]:
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    session = onnxruntime.InferenceSession(str(onnx_path), options, providers=[provider])
    names = {item.name for item in session.get_inputs()}

    def call(images: npt.NDArray[np.float32], elapsed: npt.NDArray[np.float32]) -> object:
        feed = {INPUT_NAME: images} | ({ELAPSED_NAME: elapsed} if ELAPSED_NAME in names else {})
        return session.run([OUTPUT_NAME], feed)[0]

    return call, list(session.get_providers())


def _torch_runner(
    checkpoint: Path, device: str, threads: int
) -> Callable[[npt.NDArray[np.float32], npt.NDArray[np.float32]], object]:
    torch.set_num_threads(threads)
    loaded = load_checkpoint(checkpoint)
    model = build_model(loaded.spec)
    load_weights(model, loaded, checkpoint)
    model = model.eval().to(device)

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
    parser.add_argument("--require-gpu", action="store_true")
    args = parser.parse_args()
    spec = load_predictor(args.model, "onnx", args.threads).spec
    shape = (spec.in_channels, spec.input_size_px)
    available = set(onnxruntime.get_available_providers())
    runners: list[tuple[str, Callable[[npt.NDArray[np.float32], npt.NDArray[np.float32]], object]]]
    runners = []
    for provider in ONNX_PROVIDERS:
        if provider not in available:
            print(f"onnxruntime {onnxruntime.__version__}: no {provider}")
            continue
        call, held = _onnx_runner(args.model, provider, args.threads)
        require(held[0] == provider, f"onnxruntime asked for {provider} and gave {held}")
        runners.append((f"onnxruntime {provider.removesuffix('ExecutionProvider')}", call))
    devices = ["cuda", "cpu"] if torch.cuda.is_available() else ["cpu"]
    if not torch.cuda.is_available():
        print(f"torch {torch.__version__}: no CUDA device")
    for device in devices:
        runners.append((f"torch {device}", _torch_runner(args.checkpoint, device, args.threads)))
    gpus = [name for name, _ in runners if "CPU" not in name and "cpu" not in name]
    if args.require_gpu:
        require(bool(gpus), "--require-gpu: no GPU provider in onnxruntime and no CUDA in torch")

    print(
        f"{args.model.name}: {shape[0]} x {shape[1]} x {shape[1]} inputs; median / p99 over "
        f"{args.runs} runs (ms), CPU with {args.threads} threads"
    )
    print(f"{'runtime':28} {'1 BEHI':>17} {'batch of 12':>17} {'per BEHI in 12':>15}")
    one, twelve = _inputs(1, *shape), _inputs(TRIGGER_BATCH, *shape)
    for name, call in runners:
        m1, p1 = percentiles(timed_ms(lambda c=call: c(*one), runs=args.runs, warmup=args.warmup))
        m12, p12 = percentiles(
            timed_ms(lambda c=call: c(*twelve), runs=args.runs, warmup=args.warmup)
        )
        print(
            f"{name:28} {m1:8.3f} / {p1:6.3f} {m12:8.3f} / {p12:6.3f} {m12 / TRIGGER_BATCH:15.3f}"
        )


if __name__ == "__main__":
    sys.exit(run(main))
