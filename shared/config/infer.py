"""The prediction network, its training and the infer service."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from shared.config.base import Settings


class ModelSettings(Settings):
    """The prediction network: its variant, what it is fed, and how its outputs are scaled."""

    # "paper": 1 -> 64 -> 128 -> 128 -> 128 (370,947 parameters); "light": 1 -> 16 -> 32 -> 64 -> 64.
    variant: Literal["paper", "light"] = "light"
    # Feed the time since the BEHI began into the head (a since-trigger BEHI hides speed).
    elapsed_input: bool = False
    # Ours: two extra input channels holding each pixel's normalised (x, y) (CoordConv), so
    # the convolutions know where in the image a trail lies.
    coord_channels: bool = False
    # "pool": global average pool before the linear head (the paper); "flatten": the last
    # feature map flattened into the head, which keeps where the trail is.
    head: Literal["pool", "flatten"] = "pool"
    # Ours (needs elapsed_input): the head predicts the impact time since the input began, a
    # constant over a shot's since-trigger BEHIs, and ttc = that - elapsed.
    ttc_from_impact: bool = False

    @model_validator(mode="after")
    def _impact_needs_elapsed(self) -> ModelSettings:
        if self.ttc_from_impact and not self.elapsed_input:
            raise ValueError("ttc_from_impact needs elapsed_input")
        return self

    # The network predicts x / x_scale_m and ttc / ttc_scale_s (order-one numbers).
    x_scale_m: float = Field(0.4, gt=0, le=10.0)
    ttc_scale_s: float = Field(0.4, gt=0, le=10.0)
    # sigma = softplus(.) * x_scale_m + sigma_floor_m keeps 1 / sigma^2 finite in the estimator.
    sigma_floor_m: float = Field(0.001, gt=0, le=0.1)
    # Ours: the head also predicts the TTC's sigma and a ball-present logit, trained on
    # negatives (inputs with no incoming ball), so a model knows when it sees no flight.
    # Off: the paper's three outputs (x, sigma, TTC); presence then reads 1.
    presence_head: bool = False


class TrainSettings(Settings):
    """Training of the prediction network (the paper: 100 epochs, 2e-4, batch 16)."""

    epochs: int = Field(100, ge=1, le=100_000)
    learning_rate: float = Field(2e-4, gt=0, le=1.0)
    batch_size: int = Field(16, ge=1, le=4096)
    seed: int = Field(0, ge=0)
    threads: int = Field(2, ge=1, le=256)
    # Weight of the Gaussian NLL term (the paper's lambda).
    nll_weight: float = Field(0.1, ge=0, le=100.0)
    # Weight of the presence head's binary cross-entropy (models with presence_head): about
    # the size of the L1 terms, so that refusing a negative matters as much as x on a flight.
    presence_weight: float = Field(1.0, ge=0, le=100.0)
    # constant: the paper's fixed learning rate; cosine: it falls from learning_rate to 0 over
    # the `epochs`, step by step (steadier last epochs, so no need to pick one by validation).
    lr_schedule: Literal["constant", "cosine"] = "constant"
    # The share of training inputs whose ball is drawn one pixel thicker or thinner (binary
    # inputs only; services/infer/train.py `vary_thickness`): half of them dilated, half
    # with half their edge pixels dropped, labels unchanged. How many pixels a ball lights
    # depends on the sensor (events per edge, bandwidth), not on how near it is.
    thickness_augment: float = Field(0.0, ge=0, le=1.0)


class InferSettings(Settings):
    """The live inference runtime: which engine runs which model file, on how many threads."""

    runtime: Literal["torch", "onnx"] = "onnx"
    # A .pt checkpoint for runtime "torch", an exported .onnx for runtime "onnx".
    model_path: str = Field("models/behi.onnx", min_length=1)
    threads: int = Field(2, ge=1, le=256)
