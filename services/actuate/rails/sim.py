"""The simulated rail (`actuate.driver = "sim"`): the planned motion, with no hardware.

The carriage is exactly where its plan (services/actuate/rails/plan.py) puts it, so this is
the one driver that can judge a simulated ball: its `catch_judge` reads the carriage at the
instant the ball crosses the rail plane (services/actuate/judge.py).
"""

from __future__ import annotations

import numpy.typing as npt

from services.actuate.judge import judge_shot
from services.actuate.rails.base import CatchJudge
from services.actuate.rails.plan import RailPlan
from shared.catch import CatchResult
from shared.config import BallSettings, RigConfig


class SimRail(RailPlan):
    """The simulated carriage: at rest at the centre until commanded; judges its own shots."""

    @property
    def catch_judge(self) -> CatchJudge:
        """The rail itself: it knows where its carriage is at every instant."""
        return self

    def judge_catch(
        self, *, ball_impact_m: npt.ArrayLike, impact_t_s: float, ball: BallSettings
    ) -> CatchResult:
        """Whether the net caught a ball crossing the rail plane at ball_impact_m at impact_t_s.

        ball_impact_m: shape (3,) float, the ball centre (x, y, z) in metres at y = 0.
        """
        return judge_shot(rail=self, ball_impact_m=ball_impact_m, impact_t_s=impact_t_s, ball=ball)

    def open(self) -> None:
        """Nothing to take: the simulated carriage starts at rest at the centre."""

    def close(self) -> None:
        """Nothing to let go."""


def from_config(config: RigConfig) -> SimRail:
    """The simulated rail of a rig (its `[rail]` settings)."""
    return SimRail(config.rail)
