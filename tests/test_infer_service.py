"""The infer service's hand-off, driven through a stand-in runtime (no zenoh): a BEHI that
finds inference idle is inferred in the callback that brought it; one that comes while
another is inferred waits, and the worker runs what waited as one batch."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from evcatcher.testing.stack import TINY_SIZE_PX
from services.infer.runtime import PredictionBatch, Predictor, load_predictor
from services.infer.service import InferService
from shared.config import RigConfig, parse_config
from shared.messages import Behi, Prediction, Stamps
from tests.test_estimate_service import FakeRuntime


class _Watched(Predictor):
    """The tiny model, recording which thread ran each batch and how big it was; the first
    batch can be held until released."""

    def __init__(self, inner: Predictor) -> None:
        super().__init__(inner.spec, behi=inner.behi, calibration=inner.calibration)
        self.inner = inner
        self.batches: list[tuple[str, int]] = []
        self.hold = threading.Event()
        self.held = threading.Event()
        self.hold.set()

    def predict_full(self, inputs: Any, elapsed_s: Any = None) -> PredictionBatch:
        self.batches.append((threading.current_thread().name, len(inputs)))
        self.held.set()
        self.hold.wait(5.0)
        return self.inner.predict_full(inputs, elapsed_s)

    def _run(self, inputs: Any, elapsed: Any) -> Any:
        raise AssertionError("predict_full is the only entry")


def _behi(config: RigConfig, index: int) -> Behi:
    size = config.behi.input_size_px
    channels = config.behi.channels
    bits = np.packbits(np.zeros(channels * size * size, dtype=np.uint8)).tobytes()
    return Behi(
        shot_id=1,
        index=index,
        start_us=0,
        end_us=(index + 1) * 10_000,
        t_us=(index + 1) * 10_000 - 1,
        elapsed_s=(index + 1) * 0.01,
        n_events=0,
        width_px=size,
        height_px=size,
        channels=channels,
        bits=bits,
        stamps=Stamps(event_ns=1, behi_ns=2),
    )


def _service(tiny_onnx: Path) -> tuple[FakeRuntime, _Watched]:
    config = parse_config(
        {"infer": {"model_path": str(tiny_onnx)}, "behi": {"input_size_px": TINY_SIZE_PX}}
    )
    runtime = FakeRuntime(config)
    predictor = _Watched(load_predictor(tiny_onnx, "onnx", threads=1))
    InferService(runtime, predictor)  # type: ignore[arg-type]
    return runtime, predictor


def _predictions(runtime: FakeRuntime) -> list[Prediction]:
    return [m for m in runtime.sent if isinstance(m, Prediction)]


def test_an_idle_service_infers_in_the_callback(tiny_onnx: Path) -> None:
    runtime, predictor = _service(tiny_onnx)
    try:
        on_behi = runtime.handlers[runtime.keys.behi]
        for index in range(3):
            on_behi(_behi(runtime.config, index))
            # Published before the callback returned: no thread in between.
            assert [p.index for p in _predictions(runtime)] == list(range(index + 1))
        caller = threading.current_thread().name
        assert predictor.batches == [(caller, 1)] * 3
    finally:
        runtime.stop_event.set()


def test_behis_that_come_while_one_is_inferred_run_as_one_batch_in_the_worker(
    tiny_onnx: Path,
) -> None:
    runtime, predictor = _service(tiny_onnx)
    try:
        on_behi = runtime.handlers[runtime.keys.behi]
        predictor.hold.clear()
        first = threading.Thread(target=on_behi, args=(_behi(runtime.config, 0),), name="cb-0")
        first.start()
        assert predictor.held.wait(5.0)  # the first is being inferred in its callback
        for index in range(1, 4):
            on_behi(_behi(runtime.config, index))  # returns at once: queued
        assert len(_predictions(runtime)) == 0
        predictor.hold.set()
        first.join(5.0)
        deadline = time.monotonic() + 5.0
        while len(_predictions(runtime)) < 4 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sorted(p.index for p in _predictions(runtime)) == [0, 1, 2, 3]
        assert predictor.batches == [("cb-0", 1), ("infer", 3)]
        assert runtime.counts.get("dropped", 0) == 0
    finally:
        runtime.stop_event.set()


class _Outputs(_Watched):
    """The tiny model's inputs checked, these outputs returned, one row per BEHI."""

    def __init__(self, inner: Predictor, rows: list[tuple[float, ...]]) -> None:
        super().__init__(inner)
        self.rows = rows

    def predict_full(self, inputs: Any, elapsed_s: Any = None) -> PredictionBatch:
        self.inner.predict_full(inputs, elapsed_s)
        x, sigma, ttc, sigma_ttc, presence = (np.array([v]) for v in self.rows.pop(0))
        return PredictionBatch(
            x_m=x, sigma_m=sigma, ttc_s=ttc, sigma_ttc_s=sigma_ttc, presence=presence
        )


def test_outputs_are_bounded_on_the_wire_and_a_non_finite_one_is_dropped(tiny_onnx: Path) -> None:
    nan, inf = float("nan"), float("inf")
    config = parse_config(
        {"infer": {"model_path": str(tiny_onnx)}, "behi": {"input_size_px": TINY_SIZE_PX}}
    )
    runtime = FakeRuntime(config)
    rows = [
        (0.25, 0.01, 0.3, 0.02, 0.9),  # as it is
        (42.0, 0.0, -55.0, 99.0, 1.5),  # each field into its bounds
        (-25.0, 1e-9, 0.1, nan, nan),  # x to -10; no TTC sigma; a NaN presence reads as no ball
        (-inf, 0.01, 0.3, 0.02, 0.9),  # no finite x: dropped and counted
    ]
    InferService(runtime, _Outputs(load_predictor(tiny_onnx, "onnx", threads=1), rows))  # type: ignore[arg-type]
    try:
        for index in range(4):
            runtime.handlers[runtime.keys.behi](_behi(config, index))
        got = [
            (p.x_m, p.sigma_m, p.ttc_s, p.sigma_ttc_s, p.presence) for p in _predictions(runtime)
        ]
        assert got == [
            (0.25, 0.01, 0.3, 0.02, 0.9),
            (10.0, 1e-6, -10.0, 10.0, 1.0),
            (-10.0, 1e-6, 0.1, None, 0.0),
        ]
        assert all(type(v) is float for row in got for v in row if v is not None)
        assert runtime.counts == {"dropped": 1}
    finally:
        runtime.stop_event.set()
