"""Services as real processes talking over zenoh on loopback (multicast off)."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from evcatcher.cli import main as cli_main
from evcatcher.launch import Host
from evcatcher.testing.stack import TINY_SIZE_PX, Collector, free_port
from shared import topology
from shared.config import BehiSettings, RigConfig, load_config
from shared.keys import Keys
from shared.messages import (
    Behi,
    FireShot,
    Prediction,
    RailCommand,
    RailState,
    RailTable,
    ServiceStats,
    ShotResult,
    ShotStart,
    ShotTruth,
    Track,
)
from shared.session import now_ns, wait_for_liveliness
from shared.wire import decode, encode

pytestmark = pytest.mark.slow


def local_overrides(port: int, services: list[str], **settings: str) -> list[str]:
    endpoint = f"tcp/127.0.0.1:{port}"
    overrides = [
        f'hosts.local.network.listen=["{endpoint}"]',
        "hosts.local.services=[" + ", ".join(f'"{s}"' for s in services) + "]",
    ]
    return overrides + [f"{key}={value}" for key, value in settings.items()]


@contextmanager
def running(overrides: list[str], *, host: str = "local", tmp_path: Path) -> Iterator[Host]:
    config = load_config(overrides=overrides)
    with Host(
        config,
        host=host,
        config_args=[f"--set={o}" for o in overrides],
        log_dir=tmp_path / f"logs-{host}",
        startup_timeout_s=90,
    ) as started:
        yield started


def test_actuate_serves_its_table_and_state(tmp_path: Path) -> None:
    port = free_port()
    with running(local_overrides(port, ["actuate"]), tmp_path=tmp_path) as host:
        assert host.router is not None
        keys = Keys("sim")
        states = Collector(host.router, keys.rail_state, RailState)
        replies = list(host.router.get(keys.rail_table, timeout=5.0))
        table = decode(replies[0].ok.payload.to_bytes(), RailTable)
        assert len(table.targets_m) == 31
        assert table.targets_m[0] == pytest.approx(-0.3)
        # 283 mm rest to rest is 193.8 ms; the 280 mm record takes a little less.
        index = table.targets_m.index(min(table.targets_m, key=lambda x: abs(x - 0.28)))
        assert 0.185 < table.move_s[index] < 0.194
        assert states.wait(lambda items: len(items) >= 2, 5.0)
        assert states.items[-1].x_m == 0.0
        assert not states.items[-1].moving


# `_predictions` is a line in time, which the paper's line model reads exactly.
LINE = {"estimate.motion_model": '"line"'}


def _predictions(trigger_us: int, *, n: int, ttc0_s: float, sigma_m: float) -> list[Prediction]:
    """A ball flying at 0.5 m/s in x from x = 0, impact at trigger + ttc0_s."""
    out = []
    for k in range(n):
        t_us = trigger_us + (k + 1) * 10_000
        t_s = (k + 1) * 0.01
        out.append(
            Prediction(
                shot_id=7,
                index=k,
                t_us=t_us,
                elapsed_s=t_s,
                x_m=0.5 * t_s,
                sigma_m=sigma_m,
                ttc_s=ttc0_s - t_s,
            )
        )
    return out


def _open_shot(host: Host, keys: Keys) -> tuple[Any, int]:
    """Shot 7's trigger, from the router: a publisher for its predictions and its trigger time."""
    assert host.router is not None
    trigger_us = now_ns() // 1000
    host.router.declare_publisher(keys.shot_start).put(
        encode(ShotStart(shot_id=7, trigger_us=trigger_us, source="sim", wall_ns=now_ns()))
    )
    return host.router.declare_publisher(keys.prediction), trigger_us


def _the_one_command(
    tmp_path: Path, mode: str, *, n: int, sigma_m: float
) -> tuple[RailCommand, list[Prediction]]:
    """Estimate + actuate in `mode`, one shot's predictions (impact at 0.41 s): its command."""
    port = free_port()
    overrides = local_overrides(
        port, ["estimate", "actuate"], **{"estimate.mode": f'"{mode}"'}, **LINE
    )
    with running(overrides, tmp_path=tmp_path) as host:
        assert host.router is not None
        keys = Keys("sim")
        commands = Collector(host.router, keys.rail_command, RailCommand)
        pred_pub, trigger_us = _open_shot(host, keys)
        predictions = _predictions(trigger_us, n=n, ttc0_s=0.41, sigma_m=sigma_m)
        for prediction in predictions:
            # Paced as the BEHIs are (one per 10 ms after the trigger, which travels on its
            # own key and must arrive first); stop once the command is out.
            if commands.wait(bool, 0.01):
                break
            pred_pub.put(encode(prediction))
        assert commands.wait(bool, 2.0), "no command"
        time.sleep(0.2)  # any second command would arrive in this window
        assert len(commands.items) == 1
        return commands.items[0], predictions


@pytest.mark.parametrize(
    ("mode", "sigma_m", "expected_index"),
    [
        ("hardware", 0.01, 11),  # the 12th prediction
        ("network_ttc", 0.01, 19),  # the first with ttc <= 210 ms: 0.41 - 0.20
        ("confidence", 0.0001, 2),  # tight predictions commit at min_predictions (3)
    ],
)
def test_each_trigger_mode_commits_once(
    tmp_path: Path, mode: str, sigma_m: float, expected_index: int
) -> None:
    command, predictions = _the_one_command(tmp_path, mode, n=30, sigma_m=sigma_m)
    assert command.issued_us == predictions[expected_index].t_us
    # The line x = 0.5 t, extrapolated to t = 0.41 s.
    assert command.target_x_m == pytest.approx(0.205, abs=1e-6)


def test_malformed_payloads_are_counted_and_service_keeps_serving(tmp_path: Path) -> None:
    port = free_port()
    with running(local_overrides(port, ["estimate"]), tmp_path=tmp_path) as host:
        assert host.router is not None
        keys = Keys("sim")
        stats = Collector(host.router, keys.stats_of("estimate"), ServiceStats)
        commands = Collector(host.router, keys.rail_command, RailCommand)
        pred_pub = host.router.declare_publisher(keys.prediction)
        start_pub = host.router.declare_publisher(keys.shot_start)
        for payload in (
            b"",
            b"\xff\x00garbage",
            encode(FireShot(shot_id=1, seed=1)),
            b"\x93\x01\x02\x03",
        ):
            pred_pub.put(payload)
        trigger_us = now_ns() // 1000
        start_pub.put(
            encode(ShotStart(shot_id=7, trigger_us=trigger_us, source="sim", wall_ns=now_ns()))
        )
        for prediction in _predictions(trigger_us, n=12, ttc0_s=0.41, sigma_m=0.01):
            time.sleep(0.005)  # paced like BEHIs: the trigger (another key) arrives first
            pred_pub.put(encode(prediction))
        assert commands.wait(bool, 3.0), "the service stopped serving"
        key = keys.prediction
        assert stats.wait(lambda items: bool(items) and items[-1].malformed.get(key, 0) >= 4, 5.0)
        assert stats.items[-1].received[key] >= 16


def _split_config(tmp_path: Path, port_a: int, port_b: int, model: Path) -> Path:
    config = tmp_path / "split.toml"
    config.write_text(
        f"""
[infer]
model_path = "{model}"

[behi]
input_size_px = {TINY_SIZE_PX}

[estimate]
# The tiny model's sigmas are wide: let its estimates commit.
max_x_std_m = 1000

[hosts.jetson]
services = ["sensor", "actuate"]
[hosts.jetson.network]
listen = ["tcp/127.0.0.1:{port_a}"]

[hosts.laptop]
services = ["infer", "estimate"]
[hosts.laptop.network]
listen = ["tcp/127.0.0.1:{port_b}"]
connect = ["tcp/127.0.0.1:{port_a}"]
"""
    )
    return config


def test_the_estimate_fuses_the_sensors_track_over_the_wire(tmp_path: Path) -> None:
    port = free_port()
    overrides = local_overrides(port, ["estimate", "actuate"], **{"estimate.mode": '"deadline"'})
    with running(overrides, tmp_path=tmp_path) as host:
        assert host.router is not None
        keys = Keys("sim")
        commands = Collector(host.router, keys.rail_command, RailCommand)
        track_pub = host.router.declare_publisher(keys.of(topology.TRACK))
        pred_pub, trigger_us = _open_shot(host, keys)
        for prediction in _predictions(trigger_us, n=40, ttc0_s=0.41, sigma_m=0.01):
            if commands.wait(bool, 0.01):
                break
            pred_pub.put(encode(prediction))
            # The sensor's track, as sure as can be, of the events up to this BEHI: the ball
            # lands at 0.30 m, where the predictions' line says 0.205.
            track = Track(
                shot_id=7,
                as_of_us=prediction.t_us,
                t_impact_us=trigger_us + 410_000,
                t_std_s=1e-4,
                x_impact_m=0.30,
                x_std_m=1e-4,
                windows=40,
                rms_px=0.5,
                wall_ns=now_ns(),
            )
            track_pub.put(encode(track))
        assert commands.wait(bool, 2.0), "no command"
    assert commands.items[0].target_x_m == pytest.approx(0.30, abs=0.005)


def test_deadline_mode_commits_at_the_rails_deadline_over_the_wire(tmp_path: Path) -> None:
    from services.actuate.records import PositionRecords
    from services.estimate.policy import rail_move_time

    config = RigConfig()
    # The line x = 0.5 t to t = 0.41 s: the rail's move to 0.205 m, from actuate's own table.
    deadline_s = 0.41 - rail_move_time(PositionRecords(config.rail).table())(0.205)
    deadline_s -= config.estimate.margin_s
    # Tight enough for the confidence mode to commit at the third; deadline waits.
    command, predictions = _the_one_command(tmp_path, "deadline", n=40, sigma_m=0.0001)
    trigger_us = predictions[0].t_us - 10_000
    issued_s = (command.issued_us - trigger_us) / 1e6
    # Committed with the last prediction that can come before the deadline (the next one is
    # expected a period later, as late after its time as these came: at most a period more),
    # or, where that one was expected in time and did not come, by the timer at the deadline.
    assert deadline_s - 0.020 <= issued_s < deadline_s + 0.012, (issued_s, deadline_s)
    due_s = (command.stamps.due_ns // 1000 - trigger_us) / 1e6
    if issued_s < deadline_s:  # with the last prediction: due when its BEHI closed
        assert due_s == pytest.approx(issued_s, abs=2e-6)
    else:  # by the timer: due at the deadline, not at a prediction past it
        assert due_s == pytest.approx(deadline_s, abs=0.001)
    assert command.target_x_m == pytest.approx(0.205, abs=1e-6)
    # The rail is told when the ball is due, so it holds the target until then.
    assert command.hold_s == pytest.approx(0.41 - issued_s, abs=1e-6)


def test_full_view_behis_reach_a_two_channel_model_and_a_one_channel_one_is_refused(
    tmp_path: Path,
) -> None:
    from services.infer.smoke import smoke_model

    model = smoke_model(tmp_path / "model", size_px=TINY_SIZE_PX, channels=2)
    port = free_port()
    settings = {
        "behi.full_view": "true",
        "behi.recent_s": "0",  # two channels: the crop and the whole sensor
        "behi.input_size_px": str(TINY_SIZE_PX),
        "infer.model_path": f'"{model}"',
    }
    with running(local_overrides(port, ["sensor", "infer"], **settings), tmp_path=tmp_path) as host:
        assert host.router is not None
        keys = Keys("sim")
        behis = Collector(host.router, keys.behi, Behi)
        predictions = Collector(host.router, keys.prediction, Prediction)
        host.router.declare_publisher(keys.fire).put(encode(FireShot(shot_id=0, seed=3)))
        assert predictions.wait(lambda items: len(items) >= 12, 10.0)
        assert behis.wait(lambda items: len(items) >= 12, 1.0)
        images = behis.items[-1].images()
        assert images.shape == (2, TINY_SIZE_PX, TINY_SIZE_PX)
        assert images[1].sum() > 0  # the whole sensor holds the ball's trail too
    # A rig without full_view (or recent_s) sends one channel: infer refuses the model at start-up, with
    # the check it makes there (config.behi.channels against the model's input).
    from services.infer.checkpoint import InputMismatchError
    from services.infer.runtime import load_predictor

    predictor = load_predictor(model, "onnx", threads=1)
    channels = BehiSettings(recent_s=0).channels
    with pytest.raises(InputMismatchError, match="2x32x32"):
        predictor.check("behi", channels, TINY_SIZE_PX)


def test_two_host_split_with_two_launchers(tmp_path: Path, tiny_onnx: Path) -> None:
    """`evcatcher up` twice, as on a Jetson and a laptop; a shot crosses both ways."""
    import signal
    import subprocess
    import sys

    from shared.session import client_config, open_session

    port_a = free_port()
    config_path = _split_config(tmp_path, port_a, free_port(), tiny_onnx)
    launchers = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "evcatcher.cli",
                "up",
                str(config_path),
                "--host",
                host,
                "--logs",
                str(tmp_path / host),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        for host in ("jetson", "laptop")
    ]
    config = load_config(config_path)
    session = open_session(client_config(config.hosts["jetson"].network), what="test")
    try:
        keys = Keys("sim")
        everyone = {
            keys.alive_of(s, h)
            for h, ss in (("jetson", ("sensor", "actuate")), ("laptop", ("infer", "estimate")))
            for s in ss
        }
        # All four services, seen from the Jetson's router: the two routers are linked.
        assert everyone <= wait_for_liveliness(session, keys.alive, everyone, timeout_s=90.0)
        results = Collector(session, keys.result, ShotResult)
        commands = Collector(session, keys.rail_command, RailCommand)
        session.declare_publisher(keys.fire).put(encode(FireShot(shot_id=0, seed=3)))
        # BEHIs crossed to the laptop, predictions and the command came back to the Jetson.
        assert commands.wait(bool, 10.0)
        assert results.wait(bool, 10.0)
        assert results.items[0].shot_id == 0
        assert commands.items[0].stamps.predict_ns > commands.items[0].stamps.behi_ns > 0
    finally:
        session.close()
        for launcher in launchers:
            launcher.send_signal(signal.SIGINT)
        for launcher in launchers:
            assert launcher.wait(30) == 0, (
                launcher.stderr.read().decode() if launcher.stderr else ""
            )


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("estimate.mode=fast", "estimate.mode"),
        ('hosts.local.network.listen=["tcpx/127.0.0.1:1"]', "not PROTOCOL/HOST:PORT"),
        ('hosts.local.network.connect=["tcp/127.0.0.1:99999"]', "not PROTOCOL/HOST:PORT"),
    ],
)
def test_bad_config_is_refused_before_anything_starts(
    override: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    started = time.monotonic()
    assert cli_main(["demo", "--shots", "1", "--set", override]) == 2
    assert message in capsys.readouterr().err
    assert time.monotonic() - started < 5.0  # no service was started and waited for


def test_config_error_of_a_deployment_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "rig.toml"
    config.write_text('[hosts.a]\nservices = ["infer"]\n[hosts.b]\nservices = ["infer"]\n')
    assert cli_main(["up", str(config), "--host", "a"]) == 2
    assert "placed on both" in capsys.readouterr().err


def test_one_process_runs_the_services_together_on_one_session(tmp_path: Path) -> None:
    """`one_process`: estimate and actuate in one process, each still its own service on the
    wire (its token and stats), and a shot's command goes from one to the other."""
    port = free_port()
    overrides = local_overrides(
        port,
        ["estimate", "actuate"],
        **{"estimate.mode": '"hardware"', "hosts.local.one_process": "true"},
        **LINE,
    )
    with running(overrides, tmp_path=tmp_path) as host:
        assert host.router is not None
        assert set(host.processes) == {"actuate+estimate"}
        keys = Keys("sim")
        assert wait_for_liveliness(
            host.router,
            keys.alive,
            {keys.alive_of("estimate", "local"), keys.alive_of("actuate", "local")},
            timeout_s=5.0,
        ) >= {keys.alive_of("estimate", "local"), keys.alive_of("actuate", "local")}
        stats = Collector(host.router, keys.stats, ServiceStats)
        commands = Collector(host.router, keys.rail_command, RailCommand)
        states = Collector(host.router, keys.rail_state, RailState)
        pred_pub, trigger_us = _open_shot(host, keys)
        for prediction in _predictions(trigger_us, n=12, ttc0_s=0.41, sigma_m=0.01):
            time.sleep(0.01)
            pred_pub.put(encode(prediction))
        assert commands.wait(bool, 2.0), "no command"
        assert commands.items[0].target_x_m == pytest.approx(0.205, abs=1e-6)
        # The actuator in the same process took it: the carriage moves.
        assert states.wait(lambda items: any(state.moving for state in items), 2.0)

        def both(items: list[ServiceStats]) -> bool:
            return {"estimate", "actuate"} <= {item.service for item in items}

        assert stats.wait(both, 3.0)
        pids = {item.service: item.pid for item in stats.items}
        assert pids["estimate"] == pids["actuate"] == host.processes["actuate+estimate"].pid
        actuate = [item for item in stats.items if item.service == "actuate"][-1]
        assert actuate.received.get(keys.rail_command) == 1
    assert (tmp_path / "logs-local" / "actuate+estimate.log").exists()


def test_rig_config_defaults_are_loopback() -> None:
    config = RigConfig()
    for host in config.hosts.values():
        assert all("127.0.0.1" in endpoint for endpoint in host.network.listen)
        assert not host.network.multicast_scouting


@pytest.mark.parametrize(
    ("one_process", "process"), [("false", "infer"), ("true", "estimate+infer")]
)
def test_a_service_that_dies_at_start_up_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], one_process: str, process: str
) -> None:
    # With one_process, infer's failure ends the process it shares with estimate, named so.
    overrides = local_overrides(
        free_port(),
        ["infer", "estimate"],
        **{"infer.model_path": '"README.md"', "hosts.local.one_process": one_process},
    )
    config = tmp_path / "rig.toml"
    config.write_text("")
    started = time.monotonic()
    args = ["up", str(config), "--host", "local", "--logs", str(tmp_path / "logs")]
    assert cli_main(args + [f"--set={o}" for o in overrides]) == 2
    err = capsys.readouterr().err
    # The service's own one-line reason, on the console, not only in its log.
    assert f"{process} exited during start-up: {process}: README.md is not" in err, err
    assert f"logs/{process}.log" in err
    assert time.monotonic() - started < 30.0  # not the 60 s start-up timeout
    assert (tmp_path / "logs" / f"{process}.log").stat().st_size > 0


def _listening_ports() -> set[str]:
    """The TCP ports (hex) something on this machine listens on (/proc/net/tcp, IPv4)."""
    with open("/proc/net/tcp") as table:
        rows = [line.split() for line in table.readlines()[1:]]
    return {row[1].rsplit(":", 1)[1] for row in rows if row[3] == "0A"}


def test_viz_without_a_sink_keeps_its_recording_off() -> None:
    """No sink: nothing buffered in memory and no server on any interface (docs/reliability.md)."""
    import argparse

    import rerun as rr

    from services.viz.service import add_viewer_options, open_recording

    parser = argparse.ArgumentParser()
    add_viewer_options(parser)
    before = _listening_ports()
    rec, server = open_recording(parser.parse_args([]), "evcatcher-test-no-sink")
    assert server is None
    assert not rec.is_enabled()
    rr.log("probe", rr.Scalars(1.0), recording=rec)  # a no-op on a disabled recording
    assert _listening_ports() <= before  # no gRPC server opened (rerun's would bind 0.0.0.0)


def test_the_sensor_records_each_shot_with_the_rail_and_the_verdict(
    tmp_path: Path, tiny_onnx: Path
) -> None:
    from evcatcher.testing.fuzzing import stack_overrides
    from services.sensor.dataset.format import open_dataset

    out = tmp_path / "shots"
    overrides = [
        *stack_overrides(free_port(), tiny_onnx),
        'hosts.local.services=["sensor", "infer", "estimate", "actuate"]',
        f'record.dir="{out}"',
        "record.shots=2",
    ]
    keys = Keys("sim")
    with running(overrides, tmp_path=tmp_path) as host:
        assert host.router is not None
        results = Collector(host.router, keys.result, ShotResult)
        commands = Collector(host.router, keys.rail_command, RailCommand)
        fire = host.router.declare_publisher(keys.fire)
        # Three shots: the recorder stops at record.shots.
        for shot_id in (2, 3, 4):
            fire.put(encode(FireShot(shot_id=shot_id, seed=0)))

            def has_result(items: list[ShotResult], n: int = shot_id) -> bool:
                return any(r.shot_id == n for r in items)

            assert results.wait(has_result, 30.0)
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and not (out / "collect.json").is_file():
            time.sleep(0.2)
        time.sleep(1.5)  # the window (0.8 s) after the last recorded shot
    dataset = open_dataset(out)
    assert len(dataset) == 2
    judged = {r.shot_id: r for r in results.items}
    targets = {c.shot_id: c.target_x_m for c in commands.items}
    for index, shot_id in enumerate((2, 3)):
        record = dataset.shot(index)
        assert record.verdict == ("caught" if judged[shot_id].caught else "missed")
        assert record.events.size > 1000
        assert record.impact_t_us == -1  # unlabelled: `dataset autolabel` labels it
        assert record.rail_t_us is not None
        assert record.rail_x_m is not None
        assert record.rail_t_us.size >= 5
        assert np.all(np.diff(record.rail_t_us) > 0)
        assert record.rail_t_us[0] >= record.trigger_us - 200_000
        # The carriage went to the position record nearest the command's target.
        reached = np.abs(record.rail_x_m - targets[shot_id]).min()
        assert reached <= 0.011, (reached, targets[shot_id])  # records are 20 mm apart


def test_the_sensor_publishes_its_track_of_a_simulated_shot(tmp_path: Path) -> None:
    overrides = [
        *local_overrides(free_port(), ["sensor"]),
        "track.enabled=true",
        'estimate.mode="deadline"',
    ]
    keys = Keys("sim")
    with running(overrides, tmp_path=tmp_path) as host:
        assert host.router is not None
        tracks = Collector(host.router, keys.of(topology.TRACK), Track)
        truths = Collector(host.router, keys.truth, ShotTruth)
        host.router.declare_publisher(keys.fire).put(encode(FireShot(shot_id=5, seed=0)))
        assert truths.wait(bool, 30.0), "no shot"
        assert tracks.wait(lambda items: len(items) >= 5, 30.0), "no track"
    truth = truths.items[0]
    late = tracks.items[-1]
    assert {t.shot_id for t in tracks.items} == {5}
    assert all(b.as_of_us > a.as_of_us for a, b in itertools.pairwise(tracks.items))
    # The flight the track fits lands where the simulator's did, about.
    assert late.x_impact_m == pytest.approx(truth.impact_x_m, abs=0.05)
