"""The estimate process: predictions in, one rail command per shot out.

It feeds every prediction of the open shot to the configured trigger policy
(`estimate.mode`), publishes the running estimate for the dashboard, and when the policy
commits, publishes the committed estimate and the rail command. In the modes that commit
by the rail's deadline (confidence, deadline) it asks the actuate service for its position
records and move times first, so the deadline is the real rail's.

It is also the commander the actuator's watchdog listens for: a Heartbeat every
`estimate.heartbeat_period_s`, from the moment it serves (so before any command it sends).
A shot the policy gives up (no prediction for `estimate.prediction_timeout_s`, no commit
within `estimate.timeout_s`, no estimate from the predictions, an impact beyond the rail's
reach, an estimate too uncertain, one whose impact is not after the commit or sooner after
the trigger than the fastest flight (`estimate.drop_late_decisions`), predictions that showed
no incoming ball: the policy's
`GiveUp`, with its reason) is given up with a safe command (`actuate.safe_action`: hold or
centre) that says why, and a warning in the log; a shot the network saw no ball in says "no
ball seen".

Time: nothing polls. A timer thread sleeps until the next thing due (a heartbeat, the
policy's `next_due_s`: a deadline or a timeout) and is woken early only when a trigger or a
prediction brings that time forward, so a prediction costs one callback and no thread switch.

Clocks: messages carry rig-clock microseconds; the policy works in seconds since the current
shot's base (`ShotClock`), converted once, as each message or tick comes in.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import zenoh

from services.estimate.policy import (
    DUE_SLACK_S,
    RAIL_DEADLINE_MODES,
    Decision,
    GiveUp,
    Outcome,
    Prediction,
    TriggerPolicy,
    make_policy,
    rail_move_time,
)
from services.estimate.wls import TrackFix
from shared import topology
from shared.cli import service_arguments
from shared.config import RigConfig
from shared.errors import EvcatcherError
from shared.messages import (
    Estimate,
    Heartbeat,
    RailCommand,
    RailTable,
    ShotStart,
    Stamps,
    Track,
)
from shared.messages import Prediction as PredictionMessage
from shared.runtime import ServiceRuntime, Serving, run_servings
from shared.session import now_ns, wait_for_liveliness
from shared.wire import WireError, clamp, decode

log = logging.getLogger("evcatcher.estimate")

MAX_SLEEP_S = 0.25

# How many finished (committed or given-up) shot ids are remembered, so that a late
# prediction of one cannot reopen it once another shot has come and gone.
FINISHED_SHOTS_KEPT = 64


class RailTableError(EvcatcherError):
    """The actuate service did not answer with its position records."""


def fetch_rail_table(runtime: ServiceRuntime, *, timeout_s: float) -> RailTable:
    """Wait for the actuate service's liveliness, then query its position records."""
    keys = runtime.keys
    started = time.monotonic()
    if not wait_for_liveliness(
        runtime.session, f"{keys.root}/alive/actuate/*", timeout_s=timeout_s
    ):
        raise RailTableError(f"no actuate service came up within {timeout_s:.1f} s")
    remaining_s = max(0.5, timeout_s - (time.monotonic() - started))
    for reply in runtime.session.get(keys.rail_table, timeout=remaining_s):
        if reply.ok is None:
            continue
        try:
            return decode(reply.ok.payload.to_bytes(), RailTable)
        except WireError as error:
            raise RailTableError(f"actuate answered with a bad rail table: {error}") from None
    raise RailTableError(
        f"no actuate service answered on {keys.rail_table} within {timeout_s:.1f} s"
    )


def _hold_s(decision: Decision) -> float:
    """How long after the decision the ball is due (0 to 10 s; 0 if that is not finite)."""
    due_s = decision.t_impact_s - decision.commit_time_s
    return min(max(due_s, 0.0), 10.0) if math.isfinite(due_s) else 0.0


@dataclass(slots=True)
class ShotClock:
    """Rig-clock us <-> the policy's seconds, counted from the current shot's base (its
    trigger or first input).

    Seconds since 1970 as float64 keep only ~0.2 us; a fit extrapolated 40x from three
    points turns that into micrometres. The policy works in these small numbers, and the
    base moves with every shot, so one absurd time (a bad clock, a forged message) costs
    at most its own shot the precision.
    """

    base_us: int | None = None

    def seconds(self, t_us: int) -> float:
        """t_us as seconds since the base (the first time asked becomes the base)."""
        if self.base_us is None:
            self.base_us = t_us
        return (t_us - self.base_us) / 1e6

    def micros(self, t_s: float) -> int:
        """The policy's t_s back on the rig clock, in us."""
        assert self.base_us is not None
        return self.base_us + round(t_s * 1e6)

    def now_s(self) -> float:
        """The rig clock (the wall clock every stamp is on) now, in the policy's seconds."""
        return self.seconds(now_ns() // 1000)


class EstimateService:
    """Runs the trigger policy on the prediction stream and commits the rail command."""

    def __init__(self, runtime: ServiceRuntime, *, rail_table: RailTable | None) -> None:
        self.runtime = runtime
        move_s = None if rail_table is None else rail_move_time(rail_table)
        self.policy: TriggerPolicy = make_policy(runtime.config, rail_move_s=move_s)
        self.mode = runtime.config.estimate.mode
        if self.mode == "hardware" and runtime.config.estimate.motion_model == "curve":
            # Not refused: with tight enough sigmas (true labels) the curve does commit.
            log.warning(
                'estimate.motion_model "curve" in the hardware mode: %d predictions rarely pin '
                "a curve, so most shots will be held as too uncertain (docs/perception.md); "
                'the drag clock ("drag") or the deadline mode suits it',
                runtime.config.behi.count,
            )
        self._lock = threading.Lock()
        # Wakes the timer thread early (on the same lock); _wake_us is when it means to wake.
        self._wake = threading.Condition(self._lock)
        self._wake_us: int | None = None
        self._shot_id = -1
        self._clock = ShotClock()
        self._last_stamps = Stamps()
        # The latest shots committed or given up: their late predictions are dropped, so none
        # reopens its shot (a prediction travels on another key than the next trigger, so it
        # can come after it) or republishes its estimate as running.
        self._finished: deque[int] = deque(maxlen=FINISHED_SHOTS_KEPT)
        self._sender = f"estimate/{runtime.host}"
        self._next_heartbeat_s = 0.0
        self._estimate_pub = runtime.publisher(topology.ESTIMATE)
        self._command_pub = runtime.publisher(topology.RAIL_COMMAND)
        self._heartbeat_pub = runtime.publisher(topology.HEARTBEAT)
        runtime.subscribe(topology.SHOT_START, self.on_shot_start)
        runtime.subscribe(topology.PREDICTION, self.on_prediction)
        runtime.subscribe(topology.TRACK, self.on_track)

    def on_shot_start(self, start: ShotStart) -> None:
        with self._lock:
            self._shot_id = start.shot_id
            while start.shot_id in self._finished:  # its id comes round again: a new sensor run
                self._finished.remove(start.shot_id)
            self._clock.base_us = start.trigger_us  # a trigger opens a new shot: rebase on it
            self.policy.on_trigger(0.0, received_s=self._clock.now_s())
            self._reschedule()

    def on_prediction(self, message: PredictionMessage) -> None:
        with self._lock:
            if message.shot_id in self._finished:
                return  # a straggler of a shot already committed or given up
            if message.shot_id != self._shot_id:
                # A shot we saw no trigger for (only the hardware mode needs one).
                if self.policy.state == "open" and self._shot_id >= 0:
                    return  # a straggler from an older shot
                self._shot_id = message.shot_id
                self._clock.base_us = message.t_us
                self.policy.reset()
            self._last_stamps = message.stamps
            outcome = self.policy.on_prediction(
                Prediction(
                    t_s=self._clock.seconds(message.t_us),
                    x_m=message.x_m,
                    sigma_m=message.sigma_m,
                    ttc_s=message.ttc_s,
                    index=message.index,
                    presence=message.presence,
                    sigma_ttc_s=message.sigma_ttc_s,
                ),
                received_s=self._clock.now_s(),
            )
            if outcome is None:
                self._publish_estimate(committed=False, reason="running", stamps=message.stamps)
                self._reschedule()
            else:
                self._act(outcome)

    def on_track(self, message: Track) -> None:
        with self._lock:
            if message.shot_id != self._shot_id or message.shot_id in self._finished:
                return  # another shot's, or one already decided
            clock = self._clock
            self.policy.on_track(
                TrackFix(
                    as_of_s=clock.seconds(message.as_of_us),
                    t_impact_s=clock.seconds(message.t_impact_us),
                    t_std_s=message.t_std_s,
                    x_impact_m=message.x_impact_m,
                    x_std_m=message.x_std_m,
                )
            )
            self._reschedule()  # the deadline moves with the estimate

    def _due_us(self) -> int | None:
        """Under the lock: when the open shot next needs a tick (rig clock, us), or None."""
        due_s = self.policy.next_due_s()
        if due_s is None or not math.isfinite(due_s) or self._clock.base_us is None:
            return None
        return self._clock.micros(due_s + DUE_SLACK_S)

    def _reschedule(self) -> None:
        """Under the lock: wake the timer if the shot is now due before it means to wake."""
        due_us = self._due_us()
        if due_us is not None and (self._wake_us is None or due_us < self._wake_us):
            self._wake.notify()

    def _act(self, outcome: Decision | GiveUp) -> None:
        """Under the lock: carry out the policy's outcome for the open shot."""
        if isinstance(outcome, Decision):
            self._commit(outcome)
        else:
            self._give_up(outcome.reason)

    def _publish_estimate(self, *, committed: bool, reason: str, stamps: Stamps) -> None:
        current = self.policy.current_estimate()
        if current is None:
            return
        self._estimate_pub.put(
            Estimate(
                shot_id=self._shot_id,
                x_impact_m=clamp(current.x_impact_m, -10, 10),
                t_impact_us=self._clock.micros(self.policy.origin_s + current.t_impact_s),
                origin_us=self._clock.micros(self.policy.origin_s),
                b0_m=clamp(current.b0_m, -100, 100),
                b1_mps=clamp(current.b1_mps, -1000, 1000),
                std_m=current.x_std_m,
                n_predictions=current.n,
                committed=committed,
                reason=reason,
                mode=self.mode,
                stamps=stamps,
            )
        )

    def _commit(self, decision: Decision) -> None:
        estimate_ns = now_ns()
        stamps = self._last_stamps.model_copy(update={"estimate_ns": estimate_ns})
        x_m = clamp(decision.target_x_m, -10, 10)
        reason = f"{decision.reason}: {decision.n_predictions} predictions, std {decision.x_std_m * 1e3:.1f} mm"
        self._finished.append(self._shot_id)
        # A deadline commit records when it fell due: its deadline, or the prediction that
        # found the deadline passed.
        due_ns = 1000 * self._clock.micros(decision.due_s) if decision.reason == "deadline" else 0
        command_ns = now_ns()
        self._command_pub.put(
            RailCommand(
                shot_id=self._shot_id,
                target_x_m=x_m,
                issued_us=self._clock.micros(decision.commit_time_s),
                issued_ns=command_ns,
                reason=reason,
                hold_s=_hold_s(decision),
                stamps=stamps.model_copy(update={"command_ns": command_ns, "due_ns": due_ns}),
            )
        )
        # The rail first: the committed estimate is for the dashboard and the operator.
        self._publish_estimate(committed=True, reason=reason, stamps=stamps)
        self.runtime.record_latency("prediction->command", (command_ns - stamps.predict_ns) / 1e6)
        if due_ns:
            self.runtime.record_latency("deadline->command", (command_ns - due_ns) / 1e6)
        log.info("shot %d: committed x=%.0f mm (%s)", self._shot_id, x_m * 1e3, reason)

    def _give_up(self, reason: str) -> None:
        """Under the lock: drop the open shot with a safe command that says why."""
        kind = self.runtime.config.actuate.safe_action
        self.policy.reset()
        self._finished.append(self._shot_id)
        command_ns = now_ns()
        self._command_pub.put(
            RailCommand(
                shot_id=self._shot_id,
                target_x_m=0.0,
                issued_us=command_ns // 1000,
                issued_ns=command_ns,
                kind=kind,
                reason=reason[:200],
            )
        )
        log.warning("shot %d: %s: sent %s", self._shot_id, reason, kind)

    def _heartbeat(self) -> None:
        now = time.monotonic()
        if now < self._next_heartbeat_s:
            return
        self._next_heartbeat_s = now + self.runtime.config.estimate.heartbeat_period_s
        self._heartbeat_pub.put(Heartbeat(sender=self._sender, wall_ns=now_ns()))

    def tick(self) -> None:
        """One look at the clock: the heartbeat if due, and the policy's deadlines and
        timeouts."""
        with self._lock:
            self._tick()

    def _tick(self) -> None:
        self._heartbeat()
        if self._clock.base_us is None:
            return
        outcome: Outcome = self.policy.on_tick(self._clock.now_s())
        if outcome is not None:
            self._act(outcome)

    def run_timers(self, stop: threading.Event) -> None:
        """Tick whenever something is due, until `stop` is set (the timer thread's body)."""
        with self._lock:
            while not stop.is_set():
                try:
                    self._tick()
                except Exception:
                    if not stop.is_set():  # else: the session closed under the last tick
                        log.exception("the timer failed; stopping the service")
                        stop.set()  # no heartbeat follows: the actuator's watchdog holds
                    return
                now_us = now_ns() // 1000
                beat_s = self._next_heartbeat_s - time.monotonic()
                wake_us = now_us + round(min(MAX_SLEEP_S, beat_s) * 1e6)
                due_us = self._due_us()
                if due_us is not None:
                    wake_us = min(wake_us, due_us)
                self._wake_us = wake_us
                self._wake.wait(max((wake_us - now_us) / 1e6, DUE_SLACK_S))
                self._wake_us = None

    def start_timers(self) -> threading.Thread:
        """Start the timer thread; it ends with the runtime's stop event."""
        stop = self.runtime.stop_event
        thread = threading.Thread(target=self.run_timers, args=(stop,), name="timers", daemon=True)
        thread.start()
        return thread


def serving(
    config: RigConfig,
    host: str,
    *,
    session: zenoh.Session | None = None,
    stop_event: threading.Event | None = None,
) -> Serving:
    """The estimate service built, subscribed and its timers running, ready to serve
    (`session`, `stop_event`: shared with the other services of its process,
    services/together.py; the rail table of a deadline mode is asked of actuate first)."""
    runtime = ServiceRuntime(
        config, service="estimate", host=host, session=session, stop_event=stop_event
    )
    table = None
    if config.estimate.mode in RAIL_DEADLINE_MODES:
        table = fetch_rail_table(runtime, timeout_s=30.0)
    service = EstimateService(runtime, rail_table=table)
    service.start_timers()
    return Serving(runtime, tick_s=0.25)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the estimate process."""

    args, config = service_arguments("estimate", argv)
    run_servings([serving(config, args.host)])
    return 0


if __name__ == "__main__":
    import sys

    from shared.cli import run_main

    sys.exit(run_main(main, service="estimate"))
