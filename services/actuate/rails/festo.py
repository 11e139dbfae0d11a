"""The Festo CMMP-AS rail driver (`actuate.driver = "festo"`): position records picked on GPIO
lines (libgpiod v2).

The controller holds the position-record table (services/actuate/records.py, generated from
the planner settings; records `first_record ..` in table order) and drives to a record when
its start input rises. A move is therefore:

1. the record number goes out in binary on `record_bit_lines` (least significant bit first),
2. after `settle_s` the start strobe rises and is held `strobe_s`,
3. the controller acknowledges by dropping motion complete (MC) and raises it on arrival,
4. the bits are held until MC is back, then cleared.

After a shot the driver sends the centre record `rail.return_delay_s` after the planned
arrival or the expected impact (`hold_s`), whichever is later, as the simulated rail
returns, and takes no new shot until MC says it is back.
Wiring and what was (and was not) confirmed about the CMMP-AS inputs: docs/wiring.md.
Requesting, reading and writing the lines: services/actuate/rails/festo_lines.py.

The CMMP-AS reports no position over these lines, so `state_at` is the planned motion of the
commanded records (services/actuate/rails/plan.py, the plan the simulated rail runs), not a
measurement; MC only confirms that a move ended, within the planned time plus
`motion_timeout_s` or the driver faults.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from services.actuate.planner import FloatArray
from services.actuate.rails.base import (
    CatchJudge,
    RailBusyError,
    RailHaltedError,
    check_hold,
    check_time,
)
from services.actuate.rails.festo_lines import FestoError, FestoLines, load_gpiod
from services.actuate.rails.plan import RailPlan, RailShot
from services.actuate.records import PositionRecords
from shared.config import ConfigError, FestoSettings, RailSettings, RigConfig, settings_as

log = logging.getLogger("evcatcher.actuate.festo")

# Slices of a wait on edge events, so a halt or close is noticed within this.
_POLL_S = 0.02
# How long halt and close wait for the background follower to notice.
_JOIN_S = 2.0


class FestoTimeoutError(FestoError):
    """Motion complete did not drop or come back in time."""


class _InterruptedError(Exception):
    """A halt or close cut a sequence short (not an error of the controller)."""


def record_bits(record: int, width: int) -> tuple[int, ...]:
    """Record number as `width` bits, least significant first; FestoError if it does not fit."""
    if not 0 <= record < 1 << width:
        raise FestoError(f"record {record} does not fit in {width} record bit lines")
    return tuple((record >> bit) & 1 for bit in range(width))


@dataclass(frozen=True)
class ControllerRecord:
    """One position record as it is entered in the controller (FCT) and selected on GPIO."""

    record: int
    target_m: float
    # The planned move from the centre (the controller must use rail.max_* limits).
    move_s: float
    bits: tuple[int, ...]


def controller_records(records: PositionRecords, festo: FestoSettings) -> list[ControllerRecord]:
    """The table to enter into the controller: record number, target, move time, bit pattern."""
    width = len(festo.record_bit_lines)
    return [
        ControllerRecord(
            record=festo.first_record + index,
            target_m=records.target_m(index),
            move_s=records.move(index).duration_s,
            bits=record_bits(festo.first_record + index, width),
        )
        for index in range(records.count)
    ]


@dataclass(frozen=True)
class _Follow:
    """What the background follower of one shot waits for, on the monotonic clock."""

    record: int
    mc_was_active: bool
    ack_deadline_s: float
    done_deadline_s: float
    # When to strobe the centre record (None: the shot was to the centre).
    return_strobe_s: float | None
    return_duration_s: float


class FestoRail:
    """A CMMP-AS axis behind the `Rail` protocol of services/actuate/rails/base.py.

    Construction checks the settings only (ConfigError); `open()` requests the lines,
    enables the controller and runs `festo.startup`.
    """

    def __init__(
        self, rail: RailSettings, festo: FestoSettings, *, gpiod_module: Any | None = None
    ) -> None:
        self._rail = rail
        self._festo = festo
        self._records = PositionRecords(rail)
        self._plan = RailPlan(rail, self._records)
        self._check_settings()
        self._gpiod_module = gpiod_module
        self._requested: FestoLines | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self._fault: FestoError | None = None
        # Halted (refusing) from halt() until release(); the carriage is reported frozen
        # where the plan had it at the halt until it is centred again.
        self._halted_at_s: float | None = None
        self._frozen: tuple[float, float] | None = None
        self._closed = False

    def open(self) -> None:
        """Request the lines, enable the controller, wait for ready, then `actuate.startup`.

        A no-op when open; FestoError once closed. On any failure every output is switched
        off and the lines are released before the error goes up.
        """
        if self._requested is not None:
            return
        if self._closed:
            raise FestoError("the Festo rail is closed")
        # _check_settings made sure the lines FestoLines needs are set.
        self._requested = FestoLines(self._festo, load_gpiod(self._gpiod_module))
        try:
            self._drive_enable()
            self._wait_ready()
            if self._festo.startup == "home":
                self.home()
            elif self._festo.startup == "centre":
                self.centre()
        except BaseException:
            self.close()
            raise

    @property
    def _lines(self) -> FestoLines:
        if self._requested is None:
            raise FestoError(
                "the Festo rail is closed" if self._closed else "the Festo rail is not open"
            )
        return self._requested

    # -- set-up ---------------------------------------------------------------------------

    def _check_settings(self) -> None:
        festo = self._festo
        missing = [
            name
            for name in ("start_line", "enable_line", "motion_complete_line")
            if getattr(festo, name) is None
        ]
        if not festo.record_bit_lines:
            missing.insert(0, "record_bit_lines")
        if missing:
            raise ConfigError(
                "actuate.driver = 'festo' needs actuate."
                + ", actuate.".join(missing)
                + " (line offsets on actuate.chip_path, see docs/wiring.md)"
            )
        width = len(festo.record_bit_lines)
        last = festo.first_record + self._records.count - 1
        if last >= 1 << width:
            raise ConfigError(
                f"actuate.record_bit_lines: {width} lines select records 0 .. {(1 << width) - 1}, "
                f"but the table needs records {festo.first_record} .. {last} "
                f"(actuate.first_record + {self._records.count} records from "
                f"rail.target_spacing_m={self._rail.target_spacing_m} over "
                f"+-{self._rail.half_span_m} m); add a line or widen the spacing"
            )
        if festo.first_record <= festo.homing_record <= last:
            raise ConfigError(
                f"actuate.homing_record {festo.homing_record} is inside the table's records "
                f"{festo.first_record} .. {last}"
            )

    # -- controller inputs and enable -----------------------------------------------------

    def _check_error_line(self) -> None:
        offset = self._festo.error_line
        if offset is not None and self._lines.read(offset):
            raise FestoError(
                f"the controller reports an error (actuate.error_line {offset} is active): read "
                "the CMMP-AS display or FCT's error log, acknowledge the error, then restart"
            )

    def _drive_enable(self) -> None:
        run = {self._lines.enable_line: True}
        if self._festo.stop_line is not None:
            run[self._festo.stop_line] = True
        self._lines.set(run)

    def _wait_ready(self) -> None:
        festo = self._festo
        if festo.ready_line is not None:
            deadline = time.monotonic() + festo.ready_timeout_s
            while not self._lines.read(festo.ready_line):
                if time.monotonic() >= deadline:
                    raise FestoError(
                        f"the controller is not ready {festo.ready_timeout_s:g} s after enable "
                        f"(actuate.ready_line {festo.ready_line} stayed inactive): check its 24 V "
                        "supply, the output-stage enable input and its display"
                    )
                if self._stop.wait(0.01):
                    raise _InterruptedError
        self._check_error_line()

    # -- one record -----------------------------------------------------------------------

    def _start(self, record: int) -> tuple[bool, float]:
        """Record bits, settle, strobe; returns (MC active before, strobe rise monotonic s)."""
        festo = self._festo
        lines = self._lines
        lines.drain()
        self._check_error_line()
        mc_was_active = lines.read(lines.mc_line)
        bit_lines = lines.record_bit_lines
        bits = record_bits(record, len(bit_lines))
        levels = {offset: bool(bit) for offset, bit in zip(bit_lines, bits, strict=True)}
        if lines.set_unless(levels, self._stop) is None:
            raise _InterruptedError
        if self._stop.wait(festo.settle_s):
            raise _InterruptedError
        rise_s = lines.set_unless({lines.start_line: True}, self._stop)
        if rise_s is None:
            raise _InterruptedError
        self._stop.wait(festo.strobe_s)
        lines.set({lines.start_line: False})
        if self._stop.is_set():
            raise _InterruptedError
        return mc_was_active, rise_s

    def _await_complete(
        self, record: int, *, mc_was_active: bool, ack_deadline_s: float, done_deadline_s: float
    ) -> None:
        """Wait for MC to drop (unless it was already low), then to come back."""
        festo = self._festo
        lines = self._lines
        mc = lines.mc_line
        acked = not mc_was_active
        while True:
            deadline = done_deadline_s if acked else min(ack_deadline_s, done_deadline_s)
            now = time.monotonic()
            if now >= deadline:
                if not acked:
                    raise FestoTimeoutError(
                        f"record {record}: motion complete (actuate.motion_complete_line {mc}) did "
                        f"not drop within {festo.start_ack_timeout_s * 1e3:.0f} ms of the start "
                        "strobe: the controller did not take the record (not enabled, not "
                        "referenced, or the record/start lines are miswired)"
                    )
                raise FestoTimeoutError(
                    f"record {record}: motion complete (actuate.motion_complete_line {mc}) did "
                    f"not come back in time (the planned move plus actuate.motion_timeout_s = "
                    f"{festo.motion_timeout_s:g} s): the axis is blocked, lagging or stopped"
                )
            if self._stop.is_set():
                raise _InterruptedError
            if not lines.wait_edge_events(min(deadline - now, _POLL_S)):
                continue
            for event in lines.read_edge_events():
                rising = event.event_type == event.Type.RISING_EDGE
                if event.line_offset == festo.error_line and rising:
                    self._check_error_line()
                elif event.line_offset == mc:
                    if not rising:
                        acked = True
                    elif acked:
                        return

    def _move_now(self, record: int, *, timeout_s: float, what: str) -> None:
        """One record from start to motion complete, in the caller's thread."""
        mc_was_active, rise_s = self._start(record)
        self._await_complete(
            record,
            mc_was_active=mc_was_active,
            ack_deadline_s=rise_s + self._festo.start_ack_timeout_s,
            done_deadline_s=rise_s + timeout_s,
        )
        self._lines.set(dict.fromkeys(self._lines.record_bit_lines, False))
        log.info("%s: record %d done", what, record)

    # -- the Rail interface ---------------------------------------------------------------

    @property
    def records(self) -> PositionRecords:
        """The position-record table the controller holds (index i = record first_record + i)."""
        return self._records

    @property
    def settings(self) -> RailSettings:
        """The rail's settings."""
        return self._rail

    @property
    def catch_judge(self) -> CatchJudge | None:
        """None: only the simulator knows where a real ball went."""
        return None

    @property
    def festo(self) -> FestoSettings:
        """The controller's settings."""
        return self._festo

    @property
    def fault(self) -> FestoError | None:
        """The error that stopped the last shot, until centre() or home() clears it."""
        return self._fault

    @property
    def halted(self) -> bool:
        """Whether halt() dropped the enable (until release())."""
        return self._halted_at_s is not None

    @property
    def busy_until_s(self) -> float:
        """When the planned shot (or halt) is over, back at the centre (Rail protocol)."""
        return math.inf if self.halted else self._plan.busy_until_s

    def record_for(self, index: int) -> int:
        """The controller's record number for table index `index` (RecordIndexError outside)."""
        self._records.target_m(index)
        return self._festo.first_record + int(index)

    def _refuse_if_busy(self, what: str) -> None:
        if self._closed:
            raise FestoError("the Festo rail is closed")
        if self._halted_at_s is not None:
            raise RailHaltedError(
                f"rail halted at t={self._halted_at_s:.6f} s: {what} refused until release()"
            )
        if self._worker is not None and self._worker.is_alive():
            raise RailBusyError(
                f"rail busy: the controller has not reported the previous shot's moves "
                f"complete; {what} refused"
            )

    def command(self, index: int, t_s: float, *, hold_s: float = 0.0) -> RailShot:
        """Send record `index` at rig time t_s: bits, settle, strobe; the move is followed
        in the background (MC, then the return to the centre).

        Raises RecordIndexError for an index outside the table, and RailBusyError while the
        previous shot is not back at the centre, while halted, or once a previous move
        faulted (centre(), home() or release() clears the fault; `fault` says what it was).
        """
        entry_s = time.monotonic()
        t_s = check_time(t_s)
        hold_s = check_hold(hold_s)  # before any line moves
        with self._lock:
            self._refuse_if_busy(f"record index {index}")
            if self._fault is not None:
                # A busy refusal, so the service drops the shot and keeps running.
                raise RailBusyError(
                    f"rail faulted, refused until centre(), home() or release(): {self._fault}"
                )
            move = self._records.move(index)
            if t_s < self._plan.busy_until_s:
                raise RailBusyError(
                    f"rail busy at t={t_s:.6f} s: the previous shot ends at "
                    f"t={self._plan.busy_until_s:.6f} s; a shot is one command"
                )
            record = self._festo.first_record + int(index)
            try:
                mc_was_active, rise_s = self._start(record)
            except _InterruptedError:
                raise RailBusyError(f"rail halted while record {record} was being sent") from None
            # The plan starts at the strobe's rise, on the caller's clock.
            to_mono_s = entry_s - t_s
            shot = self._plan.command(index, rise_s - to_mono_s, hold_s=hold_s)
            latency_s = self._rail.command_latency_s
            returns = int(index) != self._records.centre_index
            follow = _Follow(
                record=record,
                mc_was_active=mc_was_active,
                ack_deadline_s=rise_s + self._festo.start_ack_timeout_s,
                done_deadline_s=shot.arrive_t_s + to_mono_s + self._festo.motion_timeout_s,
                return_strobe_s=(
                    shot.return_t_s + to_mono_s - latency_s - self._festo.settle_s
                    if returns
                    else None
                ),
                return_duration_s=latency_s + shot.return_move.duration_s,
            )
            self._worker = threading.Thread(
                target=self._follow, args=(follow,), name="festo-follow", daemon=True
            )
            self._worker.start()
        log.info("record %d (index %d, %.0f mm) started", record, index, move.target_x_m * 1e3)
        return shot

    def _follow(self, follow: _Follow) -> None:
        """The background half of a shot: MC, bits off, the centre record at its time."""
        festo = self._festo
        try:
            self._await_complete(
                follow.record,
                mc_was_active=follow.mc_was_active,
                ack_deadline_s=follow.ack_deadline_s,
                done_deadline_s=follow.done_deadline_s,
            )
            self._lines.set(dict.fromkeys(self._lines.record_bit_lines, False))
            if follow.return_strobe_s is None:
                return
            if self._stop.wait(max(0.0, follow.return_strobe_s - time.monotonic())):
                return
            self._move_now(
                festo.first_record + self._records.centre_index,
                timeout_s=follow.return_duration_s + festo.motion_timeout_s,
                what="return to centre",
            )
        except _InterruptedError:
            return
        except FestoError as error:
            self._fault = error
            log.error("rail fault: %s", error)
            self._lines.set(dict.fromkeys(self._lines.record_bit_lines, False))

    def state_at(self, t_s: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Planned carriage position, velocity and acceleration at rig times t_s.

        t_s: shape (K,) float seconds. Returns (pos_m, vel_mps, acc_mps2), each (K,) float64.
        The plan, not a measurement (the controller reports no position on GPIO); after a
        halt the carriage is reported still where the plan had it at the halt.
        """
        t = np.asarray(t_s, dtype=np.float64)
        with self._lock:
            pos, vel, acc = self._plan.state_at(t)
            if self._frozen is not None:
                after = t >= self._frozen[0]
                pos[after], vel[after], acc[after] = self._frozen[1], 0.0, 0.0
        return pos, vel, acc

    def position_at(self, t_s: npt.ArrayLike) -> FloatArray:
        """Planned position at rig times t_s: shape (K,) float seconds -> (K,) float64 metres."""
        return self.state_at(t_s)[0]

    def motion_complete(self) -> bool:
        """The controller's motion-complete output, read back now."""
        return self._lines.read(self._lines.mc_line)

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait until the last shot's background sequence has ended; False on timeout."""
        worker = self._worker
        if worker is not None:
            worker.join(timeout_s)
            return not worker.is_alive()
        return True

    def centre(self, t_s: float | None = None) -> None:
        """Drive to the centre record from wherever the axis is, and wait for MC.

        The controller reports no position, so this runs the centre record even at rest
        there. Clears a fault; the plan restarts at rest at the centre. RailBusyError while
        a shot is running (its return follows), RailHaltedError while halted;
        FestoTimeoutError when MC does not come back. t_s (rig time of the request) is only
        checked: the move starts now.
        """
        if t_s is not None:
            check_time(t_s)
        with self._lock:
            self._refuse_if_busy("centring")
            try:
                self._centre_now()
            except _InterruptedError:
                raise RailHaltedError("rail halted while centring") from None

    def _centre_now(self) -> None:
        worst_s = max(self._records.move(i).duration_s for i in (0, self._records.count - 1))
        self._move_now(
            self._festo.first_record + self._records.centre_index,
            timeout_s=self._rail.command_latency_s + worst_s + self._festo.motion_timeout_s,
            what="centre",
        )
        with self._lock:
            self._plan.reset()
            self._frozen = None
            self._fault = None

    def home(self) -> None:
        """Run the homing record (the controller references the axis), then centre().

        FestoTimeoutError when homing does not end within festo.homing_timeout_s.
        """
        with self._lock:
            self._refuse_if_busy("homing")
            try:
                self._move_now(
                    self._festo.homing_record,
                    timeout_s=self._festo.homing_timeout_s,
                    what="homing",
                )
            except _InterruptedError:
                raise RailHaltedError("rail halted while homing") from None
            self._fault = None
            self.centre()

    def halt(self, t_s: float) -> None:
        """Emergency stop: drop enable and the stop input now, record bits and strobe off.

        The controller brakes on its own; commands are refused until release(). The plan
        reports the carriage still at its planned position at t_s until it is centred again.
        A second halt while halted changes nothing.
        """
        t_s = check_time(t_s)
        self._stop.set()
        self._lines.all_off()
        worker = self._worker
        if worker is not None and worker is not threading.current_thread():
            worker.join(_JOIN_S)
        with self._lock:
            if self._halted_at_s is not None:
                return
            self._halted_at_s = t_s
            if self._frozen is None:
                self._frozen = (t_s, float(self._plan.state_at(np.array([t_s]))[0][0]))
        log.warning("rail halted at t=%.6f s: enable and stop dropped", t_s)

    def release(self, t_s: float) -> None:
        """Lift a halt: enable again now; in the background wait for ready and centre.

        Returns at once (the caller may be a message handler). Commands are refused as busy
        until the centre record's MC is back; a controller that does not come ready or does
        not centre leaves the rail faulted (`fault`), as a failed shot does.
        """
        check_time(t_s)
        with self._lock:
            if self._halted_at_s is None or self._closed:
                return
            self._stop = threading.Event()
            self._drive_enable()
            self._halted_at_s = None
            self._fault = None
            self._worker = threading.Thread(target=self._recover, name="festo-recover", daemon=True)
            self._worker.start()
        log.info("rail released at t=%.6f s: enabled, centring", t_s)

    def _recover(self) -> None:
        try:
            self._wait_ready()
            self._centre_now()
        except _InterruptedError:
            return
        except FestoError as error:
            self._fault = error
            log.error("rail fault after release: %s", error)

    def close(self) -> None:
        """Stop following, switch every output off (enable too) and release the lines.

        A no-op when closed; a rail that was never opened is closed for good.
        """
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        worker = self._worker
        if worker is not None and worker is not threading.current_thread():
            worker.join(_JOIN_S)
        lines, self._requested = self._requested, None
        if lines is None:
            return
        try:
            lines.all_off()
        finally:
            lines.release()


def from_config(config: RigConfig, *, gpiod_module: Any | None = None) -> FestoRail:
    """The Festo rail of a rig (its `[rail]`, and `[actuate]` with driver "festo"), not yet
    open."""
    festo = settings_as(config.actuate, FestoSettings, table="actuate")
    return FestoRail(config.rail, festo, gpiod_module=gpiod_module)
