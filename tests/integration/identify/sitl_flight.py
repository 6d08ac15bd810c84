"""Fly the bundled SITL (lockstep, real loopback UDP, pymavlink) with roll/pitch doublets and
record the flight twice: with the project's :class:`~hexdob_gcs.tlog.TlogWriter` and as
MAVProxy does (pymavlink's ``mavlogfile`` writer, 8-byte µs stamps, received records with
the link id in the low two bits). Not the app's mission runner: a small position loop of
its own (PD on position → tilt, small-angle), so the test depends only on the SITL.

Also computes the truth: the plant's own step response (``sitl.plant.Plant`` in-process,
noiseless, the same config), fitted with ``K(1 − e^(−(t−Td)/T))`` by scipy's curve_fit.

Run as a script for the measurements::

    python tests/integration/identify/sitl_flight.py --delay-s 0.10 --out /tmp/f.tlog
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil

from hexdob_gcs.tlog import TlogWriter
from hexdob_gcs.types import ControlDiagnostics
from sitl.param_table import decode_int_bytewise, encode_int_bytewise

G = 9.80665
PX4_OFFBOARD = 6

#: A heavier airframe than the controller's default (the thesis hexarotor, 3.99 kg,
#: J = 0.0282, eq. 2.17 PID with a triple pole at 10 rad/s): 5.5 kg, J = 0.05, and a
#: PX4-like cascade (angle P 4.5 → rate PID) that responds like a lag (no overshoot,
#: ≈ 0.16 s) plus the path delay, as ArduPilot's loop does; attitude estimate noise 0.1°.
HEAVY_TOML = """
[vehicle]
mass_kg = 5.5
inertia_kg_m2 = [0.05, 0.05, 0.09]
[attitude]
mode = "px4"
[attitude.px4_roll_pitch]
angle_p = 4.5
rate_p = 15.0
rate_i = 5.0
rate_d = 0.05
[sensors]
attitude_noise_rad = 0.002
"""


@dataclass
class FlightResult:
    tlog: Path
    mavproxy_tlog: Path
    steps: int
    sim_s: float
    wall_s: float
    max_tilt_deg: float


def quat(roll: float, pitch: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    return [cr * cp, sr * cp, cr * sp, -sr * sp]


def excitation(t: float, t0: float, *, amp_rad: float, half_s: float, every_s: float, count: int
               ) -> tuple[float, float]:
    """Doublets alternating roll, pitch, roll, … starting at ``t0`` (``count`` per axis)."""
    k = int((t - t0) // every_s)
    if t < t0 or k >= 2 * count:
        return 0.0, 0.0
    tau = t - t0 - k * every_s
    v = amp_rad if tau < half_s else (-amp_rad if tau < 2 * half_s else 0.0)
    return (v, 0.0) if k % 2 == 0 else (0.0, v)


def fly(client_url: str, out_dir: Path, *, name: str = "flight", hover_norm: float,
        doublets: int = 5, amp_deg: float = 4.0, half_s: float = 0.3, every_s: float = 3.0,
        settle_s: float = 6.0, tail_s: float = 2.0, timeout_s: float = 240.0) -> FlightResult:
    """Take off to 2 m, hold, fly ``doublets`` roll and pitch doublets, stop. Lockstep."""
    out_dir.mkdir(parents=True, exist_ok=True)
    tlog_path = out_dir / f"{name}.tlog"
    mp_path = out_dir / f"{name}_mavproxy.tlog"
    conn: Any = mavutil.mavlink_connection(client_url, source_system=245, source_component=190,
                                           dialect="ardupilotmega")
    writer = TlogWriter(tlog_path, source_system=245)
    mp: Any = mavutil.mavlogfile(str(mp_path), write=True)
    deadline = time.monotonic() + timeout_s

    def log_in(m: Any) -> None:
        buf = bytes(m.get_msgbuf())
        now = time.time()
        writer.write_packet(buf, now)
        mp.write(struct.pack(">Q", int(now * 1e6) & ~3) + buf)

    def send(msg: Any) -> None:
        buf = msg.pack(conn.mav)
        conn.write(buf)
        now = time.time()
        writer.write_packet(buf, now)
        mp.write(struct.pack(">Q", int(now * 1e6)) + buf)

    def recv(kinds: tuple[str, ...], cond: Any = lambda m: True, wait_s: float = 5.0) -> Any:
        end = min(time.monotonic() + wait_s, deadline)
        while time.monotonic() < end:
            m = conn.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            log_in(m)
            if m.get_type() in kinds and cond(m):
                return m
        raise TimeoutError(f"no {kinds} within {wait_s} s")

    def command(cmd: int, *p: float) -> Any:
        pp = list(p) + [0.0] * (7 - len(p))
        send(conn.mav.command_long_encode(1, 1, cmd, 0, *pp))
        return recv(("COMMAND_ACK",), lambda m: m.command == cmd)

    state: dict[str, Any] = {}
    last_t = [-1]

    def set_int_param(name: str, value: int) -> int:
        send(conn.mav.param_set_encode(1, 1, name.encode(), encode_int_bytewise(value), 6))
        return decode_int_bytewise(recv(("PARAM_VALUE",), lambda m: m.param_id == name).param_value)

    def target(answers_ms: int, roll: float, pitch: float, thrust: float) -> None:
        q = quat(roll, pitch)
        send(conn.mav.set_attitude_target_encode(answers_ms, 1, 1, 7, q, 0.0, 0.0, 0.0, thrust))

    def reply(repeat: bool = False) -> None:
        """Read up to the next lockstep state: it ends with DEBUG_VECT WIND_TRUE stamped
        with its time, after the LOCAL_POSITION_NED of that time. ``repeat``: the state
        that comes twice in a row (see :func:`start_lockstep`)."""
        prev = None
        while True:
            m = recv(("LOCAL_POSITION_NED", "ATTITUDE", "DEBUG_VECT"))
            state[m.get_type()] = m
            if m.get_type() != "DEBUG_VECT" or "LOCAL_POSITION_NED" not in state or \
                    state["LOCAL_POSITION_NED"].time_boot_ms * 1000 < m.time_usec - 1000:
                continue
            if (m.time_usec == prev) if repeat else (m.time_usec // 1000 > last_t[0]):
                last_t[0] = m.time_usec // 1000
                return
            prev = m.time_usec

    def start_lockstep(thrust: float) -> None:
        """The first target starts lockstep: the SITL re-initialises the physics on the
        ground and steps once. The states it streamed while free running before that may
        still be on their way, and nothing in their stamps tells them from the reply, so
        the target goes twice: the copy answers no state the SITL has (SIM_LS_ECHO = 1),
        does not step, and makes it send its latest state again. The state that arrives
        twice in a row is the lockstep one; whatever came before it was free running."""
        for _ in range(2):
            target(0, 0.0, 0.0, thrust)
        reply(repeat=True)

    def step(roll: float, pitch: float, thrust: float) -> None:
        # stamped as the app stamps its targets: the vehicle time of the state it answers;
        # under SIM_LS_ECHO = 1 only a target answering the SITL's latest state steps it,
        # so exactly one target circulates whatever the host's timing
        target(state["LOCAL_POSITION_NED"].time_boot_ms, roll, pitch, thrust)
        reply()

    t_wall = time.monotonic()
    try:
        send(conn.mav.heartbeat_encode(6, 8, 0, 0, 4))
        recv(("HEARTBEAT",), lambda m: m.get_srcSystem() == 1)
        # the app's lockstep protocol (hexdob_gcs.flight.clocks.LockstepClock): the SITL
        # steps only for a target that answers its latest state
        assert set_int_param("SIM_LS_ECHO", 1) == 1, "SIM_LS_ECHO refused"
        assert command(400, 1).result == 0, "arm refused"
        start_lockstep(0.1)
        for _ in range(19):
            step(0.0, 0.0, 0.1)
        assert command(176, 1, PX4_OFFBOARD, 0).result == 0, "OFFBOARD refused"
        # flight time in whole milliseconds since t0: the vehicle time at which lockstep
        # started depends on how long the SITL free-ran before it (wall time), and float
        # differences of those stamps would move a doublet's edge or the end by a step
        t0_ms = state["LOCAL_POSITION_NED"].time_boot_ms
        total = settle_s + 2 * doublets * every_s + tail_s
        n = 0
        max_tilt = 0.0
        while True:
            lp = state["LOCAL_POSITION_NED"]
            t = (lp.time_boot_ms - t0_ms) * 1e-3
            if t > total:
                break
            ez = -2.0 - lp.z
            thrust = hover_norm * (1.0 - 0.25 * ez + 0.35 * lp.vz)
            ax = -1.0 * lp.x - 1.6 * lp.vx
            ay = -1.0 * lp.y - 1.6 * lp.vy
            pitch_c = max(-0.25, min(0.25, -ax / G))
            roll_c = max(-0.25, min(0.25, ay / G))
            er, ep = excitation(t, settle_s, amp_rad=math.radians(amp_deg), half_s=half_s,
                                every_s=every_s, count=doublets)
            roll_c += er
            pitch_c += ep
            tilt = math.hypot(roll_c, pitch_c)
            max_tilt = max(max_tilt, math.degrees(tilt))
            step(roll_c, pitch_c, min(0.95, max(0.05, thrust / math.cos(min(tilt, 0.6)))))
            diag = ControlDiagnostics((ax, ay), (ax, ay), (0.0, 0.0), math.degrees(tilt), thrust,
                                      False, False, False)
            writer.write_diagnostics(lp.time_boot_ms * 1e-3, diag)
            n += 1
        sim = (state["LOCAL_POSITION_NED"].time_boot_ms - t0_ms) * 1e-3
    finally:
        writer.close()
        mp.close()
        conn.close()
    return FlightResult(tlog_path, mp_path, n, sim, time.monotonic() - t_wall, max_tilt)


# ---------------------------------------------------------------------------------------
# Truth from the plant
# ---------------------------------------------------------------------------------------


def plant_config(delay_s: float, heavy: bool, tmp: Path) -> tuple[Any, Path | None]:
    from sitl.plant_config import load_plant_config

    path = None
    if heavy:
        tmp.mkdir(parents=True, exist_ok=True)
        path = tmp / "heavy_sitl.toml"
        path.write_text(HEAVY_TOML, encoding="utf-8")
    cfg = load_plant_config(path) if path else load_plant_config(None)
    cfg = dataclasses.replace(cfg, attitude=dataclasses.replace(cfg.attitude, attitude_delay_s=delay_s))
    return cfg, path


def plant_roll_step(cfg: Any, amp_deg: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """The plant's own noiseless roll step response: time since the step (s) and roll over
    the step's size, from the step on (``sitl.plant.Plant`` in-process, the same config)."""
    from hexdob_gcs.frames import euler_from_quat
    from sitl import wind
    from sitl.plant import Plant

    p = Plant(cfg, wind.calm(), np.random.default_rng(0))
    p.set_armed(True)
    p.reset_state((0.0, 0.0, -20.0))
    th = p.hover_thrust_norm
    a = math.radians(amp_deg)
    t, r = [], []
    for k in range(3000):
        if k == 100:
            p.set_attitude_target(tuple(quat(a, 0.0)), th / math.cos(a))
        p.step(1)
        t.append(p.truth.t_s)
        r.append(euler_from_quat(p.truth.q_wxyz)[0])
    tt = np.asarray(t) - t[99]
    sel = tt >= 0
    return tt[sel], np.asarray(r)[sel] / a


def plant_step_truth(cfg: Any, amp_deg: float = 4.0) -> dict[str, float]:
    """FOPDT fit ``K(1 − e^(−(t−Td)/T))`` of the plant's own roll step response (noiseless)."""
    from scipy.optimize import curve_fit

    x, y = plant_roll_step(cfg, amp_deg)

    def fopdt(x: np.ndarray, k: float, tc: float, td: float) -> np.ndarray:
        return np.where(x > td, k * (1.0 - np.exp(-np.clip(x - td, 0, None) / tc)), 0.0)

    popt, _ = curve_fit(fopdt, x, y, p0=(1.0, 0.1, cfg.attitude.attitude_delay_s))
    y63 = x[np.argmax(y >= 0.632 * y[-1])]
    return {"gain": float(popt[0]), "T_s": float(popt[1]), "delay_s": float(popt[2]),
            "t63_s": float(y63), "overshoot": float(y.max() / y[-1] - 1.0)}


def plant_step_truth_model(cfg: Any, template: Any, amp_deg: float = 4.0) -> Any:
    """The ``template`` model (a :class:`~hexdob_gcs.control.identify.Model`: its kind and,
    for eq. 2.18, its gains) with its shape, delay and gain least-squares fitted to the
    plant's own noiseless roll step response: the truth in that model's form, with the
    motors, the discrete attitude loop and the path delay the plant really has."""
    from scipy.optimize import curve_fit

    from hexdob_gcs.control.identify import Model

    x, y = plant_roll_step(cfg, amp_deg)
    names = sorted(template.params)

    def model(v: dict[str, float], delay: float, gain: float) -> Any:
        return Model(template.kind, v, delay, gain, template.pid)

    def f(xx: np.ndarray, *theta: float) -> np.ndarray:
        return model(dict(zip(names, theta[:-2], strict=True)), theta[-2], theta[-1]).step_response(xx)

    p0 = [template.params[n] for n in names] + [template.delay_s, template.gain]
    popt, _ = curve_fit(f, x, y, p0=p0)
    return model(dict(zip(names, map(float, popt[:-2]), strict=True)), float(popt[-2]), float(popt[-1]))


async def fly_sitl(delay_s: float, out_dir: Path, *, heavy: bool = False, seed: int = 0,
                   name: str | None = None, **kw: Any) -> tuple[FlightResult, dict[str, float], Any]:
    """Start the SITL (lockstep, calm) with ``delay_s``, fly, return the flight, truth and config."""
    from sitl.launcher import SitlProcess

    cfg, cfg_path = plant_config(delay_s, heavy, out_dir)
    truth = plant_step_truth(cfg)
    # --idle-s 10: a host that stalls the client mid-flight (a loaded machine) must not
    # make the SITL free-run for however long the stall lasts (its default is 0.5 s)
    args = ["--attitude-delay-s", str(delay_s), "--idle-s", "10"]
    if cfg_path is not None:
        args += ["--config", str(cfg_path)]
    hover = cfg.vehicle.mass_kg * G / cfg.vehicle.max_total_thrust_n
    async with SitlProcess(lockstep=True, gcs=False, seed=seed, extra_args=args) as sitl:
        res = await asyncio.to_thread(fly, sitl.client_url, out_dir,
                                      name=name or f"sitl_{int(round(delay_s * 1000))}ms",
                                      hover_norm=hover, **kw)
    return res, truth, cfg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--delay-s", type=float, default=0.1)
    ap.add_argument("--heavy", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("/tmp/identify_flights"))
    ap.add_argument("--doublets", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    res, truth, _ = asyncio.run(fly_sitl(a.delay_s, a.out, heavy=a.heavy, seed=a.seed, doublets=a.doublets))
    print(json.dumps({"tlog": str(res.tlog), "mavproxy_tlog": str(res.mavproxy_tlog), "steps": res.steps,
                      "sim_s": res.sim_s, "wall_s": res.wall_s, "max_tilt_deg": res.max_tilt_deg,
                      "truth": truth}, indent=1))


if __name__ == "__main__":
    main()
