"""The weighted least-squares impact estimator: known answers, online == batch, calibration."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from services.estimate.wls import EstimateError, OnlineImpactEstimator, estimate_impact
from shared.errors import EvcatcherError

F64 = npt.NDArray[np.floating[Any]]

# A shot as the hardware trigger sees it: 12 BEHIs, 10 ms apart, impact 0.35 s after trigger.
T_S = 0.01 * np.arange(1, 13)
B0_M, B1_MPS, IMPACT_S = -0.12, 1.1, 0.35


def _line(t_s: F64) -> F64:
    return B0_M + B1_MPS * t_s


def _reference(t: F64, x: F64, sigma: F64, ttc: F64, *, weighted: bool) -> tuple[F64, float, float]:
    """beta, x_impact and x_std by dense linear algebra, independent of the moment sums."""
    design = np.column_stack([np.ones_like(t), t])
    w = 1.0 / sigma**2 if weighted else np.ones_like(t)
    normal = design.T @ (w[:, None] * design)
    beta = np.linalg.solve(normal, design.T @ (w * x))
    inverse = np.linalg.inv(normal)
    cov = inverse @ (design.T @ ((w**2 * sigma**2)[:, None] * design)) @ inverse
    n = t.shape[0]
    if n > 2:
        chi2_nu = float(np.sum((x - design @ beta) ** 2 / sigma**2)) / (n - 2)
        cov = cov * max(1.0, chi2_nu)
    tau = t + ttc
    t_bar = float(np.mean(tau))
    row = np.array([1.0, t_bar])
    t_var = float(np.var(tau, ddof=1)) / n
    x_std = math.sqrt(float(row @ cov @ row) + beta[1] ** 2 * t_var)
    return beta, float(row @ beta), x_std


def test_exact_line_is_recovered_exactly() -> None:
    sigma = np.linspace(0.04, 0.005, T_S.size)
    ttc = IMPACT_S - T_S
    for weighted in (True, False):
        est = estimate_impact(T_S, _line(T_S), sigma, ttc, weighted=weighted)
        assert est.beta == pytest.approx((B0_M, B1_MPS), abs=1e-12)
        assert est.t_impact_s == pytest.approx(IMPACT_S, abs=1e-12)
        assert est.x_impact_m == pytest.approx(_line(np.array(IMPACT_S)), abs=1e-12)
        assert est.t_std_s == pytest.approx(0.0, abs=1e-9)
        assert est.n == 12
        assert est.weighted is weighted
        # A perfect fit keeps the floor the sigmas set; it never claims zero error.
        assert est.reduced_chi2 == pytest.approx(0.0, abs=1e-9)
        assert est.x_std_m > 0.005
        _, _, x_std = _reference(T_S, _line(T_S), sigma, ttc, weighted=weighted)
        assert est.x_std_m == pytest.approx(x_std, rel=1e-9)


def test_weighted_fit_matches_polyfit_and_dense_reference() -> None:
    rng = np.random.default_rng(7)
    sigma = rng.uniform(0.005, 0.04, T_S.size)
    x = _line(T_S) + sigma * rng.standard_normal(T_S.size)
    ttc = IMPACT_S - T_S + 0.01 * rng.standard_normal(T_S.size)
    slope, intercept = np.polyfit(T_S, x, 1, w=1.0 / sigma)
    est = estimate_impact(T_S, x, sigma, ttc)
    assert est.beta == pytest.approx((intercept, slope), rel=1e-10)
    for weighted in (True, False):
        est = estimate_impact(T_S, x, sigma, ttc, weighted=weighted)
        beta, x_impact, x_std = _reference(T_S, x, sigma, ttc, weighted=weighted)
        assert est.beta == pytest.approx(tuple(beta), rel=1e-10)
        assert est.x_impact_m == pytest.approx(x_impact, rel=1e-10)
        assert est.x_std_m == pytest.approx(x_std, rel=1e-9)
        assert est.t_std_s == pytest.approx(np.std(T_S + ttc, ddof=1) / math.sqrt(12), rel=1e-9)


def test_two_points_claim_the_sigma_floor() -> None:
    t = np.array([0.0, 0.1])
    est = estimate_impact(t, np.array([0.0, 0.1]), np.array([0.01, 0.01]), np.array([0.3, 0.2]))
    assert est.reduced_chi2 is None
    assert est.x_impact_m == pytest.approx(0.3)
    # The line through two points with sigma 0.01 m, read at t = 0.3: var = 0.01^2 (1 + ... ).
    expected_line_var = 0.01**2 * ((0.3 - 0.05) ** 2 / 0.005 + 0.5)
    assert est.line_std_m == pytest.approx(math.sqrt(expected_line_var), rel=1e-12)


def test_outlier_with_large_sigma_is_down_weighted() -> None:
    sigma = np.full(T_S.size, 0.004)
    x = _line(T_S)
    x[2] += 0.25  # an early, wrong detection the network flags with a large sigma
    sigma[2] = 0.5
    ttc = IMPACT_S - T_S
    truth = float(_line(np.array(IMPACT_S)))
    weighted = abs(estimate_impact(T_S, x, sigma, ttc).x_impact_m - truth)
    unweighted = abs(estimate_impact(T_S, x, sigma, ttc, weighted=False).x_impact_m - truth)
    assert unweighted > 0.02
    assert weighted < 0.01 * unweighted


@pytest.mark.parametrize("weighted", [True, False])
@pytest.mark.parametrize("t_offset_s", [0.0, 12_345.678])
@pytest.mark.parametrize("window", [0, 1, 5])
def test_online_matches_batch(weighted: bool, t_offset_s: float, window: int) -> None:
    for seed in range(20):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(2, 40))
        t = t_offset_s + np.sort(rng.uniform(0.0, 0.3, n))
        sigma = rng.uniform(0.002, 0.08, n)
        x = rng.uniform(-0.3, 0.3) + rng.uniform(-2, 2) * (t - t_offset_s)
        x = x + sigma * rng.standard_normal(n)
        ttc = rng.uniform(0.0, 0.4, n)
        online = OnlineImpactEstimator(weighted=weighted, impact_window=window)
        for i in range(n):
            assert online.add(float(t[i]), float(x[i]), float(sigma[i]), float(ttc[i]))
            if i == 0:
                continue
            a = online.estimate()
            b = estimate_impact(
                t[: i + 1],
                x[: i + 1],
                sigma[: i + 1],
                ttc[: i + 1],
                weighted=weighted,
                impact_window=window,
            )
            assert a.n == b.n == i + 1
            for name in ("x_impact_m", "t_impact_s", "b1_mps", "x_std_m", "t_std_s"):
                assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-12, abs=1e-12)
        # b0 is the line at t = 0, far from the data when t is on the rig clock.
        assert a.b0_m == pytest.approx(b.b0_m, rel=1e-9)


def test_impact_window_averages_only_the_latest_impact_times() -> None:
    t = np.linspace(0.01, 0.25, 25)
    x = 0.05 + 0.6 * t
    sigma = np.full(t.shape, 0.003)
    # Early TTCs 80 ms late, the last five exact: the paper's mean keeps the early ones.
    ttc = IMPACT_S - t + np.where(np.arange(t.size) < 20, 0.080, 0.0)
    every = estimate_impact(t, x, sigma, ttc)
    latest = estimate_impact(t, x, sigma, ttc, impact_window=5)
    assert every.t_impact_s == pytest.approx(IMPACT_S + 0.064)
    assert latest.t_impact_s == pytest.approx(IMPACT_S)
    assert latest.x_impact_m == pytest.approx(0.05 + 0.6 * IMPACT_S)
    assert latest.t_std_s == pytest.approx(0.0, abs=1e-12)  # five exact impact times
    assert every.t_std_s > 0.005  # std 33 ms over 25 values
    # The line is still fitted to every prediction; a window longer than the shot is "all".
    assert latest.b1_mps == pytest.approx(every.b1_mps)
    assert estimate_impact(t, x, sigma, ttc, impact_window=100).t_impact_s == every.t_impact_s
    with pytest.raises(EstimateError, match="impact_window"):
        OnlineImpactEstimator(impact_window=-1)


def test_uncertainty_shrinks_with_points_and_grows_with_noise() -> None:
    rng = np.random.default_rng(3)
    few_t, many_t = np.linspace(0.01, 0.12, 6), np.linspace(0.01, 0.12, 24)

    def claim(t: F64, sigma_m: float, scatter: float) -> float:
        sigma = np.full(t.size, sigma_m)
        x = _line(t) + scatter * sigma_m * rng.standard_normal(t.size)
        return estimate_impact(t, x, sigma, IMPACT_S - t).x_std_m

    assert claim(many_t, 0.01, 0.0) < 0.6 * claim(few_t, 0.01, 0.0)
    assert claim(few_t, 0.03, 0.0) == pytest.approx(3 * claim(few_t, 0.01, 0.0), rel=1e-9)
    # Scatter far beyond the claimed sigma is caught by the reduced chi-square.
    assert claim(many_t, 0.01, 5.0) > 3 * claim(many_t, 0.01, 0.0)


@pytest.mark.parametrize("scatter", [1.0, 3.0])
def test_claimed_std_matches_empirical_error(scatter: float) -> None:
    """With sigmas right (1x) or 3x too small, the claim tracks the real error within 20 %."""
    errors, claims, chi2 = [], [], []
    for seed in range(1500):
        rng = np.random.default_rng(seed)
        sigma = rng.uniform(0.005, 0.04, T_S.size)
        x = _line(T_S) + scatter * sigma * rng.standard_normal(T_S.size)
        ttc = IMPACT_S - T_S + 0.01 * rng.standard_normal(T_S.size)
        est = estimate_impact(T_S, x, sigma, ttc)
        errors.append(est.x_impact_m - float(_line(np.array(IMPACT_S))))
        claims.append(est.x_std_m)
        assert est.reduced_chi2 is not None
        chi2.append(est.reduced_chi2)
    empirical = float(np.std(errors))
    claimed = float(np.sqrt(np.mean(np.square(claims))))
    assert claimed == pytest.approx(empirical, rel=0.2)
    assert float(np.mean(chi2)) == pytest.approx(scatter**2, rel=0.1)


def test_degenerate_inputs_raise() -> None:
    t, x, s, c = T_S, _line(T_S), np.full(12, 0.01), IMPACT_S - T_S
    cases = {
        "at least 2": (t[:1], x[:1], s[:1], c[:1]),
        "same time": (np.full(12, 0.05), x, s, c),
        "sigma_m[3]": (t, x, np.where(np.arange(12) == 3, 0.0, s), c),
        "sigma_m[4]": (t, x, np.where(np.arange(12) == 4, -0.01, s), c),
        "x_m[5]": (t, np.where(np.arange(12) == 5, np.nan, x), s, c),
        "ttc_s[0]": (t, x, s, np.where(np.arange(12) == 0, np.inf, c)),
        "t_s[1]": (np.where(np.arange(12) == 1, -np.inf, t), x, s, c),
        "one length": (t, x[:11], s, c),
        "one-dimensional": (t.reshape(3, 4), x, s, c),
        "finite 1/sigma^2": (t, x, np.where(np.arange(12) == 6, 1e-200, s), c),
    }
    for message, args in cases.items():
        with pytest.raises(EstimateError, match=message.replace("[", r"\[").replace("^", r"\^")):
            estimate_impact(*args)
    assert issubclass(EstimateError, EvcatcherError)


def _ready(online: OnlineImpactEstimator) -> bool:
    # A call, so that the type checker does not carry one answer over to the next.
    return online.ready


def test_online_rejects_bad_predictions_and_resets() -> None:
    online = OnlineImpactEstimator()
    assert not online.ready
    with pytest.raises(EstimateError, match="at least 2"):
        online.estimate()
    bad = [
        (math.nan, 0.0, 0.01, 0.3),
        (0.0, math.inf, 0.01, 0.3),
        (0.0, 0.0, 0.0, 0.3),
        (0.0, 0.0, -0.01, 0.3),
        (0.0, 0.0, math.nan, 0.3),
        (0.0, 0.0, 1e-200, 0.3),
        (0.0, 0.0, 0.01, -math.inf),
    ]
    for prediction in bad:
        assert online.add(*prediction) is False
    assert (online.n, online.n_rejected) == (0, len(bad))
    assert online.add(0.02, 0.1, 0.01, 0.3)
    assert online.add(0.02, 0.2, 0.01, 0.3)
    assert not _ready(online)  # two predictions at one time give no velocity
    with pytest.raises(EstimateError, match="same time"):
        online.estimate()
    assert online.add(0.04, 0.3, 0.01, 0.28)
    assert _ready(online)
    assert np.isfinite(online.estimate().x_std_m)
    online.reset()
    assert (online.n, online.n_rejected, online.ready) == (0, 0, False)


def _drag_flight(
    warp: Any, *, impact_s: float, x_impact_m: float, n: int = 12
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Times and x of a ball flying straight (top view) from the launcher under quadratic
    drag: x is proportional to the distance flown, which reaches the rail at impact_s."""
    from services.estimate.wls import DragWarp

    assert isinstance(warp, DragWarp)
    k, y = warp.drag_per_m, warp.distance_m
    v0 = math.expm1(k * y) / (k * impact_s)
    t = 0.01 * np.arange(1, n + 1)
    distance = np.log1p(k * v0 * t) / k
    return t, x_impact_m * distance / y


def test_drag_warp_is_the_uniform_clock_of_the_flight() -> None:
    from services.estimate.wls import DragWarp
    from shared.config import BallSettings, LauncherSettings

    warp = DragWarp.of(BallSettings(), LauncherSettings())
    assert warp.drag_per_m == pytest.approx(0.1117, abs=1e-4)  # rho C_D pi r^2 / (2 m)
    assert warp.distance_m == 3.4
    tau = np.linspace(0.0, 0.5, 51)
    warped = warp.warp(tau, 0.35)
    assert warped[0] == 0.0
    assert warp.warp(np.array([0.35]), 0.35)[0] == pytest.approx(0.35, abs=1e-12)
    assert np.all(np.diff(warped) > 0)  # keeps the order of the times
    before = (tau > 0) & (tau < 0.35)
    assert np.all(warped[before] > tau[before])  # early on the ball is faster than its mean
    no_drag = DragWarp(drag_per_m=0.0, distance_m=3.4)
    np.testing.assert_array_equal(no_drag.warp(tau, 0.35), tau)
    np.testing.assert_array_equal(warp.warp(tau, float("nan")), tau)


def test_drag_estimator_recovers_a_drag_flight_the_line_misses() -> None:
    from services.estimate.wls import DragImpactEstimator, DragWarp
    from shared.config import BallSettings, LauncherSettings

    warp = DragWarp.of(BallSettings(), LauncherSettings())
    impact_s, x_impact_m = 0.33, 0.25
    t, x = _drag_flight(warp, impact_s=impact_s, x_impact_m=x_impact_m)
    ttc = impact_s - t
    drag = DragImpactEstimator(warp)
    line = OnlineImpactEstimator()
    for row in zip(t, x, np.full_like(t, 0.01), ttc, strict=True):
        assert drag.add(*row)
        line.add(*row)
    assert drag.n == line.n == 12
    estimate = drag.estimate()
    assert estimate.x_impact_m == pytest.approx(x_impact_m, abs=1e-9)
    assert estimate.t_impact_s == pytest.approx(impact_s, abs=1e-12)
    # The paper's line reads a decelerating ball too far out at the impact time.
    assert line.estimate().x_impact_m - x_impact_m > 0.02
    assert not drag.add(0.13, math.nan, 0.01, 0.2)
    assert drag.n_rejected == 1
    assert drag.n == 12
    drag.reset()
    assert drag.n == 0
    assert not drag.ready


def test_ttc_weights_count_each_impact_time_by_its_sigma() -> None:
    t = T_S
    x = _line(t)
    sigma = np.full(t.shape, 0.005)
    # Early TTCs 90 ms late and unsure (sigma 100 ms), the last four exact and sure (10 ms).
    sure = np.arange(t.size) >= 8
    ttc = IMPACT_S - t + np.where(sure, 0.0, 0.090)
    sigma_ttc = np.where(sure, 0.010, 0.100)
    equal = estimate_impact(t, x, sigma, ttc)
    weighted = estimate_impact(t, x, sigma, ttc, ttc_weight=1.0 / sigma_ttc**2)
    assert equal.t_impact_s == pytest.approx(IMPACT_S + 0.060)
    # 8 predictions weigh 100 each, 4 weigh 10,000: 90 ms * 800 / 40,800 late.
    assert weighted.t_impact_s == pytest.approx(IMPACT_S + 0.090 * 800 / 40_800)
    assert abs(weighted.x_impact_m - _line(IMPACT_S)) < 0.05 * abs(
        equal.x_impact_m - _line(IMPACT_S)
    )
    # The spread is the weighted one over the effective count: far below the plain mean's.
    assert 0 < weighted.t_std_s < 0.6 * equal.t_std_s
    # Equal weights of any size are the paper's mean, to the last digit.
    same = estimate_impact(t, x, sigma, ttc, ttc_weight=np.full(t.shape, 400.0))
    assert same.t_impact_s == pytest.approx(equal.t_impact_s, rel=1e-12)
    assert same.t_std_s == pytest.approx(equal.t_std_s, rel=1e-9)
    with pytest.raises(EstimateError, match="ttc_weight"):
        estimate_impact(t, x, sigma, ttc, ttc_weight=np.zeros(t.shape))
    with pytest.raises(EstimateError, match="ttc_weight"):
        estimate_impact(t, x, sigma, ttc, ttc_weight=np.ones(3))


@pytest.mark.parametrize("window", [0, 5])
def test_online_ttc_weights_match_batch(window: int) -> None:
    from services.estimate.wls import DragImpactEstimator, DragWarp
    from shared.config import BallSettings, LauncherSettings

    rng = np.random.default_rng(5)
    n = 20
    t = np.sort(rng.uniform(0.0, 0.3, n))
    sigma = rng.uniform(0.002, 0.02, n)
    x = 0.1 + 0.8 * t + sigma * rng.standard_normal(n)
    ttc = 0.35 - t + rng.normal(0, 0.05, n)
    sigma_ttc = rng.uniform(0.01, 0.2, n)
    online = OnlineImpactEstimator(impact_window=window, ttc_weighted=True)
    plain = OnlineImpactEstimator(impact_window=window)
    warp = DragWarp.of(BallSettings(), LauncherSettings())
    drag = DragImpactEstimator(warp, impact_window=window, ttc_weighted=True)
    for i in range(n):
        row = (float(t[i]), float(x[i]), float(sigma[i]), float(ttc[i]), float(sigma_ttc[i]))
        assert online.add(*row)
        assert plain.add(*row)
        assert drag.add(*row)
    batch = estimate_impact(
        t, x, sigma, ttc, impact_window=window, ttc_weight=sigma_ttc**-2, ttc_sigma=sigma_ttc
    )
    a = online.estimate()
    for name in ("x_impact_m", "t_impact_s", "x_std_m", "t_std_s"):
        assert getattr(a, name) == pytest.approx(getattr(batch, name), rel=1e-9)
    # Without ttc_weighted the sigmas are ignored: the paper's mean.
    reference = estimate_impact(t, x, sigma, ttc, impact_window=window)
    assert plain.estimate().t_impact_s == pytest.approx(reference.t_impact_s, rel=1e-12)
    assert a.t_impact_s != pytest.approx(reference.t_impact_s, rel=1e-3)
    # The drag clock reads its warp from the same weighted impact time.
    assert drag.estimate().t_impact_s == pytest.approx(a.t_impact_s, rel=1e-9)
    # A TTC without a sigma counts as 1 s of spread: next to nothing against these.
    assert online.ttc_weight(None) == online.ttc_weight(math.nan) == 1.0
    assert plain.ttc_weight(0.01) == 1.0


def test_the_impact_times_std_is_what_the_ttc_sigmas_say_when_a_shot_shares_one_error() -> None:
    """The network's TTC error is one per shot (it cannot tell a fast ball from a slow one,
    frame after frame): the mean over frames keeps it whole, and its std must say so."""
    rng = np.random.default_rng(11)
    t = T_S
    x = _line(t)
    sigma = np.full(t.shape, 0.005)
    sigma_ttc = np.linspace(0.060, 0.030, t.size)  # surer as the ball nears
    within: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(400):
        shared_s = rng.normal(0.0, 0.030)  # this shot's error, the surest sigma's size
        ttc = IMPACT_S - t + shared_s + rng.normal(0.0, 0.004, t.size)
        for floored in (True, False):
            est = estimate_impact(
                t,
                x,
                sigma,
                ttc,
                ttc_weight=sigma_ttc**-2,
                ttc_sigma=sigma_ttc if floored else None,
            )
            within[floored].append(abs(est.t_impact_s - IMPACT_S) / est.t_std_s)
    honest, spread = np.array(within[True]), np.array(within[False])
    # With the sigmas: at least the 68 / 95 % of a calibrated std (they are as wide as the
    # shared error or wider); from the spread alone, a std that covers almost nothing.
    assert 0.68 <= np.mean(honest <= 1) <= 0.9
    assert np.mean(honest <= 2) >= 0.95
    assert np.mean(spread <= 1) < 0.15
    # The floor is the weighted mean of the sigmas; x's std takes it through the slope.
    ttc = IMPACT_S - t + 0.05
    est = estimate_impact(t, x, sigma, ttc, ttc_weight=sigma_ttc**-2, ttc_sigma=sigma_ttc)
    u = sigma_ttc**-2
    assert est.t_std_s == pytest.approx(float(np.sum(u * sigma_ttc) / np.sum(u)), rel=1e-12)
    assert est.x_std_m == pytest.approx(
        math.hypot(est.line_std_m, est.b1_mps * est.t_std_s), rel=1e-9
    )
    assert estimate_impact(t, x, sigma, ttc).t_std_s == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(EstimateError, match="ttc_sigma"):
        estimate_impact(t, x, sigma, ttc, ttc_sigma=-sigma_ttc)


@pytest.mark.parametrize(("weighted", "window"), [(True, 0), (False, 0), (True, 5)])
def test_drag_refit_equals_the_batch_form_on_the_warped_clock(weighted: bool, window: int) -> None:
    """The drag clock refits on an online estimator in floats; it must be the batch fit of the
    same predictions on the warped clock (their TTCs moved with it), weights, TTC sigmas and
    impact window included."""
    from services.estimate.wls import DragImpactEstimator, DragWarp
    from shared.config import BallSettings, LauncherSettings

    warp = DragWarp.of(BallSettings(), LauncherSettings())
    rng = np.random.default_rng(11)
    t, x = _drag_flight(warp, impact_s=0.33, x_impact_m=-0.18, n=20)
    sigma = rng.uniform(0.004, 0.03, t.size)
    x = x + sigma * rng.standard_normal(t.size)
    ttc = 0.33 - t + rng.normal(0, 0.03, t.size)
    sigma_ttc = rng.uniform(0.01, 0.08, t.size)
    drag = DragImpactEstimator(warp, weighted=weighted, impact_window=window, ttc_weighted=True)
    for row in zip(t, x, sigma, ttc, sigma_ttc, strict=True):
        assert drag.add(*(float(v) for v in row))
    got = drag.estimate()
    line = OnlineImpactEstimator(weighted=weighted, impact_window=window, ttc_weighted=True)
    for row in zip(t, x, sigma, ttc, sigma_ttc, strict=True):
        line.add(*(float(v) for v in row))
    warped = warp.warp(t, line.estimate().t_impact_s)
    assert [warp.at(float(v), 0.33) for v in t] == pytest.approx(warp.warp(t, 0.33), abs=1e-15)
    expected = estimate_impact(
        warped,
        x,
        sigma,
        t + ttc - warped,
        weighted=weighted,
        impact_window=window,
        ttc_weight=sigma_ttc**-2,
        ttc_sigma=sigma_ttc,
    )
    for field in ("x_impact_m", "t_impact_s", "b0_m", "b1_mps", "x_std_m", "t_std_s"):
        assert getattr(got, field) == pytest.approx(getattr(expected, field), rel=1e-9, abs=1e-12)
    assert got.n == expected.n == 20


def test_a_track_moves_the_drag_estimate_by_the_stds() -> None:
    from services.estimate.wls import DragImpactEstimator, DragWarp, TrackFix, fuse
    from shared.config import BallSettings, LauncherSettings

    warp = DragWarp.of(BallSettings(), LauncherSettings())
    impact_s, x_impact_m = 0.33, 0.25
    t, x = _drag_flight(warp, impact_s=impact_s, x_impact_m=x_impact_m)
    drag = DragImpactEstimator(warp, ttc_weighted=True)
    # The network's TTC 30 ms late on every input, each with a 40 ms sigma.
    for row in zip(
        t, x, np.full_like(t, 0.01), impact_s + 0.03 - t, np.full_like(t, 0.04), strict=True
    ):
        assert drag.add(*row)
    own = drag.estimate()
    assert own.t_impact_s == pytest.approx(impact_s + 0.03, abs=1e-9)
    # A sure track: the impact at its time, the line refitted on the clock warped to it, the
    # x almost the track's own.
    sure = TrackFix(as_of_s=0.12, t_impact_s=impact_s, t_std_s=1e-4, x_impact_m=0.26, x_std_m=1e-4)
    moved = drag.estimate(sure)
    want_s, _ = fuse(impact_s, 1e-4, own.t_impact_s, own.t_std_s)
    assert moved.t_impact_s == pytest.approx(want_s, abs=1e-9)
    assert abs(moved.t_impact_s - impact_s) < 1e-4
    assert moved.x_impact_m == pytest.approx(0.26, abs=1e-3)
    assert moved.x_std_m < own.x_std_m
    # A track as unsure as a guess changes nothing that matters.
    vague = dataclasses.replace(sure, t_std_s=10.0, x_std_m=10.0)
    assert drag.estimate(vague).t_impact_s == pytest.approx(own.t_impact_s, abs=1e-4)
    assert drag.estimate(vague).x_impact_m == pytest.approx(own.x_impact_m, abs=1e-4)
    assert fuse(1.0, 1.0, 3.0, 1.0) == pytest.approx((2.0, 0.5**0.5))
