"""The flight fit's inner loops compiled by numba, with its least squares whole.

- `integrate`: RK4 of many flights (flightfit._integrate_py is the same sum in numpy);
- `observe`: flightfit.predict in one pass (integrate, sample, project);
- `residual_rows`: flightfit.residuals;
- `solve`: scipy's trust-region reflective least squares (`scipy.optimize.least_squares(
  method="trf")` without bounds: its exact SVD subproblem, the soft-L1 loss) around
  flightfit's residuals and forward-difference Jacobian, step for step, so that a fit
  reaches the parameters scipy's reaches (to rounding); what it saves is the Python around
  each iteration, most of a fit's cost once the residuals are compiled.

All None without numba (the sensor extra installs it): flightfit then runs numpy and scipy.
The kernels release the GIL. They take the fit's inputs packed in arrays (flightfit's
`_packed`): a flight (9,) = launch point (3), the FlightModel's consts (5: g, drag, lift,
lift cap, ball radius), step (s); a camera (17,) = world-to-camera rotation (9, row-major),
position (3), focal, principal u, v, k1, k2; observations (K, 5) = t, u, v, radius, sigma;
weights (6,) = radius_rel_sigma (0: no radius residuals), launch_sigma_ms, the three
observation priors, the soft-L1 scale; scales (2, 9) = the parameters' x_scale and their
finite-difference steps.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from services.sensor.kernels import njit

FloatArray = npt.NDArray[np.float64]

_EPS = float(np.finfo(np.float64).eps)
# scipy's defaults for least_squares' tolerances.
_FTOL = _XTOL = _GTOL = 1e-8


def _rk4_into(
    start: FloatArray, omega: FloatArray, consts: FloatArray, h: float, out: FloatArray
) -> None:  # pragma: no cover - compiled by numba; _integrate_py is the same sum
    """RK4 of one state start (6,) with spin omega (3,) into out (S, 6), out[0] = start."""
    g, drag, lift, cap, radius = consts[0], consts[1], consts[2], consts[3], consts[4]
    k = np.empty((4, 6))
    tmp = np.empty(6)
    w = math.sqrt(omega[0] ** 2 + omega[1] ** 2 + omega[2] ** 2)
    ax_ = omega[0] / w if w > 0 else 0.0
    ay_ = omega[1] / w if w > 0 else 0.0
    az_ = omega[2] / w if w > 0 else 0.0
    s = start.copy()
    out[0] = s
    for i in range(out.shape[0] - 1):
        for stage in range(4):
            if stage == 0:
                for j in range(6):
                    tmp[j] = s[j]
            else:
                f = 0.5 * h if stage < 3 else h
                for j in range(6):
                    tmp[j] = s[j] + f * k[stage - 1, j]
            vx, vy, vz = tmp[3], tmp[4], tmp[5]
            speed = math.sqrt(vx * vx + vy * vy + vz * vz)
            sr = radius * w / speed if speed > 0 else 0.0
            c_l = 1.5 * sr if sr < 0.1 else 0.09 + 0.6 * sr
            c_l = min(c_l, cap)
            kk = lift * c_l * speed
            k[stage, 0] = vx
            k[stage, 1] = vy
            k[stage, 2] = vz
            k[stage, 3] = -drag * speed * vx + kk * (ay_ * vz - az_ * vy)
            k[stage, 4] = -drag * speed * vy + kk * (az_ * vx - ax_ * vz)
            k[stage, 5] = -drag * speed * vz - g + kk * (ax_ * vy - ay_ * vx)
        for j in range(6):
            s[j] = s[j] + h / 6.0 * (k[0, j] + 2.0 * k[1, j] + 2.0 * k[2, j] + k[3, j])
        out[i + 1] = s


def _integrate_nb(
    start: FloatArray, omega: FloatArray, consts: FloatArray, h: float, steps: int
) -> FloatArray:  # pragma: no cover - compiled by numba; _integrate_py is the same sum
    out = np.empty((start.shape[0], steps + 1, 6))
    for p in range(start.shape[0]):
        _rk4(start[p], omega[p], consts, h, out[p])
    return out


def _observe_nb(
    params: FloatArray, flight: FloatArray, steps: int, t_s: FloatArray, camera: FloatArray
) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - compiled by numba; flightfit._predict_py
    """predict's centres (P, K, 2) and radii (P, K) in one pass: each flight of parameter
    rows (P, 9) integrated `steps` steps, sampled at t_s (K,) as Flights.position_at samples,
    projected as Camera.project projects."""
    n_rows, n_obs = params.shape[0], t_s.shape[0]
    uv = np.empty((n_rows, n_obs, 2))
    radius_out = np.empty((n_rows, n_obs))
    states = np.empty((steps + 1, 6))
    start = np.empty(6)
    omega = np.empty(3)
    consts, h = flight[3:8], flight[8]
    rotation, position_m = camera[:9].reshape(3, 3), camera[9:12]
    focal, pu, pv, k1, k2 = camera[12], camera[13], camera[14], camera[15], camera[16]
    last = float(steps)
    for p in range(n_rows):
        vx, vy, vz = params[p, 0], params[p, 1], params[p, 2]
        psi = math.atan2(vx, -vy)
        phi = math.atan2(vz, math.hypot(vx, vy))
        back_rps, side_rps = 2.0 * math.pi * params[p, 3], 2.0 * math.pi * params[p, 4]
        omega[0] = -math.cos(psi) * back_rps - math.sin(psi) * math.sin(phi) * side_rps
        omega[1] = -math.sin(psi) * back_rps + math.cos(psi) * math.sin(phi) * side_rps
        omega[2] = math.cos(phi) * side_rps
        for j in range(3):
            start[j] = flight[j]
            start[3 + j] = params[p, j]
        _rk4(start, omega, consts, h, states)
        t0 = params[p, 5] * 1e-3
        scale_r = math.exp(params[p, 8])
        for k in range(n_obs):
            local = min(max((t_s[k] - t0) / h, 0.0), last)
            i = min(int(local), steps - 1)
            s = local - i
            h00 = 2 * s**3 - 3 * s**2 + 1
            h10 = s**3 - 2 * s**2 + s
            h01 = -2 * s**3 + 3 * s**2
            h11 = s**3 - s**2
            cam0 = cam1 = cam2 = 0.0
            for j in range(3):
                x = (
                    h00 * states[i, j]
                    + h10 * h * states[i, 3 + j]
                    + h01 * states[i + 1, j]
                    + h11 * h * states[i + 1, 3 + j]
                ) - position_m[j]
                cam0 += rotation[0, j] * x
                cam1 += rotation[1, j] * x
                cam2 += rotation[2, j] * x
            r_px = focal * consts[4] / max(cam2, 1e-3)
            if cam2 > 0:
                xn, yn = cam0 / cam2, cam1 / cam2
                r2 = xn * xn + yn * yn
                f = focal * (1.0 + r2 * (k1 + k2 * r2))
                u, v = xn * f + pu, yn * f + pv
            else:
                u = v = 1e4
            uv[p, k, 0] = u + r_px * params[p, 6]
            uv[p, k, 1] = v + r_px * params[p, 7]
            radius_out[p, k] = r_px * scale_r
    return uv, radius_out


def _residual_rows_nb(
    rows: FloatArray, max_steps: int, problem: tuple[FloatArray, FloatArray, FloatArray, FloatArray]
) -> FloatArray:  # pragma: no cover - compiled by numba; flightfit.residuals is the same
    """flightfit.residuals (P, R) of parameter rows (P, 9); problem = (flight, camera,
    observations, weights), the flights integrated to the last observation."""
    flight, camera, obs, weights = problem
    h = flight[8]
    until_s = obs[:, 0].max() - rows[:, 5].min() * 1e-3 + h
    steps = min(max_steps, max(2, math.ceil(until_s / h) + 1))
    uv, radius = observe(rows, flight, steps, obs[:, 0].copy(), camera)
    n_obs = obs.shape[0]
    with_radius = weights[0] > 0
    out = np.empty((rows.shape[0], 2 * n_obs + (n_obs if with_radius else 0) + 4))
    for p in range(rows.shape[0]):
        for k in range(n_obs):
            out[p, 2 * k] = (uv[p, k, 0] - obs[k, 1]) / obs[k, 4]
            out[p, 2 * k + 1] = (uv[p, k, 1] - obs[k, 2]) / obs[k, 4]
        at = 2 * n_obs
        if with_radius:
            for k in range(n_obs):
                out[p, at + k] = (radius[p, k] - obs[k, 3]) / (weights[0] * radius[p, k])
            at += n_obs
        out[p, at] = rows[p, 5] / weights[1]
        for j in range(3):
            out[p, at + 1 + j] = rows[p, 6 + j] / weights[2 + j]
    return out


def _jacobian_nb(
    x: FloatArray,
    f: FloatArray,
    max_steps: int,
    problem: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    diff_steps: FloatArray,
) -> FloatArray:  # pragma: no cover - compiled by numba; flightfit._jacobian
    """The forward-difference Jacobian (R, n) at x of the residuals f (R,) there, from one
    evaluation of the n stepped rows (their flights are integrated as far as x's: none
    launches earlier)."""
    n = x.shape[0]
    rows = np.empty((n, n))
    for j in range(n):
        rows[j] = x
        rows[j, j] += diff_steps[j]
    res = residual_rows(rows, max_steps, problem)
    jac = np.empty((f.shape[0], n))
    for j in range(n):
        jac[:, j] = (res[j] - f) / diff_steps[j]
    return jac


def _robust_nb(
    f: FloatArray, jac: FloatArray, f_scale: float
) -> tuple[float, FloatArray, FloatArray]:  # pragma: no cover - compiled by numba
    """The soft-L1 cost of residuals f, and f and its Jacobian scaled for the loss (scipy's
    scale_for_robust_loss_function)."""
    t = 1.0 + (f / f_scale) ** 2
    rho1 = 1.0 / np.sqrt(t)
    rho2 = -0.5 * t**-1.5 / f_scale**2
    scale = np.sqrt(np.maximum(rho1 + 2.0 * rho2 * f**2, _EPS))
    return _cost(f, f_scale), f * rho1 / scale, jac * scale[:, None]


def _cost_nb(f: FloatArray, f_scale: float) -> float:  # pragma: no cover - compiled by numba
    """The soft-L1 cost of residuals f: 0.5 f_scale^2 sum 2 (sqrt(1 + (f / f_scale)^2) - 1)."""
    total = 0.0
    for r in f:
        total += math.sqrt(1.0 + (r / f_scale) ** 2) - 1.0
    return f_scale**2 * total


def _solve_nb(
    x0: FloatArray,
    max_nfev: int,
    max_steps: int,
    problem: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    scales: FloatArray,
) -> tuple[FloatArray, float, FloatArray]:  # pragma: no cover - compiled by numba
    """scipy's trf_no_bounds (exact solver, soft-L1) from x0, at most max_nfev evaluations of
    the residuals (the Jacobian's not counted, as scipy counts): the parameters, the robust
    cost and the residuals."""
    x_scale, diff_steps, f_scale = scales[0], scales[1], problem[3][5]
    x = x0.copy()
    f_true = residual_rows(x[None].copy(), max_steps, problem)[0]
    jac = _jacobian(x, f_true, max_steps, problem, diff_steps)
    nfev = 1
    cost, f, jac = _robust(f_true, jac, f_scale)
    g = jac.T @ f
    delta = float(np.linalg.norm(x0 / x_scale))
    if delta == 0:
        delta = 1.0
    alpha = 0.0
    done = False
    while not done and np.abs(g).max() >= _GTOL and nfev < max_nfev:
        j_h = jac * x_scale[None, :]
        g_h = x_scale * g
        u, s, vt = np.linalg.svd(j_h, full_matrices=False)
        parts = (u.T @ f, s, vt.T.copy())
        actual = -1.0
        x_new, f_new = x, f_true
        while actual <= 0 and nfev < max_nfev:
            step_h, alpha = _trust_region_step(parts, f.shape[0], delta, alpha)
            js = j_h @ step_h
            predicted = -(0.5 * (js @ js) + step_h @ g_h)
            x_new = x + x_scale * step_h
            f_new = residual_rows(x_new[None].copy(), max_steps, problem)[0]
            nfev += 1
            step_h_norm = np.linalg.norm(step_h)
            if not np.all(np.isfinite(f_new)):
                delta = 0.25 * step_h_norm
                continue
            actual = cost - _cost(f_new, f_scale)
            delta_new, ratio = _radius_update(delta, actual, predicted, step_h_norm)
            step_norm = np.linalg.norm(x_scale * step_h)
            done = (actual < _FTOL * cost and ratio > 0.25) or step_norm < _XTOL * (
                _XTOL + np.linalg.norm(x)
            )
            if done:
                break
            alpha *= delta / delta_new
            delta = delta_new
        if actual > 0:
            x, f_true = x_new, f_new
            jac = _jacobian(x, f_true, max_steps, problem, diff_steps)
            cost, f, jac = _robust(f_true, jac, f_scale)
            g = jac.T @ f
    return x, cost, f_true


def _radius_update_nb(
    delta: float, actual: float, predicted: float, step_h_norm: float
) -> tuple[float, float]:  # pragma: no cover - compiled by numba
    """scipy's update_tr_radius: the next trust radius and the step's quality ratio."""
    if predicted > 0:
        ratio = actual / predicted
    elif predicted == 0 and actual == 0:
        ratio = 1.0
    else:
        ratio = 0.0
    if ratio < 0.25:
        return 0.25 * step_h_norm, ratio
    if ratio > 0.75 and step_h_norm > 0.95 * delta:
        return 2.0 * delta, ratio
    return delta, ratio


def _trust_region_step_nb(
    parts: tuple[FloatArray, FloatArray, FloatArray], m: int, delta: float, initial_alpha: float
) -> tuple[FloatArray, float]:  # pragma: no cover - compiled by numba
    """scipy's solve_lsq_trust_region: from the SVD parts (U^T f, s, V) of an (m, n)
    Jacobian, the step (n,) within radius delta and the Levenberg-Marquardt parameter."""
    uf, s, v = parts
    n = s.shape[0]
    suf = s * uf
    full_rank = m >= n and s[-1] > _EPS * m * s[0]
    if full_rank:
        p = -v @ (uf / s)
        if np.linalg.norm(p) <= delta:
            return p, 0.0
    alpha_upper = np.linalg.norm(suf) / delta
    alpha_lower = 0.0
    if full_rank:
        phi, phi_prime = _phi(0.0, suf, s, delta)
        alpha_lower = -phi / phi_prime
    alpha = initial_alpha
    if not full_rank and initial_alpha == 0:
        alpha = max(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** 0.5)
    for _ in range(10):
        if alpha < alpha_lower or alpha > alpha_upper:
            alpha = max(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** 0.5)
        phi, phi_prime = _phi(alpha, suf, s, delta)
        if phi < 0:
            alpha_upper = alpha
        ratio = phi / phi_prime
        alpha_lower = max(alpha_lower, alpha - ratio)
        alpha -= (phi + delta) * ratio / delta
        if abs(phi) < 0.01 * delta:
            break
    p = -v @ (suf / (s**2 + alpha))
    return p * (delta / np.linalg.norm(p)), alpha


def _phi_nb(
    alpha: float, suf: FloatArray, s: FloatArray, delta: float
) -> tuple[float, float]:  # pragma: no cover - compiled by numba
    """The step's length less delta at LM parameter alpha, and its derivative in alpha."""
    denom = s**2 + alpha
    p_norm = np.linalg.norm(suf / denom)
    return p_norm - delta, -np.sum(suf**2 / denom**3) / p_norm


def _compiled(function: Any) -> Any:
    return njit(cache=True, nogil=True)(function) if njit is not None else None


_rk4 = _compiled(_rk4_into)
integrate = _compiled(_integrate_nb)
observe = _compiled(_observe_nb)
residual_rows = _compiled(_residual_rows_nb)
_jacobian = _compiled(_jacobian_nb)
_cost = _compiled(_cost_nb)
_robust = _compiled(_robust_nb)
_phi = _compiled(_phi_nb)
_radius_update = _compiled(_radius_update_nb)
_trust_region_step = _compiled(_trust_region_step_nb)
solve = _compiled(_solve_nb)
