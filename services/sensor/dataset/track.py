"""The ball in a shot's own events: blobs per time window, one track, outliers rejected.

Offline and non-causal: the whole shot is known. Steps, all vectorised over events:

1. hot pixels: pixels that fire in many separate 20 ms bins of the recording (a ball passes
   a pixel in a few milliseconds) are dropped;
2. blobs: the pixels that fired are counted per (window, 4 px cell), each pixel once per
   window, so that a pixel firing a burst (noise on a sensor that fires several events per
   change) counts as one; cells with at least two such pixels, grown by one cell, are
   labelled into connected parts per window (scipy.ndimage); each part's events (all of them)
   give its centre (a circle fitted through them: the ball's events lie on its rim, and an
   overhead light that makes only the top of the rim fire pulls a centroid up, not the
   circle), its mean event time and its radius (half its horizontal extent);
3. track: a RANSAC over blobs of a flight from the known launch point with constant
   acceleration, P(t) = p0 + v tau(t) + (ax, 0, az) t^2 / 2, tau the drag-slowed time
   (linear in v and a for a guessed speed: each hypothesis is one small least squares); the
   one that explains the most windows wins, then it is refitted on its inliers with tighter
   gates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from services.sensor.events import Events
from services.sensor.sim.camera import Camera

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

CELL_PX = 4
# How a blob's centre is found: "circle" (a circle through its events) or "polarity" (the
# mean of its ON and OFF centroids).
CENTRE_METHOD = "circle"
_HOT_BIN_US = 20_000
_HOT_MIN_BINS = 8
_CELL_MIN_PIXELS = 2
_RANSAC_ITERATIONS = 150
_RANSAC_SAMPLE = 4


@dataclass(frozen=True)
class Blobs:
    """Candidate blobs (B of them) of the windows of one shot.

    window: (B,) int64 window index; t_s: (B,) float64 mean event time, s since the shot's
    time origin; uv_px: (B, 2) float64 centre; radius_px: (B,) float64; events: (B,) int64.
    window_s: the window length; windows: how many windows the span holds.
    """

    window: IntArray
    t_s: FloatArray
    uv_px: FloatArray
    radius_px: FloatArray
    events: IntArray
    window_s: float
    windows: int

    def take(self, keep: npt.NDArray[np.bool_] | IntArray) -> Blobs:
        """The blobs selected by a mask or index array."""
        return Blobs(
            window=self.window[keep],
            t_s=self.t_s[keep],
            uv_px=self.uv_px[keep],
            radius_px=self.radius_px[keep],
            events=self.events[keep],
            window_s=self.window_s,
            windows=self.windows,
        )

    def __len__(self) -> int:
        return int(self.window.shape[0])


def hot_pixels(events: Events, *, width_px: int, height_px: int) -> npt.NDArray[np.bool_]:
    """(H * W,) bool: pixels firing in at least 8 distinct 20 ms bins of the events."""
    if events.size == 0:
        return np.zeros(width_px * height_px, dtype=bool)
    pixel = events["y"].astype(np.int64) * width_px + events["x"]
    bins = (events["t_us"] - events["t_us"][0]) // _HOT_BIN_US
    pairs = np.unique(pixel * (int(bins.max()) + 1) + bins)
    per_pixel = np.bincount(pairs // (int(bins.max()) + 1), minlength=width_px * height_px)
    hot: npt.NDArray[np.bool_] = per_pixel >= _HOT_MIN_BINS
    return hot


def detect_blobs(
    events: Events,
    *,
    width_px: int,
    height_px: int,
    t0_us: int,
    t1_us: int,
    window_us: int,
    min_events: int,
    hot: npt.NDArray[np.bool_] | None = None,
) -> Blobs:
    """Blobs of the events in [t0_us, t1_us), per window of window_us (module docstring).

    events: (N,) EVENT_DTYPE sorted by time. Times of the blobs are s since t0_us. hot: the
    (H * W,) pixels to drop, `hot_pixels` of the events by default (an online track passes
    those of the events before the shot: a few windows cannot tell a hot pixel).
    """
    if hot is None:
        hot = hot_pixels(events, width_px=width_px, height_px=height_px)
    t = events["t_us"]
    x = events["x"].astype(np.int64)
    y = events["y"].astype(np.int64)
    keep = (t >= t0_us) & (t < t1_us) & (x >= 0) & (x < width_px) & (y >= 0) & (y < height_px)
    keep &= ~hot[np.clip(y, 0, height_px - 1) * width_px + np.clip(x, 0, width_px - 1)]
    t, x, y = t[keep] - t0_us, x[keep], y[keep]
    on = events["p"][keep] > 0
    windows = max(1, -(-(t1_us - t0_us) // window_us))
    gw, gh = -(-width_px // CELL_PX), -(-height_px // CELL_PX)
    win = t // window_us
    cell = (win * gh + y // CELL_PX) * gw + x // CELL_PX
    # Each (window, pixel) once: its first event's cell.
    first = np.unique((win * height_px + y) * width_px + x, return_index=True)[1]
    counts = np.bincount(cell[first], minlength=windows * gh * gw).reshape(windows, gh, gw)
    spatial = np.zeros((3, 3, 3), dtype=bool)
    spatial[1] = True
    grown = _grown(counts >= _CELL_MIN_PIXELS)
    labels, n = ndimage.label(grown, structure=spatial)
    lab = labels.reshape(-1)[cell]
    inside = lab > 0
    lab, t, x, y, on = lab[inside], t[inside], x[inside], y[inside], on[inside]
    size = n + 1

    def total(
        weights: npt.ArrayLike | None, mask: npt.NDArray[np.bool_] | None = None
    ) -> FloatArray:
        if mask is None:
            out: FloatArray = np.bincount(lab, weights=weights, minlength=size).astype(np.float64)
            return out
        w = None if weights is None else np.asarray(weights)[mask]
        return np.bincount(lab[mask], weights=w, minlength=size).astype(np.float64)

    count = total(None)
    ts = t.astype(np.float64)
    centre = np.zeros((size, 2))
    mean_t = np.zeros(size)
    # Per polarity centroids, then their mean where both polarities are there.
    parts = []
    for mask in (on, ~on):
        c = total(None, mask)
        safe = np.maximum(c, 1.0)
        parts.append((c, total(x, mask) / safe, total(y, mask) / safe, total(ts, mask) / safe))
    both = (parts[0][0] >= 3) & (parts[1][0] >= 3)
    safe = np.maximum(count, 1.0)
    centre[:, 0] = np.where(both, 0.5 * (parts[0][1] + parts[1][1]), total(x) / safe)
    centre[:, 1] = np.where(both, 0.5 * (parts[0][2] + parts[1][2]), total(y) / safe)
    mean_t = np.where(both, 0.5 * (parts[0][3] + parts[1][3]), total(ts) / safe)
    radius = _half_width(lab, x, count)
    if CENTRE_METHOD == "circle":
        centre, mean_t = _circle_centres(
            lab, x, y, centroid=centre, half_width=radius, size=size, mean_t=total(ts) / safe
        )
    window = np.zeros(size, dtype=np.int64)
    window[lab] = t // window_us
    good = np.flatnonzero(count >= min_events)
    good = good[good > 0]
    order = np.argsort(window[good], kind="stable")
    good = good[order]
    return Blobs(
        window=window[good],
        t_s=mean_t[good] * 1e-6,
        uv_px=centre[good],
        radius_px=radius[good],
        events=count[good].astype(np.int64),
        window_s=window_us * 1e-6,
        windows=int(windows),
    )


def _grown(cells: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """(W, H, G) cells grown by one cell in each window's plane, diagonals included: scipy's
    binary_dilation with a 3 x 3 square in the plane, by shifted ORs (a tenth of its time on
    a few windows)."""
    padded = np.pad(cells, ((0, 0), (1, 1), (1, 1)))
    rows = padded[:, :-2] | padded[:, 1:-1] | padded[:, 2:]
    out: npt.NDArray[np.bool_] = rows[:, :, :-2] | rows[:, :, 1:-1] | rows[:, :, 2:]
    return out


def _circle_centres(
    lab: IntArray,
    x: IntArray,
    y: IntArray,
    *,
    centroid: FloatArray,
    half_width: FloatArray,
    size: int,
    mean_t: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Centres (L, 2) of circles fitted to each part's events (Kasa), and their times (L,).

    The ball's events lie on its rim, whichever part of the rim fires (an overhead light
    makes only the top fire): a circle through them finds the centre where a centroid is
    pulled towards the firing side. Parts too small or too straight to fit keep the
    centroid.
    """
    xc = x - centroid[lab, 0]
    yc = y - centroid[lab, 1]
    z = xc * xc + yc * yc

    def s(w: FloatArray | None) -> FloatArray:
        out: FloatArray = np.bincount(lab, weights=w, minlength=size).astype(np.float64)
        return out

    n = s(None)
    m = np.empty((size, 3, 3))
    m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = s(xc * xc), s(xc * yc), s(xc)
    m[:, 1, 1], m[:, 1, 2], m[:, 2, 2] = s(yc * yc), s(yc), n
    m[:, 1, 0], m[:, 2, 0], m[:, 2, 1] = m[:, 0, 1], m[:, 0, 2], m[:, 1, 2]
    rhs = np.stack([s(xc * z), s(yc * z), s(z)], axis=1)
    ok = n >= 8
    m[~ok] = np.eye(3)
    det = np.linalg.det(m)
    ok &= np.abs(det) > 1e-9 * np.maximum(n, 1.0) ** 3
    m[~ok] = np.eye(3)
    sol = np.linalg.solve(m, rhs[..., None])[..., 0]
    a, b = 0.5 * sol[:, 0], 0.5 * sol[:, 1]
    r2 = sol[:, 2] + a * a + b * b
    ok &= (r2 > 0) & (np.hypot(a, b) < np.maximum(half_width, 1.0))
    out = centroid.copy()
    out[ok, 0] += a[ok]
    out[ok, 1] += b[ok]
    return out, mean_t


def _half_width(lab: IntArray, x: IntArray, count: FloatArray) -> FloatArray:
    """Half the 5-95 % extent of each part's event columns (px): its radius.

    The horizontal extent holds under an overhead light, which makes the top of the ball
    fire and its shadowed bottom not: a radius from distances to the centre would shrink.
    """
    order = np.lexsort((x, lab))
    xs = x[order].astype(np.float64)
    start = np.concatenate([[0], np.cumsum(count.astype(np.int64))[:-1]])
    n = count.astype(np.int64)
    last = np.maximum(n - 1, 0)
    lo = (
        xs[np.minimum(start + np.floor(0.05 * last).astype(np.int64), xs.size - 1)]
        if xs.size
        else 0
    )
    hi = (
        xs[np.minimum(start + np.ceil(0.95 * last).astype(np.int64), xs.size - 1)] if xs.size else 0
    )
    out: FloatArray = np.where(n > 0, 0.5 * (hi - lo) + 0.5, 0.0)
    return out


@dataclass(frozen=True)
class TrackModel:
    """P(t) = p0 + v tau(t) + a t^2 / 2 from launch point p0 (3,), v (3,), a (3,); tau is the
    drag-slowed time ln(1 + k V t) / (k V) for speed V = |v| and drag factor k (1/m)."""

    p0_m: FloatArray
    v_mps: FloatArray
    a_mps2: FloatArray
    drag_per_m: float

    def position_at(self, t_s: FloatArray) -> FloatArray:
        """(K, 3) positions at times t_s (K,) (s since launch; clamped at 0)."""
        out: FloatArray = _track_positions(
            self.v_mps[None], self.a_mps2[None], t_s, p0_m=self.p0_m, drag_per_m=self.drag_per_m
        )[0]
        return out


def solve_track(
    camera: Camera, t_s: FloatArray, uv_px: FloatArray, *, p0_m: FloatArray, drag_per_m: float
) -> TrackModel | None:
    """The track (TrackModel, a = (ax, 0, az)) through K >= 3 image points, or None.

    Each ray d_k from the camera centre C must pass through P(t_k): (P(t_k) - C) x d_k = 0,
    linear in (v, ax, az) for a fixed tau. Solved three times: the speed in tau and the
    weights (1 / distance to the camera, so that rows measure angles, not metres) come from
    the previous solve.
    """
    v, a, ok = _solve_tracks(camera, t_s[None], uv_px[None], p0_m=p0_m, drag_per_m=drag_per_m)
    if not ok[0]:
        return None
    return TrackModel(p0_m=p0_m, v_mps=v[0], a_mps2=a[0], drag_per_m=drag_per_m)


def _solve_tracks(
    camera: Camera, t_s: FloatArray, uv_px: FloatArray, *, p0_m: FloatArray, drag_per_m: float
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """solve_track for H sets of K image points at once (t_s (H, K), uv_px (H, K, 2)): their
    v (H, 3), a (H, 3) and which solved (finite); each least squares by the pseudo-inverse
    with numpy lstsq's cutoff."""
    n_sets, k = t_s.shape
    rays = camera.ray_directions(uv_px.reshape(-1, 2))
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    base = p0_m - camera.position_m
    t = np.maximum(t_s, 0.0)
    speed = np.full(n_sets, 10.0)
    weight = np.full((n_sets, k), 1.0 / max(float(np.linalg.norm(base)), 0.1))
    cross = _skew(rays).reshape(n_sets, k, 3, 3)
    rhs = -np.einsum("hkij,j->hki", cross, base)
    solution = np.zeros((n_sets, 5))
    ok = np.ones(n_sets, dtype=bool)
    cutoff = np.finfo(np.float64).eps * max(3 * k, 5)
    for _ in range(4):
        kv = drag_per_m * speed
        safe = np.where(kv > 1e-9, kv, 1.0)[:, None]
        tau = np.where(kv[:, None] > 1e-9, np.log1p(safe * t) / safe, t)
        half_t2 = 0.5 * t * t
        rows = np.concatenate(
            [
                cross * tau[..., None, None],
                cross[..., 0:1] * half_t2[..., None, None],
                cross[..., 2:3] * half_t2[..., None, None],
            ],
            axis=3,
        )
        w = weight[..., None, None]
        design = (rows * w).reshape(n_sets, -1, 5)
        target = (rhs * w[..., 0]).reshape(n_sets, -1)
        with np.errstate(invalid="ignore"):
            finite = np.isfinite(design).all(axis=(1, 2)) & np.isfinite(target).all(axis=1)
        design[~finite], target[~finite] = 0.0, 0.0
        solution = np.einsum("hij,hj->hi", np.linalg.pinv(design, rcond=cutoff), target)
        ok &= finite & np.isfinite(solution).all(axis=1)
        solution[~ok] = 0.0
        speed = np.clip(np.linalg.norm(solution[:, :3], axis=1), 1.0, 40.0)
        a = np.stack([solution[:, 3], np.zeros(n_sets), solution[:, 4]], axis=1)
        positions = _track_positions(solution[:, :3], a, t_s, p0_m=p0_m, drag_per_m=drag_per_m)
        weight = 1.0 / np.maximum(np.linalg.norm(positions - camera.position_m, axis=2), 0.1)
    return solution[:, :3].copy(), a, ok


def _track_positions(
    v: FloatArray, a: FloatArray, t_s: FloatArray, *, p0_m: FloatArray, drag_per_m: float
) -> FloatArray:
    """TrackModel.position_at for H tracks (v, a (H, 3)) at times t_s ((H, K) or (K,)):
    (H, K, 3)."""
    t = np.broadcast_to(np.maximum(t_s, 0.0), (v.shape[0], np.shape(t_s)[-1]))
    kv = drag_per_m * np.linalg.norm(v, axis=1)
    safe = np.where(kv > 1e-9, kv, 1.0)[:, None]
    tau = np.where(kv[:, None] > 1e-9, np.log1p(safe * t) / safe, t)
    out: FloatArray = p0_m + tau[..., None] * v[:, None] + 0.5 * (t * t)[..., None] * a[:, None]
    return out


def _skew(d: FloatArray) -> FloatArray:
    """(K, 3, 3) matrices of d x . for vectors d (K, 3)."""
    out = np.zeros((d.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -d[:, 2], d[:, 1]
    out[:, 1, 0], out[:, 1, 2] = d[:, 2], -d[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -d[:, 1], d[:, 0]
    return out


def track_residuals(camera: Camera, model: TrackModel, blobs: Blobs) -> FloatArray:
    """(B,) pixel distance of each blob from the model's projection at its time (inf behind)."""
    uv, depth = camera.project(model.position_at(blobs.t_s))
    out: FloatArray = np.where(depth > 0, np.hypot(*(uv - blobs.uv_px).T), np.inf)
    return out


def gate_px(blobs: Blobs, *, base_px: float, per_radius: float) -> FloatArray:
    """(B,) inlier gate of each blob: base_px plus per_radius times its radius."""
    out: FloatArray = base_px + per_radius * blobs.radius_px
    return out


def best_per_window(blobs: Blobs, residual: FloatArray, gate: FloatArray) -> IntArray:
    """Indices of the inliers (residual <= gate), at most one per window (the closest)."""
    ok = np.flatnonzero(residual <= gate)
    if ok.size == 0:
        return ok.astype(np.int64)
    order = ok[np.lexsort((residual[ok], blobs.window[ok]))]
    first = np.ones(order.size, dtype=bool)
    first[1:] = blobs.window[order][1:] != blobs.window[order][:-1]
    out: IntArray = order[first].astype(np.int64)
    return out


def ransac_track(
    camera: Camera,
    blobs: Blobs,
    *,
    p0_m: FloatArray,
    drag_per_m: float,
    rng: np.random.Generator,
) -> tuple[TrackModel | None, IntArray]:
    """The track explaining the most windows, refitted on its inliers; and those inliers.

    Hypotheses come from 4 blobs, one from each quarter of the windows with blobs; a blob is an inlier within 6 px plus
    half its radius, then, after refits, 3 px plus a quarter of its radius.
    """
    empty = np.zeros(0, dtype=np.int64)
    windows = np.unique(blobs.window)
    if windows.size < _RANSAC_SAMPLE + 2:
        return None, empty
    loose = gate_px(blobs, base_px=6.0, per_radius=0.5)
    by_window = [np.flatnonzero(blobs.window == w) for w in windows]
    groups = np.array_split(np.arange(windows.size), _RANSAC_SAMPLE)
    picks = np.empty((_RANSAC_ITERATIONS, _RANSAC_SAMPLE), dtype=np.int64)
    for h in range(_RANSAC_ITERATIONS):
        # One window from each quarter of the track's time: spread samples pin the curve.
        chosen = [int(rng.choice(group)) for group in groups]
        picks[h] = [rng.choice(by_window[c]) for c in chosen]
    v, a, ok = _solve_tracks(
        camera, blobs.t_s[picks], blobs.uv_px[picks], p0_m=p0_m, drag_per_m=drag_per_m
    )
    ok &= v[:, 1] < 0
    if not ok.any():
        return None, empty
    # Every hypothesis's windows with a blob within the loose gate; the first of the most.
    positions = _track_positions(v[ok], a[ok], blobs.t_s, p0_m=p0_m, drag_per_m=drag_per_m)
    uv, depth = camera.project(positions.reshape(-1, 3))
    residual = np.hypot(*(uv - np.tile(blobs.uv_px, (positions.shape[0], 1))).T)
    near = (depth > 0) & (residual <= np.tile(loose, positions.shape[0]))
    seen = np.zeros((positions.shape[0], blobs.windows + 1), dtype=bool)
    rows = np.repeat(np.arange(positions.shape[0]), len(blobs))
    seen[rows[near], np.tile(blobs.window, positions.shape[0])[near]] = True
    best = int(np.argmax(seen.sum(axis=1)))
    h = int(np.flatnonzero(ok)[best])
    model = TrackModel(p0_m=p0_m, v_mps=v[h].copy(), a_mps2=a[h].copy(), drag_per_m=drag_per_m)
    inliers = best_per_window(blobs, track_residuals(camera, model, blobs), loose)
    for base, per in ((6.0, 0.5), (4.0, 0.35), (3.0, 0.25)):
        refit = solve_track(
            camera, blobs.t_s[inliers], blobs.uv_px[inliers], p0_m=p0_m, drag_per_m=drag_per_m
        )
        if refit is None:
            break
        model = refit
        inliers = best_per_window(
            blobs,
            track_residuals(camera, model, blobs),
            gate_px(blobs, base_px=base, per_radius=per),
        )
        if inliers.size < _RANSAC_SAMPLE:
            return None, empty
    return model, inliers
