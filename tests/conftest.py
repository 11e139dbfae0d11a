"""Shared fixtures and helpers: free loopback ports, a tiny trained model for the service tests,
and a collector of the messages on a key."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh

from shared.wire import Message, WireError, decode

TINY_SIZE_PX = 32


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


@pytest.fixture(scope="session")
def tiny_onnx(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A light BEHI model at 32 px for plumbing tests (services.infer.smoke)."""
    from services.infer.smoke import smoke_model

    return smoke_model(tmp_path_factory.mktemp("tiny-model"), size_px=TINY_SIZE_PX)


class Collector:
    """Decodes every sample on a key into a list, with a way to wait for a condition.

    A payload that does not decode (a fuzz test's own, on the same key) is skipped.
    """

    def __init__(self, session: zenoh.Session, key: str, kind: type[Message]) -> None:
        self.items: list[Any] = []
        self._changed = threading.Condition()
        self._kind = kind
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: Any) -> None:
        try:
            message = decode(sample.payload.to_bytes(), self._kind)
        except WireError:
            return
        with self._changed:
            self.items.append(message)
            self._changed.notify_all()

    def wait(self, condition: Callable[[list[Any]], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not condition(self.items):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(remaining)
            return True
