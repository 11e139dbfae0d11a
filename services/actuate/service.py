"""The actuate process: takes one rail command per shot, moves the rail, reports where it is.

With the simulated rail it also judges each shot: the simulator publishes the truth of a shot
on the sim key, and once the ball has crossed the rail plane the judge reads the simulated
carriage position at that instant. The rig clock is the host's wall clock in microseconds.

It is also where the rail's safety rules live (docs/safety.md): a command is refused when it
is older than `actuate.max_command_age_s`, when its target is beyond the rail's reach (soft
limit + the net's width, shared/reach.py: the rule the estimate's policy applies), while the
rail is halted by an e-stop, or while the watchdog is
tripped (the estimate service's heartbeat was seen, then went silent for
`actuate.watchdog_s`). A refused command never moves the carriage; a target inside the
reach goes to the nearest position record inside the soft limits.

The rail is whichever driver `actuate.driver` names (services/actuate/rails/registry.py),
opened at start-up and closed at shutdown. Shots are judged where the driver offers a
`catch_judge` (the simulated rail).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from typing import Any

import numpy as np
import zenoh

from services.actuate.rails.base import Rail, RailBusyError
from services.actuate.rails.registry import make_rail
from shared import topology
from shared.cli import run_main, service_arguments
from shared.config import ConfigError, RigConfig
from shared.errors import EvcatcherError
from shared.messages import (
    EStop,
    Heartbeat,
    RailCommand,
    RailState,
    ShotResult,
    ShotTruth,
)
from shared.reach import RailReach
from shared.runtime import ServiceRuntime, Serving, run_servings
from shared.session import now_ns
from shared.wire import encode

log = logging.getLogger("evcatcher.actuate")

# Judge a shot this long after the ball crossed the rail plane (lets late state settle).
_JUDGE_DELAY_S = 0.005
# Per-shot bookkeeping (commands, refusals, truths) kept for at most this many shots: a shot
# whose truth never comes (no simulator on a real rig) must not grow memory.
_SHOTS_KEPT = 64


def _trim(table: dict[int, Any]) -> None:
    for shot_id in sorted(table)[:-_SHOTS_KEPT]:
        del table[shot_id]


class ActuateService:
    """Rail commands in, rail state and (simulated) shot results out."""

    def __init__(self, runtime: ServiceRuntime) -> None:
        self.runtime = runtime
        config = runtime.config
        self.settings = config.actuate
        self.ball = config.ball
        # Settings first: a bad one must not leave the rail's hardware taken.
        self.reach = RailReach.of(config)
        self.soft_limit_m = self.reach.soft_limit_m
        if 2 * config.estimate.heartbeat_period_s > self.settings.watchdog_s:
            raise ConfigError(
                f"actuate.watchdog_s ({self.settings.watchdog_s} s) must be at least two "
                f"estimate.heartbeat_period_s ({config.estimate.heartbeat_period_s} s)"
            )
        self.rail: Rail = make_rail(config)
        try:
            self._start(runtime)
        except BaseException:
            self.rail.close()
            raise

    def _start(self, runtime: ServiceRuntime) -> None:
        """Everything after the rail is open: the record limits, the keys it serves."""
        keys = runtime.keys
        self.records = self.rail.records
        self._allowed = np.flatnonzero(np.abs(self.records.targets_m) <= self.soft_limit_m + 1e-9)
        if self._allowed.size == 0:
            raise ConfigError(f"actuate.soft_limit_m ({self.soft_limit_m} m) leaves no record")
        self._lock = threading.Lock()
        self._truths: dict[int, ShotTruth] = {}
        self._commands: dict[int, RailCommand] = {}
        self._safe: dict[int, RailCommand] = {}
        self._refused: dict[int, str] = {}
        self._moving_shot = -1
        self._next_state_s = 0.0
        # The watchdog: armed by the first heartbeat; tripped while it is silent.
        self._last_heartbeat_s: float | None = None
        self._heartbeat_from = ""
        self._tripped_s: float | None = None
        # Why the rail is halted: "estop", "watchdog" (released when the set empties).
        self._halted_by: set[str] = set()
        self._state_pub = runtime.publisher(topology.RAIL_STATE)
        self._result_pub = runtime.publisher(topology.RESULT)
        runtime.subscribe(topology.RAIL_COMMAND, self.on_command)
        runtime.subscribe(topology.TRUTH, self.on_truth)
        runtime.subscribe(topology.HEARTBEAT, self.on_heartbeat)
        runtime.subscribe(topology.ESTOP, self.on_estop)
        self._table = encode(self.records.table())
        self._queryable = runtime.session.declare_queryable(keys.rail_table, self._on_query)

    def _on_query(self, query: Any) -> None:
        query.reply(self.runtime.keys.rail_table, self._table)

    def close(self) -> None:
        """Let the rail go (outputs off, lines released): the service is shutting down."""
        with self._lock:
            self.rail.close()

    # -- commands -----------------------------------------------------------------------
    def _refuse(self, command: RailCommand, why: str) -> None:
        self.runtime.count("dropped", self.runtime.keys.rail_command)
        with self._lock:
            self._refused[command.shot_id] = why
            _trim(self._refused)
        log.warning("shot %d: refused a command: %s", command.shot_id, why)

    def _record_for(self, target_x_m: float) -> int:
        """The nearest record inside the soft limits."""
        clipped = self.reach.clip_m(target_x_m)
        targets = self.records.targets_m[self._allowed]
        return int(self._allowed[int(np.argmin(np.abs(targets - clipped)))])

    def on_command(self, command: RailCommand) -> None:
        received_ns = now_ns()
        age_s = (received_ns - command.issued_ns) / 1e9
        if command.stamps.command_ns:
            self.runtime.record_latency(
                "command->actuate", (received_ns - command.stamps.command_ns) / 1e6
            )
        if age_s > self.settings.max_command_age_s:
            self._refuse(
                command,
                f"stale: {age_s * 1e3:.0f} ms old "
                f"(limit {self.settings.max_command_age_s * 1e3:.0f} ms)",
            )
            return
        if command.kind != "catch":
            self._on_safe_command(command, received_ns / 1e9)
            return
        with self._lock:
            tripped, halted_by = self._tripped_s is not None, sorted(self._halted_by)
        if tripped:
            self._refuse(command, "watchdog tripped: no heartbeat from the estimate service")
            return
        if halted_by:
            self._refuse(command, f"rail halted ({', '.join(halted_by)})")
            return
        if self.reach.refuses(command.target_x_m):
            self._refuse(
                command,
                f"target {command.target_x_m * 1e3:.0f} mm is beyond the rail's reach "
                f"(+-{self.reach.refused_beyond_m * 1e3:.0f} mm: soft limit + the net's width)",
            )
            return
        index = self._record_for(command.target_x_m)
        record_x_m = self.records.target_m(index)
        # Belt and braces: whatever picked the record, the carriage never leaves the limits.
        assert abs(record_x_m) <= self.soft_limit_m + 1e-9
        with self._lock:
            try:
                self.rail.command(index, received_ns / 1e9, hold_s=command.hold_s)
            except RailBusyError as error:
                busy = str(error)
            else:
                busy = ""
                self._commands[command.shot_id] = command
                _trim(self._commands)
                self._moving_shot = command.shot_id
        if busy:
            self._refuse(command, busy)
            return
        log.info(
            "shot %d: moving to record %d (%.0f mm) for an estimate of %.0f mm",
            command.shot_id,
            index,
            record_x_m * 1e3,
            command.target_x_m * 1e3,
        )

    def _on_safe_command(self, command: RailCommand, now_s: float) -> None:
        """A hold or centre from the estimate service: it gave the shot up."""
        with self._lock:
            self._safe[command.shot_id] = command
            _trim(self._safe)
            centring = ""
            if command.kind == "centre":
                try:
                    self.rail.centre(now_s)
                except RailBusyError:
                    pass  # mid-move it cannot: the move ends at its record and returns as planned
                except EvcatcherError as error:
                    centring = f"; centring failed: {error}"
        log.warning(
            "shot %d: %s command from the estimate service (%s)%s",
            command.shot_id,
            command.kind,
            command.reason,
            centring,
        )

    # -- halts: e-stop and watchdog -----------------------------------------------------
    def _halt(self, cause: str, now_s: float) -> None:
        """Under the lock: halt the rail for `cause` (several causes hold one halt)."""
        self._halted_by.add(cause)
        self.rail.halt(now_s)
        self._next_state_s = 0.0

    def _unhalt(self, cause: str, now_s: float) -> bool:
        """Under the lock: drop `cause`; release the rail when no cause is left."""
        self._halted_by.discard(cause)
        if self._halted_by or not self.rail.halted:
            return False
        self.rail.release(now_s)
        self._next_state_s = 0.0
        return True

    def on_estop(self, estop: EStop) -> None:
        now_s = now_ns() / 1e9
        with self._lock:
            was_estopped = "estop" in self._halted_by
            if estop.release:
                released = self._unhalt("estop", now_s)
                left = sorted(self._halted_by)
            else:
                self._halt("estop", now_s)
        if not estop.release:
            if not was_estopped:  # the CLI repeats its e-stop until confirmed: log it once
                log.error("E-STOP from %s (%s): rail halted", estop.sender, estop.reason)
        elif released:
            log.warning(
                "e-stop released by %s (%s): back to the centre", estop.sender, estop.reason
            )
        elif left:
            log.warning(
                "e-stop released by %s, but the rail stays halted (%s)",
                estop.sender,
                ", ".join(left),
            )

    def on_heartbeat(self, heartbeat: Heartbeat) -> None:
        now = time.monotonic()
        with self._lock:
            first = self._last_heartbeat_s is None
            self._last_heartbeat_s = now
            self._heartbeat_from = heartbeat.sender
            tripped_s = self._tripped_s
            if tripped_s is not None:
                self._tripped_s = None
                if self.settings.safe_action == "hold":
                    self._unhalt("watchdog", now_ns() / 1e9)
        if first:
            log.info("watchdog armed: heartbeat from %s", heartbeat.sender)
        if tripped_s is not None:
            log.warning(
                "watchdog: heartbeat from %s again after %.1f s: commands accepted",
                heartbeat.sender,
                now - tripped_s,
            )

    def _watch(self) -> None:
        now = time.monotonic()
        with self._lock:
            last = self._last_heartbeat_s
            if last is None or self._tripped_s is not None:
                return
            silent_s = now - last
            if silent_s <= self.settings.watchdog_s:
                return
            self._tripped_s = now
            now_s = now_ns() / 1e9
            self._halt("watchdog", now_s)
            if self.settings.safe_action == "centre":
                self._unhalt("watchdog", now_s)
            sender = self._heartbeat_from
        log.error(
            "watchdog: no heartbeat from %s for %.0f ms (limit %.0f ms): %s, commands refused",
            sender,
            silent_s * 1e3,
            self.settings.watchdog_s * 1e3,
            "holding the carriage where it is"
            if self.settings.safe_action == "hold"
            else "back to the centre",
        )

    def _silence(self) -> str:
        """Under the lock: what the watchdog knows, for a shot that got no command."""
        if self._last_heartbeat_s is None:
            return ""
        silent_s = time.monotonic() - self._last_heartbeat_s
        if self._tripped_s is None and silent_s < self.settings.watchdog_s / 2:
            return ""
        return f": no heartbeat from the estimate service for {silent_s * 1e3:.0f} ms"

    # -- judge and state ----------------------------------------------------------------
    def on_truth(self, truth: ShotTruth) -> None:
        with self._lock:
            self._truths[truth.shot_id] = truth
            _trim(self._truths)

    def _reason(self, shot_id: int, verdict: str) -> tuple[RailCommand | None, str]:
        """Under the lock: the command a shot got, and the verdict with why it moved or not."""
        command = self._commands.pop(shot_id, None)
        safe = self._safe.pop(shot_id, None)
        refused = self._refused.pop(shot_id, None)
        if command is not None:
            return command, verdict
        if safe is not None:
            return None, f"no command: {safe.reason} ({safe.kind}); {verdict}"
        if refused is not None:
            return None, f"no move: refused, {refused}; {verdict}"
        if self._halted_by:
            causes = ", ".join(sorted(self._halted_by))
            return None, f"no command: rail halted ({causes}){self._silence()}; {verdict}"
        return None, f"no command{self._silence()}; {verdict}"

    def _judge_due(self, now_s: float) -> None:
        judge = self.rail.catch_judge
        if judge is None:
            return  # only a simulated rail knows where a simulated ball went
        with self._lock:
            due = [t for t in self._truths.values() if t.impact_us / 1e6 + _JUDGE_DELAY_S <= now_s]
            for truth in due:
                del self._truths[truth.shot_id]
        for truth in due:
            impact = np.array([truth.impact_x_m, 0.0, truth.impact_z_m])
            with self._lock:
                verdict = judge.judge_catch(
                    ball_impact_m=impact,
                    impact_t_s=truth.impact_us / 1e6,
                    ball=self.ball,
                )
                command, reason = self._reason(truth.shot_id, verdict.reason)
            target = (
                None
                if command is None
                else self.records.target_m(self._record_for(command.target_x_m))
            )
            self._result_pub.put(
                ShotResult(
                    shot_id=truth.shot_id,
                    caught=verdict.caught,
                    reason=reason[:200],
                    carriage_x_m=verdict.carriage_x_m,
                    impact_x_m=truth.impact_x_m,
                    target_x_m=target,
                    estimate_x_m=None if command is None else command.target_x_m,
                )
            )

    def _publish_state(self, now_s: float) -> None:
        with self._lock:
            pos, vel, _ = self.rail.state_at(np.array([now_s]))
            moving = bool(abs(vel[0]) > 1e-6)
            halted = self.rail.halted
            busy = now_s < self.rail.busy_until_s  # inf while halted
            if now_s < self._next_state_s:
                return
            rate = self.settings.state_rate_hz if moving else min(10.0, self.settings.state_rate_hz)
            self._next_state_s = now_s + 1.0 / rate
        self._state_pub.put(
            RailState(
                t_us=int(now_s * 1e6),
                x_m=float(pos[0]),
                v_mps=float(vel[0]),
                moving=moving,
                shot_id=self._moving_shot,
                halted=halted,
                busy=busy,
            )
        )

    def tick(self) -> None:
        now_s = now_ns() / 1e9
        self._watch()
        self._judge_due(now_s)
        self._publish_state(now_s)


def serving(
    config: RigConfig,
    host: str,
    *,
    session: zenoh.Session | None = None,
    stop_event: threading.Event | None = None,
) -> Serving:
    """The actuate service with its rail open, ready to serve (`session`, `stop_event`:
    shared with the other services of its process, services/together.py)."""
    runtime = ServiceRuntime(
        config, service="actuate", host=host, session=session, stop_event=stop_event
    )
    service = ActuateService(runtime)
    return Serving(runtime, tick=service.tick, tick_s=0.005, close=service.close)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the actuate process (`evcatcher-actuate` / `evcatcher up`)."""
    args: argparse.Namespace
    config: RigConfig
    args, config = service_arguments("actuate", argv)
    run_servings([serving(config, args.host)])
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main, service="actuate"))
