"""Record and replay (MCAP) and `evcatcher status`, against real service processes."""

from __future__ import annotations

import inspect
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh

from evcatcher.cli import main as cli_main
from evcatcher.recording import (
    RecordingError,
    RecordingWriter,
    identify,
    read_recording,
    scan_recording,
    shift_times,
)
from evcatcher.testing.stack import TINY_SIZE_PX, Collector, free_port
from shared import messages
from shared.config import NetworkSettings
from shared.keys import Keys
from shared.messages import (
    MESSAGE_TYPES,
    Behi,
    Estimate,
    FireShot,
    Prediction,
    RailCommand,
    ShotStart,
    Stamps,
)
from shared.session import now_ns, open_session, router_config
from shared.wire import Message, decode, encode
from tests.test_services import _predictions, local_overrides, running

REPO = Path(__file__).resolve().parent.parent
KEYS = Keys("sim")


# -- the pieces, no processes ---------------------------------------------------------------


def test_every_message_class_is_registered_by_schema_name() -> None:
    classes = {
        cls
        for _, cls in inspect.getmembers(messages, inspect.isclass)
        if issubclass(cls, Message) and cls is not Message
    }
    assert set(MESSAGE_TYPES.values()) == classes
    assert all(MESSAGE_TYPES[cls.schema_name] is cls for cls in classes)


def test_shift_moves_every_time_field_and_keeps_zero_stamps() -> None:
    behi = Behi(
        shot_id=3,
        index=1,
        start_us=1_000,
        end_us=11_000,
        t_us=10_999,
        elapsed_s=0.02,
        n_events=5,
        width_px=4,
        height_px=2,
        bits=b"\x0f",
        stamps=Stamps(event_ns=11_000_000, behi_ns=11_500_000),
    )
    moved = shift_times(behi, 250)
    assert isinstance(moved, Behi)
    assert (moved.start_us, moved.end_us, moved.t_us) == (1_250, 11_250, 11_249)
    assert moved.stamps.event_ns == 11_250_000
    assert moved.stamps.behi_ns == 11_750_000
    assert moved.stamps.predict_ns == 0  # "not reached" stays not reached
    assert moved.elapsed_s == behi.elapsed_s
    assert moved.bits == behi.bits


def test_identify_names_known_envelopes_only() -> None:
    assert identify(encode(FireShot(shot_id=1, seed=2))) is FireShot
    assert identify(b"\xff\x00garbage") is None
    assert identify(b"") is None
    assert identify(b"\x83\xa6schema\xa3zzz\xa1v\x01\xa4body\x80") is None  # unknown schema


def test_a_file_that_is_not_an_mcap_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli_main(["replay", str(REPO / "README.md")]) == 2
    assert "is not an MCAP file" in capsys.readouterr().err
    assert cli_main(["replay", str(tmp_path / "missing.mcap")]) == 2
    assert "recording not found" in capsys.readouterr().err
    (tmp_path / "cut.mcap").write_bytes(b"\x89MCAP0\r\n\x01\x00")
    with pytest.raises(RecordingError, match="truncated after 0 messages"):
        list(read_recording(tmp_path / "cut.mcap"))


def test_a_written_file_reads_back_with_unknown_payloads_kept(tmp_path: Path) -> None:
    path = tmp_path / "small.mcap"
    writer = RecordingWriter(path, metadata={"rig": "sim"})
    start = ShotStart(shot_id=4, trigger_us=10**15, source="sim", wall_ns=10**18)
    writer.write(KEYS.shot_start, encode(start), receive_ns=10**18)
    writer.write(KEYS.prediction, b"\x93\x01\x02\x03", receive_ns=10**18 + 5)
    writer.close()
    got = list(read_recording(path))
    assert [(m.key, m.kind, m.log_time_ns) for m in got] == [
        (KEYS.shot_start, ShotStart, 10**18),
        (KEYS.prediction, None, 10**18 + 5),
    ]
    assert decode(got[0].data, ShotStart) == start
    assert got[1].data == b"\x93\x01\x02\x03"
    summary = scan_recording(path)
    assert summary.finished
    assert summary.messages == 2
    assert summary.metadata["evcatcher"]["rig"] == "sim"


# -- a real recording -----------------------------------------------------------------------


@dataclass
class Recorded:
    path: Path
    overrides: list[str]
    record_stdout: str


def _stack_overrides(port: int, services: list[str], model: Path) -> list[str]:
    return local_overrides(
        port,
        services,
        **{
            "infer.model_path": f'"{model}"',
            "behi.input_size_px": str(TINY_SIZE_PX),
            "estimate.mode": '"hardware"',
            # The tiny model's sigmas are wide: let its estimates commit.
            "estimate.max_x_std_m": "1000",
        },
    )


def _committed_shot(shot_id: int) -> Callable[[list[Estimate]], bool]:
    return lambda items: any(e.committed and e.shot_id == shot_id for e in items)


def _wait_for_recorder(router: zenoh.Session, recorder: subprocess.Popen[str]) -> None:
    """Until the recorder's subscription reached the router: a probe key only it matches."""
    probe = router.declare_publisher(f"{KEYS.root}/test/probe")
    deadline = time.monotonic() + 60
    matched = threading.Event()

    def on_status(status: Any) -> None:
        if status.matching:
            matched.set()

    listener = probe.declare_matching_listener(on_status)
    status: Any = probe.matching_status  # a MatchingStatus (the stubs say bool)
    if status.matching:
        matched.set()
    while not matched.wait(0.2):
        assert recorder.poll() is None, recorder.communicate()[1]
        assert time.monotonic() < deadline, "the recorder never subscribed"
    listener.undeclare()
    probe.undeclare()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory, tiny_onnx: Path) -> Recorded:
    """Three simulated shots through sensor, infer and estimate, recorded by `evcatcher record`."""
    tmp_path = tmp_path_factory.mktemp("recorded")
    overrides = _stack_overrides(free_port(), ["sensor", "infer", "estimate"], tiny_onnx)
    path = tmp_path / "shots.mcap"
    with running(overrides, tmp_path=tmp_path) as host:
        assert host.router is not None
        committed = Collector(host.router, KEYS.estimate, Estimate)
        recorder = subprocess.Popen(
            [sys.executable, "-m", "evcatcher.cli", "record", "-o", str(path)]
            + [f"--set={o}" for o in overrides],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            _wait_for_recorder(host.router, recorder)
            fire = host.router.declare_publisher(KEYS.fire)
            for shot_id in range(3):
                fire.put(encode(FireShot(shot_id=shot_id, seed=5)))
                assert committed.wait(_committed_shot(shot_id), 60.0), f"shot {shot_id} lost"
            # The file is flushed as it grows: wait until the last command is in it.
            deadline = time.monotonic() + 30
            while _count(path, KEYS.rail_command) < 3:
                assert time.monotonic() < deadline, "the recorder missed a rail command"
                time.sleep(0.2)  # polling the file the recorder writes, not a peer
        finally:
            recorder.send_signal(signal.SIGINT)
            stdout, stderr = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, stderr
    return Recorded(path=path, overrides=overrides, record_stdout=stdout)


def _count(path: Path, key: str) -> int:
    """Messages on `key` in a (possibly still growing) recording."""
    channels = scan_recording(path).channels.values()
    return sum(channel.messages for channel in channels if channel.key == key)


def _committed(path: Path) -> tuple[list[Estimate], list[RailCommand]]:
    estimates, commands = [], []
    for message in read_recording(path):
        if message.key == KEYS.estimate:
            estimate = decode(message.data, Estimate)
            if estimate.committed:
                estimates.append(estimate)
        elif message.key == KEYS.rail_command:
            commands.append(decode(message.data, RailCommand))
    return estimates, commands


@pytest.mark.slow
def test_the_recording_opens_with_the_mcap_reader(recorded: Recorded) -> None:
    from mcap.reader import make_reader

    assert re.search(r"(\d+) messages on (\d+) keys", recorded.record_stdout)
    with recorded.path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        schemas = {schema.name: schema for schema in summary.schemas.values()}
        topics = {channel.topic: channel for channel in summary.channels.values()}
        count = sum(1 for _ in reader.iter_messages())
    # Each schema under its message's current version (shared/messages.py).
    current = {
        f"{m.schema_name}.v{m.schema_version}"
        for m in (ShotStart, Behi, Prediction, Estimate, RailCommand)
    }
    assert current <= set(schemas)
    assert all(schema.encoding == "jsonschema" for schema in schemas.values())
    assert b'"bits"' in schemas["behi.v1"].data  # the pydantic JSON schema of Behi
    assert {KEYS.shot_start, KEYS.behi, KEYS.prediction, KEYS.estimate} <= set(topics)
    assert topics[KEYS.behi].message_encoding == "msgpack"
    assert count == summary.statistics.message_count > 36
    estimates, commands = _committed(recorded.path)
    assert [e.shot_id for e in estimates] == [0, 1, 2]
    assert [c.shot_id for c in commands] == [0, 1, 2]


@pytest.mark.slow
def test_replaying_the_sensor_keys_reproduces_the_estimates(
    recorded: Recorded, tiny_onnx: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Only infer + estimate run; the sensor's trigger and BEHIs come from the recording."""
    recorded_estimates, recorded_commands = _committed(recorded.path)
    overrides = _stack_overrides(free_port(), ["infer", "estimate"], tiny_onnx)
    with running(overrides, tmp_path=tmp_path) as host:
        assert host.router is not None
        estimates = Collector(host.router, KEYS.estimate, Estimate)
        commands = Collector(host.router, KEYS.rail_command, RailCommand)
        args = ["replay", str(recorded.path), "--keys", "sensor/shot_start", "sensor/behi"]
        assert cli_main(args + [f"--set={o}" for o in overrides]) == 0
        out = capsys.readouterr().out
        assert commands.wait(lambda items: len(items) >= 3, 30.0), out
        assert estimates.wait(lambda items: sum(e.committed for e in items) >= 3, 10.0)
    shift = re.search(r"time offset ([+-]\d+) us", out)
    assert shift is not None, out
    shift_us = int(shift.group(1))
    assert shift_us > 0
    replayed = [e for e in estimates.items if e.committed]
    assert [e.shot_id for e in replayed] == [e.shot_id for e in recorded_estimates]
    for new, old in zip(replayed, recorded_estimates, strict=True):
        assert new.x_impact_m == pytest.approx(old.x_impact_m, abs=1e-6)
        assert new.n_predictions == old.n_predictions
        assert new.t_impact_us - old.t_impact_us == shift_us
        assert new.origin_us - old.origin_us == shift_us
    for new_command, old_command in zip(commands.items, recorded_commands, strict=True):
        assert new_command.shot_id == old_command.shot_id
        assert new_command.target_x_m == pytest.approx(old_command.target_x_m, abs=1e-6)
        assert new_command.issued_us - old_command.issued_us == shift_us


@pytest.mark.slow
def test_a_truncated_recording_replays_up_to_its_last_whole_message(
    recorded: Recorded, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole = recorded.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: len(whole) * 3 // 5 + 7])  # mid-file, most likely mid-record
    total = scan_recording(recorded.path).messages
    in_cut = scan_recording(cut).messages
    assert 0 < in_cut < total
    # `--keys *` takes every key but those that move hardware (never through a wildcard).
    moving = {KEYS.rail_command, KEYS.heartbeat, KEYS.estop, KEYS.fire}
    expected = in_cut - sum(
        c.messages for c in scan_recording(cut).channels.values() if c.key in moving
    )
    assert expected < in_cut
    port = free_port()
    network = NetworkSettings(listen=(f"tcp/127.0.0.1:{port}",))
    with open_session(router_config(network), what="test router") as router:
        received: list[str] = []
        done = threading.Event()

        def on_sample(sample: Any) -> None:
            received.append(str(sample.key_expr))
            if len(received) >= expected:
                done.set()

        subscriber = router.declare_subscriber("evcatcher/elsewhere/**", on_sample)
        args = ["replay", str(cut), "--keys", "*", "--rig", "elsewhere", "--speed", "50"]
        code = cli_main([*args, "--set", f'hosts.local.network.listen=["tcp/127.0.0.1:{port}"]'])
        captured = capsys.readouterr()
        assert code == 2
        assert f"truncated after {in_cut} messages" in captured.err
        assert f"replayed {expected} messages onto evcatcher/elsewhere" in captured.out
        assert done.wait(10.0), f"{len(received)} of {expected} arrived"
        subscriber.undeclare()
    assert len(received) == expected
    assert all(key.startswith("evcatcher/elsewhere/") for key in received)


@pytest.mark.slow
def test_replay_by_default_moves_no_rail_and_actuator_keys_only_when_named(
    recorded: Recorded, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A live actuate (the simulated rail) with every key that moves hardware watched."""
    overrides = local_overrides(free_port(), ["actuate"])
    listen = [f"--set={o}" for o in overrides]
    moving = (KEYS.rail_command, KEYS.heartbeat, KEYS.estop, KEYS.fire)
    with running(overrides, tmp_path=tmp_path) as host:
        assert host.router is not None
        commands = Collector(host.router, KEYS.rail_command, RailCommand)
        heard: list[str] = []
        for key in moving:
            host.router.declare_subscriber(key, lambda sample: heard.append(str(sample.key_expr)))
        assert cli_main(["replay", str(recorded.path), "--speed", "20", *listen]) == 0
        captured = capsys.readouterr()
        replayed = re.search(r"replayed (\d+) messages", captured.out)
        assert replayed is not None, captured.out
        assert int(replayed.group(1)) == _count(recorded.path, KEYS.shot_start) + _count(
            recorded.path, KEYS.behi
        )
        assert f"not replaying {KEYS.rail_command}, {KEYS.heartbeat}" in captured.err
        # Nothing that moves hardware went out (a matching subscriber was there all along).
        assert heard == []
        # Named one by one, the recorded rail commands are replayed to the simulated rail.
        args = ["replay", str(recorded.path), "--keys", "actuate/command", "--speed", "20"]
        assert cli_main([*args, *listen]) == 0
        assert commands.wait(lambda items: len(items) >= 3, 10.0)
        assert set(heard) == {KEYS.rail_command}
        # A wildcard never selects them.
        capsys.readouterr()
        assert cli_main(["replay", str(recorded.path), "--keys", "actuate/*", *listen]) == 2
        assert "match none of the recorded keys" in capsys.readouterr().err
    # Into a rig whose actuate drives a real rail: refused, before joining anything.
    festo = [*listen, '--set=actuate.driver="festo"']
    assert cli_main([*args, *festo]) == 2
    err = capsys.readouterr().err
    assert "drives a real rail (actuate.driver = 'festo')" in err, err
    assert "--allow-real-rail" in err


# -- evcatcher status -----------------------------------------------------------------------


@pytest.mark.slow
def test_status_lists_the_running_services_with_rates(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    overrides = local_overrides(free_port(), ["estimate", "actuate"])
    with running(overrides, tmp_path=tmp_path) as host:
        assert host.router is not None
        stop = threading.Event()

        def feed() -> None:
            """Shots of predictions, as infer would send them, until the test ends."""
            start_pub = host.router.declare_publisher(KEYS.shot_start)  # type: ignore[union-attr]
            pred_pub = host.router.declare_publisher(KEYS.prediction)  # type: ignore[union-attr]
            shot = 0
            while not stop.is_set():
                trigger_us = now_ns() // 1000
                start = ShotStart(
                    shot_id=shot, trigger_us=trigger_us, source="sim", wall_ns=now_ns()
                )
                start_pub.put(encode(start))
                for prediction in _predictions(trigger_us, n=12, ttc0_s=0.41, sigma_m=0.01):
                    if stop.wait(0.01):  # paced like BEHIs
                        return
                    pred_pub.put(encode(prediction.model_copy(update={"shot_id": shot})))
                shot += 1

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        try:
            args = ["status", "--timeout", "15"] + [f"--set={o}" for o in overrides]
            assert cli_main(args) == 0
        finally:
            stop.set()
            feeder.join(5)
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in out.splitlines()[2:]}
    assert set(rows) == {"estimate", "actuate"}, out
    for name in ("estimate", "actuate"):
        assert rows[name][1:3] == ["local", "yes"], out
    assert float(rows["estimate"][3]) > 20, out  # ~ 90 predictions + triggers a second in
    assert float(rows["estimate"][4]) > 0, out  # estimates and commands out
    assert float(rows["actuate"][4]) > 0, out  # its rail state at rest
    assert "prediction->command" in rows["estimate"][7], out


def test_status_exits_1_when_no_service_answers(capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    network = NetworkSettings(listen=(f"tcp/127.0.0.1:{port}",))
    with open_session(router_config(network), what="test router"):
        listen = f'hosts.local.network.listen=["tcp/127.0.0.1:{port}"]'
        assert cli_main(["status", "--timeout", "1", "--set", listen]) == 1
    assert "no service of rig sim answered within 1 s" in capsys.readouterr().err
