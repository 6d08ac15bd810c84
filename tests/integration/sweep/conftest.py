"""Shared pieces of the sweep tests: a small spec, its reference results, and a local
Dask cluster started as separate processes (``dask scheduler`` + ``dask worker``) on
127.0.0.1 that is always stopped."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

SMALL_SPEC = """
[sweep]
name = "small"
controllers = ["dob"]
scenarios = ["dryden-light"]
seeds = 2
duration_s = 4.0
takeoff_s = 2.0
warmup_s = 1.0

[grid.controller]
q_tau_s = [0.07, 0.12]

[grid.plant.attitude]
attitude_delay_s = [0.1, 0.15]
"""
"""8 flights of 9 s of simulated time each."""

BIN = Path(sys.executable).parent


@pytest.fixture
def small_spec(tmp_path: Path) -> Path:
    p = tmp_path / "small.toml"
    p.write_text(SMALL_SPEC)
    return p


@pytest.fixture(scope="session")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """key -> metrics of the small spec, flown one after another in this process."""
    from hexdob_gcs.sweep.cluster import run_flight
    from hexdob_gcs.sweep.spec import load_spec

    p = tmp_path_factory.mktemp("ref") / "small.toml"
    p.write_text(SMALL_SPEC)
    out = {}
    for f in load_spec(p).flights():
        rec = run_flight(f)
        assert rec["error"] is None, rec["error"]
        out[f.key] = json.loads(json.dumps(rec["metrics"]))
    return out


def stored_metrics(path: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for line in path.read_text().splitlines():
        rec = json.loads(line)
        assert rec["key"] not in out, "a flight stored twice"
        out[rec["key"]] = rec["metrics"]
    return out


def wait_for(cond: Any, timeout_s: float, what: str, proc: subprocess.Popen[Any] | None = None) -> None:
    """Poll a condition (a file appearing, a line count) until a deadline."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process ended (rc {proc.returncode}) while waiting for {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.05)


@dataclass
class DaskProcs:
    address: str
    scheduler: subprocess.Popen[Any]
    workers: list[subprocess.Popen[Any]] = field(default_factory=list)


def _stop(p: subprocess.Popen[Any]) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            return
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[DaskProcs]:
    """``dask scheduler`` and two ``dask worker --no-nanny`` processes on 127.0.0.1."""
    sched_file = tmp_path / "scheduler.json"
    logs = tmp_path / "dask-logs"
    logs.mkdir()
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    sched = subprocess.Popen(
        [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
         "--scheduler-file", str(sched_file)],
        stdout=(logs / "scheduler.out").open("w"), stderr=subprocess.STDOUT, env=env, start_new_session=True)
    procs = DaskProcs(address="", scheduler=sched)
    try:
        wait_for(lambda: sched_file.exists() and sched_file.stat().st_size > 0, 60, "the scheduler file", sched)
        wait_for(lambda: "address" in sched_file.read_text(), 10, "the scheduler address", sched)
        procs.address = json.loads(sched_file.read_text())["address"]
        for i in range(2):
            procs.workers.append(subprocess.Popen(
                [str(BIN / "dask"), "worker", "--scheduler-file", str(sched_file), "--nthreads", "1",
                 "--no-nanny", "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{i}"],
                stdout=(logs / f"worker{i}.out").open("w"), stderr=subprocess.STDOUT, env=env,
                start_new_session=True))
        from distributed import Client

        with Client(procs.address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield procs
    finally:
        for w in procs.workers:
            _stop(w)
        _stop(sched)
