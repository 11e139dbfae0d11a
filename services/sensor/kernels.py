"""Compiled inner loops of the BEHI accumulator (numba), with numpy fallbacks.

numba compiles each loop once per process (cached on disk); a host without numba runs the
numpy versions, about half as fast (bench/bench_behi.py prints both).
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

# numba is optional (the sensor extra installs it); Any keeps the decorated kernels untyped.
njit: Any = importlib.import_module("numba").njit if importlib.util.find_spec("numba") else None

HAVE_NUMBA = njit is not None


def _index_python(
    packed_xy: npt.NDArray[np.uint32], width_px: int, height_px: int, out: npt.NDArray[np.intp]
) -> int:
    """out[i] = y * W + x from packed x + 65536 y; returns how many lie off the sensor."""
    x = packed_xy & 0xFFFF
    y = packed_xy >> 16
    bad = int(np.count_nonzero((x >= width_px) | (y >= height_px)))
    np.copyto(out, y.astype(np.intp) * width_px + x)
    return bad


def _count_off_python(packed_xy: npt.NDArray[np.uint32], width_px: int, height_px: int) -> int:
    """How many of the packed x + 65536 y coordinates lie off a W x H sensor."""
    return int(
        np.count_nonzero(((packed_xy & 0xFFFF) >= width_px) | ((packed_xy >> 16) >= height_px))
    )


def _flat(packed_xy: npt.NDArray[np.uint32], width_px: int) -> npt.NDArray[np.intp]:
    return (packed_xy >> 16).astype(np.intp) * width_px + (packed_xy & 0xFFFF)


def _scatter_ones_python(
    packed_xy: npt.NDArray[np.uint32], width_px: int, seen: npt.NDArray[np.uint8]
) -> None:
    seen[_flat(packed_xy, width_px)] = 1


def _scatter_latest_python(
    packed_xy: npt.NDArray[np.uint32],
    t_us: npt.NDArray[np.int64],
    width_px: int,
    latest: npt.NDArray[np.int64],
) -> None:
    # Times rise within a batch and numpy assigns repeated indices in order: the latest stays.
    latest[_flat(packed_xy, width_px)] = t_us


def _any_cells_python(
    on: npt.NDArray[np.uint8],
    rows: npt.NDArray[np.intp],
    cols: npt.NDArray[np.intp],
    out: npt.NDArray[np.uint8],
) -> None:
    """out[r, c] = 1 if any on[rows[0, r]:rows[1, r], cols[0, c]:cols[1, c]] is non-zero.

    on: (H, W) uint8 or bool; rows (2, S) and cols (2, S) intp cell bounds; out (S, S) uint8.
    """
    for r in range(out.shape[0]):
        band: npt.NDArray[np.bool_] = np.any(on[rows[0, r] : rows[1, r]] != 0, axis=0)
        for c in range(out.shape[1]):
            out[r, c] = band[cols[0, c] : cols[1, c]].any()


def _scatter_cells_python(
    packed_xy: npt.NDArray[np.uint32],
    t_us: npt.NDArray[np.int64],
    origin: npt.NDArray[np.int64],
    members: tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]],
    latest: npt.NDArray[np.int64],
) -> None:
    """latest[r, c] = t of each event in a region's cell (r, c), cells of a maxpool resize.

    origin (2,) int64: the region's corner (x0, y0) on the sensor; members (rows, cols), (2,
    H) and (2, W) intp: the first and last cell holding each of the region's rows and columns
    (cells that overlap share a pixel); latest (S, S) int64. Events outside the region are
    skipped.
    """
    rows, cols = members
    x = (packed_xy & 0xFFFF).astype(np.intp) - int(origin[0])
    y = (packed_xy >> 16).astype(np.intp) - int(origin[1])
    inside = (x >= 0) & (x < cols.shape[1]) & (y >= 0) & (y < rows.shape[1])
    x, y, t = x[inside], y[inside], t_us[inside]
    # A pixel in several cells is reached by several passes: each cell keeps the latest.
    for dr in range(int((rows[1] - rows[0]).max()) + 1):
        row = np.minimum(rows[0, y] + dr, rows[1, y])
        for dc in range(int((cols[1] - cols[0]).max()) + 1):
            np.maximum.at(latest, (row, np.minimum(cols[0, x] + dc, cols[1, x])), t)


index_events: Callable[..., int]
count_off_sensor: Callable[..., int]
scatter_ones: Callable[..., Any]
scatter_latest: Callable[..., Any]
any_cells: Callable[..., Any]
scatter_cells: Callable[..., Any]

if njit is not None:

    @njit(cache=True, nogil=True, boundscheck=False)  # type: ignore[untyped-decorator]
    def _index_numba(packed_xy: Any, width_px: int, height_px: int, out: Any) -> int:
        bad = 0
        for i in range(packed_xy.shape[0]):
            value = packed_xy[i]
            x = value & 0xFFFF
            y = value >> 16
            if x >= width_px or y >= height_px:
                bad += 1
                out[i] = 0
            else:
                out[i] = y * width_px + x
        return bad

    @njit(cache=True, nogil=True, boundscheck=False)  # type: ignore[untyped-decorator]
    def _count_off_numba(packed_xy: Any, width_px: int, height_px: int) -> int:
        bad = 0
        for i in range(packed_xy.shape[0]):
            value = packed_xy[i]
            if (value & 0xFFFF) >= width_px or (value >> 16) >= height_px:
                bad += 1
        return bad

    @njit(cache=True, nogil=True, boundscheck=False)  # type: ignore[untyped-decorator]
    def _scatter_ones_numba(packed_xy: Any, width_px: int, seen: Any) -> None:
        for i in range(packed_xy.shape[0]):
            value = packed_xy[i]
            seen[(value >> 16) * width_px + (value & 0xFFFF)] = 1

    @njit(cache=True, nogil=True, boundscheck=False)  # type: ignore[untyped-decorator]
    def _scatter_latest_numba(packed_xy: Any, t_us: Any, width_px: int, latest: Any) -> None:
        for i in range(packed_xy.shape[0]):
            value = packed_xy[i]
            latest[(value >> 16) * width_px + (value & 0xFFFF)] = t_us[i]

    @njit(cache=True, nogil=True, boundscheck=False)  # type: ignore[untyped-decorator]
    def _any_cells_numba(on: Any, rows: Any, cols: Any, out: Any) -> None:
        # Branch-free ORs, rows of a cell first (a loop the compiler vectorises), then columns.
        width = on.shape[1]
        band = np.empty(width, dtype=np.uint8)
        for r in range(out.shape[0]):
            band[:] = 0
            for y in range(rows[0, r], rows[1, r]):
                for x in range(width):
                    band[x] |= on[y, x] != 0
            for c in range(out.shape[1]):
                hit = 0
                for x in range(cols[0, c], cols[1, c]):
                    hit |= band[x]
                out[r, c] = hit

    @njit(cache=True, nogil=True, boundscheck=False)  # type: ignore[untyped-decorator]
    def _scatter_cells_numba(
        packed_xy: Any, t_us: Any, origin: Any, members: Any, latest: Any
    ) -> None:
        rows, cols = members
        height, width = rows.shape[1], cols.shape[1]
        for i in range(packed_xy.shape[0]):
            value = packed_xy[i]
            # int64 before the subtraction: uint32 minus a signed int is a float in numba.
            x = np.int64(value & 0xFFFF) - origin[0]
            y = np.int64(value >> 16) - origin[1]
            if x < 0 or x >= width or y < 0 or y >= height:
                continue
            for r in range(rows[0, y], rows[1, y] + 1):
                for c in range(cols[0, x], cols[1, x] + 1):
                    latest[r, c] = t_us[i]

    index_events, count_off_sensor = _index_numba, _count_off_numba
    scatter_ones, scatter_latest = _scatter_ones_numba, _scatter_latest_numba
    any_cells, scatter_cells = _any_cells_numba, _scatter_cells_numba
else:  # pragma: no cover
    count_off_sensor = _count_off_python
    index_events, scatter_ones, scatter_latest, any_cells, scatter_cells = (
        _index_python,
        _scatter_ones_python,
        _scatter_latest_python,
        _any_cells_python,
        _scatter_cells_python,
    )


@functools.cache
def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel now, not on the first live BEHI."""
    # Coordinates and times come contiguous, or as strided views of the event records.
    for step in (1, 2):
        xy = np.zeros(2 * step, dtype=np.uint32)[::step]
        t_us = np.zeros(2 * step, dtype=np.int64)[::step]
        index_events(xy, 1, 1, np.zeros(2, dtype=np.intp))
        count_off_sensor(xy, 1, 1)
        scatter_ones(xy, 1, np.zeros(1, dtype=np.uint8))
        scatter_latest(xy, t_us, 1, np.zeros(1, dtype=np.int64))
        one = np.zeros((2, 1), dtype=np.intp)
        scatter_cells(xy, t_us, np.zeros(2, dtype=np.int64), (one, one), np.zeros((1, 1), np.int64))
    cells = np.array([[0], [1]], dtype=np.intp)
    frozen = np.zeros((2, 3), np.uint8)
    frozen.flags.writeable = False
    # numba compiles each layout apart: a contiguous image, a crop (a strided view) of a
    # writable one, and the live sensor's crop of the accumulator's read-only view and that
    # whole view (behi.full_view) (a compile on the first live BEHI took long enough to lose
    # the first shot).
    for image in (frozen.copy(), np.zeros((2, 3), np.uint8)[:, :2], frozen[:, :2], frozen):
        any_cells(image, cells, cells, np.zeros((1, 1), dtype=np.uint8))
