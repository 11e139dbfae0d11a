"""Model checkpoints that carry their own configuration, and the spec of what a model eats.

A checkpoint (`.pt`, written by `torch.save`, read with `weights_only=True` so that loading
never runs pickled code) holds the weights and everything needed to rebuild, check and
resume the model: its `ModelSpec` (variant, layer widths, representation, input channels
and size, elapsed flag, output and input scaling), the training settings, the number of
finished epochs, the optimizer state, the seed and RNG states, the sample set's metadata,
the per-epoch history and the sigma calibration fitted on the validation set (`Calibration`,
absent in a checkpoint trained without one: its sigmas are used as the network gives them).
Text fields are JSON strings, so the file holds only tensors, numbers and strings.

This module imports torch only inside the functions that read or write `.pt` files: the
ONNX runtime uses `ModelSpec` and `check_input_shape` on hosts without torch.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from shared.config import ModelSettings, TrainSettings
from shared.errors import EvcatcherError

CHECKPOINT_FORMAT = "evcatcher.checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(EvcatcherError):
    """A checkpoint file is missing, corrupt, or not an evcatcher checkpoint."""


class InputMismatchError(EvcatcherError):
    """Inputs (or a sample set) do not match the representation or shape a model was trained on."""


class ModelSpec(BaseModel):
    """What a trained model is: its architecture and the inputs it was trained on."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    settings: ModelSettings
    # Output channels of the four stride-2 convolutions.
    widths: tuple[int, ...] = Field(min_length=1)
    representation: str
    in_channels: int = Field(ge=1)
    input_size_px: int = Field(ge=16)
    # Raw inputs (uint8 bits, grayscale or float16 volumes) are multiplied by this in the graph.
    input_scale: float = Field(gt=0)

    def describe_input(self) -> str:
        """`behi 1x250x250`: the representation and the (C, S, S) shape the model expects."""
        s = self.input_size_px
        return f"{self.representation} {self.in_channels}x{s}x{s}"


def check_input_shape(
    spec: ModelSpec, shape: tuple[int, ...], *, representation: str | None = None
) -> None:
    """Raise InputMismatchError unless `shape` is (B, C, S, S) with the model's C and S.

    shape: the shape of a network input batch, expected (B, C, S, S).
    representation: the inputs' representation name where the caller knows it.
    """
    expected = (spec.in_channels, spec.input_size_px, spec.input_size_px)
    same_name = representation is None or representation == spec.representation
    if len(shape) == 4 and tuple(shape[1:]) == expected and same_name:
        return
    got = "x".join(str(n) for n in shape[1:]) if len(shape) == 4 else f"an array of shape {shape}"
    if representation is not None:
        got = f"{representation} {got}"
    raise InputMismatchError(f"checkpoint was trained on {spec.describe_input()}, got {got}")


class Calibration(BaseModel):
    """Post-hoc maps of the network's sigmas, fitted on held-out inputs (calibrate.py).

    The runtimes turn each sigma into sqrt((scale * ref * (sigma / ref)^power)^2 + floor^2)
    (power 1: sqrt((scale * sigma)^2 + floor^2)), so that about 68 %
    of the errors fall within 1 sigma and 95 % within 2 on data the network was not trained
    on; the floor covers the errors the network's smallest sigmas do not. coverage_* are
    those shares on the inputs the maps were fitted on.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    sigma_x_scale: float = Field(1.0, gt=0)
    sigma_ttc_scale: float = Field(1.0, gt=0)
    sigma_x_floor_m: float = Field(0.0, ge=0)
    sigma_ttc_floor_s: float = Field(0.0, ge=0)
    # sigma is first raised to this power around ref (the median sigma it was fitted on).
    sigma_x_power: float = Field(1.0, gt=0, le=10)
    sigma_x_ref_m: float = Field(1.0, gt=0)
    sigma_ttc_power: float = Field(1.0, gt=0, le=10)
    sigma_ttc_ref_s: float = Field(1.0, gt=0)
    # Inputs of an incoming ball the scales were fitted on, and where they came from.
    n_inputs: int = Field(0, ge=0)
    fitted_on: str = ""
    coverage_x: tuple[float, float] = (0.0, 0.0)
    coverage_ttc: tuple[float, float] = (0.0, 0.0)

    def x_sigma(self, sigma_m: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Calibrated sigma_x (N,) float64 of the network's (N,) float64, metres."""
        based = _powered(sigma_m, self.sigma_x_power, self.sigma_x_ref_m)
        out: npt.NDArray[np.float64] = np.hypot(self.sigma_x_scale * based, self.sigma_x_floor_m)
        return out

    def ttc_sigma(self, sigma_s: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Calibrated sigma_ttc (N,) float64 of the network's (N,) float64, seconds."""
        based = _powered(sigma_s, self.sigma_ttc_power, self.sigma_ttc_ref_s)
        out: npt.NDArray[np.float64] = np.hypot(
            self.sigma_ttc_scale * based, self.sigma_ttc_floor_s
        )
        return out


def _powered(sigma: npt.NDArray[np.float64], power: float, ref: float) -> npt.NDArray[np.float64]:
    """ref * (sigma / ref)^power (N,) float64; sigma itself for power 1."""
    if power == 1.0:
        return sigma
    out: npt.NDArray[np.float64] = ref * (sigma / ref) ** power
    return out


@dataclass
class Checkpoint:
    """Everything in a checkpoint file (state dicts as torch gives them)."""

    spec: ModelSpec
    train: TrainSettings
    model_state: dict[str, Any]
    epoch: int = 0
    optimizer_state: dict[str, Any] | None = None
    # torch.get_rng_state() and the DataLoader generator's state (uint8 tensors).
    rng_torch: Any = None
    rng_loader: Any = None
    sampleset_meta: dict[str, Any] = field(default_factory=dict)
    # One dict per finished epoch: epoch, train_loss, val_loss, val_x_error_mm, val_ttc_error_ms.
    history: list[dict[str, float | int | None]] = field(default_factory=list)
    calibration: Calibration | None = None


def save_checkpoint(path: Path | str, checkpoint: Checkpoint) -> None:
    """Write a checkpoint atomically: an unfinished file never appears under `path`."""
    import torch  # keep torch off the import path of the onnx runtime

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "spec": checkpoint.spec.model_dump_json(),
        "train": checkpoint.train.model_dump_json(),
        "epoch": checkpoint.epoch,
        "model_state": checkpoint.model_state,
        "optimizer_state": checkpoint.optimizer_state,
        "rng_torch": checkpoint.rng_torch,
        "rng_loader": checkpoint.rng_loader,
        "sampleset_meta": json.dumps(checkpoint.sampleset_meta),
        "history": json.dumps(checkpoint.history),
        "calibration": (
            "" if checkpoint.calibration is None else checkpoint.calibration.model_dump_json()
        ),
    }
    partial = path.with_name(path.name + ".partial")
    torch.save(payload, partial)
    os.replace(partial, path)


def _load_failure(error: Exception) -> str:
    """What torch.load's failure means for the user, in place of torch's own advice (which
    suggests loading with weights_only=False: that would run code from the file)."""
    text = str(error)
    if "weights_only" in text or "Unpickler" in text:
        return (
            "it holds objects other than tensors, numbers and strings, which an evcatcher "
            "checkpoint never does (it is not loaded: that would run code from the file)"
        )
    if "zip" in text.lower():
        return "its zip archive is damaged (an interrupted copy or download?)"
    return text.strip().splitlines()[0] if text.strip() else type(error).__name__


_Stored = TypeVar("_Stored", bound=BaseModel)


def settings_failure(path: Path | str, what: str, error: ValidationError) -> str:
    """Why a model file's stored settings do not load: settings this version does not know
    (a file from another version of evcatcher) named as such, anything else as damage."""
    unknown = [
        ".".join(str(part) for part in item["loc"])
        for item in error.errors()
        if item["type"] == "extra_forbidden"
    ]
    if unknown and len(unknown) == error.error_count():
        return (
            f"{path} was written by another version of evcatcher: its {what} name "
            f"{', '.join(unknown)}, which this version does not have"
        )
    return f"{path} has damaged {what}: {error}"


def _stored(model: type[_Stored], text: str, path: Path | str, what: str) -> _Stored:
    """Settings stored in a checkpoint as JSON; CheckpointError saying why they do not load."""
    try:
        return model.model_validate_json(text)
    except ValidationError as error:
        raise CheckpointError(settings_failure(path, what, error)) from None


def load_weights(model: Any, checkpoint: Checkpoint, path: Path | str) -> None:
    """Put a checkpoint's weights into the network built from its spec; raise CheckpointError
    naming the file and the first mismatches when they do not fit (a checkpoint edited, or
    written by another version of the network).

    model: a torch.nn.Module built by services.infer.model.build_model(checkpoint.spec).
    """
    try:
        model.load_state_dict(checkpoint.model_state)
    except (RuntimeError, KeyError, TypeError, ValueError) as error:
        details = [line.strip() for line in str(error).splitlines()[1:] if line.strip()]
        first = "; ".join(details[:2]) or str(error).strip().splitlines()[0]
        more = f" (and {len(details) - 2} more)" if len(details) > 2 else ""
        raise CheckpointError(
            f"{path}: its weights do not fit the network its spec describes "
            f"({checkpoint.spec.settings.variant}, {checkpoint.spec.describe_input()}): "
            f"{first[:400]}{more}"
        ) from None


def load_checkpoint(path: Path | str) -> Checkpoint:
    """Read a checkpoint; raise CheckpointError naming the file and what is wrong with it."""
    import torch  # keep torch off the import path of the onnx runtime

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint not found: {path}")
    with path.open("rb") as stream:
        magic = stream.read(4)
    if magic != b"PK\x03\x04":  # torch.save writes a zip archive
        raise CheckpointError(
            f"{path} is not an evcatcher checkpoint (a .pt written by `evcatcher train`): "
            "it is not a zip archive, as every torch file is"
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # zipfile, pickle and torch all raise their own types
        raise CheckpointError(
            f"{path} is not a usable checkpoint: {_load_failure(error)}"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not an evcatcher checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint version {payload.get('version')}, expected {CHECKPOINT_VERSION}"
        )
    try:
        return Checkpoint(
            spec=_stored(ModelSpec, payload["spec"], path, "model settings"),
            train=_stored(TrainSettings, payload["train"], path, "training settings"),
            model_state=payload["model_state"],
            epoch=int(payload["epoch"]),
            optimizer_state=payload["optimizer_state"],
            rng_torch=payload["rng_torch"],
            rng_loader=payload["rng_loader"],
            sampleset_meta=json.loads(payload["sampleset_meta"]),
            history=json.loads(payload["history"]),
            calibration=(
                Calibration.model_validate_json(payload["calibration"])
                if payload.get("calibration")
                else None
            ),
        )
    except (KeyError, ValidationError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{path} has a damaged header: {error}") from None
