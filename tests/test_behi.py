"""BEHI accumulation, bit packing and binary resizing, against hand-made and brute-force answers."""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt
import pytest

from services.sensor.behi import (
    BehiAccumulator,
    BehiError,
    Window,
    behis_for_shot,
    pack_behi,
    packed_size_bytes,
    pixel_index,
    unpack_behi,
)
from services.sensor.events import Events, empty_events, make_events
from services.sensor.resize import ResizeError, cell_bounds, resize_area, resize_binary
from shared.config import BehiSettings
from shared.errors import EvcatcherError

W, H = 6, 4


def _events(rows: list[tuple[int, int, int, int]]) -> Events:
    t, x, y, p = zip(*rows, strict=True)
    return make_events(t, x, y, p)


def _behi_brute(
    events: Events, *, width_px: int, height_px: int, begin_us: int, end_us: int
) -> npt.NDArray[np.uint8]:
    image = np.zeros((height_px, width_px), np.uint8)
    for t, x, y, _ in events.tolist():
        if begin_us <= t < end_us:
            image[y, x] = 1
    return image


def _sliding_brute(
    events: Events, *, width_px: int, height_px: int, start_us: int, end_us: int, window_us: int
) -> npt.NDArray[np.uint8]:
    latest = np.full((height_px, width_px), -(10**18), np.int64)
    for t, x, y, _ in events.tolist():
        if start_us <= t < end_us:
            latest[y, x] = max(latest[y, x], t)
    return (latest >= end_us - window_us).astype(np.uint8)


# --- BEHI of hand-made events -------------------------------------------------------------


def test_behi_of_hand_made_events_is_exact() -> None:
    events = _events(
        [
            (90, 0, 0, 1),  # before the start: ignored
            (100, 1, 1, 1),
            (105, 1, 1, 0),  # same pixel again
            (110, 2, 1, 1),
            (120, 5, 3, 0),  # exactly at T = 120: not in the BEHI at 120
            (130, 0, 3, 1),
        ]
    )
    acc = BehiAccumulator(W, H)
    acc.reset(100)
    acc.add(events)
    expected_120 = np.zeros((H, W), np.uint8)
    expected_120[1, 1] = expected_120[1, 2] = 1
    np.testing.assert_array_equal(acc.image(120), expected_120)
    assert acc.last_event_us == 110
    assert acc.n_events == 3
    expected_121 = expected_120.copy()
    expected_121[3, 5] = 1
    np.testing.assert_array_equal(acc.image(121), expected_121)
    assert acc.last_event_us == 120
    image = acc.image(10_000)
    assert image.dtype == np.uint8
    assert image.shape == (H, W)
    assert int(image.sum()) == 4
    assert image[3, 0] == 1
    assert image[0, 0] == 0  # the event before the start never shows


def test_empty_windows_give_all_zero_images() -> None:
    acc = BehiAccumulator(W, H)
    acc.reset(0)
    np.testing.assert_array_equal(acc.image(50), np.zeros((H, W), np.uint8))
    assert acc.last_event_us is None
    assert acc.n_events == 0
    acc.add(_events([(60, 1, 1, 1)]))  # after the next tick
    assert not acc.image(60).any()
    assert acc.last_event_us is None
    acc.add(empty_events())
    assert acc.image(61).sum() == 1
    sliding = BehiAccumulator(W, H, window="sliding", window_us=10)
    sliding.reset(0)
    sliding.add(_events([(5, 2, 2, 1)]))
    assert sliding.image(10).sum() == 1
    assert not sliding.image(40).any()
    assert sliding.last_event_us is None
    assert sliding.n_events == 0


def test_sliding_window_drops_old_pixels_and_keeps_refreshed_ones() -> None:
    events = _events(
        [
            (0, 0, 0, 1),
            (2, 1, 0, 1),
            (3, 1, 0, 1),
            (12, 1, 0, 0),  # refreshes (1, 0): it stays while (0, 0) leaves
            (14, 2, 0, 1),
        ]
    )
    acc = BehiAccumulator(W, H, window="sliding", window_us=10)
    acc.reset(0)
    acc.add(events)
    np.testing.assert_array_equal(acc.image(5)[0, :3], [1, 1, 0])
    assert acc.n_events == 3
    np.testing.assert_array_equal(acc.image(11)[0, :3], [0, 1, 0])  # window [1, 11)
    assert acc.n_events == 2
    assert acc.last_event_us == 3
    np.testing.assert_array_equal(acc.image(15)[0, :3], [0, 1, 1])  # window [5, 15)
    assert acc.n_events == 2
    assert acc.last_event_us == 14
    np.testing.assert_array_equal(acc.image(23)[0, :3], [0, 0, 1])  # window [13, 23)
    assert acc.n_events == 1
    # A shorter window of the same accumulator: [19, 23) holds none of them, [14, 23) the last.
    np.testing.assert_array_equal(acc.image(23, window_us=4)[0, :3], [0, 0, 0])
    np.testing.assert_array_equal(acc.image(23, window_us=9)[0, :3], [0, 0, 1])
    for bad in (0, 11):
        with pytest.raises(BehiError, match=f"window_us {bad} asked of a BEHI whose window is 10"):
            acc.image(23, window_us=bad)
    since = BehiAccumulator(W, H)
    since.reset(0)
    with pytest.raises(BehiError, match="only a sliding BEHI"):
        since.image(5, window_us=4)


def test_sliding_keeps_the_latest_time_of_a_pixel_hit_many_times_in_one_batch() -> None:
    n = 5000
    events = make_events(np.arange(n), np.zeros(n), np.zeros(n), np.ones(n))
    acc = BehiAccumulator(W, H, window="sliding", window_us=1)
    acc.reset(0)
    acc.add(events)
    assert acc.image(n)[0, 0] == 1  # only the last event (t = n - 1) is in [n - 1, n)


@pytest.mark.parametrize("window", ["since_trigger", "sliding"])
def test_incremental_images_equal_from_scratch(window: Window) -> None:
    rng = np.random.default_rng(7)
    n, width, height = 4000, 23, 17
    events = make_events(
        np.sort(rng.integers(0, 50_000, n)),
        rng.integers(0, width, n),
        rng.integers(0, height, n),
        rng.integers(0, 2, n),
    )
    start_us, window_us = 3_000, 7_000
    acc = BehiAccumulator(width, height, window=window, window_us=window_us)
    acc.reset(start_us)
    # Batches of random sizes, most of them straddling an image time.
    cuts = np.sort(rng.integers(0, n, 30))
    batches = np.split(events, cuts)
    ticks = list(range(0, 52_000, 2_500))
    added = 0
    for tick in ticks:
        while added < len(batches) and (
            batches[added].size == 0 or batches[added]["t_us"][0] < tick + 1_000
        ):
            acc.add(batches[added])
            added += 1
        image = acc.image(tick)
        if window == "since_trigger":
            expected = _behi_brute(
                events, width_px=width, height_px=height, begin_us=start_us, end_us=tick
            )
        else:
            expected = _sliding_brute(
                events,
                width_px=width,
                height_px=height,
                start_us=start_us,
                end_us=tick,
                window_us=window_us,
            )
        np.testing.assert_array_equal(image, expected, err_msg=f"at {tick} us")
        begin_us = start_us if window == "since_trigger" else max(start_us, tick - window_us)
        inside = events[(events["t_us"] >= begin_us) & (events["t_us"] < tick)]
        assert acc.n_events == inside.size
        assert acc.last_event_us == (int(inside["t_us"][-1]) if inside.size else None)


def test_behis_for_shot_images_and_timestamps() -> None:
    events = _events([(5, 0, 0, 1), (12, 1, 0, 1), (14, 2, 0, 1), (31, 3, 0, 1)])
    images, t_us = behis_for_shot(
        events, start_us=0, period_us=10, count=4, width_px=W, height_px=H
    )
    assert images.shape == (4, H, W)
    assert images.dtype == np.uint8
    np.testing.assert_array_equal(images.sum(axis=(1, 2)), [1, 3, 3, 4])
    # The last event in each BEHI; the third holds none new but still holds t = 14.
    np.testing.assert_array_equal(t_us, [5, 14, 14, 31])
    _, t_empty = behis_for_shot(
        events[3:], start_us=0, period_us=10, count=2, width_px=W, height_px=H
    )
    np.testing.assert_array_equal(t_empty, [9, 19])  # empty: the window's last microsecond
    sliding, t_sliding = behis_for_shot(
        events,
        start_us=0,
        period_us=10,
        count=4,
        width_px=W,
        height_px=H,
        window="sliding",
        window_us=10,
    )
    np.testing.assert_array_equal(sliding.sum(axis=(1, 2)), [1, 2, 0, 1])
    np.testing.assert_array_equal(t_sliding, [5, 14, 29, 31])


def test_accumulator_from_settings() -> None:
    acc = BehiAccumulator.from_settings(
        BehiSettings(window="sliding", sliding_window_s=0.03), width_px=W, height_px=H
    )
    assert acc.window == "sliding"
    assert acc.window_us == 30_000


# --- rejected input -----------------------------------------------------------------------


@pytest.mark.parametrize(("x", "y"), [(-1, 0), (W, 0), (0, H), (0, -1), (32767, 1), (-32768, -1)])
def test_out_of_range_coordinates_are_rejected(x: int, y: int) -> None:
    events = make_events(np.arange(100), np.ones(100), np.ones(100), np.ones(100))
    events["x"][[40, 70]] = x
    events["y"][[40, 70]] = y
    acc = BehiAccumulator(W, H)
    acc.reset(0)
    with pytest.raises(BehiError, match=rf"2 of 100 events .*first at index 40: t_us=40, x={x}"):
        acc.add(events)
    # The bad batch left no trace: a good batch images normally.
    acc.add(events[:10])
    assert acc.image(100).sum() == 1
    with pytest.raises(EvcatcherError):
        pixel_index(events, width_px=W, height_px=H)


def test_out_of_range_is_found_beyond_the_first_pass() -> None:
    n = 100_000  # several internal passes
    events = make_events(np.arange(n), np.zeros(n), np.zeros(n), np.zeros(n))
    events["y"][n - 1] = H
    with pytest.raises(BehiError, match=rf"1 of {n} events .*index {n - 1}"):
        BehiAccumulator(W, H).add(events)


def test_pixel_index_is_row_major() -> None:
    rng = np.random.default_rng(3)
    n = 70_000
    x, y = rng.integers(0, 640, n), rng.integers(0, 480, n)
    events = make_events(np.arange(n), x, y, np.zeros(n))
    np.testing.assert_array_equal(pixel_index(events, width_px=640, height_px=480), y * 640 + x)


def test_bad_calls_are_rejected() -> None:
    acc = BehiAccumulator(W, H)
    with pytest.raises(BehiError, match="dtype"):
        acc.add(np.zeros(3, dtype=[("t", "<i8"), ("x", "<i2")]))
    acc.reset(0)
    acc.add(_events([(10, 0, 0, 1), (20, 0, 0, 1)]))
    with pytest.raises(BehiError, match="time order"):
        acc.add(_events([(15, 1, 1, 1)]))
    acc.image(30)
    with pytest.raises(BehiError, match="must not decrease"):
        acc.image(29)
    with pytest.raises(BehiError, match="window_us"):
        BehiAccumulator(W, H, window="sliding")
    with pytest.raises(BehiError, match="window"):
        BehiAccumulator(W, H, window="forever")  # type: ignore[arg-type]
    with pytest.raises(BehiError, match="sensor size"):
        BehiAccumulator(0, H)


# --- bit packing ---------------------------------------------------------------------------


def test_pack_unpack_round_trip() -> None:
    rng = np.random.default_rng(11)
    for width, height in [(13, 7), (640, 480), (1, 1)]:
        image = (rng.random((height, width)) < 0.3).astype(np.uint8)
        data = pack_behi(image)
        assert len(data) == packed_size_bytes(width, height) == (width * height + 7) // 8
        back = unpack_behi(data, width, height)
        assert back.dtype == np.uint8
        np.testing.assert_array_equal(back, image)
        assert pack_behi(image.astype(bool)) == data


def test_pack_layout_is_row_major_msb_first() -> None:
    image = np.zeros((2, 5), np.uint8)
    image[0, 0] = 1  # bit 0 -> 0x80 of byte 0
    image[1, 4] = 7  # bit 9, any non-zero counts as on -> 0x40 of byte 1
    assert pack_behi(image) == bytes([0x80, 0x40])


def test_unpack_rejects_a_wrong_length() -> None:
    data = pack_behi(np.ones((7, 13), np.uint8))
    with pytest.raises(BehiError, match="holds 11 bytes; a 13x8 BEHI needs 13"):
        unpack_behi(data[:11], 13, 8)
    with pytest.raises(EvcatcherError):
        unpack_behi(data + b"\x00", 13, 7)
    with pytest.raises(BehiError, match="must be"):
        pack_behi(np.ones(8, np.uint8))


# --- resizing binary images ----------------------------------------------------------------


def _cells_brute(image: npt.NDArray[np.uint8], size: int, reduce: str) -> npt.NDArray[np.float64]:
    height, width = image.shape
    out = np.zeros((size, size))
    for i in range(size):
        r0, r1 = (i * height) // size, -((-(i + 1) * height) // size)
        for j in range(size):
            c0, c1 = (j * width) // size, -((-(j + 1) * width) // size)
            cell = image[r0:r1, c0:c1]
            out[i, j] = cell.max() if reduce == "max" else cell.mean()
    return out


def test_cell_bounds_cover_every_source_pixel() -> None:
    low, high = cell_bounds(480, 250)
    assert low[0] == 0
    assert high[-1] == 480
    assert np.all(low[1:] <= high[:-1])  # neighbours touch or overlap: no gap
    assert set(np.diff(high - low)) <= {-1, 0, 1}
    np.testing.assert_array_equal(cell_bounds(4, 2), ([0, 2], [2, 4]))
    np.testing.assert_array_equal(cell_bounds(3, 2), ([0, 1], [2, 3]))


def test_maxpool_keeps_a_one_pixel_trail() -> None:
    image = np.zeros((480, 640), np.uint8)
    line = np.arange(480)
    image[line, line] = 1  # a one-pixel 45-degree diagonal
    out = resize_binary(image, 250, "maxpool")
    assert out.shape == (250, 250)
    assert out.dtype == np.uint8
    assert out.any(axis=1).all()  # every output row still holds the trail
    # The trail stays connected: lit columns of successive rows touch or overlap.
    lit = [np.flatnonzero(row) for row in out]
    assert all(b[0] <= a[-1] + 1 for a, b in itertools.pairwise(lit))
    assert int(out.sum()) == 535
    nearest = resize_binary(image, 250, "nearest")
    assert int(nearest.sum()) == 90  # nearest drops most of it
    area = resize_binary(image, 250, "area")
    assert float(area.max()) < 0.5  # and area turns it grey


def test_area_equals_the_cell_mean_on_small_exact_cases() -> None:
    image = np.array([[1, 0, 1, 1], [0, 0, 1, 1], [1, 1, 0, 0], [1, 0, 0, 1]], np.uint8)
    out = resize_binary(image, 2, "area")
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, [[0.25, 1.0], [0.75, 0.25]])
    # 3 -> 2 cells share the middle row and column: rows/cols {0, 1} and {1, 2}.
    three = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 0]], np.uint8)
    np.testing.assert_allclose(resize_binary(three, 2, "area"), [[0.5, 0.25], [0.25, 0.25]])
    np.testing.assert_array_equal(resize_binary(three, 2, "maxpool"), [[1, 1], [1, 1]])
    np.testing.assert_array_equal(resize_binary(three, 2, "nearest"), [[1, 0], [0, 0]])


def test_resize_matches_brute_force_cells_on_random_images() -> None:
    rng = np.random.default_rng(5)
    for height, width, size in [
        (37, 23, 10),
        (20, 30, 7),
        (5, 4, 9),
        (192, 256, 128),
        (480, 640, 250),
    ]:
        image = (rng.random((height, width)) < 0.2).astype(np.uint8)
        np.testing.assert_array_equal(
            resize_binary(image, size, "maxpool"), _cells_brute(image, size, "max")
        )
        np.testing.assert_allclose(
            resize_binary(image, size, "area"), _cells_brute(image, size, "mean"), rtol=1e-6
        )


def test_batched_resize_equals_single() -> None:
    rng = np.random.default_rng(9)
    batch = (rng.random((5, 48, 64)) < 0.1).astype(np.uint8)
    for method in ("maxpool", "area", "nearest"):
        together = resize_binary(batch, 25, method)
        assert together.shape == (5, 25, 25)
        for k in range(5):
            np.testing.assert_array_equal(together[k], resize_binary(batch[k], 25, method))
    grey = rng.integers(0, 256, (3, 48, 64)).astype(np.uint8)
    np.testing.assert_array_equal(resize_area(grey, 16)[1], resize_area(grey[1], 16))


def test_resize_rejects_bad_input() -> None:
    with pytest.raises(ResizeError, match="method"):
        resize_binary(np.ones((4, 4), np.uint8), 2, "bicubic")  # type: ignore[arg-type]
    with pytest.raises(ResizeError, match="shape"):
        resize_binary(np.ones(4, np.uint8), 2)
    with pytest.raises(ResizeError, match="at least 1"):
        resize_binary(np.ones((4, 4), np.uint8), 0)


def test_numpy_fallback_kernels_match_the_compiled_ones() -> None:
    from services.sensor import kernels

    rng = np.random.default_rng(5)
    xy = (rng.integers(0, 64, 500) + 65536 * rng.integers(0, 48, 500)).astype(np.uint32)
    t_us = np.sort(rng.integers(0, 10_000, 500)).astype(np.int64)
    for fast, slow in ((kernels.scatter_ones, kernels._scatter_ones_python),):
        a, b = np.zeros(64 * 48, np.uint8), np.zeros(64 * 48, np.uint8)
        fast(xy, 64, a)
        slow(xy, 64, b)
        np.testing.assert_array_equal(a, b)
    a, b = np.full(64 * 48, -1, np.int64), np.full(64 * 48, -1, np.int64)
    kernels.scatter_latest(xy, t_us, 64, a)
    kernels._scatter_latest_python(xy, t_us, 64, b)
    np.testing.assert_array_equal(a, b)
    off = xy.copy()
    off[[3, 7]] = 70  # x = 70 is off a 64-wide sensor
    assert kernels.count_off_sensor(off, 64, 48) == kernels._count_off_python(off, 64, 48) == 2
    out_fast, out_slow = np.empty(500, np.intp), np.empty(500, np.intp)
    assert (
        kernels.index_events(xy, 64, 48, out_fast)
        == kernels._index_python(xy, 64, 48, out_slow)
        == 0
    )
    np.testing.assert_array_equal(out_fast, out_slow)
    # The cells' latest times, for cells that overlap (45 x 37 to 16) and repeat (13 x 11).
    from services.sensor.behi import CellClock

    for region in ((5, 3, 45, 37), (10, 7, 13, 11), (0, 0, 64, 48)):
        a, b = CellClock(region, 16), CellClock(region, 16)
        kernels.scatter_cells(xy, t_us, a.origin, a.members, a.latest)
        kernels._scatter_cells_python(xy, t_us, b.origin, b.members, b.latest)
        np.testing.assert_array_equal(a.latest, b.latest)
        assert (a.latest > 0).any()


def test_compiled_and_numpy_max_pool_kernels_agree() -> None:
    from services.sensor.kernels import _any_cells_python, any_cells
    from services.sensor.resize import cell_bounds

    rng = np.random.default_rng(3)
    image = (rng.random((480, 640)) < 0.01).astype(np.uint8)
    crop = image[64:256, 192:448]  # the sensor's default crop: a strided view
    rows, cols = np.stack(cell_bounds(192, 128)), np.stack(cell_bounds(256, 128))
    compiled, reference = np.empty((128, 128), np.uint8), np.empty((128, 128), np.uint8)
    any_cells(crop, rows, cols, compiled)
    _any_cells_python(crop, rows, cols, reference)
    np.testing.assert_array_equal(compiled, reference)
    np.testing.assert_array_equal(compiled, _cells_brute(crop, 128, "max"))


def test_warm_up_compiles_every_layout_the_live_pipeline_uses() -> None:
    """A kernel compiled on the first live BEHI stalls it by 70-300 ms: enough to lose a shot."""
    from services.sensor import kernels
    from services.sensor.events import EVENT_DTYPE
    from services.sensor.pipeline import BehiPipeline
    from shared.config import BehiSettings

    kernels.warm_up()
    dispatchers = [
        kernels.index_events,
        kernels.count_off_sensor,
        kernels.scatter_ones,
        kernels.scatter_latest,
        kernels.any_cells,
        kernels.scatter_cells,
    ]
    before = [len(d.signatures) for d in dispatchers]
    for window, full_view, recent_s in (
        ("since_trigger", False, 0.0),
        ("sliding", False, 0.0),
        ("since_trigger", True, 0.0),
        ("since_trigger", False, 0.03),
    ):
        pipeline = BehiPipeline(
            BehiSettings(window=window, full_view=full_view, recent_s=recent_s),
            width_px=640,
            height_px=480,
            max_count=2,
        )
        pipeline.trigger(0, 0)
        events = np.zeros(3, EVENT_DTYPE)
        events["t_us"], events["x"], events["y"] = [1, 2, 3], 300, 100
        pipeline.feed(events)
        assert len(pipeline.advance(20_000)) == 2
    assert [len(d.signatures) for d in dispatchers] == before
