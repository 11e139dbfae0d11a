"""A fake of the `gpiod` 2.x package at its API boundary, for tests without a GPIO chip.

It stands in for the module (`FakeGpiod` has the attributes the drivers use: `request_lines`,
`LineSettings`, `EdgeEvent`, `line`, `RequestReleasedError`) and for the chips behind it
(`FakeChip`: line levels, who holds a line, edge events). The enums, `LineSettings` and
`EdgeEvent` are the real package's own classes, so a value the driver builds is exactly what
it would hand to libgpiod; tests/test_gpio.py checks the fake's functions against the real
signatures.

What it mirrors of the real library and kernel (gpiod 2.5.0, checked by introspection and
against the library on this machine):
- `request_lines(path, config, consumer=None, event_buffer_size=None, output_values=None)`;
  config keys are offsets or tuples of offsets; a repeated offset is a ValueError.
- A missing chip raises FileNotFoundError (errno ENOENT), a line another request holds
  raises OSError errno EBUSY, as the C extension raises them from the kernel's errno.
- Values are logical: with `active_low` the physical level is inverted, and edge events
  report logical edges (RISING_EDGE = the line became active).
- Edge timestamps come from the clock the line asked for (`event_clock`): CLOCK_MONOTONIC
  by default, CLOCK_REALTIME on request.
- Setting an input line is refused with OSError errno EPERM, as the kernel refuses it.
- Any call on a released request raises `gpiod.RequestReleasedError`.
Not mirrored: the kernel's own debouncer (`debounce_period` is recorded, not applied), line
names, `reconfigure_lines` and the info events.
"""

from __future__ import annotations

import errno
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import timedelta

import gpiod
from gpiod.line import Clock, Direction, Edge, Value

Listener = Callable[[int, int, int], None]


@dataclass
class LineChange:
    """One physical level change on a fake chip: monotonic ns, line offset, level 0/1."""

    t_ns: int
    offset: int
    level: int
    # "output": set by a request; "input": driven from outside (a sensor, the controller).
    source: str


@dataclass
class _Held:
    request: FakeLineRequest
    settings: gpiod.LineSettings


@dataclass
class FakeChip:
    """A GPIO chip: physical line levels, the requests holding lines, and a change log."""

    path: str
    num_lines: int = 64
    levels: dict[int, int] = field(default_factory=dict)
    changes: list[LineChange] = field(default_factory=list)
    _held: dict[int, _Held] = field(default_factory=dict)
    _foreign: dict[int, str] = field(default_factory=dict)
    _listeners: list[Listener] = field(default_factory=list)
    _lock: threading.RLock = field(default_factory=threading.RLock)

    def hold(self, offset: int, consumer: str = "another-process") -> None:
        """Mark a line as held by another process: requesting it fails with EBUSY."""
        self._foreign[offset] = consumer

    def level(self, offset: int) -> int:
        """The physical level (0 or 1) of a line."""
        with self._lock:
            return self.levels.get(offset, 0)

    def listen(self, listener: Listener) -> None:
        """Call listener(offset, level, t_ns) after every output level change."""
        self._listeners.append(listener)

    def consumer(self, offset: int) -> str | None:
        """Who holds a line, as `gpioinfo` shows it (None when it is free)."""
        with self._lock:
            if offset in self._foreign:
                return self._foreign[offset]
            held = self._held.get(offset)
            return None if held is None else held.request.consumer

    def drive(self, offset: int, level: int, *, t_ns: int | None = None) -> None:
        """Drive an input line from outside to a physical level, making its edge events.

        t_ns: the kernel timestamp on CLOCK_MONOTONIC (now when None); a line that asked for
        CLOCK_REALTIME gets it shifted by the current realtime - monotonic offset.
        """
        with self._lock:
            old = self.levels.get(offset, 0)
            self.levels[offset] = level
            mono_ns = time.monotonic_ns() if t_ns is None else t_ns
            self.changes.append(LineChange(mono_ns, offset, level, "input"))
            held = self._held.get(offset)
            if held is None or old == level:
                return
            settings = held.settings
            if settings.direction != Direction.INPUT:
                return
            became_active = bool(level) != settings.active_low
            wanted = {
                Edge.RISING: became_active,
                Edge.FALLING: not became_active,
                Edge.BOTH: True,
            }.get(settings.edge_detection, False)
            if not wanted:
                return
            stamp = mono_ns
            if settings.event_clock == Clock.REALTIME:
                stamp = mono_ns + time.time_ns() - time.monotonic_ns()
            kind = (
                gpiod.EdgeEvent.Type.RISING_EDGE
                if became_active
                else gpiod.EdgeEvent.Type.FALLING_EDGE
            )
            held.request._push(kind, stamp, offset)

    def pulse(self, offset: int, width_s: float, *, t_ns: int | None = None) -> None:
        """A pulse from outside: the line goes high at t_ns and low width_s later."""
        start = time.monotonic_ns() if t_ns is None else t_ns
        self.drive(offset, 1, t_ns=start)
        self.drive(offset, 0, t_ns=start + round(width_s * 1e9))

    def _set_output(self, offset: int, level: int, *, initial: bool = False) -> None:
        with self._lock:
            if not initial and self.levels.get(offset, 0) == level:
                return
            self.levels[offset] = level
            t_ns = time.monotonic_ns()
            self.changes.append(LineChange(t_ns, offset, level, "output"))
        for listener in list(self._listeners):
            listener(offset, level, t_ns)

    def _request(self, request: FakeLineRequest, config: dict[int, gpiod.LineSettings]) -> None:
        with self._lock:
            for offset in config:
                if not 0 <= offset < self.num_lines:
                    raise OSError(errno.EINVAL, os.strerror(errno.EINVAL))
                if offset in self._foreign or offset in self._held:
                    raise OSError(errno.EBUSY, os.strerror(errno.EBUSY))
            for offset, settings in config.items():
                self._held[offset] = _Held(request, settings)

    def _release(self, request: FakeLineRequest) -> None:
        with self._lock:
            for offset in [o for o, h in self._held.items() if h.request is request]:
                del self._held[offset]


class FakeLineRequest:
    """The fake of `gpiod.LineRequest`: values and edge events of the requested lines."""

    def __init__(
        self,
        chip: FakeChip,
        settings: dict[int, gpiod.LineSettings],
        consumer: str | None,
        event_buffer_size: int | None,
    ) -> None:
        self._chip = chip
        self.settings = settings
        self.consumer = consumer
        self.event_buffer_size = event_buffer_size
        self._events: list[gpiod.EdgeEvent] = []
        self._seqno = 0
        self._line_seqno: dict[int, int] = {}
        self._ready = threading.Condition(chip._lock)
        self._released = False

    def __bool__(self) -> bool:
        return not self._released

    def __enter__(self) -> FakeLineRequest:
        self._check_released()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def _check_released(self) -> None:
        if self._released:
            raise gpiod.RequestReleasedError()

    @property
    def chip_name(self) -> str:
        """The chip's name, as the real request reports it."""
        self._check_released()
        return os.path.basename(self._chip.path)

    @property
    def offsets(self) -> list[int]:
        """The requested line offsets."""
        self._check_released()
        return list(self.settings)

    @property
    def num_lines(self) -> int:
        """How many lines this request holds."""
        return len(self.offsets)

    def release(self) -> None:
        """Give the lines back (again: a no-op); later calls raise RequestReleasedError."""
        if self._released:
            return
        self._released = True
        self._chip._release(self)

    def _offset(self, line: int | str) -> int:
        if not isinstance(line, int) or line not in self.settings:
            raise ValueError(f"unknown line name: {line}")
        return line

    def get_value(self, line: int | str) -> Value:
        """The logical value of one requested line."""
        return self.get_values([line])[0]

    def get_values(self, lines: Iterable[int | str] | None = None) -> list[Value]:
        """Logical values of the given lines (all requested lines when None)."""
        self._check_released()
        offsets = [self._offset(x) for x in (self.offsets if lines is None else lines)]
        return [
            Value(int(bool(self._chip.level(o)) != self.settings[o].active_low)) for o in offsets
        ]

    def set_value(self, line: int | str, value: Value) -> None:
        """Set one output line to a logical value."""
        self.set_values({line: value})

    def set_values(self, values: dict[int | str, Value]) -> None:
        """Set output lines to logical values, in the dict's order."""
        self._check_released()
        for line, value in values.items():
            offset = self._offset(line)
            if self.settings[offset].direction != Direction.OUTPUT:
                raise OSError(errno.EPERM, os.strerror(errno.EPERM))
            active = value == Value.ACTIVE
            self._chip._set_output(offset, int(active != self.settings[offset].active_low))

    def _push(self, kind: gpiod.EdgeEvent.Type, timestamp_ns: int, offset: int) -> None:
        with self._ready:
            self._seqno += 1
            self._line_seqno[offset] = self._line_seqno.get(offset, 0) + 1
            self._events.append(
                gpiod.EdgeEvent(
                    kind.value, timestamp_ns, offset, self._seqno, self._line_seqno[offset]
                )
            )
            self._ready.notify_all()

    def wait_edge_events(self, timeout: timedelta | float | None = None) -> bool:
        """Wait up to timeout (seconds or a timedelta; None: forever) for edge events."""
        self._check_released()
        seconds = timeout.total_seconds() if isinstance(timeout, timedelta) else timeout
        with self._ready:
            return self._ready.wait_for(lambda: bool(self._events), timeout=seconds)

    def read_edge_events(self, max_events: int | None = None) -> list[gpiod.EdgeEvent]:
        """Take the pending edge events (at most max_events), oldest first."""
        self._check_released()
        with self._ready:
            count = len(self._events) if max_events is None else max_events
            taken, self._events = self._events[:count], self._events[count:]
            return taken


class FakeGpiod:
    """Stands in for the `gpiod` module: its request_lines, classes and enums over fake chips."""

    LineSettings = gpiod.LineSettings
    EdgeEvent = gpiod.EdgeEvent
    LineRequest = FakeLineRequest
    RequestReleasedError = gpiod.RequestReleasedError
    line = gpiod.line

    def __init__(self) -> None:
        self.chips: dict[str, FakeChip] = {}
        self.requests: list[FakeLineRequest] = []

    def add_chip(self, path: str = "/dev/gpiochip0", num_lines: int = 64) -> FakeChip:
        """A chip at path with num_lines lines, all low and free."""
        chip = FakeChip(path, num_lines)
        self.chips[path] = chip
        return chip

    def request_lines(
        self,
        path: str,
        config: dict[Iterable[int | str] | int | str, gpiod.LineSettings | None],
        consumer: str | None = None,
        event_buffer_size: int | None = None,
        output_values: dict[int | str, Value] | None = None,
    ) -> FakeLineRequest:
        """Request lines of the chip at path, as `gpiod.request_lines` does."""
        chip = self.chips.get(path)
        if chip is None:
            raise OSError(errno.ENOENT, os.strerror(errno.ENOENT))
        flat: dict[int, gpiod.LineSettings] = {}
        for key, settings in config.items():
            for line in [key] if isinstance(key, int | str) else list(key):
                if not isinstance(line, int):
                    raise OSError(errno.ENOENT, os.strerror(errno.ENOENT))
                if line in flat:
                    raise ValueError(
                        f"line must be configured exactly once - offset {line} repeats"
                    )
                flat[line] = settings or gpiod.LineSettings()
        request = FakeLineRequest(chip, flat, consumer, event_buffer_size)
        chip._request(request, flat)
        self.requests.append(request)
        for offset, settings in flat.items():
            if settings.direction == Direction.OUTPUT:
                value = (output_values or {}).get(offset, settings.output_value)
                chip._set_output(
                    offset, int((value == Value.ACTIVE) != settings.active_low), initial=True
                )
        return request
