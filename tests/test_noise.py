"""The background-activity filter (services/sensor/noise.py) and its place in the BEHI pipeline."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from services.sensor import noise
from services.sensor import service as sensor_service
from services.sensor.events import EVENT_DTYPE, Events, make_events
from services.sensor.kernels import HAVE_NUMBA
from services.sensor.noise import BackgroundActivityFilter
from services.sensor.pipeline import BehiPipeline
from shared.config import BehiSettings


def _filter(dt_us: int = 2000) -> BackgroundActivityFilter:
    return BackgroundActivityFilter(width_px=64, height_px=48, dt_us=dt_us)


def test_an_event_passes_only_after_a_neighbour_fired_within_dt() -> None:
    f = _filter(2000)
    events = make_events(
        [1_000, 1_500, 10_000, 13_000, 20_000, 20_500, 30_000],
        [10, 11, 30, 31, 50, 50, 0],
        [10, 10, 20, 21, 5, 5, 0],
        [1, 1, 0, 0, 1, 1, 1],
    )
    # (10, 10) alone; (11, 10) 0.5 ms after its neighbour: passes; (31, 21) 3 ms after its
    # diagonal neighbour: too late; a pixel's own earlier event is no neighbour (a hot pixel
    # does not pass itself); the sensor's corner has neighbours off the sensor, never fired.
    assert f.keep(events).tolist() == [False, True, False, False, False, False, False]


def test_the_pixels_times_carry_over_from_one_batch_to_the_next_until_reset() -> None:
    f = _filter(2000)
    assert f.keep(make_events([1_000], [5], [5], [1])).tolist() == [False]
    assert f.keep(make_events([2_000], [6], [6], [1])).tolist() == [True]
    f.reset()
    assert f.keep(make_events([2_500], [5], [6], [1])).tolist() == [False]
    with pytest.raises(ValueError, match="dt_us must be > 0"):
        BackgroundActivityFilter(width_px=4, height_px=4, dt_us=0)


def _random_events(n: int, seed: int) -> Events:
    rng = np.random.default_rng(seed)
    events = np.zeros(n, dtype=EVENT_DTYPE)
    events["t_us"] = np.sort(rng.integers(0, 500_000, n))
    events["x"] = rng.integers(0, 64, n)
    events["y"] = rng.integers(0, 48, n)
    return events


@pytest.mark.skipif(not HAVE_NUMBA, reason="the compiled kernel needs numba (the sensor extra)")
@pytest.mark.parametrize("dt_us", [200, 2000])
def test_the_numpy_fallback_keeps_what_the_compiled_filter_keeps(dt_us: int) -> None:
    # Many ties in time and pixel: the numpy form follows the arrival order as the loop does.
    events = _random_events(60_000, seed=dt_us)
    compiled, fallback = _filter(dt_us), _filter(dt_us)
    kept = np.concatenate([compiled.keep(events[i : i + 7_000]) for i in range(0, 60_000, 7_000)])
    latest = fallback._latest
    again = np.concatenate(
        [
            noise._keep_python(
                chunk["t_us"].astype(np.int64),
                fallback.pixels(chunk),
                latest,
                fallback._stride,
                dt_us,
            )
            for chunk in np.array_split(events, 11)
        ]
    )
    assert 0.05 < kept.mean() < 0.95
    np.testing.assert_array_equal(kept, again)
    np.testing.assert_array_equal(compiled._latest, fallback._latest)


def test_the_pipeline_draws_a_moving_edge_and_drops_the_noise_around_it() -> None:
    # A 3-pixel-tall edge moving 1 px per 0.5 ms, and as many noise events spread over the
    # sensor: with the filter the BEHI holds the edge's cells and almost none of the noise's.
    rng = np.random.default_rng(3)
    t_edge = np.repeat(np.arange(40) * 500 + 100, 3)
    x_edge = np.repeat(np.arange(40) + 10, 3)
    y_edge = np.tile([20, 21, 22], 40)
    t_noise = rng.integers(0, 20_000, 120)
    x_noise, y_noise = rng.integers(0, 64, 120), rng.integers(0, 64, 120)
    t = np.concatenate([t_edge, t_noise])
    order = np.argsort(t, kind="stable")
    events = make_events(
        t[order],
        np.concatenate([x_edge, x_noise])[order],
        np.concatenate([y_edge, y_noise])[order],
        np.ones(t.size, dtype=np.int8),
    )
    images = {}
    for dt_us in (0, 2000):
        settings = BehiSettings.model_validate(
            {
                "input_size_px": 64,
                "crop_px": (0, 0, 64, 64),
                "recent_s": 0.0,
                "noise_filter_us": dt_us,
            }
        )
        pipeline = BehiPipeline(settings, width_px=64, height_px=64, max_count=2)
        pipeline.trigger(0, 0)
        pipeline.feed(events)
        images[dt_us] = pipeline.advance(20_000)[-1].image
    edge = np.zeros((64, 64), dtype=bool)
    edge[y_edge, x_edge] = True
    assert images[0][edge].all()
    assert images[0][~edge].sum() >= 100
    # The edge's first event has no earlier neighbour; every later one has.
    assert images[2000][edge].sum() >= edge.sum() - 3
    assert images[2000][~edge].sum() <= 10


def _noise(
    rate_hz: float, t0_us: int, t1_us: int, *, seed: int, width: int = 64, height: int = 64
) -> Events:
    """Shot noise: each pixel of a width x height sensor fires at rate_hz, in [t0_us, t1_us)."""
    rng = np.random.default_rng(seed)
    n = rng.poisson(rate_hz * width * height * (t1_us - t0_us) * 1e-6)
    return make_events(
        np.sort(rng.integers(t0_us, t1_us, n)),
        rng.integers(0, width, n),
        rng.integers(0, height, n),
        np.ones(n, dtype=np.int8),
    )


def test_the_background_activity_is_the_rate_of_what_the_filter_drops_before_a_time() -> None:
    f = _filter(2000)
    noise = _noise(5.0, 0, 200_000, seed=1, width=64, height=48)
    # 5 Hz per pixel over 64 x 48 pixels: a neighbour within 2 ms now and then passes one.
    rate = f.activity_hz(noise, until_us=200_000, span_us=100_000)
    assert 4.0 < rate < 5.0
    # Only the span before until_us counts: the first 100 ms of it hold none.
    assert f.activity_hz(noise, until_us=100_000, span_us=50_000) > 4.0
    assert f.activity_hz(noise[noise["t_us"] >= 150_000], until_us=150_000, span_us=50_000) == 0
    # A moving edge is no background: all but its first event pass.
    t = np.arange(40) * 500
    edge = make_events(t, np.arange(40) + 10, np.full(40, 20), np.ones(40, dtype=np.int8))
    assert f.activity_hz(edge, until_us=20_000, span_us=20_000) == pytest.approx(
        1 / (64 * 48 * 0.02)
    )
    # It leaves the filter as it found none: the next shot starts afresh.
    assert f.keep(make_events([1_000], [5], [5], [1])).tolist() == [False]
    with pytest.raises(ValueError, match="span_us must be > 0"):
        f.activity_hz(edge, until_us=0, span_us=0)


def _gated(min_hz: float) -> BehiPipeline:
    settings = BehiSettings.model_validate(
        {
            "input_size_px": 64,
            "crop_px": (0, 0, 64, 64),
            "recent_s": 0.0,
            "noise_filter_us": 2000,
            "noise_filter_min_hz": min_hz,
            "noise_gate_s": 0.05,
        }
    )
    return BehiPipeline(settings, width_px=64, height_px=64, max_count=1)


def test_the_gate_filters_only_the_shots_whose_sensor_was_noisy_before_the_trigger() -> None:
    lone = make_events([100_500], [30], [30], [1])  # one event after the trigger, no neighbour
    drawn = {}
    for name, rate_hz in (("noisy", 1.0), ("quiet", 0.1)):
        pipeline = _gated(0.5)
        before = _noise(rate_hz, 0, 100_000, seed=2)
        pipeline.trigger(0, 100_000, before)
        assert pipeline.activity_hz == pytest.approx(rate_hz, rel=0.25)
        pipeline.feed(lone)
        drawn[name] = (pipeline.filtering, int(pipeline.advance(110_000)[0].image.sum()))
    assert drawn == {"noisy": (True, 0), "quiet": (False, 1)}
    # No events kept before the trigger: nothing measured, the shot is not filtered.
    pipeline = _gated(0.5)
    pipeline.trigger(0, 100_000)
    assert (pipeline.activity_hz, pipeline.filtering) == (None, False)
    # Fewer than noise_gate_s of events before it read low: not filtered either.
    pipeline.trigger(1, 100_000, _noise(1.0, 90_000, 100_000, seed=3))
    assert pipeline.activity_hz is not None
    assert pipeline.activity_hz < 0.5
    assert not pipeline.filtering
    # Without a gate every shot is filtered, measured or not.
    pipeline = _gated(0.0)
    pipeline.trigger(0, 100_000)
    assert (pipeline.activity_hz, pipeline.filtering, pipeline.gated) == (None, True, False)


def test_the_setting_is_checked() -> None:
    with pytest.raises(ValidationError, match="noise_filter_us"):
        BehiSettings.model_validate({"noise_filter_us": -1})
    with pytest.raises(ValidationError, match="noise_filter_min_hz"):
        BehiSettings.model_validate({"noise_filter_min_hz": -0.1})
    # The gate looks back no further than the sensor keeps events before a trigger.
    kept_s = sensor_service._HISTORY_US / 1e6
    assert BehiSettings(noise_gate_s=kept_s).noise_gate_s == kept_s
    for gate_s in (0, kept_s + 0.01):
        with pytest.raises(ValidationError, match="noise_gate_s"):
            BehiSettings.model_validate({"noise_gate_s": gate_s})
    assert BehiSettings().noise_filter_us == 0
    assert BehiSettings().noise_filter_min_hz == 0
