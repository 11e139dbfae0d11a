"""What a user hits when things go wrong: launchers and their services, tools without a
router, start-up failures, unsafe listens, outputs, and the demo's figures."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from evcatcher.cli import build_parser
from evcatcher.cli import main as cli_main
from evcatcher.commands.demo import ShotLog
from evcatcher.launch import Host, LaunchError
from evcatcher.recording import RecordingWriter
from evcatcher.testing.stack import free_port
from shared.config import ConfigError, RigConfig, load_config
from shared.keys import Keys
from shared.messages import Estimate, RailCommand, ShotResult, ShotStart, ShotTruth, Stamps
from shared.session import SessionError, open_session, router_config, wait_for_liveliness
from shared.wire import encode

REPO = Path(__file__).resolve().parent.parent
KEYS = Keys("sim")


def until(condition: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)  # polling process state, not waiting for a peer
    return True


def alive(pid: int) -> bool:
    """Whether a process runs (a zombie child of this test counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def children_of(pid: int) -> list[int]:
    """The live child processes of a process (a launcher's services)."""
    found = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{entry}/stat") as stat:
                fields = stat.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(entry))
    return found


def listen_override(port: int) -> str:
    return f'hosts.local.network.listen=["tcp/127.0.0.1:{port}"]'


# -- 1. no service outlives its launcher; no launcher adopts strangers -----------------------


def _demo(port: int, shots: int, logs: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "evcatcher.cli",
        "demo",
        "--shots",
        str(shots),
        "--seed",
        "1",
        "--logs",
        str(logs),
        "--set",
        listen_override(port),
    ]


@pytest.mark.slow
def test_sigterm_stops_a_demo_with_its_services_and_the_next_demo_runs_alone(
    tmp_path: Path,
) -> None:
    from shared.config import NetworkSettings
    from shared.session import client_config, wait_for_liveliness

    port = free_port()
    first = subprocess.Popen(
        _demo(port, 50, tmp_path / "logs-1"),
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        network = NetworkSettings(listen=(f"tcp/127.0.0.1:{port}",), connect_timeout_s=120)
        with open_session(client_config(network), what="test") as peer:
            expected = {
                KEYS.alive_of(s, "local") for s in ("sensor", "infer", "estimate", "actuate")
            }
            seen = wait_for_liveliness(peer, KEYS.alive, expected, timeout_s=120)
            assert expected <= seen, seen
        services = children_of(first.pid)
        assert len(services) == 4, services
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=30)
    finally:
        if first.poll() is None:
            first.kill()
    assert until(lambda: not any(alive(pid) for pid in services), 10.0), [
        pid for pid in services if alive(pid)
    ]
    assert first.returncode == 130, err[-2000:]
    second = subprocess.run(
        _demo(port, 2, tmp_path / "logs-2"),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert second.returncode == 0, second.stderr[-2000:]
    assert "caught 2/2" in second.stdout, second.stdout
    assert "did not start" not in second.stdout + second.stderr


_LAUNCHER = textwrap.dedent(
    """
    import sys, time
    from evcatcher.launch import Host
    from shared.config import load_config
    overrides = [sys.argv[1], 'hosts.local.services=["actuate"]']
    config = load_config(overrides=overrides)
    host = Host(config, host="local", config_args=[f"--set={o}" for o in overrides])
    host.__enter__()
    print(host.processes["actuate"].pid, flush=True)
    time.sleep(600)
    """
)


@pytest.mark.slow
def test_a_launcher_killed_outright_takes_its_services_with_it() -> None:
    launcher = subprocess.Popen(
        [sys.executable, "-c", _LAUNCHER, listen_override(free_port())],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert launcher.stdout is not None
        service = int(launcher.stdout.readline())
        assert alive(service)
        launcher.kill()  # SIGKILL: no handler, no clean-up in the launcher
        launcher.wait(10)
        assert until(lambda: not alive(service), 10.0), "the service outlived its launcher"
    finally:
        if launcher.poll() is None:
            launcher.kill()


@pytest.mark.slow
def test_a_launcher_refuses_to_start_beside_services_already_on_its_router(
    tmp_path: Path,
) -> None:
    """A service of this host already on the router when the launcher opens it (an orphan of
    an earlier launcher, one started by hand) stops the start, named by its token."""
    overrides = [listen_override(free_port()), 'hosts.local.services=["actuate"]']
    host = Host(
        load_config(overrides=overrides),
        host="local",
        config_args=[f"--set={o}" for o in overrides],
        log_dir=tmp_path,
    )
    host.router = open_session(router_config(host.config.hosts["local"].network), what="test")
    stranger = subprocess.Popen(
        [sys.executable, "-m", "services.actuate.service", "--host", "local"]
        + [f"--set={o}" for o in overrides],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        token = KEYS.alive_of("actuate", "local")
        assert wait_for_liveliness(host.router, token, {token}, timeout_s=60.0) == {token}
        with pytest.raises(LaunchError, match=r"not started by this launcher.*actuate/local"):
            host._refuse_strangers()
    finally:
        stranger.terminate()
        stranger.wait(10)
        host.router.close()


@pytest.mark.slow
def test_a_service_the_launcher_did_not_start_is_named_as_a_stranger(tmp_path: Path) -> None:
    """A service started by hand that joins after the launcher came up (one that was there
    before is refused at start, the test above) is named from its stats as a stranger."""
    port = free_port()
    overrides = [listen_override(port), 'hosts.local.services=["actuate"]']
    config = load_config(overrides=overrides)
    with Host(
        config,
        host="local",
        config_args=[f"--set={o}" for o in overrides],
        log_dir=tmp_path,
        startup_timeout_s=90,
    ) as host:
        stranger = subprocess.Popen(
            [sys.executable, "-m", "services.actuate.service", "--host", "local"]
            + [f"--set={o}" for o in overrides],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            assert until(lambda: ("actuate", stranger.pid) in host.strangers, 60.0)
            own = host.processes["actuate"].pid
            assert all(pid != own for _, pid in host.strangers)
            text = host.describe_strangers()
            assert f"actuate (pid {stranger.pid}, started by hand)" in text
            assert f"tcp/127.0.0.1:{port}" in text
        finally:
            stranger.terminate()
            stranger.wait(10)


@pytest.mark.slow
def test_a_service_stopped_during_its_start_up_leaves_no_traceback(tmp_path: Path) -> None:
    overrides = [listen_override(free_port()), 'hosts.local.services=["sensor"]']
    host = Host(
        load_config(overrides=overrides),
        host="local",
        config_args=[f"--set={o}" for o in overrides],
        log_dir=tmp_path,
    )
    host.router = open_session(router_config(host.config.hosts["local"].network), what="test")
    try:
        host._spawn("sensor", append=False)
        time.sleep(0.5)  # mid-import: long before the sensor is up
        assert host.processes["sensor"].poll() is None
    finally:
        host.stop()
    log = (tmp_path / "sensor.log").read_text()
    assert "Traceback" not in log, log
    assert "KeyboardInterrupt" not in log, log


# -- 3. start-up failures say why -----------------------------------------------------------


def test_the_reason_is_the_services_own_error_line() -> None:
    from evcatcher.launch import failure_reason

    lines = [
        "12:00 evcatcher INFO loading",
        "evcatcher-infer: error: trained with behi.crop_px = 3",
    ]
    assert failure_reason("infer", lines) == "trained with behi.crop_px = 3"
    trace = ["Traceback (most recent call last):", '  File "x.py"', "ValueError: bad thing"]
    assert failure_reason("infer", trace) == "ValueError: bad thing"
    assert failure_reason("infer", ["12:00 evcatcher INFO up"]) is None


@pytest.mark.slow
@pytest.mark.parametrize("with_logs", [True, False])
def test_a_start_up_failure_prints_the_services_reason(tmp_path: Path, with_logs: bool) -> None:
    overrides = [
        listen_override(free_port()),
        'hosts.local.services=["infer"]',
        'infer.model_path="README.md"',
    ]
    host = Host(
        load_config(overrides=overrides),
        host="local",
        config_args=[f"--set={o}" for o in overrides],
        log_dir=tmp_path if with_logs else None,
    )
    with pytest.raises(LaunchError) as raised:
        host.__enter__()
    text = str(raised.value)
    assert "infer exited during start-up: infer: README.md is not" in text, text
    assert ("infer.log" in text) == with_logs


def _tiny_checkpoint(tmp_path: Path) -> Path:
    from services.infer.checkpoint import Checkpoint, ModelSpec, save_checkpoint
    from services.infer.model import build_model
    from shared.config import ModelSettings, TrainSettings

    spec = ModelSpec(
        settings=ModelSettings(),
        widths=(4, 4, 4, 4),
        representation="behi",
        in_channels=2,
        input_size_px=32,
        input_scale=1.0,
    )
    state = build_model(spec).state_dict()
    first = next(iter(state))
    state[first] = state[first][:1]  # the wrong shape
    path = tmp_path / "wrong.pt"
    save_checkpoint(path, Checkpoint(spec=spec, train=TrainSettings(), model_state=state))
    return path


def test_model_loaders_name_the_file_and_never_suggest_unsafe_loading(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from services.infer.checkpoint import CheckpointError
    from services.infer.runtime import load_predictor

    noise = tmp_path / "noise.pt"
    noise.write_bytes(np.random.default_rng(0).bytes(4096))
    pickled = tmp_path / "objects.pt"
    import torch

    torch.save({"format": "evcatcher.checkpoint", "object": Path("x")}, pickled)
    wrong = _tiny_checkpoint(tmp_path)
    for path, why in (
        (noise, "not a zip archive"),
        (pickled, "objects other than tensors"),
        (wrong, "weights do not fit"),
    ):
        with pytest.raises(CheckpointError) as raised:
            load_predictor(path, "torch")
        text = str(raised.value)
        assert str(path) in text, text
        assert why in text, text
        assert "weights_only" not in text, text
        assert "pickle" not in text.lower(), text
    # The same through the commands: one line, exit 2, no traceback.
    assert cli_main(["export", str(wrong), str(tmp_path / "m.onnx")]) == 2
    samples = tmp_path / "noise.npz"
    samples.write_bytes(np.random.default_rng(1).bytes(4096))
    assert (
        cli_main(
            [
                "eval",
                "--model",
                str(wrong),
                "--samples",
                str(samples),
                "--out",
                str(tmp_path / "r.md"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "weights do not fit" in err or "not a sample set" in err, err
    assert "allow_pickle" not in err, err
    assert "weights_only" not in err, err
    assert "Traceback" not in err


# -- 4. tools without a router fail within their timeout ------------------------------------


def _recording(path: Path) -> Path:
    start = ShotStart(shot_id=0, trigger_us=1, source="sim", wall_ns=1)
    writer = RecordingWriter(path, metadata={"rig": "sim"})
    writer.write(KEYS.shot_start, encode(start))
    writer.close()
    return path


@pytest.mark.parametrize(
    "command",
    [
        ["status", "--timeout", "1"],
        ["estop", "--timeout-s", "1"],
        ["record", "--timeout", "1", "-o", "{tmp}/out.mcap"],
        ["replay", "{tmp}/in.mcap", "--timeout", "1"],
    ],
)
def test_a_tool_with_no_router_fails_within_its_timeout(
    command: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _recording(tmp_path / "in.mcap")
    args = [part.replace("{tmp}", str(tmp_path)) for part in command]
    started = time.monotonic()
    code = cli_main([*args, "--set", listen_override(free_port())])
    elapsed_s = time.monotonic() - started
    err = capsys.readouterr().err
    assert code in (1, 2)
    assert elapsed_s < 1.0 + 1.0, f"{elapsed_s:.1f} s"
    assert "nothing answered at tcp/127.0.0.1:" in err, err
    assert "within 1 s" in err, err
    assert ".rs:" not in err, err
    assert ".cargo" not in err, err
    if args[0] == "estop":
        assert "the rail was NOT stopped" in err, err


# -- 5. outputs are checked before the work -------------------------------------------------


def test_eval_into_a_missing_folder_writes_the_report(tmp_path: Path, tiny_onnx: Path) -> None:
    from shared.sampleset import save_sampleset
    from tests.test_eval import _line_shots

    samples = tmp_path / "test.npz"
    save_sampleset(samples, _line_shots())
    out = tmp_path / "new" / "folder" / "report.md"
    args = ["eval", "--model", str(tiny_onnx), "--samples", str(samples), "--out", str(out)]
    assert cli_main(args) == 0
    assert "## Trigger modes" in out.read_text()
    assert (out.parent / "report-1-behi-predictions.png").is_file()


def test_eval_refuses_an_output_it_cannot_write_before_loading_anything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    missing_model = tmp_path / "no-such-model.pt"
    args = ["eval", "--model", str(missing_model), "--samples", str(tmp_path / "no.npz")]
    assert cli_main([*args, "--out", str(blocker / "report.md")]) == 2
    err = capsys.readouterr().err
    assert f"--out {blocker / 'report.md'}: cannot create its folder" in err, err


# -- 6. the demo's figures are the estimate's; the rail's reach apart ------------------------


def _shot(
    shot_id: int, *, true_x_m: float, est_x_m: float, caught: bool, due_ns: int = 0
) -> ShotLog:
    stamps = Stamps(event_ns=1_000_000, predict_ns=1_800_000, command_ns=3_000_000, due_ns=due_ns)
    log = ShotLog(shot_id)
    log.truth = ShotTruth(
        shot_id=shot_id,
        speed_mps=10.0,
        impact_x_m=true_x_m,
        impact_z_m=0.2,
        impact_us=400_000,
        trigger_us=0,
    )
    log.estimate = Estimate(
        shot_id=shot_id,
        x_impact_m=est_x_m,
        t_impact_us=400_000,
        origin_us=0,
        b0_m=0.0,
        b1_mps=0.0,
        std_m=0.01,
        n_predictions=12,
        committed=True,
        reason="hardware",
        mode="hardware",
    )
    # The command is clipped to the rail: not what the estimate said.
    target_m = float(np.clip(est_x_m, -0.3, 0.3))
    log.command = RailCommand(
        shot_id=shot_id,
        target_x_m=target_m,
        issued_us=120_000,
        issued_ns=1,
        reason="committed",
        stamps=stamps,
    )
    log.result = ShotResult(
        shot_id=shot_id,
        caught=caught,
        reason="caught" if caught else "missed: left of the net",
        carriage_x_m=target_m,
        impact_x_m=true_x_m,
        target_x_m=target_m,
        estimate_x_m=est_x_m,
    )
    return log


def test_the_demo_reports_the_estimates_error_and_the_rails_reach_apart() -> None:
    from evcatcher.commands.demo import _summary, _table, reach_m

    config = RigConfig()
    logs = [
        _shot(0, true_x_m=-0.396, est_x_m=-0.380, caught=True),  # beyond the rail, in reach
        _shot(1, true_x_m=0.450, est_x_m=0.430, caught=False),  # beyond the net's reach
    ]
    reach = reach_m(config)
    assert reach == pytest.approx(0.30 + 0.24 / 2 - config.ball.radius_m)
    rows = _table(logs, reach_m=reach).splitlines()[2:]
    assert rows[0].split()[3:6] == ["-380mm", "16mm", "-300mm"], rows[0]
    assert rows[0].split()[6] == "in"
    assert rows[1].split()[3:7] == ["430mm", "20mm", "300mm", "out"], rows[1]
    summary = _summary(logs, config, seed=1)
    assert "estimate error (estimated vs true impact): 18.0 +- 2.0 mm (n=2)" in summary, summary
    assert f"within +-{reach * 1e3:.0f} mm; 1 of 2 shots beyond it" in summary, summary
    assert "deadline" not in summary  # no deadline commits
    assert "wait for the rail's deadline" not in summary


def test_the_demo_reports_how_long_after_its_deadline_a_deadline_commit_went_out() -> None:
    from evcatcher.commands.demo import _summary

    logs = [
        # Due at its deadline, after its last prediction was out: it waited for it.
        _shot(0, true_x_m=0.1, est_x_m=0.1, caught=True, due_ns=2_500_000),
        # Due when its last prediction's BEHI closed: the last one before the deadline.
        _shot(1, true_x_m=0.1, est_x_m=0.1, caught=True, due_ns=1_000_000),
        _shot(2, true_x_m=0.1, est_x_m=0.1, caught=True),  # committed on a count or a TTC
    ]
    summary = _summary(logs, RigConfig(), seed=1)
    # The wait for the deadline is in the first figure: it says so, and where to look.
    assert (
        "latency last event -> command: p50 2.00 ms, p99 2.00 ms (1 of them with the wait for "
        "the rail's deadline: deadline -> command below)" in summary
    ), summary
    assert (
        "deadline commits: 2, 1 at the last prediction before the deadline; the other 1 at the "
        "deadline, deadline -> command: p50 0.50 ms, p99 0.50 ms" in summary
    ), summary
    on_time = _summary(logs[1:], RigConfig(), seed=1)
    assert "wait for the rail's deadline" not in on_time
    assert "deadline commits: 1, 1 at the last prediction before the deadline" in (
        on_time.splitlines()
    )


# -- 7. no listening beyond loopback without TLS and logins ---------------------------------


@pytest.mark.parametrize("endpoint", ["tcp/0.0.0.0:7447", "tcp/192.168.1.5:7447", "tcp/[::]:7447"])
def test_an_unsecured_listen_beyond_loopback_is_refused(endpoint: str) -> None:
    listen = f'hosts.local.network.listen=["{endpoint}"]'
    with pytest.raises(ConfigError, match="reaches beyond this machine without"):
        load_config(overrides=[listen])
    allowed = load_config(overrides=[listen, "hosts.local.network.allow_insecure_listen=true"])
    assert allowed.hosts["local"].network.listen == (endpoint,)


def test_loopback_listens_and_the_secured_deployment_validate() -> None:
    for endpoint in ("tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447"):
        load_config(overrides=[f'hosts.local.network.listen=["{endpoint}"]'])
    jetson = load_config(REPO / "deploy" / "jetson-laptop.toml").hosts["jetson"].network
    assert jetson.listen == ("tls/192.168.50.2:7447",)
    assert not jetson.allow_insecure_listen
    load_config(REPO / "deploy" / "local.toml")


# -- 8. the smaller ones --------------------------------------------------------------------


def test_a_port_in_use_is_named_with_what_holds_it() -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        config = load_config(overrides=[listen_override(port)])
        with pytest.raises(SessionError) as raised:
            open_session(router_config(config.hosts["local"].network), what="router of local")
    text = str(raised.value)
    assert f"cannot listen on tcp/127.0.0.1:{port}: the port is in use" in text, text
    assert f"pid {os.getpid()} (" in text, text
    assert ".rs:" not in text, text
    assert ".cargo" not in text, text


def test_sim_shows_progress_and_its_options_have_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["sim", "--shots", "2", "--policy", "oracle"]) == 0
    captured = capsys.readouterr()
    assert "oracle: " in captured.out
    assert "2/2" in captured.err, captured.err  # the progress bar
    sim = build_parser()._subparsers._group_actions[0].choices["sim"]  # type: ignore[union-attr]
    text = sim.format_help()
    assert "shot seed" in text, text
    assert "who commands the rail" in text, text


def test_a_reversed_speed_range_is_refused_in_the_flags_own_terms(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert cli_main(["demo", "--speed", "13", "7", "--shots", "1"]) == 2
    err = capsys.readouterr().err
    assert "--speed MIN MAX: got 13 7; MIN must be positive and at most MAX" in err, err
    assert "speed_min_mps" not in err


def test_status_rates_never_mix_two_processes_of_one_name() -> None:
    from evcatcher.commands.status import StatusWatcher
    from shared.config import NetworkSettings
    from shared.messages import ServiceStats

    network = NetworkSettings(listen=(f"tcp/127.0.0.1:{free_port()}",))
    with open_session(router_config(network), what="test router") as router:
        watcher = StatusWatcher(router, KEYS)
        publisher = router.declare_publisher(KEYS.stats_of("sensor"))

        def put(pid: int, received: int, t_s: int) -> None:
            stats = ServiceStats(
                service="sensor",
                host="local",
                wall_ns=t_s * 10**9,
                received={"k": received},
                published={},
                malformed={},
                dropped={},
                latency_ms_p50={},
                pid=pid,
            )
            publisher.put(encode(stats))
            assert until(lambda: _last_received(watcher) == received, 5.0)

        put(10, 1000, 1)
        put(11, 5, 2)  # another process of the same name: no rate from 1000 -> 5
        assert watcher.snapshot()[0].rates() is None
        put(11, 15, 3)
        assert watcher.snapshot()[0].rates() == (10.0, 0.0)
        watcher.close()


def _last_received(watcher: object) -> int | None:
    rows = watcher.snapshot()  # type: ignore[attr-defined]
    return sum(rows[0].stats[-1].received.values()) if rows and rows[0].stats else None


# -- a killed dataset generation leaves no workers behind ----------------------------------


@pytest.mark.slow
def test_dataset_generate_workers_end_with_a_killed_run(tmp_path: Path) -> None:
    """`dataset generate --jobs 2` killed mid-run (SIGKILL, nothing to clean up): its two
    simulating workers end too instead of running on, orphaned, on the shared cores."""
    run = subprocess.Popen(
        [
            *(sys.executable, "-m", "evcatcher.cli", "dataset", "generate", str(tmp_path / "ds")),
            *("--shots", "400", "--jobs", "2", "--nominal-sensor"),
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert until(lambda: len(children_of(run.pid)) >= 2, 120.0), "no workers started"
        workers = children_of(run.pid)
        run.send_signal(signal.SIGKILL)
        run.wait(timeout=10)
        assert until(lambda: not any(alive(pid) for pid in workers), 10.0), (
            f"workers {[pid for pid in workers if alive(pid)]} outlived the killed run"
        )
    finally:
        if run.poll() is None:
            run.kill()
