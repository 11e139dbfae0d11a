"""`evcatcher replay FILE`: play a recording back into a running stack, at the recorded pace.

The stack's clock is the host's wall clock, so every time field of a known message (`*_us`,
`*_ns`, the nested Stamps too) moves by the same offset, (wall time at replay start - log time
of the first replayed message), rounded to whole microseconds so that every difference of
times, and so every estimate, is unchanged. Payloads with no known schema are replayed
unchanged. `--rig` replays onto another rig's keys, `--speed` paces faster or slower (the
times are still shifted, not scaled: only 1 reproduces the deadlines).

What is replayed: by default the sensor's data alone (shared/topology.py
`sensor_data_topics`: the triggers and BEHIs), so the live infer and estimate recompute the
rest. `--keys` picks other recorded keys by glob, but the keys that move hardware (the
topology's actuator topics: rail commands, heartbeats, e-stops, fire requests) only when named
one by one, never through a wildcard: re-timed to now they would
pass actuate's staleness check and move the rail. Into a rig whose actuate drives a real rail
(`actuate.driver` other than "sim") they are refused even then, unless `--allow-real-rail`.
"""

from __future__ import annotations

import argparse
import fnmatch
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evcatcher.peer import add_timeout_option, check_timeout, network_of
from shared.cli import add_peer_options, config_from_args
from shared.errors import EvcatcherError
from shared.keys import Keys
from shared.runtime import stop_on_signals
from shared.topology import actuator_topics, sensor_data_topics


@dataclass
class ReplayReport:
    """What a replay published."""

    published: int = 0
    unchanged: int = 0  # published as recorded: no known schema, or a body that did not decode
    skipped: int = 0  # messages on recorded keys not chosen (--keys, the actuator rule)
    shift_us: int = 0
    elapsed_s: float = 0.0

    def line(self, target_root: str) -> str:
        return (
            f"replayed {self.published} messages onto {target_root} in {self.elapsed_s:.1f} s "
            f"(time offset {self.shift_us:+d} us; {self.unchanged} with no known schema "
            f"published unchanged; {self.skipped} not chosen)"
        )


# Replayed when --keys is not given: the sensor's data (triggers, BEHIs), relative to the rig.
DEFAULT_KEYS = tuple(topic.path for topic in sensor_data_topics())


def actuator_keys(keys: Keys) -> frozenset[str]:
    """The keys whose messages move hardware (the topology's actuator topics: the rail's
    commands and the heartbeat that keeps its watchdog quiet, the e-stop, and the simulated
    launcher's fire requests)."""
    return frozenset(keys.of(topic) for topic in actuator_topics())


def chosen(key: str, *, root: str, patterns: list[str] | None) -> bool:
    """Whether a recorded key is replayed: it matches a --keys glob, whole or relative to the
    rig (`sensor/*`; by default `DEFAULT_KEYS`); an actuator key only where a pattern names it
    exactly (`actuate/command`), never through a wildcard."""
    relative = key.removeprefix(f"{root}/")
    if key in actuator_keys(Keys(root.removeprefix("evcatcher/"))):
        return patterns is not None and any(p in (key, relative) for p in patterns)
    return any(
        fnmatch.fnmatchcase(key, p) or fnmatch.fnmatchcase(relative, p)
        for p in (DEFAULT_KEYS if patterns is None else patterns)
    )


def retarget(key: str, *, source: Keys, target: Keys) -> str:
    """The key a recorded key is replayed on: the recorded rig's prefix becomes the target's."""
    if key.startswith(f"{source.root}/"):
        return target.root + key.removeprefix(source.root)
    return key


def wait_for_subscribers(publishers: dict[str, Any], *, timeout_s: float) -> list[str]:
    """Wait until every publisher has a matching subscriber; the keys that still have none."""
    matched = {key: threading.Event() for key in publishers}
    listeners = []
    for key, publisher in publishers.items():
        event = matched[key]

        def on_status(status: Any, event: threading.Event = event) -> None:
            if status.matching:
                event.set()

        listeners.append(publisher.declare_matching_listener(on_status))
        status: Any = publisher.matching_status  # a MatchingStatus (the stubs say bool)
        if status.matching:
            event.set()
    deadline = time.monotonic() + timeout_s
    for event in matched.values():
        event.wait(max(0.0, deadline - time.monotonic()))
    for listener in listeners:
        listener.undeclare()
    return [key for key, event in matched.items() if not event.is_set()]


def _payload(message: Any, shift_us: int) -> tuple[bytes, bool]:
    """The payload to publish and whether it was re-timed (False: published as recorded)."""
    from pydantic import ValidationError

    from evcatcher.recording import shift_times
    from shared.wire import WireError, decode, encode

    if message.kind is None:
        return message.data, False
    try:
        return encode(shift_times(decode(message.data, message.kind), shift_us)), True
    except (WireError, ValidationError):
        return message.data, False


def play(
    path: Path,
    *,
    publishers: dict[str, Any],
    speed: float,
    stop: threading.Event,
    report: ReplayReport,
) -> None:
    """Publish the chosen messages of a recording at its pace, re-timed to now (fills report).

    A truncated recording raises RecordingTruncatedError after its last whole message.
    """
    from evcatcher.recording import read_recording
    from shared.session import now_ns

    first_ns: int | None = None
    start_ns = now_ns()
    started = time.monotonic()
    try:
        for message in read_recording(path):
            publisher = publishers.get(message.key)
            if publisher is None:
                report.skipped += 1
                continue
            if first_ns is None:
                first_ns = message.log_time_ns
                start_ns = now_ns()
                report.shift_us = (start_ns - first_ns) // 1000
            due_ns = start_ns + (message.log_time_ns - first_ns) / speed
            wait_s = (due_ns - now_ns()) / 1e9
            # Pacing to the recording's clock (interruptible), not waiting for a peer.
            if wait_s > 0 and stop.wait(wait_s):
                return
            if stop.is_set():
                return
            payload, retimed = _payload(message, report.shift_us)
            publisher.put(payload)
            report.published += 1
            report.unchanged += 0 if retimed else 1
    finally:
        report.elapsed_s = time.monotonic() - started


def run(args: argparse.Namespace) -> int:
    import zenoh

    from evcatcher.recording import RecordingTruncatedError, rig_of, scan_recording
    from shared.runtime import MSGPACK
    from shared.session import client_config, open_session

    config = config_from_args(args)
    if not args.speed > 0:
        raise EvcatcherError(f"--speed must be positive, got {args.speed}")
    check_timeout(args.timeout_s)
    summary = scan_recording(args.recording)
    if summary.messages == 0:
        cut = " (it is truncated)" if summary.truncated_at is not None else ""
        raise EvcatcherError(f"{args.recording} holds no messages{cut}")
    recorded_rig = summary.metadata.get("evcatcher", {}).get("rig") or rig_of(summary.keys[0])
    if recorded_rig is None:
        raise EvcatcherError(f"{args.recording} was not recorded from an evcatcher rig")
    source, target = Keys(recorded_rig), Keys(args.rig or recorded_rig)
    keys = [k for k in summary.keys if chosen(k, root=source.root, patterns=args.keys)]
    if not keys:
        raise EvcatcherError(
            f"--keys {' '.join(args.keys or DEFAULT_KEYS)} match none of the recorded keys: "
            + ", ".join(summary.keys)
        )
    moving = sorted(k for k in keys if k in actuator_keys(source))
    if moving and config.actuate.driver != "sim" and not args.allow_real_rail:
        raise EvcatcherError(
            f"refusing to replay {', '.join(moving)} into rig {target.rig}, whose actuate "
            f"drives a real rail (actuate.driver = {config.actuate.driver!r}): recorded rail "
            "commands would move it; pass --allow-real-rail to do so anyway"
        )
    left = sorted(k for k in summary.keys if k in actuator_keys(source) and k not in keys)
    if left:
        print(
            f"not replaying {', '.join(left)} (they move hardware; name each in --keys to replay it)",
            file=sys.stderr,
        )
    if summary.truncated_at is not None:
        print(
            f"{args.recording} is truncated at byte {summary.truncated_at}: "
            f"replaying its {summary.messages} whole messages",
            file=sys.stderr,
        )
    stop = threading.Event()
    report = ReplayReport()
    network = network_of(config, args.host)
    with (
        stop_on_signals(stop),
        open_session(
            client_config(network, host=args.host, connect_timeout_s=args.timeout_s),
            what=f"the router of host {args.host}",
        ) as session,
    ):
        publishers = {
            key: session.declare_publisher(
                retarget(key, source=source, target=target),
                encoding=zenoh.Encoding(MSGPACK),
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=True,
            )
            for key in keys
        }
        for key in wait_for_subscribers(publishers, timeout_s=args.wait_s):
            print(f"no subscriber for {key} yet: its messages may go nowhere", file=sys.stderr)
        try:
            play(args.recording, publishers=publishers, speed=args.speed, stop=stop, report=report)
        except RecordingTruncatedError:
            print(report.line(target.root), flush=True)
            raise
    print(report.line(target.root), flush=True)
    return 130 if stop.is_set() else 0


def register(parser: argparse.ArgumentParser) -> None:
    add_peer_options(parser)
    parser.add_argument("recording", type=Path, help="an MCAP file written by `evcatcher record`")
    parser.add_argument(
        "--keys",
        nargs="+",
        default=None,
        metavar="GLOB",
        help="recorded keys to publish, globs whole or relative to the rig "
        f"(sensor/shot_start infer/*); default: {' '.join(DEFAULT_KEYS)} (triggers and "
        "BEHIs). Keys that move hardware "
        f"({', '.join(topic.path for topic in actuator_topics())}) only when named exactly",
    )
    parser.add_argument(
        "--allow-real-rail",
        action="store_true",
        help="replay named actuator keys even into a rig whose actuate drives a real rail",
    )
    parser.add_argument(
        "--rig", default=None, help="publish onto this rig's keys (default: the recorded rig)"
    )
    parser.add_argument(
        "--speed", type=float, default=1.0, help="pace relative to the recording (default 1)"
    )
    parser.add_argument(
        "--wait",
        dest="wait_s",
        type=float,
        default=5.0,
        metavar="SECONDS",
        help="wait this long for subscribers of the replayed keys before starting (default 5)",
    )
    add_timeout_option(parser)
    parser.set_defaults(run=run)
