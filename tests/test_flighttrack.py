"""The sensor's track stage: the ball's flight fitted online to a shot's events."""

from __future__ import annotations

import multiprocessing
import time

import numpy as np
import pytest

from services.sensor.dataset import autolabel
from services.sensor.dataset.format import ShotRecord
from services.sensor.dataset.generate import simulate_shot
from services.sensor.events import Events, empty_events, make_events
from services.sensor.flighttrack import FlightTracker, TrackStage
from services.sensor.sim.camera import Camera
from shared.config import RigConfig
from shared.messages import Track
from shared.wire import WireError, decode, encode

RIG = RigConfig.model_validate(
    {
        "launcher": {"speed_min_mps": 10.0, "speed_max_mps": 12.0, "spin_max_rps": 20.0},
        "track": {"first_s": 0.05},
    }
)
PERIOD_US = 10_000


@pytest.fixture(scope="module")
def shot() -> tuple[Camera, ShotRecord]:
    camera = Camera.from_settings(RIG.camera, rig_seed=RIG.seed)
    return camera, simulate_shot(RIG, camera, seed=5, index=0)


def _played(tracker: FlightTracker, record: ShotRecord, *, shot_id: int = 0) -> list[Track]:
    """The shot played to the tracker as the sensor plays it: the events before the trigger,
    then each BEHI's 10 ms of events and its update."""
    events, trigger = record.events, int(record.trigger_us)
    tracker.trigger(shot_id, trigger, events[events["t_us"] < trigger])
    tracks = []
    for k in range(1, 46):
        end = trigger + k * PERIOD_US
        tracker.feed(events[(events["t_us"] >= end - PERIOD_US) & (events["t_us"] < end)])
        track = tracker.update(end)
        if track is not None:
            assert track.as_of_us == end
            tracks.append(track)
    return tracks


def test_the_online_track_converges_on_the_flight(
    shot: tuple[Camera, ShotRecord], monkeypatch: pytest.MonkeyPatch
) -> None:
    camera, record = shot
    tracker = FlightTracker(RIG, camera, RIG.track)
    refits = []  # whole fits made while the tracker had a flight
    real = autolabel.fit_blobs

    def fit_blobs(*args: object, **kwargs: object) -> object:
        refits.append(tracker._shot is not None and tracker._shot.fit is not None)
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(autolabel, "fit_blobs", fit_blobs)
    tracks = _played(tracker, record)
    assert tracks, "no track over the whole flight"
    first = tracks[0]
    assert first.as_of_us - record.trigger_us >= RIG.track.first_s * 1e6
    assert first.as_of_us - record.trigger_us <= 0.15e6
    # The whole fit until one holds, then only its update: one per BEHI.
    assert refits
    assert not any(refits)
    assert len(tracks) > 20
    # Near the end of the flight in view: a few ms and mm from the truth, and the fit's own
    # stds cover that.
    late = [t for t in tracks if t.as_of_us <= record.impact_t_us - 60_000][-1]
    dt_s = (late.t_impact_us - record.impact_t_us) * 1e-6
    dx_m = late.x_impact_m - record.impact_x_m
    assert abs(dt_s) < 0.01
    assert abs(dx_m) < 0.03
    assert 0 < late.t_std_s < 0.05
    assert 0 < late.x_std_m < 0.1
    assert late.windows >= autolabel.MIN_WINDOWS
    # Its stds shrink as the flight goes on.
    assert late.t_std_s < first.t_std_s
    # Once the fitted ball has reached the rail no estimate waits for it: the fits stop.
    assert tracks[-1].as_of_us <= tracks[-1].t_impact_us + PERIOD_US
    assert tracks[-1].as_of_us < record.trigger_us + 40 * PERIOD_US


def test_no_track_without_a_ball_and_a_new_trigger_starts_afresh(
    shot: tuple[Camera, ShotRecord],
) -> None:
    camera, record = shot
    tracker = FlightTracker(RIG, camera, RIG.track)
    rng = np.random.default_rng(1)
    trigger = int(record.trigger_us)
    n = 20_000
    noise = make_events(
        np.sort(rng.integers(trigger - 100_000, trigger + 450_000, n)),
        rng.integers(0, camera.width_px, n),
        rng.integers(0, camera.height_px, n),
        rng.choice([-1, 1], n),
    )
    tracker.trigger(3, trigger, noise[noise["t_us"] < trigger])
    for k in range(1, 46):
        end = trigger + k * PERIOD_US
        tracker.feed(noise[(noise["t_us"] >= end - PERIOD_US) & (noise["t_us"] < end)])
        assert tracker.update(end) is None
    assert tracker.shot_id == 3
    # The ball's shot after the noise: nothing of the noise is left in it.
    assert _played(tracker, record, shot_id=4)
    assert tracker.shot_id == 4


def test_an_update_without_its_fit_still_finds_the_blobs(shot: tuple[Camera, ShotRecord]) -> None:
    camera, record = shot
    tracker = FlightTracker(RIG, camera, RIG.track)
    events, trigger = record.events, int(record.trigger_us)
    tracker.trigger(0, trigger, events[events["t_us"] < trigger])
    for k in range(1, 21):
        end = trigger + k * PERIOD_US
        tracker.feed(events[(events["t_us"] >= end - PERIOD_US) & (events["t_us"] < end)])
        assert tracker.update(end, fit=False) is None
    # The fit at 200 ms sees the windows of every update before it.
    track = tracker.update(trigger + 20 * PERIOD_US)
    assert track is not None
    assert track.windows >= 0.1 / (autolabel.WINDOW_US * 1e-6)
    # Feeding nothing (an empty batch) or events from before the shot changes nothing.
    tracker.feed(empty_events())
    tracker.feed(events[:10])
    again = tracker.update(trigger + 20 * PERIOD_US)
    assert again is not None
    assert again.t_impact_us == track.t_impact_us


def test_a_track_message_is_checked_on_the_wire() -> None:
    good = Track(
        shot_id=1,
        as_of_us=10,
        t_impact_us=400_000,
        t_std_s=0.01,
        x_impact_m=0.1,
        x_std_m=0.01,
        windows=40,
        rms_px=0.5,
        wall_ns=1,
    )
    assert decode(encode(good), Track) == good
    for bad in ({"t_std_s": 0.0}, {"x_impact_m": float("nan")}, {"x_impact_m": 11.0}):
        payload = encode(good.model_copy(update=bad))
        with pytest.raises(WireError):
            decode(payload, Track)


def test_the_stage_fits_in_its_own_process_and_publishes(shot: tuple[Camera, ShotRecord]) -> None:
    camera, record = shot
    published: list[Track] = []
    stage = TrackStage(RIG, camera, published.append, context=multiprocessing.get_context("spawn"))
    try:
        # On the rig clock, which is the host's wall clock (a BEHI the stage reaches late is
        # not fitted): the shot as if it were playing now.
        events = _shifted(record.events, time.time_ns() // 1000 + 50_000 - int(record.trigger_us))
        trigger = int(record.trigger_us) + int(events["t_us"][0] - record.events["t_us"][0])
        stage.trigger(7, trigger, events[events["t_us"] < trigger])
        for k in range(1, 31):
            end = trigger + k * PERIOD_US
            time.sleep(max(0.0, (end - time.time_ns() // 1000) * 1e-6))
            stage.feed(events[(events["t_us"] >= end - PERIOD_US) & (events["t_us"] < end)])
            stage.behi(7, end)
        deadline = time.monotonic() + 10.0
        while not published and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        stage.close()
    assert published
    assert {t.shot_id for t in published} == {7}
    assert all(t.wall_ns > 0 for t in published)


def _shifted(events: Events, offset_us: int) -> Events:
    out = events.copy()
    out["t_us"] += offset_us
    return out


def test_the_published_stds_are_the_fits_times_std_scale(shot: tuple[Camera, ShotRecord]) -> None:
    camera, record = shot
    plain = _played(
        FlightTracker(RIG, camera, RIG.track.model_copy(update={"std_scale": 1.0})), record
    )
    wide = _played(
        FlightTracker(RIG, camera, RIG.track.model_copy(update={"std_scale": 3.0})), record
    )
    assert [t.t_impact_us for t in plain] == [t.t_impact_us for t in wide]
    for a, b in zip(plain, wide, strict=True):
        assert b.t_std_s == pytest.approx(min(3.0 * a.t_std_s, 10.0), rel=1e-9)
        assert b.x_std_m == pytest.approx(min(3.0 * a.x_std_m, 10.0), rel=1e-9)
