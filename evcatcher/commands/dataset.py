"""`evcatcher dataset generate|emulate|import|convert|show|autolabel`: shot datasets on disk
(docs/dataset-format.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from shared.cli import add_config_options, config_from_args
from shared.config import RecordingFitSettings, RigConfig, recording_fit
from shared.errors import EvcatcherError


class UsageError(EvcatcherError):
    """A command-line value is out of range; the message names the option."""


def register(parser: argparse.ArgumentParser) -> None:
    """Add the dataset sub-subcommands to `parser` (the `evcatcher dataset` parser)."""
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")

    generate = sub.add_parser(
        "generate",
        help="simulate N shots into a new dataset",
        description="Simulate shots (launcher, flight, event camera, mocap, fit) into OUT.",
    )
    generate.add_argument("out", type=Path, metavar="OUT", help="dataset directory to create")
    generate.add_argument("--shots", type=int, required=True, help="number of shots (>= 1)")
    generate.add_argument("--seed", type=int, default=0, help="generator seed (default 0)")
    generate.add_argument(
        "--frames", action="store_true", help="also render the grayscale frames (frames.enabled)"
    )
    generate.add_argument(
        "--scene",
        choices=("ball", "background_motion"),
        default=None,
        help="the scene behind the ball (events.scene; default: the configuration's)",
    )
    generate.add_argument(
        "--nominal-sensor",
        action="store_true",
        help=(
            "every shot sees the rig's nominal sensor ([events]); by default each shot draws "
            "its sensor, look and camera from [sensor_ranges] (docs/simulator.md)"
        ),
    )
    generate.add_argument("--force", action="store_true", help="overwrite OUT if it is not empty")
    generate.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="processes simulating shots (default 1); the dataset is the same for any number",
    )
    add_config_options(generate)
    generate.set_defaults(run=_generate)

    _register_autolabel(sub)

    emulate = sub.add_parser(
        "emulate",
        help="emulate N shots with an external event emulator (the independent test set)",
        description=(
            "Shots on this rig's geometry from the independent emulator (its own flight and "
            "renderer, evlib's ESIM for the events; docs/simulator.md), labelled through the "
            "recording import, into OUT."
        ),
    )
    emulate.add_argument("out", type=Path, metavar="OUT", help="dataset directory to create")
    emulate.add_argument("--shots", type=int, required=True, help="number of shots (>= 1)")
    emulate.add_argument("--seed", type=int, default=0, help="generator seed (default 0)")
    emulate.add_argument(
        "--speed",
        type=float,
        nargs=2,
        metavar=("MIN", "MAX"),
        default=None,
        help="launch speed range, m/s (default: the launcher's speed_min/max_mps)",
    )
    emulate.add_argument(
        "--emulator", choices=("evlib",), default="evlib", help="event emulator (default evlib)"
    )
    emulate.add_argument("--force", action="store_true", help="overwrite OUT if it is not empty")
    add_config_options(emulate)
    emulate.set_defaults(run=_emulate)

    imp = sub.add_parser(
        "import",
        help="append one recorded shot (a recording + mocap CSV) to a dataset",
        description=(
            "Import one shot of a real recording: events from a recording (AEDAT4, Prophesee "
            "EVT 2.0 / 3.0 .raw, .dat, Event Stream .es, HDF5), ball positions from a motion "
            "capture CSV with columns t_s,x_m,y_m,z_m. A recording of another sensor size is "
            "fitted into [camera] (--reframe) and the dataset takes the fitted calibration. "
            "Appends to OUT (created if absent); call once per shot."
        ),
    )
    imp.add_argument("out", type=Path, metavar="OUT", help="dataset directory")
    imp.add_argument(
        "--recording",
        "--aedat",
        dest="recording",
        type=Path,
        required=True,
        help="the recording (.aedat4, .raw, .dat, .es, .h5, .hdf5)",
    )
    _add_reframe(imp)
    imp.add_argument("--mocap", type=Path, required=True, help="motion capture CSV")
    imp.add_argument(
        "--offset-s",
        type=float,
        required=True,
        help="camera clock minus mocap clock, seconds (t_camera = t_mocap + offset)",
    )
    trigger = imp.add_mutually_exclusive_group(required=True)
    trigger.add_argument("--trigger-us", type=int, help="trigger pulse on the camera clock (us)")
    trigger.add_argument(
        "--trigger-from-mocap",
        action="store_true",
        help="place the trigger at the fitted launch plus launcher.trigger_latency_s",
    )
    add_config_options(imp)
    imp.set_defaults(run=_import)

    _register_convert(sub)

    samples = sub.add_parser(
        "samples",
        help="turn a dataset into network inputs and labels (a sample set for training)",
        description=(
            "Build the inputs of every shot (BEHIs through the live sensor's pipeline, or the "
            "baselines) with their labels, using the [behi] settings of --config/--set "
            "(crop, input size, window) and the dataset's own camera."
        ),
    )
    samples.add_argument("dataset", type=Path, metavar="DATASET")
    samples.add_argument("out", type=Path, metavar="OUT.npz")
    samples.add_argument(
        "--representation", choices=["behi", "behi_sliding", "volume", "frames"], default="behi"
    )
    samples.add_argument(
        "--count", type=int, default=30, help="inputs per shot, one per BEHI period (default 30)"
    )
    samples.add_argument(
        "--shots",
        metavar="START:STOP",
        help="only shots START..STOP-1 (default: all), e.g. 0:800 for an equal-budget baseline",
    )
    add_config_options(samples)
    samples.set_defaults(run=_samples)
    _register_negatives(sub)

    show = sub.add_parser(
        "show",
        help="plot one shot: BEHI progression and trajectory",
        description="Render a PNG of one shot: BEHIs after the trigger and the mocap fit.",
    )
    show.add_argument("dataset", type=Path, metavar="DATASET")
    show.add_argument("--shot", type=int, default=0, help="shot index (default 0)")
    show.add_argument("--out", type=Path, required=True, help="PNG file to write")
    show.set_defaults(run=_show)


def _register_convert(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """`evcatcher dataset convert`: events between .npz, AEDAT4 and other cameras' files."""
    convert = sub.add_parser(
        "convert",
        help="convert events between a shot/events .npz, AEDAT4 and other cameras' files",
        description=(
            "SHOT.npz OUT.aedat4 writes a shot's events as AEDAT4; a recording (.aedat4, "
            "Prophesee EVT 2.0 / 3.0 .raw, .dat, Event Stream .es, HDF5) to OUT.npz or "
            "OUT.aedat4 fits it into [camera] (--reframe) and writes the events, the .npz "
            "with the fitted calibration (events, width_px, height_px, focal_px, principal_px)."
        ),
    )
    convert.add_argument("source", type=Path, metavar="IN")
    convert.add_argument("target", type=Path, metavar="OUT")
    _add_reframe(convert)
    add_config_options(convert)
    convert.set_defaults(run=_convert)


def _add_reframe(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--reframe",
        choices=("centre", "scale"),
        default=None,
        help=(
            "how a recording of another sensor size fits [camera]: centre (crop or pad, one "
            "pixel per pixel) or scale (the whole view); default: source.reframe of a file "
            "source, else centre"
        ),
    )


def _fit(args: argparse.Namespace, config: RigConfig) -> RecordingFitSettings:
    """How the recording fits [camera]: a file source's settings, --reframe over them."""
    fit = recording_fit(config.source)
    if args.reframe is None:
        return fit
    return RecordingFitSettings.model_validate(fit.model_dump() | {"reframe": args.reframe})


def _generate(args: argparse.Namespace) -> int:
    if args.shots < 1:
        raise UsageError(f"--shots must be at least 1, got {args.shots}")
    if args.seed < 0:
        raise UsageError(f"--seed must be zero or positive, got {args.seed}")
    if args.jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {args.jobs}")
    if args.frames:
        args.overrides.append("frames.enabled=true")
    if args.scene is not None:
        args.overrides.append(f"events.scene={args.scene!r}")
    # Training data draws its sensor per shot unless asked otherwise; first, so that an
    # explicit --set sensor_ranges.enabled=... still decides.
    args.overrides.insert(0, f"sensor_ranges.enabled={str(not args.nominal_sensor).lower()}")
    config = config_from_args(args)
    from services.sensor.dataset.generate import generate_dataset

    summary = generate_dataset(
        args.out,
        rig=config,
        shots=args.shots,
        seed=args.seed,
        force=args.force,
        progress=True,
        jobs=args.jobs,
    )
    print(summary.describe())
    return 0


def _emulate(args: argparse.Namespace) -> int:
    if args.shots < 1:
        raise UsageError(f"--shots must be at least 1, got {args.shots}")
    if args.seed < 0:
        raise UsageError(f"--seed must be zero or positive, got {args.seed}")
    config = config_from_args(args)
    from services.sensor.emulate.shots import emulate_dataset

    speed = args.speed or (config.launcher.speed_min_mps, config.launcher.speed_max_mps)
    summary = emulate_dataset(
        args.out,
        rig=config,
        shots=args.shots,
        seed=args.seed,
        speed_mps=(float(speed[0]), float(speed[1])),
        emulator=args.emulator,
        force=args.force,
    )
    print(summary.describe())
    return 0


def _import(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    from services.sensor.dataset.importer import import_recording

    dataset, record = import_recording(
        args.out,
        recording=args.recording,
        mocap_csv=args.mocap,
        offset_s=args.offset_s,
        trigger_us=None if args.trigger_from_mocap else args.trigger_us,
        rig=config,
        fit=_fit(args, config),
    )
    print(
        f"imported shot {record.index} into {dataset.path} ({len(dataset)} shots): "
        f"{record.events.shape[0]} events, trigger {record.trigger_us} us, impact "
        f"x = {record.impact_x_m:+.3f} m z = {record.impact_z_m:.3f} m "
        f"{(record.impact_t_us - record.trigger_us) / 1e3:.1f} ms after the trigger"
    )
    return 0


def _samples(args: argparse.Namespace) -> int:
    if args.count < 1:
        raise UsageError(f"--count must be at least 1, got {args.count}")
    config = config_from_args(args)
    from services.sensor.dataset.format import open_dataset
    from services.sensor.samples import build_sampleset
    from shared.sampleset import save_sampleset

    dataset = open_dataset(args.dataset)
    shots = None if args.shots is None else _shot_range(args.shots, len(dataset))
    rig = dataset.rig.model_copy(update={"behi": config.behi})
    built = build_sampleset(
        dataset, config=rig, representation=args.representation, count=args.count, shots=shots
    )
    save_sampleset(args.out, built)
    used = len(dataset) if shots is None else len(shots)
    print(f"wrote {len(built)} {args.representation} inputs of {used} shots to {args.out}")
    return 0


def _register_negatives(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """`evcatcher dataset negatives`: windows with no incoming ball, as a sample set."""
    negatives = sub.add_parser(
        "negatives",
        help="simulate windows with no incoming ball into a sample set (not present)",
        description=(
            "WINDOWS windows of each kind (no_ball, noise, still, crossing, people; "
            "services/sensor/sim/negatives.py), COUNT BEHIs after a trigger each, with the "
            "[behi] settings and rig of --config/--set; for training a presence head and for "
            "`evcatcher eval --negatives`."
        ),
    )
    negatives.add_argument("out", type=Path, metavar="OUT.npz")
    negatives.add_argument("--windows", type=int, default=100, help="windows per kind (100)")
    negatives.add_argument(
        "--kinds", default="no_ball,noise,still,crossing,people", help="comma-separated kinds"
    )
    negatives.add_argument("--seed", type=int, default=0)
    negatives.add_argument(
        "--nominal-sensor",
        action="store_true",
        help="every window sees the rig's nominal sensor; by default each draws its sensor "
        "from [sensor_ranges], as `dataset generate` does",
    )
    negatives.add_argument(
        "--count", type=int, default=30, help="BEHIs per window, one per period (default 30)"
    )
    negatives.add_argument(
        "--recording",
        type=Path,
        action="append",
        default=[],
        metavar="FILE",
        help="instead of simulated kinds: windows of a real recording of another camera "
        "(any format `dataset convert` reads, fitted into [camera] as a file source is; a "
        "trigger every --step-s), kind recording:<name>; repeatable",
    )
    negatives.add_argument(
        "--step-s", type=float, default=0.02, help="with --recording: seconds between triggers"
    )
    add_config_options(negatives)
    negatives.set_defaults(run=_negatives)


def _negatives(args: argparse.Namespace) -> int:
    # As for generated shots: drawn sensors unless asked otherwise, an explicit --set wins.
    args.overrides.insert(0, f"sensor_ranges.enabled={str(not args.nominal_sensor).lower()}")
    config = config_from_args(args)
    from services.sensor.samples import negative_sampleset
    from shared.sampleset import save_sampleset

    if args.recording:
        from services.sensor.samples import recording_negative_sampleset

        built = recording_negative_sampleset(
            args.recording, config=config, count=args.count, step_s=args.step_s
        )
        save_sampleset(args.out, built)
        windows = len(built.shot_kinds())
        print(
            f"wrote {len(built)} inputs of {windows} windows of {len(args.recording)} "
            f"recordings to {args.out}"
        )
        return 0
    kinds = [kind.strip() for kind in args.kinds.split(",") if kind.strip()]
    built = negative_sampleset(
        kinds,  # names checked by negative_sampleset
        windows=args.windows,
        seed=args.seed,
        config=config,
        count=args.count,
    )
    save_sampleset(args.out, built)
    print(f"wrote {len(built)} inputs of {args.windows} windows x {len(kinds)} kinds to {args.out}")
    return 0


def _shot_range(text: str, total: int) -> list[int]:
    """The shots of --shots START:STOP, within a dataset of `total` shots."""
    start_text, colon, stop_text = text.partition(":")
    try:
        start, stop = int(start_text), int(stop_text)
    except ValueError:
        start = stop = -1
    if not colon or not 0 <= start < stop <= total:
        raise UsageError(
            f"--shots must be START:STOP with 0 <= START < STOP <= {total} (the dataset's "
            f"shots), got {text!r}"
        )
    return list(range(start, stop))


def _convert(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    from services.sensor.dataset.aedat import convert
    from services.sensor.dataset.recordings import convert_recording, is_recording

    if not is_recording(args.source):
        written = convert(args.source, args.target, rig=config)
        print(f"wrote {written} events to {args.target}")
        return 0
    fitted = convert_recording(args.source, args.target, rig=config, fit=_fit(args, config))
    print(fitted.describe())
    print(f"wrote {fitted.events.shape[0]} events to {args.target}")
    return 0


def _show(args: argparse.Namespace) -> int:
    from services.sensor.dataset.show import show_shot

    show_shot(args.dataset, args.shot, args.out)
    print(f"wrote {args.out}")
    return 0


def _register_autolabel(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add `autolabel` to the `evcatcher dataset` sub-subcommands."""
    autolabel = sub.add_parser(
        "autolabel",
        help="label each shot of a dataset from its own events (a physical flight fit)",
        description=(
            "Track the ball in each shot's events, fit a physical flight (gravity, drag, "
            "backspin and sidespin) from the launcher's position through the dataset's camera "
            "calibration, and write the shots with these labels to OUT; shots that cannot be "
            "labelled (ball not found or lost, occlusion, two balls, a poor fit) are refused "
            "and named. OUT/autolabel.json holds every shot's quality or reason, and for "
            "simulated shots the error against the truth (services/sensor/dataset/autolabel.py)."
        ),
    )
    autolabel.add_argument("source", type=Path, metavar="IN", help="dataset to label")
    autolabel.add_argument("out", type=Path, metavar="OUT", help="dataset directory to create")
    autolabel.add_argument("--shots", type=int, default=None, help="label only the first N shots")
    autolabel.add_argument("--force", action="store_true", help="overwrite OUT if it is not empty")
    autolabel.add_argument(
        "--rig-settings",
        action="store_true",
        help=(
            "take the launcher and ball from --config/--set instead of the dataset's own rig "
            "settings (the camera is always the dataset's calibration)"
        ),
    )
    add_config_options(autolabel)
    autolabel.set_defaults(run=_autolabel)


def _autolabel(args: argparse.Namespace) -> int:
    from services.sensor.dataset.autolabel import autolabel_dataset
    from services.sensor.dataset.format import DatasetError

    if args.shots is not None and args.shots < 1:
        raise DatasetError(f"--shots must be at least 1, got {args.shots}")
    rig = config_from_args(args) if args.rig_settings else None
    summary = autolabel_dataset(
        args.source,
        args.out,
        rig=rig,
        force=args.force,
        shots=None if args.shots is None else list(range(args.shots)),
    )
    print(summary.describe())
    return 0
