"""Runtimes that turn network inputs into (x_m, sigma_m, ttc_s): torch eager or onnxruntime.

Both take numpy in and give numpy out, and check every batch against the model's spec
(representation, channels, input size) before running it. The onnx runtime reads the spec
from the ONNX metadata (see export.py) and never imports torch, so a host that only infers
needs onnxruntime alone.

`predict_full` also gives the TTC's sigma and the probability that the input shows an
incoming ball, for models with a presence head; a model without one gives NaN and 1. Both
runtimes apply the model's sigma calibration (`Calibration`, from the checkpoint or the
ONNX metadata) to every sigma they return; a model without one keeps the network's sigmas.
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import ValidationError

from services.infer.checkpoint import (
    Calibration,
    CheckpointError,
    ModelSpec,
    check_input_shape,
    settings_failure,
)
from shared.config import InferSettings
from shared.errors import EvcatcherError

# Names in the exported ONNX graph (written by export.py).
SPEC_KEY = "evcatcher.spec"
# The [behi] settings of the sample set the model was trained on (JSON), when known.
BEHI_KEY = "evcatcher.behi"
# The sigma calibration (Calibration JSON), when the checkpoint has one.
CALIBRATION_KEY = "evcatcher.calibration"
# The sigmas of a model without one, as the network gives them (built once: a BEHI's time).
_UNCALIBRATED = Calibration()
INPUT_NAME = "inputs"
ELAPSED_NAME = "elapsed_s"
OUTPUT_NAME = "prediction"

Runtime = Literal["torch", "onnx"]
# Tried in this order when the installed onnxruntime offers them.
_GPU_PROVIDERS = ("CUDAExecutionProvider",)
FloatArray = npt.NDArray[np.float64]
Prediction = tuple[FloatArray, FloatArray, FloatArray]


class PredictorError(EvcatcherError):
    """A batch cannot be predicted: missing or malformed elapsed times, unusable dtype."""


@dataclass(frozen=True)
class PredictionBatch:
    """Every output of one batch, each (B,) float64; sigmas calibrated.

    sigma_ttc_s is NaN and presence 1 for a model without the presence head.
    """

    x_m: FloatArray
    sigma_m: FloatArray
    ttc_s: FloatArray
    sigma_ttc_s: FloatArray
    presence: FloatArray


class Predictor(ABC):
    """A loaded model: `predict` checks a batch against `spec` and runs it."""

    def __init__(
        self,
        spec: ModelSpec,
        *,
        behi: dict[str, Any] | None = None,
        calibration: Calibration | None = None,
    ) -> None:
        self.spec = spec
        # The [behi] settings of the training data (crop, window, size), None if unknown.
        self.behi = behi
        self.calibration = calibration

    def check(self, representation: str, channels: int, size_px: int) -> None:
        """Raise InputMismatchError unless inputs of this kind fit the model."""
        check_input_shape(self.spec, (1, channels, size_px, size_px), representation=representation)

    def predict(self, inputs: npt.ArrayLike, elapsed_s: npt.ArrayLike | None = None) -> Prediction:
        """Predict one batch.

        inputs: (B, C, S, S) uint8, bool or float network inputs as the sample set holds them.
        elapsed_s: (B,) float seconds each input has been accumulating; required when the
        model was trained with elapsed_input, ignored otherwise.
        Returns x_m, sigma_m (calibrated), ttc_s, each (B,) float64.
        """
        full = self.predict_full(inputs, elapsed_s)
        return full.x_m, full.sigma_m, full.ttc_s

    def predict_full(
        self, inputs: npt.ArrayLike, elapsed_s: npt.ArrayLike | None = None
    ) -> PredictionBatch:
        """Predict one batch with every output (arguments as `predict`)."""
        batch = np.asarray(inputs)
        check_input_shape(self.spec, batch.shape)
        if batch.dtype.kind not in "buf":
            raise PredictorError(f"inputs have dtype {batch.dtype}; expected uint8, bool or float")
        elapsed = self._elapsed(elapsed_s, batch.shape[0])
        if batch.shape[0] == 0:
            columns = np.zeros((0, 5), dtype=np.float64)
        else:
            out = self._run(np.ascontiguousarray(batch, dtype=np.float32), elapsed)
            columns = np.asarray(out, dtype=np.float64)
        scale = self.calibration or _UNCALIBRATED
        n = columns.shape[0]
        if columns.shape[1] >= 5:
            sigma_ttc = scale.ttc_sigma(columns[:, 3])
            # exp of a large negative logit overflows to inf, which still gives 0.
            with np.errstate(over="ignore"):
                presence = 1.0 / (1.0 + np.exp(-columns[:, 4]))
        else:
            sigma_ttc, presence = np.full(n, np.nan), np.ones(n)
        return PredictionBatch(
            x_m=columns[:, 0].copy(),
            sigma_m=scale.x_sigma(columns[:, 1]),
            ttc_s=columns[:, 2].copy(),
            sigma_ttc_s=sigma_ttc,
            presence=presence,
        )

    def _elapsed(
        self, elapsed_s: npt.ArrayLike | None, batch: int
    ) -> npt.NDArray[np.float32] | None:
        if not self.spec.settings.elapsed_input:
            return None
        if elapsed_s is None:
            raise PredictorError("this model takes the elapsed time of each input: pass elapsed_s")
        elapsed = np.asarray(elapsed_s, dtype=np.float32)
        if elapsed.shape != (batch,):
            raise PredictorError(f"elapsed_s has shape {elapsed.shape}, expected ({batch},)")
        if not np.isfinite(elapsed).all():
            raise PredictorError("elapsed_s holds NaN or inf")
        return elapsed

    @abstractmethod
    def _run(
        self, inputs: npt.NDArray[np.float32], elapsed_s: npt.NDArray[np.float32] | None
    ) -> npt.NDArray[np.float32]:
        """inputs (B, C, S, S) float32, elapsed_s (B,) float32 or None -> (B, 3 or 5) float32."""


class TorchPredictor(Predictor):
    """The checkpoint's network in torch eager mode (eval, inference mode)."""

    def __init__(self, checkpoint_path: Path, *, threads: int) -> None:
        import torch  # only this runtime needs torch

        from services.infer.checkpoint import load_checkpoint, load_weights
        from services.infer.model import build_model

        if checkpoint_path.suffix == ".onnx":
            raise CheckpointError(f"{checkpoint_path} is an ONNX model: use runtime 'onnx'")
        checkpoint = load_checkpoint(checkpoint_path)
        super().__init__(
            checkpoint.spec,
            behi=checkpoint.sampleset_meta.get("behi"),
            calibration=checkpoint.calibration,
        )
        torch.set_num_threads(threads)
        self._torch = torch
        self._model = build_model(checkpoint.spec)
        load_weights(self._model, checkpoint, checkpoint_path)
        self._model.eval()

    def _run(
        self, inputs: npt.NDArray[np.float32], elapsed_s: npt.NDArray[np.float32] | None
    ) -> npt.NDArray[np.float32]:
        torch = self._torch
        with torch.inference_mode():
            elapsed = torch.from_numpy(elapsed_s) if elapsed_s is not None else None
            out: npt.NDArray[np.float32] = self._model(torch.from_numpy(inputs), elapsed).numpy()
        return out


class OnnxPredictor(Predictor):
    """An exported .onnx model in onnxruntime (`threads` intra-op threads on the CPU).

    A GPU provider (CUDA, TensorRT) is used first when the installed onnxruntime has one:
    the laptop GPU and JetPack's onnxruntime-gpu, with the CPU as the fallback.
    """

    def __init__(
        self, onnx_path: Path, *, threads: int, providers: Sequence[str] | None = None
    ) -> None:
        """`providers`: onnxruntime's execution providers to ask for, in order (by default the
        GPU ones the installed onnxruntime has, then the CPU)."""
        import onnxruntime  # a torch runtime host need not have onnxruntime

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        # One graph, run one batch at a time: parallelism inside operators is what helps.
        options.inter_op_num_threads = 1
        options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
        # Idle pool threads would spin between BEHIs: one BEHI every 10 ms on 2 threads kept a
        # whole core busy (104 % CPU against 5 %) to save 0.18 ms per inference, and that core
        # is the one the other services of the host need.
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            if providers is None:
                available = set(onnxruntime.get_available_providers())
                providers = [p for p in _GPU_PROVIDERS if p in available]
                providers.append("CPUExecutionProvider")
            session = onnxruntime.InferenceSession(
                str(onnx_path), options, providers=list(providers)
            )
        except Exception as error:  # onnxruntime raises its own untyped pybind errors
            first = (
                str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            )
            raise CheckpointError(
                f"{onnx_path} is not a usable ONNX model (export a checkpoint with "
                f"`evcatcher export`): {first}"
            ) from None
        metadata = session.get_modelmeta().custom_metadata_map
        if SPEC_KEY not in metadata:
            raise CheckpointError(
                f"{onnx_path} was not exported by evcatcher (no {SPEC_KEY} metadata)"
            )
        try:
            spec = ModelSpec.model_validate_json(metadata[SPEC_KEY])
        except ValidationError as error:
            raise CheckpointError(
                settings_failure(onnx_path, f"{SPEC_KEY} metadata", error)
            ) from None
        behi = json.loads(metadata[BEHI_KEY]) if BEHI_KEY in metadata else None
        calibration = None
        if CALIBRATION_KEY in metadata:
            try:
                calibration = Calibration.model_validate_json(metadata[CALIBRATION_KEY])
            except ValidationError as error:
                raise CheckpointError(
                    f"{onnx_path} has damaged {CALIBRATION_KEY} metadata: {error}"
                ) from None
        super().__init__(spec, behi=behi, calibration=calibration)
        self._session: Any = session
        self._names = {item.name for item in session.get_inputs()}

    @property
    def providers(self) -> list[str]:
        """The execution providers the session holds, the one that runs the graph first."""
        held: list[str] = list(self._session.get_providers())
        return held

    def _run(
        self, inputs: npt.NDArray[np.float32], elapsed_s: npt.NDArray[np.float32] | None
    ) -> npt.NDArray[np.float32]:
        feed: dict[str, npt.NDArray[np.float32]] = {INPUT_NAME: inputs}
        if elapsed_s is not None and ELAPSED_NAME in self._names:
            feed[ELAPSED_NAME] = elapsed_s
        out: npt.NDArray[np.float32] = self._session.run([OUTPUT_NAME], feed)[0]
        return out


def load_predictor(path: Path | str, runtime: Runtime = "torch", threads: int = 2) -> Predictor:
    """A predictor for a .pt checkpoint (runtime "torch") or an exported .onnx (runtime "onnx")."""
    path = Path(path)
    if threads < 1:
        raise PredictorError(f"threads must be at least 1, got {threads}")
    if not path.exists():
        raise CheckpointError(f"model file not found: {path}")
    if runtime == "torch":
        return TorchPredictor(path, threads=threads)
    if runtime == "onnx":
        return OnnxPredictor(path, threads=threads)
    raise PredictorError(f"unknown runtime {runtime!r}; expected 'torch' or 'onnx'")


def predictor_from_settings(settings: InferSettings) -> Predictor:
    """The predictor the `[infer]` settings name (runtime, model_path, threads)."""
    return load_predictor(settings.model_path, settings.runtime, settings.threads)
