"""A tiny model for plumbing checks: tests, the pipeline benchmark, a first deployment.

It is trained for a few steps on random bits, so its x is noise within a few centimetres of
the centre, but it has the real network's inputs and outputs, infers in a fraction of a
millisecond, and predicts TTCs that put the impact after the commit (about 0.35 s after the
trigger), as a trained model's do.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.infer.export import export_onnx
from services.infer.train import train
from shared.config import BehiSettings, ModelSettings, TrainSettings
from shared.sampleset import SampleSet

# The [estimate] settings a stack serving the smoke model needs where every shot must reach a
# rail command (benchmarks that time them, tests that count them): its TTCs and sigmas are
# noise, so no decision is dropped for coming late or refused for being unsure.
SMOKE_ESTIMATE = {"estimate.drop_late_decisions": "false", "estimate.max_x_std_m": "1000"}


def smoke_model(
    folder: Path, *, size_px: int, behis_per_shot: int = 12, channels: int | None = None
) -> Path:
    """Train and export a light BEHI model for (channels, size_px, size_px) inputs (by
    default as many channels as the default rig's BEHIs have); the .onnx path."""
    if channels is None:
        channels = BehiSettings().channels
    rng = np.random.default_rng(0)
    shots = 2
    t_s = np.tile(np.arange(1, behis_per_shot + 1) * 0.01, shots)
    n = t_s.size
    samples = SampleSet(
        inputs=(rng.random((n, channels, size_px, size_px)) < 0.05).astype(np.uint8),
        t_s=t_s,
        elapsed_s=t_s,
        x_m=rng.uniform(-0.02, 0.02, n),
        ttc_s=0.35 - t_s,
        shot=np.repeat(np.arange(shots, dtype=np.int32), behis_per_shot),
        impact_x_m=np.zeros(shots),
        impact_t_s=np.full(shots, 0.35),
        speed_mps=np.full(shots, 10.0),
        meta={"representation": "behi"},
    )
    folder.mkdir(parents=True, exist_ok=True)
    train(
        samples,
        out_path=folder / "smoke.pt",
        train_settings=TrainSettings(epochs=40, batch_size=8, learning_rate=1e-2),
        model_settings=ModelSettings(variant="light", elapsed_input=True, ttc_from_impact=True),
        progress=False,
        log=lambda _: None,
    )
    return export_onnx(folder / "smoke.pt", folder / "smoke.onnx")
