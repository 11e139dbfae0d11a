"""The BEHI pipeline shared by the live sensor and the sample-set builder, and its users."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from evcatcher.cli import main as cli_main
from services.sensor.behi import BehiError
from services.sensor.events import make_events
from services.sensor.pipeline import BehiPipeline
from shared.config import BehiSettings
from shared.messages import Behi, Stamps
from shared.sampleset import load_sampleset


def _settings(**changes: object) -> BehiSettings:
    base = {"input_size_px": 16, "crop_px": (0, 0, 64, 48), "period_s": 0.01, "recent_s": 0.0}
    base.update(changes)
    return BehiSettings.model_validate(base)


def test_windows_close_as_time_passes_and_hold_the_right_events() -> None:
    pipeline = BehiPipeline(_settings(), width_px=64, height_px=48, max_count=3)
    pipeline.trigger(5, 1_000)
    # One event per window, in cells (0, 0), (1, 1), (2, 2) of the 4 x 3 px cells.
    events = make_events([1_500, 12_000, 25_000], [0, 4, 8], [0, 3, 6], [1, 1, 0])
    pipeline.feed(events)
    assert pipeline.advance(10_999) == []
    first = pipeline.advance(11_000)
    assert [f.index for f in first] == [0]
    assert first[0].t_us == 1_500
    assert first[0].end_us == 11_000
    assert first[0].elapsed_s == 0.01
    assert first[0].image.sum() == 1
    assert first[0].image[0, 0] == 1
    rest = pipeline.advance(40_000)
    assert [f.index for f in rest] == [1, 2]
    # Since the trigger: the third BEHI holds all three events.
    assert rest[1].image.sum() == 3
    assert rest[1].image[2, 2] == 1
    assert not pipeline.open
    assert pipeline.next_end_us() is None


def test_crop_cuts_before_the_resize() -> None:
    pipeline = BehiPipeline(
        _settings(crop_px=(32, 16, 32, 32), input_size_px=16),
        width_px=64,
        height_px=48,
        max_count=1,
    )
    pipeline.trigger(0, 0)
    pipeline.feed(
        make_events([10, 20], [1, 40], [1, 30], [1, 1])
    )  # the first lies outside the crop
    (frame,) = pipeline.advance(10_000)
    assert frame.image.shape == (16, 16)
    assert frame.image.sum() == 1
    assert frame.image[(30 - 16) // 2, (40 - 32) // 2] == 1


def test_full_view_adds_the_whole_sensor_as_a_second_channel_on_the_wire() -> None:
    pipeline = BehiPipeline(
        _settings(crop_px=(32, 16, 32, 32), input_size_px=16, full_view=True),
        width_px=64,
        height_px=48,
        max_count=1,
    )
    pipeline.trigger(0, 0)
    pipeline.feed(make_events([10, 20], [1, 40], [1, 30], [1, 1]))  # the first outside the crop
    (frame,) = pipeline.advance(10_000)
    assert frame.images.shape == (2, 16, 16)
    crop, full = frame.images
    assert crop.sum() == 1
    assert crop[(30 - 16) // 2, (40 - 32) // 2] == 1
    # The full view: 4 x 3 px cells over 64 x 48; both events are in it.
    assert full.sum() == 2
    assert full[1 // 3, 1 // 4] == 1
    assert full[30 // 3, 40 // 4] == 1
    message = frame.message(Stamps())
    assert (message.channels, message.width_px, message.height_px) == (2, 16, 16)
    assert len(message.bits) == 2 * 16 * 16 // 8
    np.testing.assert_array_equal(message.images(), frame.images)
    np.testing.assert_array_equal(message.images()[0], crop)
    with pytest.raises(ValidationError, match="a 1x16x16 BEHI needs 32"):
        Behi.model_validate(message.model_dump() | {"channels": 1})


def test_recent_channel_holds_the_crops_latest_events_only() -> None:
    settings = _settings(crop_px=(32, 16, 32, 32), full_view=True, recent_s=0.004)
    assert settings.channel_names == ("crop", "full_view", "recent")
    pipeline = BehiPipeline(settings, width_px=64, height_px=48, max_count=2)
    pipeline.trigger(0, 0)
    # In the crop: an old event (2 ms) and a recent one (8 ms, within 4 ms of the 10 ms end);
    # outside it, a recent one. The same pixel fires again at 17 ms, late in the second window.
    pipeline.feed(make_events([2_000, 8_000, 9_000, 17_000], [34, 60, 1, 34], [18, 44, 1, 18], 1))
    first, second = pipeline.advance(20_000)
    assert first.images.shape == (3, 16, 16)
    crop, full, recent = first.images
    assert crop.sum() == 2
    assert full.sum() == 3
    assert recent.sum() == 1
    assert recent[(44 - 16) // 2, (60 - 32) // 2] == 1
    # 10-20 ms: only the pixel that fired again is recent; the since-trigger crop keeps both.
    assert second.images[0].sum() == 2
    assert second.images[2].sum() == 1
    assert second.images[2][(18 - 16) // 2, (34 - 32) // 2] == 1
    message = first.message(Stamps())
    assert message.channels == 3
    np.testing.assert_array_equal(message.images(), first.images)
    # A new shot forgets the recent events too.
    pipeline.trigger(1, 100_000)
    (empty,) = pipeline.advance(110_000)
    assert empty.images.sum() == 0
    assert _settings().channel_names == ("crop",)
    with pytest.raises(ValidationError, match="recent_s"):
        _settings(recent_s=-0.01)


def test_recent_channels_at_several_ages_share_one_accumulator() -> None:
    settings = _settings(crop_px=(32, 16, 32, 32), recent_s=[0.002, 0.005, 0.02])
    assert settings.recent_s == (0.002, 0.005, 0.02)
    assert settings.channel_names == ("crop", "recent_2ms", "recent_5ms", "recent_20ms")
    pipeline = BehiPipeline(settings, width_px=64, height_px=48, max_count=2)
    pipeline.trigger(0, 0)
    # Three crop pixels last fired 9, 4 and 1 ms before the 10 ms end; at 20 ms, 19, 14, 11 ms.
    pipeline.feed(make_events([1_000, 6_000, 9_000], [34, 40, 50], [18, 30, 40], 1))
    first, second = pipeline.advance(20_000)
    assert first.images.shape == (4, 16, 16)
    assert [int(image.sum()) for image in first.images] == [3, 1, 2, 3]
    assert first.images[1][(40 - 16) // 2, (50 - 32) // 2] == 1
    assert [int(image.sum()) for image in second.images] == [3, 0, 0, 3]
    # Each age's channel is the one-age pipeline's recent channel.
    for k, age in enumerate(settings.recent_s):
        alone = BehiPipeline(
            _settings(crop_px=(32, 16, 32, 32), recent_s=age),
            width_px=64,
            height_px=48,
            max_count=2,
        )
        alone.trigger(0, 0)
        alone.feed(make_events([1_000, 6_000, 9_000], [34, 40, 50], [18, 30, 40], 1))
        for frame, single in zip((first, second), alone.advance(20_000), strict=True):
            np.testing.assert_array_equal(frame.images[1 + k], single.images[1])
    # One number is one age, 0 none; ages must be positive and increasing.
    assert _settings(recent_s=0.01).recent_s == (0.01,)
    assert _settings(recent_s=0).channel_names == ("crop",)
    assert _settings(recent_s=[]).channels == 1
    for bad in ([0.02, 0.01], [0.01, 0.01], [0.0, 0.01], -0.01, [float("nan")]):
        with pytest.raises(ValidationError, match="recent_s must be 0 or ages"):
            _settings(recent_s=bad)


def test_bad_crop_and_grey_resize_are_refused() -> None:
    with pytest.raises(BehiError, match="outside the 64x48 sensor"):
        BehiPipeline(_settings(crop_px=(40, 0, 32, 48)), width_px=64, height_px=48, max_count=1)
    with pytest.raises(BehiError, match="maxpool or nearest"):
        BehiPipeline(_settings(resize="area"), width_px=64, height_px=48, max_count=1)


def test_samples_and_sim_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "ds"
    assert cli_main(["dataset", "generate", str(data), "--shots", "2", "--seed", "4"]) == 0
    out = tmp_path / "s.npz"
    assert cli_main(["dataset", "samples", str(data), str(out), "--count", "5"]) == 0
    samples = load_sampleset(out)
    assert samples.inputs.shape == (10, BehiSettings().channels, 128, 128)
    assert BehiSettings().channels == 2  # the crop since the trigger and its recent events
    np.testing.assert_allclose(samples.elapsed_s[:5], [0.01, 0.02, 0.03, 0.04, 0.05])
    # TTC falls 10 ms per BEHI; labels are finite and the ball is on the image.
    assert np.allclose(np.diff(samples.ttc_s[:5]), -(np.diff(samples.t_s[:5])), atol=1e-9)
    assert samples.inputs[4].sum() > samples.inputs[0].sum() > 0
    capsys.readouterr()
    assert cli_main(["sim", "--shots", "3", "--seed", "4", "--policy", "oracle"]) == 0
    assert "oracle: 100.0% caught (3/3)" in capsys.readouterr().out
    assert cli_main(["dataset", "samples", str(data), str(out), "--count", "0"]) == 2
    # --shots picks a range: shot 1 alone gives the second half of the full set.
    second = tmp_path / "second.npz"
    assert (
        cli_main(["dataset", "samples", str(data), str(second), "--count", "5", "--shots", "1:2"])
        == 0
    )
    one = load_sampleset(second)
    assert one.impact_x_m.shape == (1,)
    np.testing.assert_array_equal(one.inputs, samples.inputs[5:])
    assert one.impact_x_m[0] == samples.impact_x_m[1]
    for bad in ("1:1", "0:3", "2", "a:b", "-1:1"):
        assert cli_main(["dataset", "samples", str(data), str(second), f"--shots={bad}"]) == 2
    assert "0 <= START < STOP <= 2" in capsys.readouterr().err


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"crop_px": (5, 3, 45, 37), "input_size_px": 16, "recent_s": [0.002, 0.007]},
        {"crop_px": (0, 0, 64, 48), "input_size_px": 20, "full_view": True, "recent_s": 0.004},
        {"crop_px": (10, 7, 13, 11), "input_size_px": 16, "window": "sliding"},
        {"window": "sliding", "sliding_window_s": 0.015, "full_view": True, "recent_s": 0.003},
    ],
)
def test_maxpool_channels_from_the_cells_latest_times_equal_the_resized_images(
    changes: dict[str, object],
) -> None:
    """The maxpool path reads each channel from the cells' latest event times; it must give
    exactly the BEHIs of resizing each window's pixel image, cells that overlap by a pixel,
    crops, upsampled cells, sliding windows, recent ages and a second shot included."""
    from services.sensor.behi import BehiAccumulator
    from services.sensor.resize import resize_binary

    settings = _settings(**changes)
    width, height, period = 64, 48, 10_000
    rng = np.random.default_rng(3)
    pipeline = BehiPipeline(settings, width_px=width, height_px=height, max_count=4)
    x0, y0, w, h = settings.crop_px
    size = settings.input_size_px
    for shot, trigger_us in enumerate((1_000, 90_000)):
        n = 3_000
        t = np.sort(rng.integers(trigger_us - 5_000, trigger_us + 45_000, n))
        events = make_events(t, rng.integers(0, width, n), rng.integers(0, height, n), 1)
        pipeline.trigger(shot, trigger_us)
        plain = BehiAccumulator(width, height)
        plain.reset(trigger_us)
        latest = BehiAccumulator(width, height, window="sliding", window_us=100_000)
        latest.reset(trigger_us)
        kept = events[events["t_us"] >= trigger_us]
        for chunk in np.array_split(kept, 7):  # batches that straddle the windows' ends
            pipeline.feed(chunk)
            plain.add(chunk)
            latest.add(chunk)
        frames = pipeline.advance(trigger_us + 4 * period)
        assert len(frames) == 4
        for frame in frames:
            end = frame.end_us
            crop = (slice(y0, y0 + h), slice(x0, x0 + w))
            if settings.window == "since_trigger":
                image = plain.image(end)
            else:
                image = latest.image(end, window_us=end - frame.start_us)
            expected = [resize_binary(image[crop], size)]
            if settings.full_view:
                expected.append(resize_binary(image, size))
            for age in settings.recent_s:
                recent = latest.image(end, region=crop, window_us=round(age * 1e6))
                expected.append(resize_binary(recent, size))
            np.testing.assert_array_equal(frame.images, np.stack(expected))
            assert frame.images[0].any()
