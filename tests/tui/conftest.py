"""Shared helpers for the console tests (this folder only)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest
from textual.pilot import Pilot


async def wait_until(pilot: Pilot[Any], pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Let the app run until ``pred()`` holds; fail after ``timeout_s`` (monotonic) saying what."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        await pilot.pause(0.05)


class ErrorRecorder:
    """Sample listener (runs in the control thread): horizontal error per named window."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.window: str | None = None
        self.errors: dict[str, list[float]] = {}

    def start(self, name: str) -> None:
        with self._lock:
            self.window = name
            self.errors.setdefault(name, [])

    def stop(self) -> None:
        with self._lock:
            self.window = None

    def __call__(self, s: Any) -> None:
        w = self.window
        if w is None or s.state is None or s.diag is None:
            return
        p, sp = s.state.position_ned_m, s.setpoint.position_ned_m
        self.errors[w].append(math.hypot(p[0] - sp[0], p[1] - sp[1]))

    def rms(self, name: str) -> float:
        e = self.errors[name]
        assert e, f"no samples in window {name!r}"
        return math.sqrt(sum(x * x for x in e) / len(e))


@pytest.fixture
def wait_for() -> Callable[..., Any]:
    """The :func:`wait_until` helper, as a fixture (importlib mode: no conftest imports)."""
    return wait_until


@pytest.fixture
def error_recorder() -> ErrorRecorder:
    return ErrorRecorder()
