"""How far the sensor's online track (services/sensor/flighttrack.py) is off, and how well its
stds say so: each shot played to a FlightTracker as the sensor plays it (the events before
the trigger, then each BEHI's 10 ms and its update), and per input 100-300 ms after the
trigger and 30 ms or more before the impact, its impact time and x error against the truth
over its std.

    .venv/bin/python experiments/generalise/track_coverage.py runs/model/val 40
    .venv/bin/python experiments/generalise/track_coverage.py sim:1 15   (the demo's shots)

sim:SEED simulates shots 0.. of that seed with the default rig (the demo's `--seed`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from services.sensor.dataset.format import ShotRecord, open_dataset
from services.sensor.dataset.generate import simulate_shot
from services.sensor.flighttrack import FlightTracker
from services.sensor.sim.camera import Camera
from shared.config import RigConfig, load_config

PERIOD_US = 10_000


def _shots(source: str, n: int) -> tuple[RigConfig, Camera, list[ShotRecord]]:
    if source.startswith("sim:"):
        rig = load_config()
        camera = Camera.from_settings(rig.camera, rig_seed=rig.seed)
        seed = int(source[4:])
        return rig, camera, [simulate_shot(rig, camera, seed=seed, index=i) for i in range(n)]
    dataset = open_dataset(Path(source))
    shots = [dataset.shot(i) for i in range(min(n, len(dataset)))]
    return dataset.rig, Camera.from_dict(dataset.camera), shots


def errors(source: str, n: int) -> np.ndarray:
    """(R, 6) rows: shot, ms after the trigger, impact time error (s), its std, x error (m),
    its std."""
    rig, camera, shots = _shots(source, n)
    tracker = FlightTracker(rig, camera, rig.track)
    rows = []
    for i, record in enumerate(shots):
        events, trigger = record.events, int(record.trigger_us)
        tracker.trigger(i, trigger, events[events["t_us"] < trigger])
        for k in range(1, 31):
            end = trigger + k * PERIOD_US
            tracker.feed(events[(events["t_us"] >= end - PERIOD_US) & (events["t_us"] < end)])
            track = tracker.update(end)
            if track is None or k < 10 or end > record.impact_t_us - 30_000:
                continue
            rows.append(
                (
                    i,
                    k * 10,
                    (track.t_impact_us - record.impact_t_us) * 1e-6,
                    track.t_std_s,
                    track.x_impact_m - record.impact_x_m,
                    track.x_std_m,
                )
            )
    return np.array(rows, dtype=np.float64).reshape(-1, 6)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="a dataset directory, or sim:SEED")
    parser.add_argument("shots", type=int)
    args = parser.parse_args()
    table = errors(args.source, args.shots)
    for name, error, std, unit in (("impact time", 2, 3, 1e3), ("impact x", 4, 5, 1e3)):
        z = np.abs(table[:, error] / table[:, std])
        print(
            f"{args.source}: {name}: {len(z)} inputs of {args.shots} shots, within 1 std"
            f" {np.mean(z <= 1):.0%}, within 2 {np.mean(z <= 2):.0%}; 95 % within"
            f" {np.quantile(z, 0.95):.1f} stds; |error| median"
            f" {np.median(np.abs(table[:, error])) * unit:.1f} (ms, mm), std median"
            f" {np.median(table[:, std]) * unit:.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
