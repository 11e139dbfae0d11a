"""The evaluation: metrics on exact predictions, and the report the command writes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from evcatcher.cli import main as cli_main
from evcatcher.evaluate import Predictions, evaluate, label_predictions, run_policy
from evcatcher.report import _budget_rows, _flight_rows
from services.actuate.records import PositionRecords
from services.estimate.policy import DUE_SLACK_S, Decision, Prediction, make_policy, rail_move_time
from shared.config import TRIGGER_MODES, BehiSettings, RigConfig, load_config
from shared.sampleset import SampleSet, save_sampleset


def _line(*overrides: str) -> RigConfig:
    """The paper's line model, which reads `_line_shots` (lines in time) exactly."""
    return load_config(overrides=["estimate.motion_model='line'", *overrides])


def _line_shots(n_shots: int = 3, n: int = 30) -> SampleSet:
    t = np.tile(np.arange(1, n + 1) * 0.01, n_shots)
    shot = np.repeat(np.arange(n_shots, dtype=np.int32), n)
    slope = np.array([0.5, -0.3, 0.1])[shot]
    impact_t = np.array([0.35, 0.40, 0.45])
    return SampleSet(
        inputs=np.zeros((t.size, BehiSettings().channels, 32, 32), np.uint8),
        t_s=t,
        elapsed_s=t.copy(),
        x_m=slope * t,
        ttc_s=impact_t[shot] - t,
        shot=shot,
        impact_x_m=np.array([0.5, -0.3, 0.1]) * impact_t,
        impact_t_s=impact_t,
        speed_mps=np.full(n_shots, 10.0),
        meta={"representation": "behi"},
    )


def test_exact_predictions_give_zero_error_in_every_mode() -> None:
    samples = _line_shots()
    exact = Predictions(samples.x_m.copy(), np.full(len(samples), 0.001), samples.ttc_s.copy())
    for mode in ("hardware", "network_ttc"):
        metrics = evaluate(_line(f"estimate.mode='{mode}'"), samples, exact)
        assert metrics.impact_mm.size == 3
        np.testing.assert_allclose(metrics.impact_mm, 0.0, atol=1e-9)
        np.testing.assert_allclose(metrics.collision_ms, 0.0, atol=1e-9)
        assert metrics.ball_mm.max() == 0.0
    hardware = evaluate(_line(), samples, exact)
    np.testing.assert_allclose(hardware.commit_ms, 120.0)  # the 12th BEHI
    # Per-frame metrics count only inputs before the 160 ms deadline: 16 per shot.
    assert hardware.ball_mm.size == 3 * 16


def test_biased_ttc_moves_the_impact_by_slope_times_bias() -> None:
    samples = _line_shots()
    late = Predictions(samples.x_m.copy(), np.full(len(samples), 0.001), samples.ttc_s + 0.02)
    metrics = evaluate(_line(), samples, late)
    np.testing.assert_allclose(metrics.collision_ms, 20.0, atol=1e-6)
    np.testing.assert_allclose(metrics.impact_mm, [10.0, 6.0, 2.0], atol=1e-6)


def test_the_estimates_own_std_is_scored_against_its_error() -> None:
    samples = _line_shots()
    exact = Predictions(samples.x_m.copy(), np.full(len(samples), 0.001), samples.ttc_s.copy())
    assert evaluate(_line(), samples, exact).std_coverage() == "100% / 100%; 100% / 100%"
    # Every TTC 20 ms late, all alike: the estimate claims an exact impact time (no spread)
    # and is 20 ms off, so no shot is within any multiple of its time std, and the two
    # fastest (10 and 6 mm off in x) are outside twice their x std.
    late = Predictions(samples.x_m.copy(), np.full(len(samples), 0.001), samples.ttc_s + 0.02)
    metrics = evaluate(_line(), samples, late)
    assert (metrics.collision_z > 1e6).all()  # a std of rounding, or none
    assert metrics.std_coverage().endswith("; 0% / 0%")
    assert list(metrics.impact_z > 2) == [True, True, False]
    # TTCs scattered by 30 ms a frame, independently: the mean's std is about right.
    many = _line_shots(n_shots=3, n=30)
    hits = []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        noisy = Predictions(
            many.x_m.copy(), np.full(len(many), 0.001), many.ttc_s + rng.normal(0, 0.03, len(many))
        )
        hits.extend(evaluate(_line(), many, noisy).collision_z <= 1)
    assert 0.55 < np.mean(hits) < 0.8
    assert evaluate(_line(), samples, exact).impact_z.size == 3


def _rows(samples: SampleSet, keep: np.ndarray) -> SampleSet:
    """The inputs of `samples` where `keep`, the shots' own figures unchanged."""
    per_input = ("inputs", "t_s", "elapsed_s", "x_m", "ttc_s", "shot")
    return dataclasses.replace(
        samples, **{name: getattr(samples, name)[keep] for name in per_input}
    )


def test_a_deadline_between_two_predictions_commits_at_its_time_as_the_services_timer() -> None:
    # The rail needs 0.1 s: shot 0's deadline is 0.35 - 0.1 - 0.02 (margin) = 0.23 s, inside
    # a gap of BEHIs from 0.15 to 0.30 s. The service's timer commits at the deadline with
    # the 14 predictions before the gap; it does not wait for the next prediction.
    samples = _line_shots()
    samples = _rows(samples, ~((samples.shot == 0) & (samples.t_s > 0.145)))
    exact = Predictions(samples.x_m.copy(), np.full(len(samples), 0.001), samples.ttc_s.copy())
    config = _line("estimate.mode='deadline'")
    [first, *_] = run_policy(config, samples, exact, rail_move_s=lambda _: 0.1)
    assert first.reason == "deadline"
    assert first.n == 14
    assert first.commit_s == pytest.approx(0.23 + DUE_SLACK_S)
    assert first.x_impact_m == pytest.approx(samples.impact_x_m[0])
    # The same policy ticked by hand at that time commits the same estimate.
    policy = make_policy(config, rail_move_s=lambda _: 0.1)
    policy.on_trigger(0.0)
    for i in np.flatnonzero(samples.shot == 0)[:14]:
        assert (
            policy.on_prediction(
                Prediction(
                    t_s=float(samples.t_s[i]),
                    x_m=float(exact.x_m[i]),
                    sigma_m=0.001,
                    ttc_s=float(exact.ttc_s[i]),
                )
            )
            is None
        )
    due = policy.next_due_s()
    assert due is not None
    assert due == pytest.approx(0.23)
    by_hand = policy.on_tick(due + DUE_SLACK_S)
    assert isinstance(by_hand, Decision)
    assert by_hand.x_impact_m == pytest.approx(first.x_impact_m)


def test_a_shot_given_up_takes_no_more_predictions_as_in_the_service() -> None:
    # The network took shot 0's first 20 BEHIs for no ball: at its first short TTC (0.23 s,
    # the third prediction since) more than half of them say no ball, so the shot is held.
    # Its later predictions must not open a second shot and commit, which the service,
    # having finished the shot, would never do.
    samples = _line_shots()
    presence = np.where((samples.shot == 0) & (samples.t_s < 0.205), 0.0, 1.0)
    exact = Predictions(
        samples.x_m.copy(), np.full(len(samples), 0.001), samples.ttc_s.copy(), presence=presence
    )
    outcomes = run_policy(_line("estimate.mode='network_ttc'"), samples, exact)
    assert outcomes[0].reason.startswith("no ball seen: 20 of 23 predictions")
    assert np.isnan(outcomes[0].x_impact_m)
    assert [o.reason for o in outcomes[1:]] == ["ttc", "ttc"]
    assert evaluate(_line("estimate.mode='network_ttc'"), samples, exact).impact_mm.size == 2


def test_label_predictions_give_the_line_its_own_floor_on_a_decelerating_ball() -> None:
    # x = v t - a t^2: the paper's line through the first 12 BEHIs overshoots the impact by
    # exactly what a least-squares line through those labels extrapolates; the labels on the
    # drag clock would need the drag model, so only the line is checked here.
    samples = _line_shots()
    v = np.array([0.5, -0.3, 0.1])[samples.shot]
    samples.x_m = v * samples.t_s - 0.5 * v * samples.t_s**2
    samples.impact_x_m = np.array([0.5, -0.3, 0.1]) * (
        samples.impact_t_s - 0.5 * samples.impact_t_s**2
    )
    labels = label_predictions(samples)
    np.testing.assert_array_equal(labels.x_m, samples.x_m)
    np.testing.assert_array_equal(labels.ttc_s, samples.ttc_s)
    metrics = evaluate(_line(), samples, labels)
    expected = []
    for shot in range(3):
        index = np.flatnonzero(samples.shot == shot)[:12]
        slope, intercept = np.polyfit(samples.t_s[index], samples.x_m[index], 1)
        line_x = intercept + slope * samples.impact_t_s[shot]
        expected.append(abs(line_x - samples.impact_x_m[shot]) * 1e3)
    assert min(expected) > 1.0  # the floor is real: several mm for the fastest shot
    np.testing.assert_allclose(metrics.impact_mm, expected, rtol=1e-6)
    np.testing.assert_allclose(metrics.collision_ms, 0.0, atol=1e-9)


def test_eval_command_writes_the_report(
    tmp_path: Path, tiny_onnx: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    samples = tmp_path / "test.npz"
    save_sampleset(samples, _line_shots())
    out = tmp_path / "report.md"
    assert (
        cli_main(["eval", "--model", str(tiny_onnx), "--samples", str(samples), "--out", str(out)])
        == 0
    )
    report = out.read_text()
    for section in (
        "## Perception",
        "## Uncertainty ablation",
        "## Motion model",
        "## Where the impact error comes from",
        "## Through the flight",
        "## Trigger modes",
        "19.000 +- 14.878",
        "| confidence |",
        "| deadline |",
        "impact_window = 0",
    ):
        assert section in report
    # The labels' own row, once per set of shots: exact labels of straight-line shots.
    floor = [line for line in report.splitlines() if line.startswith("| true x and TTC (test.npz)")]
    assert len(floor) == 4  # one per trigger mode
    assert all(len(row.split("|")) == 7 for row in floor)  # line, drag, curve
    assert "| hardware | 0.0 +- 0.0" in "\n".join(floor)
    assert (tmp_path / "report-1-behi-predictions.png").stat().st_size > 10_000
    capsys.readouterr()
    assert (
        cli_main(
            [
                "eval",
                "--model",
                str(tiny_onnx),
                "--out",
                str(out),
                "--samples",
                str(samples),
                "--samples",
                str(samples),
            ]
        )
        == 2
    )


def test_error_budget_swaps_the_networks_x_and_ttc_for_the_labels() -> None:
    config = _line()
    samples = _line_shots()
    labels = label_predictions(samples)
    # A network whose TTC is exact and whose x is 30 mm off: swapping in the true TTC changes
    # nothing, swapping in the true x removes the whole error.
    off = Predictions(labels.x_m + 0.03, labels.sigma_m, labels.ttc_s)
    move_s = rail_move_time(PositionRecords(config.rail).table())
    per_mode = {
        (mode, True): evaluate(
            config.model_copy(
                update={"estimate": config.estimate.model_copy(update={"mode": mode})}
            ),
            samples,
            off,
            rail_move_s=move_s,
        )
        for mode in TRIGGER_MODES
    }
    rows = _budget_rows(config, samples, off, per_mode, name="m", move_s=move_s)
    assert len(rows) == 4  # one per trigger mode
    hardware = next(row for row in rows if row.startswith("| m | hardware |"))
    cells = [cell.strip() for cell in hardware.split("|")[3:7]]
    assert cells[0] == cells[1] == "30.0 (3)"
    assert cells[2] == cells[3] == "0.0 (3)"


def test_the_flight_table_reads_a_range_misjudged_as_an_x_scale() -> None:
    # x read 10 % wide and every TTC 20 ms late, as a model that takes the ball for further
    # away than it is would read them; the 30 BEHIs of each shot run to 0.30 s.
    samples = _line_shots()
    wide = Predictions(1.1 * samples.x_m, np.full(len(samples), 0.002), samples.ttc_s + 0.02)
    rows = _flight_rows(samples, wide, name="m")
    cells = [row.strip("|").split(" | ") for row in rows]
    assert [c[1] for c in cells] == ["0-100", "100-160", "160-220", "220-280", "280-340"]
    assert [int(c[2]) for c in cells] == [27, 18, 18, 18, 9]
    assert {c[4] for c in cells} == {"+10.0 %"}
    assert {c[6] for c in cells} == {"+20.0"}
    assert {c[7].strip() for c in cells} == {"2.0"}
    # The mean |x| error is a tenth of the mean |x| of the bin's inputs.
    late = (samples.t_s >= 0.28) & (samples.t_s < 0.34)
    assert float(cells[-1][3]) == pytest.approx(
        0.1 * np.abs(samples.x_m[late]).mean() * 1e3, abs=0.06
    )
    exact = Predictions(samples.x_m.copy(), np.full(len(samples), 0.002), samples.ttc_s.copy())
    assert {row.strip("|").split(" | ")[4] for row in _flight_rows(samples, exact, name="m")} == {
        "+0.0 %"
    }
