"""Training: it learns, it is deterministic, it resumes exactly, it refuses bad sample sets."""

from __future__ import annotations

import argparse
import copy
import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from evcatcher.commands import train as train_command
from services.infer import train as train_module
from services.infer.checkpoint import (
    Checkpoint,
    InputMismatchError,
    load_checkpoint,
    save_checkpoint,
)
from services.infer.loss import catcher_loss
from services.infer.model import build_model, make_spec
from services.infer.train import (
    TrainingError,
    best_path,
    evaluate,
    input_scale_for,
    learning_rate_at,
    train,
)
from shared.config import ModelSettings, TrainSettings
from shared.errors import EvcatcherError
from shared.sampleset import SampleSet, SampleSetError, save_sampleset

SIZE_PX = 32


def blob_samples(
    n: int, *, seed: int, size_px: int = SIZE_PX, channels: int = 1, representation: str = "behi"
) -> SampleSet:
    """Binary images of one disc: its column encodes x_m, its radius encodes ttc_s."""
    rng = np.random.default_rng(seed)
    x_m = rng.uniform(-0.3, 0.3, n)
    ttc_s = rng.uniform(0.05, 0.35, n)
    rows, cols = np.mgrid[0:size_px, 0:size_px]
    centre = (x_m / 0.4 + 1.0) / 2.0 * (size_px - 1)
    radius = 1.5 + size_px / 6.0 * (1.0 - ttc_s / 0.4)
    inside = (cols[None] - centre[:, None, None]) ** 2 + (rows[None] - size_px / 2) ** 2
    images = (inside <= radius[:, None, None] ** 2).astype(np.uint8)
    shots = max(1, n // 4)
    return SampleSet(
        inputs=np.repeat(images[:, None], channels, axis=1),
        t_s=0.3 - ttc_s,
        elapsed_s=0.3 - ttc_s,
        x_m=x_m,
        ttc_s=ttc_s,
        shot=(np.arange(n) % shots).astype(np.int32),
        impact_x_m=np.zeros(shots),
        impact_t_s=np.full(shots, 0.3),
        speed_mps=np.full(shots, 10.0),
        meta={"representation": representation, "source": "test blobs"},
    )


def _settings(epochs: int, seed: int = 0, schedule: str = "constant") -> TrainSettings:
    return TrainSettings(
        epochs=epochs,
        learning_rate=2e-3,
        batch_size=8,
        seed=seed,
        threads=1,
        lr_schedule=schedule,
    )


def _run(
    samples: SampleSet,
    out: Path,
    *,
    epochs: int,
    seed: int = 0,
    resume_path: Path | None = None,
    val: SampleSet | None = None,
    model_settings: ModelSettings | None = None,
    schedule: str = "constant",
) -> None:
    train(
        samples,
        out_path=out,
        train_settings=_settings(epochs, seed, schedule),
        model_settings=model_settings,
        val=val,
        resume_path=resume_path,
        progress=False,
        log=lambda _: None,
    )


def test_a_tiny_model_overfits_a_few_samples() -> None:
    samples = blob_samples(8, seed=1)
    spec = make_spec(ModelSettings(), representation="behi", in_channels=1, input_size_px=SIZE_PX)
    torch.manual_seed(0)
    model = build_model(spec)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    inputs = torch.from_numpy(samples.inputs.astype(np.float32))
    x_true = torch.from_numpy(samples.x_m.astype(np.float32))
    ttc_true = torch.from_numpy(samples.ttc_s.astype(np.float32))
    l1 = []
    for _ in range(40):
        terms = catcher_loss(model(inputs), x_true, ttc_true, x_scale_m=0.4, ttc_scale_s=0.4)
        optimizer.zero_grad()
        terms.total.backward()  # type: ignore[no-untyped-call]
        optimizer.step()
        l1.append(float((terms.l1_x + terms.l1_ttc).detach()))
    # The L1 terms (the NLL may go negative as sigma shrinks) fall by at least 5x.
    assert l1[-1] < l1[0] / 5


def test_training_learns_held_out_blobs(tmp_path: Path) -> None:
    samples, val = blob_samples(96, seed=2), blob_samples(32, seed=3)
    reports = train(
        samples,
        out_path=tmp_path / "m.pt",
        train_settings=TrainSettings(epochs=6, learning_rate=3e-3, batch_size=16, threads=1),
        val=val,
        progress=False,
        log=lambda _: None,
    )
    assert [r.epoch for r in reports] == list(range(1, 7))
    first, last = reports[0], reports[-1]
    assert last.val_loss is not None
    assert first.val_loss is not None
    assert last.val_loss < first.val_loss
    # Predicting the mean gives |x| about 150 mm and |ttc| about 75 ms on these labels.
    assert last.val_x_error_mm is not None
    assert last.val_x_error_mm < 75.0
    assert last.val_ttc_error_ms is not None
    assert last.val_ttc_error_ms < 50.0
    # The best validation epoch is kept beside the latest.
    best = load_checkpoint(best_path(tmp_path / "m.pt"))
    losses = [r.val_loss for r in reports]
    assert best.epoch == 1 + losses.index(min(losses))


def test_same_seed_gives_identical_weights(tmp_path: Path) -> None:
    samples = blob_samples(24, seed=4)
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        _run(samples, tmp_path / f"{name}.pt", epochs=1, seed=seed)
    a, b, c = (load_checkpoint(tmp_path / f"{n}.pt").model_state for n in "abc")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_resume_after_one_epoch_equals_two_epochs_straight(tmp_path: Path) -> None:
    samples = blob_samples(28, seed=6)  # 28 = 3 full batches of 8 and one of 4
    _run(samples, tmp_path / "straight.pt", epochs=2)
    _run(samples, tmp_path / "part.pt", epochs=1)
    _run(samples, tmp_path / "part.pt", epochs=2, resume_path=tmp_path / "part.pt")
    straight, resumed = (
        load_checkpoint(tmp_path / "straight.pt"),
        load_checkpoint(tmp_path / "part.pt"),
    )
    assert resumed.epoch == straight.epoch == 2
    assert all(
        torch.equal(straight.model_state[k], resumed.model_state[k]) for k in straight.model_state
    )
    assert [h["train_loss"] for h in resumed.history] == [h["train_loss"] for h in straight.history]


def test_the_cosine_schedule_falls_from_the_learning_rate_to_zero() -> None:
    constant, cosine = _settings(3), _settings(3, schedule="cosine")
    assert [learning_rate_at(constant, step, 40) for step in (0, 20, 39)] == [2e-3] * 3
    rates = [learning_rate_at(cosine, step, 40) for step in range(40)]
    assert rates[0] == pytest.approx(2e-3)
    assert rates[20] == pytest.approx(1e-3)
    assert rates[-1] == pytest.approx(2e-3 * 0.5 * (1 + np.cos(np.pi * 39 / 40)))
    assert all(later < earlier for earlier, later in itertools.pairwise(rates))


def test_training_follows_the_cosine_schedule_and_resumes_on_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    samples = blob_samples(28, seed=6)  # 4 batches of 8 per epoch
    _run(samples, tmp_path / "straight.pt", epochs=2, schedule="cosine")
    straight = load_checkpoint(tmp_path / "straight.pt")
    assert straight.optimizer_state is not None
    last_lr = straight.optimizer_state["param_groups"][0]["lr"]
    assert last_lr == pytest.approx(learning_rate_at(straight.train, 7, 8))
    constant = tmp_path / "constant.pt"
    _run(samples, constant, epochs=2)
    assert not torch.equal(
        straight.model_state["head.weight"], load_checkpoint(constant).model_state["head.weight"]
    )

    # The same run killed once its first epoch is saved, then resumed, ends where it did.
    def save_then_stop(path: Path, checkpoint: Checkpoint) -> None:
        save_checkpoint(path, checkpoint)
        raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "save_checkpoint", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        _run(samples, tmp_path / "part.pt", epochs=2, schedule="cosine")
    monkeypatch.undo()
    assert load_checkpoint(tmp_path / "part.pt").epoch == 1
    _run(
        samples, tmp_path / "part.pt", epochs=2, schedule="cosine", resume_path=tmp_path / "part.pt"
    )
    resumed = load_checkpoint(tmp_path / "part.pt")
    assert all(
        torch.equal(straight.model_state[k], resumed.model_state[k]) for k in resumed.model_state
    )
    with pytest.raises(TrainingError, match="cosine schedule spans the run's epochs"):
        _run(
            samples,
            tmp_path / "part.pt",
            epochs=3,
            schedule="cosine",
            resume_path=tmp_path / "part.pt",
        )
    with pytest.raises(TrainingError, match="lr_schedule is constant"):
        _run(samples, tmp_path / "part.pt", epochs=2, resume_path=tmp_path / "part.pt")


def test_resume_refuses_other_training_settings(tmp_path: Path) -> None:
    samples = blob_samples(16, seed=7)
    _run(samples, tmp_path / "m.pt", epochs=1)
    other = TrainSettings(epochs=2, learning_rate=1e-3, batch_size=8, threads=1)
    with pytest.raises(TrainingError, match="learning_rate"):
        train(
            samples,
            out_path=tmp_path / "m.pt",
            train_settings=other,
            resume_path=tmp_path / "m.pt",
            progress=False,
        )


def test_a_checkpoint_carries_its_config(tmp_path: Path) -> None:
    samples = blob_samples(16, seed=8)
    settings = ModelSettings(variant="paper", elapsed_input=True)
    train(
        samples,
        out_path=tmp_path / "m.pt",
        train_settings=_settings(1, seed=9),
        model_settings=settings,
        progress=False,
        log=lambda _: None,
    )
    checkpoint = load_checkpoint(tmp_path / "m.pt")
    spec = checkpoint.spec
    assert spec.settings == settings
    assert spec.widths == (64, 128, 128, 128)
    assert (spec.representation, spec.in_channels, spec.input_size_px) == ("behi", 1, SIZE_PX)
    assert spec.input_scale == 1.0
    assert checkpoint.train == _settings(1, seed=9)
    assert checkpoint.epoch == 1
    assert checkpoint.optimizer_state is not None
    assert checkpoint.optimizer_state["state"]
    assert checkpoint.rng_loader is not None
    assert checkpoint.rng_torch is not None
    assert checkpoint.sampleset_meta["source"] == "test blobs"
    assert len(checkpoint.history) == 1


def test_vary_thickness_draws_the_chosen_balls_a_pixel_thicker_or_thinner() -> None:
    from services.infer.train import vary_thickness

    images = torch.from_numpy(blob_samples(400, seed=20, channels=2).inputs.astype(np.float32))
    torch.manual_seed(0)
    out = vary_thickness(images, 0.5)
    assert vary_thickness(images, 0.0) is images
    lit_in, lit_out = images.sum(dim=(1, 2, 3)), out.sum(dim=(1, 2, 3))
    unchanged = torch.tensor([torch.equal(a, b) for a, b in zip(images, out, strict=True)])
    thicker, thinner = lit_out > lit_in, lit_out < lit_in
    # About half changed, half of those each way; nothing changed both ways.
    assert 0.4 < float(unchanged.float().mean()) < 0.6
    assert 0.15 < float(thicker.float().mean()) < 0.35
    assert 0.15 < float(thinner.float().mean()) < 0.35
    # Still binary; a dilated disc keeps every pixel, a thinned one only loses edge pixels.
    assert set(torch.unique(out).tolist()) <= {0.0, 1.0}
    assert bool((out[thicker] >= images[thicker]).all())
    assert bool((out[thinner] <= images[thinner]).all())
    lit = images[thinner] > 0  # inside: lit with 4 lit neighbours (none beyond the image)
    inside = lit.clone()
    inside[..., 1:, :] &= lit[..., :-1, :]
    inside[..., :-1, :] &= lit[..., 1:, :]
    inside[..., :, 1:] &= lit[..., :, :-1]
    inside[..., :, :-1] &= lit[..., :, 1:]
    inside[..., [0, -1], :] = False
    inside[..., :, [0, -1]] = False
    assert bool((out[thinner][inside] == 1).all())
    # Both channels alike, and the RNG decides: the same seed gives the same inputs.
    assert torch.equal(out[:, 0], out[:, 1])
    torch.manual_seed(0)
    assert torch.equal(vary_thickness(images, 0.5), out)


def test_thickness_augment_trains_and_refuses_inputs_that_are_not_binary(tmp_path: Path) -> None:
    settings = _settings(1).model_copy(update={"thickness_augment": 0.5})
    train(
        blob_samples(16, seed=21),
        out_path=tmp_path / "m.pt",
        train_settings=settings,
        progress=False,
        log=lambda _: None,
    )
    assert load_checkpoint(tmp_path / "m.pt").train.thickness_augment == 0.5
    volume = blob_samples(16, seed=22, channels=20, representation="volume")
    with pytest.raises(TrainingError, match="'volume' inputs are not binary"):
        train(
            volume,
            out_path=tmp_path / "v.pt",
            train_settings=settings,
            progress=False,
            log=lambda _: None,
        )


def test_another_representation_or_size_gives_a_clear_error(tmp_path: Path) -> None:
    _run(blob_samples(16, seed=10), tmp_path / "m.pt", epochs=1)
    volume = blob_samples(16, seed=11, channels=20, representation="volume")
    with pytest.raises(InputMismatchError, match="trained on behi 1x32x32, got volume 20x32x32"):
        _run(volume, tmp_path / "m.pt", epochs=2, resume_path=tmp_path / "m.pt")
    with pytest.raises(InputMismatchError, match=r"validation sample set: .* got behi 1x48x48"):
        _run(
            blob_samples(16, seed=12),
            tmp_path / "n.pt",
            epochs=1,
            val=blob_samples(8, seed=13, size_px=48),
        )


def test_a_sample_set_without_labels_is_rejected(tmp_path: Path) -> None:
    samples = blob_samples(16, seed=14)
    samples.ttc_s[3] = np.nan
    with pytest.raises(SampleSetError, match="ttc_s"):
        _run(samples, tmp_path / "m.pt", epochs=1)
    assert not (tmp_path / "m.pt").exists()
    elapsed = blob_samples(16, seed=15)
    elapsed.elapsed_s[0] = np.nan
    with pytest.raises(SampleSetError, match="elapsed_s"):
        _run(elapsed, tmp_path / "m.pt", epochs=1, model_settings=ModelSettings(elapsed_input=True))


def test_input_scale_maps_raw_inputs_to_unit_range() -> None:
    bits = np.zeros((3, 1, 4, 4), dtype=np.uint8)
    bits[0, 0, 1, 1] = 1
    assert input_scale_for(bits) == 1.0
    assert input_scale_for(bits * 200) == pytest.approx(1 / 255)
    volume = np.zeros((600, 2, 4, 4), dtype=np.float16)
    volume[550, 1, 2, 2] = -4.0  # beyond the first scan chunk, and negative
    assert input_scale_for(volume) == pytest.approx(0.25)


def test_evaluate_reports_errors_in_mm_and_ms(tmp_path: Path) -> None:
    samples = blob_samples(16, seed=16)
    spec = make_spec(ModelSettings(), representation="behi", in_channels=1, input_size_px=SIZE_PX)
    model = build_model(spec)
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()  # predicts x = 0 m, ttc = 0 s for every input
    result = evaluate(model, samples)
    assert result.x_error_mm == pytest.approx(1e3 * np.abs(samples.x_m).mean(), rel=1e-5)
    assert result.ttc_error_ms == pytest.approx(1e3 * samples.ttc_s.mean(), rel=1e-5)


def test_the_train_command_trains_and_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    save_sampleset(tmp_path / "train.npz", blob_samples(16, seed=17))
    save_sampleset(tmp_path / "val.npz", blob_samples(8, seed=18))
    parser = argparse.ArgumentParser()
    train_command.register(parser)
    common = ["--samples", str(tmp_path / "train.npz"), "--val", str(tmp_path / "val.npz")]
    common += ["--out", str(tmp_path / "m.pt"), "--lr", "1e-3", "--batch", "8", "--no-progress"]
    args = parser.parse_args([*common, "--epochs", "1", "--seed", "3", "--variant", "light"])
    assert args.run(args) == 0
    out = capsys.readouterr().out
    assert "epoch 1/1" in out
    assert "|x|" in out
    assert " mm" in out
    assert " ms" in out
    args = parser.parse_args([*common, "--epochs", "2", "--resume", str(tmp_path / "m.pt")])
    assert args.run(args) == 0
    checkpoint = load_checkpoint(tmp_path / "m.pt")
    assert checkpoint.epoch == 2
    assert checkpoint.train.seed == 3
    args = parser.parse_args(
        [*common, "--epochs", "3", "--variant", "paper", "--resume", str(tmp_path / "m.pt")]
    )
    with pytest.raises(EvcatcherError, match="model settings"):
        args.run(args)
    args = parser.parse_args([*common, "--epochs", "0"])
    with pytest.raises(EvcatcherError, match="epochs"):
        args.run(args)
    args = parser.parse_args([*common, "--epochs", "1", "--lr-schedule", "cosine"])
    assert args.run(args) == 0
    assert load_checkpoint(tmp_path / "m.pt").train.lr_schedule == "cosine"
    with pytest.raises(SystemExit):
        parser.parse_args([*common, "--lr-schedule", "step"])


def test_init_starts_from_the_checkpoints_weights_with_a_new_optimiser(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    samples = blob_samples(16, seed=11)
    _run(samples, tmp_path / "base.pt", epochs=1, seed=3)
    base = load_checkpoint(tmp_path / "base.pt")
    seen: list[tuple[dict[str, torch.Tensor], int]] = []
    original = train_module._train_epoch

    def spy(model: torch.nn.Module, **kwargs: object) -> float:
        optimizer = kwargs["optimizer"]
        assert isinstance(optimizer, torch.optim.Optimizer)
        state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        seen.append((state, len(optimizer.state)))
        return original(model, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(train_module, "_train_epoch", spy)
    train(
        blob_samples(16, seed=12),
        out_path=tmp_path / "tuned.pt",
        train_settings=_settings(1, seed=5),
        init_path=tmp_path / "base.pt",
        progress=False,
        log=lambda _: None,
    )
    first_state, optimiser_entries = seen[0]
    assert all(torch.equal(first_state[k], base.model_state[k]) for k in base.model_state)
    assert optimiser_entries == 0  # a fresh Adam: no moments carried over
    tuned = load_checkpoint(tmp_path / "tuned.pt")
    assert tuned.epoch == 1
    assert tuned.spec == base.spec
    assert not all(torch.equal(tuned.model_state[k], base.model_state[k]) for k in base.model_state)


def test_init_refuses_another_input_shape_and_other_settings(tmp_path: Path) -> None:
    _run(blob_samples(16, seed=13), tmp_path / "base.pt", epochs=1)
    with pytest.raises(EvcatcherError, match=r"base\.pt"):
        train(
            blob_samples(16, seed=14, size_px=48),
            out_path=tmp_path / "tuned.pt",
            train_settings=_settings(1),
            init_path=tmp_path / "base.pt",
            progress=False,
        )
    with pytest.raises(TrainingError, match="other settings"):
        train(
            blob_samples(16, seed=14),
            out_path=tmp_path / "tuned.pt",
            train_settings=_settings(1),
            model_settings=ModelSettings(variant="paper"),
            init_path=tmp_path / "base.pt",
            progress=False,
        )
    with pytest.raises(TrainingError, match="exclude"):
        train(
            blob_samples(16, seed=14),
            out_path=tmp_path / "tuned.pt",
            train_settings=_settings(2),
            init_path=tmp_path / "base.pt",
            resume_path=tmp_path / "base.pt",
            progress=False,
        )


def test_init_may_add_the_presence_head_and_keeps_the_other_outputs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Fine-tuning a model without a presence head into one with it (the shipped model on
    flights and negatives): every weight carried over, the two new outputs start at zero."""
    samples = blob_samples(16, seed=21)
    _run(samples, tmp_path / "base.pt", epochs=1, seed=3)
    base = load_checkpoint(tmp_path / "base.pt")
    assert not base.spec.settings.presence_head
    seen: list[torch.nn.Module] = []
    original = train_module._train_epoch

    def spy(model: torch.nn.Module, **kwargs: object) -> float:
        if not seen:
            seen.append(copy.deepcopy(model))
        return original(model, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(train_module, "_train_epoch", spy)
    grown = base.spec.settings.model_copy(update={"presence_head": True})
    train(
        samples,
        out_path=tmp_path / "tuned.pt",
        train_settings=_settings(1, seed=5),
        model_settings=grown,
        init_path=tmp_path / "base.pt",
        progress=False,
        log=lambda _: None,
    )
    start = seen[0].state_dict()
    for name, tensor in base.model_state.items():
        if name.startswith("head."):
            assert torch.equal(start[name][:3], tensor), name
            assert not start[name][3:].any(), name
        else:
            assert torch.equal(start[name], tensor), name
    old = build_model(base.spec)
    old.load_state_dict(base.model_state)
    old.eval()
    seen[0].eval()
    inputs = torch.from_numpy(samples.inputs[:4].astype(np.float32))
    elapsed = torch.from_numpy(samples.elapsed_s[:4].astype(np.float32))
    with torch.no_grad():
        before, after = old(inputs, elapsed), seen[0](inputs, elapsed)
    assert after.shape == (4, 5)
    assert torch.allclose(after[:, :3], before, atol=1e-6)
    assert torch.allclose(torch.sigmoid(after[:, 4]), torch.full((4,), 0.5))
    assert load_checkpoint(tmp_path / "tuned.pt").spec.settings.presence_head
    with pytest.raises(TrainingError, match="presence-head"):
        train(
            samples,
            out_path=tmp_path / "other.pt",
            train_settings=_settings(1),
            model_settings=grown.model_copy(update={"coord_channels": True}),
            init_path=tmp_path / "base.pt",
            progress=False,
        )
