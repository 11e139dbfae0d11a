"""Did the net catch the ball? The rule, for whoever knows where the ball crossed and where the
carriage was then: the simulated rail's judge (services/actuate/judge.py) and the
auto-labeller's check of a recorded shot's verdict (services/sensor/dataset/autolabel.py).

The ball is caught when the whole sphere passes inside the net's opening as it crosses the
rail plane (y = 0): the opening is net_width_m wide, centred on the carriage, and spans
net_bottom_z_m .. net_bottom_z_m + net_height_m. Along x, "left" is towards -x in the world
frame (see shared/config/physics.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from shared.config import BallSettings, RailSettings
from shared.errors import EvcatcherError

# A ball exactly on the rim limit is caught; this absorbs the rounding of computing that
# limit (e.g. 0.12 - 0.02) and is far below anything physical.
_EDGE_TOLERANCE_M = 1e-9


@dataclass(frozen=True)
class CatchResult:
    """The verdict on one ball."""

    caught: bool
    # "caught", or "missed: ..." naming every reason.
    reason: str
    # Ball x minus carriage x at the crossing; positive: the ball passed right of centre.
    offset_x_m: float
    carriage_x_m: float
    impact_t_s: float


def _impact_point(ball_impact_m: npt.ArrayLike) -> tuple[float, float]:
    point = np.asarray(ball_impact_m, dtype=np.float64)
    if point.shape != (3,):
        raise EvcatcherError(f"ball_impact_m must have shape (3,), got {point.shape}")
    if not np.isfinite(point).all():
        raise EvcatcherError(f"ball_impact_m must be finite, got {point.tolist()}")
    return float(point[0]), float(point[2])


def judge(
    *,
    ball_impact_m: npt.ArrayLike,
    impact_t_s: float,
    carriage_x_m: float,
    rail: RailSettings,
    ball: BallSettings,
) -> CatchResult:
    """Judge one ball from where it crosses the rail plane and where the carriage is then.

    ball_impact_m: shape (3,) float, the ball centre (x, y, z) in metres as it crosses
    y = 0 (y itself is not used). carriage_x_m: the carriage position at impact_t_s.
    """
    x_m, z_m = _impact_point(ball_impact_m)
    if not (math.isfinite(impact_t_s) and math.isfinite(carriage_x_m)):
        raise EvcatcherError(
            f"impact_t_s ({impact_t_s}) and carriage_x_m ({carriage_x_m}) must be finite"
        )
    r = ball.radius_m
    offset_x_m = x_m - carriage_x_m
    reasons: list[str] = []
    if z_m > rail.net_bottom_z_m + rail.net_height_m - r + _EDGE_TOLERANCE_M:
        reasons.append("ball above the net")
    elif z_m < rail.net_bottom_z_m + r - _EDGE_TOLERANCE_M:
        reasons.append("ball below the net")
    if abs(offset_x_m) > rail.net_width_m / 2.0 - r + _EDGE_TOLERANCE_M:
        side = "left" if offset_x_m > 0 else "right"
        reasons.append(f"carriage {abs(offset_x_m) * 1e3:.0f} mm {side} of the ball")
    return CatchResult(
        caught=not reasons,
        reason="caught" if not reasons else "missed: " + "; ".join(reasons),
        offset_x_m=offset_x_m,
        carriage_x_m=float(carriage_x_m),
        impact_t_s=float(impact_t_s),
    )
