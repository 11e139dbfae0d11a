"""The event volume baseline (Zhu et al., RSS 2018) as the paper prints it.

For events e_i = (x_i, y_i, t_i, p_i), i = 1..N, and B temporal bins:

    t*_i = (B - 1) (t_i - t_0) / (t_N - t_1)
    V_p(x, y, t) = sum_i p_i k_b(x - x_i) k_b(y - y_i) k_b(t - t*_i),   k_b(a) = max(0, 1 - |a|)

Interpretation, where the printed formula leaves room:
- t_0 and t_1 are both the first (earliest) event time and t_N the last, so t* runs over
  exactly [0, B - 1] (Zhu's own definition normalises by t_N - t_1 and starts at t_1).
  With fewer than two events, or all at one time, the denominator is zero: every event then
  sits at t* = 0, the first bin.
- There is one volume per polarity (10 bins each in the paper), and p_i is the indicator of
  the volume's polarity: the OFF volume counts OFF events, the ON volume ON events, both with
  weight +1. A signed p_i in a single volume would let ON and OFF events cancel on a pixel.
- Coordinates are integer pixels, so k_b(x - x_i) k_b(y - y_i) is 1 on the event's own pixel
  and 0 elsewhere: only the time kernel spreads an event, over its two neighbouring bins
  floor(t*) and floor(t*) + 1 with weights 1 - frac and frac. Each volume therefore sums to
  its polarity's event count.

Channel c = p * B + b: OFF bins 0..B-1 first, then ON bins.

At the network's input size the volume is binned straight into the resized cells: the area
resize (resize.resize_area) is a mean over each cell, linear in the events, so each event's
two time weights go to every cell holding its pixel (one or two per axis; neighbouring cells
share a boundary pixel) and the sums are divided by the cell areas. This equals resizing the
full-resolution volume (tested) at a tenth of its cost: no (2B, H, W) array and no cumulative
sums over it.
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt

from services.sensor.behi import BehiError, check_events, pixel_index
from services.sensor.events import Events
from services.sensor.resize import cell_areas, cell_bounds

# Temporal bins per polarity in the paper's baseline.
VOLUME_BINS = 10


def event_volume(
    events: Events,
    *,
    width_px: int,
    height_px: int,
    bins: int = VOLUME_BINS,
    size_px: int | None = None,
) -> npt.NDArray[np.float32]:
    """The two-polarity event volume: (2 * bins, H, W) float32, or (2 * bins, S, S) if size_px.

    events: (n,) EVENT_DTYPE, polarity 0/1. With size_px, each channel is resized to the
    network input by the mean over each cell (resize.resize_area).
    """
    check_events(events)
    if bins < 2:
        raise BehiError(f"an event volume needs at least 2 bins, got {bins}")
    index = pixel_index(events, width_px=width_px, height_px=height_px)
    if events.size and (int(events["p"].min()) < 0 or int(events["p"].max()) > 1):
        raise BehiError("event polarity must be 0 (OFF) or 1 (ON)")
    if size_px is not None and size_px < 1:
        raise BehiError(f"output size must be at least 1 px, got {size_px}")
    lower, frac = _time_weights(events, bins)
    channel = events["p"].astype(np.intp) * bins + lower
    if size_px is None:
        n_px = width_px * height_px
        # float32 accumulation: a voxel sums at most a few thousand weights in [0, 1], so
        # rounding stays below 1e-4 relative; np.add.at is ~10x faster here than bincount's
        # float64 at this size.
        volume = np.zeros(2 * bins * n_px, dtype=np.float32)
        base = channel * n_px + index
        np.add.at(volume, base, 1.0 - frac)
        np.add.at(volume, base + n_px, frac)
        return volume.reshape(2 * bins, height_px, width_px)
    # Every (row cell, column cell) pair holding each event's pixel; -1 pads a pixel that lies
    # in fewer cells than the most any pixel does.
    rows = _cells_of(height_px, size_px)[index // width_px]
    cols = _cells_of(width_px, size_px)[index % width_px]
    cells = rows[:, :, None] * size_px + cols[:, None, :]
    held = (rows >= 0)[:, :, None] & (cols >= 0)[:, None, :]
    plane = size_px * size_px
    base = (channel * plane)[:, None, None] + cells
    weight = np.broadcast_to((1.0 - frac)[:, None, None], cells.shape)
    upper = np.broadcast_to(frac[:, None, None], cells.shape)
    sums = np.bincount(
        np.concatenate([base[held], base[held] + plane]),
        weights=np.concatenate([weight[held], upper[held]]),
        minlength=2 * bins * plane,
    )
    means = sums.reshape(2 * bins, size_px, size_px) / cell_areas(height_px, width_px, size_px)
    return means.astype(np.float32)


def _time_weights(
    events: Events, bins: int
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.float64]]:
    """Each event's lower bin floor(t*) (capped at B - 2) and its weight frac in the next one."""
    if not events.size:
        return np.zeros(0, np.intp), np.zeros(0, np.float64)
    t_us = events["t_us"]
    first_us, last_us = int(t_us.min()), int(t_us.max())
    span_us = last_us - first_us
    if span_us > 0:
        t_star = (bins - 1) * (t_us - first_us).astype(np.float64) / span_us
    else:
        t_star = np.zeros(events.size, dtype=np.float64)
    # floor(t*) capped at B - 2 keeps the upper neighbour inside the volume; the event at
    # t* = B - 1 then gets frac = 1, all its weight in the last bin, as the kernel gives.
    lower = np.minimum(t_star.astype(np.intp), bins - 2)
    return lower, t_star - lower


@functools.lru_cache(maxsize=16)
def _cells_of(source_px: int, size_px: int) -> npt.NDArray[np.intp]:
    """(source_px, K) the cells (resize.cell_bounds) holding each source pixel, -1 padded;
    read-only (cached)."""
    low, high = cell_bounds(source_px, size_px)
    holding: list[list[int]] = [[] for _ in range(source_px)]
    for cell, (start, stop) in enumerate(zip(low.tolist(), high.tolist(), strict=True)):
        for pixel in range(start, stop):
            holding[pixel].append(cell)
    table = np.full((source_px, max((len(h) for h in holding), default=0)), -1, dtype=np.intp)
    for pixel, held in enumerate(holding):
        table[pixel, : len(held)] = held
    table.flags.writeable = False
    return table
