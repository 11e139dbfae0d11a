"""`evcatcher train` (train the prediction network on a sample set) and `evcatcher export`.

    evcatcher train --samples TRAIN.npz [--samples NEG.npz] [--val VAL.npz] --out model.pt \\
        --epochs 30 --lr 2e-4 [--lr-schedule cosine] --batch 16 --seed 0 --variant light \\
        [--elapsed-input] [--presence-head] [--resume model.pt]

Several --samples (or --val) are joined into one set: flights and negative windows
(`evcatcher dataset negatives`) for a model with --presence-head.
    evcatcher export model.pt model.onnx

torch is imported only when a command runs, so building the command line stays cheap.
With --resume, options left out take the checkpoint's values; options given must agree
with it (only --epochs may grow, unless the schedule is cosine, and --threads change), so a
resumed run ends where an uninterrupted one would.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from shared.config import ModelSettings, TrainSettings
from shared.errors import EvcatcherError
from shared.sampleset import SampleSet, concat_samplesets, load_sampleset

_DEFAULTS = TrainSettings()


def register(parser: argparse.ArgumentParser) -> None:
    """Add the options of `evcatcher train`."""
    parser.add_argument(
        "--samples",
        type=Path,
        action="append",
        required=True,
        help="training sample set (.npz); repeat to join several (flights and negatives)",
    )
    parser.add_argument(
        "--val",
        type=Path,
        action="append",
        default=None,
        help="validation sample set (.npz; repeatable): also what the sigmas are calibrated on",
    )
    parser.add_argument(
        "--out", type=Path, required=True, help="checkpoint to write every epoch (.pt)"
    )
    parser.add_argument(
        "--epochs", type=int, default=None, help=f"total epochs (default {_DEFAULTS.epochs})"
    )
    parser.add_argument(
        "--lr",
        type=float,
        default=None,
        help=f"Adam learning rate (default {_DEFAULTS.learning_rate})",
    )
    parser.add_argument(
        "--lr-schedule",
        choices=("constant", "cosine"),
        default=None,
        help=f"learning rate over the run: fixed, or cosine decay to 0 (default {_DEFAULTS.lr_schedule})",
    )
    parser.add_argument(
        "--thickness-augment",
        type=float,
        default=None,
        metavar="SHARE",
        help="share of training inputs drawn a pixel thicker or thinner, binary inputs only "
        f"(default {_DEFAULTS.thickness_augment})",
    )
    parser.add_argument(
        "--batch", type=int, default=None, help=f"batch size (default {_DEFAULTS.batch_size})"
    )
    parser.add_argument("--seed", type=int, default=None, help=f"seed (default {_DEFAULTS.seed})")
    parser.add_argument(
        "--threads", type=int, default=None, help=f"torch CPU threads (default {_DEFAULTS.threads})"
    )
    parser.add_argument(
        "--variant",
        choices=("paper", "light"),
        default=None,
        help=f"network variant (default {ModelSettings().variant})",
    )
    parser.add_argument(
        "--elapsed-input",
        action="store_true",
        default=None,
        help="feed the time since each input began into the network's head",
    )
    parser.add_argument(
        "--coord-channels",
        action="store_true",
        default=None,
        help="add (x, y) coordinate channels to the input (CoordConv)",
    )
    parser.add_argument(
        "--ttc-from-impact",
        action="store_true",
        default=None,
        help="predict the impact time since the input began; ttc = that - elapsed",
    )
    parser.add_argument(
        "--head",
        choices=("pool", "flatten"),
        default=None,
        help=f"global average pool (the paper) or flattened features (default {ModelSettings().head})",
    )
    parser.add_argument(
        "--presence-head",
        action="store_true",
        default=None,
        help="also predict the TTC's sigma and whether an incoming ball is seen (needs negatives)",
    )
    parser.add_argument(
        "--presence-weight",
        type=float,
        default=None,
        help=f"weight of the presence loss (default {_DEFAULTS.presence_weight})",
    )
    parser.add_argument("--resume", type=Path, default=None, help="checkpoint to continue from")
    parser.add_argument(
        "--init",
        type=Path,
        default=None,
        metavar="MODEL.pt",
        help="fine-tune: start from this checkpoint's network and weights (new optimiser, epoch 0); with --presence-head a model without one gains it",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.set_defaults(run=run_train)


def register_export(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of `evcatcher export CHECKPOINT OUT.onnx`."""
    parser.add_argument("checkpoint", type=Path, help="trained checkpoint (.pt)")
    parser.add_argument("onnx", type=Path, help="ONNX file to write")
    parser.set_defaults(run=run_export)


def _settings(args: argparse.Namespace) -> tuple[TrainSettings, ModelSettings | None]:
    """Training and model settings from the options, filled from the checkpoint on resume."""
    from pydantic import ValidationError

    from services.infer.checkpoint import load_checkpoint

    given: dict[str, Any] = {
        "epochs": args.epochs,
        "learning_rate": args.lr,
        "lr_schedule": args.lr_schedule,
        "batch_size": args.batch,
        "seed": args.seed,
        "threads": args.threads,
        "presence_weight": args.presence_weight,
        "thickness_augment": args.thickness_augment,
    }
    model_given: dict[str, Any] = {
        "variant": args.variant,
        "elapsed_input": args.elapsed_input,
        "coord_channels": args.coord_channels,
        "head": args.head,
        "ttc_from_impact": args.ttc_from_impact,
        "presence_head": args.presence_head,
    }
    base_train: dict[str, Any] = {}
    base_model: dict[str, Any] | None = None
    if args.resume is not None:
        resumed = load_checkpoint(args.resume)
        base_train = resumed.train.model_dump()
        base_model = resumed.spec.settings.model_dump()
    elif getattr(args, "init", None) is not None:
        # Fine-tuning keeps the network; its training options are this run's own.
        base_model = load_checkpoint(args.init).spec.settings.model_dump()
    try:
        train_settings = TrainSettings(
            **{**base_train, **{k: v for k, v in given.items() if v is not None}}
        )
        model_fields = {k: v for k, v in model_given.items() if v is not None}
        if base_model is None:
            return train_settings, ModelSettings(**model_fields)
        return train_settings, ModelSettings(**{**base_model, **model_fields})
    except ValidationError as error:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in item['loc'])}: {item['msg']}" for item in error.errors()
        )
        raise EvcatcherError(f"invalid training options: {problems}") from None


def run_train(args: argparse.Namespace) -> int:
    from services.infer.train import train  # torch only when training

    train_settings, model_settings = _settings(args)
    samples = _load_joined(args.samples)
    val = _load_joined(args.val) if args.val else None
    reports = train(
        samples,
        out_path=args.out,
        train_settings=train_settings,
        model_settings=model_settings,
        val=val,
        resume_path=args.resume,
        init_path=args.init,
        progress=not args.no_progress,
    )
    if not reports:
        print(f"{args.resume} already has {train_settings.epochs} epochs; nothing to do")
        return 0
    print(f"wrote {args.out} ({reports[-1].epoch} epochs)")
    return 0


def _load_joined(paths: list[Path]) -> SampleSet:
    """One sample set of every file given (in order)."""
    parts = [load_sampleset(path) for path in paths]
    return parts[0] if len(parts) == 1 else concat_samplesets(parts)


def run_export(args: argparse.Namespace) -> int:
    from services.infer.export import export_onnx  # torch only when exporting

    path = export_onnx(args.checkpoint, args.onnx)
    print(f"wrote {path}")
    return 0
