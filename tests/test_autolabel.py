"""`dataset autolabel`: the ball tracked in a shot's own events, a flight fitted, refusals named."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from evcatcher.cli import main
from services.sensor.dataset import flightkernels
from services.sensor.dataset.autolabel import (
    STARTING_SPINS,
    AutolabelError,
    label_shot,
    labelled_record,
    starting_points,
)
from services.sensor.dataset.flightfit import (
    F_SCALE,
    STEP_S,
    FlightModel,
    Observations,
    _predict_py,
    fit_flight,
    predict,
    refine,
    residuals,
)
from services.sensor.dataset.format import (
    ShotRecord,
    Verdict,
    labels_at,
    open_dataset,
    read_shot,
    write_shot,
)
from services.sensor.dataset.generate import generate_dataset, simulate_shot
from services.sensor.dataset.track import Blobs, detect_blobs, solve_track
from services.sensor.events import make_events, sort_events
from services.sensor.sim.camera import Camera
from services.sensor.sim.flight import integrate_flight
from services.sensor.sim.launcher import solve_shot
from shared.config import RigConfig

RIG = RigConfig.model_validate(
    {"launcher": {"speed_min_mps": 12.0, "speed_max_mps": 12.0, "spin_max_rps": 20.0}}
)


@pytest.fixture(scope="module")
def shots() -> tuple[Camera, list[ShotRecord]]:
    camera = Camera.from_settings(RIG.camera, rig_seed=RIG.seed)
    return camera, [simulate_shot(RIG, camera, seed=3, index=i) for i in range(2)]


def test_flight_model_is_the_simulators_flight() -> None:
    shot = solve_shot(
        11.0,
        30.0,
        0.2,
        0.2,
        launcher=RIG.launcher,
        ball=RIG.ball,
        flight=RIG.flight,
        spin_axis_tilt_deg=15.0,
    )
    truth = integrate_flight(
        RIG.launcher.position_m, shot.v0_mps, shot.spin_rps_vec, ball=RIG.ball, flight=RIG.flight
    )
    model = FlightModel(RIG.ball, np.array(RIG.launcher.position_m), duration_s=1.0)
    tilt = math.radians(15.0)
    params = np.array(
        [*shot.v0_mps, shot.spin_rps * math.cos(tilt), shot.spin_rps * math.sin(tilt), 0.0]
    )
    flights = model.fly(params[None])
    assert abs(flights.impact_t_s[0] - truth.impact_t_s) < 1e-6
    assert np.abs(flights.impact_m[0] - truth.impact_m).max() < 1e-6
    t = np.linspace(0.0, truth.impact_t_s, 40)
    assert np.abs(flights.position_at(t)[0] - truth.position_at(t)).max() < 1e-6


def test_a_flight_flown_only_as_far_as_the_observations_is_the_same_flight() -> None:
    model = FlightModel(RIG.ball, np.array(RIG.launcher.position_m), duration_s=1.0)
    params = np.array([[0.4, -11.0, 2.5, 30.0, 5.0, 1.5], [-0.3, -9.0, 3.0, 10.0, -8.0, -2.0]])
    whole = model.fly(params)
    short = model.fly(params, until_s=0.21)  # shot time 0.2 s: 0.202 s after the -2 ms launch
    assert short.states.shape[1] < whole.states.shape[1] / 4
    t = np.linspace(-0.01, 0.2, 50)
    assert np.array_equal(short.position_at(t), whole.position_at(t))
    assert np.isnan(short.impact_t_s).all()
    assert np.isnan(short.impact_m).all()
    assert np.isfinite(whole.impact_t_s).all()


def test_the_starts_refine_to_the_flight_the_fit_finds(
    shots: tuple[Camera, list[ShotRecord]],
) -> None:
    camera, _ = shots
    model = FlightModel(RIG.ball, np.array(RIG.launcher.position_m), duration_s=1.0)
    truth = np.array([0.3, -11.0, 2.4, 30.0, 4.0, 0.0, 0.0, 0.0, 0.0])
    t = np.linspace(0.02, 0.2, 40)
    obs = Observations(t_s=t, uv_px=np.zeros((40, 2)), radius_px=np.ones(40), sigma_px=np.ones(40))
    uv, radius = predict(model, camera, truth[None], obs)
    obs = Observations(t_s=t, uv_px=uv[0], radius_px=radius[0], sigma_px=np.full(40, 0.7))
    options = {"launch_sigma_ms": 1.0, "radius_rel_sigma": 0.15}
    starts = starting_points(np.array([0.25, -10.5, 2.6, 20.0, 0.0, 0.0]))
    assert len(starts) == 1 + len(STARTING_SPINS)
    assert [tuple(p[3:5]) for p in starts[1:]] == list(STARTING_SPINS)
    assert all(np.array_equal(p[:3], starts[0][:3]) for p in starts)
    # The flight that made the observations has all its residuals zero.
    assert np.abs(residuals(model, camera, obs, truth[None], **options)).max() < 1e-9
    params, cost, fun = refine(model, camera, obs, starts[0], **options)
    fit = fit_flight(model, camera, obs, starts[0], **options)
    np.testing.assert_array_equal(params, fit.params)
    assert cost == fit.cost
    # The soft-L1 cost of its residuals, scale F_SCALE (flightfit), and the flight found.
    z = (fun / F_SCALE) ** 2
    assert cost == pytest.approx(F_SCALE**2 * np.sum(np.sqrt(1 + z) - 1), rel=1e-9)
    assert abs(fit.impact_t_s - model.fly(truth[None, :6]).impact_t_s[0]) < 1e-3


def _noisy_observations(camera: Camera, model: FlightModel) -> tuple[np.ndarray, Observations]:
    """The ball of a known flight seen 60 times with 0.7 px of noise, one blob 30 px off,
    radii 10 % off, and the flight's parameters."""
    rng = np.random.default_rng(0)
    truth = np.array([0.3, -11.0, 2.4, 30.0, 4.0, 0.5, 0.01, -0.02, 0.1])
    t = np.sort(rng.uniform(0.02, 0.2, 60))
    blank = Observations(
        t_s=t, uv_px=np.zeros((60, 2)), radius_px=np.ones(60), sigma_px=np.ones(60)
    )
    uv, radius = predict(model, camera, truth[None], blank)
    seen = uv[0] + rng.normal(0.0, 0.7, (60, 2))
    seen[5] += 30.0
    obs = Observations(
        t_s=t,
        uv_px=seen,
        radius_px=radius[0] * np.exp(rng.normal(0.0, 0.1, 60)),
        sigma_px=np.full(60, 0.9),
    )
    return truth, obs


def test_the_compiled_flight_fit_is_the_numpy_and_scipy_one(
    shots: tuple[Camera, list[ShotRecord]], monkeypatch: pytest.MonkeyPatch
) -> None:
    camera, _ = shots
    camera = camera.perturbed(
        offset_m=[0.01, 0.0, 0.0],
        rotation_deg=[1.0, 2.0, 0.5],
        focal_scale=1.02,
        principal_offset_px=(3.0, -2.0),
    )
    camera = dataclasses.replace(camera, distortion_k=(-0.05, 0.01))
    model = FlightModel(RIG.ball, np.array(RIG.launcher.position_m), duration_s=1.0)
    truth, obs = _noisy_observations(camera, model)
    assert flightkernels.observe is not None
    assert flightkernels.solve is not None
    # Centres and radii: rows launched at different times, observations before some launches.
    rows = truth + np.random.default_rng(1).normal(0.0, 1.0, (10, 9)) * np.array(
        [0.5, 1.0, 0.5, 10.0, 5.0, 2.0, 0.01, 0.01, 0.1]
    )
    early = dataclasses.replace(obs, t_s=np.sort(np.r_[obs.t_s[:-3], [-0.01, 0.0, 0.3]]))
    uv, radius = predict(model, camera, rows, early)
    until_s = float(early.t_s.max() - rows[:, 5].min() * 1e-3) + STEP_S
    uv_np, radius_np = _predict_py(model, camera, rows, early.t_s, until_s)
    np.testing.assert_allclose(uv, uv_np, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(radius, radius_np, rtol=1e-12)
    # The least squares: the same steps as scipy's, from a start off the flight.
    options = {"launch_sigma_ms": 1.0, "radius_rel_sigma": 0.15}
    start = np.array([0.25, -10.5, 2.6, 20.0, 0.0, 0.0])
    for nfev in (2, 5, 60):
        params, cost, fun = refine(model, camera, obs, start, max_nfev=nfev, **options)
        with monkeypatch.context() as scipy_only:
            scipy_only.setattr(flightkernels, "solve", None)
            want = refine(model, camera, obs, start, max_nfev=nfev, **options)
        np.testing.assert_allclose(params, want[0], rtol=0.0, atol=1e-7)
        assert cost == pytest.approx(want[1], rel=1e-9)
        np.testing.assert_allclose(fun, want[2], rtol=0.0, atol=1e-7)
    # Converged, the centres lie within their noise (0.7 px over a 0.9 px sigma) and the
    # blob 30 px off stays off: the soft-L1 loss does not let it drag the flight.
    centre = fun[: 2 * obs.t_s.size].reshape(-1, 2)
    assert np.median(np.abs(np.delete(centre, 5, axis=0))) < 1.0
    assert np.hypot(*centre[5]) > 25.0


def _blobs_of(events: np.ndarray) -> Blobs:
    """The blobs of hand-made events in 1 ms windows of 1.000-1.002 s, 640 x 480."""
    return detect_blobs(
        events,
        width_px=640,
        height_px=480,
        t0_us=1_000_000,
        t1_us=1_002_000,
        window_us=1000,
        min_events=5,
    )


def test_blob_centre_of_a_hand_made_ring() -> None:
    # A ring of ON events (top) and OFF events (bottom) around (200, 150), radius 8 px.
    angles = np.linspace(0.0, 2 * np.pi, 200, endpoint=False)
    x = np.round(200 + 8 * np.cos(angles)).astype(np.int64)
    y = np.round(150 + 8 * np.sin(angles)).astype(np.int64)
    t = np.full(angles.size, 1_000_500)
    events = sort_events(make_events(t, x, y, (y < 150).astype(np.int64)))
    blobs = _blobs_of(events)
    assert len(blobs) == 1
    assert np.abs(blobs.uv_px[0] - [200.0, 150.0]).max() < 0.6
    assert abs(blobs.radius_px[0] - 8.0) < 1.5
    assert abs(blobs.t_s[0] - 0.0005) < 1e-9


def test_a_pixels_burst_is_no_blob() -> None:
    # Noise pixels that each fire a burst of 6 events in one window (a sensor that fires
    # several events per change), each alone in its cell, beside the ring of the test above:
    # only the ring is a blob, and its centre still counts every event.
    rng = np.random.default_rng(0)
    noise_x = np.array([40, 120, 300, 500])
    noise_y = np.array([40, 400, 60, 300])
    burst_x, burst_y = np.repeat(noise_x, 6), np.repeat(noise_y, 6)
    burst_t = 1_000_000 + rng.integers(0, 1000, burst_x.size)
    angles = np.linspace(0.0, 2 * np.pi, 200, endpoint=False)
    ring_x = np.round(200 + 8 * np.cos(angles)).astype(np.int64)
    ring_y = np.round(150 + 8 * np.sin(angles)).astype(np.int64)
    # The ring's top fires three times per pixel: a count-weighted centre sits above the
    # circle's, which all events still give.
    top = ring_y < 150
    ring_x = np.concatenate([ring_x, ring_x[top], ring_x[top]])
    ring_y = np.concatenate([ring_y, ring_y[top], ring_y[top]])
    events = sort_events(
        make_events(
            np.concatenate([burst_t, np.full(ring_x.size, 1_000_500)]),
            np.concatenate([burst_x, ring_x]),
            np.concatenate([burst_y, ring_y]),
            np.ones(burst_x.size + ring_x.size, dtype=np.int64),
        )
    )
    blobs = _blobs_of(events)
    assert len(blobs) == 1
    assert np.abs(blobs.uv_px[0] - [200.0, 150.0]).max() < 0.6
    assert blobs.events[0] == ring_x.size


def test_track_through_exact_rays() -> None:
    camera = Camera.from_settings(RIG.camera, rig_seed=0)
    p0 = np.array(RIG.launcher.position_m)
    t = np.linspace(0.01, 0.2, 30)
    v, a = np.array([0.5, -12.0, 1.0]), np.array([0.3, 0.0, -4.0])
    positions = p0 + t[:, None] * v + 0.5 * (t * t)[:, None] * a
    uv, _ = camera.project(positions)
    track = solve_track(camera, t, uv, p0_m=p0, drag_per_m=0.0)
    assert track is not None
    np.testing.assert_allclose(track.v_mps, v, atol=1e-6)
    np.testing.assert_allclose(track.a_mps2, a, atol=1e-5)


def test_a_shot_is_labelled_near_its_truth(shots: tuple[Camera, list[ShotRecord]]) -> None:
    camera, records = shots
    record = records[0]
    assert record.truth is not None
    label = label_shot(record, rig=RIG, camera=camera)
    error_mm = 1e3 * np.hypot(*(label.fit.impact_m - record.truth.impact_m)[[0, 2]])
    t_us = label.t_launch_us + label.fit.impact_t_s * 1e6
    # The labeller's accuracy on such shots (docs/results.md, "Auto-labels"): tens of mm,
    # within two of the sigmas it reports.
    quality = label.quality()
    miss_mm = 1e3 * (label.fit.impact_m - record.truth.impact_m)
    assert error_mm < 100.0
    assert abs(miss_mm[0]) < 2 * quality["sigma_impact_x_mm"]
    assert abs(miss_mm[2]) < 2 * quality["sigma_impact_z_mm"]
    assert abs(t_us - record.truth.impact_t_us) < min(12_000, 2e3 * quality["sigma_impact_t_ms"])
    assert label.coverage > 0.8
    assert label.fit.rms_px < 3.0
    out = labelled_record(record, label)
    x_m, ttc_s = labels_at(out, [out.trigger_us + 50_000])
    true_x = np.interp(out.trigger_us + 50_000, record.truth.t_us, record.truth.pos_m[:, 0])
    assert abs(x_m[0] - true_x) < 0.04
    assert abs(ttc_s[0] - (record.truth.impact_t_us - out.trigger_us - 50_000) * 1e-6) < 0.012
    assert out.autolabel is not None
    assert "rms_px" in out.autolabel


def test_labels_round_trip_through_a_shot_file(
    tmp_path: Path, shots: tuple[Camera, list[ShotRecord]]
) -> None:
    camera, records = shots
    out = labelled_record(records[0], label_shot(records[0], rig=RIG, camera=camera))
    back = read_shot(write_shot(tmp_path, out))
    assert back.autolabel == out.autolabel
    assert back.autolabel_pos_m is not None
    assert out.autolabel_pos_m is not None
    np.testing.assert_array_equal(back.autolabel_pos_m, out.autolabel_pos_m)
    assert back.impact_t_us == out.impact_t_us


def _refusal(record: ShotRecord, camera: Camera) -> str:
    with pytest.raises(AutolabelError) as caught:
        label_shot(record, rig=RIG, camera=camera)
    return str(caught.value)


def test_a_ball_lost_half_way_is_refused(shots: tuple[Camera, list[ShotRecord]]) -> None:
    camera, records = shots
    record = records[0]
    assert record.truth is not None
    cut = record.t_launch_us + (record.truth.impact_t_us - record.t_launch_us) * 4 // 10
    lost = dataclasses.replace(record, events=record.events[record.events["t_us"] < cut])
    assert _refusal(lost, camera).startswith("ball lost")


def test_an_occluded_ball_is_refused(shots: tuple[Camera, list[ShotRecord]]) -> None:
    camera, records = shots
    record = records[0]
    t = record.events["t_us"] - record.t_launch_us
    hidden = dataclasses.replace(record, events=record.events[(t < 60_000) | (t > 130_000)])
    assert _refusal(hidden, camera).startswith("occlusion")


def test_two_balls_are_refused(shots: tuple[Camera, list[ShotRecord]]) -> None:
    camera, records = shots
    first, second = records
    shifted = second.events.copy()
    shifted["t_us"] += first.t_launch_us - second.t_launch_us
    both = dataclasses.replace(first, events=sort_events(np.concatenate([first.events, shifted])))
    assert _refusal(both, camera).startswith("two balls")


def test_noise_only_is_refused(shots: tuple[Camera, list[ShotRecord]]) -> None:
    camera, records = shots
    record = records[0]
    rng = np.random.default_rng(1)
    n = 3000
    noise = sort_events(
        make_events(
            rng.integers(record.t_launch_us, record.t_launch_us + 400_000, n),
            rng.integers(0, 640, n),
            rng.integers(0, 480, n),
            rng.integers(0, 2, n),
        )
    )
    assert _refusal(dataclasses.replace(record, events=noise), camera).startswith("ball not found")


def test_cli_labels_a_dataset_and_reports(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = tmp_path / "shots"
    generate_dataset(source, rig=RIG, shots=2, seed=3, progress=False)
    out = tmp_path / "labelled"
    assert main(["dataset", "autolabel", str(source), str(out)]) == 0
    printed = capsys.readouterr().out
    assert "labelled 2 of 2 shots" in printed
    assert "against the truth, 2 shots" in printed
    labelled = open_dataset(out)
    assert len(labelled) == 2
    assert labelled.manifest["created_by"] == "evcatcher dataset autolabel"
    report = json.loads((out / "autolabel.json").read_text())
    assert [e["status"] for e in report["shots"]] == ["labelled", "labelled"]
    assert all(abs(e["error"]["impact_t_ms"]) < 12.0 for e in report["shots"])


def test_a_faint_ball_is_refused(shots: tuple[Camera, list[ShotRecord]]) -> None:
    camera, records = shots
    record = records[0]
    # The ball's events in one 2 ms window of three: no gap long enough to be an occlusion.
    window = (record.events["t_us"] - record.t_launch_us) // 2000
    faint = dataclasses.replace(record, events=record.events[window % 3 == 0])
    reason = _refusal(faint, camera)
    assert reason.startswith("ball faint: seen in"), reason


def test_a_label_the_recorded_verdict_contradicts_is_refused(
    shots: tuple[Camera, list[ShotRecord]],
) -> None:
    camera, records = shots
    record = records[0]
    assert record.truth is not None
    t_us = record.trigger_us + np.arange(0, 800_000, 10_000, dtype=np.int64)

    def recorded(carriage_x_m: float, verdict: Verdict) -> ShotRecord:
        return dataclasses.replace(
            record, rail_t_us=t_us, rail_x_m=np.full(t_us.shape, carriage_x_m), verdict=verdict
        )

    # The carriage under the ball and the shot caught: the verdict agrees with the label.
    x_m = float(record.truth.impact_m[0])
    label = label_shot(recorded(x_m, "caught"), rig=RIG, camera=camera)
    assert label.fit.rms_px < 3.0
    # The same label, recorded as missed by that carriage, or caught by one 300 mm away.
    assert _refusal(recorded(x_m, "missed"), camera).startswith("contradicts the verdict")
    reason = _refusal(recorded(x_m + 0.3, "caught"), camera)
    assert reason.startswith("contradicts the verdict: the shot was caught"), reason
    assert "of the ball" in reason
