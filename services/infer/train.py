"""Training of the prediction network on a sample set: Adam, per-epoch checkpoints, resumable.

Determinism: the model is initialised after `torch.manual_seed(seed)`, torch runs with
deterministic algorithms, batches come from a DataLoader with `num_workers=0` whose shuffle
generator is seeded from the same seed, and a checkpoint saved after every epoch holds the
optimizer state and both RNG states. Resuming from epoch k therefore continues to the same
weights as an uninterrupted run (on the same machine and thread count). One augmentation,
off by default (`TrainSettings.thickness_augment`, `vary_thickness`): binary inputs drawn a
pixel thicker or thinner, from torch's RNG (so resuming repeats it); labels stay exact.

Negatives (inputs marked not present in the sample set) train only the presence head of a
model with one; a model without one is trained on the flights alone. With a validation set,
every saved checkpoint carries the sigma calibration fitted on its flights (calibrate.py).

The global torch settings this changes (threads, deterministic algorithms) are restored when
training returns.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from services.infer.calibrate import fit_calibration
from services.infer.checkpoint import (
    Calibration,
    Checkpoint,
    InputMismatchError,
    ModelSpec,
    check_input_shape,
    load_checkpoint,
    save_checkpoint,
)
from services.infer.loss import catcher_loss
from services.infer.model import (
    SIGMA_M,
    SIGMA_TTC_S,
    TTC_S,
    X_M,
    CatcherNet,
    build_model,
    make_spec,
    output_columns,
)
from shared.config import ModelSettings, TrainSettings
from shared.errors import EvcatcherError
from shared.sampleset import BEHI_REPRESENTATIONS, SampleSet, SampleSetError

# A validation set with fewer flight inputs than this gives no sigma calibration.
CALIBRATION_MIN_INPUTS = 10
# Batch size of evaluation passes (no gradients, so larger than training batches).
_EVAL_BATCH = 64
# Chunk of samples scanned at a time for the input scale (bounds the float copy).
_SCALE_CHUNK = 256
_INPUT_DTYPES = (np.dtype(np.uint8), np.dtype(np.float16), np.dtype(np.float32))

Batch = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


class TrainingError(EvcatcherError):
    """Training cannot start or go on: incompatible sample sets, checkpoint or settings."""


@dataclass(frozen=True)
class EpochReport:
    """Losses and validation errors after one epoch (val fields None without a val set)."""

    epoch: int
    train_loss: float
    val_loss: float | None
    val_x_error_mm: float | None
    val_ttc_error_ms: float | None
    duration_s: float

    def as_dict(self) -> dict[str, float | int | None]:
        return {
            "epoch": self.epoch,
            "train_loss": self.train_loss,
            "val_loss": self.val_loss,
            "val_x_error_mm": self.val_x_error_mm,
            "val_ttc_error_ms": self.val_ttc_error_ms,
        }

    def describe(self, epochs: int) -> str:
        line = f"epoch {self.epoch}/{epochs}  train loss {self.train_loss:.4f}"
        if self.val_loss is not None:
            line += (
                f"  val loss {self.val_loss:.4f}  |x| {self.val_x_error_mm:.1f} mm"
                f"  |ttc| {self.val_ttc_error_ms:.1f} ms"
            )
        return line + f"  ({self.duration_s:.1f} s)"


@dataclass(frozen=True)
class Evaluation:
    """Mean loss and mean absolute errors of a model on a sample set."""

    loss: float
    x_error_mm: float
    ttc_error_ms: float


class _SampleData(Dataset[Batch]):
    """Sample-set arrays as a torch dataset that hands out whole batches (no per-sample collate)."""

    def __init__(self, samples: SampleSet) -> None:
        self.inputs = samples.inputs
        self.elapsed_s = samples.elapsed_s.astype(np.float32)
        self.x_m = samples.x_m.astype(np.float32)
        self.ttc_s = samples.ttc_s.astype(np.float32)
        self.present = samples.presence().astype(np.float32)

    def __len__(self) -> int:
        return int(self.inputs.shape[0])

    def __getitem__(self, index: int) -> Batch:
        return self.__getitems__([index])

    def __getitems__(self, indices: Sequence[int]) -> Batch:
        # One fancy-index per array: the DataLoader fetches a batch with a single call.
        rows = np.asarray(indices, dtype=np.int64)
        return (
            torch.from_numpy(self.inputs[rows].astype(np.float32)),
            torch.from_numpy(self.elapsed_s[rows]),
            torch.from_numpy(self.x_m[rows]),
            torch.from_numpy(self.ttc_s[rows]),
            torch.from_numpy(self.present[rows]),
        )


def _collate(batch: Any) -> Any:
    """Pass the batch through: `_SampleData.__getitems__` has already stacked it."""
    return batch


def check_samples(samples: SampleSet, *, need_elapsed: bool, what: str) -> None:
    """Raise a SampleSetError/TrainingError if `samples` cannot be trained or evaluated on."""
    samples.validate()
    if len(samples) < 2:
        raise TrainingError(f"{what} sample set has {len(samples)} samples; at least 2 needed")
    if samples.inputs.dtype not in _INPUT_DTYPES:
        raise TrainingError(
            f"{what} sample set inputs have dtype {samples.inputs.dtype}; expected uint8, float16 or float32"
        )
    if samples.input_size_px < 16:
        raise TrainingError(
            f"{what} sample set inputs are {samples.input_size_px} px; at least 16 needed"
        )
    if need_elapsed and not np.isfinite(samples.elapsed_s).all():
        raise SampleSetError(f"{what} sample set elapsed_s holds NaN or inf")


def input_scale_for(inputs: npt.NDArray[Any]) -> float:
    """The factor that maps raw inputs to about [0, 1] (or [-1, 1]).

    inputs: (N, C, S, S) uint8 (binary BEHI or grayscale) or float16/float32 (event volume).
    Binary uint8 gives 1, grayscale 1/255; floats 1 / max |value| over the set.
    """
    if inputs.dtype == np.uint8:
        return 1.0 if int(inputs.max()) <= 1 else 1.0 / 255.0
    peak = 0.0
    for start in range(0, inputs.shape[0], _SCALE_CHUNK):
        chunk = np.abs(inputs[start : start + _SCALE_CHUNK].astype(np.float32))
        peak = max(peak, float(chunk.max()))
    return 1.0 / peak if peak > 0 and math.isfinite(peak) else 1.0


def check_compatible(spec: ModelSpec, samples: SampleSet, *, what: str) -> None:
    """Raise InputMismatchError if `samples` hold another representation or shape than `spec`."""
    try:
        check_input_shape(spec, samples.inputs.shape, representation=samples.representation)
    except InputMismatchError as error:
        raise InputMismatchError(f"{what} sample set: {error}") from None


def evaluate(
    model: CatcherNet,
    samples: SampleSet,
    *,
    nll_weight: float = 0.1,
    presence_weight: float = 1.0,
) -> Evaluation:
    """Mean loss, mean |x| error (mm) and mean |ttc| error (ms) of `model` on `samples`.

    The errors are over the inputs of incoming balls (negatives have no x or TTC).
    """
    spec = model.spec
    data = _SampleData(samples)
    was_training = model.training
    model.eval()
    loss_sum = x_sum = ttc_sum = 0.0
    flights = 0.0
    with torch.no_grad():
        for start in range(0, len(data), _EVAL_BATCH):
            inputs, elapsed_s, x_m, ttc_s, present = data.__getitems__(
                range(start, min(start + _EVAL_BATCH, len(data)))
            )
            prediction = model(inputs, elapsed_s if spec.settings.elapsed_input else None)
            terms = catcher_loss(
                prediction,
                x_m,
                ttc_s,
                x_scale_m=spec.settings.x_scale_m,
                ttc_scale_s=spec.settings.ttc_scale_s,
                nll_weight=nll_weight,
                present=present if spec.settings.presence_head else None,
                presence_weight=presence_weight,
            )
            n = inputs.shape[0]
            loss_sum += float(terms.total) * n
            x_sum += float(((prediction[:, X_M] - x_m).abs() * present).sum())
            ttc_sum += float(((prediction[:, TTC_S] - ttc_s).abs() * present).sum())
            flights += float(present.sum())
    model.train(was_training)
    n_all, n_flights = len(data), max(flights, 1.0)
    return Evaluation(
        loss=loss_sum / n_all,
        x_error_mm=1e3 * x_sum / n_flights,
        ttc_error_ms=1e3 * ttc_sum / n_flights,
    )


def predict_samples(model: CatcherNet, samples: SampleSet) -> npt.NDArray[np.float64]:
    """The network's raw outputs (N, 3 or 5) float64 on every input of `samples` (eval mode)."""
    data = _SampleData(samples)
    was_training = model.training
    model.eval()
    parts = []
    with torch.no_grad():
        for start in range(0, len(data), _EVAL_BATCH):
            inputs, elapsed_s, *_ = data.__getitems__(
                range(start, min(start + _EVAL_BATCH, len(data)))
            )
            elapsed = elapsed_s if model.spec.settings.elapsed_input else None
            parts.append(model(inputs, elapsed).double().numpy())
    model.train(was_training)
    return np.concatenate(parts)


def describe_calibration(calibration: Calibration) -> str:
    """One line: each sigma's map and the shares within 1 / 2 sigma it gives."""
    c = calibration
    line = (
        f"x: x{c.sigma_x_scale:.2f}, floor {c.sigma_x_floor_m * 1e3:.1f} mm (within 1/2 sigma "
        f"{c.coverage_x[0]:.1%} / {c.coverage_x[1]:.1%})"
    )
    if c.coverage_ttc != (0.0, 0.0):
        line += (
            f"; ttc: x{c.sigma_ttc_scale:.2f}, floor {c.sigma_ttc_floor_s * 1e3:.1f} ms "
            f"({c.coverage_ttc[0]:.1%} / {c.coverage_ttc[1]:.1%})"
        )
    return line


def calibrate_model(model: CatcherNet, samples: SampleSet, *, fitted_on: str = "") -> Calibration:
    """The sigma calibration of `model` fitted on the flights of `samples` (calibrate.py)."""
    flights = samples.presence()
    if int(flights.sum()) < CALIBRATION_MIN_INPUTS:
        raise TrainingError(
            f"calibration needs at least 10 inputs of incoming balls, {fitted_on or 'the set'} "
            f"has {int(flights.sum())}"
        )
    out = predict_samples(model, samples)[flights]
    return fit_calibration(
        x_error_m=out[:, X_M] - samples.x_m[flights],
        sigma_x_m=out[:, SIGMA_M],
        ttc_error_s=out[:, TTC_S] - samples.ttc_s[flights],
        sigma_ttc_s=out[:, SIGMA_TTC_S] if model.spec.settings.presence_head else None,
        fitted_on=fitted_on,
    )


def _check_resume(
    resumed: Checkpoint, model_settings: ModelSettings | None, train_settings: TrainSettings
) -> None:
    if model_settings is not None and model_settings != resumed.spec.settings:
        raise TrainingError(
            f"resume: the checkpoint's model settings ({resumed.spec.settings}) differ from "
            f"the requested ones ({model_settings})"
        )
    # The epoch count may grow (not under the cosine schedule, below) and the thread count
    # change; anything else changes the result.
    for name in (
        "learning_rate",
        "batch_size",
        "seed",
        "nll_weight",
        "presence_weight",
        "lr_schedule",
    ):
        mine, theirs = getattr(train_settings, name), getattr(resumed.train, name)
        if mine != theirs:
            raise TrainingError(
                f"resume: {name} is {mine}, but the checkpoint was trained with {theirs}"
            )
    if train_settings.lr_schedule == "cosine" and train_settings.epochs != resumed.train.epochs:
        raise TrainingError(
            f"resume: the cosine schedule spans the run's epochs, so they cannot change: "
            f"{train_settings.epochs} asked for, the checkpoint's run has {resumed.train.epochs}"
        )
    if train_settings.epochs < resumed.epoch:
        raise TrainingError(
            f"resume: the checkpoint has {resumed.epoch} epochs, more than the {train_settings.epochs} asked for"
        )


def _init_checkpoint(
    init_path: Path | str | None, model_settings: ModelSettings | None, *, resumed: bool
) -> Checkpoint | None:
    """The checkpoint to fine-tune from, or None; TrainingError for settings it cannot take."""
    if init_path is None:
        return None
    if resumed:
        raise TrainingError("--init and --resume exclude each other: resume continues a run")
    init = load_checkpoint(init_path)
    if model_settings is not None and model_settings != init.spec.settings:
        # The one change fine-tuning may make: add the presence head to a model without one
        # (the shipped model fine-tuned on flights and negatives); its outputs start fresh.
        grows_head = model_settings == init.spec.settings.model_copy(update={"presence_head": True})
        if not grows_head:
            raise TrainingError(
                f"init: {init_path} is a network of other settings ({init.spec.settings}) than "
                f"the ones given ({model_settings}); leave the model options out to fine-tune "
                "it (adding --presence-head is the one change it takes)"
            )
        spec = init.spec.model_copy(update={"settings": model_settings})
        state = _grown_head_state(init.model_state, outputs=output_columns(model_settings))
        return dataclasses.replace(init, spec=spec, model_state=state, calibration=None)
    return init


def _grown_head_state(old: dict[str, Any], *, outputs: int) -> dict[str, Any]:
    """`old`'s state with the linear head grown to `outputs` rows: its rows as they were, the
    added ones zero (deterministic; a zero presence logit reads 0.5, the TTC sigma its
    softplus(0) start), so the network's x, sigma and TTC are unchanged at step 0."""
    state = dict(old)
    for name in ("head.weight", "head.bias"):
        kept = old[name]
        grown = torch.zeros((outputs, *kept.shape[1:]), dtype=kept.dtype)
        grown[: kept.shape[0]] = kept
        state[name] = grown
    return state


def train(
    samples: SampleSet,
    *,
    out_path: Path | str,
    train_settings: TrainSettings,
    model_settings: ModelSettings | None = None,
    val: SampleSet | None = None,
    resume_path: Path | str | None = None,
    init_path: Path | str | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> list[EpochReport]:
    """Train (or resume training) on `samples`, saving a checkpoint to `out_path` every epoch.

    model_settings: the network to build; None takes the defaults, or the checkpoint's when
    resuming (given settings must then equal the checkpoint's). Returns the reports of the
    epochs run by this call.
    """
    resumed = load_checkpoint(resume_path) if resume_path is not None else None
    # Fine-tuning (init_path): the checkpoint's network and weights, a new optimiser, epoch 0.
    init = _init_checkpoint(init_path, model_settings, resumed=resumed is not None)
    if init is not None:
        model_settings = init.spec.settings
    if resumed is not None:
        _check_resume(resumed, model_settings, train_settings)
        model_settings = resumed.spec.settings
    settings = model_settings if model_settings is not None else ModelSettings()
    if not settings.presence_head:
        # Without a presence head a negative could only teach x = 0 and TTC = 0.
        samples = samples.flights()
        val = val.flights() if val is not None else None
    check_samples(samples, need_elapsed=settings.elapsed_input, what="training")
    if resumed is not None:
        spec = resumed.spec
        check_compatible(spec, samples, what="training")
    elif init is not None:
        spec = init.spec
        check_compatible(spec, samples, what=f"fine-tuning {init_path}")
    else:
        spec = make_spec(
            settings,
            representation=samples.representation,
            in_channels=samples.channels,
            input_size_px=samples.input_size_px,
            input_scale=input_scale_for(samples.inputs),
        )
    if train_settings.thickness_augment > 0 and samples.representation not in BEHI_REPRESENTATIONS:
        raise TrainingError(
            f"thickness_augment draws binary inputs thicker or thinner; {samples.representation!r} "
            f"inputs are not binary (binary: {', '.join(BEHI_REPRESENTATIONS)})"
        )
    if val is not None:
        check_samples(val, need_elapsed=settings.elapsed_input, what="validation")
        check_compatible(spec, val, what="validation")

    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(train_settings.threads)
    torch.use_deterministic_algorithms(True)
    try:
        return _run(
            samples,
            spec=spec,
            train_settings=train_settings,
            val=val,
            resumed=resumed,
            init_state=None if init is None else init.model_state,
            out_path=Path(out_path),
            progress=progress,
            log=log,
        )
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)


def _run(
    samples: SampleSet,
    *,
    spec: ModelSpec,
    train_settings: TrainSettings,
    val: SampleSet | None,
    resumed: Checkpoint | None,
    init_state: dict[str, Any] | None = None,
    out_path: Path,
    progress: bool,
    log: Callable[[str], None],
) -> list[EpochReport]:
    torch.manual_seed(train_settings.seed)
    model = build_model(spec)
    if init_state is not None:
        model.load_state_dict(init_state)
    optimizer = torch.optim.Adam(model.parameters(), lr=train_settings.learning_rate)
    generator = torch.Generator().manual_seed(train_settings.seed)
    history: list[dict[str, float | int | None]] = []
    first_epoch = 0
    if resumed is not None:
        model.load_state_dict(resumed.model_state)
        if resumed.optimizer_state is not None:
            optimizer.load_state_dict(resumed.optimizer_state)
        if resumed.rng_loader is not None:
            generator.set_state(resumed.rng_loader)
        if resumed.rng_torch is not None:
            torch.set_rng_state(resumed.rng_torch)
        history = list(resumed.history)
        first_epoch = resumed.epoch
    loader = DataLoader(
        _SampleData(samples),
        batch_size=train_settings.batch_size,
        shuffle=True,
        generator=generator,
        # BatchNorm cannot normalise a batch of one sample whose features have pooled to 1x1.
        drop_last=len(samples) % train_settings.batch_size == 1,
        num_workers=0,
        collate_fn=_collate,
    )
    reports: list[EpochReport] = []
    for epoch in range(first_epoch + 1, train_settings.epochs + 1):
        started = time.monotonic()
        train_loss = _train_epoch(
            model,
            optimizer=optimizer,
            loader=loader,
            train_settings=train_settings,
            epoch=epoch,
            first_step=(epoch - 1) * len(loader),
            total_steps=train_settings.epochs * len(loader),
            progress=progress,
        )
        evaluation = (
            evaluate(
                model,
                val,
                nll_weight=train_settings.nll_weight,
                presence_weight=train_settings.presence_weight,
            )
            if val is not None
            else None
        )
        report = EpochReport(
            epoch=epoch,
            train_loss=train_loss,
            val_loss=evaluation.loss if evaluation else None,
            val_x_error_mm=evaluation.x_error_mm if evaluation else None,
            val_ttc_error_ms=evaluation.ttc_error_ms if evaluation else None,
            duration_s=time.monotonic() - started,
        )
        reports.append(report)
        history.append(report.as_dict())
        log(report.describe(train_settings.epochs))
        calibration = None
        if val is not None and int(val.presence().sum()) < CALIBRATION_MIN_INPUTS:
            log(
                f"  no sigma calibration: the validation set has under {CALIBRATION_MIN_INPUTS} flight inputs"
            )
        elif val is not None:
            calibration = calibrate_model(model, val, fitted_on=str(val.meta.get("dataset", "")))
            log(
                f"  sigma calibration on the validation flights: {describe_calibration(calibration)}"
            )
        checkpoint = Checkpoint(
            spec=spec,
            train=train_settings,
            model_state=model.state_dict(),
            epoch=epoch,
            optimizer_state=optimizer.state_dict(),
            rng_torch=torch.get_rng_state(),
            rng_loader=generator.get_state(),
            sampleset_meta=_meta_summary(samples),
            history=history,
            calibration=calibration,
        )
        save_checkpoint(out_path, checkpoint)
        # The validation loss jumps between epochs (BatchNorm on sparse BEHIs): keep the best
        # epoch too, beside the latest (which is what --resume continues from).
        val_losses = [float(v) for h in history if (v := h.get("val_loss")) is not None]
        if report.val_loss is not None and report.val_loss <= min(val_losses):
            save_checkpoint(best_path(out_path), checkpoint)
    return reports


def _meta_summary(samples: SampleSet) -> dict[str, Any]:
    """The sample set's meta for the checkpoint: per-shot kinds folded into counts."""
    meta = {key: value for key, value in samples.meta.items() if key != "shot_kinds"}
    kinds = samples.shot_kinds()
    meta["windows"] = {kind: kinds.count(kind) for kind in sorted(set(kinds))}
    return meta


def learning_rate_at(train_settings: TrainSettings, step: int, total_steps: int) -> float:
    """The learning rate of optimiser step `step` (0-based) of a run of `total_steps` steps."""
    if train_settings.lr_schedule == "constant":
        return train_settings.learning_rate
    return 0.5 * train_settings.learning_rate * (1.0 + math.cos(math.pi * step / total_steps))


def best_path(out_path: Path) -> Path:
    """Where training keeps the checkpoint of its best validation epoch: `<out>.best.pt`."""
    return out_path.with_name(out_path.stem + ".best" + out_path.suffix)


def vary_thickness(inputs: torch.Tensor, share: float) -> torch.Tensor:
    """Binary inputs (B, C, H, W) with `share` of them drawn a pixel thicker or thinner.

    Half of the chosen ones are dilated (3x3), half lose each edge pixel (a lit pixel with an
    unlit 4-neighbour) with probability 1/2, every channel alike: what a sensor that fires
    more or fewer events per edge does to a BEHI, whatever the ball's distance. Draws from
    torch's global RNG.
    """
    if share <= 0:
        return inputs
    n = int(inputs.shape[0])
    draw = torch.rand(n)
    dilate = draw < share / 2
    thin = (draw >= share / 2) & (draw < share)
    out = inputs.clone()
    if bool(dilate.any()):
        out[dilate] = torch.nn.functional.max_pool2d(inputs[dilate], 3, stride=1, padding=1)
    if bool(thin.any()):
        out[thin] = drop_edge_pixels(inputs[thin])
    return out


def drop_edge_pixels(inputs: torch.Tensor) -> torch.Tensor:
    """Binary inputs (B, C, H, W) with each edge pixel (lit, with an unlit 4-neighbour in its
    channel) dropped with probability 1/2, from torch's global RNG."""
    lit = inputs > 0
    # A pixel is inside when it and its 4-neighbours are lit (a cross-shaped erosion).
    padded = torch.nn.functional.pad(lit.float(), (1, 1, 1, 1))
    inside = (
        lit
        & (padded[..., :-2, 1:-1] > 0)
        & (padded[..., 2:, 1:-1] > 0)
        & (padded[..., 1:-1, :-2] > 0)
        & (padded[..., 1:-1, 2:] > 0)
    )
    # One draw per pixel for every channel: a pixel dropped from the BEHI is dropped from the
    # recent channel too (an edge of the one is an edge of the other, a subset of it).
    drop = torch.rand((lit.shape[0], 1, *lit.shape[2:])) < 0.5
    return inputs * (lit & (inside | ~drop)).to(inputs.dtype)


def _train_epoch(
    model: CatcherNet,
    *,
    optimizer: torch.optim.Optimizer,
    loader: DataLoader[Batch],
    train_settings: TrainSettings,
    epoch: int,
    first_step: int,
    total_steps: int,
    progress: bool,
) -> float:
    """One pass over the loader; returns the sample-weighted mean training loss."""
    settings = model.spec.settings
    model.train()
    loss_sum, count = 0.0, 0
    bar = tqdm(loader, desc=f"epoch {epoch}", file=sys.stderr, leave=False, disable=not progress)
    for step, (drawn, elapsed_s, x_m, ttc_s, present) in enumerate(bar, start=first_step):
        rate = learning_rate_at(train_settings, step, total_steps)
        for group in optimizer.param_groups:
            group["lr"] = rate
        inputs = vary_thickness(drawn, train_settings.thickness_augment)
        prediction = model(inputs, elapsed_s if settings.elapsed_input else None)
        terms = catcher_loss(
            prediction,
            x_m,
            ttc_s,
            x_scale_m=settings.x_scale_m,
            ttc_scale_s=settings.ttc_scale_s,
            nll_weight=train_settings.nll_weight,
            present=present if settings.presence_head else None,
            presence_weight=train_settings.presence_weight,
        )
        optimizer.zero_grad(set_to_none=True)
        terms.total.backward()  # type: ignore[no-untyped-call]
        optimizer.step()
        n = int(inputs.shape[0])
        loss_sum += float(terms.total.detach()) * n
        count += n
        bar.set_postfix(loss=f"{float(terms.total.detach()):.4f}", refresh=False)
    bar.close()
    return loss_sum / count
