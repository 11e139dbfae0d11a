"""Binary Event History Images (paper eq. 1) and their bit packing for the wire.

A BEHI at time T marks every pixel that saw at least one event since the start:

    I_T(x, y) = 1  iff  some event e_i has x_i = x, y_i = y and start <= t_i < T.

The sliding variant marks pixels whose latest event lies in [T - window, T) instead, so the
trail's length encodes the ball's speed (see docs/paper.md, where the paper is silent).

`BehiAccumulator` is incremental: a BEHI at T + 10 ms scatters only the events that arrived
since the BEHI at T. Events are applied lazily, when an image is asked for, so a batch that
straddles T (a camera packet that ends after the tick) needs no splitting by the caller:
`image(T)` holds exactly the events with t < T, the rest wait for the next image.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, cast

import numpy as np
import numpy.typing as npt

from services.sensor.events import EVENT_DTYPE, Events
from services.sensor.kernels import (
    count_off_sensor,
    index_events,
    scatter_cells,
    scatter_latest,
    scatter_ones,
    warm_up,
)
from services.sensor.resize import cell_bounds
from shared.config import BehiSettings
from shared.errors import EvcatcherError

Window = Literal["since_trigger", "sliding"]
WINDOWS: tuple[Window, ...] = ("since_trigger", "sliding")

# Coordinates are int16 on the wire and in memory.
MAX_SENSOR_PX = 32767


def _field_offset(name: str) -> int:
    fields = EVENT_DTYPE.fields
    assert fields is not None
    return int(fields[name][1])


# x and y as one little-endian uint32, x + 65536 y, read in a single strided pass (y follows x
# in EVENT_DTYPE). A negative coordinate reads as >= 32768 in its half, so two max() calls
# find every event off the sensor.
assert _field_offset("y") == _field_offset("x") + 2
_PACKED_XY = np.dtype(
    {
        "names": ["xy"],
        "formats": ["<u4"],
        "offsets": [_field_offset("x")],
        "itemsize": EVENT_DTYPE.itemsize,
    }
)

# "No event yet" in the latest-time buffer; far below any rig time, and T - window never
# underflows against it.
_NO_EVENT_US = np.iinfo(np.int64).min // 4


# Before the first image (and the start of a fresh accumulator): earlier than any event.
_NO_IMAGE_US = int(np.iinfo(np.int64).min)


class BehiError(EvcatcherError):
    """Events or images that cannot make a BEHI: wrong dtype, off the sensor, out of order."""


def check_events(events: Events) -> None:
    """Raise BehiError unless events is a 1-D EVENT_DTYPE array (shape (n,))."""
    if not isinstance(events, np.ndarray) or events.dtype != EVENT_DTYPE:
        got = events.dtype if isinstance(events, np.ndarray) else type(events).__name__
        raise BehiError(f"events have dtype {got}, expected EVENT_DTYPE {EVENT_DTYPE}")
    if events.ndim != 1:
        raise BehiError(f"events must be a 1-D array, got shape {events.shape}")


def _raise_off_sensor(events: Events, width_px: int, height_px: int) -> None:
    """Name how many of events ((n,) EVENT_DTYPE) lie off the sensor, and the first one."""
    x, y = events["x"], events["y"]
    bad = (x < 0) | (x >= width_px) | (y < 0) | (y >= height_px)
    i = int(np.flatnonzero(bad)[0])
    raise BehiError(
        f"{int(bad.sum())} of {events.size} events fall outside the {width_px}x{height_px} "
        f"sensor (first at index {i}: t_us={int(events['t_us'][i])}, x={int(x[i])}, y={int(y[i])})"
    )


class _PixelIndexer:
    """y * W + x for batches of events, in one compiled pass with the bounds check."""

    def __init__(self, width_px: int, height_px: int) -> None:
        self.width_px = width_px
        self.height_px = height_px

    def into(self, events: Events, out: npt.NDArray[np.intp]) -> None:
        """Write the index of each event into out (both shape (n,)); BehiError if off the sensor."""
        # x and y read as one uint32 per event: a negative coordinate reads as >= 32768.
        packed = events.view(_PACKED_XY)["xy"]
        if index_events(packed, self.width_px, self.height_px, out):
            _raise_off_sensor(events, self.width_px, self.height_px)


def pixel_index(events: Events, *, width_px: int, height_px: int) -> npt.NDArray[np.intp]:
    """Row-major pixel index y * W + x of each event; BehiError if any lies off the sensor.

    events: (n,) EVENT_DTYPE. Returns (n,) intp, a new array.
    """
    check_events(events)
    index = np.empty(events.shape[0], dtype=np.intp)
    _PixelIndexer(width_px, height_px).into(events, index)
    return index


def _first_at_or_after(t_us: npt.NDArray[np.int64], value_us: int) -> int:
    """Index of the first time >= value_us in t_us ((n,) int64, sorted, may be strided)."""
    # np.searchsorted copies a strided field view (a full pass); bisect reads log2(n) items.
    if t_us.shape[0] == 0 or int(t_us[-1]) < value_us:
        return int(t_us.shape[0])
    return bisect.bisect_left(cast(Sequence[int], t_us), value_us)


@dataclass
class _Batch:
    """Added events not yet in an image: their times and packed x + 65536 y (views of the
    caller's array, both (k,))."""

    t_us: npt.NDArray[np.int64]
    xy: npt.NDArray[np.uint32]


class CellClock:
    """Each cell's latest event time, for the cells a maxpool resize of one region of the
    sensor to S x S makes (`resize.cell_bounds`): (S, S) int64.

    A cell of the maxpool BEHI of the window [since, t) is on when any of its pixels saw an
    event in it; with every event before t added (times rise), that is `latest >= since`. So
    the BEHI of any window, the since-trigger, sliding and recent ones alike, is one compare of
    S x S times, where resizing a pixel image reads every pixel of the region (bench_behi.py).
    """

    def __init__(self, region: tuple[int, int, int, int], size_px: int) -> None:
        x0, y0, width, height = region
        self.origin = np.array([x0, y0], dtype=np.int64)
        # The cells of each of the region's rows and columns.
        self.members = (self._members(height, size_px), self._members(width, size_px))
        self.latest = np.full((size_px, size_px), _NO_EVENT_US, dtype=np.int64)

    @staticmethod
    def _members(source_px: int, size_px: int) -> npt.NDArray[np.intp]:
        """(2, source_px): the first and the last cell holding each source pixel."""
        low, high = cell_bounds(source_px, size_px)
        pixel = np.arange(source_px)
        first = np.searchsorted(high, pixel, side="right")
        last = np.searchsorted(low, pixel, side="right") - 1
        return np.ascontiguousarray(np.stack([first, last]), dtype=np.intp)

    def reset(self) -> None:
        """Forget every event."""
        self.latest.fill(_NO_EVENT_US)

    def add(self, packed_xy: npt.NDArray[np.uint32], t_us: npt.NDArray[np.int64]) -> None:
        """Events (packed x + 65536 y, their times; in time order, after every earlier one)."""
        scatter_cells(packed_xy, t_us, self.origin, self.members, self.latest)

    def image(self, since_us: int) -> npt.NDArray[np.uint8]:
        """(S, S) uint8 0/1: the cells with an event at or after since_us."""
        on: npt.NDArray[np.uint8] = (self.latest >= since_us).view(np.uint8)
        return on


class BehiAccumulator:
    """Incremental BEHI of one W x H sensor, since a start time or over a sliding window.

    Call `reset(start_us)` at the trigger, `add(events)` as batches arrive (time sorted,
    batches in time order), and `image(t_us)` at each tick, with non-decreasing times.
    """

    def __init__(
        self,
        width_px: int,
        height_px: int,
        *,
        window: Window = "since_trigger",
        window_us: int | None = None,
    ) -> None:
        if not (0 < width_px <= MAX_SENSOR_PX and 0 < height_px <= MAX_SENSOR_PX):
            raise BehiError(
                f"sensor size {width_px}x{height_px} px is outside 1..{MAX_SENSOR_PX} per side"
            )
        if window not in WINDOWS:
            raise BehiError(f"unknown BEHI window {window!r}; expected one of {WINDOWS}")
        if window == "sliding" and (window_us is None or window_us <= 0):
            raise BehiError(f"a sliding BEHI needs window_us > 0, got {window_us}")
        self.width_px = width_px
        self.height_px = height_px
        self.window: Window = window
        self.window_us = int(window_us) if window_us is not None else None
        n_px = width_px * height_px
        # since_trigger keeps one byte per pixel; sliding keeps each pixel's latest event time.
        self._seen = np.zeros(n_px, dtype=np.uint8) if window == "since_trigger" else None
        self._latest_us = (
            np.full(n_px, _NO_EVENT_US, dtype=np.int64) if window == "sliding" else None
        )
        self._pending: list[_Batch] = []
        # Cell clocks fed every applied event (`attach`).
        self._clocks: list[CellClock] = []
        warm_up()
        # Times of applied batches that may still lie in the sliding window, for n_events.
        self._applied_t_us: list[npt.NDArray[np.int64]] = []
        self.reset(_NO_IMAGE_US)

    @classmethod
    def from_settings(
        cls, settings: BehiSettings, *, width_px: int, height_px: int
    ) -> BehiAccumulator:
        """An accumulator with the window of `settings` (sliding_window_s in whole microseconds)."""
        return cls(
            width_px,
            height_px,
            window=settings.window,
            window_us=round(settings.sliding_window_s * 1e6),
        )

    def attach(self, clock: CellClock) -> None:
        """Feed `clock` every event as it enters the image (before the start: none), from
        the next reset on."""
        self._clocks.append(clock)

    def reset(self, start_us: int) -> None:
        """Forget every event; later images hold only events at or after start_us."""
        for clock in self._clocks:
            clock.reset()
        if self._seen is not None:
            self._seen.fill(0)
        if self._latest_us is not None:
            self._latest_us.fill(_NO_EVENT_US)
        self._pending.clear()
        self._applied_t_us.clear()
        self.start_us = int(start_us)
        # Time of the latest image: every added event before it is in the buffers.
        self._image_us = _NO_IMAGE_US
        self._added_until_us = self.start_us
        self._last_applied_us: int | None = None
        self._n_applied = 0

    def add(self, events: Events) -> None:
        """Queue events (shape (n,), EVENT_DTYPE, time sorted) for the next images.

        Events before the start are ignored. Raises BehiError for events off the sensor, or
        a batch that starts before the previous batch ended. The array must not be modified
        while its events wait for an image (its times are kept as a view).
        """
        check_events(events)
        if events.size == 0:
            return
        t_us = events["t_us"]
        if int(t_us[0]) < self.start_us:
            events = events[_first_at_or_after(t_us, self.start_us) :]
            if events.size == 0:
                return
            t_us = events["t_us"]
        first_us = int(t_us[0])
        if first_us < self._added_until_us:
            raise BehiError(
                f"events at t_us={first_us} arrive after events up to t_us={self._added_until_us}:"
                " batches must be added in time order"
            )
        xy = events.view(_PACKED_XY)["xy"]
        # Checked now, so a bad batch is refused whole; scattered when an image needs it.
        if count_off_sensor(xy, self.width_px, self.height_px):
            _raise_off_sensor(events, self.width_px, self.height_px)
        self._pending.append(_Batch(t_us, xy))
        self._added_until_us = int(t_us[-1])

    def _apply(self, batch: _Batch, stop: int) -> None:
        """Put the first `stop` events of a pending batch into the image."""
        t_us = batch.t_us[:stop]
        if self._seen is not None:
            scatter_ones(batch.xy[:stop], self.width_px, self._seen)
        else:
            assert self._latest_us is not None
            # Within a batch times rise, so the last (latest) time of a pixel is the one kept.
            scatter_latest(batch.xy[:stop], t_us, self.width_px, self._latest_us)
            self._applied_t_us.append(t_us)
        for clock in self._clocks:
            clock.add(batch.xy[:stop], t_us)
        self._last_applied_us = int(t_us[-1])
        self._n_applied += stop

    def _advance(self, t_us: int) -> None:
        if t_us < self._image_us:
            raise BehiError(
                f"image at t_us={t_us} asked after the image at t_us={self._image_us}:"
                " image times must not decrease"
            )
        done = 0
        for batch in self._pending:
            stop = _first_at_or_after(batch.t_us, t_us)
            if stop > 0:
                self._apply(batch, stop)
            if stop < batch.t_us.shape[0]:
                # Later batches start later still: everything from here waits.
                batch.t_us, batch.xy = batch.t_us[stop:], batch.xy[stop:]
                break
            done += 1
        del self._pending[:done]
        self._image_us = t_us
        if self.window_us is not None:
            begin_us = self._window_start_us()
            while self._applied_t_us and int(self._applied_t_us[0][-1]) < begin_us:
                self._applied_t_us.pop(0)

    def settle(self, t_us: int) -> None:
        """Put every event before t_us into the image (and the attached clocks), as `image`
        does, without reading the image; later times must not be earlier."""
        self._advance(int(t_us))

    def image(
        self,
        t_us: int,
        *,
        copy: bool = True,
        region: tuple[slice, slice] | None = None,
        window_us: int | None = None,
    ) -> npt.NDArray[np.uint8]:
        """The BEHI at t_us: (H, W) uint8, 1 where a pixel saw an event in the window.

        The window is [start, t_us) or, sliding, [t_us - window_us, t_us) (and not before the
        start). `region` (rows, columns) returns only that part, and a sliding BEHI then
        compares only its pixels' times. A sliding BEHI may be asked for a shorter
        `window_us` than its own (1 .. its window). Times must not decrease between calls;
        BehiError otherwise. With copy=False the image may be a read-only view that later
        events change (read it at once).
        """
        t_us = int(t_us)
        if window_us is not None and (
            self.window_us is None or not 0 < window_us <= self.window_us
        ):
            raise BehiError(
                f"window_us {window_us} asked of a BEHI whose window is {self.window_us} us;"
                " only a sliding BEHI gives a shorter window"
            )
        self._advance(t_us)
        rows, cols = region if region is not None else (slice(None), slice(None))
        if self._seen is not None:
            seen = self._seen.reshape(self.height_px, self.width_px)[rows, cols]
            if copy:
                return seen.copy()
            seen.flags.writeable = False
            return seen
        assert self._latest_us is not None
        assert self.window_us is not None
        latest = self._latest_us.reshape(self.height_px, self.width_px)[rows, cols]
        window = self.window_us if window_us is None else window_us
        recent: npt.NDArray[np.uint8] = (latest >= t_us - window).view(np.uint8)
        return recent

    def _window_start_us(self) -> int:
        if self.window_us is None:
            return self.start_us
        return max(self.start_us, self._image_us - self.window_us)

    @property
    def last_event_us(self) -> int | None:
        """Time of the newest event in the latest image; None when that image is empty."""
        if self._last_applied_us is None or self._last_applied_us < self._window_start_us():
            return None
        return self._last_applied_us

    @property
    def n_events(self) -> int:
        """Events (repeats on a pixel included) in the window of the latest image."""
        if self._seen is not None:
            return self._n_applied
        begin_us = self._window_start_us()
        return sum(t.shape[0] - _first_at_or_after(t, begin_us) for t in self._applied_t_us)


def behis_for_shot(
    events: Events,
    *,
    start_us: int,
    period_us: int,
    count: int,
    width_px: int,
    height_px: int,
    window: Window = "since_trigger",
    window_us: int | None = None,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64]]:
    """The `count` BEHIs of one shot, at start + period, start + 2 period, ...

    events: (n,) EVENT_DTYPE, time sorted. Returns images (count, H, W) uint8 and t_us
    (count,) int64: the time of the last event in each BEHI, or the last microsecond of its
    window (end - 1, as the `Behi` message has it) when the BEHI is empty.
    """
    if count < 1 or period_us < 1:
        raise BehiError(f"need count >= 1 and period_us >= 1, got {count} and {period_us}")
    accumulator = BehiAccumulator(width_px, height_px, window=window, window_us=window_us)
    accumulator.reset(start_us)
    accumulator.add(events)
    images = np.empty((count, height_px, width_px), dtype=np.uint8)
    t_us = np.empty(count, dtype=np.int64)
    for k in range(count):
        end_us = start_us + (k + 1) * period_us
        images[k] = accumulator.image(end_us)
        last_us = accumulator.last_event_us
        t_us[k] = end_us - 1 if last_us is None else last_us
    return images, t_us


def pack_behi(image: npt.NDArray[np.uint8] | npt.NDArray[np.bool_]) -> bytes:
    """W*H bits, row-major, most significant bit first (np.packbits), from an (H, W) image.

    image: (H, W) bool or uint8; any non-zero pixel is on.
    """
    if image.ndim != 2:
        raise BehiError(f"a BEHI to pack must be (H, W), got shape {image.shape}")
    return np.packbits(image.reshape(-1) != 0).tobytes()


def packed_size_bytes(width_px: int, height_px: int) -> int:
    """Bytes that a packed W x H BEHI takes on the wire."""
    return (width_px * height_px + 7) // 8


def unpack_behi(data: bytes, width_px: int, height_px: int) -> npt.NDArray[np.uint8]:
    """The (H, W) uint8 BEHI (0/1) from `pack_behi` bytes; BehiError on a wrong length."""
    expected = packed_size_bytes(width_px, height_px)
    if width_px <= 0 or height_px <= 0 or len(data) != expected:
        raise BehiError(
            f"packed BEHI holds {len(data)} bytes; a {width_px}x{height_px} BEHI needs {expected}"
        )
    bits = np.unpackbits(np.frombuffer(data, dtype=np.uint8), count=width_px * height_px)
    return bits.reshape(height_px, width_px)
