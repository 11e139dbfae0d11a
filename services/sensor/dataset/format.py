"""Shot datasets on disk: one directory, one JSON manifest, one `.npz` file per shot.

Layout (docs/dataset-format.md describes every field):

    DATASET/
      manifest.json           format name and version, rig settings, camera calibration,
                              generator seed, shot count, one summary per finished shot
      shots/shot_00000.npz    one shot: events, trigger, motion capture, fit, labels, truth

Every file is written to `NAME.partial` and renamed into place, and the manifest is written
last, so a run that was interrupted leaves no manifest (or the previous one, which lists only
the shots that were finished) and is never taken for a complete dataset.

Clocks: every `*_us` value is int64 microseconds on the rig clock (the event camera's clock).
The polynomial fit uses seconds since `t_launch_us` as its time variable.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from services.sensor.events import EVENT_DTYPE, Events
from shared.config import RigConfig, parse_stored_config
from shared.errors import EvcatcherError

FORMAT_NAME = "evcatcher-shots"
FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
SHOTS_DIR = "shots"
PARTIAL_SUFFIX = ".partial"

log = logging.getLogger("evcatcher.dataset")

Source = Literal["sim", "recording"]
# A shot's outcome as the judge or an operator gave it.
Verdict = Literal["caught", "missed"]
VERDICTS: tuple[Verdict, ...] = ("caught", "missed")
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
UInt8Array = npt.NDArray[np.uint8]


class DatasetError(EvcatcherError):
    """A dataset or shot file is missing, unfinished, corrupt, or of another format version."""


@dataclass(frozen=True)
class ShotTruth:
    """What only a simulator knows about a shot.

    t_us: (K,) int64 rig-clock times of the flight samples (1 kHz, launch to impact).
    pos_m: (K, 3) float64 ball centre in the world frame; vel_mps: (K, 3) float64 velocity.
    impact_t_us: rig-clock time the ball centre crosses the rail plane (y = 0).
    impact_m: (3,) float64 where it crosses; speed_mps, spin_rps: launch speed and backspin.
    target_m: (3,) float64 the point on the rail plane the launcher aimed at.
    """

    t_us: IntArray
    pos_m: FloatArray
    vel_mps: FloatArray
    impact_t_us: int
    impact_m: FloatArray
    speed_mps: float
    spin_rps: float
    target_m: FloatArray


@dataclass(frozen=True)
class ShotRecord:
    """One shot as stored in `shots/shot_NNNNN.npz` (shapes and units in the field list).

    index: position of the shot in its dataset; source: "sim" or "recording".
    events: (N,) EVENT_DTYPE, sorted by time, rig clock.
    t_launch_us: launch time (rig clock); the fit's time origin. Estimated for recordings.
    trigger_us: the launcher's trigger pulse (rig clock); BEHIs accumulate from here.
    mocap_t_us: (M,) int64; mocap_pos_m: (M, 3) float64 (NaN where not valid);
    mocap_valid: (M,) bool, False for a drop-out.
    fit_coeffs: (3, 3) float64, row a = axis (x, y, z), columns (c2, c1, c0) so that
    position_a(t) = c2 t^2 + c1 t + c0 with t in seconds since t_launch_us (np.polyval order).
    impact_t_us, impact_x_m, impact_z_m: where and when the fit crosses the rail plane.
    truth: simulator truth, None for a recording.
    frames_t_us: (F,) int64 mid-exposure times and frames: (F, H, W) uint8, or both None.
    sensor: the sensor parameters the shot drew from the rig's sensor ranges, by name
    (services/sensor/sim/ranges.py); None for a shot of the nominal sensor or a recording.
    autolabel_t_us: (L,) int64 and autolabel_pos_m: (L, 3) float64, the flight fitted to the
    shot's own events (`dataset autolabel`), and autolabel: its parameters and quality
    figures by name; all three None for a shot labelled otherwise.
    rail_t_us: (R,) int64 and rail_x_m: (R,) float64, the carriage's position as the rail
    reported it during the shot (a shot recorded by the sensor service while the stack
    caught it), both None where the rail was not recorded.
    verdict: "caught" or "missed" (the judge's or an operator's), None where none was given.
    """

    index: int
    source: Source
    events: Events
    t_launch_us: int
    trigger_us: int
    mocap_t_us: IntArray
    mocap_pos_m: FloatArray
    mocap_valid: BoolArray
    fit_coeffs: FloatArray
    impact_t_us: int
    impact_x_m: float
    impact_z_m: float
    truth: ShotTruth | None = None
    frames_t_us: IntArray | None = None
    frames: UInt8Array | None = None
    sensor: dict[str, float] | None = None
    autolabel_t_us: IntArray | None = None
    autolabel_pos_m: FloatArray | None = None
    autolabel: dict[str, float] | None = None
    rail_t_us: IntArray | None = None
    rail_x_m: FloatArray | None = None
    verdict: Verdict | None = None

    def summary(self, file: str) -> dict[str, Any]:
        """The manifest's line for this shot (`file` relative to the dataset directory)."""
        extra: dict[str, Any] = {} if self.sensor is None else {"sensor": dict(self.sensor)}
        if self.autolabel is not None:
            extra["autolabel"] = dict(self.autolabel)
        if self.verdict is not None:
            extra["verdict"] = self.verdict
        return extra | {
            "index": self.index,
            "file": file,
            "source": self.source,
            "events": int(self.events.shape[0]),
            "t_launch_us": self.t_launch_us,
            "trigger_us": self.trigger_us,
            "impact_t_us": self.impact_t_us,
            "impact_x_m": self.impact_x_m,
            "impact_z_m": self.impact_z_m,
            "speed_mps": None if self.truth is None else self.truth.speed_mps,
            "frames": 0 if self.frames is None else int(self.frames.shape[0]),
        }


def labels_at(record: ShotRecord, t_us: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Ball x and time to collision at rig-clock times t_us, from the shot's stored fit.

    t_us: (K,) int64 rig-clock microseconds. Returns x_m (K,) float64 (world frame) and
    ttc_s (K,) float64 (impact time minus t, negative after impact).
    """
    t = np.asarray(t_us, dtype=np.int64)
    # Subtract in integers first: rig-clock values near 1e15 us lose microseconds as float64.
    fit_t_s = (t - record.t_launch_us).astype(np.float64) * 1e-6
    x_m: FloatArray = np.polyval(record.fit_coeffs[0], fit_t_s)
    ttc_s: FloatArray = (record.impact_t_us - t).astype(np.float64) * 1e-6
    return x_m, ttc_s


def shot_filename(index: int) -> str:
    """`shots/shot_NNNNN.npz`, relative to the dataset directory."""
    return f"{SHOTS_DIR}/shot_{index:05d}.npz"


# Every array of a shot file: its dtype and shape; letters are sizes that must agree
# (N events, M mocap samples, K truth samples, F frames of H x W). 0-d arrays hold scalars.
_SCHEMA: dict[str, tuple[np.dtype[Any], tuple[int | str, ...]]] = {
    "format_version": (np.dtype(np.int64), ()),
    "index": (np.dtype(np.int64), ()),
    "events": (EVENT_DTYPE, ("N",)),
    "t_launch_us": (np.dtype(np.int64), ()),
    "trigger_us": (np.dtype(np.int64), ()),
    "mocap_t_us": (np.dtype(np.int64), ("M",)),
    "mocap_pos_m": (np.dtype(np.float64), ("M", 3)),
    "mocap_valid": (np.dtype(np.bool_), ("M",)),
    "fit_coeffs": (np.dtype(np.float64), (3, 3)),
    "impact_t_us": (np.dtype(np.int64), ()),
    "impact_x_m": (np.dtype(np.float64), ()),
    "impact_z_m": (np.dtype(np.float64), ()),
}
_TRUTH_SCHEMA: dict[str, tuple[np.dtype[Any], tuple[int | str, ...]]] = {
    "truth_t_us": (np.dtype(np.int64), ("K",)),
    "truth_pos_m": (np.dtype(np.float64), ("K", 3)),
    "truth_vel_mps": (np.dtype(np.float64), ("K", 3)),
    "truth_impact_t_us": (np.dtype(np.int64), ()),
    "truth_impact_m": (np.dtype(np.float64), (3,)),
    "truth_speed_mps": (np.dtype(np.float64), ()),
    "truth_spin_rps": (np.dtype(np.float64), ()),
    "truth_target_m": (np.dtype(np.float64), (3,)),
}
_FRAMES_SCHEMA: dict[str, tuple[np.dtype[Any], tuple[int | str, ...]]] = {
    "frames_t_us": (np.dtype(np.int64), ("F",)),
    "frames": (np.dtype(np.uint8), ("F", "H", "W")),
}
_AUTOLABEL_SCHEMA: dict[str, tuple[np.dtype[Any], tuple[int | str, ...]]] = {
    "autolabel_t_us": (np.dtype(np.int64), ("L",)),
    "autolabel_pos_m": (np.dtype(np.float64), ("L", 3)),
}
_RAIL_SCHEMA: dict[str, tuple[np.dtype[Any], tuple[int | str, ...]]] = {
    "rail_t_us": (np.dtype(np.int64), ("R",)),
    "rail_x_m": (np.dtype(np.float64), ("R",)),
}
# The drawn sensor parameters: names (S,) unicode and values (S,) float64, both or neither;
# the same for the auto-label's parameters and quality figures.
_SENSOR_ARRAYS = ("sensor_names", "sensor_values")
_AUTOLABEL_ARRAYS = ("autolabel_names", "autolabel_values")
_REQUIRED = (*_SCHEMA, "source")
_SHOT_FIELDS = [name for name in _SCHEMA if name not in ("format_version", "index", "events")]


def _arrays_of(record: ShotRecord) -> dict[str, npt.NDArray[Any]]:
    """The arrays of a shot file; events keep their dtype, everything else is cast."""
    fields: dict[str, Any] = {name: getattr(record, name) for name in _SHOT_FIELDS}
    fields |= {"format_version": FORMAT_VERSION, "index": record.index}
    if record.truth is not None:
        fields |= {
            f"truth_{f.name}": getattr(record.truth, f.name) for f in dataclasses.fields(ShotTruth)
        }
    if record.frames is not None and record.frames_t_us is not None:
        fields |= {"frames_t_us": record.frames_t_us, "frames": record.frames}
    if record.autolabel_t_us is not None and record.autolabel_pos_m is not None:
        fields |= {
            "autolabel_t_us": record.autolabel_t_us,
            "autolabel_pos_m": record.autolabel_pos_m,
        }
    if record.rail_t_us is not None and record.rail_x_m is not None:
        fields |= {"rail_t_us": record.rail_t_us, "rail_x_m": record.rail_x_m}
    schema = _SCHEMA | _TRUTH_SCHEMA | _FRAMES_SCHEMA | _AUTOLABEL_SCHEMA | _RAIL_SCHEMA
    arrays = {name: np.asarray(value, dtype=schema[name][0]) for name, value in fields.items()}
    for (names, values), table in (
        (_SENSOR_ARRAYS, record.sensor),
        (_AUTOLABEL_ARRAYS, record.autolabel),
    ):
        if table is not None:
            arrays |= {
                names: np.array(list(table), dtype=np.str_),
                values: np.array(list(table.values()), dtype=np.float64),
            }
    if record.verdict is not None:
        arrays["verdict"] = np.array(record.verdict)
    return arrays | {
        "source": np.array(record.source),
        "events": np.ascontiguousarray(record.events),
    }


def _problems(arrays: Mapping[str, npt.NDArray[Any]]) -> list[str]:
    """What is wrong with the dtypes, shapes and order of a shot file's arrays."""
    problems: list[str] = []
    sizes: dict[str, int] = {}
    schema = dict(_SCHEMA)
    if any(name in arrays for name in _TRUTH_SCHEMA):
        schema |= _TRUTH_SCHEMA
    if any(name in arrays for name in _FRAMES_SCHEMA):
        schema |= _FRAMES_SCHEMA
    if any(name in arrays for name in _AUTOLABEL_SCHEMA):
        schema |= _AUTOLABEL_SCHEMA
    if any(name in arrays for name in _RAIL_SCHEMA):
        schema |= _RAIL_SCHEMA
    for name, (dtype, shape) in schema.items():
        array = arrays.get(name)
        if array is None:
            problems.append(f"{name} is missing")
            continue
        if array.dtype != dtype:
            problems.append(f"{name} has dtype {array.dtype}, expected {dtype}")
        expected = tuple(
            sizes.setdefault(d, n) if isinstance(d, str) else d
            for d, n in zip(shape, array.shape, strict=False)
        )
        if len(array.shape) != len(shape):
            wanted = "(" + ", ".join(str(d) for d in shape) + (",)" if len(shape) == 1 else ")")
            problems.append(f"{name} has shape {array.shape}, expected {wanted}")
        elif array.shape != expected:
            problems.append(f"{name} has shape {array.shape}, expected {expected}")
    problems += _sensor_problems(arrays, _SENSOR_ARRAYS)
    problems += _sensor_problems(arrays, _AUTOLABEL_ARRAYS)
    source = str(arrays["source"]) if "source" in arrays else None
    if source not in ("sim", "recording"):
        problems.append(f"source is {source!r}, expected 'sim' or 'recording'")
    if "verdict" in arrays and str(arrays["verdict"]) not in VERDICTS:
        problems.append(
            f"verdict is {str(arrays['verdict'])!r}, expected one of {', '.join(VERDICTS)}"
        )
    events = arrays.get("events")
    if not problems and events is not None and events.size and np.any(np.diff(events["t_us"]) < 0):
        problems.append("events are not sorted by time")
    return problems


def _sensor_problems(arrays: Mapping[str, npt.NDArray[Any]], pair: tuple[str, str]) -> list[str]:
    """What is wrong with a shot file's table of named values `pair` (absent is fine)."""
    present = [name for name in pair if name in arrays]
    if not present:
        return []
    if len(present) == 1:
        return [f"{present[0]} is present without {set(pair).difference(present).pop()}"]
    names, values = arrays[pair[0]], arrays[pair[1]]
    if names.dtype.kind != "U" or names.ndim != 1:
        return [f"{pair[0]} has dtype {names.dtype} and shape {names.shape}, expected (S,) text"]
    if values.dtype != np.float64 or values.shape != names.shape:
        return [
            f"{pair[1]} has dtype {values.dtype} and shape {values.shape}, "
            f"expected float64 {names.shape}"
        ]
    return []


def _check(arrays: Mapping[str, npt.NDArray[Any]], *, where: str) -> None:
    problems = _problems(arrays)
    if problems:
        raise DatasetError(f"{where}: " + "; ".join(problems))


def _write_atomically(path: Path, write: Any) -> None:
    """Call write(handle) on `path.partial`, flush it to disk, then rename it to `path`."""
    partial = path.with_name(path.name + PARTIAL_SUFFIX)
    with partial.open("wb") as handle:
        write(handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(partial, path)


def write_shot(directory: Path | str, record: ShotRecord) -> Path:
    """Write one shot as `directory/shots/shot_NNNNN.npz` (atomically); return its path."""
    # Typed as Any: numpy's stub reads any keyword as possibly its allow_pickle flag.
    arrays: dict[str, Any] = _arrays_of(record)
    _check(arrays, where=f"shot {record.index}")
    path = Path(directory) / shot_filename(record.index)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_atomically(path, lambda handle: np.savez_compressed(handle, **arrays))
    return path


def _load_arrays(path: Path) -> dict[str, npt.NDArray[Any]]:
    if not path.is_file():
        raise DatasetError(f"shot file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [name for name in _REQUIRED if name not in data.files]
            if missing:
                raise DatasetError(f"{path} is not a shot file: missing {', '.join(missing)}")
            return {name: data[name] for name in data.files}
    except DatasetError:
        raise
    except Exception as error:  # zipfile, zlib, numpy and the OS all raise their own types
        raise DatasetError(f"{path} is corrupt or truncated: {error}") from None


def _value(array: npt.NDArray[Any]) -> Any:
    """A 0-d array as its Python scalar (int, float), any other array as it is."""
    return array.item() if array.ndim == 0 else array


def _verdict(data: Mapping[str, npt.NDArray[Any]]) -> Verdict | None:
    if "verdict" not in data:
        return None
    return "caught" if str(data["verdict"]) == "caught" else "missed"


def read_shot(path: Path | str) -> ShotRecord:
    """Read one shot file; raise DatasetError naming the file and what is wrong with it."""
    path = Path(path)
    data = _load_arrays(path)
    version = data["format_version"]
    if version.shape != () or int(version) != FORMAT_VERSION:
        raise DatasetError(f"{path} has format version {version}, expected {FORMAT_VERSION}")
    _check(data, where=str(path))
    truth = None
    if "truth_t_us" in data:
        truth = ShotTruth(
            **{f.name: _value(data[f"truth_{f.name}"]) for f in dataclasses.fields(ShotTruth)}
        )
    return ShotRecord(
        index=int(data["index"]),
        source="sim" if str(data["source"]) == "sim" else "recording",
        events=data["events"],
        truth=truth,
        frames_t_us=data.get("frames_t_us"),
        frames=data.get("frames"),
        sensor=(
            dict(zip(data["sensor_names"].tolist(), data["sensor_values"].tolist(), strict=True))
            if "sensor_names" in data
            else None
        ),
        rail_t_us=data.get("rail_t_us"),
        rail_x_m=data.get("rail_x_m"),
        verdict=_verdict(data),
        autolabel_t_us=data.get("autolabel_t_us"),
        autolabel_pos_m=data.get("autolabel_pos_m"),
        autolabel=(
            dict(
                zip(
                    data["autolabel_names"].tolist(), data["autolabel_values"].tolist(), strict=True
                )
            )
            if "autolabel_names" in data
            else None
        ),
        **{name: _value(data[name]) for name in _SHOT_FIELDS},
    )


def records_equal(a: ShotRecord, b: ShotRecord) -> bool:
    """True if two shots hold exactly the same values (arrays compared bit for bit)."""
    left, right = _arrays_of(a), _arrays_of(b)
    if left.keys() != right.keys():
        return False
    return all(
        left[name].dtype == right[name].dtype
        and np.array_equal(left[name], right[name], equal_nan=left[name].dtype.kind == "f")
        for name in left
    )


@dataclass(frozen=True)
class Dataset:
    """A finished dataset: its manifest, its rig settings, and lazy access to its shots."""

    path: Path
    manifest: dict[str, Any]
    rig: RigConfig

    @property
    def camera(self) -> dict[str, Any]:
        """The camera calibration (services.sensor.sim.camera.Camera.to_dict form)."""
        camera: dict[str, Any] = self.manifest["camera"]
        return camera

    @property
    def seed(self) -> int | None:
        """The generator seed, None for imported recordings."""
        seed = self.manifest["seed"]
        return None if seed is None else int(seed)

    @property
    def summaries(self) -> list[dict[str, Any]]:
        """One summary per shot, as written in the manifest."""
        shots: list[dict[str, Any]] = self.manifest["shots"]
        return shots

    def __len__(self) -> int:
        return len(self.summaries)

    def __iter__(self) -> Iterator[ShotRecord]:
        for index in range(len(self)):
            yield self.shot(index)

    def shot_path(self, index: int) -> Path:
        """The file of shot `index`; DatasetError if there is no such shot."""
        if not 0 <= index < len(self):
            raise DatasetError(f"{self.path} has {len(self)} shots; there is no shot {index}")
        return self.path / str(self.summaries[index]["file"])

    def shot(self, index: int) -> ShotRecord:
        """Read shot `index`, checking that the file is the one the manifest lists."""
        path = self.shot_path(index)
        record = read_shot(path)
        expected = self.summaries[index]
        if record.index != index or record.events.shape[0] != expected["events"]:
            raise DatasetError(
                f"{path} does not match the manifest (shot {record.index} with "
                f"{record.events.shape[0]} events, manifest lists shot {index} with "
                f"{expected['events']} events)"
            )
        return record


def _describe_unfinished(path: Path) -> str:
    shots = path / SHOTS_DIR
    partial = sorted(shots.glob(f"*{PARTIAL_SUFFIX}")) if shots.is_dir() else []
    finished = sorted(shots.glob("shot_*.npz")) if shots.is_dir() else []
    if partial or finished:
        return (
            f"{path} has no {MANIFEST_NAME}: an unfinished run left {len(finished)} finished "
            f"and {len(partial)} partial shot files; it is not a dataset (generate it again "
            "with --force)"
        )
    return f"{path} is not a dataset: {MANIFEST_NAME} not found"


def _check_manifest(manifest: Any, where: Path) -> dict[str, Any]:
    if not isinstance(manifest, dict):
        raise DatasetError(f"{where}: the manifest must be a JSON object")
    if manifest.get("format") != FORMAT_NAME:
        raise DatasetError(
            f"{where}: format is {manifest.get('format')!r}, expected {FORMAT_NAME!r}"
        )
    if manifest.get("version") != FORMAT_VERSION:
        raise DatasetError(
            f"{where}: format version {manifest.get('version')}, this program reads {FORMAT_VERSION}"
        )
    for key, kind in (("rig", dict), ("camera", dict), ("shots", list), ("shot_count", int)):
        if not isinstance(manifest.get(key), kind):
            raise DatasetError(f"{where}: {key!r} is missing or not a JSON {kind.__name__}")
    if manifest["shot_count"] != len(manifest["shots"]):
        raise DatasetError(
            f"{where}: shot_count is {manifest['shot_count']} but {len(manifest['shots'])} "
            "shots are listed"
        )
    for index, summary in enumerate(manifest["shots"]):
        if not isinstance(summary, dict) or not isinstance(summary.get("file"), str):
            raise DatasetError(f"{where}: shot {index} has no file name")
        if not isinstance(summary.get("events"), int):
            raise DatasetError(f"{where}: shot {index} has no event count")
    return manifest


def open_dataset(path: Path | str) -> Dataset:
    """Open a finished dataset; raise DatasetError if it is missing, unfinished or corrupt."""
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"dataset not found: {path} is not a directory")
    manifest_path = path / MANIFEST_NAME
    if not manifest_path.is_file():
        raise DatasetError(_describe_unfinished(path))
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DatasetError(f"{manifest_path} is corrupt: {error}") from None
    manifest = _check_manifest(manifest, manifest_path)
    try:
        # A dataset outlives the version that wrote it: settings since removed are left out.
        rig, dropped = parse_stored_config(manifest["rig"], source=str(manifest_path))
    except EvcatcherError as error:
        raise DatasetError(str(error)) from None
    if dropped:
        log.warning(
            "%s was written with settings this version does not have, left out: %s",
            manifest_path,
            ", ".join(dropped),
        )
    for summary in manifest["shots"]:
        if not (path / summary["file"]).is_file():
            raise DatasetError(f"{manifest_path} lists {summary['file']}, which is missing")
    return Dataset(path=path, manifest=manifest, rig=rig)


class DatasetWriter:
    """Writes shots one by one and the manifest at the end (see the module docstring).

    A new dataset goes into an absent or empty directory; a directory that holds anything
    is refused unless `force` (which deletes its manifest and shots first). With `append`,
    shots are added after those of an existing dataset, whose rig and camera must match.
    Until `close` writes the manifest, the new shots are not part of any dataset.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        rig: RigConfig,
        camera: Mapping[str, Any],
        seed: int | None,
        created_by: str,
        force: bool = False,
        append: bool = False,
    ) -> None:
        self.path = Path(path)
        self._rig = rig.model_dump(mode="json")
        self._camera = json.loads(json.dumps(dict(camera)))
        self._seed = seed
        self._created_by = created_by
        self._shots: list[dict[str, Any]] = []
        if append and (self.path / MANIFEST_NAME).is_file():
            self._shots = self._continue(open_dataset(self.path))
        else:
            self._prepare_empty(force=force)

    def _continue(self, existing: Dataset) -> list[dict[str, Any]]:
        for what, theirs, ours in (
            ("rig settings", existing.manifest["rig"], self._rig),
            ("camera calibration", existing.camera, self._camera),
        ):
            if theirs != ours:
                raise DatasetError(f"{existing.path} has other {what}; use a new dataset")
        self._seed = existing.seed
        return list(existing.summaries)

    def _prepare_empty(self, *, force: bool) -> None:
        if self.path.exists() and not self.path.is_dir():
            raise DatasetError(f"{self.path} exists and is not a directory")
        if self.path.is_dir() and any(self.path.iterdir()):
            if not force:
                what = (
                    "holds a dataset"
                    if (self.path / MANIFEST_NAME).is_file()
                    else "is not empty (an unfinished run?)"
                )
                raise DatasetError(f"{self.path} {what}; pass --force to overwrite it")
            # Manifest first: from here on the directory no longer looks like a dataset.
            (self.path / MANIFEST_NAME).unlink(missing_ok=True)
            shutil.rmtree(self.path / SHOTS_DIR, ignore_errors=True)
        (self.path / SHOTS_DIR).mkdir(parents=True, exist_ok=True)

    def __len__(self) -> int:
        return len(self._shots)

    def add(self, record: ShotRecord) -> ShotRecord:
        """Write `record` as the next shot (its index is set here); return it as written."""
        record = dataclasses.replace(record, index=len(self._shots))
        write_shot(self.path, record)
        self._shots.append(record.summary(shot_filename(record.index)))
        return record

    def close(self) -> Dataset:
        """Write the manifest (atomically) and return the finished dataset."""
        manifest = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "created_by": self._created_by,
            "seed": self._seed,
            "shot_count": len(self._shots),
            "rig": self._rig,
            "camera": self._camera,
            "shots": self._shots,
        }
        text = json.dumps(manifest, indent=1).encode()
        _write_atomically(self.path / MANIFEST_NAME, lambda handle: handle.write(text))
        return open_dataset(self.path)
