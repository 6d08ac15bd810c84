"""Every long command reports through hexdob_gcs.progress, on stderr: the bench's modes
(suite, --link-faults, --peer, --app-loss, --compute) and the sweep with fake runners (a
real bench run is minutes), and one real short ``identify`` over two test logs."""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

DATA = Path(__file__).resolve().parents[2] / "data"


@pytest.fixture(autouse=True)
def every_line(monkeypatch: pytest.MonkeyPatch) -> None:
    """These runs take no time: every progress line is printed (not one per 10 s)."""
    monkeypatch.setattr("hexdob_gcs.progress.PLAIN_EVERY_S", 0.0)


def _no_stdout(out: str) -> None:
    assert "left" not in out and "[1/" not in out, out  # progress never goes to stdout


async def test_bench_suite_progress_per_run_with_the_time_left(monkeypatch: pytest.MonkeyPatch,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    from hexdob_gcs.bench import runs
    from hexdob_gcs.bench.scenarios import load_scenario
    from hexdob_gcs.cli import bench

    calls = []

    async def fake_fly(spec: Any, **kw: Any) -> Any:
        calls.append(spec.controller)
        if spec.controller == "pid":
            raise RuntimeError("boom")
        metrics = SimpleNamespace(as_dict=lambda: {"rms_xy_m": 0.1}, rms_xy_m=0.123, track_mean_3d_m=0.2)
        return SimpleNamespace(metrics=metrics, sim_s=60.0, wall_s=6.0, resends_dropped=0, loop_stats={},
                               landed=True, land_error=None, trace=None)

    monkeypatch.setattr(runs, "fly", fake_fly)
    scn = load_scenario("steady-5").with_duration(5.0)
    plan = [runs.RunSpec(scn, c, 0) for c in ("dob", "pid", "dob-thesis")]
    args = argparse.Namespace(backend="pymavlink", run_timeout=None, vehicle_config=None, controller_config=None,
                              sitl_arg=[], traces=None)
    records, _ = await bench._fly_suite(args, plan, [], 0)
    out, err = capsys.readouterr()
    assert calls == ["dob", "pid", "dob-thesis"] and len(records) == 3
    assert "[1/3] steady-5 dob seed 0" in err and "left" in err
    assert "[2/3] steady-5 pid seed 0: FAILED" in err and "bench: steady-5 pid seed 0 failed: RuntimeError: boom" in err
    assert "0.123 m (10.0x)" in err and "[3/3] done in" in err
    _no_stdout(out)


def test_bench_link_faults_progress(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from hexdob_gcs.bench import linkfaults

    async def fake_fly_link(spec: Any, profile: str, **kw: Any) -> Any:
        raise TimeoutError(f"{profile} too slow")

    monkeypatch.setattr(linkfaults, "fly_link", fake_fly_link)
    args = argparse.Namespace(link_faults="clean,loss10", controller=None, scenario=None, duration=5.0, seeds=1,
                              seed_base=0, vehicle_config=None, controller_config=None, link_clock="lockstep",
                              run_timeout=None, sitl_arg=[])
    import asyncio

    doc = asyncio.run(linkfaults.run_table(args))
    out, err = capsys.readouterr()
    assert len(doc["runs"]) == 4
    assert "[1/4] clean dob seed 0" in err and "loss10 pid seed 0: FAILED TimeoutError: loss10 too slow" in err
    assert "left" in err and "[4/4] done in" in err
    _no_stdout(out)


def test_bench_peer_progress(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from hexdob_gcs.bench import peer

    async def fake_run_peer(args: Any, progress: Any) -> dict[str, Any]:
        ok = SimpleNamespace(ok=True, rms_xy_m=0.2, truth_rms_xy_m=0.19, max_xy_m=0.5, wall_s=30.0)
        bad = SimpleNamespace(ok=False, error="no EKF")
        for i, res in enumerate((ok, bad), 1):
            progress(i, 2, f"steady-5 dob #{i}", None)
            progress(i, 2, f"steady-5 dob #{i}", res)
        return {"summary": [], "goals": []}

    monkeypatch.setattr(peer, "run_peer", fake_run_peer)
    monkeypatch.setattr(peer, "table", lambda s: "TABLE")
    monkeypatch.setattr("hexdob_gcs.bench.report.write_reports", lambda *a, **k: 0)
    assert peer.run(argparse.Namespace(json=None, md=None)) == 0
    out, err = capsys.readouterr()
    assert "[1/2] peer steady-5 dob #1" in err and "RMS 0.200 m (truth 0.190)" in err
    assert "[peer 2/2] steady-5 dob #2: FAILED no EKF" in err and "left" in err
    assert out.strip() == "TABLE"


def test_bench_app_loss_progress(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from hexdob_gcs.bench import apploss

    async def fake_case(peer: str, case: str, **kw: Any) -> dict[str, Any]:
        return {"peer": peer, "case": case, "status": "ok", "error": ""}

    monkeypatch.setattr(apploss, "run_case", fake_case)
    results = apploss.run_cases(["ardupilot", "px4"], ["kill"], wind="steady-5")
    out, err = capsys.readouterr()
    assert len(results) == 2
    assert "[1/2] apploss: ardupilot kill in steady-5" in err and "apploss: px4 kill: ok; goals" in err
    assert "[2/2] done in" in err
    _no_stdout(out)


async def test_bench_compute_progress(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from hexdob_gcs.bench import compute

    async def fake_case(t: str, r: float, b: str, hold: float, clk: str, **kw: Any) -> dict[str, Any]:
        return {"target": t, "backend": b, "rate_hz": r}

    async def fake_soak(sim_s: float, window_s: float, progress: Any = None, **kw: Any) -> dict[str, Any]:
        for k in range(1, 4):
            progress(k * sim_s / 3, sim_s, {"speed_x": 9.0, "app_rss_mb": 80, "sitl_rss_mb": 40,
                                            "latency_ms": {"p99": 1.5}})
        return {"sim_s": sim_s}

    monkeypatch.setattr(compute, "_available", lambda t: None)
    monkeypatch.setattr(compute, "_child_case", fake_case)
    monkeypatch.setattr(compute, "plant_speed", lambda: {"speed_x": 50.0})
    monkeypatch.setattr(compute, "soak", fake_soak)
    args = argparse.Namespace(rates="100", backends="pymavlink", compute_targets="sitl", compute_clocks="auto",
                              compute_placement="shared", compute_s=1.0, soak_s=30.0)
    doc = await compute.run_compute(args)
    out, err = capsys.readouterr()
    assert len(doc["cases"]) == 1
    assert "[1/2] compute: real time, sitl, pymavlink, 100 Hz" in err and "[2/2] compute: plant speed" in err
    assert "[1/1] compute: lockstep soak: 30/30 s sim  9.0x" in err and "left" in err
    _no_stdout(out)


def test_sweep_progress_weighs_flights_and_counts_failures(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    import distributed

    from hexdob_gcs.sweep import cluster
    from hexdob_gcs.sweep.spec import code_fingerprint, load_spec
    from hexdob_gcs.sweep.store import ResultStore
    from tests.integration.sweep.conftest import SMALL_SPEC

    spec = tmp_path / "small.toml"
    spec.write_text(SMALL_SPEC)
    flights = load_spec(spec).flights()
    code = code_fingerprint()

    class Fut:
        def __init__(self, f: Any, i: int) -> None:
            self.key = cluster.TASK_PREFIX + f.key
            self.rec = {"key": f.key, "code": code, "error": "boom" if i == 2 else None}

        def result(self) -> dict[str, Any]:
            return self.rec

        def release(self) -> None:
            pass

    class Client:
        def scheduler_info(self) -> dict[str, Any]:
            return {"workers": {"w": 1}}

        def map(self, fn: Any, todo: list[Any], key: list[str]) -> list[Fut]:
            return [Fut(f, i) for i, f in enumerate(todo)]

        def cancel(self, futures: Any) -> None:
            pass

    @contextlib.contextmanager
    def fake_connect(workers: Any = None, scheduler: Any = None) -> Iterator[Client]:
        yield Client()

    monkeypatch.setattr(cluster, "connect", fake_connect)
    monkeypatch.setattr(distributed, "as_completed", iter)
    store = ResultStore(tmp_path / "out")
    run = cluster.run_sweep(flights, store)
    store.close()
    out, err = capsys.readouterr()
    assert run.flown == 8 and run.failed == 1
    assert "[1/8] flights" in err and "[3/8] flights: 1 failed" in err and "[8/8] done in" in err
    _no_stdout(out)


@pytest.mark.timeout(60)
def test_identify_two_logs_progress_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """One real identify (few bootstrap draws): a line per log read and per axis, the
    picture of the fit written (PNG)."""
    from hexdob_gcs.cli import main

    png = tmp_path / "fit.png"
    t0 = time.monotonic()
    rc = main(["identify", str(DATA / "app_identify.tlog"), str(DATA / "px4_identify.tlog"), "--draws", "20",
               "--json", "--plot", str(png)])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert out.lstrip().startswith("{") and "left" not in out  # stdout carries the JSON only
    assert "[1/4] reading" in err and "app_identify.tlog" in err and "[3/4] fitting roll (20 bootstrap draws)" in err
    assert "[4/4] done in" in err and f"plot: {png}" in err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image

    assert matplotlib.image.imread(png).shape[0] > 400
    assert time.monotonic() - t0 < 20
