"""Compute figures: ``hexdob-gcs bench --compute``.

1. **Real-time loop cases**, one per (vehicle, backend, rate), each in a fresh child
   process (so its peak memory is its own):

   - ``sitl``: the bundled SITL in real time (``SitlProcess(lockstep=False)``,
     thesis-sines wind), its state messages asked for at the loop rate
     (SET_MESSAGE_INTERVAL), pymavlink and MAVSDK, at each of ``--rates``;
   - ``ardupilot``: ArduPilot's own SITL hexa at ``--speedup`` 1 (real time), calm,
     pymavlink (the app's link asks for its streams at its own default rate);
   - ``px4``: PX4's own SITL (SIH, real time), pymavlink and MAVSDK, at the rates PX4
     streams on its offboard link (LOCAL_POSITION_NED 30 Hz, attitude and IMU 50 Hz).

   Each flies the app's flight procedures (:func:`hexdob_gcs.api.connect` with the
   ``dob`` controller and ``clock`` (default ``auto``: the telemetry clock against a
   real-time vehicle), :meth:`~hexdob_gcs.api.Vehicle.takeoff` to 5 m,
   :meth:`~hexdob_gcs.api.Vehicle.hold` for ``--compute-s``, land) and records the loop's
   samples during the hold only. Reported over the hold:

   - telemetry → target latency (ms) p50 / p99 / max: from the arrival of the (complete)
     state used to the moment its target was handed to the operating system
     (``LoopSample.latency_s``); also the loop's own ``stats()["latency_ms"]`` over the
     whole flight. Beside it, ``latency_returned_ms``: to the return of that send call
     (``latency_s + send_s``; on a shared CPU the kernel often runs the woken simulator
     inside the call, so this part is the scheduler's, not the app's);
   - period (ms) p50 and jitter ``|period - median period|`` (ms) p50 / p99 / max (the
     telemetry clock follows the vehicle's stream, so the period is its own);
   - states used twice (two controller updates on one state: counted from the samples,
     and the loop's ``states_reused``), burst states (``burst_states``: states that came
     together and were each run), deadline fallbacks, the vehicle's state rate;
   - CPU share (CPU seconds / wall seconds; 1.0 = one core) of the app (``getrusage``,
     all its threads) and of the simulator process (``/proc/PID/stat``); peak memory
     (``VmHWM``, MB) of both.

   The case code uses only :func:`~hexdob_gcs.api.connect`, ``takeoff``, ``hold``,
   ``land`` and the loop's samples and ``stats()`` (through the bench's one flight,
   :func:`hexdob_gcs.bench.flight.fly_bench`, which uses nothing else), so the same file
   measures an older app too (``python -m hexdob_gcs.bench.compute case ...`` with that
   app first on ``PYTHONPATH`` and this file and ``bench/flight.py`` in it): that is how
   the "before" figures were taken.
2. **SITL speed**: simulated seconds per wall second of the bare plant (1 kHz physics,
   hover, no MAVLink).
3. **Soak**: a lockstep flight of ``--soak-s`` simulated seconds (one hour for the real
   figure) in the thesis-sines wind, flown with the procedures; every window of 60 s
   simulated it samples the RSS of the app and of the SITL, the speed and the loop
   latency. Reported: memory at the start and end and the growth after the first
   window, the speed of the first and the last windows, and the vehicle-clock drift
   (vehicle time against periods × period).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import resource
import sys
import time
from datetime import UTC, datetime
from typing import Any

import numpy as np

from hexdob_gcs.bench.flight import fly_bench, land_step, takeoff_step
from hexdob_gcs.bench.runs import LOCKSTEP_PERIOD_S, SITL_IDLE_S
from hexdob_gcs.link.streams import request_state_rates
from hexdob_gcs.progress import Progress
from hexdob_gcs.schema import ConfigError
from sitl.launcher import SitlProcess

CLK_TCK = os.sysconf("SC_CLK_TCK")

TARGETS: tuple[str, ...] = ("sitl", "ardupilot", "px4")
"""Vehicles of the real-time cases: the bundled SITL, ArduPilot's and PX4's own SITLs."""
TARGET_BACKENDS: dict[str, tuple[str, ...]] = {
    "sitl": ("pymavlink", "mavsdk"),
    "ardupilot": ("pymavlink",),  # the MAVSDK backend flies PX4 (ArduPilot: GUIDED only, see link/)
    "px4": ("pymavlink", "mavsdk"),
}
PEER_RATE_HZ = 100.0
"""Loop rate configured against ArduPilot and PX4 (the loop follows their stream anyway)."""
TAKEOFF_ALT_M = 5.0
PLACEMENTS = ("pinned", "shared")
"""Where the app and the simulator run: ``pinned``, the simulator on one CPU and the app on
the others, as a vehicle on its own computer would be; ``shared``, wherever the scheduler
puts them (on a 2-core machine the simulator, woken by each target, runs on the app's core
inside its send, and the two evict each other's caches)."""
LOOP_LATENCY_GOAL_MS = {"p50": 0.3, "p99": 1.0}
"""Issue 9 item 4: telemetry → target p50 ≤ 0.3 ms, p99 ≤ 1 ms, no state used twice."""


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
    v = getattr(sitl, "pid", None)
    if isinstance(v, int):
        return v
    for name in ("process", "proc", "_proc", "_process"):
        p = getattr(sitl, name, None)
        if p is not None and isinstance(getattr(p, "pid", None), int):
            return int(p.pid)
    return None


def _cpu_self() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def hold_figures(samples: list[tuple[float, float, float, bool, float]]) -> dict[str, Any]:
    """Figures of the hold from ``(t_s, period_s, latency_s, controller_ran, send_s)`` per
    period.

    ``states_used_twice``: controller updates on the same state as the update before
    (same vehicle time); ``state_rate_hz``: distinct states used per second of vehicle
    time (their count over their span: a stream sent on a 4 ms tick comes 8 and 12 ms
    apart at 100 Hz, so a median interval would say 83 Hz).
    """
    ran = [s for s in samples if s[3] and math.isfinite(s[0])]
    t = np.array([s[0] for s in ran], dtype=float)
    twice = int(np.sum(np.diff(t) == 0.0)) if t.size > 1 else 0
    u = np.unique(t)
    span = float(u[-1] - u[0]) if u.size > 1 else 0.0
    per = np.array([s[1] for s in samples], dtype=float)
    per = per[np.isfinite(per)]
    med = float(np.median(per)) if per.size else math.nan
    return {
        "periods": int(len(samples)),
        "updates": int(len(ran)),
        "states_used_twice": twice,
        "state_rate_hz": round((u.size - 1) / span, 2) if span > 0.0 else None,
        "period_ms": pct(per),
        "jitter_ms": pct(np.abs(per - med)) if per.size else pct([]),
        "latency_ms": pct([s[2] for s in samples]),
        "latency_returned_ms": pct([s[2] + s[4] for s in samples]),
        "send_ms": pct([s[4] for s in samples]),
    }


# -- 1. real-time case (runs in a child process) ------------------------------------------
async def realtime_case(target: str, backend: str, rate_hz: float, hold_s: float, clock: str = "auto",
                        wind: str = "thesis-sines", seed: int = 0, stream_hz: float | None = None,
                        px4_instance: int | None = None, sim_nice: int = 0,
                        pin: bool = False, forward: int = 0) -> dict[str, Any]:
    """One real-time case (see the module docstring); returns its figures.

    ``pin``: the simulator on the last CPU and the app on the others (two computers on
    real hardware: the vehicle never shares the ground station's core nor its caches).
    """
    cpus = sorted(os.sched_getaffinity(0))
    pinned = pin and len(cpus) >= 2
    if pinned:
        # the simulator is started from here: it inherits the last CPU, the app then leaves it
        os.sched_setaffinity(0, {cpus[0]})
    if target == "sitl":
        sim: Any = SitlProcess(wind=wind, seed=seed, lockstep=False)
    elif target == "ardupilot":
        from sitl.peers import ArduPilotSitl

        sim = ArduPilotSitl(speedup=1.0, wind="calm")
        wind = "calm"
    elif target == "px4":
        from sitl.peers import Px4Sitl

        sim = Px4Sitl(instance=px4_instance)
        wind = "calm"
    else:
        raise ValueError(f"unknown target {target!r}; one of {', '.join(TARGETS)}")
    async with sim:
        pid = _sitl_pid(sim)
        if pinned:
            _set_affinity_all_threads(os.getpid(), set(cpus[1:]))
        if sim_nice and pid:
            os.setpriority(os.PRIO_PROCESS, pid, sim_nice)
        async with forward_sinks(forward if backend == "pymavlink" else 0) as urls:
            out = await _fly_case(sim, target, backend, rate_hz, hold_s, clock, wind, stream_hz, urls)
        out["sim_nice"] = sim_nice
        out["pinned"] = {"app": sorted(cpus[1:]), "sim": [cpus[0]]} if pinned else None
        return out


def _set_affinity_all_threads(pid: int, cpus: set[int]) -> None:
    """``sched_setaffinity`` for every thread of ``pid`` (it acts on one thread only)."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(ProcessLookupError, PermissionError):  # a thread that just ended
            os.sched_setaffinity(int(tid), cpus)


async def _fly_case(sim: Any, target: str, backend: str, rate_hz: float, hold_s: float, clock: str,
                    wind: str, stream_hz: float | None, forward: list[str] | None = None) -> dict[str, Any]:
    from hexdob_gcs.api import connect  # the flight layer (pymavlink): only for the flights

    url = sim.mavsdk_url if backend == "mavsdk" else sim.client_url
    # ArduPilot: the link's own stream rate (what a user gets) unless asked otherwise
    options: dict[str, Any] = {"stream_rate_hz": stream_hz} if target == "ardupilot" and stream_hz else {}
    autopilot = "ardupilot" if target == "ardupilot" else "px4"
    case = _HoldCase(_sitl_pid(sim), hold_s)
    out: dict[str, Any] = {"target": target, "backend": backend, "rate_hz": rate_hz, "clock_asked": clock,
                           "wind": wind, "hold_s": hold_s, "forward_endpoints": len(forward or [])}

    async def takeoff(vehicle: Any) -> None:
        out["rate_requests_refused"] = (await request_state_rates(vehicle.link, stream_hz or rate_hz)
                                        if target == "sitl" else [])
        await vehicle.takeoff(TAKEOFF_ALT_M, climb_speed_m_s=1.0, settle_s=2.0)

    vehicle = connect(url, backend, "dob", autopilot=autopilot, rate_hz=rate_hz, clock=clock,
                      connect_timeout_s=30.0, link_options=options, failsafe="configure", forward=forward or ())
    flight = await fly_bench(vehicle, takeoff=takeoff, record=case.hold, land=land_step(),
                             listeners=[case.on_sample])
    out.update(flight.recorded)
    out["landed"] = flight.landed
    if not flight.landed:
        out["land_error"] = flight.land_error
    out.update(hold_figures(case.samples))
    out["hold_wall_s"] = round(case.wall_s, 2)
    st0, st1 = case.stats0, flight.stats
    out["clock"] = st1.get("clock")
    for k in ("states_reused", "burst_states", "deadline_fallbacks", "missed_deadlines", "watchdog_hold_events"):
        if k in st1:
            out[k] = int(st1.get(k) or 0) - int(st0.get(k) or 0)
    out["telemetry_rate_hz"] = st1.get("telemetry_rate_hz")
    out["controller_period_s"] = st1.get("controller_period_s")
    out["loop_latency_ms"] = st1.get("latency_ms")
    out["compute_ms"] = st1.get("compute_ms")
    mem_app = proc_mem_mb("self")
    out["app_peak_mb"] = round(max(mem_app["peak_mb"],
                                   resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6), 1)
    return out


class _HoldCase:
    """A real-time case's hold: the loop's samples while it lasts (``(t_s, period_s,
    latency_s, controller_ran, send_s)``), and the CPU and memory it cost."""

    def __init__(self, pid: int | None, hold_s: float) -> None:
        self.pid, self.hold_s = pid, hold_s
        self.samples: list[tuple[float, float, float, bool, float]] = []
        self.recording = False
        self.stats0: dict[str, Any] = {}
        self.wall_s = math.nan

    def on_sample(self, s: Any) -> None:
        if self.recording:
            self.samples.append((s.t_s, s.period_s, s.latency_s, s.diag is not None, s.send_s))

    async def hold(self, vehicle: Any) -> dict[str, Any]:
        """Hold ``hold_s``, recording; the CPU shares, the SITL's peak memory, the altitude."""
        pid, loop = self.pid, vehicle.loop
        self.stats0 = loop.stats()
        cpu_app0, cpu_sim0 = _cpu_self(), (proc_cpu_s(pid) if pid else math.nan)
        w0 = time.monotonic()
        self.recording = True
        await vehicle.hold(self.hold_s)
        self.recording = False
        self.wall_s = wall = time.monotonic() - w0
        out: dict[str, Any] = {"cpu_app": round((_cpu_self() - cpu_app0) / wall, 4)}
        cpu_sim = (proc_cpu_s(pid) - cpu_sim0) / wall if pid else math.nan
        out["cpu_sitl"] = round(cpu_sim, 4) if math.isfinite(cpu_sim) else None
        mem_sim = proc_mem_mb(pid) if pid else {"peak_mb": math.nan}
        out["sitl_peak_mb"] = round(mem_sim["peak_mb"], 1) if math.isfinite(mem_sim["peak_mb"]) else None
        st = vehicle.link.snapshot.state
        out["altitude_m"] = round(-st.position_ned_m[2], 2) if st is not None else None
        if getattr(vehicle, "forwarder", None) is not None:
            out["forward"] = vehicle.forwarder.stats()
        return out


#: A ground station stand-in for ``--compute-forward``: binds a UDP port, prints it, reads
#: everything, sends a GCS heartbeat (system 250) a second to whoever spoke to it.
_SINK = (
    "import socket,sys,time\n"
    "from pymavlink.dialects.v20 import common as m\n"
    "mav=m.MAVLink(None,250,190); s=socket.socket(socket.AF_INET,socket.SOCK_DGRAM); s.bind(('127.0.0.1',0))\n"
    "print(s.getsockname()[1],flush=True); s.settimeout(0.2); peer=None; t=0.0\n"
    "while True:\n"
    "    try:\n"
    "        _,peer=s.recvfrom(65536)\n"
    "    except TimeoutError:\n"
    "        pass\n"
    "    if peer is not None and time.monotonic()-t>1.0:\n"
    "        t=time.monotonic(); s.sendto(mav.heartbeat_encode(6,8,0,0,4).pack(mav),peer)\n"
)


@contextlib.asynccontextmanager
async def forward_sinks(n: int) -> Any:
    """``n`` ground-station stand-in processes (:data:`_SINK`); yields their ``udpout`` URLs."""
    procs = []
    try:
        urls = []
        for _ in range(n):
            proc = await asyncio.create_subprocess_exec(sys.executable, "-c", _SINK, stdout=asyncio.subprocess.PIPE)
            procs.append(proc)
            assert proc.stdout is not None
            port = int((await asyncio.wait_for(proc.stdout.readline(), 30.0)).decode())
            urls.append(f"udpout:127.0.0.1:{port}")
        yield urls
    finally:
        for proc in procs:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            await proc.wait()


async def _child_case(target: str, rate_hz: float, backend: str, hold_s: float, clock: str,
                      timeout_s: float, sim_nice: int = 0, placement: str = "shared",
                      forward: int = 0) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "hexdob_gcs.bench.compute", "case", "--target", target, "--rate", str(rate_hz),
           "--backend", backend, "--hold-s", str(hold_s), "--clock", clock, "--sim-nice", str(sim_nice),
           "--forward", str(forward)]
    if placement == "pinned":
        cmd.append("--pin")
    head = {"target": target, "rate_hz": rate_hz, "backend": backend, "clock_asked": clock, "placement": placement}
    proc = await asyncio.create_subprocess_exec(*cmd, stdout=asyncio.subprocess.PIPE,
                                                stderr=asyncio.subprocess.PIPE)
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout_s)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        return {**head, "error": f"timed out after {timeout_s:.0f} s"}
    lines = [ln for ln in out.decode().splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = err.decode().strip().splitlines()[-3:]
        return {**head, "error": f"exit {proc.returncode}: {' | '.join(tail)}"}
    return {**head, **json.loads(lines[-1])}


def _available(target: str) -> str | None:
    """Why a peer target cannot be measured here (None: it can)."""
    from sitl.peers import PeerNotFound, require_ardupilot, require_px4

    try:
        if target == "ardupilot":
            require_ardupilot()
        elif target == "px4":
            require_px4()
    except PeerNotFound as exc:
        return str(exc)
    return None


# -- 2. SITL speed -------------------------------------------------------------------------
def plant_speed(sim_s: float = 20.0) -> dict[str, Any]:
    """Simulated seconds per wall second of the bare plant hovering (1 kHz physics)."""
    from sitl.plant import Plant
    from sitl.plant_config import load_plant_config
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
class _SoakWindows:
    """The compute soak's windows of the hold: speed, latency, memory and CPU of the app and
    the SITL, the hold's RMS and the vehicle-clock drift (a :func:`fly_bench` listener)."""

    def __init__(self, sim_s: float, window_s: float, pid: int | None, progress: Any) -> None:
        self.sim_s, self.window_s, self.pid, self.progress = sim_s, window_s, pid, progress
        self.windows: list[dict[str, Any]] = []
        self.st: dict[str, Any] = {"t0": None, "n": 0, "lat": [], "w_start_t": None, "w_start_wall": None,
                                   "cpu_app": None, "cpu_sitl": None, "err2": 0.0, "ne": 0, "on": False}

    def _close_window(self, t: float, now: float) -> None:
        st, pid = self.st, self.pid
        dt_sim = t - st["w_start_t"]
        dt_wall = now - st["w_start_wall"]
        ca, cs = _cpu_self(), (proc_cpu_s(pid) if pid else math.nan)
        app, sm = proc_mem_mb("self"), (proc_mem_mb(pid) if pid else {"rss_mb": math.nan})
        self.windows.append({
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
        if self.progress:
            self.progress(t - st["t0"], self.sim_s, self.windows[-1])

    def on_sample(self, s: Any) -> None:
        st = self.st
        if not st["on"] or s.state is None or s.diag is None:
            return
        t = s.t_s
        now = time.monotonic()
        if st["t0"] is None:
            st.update(t0=t, w_start_t=t, w_start_wall=now, cpu_app=_cpu_self(),
                      cpu_sitl=proc_cpu_s(self.pid) if self.pid else math.nan)
            return
        st["n"] += 1
        st["lat"].append(s.latency_s)
        p, sp = s.state.position_ned_m, s.setpoint.position_ned_m
        st["err2"] += (p[0] - sp[0]) ** 2 + (p[1] - sp[1]) ** 2
        st["ne"] += 1
        if t - st["w_start_t"] >= self.window_s - 1e-9:
            self._close_window(t, now)

    async def hold(self, vehicle: Any) -> None:
        """The recorded part: the hold of ``sim_s``, windows counted."""
        self.st["on"] = True
        await vehicle.hold(self.sim_s)
        self.st["on"] = False


async def soak(sim_s: float, window_s: float = 60.0, wind: str = "thesis-sines",
               progress: Any = None) -> dict[str, Any]:
    """Lockstep flight of ``sim_s`` simulated seconds with the procedures; memory and
    timing per window of the hold."""
    from hexdob_gcs.api import connect  # the flight layer (pymavlink): only for the flights

    async with SitlProcess(wind=wind, seed=0, lockstep=True, extra_args=["--idle-s", str(SITL_IDLE_S)]) as sitl:
        meter = _SoakWindows(sim_s, window_s, _sitl_pid(sitl), progress)
        vehicle = connect(sitl.client_url, "pymavlink", "dob", rate_hz=1.0 / LOCKSTEP_PERIOD_S, clock="lockstep",
                          vehicle_params=False, connect_timeout_s=15.0)
        flight = await fly_bench(vehicle, takeoff=takeoff_step(10.0, climb_speed_m_s=2.0, settle_s=10.0, stream_s=0.02),
                                 record=meter.hold, land=land_step(2.0, catch=()), listeners=[meter.on_sample])
    wall, stats, windows = flight.record_wall_s, flight.stats, meter.windows
    out: dict[str, Any] = {"sim_s": sim_s, "wall_s": round(wall, 1), "speed_x": round(sim_s / wall, 2),
                           "window_s": window_s, "windows": windows,
                           "missed_deadlines": stats.get("missed_deadlines"),
                           "lockstep_resends": stats.get("lockstep_resends"),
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
#: the plant-speed measurement's share of the time left (wall s, roughly)
PLANT_SPEED_WORK_S = 10.0


def plan_cases(targets: list[str], backends: list[str], rates: list[float], clocks: list[str]
               ) -> list[tuple[str, str, float, str]]:
    """(target, backend, rate, clock) of every real-time case: each target with the
    backends it speaks; the bundled SITL at every rate, the peers at :data:`PEER_RATE_HZ`."""
    plan: list[tuple[str, str, float, str]] = []
    for target in targets:
        for b in TARGET_BACKENDS[target]:
            if b not in backends:
                continue
            for r in (rates if target == "sitl" else [PEER_RATE_HZ]):
                for clk in clocks:
                    plan.append((target, b, r, clk))
    return plan


async def run_compute(args: argparse.Namespace) -> dict[str, Any]:
    """All compute figures for ``hexdob-gcs bench --compute``."""
    rates = [float(x) for x in str(args.rates).split(",") if x.strip()]
    backends = [x.strip() for x in str(args.backends).split(",") if x.strip()]
    targets = [x.strip() for x in str(getattr(args, "compute_targets", "sitl")).split(",") if x.strip()]
    clocks = [x.strip() for x in str(getattr(args, "compute_clocks", "auto")).split(",") if x.strip()]
    placements = [x.strip() for x in str(getattr(args, "compute_placement", "shared")).split(",") if x.strip()]
    for pl in placements:
        if pl not in PLACEMENTS:
            raise ConfigError("--compute-placement", f"unknown placement {pl!r}; known: {', '.join(PLACEMENTS)}")
    if "pinned" in placements and len(os.sched_getaffinity(0)) < 2:
        raise ConfigError("--compute-placement", "pinned needs two CPUs (the app and the simulator each on its "
                                                 "own); use --compute-placement shared")
    for t in targets:
        if t not in TARGETS:
            raise ConfigError("--compute-targets", f"unknown target {t!r}; known: {', '.join(TARGETS)}")
    for b in backends:
        if b not in ("pymavlink", "mavsdk"):
            raise ConfigError("--backends", f"unknown backend {b!r}; known: pymavlink, mavsdk")
    hold = float(args.compute_s)
    cases: list[dict[str, Any]] = []
    skipped: list[dict[str, str]] = []
    plan: list[tuple[str, str, float, str]] = []
    for t in targets:
        why = _available(t)
        if why is not None:
            skipped.append({"target": t, "reason": why})
            print(f"[compute] {t}: skipped: {why}", file=sys.stderr, flush=True)
            continue
        plan += plan_cases([t], backends, rates, clocks)
    runs = [(pl, *case) for case in plan for pl in placements]
    # the time left in wall seconds: a case is its hold and ~15 s of start and stop
    bar = Progress(len(runs) + 1, total_work=len(runs) * (hold + 15.0) + PLANT_SPEED_WORK_S)
    for pl, t, b, r, clk in runs:
        bar.start(f"compute: real time, {t}, {b}, {r:.0f} Hz, clock {clk}, CPUs {pl}, {hold:.0f} s hold",
                  work=hold + 15.0)
        cases.append(await _child_case(t, r, b, hold, clk, timeout_s=240.0 + 3 * hold,
                                       sim_nice=int(getattr(args, "compute_sim_nice", 0)), placement=pl,
                                       forward=int(getattr(args, "compute_forward", 0) or 0)))
        bar.advance("error" if "error" in cases[-1] else "")
    bar.start("compute: plant speed (headless)", work=PLANT_SPEED_WORK_S)
    speed = await asyncio.to_thread(plant_speed)
    bar.advance(f"{speed.get('speed_x')}x")
    bar.done()
    soak_doc: dict[str, Any] | None = None
    if args.soak_s and args.soak_s > 0:
        sbar = Progress(1, total_work=float(args.soak_s))
        sbar.start("compute: lockstep soak", work=float(args.soak_s))

        def prog(t: float, total: float, w: dict[str, Any]) -> None:
            sbar.update(t, note=f"{t:.0f}/{total:.0f} s sim  {w['speed_x']}x  app {w['app_rss_mb']} MB  "
                                f"sitl {w['sitl_rss_mb']} MB  p99 {w['latency_ms']['p99']:.2f} ms")

        soak_doc = await soak(float(args.soak_s), window_s=min(60.0, max(5.0, args.soak_s / 10)), progress=prog)
        sbar.advance()
        sbar.done()
    return {
        "schema": "hexdob-gcs-bench-compute/4",
        "created_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "cpus": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "goal": {"latency_p50_ms": LOOP_LATENCY_GOAL_MS["p50"], "latency_p99_ms": LOOP_LATENCY_GOAL_MS["p99"],
                 "states_used_twice": 0},
        "cases": cases,
        "skipped": skipped,
        "plant_speed": speed,
        "soak": soak_doc,
    }


def _f(x: Any, nd: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def format_compute(doc: dict[str, Any]) -> str:
    """Plain-text (Markdown) tables of :func:`run_compute`'s result."""
    lines = ["| vehicle | backend | rate Hz | clock | CPUs | state Hz | latency p50/p99/max ms "
             "| to send's return p50/p99 ms | jitter p50/p99/max ms "
             "| used twice | burst | CPU app/sim | peak MB app/sim |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in doc["cases"]:
        head = (f"| {c.get('target', 'sitl')} | {c['backend']} | {c['rate_hz']:.0f} | {c.get('clock') or c.get('clock_asked')} "
                f"| {c.get('placement', 'shared')} ")
        if "error" in c:
            lines.append(head + f"| FAILED: {c['error']} |")
            continue
        j, lat = c["jitter_ms"], c["latency_ms"]
        ret = c.get("latency_returned_ms") or {}
        lines.append(
            head + f"| {_f(c.get('state_rate_hz'), 0)} | {_f(lat['p50'], 3)} / {_f(lat['p99'], 3)} / {_f(lat['max'], 2)} "
            f"| {_f(ret.get('p50'), 3)} / {_f(ret.get('p99'), 3)} "
            f"| {_f(j['p50'], 3)} / {_f(j['p99'], 3)} / {_f(j['max'], 2)} | {c.get('states_used_twice', '-')} "
            f"| {c.get('burst_states', '-')} | {_f(c.get('cpu_app'))} / {_f(c.get('cpu_sitl'))} "
            f"| {_f(c.get('app_peak_mb'), 0)} / {_f(c.get('sitl_peak_mb'), 0)} |")
    for s in doc.get("skipped", []):
        lines.append(f"skipped {s['target']}: {s['reason']}")
    sp = doc["plant_speed"]
    lines.append(f"plant headless: {sp['speed_x']}x real time ({sp['physics_hz']} Hz physics)")
    s = doc.get("soak")
    if s:
        lines.append(f"lockstep soak with the loop over MAVLink: {s['speed_x']}x real time")
    if s and "app_growth_mb" in s:
        lines.append(
            f"soak {s['sim_s']:.0f} s sim in {s['wall_s']:.0f} s wall: app RSS {s['app_rss_first_mb']} -> {s['app_rss_last_mb']} MB "
            f"({s['app_growth_mb']:+.2f}), SITL {s['sitl_rss_first_mb']} -> {s['sitl_rss_last_mb']} MB ({s['sitl_growth_mb']:+.2f}); "
            f"speed {s['speed_first_x']}x -> {s['speed_last_x']}x; latency p99 {_f(s['latency_p99_first_ms'], 3)} -> "
            f"{_f(s['latency_p99_last_ms'], 3)} ms; vehicle-clock drift max {s['clock_drift_max_s']} s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Child-process entry: ``python -m hexdob_gcs.bench.compute case --target T --rate R --backend B``."""
    p = argparse.ArgumentParser(prog="python -m hexdob_gcs.bench.compute")
    sub = p.add_subparsers(dest="what", required=True)
    c = sub.add_parser("case", help="one real-time case; prints its figures as one JSON line")
    c.add_argument("--target", default="sitl", choices=TARGETS)
    c.add_argument("--rate", type=float, default=100.0)
    c.add_argument("--backend", default="pymavlink", choices=("pymavlink", "mavsdk"))
    c.add_argument("--hold-s", type=float, default=20.0)
    c.add_argument("--clock", default="auto")
    c.add_argument("--stream-hz", type=float, default=None,
                   help="state stream rate to ask for (default: the loop rate for the bundled SITL, the "
                        "link's own for ArduPilot; PX4 streams what it streams)")
    c.add_argument("--px4-instance", type=int, default=None,
                   help="PX4 instance (system id = instance + 1; default: the first free one >= 1)")
    c.add_argument("--sim-nice", type=int, default=0,
                   help="nice value for the simulator process (a separate computer on real hardware: on a "
                        "shared 2-core machine the simulator, woken by each target, otherwise preempts the app "
                        "inside its send)")
    c.add_argument("--pin", action="store_true",
                   help="the simulator on the last CPU, the app on the others (two computers on real hardware)")
    c.add_argument("--forward", type=int, default=0, help="forward endpoints to attach (pymavlink)")
    a = p.parse_args(argv)
    doc = asyncio.run(realtime_case(a.target, a.backend, a.rate, a.hold_s, a.clock, stream_hz=a.stream_hz,
                                    px4_instance=a.px4_instance, sim_nice=a.sim_nice, pin=a.pin,
                                    forward=a.forward))
    print(json.dumps(doc, allow_nan=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
