"""Write synthetic flights as real log files: a MAVLink .tlog with the project's TlogWriter
(a lockstep-like exchange: the vehicle's clock jumps after each received target), and a
small PX4 .ulg written byte by byte to the ULog spec (pyulog has no writer for new logs)."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from synth import Flight

from hexdob_gcs.tlog import TlogWriter
from hexdob_gcs.types import ControlDiagnostics


def quat(roll: float, pitch: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    return [cr * cp, sr * cp, cr * sp, -sr * sp]


def write_tlog(path: Path, f: Flight, *, axis: str = "roll", speedup: float = 13.0,
               host0_s: float = 1.7e9, app_system: int = 245, diagnostics: bool = True,
               echo_delay_s: float | None = None, heartbeat: bool = True, stamp: str = "own") -> Path:
    """The flight as this app would log it against a lockstep SITL.

    Host time runs ``speedup`` times slower than the vehicle's; each target is sent 0.3 ms
    of host time after the vehicle's state of that period. Its time_boot_ms (``stamp``):
    ``"own"`` an unrelated sender clock (MAVSDK, a script); ``"echo"`` the vehicle time of
    the state it answers, as this app stamps; ``"lagging"`` a sender clock at the vehicle's
    rate 0.3 s behind it (one started just after the vehicle); ``"near"`` one 23.7 ms
    behind. ``echo_delay_s``: also log
    the vehicle's ATTITUDE_TARGET echo that much later (vehicle time).
    """
    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    app = mavlink2.MAVLink(None, srcSystem=app_system, srcComponent=190)
    w = TlogWriter(path, source_system=app_system)
    att_t = f.t_att_s
    cmd_t = f.t_cmd_s
    k_cmd = 0
    for i, t in enumerate(att_t):
        h = host0_s + t / speedup
        if heartbeat and i % 100 == 0:
            w.write_packet(veh.heartbeat_encode(13, 12, 0, 0, 4).pack(veh), h)
        roll, pitch = (f.att_rad[i], 0.0) if axis == "roll" else (0.0, f.att_rad[i])
        w.write_packet(veh.attitude_encode(int(round(t * 1000)), roll, pitch, 0.0, 0, 0, 0).pack(veh), h)
        w.write_packet(veh.local_position_ned_encode(int(round(t * 1000)), 0, 0, -2, 0, 0, 0).pack(veh), h)
        if echo_delay_s is not None:
            te = t - echo_delay_s
            j = int(np.searchsorted(cmd_t, te, side="right")) - 1
            if j >= 0:
                c = f.cmd_rad[j]
                q = quat(c, 0.0) if axis == "roll" else quat(0.0, c)
                w.write_packet(veh.attitude_target_encode(int(round(t * 1000)), 7, q, 0, 0, 0, 0.5).pack(veh), h)
        while k_cmd < cmd_t.size and cmd_t[k_cmd] <= t + 1e-9:
            c = f.cmd_rad[k_cmd]
            q = quat(c, 0.0) if axis == "roll" else quat(0.0, c)
            t_ms = {"own": 123456 + k_cmd * 7, "echo": int(round(t * 1000)),
                    "lagging": int(round((cmd_t[k_cmd] - 0.3) * 1000)) & 0xFFFFFFFF,
                    "near": int(round((cmd_t[k_cmd] - 0.0237) * 1000)) & 0xFFFFFFFF}[stamp]
            msg = app.set_attitude_target_encode(t_ms, 1, 1, 7, q, 0, 0, 0, 0.5)
            w.write_packet(msg.pack(app), h + 0.0003)
            if diagnostics:
                w.write_diagnostics(t, ControlDiagnostics((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.0, 0.5,
                                                          False, False, True))
            k_cmd += 1
    w.close()
    return path


# ---------------------------------------------------------------------------------------
# ULog (PX4): https://docs.px4.io/main/en/dev_log/ulog_file_format.html
# ---------------------------------------------------------------------------------------


def _msg(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def write_ulog(path: Path, f: Flight, *, axis: str = "roll", t0_us: int = 5_000_000) -> Path:
    """vehicle_attitude (q) at the telemetry times and vehicle_attitude_setpoint (q_d) at
    the command times, µs since boot."""
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", t0_us))
    out += _msg("B", bytes(8) + bytes(8) + bytes(24))  # flag bits: none set
    out += _msg("F", b"vehicle_attitude:uint64_t timestamp;float[4] q;")
    out += _msg("F", b"vehicle_attitude_setpoint:uint64_t timestamp;float[4] q_d;float thrust;")
    out += _msg("I", bytes([len(b"char[8] sys_name")]) + b"char[8] sys_name" + b"PX4_SITL")
    out += _msg("A", struct.pack("<BH", 0, 0) + b"vehicle_attitude")
    out += _msg("A", struct.pack("<BH", 0, 1) + b"vehicle_attitude_setpoint")
    rows = []
    for t, v in zip(f.t_att_s, f.att_rad, strict=True):
        q = quat(v, 0.0) if axis == "roll" else quat(0.0, v)
        rows.append((int(t0_us + t * 1e6), _msg("D", struct.pack("<HQ4f", 0, int(t0_us + t * 1e6), *q))))
    for t, v in zip(f.t_cmd_s, f.cmd_rad, strict=True):
        q = quat(v, 0.0) if axis == "roll" else quat(0.0, v)
        rows.append((int(t0_us + t * 1e6), _msg("D", struct.pack("<HQ4ff", 1, int(t0_us + t * 1e6), *q, 0.5))))
    rows.sort(key=lambda r: r[0])
    for _, b in rows:
        out += b
    path.write_bytes(bytes(out))
    return path
