"""What every rail driver is: the `Rail` protocol, its errors and its command checks.

The actuate service talks only to a `Rail` (services/actuate/rails/registry.py builds the
one `actuate.driver` names). Times are seconds on the rig clock (the host's wall clock).

A rail's life: `open()` takes the hardware (lines, enable, homing), `command` sends one-shot
moves, `centre` sends the carriage back early, `halt` / `release` are the e-stop and the
watchdog, `close()` lets the hardware go. A driver that can tell whether a simulated ball
was caught offers a `catch_judge`; a real rail has none (only the simulator knows where
its ball went).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy.typing as npt

from services.actuate.planner import FloatArray
from services.actuate.records import PositionRecords
from shared.catch import CatchResult
from shared.config import BallSettings, RailSettings
from shared.errors import EvcatcherError


class RailBusyError(EvcatcherError):
    """A command came while the rail was still busy with the previous shot."""


class RailHaltedError(RailBusyError):
    """A command came while the rail was halted (e-stop or watchdog) and not yet released."""


def check_time(t_s: float) -> float:
    """A command's time (s); EvcatcherError unless finite (every rail driver)."""
    if not math.isfinite(t_s):
        raise EvcatcherError(f"rail command time must be finite, got {t_s}")
    return float(t_s)


def check_hold(hold_s: float) -> float:
    """A command's hold (s after it, see `Rail.command`); EvcatcherError unless >= 0."""
    if not (math.isfinite(hold_s) and hold_s >= 0):
        raise EvcatcherError(f"rail hold_s must be finite and >= 0, got {hold_s}")
    return float(hold_s)


class CatchJudge(Protocol):
    """A rail that can tell whether a (simulated) ball was caught."""

    def judge_catch(
        self, *, ball_impact_m: npt.ArrayLike, impact_t_s: float, ball: BallSettings
    ) -> CatchResult:
        """The verdict on a ball crossing the rail plane at ball_impact_m (shape (3,), metres)
        at rig time impact_t_s, read against the carriage at that instant."""
        ...


class Rail(Protocol):
    """What the actuate service needs of a rail driver."""

    @property
    def records(self) -> PositionRecords:
        """The position-record table the rail is commanded with."""
        ...

    @property
    def settings(self) -> RailSettings:
        """The rail's settings."""
        ...

    @property
    def catch_judge(self) -> CatchJudge | None:
        """The judge of simulated balls, where the driver has one (the simulated rail)."""
        ...

    def open(self) -> None:
        """Take the hardware and bring the carriage to rest at the centre; a no-op when open."""
        ...

    def close(self) -> None:
        """Switch every output off and let the hardware go; a no-op when closed."""
        ...

    def command(self, index: int, t_s: float, *, hold_s: float = 0.0) -> object:
        """Start the one-shot move to record `index` at t_s, holding the target at least until
        t_s + hold_s before the return delay; RailBusyError while busy."""
        ...

    def centre(self, t_s: float) -> None:
        """Send the carriage back to the centre at t_s instead of after the return delay.

        RailBusyError while a move that cannot be cut short still runs (the shot then
        returns as planned); a no-op while halted (the release brings it back).
        """
        ...

    def state_at(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity and acceleration of the carriage at the times t_s.

        t_s: shape (K,) float seconds; each result (K,) float64.
        """
        ...

    @property
    def halted(self) -> bool:
        """True from a `halt` until its `release`: every command is refused meanwhile."""
        ...

    @property
    def busy_until_s(self) -> float:
        """When the carriage is next back at rest at the centre with its shot over (-inf if
        never commanded, inf while halted): a command before then is refused as busy. A move
        to the centre record holds there until the ball is due, so "at the centre and still"
        is not "free"."""
        ...

    def halt(self, t_s: float) -> object:
        """Stop the carriage now (the e-stop, the watchdog) and refuse commands until released."""
        ...

    def release(self, t_s: float) -> object:
        """Lift a halt: the carriage goes back to the centre, then takes commands again."""
        ...
