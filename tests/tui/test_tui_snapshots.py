"""Snapshot tests of the console's main screen from fixed data (no clock in the frame)."""

from __future__ import annotations

from typing import Any

import pytest

from hexdob_gcs.tui.app import ConsoleApp
from hexdob_gcs.tui.backend import FixedBackend


def _app(**kw: Any) -> ConsoleApp:
    return ConsoleApp(FixedBackend(**kw))


@pytest.mark.parametrize("size", [(80, 24), (160, 48)], ids=["80x24", "160x48"])
def test_tui_main_screen_snapshot(snap_compare: Any, size: tuple[int, int]) -> None:
    assert snap_compare(_app(), terminal_size=size)


def test_tui_dob_off_snapshot(snap_compare: Any) -> None:
    # DOB toggled off by key, then logging on: both shown in the control panel
    assert snap_compare(_app(), press=["d", "_", "r", "_"], terminal_size=(80, 24))


def test_tui_disarm_confirmation_snapshot(snap_compare: Any) -> None:
    assert snap_compare(_app(), press=["x", "_"], terminal_size=(80, 24))
