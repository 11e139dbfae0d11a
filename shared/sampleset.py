"""Labelled network inputs on disk: what the sensor's representations hand to training.

A sample set is the offline twin of the live BEHI stream: the sensor turns a shot dataset
into network inputs (BEHI, event volume or grayscale stack) and their labels; the infer
service trains and evaluates on it without importing the sensor. One `.npz` file:

- `inputs`: (N, C, S, S) network inputs at S x S, dtype uint8 (binary or grayscale) or
  float16 (event volume);
- `t_s`: (N,) float64 time of the input (the last event it holds), relative to the trigger;
- `elapsed_s`: (N,) float64 time the input has been accumulating (since the trigger, or the
  sliding window's length);
- `x_m`, `ttc_s`: (N,) float64 labels: ball x at `t_s`, time from `t_s` to impact;
- `shot`: (N,) int32 index of the shot each input belongs to;
- `impact_x_m`, `impact_t_s`: (shots,) float64 per-shot labels (impact time since trigger);
- `speed_mps`: (shots,) float64 launch speed of each shot;
- `present`: (N,) bool, False for a negative (an input with no incoming ball: no ball, a
  still or noisy scene, a ball crossing the view; its x and TTC labels are 0 and mean
  nothing). Optional: a set without it (version 1) holds only flights. A negative "shot" is
  a window of inputs after a trigger, with impact labels 0 and speed NaN;
- `meta`: a JSON string: representation name, input size, source dataset, settings, and
  with negatives `shot_kinds`, one name per shot ("flight", or the negative's kind).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from shared.errors import EvcatcherError

# Version 2 adds `present`; a set with only flights is still written as version 1.
SAMPLESET_VERSION = 2
_VERSIONS = (1, 2)
FLIGHT_KIND = "flight"
# The representations (services/sensor/samples.py) whose inputs are BEHIs: 0/1 images, what
# the live sensor publishes.
BEHI_REPRESENTATIONS = ("behi", "behi_sliding")
_ARRAYS = (
    "inputs",
    "t_s",
    "elapsed_s",
    "x_m",
    "ttc_s",
    "shot",
    "impact_x_m",
    "impact_t_s",
    "speed_mps",
)


class SampleSetError(EvcatcherError):
    """A sample set file is missing, corrupt, or not what the caller needs."""


@dataclass
class SampleSet:
    """Network inputs and labels for a set of shots (see the module docstring for shapes)."""

    inputs: npt.NDArray[Any]
    t_s: npt.NDArray[np.float64]
    elapsed_s: npt.NDArray[np.float64]
    x_m: npt.NDArray[np.float64]
    ttc_s: npt.NDArray[np.float64]
    shot: npt.NDArray[np.int32]
    impact_x_m: npt.NDArray[np.float64]
    impact_t_s: npt.NDArray[np.float64]
    speed_mps: npt.NDArray[np.float64]
    meta: dict[str, Any] = field(default_factory=dict)
    # (N,) bool, False for a negative; None: every input shows an incoming ball.
    present: npt.NDArray[np.bool_] | None = None

    def presence(self) -> npt.NDArray[np.bool_]:
        """(N,) bool: True where the input shows an incoming ball."""
        if self.present is None:
            return np.ones(len(self), dtype=bool)
        return self.present

    def shot_kinds(self) -> list[str]:
        """One name per shot: "flight", or the kind of a negative window."""
        kinds = self.meta.get("shot_kinds")
        if kinds is None:
            return [FLIGHT_KIND] * int(self.impact_x_m.shape[0])
        return [str(kind) for kind in kinds]

    def flights(self) -> SampleSet:
        """The shots of incoming balls only (all of them in a set without negatives)."""
        kinds = self.shot_kinds()
        return self.subset([i for i, kind in enumerate(kinds) if kind == FLIGHT_KIND])

    def negatives(self, kind: str | None = None) -> SampleSet:
        """The negative windows (of one kind, or all)."""
        kinds = self.shot_kinds()
        return self.subset(
            [i for i, k in enumerate(kinds) if k != FLIGHT_KIND and (kind is None or k == kind)]
        )

    @property
    def representation(self) -> str:
        return str(self.meta.get("representation", "unknown"))

    @property
    def input_size_px(self) -> int:
        return int(self.inputs.shape[-1])

    @property
    def channels(self) -> int:
        return int(self.inputs.shape[1])

    def __len__(self) -> int:
        return int(self.inputs.shape[0])

    def validate(self) -> None:
        """Raise SampleSetError if shapes disagree or labels are missing or not finite."""
        n = self.inputs.shape[0]
        if self.inputs.ndim != 4 or self.inputs.shape[2] != self.inputs.shape[3]:
            raise SampleSetError(f"inputs must be (N, C, S, S), got {self.inputs.shape}")
        for name in ("t_s", "elapsed_s", "x_m", "ttc_s", "shot"):
            value = getattr(self, name)
            if value.shape != (n,):
                raise SampleSetError(f"{name} has shape {value.shape}, expected ({n},)")
        shots = self.impact_x_m.shape[0]
        for name in ("impact_t_s", "speed_mps"):
            if getattr(self, name).shape != (shots,):
                raise SampleSetError(f"{name} must have one value per shot ({shots})")
        if n and (self.shot.min() < 0 or self.shot.max() >= shots):
            raise SampleSetError("shot indices fall outside the per-shot label arrays")
        for name in ("x_m", "ttc_s", "impact_x_m", "impact_t_s"):
            if not np.isfinite(getattr(self, name)).all():
                raise SampleSetError(f"labels {name} hold NaN or inf (a shot without labels?)")
        if self.present is not None and self.present.shape != (n,):
            raise SampleSetError(f"present has shape {self.present.shape}, expected ({n},)")
        kinds = self.meta.get("shot_kinds")
        if kinds is not None and len(kinds) != shots:
            raise SampleSetError(f"meta shot_kinds has {len(kinds)} names for {shots} shots")

    def subset(self, shots: npt.ArrayLike) -> SampleSet:
        """The samples of the given shot indices, renumbered 0..len(shots)-1 in that order."""
        wanted = np.asarray(shots, dtype=np.int64)
        remap = np.full(self.impact_x_m.shape[0], -1, dtype=np.int64)
        remap[wanted] = np.arange(wanted.size)
        keep = remap[self.shot] >= 0
        meta = dict(self.meta)
        if "shot_kinds" in meta:
            meta["shot_kinds"] = [meta["shot_kinds"][i] for i in wanted.tolist()]
        return SampleSet(
            inputs=self.inputs[keep],
            t_s=self.t_s[keep],
            elapsed_s=self.elapsed_s[keep],
            x_m=self.x_m[keep],
            ttc_s=self.ttc_s[keep],
            shot=remap[self.shot[keep]].astype(np.int32),
            impact_x_m=self.impact_x_m[wanted],
            impact_t_s=self.impact_t_s[wanted],
            speed_mps=self.speed_mps[wanted],
            meta=meta,
            present=None if self.present is None else self.present[keep],
        )


def concat_samplesets(parts: list[SampleSet]) -> SampleSet:
    """One set of the shots of every part, in order (shot indices renumbered).

    The parts must hold the same representation and input shape; the first part's meta is
    kept, with `shot_kinds` and `sources` (each part's dataset) over all of them.
    """
    if not parts:
        raise SampleSetError("no sample sets to join")
    first = parts[0]
    for part in parts[1:]:
        if (
            part.representation != first.representation
            or part.inputs.shape[1:] != (first.inputs.shape[1:])
        ):
            raise SampleSetError(
                f"cannot join {part.representation} {part.inputs.shape[1:]} inputs to "
                f"{first.representation} {first.inputs.shape[1:]} ones"
            )
    offsets = np.cumsum([0] + [int(p.impact_x_m.shape[0]) for p in parts[:-1]])
    has_negatives = any(p.present is not None for p in parts)
    meta = dict(first.meta)
    meta["shot_kinds"] = [kind for part in parts for kind in part.shot_kinds()]
    meta["sources"] = [str(part.meta.get("dataset", "")) for part in parts]
    return SampleSet(
        inputs=np.concatenate([p.inputs for p in parts]),
        t_s=np.concatenate([p.t_s for p in parts]),
        elapsed_s=np.concatenate([p.elapsed_s for p in parts]),
        x_m=np.concatenate([p.x_m for p in parts]),
        ttc_s=np.concatenate([p.ttc_s for p in parts]),
        shot=np.concatenate([p.shot + o for p, o in zip(parts, offsets, strict=True)]).astype(
            np.int32
        ),
        impact_x_m=np.concatenate([p.impact_x_m for p in parts]),
        impact_t_s=np.concatenate([p.impact_t_s for p in parts]),
        speed_mps=np.concatenate([p.speed_mps for p in parts]),
        meta=meta,
        present=np.concatenate([p.presence() for p in parts]) if has_negatives else None,
    )


def save_sampleset(path: Path | str, samples: SampleSet) -> None:
    """Write atomically: a file that was not finished never appears under `path`."""
    samples.validate()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    version = 1 if samples.present is None else SAMPLESET_VERSION
    meta = dict(samples.meta, version=version)
    arrays = {name: getattr(samples, name) for name in _ARRAYS}
    if samples.present is not None:
        arrays["present"] = samples.present.astype(bool)
    partial = path.with_name(path.name + ".partial")
    with partial.open("wb") as handle:
        np.savez_compressed(handle, meta=np.array(json.dumps(meta)), **arrays)
    os.replace(partial, path)


def _why(error: Exception) -> str:
    """numpy's failure in words, without its advice to load with allow_pickle (that would run
    code from the file)."""
    text = str(error)
    if "pickle" in text:
        return "it is not an .npz of plain arrays (it is not loaded as pickled objects)"
    return text.strip().splitlines()[0] if text.strip() else type(error).__name__


def load_sampleset(path: Path | str) -> SampleSet:
    """Read a sample set; raise SampleSetError naming the file and what is wrong with it."""
    path = Path(path)
    if not path.exists():
        raise SampleSetError(f"sample set not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [name for name in (*_ARRAYS, "meta") if name not in data.files]
            if missing:
                raise SampleSetError(f"{path} is not a sample set: missing {', '.join(missing)}")
            arrays = {name: data[name] for name in _ARRAYS}
            present = data["present"].astype(bool) if "present" in data.files else None
            meta = json.loads(str(data["meta"]))
    except SampleSetError:
        raise
    except Exception as error:  # zipfile, zlib and numpy all raise their own types
        raise SampleSetError(f"{path} is corrupt or not a sample set: {_why(error)}") from None
    if meta.get("version") not in _VERSIONS:
        raise SampleSetError(
            f"{path} has sample set version {meta.get('version')}, expected one of {_VERSIONS}"
        )
    samples = SampleSet(meta=meta, present=present, **arrays)
    samples.validate()
    return samples
