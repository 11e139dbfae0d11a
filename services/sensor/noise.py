"""The background-activity filter: events with no neighbour firing shortly before them dropped.

The filter of jAER and libcaer (`BackgroundActivityFilter`, DAVIS firmware's background
activity filter): an event passes when one of the 8 pixels around it fired within `dt_us`
before it. A moving edge fires neighbouring pixels within a millisecond or two of each other;
leak and shot noise (`background_activity_hz`) fire pixels one at a time, so at 1 Hz per pixel
and 2 ms about 98 % of them go, and a hot pixel's own train does not pass itself. The
filter keeps one time per pixel (the latest event's) across every batch it is given, so a
stream may be fed in any batches.

`behi.noise_filter_us` (0: off) puts it in front of the BEHI pipeline (services/sensor/
pipeline.py), which serves the live sensor and the sample sets alike, so a model trained with
it sees what it serves on; with `behi.noise_filter_min_hz` only in shots whose sensor was that
noisy before the trigger (`activity_hz`: the events the filter drops there, per pixel per
second). With numba (the sensor extra) one compiled pass; without, numpy per
batch (the same events kept, ties in time and pixel in arrival order as the loop).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from services.sensor.events import Events
from services.sensor.kernels import njit

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

# The 8 neighbours' offsets (dx, dy).
_NEIGHBOURS = tuple((dx, dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dx or dy)
# The latest time of a pixel that has not fired.
_NEVER = -(1 << 62)


def _keep_python(
    t: IntArray, pixel: IntArray, latest: IntArray, stride: int, dt_us: int
) -> BoolArray:
    """`_keep_numba` in numpy, per batch: each neighbour's latest time before the batch, and
    its last event earlier in the batch (the batch sorted by pixel, then arrival)."""
    n = t.size
    arrival = np.arange(n, dtype=np.int64)
    order = np.argsort(pixel * n + arrival)
    sorted_key = (pixel * n + arrival)[order]
    keep = np.zeros(n, dtype=bool)
    for dx, dy in _NEIGHBOURS:
        near = pixel + dy * stride + dx
        keep |= t - latest[near] <= dt_us
        at = np.searchsorted(sorted_key, near * n + arrival, side="left") - 1
        earlier = order[np.maximum(at, 0)]
        keep |= (at >= 0) & (pixel[earlier] == near) & (t - t[earlier] <= dt_us)
    np.maximum.at(latest, pixel, t)
    return keep


if njit is not None:

    @njit(cache=True, nogil=True, boundscheck=False)  # type: ignore[untyped-decorator]
    def _keep_numba(t: Any, pixel: Any, latest: Any, stride: int, dt_us: int) -> Any:
        """Each event in order: kept if a neighbour's latest time is within dt_us; then its
        pixel's latest time is its own. pixel: indices into the bordered grid `latest`."""
        keep = np.zeros(t.size, dtype=np.bool_)
        for i in range(t.size):
            p = pixel[i]
            ti = t[i]
            for q in (p - stride - 1, p - stride, p - stride + 1, p - 1, p + 1):
                if ti - latest[q] <= dt_us:
                    keep[i] = True
            for q in (p + stride - 1, p + stride, p + stride + 1):
                if ti - latest[q] <= dt_us:
                    keep[i] = True
            latest[p] = ti
        return keep

    _keep = _keep_numba
else:
    _keep = _keep_python


class BackgroundActivityFilter:
    """The module's filter for a width_px x height_px sensor and a time constant dt_us."""

    def __init__(self, *, width_px: int, height_px: int, dt_us: int) -> None:
        if dt_us <= 0:
            raise ValueError(f"dt_us must be > 0, got {dt_us}")
        self.width_px, self.height_px, self.dt_us = width_px, height_px, int(dt_us)
        # One border pixel around the sensor, so that every neighbour has an index.
        self._stride = width_px + 2
        self._latest = np.full((height_px + 2) * self._stride, _NEVER, dtype=np.int64)

    def reset(self) -> None:
        """Forget every pixel's latest event."""
        self._latest.fill(_NEVER)

    def keep(self, events: Events) -> BoolArray:
        """Which of `events` ((N,) EVENT_DTYPE, time sorted, on the sensor) pass; the pixels'
        latest times then include them."""
        if events.size == 0:
            return np.zeros(0, dtype=bool)
        out: BoolArray = _keep(
            events["t_us"].astype(np.int64),
            self.pixels(events),
            self._latest,
            self._stride,
            self.dt_us,
        )
        return out

    def pixels(self, events: Events) -> IntArray:
        """Each event's index into the filter's grid (the sensor with a border of one)."""
        out: IntArray = (events["y"].astype(np.int64) + 1) * self._stride + events["x"] + 1
        return out

    def __call__(self, events: Events) -> Events:
        """The events that pass (`keep`)."""
        kept: Events = events[self.keep(events)]
        return kept

    def activity_hz(self, events: Events, *, until_us: int, span_us: int) -> float:
        """The sensor's background activity: of `events` (time sorted), those in the span_us
        before until_us that the filter drops, per pixel per second. The filter starts afresh
        for this and is left so."""
        if span_us <= 0:
            raise ValueError(f"span_us must be > 0, got {span_us}")
        times = events["t_us"]
        first, last = np.searchsorted(times, [until_us - span_us, until_us], side="left")
        self.reset()
        dropped = int(np.count_nonzero(~self.keep(events[first:last])))
        self.reset()
        return dropped / (self.width_px * self.height_px * span_us * 1e-6)
