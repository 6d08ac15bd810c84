"""Compute figures: ``hexdob-gcs bench --compute``.

1. **Real-time loop cases**, one per (rate, backend), default 100 and 250 Hz with the
   pymavlink and MAVSDK backends. Each case runs in a fresh child process (so its peak
   memory is its own): a real-time SITL (``SitlProcess(lockstep=False)``, thesis-sines
   wind), the project's :class:`ControlLoop` with
   the ``dob`` controller, state messages requested at the loop rate
   (SET_MESSAGE_INTERVAL); take off to 10 m, then hold for ``--compute-s`` while the
   loop's samples are recorded. Reported, over the hold only:

   - period jitter ``|period - 1/rate|`` (ms) p50 / p99 / max;
   - telemetry-to-setpoint latency (ms) p50 / p99 / max: from the arrival of the state
     used to the end of the send (``LoopSample.latency_s``);
   - CPU share (CPU seconds / wall seconds; 1.0 = one core) of the app (``getrusage``,
     all its threads) and of the SITL (``/proc/PID/stat``); peak memory (``VmHWM``,
     MB) of both.

   The case is flown with the loop on the vehicle clock (it runs each period as the
   state arrives) and, for comparison, on the monotonic clock (fixed deadlines; the
   latency then includes the phase between telemetry and deadline).
2. **SITL speed**: simulated seconds per wall second of the bare plant (1 kHz physics,
   hover, no MAVLink) and of a lockstep flight with the control loop over MAVLink.
3. **Soak**: a lockstep flight of ``--soak-s`` simulated seconds (one hour for the real
   figure) in the thesis-sines wind; every window of 60 s simulated it samples the RSS
   of the app and of the SITL, the speed and the loop latency. Reported: memory at the
   start and end and the growth after the first window, the speed of the first and the
   last windows, and the vehicle-clock drift (vehicle time against periods × period).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import resource
import sys
import time
from typing import Any

import numpy as np

CLK_TCK = os.sysconf("SC_CLK_TCK")


# -- /proc helpers --------------------------------------------------------------------------
def proc_cpu_s(pid: int | str = "self") -> float:
    """User + system CPU seconds of a process (all threads), from /proc/PID/stat."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def proc_mem_mb(pid: int | str = "self") -> dict[str, float]:
    """``rss_mb`` (VmRSS) and ``peak_mb`` (VmHWM) of a process, MB (1e6 bytes)."""
    out = {"rss_mb": math.nan, "peak_mb": math.nan}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                out["rss_mb"] = int(line.split()[1]) * 1024 / 1e6
            elif line.startswith("VmHWM:"):
                out["peak_mb"] = int(line.split()[1]) * 1024 / 1e6
    return out


def pct(values: list[float] | np.ndarray, scale: float = 1e3) -> dict[str, float | int]:
    """p50 / p99 / max of ``values`` × ``scale`` (default s → ms), NaNs dropped."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)] * scale
    if a.size == 0:
        return {"n": 0, "p50": math.nan, "p99": math.nan, "max": math.nan}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


def _sitl_pid(sitl: Any) -> int | None:
    for name in ("pid",):
        v = getattr(sitl, name, None)
        if isinstance(v, int):
            return v
    for name in ("process", "proc", "_proc", "_process"):
        p = getattr(sitl, name, None)
        if p is not None and isinstance(getattr(p, "pid", None), int):
            return int(p.pid)
    return None


def _configs() -> tuple[Any, Any]:
    from hexdob_gcs.config import load_controller_config, load_vehicle_config

    return load_vehicle_config(None), load_controller_config(None)


async def _engage(link: Any, loop: Any, task: asyncio.Task[Any], lockstep: bool = False) -> None:
    """Arm, OFFBOARD (retried while the loop streams setpoints), then let the controller fly."""
    from hexdob_gcs.bench.runs import ENGAGE_AT_S, engage_at

    await engage_at(link, loop, task, ENGAGE_AT_S if lockstep else None)


# -- 1. real-time case (runs in a child process) ------------------------------------------
async def realtime_case(rate_hz: float, backend: str, hold_s: float, clock: str = "vehicle",
                        wind: str = "thesis-sines", seed: int = 0) -> dict[str, Any]:
    """One real-time case (see the module docstring); returns its figures."""
    from hexdob_gcs.controllers import make_controller
    from hexdob_gcs.link import open_link
    from hexdob_gcs.runner import ControlLoop
    from hexdob_gcs.types import Setpoint
    from sitl.launcher import SitlProcess

    vcfg, ccfg = _configs()
    extra: list[str] = []
    async with SitlProcess(wind=wind, seed=seed, lockstep=False, extra_args=extra) as sitl:
        pid = _sitl_pid(sitl)
        url = sitl.client_url if backend == "pymavlink" else sitl.mavsdk_url
        async with open_link(url, backend) as link:
            await link.wait_vehicle(timeout_s=15.0)
            refused = await _request_rates(link, rate_hz)
            ctl = make_controller("dob", vcfg, ccfg, 1.0 / rate_hz)
            loop = ControlLoop(link, ctl, rate_hz=rate_hz, clock=clock)
            loop.setpoint = Setpoint(position_ned_m=(0.0, 0.0, -10.0))
            task = asyncio.create_task(loop.run())
            samples: list[Any] = []
            recording = False

            def on_sample(s: Any) -> None:
                if recording:
                    samples.append((s.period_s, s.latency_s, s.telemetry_age_s))

            loop.add_sample_listener(on_sample)
            try:
                await _engage(link, loop, task)
                await loop.wait_for(lambda s: s.state is not None and s.state.position_ned_m[2] < -9.0, 40.0)
                await asyncio.sleep(2.0)  # settle at the hold point before measuring
                cpu_app0, cpu_sitl0 = _cpu_self(), (proc_cpu_s(pid) if pid else math.nan)
                w0 = time.monotonic()
                recording = True
                await asyncio.sleep(hold_s)
                recording = False
                wall = time.monotonic() - w0
                cpu_app = (_cpu_self() - cpu_app0) / wall
                cpu_sitl = (proc_cpu_s(pid) - cpu_sitl0) / wall if pid else math.nan
                mem_sitl = proc_mem_mb(pid) if pid else {"rss_mb": math.nan, "peak_mb": math.nan}
                st = link.snapshot.state
                z = st.position_ned_m[2] if st else math.nan
                stats = loop.stats()
            finally:
                loop.stop()
                try:
                    await asyncio.wait_for(task, 5.0)
                except Exception:
                    task.cancel()
    per = np.array([s[0] for s in samples], dtype=float)
    lat = np.array([s[1] for s in samples], dtype=float)
    mem_app = proc_mem_mb("self")
    return {
        "rate_hz": rate_hz, "backend": backend, "clock": clock, "hold_s": round(wall, 2),
        "rate_requests_refused": refused,
        "periods": int(np.isfinite(per).sum()),
        "period_ms": pct(per),
        "jitter_ms": pct(np.abs(per - 1.0 / rate_hz)),
        "latency_ms": pct(lat),
        "cpu_app": round(cpu_app, 4), "cpu_sitl": round(cpu_sitl, 4) if math.isfinite(cpu_sitl) else None,
        "app_peak_mb": round(max(mem_app["peak_mb"], resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6), 1),
        "sitl_peak_mb": round(mem_sitl["peak_mb"], 1) if math.isfinite(mem_sitl["peak_mb"]) else None,
        "altitude_m": round(-z, 2) if math.isfinite(z) else None,
        "missed_deadlines": stats.get("missed_deadlines"),
        "watchdog_hold_events": stats.get("watchdog_hold_events"),
        "loop_stats": {k: stats.get(k) for k in ("jitter_ms", "latency_ms", "compute_ms")},
    }


def _cpu_self() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


STATE_MESSAGES = {"LOCAL_POSITION_NED": 32, "ATTITUDE_QUATERNION": 31, "HIGHRES_IMU": 105, "DEBUG_VECT": 250}
MAV_CMD_SET_MESSAGE_INTERVAL = 511


async def _request_rates(link: Any, rate_hz: float) -> list[str]:
    """SET_MESSAGE_INTERVAL for the state messages at the loop rate (both backends'
    ``command_long``); returns what was refused."""
    refused: list[str] = []
    for name, msg_id in STATE_MESSAGES.items():
        try:
            await link.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), 1e6 / rate_hz))
        except Exception as exc:
            refused.append(f"{name}: {exc}")
    return refused


async def _child_case(rate_hz: float, backend: str, hold_s: float, clock: str, timeout_s: float) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "hexdob_gcs.bench.compute", "case", "--rate", str(rate_hz),
           "--backend", backend, "--hold-s", str(hold_s), "--clock", clock]
    proc = await asyncio.create_subprocess_exec(*cmd, stdout=asyncio.subprocess.PIPE,
                                                stderr=asyncio.subprocess.PIPE)
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout_s)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        return {"rate_hz": rate_hz, "backend": backend, "clock": clock, "error": f"timed out after {timeout_s:.0f} s"}
    lines = [ln for ln in out.decode().splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = err.decode().strip().splitlines()[-3:]
        return {"rate_hz": rate_hz, "backend": backend, "clock": clock,
                "error": f"exit {proc.returncode}: {' | '.join(tail)}"}
    return dict(json.loads(lines[-1]))


# -- 2. SITL speed -------------------------------------------------------------------------
def plant_speed(sim_s: float = 20.0) -> dict[str, Any]:
    """Simulated seconds per wall second of the bare plant hovering (1 kHz physics)."""
    from sitl.params import load_plant_config
    from sitl.plant import Plant
    from sitl.wind import load_wind

    plant = Plant(load_plant_config(None), load_wind("thesis-sines"), np.random.default_rng(0))
    plant.set_armed(True)
    plant.reset_state((0.0, 0.0, -10.0))
    q = (1.0, 0.0, 0.0, 0.0)
    n = int(round(0.01 / plant.dt_s))
    steps = int(sim_s / 0.01)
    t0 = time.perf_counter()
    for _ in range(steps):
        plant.set_attitude_target(q, plant.hover_thrust_norm)
        plant.step(n)
        plant.imu()
        plant.position_estimate()
    wall = time.perf_counter() - t0
    return {"physics_hz": round(1.0 / plant.dt_s), "sim_s": sim_s, "wall_s": round(wall, 3),
            "speed_x": round(sim_s / wall, 1)}


# -- 3. soak -------------------------------------------------------------------------------
async def soak(sim_s: float, window_s: float = 60.0, wind: str = "thesis-sines",
               progress: Any = None) -> dict[str, Any]:
    """Lockstep flight of ``sim_s`` simulated seconds; memory and timing per window."""
    from hexdob_gcs.bench.runs import LOCKSTEP_PERIOD_S, SITL_IDLE_S
    from hexdob_gcs.controllers import make_controller
    from hexdob_gcs.link import open_link
    from hexdob_gcs.runner import ControlLoop
    from hexdob_gcs.types import Setpoint
    from sitl.launcher import SitlProcess

    vcfg, ccfg = _configs()
    windows: list[dict[str, Any]] = []
    async with SitlProcess(wind=wind, seed=0, lockstep=True, extra_args=["--idle-s", str(SITL_IDLE_S)]) as sitl:
        pid = _sitl_pid(sitl)
        async with open_link(sitl.client_url, "pymavlink") as link:
            await link.wait_vehicle(timeout_s=15.0)
            ctl = make_controller("dob", vcfg, ccfg, LOCKSTEP_PERIOD_S)
            loop = ControlLoop(link, ctl, rate_hz=1.0 / LOCKSTEP_PERIOD_S, clock="lockstep")
            loop.setpoint = Setpoint(position_ned_m=(0.0, 0.0, -10.0))
            task = asyncio.create_task(loop.run())
            done = asyncio.Event()
            st: dict[str, Any] = {"t0": None, "n": 0, "lat": [], "w_start_t": None, "w_start_wall": None,
                                  "cpu_app": None, "cpu_sitl": None, "err2": 0.0, "ne": 0}

            def close_window(t: float, now: float) -> None:
                dt_sim = t - st["w_start_t"]
                dt_wall = now - st["w_start_wall"]
                ca, cs = _cpu_self(), (proc_cpu_s(pid) if pid else math.nan)
                app, sm = proc_mem_mb("self"), (proc_mem_mb(pid) if pid else {"rss_mb": math.nan})
                windows.append({
                    "t_end_s": round(t - st["t0"], 2),
                    "speed_x": round(dt_sim / dt_wall, 2) if dt_wall > 0 else None,
                    "latency_ms": pct(st["lat"]),
                    "app_rss_mb": round(app["rss_mb"], 2), "sitl_rss_mb": round(sm["rss_mb"], 2),
                    "cpu_app": round((ca - st["cpu_app"]) / dt_wall, 3),
                    "cpu_sitl": round((cs - st["cpu_sitl"]) / dt_wall, 3) if pid else None,
                    "rms_xy_m": round(math.sqrt(st["err2"] / max(1, st["ne"])), 4),
                    "clock_drift_s": round((t - st["t0"]) - st["n"] * LOCKSTEP_PERIOD_S, 6),
                })
                st.update(lat=[], w_start_t=t, w_start_wall=now, cpu_app=ca, cpu_sitl=cs, err2=0.0, ne=0)
                if progress:
                    progress(t - st["t0"], sim_s, windows[-1])

            def on_sample(s: Any) -> None:
                if s.state is None or not s.engaged:
                    return
                t = s.t_s
                now = time.monotonic()
                if st["t0"] is None:
                    st.update(t0=t, w_start_t=t, w_start_wall=now, cpu_app=_cpu_self(),
                              cpu_sitl=proc_cpu_s(pid) if pid else math.nan)
                    return
                st["n"] += 1
                st["lat"].append(s.latency_s)
                if t - st["t0"] > 20.0:
                    p = s.state.position_ned_m
                    st["err2"] += p[0] ** 2 + p[1] ** 2
                    st["ne"] += 1
                if t - st["w_start_t"] >= window_s - 1e-9:
                    close_window(t, now)
                if t - st["t0"] >= sim_s:
                    done.set()

            loop.add_sample_listener(on_sample)
            w0 = time.monotonic()
            try:
                await _engage(link, loop, task, lockstep=True)
                waiter = asyncio.create_task(done.wait())
                fin, _ = await asyncio.wait({waiter, task}, timeout=60.0 + 10.0 * sim_s,
                                            return_when=asyncio.FIRST_COMPLETED)
                if waiter not in fin:
                    waiter.cancel()
                    raise RuntimeError("soak flight ended early")
                stats = loop.stats()
            finally:
                loop.stop()
                try:
                    await asyncio.wait_for(task, 5.0)
                except Exception:
                    task.cancel()
            wall = time.monotonic() - w0
    out: dict[str, Any] = {"sim_s": sim_s, "wall_s": round(wall, 1), "speed_x": round(sim_s / wall, 2),
                           "window_s": window_s, "windows": windows,
                           "missed_deadlines": stats.get("missed_deadlines"),
                           "lockstep_resends_dropped": stats.get("lockstep_resends_suppressed"),
                           "watchdog_hold_events": stats.get("watchdog_hold_events")}
    if len(windows) >= 2:
        first, last = windows[0], windows[-1]
        out.update({
            "app_rss_first_mb": first["app_rss_mb"], "app_rss_last_mb": last["app_rss_mb"],
            "app_growth_mb": round(last["app_rss_mb"] - first["app_rss_mb"], 2),
            "sitl_rss_first_mb": first["sitl_rss_mb"], "sitl_rss_last_mb": last["sitl_rss_mb"],
            "sitl_growth_mb": round(last["sitl_rss_mb"] - first["sitl_rss_mb"], 2),
            "speed_first_x": first["speed_x"], "speed_last_x": last["speed_x"],
            "latency_p99_first_ms": first["latency_ms"]["p99"], "latency_p99_last_ms": last["latency_ms"]["p99"],
            "clock_drift_max_s": max(abs(w["clock_drift_s"]) for w in windows),
            "rms_xy_last_m": last["rms_xy_m"],
        })
    return out


# -- the command ---------------------------------------------------------------------------
async def run_compute(args: argparse.Namespace) -> dict[str, Any]:
    """All compute figures for ``hexdob-gcs bench --compute``."""
    from datetime import UTC, datetime

    rates = [float(x) for x in str(args.rates).split(",") if x.strip()]
    backends = [x.strip() for x in str(args.backends).split(",") if x.strip()]
    hold = float(args.compute_s)
    cases: list[dict[str, Any]] = []
    plan = [(b, r, "vehicle") for b in backends for r in rates]
    plan += [("pymavlink", r, "monotonic") for r in rates if "pymavlink" in backends]
    for i, (b, r, clk) in enumerate(plan, 1):
        print(f"[compute {i}/{len(plan)}] real time, {b}, {r:.0f} Hz, {clk} clock, {hold:.0f} s hold ...",
              file=sys.stderr, flush=True)
        cases.append(await _child_case(r, b, hold, clk, timeout_s=120.0 + 3 * hold))
    print("[compute] plant speed (headless) ...", file=sys.stderr, flush=True)
    speed = await asyncio.to_thread(plant_speed)
    soak_doc: dict[str, Any] | None = None
    if args.soak_s and args.soak_s > 0:
        def prog(t: float, total: float, w: dict[str, Any]) -> None:
            print(f"[soak] {t:7.0f}/{total:.0f} s sim  {w['speed_x']}x  app {w['app_rss_mb']} MB  "
                  f"sitl {w['sitl_rss_mb']} MB  p99 {w['latency_ms']['p99']:.2f} ms", file=sys.stderr, flush=True)

        soak_doc = await soak(float(args.soak_s), window_s=min(60.0, max(5.0, args.soak_s / 10)), progress=prog)
    return {
        "schema": "hexdob-gcs-bench-compute/1",
        "created_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "cpus": os.cpu_count(),
        "cases": cases,
        "plant_speed": speed,
        "lockstep_speed_x": soak_doc["speed_x"] if soak_doc else None,
        "soak": soak_doc,
    }


def _f(x: Any, nd: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def format_compute(doc: dict[str, Any]) -> str:
    """Plain-text tables of :func:`run_compute`'s result."""
    lines = ["| backend | rate Hz | clock | jitter p50/p99/max ms | latency p50/p99/max ms | CPU app | CPU sitl | peak MB app/sitl |",
             "|---|---|---|---|---|---|---|---|"]
    for c in doc["cases"]:
        if "error" in c:
            lines.append(f"| {c['backend']} | {c['rate_hz']:.0f} | {c['clock']} | FAILED: {c['error']} |")
            continue
        j, lat = c["jitter_ms"], c["latency_ms"]
        lines.append(
            f"| {c['backend']} | {c['rate_hz']:.0f} | {c['clock']} | {_f(j['p50'], 3)} / {_f(j['p99'], 3)} / {_f(j['max'], 2)} "
            f"| {_f(lat['p50'], 3)} / {_f(lat['p99'], 3)} / {_f(lat['max'], 2)} | {_f(c['cpu_app'])} | {_f(c['cpu_sitl'])} "
            f"| {_f(c['app_peak_mb'], 0)} / {_f(c['sitl_peak_mb'], 0)} |")
    sp = doc["plant_speed"]
    lines.append(f"plant headless: {sp['speed_x']}x real time ({sp['physics_hz']} Hz physics)")
    if doc.get("lockstep_speed_x"):
        lines.append(f"lockstep flight with the loop over MAVLink: {doc['lockstep_speed_x']}x real time")
    s = doc.get("soak")
    if s and "app_growth_mb" in s:
        lines.append(
            f"soak {s['sim_s']:.0f} s sim in {s['wall_s']:.0f} s wall: app RSS {s['app_rss_first_mb']} -> {s['app_rss_last_mb']} MB "
            f"({s['app_growth_mb']:+.2f}), SITL {s['sitl_rss_first_mb']} -> {s['sitl_rss_last_mb']} MB ({s['sitl_growth_mb']:+.2f}); "
            f"speed {s['speed_first_x']}x -> {s['speed_last_x']}x; latency p99 {_f(s['latency_p99_first_ms'], 3)} -> "
            f"{_f(s['latency_p99_last_ms'], 3)} ms; vehicle-clock drift max {s['clock_drift_max_s']} s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Child-process entry: ``python -m hexdob_gcs.bench.compute case --rate R --backend B``."""
    p = argparse.ArgumentParser(prog="python -m hexdob_gcs.bench.compute")
    sub = p.add_subparsers(dest="what", required=True)
    c = sub.add_parser("case")
    c.add_argument("--rate", type=float, required=True)
    c.add_argument("--backend", default="pymavlink")
    c.add_argument("--hold-s", type=float, default=20.0)
    c.add_argument("--clock", default="vehicle")
    a = p.parse_args(argv)
    doc = asyncio.run(realtime_case(a.rate, a.backend, a.hold_s, a.clock))
    print(json.dumps(doc, allow_nan=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
