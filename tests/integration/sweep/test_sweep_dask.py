"""The same flights give the same results however they are scheduled: flown one by one in
this process, on a local cluster of two worker processes, on a cluster started
separately (``dask scheduler`` + ``dask worker`` on 127.0.0.1, reached with
``--scheduler``), and with a worker killed mid-sweep."""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.cli import main
from hexdob_gcs.sweep.cluster import run_sweep
from hexdob_gcs.sweep.spec import load_spec
from hexdob_gcs.sweep.store import ResultStore

from .conftest import DaskProcs, stored_metrics

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(240)
def test_local_cluster_matches_flights_flown_in_process(small_spec: Path, tmp_path: Path,
                                                        reference: dict[str, Any]) -> None:
    store = ResultStore(tmp_path / "local")
    run = run_sweep(load_spec(small_spec).flights(), store, workers=2, progress=False)
    store.close()
    assert run.workers == 2 and run.flown == 8 and not run.lost
    assert stored_metrics(store.path) == reference


@pytest.mark.timeout(240)
def test_external_cluster_gives_identical_results(small_spec: Path, tmp_path: Path, dask_cluster: DaskProcs,
                                                  reference: dict[str, Any],
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ext"
    assert main(["sweep", str(small_spec), "--scheduler", dask_cluster.address, "--out", str(out),
                 "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "on 2 workers" in captured.err
    assert "mean" in captured.out and "p95" in captured.out and "worst" in captured.out
    assert stored_metrics(out / "flights.jsonl") == reference
    # run again: everything is there, nothing flies
    assert main(["sweep", str(small_spec), "--scheduler", dask_cluster.address, "--out", str(out),
                 "--no-progress"]) == 0
    assert "8 already in" in capsys.readouterr().err


@pytest.mark.timeout(240)
def test_a_worker_killed_mid_sweep_changes_nothing(small_spec: Path, tmp_path: Path, dask_cluster: DaskProcs,
                                                   reference: dict[str, Any]) -> None:
    killed: list[int] = []
    pids = {w.pid for w in dask_cluster.workers}

    def kill_the_other(rec: dict[str, Any]) -> None:
        if killed:
            return
        # the worker that did not deliver this record is flying a flight right now
        victim = next(p for p in dask_cluster.workers if p.pid != rec["timing"]["pid"])
        os.kill(victim.pid, signal.SIGKILL)
        victim.wait(timeout=10)
        killed.append(victim.pid)

    store = ResultStore(tmp_path / "killed")
    run = run_sweep(load_spec(small_spec).flights(), store, scheduler=dask_cluster.address,
                    progress=False, on_record=kill_the_other)
    store.close()
    assert killed, "no record arrived"
    assert any(w.pid == killed[0] and w.poll() is not None for w in dask_cluster.workers)
    assert not run.lost and run.flown == 8
    assert stored_metrics(store.path) == reference
    assert {r["timing"]["pid"] for r in ResultStore(tmp_path / "killed")} <= pids
