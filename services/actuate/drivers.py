"""The rail drivers behind one interface: the simulated rail, or the Festo controller on GPIO.

The actuate service talks only to a `Rail`; `make_rail` picks the driver from
`actuate.driver`. Times are seconds on the rig clock (the host's wall clock).
"""

from __future__ import annotations

from typing import Protocol

from services.actuate.planner import FloatArray
from services.actuate.records import PositionRecords
from services.actuate.sim_rail import SimRail
from shared.config import RigConfig


class Rail(Protocol):
    """What the actuate service needs of a rail."""

    @property
    def records(self) -> PositionRecords:
        """The position-record table the rail is commanded with."""
        ...

    def command(self, index: int, t_s: float, *, hold_s: float = 0.0) -> object:
        """Start the one-shot move to record `index` at t_s, holding the target at least until
        t_s + hold_s before the return delay; RailBusyError while busy."""
        ...

    def state_at(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity and acceleration of the carriage at the times t_s."""
        ...

    @property
    def halted(self) -> bool:
        """True from a `halt` until its `release`: every command is refused meanwhile."""
        ...

    def halt(self, t_s: float) -> object:
        """Stop the carriage now (the e-stop, the watchdog) and refuse commands until released."""
        ...

    def release(self, t_s: float) -> object:
        """Lift a halt: the carriage goes back to the centre, then takes commands again."""
        ...


def make_rail(config: RigConfig) -> Rail:
    """The rail `actuate.driver` names."""
    if config.actuate.driver == "festo":
        from services.actuate.festo import FestoRail

        return FestoRail(config.rail, config.festo)
    return SimRail(config.rail)
