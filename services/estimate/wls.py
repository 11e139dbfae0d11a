"""Weighted least-squares impact estimation from per-BEHI network predictions.

Each prediction i gives the ball's x at time t_i (m), the network's sigma_i for it (m) and
its time to collision ttc_i (s). The ball's x is taken as a line, x = b0 + b1 t (the paper:
ballistic flight with gravity along z, so x moves at a constant rate). The line is fitted
by weighted least squares with S = diag(1 / sigma_i^2),

    beta = (T' S T)^-1 T' S X,      T = [1 t_i],

(the paper prints X and T swapped; docs/paper.md, contradiction 2). The impact time is
t_bar = mean(t_i + ttc_i) and the impact point x_impact = b0 + b1 t_bar.

Ours, `impact_window = K` (`estimate.impact_window`): t_bar is the mean over the latest K
predictions only. The network's TTC gets better as the ball comes closer (the shipped
model: 70 ms of impact-time error per frame in the first 50 ms, 20-30 ms past 200 ms), so
the paper's mean over every prediction since the trigger keeps the early, poor ones; the
line itself is still fitted to every prediction.

Ours, `ttc_weighted` (`estimate.ttc_weights = "sigma"`, the default): t_bar is the mean
weighted by u_i = 1 / sigma_ttc_i^2, the network's own TTC sigma, so the early, unsure
predictions count for what they say they are worth (equal u: the paper's mean).

Uncertainty, the number the confidence trigger commits on:

- The line's covariance is the sandwich (T'WT)^-1 T'W Sigma W T (T'WT)^-1 with the fit's
  weights W and the claimed variances Sigma = diag(sigma_i^2). For the weighted fit
  (W = Sigma^-1) it is the textbook (T'ST)^-1; for the unweighted ablation (W = I) it is the
  honest covariance of an equal-weight fit of points that are as noisy as the network says.
- With N > 2 it is scaled by max(1, chi2_nu), chi2_nu = sum(r_i^2 / sigma_i^2) / (N - 2):
  points that scatter more than their sigmas claim widen the error (the network's sigmas
  are learned and may be too small); points that scatter less never narrow it below what
  the sigmas claim. That floor is deliberate: two points, or a lucky run of points on a
  line, must not claim a near-zero error and make the confidence trigger commit early.
- The impact time's std is std(t_i + ttc_i) / sqrt(M) over the M predictions it averages
  (sample std, M - 1 degrees of freedom; none with M = 1; with weights u the weighted std
  over the effective count M = (sum u)^2 / sum u^2), the std of a mean of independent
  errors, but never below the u-weighted mean of the predictions' own TTC sigmas: a shot's
  TTC errors are one error more than many (the network cannot tell a fast ball from a slow
  one, frame after frame), which a mean over frames keeps whole, and a calibrated sigma says
  how large it is. A model without a TTC sigma has the spread's std alone. It reaches x
  through the slope: x_std^2 = var(line at t_bar) + b1^2 t_std^2.
  The x and TTC errors are taken as independent.

Numerics: every estimate is solved from running moment sums (the same code path for the
batch and the online form, so the two agree to rounding), with t, x and t + ttc measured
from the first accepted prediction so that rig-clock times (large t) keep their precision.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from shared.config import BallSettings, LauncherSettings
from shared.errors import EvcatcherError

# Below this relative spread of the times, T'WT is singular to working precision.
_SINGULAR_RTOL = 1e-12


class EstimateError(EvcatcherError):
    """The predictions cannot give an impact estimate (too few, non-finite, degenerate)."""


@dataclass(frozen=True, slots=True)
class ImpactEstimate:
    """Where and when the ball meets the rail plane, and how sure the estimate is.

    Times are in the caller's time frame (the frame of the `t_s` passed in).
    `reduced_chi2` is None when N = 2 (no degrees of freedom left to judge the scatter).
    `t_scatter_std_s` and `x_scatter_std_m` are the impact time's and x's std from the
    predictions' scatter alone (without the TTC sigmas' floor): how far the predictions
    disagree with each other, which is what the policy's "too uncertain" rule reads;
    `t_std_s` and `x_std_m` are how far the impact may be.
    `b2_mps2` is the "curve" motion model's curvature at t = 0, x ~ b0 + b1 t + b2 t^2 there
    (services/estimate/curve.py; b0_m, b1_mps are then the curve's value and slope at
    t = 0), 0 for a line.
    """

    x_impact_m: float
    t_impact_s: float
    b0_m: float
    b1_mps: float
    x_std_m: float
    t_std_s: float
    line_std_m: float
    reduced_chi2: float | None
    n: int
    weighted: bool
    t_scatter_std_s: float
    x_scatter_std_m: float
    b2_mps2: float = 0.0

    @property
    def beta(self) -> tuple[float, float]:
        """(b0_m, b1_mps): the line x = b0 + b1 t."""
        return (self.b0_m, self.b1_mps)


# The smallest TTC sigma a weight is taken from (s): a model's sigma floor, not a vote of 1e6.
MIN_TTC_SIGMA_S = 0.001


@dataclass(frozen=True, slots=True)
class TrackFix:
    """The sensor's track of the shot (shared/messages.py Track) in the estimator's times:
    the fit saw the events before as_of_s; its impact time and x, with their stds."""

    as_of_s: float
    t_impact_s: float
    t_std_s: float
    x_impact_m: float
    x_std_m: float


def fuse(a: float, a_std: float, b: float, b_std: float) -> tuple[float, float]:
    """Two estimates fused by their stds (inverse-variance weights, stds floored at 0.1 mm or
    0.1 ms): the value and its std."""
    wa, wb = 1 / max(a_std, 1e-4) ** 2, 1 / max(b_std, 1e-4) ** 2
    return (a * wa + b * wb) / (wa + wb), (wa + wb) ** -0.5


class _Moments:
    """Running sums sum(u), sum(u t), sum(u t^2), sum(u x), sum(u t x), sum(u x^2)."""

    __slots__ = ("s0", "st", "stt", "stx", "sx", "sxx")

    def __init__(self) -> None:
        self.s0 = self.st = self.stt = self.sx = self.stx = self.sxx = 0.0

    def add(self, u: float, t: float, x: float) -> None:
        ut = u * t
        self.s0 += u
        self.st += ut
        self.stt += ut * t
        self.sx += u * x
        self.stx += ut * x
        self.sxx += u * x * x

    @classmethod
    def of(
        cls, u: npt.NDArray[np.float64], t: npt.NDArray[np.float64], x: npt.NDArray[np.float64]
    ) -> _Moments:
        """Moments of arrays u, t, x (each shape (N,), float64)."""
        m = cls()
        ut = u * t
        m.s0 = float(np.sum(u))
        m.st = float(np.sum(ut))
        m.stt = float(np.sum(ut * t))
        m.sx = float(np.sum(u * x))
        m.stx = float(np.sum(ut * x))
        m.sxx = float(np.sum(u * x * x))
        return m


def _spans_time(fit: _Moments) -> bool:
    """Whether the weighted times spread enough for T'WT to be invertible."""
    det = fit.s0 * fit.stt - fit.st * fit.st
    return det > _SINGULAR_RTOL * fit.s0 * fit.stt


def _solve(
    *,
    n: int,
    t0_s: float,
    x0_m: float,
    tau0_s: float,
    fit: _Moments,
    chi: _Moments,
    spread: _Moments | None,
    s_tau_s: float,
    s_tau2_s2: float,
    s_u: float,
    s_uu: float,
    s_u_sigma_s: float,
    weighted: bool,
) -> ImpactEstimate:
    """The estimate from moment sums of t - t0_s and x - x0_m.

    `fit` holds the fit weights w, `chi` the weights 1/sigma^2 of the chi-square, `spread`
    the weights w^2 sigma^2 of the sandwich (None when weighted: it equals `fit`).
    `s_tau_s`, `s_tau2_s2` are sum(u d) and sum(u d^2) of d = t + ttc - t0_s - tau0_s over the
    predictions the impact time averages, where tau0_s is the first prediction's ttc (an
    exact t + ttc then has an exact zero spread), with each prediction's weight u in the
    impact time: s_u = sum(u), s_uu = sum(u^2) (every u 1: the count of them, both), and
    s_u_sigma_s = sum(u sigma_ttc) over the predictions that carry a TTC sigma (0: none do).
    """
    if n < 2:
        raise EstimateError(f"an impact estimate needs at least 2 predictions, got {n}")
    if not _spans_time(fit):
        raise EstimateError(
            f"all {n} predictions have the same time; the ball's velocity cannot be fitted"
        )
    det = fit.s0 * fit.stt - fit.st * fit.st
    b1 = (fit.s0 * fit.stx - fit.st * fit.sx) / det
    a0 = (fit.stt * fit.sx - fit.st * fit.stx) / det
    # (T'WT)^-1 = [[p00, p01], [p01, p11]].
    p00, p01, p11 = fit.stt / det, -fit.st / det, fit.s0 / det
    if spread is None:
        c00, c01, c11 = p00, p01, p11
    else:
        m00, m01, m11 = spread.s0, spread.st, spread.stt
        c00 = p00 * (p00 * m00 + p01 * m01) + p01 * (p00 * m01 + p01 * m11)
        c01 = p00 * (p01 * m00 + p11 * m01) + p01 * (p01 * m01 + p11 * m11)
        c11 = p01 * (p01 * m00 + p11 * m01) + p11 * (p01 * m01 + p11 * m11)

    reduced_chi2: float | None = None
    scale = 1.0
    if n > 2:
        chi2 = (
            chi.sxx
            - 2.0 * a0 * chi.sx
            - 2.0 * b1 * chi.stx
            + a0 * a0 * chi.s0
            + 2.0 * a0 * b1 * chi.st
            + b1 * b1 * chi.stt
        )
        # Cancellation can leave a perfect fit a hair below zero.
        reduced_chi2 = max(chi2, 0.0) / (n - 2)
        scale = max(1.0, reduced_chi2)

    # The weighted mean of d and its std: the weighted spread over the effective count
    # n_eff = s_u^2 / s_uu (the count with equal weights, where this is the sample std).
    n_eff = s_u * s_u / s_uu
    d_mean_s = s_tau_s / s_u
    spread_s2 = max(s_tau2_s2 / s_u - d_mean_s * d_mean_s, 0.0)
    tau_var_s2 = spread_s2 * n_eff / (n_eff - 1) if n_eff > 1 + 1e-9 else 0.0
    tau_mean_s = tau0_s + d_mean_s
    # The spread's std of the mean holds for independent errors; a shot's TTC errors are one
    # error, frame after frame, whose size the network's sigmas give: their weighted mean.
    scatter_t_std_s = math.sqrt(tau_var_s2 / n_eff)
    t_std_s = max(scatter_t_std_s, s_u_sigma_s / s_u)
    line_var_m2 = scale * (c00 + 2.0 * c01 * tau_mean_s + c11 * tau_mean_s * tau_mean_s)
    line_std_m = math.sqrt(max(line_var_m2, 0.0))
    x_std_m = math.hypot(line_std_m, b1 * t_std_s)
    return ImpactEstimate(
        x_impact_m=x0_m + a0 + b1 * tau_mean_s,
        t_impact_s=t0_s + tau_mean_s,
        b0_m=x0_m + a0 - b1 * t0_s,
        b1_mps=b1,
        x_std_m=x_std_m,
        t_std_s=t_std_s,
        line_std_m=line_std_m,
        reduced_chi2=reduced_chi2,
        n=n,
        weighted=weighted,
        t_scatter_std_s=scatter_t_std_s,
        x_scatter_std_m=math.hypot(line_std_m, b1 * scatter_t_std_s),
    )


def _as_vector(name: str, values: npt.ArrayLike) -> npt.NDArray[np.float64]:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1:
        raise EstimateError(f"{name} must be one-dimensional, got shape {array.shape}")
    bad = ~np.isfinite(array)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise EstimateError(f"{name}[{i}] is {array[i]}; every prediction must be finite")
    return array


def estimate_impact(
    t_s: npt.ArrayLike,
    x_m: npt.ArrayLike,
    sigma_m: npt.ArrayLike,
    ttc_s: npt.ArrayLike,
    *,
    weighted: bool = True,
    impact_window: int = 0,
    ttc_weight: npt.ArrayLike | None = None,
    ttc_sigma: npt.ArrayLike | None = None,
) -> ImpactEstimate:
    """Fit the line to N predictions and extrapolate it to the mean predicted impact time.

    t_s, x_m, sigma_m, ttc_s: shape (N,), float (converted to float64), N >= 2: each
    prediction's time, ball x, its sigma (> 0) and time to collision. `weighted=False` is the
    ablation with equal weights (sigma then only feeds the uncertainty). `impact_window`
    K > 0 averages the impact time over the last K predictions only (0: all, the paper).
    `ttc_weight` (N,) > 0 weighs each prediction's t + ttc in that mean (None: equally).
    `ttc_sigma` (N,) >= 0, each TTC's sigma (0: none given; None: none has one), floors the
    impact time's std at their weighted mean.
    Raises EstimateError on N < 2, mismatched shapes, non-finite values, sigma <= 0, or
    times that are all equal.
    """
    t = _as_vector("t_s", t_s)
    x = _as_vector("x_m", x_m)
    sigma = _as_vector("sigma_m", sigma_m)
    ttc = _as_vector("ttc_s", ttc_s)
    n = t.shape[0]
    if not x.shape[0] == sigma.shape[0] == ttc.shape[0] == n:
        raise EstimateError(
            f"t_s, x_m, sigma_m and ttc_s must have one length, got "
            f"{n}, {x.shape[0]}, {sigma.shape[0]}, {ttc.shape[0]}"
        )
    if n < 2:
        raise EstimateError(f"an impact estimate needs at least 2 predictions, got {n}")
    with np.errstate(over="ignore", divide="ignore"):
        inv_var = 1.0 / (sigma * sigma)
    bad = ~((sigma > 0) & np.isfinite(inv_var) & (inv_var > 0))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise EstimateError(
            f"sigma_m[{i}] is {sigma[i]}; every sigma must be positive with a finite 1/sigma^2"
        )
    t0_s, x0_m, tau0_s = float(t[0]), float(x[0]), float(ttc[0])
    dt = t - t0_s
    dx = x - x0_m
    first = -impact_window if impact_window > 0 else 0
    tau = (dt + (ttc - tau0_s))[first:]
    u = np.ones(n) if ttc_weight is None else _as_vector("ttc_weight", ttc_weight)
    if u.shape[0] != n or not (u > 0).all():
        raise EstimateError(f"ttc_weight must hold {n} positive weights, got {u.tolist()}")
    u = u[first:]
    sig = np.zeros(n) if ttc_sigma is None else _as_vector("ttc_sigma", ttc_sigma)
    if sig.shape[0] != n or not (sig >= 0).all():
        raise EstimateError(f"ttc_sigma must hold {n} sigmas >= 0, got {sig.tolist()}")
    sig = sig[first:]
    chi = _Moments.of(inv_var, dt, dx)
    if weighted:
        fit, spread = chi, None
    else:
        fit, spread = _Moments.of(np.ones(n), dt, dx), _Moments.of(sigma * sigma, dt, dx)
    return _solve(
        n=n,
        t0_s=t0_s,
        x0_m=x0_m,
        tau0_s=tau0_s,
        fit=fit,
        chi=chi,
        spread=spread,
        s_tau_s=float(np.sum(u * tau)),
        s_tau2_s2=float(np.sum(u * tau * tau)),
        s_u=float(np.sum(u)),
        s_uu=float(np.sum(u * u)),
        s_u_sigma_s=float(np.sum(u * sig)),
        weighted=weighted,
    )


def ttc_sigma(sigma_ttc_s: float | None) -> float:
    """A prediction's TTC sigma as the impact time's std takes it: at least MIN_TTC_SIGMA_S,
    0 where the model gives none (or none finite)."""
    if sigma_ttc_s is None or not (math.isfinite(sigma_ttc_s) and sigma_ttc_s > 0):
        return 0.0
    return max(sigma_ttc_s, MIN_TTC_SIGMA_S)


class OnlineImpactEstimator:
    """The same estimate as `estimate_impact`, updated in O(1) per prediction.

    `add` keeps running sums of w, w t, w t^2, w x, w t x, w x^2 (and, for the unweighted
    ablation, of 1/sigma^2 and sigma^2 moments) and of tau = t + ttc and tau^2 (over the
    last `impact_window` predictions when it is > 0: the sums over at most K kept values);
    `estimate` solves them in O(1). A prediction that is non-finite or has sigma <= 0 is
    rejected: `add` returns False and counts it in `n_rejected`.

    `ttc_weighted` (ours, `estimate.ttc_weights = "sigma"`) weighs each prediction's t + ttc
    in the impact time by 1 / sigma_ttc^2, its TTC sigma (`ttc_weight`), as the line weighs
    x by 1 / sigma^2; otherwise every one counts the same (the paper's mean).
    """

    def __init__(
        self, *, weighted: bool = True, impact_window: int = 0, ttc_weighted: bool = False
    ) -> None:
        if impact_window < 0:
            raise EstimateError(f"impact_window is {impact_window}; it must be >= 0 (0: all)")
        self._weighted = weighted
        self._impact_window = impact_window
        self._ttc_weighted = ttc_weighted
        self.reset()

    def reset(self) -> None:
        """Forget every prediction (a new shot)."""
        self._n = 0
        self._n_rejected = 0
        self._t0_s = 0.0
        self._x0_m = 0.0
        self._tau0_s = 0.0
        self._chi = _Moments()
        self._fit = self._chi if self._weighted else _Moments()
        self._spread: _Moments | None = None if self._weighted else _Moments()
        self._s_tau_s = 0.0
        self._s_tau2_s2 = 0.0
        self._s_u = 0.0
        self._s_uu = 0.0
        self._s_u_sigma_s = 0.0
        # (tau, its weight u, its TTC sigma) of the latest impact_window predictions.
        self._recent_tau: deque[tuple[float, float, float]] = deque(
            maxlen=self._impact_window or None
        )

    @property
    def weighted(self) -> bool:
        return self._weighted

    @property
    def impact_window(self) -> int:
        return self._impact_window

    @property
    def ttc_weighted(self) -> bool:
        return self._ttc_weighted

    def ttc_weight(self, sigma_ttc_s: float | None) -> float:
        """A prediction's weight in the impact time: 1 / sigma_ttc^2 when ttc_weighted (a
        TTC without a finite sigma counts as 1 s of spread), else 1."""
        if not self._ttc_weighted:
            return 1.0
        if sigma_ttc_s is None or not (math.isfinite(sigma_ttc_s) and sigma_ttc_s > 0):
            return 1.0
        return 1.0 / max(sigma_ttc_s, MIN_TTC_SIGMA_S) ** 2

    @property
    def n(self) -> int:
        """Accepted predictions since the last reset."""
        return self._n

    @property
    def n_rejected(self) -> int:
        """Rejected predictions (non-finite, sigma <= 0) since the last reset."""
        return self._n_rejected

    @property
    def ready(self) -> bool:
        """Whether `estimate` can answer: two or more predictions at different times."""
        return self._n >= 2 and _spans_time(self._fit)

    def add(
        self, t_s: float, x_m: float, sigma_m: float, ttc_s: float, sigma_ttc_s: float | None = None
    ) -> bool:
        """Take one prediction (scalars: time, x, sigma, TTC and its sigma, None where the
        model gives none); False if it was rejected."""
        variance = sigma_m * sigma_m
        if not (
            math.isfinite(t_s)
            and math.isfinite(x_m)
            and math.isfinite(ttc_s)
            and math.isfinite(variance)
            and sigma_m > 0
            and variance > 0
            and math.isfinite(1.0 / variance)
        ):
            self._n_rejected += 1
            return False
        if self._n == 0:
            self._t0_s, self._x0_m, self._tau0_s = t_s, x_m, ttc_s
        dt = t_s - self._t0_s
        dx = x_m - self._x0_m
        self._chi.add(1.0 / variance, dt, dx)
        if self._spread is not None:
            self._fit.add(1.0, dt, dx)
            self._spread.add(variance, dt, dx)
        tau = dt + (ttc_s - self._tau0_s)
        u = self.ttc_weight(sigma_ttc_s)
        sigma_tau_s = ttc_sigma(sigma_ttc_s)
        if self._impact_window:
            self._recent_tau.append((tau, u, sigma_tau_s))
        else:
            self._s_tau_s += u * tau
            self._s_tau2_s2 += u * tau * tau
            self._s_u += u
            self._s_uu += u * u
            self._s_u_sigma_s += u * sigma_tau_s
        self._n += 1
        return True

    def estimate(self) -> ImpactEstimate:
        """The estimate from every accepted prediction; EstimateError if not `ready`."""
        if self._impact_window:
            # At most K values: summed afresh, so no running sum drifts as values leave.
            recent = self._recent_tau
            s_tau = sum(u * v for v, u, _ in recent)
            s_tau2 = sum(u * v * v for v, u, _ in recent)
            s_u, s_uu = sum(u for _, u, _ in recent), sum(u * u for _, u, _ in recent)
            s_u_sigma = sum(u * sigma for _, u, sigma in recent)
        else:
            s_tau, s_tau2 = self._s_tau_s, self._s_tau2_s2
            s_u, s_uu = self._s_u, self._s_uu
            s_u_sigma = self._s_u_sigma_s
        return _solve(
            n=self._n,
            t0_s=self._t0_s,
            x0_m=self._x0_m,
            tau0_s=self._tau0_s,
            fit=self._fit,
            chi=self._chi,
            spread=self._spread,
            s_tau_s=s_tau,
            s_tau2_s2=s_tau2,
            s_u=s_u,
            s_uu=s_uu,
            s_u_sigma_s=s_u_sigma,
            weighted=self._weighted,
        )


@dataclass(frozen=True, slots=True)
class DragWarp:
    """Quadratic drag along the flight, as a warp of the clock (ours, `motion_model = "drag"`).

    Seen from above, drag and backspin lift act in the flight's vertical plane, so the ball
    flies a straight line from the launcher and its x is linear in the distance it has flown,
    not in time: under quadratic drag the speed along the flight falls as
    v = v0 / (1 + k v0 tau), k = rho C_D A / (2 m), and the distance is ln(1 + k v0 tau) / k.
    With the impact at distance Y after T seconds, v0 = (e^(kY) - 1) / (k T), and

        w(tau) = T ln(1 + (e^(kY) - 1) tau / T) / (kY)

    is the clock on which the flight is uniform: w(T) = T, w -> tau as k -> 0. The paper's
    line fitted against w instead of t and evaluated at T is the drag-aware estimate. The
    gain is that the impact point is where the ball has flown Y, so an error in T changes only
    the warp, not where the line is read (60 test shots of the shipped model: 42.0 -> 37.5 mm).
    """

    drag_per_m: float
    distance_m: float

    @classmethod
    def of(cls, ball: BallSettings, launcher: LauncherSettings) -> DragWarp:
        """The warp of a rig's ball and launcher (its y distance to the rail plane)."""
        area_m2 = math.pi * ball.radius_m**2
        k = ball.air_density_kgpm3 * ball.drag_coefficient * area_m2 / (2 * ball.mass_kg)
        return cls(drag_per_m=k, distance_m=launcher.position_m[1])

    def flight_s(self, speed_mps: float) -> float:
        """The time T a ball launched at speed_mps takes to fly distance_m:
        (e^(kY) - 1) / (k v0), Y / v0 without drag."""
        ky = self.drag_per_m * self.distance_m
        if ky <= 0:
            return self.distance_m / speed_mps
        return math.expm1(ky) / (self.drag_per_m * speed_mps)

    def warp(self, tau_s: npt.NDArray[np.float64], impact_s: float) -> npt.NDArray[np.float64]:
        """w(tau) for times tau_s (shape (N,), s since the launch) and the impact time T."""
        ky = self.drag_per_m * self.distance_m
        if ky <= 0 or not impact_s > 0 or not math.isfinite(impact_s):
            return tau_s  # no drag, or no impact time to scale by: the paper's clock
        ratio = math.expm1(ky) * np.maximum(tau_s, 0.0) / impact_s
        warped: npt.NDArray[np.float64] = impact_s * np.log1p(ratio) / ky
        return warped

    def at(self, tau_s: float, impact_s: float) -> float:
        """`warp` of one time (s since the launch), in floats: a few hundred ns, where the
        numpy form costs microseconds a call."""
        ky = self.drag_per_m * self.distance_m
        if ky <= 0 or not impact_s > 0 or not math.isfinite(impact_s):
            return tau_s
        return impact_s * math.log1p(math.expm1(ky) * max(tau_s, 0.0) / impact_s) / ky


class RefittingEstimator:
    """`OnlineImpactEstimator`'s interface for the motion models that refit every accepted
    prediction when asked for an estimate (the drag clock, the curve): the online line keeps
    the accepted predictions' checks, counts and impact time; `_rows` keeps the predictions
    (t_s, x_m, sigma_m, ttc_s and the TTC's sigma) to refit. The warp
    keeps the order of the times, so their spread, which makes the line ready, survives it.
    """

    def __init__(self, *, weighted: bool, impact_window: int, ttc_weighted: bool = False) -> None:
        self._line = OnlineImpactEstimator(
            weighted=weighted, impact_window=impact_window, ttc_weighted=ttc_weighted
        )
        # (t_s, x_m, sigma_m, ttc_s, sigma_ttc_s or None) per accepted prediction.
        self._rows: list[tuple[float, float, float, float, float | None]] = []

    def reset(self) -> None:
        """Forget every prediction (a new shot)."""
        self._line.reset()
        self._rows.clear()

    @property
    def weighted(self) -> bool:
        return self._line.weighted

    @property
    def impact_window(self) -> int:
        return self._line.impact_window

    @property
    def n(self) -> int:
        return self._line.n

    @property
    def n_rejected(self) -> int:
        return self._line.n_rejected

    @property
    def ready(self) -> bool:
        return self._line.ready

    def add(
        self, t_s: float, x_m: float, sigma_m: float, ttc_s: float, sigma_ttc_s: float | None = None
    ) -> bool:
        """Take one prediction (as `OnlineImpactEstimator.add`); False if it was rejected."""
        if not self._line.add(t_s, x_m, sigma_m, ttc_s, sigma_ttc_s):
            return False
        self._rows.append((t_s, x_m, sigma_m, ttc_s, sigma_ttc_s))
        return True


class DragImpactEstimator(RefittingEstimator):
    """`OnlineImpactEstimator`'s interface, fitting the line on the drag-warped clock.

    The impact time T (the mean of t + ttc, weighted by `ttc_weighted`) sets the warp, and T changes with
    every prediction, so `estimate` refits the accepted predictions: it feeds them, on the
    warped clock, to an online estimator of its own (O(N) per estimate in floats, N <= a few
    dozen: about 20 us at 12, where the batch form's numpy calls cost 250). Times are
    seconds since the launch (the policy's shot origin, the trigger).
    """

    def __init__(
        self,
        warp: DragWarp,
        *,
        weighted: bool = True,
        impact_window: int = 0,
        ttc_weighted: bool = False,
    ) -> None:
        super().__init__(weighted=weighted, impact_window=impact_window, ttc_weighted=ttc_weighted)
        self._warp = warp
        self._refit = OnlineImpactEstimator(
            weighted=weighted, impact_window=impact_window, ttc_weighted=ttc_weighted
        )

    def estimate(self, track: TrackFix | None = None) -> ImpactEstimate:
        """The drag-aware estimate; EstimateError if not `ready`.

        With a track: its impact time and this estimate's fused by their stds, the line
        refitted on the clock warped to that time with every prediction's TTC moved to it,
        and the line's impact x and the track's fused by their stds (docs/perception.md).
        """
        impact_s = self._line.estimate().t_impact_s
        refit = self._refit
        refit.reset()
        for t, x, sigma, ttc, sigma_ttc in self._rows:
            warped = self._warp.at(t, impact_s)
            # ttc moved with the clock, so that mean(w + ttc') is still T.
            refit.add(warped, x, sigma, t + ttc - warped, sigma_ttc)
        own = refit.estimate()
        if track is None:
            return own
        impact_s, _ = fuse(track.t_impact_s, track.t_std_s, own.t_impact_s, own.t_std_s)
        refit.reset()
        for t, x, sigma, _, sigma_ttc in self._rows:
            warped = self._warp.at(t, impact_s)
            refit.add(warped, x, sigma, impact_s - warped, sigma_ttc)
        moved = refit.estimate()
        x_m, x_std_m = fuse(track.x_impact_m, track.x_std_m, moved.x_impact_m, moved.x_std_m)
        return dataclasses.replace(moved, x_impact_m=x_m, x_std_m=x_std_m)
