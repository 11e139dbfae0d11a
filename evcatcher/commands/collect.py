"""`evcatcher collect OUT --shots N`: shots from the rig's camera (or the simulator) into a dataset.

    evcatcher collect OUT --shots N [--seed S] [--window-s 0.8] [--verdict none|ask]
                      [--config rig.toml] [--set k=v]...

Opens [source] and [trigger] as the sensor service would (run it instead of the stack: the
camera has one reader), fires shots when the source is the simulated launcher, waits for the
launcher's trigger otherwise, and writes each shot unlabelled (then `dataset autolabel`).
Resumable: run it again on OUT to add shots until it holds N (services/sensor/collect.py).
To record the carriage and the judge's verdict with each shot, run the stack with `[record]`
set instead (services/sensor/recorder.py, docs/bringup.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from shared.cli import add_config_options, config_from_args


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of `evcatcher collect`."""
    parser.add_argument("out", type=Path, metavar="OUT", help="dataset directory (appended to)")
    parser.add_argument("--shots", type=int, required=True, help="shots OUT should hold")
    parser.add_argument("--seed", type=int, default=0, help="seed of simulated shots (0)")
    parser.add_argument(
        "--window-s", type=float, default=0.8, help="seconds kept after each trigger (0.8)"
    )
    parser.add_argument(
        "--verdict",
        choices=("none", "ask"),
        default="none",
        help="ask the operator caught / missed after each shot (default none)",
    )
    add_config_options(parser)
    parser.set_defaults(run=_run)


def _ask(index: int) -> str:
    while True:
        answer = input(f"shot {index}: caught, missed or none? [c/m/n] ").strip().lower()
        if answer in ("c", "m", "n"):
            return {"c": "caught", "m": "missed", "n": "none"}[answer]


def _run(args: argparse.Namespace) -> int:
    from services.sensor.collect import CollectError, collect_shots
    from services.sensor.sources.registry import open_source
    from services.sensor.triggers.registry import open_trigger

    if not 0.05 <= args.window_s <= 5.0:
        raise CollectError(f"--window-s must be in [0.05, 5] s, got {args.window_s}")
    config = config_from_args(args)
    source = open_source(config, play_us=round(args.window_s * 1e6))
    trigger = open_trigger(config, source)
    try:
        summary = collect_shots(
            args.out,
            config=config,
            source=source,
            trigger=trigger,
            shots=args.shots,
            window_s=args.window_s,
            seed=args.seed,
            verdict=_ask if args.verdict == "ask" else (lambda _: "none"),  # type: ignore[arg-type]
        )
    finally:
        trigger.close()
        source.close()
    print(summary.describe())
    return 0
