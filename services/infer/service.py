"""The infer process: BEHIs in, one prediction per BEHI out, as soon as each arrives.

Every BEHI is inferred while the next one accumulates (streaming), so a decision comes one
inference after its window closed. While inference keeps up, a BEHI is inferred right in the
callback that received it: no queue, no thread to wake. One that arrives while another is being
inferred is queued, and a worker thread drains whatever has queued up as one batch (a slow
laptop, a cold start), never an unbounded backlog.
"""

from __future__ import annotations

import logging
import math
import queue
import threading

import numpy as np
import zenoh
from pydantic import ValidationError

from services.infer.runtime import Predictor, predictor_from_settings
from shared import topology
from shared.cli import service_arguments
from shared.config import BehiSettings, RigConfig
from shared.errors import EvcatcherError
from shared.messages import Behi, Prediction
from shared.runtime import ServiceRuntime, Serving, run_servings
from shared.sampleset import BEHI_REPRESENTATIONS
from shared.session import now_ns
from shared.wire import clamp

log = logging.getLogger("evcatcher.infer")

# BEHIs waiting for inference beyond this are dropped, oldest first (a stalled model must not
# grow memory; the estimate service times the shot out).
MAX_QUEUED = 64


# The background-activity filter's [behi] settings.
_FILTER_SETTINGS = ("noise_filter_us", "noise_filter_min_hz", "noise_gate_s")
# The [behi] settings that change what a BEHI looks like to the network.
_BEHI_CONTRACT = (
    "window",
    "input_size_px",
    "resize",
    "crop_px",
    "period_s",
    "full_view",
    "recent_s",
    *_FILTER_SETTINGS,
)


def check_behi_settings(predictor: Predictor, settings: BehiSettings, *, model_path: str) -> None:
    """Refuse to serve a model trained on BEHIs other than the ones this rig makes."""
    if predictor.behi is None:
        log.warning("%s does not say which BEHI settings it was trained on", model_path)
        return
    live = settings.model_dump(mode="json")
    held = {name: predictor.behi[name] for name in _BEHI_CONTRACT if name in predictor.behi}
    # Read through the settings model, so that a value written in an older form (recent_s as
    # one number before the list form) compares as the rig's own.
    try:
        trained = BehiSettings.model_validate(held).model_dump(mode="json")
    except ValidationError as error:
        raise EvcatcherError(
            f"{model_path} holds BEHI settings this rig cannot read: {error}"
        ) from None
    # A model trained without the background-activity filter may be served with it (the
    # filter only leaves out events; docs/results.md, "The background-activity filter"); one
    # trained with it only with the same filter and gate.
    unfiltered = trained["noise_filter_us"] == 0
    for name in held:
        if unfiltered and name in _FILTER_SETTINGS:
            continue
        if trained[name] != live[name]:
            raise EvcatcherError(
                f"{model_path} was trained with behi.{name} = {trained[name]}, this rig has {live[name]}"
            )


class InferService:
    """Infers BEHIs in the callback while idle, else queues them for a worker thread;
    publishes predictions."""

    def __init__(self, runtime: ServiceRuntime, predictor: Predictor) -> None:
        self.runtime = runtime
        self.predictor = predictor
        spec = predictor.spec
        size = runtime.config.behi.input_size_px
        if spec.representation not in BEHI_REPRESENTATIONS:
            raise EvcatcherError(
                f"{runtime.config.infer.model_path} was trained on {spec.representation} inputs; "
                "the live sensor publishes BEHIs"
            )
        predictor.check(spec.representation, runtime.config.behi.channels, size)
        check_behi_settings(
            predictor, runtime.config.behi, model_path=runtime.config.infer.model_path
        )
        self._queue: queue.Queue[tuple[Behi, int]] = queue.Queue()
        # Held while a batch is being inferred, by the callback or by the worker.
        self._busy = threading.Lock()
        self._pub = runtime.publisher(topology.PREDICTION)
        self._worker = threading.Thread(target=self._work, name="infer", daemon=True)
        runtime.subscribe(topology.BEHI, self.on_behi)
        self._worker.start()

    def on_behi(self, message: Behi) -> None:
        size = self.runtime.config.behi.input_size_px
        channels = self.runtime.config.behi.channels
        if message.width_px != size or message.height_px != size or message.channels != channels:
            self.runtime.count("malformed", self.runtime.keys.behi)
            log.warning(
                "BEHI of %dx%dx%d, the model takes %dx%dx%d",
                message.channels,
                message.width_px,
                message.height_px,
                channels,
                size,
                size,
            )
            return
        received = (message, now_ns())
        if self._queue.empty() and self._busy.acquire(blocking=False):
            try:
                self._run([received])
            finally:
                self._busy.release()
            return
        self._queue.put(received)
        while self._queue.qsize() > MAX_QUEUED:
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
            self.runtime.count("dropped", self.runtime.keys.behi)

    def _queued(self) -> list[tuple[Behi, int]]:
        batch = []
        while True:
            try:
                batch.append(self._queue.get_nowait())
            except queue.Empty:
                return batch

    def _work(self) -> None:
        while not self.runtime.stop_event.is_set():
            try:
                first = self._queue.get(timeout=0.5)
            except queue.Empty:
                continue
            with self._busy:
                # Taken once the inference before it is done: everything that queued up
                # while it ran goes in one batch.
                self._run([first, *self._queued()])

    def _run(self, batch: list[tuple[Behi, int]]) -> None:
        try:
            self._infer(batch)
        except Exception:
            if self.runtime.stop_event.is_set():
                return  # the session closed under the last batch: shutting down
            log.exception("inference failed on a batch of %d", len(batch))
            self.runtime.count("dropped", self.runtime.keys.behi, len(batch))

    def _infer(self, batch: list[tuple[Behi, int]]) -> None:
        images = np.stack([message.images() for message, _ in batch])
        elapsed = np.array([message.elapsed_s for message, _ in batch])
        out = self.predictor.predict_full(images, elapsed)
        done_ns = now_ns()
        # Python floats from here: numpy's per-scalar calls cost microseconds each.
        columns = zip(
            batch,
            out.x_m.tolist(),
            out.sigma_m.tolist(),
            out.ttc_s.tolist(),
            out.sigma_ttc_s.tolist(),
            out.presence.tolist(),
            strict=True,
        )
        for (message, received_ns), x, sigma, ttc, sigma_ttc, presence in columns:
            if not (math.isfinite(x) and math.isfinite(sigma) and math.isfinite(ttc)):
                self.runtime.count("dropped", self.runtime.keys.prediction)
                continue
            self._pub.put(
                Prediction(
                    shot_id=message.shot_id,
                    index=message.index,
                    t_us=message.t_us,
                    elapsed_s=message.elapsed_s,
                    x_m=clamp(x, -10, 10),
                    sigma_m=clamp(sigma, 1e-6, 10),
                    ttc_s=clamp(ttc, -10, 10),
                    stamps=message.stamps.model_copy(update={"predict_ns": done_ns}),
                    sigma_ttc_s=clamp(sigma_ttc, 1e-6, 10) if math.isfinite(sigma_ttc) else None,
                    # NaN (a broken presence output) reads as no ball: nothing commits on it.
                    presence=clamp(presence, 0, 1) if math.isfinite(presence) else 0.0,
                )
            )
            self.runtime.record_latency("behi->predict", (done_ns - message.stamps.behi_ns) / 1e6)
            self.runtime.record_latency("queue+infer", (done_ns - received_ns) / 1e6)


def serving(
    config: RigConfig,
    host: str,
    *,
    session: zenoh.Session | None = None,
    stop_event: threading.Event | None = None,
) -> Serving:
    """The infer service built and subscribed, ready to serve (`session`, `stop_event`: shared
    with the other services of its process, services/together.py)."""
    predictor = predictor_from_settings(config.infer)
    runtime = ServiceRuntime(
        config, service="infer", host=host, session=session, stop_event=stop_event
    )
    InferService(runtime, predictor)
    return Serving(runtime, tick_s=0.25)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the infer process."""

    args, config = service_arguments("infer", argv)
    run_servings([serving(config, args.host)])
    return 0


if __name__ == "__main__":
    import sys

    from shared.cli import run_main

    sys.exit(run_main(main, service="infer"))
