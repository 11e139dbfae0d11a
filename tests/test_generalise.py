"""The generalisation gap of `evcatcher eval --compare` (evcatcher/generalise.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evcatcher.cli import main as cli_main
from evcatcher.evaluate import Predictions
from evcatcher.generalise import (
    bias_summary,
    gap_figures,
    gap_rows,
    parse_compare,
    ttc_bias_ms,
)
from shared.config import load_config
from shared.errors import EvcatcherError
from shared.sampleset import save_sampleset
from tests.test_eval import _line_shots


def _no_move(_: float) -> float:
    return 0.0


def test_ttc_bias_reads_the_signed_error_of_the_late_inputs_only() -> None:
    samples = _line_shots()
    ttc = samples.ttc_s.copy()
    late = (samples.t_s >= 0.1) & (samples.t_s <= 0.16)
    ttc[late] -= 0.05  # expects the ball 50 ms early at 100-160 ms
    ttc[~late] += 0.3  # other inputs do not count
    predictions = Predictions(samples.x_m.copy(), np.full(len(samples), 0.001), ttc)
    assert ttc_bias_ms(samples, predictions) == pytest.approx(-50.0)


def test_the_bias_summary_spans_every_set_and_counts_those_within_the_bound() -> None:
    line = bias_summary("m", [3.2, -27.0, 19.2, -15.0, float("nan")])
    assert line == "- m: -27.0 .. +19.2 ms (spread 46.2 ms), 2 of 4 sets within +-15 ms"
    assert bias_summary("m", [float("nan")]) == "- m: no set has inputs at 100-160 ms"


def test_the_gap_is_the_other_sets_figure_over_the_own() -> None:
    base = load_config()
    samples = _line_shots()
    exact = Predictions(samples.x_m.copy(), np.full(len(samples), 0.001), samples.ttc_s.copy())
    off = Predictions(samples.x_m + 0.004, np.full(len(samples), 0.001), samples.ttc_s + 0.02)
    own = gap_figures(
        base,
        samples,
        Predictions(samples.x_m + 0.002, np.full(len(samples), 0.0015), exact.ttc_s + 0.01),
        move_s=_no_move,
    )
    other = gap_figures(base, samples, off, move_s=_no_move)
    assert own.ball_mm == pytest.approx(2.0)
    assert other.ball_mm == pytest.approx(4.0)
    assert other.ttc_bias_ms == pytest.approx(20.0)
    rows = gap_rows("m", own, other, label="emulator")
    ball = next(row for row in rows if "ball x" in row)
    assert ball == "| m | ball x per input <= 160 ms (mm) | 2.0 | 4.0 | 2.00x |"
    bias = next(row for row in rows if "TTC bias" in row)
    assert bias.endswith("| +10.0 | +20.0 | 2.00x |")
    assert any(row.startswith("| m | hardware: shots committed") and "3/3" in row for row in rows)
    # Sigma coverage on each set: 1.5 mm sigmas hold the own set's 2 mm errors within 2 sigma
    # but not within 1; 1 mm ones the other set's 4 mm errors within neither. No TTC sigma: `-`.
    x_cover = next(row for row in rows if "sigma coverage: x" in row)
    assert x_cover.endswith("| 0.0 % / 100.0 % | 0.0 % / 0.0 % | - |")
    ttc_cover = next(row for row in rows if "sigma coverage: TTC" in row)
    assert ttc_cover.endswith("| - / - | - / - | - |")


def test_eval_compare_prints_both_sets_side_by_side(
    tmp_path: Path, tiny_onnx: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    samples = tmp_path / "own.npz"
    save_sampleset(samples, _line_shots())
    out = tmp_path / "report.md"
    argv = ["eval", "--model", str(tiny_onnx), "--samples", str(samples), "--out", str(out)]
    # The tiny model's sigmas are wide: let its estimates commit.
    argv += ["--set", "estimate.max_x_std_m=1000"]
    assert cli_main([*argv, "--compare", f"same={samples}"]) == 0
    report = out.read_text()
    assert "## Generalisation" in report
    gaps = [row for row in report.splitlines() if ", same |" in row and row.endswith("x |")]
    # The own set compared with itself: every figure the same, every gap 1.
    assert len(gaps) >= 5
    assert all(row.endswith("| 1.00x |") for row in gaps)
    # The own set and the one compared: the same bias twice.
    lines = report.splitlines()
    heading = lines.index(
        "TTC bias at 100-160 ms after the trigger over the own set and every compared one:"
    )
    summary = lines[heading + 2]
    assert "(spread 0.0 ms)" in summary
    assert summary.endswith("of 2 sets within +-15 ms")
    capsys.readouterr()
    assert cli_main([*argv, "--compare", str(samples)]) == 2
    assert "--compare must be NAME=SAMPLES.npz" in capsys.readouterr().err


def test_parse_compare_refuses_a_missing_name_or_file() -> None:
    assert parse_compare("emu=a/b.npz") == ("emu", Path("a/b.npz"))
    for bad in ("a/b.npz", "=a.npz", "emu="):
        with pytest.raises(EvcatcherError, match=r"NAME=SAMPLES\.npz"):
            parse_compare(bad)
