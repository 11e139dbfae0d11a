"""`evcatcher demo`: the whole stack on this machine, catching simulated shots.

Starts the router and every service as separate processes (simulated camera and rail, the
shipped model), fires N seeded shots one after the other, and prints a per-shot table and a
summary beside the random and oracle baselines on the very same shots.

A shot never hangs the demo: it waits for the judge's verdict at most `_SHOT_TIMEOUT_S`, and
not at all once the actuate service (the judge) is gone. A lost shot says why: the verdict
carries actuate's reason ("no command: estimate timed out: ...", "no move: refused, ..."), and
the services whose liveliness token went away during the shot are named ("actuate gone").
Services that die are restarted by the launcher's supervision (`--no-supervise` to stop it).

The table's "est x" and "error" are the committed estimate's (estimated impact against the
true one); "rail" is the record the rail went to, and "reach" marks a true impact beyond
what the net covers at the rail's end record: such a shot is missed whatever the estimate,
so the rail's reach is reported apart from the estimate's error.

SIGTERM stops the demo as SIGINT does: its services are stopped with it (and end by
themselves if the demo is killed outright, shared/cli.py). A service that this demo did not
start appearing on its router (the launcher's `strangers`) stops the demo, saying so: its
messages would mix with the demo's own.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from shared import topology
from shared.cli import add_config_options, config_from_args
from shared.config import TRIGGER_MODES, RigConfig
from shared.errors import EvcatcherError
from shared.messages import Estimate, FireShot, RailCommand, RailState, ShotResult, ShotTruth
from shared.topology import Topic
from shared.wire import Message, WireError, decode, encode

# A shot that produced no verdict this long after it was fired is reported lost.
_SHOT_TIMEOUT_S = 5.0
# Give the rail this long to come back to the centre between shots.
_RAIL_RETURN_TIMEOUT_S = 3.0
# Give a service that died this long to be back (supervised) before the next shot is fired.
_RESTART_TIMEOUT_S = 30.0


@dataclass
class ShotLog:
    """What the demo saw of one shot."""

    shot_id: int
    truth: ShotTruth | None = None
    command: RailCommand | None = None
    estimate: Estimate | None = None
    result: ShotResult | None = None
    # A hold or centre: the estimate service gave the shot up (its reason says why).
    safe: RailCommand | None = None
    command_seen_ns: int = 0
    fired_s: float = 0.0
    # A service that goes away from here on counts as gone during the shot (the demo sets
    # it before waiting for the rail and the services, so a death just before the fire
    # counts too).
    watch_from_s: float = 0.0
    # Services whose liveliness token went away while the shot was in flight.
    gone: list[str] = field(default_factory=list)
    done: threading.Event = field(default_factory=threading.Event)

    def verdict(self) -> str:
        """The result column: the judge's verdict, or why there is none."""
        gone = ", ".join(f"{name} gone" for name in self.gone)
        if self.result is not None:
            quiet = self.result.caught or not gone or self.command is not None
            return self.result.reason + ("" if quiet else f" ({gone})")
        if "actuate" in self.gone:
            why = "actuate gone (no verdict; the rail is not driven)"
        elif self.truth is None and "sensor" in self.gone:
            why = "sensor gone (the shot was not fired)"
        elif gone:
            why = f"no verdict ({gone})"
        elif self.truth is None:
            why = "the shot was never fired (no truth from the sensor)"
        else:
            why = f"no verdict within {_SHOT_TIMEOUT_S:.0f} s"
        return f"lost: {why}"


class DemoObserver:
    """Subscribes to the shot's truth, estimate, command, result and the rail's state."""

    def __init__(self, session: object, config: RigConfig) -> None:
        import zenoh

        from shared.keys import Keys

        assert isinstance(session, zenoh.Session)
        self.session = session
        self.keys = Keys(config.name)
        self.shots: dict[int, ShotLog] = {}
        self.rail: RailState | None = None
        self.rail_changed = threading.Event()
        self._lock = threading.Lock()
        # Liveliness: the services up now, and when each last went away (monotonic s).
        self.alive: set[str] = set()
        self.gone_at: dict[str, float] = {}
        self._alive_sub = session.liveliness().declare_subscriber(
            self.keys.alive, self._on_alive, history=True
        )
        slots: tuple[tuple[Topic[Message], str], ...] = (
            (topology.TRUTH, "truth"),
            (topology.ESTIMATE, "estimate"),
            (topology.RAIL_COMMAND, "command"),
            (topology.RESULT, "result"),
        )
        self._subs = [
            session.declare_subscriber(self.keys.of(topic), self._on(topic, slot))
            for topic, slot in slots
        ]
        self._subs.append(session.declare_subscriber(self.keys.rail_state, self._on_rail))
        self._fire = session.declare_publisher(self.keys.fire)

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        # evcatcher/<rig>/alive/<service>/<host>
        parts = str(sample.key_expr).split("/")
        if len(parts) < 5:
            return
        service = parts[3]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(service)
            else:
                self.alive.discard(service)
                self.gone_at[service] = time.monotonic()

    def gone_since(self, t_s: float) -> list[str]:
        """Services that went away after monotonic time t_s (in order of going)."""
        with self._lock:
            gone = [(at, name) for name, at in self.gone_at.items() if at >= t_s]
        return [name for _, name in sorted(gone)]

    def wait_alive(self, services: set[str], timeout_s: float) -> set[str]:
        """Wait until every one of `services` has a liveliness token; the missing ones."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                missing = services - self.alive
            if not missing or time.monotonic() >= deadline:
                return missing
            time.sleep(0.05)  # tokens arrive on zenoh's thread; this only polls their set

    def wait_shot(self, log: ShotLog, timeout_s: float) -> bool:
        """Wait for the shot's verdict; give up at once when the judge (actuate) is gone,
        or when the sensor is gone and the shot, a second after the fire, never started."""
        deadline = log.fired_s + timeout_s
        since = log.watch_from_s or log.fired_s
        while not log.done.wait(min(0.1, max(0.0, deadline - time.monotonic()))):
            gone = self.gone_since(since)
            unfired = log.truth is None and time.monotonic() > log.fired_s + 1.0
            if time.monotonic() >= deadline or "actuate" in gone or (unfired and "sensor" in gone):
                break
        log.gone = self.gone_since(since)
        return log.done.is_set()

    def shot(self, shot_id: int) -> ShotLog:
        with self._lock:
            return self.shots.setdefault(shot_id, ShotLog(shot_id))

    def _on(self, topic: Topic[Message], slot: str) -> Callable[[Any], None]:
        def handler(sample: Any) -> None:
            from shared.session import now_ns

            try:
                message: Any = decode(sample.payload.to_bytes(), topic.message)
            except WireError:
                return
            if slot == "estimate" and not message.committed:
                return
            log = self.shot(message.shot_id)
            if slot == "command" and message.kind != "catch":
                log.safe = message
                return
            setattr(log, slot, message)
            if slot == "command":
                log.command_seen_ns = now_ns()
            if slot == "result":
                log.done.set()

        return handler

    def _on_rail(self, sample: Any) -> None:
        try:
            self.rail = decode(sample.payload.to_bytes(), topology.RAIL_STATE.message)
        except WireError:
            return
        self.rail_changed.set()

    def fire(self, shot_id: int, seed: int, *, watch_from_s: float = 0.0) -> ShotLog:
        log = self.shot(shot_id)
        log.fired_s = time.monotonic()
        log.watch_from_s = watch_from_s
        self._fire.put(encode(FireShot(shot_id=shot_id, seed=seed)))
        return log

    def wait_rail_home(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            rail = self.rail
            if (
                rail is not None
                and not (rail.moving or rail.halted or rail.busy)
                and abs(rail.x_m) < 1e-6
            ):
                return True
            self.rail_changed.clear()
            self.rail_changed.wait(0.05)
        return False


def reach_m(config: RigConfig) -> float:
    """The farthest true impact (ball centre, |x|) the net still catches with the carriage at
    its end record: the soft limit plus half the net's opening, less the ball's radius."""
    limit_m = config.actuate.soft_limit_m or config.rail.half_span_m
    return limit_m + config.rail.net_width_m / 2 - config.ball.radius_m


def _estimate_error_m(log: ShotLog) -> float | None:
    """|estimated impact - true impact| of a committed shot (the estimate's, not the rail's)."""
    if log.estimate is None or log.truth is None:
        return None
    return abs(log.estimate.x_impact_m - log.truth.impact_x_m)


def _table(logs: list[ShotLog], *, reach_m: float) -> str:
    head = (
        f"{'shot':>4} {'speed':>6} {'true x':>7} {'est x':>7} {'error':>6} {'rail':>6} "
        f"{'reach':>5} {'lat':>6}  result"
    )
    rows = [head, "-" * len(head)]
    for log in logs:
        truth, command, result = log.truth, log.command, log.result
        speed = f"{truth.speed_mps:5.1f}" if truth else "    ?"
        true_x = f"{truth.impact_x_m * 1e3:5.0f}mm" if truth else "      ?"
        est = f"{log.estimate.x_impact_m * 1e3:5.0f}mm" if log.estimate else "      -"
        error_m = _estimate_error_m(log)
        error = f"{error_m * 1e3:4.0f}mm" if error_m is not None else "     -"
        reach = (
            "    ?" if truth is None else ("   in" if abs(truth.impact_x_m) <= reach_m else "  out")
        )
        rail = (
            f"{result.target_x_m * 1e3:4.0f}mm"
            if result and result.target_x_m is not None
            else "     -"
        )
        latency = (
            f"{(command.stamps.command_ns - command.stamps.event_ns) / 1e6:4.1f}ms"
            if command
            else "     -"
        )
        verdict = log.verdict()
        rows.append(
            f"{log.shot_id:4d} {speed} {true_x} {est} {error} {rail} {reach} {latency}  {verdict}"
        )
    return "\n".join(rows)


def _summary(logs: list[ShotLog], config: RigConfig, *, seed: int) -> str:
    from evcatcher.baseline import run_baseline

    n = len(logs)
    caught = sum(1 for log in logs if log.result and log.result.caught)
    errors = np.array([e for log in logs if (e := _estimate_error_m(log)) is not None])
    reach = reach_m(config)
    truths = [log.truth for log in logs if log.truth is not None]
    beyond = sum(1 for truth in truths if abs(truth.impact_x_m) > reach)
    latency = np.array(
        [
            (log.command.stamps.command_ns - log.command.stamps.event_ns) / 1e6
            for log in logs
            if log.command
        ]
    )
    commit = np.array(
        [
            (log.command.issued_us - log.truth.trigger_us) / 1e3
            for log in logs
            if log.command and log.truth
        ]
    )
    lines = [f"caught {caught}/{n} = {caught / n:.1%} (mode {config.estimate.mode})"]
    for policy in ("random", "oracle"):
        base = run_baseline(config, policy=policy, shots=n, seed=seed, commit_after_s=0.14)
        rate = sum(b.caught for b in base) / n
        lines.append(f"  {policy} baseline on the same shots: {rate:.1%}")
    if errors.size:
        lines.append(
            f"estimate error (estimated vs true impact): {errors.mean() * 1e3:.1f} +- "
            f"{errors.std() * 1e3:.1f} mm (n={errors.size})"
        )
    lines.append(
        f"rail reach: the net covers true impacts within +-{reach * 1e3:.0f} mm; "
        f"{beyond} of {len(truths)} shots beyond it"
    )
    # Deadline commits: at the last prediction before the deadline (due when that one's BEHI
    # closed), or, where none came in that last period, at the deadline itself, after the
    # last prediction was out: a wait that last event -> command includes.
    due = [log.command.stamps for log in logs if log.command and log.command.stamps.due_ns]
    late = np.array([(s.command_ns - s.due_ns) / 1e6 for s in due if s.due_ns > s.predict_ns])
    if latency.size and commit.size:
        lines.append(f"commit after trigger: {np.median(commit):.0f} ms median")
        lines.append(
            f"latency last event -> command: p50 {np.percentile(latency, 50):.2f} ms, "
            f"p99 {np.percentile(latency, 99):.2f} ms"
            + (
                f" ({late.size} of them with the wait for the rail's deadline: deadline -> "
                "command below)"
                if late.size
                else ""
            )
        )
        lines.append(f"  per stage, p50: {_stage_medians([log.command for log in logs])}")
    if due:
        lines.append(
            f"deadline commits: {len(due)}, {len(due) - late.size} at the last prediction "
            "before the deadline"
            + (
                f"; the other {late.size} at the deadline, deadline -> command: "
                f"p50 {np.percentile(late, 50):.2f} ms, p99 {np.percentile(late, 99):.2f} ms"
                if late.size
                else ""
            )
        )
    lost = n - sum(1 for log in logs if log.result)
    if lost:
        lines.append(f"lost shots (no verdict): {lost}")
    faults = [log for log in logs if log.gone]
    if faults:
        lines.append(
            "services gone during a shot: "
            + ", ".join(f"shot {log.shot_id}: {', '.join(log.gone)}" for log in faults)
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.shots < 1:
        raise EvcatcherError(f"--shots must be at least 1, got {args.shots}")
    overrides = list(args.overrides)
    if args.mode:
        overrides.append(f"estimate.mode={args.mode!r}")
    if args.speed:
        lo, hi = args.speed
        if not 0 < lo <= hi:
            raise EvcatcherError(
                f"--speed MIN MAX: got {lo:g} {hi:g}; MIN must be positive and at most MAX"
            )
        overrides += [f"launcher.speed_min_mps={lo}", f"launcher.speed_max_mps={hi}"]
    args.overrides = overrides
    config = config_from_args(args)
    if not Path(config.infer.model_path).exists():
        raise EvcatcherError(
            f"model {config.infer.model_path} not found (train one with `evcatcher train`, "
            "or set infer.model_path)"
        )
    config_args = ([] if args.config is None else ["--config", str(args.config)]) + [
        f"--set={o}" for o in overrides
    ]
    viz_args = (["--save", str(args.save)] if args.save else []) + (
        ["--serve"] if args.serve else []
    )
    extra = {"viz": viz_args} if viz_args else {}
    services = ["sensor", "infer", "estimate", "actuate"] + (["viz"] if viz_args else [])
    layout = ", sensor to actuate in one process" if config.hosts[args.host].one_process else ""
    print(
        f"starting {', '.join(services)} (rig {config.name}, mode {config.estimate.mode}{layout})",
        file=sys.stderr,
    )

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt  # unwinds through the launcher, which stops the services

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        logs = _run_shots(args, config, services, config_args=config_args, extra=extra)
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(_table(logs, reach_m=reach_m(config)))
    print()
    print(_summary(logs, config, seed=args.seed))
    if args.save:
        print(f"rerun recording: {args.save} (open with `rerun {args.save}`)")
    return 0


def _run_shots(
    args: argparse.Namespace,
    config: RigConfig,
    services: list[str],
    *,
    config_args: list[str],
    extra: dict[str, list[str]],
) -> list[ShotLog]:
    """Start the services, fire the shots one after the other, stop the services."""
    from evcatcher.launch import Host

    with Host(
        config,
        host=args.host,
        config_args=config_args,
        services=services,
        extra_args=extra,
        log_dir=args.logs,
        supervise=args.supervise,
    ) as host:
        assert host.router is not None
        if args.serve:
            from services.viz.serve import listen_addresses, viewer_url

            dashboard = config.hosts[args.host].network.dashboard
            for address in listen_addresses(dashboard):
                print(f"dashboard: {viewer_url(dashboard, address)}", file=sys.stderr)
        observer = DemoObserver(host.router, config)
        logs = []
        for shot_id in tqdm(range(args.shots), desc="shots", unit="shot", file=sys.stderr):
            if host.strangers:
                raise EvcatcherError(f"{host.describe_strangers()}; the demo stopped")
            watch_from_s = time.monotonic()
            if not observer.wait_rail_home(_RAIL_RETURN_TIMEOUT_S):
                print(f"shot {shot_id}: the rail did not return to the centre", file=sys.stderr)
            missing = observer.wait_alive(set(services), _RESTART_TIMEOUT_S)
            if missing:
                print(f"shot {shot_id}: {', '.join(sorted(missing))} not up", file=sys.stderr)
            log = observer.fire(shot_id, args.seed, watch_from_s=watch_from_s)
            observer.wait_shot(log, _SHOT_TIMEOUT_S)
            logs.append(log)
        if host.strangers:
            raise EvcatcherError(f"{host.describe_strangers()}; the demo's figures are void")
    return logs


def register(parser: argparse.ArgumentParser) -> None:
    add_config_options(parser)
    parser.add_argument("--shots", type=int, default=20, help="shots to fire (default 20)")
    parser.add_argument(
        "--seed", type=int, default=0, help="shot seed (shot i is drawn from (seed, i))"
    )
    parser.add_argument("--mode", choices=TRIGGER_MODES, help="trigger mode")
    parser.add_argument(
        "--speed", type=float, nargs=2, metavar=("MIN", "MAX"), help="launch speed range, m/s"
    )
    parser.add_argument(
        "--host", default="local", help="host of the configuration to run (default local)"
    )
    parser.add_argument(
        "--save", type=Path, default=None, help="save a rerun recording here (.rrd)"
    )
    parser.add_argument(
        "--serve",
        action="store_true",
        help="serve the live web dashboard (hosts.<host>.network.dashboard) and print its URL",
    )
    parser.add_argument(
        "--logs",
        type=Path,
        default=Path("runs/demo-logs"),
        help="service logs (default runs/demo-logs)",
    )
    parser.add_argument(
        "--supervise",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="restart a service that dies during the run (default on)",
    )
    parser.set_defaults(run=run)


def _stage_medians(commands: list[RailCommand | None]) -> str:
    """Median of each stage's latency (Stamps.latencies_ms) over the committed shots."""
    stages: dict[str, list[float]] = {}
    for command in commands:
        if command is not None:
            for stage, ms in command.stamps.latencies_ms().items():
                stages.setdefault(stage, []).append(ms)
    return ", ".join(f"{stage} {np.median(ms):.2f} ms" for stage, ms in stages.items())
