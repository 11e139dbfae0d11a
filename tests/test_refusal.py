"""No trigger mode commits on what the network did not take for a flight; the negative scenes."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from evcatcher.testing.stack import Collector, free_port
from services.estimate.policy import Decision, GiveUp, Prediction, make_policy
from services.estimate.service import EstimateService
from services.sensor.sim.camera import Camera
from services.sensor.sim.negatives import crossing_flight, simulate_negative
from shared.config import TRIGGER_MODES, RigConfig
from shared.keys import Keys
from shared.messages import Prediction as PredictionMessage
from shared.messages import RailCommand, RailState, ShotStart
from shared.session import now_ns
from shared.wire import decode, encode
from tests.test_estimate_service import FakeRuntime
from tests.test_services import local_overrides, running

# A ball flying at 0.5 m/s in x towards an impact 0.41 s after the trigger at t = 0.
IMPACT_S = 0.41


def _move_s(distance_m: float) -> float:
    return 0.1 + 0.3 * distance_m


def _config(mode: str) -> RigConfig:
    """`mode` on the paper's line, which reads `_flight` (a line in time) exactly."""
    config = RigConfig()
    estimate = config.estimate.model_copy(update={"mode": mode, "motion_model": "line"})
    return config.model_copy(update={"estimate": estimate})


def _flight(presence: list[float], *, sigma_m: float = 0.01) -> list[Prediction]:
    return [
        Prediction(
            t_s=0.01 * (k + 1),
            x_m=0.5 * 0.01 * (k + 1),
            sigma_m=sigma_m,
            ttc_s=IMPACT_S - 0.01 * (k + 1),
            index=k,
            presence=p,
        )
        for k, p in enumerate(presence)
    ]


def _run(mode: str, predictions: list[Prediction]) -> tuple[int, str]:
    """Decisions made, and the give-up's reason, feeding predictions then ticking to timeout."""
    policy = make_policy(_config(mode), rail_move_s=_move_s)
    policy.on_trigger(0.0)
    decisions = 0
    reason = ""
    for prediction in predictions:
        outcome = policy.on_prediction(prediction)
        decisions += isinstance(outcome, Decision)
        reason = outcome.reason if isinstance(outcome, GiveUp) else reason
        if policy.state != "open":
            break
    now = predictions[-1].t_s
    while policy.state == "open":
        now += 0.005
        outcome = policy.on_tick(now)
        decisions += isinstance(outcome, Decision)
        reason = outcome.reason if isinstance(outcome, GiveUp) else reason
    return decisions, reason


@pytest.mark.parametrize("mode", TRIGGER_MODES)
def test_no_mode_commits_on_predictions_flagged_no_ball(mode: str) -> None:
    # Tight, consistent predictions that would commit in every mode, all flagged.
    predictions = _flight([0.05] * 30, sigma_m=0.0001)
    decisions, reason = _run(mode, predictions)
    assert decisions == 0
    assert reason.startswith("no ball seen: ")
    # The same predictions with the ball seen commit once (the flag, not the data, refused).
    assert _run(mode, _flight([0.95] * 30, sigma_m=0.0001))[0] == 1


@pytest.mark.parametrize("mode", TRIGGER_MODES)
def test_a_few_predictions_taken_for_a_ball_commit_nothing(mode: str) -> None:
    # Noise the network mistook for a ball in 3 of 12 BEHIs, then nothing: no move.
    presence = [0.1] * 30
    for k in (2, 5, 9):
        presence[k] = 0.9
    decisions, reason = _run(mode, _flight(presence, sigma_m=0.0001))
    assert decisions == 0
    assert reason.startswith("no ball seen")


@pytest.mark.parametrize("mode", TRIGGER_MODES)
def test_a_shot_the_network_is_split_on_commits_nothing(mode: str) -> None:
    # Every other prediction taken for a ball, the others not: after each, half or more showed
    # no ball. A network that cannot tell is no ground for a move.
    decisions, reason = _run(mode, _flight([0.1, 0.9] * 15, sigma_m=0.0001))
    assert decisions == 0
    assert reason.startswith("no ball seen")


def test_the_hardware_mode_commits_with_one_prediction_more_for_the_ball_than_against() -> None:
    # 12 BEHIs: 6 against 6 is given up, 7 against 5 commits.
    for presence, commits in (([0.1, 0.9] * 6, False), ([0.1, 0.9] * 5 + [0.9, 0.9], True)):
        decisions, reason = _run("hardware", _flight(presence, sigma_m=0.0001))
        assert decisions == int(commits), presence
        assert commits or reason.startswith("no ball seen: 6 of 12 predictions")


def test_a_flight_with_a_missed_first_behi_still_commits_where_it_did() -> None:
    # The ball not yet seen in the first BEHI of a shot (it is leaving the launcher).
    presence = [0.2] + [0.9] * 11
    policy = make_policy(_config("hardware"))
    policy.on_trigger(0.0)
    decisions = [policy.on_prediction(p) for p in _flight(presence)]
    committed = [d for d in decisions if isinstance(d, Decision)]
    assert len(committed) == 1
    assert committed[0].n_predictions == 11
    assert committed[0].x_impact_m == pytest.approx(0.5 * IMPACT_S, abs=1e-9)


def test_nan_presence_counts_as_no_ball() -> None:
    decisions, reason = _run("hardware", _flight([float("nan")] * 12))
    assert decisions == 0
    assert reason.startswith("no ball seen")


def _service_predictions(trigger_us: int, presence: float, n: int) -> list[PredictionMessage]:
    return [
        PredictionMessage(
            shot_id=4,
            index=k,
            t_us=trigger_us + (k + 1) * 10_000,
            elapsed_s=(k + 1) * 0.01,
            x_m=0.005 * (k + 1),
            sigma_m=0.0001,
            ttc_s=IMPACT_S - 0.01 * (k + 1),
            presence=presence,
        )
        for k in range(n)
    ]


def test_the_estimate_service_holds_with_the_reason_on_a_shot_with_no_ball() -> None:
    runtime = FakeRuntime(_config("hardware"))
    EstimateService(runtime, rail_table=None)  # type: ignore[arg-type]
    trigger_us = time.time_ns() // 1000
    runtime.handlers[runtime.keys.shot_start](
        ShotStart(shot_id=4, trigger_us=trigger_us, source="sim", wall_ns=0)
    )
    for message in _service_predictions(trigger_us, presence=0.03, n=12):
        runtime.handlers[runtime.keys.prediction](message)
    commands = [m for m in runtime.sent if isinstance(m, RailCommand)]
    assert len(commands) == 1
    assert commands[0].kind == "hold"
    assert commands[0].reason == "no ball seen: 12 of 12 predictions showed no incoming ball"


def test_a_version_1_prediction_still_reads_as_a_ball_seen() -> None:
    message = _service_predictions(0, presence=0.5, n=1)[0]
    body = message.model_dump(mode="python")
    del body["presence"], body["sigma_ttc_s"]
    import msgpack

    old = msgpack.packb({"schema": "prediction", "v": 1, "body": body})
    read = decode(old, PredictionMessage)
    assert read.presence == 1.0
    assert read.sigma_ttc_s is None
    assert decode(encode(message), PredictionMessage) == message


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hardware", "confidence"])
def test_over_the_wire_a_shot_with_no_ball_moves_nothing(tmp_path: Path, mode: str) -> None:
    """Estimate and actuate as processes on loopback: a hold that says why, the rail still."""
    overrides = local_overrides(
        free_port(), ["estimate", "actuate"], **{"estimate.mode": f'"{mode}"'}
    )
    with running(overrides, tmp_path=tmp_path) as host:
        assert host.router is not None
        keys = Keys("sim")
        commands = Collector(host.router, keys.rail_command, RailCommand)
        states = Collector(host.router, keys.rail_state, RailState)
        start_pub = host.router.declare_publisher(keys.shot_start)
        pred_pub = host.router.declare_publisher(keys.prediction)
        trigger_us = now_ns() // 1000
        start_pub.put(
            encode(ShotStart(shot_id=4, trigger_us=trigger_us, source="sim", wall_ns=now_ns()))
        )
        for message in _service_predictions(trigger_us, presence=0.02, n=30):
            commands.wait(bool, 0.01)  # paced as BEHIs are
            pred_pub.put(encode(message))
        assert commands.wait(bool, 3.0), "no command"
        time.sleep(0.3)
        assert [c.kind for c in commands.items] == ["hold"]
        assert commands.items[0].reason.startswith("no ball seen")
        assert states.items
        assert not any(state.moving or state.x_m != 0.0 for state in states.items)


RIG = RigConfig()
CAMERA = Camera.from_settings(RIG.camera, rig_seed=RIG.seed)
CROP = RIG.behi.crop_px


def _events(kind: str, seed: int, **settings: float) -> np.ndarray:
    events = RIG.events.model_copy(update=settings)
    return simulate_negative(
        kind,  # type: ignore[arg-type]
        camera=CAMERA,
        events=events,
        ball=RIG.ball,
        rng=np.random.default_rng(seed),
        trigger_us=1_000_000,
        duration_s=0.2,
        scene_seed=RIG.seed,
        region_px=CROP,
    )


def _in_crop(events: np.ndarray) -> np.ndarray:
    x0, y0, w, h = CROP
    inside = (events["x"] >= x0) & (events["x"] < x0 + w) & (events["y"] >= y0)
    return events[inside & (events["y"] < y0 + h)]


def test_a_window_with_no_ball_holds_only_the_sensors_noise() -> None:
    events = _events("no_ball", 1)
    span_s = 0.2 + RIG.events.lead_s
    pixels = RIG.camera.width_px * RIG.camera.height_px
    hot = RIG.events.hot_pixel_fraction * pixels * RIG.events.hot_pixel_rate_hz * span_s
    expected = RIG.events.background_activity_hz * pixels * span_s + hot
    assert events.size == pytest.approx(expected, rel=0.25)
    # Background activity fires a pixel 0.025 times in the window on average: beyond the hot
    # pixels (about 31 of them, ~25 events each), no pixel fires 4 times. Nothing moves.
    _, counts = np.unique(events["y"].astype(np.int64) * 640 + events["x"], return_counts=True)
    assert np.sum(counts >= 4) <= 2 * RIG.events.hot_pixel_fraction * pixels
    # Without noise, a scene with no ball makes no event at all.
    quiet = _events("no_ball", 1, background_activity_hz=0.0, hot_pixel_fraction=0.0)
    assert quiet.size == 0


def test_a_noise_window_is_far_noisier_than_the_rigs_own() -> None:
    assert _events("noise", 2).size > 8 * _events("no_ball", 2).size


def test_a_shaking_still_scene_fires_on_the_walls_edges_in_place() -> None:
    quiet = {"background_activity_hz": 0.0, "hot_pixel_fraction": 0.0}
    events = _events("still", 4, **quiet)  # 0.3-1.5 px of shake: seed 4 shakes ~1 px
    assert events.size > 200
    assert _in_crop(events).size == events.size  # shaken only where the network looks
    from services.sensor.sim.scene import make_background

    wall = np.log(make_background(640, 480, seed=RIG.seed) + 0.01)
    gradient = np.hypot(*np.gradient(wall))
    x0, y0, w, h = CROP
    region = gradient[y0 : y0 + h, x0 : x0 + w]
    # The pixels that fire sit on the wall's edges: their gradient is well above the median.
    fired = gradient[events["y"], events["x"]]
    assert np.median(fired) > 4 * np.median(region)


def test_a_crossing_ball_moves_across_the_view_not_towards_the_rail() -> None:
    quiet = {"background_activity_hz": 0.0, "hot_pixel_fraction": 0.0}
    events = _events("crossing", 4, **quiet)
    assert events.size > 300
    t_ms = (events["t_us"] - 1_000_000) / 1e3
    u = events["x"].astype(np.float64)
    # The event cloud sweeps sideways: its centroid's x tracks time at hundreds of px/s.
    slope_px_per_s = np.polyfit(t_ms / 1e3, u, 1)[0]
    assert abs(slope_px_per_s) > 300
    # And the flight keeps its distance from the camera (an incoming ball closes 3 m).
    flight = crossing_flight(
        CAMERA,
        np.random.default_rng(5),
        region_px=CROP,
        t_cross_s=0.1,
        span_s=(-0.05, 0.2),
    )
    depth = CAMERA.to_camera(flight.pos_m)[:, 2]
    assert depth.max() - depth.min() < 0.3
    speed = np.hypot(flight.vel_mps[:, 0], flight.vel_mps[:, 2])
    assert np.all(np.abs(flight.vel_mps[:, 1]) < speed)


def test_negative_windows_draw_their_sensor_from_the_ranges_when_they_are_on() -> None:
    from services.sensor.samples import negative_sampleset

    ranged = RIG.model_copy(
        update={"sensor_ranges": RIG.sensor_ranges.model_copy(update={"enabled": True})}
    )
    nominal = negative_sampleset(
        ["no_ball"], windows=2, seed=3, config=RIG, count=3, progress=False
    )
    drawn = negative_sampleset(
        ["no_ball"], windows=2, seed=3, config=ranged, count=3, progress=False
    )
    assert nominal.shot_kinds() == drawn.shot_kinds() == ["no_ball", "no_ball"]
    assert not drawn.presence().any()
    assert len(drawn) == len(nominal) == 6
    # Another sensor's noise: the windows' BEHIs differ.
    assert not np.array_equal(nominal.inputs, drawn.inputs)
