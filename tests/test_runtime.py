"""The torch and onnxruntime predictors: same numbers, same input checks."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Literal

import numpy as np
import onnx
import pytest
import torch

from evcatcher.commands.train import register_export
from evcatcher.testing.stack import TINY_SIZE_PX
from services.infer.checkpoint import (
    Checkpoint,
    CheckpointError,
    InputMismatchError,
    save_checkpoint,
)
from services.infer.export import export_onnx
from services.infer.model import build_model, make_spec
from services.infer.runtime import SPEC_KEY, PredictorError, load_predictor, predictor_from_settings
from shared.config import InferSettings, ModelSettings, TrainSettings
from shared.errors import EvcatcherError

SIZE_PX = 48


def _checkpoint(
    path: Path,
    *,
    variant: Literal["paper", "light"] = "light",
    elapsed: bool = False,
    channels: int = 1,
) -> Path:
    """An untrained model with non-trivial BatchNorm statistics, saved as a checkpoint."""
    settings = ModelSettings(variant=variant, elapsed_input=elapsed)
    spec = make_spec(settings, representation="behi", in_channels=channels, input_size_px=SIZE_PX)
    torch.manual_seed(11)
    model = build_model(spec)
    generator = torch.Generator().manual_seed(12)
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            assert module.running_mean is not None
            assert module.running_var is not None
            module.running_mean.copy_(torch.randn(module.num_features, generator=generator) * 0.1)
            module.running_var.copy_(torch.rand(module.num_features, generator=generator) + 0.5)
    save_checkpoint(
        path, Checkpoint(spec=spec, train=TrainSettings(), model_state=model.state_dict())
    )
    return path


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    root = tmp_path_factory.mktemp("models")
    out = {}
    for name, variant, elapsed in (
        ("light", "light", False),
        ("paper", "paper", False),
        ("elapsed", "light", True),
    ):
        pt = _checkpoint(root / f"{name}.pt", variant=variant, elapsed=elapsed)  # type: ignore[arg-type]
        out[name] = (pt, export_onnx(pt, root / f"{name}.onnx"))
    return out


@pytest.mark.parametrize("name", ["light", "paper", "elapsed"])
@pytest.mark.parametrize("batch", [1, 12])
def test_onnx_and_torch_agree(models: dict[str, tuple[Path, Path]], name: str, batch: int) -> None:
    pt, onnx_path = models[name]
    rng = np.random.default_rng(batch)
    inputs = (rng.random((batch, 1, SIZE_PX, SIZE_PX)) < 0.05).astype(np.uint8)
    elapsed_s = rng.uniform(0.0, 0.12, batch)
    eager = load_predictor(pt, "torch", threads=1).predict(inputs, elapsed_s)
    ort = load_predictor(onnx_path, "onnx", threads=1).predict(inputs, elapsed_s)
    for a, b in zip(eager, ort, strict=True):
        assert a.shape == b.shape == (batch,)
        assert a.dtype == np.float64
        np.testing.assert_allclose(a, b, atol=1e-4, rtol=0)
    # The outputs depend on the input, not only on the biases.
    assert np.ptp(eager[0]) > 0 or batch == 1


def test_float_and_uint8_inputs_give_the_same_prediction(
    models: dict[str, tuple[Path, Path]],
) -> None:
    predictor = load_predictor(models["light"][1], "onnx")
    bits = (np.random.default_rng(3).random((4, 1, SIZE_PX, SIZE_PX)) < 0.1).astype(np.uint8)
    for a, b in zip(
        predictor.predict(bits), predictor.predict(bits.astype(np.float16)), strict=True
    ):
        np.testing.assert_array_equal(a, b)


def test_elapsed_time_changes_the_prediction(models: dict[str, tuple[Path, Path]]) -> None:
    predictor = load_predictor(models["elapsed"][1], "onnx")
    inputs = np.zeros((2, 1, SIZE_PX, SIZE_PX), dtype=np.uint8)
    _, _, ttc_s = predictor.predict(inputs, np.array([0.0, 0.1]))
    assert ttc_s[0] != ttc_s[1]
    with pytest.raises(PredictorError, match="elapsed_s"):
        predictor.predict(inputs)
    with pytest.raises(PredictorError, match=r"shape \(3,\)"):
        predictor.predict(inputs, np.zeros(3))


@pytest.mark.parametrize("runtime", ["torch", "onnx"])
def test_wrong_input_shape_raises(
    models: dict[str, tuple[Path, Path]], runtime: Literal["torch", "onnx"]
) -> None:
    pt, onnx_path = models["light"]
    predictor = load_predictor(pt if runtime == "torch" else onnx_path, runtime)
    with pytest.raises(InputMismatchError, match="trained on behi 1x48x48, got 20x128x128"):
        predictor.predict(np.zeros((1, 20, 128, 128), dtype=np.float16))
    with pytest.raises(EvcatcherError, match="got an array of shape"):
        predictor.predict(np.zeros((1, SIZE_PX, SIZE_PX), dtype=np.uint8))
    with pytest.raises(EvcatcherError, match="got volume 1x48x48"):
        predictor.check("volume", 1, SIZE_PX)
    predictor.check("behi", 1, SIZE_PX)
    x_m, _, _ = predictor.predict(np.zeros((0, 1, SIZE_PX, SIZE_PX), dtype=np.uint8))
    assert x_m.shape == (0,)


def test_exported_onnx_carries_the_spec_and_a_dynamic_batch(
    models: dict[str, tuple[Path, Path]],
) -> None:
    graph = onnx.load(str(models["paper"][1]))
    assert graph.opset_import[0].version >= 17
    props = {p.key: p.value for p in graph.metadata_props}
    assert '"variant":"paper"' in props[SPEC_KEY]
    assert graph.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"


def test_model_files_are_checked(models: dict[str, tuple[Path, Path]], tmp_path: Path) -> None:
    pt, onnx_path = models["light"]
    with pytest.raises(CheckpointError, match="not found"):
        load_predictor(tmp_path / "missing.onnx", "onnx")
    with pytest.raises(CheckpointError, match="not a usable ONNX model"):
        load_predictor(pt, "onnx")
    with pytest.raises(CheckpointError, match="use runtime 'onnx'"):
        load_predictor(onnx_path, "torch")
    bare = onnx.load(str(onnx_path))
    del bare.metadata_props[:]
    onnx.save(bare, str(tmp_path / "bare.onnx"))
    with pytest.raises(CheckpointError, match="not exported by evcatcher"):
        load_predictor(tmp_path / "bare.onnx", "onnx")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"junk\.pt is not an evcatcher checkpoint"):
        load_predictor(tmp_path / "junk.pt", "torch")
    predictor = predictor_from_settings(
        InferSettings(runtime="onnx", model_path=str(onnx_path), threads=1)
    )
    assert predictor.spec.input_size_px == SIZE_PX


def test_a_model_file_from_another_version_names_the_settings_it_does_not_know(
    models: dict[str, tuple[Path, Path]], tmp_path: Path
) -> None:
    pt, onnx_path = models["light"]
    payload = torch.load(pt, map_location="cpu", weights_only=True)
    train = json.loads(payload["train"])
    train["sharpen_augment"] = 0.5
    payload["train"] = json.dumps(train)
    torch.save(payload, tmp_path / "newer.pt")
    with pytest.raises(
        CheckpointError,
        match=r"newer\.pt was written by another version of evcatcher: its training settings "
        r"name sharpen_augment, which this version does not have",
    ):
        load_predictor(tmp_path / "newer.pt", "torch")
    train["batch_size"] = -1  # damage besides the unknown name: damage it is
    payload["train"] = json.dumps(train)
    torch.save(payload, tmp_path / "damaged.pt")
    with pytest.raises(CheckpointError, match=r"damaged\.pt has damaged training settings"):
        load_predictor(tmp_path / "damaged.pt", "torch")
    graph = onnx.load(str(onnx_path))
    for prop in graph.metadata_props:
        if prop.key == SPEC_KEY:
            prop.value = json.dumps({**json.loads(prop.value), "dropout": 0.1})
    onnx.save(graph, str(tmp_path / "newer.onnx"))
    with pytest.raises(CheckpointError, match=r"another version of evcatcher: .* name dropout"):
        load_predictor(tmp_path / "newer.onnx", "onnx")


def test_the_onnx_runtime_does_not_import_torch(models: dict[str, tuple[Path, Path]]) -> None:
    script = (
        "import sys, numpy as np\n"
        "from services.infer.runtime import load_predictor\n"
        f"p = load_predictor({str(models['light'][1])!r}, 'onnx', threads=1)\n"
        f"p.predict(np.zeros((2, 1, {SIZE_PX}, {SIZE_PX}), np.uint8))\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-c", script], check=True, cwd=root, timeout=60)


def test_the_export_command_writes_an_onnx_file(
    models: dict[str, tuple[Path, Path]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    parser = argparse.ArgumentParser()
    register_export(parser)
    args = parser.parse_args([str(models["light"][0]), str(tmp_path / "out" / "m.onnx")])
    assert args.run(args) == 0
    assert "wrote" in capsys.readouterr().out
    predictor = load_predictor(tmp_path / "out" / "m.onnx", "onnx", threads=1)
    assert predictor.spec == load_predictor(models["light"][0], "torch", threads=1).spec


def test_a_shipped_model_refuses_a_rig_with_other_behi_settings() -> None:
    from pathlib import Path

    from services.infer.runtime import load_predictor
    from services.infer.service import check_behi_settings
    from shared.config import load_config
    from shared.errors import EvcatcherError

    # behi-nominal holds its settings in the older form (recent_s one number): read as the rig's.
    model = Path(__file__).resolve().parent.parent / "models" / "behi-nominal.onnx"
    predictor = load_predictor(model, "onnx", 1)
    assert predictor.behi is not None
    check_behi_settings(predictor, load_config().behi, model_path=str(model))
    with pytest.raises(EvcatcherError, match=r"behi\.crop_px"):
        check_behi_settings(
            predictor, load_config(overrides=["behi.crop_px=[0, 0, 640, 480]"]).behi, model_path="m"
        )
    with pytest.raises(EvcatcherError, match=r"behi\.window"):
        check_behi_settings(
            predictor, load_config(overrides=["behi.window='sliding'"]).behi, model_path="m"
        )
    # That checkpoint holds recent_s as one number (0.02): the same age written as a list
    # is the same rig, a second age is not.
    assert predictor.behi["recent_s"] == 0.02
    check_behi_settings(
        predictor, load_config(overrides=["behi.recent_s=[0.02]"]).behi, model_path="m"
    )
    with pytest.raises(
        EvcatcherError, match=r"behi\.recent_s = \[0\.02\], this rig has \[0\.02, 0\.04\]"
    ):
        check_behi_settings(
            predictor, load_config(overrides=["behi.recent_s=[0.02, 0.04]"]).behi, model_path="m"
        )
    # Trained without the background-activity filter (it predates it, or holds 0), a model
    # may be served with the filter and its gate on; a checkpoint trained with the filter is
    # served only with the same filter and gate.
    gated = load_config(
        overrides=["behi.noise_filter_us=2000", "behi.noise_filter_min_hz=0.15"]
    ).behi
    assert "noise_filter_us" not in predictor.behi
    check_behi_settings(predictor, gated, model_path="m")
    unfiltered = dict(predictor.behi, noise_filter_us=0, noise_filter_min_hz=0.0)
    predictor.behi = unfiltered
    check_behi_settings(predictor, gated, model_path="m")
    predictor.behi = dict(unfiltered, noise_filter_us=2000)
    check_behi_settings(
        predictor, load_config(overrides=["behi.noise_filter_us=2000"]).behi, model_path="m"
    )
    with pytest.raises(EvcatcherError, match=r"behi\.noise_filter_us = 2000, this rig has 0"):
        check_behi_settings(predictor, load_config().behi, model_path="m")
    with pytest.raises(
        EvcatcherError, match=r"behi\.noise_filter_min_hz = 0\.0, this rig has 0\.15"
    ):
        check_behi_settings(predictor, gated, model_path="m")
    # A checkpoint whose settings do not validate is refused by name, not compared.
    predictor.behi = dict(predictor.behi, recent_s=[0.04, 0.02])
    with pytest.raises(
        EvcatcherError, match=r"m holds BEHI settings this rig cannot read(.|\n)*recent_s"
    ):
        check_behi_settings(predictor, load_config().behi, model_path="m")


@pytest.mark.parametrize("size_px", [TINY_SIZE_PX, 16])
def test_the_smoke_model_puts_the_impact_after_a_hardware_commit(
    request: pytest.FixtureRequest, tmp_path: Path, size_px: int
) -> None:
    # What its docstring promises and the stack tests and benches rely on (the stack tests'
    # model, the session's `tiny_onnx`; bench_pipeline's 16 px one, 16 BEHIs a shot):
    # whatever bits it sees in the first 160 ms, its impact (elapsed + TTC) falls after the
    # 120 ms commit, so no policy holds its shots as "estimate past".
    from services.infer.smoke import smoke_model

    if size_px == TINY_SIZE_PX:
        model = request.getfixturevalue("tiny_onnx")
    else:
        model = smoke_model(tmp_path, size_px=size_px, behis_per_shot=16)
    predictor = load_predictor(model, "onnx", threads=1)
    elapsed = np.arange(1, 17) * 0.01
    rng = np.random.default_rng(1)
    for density in (0.0, 0.05, 0.2):
        shape = (elapsed.size, predictor.spec.in_channels, size_px, size_px)
        bits = rng.random(shape) < density
        out = predictor.predict_full(bits.astype(np.uint8), elapsed)
        impact_s = elapsed + out.ttc_s
        assert impact_s.min() > 0.16, (density, impact_s)
