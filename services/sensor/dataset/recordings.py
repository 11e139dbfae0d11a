"""Other cameras' recordings read into the event array, through maintained readers.

| suffix | format | read by |
|---|---|---|
| `.raw` | Prophesee EVT 2.0 / EVT 3.0 (the version from the `% evt` header line) | faery |
| `.dat` | Prophesee DAT | faery |
| `.es` | Event Stream | faery |
| `.aedat4` | iniVation AEDAT4 | dv-processing (dataset/aedat.py) |
| `.h5`, `.hdf5` | the common HDF5 layouts (`HDF5_LAYOUTS`) | h5py |

No format is decoded here: faery (a Rust decoder) and dv-processing read the bytes, h5py the
HDF5 containers; this module only picks the reader, maps its fields onto EVENT_DTYPE and
finds the sensor size. A `.raw` file often has no geometry line (the samples in
../shared/samples/ have none): the size then comes from `recorded_size_px`, else from the
sensor its `% plugin_name` header line names (`PLUGIN_SIZES`), else from the events' extent
(largest x and y + 1, which a short recording can leave a few pixels short), and
`Recording.size_from` says which.

faery and h5py are imported where used (heavy optional packages of the `sensor` extra).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from services.sensor.dataset.aedat import (
    AEDAT4_SUFFIX,
    read_aedat4,
    write_aedat4,
    write_events_npz,
)
from services.sensor.dataset.format import DatasetError
from services.sensor.events import EVENT_DTYPE, Events, validate_events
from services.sensor.reframe import Reframe, fit_reframe, fitted_camera
from shared.config import CameraSettings, RecordingFitSettings, RigConfig, recording_fit

SizeFrom = Literal["file", "setting", "plugin", "events"]

FAERY_SUFFIXES = {".raw": "Prophesee EVT", ".dat": "Prophesee DAT", ".es": "Event Stream"}
HDF5_SUFFIXES = (".h5", ".hdf5")
RECORDING_SUFFIXES = (*FAERY_SUFFIXES, AEDAT4_SUFFIX, *HDF5_SUFFIXES)

# The HDF5 layouts read, by where the events are: (path, what it is). A group holds one
# 1-D dataset per field; a compound dataset holds the fields; an (N, 4) array is x, y, t, p.
HDF5_LAYOUTS = (
    ("events/{x,y,t,p}", "one dataset per field (DSEC; `t_offset` at the root is added)"),
    ("events/{xs,ys,ts,ps}", "one dataset per field (event_utils / E2VID h5)"),
    ("CD/events", "compound x, y, p, t (Prophesee Metavision HDF5, when not ECF-compressed)"),
    ("events", "a compound dataset with x, y, t (or ts, timestamp), p (or polarity)"),
    ("davis/left/events", "(N, 4) x, y, t (s), p (MVSEC)"),
    ("{x,y,t,p} at the root", "one dataset per field"),
)
# Field names accepted for each event field, first match wins.
_FIELD_NAMES = {
    "x": ("x", "xs"),
    "y": ("y", "ys"),
    "t": ("t", "ts", "timestamp", "timestamps", "t_us"),
    "p": ("p", "ps", "polarity", "polarities", "on"),
}
# The sensor behind a Prophesee `% plugin_name` (a file without a geometry line still names
# its camera's HAL plugin), by a part of the name: (part, (width, height)), first match wins.
# Gen3 / Gen3.1 VGA sensors; Gen4 / Gen4.1 and the Sony IMX636 HD ones; GenX320 (as
# OpenEB's plugins and the readers that infer the size from them: Prophesee's, CenturyArks').
PLUGIN_SIZES = (
    ("genx320", (320, 320)),
    ("imx636", (1280, 720)),
    ("gen4", (1280, 720)),
    ("gen3", (640, 480)),
)
# Sizes faery reports when a file states none: two different ones tell "stated" from "not".
_PROBE_SIZES = ((1, 1), (2, 2))
# The largest sensor faery decodes into when the size is unknown (uint16 coordinates).
_LARGEST_PX = 65535


class RecordingError(DatasetError):
    """A recording cannot be read: missing, not its format, corrupt, no events."""


@dataclass(frozen=True, eq=False)
class Recording:
    """Events of one recording on its own clock and pixel grid.

    events: (N,) EVENT_DTYPE, time sorted, inside width_px x height_px.
    size_from: where the size came from ("file", "setting", "plugin", "events").
    """

    path: Path
    format: str
    events: Events
    width_px: int
    height_px: int
    size_from: SizeFrom

    def describe(self) -> str:
        """One line: file, format, size and where the size came from, events, span."""
        span_ms = 0.0
        if self.events.size:
            span_ms = (int(self.events["t_us"][-1]) - int(self.events["t_us"][0])) / 1e3
        how = {
            "file": "",
            "setting": " (source.recorded_size_px)",
            "plugin": " (from its plugin name)",
            "events": " (from the events)",
        }
        return (
            f"{self.path.name}: {self.format}, {self.width_px}x{self.height_px} px"
            f"{how[self.size_from]}, {self.events.shape[0]} events over {span_ms:.1f} ms"
        )


def is_recording(path: Path | str) -> bool:
    """Whether the path's suffix names a recording format this module reads."""
    return Path(path).suffix.lower() in RECORDING_SUFFIXES


def read_recording(path: Path | str, *, size_px: tuple[int, int] | None = None) -> Recording:
    """Read every event of a recording (see the module docstring for the formats).

    size_px: the sensor size where the file does not state one (None: the events' extent).
    A missing, unreadable or eventless file raises RecordingError naming it.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in RECORDING_SUFFIXES:
        raise RecordingError(
            f"{path}: not a recording this reads (suffixes: {', '.join(RECORDING_SUFFIXES)})"
        )
    if not path.is_file():
        raise RecordingError(f"recording not found: {path}")
    if suffix == AEDAT4_SUFFIX:
        events, (width, height) = read_aedat4(path)
        recording = Recording(path, "AEDAT4", events, width, height, "file")
    elif suffix in HDF5_SUFFIXES:
        recording = _read_hdf5(path, size_px)
    else:
        recording = _read_faery(path, size_px)
    if recording.events.size == 0:
        raise RecordingError(f"{path} holds no events (is it a {recording.format} file?)")
    try:
        validate_events(
            recording.events, width_px=recording.width_px, height_px=recording.height_px
        )
    except ValueError as error:
        raise RecordingError(f"{path} is corrupt: {error}") from None
    return recording


@dataclass(frozen=True, eq=False)
class FittedRecording:
    """A recording fitted into the rig's camera.

    events: (N,) EVENT_DTYPE on the rig's pixel grid (camera.width_px x height_px);
    camera: their calibration (the rig's pose, the recording's intrinsics moved by reframe).
    """

    recording: Recording
    reframe: Reframe
    events: Events
    camera: CameraSettings

    def describe(self) -> str:
        """The recording, and how it was fitted with the calibration that follows."""
        lines = [self.recording.describe()]
        if not self.reframe.identity:
            cx, cy = self.camera.principal_px
            lines.append(
                f"{self.reframe.describe()}: {self.events.shape[0]} events inside; "
                f"calibration focal_px = {self.camera.focal_px:.2f}, "
                f"principal_px = [{cx:.2f}, {cy:.2f}]"
            )
        return "\n".join(lines)


def fit_recording(
    path: Path | str, *, rig: RigConfig, fit: RecordingFitSettings | None = None
) -> FittedRecording:
    """Read a recording and fit it into rig.camera by `fit` (reframe, recorded_size_px,
    recorded_focal_px, recorded_principal_px; None: a file source's [source] settings, else
    the defaults)."""
    settings = recording_fit(rig.source) if fit is None else fit
    recording = read_recording(path, size_px=settings.recorded_size_px)
    reframe = fit_reframe(
        (recording.width_px, recording.height_px),
        (rig.camera.width_px, rig.camera.height_px),
        settings.reframe,
    )
    camera = fitted_camera(
        rig.camera,
        reframe,
        recorded_focal_px=settings.recorded_focal_px,
        recorded_principal_px=settings.recorded_principal_px,
    )
    return FittedRecording(recording, reframe, reframe.apply(recording.events), camera)


def convert_recording(
    source: Path | str,
    target: Path | str,
    *,
    rig: RigConfig,
    fit: RecordingFitSettings | None = None,
) -> FittedRecording:
    """Write a recording, fitted into rig.camera by `fit` (as fit_recording), as an events
    `.npz` (with the fitted calibration as focal_px and principal_px) or as `.aedat4`."""
    target = Path(target)
    if target.suffix not in (".npz", AEDAT4_SUFFIX):
        raise RecordingError(f"cannot convert to {target.name}: write a .npz or {AEDAT4_SUFFIX}")
    fitted = fit_recording(source, rig=rig, fit=fit)
    size = (fitted.camera.width_px, fitted.camera.height_px)
    if target.suffix == ".npz":
        write_events_npz(
            target,
            fitted.events,
            width_px=size[0],
            height_px=size[1],
            calibration=(fitted.camera.focal_px, *fitted.camera.principal_px),
        )
    else:
        write_aedat4(target, fitted.events, width_px=size[0], height_px=size[1])
    return fitted


def _to_events(t_us: Any, x: Any, y: Any, p: Any) -> Events:
    """EVENT_DTYPE events from parallel (N,) arrays; polarity ON where p > 0."""
    events = np.empty(len(t_us), dtype=EVENT_DTYPE)
    events["t_us"] = t_us
    events["x"] = x
    events["y"] = y
    events["p"] = np.asarray(p) > 0
    return events


def _extent(x: Any, y: Any) -> tuple[int, int]:
    return (int(np.max(x)) + 1, int(np.max(y)) + 1) if len(x) else (1, 1)


def _read_faery(path: Path, size_px: tuple[int, int] | None) -> Recording:
    faery = importlib.import_module("faery")
    what = FAERY_SUFFIXES[path.suffix.lower()]
    if what == "Prophesee EVT":
        # faery reads a file without the line as EVT 3.0.
        what = f"Prophesee {_evt_version(path) or 'EVT 3.0 (no % evt line)'}"
    try:
        # A file that states its size reports it whatever the fallback.
        stated = {
            tuple(faery.events_stream_from_file(path, dimensions_fallback=probe).dimensions())
            for probe in _PROBE_SIZES
        }
        size_from: SizeFrom = "file"
        plugin = _plugin_size(path) if what.startswith("Prophesee") else None
        if len(stated) == 1:
            size = next(iter(stated))
        elif size_px is not None:
            size_from, size = "setting", size_px
        else:
            size_from, size = "events", (_LARGEST_PX, _LARGEST_PX)
        raw = faery.events_stream_from_file(path, dimensions_fallback=size).to_array()
    except RuntimeError as error:
        raise RecordingError(f"{path} is not a readable {what} file: {error}") from None
    if size_from == "events":
        size = _extent(raw["x"], raw["y"])
        # The sensor the plugin names, unless the events lie outside it (a plugin the
        # table has wrong): the extent can be a few pixels short of the sensor.
        if plugin is not None and size[0] <= plugin[0] and size[1] <= plugin[1]:
            size_from, size = "plugin", plugin
    width, height = size
    events = _to_events(raw["t"].astype(np.int64), raw["x"], raw["y"], raw["on"])
    return Recording(path, what, events, int(width), int(height), size_from)


def _header_value(path: Path, key: bytes) -> str | None:
    """The value of a Prophesee file's `% KEY VALUE` header line (None: no such line)."""
    with path.open("rb") as handle:
        for line in handle:
            if not line.startswith(b"%"):
                return None
            words = line[1:].split()
            if len(words) >= 2 and words[0] == key:
                return words[1].decode("ascii", "replace")
    return None


def _evt_version(path: Path) -> str | None:
    """The `% evt X.Y` header line of a Prophesee .raw file, as "EVT X.Y" (None: no line)."""
    version = _header_value(path, b"evt")
    return None if version is None else f"EVT {version}"


def _plugin_size(path: Path) -> tuple[int, int] | None:
    """(width, height) of the sensor the `% plugin_name` header line names (`PLUGIN_SIZES`);
    None without the line or for a plugin not in the table."""
    plugin = _header_value(path, b"plugin_name")
    if plugin is None:
        return None
    return next((size for part, size in PLUGIN_SIZES if part in plugin.lower()), None)


def _first_of(names: Any, field: str) -> str | None:
    """The first accepted name of `field` among `names` (a group's keys, a dtype's fields)."""
    return next((name for name in _FIELD_NAMES[field] if name in names), None)


def _stated_size(*nodes: Any) -> tuple[int, int] | None:
    """(width, height) from the attributes a writer left: width/height, geometry "WxH",
    or sensor_resolution (height, width), on any of the nodes."""
    for node in nodes:
        attrs = node.attrs
        if "width" in attrs and "height" in attrs:
            return int(attrs["width"]), int(attrs["height"])
        if "geometry" in attrs:
            text = attrs["geometry"]
            text = text.decode() if isinstance(text, bytes) else str(text)
            across, _, down = text.lower().partition("x")
            if across.strip().isdigit() and down.strip().isdigit():
                return int(across), int(down)
        if "sensor_resolution" in attrs:
            rows, columns = (int(v) for v in attrs["sensor_resolution"][:2])
            return columns, rows
    return None


def _microseconds(t: Any) -> Any:
    """Times as int64 us: integers are microseconds already, floats are seconds."""
    t = np.asarray(t)
    if np.issubdtype(t.dtype, np.floating):
        return np.round(t * 1e6).astype(np.int64)
    return t.astype(np.int64)


def _read_hdf5(path: Path, size_px: tuple[int, int] | None) -> Recording:
    h5py = importlib.import_module("h5py")
    try:
        with h5py.File(path, "r") as handle:
            layout, node, columns = _find_layout(handle, h5py)
            if columns is None:
                raise RecordingError(
                    f"{path}: no events in a known HDF5 layout (looked for "
                    f"{'; '.join(where for where, _ in HDF5_LAYOUTS)})"
                )
            t_us = _microseconds(columns["t"])
            if "t_offset" in handle and layout.startswith("events/"):
                t_us = t_us + int(np.asarray(handle["t_offset"]))
            x, y = np.asarray(columns["x"]), np.asarray(columns["y"])
            stated = _stated_size(node, node.parent, handle)
            events = _to_events(t_us, x, y, columns["p"])
    except OSError as error:
        # h5py raises OSError for what is not HDF5, for a truncated file, and for a
        # dataset whose compression filter it lacks (Prophesee's ECF).
        raise RecordingError(f"{path} is not a readable HDF5 recording: {error}") from None
    size_from: SizeFrom = "file"
    if stated is None:
        size_from, stated = ("setting", size_px) if size_px else ("events", _extent(x, y))
    order = np.argsort(events["t_us"], kind="stable")
    if np.any(order != np.arange(order.size)):
        events = events[order]  # some writers store chunks out of order
    return Recording(path, f"HDF5 ({layout})", events, stated[0], stated[1], size_from)


def _find_layout(handle: Any, h5py: Any) -> tuple[str, Any, dict[str, Any] | None]:
    """(layout, node, columns x/y/t/p as arrays) of the first known layout in the file."""
    for where in ("events", "CD/events", "davis/left/events", ""):
        if where and where not in handle:
            continue
        node = handle[where] if where else handle
        if isinstance(node, h5py.Group):
            names = {field: _first_of(node, field) for field in _FIELD_NAMES}
            if all(names.values()):
                listed = ",".join(str(name) for name in names.values())
                layout = f"{where}/{{{listed}}}" if where else f"{{{listed}}} at the root"
                return layout, node, {f: node[str(name)][()] for f, name in names.items()}
        elif node.dtype.names:
            names = {field: _first_of(node.dtype.names, field) for field in _FIELD_NAMES}
            if all(names.values()):
                data = node[()]
                return where, node, {f: data[str(name)] for f, name in names.items()}
        elif node.ndim == 2 and node.shape[1] == 4:
            data = node[()]
            columns = {"x": data[:, 0], "y": data[:, 1], "t": data[:, 2], "p": data[:, 3]}
            return f"{where} (N, 4)", node, columns
    return "", handle, None
