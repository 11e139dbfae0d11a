"""A sideways-curving flight on the drag clock (ours, `motion_model = "curve"`).

A spin axis tilted from pure backspin (sidespin) gives the Magnus lift a sideways part, and
the ball curves out of its vertical plane, so x is no longer linear on the drag clock
(`DragWarp`). The curve follows from the same physics. With D the distance flown and v the
speed, quadratic drag slows the ball as v = v0 e^(-kD), and the sideways motion obeys
d^2x/dD^2 = a_side / v^2. The Magnus acceleration is 0.5 rho A C_L v^2 / m, and the lift
coefficient (services/sensor/sim/flight.py) is C_L = c0 + c1 S (0.09 + 0.6 S; 1.5 S below
S = 0.1) with the spin ratio S = r w / v = (r w / v0) e^(kD). So the curvature per metre flown is a constant part plus a
part that grows as e^(kD):

    d^2x/dD^2 = kappa_c + kappa_s e^(kD),
    x(D) = x0 + x0' D + kappa_c D^2 / 2 + kappa_s (e^(kD) - 1 - kD) / k^2.

The drag clock w is proportional to D (w = T D / Y, T the impact time, Y the distance to the
rail plane), so on it, with u = w - T (the impact at u = 0) and q = kY w / T,

    x = b0 + b1 u + c (w^2 - T^2) + d (h(w) - h(T)),    h(w) = 2 (e^q - 1 - q) / (kY / T)^2,

linear in (b0, b1, c, d) and fitted by weighted least squares: x_impact = b0, its variance
the fit's (0, 0) covariance. h(w) -> w^2 as k -> 0; c and d are each half the sideways
acceleration of their part at the launch, at the mean speed Y / T. Without sidespin both are
zero and the model is the drag clock's line.

A few noisy points do not pin a curvature (12 points over 120 ms at the network's 5 mm, one
curvature alone: +-2.7 m/s^2 of sideways acceleration, +-0.15 m at the rail 0.4 s after the
launch), and the two shapes are nearly alike, so c and d each have a gaussian prior of mean
0 and std `curve_accel_std_mps2 / 2` (`estimate.curve_accel_std_mps2`). The fit is the
posterior mean: the drag clock's line where the data show no curve, the curve where they
do. The prior counts as two more observations, c = 0 and d = 0: with weights 1/sigma^2
the covariance is the posterior's (T'WT + P)^-1; with equal weights (the ablation, each
point weighed 1 / mean(sigma^2) so that the prior keeps its strength) the sandwich
(T'WT + P)^-1 (T'W Sigma W T + P) (T'WT + P)^-1. Measured in docs/perception.md: with
perfect perception it leaves 0.3 mm on sidespin flights where the drag line leaves 35 mm;
with a network's errors a looser prior follows them further. With N > 4 it is scaled by max(1, chi2_nu), chi2_nu = sum(r_i^2 / sigma_i^2)
/ (N - 4), as the line's is (services/estimate/wls.py). The impact time, its std and their
part in x_std are the line's: T = the (weighted) mean of t + ttc over the latest `impact_window` predictions,
x_std^2 = var(b0) + (dx/dw at T)^2 t_std^2.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from services.estimate.wls import DragWarp, EstimateError, ImpactEstimate, RefittingEstimator

FloatArray = npt.NDArray[np.float64]

# Parameters (b0, b1, c, d); the prior holds the last two.
_N_PARAMS = 4
# Beyond this condition number the normal matrix is singular to working precision.
_MAX_CONDITION = 1e14


def curve_basis(
    w_s: FloatArray, impact_s: float, *, warp: DragWarp
) -> tuple[FloatArray, FloatArray]:
    """The two curvature shapes at drag-clock times w_s: (w^2, h(w)), each shape (N,).

    w_s: (N,) float64 drag-clock times (s); impact_s: T, the impact time that set the warp.
    h(w) = 2 (e^q - 1 - q) / (kY / T)^2 with q = kY w / T (module docstring): w^2 without drag.
    """
    square: FloatArray = w_s * w_s
    ky = warp.drag_per_m * warp.distance_m
    if ky <= 0 or not impact_s > 0:
        return square, square.copy()
    rate = ky / impact_s
    q = rate * w_s
    grown: FloatArray = 2.0 * (np.expm1(q) - q) / (rate * rate)
    return square, grown


def curve_slope(w_s: float, impact_s: float, *, warp: DragWarp) -> tuple[float, float]:
    """d/dw of the two shapes of `curve_basis` at one drag-clock time: (2 w, h'(w))."""
    ky = warp.drag_per_m * warp.distance_m
    if ky <= 0 or not impact_s > 0:
        return 2.0 * w_s, 2.0 * w_s
    rate = ky / impact_s
    return 2.0 * w_s, 2.0 * math.expm1(rate * w_s) / rate


def fit_curve(
    design: FloatArray,
    x_m: FloatArray,
    sigma_m: FloatArray,
    *,
    prior_std: float,
    weighted: bool = True,
) -> tuple[FloatArray, FloatArray, float | None]:
    """Posterior mean and covariance of the parameters of x = design @ beta.

    design: (N, 4) float64 columns (1, u, shape 1, shape 2); x_m, sigma_m: (N,) float64
    positions and their sigmas (> 0). prior_std: the std of each shape's coefficient (mean
    0); inf fits them unconstrained. Returns beta (4,), its covariance (4, 4), scaled by
    max(1, chi2_nu), and chi2_nu (None when N <= 4). Raises EstimateError when the normal
    matrix is singular (fewer distinct times than the fit needs).
    """
    variance = sigma_m * sigma_m
    w = 1.0 / variance if weighted else np.full_like(x_m, 1.0 / float(np.mean(variance)))
    prior = np.zeros((_N_PARAMS, _N_PARAMS))
    if math.isfinite(prior_std):
        prior[2, 2] = prior[3, 3] = 1.0 / (prior_std * prior_std)
    normal = design.T @ (w[:, None] * design) + prior
    if not np.isfinite(normal).all() or np.linalg.cond(normal) > _MAX_CONDITION:
        raise EstimateError(
            f"the {x_m.shape[0]} predictions do not span enough distinct times for a curve"
        )
    inverse: FloatArray = np.asarray(np.linalg.inv(normal), dtype=np.float64)
    beta: FloatArray = inverse @ (design.T @ (w * x_m))
    if weighted:
        cov: FloatArray = inverse
    else:
        spread = design.T @ ((w * w * variance)[:, None] * design) + prior
        cov = inverse @ spread @ inverse
    n = x_m.shape[0]
    reduced_chi2: float | None = None
    if n > _N_PARAMS:
        residual = x_m - design @ beta
        reduced_chi2 = float(np.sum(residual * residual / variance)) / (n - _N_PARAMS)
        cov = cov * max(1.0, reduced_chi2)
    return beta, cov, reduced_chi2


class CurveImpactEstimator(RefittingEstimator):
    """`OnlineImpactEstimator`'s interface, fitting the drag clock's curve (module docstring).

    The impact time T (the line's weighted mean of t + ttc) sets the warp and the origin of u,
    so `estimate` refits the accepted predictions: O(N) per estimate, N <= a few dozen.
    Times are seconds since the launch (the policy's shot origin, the trigger).
    """

    def __init__(
        self,
        warp: DragWarp,
        *,
        curve_accel_std_mps2: float,
        weighted: bool = True,
        impact_window: int = 0,
        ttc_weighted: bool = False,
    ) -> None:
        if not curve_accel_std_mps2 > 0:
            raise EstimateError(
                f"curve_accel_std_mps2 is {curve_accel_std_mps2}; the curvature prior's std "
                "must be positive (inf: no prior)"
            )
        super().__init__(weighted=weighted, impact_window=impact_window, ttc_weighted=ttc_weighted)
        self._warp = warp
        # Each coefficient is half an acceleration (x = ... + c w^2).
        self._prior_std = 0.5 * curve_accel_std_mps2

    def estimate(self) -> ImpactEstimate:
        """The curve's estimate at the impact time; EstimateError if not `ready`."""
        line = self._line.estimate()
        impact_s = line.t_impact_s
        t, x, sigma = (np.array([row[k] for row in self._rows]) for k in range(3))
        w = self._warp.warp(t, impact_s)
        square, grown = curve_basis(w, impact_s, warp=self._warp)
        end = curve_basis(np.array([impact_s]), impact_s, warp=self._warp)
        design = np.column_stack(
            [np.ones_like(w), w - impact_s, square - end[0][0], grown - end[1][0]]
        )
        # Positions relative to the first keep the sums' precision on rig-frame x offsets.
        x0_m = float(x[0])
        beta, cov, reduced_chi2 = fit_curve(
            design, x - x0_m, sigma, prior_std=self._prior_std, weighted=self.weighted
        )
        b0, b1, c, d = (float(v) for v in beta)
        slope_c, slope_d = curve_slope(impact_s, impact_s, warp=self._warp)
        slope_mps = b1 + c * slope_c + d * slope_d
        line_std_m = math.sqrt(max(float(cov[0, 0]), 0.0))
        return ImpactEstimate(
            x_impact_m=x0_m + b0,
            t_impact_s=impact_s,
            # The curve's value and slope at the shot's origin (w = 0, where both shapes
            # and their slopes are zero).
            b0_m=x0_m + b0 - b1 * impact_s - c * float(end[0][0]) - d * float(end[1][0]),
            b1_mps=b1,
            x_std_m=math.hypot(line_std_m, slope_mps * line.t_std_s),
            t_std_s=line.t_std_s,
            line_std_m=line_std_m,
            reduced_chi2=reduced_chi2,
            n=line.n,
            weighted=self.weighted,
            t_scatter_std_s=line.t_scatter_std_s,
            x_scatter_std_m=math.hypot(line_std_m, slope_mps * line.t_scatter_std_s),
            b2_mps2=c + d,
        )
