"""Start-up and idle-CPU figures of the real autopilots (a benchmark command, not a test).

::

    python -m sitl.peers.measure --speedups 1,5,10 --idle-s 10 --json out/peers.json

For each ArduPilot speed-up: wall and simulated time from spawn to "ready to fly in
GUIDED" (see :mod:`sitl.peers.ardupilot`), the achieved speed-up while idle on the
ground, and the CPU the autopilot and this launcher use while idle (percent of one
core over ``--idle-s`` of wall time); then the same for PX4 SIH (``--px4-runs`` starts).
Prints a table and writes JSON. Figures depend on the machine's load: the load average
is recorded with them.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from sitl.peers.ardupilot import ArduPilotSitl
from sitl.peers.common import PeerNotFound, cpu_seconds
from sitl.peers.px4 import Px4Sitl


async def _idle(pid: int, idle_s: float, clock: Any = None) -> dict[str, float]:
    c0, p0, w0 = cpu_seconds(pid) or 0.0, time.process_time(), time.monotonic()
    s0 = clock() if clock is not None else None
    await asyncio.sleep(idle_s)  # measuring over a wall-time window is the point here
    c1, p1, w1 = cpu_seconds(pid) or 0.0, time.process_time(), time.monotonic()
    out = {"autopilot_cpu_pct": 100.0 * (c1 - c0) / (w1 - w0), "launcher_cpu_pct": 100.0 * (p1 - p0) / (w1 - w0)}
    if clock is not None and s0 is not None:
        out["achieved_speedup"] = (clock() - s0) / (w1 - w0)
    return out


async def measure_ardupilot(speedup: float, idle_s: float) -> dict[str, Any]:
    t0 = time.monotonic()
    async with ArduPilotSitl(speedup=speedup) as ap:
        row: dict[str, Any] = {"peer": "ardupilot", "speedup": speedup, "ready_wall_s": ap.ready_wall_s,
                               "ready_sim_s": ap.ready_sim_s, "start_wall_s": time.monotonic() - t0}
        assert ap.pid is not None
        row.update(await _idle(ap.pid, idle_s, lambda: ap.time_boot_s))
    return row


async def measure_px4(idle_s: float) -> dict[str, Any]:
    t0 = time.monotonic()
    async with Px4Sitl() as px:
        row: dict[str, Any] = {"peer": "px4", "speedup": 1.0, "ready_wall_s": px.ready_wall_s, "ready_sim_s": None,
                               "start_wall_s": time.monotonic() - t0}
        assert px.pid is not None
        row.update(await _idle(px.pid, idle_s))
    return row


def _fmt(v: Any, nd: int = 1) -> str:
    return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


async def _measure(args: argparse.Namespace) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for k in [float(x) for x in args.speedups.split(",") if x]:
        rows.append(await measure_ardupilot(k, args.idle_s))
    for _ in range(args.px4_runs):
        rows.append(await measure_px4(args.idle_s))
    return rows


def _report(args: argparse.Namespace, rows: list[dict[str, Any]]) -> int:
    load = os.getloadavg()
    print(f"{'peer':<10} {'speedup':>7} {'ready wall s':>12} {'ready sim s':>11} {'achieved x':>10} "
          f"{'autopilot CPU %':>15} {'launcher CPU %':>14}")
    for r in rows:
        print(f"{r['peer']:<10} {_fmt(r['speedup'], 0):>7} {_fmt(r['ready_wall_s']):>12} {_fmt(r['ready_sim_s']):>11} "
              f"{_fmt(r.get('achieved_speedup')):>10} {_fmt(r['autopilot_cpu_pct']):>15} "
              f"{_fmt(r['launcher_cpu_pct']):>14}")
    print(f"(idle window {args.idle_s:g} s wall; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; "
          f"{os.cpu_count()} cores)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"rows": rows, "loadavg": load, "idle_s": args.idle_s}, indent=1),
                                   encoding="utf-8")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.peers.measure", description=__doc__.split("\n\n")[0])
    p.add_argument("--speedups", default="1,5,10", help="ArduPilot speed-ups to measure (comma-separated)")
    p.add_argument("--px4-runs", type=int, default=2, help="PX4 starts to measure")
    p.add_argument("--idle-s", type=float, default=10.0, help="idle window for the CPU figures (wall s)")
    p.add_argument("--json", default=None, help="write the rows here")
    args = p.parse_args(argv)
    try:
        rows = asyncio.run(_measure(args))
    except PeerNotFound as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    return _report(args, rows)


if __name__ == "__main__":
    sys.exit(main())
