"""int8 versions of an exported model (onnxruntime static quantization, QDQ, per-channel
weights, 256 calibration BEHIs of a sample set) and their latency per BEHI beside the float
model's, one thread, batch of one. Judge each written model with `evcatcher eval --model`.

    .venv/bin/python experiments/latency/quantize.py MODEL.onnx CALIBRATION.npz OUT_DIR

Writes OUT_DIR/<name>-int8-all.onnx (every Conv and the head quantized) and
OUT_DIR/<name>-int8-inner.onnx (the inner convolutions only: not the first, which sees the
raw bits and the coordinate channels, nor the head).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import onnx
from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process

from services.infer.runtime import load_predictor
from shared.sampleset import load_sampleset


class _Reader(CalibrationDataReader):
    def __init__(self, inputs: np.ndarray, elapsed: np.ndarray) -> None:
        self.rows = iter(range(len(inputs)))
        self.inputs, self.elapsed = inputs, elapsed

    def get_next(self) -> dict[str, np.ndarray] | None:
        k = next(self.rows, None)
        if k is None:
            return None
        return {
            "inputs": self.inputs[k : k + 1].astype(np.float32),
            "elapsed_s": self.elapsed[k : k + 1].astype(np.float32),
        }


def _latency_ms(path: Path, inputs: np.ndarray, elapsed: np.ndarray) -> tuple[float, float]:
    predictor = load_predictor(path, "onnx", threads=1)
    for _ in range(50):
        predictor.predict(inputs, elapsed)
    times = []
    for _ in range(500):
        start = time.perf_counter()
        predictor.predict(inputs, elapsed)
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3), float(np.percentile(times, 90) * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=Path, help="an exported model (.onnx)")
    parser.add_argument("calibration", type=Path, help="a sample set (.npz) of its inputs")
    parser.add_argument("out", type=Path, help="the folder the int8 models go to")
    args = parser.parse_args()
    source, calibration, out = args.model, args.calibration, args.out
    out.mkdir(parents=True, exist_ok=True)
    samples = load_sampleset(calibration)
    rows = np.random.default_rng(0).choice(len(samples.inputs), 256, replace=False)
    inputs, elapsed = samples.inputs[rows], samples.elapsed_s[rows]
    prepared = out / f"{source.stem}-prepared.onnx"
    quant_pre_process(str(source), str(prepared))
    float_model = onnx.load(str(source))
    convs = [n.name for n in float_model.graph.node if n.op_type == "Conv"]
    variants = {
        "all": {},
        "inner": {"op_types_to_quantize": ["Conv"], "nodes_to_exclude": convs[:1]},
    }
    written = [source]
    for name, options in variants.items():
        path = out / f"{source.stem}-int8-{name}.onnx"
        quantize_static(
            str(prepared),
            str(path),
            _Reader(inputs, elapsed),
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
            **options,
        )
        quantized = onnx.load(str(path))  # evcatcher's metadata (spec, BEHI, calibration)
        del quantized.metadata_props[:]
        quantized.metadata_props.extend(float_model.metadata_props)
        onnx.save(quantized, str(path))
        written.append(path)
    for path in written:
        p50, p90 = _latency_ms(path, inputs[:1], elapsed[:1])
        print(f"{path}: one BEHI, one thread: p50 {p50:.3f} ms, p90 {p90:.3f} ms")


if __name__ == "__main__":
    main()
