"""Resizing sensor images to the network's S x S input, for any ratio (640x480 -> 250x250).

Output pixel (i, j) covers the source rows floor(i H / S) .. ceil((i + 1) H / S) - 1 and the
columns likewise. With a non-integer ratio neighbouring cells share their boundary row or
column, so every source pixel lies in at least one cell and a one-pixel trail cannot fall
between cells. Cell sums come from cumulative sums along each axis in turn, which handles
overlapping cells (np.maximum.reduceat cannot) and costs two passes over the image.

How a binary image is resized decides whether a one-pixel trail survives (docs/paper.md,
where the paper is silent): max-pool keeps every trail pixel, area turns it into faint grey,
nearest samples one pixel per cell and drops most of a thin diagonal. bench/bench_behi.py
measures it.
"""

from __future__ import annotations

import functools
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from services.sensor.kernels import HAVE_NUMBA, any_cells
from shared.errors import EvcatcherError

ResizeMethod = Literal["maxpool", "area", "nearest"]
RESIZE_METHODS: tuple[ResizeMethod, ...] = ("maxpool", "area", "nearest")


class ResizeError(EvcatcherError):
    """An image or size that cannot be resized: wrong shape, size or method."""


@functools.lru_cache(maxsize=64)
def cell_bounds(source_px: int, size_px: int) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """First and one-past-last source index of each of size_px cells: two (size_px,) intp
    arrays (read-only: they are cached, the live sensor asks every 10 ms)."""
    i = np.arange(size_px, dtype=np.intp)
    low = (i * source_px) // size_px
    high = -((-(i + 1) * source_px) // size_px)  # ceil without floats
    low.flags.writeable = False
    high.flags.writeable = False
    return low, high


@functools.lru_cache(maxsize=64)
def _bounds(source_px: int, size_px: int) -> npt.NDArray[np.intp]:
    """cell_bounds as one (2, size_px) array, the compiled kernel's form."""
    return np.stack(cell_bounds(source_px, size_px))


def _check(values: npt.NDArray[Any], size_px: int) -> None:
    """ResizeError unless values is a non-empty (H, W) or (N, H, W) array and size_px >= 1."""
    if values.ndim not in (2, 3):
        raise ResizeError(f"expected an (H, W) or (N, H, W) array, got shape {values.shape}")
    if values.shape[-1] == 0 or values.shape[-2] == 0:
        raise ResizeError(f"cannot resize an empty image of shape {values.shape}")
    if size_px < 1:
        raise ResizeError(f"output size must be at least 1 px, got {size_px}")


def _cell_sums(values: npt.NDArray[Any], size_px: int, dtype: type[np.generic]) -> npt.NDArray[Any]:
    """Sum of each cell: values (H, W) or (N, H, W) -> (..., S, S) in `dtype`."""
    if values.ndim == 3:
        # One image at a time keeps the float64 cumulative sums in cache: 2x faster than
        # one pass over a (20, 480, 640) event volume.
        return np.stack([_cell_sums(image, size_px, dtype) for image in values])
    height, width = values.shape
    row_low, row_high = cell_bounds(height, size_px)
    col_low, col_high = cell_bounds(width, size_px)
    # Leading zero row/column so that a cell sum is one difference of two cumulative sums.
    rows = np.zeros((height + 1, width), dtype=dtype)
    np.cumsum(values, axis=0, dtype=dtype, out=rows[1:])
    by_rows = rows[row_high] - rows[row_low]
    cols = np.zeros((size_px, width + 1), dtype=dtype)
    np.cumsum(by_rows, axis=1, dtype=dtype, out=cols[:, 1:])
    return cols[:, col_high] - cols[:, col_low]


def cell_areas(height_px: int, width_px: int, size_px: int) -> npt.NDArray[np.float64]:
    row_low, row_high = cell_bounds(height_px, size_px)
    col_low, col_high = cell_bounds(width_px, size_px)
    return np.outer(row_high - row_low, col_high - col_low).astype(np.float64)


def resize_area(values: npt.NDArray[Any], size_px: int) -> npt.NDArray[np.float32]:
    """Mean of each cell: values (H, W) or (N, H, W) of any real dtype -> (..., S, S) float32.

    Sums are exact for integer input (int64) and float64 for float input.
    """
    _check(values, size_px)
    exact = np.issubdtype(values.dtype, np.integer) or values.dtype == np.bool_
    sums = _cell_sums(values, size_px, np.int64 if exact else np.float64)
    means = sums / cell_areas(values.shape[-2], values.shape[-1], size_px)
    out: npt.NDArray[np.float32] = means.astype(np.float32)
    return out


def resize_binary(
    image: npt.NDArray[Any], size_px: int, method: ResizeMethod = "maxpool"
) -> npt.NDArray[Any]:
    """Resize a binary image (H, W) or a batch (N, H, W) (bool or integer, non-zero = on).

    Returns (..., S, S): "maxpool" uint8 0/1 (on if any source pixel of the cell is on),
    "area" float32 in [0, 1] (the cell's mean), "nearest" uint8 0/1 (the source pixel at the
    cell's centre).
    """
    _check(image, size_px)
    if method not in RESIZE_METHODS:
        raise ResizeError(f"unknown resize method {method!r}; expected one of {RESIZE_METHODS}")
    on = image if image.dtype == np.bool_ else image != 0
    if method == "nearest":
        height, width = image.shape[-2:]
        i = np.arange(size_px, dtype=np.intp)
        # Centre of cell i is (i + 1/2) H / S; integer arithmetic keeps it exact.
        rows = ((2 * i + 1) * height) // (2 * size_px)
        cols = ((2 * i + 1) * width) // (2 * size_px)
        return on[..., rows[:, None], cols[None, :]].view(np.uint8)
    if method == "area":
        return resize_area(on, size_px)
    if image.ndim == 2 and HAVE_NUMBA and image.dtype in (np.uint8, np.bool_):
        # The live sensor's path: one compiled pass over the crop, no temporaries.
        out = np.empty((size_px, size_px), dtype=np.uint8)
        any_cells(image, _bounds(image.shape[0], size_px), _bounds(image.shape[1], size_px), out)
        return out
    return _cell_any(_cell_any(on, size_px, axis=-2), size_px, axis=-1).view(np.uint8)


def _cell_any(on: npt.NDArray[np.bool_], size_px: int, *, axis: int) -> npt.NDArray[np.bool_]:
    """OR of each of size_px cells along `axis` (cells may overlap by a pixel).

    One gather per pixel of the longest cell: a 256 x 192 crop to 128 px takes two along each
    axis, about 10x faster than the cumulative sums `area` needs (the sensor's hot path).
    """
    low, high = cell_bounds(on.shape[axis], size_px)
    last = high - 1
    out = np.take(on, low, axis=axis)
    for step in range(1, int((high - low).max())):
        out |= np.take(on, np.minimum(low + step, last), axis=axis)
    return out
