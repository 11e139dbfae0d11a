"""The rail drivers' seams: the registry, a new driver that touches nothing else, the Festo
driver's independence from the simulator, and the one reach rule of estimate and actuate.

The actuate service runs in this process on a stand-in runtime (no zenoh): its handlers are
called directly, as tests/test_estimate_service.py does for the estimate service.
"""

from __future__ import annotations

import argparse
import ast
import math
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import pytest
from pydantic import Field

from services.actuate import service as actuate_service
from services.actuate.rails import registry
from services.actuate.rails.base import CatchJudge, Rail
from services.actuate.records import PositionRecords
from services.actuate.service import ActuateService
from services.estimate.policy import Decision, Prediction, make_policy
from shared.config import (
    RAIL_DRIVER_SETTINGS,
    ActuateSettings,
    ConfigError,
    RailSettings,
    RigConfig,
    parse_config,
    settings_as,
)
from shared.keys import Keys
from shared.messages import EStop, RailCommand, RailState, ShotResult, ShotTruth
from shared.reach import RailReach
from shared.session import now_ns
from shared.topology import Topic
from shared.wire import Message

ROOT = Path(__file__).resolve().parents[1]
RAILS = ROOT / "services" / "actuate" / "rails"


# -- a stand-in runtime and a fake driver -----------------------------------------------------


class _Publisher:
    def __init__(self, sent: list[Any]) -> None:
        self.sent = sent

    def put(self, message: Any) -> None:
        self.sent.append(message)


class _Session:
    def declare_queryable(self, key: str, handler: Callable[[Any], None]) -> object:
        return object()


class FakeRuntime:
    """What ActuateService and serving it use of a ServiceRuntime; serving ends at once (its
    announcement sets the stop event)."""

    def __init__(self, config: RigConfig, **_: object) -> None:
        self.config = config
        self.keys = Keys(config.name)
        self.session = _Session()
        self.sent: list[Any] = []
        self.handlers: dict[str, Callable[[Any], None]] = {}
        self.stop_event = threading.Event()
        self.closed = False

    def announce(self) -> None:
        self.stop_event.set()

    def publish_stats(self) -> None:
        pass

    def _launcher_gone(self) -> bool:
        return False

    def close(self) -> None:
        self.closed = True

    def publisher(self, topic: Topic[Message]) -> _Publisher:
        return _Publisher(self.sent)

    def subscribe(self, topic: Topic[Message], handler: Callable[[Any], None]) -> None:
        self.handlers[self.keys.of(topic)] = handler

    def count(self, kind: str, key: str, n: int = 1) -> None:
        pass

    def record_latency(self, stage: str, ms: float) -> None:
        pass


class FakeRailSettings(ActuateSettings):
    """The new driver's settings class, as shared/config/actuate.py would hold it."""

    driver: Literal["fake"] = "fake"
    # A setting of its own, with its unit and bounds.
    brake_delay_s: float = Field(0.01, ge=0, le=1.0)


class FakeRail:
    """A new rail driver: its own class and factory, nothing else in the tree."""

    built: ClassVar[list[FakeRail]] = []

    def __init__(self, rail: RailSettings, driver: FakeRailSettings) -> None:
        self._settings = rail
        self.driver = driver
        self._records = PositionRecords(rail)
        self.calls: list[tuple[str, object]] = []
        self.is_open = False
        self.closed = False
        self._halted = False
        FakeRail.built.append(self)

    @property
    def records(self) -> PositionRecords:
        return self._records

    @property
    def settings(self) -> RailSettings:
        return self._settings

    @property
    def catch_judge(self) -> CatchJudge | None:
        return None

    def open(self) -> None:
        self.is_open = True

    def close(self) -> None:
        self.closed = True

    def command(self, index: int, t_s: float, *, hold_s: float = 0.0) -> object:
        self.calls.append(("command", index))
        return None

    def centre(self, t_s: float) -> None:
        self.calls.append(("centre", t_s))

    def state_at(self, t_s: Any) -> tuple[Any, Any, Any]:
        t = np.asarray(t_s, dtype=np.float64)
        return np.zeros(t.shape), np.zeros(t.shape), np.zeros(t.shape)

    @property
    def halted(self) -> bool:
        return self._halted

    @property
    def busy_until_s(self) -> float:
        return float("inf") if self._halted else float("-inf")

    def halt(self, t_s: float) -> object:
        self.calls.append(("halt", t_s))
        self._halted = True
        return None

    def release(self, t_s: float) -> object:
        self.calls.append(("release", t_s))
        self._halted = False
        return None


def _fake_factory(config: RigConfig) -> Rail:
    return FakeRail(config.rail, settings_as(config.actuate, FakeRailSettings, table="actuate"))


@pytest.fixture
def fake_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    """The fake's settings registered as `actuate.driver = "fake"`, for this test only."""
    monkeypatch.setattr(RAIL_DRIVER_SETTINGS, "_classes", dict(RAIL_DRIVER_SETTINGS._classes))
    RAIL_DRIVER_SETTINGS.register(FakeRailSettings)


@pytest.fixture
def fake_driver(fake_settings: None, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """The fake driver (its settings and its factory) registered, for this test only."""
    monkeypatch.setitem(registry.RAIL_DRIVERS, "fake", _fake_factory)
    FakeRail.built.clear()
    yield
    FakeRail.built.clear()


def _with_driver(driver: str, **actuate: object) -> RigConfig:
    return parse_config({"actuate": {"driver": driver, **actuate}})


def _command(runtime: FakeRuntime, shot_id: int, x_m: float, kind: str = "catch") -> None:
    runtime.handlers[runtime.keys.rail_command](
        RailCommand(
            shot_id=shot_id,
            target_x_m=x_m,
            issued_us=0,
            issued_ns=now_ns(),
            kind=kind,
            reason="test",
        )
    )


# -- the registry -------------------------------------------------------------------------


def test_the_registry_holds_every_driver_the_settings_name(fake_settings: None) -> None:
    assert set(registry.RAIL_DRIVERS) == {"sim", "festo"}
    assert set(RAIL_DRIVER_SETTINGS.kinds()) == {"sim", "festo", "fake"}
    with pytest.raises(ValueError, match="already registered"):
        registry.register_rail_driver("sim", _fake_factory)
    rail = registry.make_rail(RigConfig())
    assert rail.catch_judge is not None  # the simulated rail judges its shots
    # Settings without a driver to build: refused at start-up with the known drivers.
    with pytest.raises(ConfigError, match=r"no rail driver named 'fake' \(known: sim, festo\)"):
        registry.make_rail(_with_driver("fake"))


def test_a_new_driver_is_its_class_its_settings_and_two_registry_lines(
    fake_driver: None,
) -> None:
    # Its settings are a table like any shipped driver's: bounds checked, by name.
    with pytest.raises(ConfigError, match=r"actuate\.brake_delay_s"):
        _with_driver("fake", brake_delay_s=-1.0)
    with pytest.raises(
        ConfigError, match=r"actuate\.brake_delay_s is a setting of actuate\.driver 'fake'"
    ):
        _with_driver("sim", brake_delay_s=0.5)
    runtime = FakeRuntime(_with_driver("fake", brake_delay_s=0.05))
    service = ActuateService(runtime)  # type: ignore[arg-type]
    (rail,) = FakeRail.built
    assert rail.is_open
    assert rail.driver.brake_delay_s == 0.05
    assert service.rail is rail
    # A catch goes to the record nearest the target; a give-up "centre" centres the rail.
    _command(runtime, 1, 0.117)
    assert rail.calls == [("command", rail.records.index_for(0.12))]
    _command(runtime, 2, 0.0, kind="centre")
    assert rail.calls[-1][0] == "centre"
    # The e-stop halts it and its release releases it.
    estop = runtime.handlers[runtime.keys.estop]
    estop(EStop(sender="test", reason="test", wall_ns=now_ns()))
    estop(EStop(sender="test", reason="test", wall_ns=now_ns(), release=True))
    assert [name for name, _ in rail.calls[-2:]] == ["halt", "release"]
    # No judge: a truth whose ball has long landed gives no result; the state still goes out.
    runtime.handlers[runtime.keys.truth](
        ShotTruth(
            shot_id=1, speed_mps=10.0, impact_x_m=0.12, impact_z_m=0.2, impact_us=1, trigger_us=0
        )
    )
    service.tick()
    assert not [m for m in runtime.sent if isinstance(m, ShotResult)]
    assert [m for m in runtime.sent if isinstance(m, RailState)]
    assert not rail.closed
    service.close()
    assert rail.closed


def test_the_service_closes_its_rail_at_shutdown(
    fake_driver: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = _with_driver("fake")
    monkeypatch.setattr(
        actuate_service,
        "service_arguments",
        lambda service, argv: (argparse.Namespace(host="local"), config),
    )
    monkeypatch.setattr(actuate_service, "ServiceRuntime", FakeRuntime)
    assert actuate_service.main([]) == 0
    (rail,) = FakeRail.built
    assert rail.is_open
    assert rail.closed

    # A serve that fails still lets the rail go.
    def broken(self: FakeRuntime) -> None:
        raise RuntimeError("the session died")

    monkeypatch.setattr(FakeRuntime, "announce", broken)
    with pytest.raises(RuntimeError, match="session died"):
        actuate_service.main([])
    assert FakeRail.built[-1].closed


def test_a_service_that_cannot_start_lets_its_rail_go(fake_driver: None) -> None:
    class NoSubscriptions(FakeRuntime):
        def subscribe(self, topic: Topic[Message], handler: Callable[[Any], None]) -> None:
            raise RuntimeError("no session")

    with pytest.raises(RuntimeError, match="no session"):
        ActuateService(NoSubscriptions(_with_driver("fake")))  # type: ignore[arg-type]
    (rail,) = FakeRail.built
    assert rail.is_open
    assert rail.closed
    # A bad setting is found before the rail is taken at all.
    config = _with_driver("fake", watchdog_s=0.1)
    with pytest.raises(ConfigError, match="watchdog_s"):
        ActuateService(FakeRuntime(config))  # type: ignore[arg-type]
    assert len(FakeRail.built) == 1


# -- the Festo driver stands alone ------------------------------------------------------------


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module is not None:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_the_festo_driver_never_loads_the_simulated_rail() -> None:
    festo_files = sorted(RAILS.glob("festo*.py"))
    assert [p.name for p in festo_files] == ["festo.py", "festo_lines.py"]
    for path in festo_files:
        assert "services.actuate.rails.sim" not in _imports(path), path.name
    # Nor through anything they import: a fresh interpreter loads only the Festo driver.
    loaded = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys, services.actuate.rails.festo; "
            "print(' '.join(m for m in sys.modules if m.startswith('services.')))",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert "services.actuate.rails.festo" in loaded
    assert "services.actuate.rails.sim" not in loaded
    assert "services.actuate.rails.registry" not in loaded


def test_the_service_knows_no_driver_and_no_judge() -> None:
    imports = _imports(ROOT / "services" / "actuate" / "service.py")
    assert not [name for name in imports if name.startswith("services.actuate.rails.sim")]
    assert not [name for name in imports if name.startswith("services.actuate.rails.festo")]
    assert not [name for name in imports if name.startswith("services.actuate.judge")]
    assert "isinstance(self.rail" not in (ROOT / "services" / "actuate" / "service.py").read_text()


# -- one reach rule -------------------------------------------------------------------------

IMPACTS_M = [0.0, 0.1, -0.25, 0.35, -0.43, 0.45, 0.5, -0.53, 0.55, 0.6, -5.0]


def _policy_commits(config: RigConfig, x_m: float) -> float | None:
    """The target the estimate's policy sends for a shot whose every prediction says x_m."""
    policy = make_policy(config)
    policy.on_trigger(0.0)
    decision = None
    for k in range(config.behi.count):
        t_s = (k + 1) * 0.01
        decision = policy.on_prediction(Prediction(t_s=t_s, x_m=x_m, sigma_m=0.01, ttc_s=0.4))
    return decision.target_x_m if isinstance(decision, Decision) else None


def _actuate_moves(service: ActuateService, runtime: FakeRuntime, x_m: float) -> bool:
    rail = FakeRail.built[-1]
    before = len(rail.calls)
    _command(runtime, len(rail.calls) + 1, x_m)
    return len(rail.calls) > before


@pytest.mark.parametrize("soft_limit_m", [None, 0.2])
def test_estimate_and_actuate_refuse_the_same_impacts(
    fake_driver: None, soft_limit_m: float | None
) -> None:
    config = _with_driver("fake", **({"soft_limit_m": soft_limit_m} if soft_limit_m else {}))
    reach = RailReach.of(config)
    assert reach.refused_beyond_m == pytest.approx((soft_limit_m or 0.30) + 0.24)
    runtime = FakeRuntime(config)
    service = ActuateService(runtime)  # type: ignore[arg-type]
    refused_by_estimate = []
    refused_by_actuate = []
    for x_m in IMPACTS_M:
        target_m = _policy_commits(config, x_m)
        if target_m is None:
            refused_by_estimate.append(x_m)
        else:
            assert target_m == pytest.approx(reach.clip_m(x_m))
            assert abs(target_m) <= reach.soft_limit_m
        if not _actuate_moves(service, runtime, x_m):
            refused_by_actuate.append(x_m)
    expected = [x for x in IMPACTS_M if abs(x) > reach.refused_beyond_m]
    assert refused_by_estimate == refused_by_actuate == expected
    assert expected  # the grid has impacts on both sides of the bound
    assert len(expected) < len(IMPACTS_M)
    # Not finite: refused by the rule itself (a RailCommand cannot even carry one).
    assert reach.refuses(math.nan)
    assert reach.refuses(-math.inf)


def test_a_soft_limit_beyond_the_span_is_refused_by_both() -> None:
    config = parse_config({"actuate": {"soft_limit_m": 0.31}})
    with pytest.raises(ConfigError, match=r"soft_limit_m \(0\.31 m\) is beyond"):
        make_policy(config)
    with pytest.raises(ConfigError, match=r"soft_limit_m \(0\.31 m\) is beyond"):
        ActuateService(FakeRuntime(config))  # type: ignore[arg-type]


def test_the_state_says_busy_while_a_shot_holds_the_centre() -> None:
    # A catch whose target is the centre record leaves the carriage at x = 0 and still, yet
    # the shot holds until the ball is due and a command meanwhile is refused: the state
    # says busy, so a client (the demo) waits for the shot, not for x = 0.
    runtime = FakeRuntime(RigConfig())
    service = ActuateService(runtime)  # type: ignore[arg-type]
    runtime.handlers[runtime.keys.rail_command](
        RailCommand(
            shot_id=1,
            target_x_m=0.0,
            issued_us=now_ns() // 1000,
            issued_ns=now_ns(),
            reason="test",
            hold_s=0.2,
        )
    )
    service.tick()
    held = [m for m in runtime.sent if isinstance(m, RailState)][-1]
    assert abs(held.x_m) < 1e-9
    assert not held.moving
    assert held.busy
    done_s = service.rail.busy_until_s - now_ns() / 1e9
    assert 0.2 <= done_s <= 0.2 + RigConfig().rail.return_delay_s + 0.1
    time.sleep(done_s + 0.15)  # past the shot, and past the state's 10 Hz rate at rest
    service.tick()
    free = [m for m in runtime.sent if isinstance(m, RailState)][-1]
    assert not free.busy
