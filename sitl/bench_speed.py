"""SITL speed benchmark: simulated seconds per wall second at 1 kHz physics.

Run ``python -m sitl.bench_speed`` (``--json`` for one JSON object on stdout,
``--sim-s``, ``--repeat``). Each scenario hovers the thesis hexarotor at 10 m:

- ``physics-only``: :meth:`Plant.step` in 1 s chunks, level hover target set once.
- ``offboard-100hz/<wind>``: what the SITL does per 10 ms control period without
  MAVLink: one attitude target in, 10 physics steps, truth + IMU + position + attitude
  estimate out.

- ``mavlink-telemetry-50hz/steady-5``: the whole SITL server with its full telemetry
  encoded and sent over loopback UDP (:func:`sitl.server.bench_case`).

The figure is the best of ``--repeat`` runs (these machines are shared; the best run is
the least disturbed); the median is printed too.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

from sitl.plant import Plant
from sitl.plant_config import load_plant_config
from sitl.server import bench_case
from sitl.wind import load_wind


def _hovering_plant(wind: str, seed: int = 1) -> Plant:
    p = Plant(load_plant_config(), load_wind(wind), np.random.default_rng(seed))
    p.set_armed(True)
    p.reset_state((0.0, 0.0, -10.0))
    return p


def physics_only(sim_s: float) -> float:
    """Wall time (s) of ``sim_s`` s of hover in calm air, stepped in 1 s chunks."""
    p = _hovering_plant("calm")
    p.set_attitude_target((1.0, 0.0, 0.0, 0.0), p.hover_thrust_norm)
    n_chunk = round(1.0 / p.dt_s)
    chunks = max(1, round(sim_s))
    t0 = time.perf_counter()
    for _ in range(chunks):
        p.step(n_chunk)
    return time.perf_counter() - t0


def offboard_loop(wind: str) -> Callable[[float], float]:
    """Scenario factory: a 100 Hz client loop (target in, 10 steps, all outputs read)."""

    def run(sim_s: float) -> float:
        p = _hovering_plant(wind)
        n = round(0.01 / p.dt_s)
        q = (1.0, 0.0, 0.0, 0.0)
        th = p.hover_thrust_norm
        periods = max(1, round(sim_s / 0.01))
        t0 = time.perf_counter()
        for _ in range(periods):
            p.set_attitude_target(q, th)
            p.step(n)
            p.truth  # noqa: B018  (the read is the work being timed)
            p.imu()
            p.position_estimate()
            p.attitude_estimate()
        return time.perf_counter() - t0

    return run


def scenarios() -> dict[str, Callable[[float], float]]:
    """All scenarios, built-in first."""
    out: dict[str, Callable[[float], float]] = {"physics-only": physics_only}
    for w in ("calm", "thesis-sines", "dryden-moderate"):
        out[f"offboard-100hz/{w}"] = offboard_loop(w)
    out["mavlink-telemetry-50hz/steady-5"] = lambda sim_s: bench_case("telemetry_50hz", sim_s, "steady-5")
    return out


def _timed(fn: Callable[[float], float], sim_s: float) -> tuple[float, float]:
    """(wall s, CPU s of this process) of one run."""
    c0 = time.process_time()
    wall = fn(sim_s)
    return wall, time.process_time() - c0


def measure(sim_s: float = 30.0, repeat: int = 3, only: list[str] | None = None) -> list[dict[str, float | str]]:
    """Run every scenario ``repeat`` times; rows with best/median speed (× real time).

    ``speed_x_cpu`` divides by this process's CPU time instead of wall time: the figure
    on an idle core (wall time on a shared, loaded machine includes waiting for it).
    """
    rows: list[dict[str, float | str]] = []
    for name, fn in scenarios().items():
        if only and name not in only:
            continue
        runs = [_timed(fn, sim_s) for _ in range(max(1, repeat))]
        walls = [w for w, _ in runs]
        cpu = min(c for _, c in runs)
        best = min(walls)
        rows.append(
            {
                "scenario": name,
                "sim_s": sim_s,
                "physics_hz": 1000.0,
                "wall_s_best": best,
                "speed_x_best": sim_s / best,
                "speed_x_median": sim_s / statistics.median(walls),
                "speed_x_cpu": sim_s / cpu if cpu > 0 else float("inf"),
                "us_per_physics_step": best / (sim_s * 1000.0) * 1e6,
            }
        )
    return rows


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """CLI options."""
    parser.add_argument("--sim-s", type=float, default=30.0, help="simulated seconds per run (default 30)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per scenario; the best is reported (default 3)")
    parser.add_argument("--only", action="append", default=None, help="run only this scenario (repeatable)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print the table or JSON."""
    if args.sim_s <= 0 or args.repeat < 1:
        print("--sim-s must be > 0 and --repeat ≥ 1", file=sys.stderr)
        return 2
    rows = measure(args.sim_s, args.repeat, args.only)
    if args.json:
        print(json.dumps({"benchmark": "sitl-speed", "goal_speed_x": 50.0, "rows": rows}))
        return 0
    print(f"SITL speed, 1 kHz physics, {args.sim_s:g} s simulated, best of {args.repeat} (goal ≥ 50×)")
    print(f"{'scenario':<32} {'speed (× real time)':>20} {'median':>8} {'per CPU s':>10} {'µs/step':>8}")
    for r in rows:
        print(
            f"{r['scenario']!s:<32} {r['speed_x_best']:>20.1f} {r['speed_x_median']:>8.1f}"
            f" {r['speed_x_cpu']:>10.1f} {r['us_per_physics_step']:>8.2f}"
        )
    if os.name == "posix":
        print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (wall figures drop when it exceeds the cores)")
    print("reference: RotorPy 3.0 runs a 30 s hover at 1 kHz at about 0.5× real time")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m sitl.bench_speed``."""
    parser = argparse.ArgumentParser(prog="python -m sitl.bench_speed", description=__doc__.split("\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run(args)


if __name__ == "__main__":
    raise SystemExit(main())
