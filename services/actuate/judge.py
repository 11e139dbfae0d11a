"""Did the net catch the ball, on the simulated rail?

The carriage position is the one the simulated rail has at the moment the ball crosses the
rail plane, moving or not (docs/paper.md, contradiction 5: never a shortcut such as "the rail
reached its target"); the rule itself is shared/catch.py. The simulated rail offers this as
its `judge_catch` (services/actuate/rails/sim.py).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

from services.actuate.planner import FloatArray
from shared.catch import CatchResult, judge
from shared.config import BallSettings, RailSettings


class PlannedCarriage(Protocol):
    """A rail whose carriage position is known at any time (the simulated rail's plan)."""

    @property
    def settings(self) -> RailSettings: ...
    def position_at(self, t_s: npt.ArrayLike) -> FloatArray: ...


def judge_shot(
    *,
    rail: PlannedCarriage,
    ball_impact_m: npt.ArrayLike,
    impact_t_s: float,
    ball: BallSettings,
) -> CatchResult:
    """Judge one ball against a rail's planned carriage, read at impact_t_s.

    ball_impact_m: shape (3,) float, the ball centre in metres as it crosses y = 0.
    """
    carriage_x_m = float(rail.position_at(np.array([impact_t_s], dtype=np.float64))[0])
    return judge(
        ball_impact_m=ball_impact_m,
        impact_t_s=impact_t_s,
        carriage_x_m=carriage_x_m,
        rail=rail.settings,
        ball=ball,
    )
