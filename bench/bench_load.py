"""A 1 s burst of 10 M events/s of background motion through the BEHI pipeline and the stack.

This process plays the sensor: a synthetic event stream on the wall clock (uniform
background motion over the whole 640 x 480 sensor, delivered in packets of whatever arrived
since the last ~1 ms tick, as a camera delivers them) goes into the sensor's own
`BehiPipeline`; a shot is triggered every 130 ms (12 windows of 10 ms each, hardware trigger
mode) and every closed window is published as the sensor publishes it (a `Behi` with its
stamps, express, drop on congestion). The real infer (a tiny 32 px model: the pipeline, not
the network, is under test), estimate and actuate processes run behind a router on loopback.

Phases: BEFORE_S at the background rate, BURST_S at BURST_EVENTS_PER_S, AFTER_S at the
background rate again. Printed per phase: the event rate held, BEHI build time per window
(advance + pack), window close -> BEHI published, last event of the 12th window -> rail
command at a subscriber on the command key (p50/p99), per stage from the command's stamps;
then each service's dropped/malformed counters and the RSS of every process. Last, a flood of
FLOOD_BEHIS BEHIs shaped as the rig's (every channel) tests infer's bounded queue.

The run fails (exit 1) unless it measured what it prints: the burst rate was held, shots ran
and got commands in every phase, infer took the flood's BEHIs as valid (none malformed) and
every one it received was answered or counted as dropped.

    .venv/bin/python bench/bench_load.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import free_port, require, rss_kib, run
from evcatcher.launch import Host
from services.infer.smoke import SMOKE_ESTIMATE, smoke_model
from services.sensor.events import EVENT_DTYPE, Events
from services.sensor.pipeline import BehiPipeline
from shared.config import load_config
from shared.keys import Keys
from shared.messages import Behi, RailCommand, ServiceStats, ShotStart, Stamps
from shared.runtime import MSGPACK
from shared.session import now_ns
from shared.wire import decode, encode

BACKGROUND_EVENTS_PER_S = 200_000
BURST_EVENTS_PER_S = 10_000_000
BEFORE_S, BURST_S, AFTER_S = 3.0, 1.0, 3.0
SHOT_EVERY_US = 130_000
SIZE_PX = 32
TICK_S = 0.001
FLOOD_BEHIS = 5_000
# How long the flood may take to drain before its counts are read anyway.
DRAIN_TIMEOUT_S = 20.0
TEMPLATE_EVENTS = 20_000  # events drawn once; each packet reuses a random slice of them


@dataclass
class Phase:
    """What one phase of the run measured."""

    name: str
    start_us: int
    end_us: int
    events_per_s: int
    events: int = 0
    build_ms: list[float] = field(default_factory=list)
    close_to_publish_ms: list[float] = field(default_factory=list)
    command_ms: list[float] = field(default_factory=list)
    stages_ms: dict[str, list[float]] = field(default_factory=dict)


def _percentiles(values: list[float]) -> str:
    if not values:
        return "none"
    array = np.asarray(values)
    return (
        f"p50 {np.percentile(array, 50):6.2f}  p99 {np.percentile(array, 99):6.2f}  "
        f"max {array.max():6.2f} ms  (n={array.size})"
    )


class EventSource:
    """Background motion: uniform pixels and polarities, times spread over each packet."""

    def __init__(self, *, width_px: int, height_px: int, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self._template = np.empty(TEMPLATE_EVENTS, dtype=EVENT_DTYPE)
        self._template["x"] = rng.integers(0, width_px, TEMPLATE_EVENTS)
        self._template["y"] = rng.integers(0, height_px, TEMPLATE_EVENTS)
        self._template["p"] = rng.integers(0, 2, TEMPLATE_EVENTS)
        self._rng = rng
        self._debt = 0.0

    def packet(self, start_us: int, end_us: int, events_per_s: int) -> Events:
        """The events of [start_us, end_us) at events_per_s (shape (n,), EVENT_DTYPE, sorted)."""
        exact = events_per_s * (end_us - start_us) / 1e6 + self._debt
        n = int(exact)
        self._debt = exact - n
        parts = []
        while n > 0:
            take = min(n, TEMPLATE_EVENTS)
            offset = int(self._rng.integers(0, TEMPLATE_EVENTS - take + 1))
            parts.append(self._template[offset : offset + take])
            n -= take
        if not parts:
            return self._template[:0]
        events = np.concatenate(parts)
        # Evenly spread times: sorted by construction, every one inside the packet.
        events["t_us"] = start_us + (np.arange(events.size) * (end_us - start_us)) // events.size
        return events


def _flood(
    session: zenoh.Session,
    keys: Keys,
    behi_pub: Any,
    stats: dict[str, ServiceStats],
    lock: threading.Lock,
    *,
    shot_id: int,
    channels: int,
) -> dict[str, Any]:
    """FLOOD_BEHIS BEHIs of one untriggered shot as fast as this process can publish them:
    how many infer took, dropped (its bounded queue) and answered, and how long it lagged."""
    predictions: list[int] = []

    def on_prediction(sample: Any) -> None:
        predictions.append(now_ns())

    subscriber = session.declare_subscriber(keys.prediction, on_prediction)
    with lock:
        before = stats["infer"]
    bits = bytes(channels * SIZE_PX * SIZE_PX // 8)
    started_ns = now_ns()
    for index in range(FLOOD_BEHIS):
        t_us = started_ns // 1000 + index
        behi_pub.put(
            encode(
                Behi(
                    shot_id=shot_id,
                    index=index,
                    start_us=t_us - 10_000,
                    end_us=t_us,
                    t_us=t_us - 1,
                    elapsed_s=0.01,
                    n_events=0,
                    width_px=SIZE_PX,
                    height_px=SIZE_PX,
                    channels=channels,
                    bits=bits,
                    stamps=Stamps(event_ns=t_us * 1000, behi_ns=now_ns()),
                )
            )
        )
    published_ns = now_ns()
    key, pkey = keys.behi, keys.prediction

    def counts(after: ServiceStats) -> dict[str, int]:
        """What infer did with the flood: its stats now less its stats before it."""

        def delta(table: str, name: str) -> int:
            now, then = getattr(after, table) or {}, getattr(before, table) or {}
            return int(now.get(name, 0) - then.get(name, 0))

        return {
            "received": delta("received", key),
            "dropped": delta("dropped", key),
            "malformed": delta("malformed", key),
            "published": delta("published", pkey),
            "not_finite": delta("dropped", pkey),
        }

    # Drained: infer's stats (published once a second) account for every BEHI it took, in a
    # message sent after its last answer; a loaded machine may take seconds to get there.
    deadline = time.monotonic() + DRAIN_TIMEOUT_S
    while True:
        time.sleep(0.5)
        with lock:
            after = stats["infer"]
        took = counts(after)
        settled = took["received"] == took["published"] + took["dropped"] + took["not_finite"]
        answered = max(predictions, default=published_ns)
        fresh = after.wall_ns > answered and now_ns() - published_ns > 2.5e9
        if (settled and fresh) or time.monotonic() > deadline:
            break
    subscriber.undeclare()
    return took | {
        "sent": FLOOD_BEHIS,
        "publish_s": (published_ns - started_ns) / 1e9,
        "predictions": len(predictions),
        "lag_ms": (max(predictions, default=published_ns) - published_ns) / 1e6,
    }


def _sample(host: Host, rss: dict[str, list[int]]) -> None:
    for service, process in host.processes.items():
        rss.setdefault(service, []).append(rss_kib(process.pid))
    rss.setdefault("bench (sensor)", []).append(rss_kib(os.getpid()))


def _play(
    source: EventSource,
    pipeline: BehiPipeline,
    behi_pub: Any,
    start_pub: Any,
    *,
    sample_rss: Any,
    seconds: tuple[float, float, float],
) -> tuple[list[Phase], int]:
    """Play the three phases (before, burst, after: `seconds` each) on the wall clock as the
    sensor would; the phases and the number of shots triggered."""
    t0_us = now_ns() // 1000 + 200_000
    bounds = np.cumsum([0, *seconds]) * 1e6 + t0_us
    rates = [BACKGROUND_EVENTS_PER_S, BURST_EVENTS_PER_S, BACKGROUND_EVENTS_PER_S]
    phases = [
        Phase(name, int(bounds[i]), int(bounds[i + 1]), rates[i])
        for i, name in enumerate(("before", "burst", "after"))
    ]
    last_us, next_shot_us, shot_id, sampled = now_ns() // 1000, t0_us, 0, False
    while (now_us := now_ns() // 1000) < phases[-1].end_us:
        phase = next((p for p in phases if now_us < p.end_us), phases[-1])
        warm = now_us >= t0_us
        events = source.packet(last_us, now_us, phase.events_per_s if warm else rates[0])
        phase.events += events.size if warm else 0
        last_us = now_us
        pipeline.feed(events)
        if now_us >= next_shot_us:
            pipeline.trigger(shot_id, now_us)
            start = ShotStart(shot_id=shot_id, trigger_us=now_us, source="sim", wall_ns=now_ns())
            start_pub.put(encode(start))
            shot_id, next_shot_us = shot_id + 1, next_shot_us + SHOT_EVERY_US
        started = time.perf_counter()
        frames = pipeline.advance(now_us)
        for frame in frames:
            stamps = Stamps(event_ns=frame.end_us * 1000, behi_ns=now_ns())
            behi_pub.put(encode(frame.message(stamps)))
            owner = next((p for p in phases if frame.end_us <= p.end_us), phases[-1])
            owner.close_to_publish_ms.append((stamps.behi_ns - stamps.event_ns) / 1e6)
        if frames:
            built_ms = (time.perf_counter() - started) * 1e3 / len(frames)
            phase.build_ms.extend([built_ms] * len(frames))
        if phase.name == "burst" and not sampled and now_us > phase.end_us - 5000:
            sample_rss()
            sampled = True
        time.sleep(max(0.0, TICK_S - (now_ns() // 1000 - now_us) / 1e6))
    return phases, shot_id


def measure(
    model: Path, *, seconds: tuple[float, float, float], log_dir: Path
) -> tuple[list[Phase], dict[str, ServiceStats], dict[str, list[int]], dict[str, Any]]:
    overrides = [
        f'hosts.local.network.listen=["tcp/127.0.0.1:{free_port()}"]',
        'hosts.local.services=["infer", "estimate", "actuate"]',
        f'infer.model_path="{model}"',
        f"behi.input_size_px={SIZE_PX}",
        "estimate.mode='hardware'",
        # Time every decision, late or unsure (the smoke model's TTCs and sigmas are noise).
        *(f"{key}={value}" for key, value in SMOKE_ESTIMATE.items()),
    ]
    config = load_config(overrides=overrides)
    keys = Keys(config.name)
    camera = config.camera
    source = EventSource(width_px=camera.width_px, height_px=camera.height_px)
    pipeline = BehiPipeline(
        config.behi,
        width_px=camera.width_px,
        height_px=camera.height_px,
        max_count=config.behi.count,
    )
    commands: list[tuple[int, RailCommand]] = []
    stats: dict[str, ServiceStats] = {}
    lock = threading.Lock()

    def on_command(sample: Any) -> None:
        received = now_ns()
        with lock:
            commands.append((received, decode(sample.payload.to_bytes(), RailCommand)))

    def on_stats(sample: Any) -> None:
        message = decode(sample.payload.to_bytes(), ServiceStats)
        with lock:
            stats[message.service] = message

    with Host(
        config, host="local", config_args=[f"--set={o}" for o in overrides], log_dir=log_dir
    ) as host:
        assert host.router is not None
        session = host.router
        subscribers = [
            session.declare_subscriber(keys.rail_command, on_command),
            session.declare_subscriber(keys.stats, on_stats),
        ]

        def publisher(key: str) -> Any:
            return session.declare_publisher(
                key,
                encoding=zenoh.Encoding(MSGPACK),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )

        behi_pub, start_pub = publisher(keys.behi), publisher(keys.shot_start)
        rss: dict[str, list[int]] = {}
        _sample(host, rss)
        phases, shot_id = _play(
            source,
            pipeline,
            behi_pub,
            start_pub,
            sample_rss=lambda: _sample(host, rss),
            seconds=seconds,
        )
        time.sleep(1.5)  # the last commands and a fresh stats message
        _sample(host, rss)
        flood = _flood(
            session,
            keys,
            behi_pub,
            stats,
            lock,
            shot_id=shot_id + 1,
            channels=config.behi.channels,
        )
        _sample(host, rss)
        for subscriber in subscribers:
            subscriber.undeclare()
    with lock:
        for received, command in commands:
            event_us = command.stamps.event_ns // 1000
            owner = next((p for p in phases if p.start_us <= event_us <= p.end_us), None)
            if owner is None:
                continue
            owner.command_ms.append((received - command.stamps.event_ns) / 1e6)
            for stage, ms in command.stamps.latencies_ms().items():
                owner.stages_ms.setdefault(stage, []).append(ms)
        return phases, dict(stats), rss, flood


def _refusals(log: Path) -> Counter[str]:
    """Why actuate refused commands, from its log: reason (numbers dropped) -> count."""
    reasons: Counter[str] = Counter()
    for line in log.read_text(errors="replace").splitlines():
        if "refused a command: " in line:
            why = line.split("refused a command: ", 1)[1]
            reasons[re.sub(r"[-+]?\d+(\.\d+)?", "N", why)] += 1
    return reasons


def _check(phases: list[Phase], stats: dict[str, ServiceStats], flood: dict[str, Any]) -> None:
    """Fail unless the run measured what main prints."""
    for phase in phases:
        seconds = (phase.end_us - phase.start_us) / 1e6
        held = phase.events / seconds
        require(
            held >= 0.9 * phase.events_per_s,
            f"{phase.name}: {held / 1e6:.2f} M events/s held of {phase.events_per_s / 1e6:.2f}",
        )
        require(bool(phase.command_ms), f"{phase.name}: no shot reached a rail command")
    for service in ("infer", "estimate", "actuate"):
        require(service in stats, f"no stats from {service}")
    require(flood["malformed"] == 0, f"infer counted {flood['malformed']} flood BEHIs malformed")
    require(flood["received"] > 0, "infer received none of the flood's BEHIs")
    require(
        flood["published"] + flood["dropped"] + flood["not_finite"] == flood["received"],
        f"infer received {flood['received']} flood BEHIs but published {flood['published']} "
        f"predictions, dropped {flood['dropped']} and {flood['not_finite']} not finite",
    )
    require(
        flood["predictions"] <= flood["published"],
        f"{flood['predictions']} flood predictions seen, infer published {flood['published']}",
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=None, help=f"a {SIZE_PX} px BEHI .onnx")
    parser.add_argument(
        "--quick", action="store_true", help="0.5 s phases: checks the bench still runs"
    )
    args = parser.parse_args()
    seconds = (0.5, 0.5, 0.5) if args.quick else (BEFORE_S, BURST_S, AFTER_S)
    with tempfile.TemporaryDirectory() as folder:
        model = args.model or smoke_model(Path(folder), size_px=SIZE_PX)
        phases, stats, rss, flood = measure(model, seconds=seconds, log_dir=Path(folder) / "logs")
        refusals = _refusals(Path(folder) / "logs" / "actuate.log")
    for phase in phases:
        seconds = (phase.end_us - phase.start_us) / 1e6
        print(
            f"{phase.name}: {seconds:.1f} s at {phase.events / seconds / 1e6:.2f} M events/s "
            f"held ({phase.events} events), {len(phase.close_to_publish_ms)} BEHIs"
        )
        print(f"  BEHI build (advance + pack) per window: {_percentiles(phase.build_ms)}")
        print(f"  window close -> BEHI published:        {_percentiles(phase.close_to_publish_ms)}")
        print(f"  last event -> rail command received:   {_percentiles(phase.command_ms)}")
        for stage, values in phase.stages_ms.items():
            print(f"    {stage:>18}: {_percentiles(values)}")
    for service, message in sorted(stats.items()):
        print(
            f"{service}: received {sum(message.received.values())}, "
            f"dropped {message.dropped or 0}, malformed {message.malformed or 0}, "
            f"latency p50 { ({k: round(v, 2) for k, v in message.latency_ms_p50.items()}) }"
        )
    print(
        f"BEHI flood: {flood['sent']:.0f} sent in {flood['publish_s']:.2f} s; infer received "
        f"{flood['received']:.0f}, dropped {flood['dropped']:.0f} (queue full, oldest first), "
        f"published {flood['published']:.0f} predictions ({flood['not_finite']:.0f} outputs not "
        f"finite, dropped), of which this process received {flood['predictions']:.0f} (the rest "
        f"dropped in transit under congestion); last answer {flood['lag_ms']:.0f} ms after the last send"
    )
    if refusals:
        print(
            "actuate refused (its dropped count): "
            + ", ".join(f"{n} {why}" for why, n in refusals.most_common())
        )
    print("RSS (MiB) at start, end of the burst, 1.5 s after it, after the BEHI flood:")
    for service, kib in rss.items():
        print(f"  {service:>15}: " + " -> ".join(f"{v / 1024:.0f}" for v in kib))
    _check(phases, stats, flood)


if __name__ == "__main__":
    sys.exit(run(main))
