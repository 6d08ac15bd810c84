"""Shared helpers of the fly suite: run ``hexdob-gcs fly`` as users do, record figures.

Every flight here is the real SITL (``sitl.launcher.SitlProcess``, a subprocess) over
loopback UDP on ephemeral ports. pymavlink flights run in lockstep, so they take as
long as the CPU needs; MAVSDK flights run on a sped-up clock.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[3]
# Set HEXDOB_FLY_FIGURES=/path/file.jsonl to collect the flights' figures (RMS, timing).
FIGURES = os.environ.get("HEXDOB_FLY_FIGURES")


def fly_cli(*args: str, timeout_s: float = 100.0) -> tuple[int, dict[str, Any], str]:
    """Run ``python -m hexdob_gcs fly ARGS --json``; returns (exit code, summary, stderr)."""
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "hexdob_gcs", "fly", *args, "--json"],
        capture_output=True, text=True, timeout=timeout_s, cwd=REPO,
    )
    summary: dict[str, Any] = {}
    out = proc.stdout.strip().splitlines()
    if out:
        try:
            summary = json.loads(out[-1])
        except json.JSONDecodeError:
            summary = {"raw_stdout": proc.stdout}
    summary["_wall_s"] = time.monotonic() - t0
    return proc.returncode, summary, proc.stderr


def step(summary: dict[str, Any], name: str) -> dict[str, Any]:
    for st in summary.get("steps", []):
        if st["name"] == name:
            return st
    raise AssertionError(f"no step {name!r} in {summary.get('steps')}: error {summary.get('error')!r}")


def record_figure(**fields: Any) -> None:
    """Append a line of figures (for reports; not an assertion) when HEXDOB_FLY_FIGURES is set."""
    if not FIGURES:
        return
    with Path(FIGURES).open("a", encoding="utf-8") as f:
        f.write(json.dumps(fields) + "\n")


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def flyh() -> Any:
    """The helpers above (test modules cannot import conftest under importlib mode)."""
    import types

    return types.SimpleNamespace(fly_cli=fly_cli, step=step, record_figure=record_figure, REPO=REPO)
