"""Every zenoh key expression, in one place, scoped by rig: `evcatcher/<rig>/...`."""

from __future__ import annotations

import re
from dataclasses import dataclass

from shared.errors import EvcatcherError

_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


@dataclass(frozen=True)
class Keys:
    """The key expressions of one rig."""

    rig: str

    def __post_init__(self) -> None:
        if not _NAME.match(self.rig):
            raise EvcatcherError(f"rig name {self.rig!r} must be letters, digits, '-' or '_'")

    @property
    def root(self) -> str:
        return f"evcatcher/{self.rig}"

    # sensor -> infer, estimate, viz
    @property
    def shot_start(self) -> str:
        return f"{self.root}/sensor/shot_start"

    @property
    def behi(self) -> str:
        return f"{self.root}/sensor/behi"

    # infer -> estimate, viz
    @property
    def prediction(self) -> str:
        return f"{self.root}/infer/prediction"

    # estimate -> viz
    @property
    def estimate(self) -> str:
        return f"{self.root}/estimate/estimate"

    # estimate -> actuate: the only key that moves the rail
    @property
    def rail_command(self) -> str:
        return f"{self.root}/actuate/command"

    # estimate -> actuate: "the commander is alive"; the actuator's watchdog holds without it
    @property
    def heartbeat(self) -> str:
        return f"{self.root}/actuate/heartbeat"

    # actuate -> everyone
    @property
    def rail_state(self) -> str:
        return f"{self.root}/actuate/state"

    # actuate's queryable: the position records and their move times
    @property
    def rail_table(self) -> str:
        return f"{self.root}/actuate/table"

    # any authorised peer -> actuate
    @property
    def estop(self) -> str:
        return f"{self.root}/actuate/estop"

    # demo -> simulated launcher
    @property
    def fire(self) -> str:
        return f"{self.root}/sim/fire"

    # simulator -> judge, viz (never seen by the perception services)
    @property
    def truth(self) -> str:
        return f"{self.root}/sim/truth"

    @property
    def result(self) -> str:
        return f"{self.root}/sim/result"

    @property
    def stats(self) -> str:
        return f"{self.root}/stats/*"

    def stats_of(self, service: str) -> str:
        return f"{self.root}/stats/{service}"

    @property
    def alive(self) -> str:
        """Liveliness tokens of every service of the rig."""
        return f"{self.root}/alive/**"

    def alive_of(self, service: str, host: str) -> str:
        if not _NAME.match(host):
            raise EvcatcherError(f"host name {host!r} must be letters, digits, '-' or '_'")
        return f"{self.root}/alive/{service}/{host}"

    @property
    def all(self) -> str:
        return f"{self.root}/**"
