"""Calibrated sigmas and the presence head: losses, calibration, checkpoints, runtimes, eval."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from evcatcher.cli import main as cli_main
from services.infer.calibrate import (
    TARGET_1_SIGMA,
    TARGET_2_SIGMA,
    CalibrationError,
    coverage,
    fit_sigma_map,
    fit_sigma_scale,
)
from services.infer.checkpoint import Calibration, Checkpoint, load_checkpoint, save_checkpoint
from services.infer.export import export_onnx
from services.infer.loss import catcher_loss
from services.infer.model import (
    PRESENCE_LOGIT,
    SIGMA_TTC_FLOOR_S,
    SIGMA_TTC_S,
    build_model,
    make_spec,
)
from services.infer.runtime import load_predictor
from services.infer.train import train
from shared.config import ModelSettings, TrainSettings
from shared.sampleset import (
    SampleSet,
    SampleSetError,
    concat_samplesets,
    load_sampleset,
    save_sampleset,
)
from tests.test_train import SIZE_PX, blob_samples

HEAD = ModelSettings(presence_head=True)


def noise_negatives(n: int, *, seed: int, windows: int = 4) -> SampleSet:
    """Sparse random pixels, no disc: not present, labels 0 (as `dataset negatives` makes)."""
    rng = np.random.default_rng(seed)
    inputs = (rng.random((n, 1, SIZE_PX, SIZE_PX)) < 0.02).astype(np.uint8)
    t_s = np.tile(np.arange(1, n // windows + 2) * 0.01, windows)[:n]
    return SampleSet(
        inputs=inputs,
        t_s=t_s,
        elapsed_s=t_s.copy(),
        x_m=np.zeros(n),
        ttc_s=np.zeros(n),
        shot=(np.arange(n) // math.ceil(n / windows)).astype(np.int32),
        impact_x_m=np.zeros(windows),
        impact_t_s=np.zeros(windows),
        speed_mps=np.full(windows, np.nan),
        present=np.zeros(n, dtype=bool),
        meta={"representation": "behi", "shot_kinds": ["noise"] * windows},
    )


def test_the_presence_heads_loss_has_its_known_terms() -> None:
    # Two flights and one negative, in normalised units (scales 1): x error 0.1 and 0.3 with
    # sigma 0.1; TTC error 0.2 with sigma 0.2 on both; the negative's x error is huge.
    prediction = torch.tensor(
        [
            [0.1, 0.1, 0.2, 0.2, 2.0],
            [0.3, 0.1, 0.2, 0.2, 0.0],
            [9.0, 0.1, 9.0, 0.2, -1.0],
        ],
        requires_grad=True,
    )
    zeros = torch.zeros(3)
    present = torch.tensor([1.0, 1.0, 0.0])
    terms = catcher_loss(prediction, zeros, zeros, x_scale_m=1.0, ttc_scale_s=1.0, present=present)
    names = ("l1_x", "l1_ttc", "nll", "nll_ttc", "presence", "total")
    values = {name: float(getattr(terms, name).detach()) for name in names}
    assert values["l1_x"] == pytest.approx(0.2)
    assert values["l1_ttc"] == pytest.approx(0.2)
    nll_x = np.mean([math.log(0.1) + 0.1**2 / 0.02, math.log(0.1) + 0.3**2 / 0.02])
    assert values["nll"] == pytest.approx(nll_x, rel=1e-6)
    assert values["nll_ttc"] == pytest.approx(math.log(0.2) + 0.5, rel=1e-6)
    # BCE with logits: softplus(-z) for target 1, softplus(z) for target 0.
    bce = (math.log1p(math.exp(-2.0)) + math.log1p(1.0) + math.log1p(math.exp(-1.0))) / 3
    assert values["presence"] == pytest.approx(bce, rel=1e-6)
    expected = 0.2 + 0.2 + 0.1 * (nll_x + math.log(0.2) + 0.5) + bce
    assert values["total"] == pytest.approx(expected, rel=1e-6)
    # A negative teaches only its presence: no gradient reaches its x, sigma or TTC.
    terms.total.backward()  # type: ignore[no-untyped-call]
    assert prediction.grad is not None
    assert torch.all(prediction.grad[2, :4] == 0)
    assert float(prediction.grad[2, 4]) != 0


def test_a_three_column_prediction_keeps_the_papers_loss() -> None:
    prediction = torch.tensor([[0.1, 0.1, 0.2], [0.3, 0.1, 0.2]])
    zeros = torch.zeros(2)
    terms = catcher_loss(prediction, zeros, zeros, x_scale_m=1.0, ttc_scale_s=1.0)
    assert float(terms.presence) == 0.0
    assert float(terms.nll_ttc) == 0.0
    assert float(terms.total) == pytest.approx(0.4 + 0.1 * float(terms.nll))


def test_the_presence_head_adds_two_columns_with_a_floored_ttc_sigma() -> None:
    spec = make_spec(HEAD, representation="behi", in_channels=1, input_size_px=SIZE_PX)
    model = build_model(spec).eval()
    out = model(torch.zeros(4, 1, SIZE_PX, SIZE_PX))
    assert out.shape == (4, 5)
    assert torch.all(out[:, SIGMA_TTC_S] > SIGMA_TTC_FLOOR_S)
    paper = make_spec(ModelSettings(), representation="behi", in_channels=1, input_size_px=SIZE_PX)
    assert build_model(paper).eval()(torch.zeros(4, 1, SIZE_PX, SIZE_PX)).shape == (4, 3)


@pytest.mark.parametrize("scale", [0.3, 2.5, 40.0])
def test_the_calibration_fit_recovers_a_known_scale(scale: float) -> None:
    rng = np.random.default_rng(7)
    sigma = rng.uniform(0.001, 0.02, 20_000)
    errors = rng.normal(0.0, scale * sigma)
    fitted = fit_sigma_scale(errors, sigma)
    assert fitted == pytest.approx(scale, rel=0.03)
    one, two = coverage(errors, fitted * sigma)
    assert one == pytest.approx(TARGET_1_SIGMA, abs=0.01)
    assert two == pytest.approx(TARGET_2_SIGMA, abs=0.01)


def test_the_calibration_fit_finds_a_floor_the_network_lacks_and_none_where_it_has_none() -> None:
    rng = np.random.default_rng(8)
    sigma = np.exp(rng.uniform(np.log(0.0005), np.log(0.02), 40_000))
    # Errors of spread sqrt((2 sigma)^2 + (4 mm)^2): the surest inputs are wrong by ~4 mm.
    errors = rng.normal(0.0, np.hypot(2.0 * sigma, 0.004))
    fitted = fit_sigma_map(errors, sigma)
    assert fitted.power == 1.0
    assert fitted.scale == pytest.approx(2.0, rel=0.15)
    assert fitted.floor == pytest.approx(0.004, rel=0.25)
    one, two = coverage(errors, np.hypot(fitted.scale * sigma, fitted.floor))
    assert one == pytest.approx(TARGET_1_SIGMA, abs=0.01)
    assert two == pytest.approx(TARGET_2_SIGMA, abs=0.01)
    # A scale alone: no floor earns its place.
    plain = rng.normal(0.0, 3.0 * sigma)
    fitted = fit_sigma_map(plain, sigma)
    assert fitted.scale == pytest.approx(3.0, rel=0.05)
    assert fitted.floor < 0.1 * float(np.median(sigma))
    assert fitted.power == 1.0


def test_the_calibration_fit_finds_sigmas_that_grow_slower_than_the_errors() -> None:
    rng = np.random.default_rng(9)
    sigma = np.exp(rng.uniform(np.log(0.001), np.log(0.03), 40_000))
    ref = float(np.median(sigma))
    errors = rng.normal(0.0, 1.5 * ref * (sigma / ref) ** 2.0)
    fitted = fit_sigma_map(errors, sigma)
    assert fitted.power == 2.0
    calibration = Calibration(
        sigma_x_scale=fitted.scale,
        sigma_x_floor_m=fitted.floor,
        sigma_x_power=fitted.power,
        sigma_x_ref_m=fitted.ref,
    )
    one, two = coverage(errors, calibration.x_sigma(sigma))
    assert one == pytest.approx(TARGET_1_SIGMA, abs=0.01)
    assert two == pytest.approx(TARGET_2_SIGMA, abs=0.01)


def test_the_calibration_fit_needs_enough_errors() -> None:
    with pytest.raises(CalibrationError, match="at least 10"):
        fit_sigma_scale(np.ones(5), np.ones(5))


def test_negatives_round_trip_and_join_flights(tmp_path: Path) -> None:
    flights, negatives = blob_samples(16, seed=1), noise_negatives(12, seed=2, windows=3)
    save_sampleset(tmp_path / "flights.npz", flights)
    save_sampleset(tmp_path / "negatives.npz", negatives)
    # A set of flights only is still written (and read) as version 1.
    assert load_sampleset(tmp_path / "flights.npz").present is None
    joined = concat_samplesets(
        [load_sampleset(tmp_path / "flights.npz"), load_sampleset(tmp_path / "negatives.npz")]
    )
    save_sampleset(tmp_path / "joined.npz", joined)
    back = load_sampleset(tmp_path / "joined.npz")
    assert back.presence().sum() == 16
    assert back.shot_kinds() == ["flight"] * 4 + ["noise"] * 3
    assert len(back.flights()) == 16
    assert len(back.negatives("noise")) == 12
    assert back.negatives("noise").present is not None
    assert not back.negatives("noise").presence().any()
    broken = SampleSet(**{**vars(negatives), "present": np.zeros(3, dtype=bool)})
    with pytest.raises(SampleSetError, match="present has shape"):
        broken.validate()


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A presence-head model trained on blobs and noise windows, calibrated on held-out ones."""
    tmp_path = tmp_path_factory.mktemp("presence-model")
    samples = concat_samplesets([blob_samples(96, seed=2), noise_negatives(64, seed=5, windows=8)])
    val = concat_samplesets([blob_samples(48, seed=3), noise_negatives(16, seed=6, windows=4)])
    out = tmp_path / "m.pt"
    train(
        samples,
        out_path=out,
        train_settings=TrainSettings(epochs=8, learning_rate=3e-3, batch_size=16, threads=1),
        model_settings=HEAD,
        val=val,
        progress=False,
        log=lambda _: None,
    )
    return out


def test_training_with_negatives_calibrates_and_flags_them(tmp_path: Path, trained: Path) -> None:
    path = trained
    checkpoint = load_checkpoint(path)
    assert checkpoint.calibration is not None
    assert checkpoint.calibration.n_inputs == 48
    # Fitted on the validation flights, the scaled sigmas cover them as a Gaussian's would
    # (48 inputs: a share moves in steps of 2 %).
    one, two = checkpoint.calibration.coverage_x
    assert abs(one - TARGET_1_SIGMA) < 0.08
    assert abs(two - TARGET_2_SIGMA) < 0.06
    predictor = load_predictor(path, "torch", threads=1)
    flights, negatives = blob_samples(32, seed=9), noise_negatives(32, seed=10)
    seen = predictor.predict_full(flights.inputs, flights.elapsed_s)
    empty = predictor.predict_full(negatives.inputs, negatives.elapsed_s)
    assert np.mean(seen.presence > 0.5) > 0.9
    assert np.mean(empty.presence < 0.5) > 0.9
    assert np.all(seen.sigma_ttc_s > 0)
    # Both runtimes apply the stored scales: the torch one against the raw network.
    model = build_model(checkpoint.spec)
    model.load_state_dict(checkpoint.model_state)
    raw = model.eval()(torch.from_numpy(flights.inputs.astype(np.float32))).detach().numpy()
    scale = checkpoint.calibration
    x_ref, ttc_ref = scale.sigma_x_ref_m, scale.sigma_ttc_ref_s
    x_based = x_ref * (raw[:, 1] / x_ref) ** scale.sigma_x_power
    ttc_based = ttc_ref * (raw[:, 3] / ttc_ref) ** scale.sigma_ttc_power
    x_sigma = np.hypot(x_based * scale.sigma_x_scale, scale.sigma_x_floor_m)
    ttc_sigma = np.hypot(ttc_based * scale.sigma_ttc_scale, scale.sigma_ttc_floor_s)
    np.testing.assert_allclose(seen.sigma_m, x_sigma, rtol=1e-5)
    np.testing.assert_allclose(seen.sigma_ttc_s, ttc_sigma, rtol=1e-5)
    np.testing.assert_allclose(seen.presence, 1 / (1 + np.exp(-raw[:, PRESENCE_LOGIT])), rtol=1e-5)
    onnx_path = export_onnx(path, tmp_path / "m.onnx")
    ort = load_predictor(onnx_path, "onnx", threads=1)
    assert ort.calibration == scale
    other = ort.predict_full(flights.inputs, flights.elapsed_s)
    for name in ("x_m", "sigma_m", "ttc_s", "sigma_ttc_s", "presence"):
        np.testing.assert_allclose(getattr(other, name), getattr(seen, name), rtol=1e-4, atol=1e-6)


def test_a_checkpoint_without_heads_or_calibration_predicts_as_the_network_does(
    tmp_path: Path,
) -> None:
    spec = make_spec(ModelSettings(), representation="behi", in_channels=1, input_size_px=SIZE_PX)
    torch.manual_seed(0)
    model = build_model(spec).eval()
    path = tmp_path / "old.pt"
    save_checkpoint(
        path, Checkpoint(spec=spec, train=TrainSettings(), model_state=model.state_dict())
    )
    # A file written before calibrations existed has no such entry at all.
    payload = torch.load(path, weights_only=True)
    del payload["calibration"]
    torch.save(payload, path)
    assert load_checkpoint(path).calibration is None
    inputs = blob_samples(8, seed=1).inputs
    raw = model(torch.from_numpy(inputs.astype(np.float32))).detach().numpy()
    for runtime, file in (("torch", path), ("onnx", export_onnx(path, tmp_path / "old.onnx"))):
        out = load_predictor(file, runtime, threads=1).predict_full(inputs)  # type: ignore[arg-type]
        np.testing.assert_allclose(out.sigma_m, raw[:, 1], rtol=1e-5)
        assert np.all(out.presence == 1.0)
        assert np.all(np.isnan(out.sigma_ttc_s))


def test_the_nominal_model_without_a_presence_head_still_loads_and_predicts_unchanged() -> None:
    root = Path(__file__).resolve().parents[1] / "models"
    predictor = load_predictor(root / "behi-nominal.onnx", "onnx", threads=1)
    assert predictor.calibration is None
    assert not predictor.spec.settings.presence_head
    size = predictor.spec.input_size_px
    inputs = np.zeros((2, predictor.spec.in_channels, size, size), np.uint8)
    out = predictor.predict_full(inputs, np.array([0.05, 0.1]))
    x_m, sigma_m, _ = predictor.predict(inputs, np.array([0.05, 0.1]))
    np.testing.assert_array_equal(out.x_m, x_m)
    np.testing.assert_array_equal(out.sigma_m, sigma_m)
    assert np.all(out.presence == 1.0)


def test_eval_reports_coverage_and_the_negatives_rail_moves(
    tmp_path: Path, trained: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = trained
    test = tmp_path / "test.npz"
    save_sampleset(test, blob_samples(40, seed=11))
    negatives = tmp_path / "negatives.npz"
    save_sampleset(negatives, noise_negatives(60, seed=12, windows=5))
    out = tmp_path / "report.md"
    args = ["eval", "--model", str(model), "--samples", str(test), "--negatives", str(negatives)]
    assert cli_main([*args, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "## Uncertainty: sigma coverage on the test flights" in printed
    rows = [line for line in printed.splitlines() if line.startswith("| behi (m.pt) |")]
    coverage_row = next(line for line in rows if "| all inputs | 40 |" in line)
    cells = [cell.strip() for cell in coverage_row.split("|")[1:-1]]
    assert all(cell.endswith("%") for cell in cells[3:7])
    refusal = next(line for line in rows if "| noise | 5 |" in line)
    # Four trigger modes, each "0 (5 no ball seen)": no rail move on a window of noise.
    assert refusal.count("0 (5 no ball seen)") == 4


def test_the_calibrate_command_refits_a_checkpoints_scales(
    tmp_path: Path, trained: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Flights whose errors the network's sigmas understate: a fresh, larger spread of blobs.
    val = tmp_path / "val.npz"
    save_sampleset(val, blob_samples(64, seed=21))
    out = tmp_path / "calibrated.pt"
    assert cli_main(["calibrate-sigma", str(trained), "--val", str(val), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "the network's own sigma_x covers" in printed
    assert "; ttc: x" in printed
    before, after = load_checkpoint(trained), load_checkpoint(out)
    assert after.calibration is not None
    assert after.calibration.n_inputs == 64
    assert after.calibration != before.calibration
    assert abs(after.calibration.coverage_x[0] - TARGET_1_SIGMA) < 0.07
    # The weights are the trained ones.
    for name, tensor in before.model_state.items():
        assert torch.equal(tensor, after.model_state[name])


def test_the_shipped_model_is_calibrated_and_sees_no_ball_in_an_empty_behi() -> None:
    root = Path(__file__).resolve().parents[1] / "models"
    for runtime, name in (("onnx", "behi.onnx"), ("torch", "behi.pt")):
        predictor = load_predictor(root / name, runtime, threads=1)  # type: ignore[arg-type]
        assert predictor.spec.settings.presence_head
        assert predictor.calibration is not None
        size = predictor.spec.input_size_px
        empty = np.zeros((3, predictor.spec.in_channels, size, size), np.uint8)
        out = predictor.predict_full(empty, np.array([0.05, 0.1, 0.2]))
        # Below estimate.min_presence (0.5): no trigger mode commits on an empty view.
        assert np.all(out.presence < 0.1), out.presence
        assert np.all(np.isfinite(out.sigma_ttc_s))
