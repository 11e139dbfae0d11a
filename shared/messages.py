"""Every message the services exchange. Times: `*_us` on the rig's event clock (microseconds),
`*_ns` on the host's wall clock (time.time_ns), so per-stage latency is a difference of `_ns`
stamps taken on one host (or on hosts whose clocks are synchronised, see deploy/README.md).
"""

from __future__ import annotations

import itertools
from typing import Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.config import TriggerMode
from shared.wire import Message


class Stamps(BaseModel):
    """Wall-clock time (ns) at which a shot's data left each stage; 0 = not reached yet."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    event_ns: int = Field(0, ge=0)  # the last event of the window reached the sensor
    behi_ns: int = Field(0, ge=0)  # the BEHI was published
    predict_ns: int = Field(0, ge=0)  # the prediction was published
    estimate_ns: int = Field(0, ge=0)  # the estimate (and decision) was made
    command_ns: int = Field(0, ge=0)  # the rail command was published
    # A decision that fell due at a time rather than on a message (a deadline commit): that
    # time. Not a stage: the command goes out after both it and the last prediction.
    due_ns: int = Field(0, ge=0)

    def latencies_ms(self) -> dict[str, float]:
        """Per-stage latency between consecutive reached stages, in milliseconds."""
        stages = [
            ("event", self.event_ns),
            ("behi", self.behi_ns),
            ("predict", self.predict_ns),
            ("estimate", self.estimate_ns),
            ("command", self.command_ns),
        ]
        reached = [(name, t) for name, t in stages if t > 0]
        return {f"{a}->{b}": (tb - ta) / 1e6 for (a, ta), (b, tb) in itertools.pairwise(reached)}


class ShotStart(Message):
    """A shot began: the launcher's trigger pulse (or the software trigger) fired."""

    schema_name = "shot_start"
    shot_id: int = Field(ge=0)
    trigger_us: int
    source: Literal["hardware", "software", "sim"]
    wall_ns: int = Field(ge=0)


class Behi(Message):
    """One Binary Event History Image, bit-packed (np.packbits, row-major, C*H*W bits).

    `channels` is `BehiSettings.channels`, in the order of `BehiSettings.channel_names`:
    channel 0 is the crop, then the whole sensor (`behi.full_view`), then the crop's recent
    events, one channel per age of `behi.recent_s`, all at width_px x height_px.
    """

    schema_name = "behi"
    shot_id: int = Field(ge=0)
    index: int = Field(ge=0)  # 0, 1, ... every BehiSettings.period_s after the trigger
    start_us: int  # first event time the image may hold
    end_us: int  # the window closed here (exclusive)
    t_us: int  # timestamp of the last event in the image (end_us - 1 if none)
    elapsed_s: float = Field(ge=0)
    n_events: int = Field(ge=0)
    width_px: int = Field(gt=0, le=4096)
    height_px: int = Field(gt=0, le=4096)
    channels: int = Field(1, ge=1, le=8)
    bits: bytes
    stamps: Stamps = Stamps()

    @model_validator(mode="after")
    def _sizes(self) -> Behi:
        expected = (self.channels * self.width_px * self.height_px + 7) // 8
        if len(self.bits) != expected:
            raise ValueError(
                f"bits hold {len(self.bits)} bytes, a {self.channels}x{self.width_px}x"
                f"{self.height_px} BEHI needs {expected}"
            )
        if not self.start_us <= self.end_us:
            raise ValueError("start_us is after end_us")
        return self

    def images(self) -> npt.NDArray[np.uint8]:
        """The (channels, height_px, width_px) uint8 0/1 images from the packed bits."""
        count = self.channels * self.width_px * self.height_px
        bits = np.unpackbits(np.frombuffer(self.bits, dtype=np.uint8), count=count)
        return bits.reshape(self.channels, self.height_px, self.width_px)


class Prediction(Message):
    """The network's output for one BEHI.

    Version 2 adds `sigma_ttc_s` and `presence`; a version 1 message reads as a model
    without a presence head (no TTC sigma, presence 1).
    """

    schema_name = "prediction"
    schema_version = 2
    older_versions = (1,)
    shot_id: int = Field(ge=0)
    index: int = Field(ge=0)
    t_us: int
    elapsed_s: float = Field(ge=0)
    x_m: float = Field(ge=-10, le=10)
    sigma_m: float = Field(gt=0, le=10)
    ttc_s: float = Field(ge=-10, le=10)
    stamps: Stamps = Stamps()
    # The TTC's sigma (calibrated), None from a model without one.
    sigma_ttc_s: float | None = Field(None, gt=0, le=10)
    # Probability that the BEHI shows an incoming ball; 1 from a model without a presence head.
    presence: float = Field(1.0, ge=0, le=1)


class Track(Message):
    """The ball's flight fitted to its image so far (the sensor's track stage, `[track]`):
    its impact with the rail plane and the fit's standard errors."""

    schema_name = "track"
    shot_id: int = Field(ge=0)
    as_of_us: int  # the fit saw the events before this time
    t_impact_us: int
    t_std_s: float = Field(gt=0, le=10)
    x_impact_m: float = Field(ge=-10, le=10)
    x_std_m: float = Field(gt=0, le=10)
    windows: int = Field(ge=0)  # the 2 ms windows whose blob the fit used
    rms_px: float = Field(ge=0)
    wall_ns: int = Field(ge=0)  # published (host wall clock)


class Estimate(Message):
    """The impact estimate after the latest prediction; `committed` on the deciding one."""

    schema_name = "estimate"
    shot_id: int = Field(ge=0)
    x_impact_m: float = Field(ge=-10, le=10)
    t_impact_us: int
    # The fitted line x = b0 + b1 (t - origin): for the dashboard.
    origin_us: int
    b0_m: float = Field(ge=-100, le=100)
    b1_mps: float = Field(ge=-1000, le=1000)
    std_m: float = Field(ge=0)
    n_predictions: int = Field(ge=0)
    committed: bool
    reason: str = Field(max_length=200)
    mode: TriggerMode
    stamps: Stamps = Stamps()


class RailCommand(Message):
    """The one-shot rail move towards target_x_m (actuate picks the nearest position record)."""

    schema_name = "rail_command"
    shot_id: int = Field(ge=0)
    target_x_m: float = Field(ge=-10, le=10)
    issued_us: int  # rig event-clock time of the decision
    issued_ns: int = Field(ge=0)  # wall clock, for the staleness check
    kind: Literal["catch", "hold", "centre"] = "catch"
    reason: str = Field(max_length=200)
    # The estimated impact, in seconds after the decision: the carriage holds the target at
    # least this long before its return delay starts (a slow ball arrives after the move ends).
    hold_s: float = Field(0.0, ge=0, le=10)
    stamps: Stamps = Stamps()


class RailState(Message):
    """Where the carriage is."""

    schema_name = "rail_state"
    t_us: int
    x_m: float
    v_mps: float
    moving: bool
    shot_id: int = Field(-1, ge=-1)
    target_x_m: float | None = None
    record_index: int = Field(-1, ge=-1)
    halted: bool = False
    # A shot is in progress (moving, holding for the ball, or returning): a command now is
    # refused as busy, even with the carriage still at the centre.
    busy: bool = False


class RailTable(Message):
    """The rail's position records and the time each move from the centre takes.

    Served by actuate on `Keys.rail_table`, so the estimate service knows the rail's
    deadline without importing the planner.
    """

    schema_name = "rail_table"
    targets_m: list[float] = Field(min_length=1, max_length=1024)
    move_s: list[float] = Field(min_length=1, max_length=1024)
    command_latency_s: float = Field(ge=0)
    half_span_m: float = Field(gt=0)
    net_width_m: float = Field(gt=0)

    @model_validator(mode="after")
    def _lengths(self) -> RailTable:
        if len(self.targets_m) != len(self.move_s):
            raise ValueError("targets_m and move_s differ in length")
        return self


class EStop(Message):
    """Halt the rail now; with `release`, lift the halt (the carriage returns to the centre)."""

    schema_name = "estop"
    reason: str = Field(max_length=200)
    sender: str = Field(max_length=64)
    wall_ns: int = Field(ge=0)
    release: bool = False


class Heartbeat(Message):
    """The estimate service is alive and its link to actuate works (the actuator's watchdog)."""

    schema_name = "heartbeat"
    sender: str = Field(max_length=64)
    wall_ns: int = Field(ge=0)


class FireShot(Message):
    """Ask the simulated launcher to fire shot `shot_id`, drawn from (seed, shot_id)."""

    schema_name = "fire_shot"
    shot_id: int = Field(ge=0)
    seed: int = Field(ge=0)


class ShotTruth(Message):
    """The simulator's ground truth of a shot, for the judge and the dashboard only."""

    schema_name = "shot_truth"
    shot_id: int = Field(ge=0)
    speed_mps: float
    impact_x_m: float
    impact_z_m: float
    impact_us: int
    trigger_us: int


class ShotResult(Message):
    """The judge's verdict on one shot."""

    schema_name = "shot_result"
    shot_id: int = Field(ge=0)
    caught: bool
    reason: str = Field(max_length=200)
    carriage_x_m: float
    impact_x_m: float
    target_x_m: float | None
    estimate_x_m: float | None


class ServiceStats(Message):
    """A service's counters, published once a second (and read by `evcatcher status`)."""

    schema_name = "service_stats"
    service: str = Field(max_length=32)
    host: str = Field(max_length=64)
    wall_ns: int = Field(ge=0)
    received: dict[str, int]
    published: dict[str, int]
    malformed: dict[str, int]
    dropped: dict[str, int]
    latency_ms_p50: dict[str, float]
    # The service's process and the launcher that started it (0: none), so that a launcher
    # tells its own services from strangers publishing under the same name.
    pid: int = Field(0, ge=0)
    launcher_pid: int = Field(0, ge=0)


# Every message type by its schema name: what a recording's schemas and a replay's payloads are
# looked up in (evcatcher/recording.py). Keep it last: a class defined below it is missing.
MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.schema_name: cls for cls in Message.__subclasses__() if cls.__module__ == __name__
}
