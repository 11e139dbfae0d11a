"""The baselines' inputs: the event volume against its formula, and the grayscale frame stack."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from services.sensor.behi import BehiError
from services.sensor.events import Events, empty_events, make_events
from services.sensor.framestack import FRAME_STACK_COUNT, FrameStackError, frame_stack
from services.sensor.resize import resize_area
from services.sensor.volume import VOLUME_BINS, event_volume

B = VOLUME_BINS


def _formula(
    events: Events, *, width_px: int, height_px: int, bins: int
) -> npt.NDArray[np.float64]:
    """V_p(x, y, b) = sum_i [p_i = p] k(x - x_i) k(y - y_i) k(b - t*_i), term by term."""

    def k(a: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        return np.maximum(0.0, 1.0 - np.abs(a))

    t = events["t_us"].astype(np.float64)
    span = t.max() - t.min()
    t_star = (bins - 1) * (t - t.min()) / span if span > 0 else np.zeros_like(t)
    x = events["x"].astype(np.float64)
    y = events["y"].astype(np.float64)
    p = events["p"]
    volume = np.zeros((2 * bins, height_px, width_px))
    for polarity in (0, 1):
        mine = p == polarity
        for b in range(bins):
            for row in range(height_px):
                for col in range(width_px):
                    volume[polarity * bins + b, row, col] = np.sum(
                        mine * k(col - x) * k(row - y) * k(b - t_star)
                    )
    return volume


def test_event_volume_of_three_events_by_hand() -> None:
    events = make_events([100, 130, 200], [1, 2, 1], [0, 1, 0], [1, 0, 1])
    volume = event_volume(events, width_px=4, height_px=3)
    assert volume.shape == (2 * B, 3, 4)
    assert volume.dtype == np.float32
    # t* = 9 (t - 100) / 100: 0, 2.7 and 9.
    expected = np.zeros((2 * B, 3, 4), np.float32)
    expected[B + 0, 0, 1] = 1.0  # ON at t* = 0: all in ON bin 0
    expected[2, 1, 2] = 0.3  # OFF at t* = 2.7: 0.3 in OFF bin 2 ...
    expected[3, 1, 2] = 0.7  # ... and 0.7 in OFF bin 3
    expected[B + 9, 0, 1] = 1.0  # ON at t* = 9: all in the last ON bin
    np.testing.assert_allclose(volume, expected, atol=1e-6)


def test_event_volume_matches_the_formula_term_by_term() -> None:
    rng = np.random.default_rng(2)
    n = 40
    events = make_events(
        np.sort(rng.integers(0, 10_000, n)),
        rng.integers(0, 5, n),
        rng.integers(0, 4, n),
        rng.integers(0, 2, n),
    )
    volume = event_volume(events, width_px=5, height_px=4)
    np.testing.assert_allclose(
        volume, _formula(events, width_px=5, height_px=4, bins=B), rtol=1e-6, atol=1e-6
    )
    six = event_volume(events, width_px=5, height_px=4, bins=6)
    np.testing.assert_allclose(
        six, _formula(events, width_px=5, height_px=4, bins=6), rtol=1e-6, atol=1e-6
    )


def test_event_volume_sums_split_by_polarity() -> None:
    rng = np.random.default_rng(4)
    n = 20_000
    x, y, p = rng.integers(0, 40, n), rng.integers(0, 30, n), rng.integers(0, 2, n)
    events = make_events(np.sort(rng.integers(0, 50_000, n)), x, y, p)
    volume = event_volume(events, width_px=40, height_px=30).astype(np.float64)
    off_counts = np.zeros((30, 40))
    on_counts = np.zeros((30, 40))
    np.add.at(off_counts, (y[p == 0], x[p == 0]), 1)
    np.add.at(on_counts, (y[p == 1], x[p == 1]), 1)
    # Each event's weight sums to one over its own polarity's bins.
    np.testing.assert_allclose(volume[:B].sum(axis=0), off_counts, rtol=1e-5)
    np.testing.assert_allclose(volume[B:].sum(axis=0), on_counts, rtol=1e-5)
    assert volume.min() >= 0.0
    assert volume[:B].sum() == pytest.approx(float((p == 0).sum()), rel=1e-6)


def test_event_volume_guards_a_zero_time_span() -> None:
    single = make_events([500], [2], [1], [1])
    volume = event_volume(single, width_px=4, height_px=3)
    assert volume[B + 0, 1, 2] == 1.0
    assert volume.sum() == 1.0
    same_time = make_events([7, 7, 7], [0, 1, 1], [0, 0, 0], [0, 0, 1])
    volume = event_volume(same_time, width_px=4, height_px=3)
    np.testing.assert_array_equal(volume[0, 0, :2], [1.0, 1.0])
    assert volume[B, 0, 1] == 1.0
    assert volume.sum() == 3.0
    assert not event_volume(empty_events(), width_px=4, height_px=3).any()


def test_event_volume_resized_to_the_network_size() -> None:
    rng = np.random.default_rng(6)
    n = 5_000
    events = make_events(
        np.sort(rng.integers(0, 9_000, n)),
        rng.integers(0, 40, n),
        rng.integers(0, 30, n),
        rng.integers(0, 2, n),
    )
    full = event_volume(events, width_px=40, height_px=30)
    small = event_volume(events, width_px=40, height_px=30, size_px=10)
    assert small.shape == (2 * B, 10, 10)
    assert small.dtype == np.float32
    np.testing.assert_allclose(small, resize_area(full, 10), rtol=1e-6)
    # 40 x 30 -> 10 x 10 is an exact 4 x 3 cell: the means times 12 give back every event.
    assert float(small.astype(np.float64).sum()) * 12 == pytest.approx(n, rel=1e-5)


@pytest.mark.parametrize(
    ("width_px", "height_px", "size_px"),
    [(640, 480, 128), (640, 480, 250), (37, 23, 10), (12, 9, 20)],
)
def test_event_volume_binned_into_cells_equals_the_resized_volume(
    width_px: int, height_px: int, size_px: int
) -> None:
    # Non-integer ratios (cells share a boundary pixel, counted in both) and upsampling (a
    # pixel in several cells): binning straight into the cells gives the area resize of the
    # full-resolution volume, including events on every shared boundary pixel.
    rng = np.random.default_rng(size_px)
    n = 4_000
    x = rng.integers(0, width_px, n)
    y = rng.integers(0, height_px, n)
    x[:width_px] = np.arange(width_px)
    y[:height_px] = np.arange(height_px)
    events = make_events(np.sort(rng.integers(0, 30_000, n)), x, y, rng.integers(0, 2, n))
    full = event_volume(events, width_px=width_px, height_px=height_px)
    small = event_volume(events, width_px=width_px, height_px=height_px, size_px=size_px)
    assert small.shape == (2 * B, size_px, size_px)
    assert small.dtype == np.float32
    np.testing.assert_allclose(small, resize_area(full, size_px), rtol=1e-5, atol=1e-6)
    empty = event_volume(empty_events(), width_px=width_px, height_px=height_px, size_px=size_px)
    assert empty.shape == (2 * B, size_px, size_px)
    assert not empty.any()


def test_event_volume_rejects_bad_input() -> None:
    events = make_events([0, 1], [0, 9], [0, 0], [0, 1])
    with pytest.raises(BehiError, match="outside the 4x3 sensor"):
        event_volume(events, width_px=4, height_px=3)
    with pytest.raises(BehiError, match="polarity"):
        event_volume(make_events([0], [0], [0], [-1]), width_px=4, height_px=3)
    with pytest.raises(BehiError, match="bins"):
        event_volume(events[:1], width_px=4, height_px=3, bins=1)
    with pytest.raises(BehiError, match="output size"):
        event_volume(events[:1], width_px=4, height_px=3, size_px=0)


# --- grayscale frame stack -----------------------------------------------------------------


def _frames(count: int) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64]]:
    """Frame k is a flat 4 x 4 image of value 10 k + 5, taken at 1000 k us."""
    values = 10 * np.arange(count) + 5
    frames = np.broadcast_to(values[:, None, None], (count, 4, 4)).astype(np.uint8)
    return frames, 1000 * np.arange(count, dtype=np.int64)


def test_frame_stack_order_and_padding_with_the_earliest_frame() -> None:
    frames, t_us = _frames(10)
    stack = frame_stack(frames, t_us, 5_500, size_px=2)
    assert stack.shape == (FRAME_STACK_COUNT, 2, 2)
    assert stack.dtype == np.uint8
    # Frames 0..5 exist before 5.5 ms; the two missing oldest slots repeat frame 0.
    np.testing.assert_array_equal(stack[:, 0, 0], [5, 5, 5, 15, 25, 35, 45, 55])
    # A frame taken exactly at T is not yet available.
    np.testing.assert_array_equal(frame_stack(frames, t_us, 5_000, size_px=2)[-1, 0, 0], 45)
    # Later on, only the newest eight: frames 2..9, oldest first.
    late = frame_stack(frames, t_us, 20_000, size_px=2)
    np.testing.assert_array_equal(late[:, 1, 1], [25, 35, 45, 55, 65, 75, 85, 95])


def test_frame_stack_zero_padding_and_no_frames() -> None:
    frames, t_us = _frames(10)
    zeros = frame_stack(frames, t_us, 2_500, size_px=2, padding="zeros")
    np.testing.assert_array_equal(zeros[:, 0, 0], [0, 0, 0, 0, 0, 5, 15, 25])
    assert not frame_stack(frames, t_us, 0, size_px=2).any()
    three = frame_stack(frames, t_us, 20_000, size_px=2, count=3)
    np.testing.assert_array_equal(three[:, 0, 0], [75, 85, 95])


def test_frame_stack_resizes_by_the_rounded_cell_mean() -> None:
    frame = np.array(
        [[1, 2, 3, 3], [3, 3, 3, 2], [100, 100, 255, 255], [100, 100, 255, 255]], np.uint8
    )
    stack = frame_stack(frame[None], np.array([0]), 1, size_px=2, count=1)
    np.testing.assert_array_equal(stack[0], [[2, 3], [100, 255]])  # 2.25 -> 2, 2.75 -> 3


def test_frame_stack_rejects_bad_input() -> None:
    frames, t_us = _frames(4)
    with pytest.raises(FrameStackError, match="uint8"):
        frame_stack(frames.astype(np.float32), t_us, 10, size_px=2)
    with pytest.raises(FrameStackError, match="not sorted"):
        frame_stack(frames, t_us[::-1].copy(), 10, size_px=2)
    with pytest.raises(FrameStackError, match="to match frames"):
        frame_stack(frames, t_us[:3], 10, size_px=2)
    with pytest.raises(FrameStackError, match="padding"):
        frame_stack(frames, t_us, 10, size_px=2, padding="mirror")  # type: ignore[arg-type]
