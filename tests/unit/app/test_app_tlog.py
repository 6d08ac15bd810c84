"""The .tlog writer: framing, diagnostics on vehicle time, pymavlink/mavlogdump readable, durable."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs.tlog import TlogWriter, debug_vect_name, diagnostics_rows, iter_tlog
from hexdob_gcs.types import AttitudeTarget, ControlDiagnostics, Setpoint, VehicleState

DIAG = ControlDiagnostics(
    u_r_m_s2=(0.5, -0.25),
    u_m_s2=(1.5, -0.75),
    d_hat_m_s2=(-1.0, 0.5),
    tilt_deg=8.0,
    thrust_norm=0.41,
    tilt_saturated=False,
    thrust_saturated=False,
    dob_enabled=True,
)
STATE = VehicleState(12.34, (0.1, 0.2, -2.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))


def _vehicle_heartbeat() -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return mav.heartbeat_encode(13, 12, 1, 0, 4, 3).pack(mav)


def _write_flight(path: Path, periods: int = 20) -> None:
    with TlogWriter(path, wall_clock=lambda: 1.7e9) as w:
        for k in range(periods):
            t = 10.0 + 0.01 * k
            w.write_packet(_vehicle_heartbeat())
            w.write_state(VehicleState(t, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
            w.write_diagnostics(t, DIAG, setpoint=Setpoint((0.0, 0.0, -2.0)), state=STATE)
            w.write_target(t, AttitudeTarget((1.0, 0.0, 0.0, 0.0), 0.4, 0.0, 0.0, 0.0))


def test_app_tlog_roundtrip_and_vehicle_time(tmp_path: Path) -> None:
    path = tmp_path / "f.tlog"
    _write_flight(path)
    recs = list(iter_tlog(path))
    types = {r.msg.get_type() for r in recs}
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "DEBUG_VECT", "NAMED_VALUE_FLOAT", "SET_ATTITUDE_TARGET"} <= types
    assert all(abs(r.t_unix_s - 1.7e9) < 1e-3 for r in recs)
    dhat = [r.msg for r in recs if r.msg.get_type() == "DEBUG_VECT" and debug_vect_name(r.msg) == "DHAT"]
    assert len(dhat) == 20
    assert dhat[0].time_usec == 10_000_000  # vehicle time, not wall time
    assert (dhat[0].x, dhat[0].y) == (-1.0, 0.5)
    assert {r.msg.get_srcSystem() for r in recs} == {1, 245}
    rows = diagnostics_rows(path)
    assert len(rows) == 20
    assert rows[3].t_s == 10.03
    assert rows[3].values["dhat_n_m_s2"] == -1.0
    assert rows[3].values["u_r_e_m_s2"] == -0.25
    assert rows[3].values["sp_d_m"] == -2.0
    assert rows[3].values["dob_on"] == 1.0


def test_app_tlog_readable_by_pymavlink_and_mavlogdump(tmp_path: Path) -> None:
    path = tmp_path / "f.tlog"
    _write_flight(path)
    conn = mavutil.mavlink_connection(str(path))
    seen = []
    while True:
        m = conn.recv_match(type=["DEBUG_VECT"], blocking=False)
        if m is None:
            break
        seen.append(m)
    assert len(seen) == 20 * 5
    assert abs(seen[0]._timestamp - 1.7e9) < 1e-3
    out = subprocess.run(
        [sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"), "--types", "DEBUG_VECT", str(path)],
        capture_output=True, text=True, timeout=60, check=True,
    ).stdout
    assert out.count("DHAT") == 20, out[:500]


def test_app_tlog_truncated_tail_and_garbage(tmp_path: Path) -> None:
    path = tmp_path / "f.tlog"
    _write_flight(path, periods=3)
    data = path.read_bytes()
    path.write_bytes(data[:-5])  # cut inside the last record
    n_full = len(list(iter_tlog(tmp_path / "f.tlog")))
    path.write_bytes(data)
    assert n_full == len(list(iter_tlog(path))) - 1
    with TlogWriter(tmp_path / "g.tlog") as w:
        w.write_packet(b"\x00garbage")  # not MAVLink: ignored, framing intact
        w.write_packet(_vehicle_heartbeat() + _vehicle_heartbeat())  # two in one datagram
        assert w.records_written == 2
    assert [r.msg.get_type() for r in iter_tlog(tmp_path / "g.tlog")] == ["HEARTBEAT", "HEARTBEAT"]


def _run_child(tmp_path: Path, body: str) -> tuple[int, Path]:
    path = tmp_path / "child.tlog"
    code = textwrap.dedent(
        f"""
        import os, signal
        from hexdob_gcs.tlog import TlogWriter
        from hexdob_gcs.types import ControlDiagnostics
        d = ControlDiagnostics((0.0, 0.0), (0.0, 0.0), (1.0, 2.0), 0.0, 0.4, False, False, True)
        w = TlogWriter({str(path)!r}, flush_interval_s=3600.0)
        for k in range(50):
            w.write_diagnostics(k * 0.01, d)
        """
    ) + textwrap.dedent(body)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    return proc.returncode, path


def test_app_tlog_flushed_on_crash_and_ctrl_c(tmp_path: Path) -> None:
    # An uncaught exception: atexit flushes.
    rc, path = _run_child(tmp_path, "raise RuntimeError('crash')\n")
    assert rc == 1
    assert len([r for r in iter_tlog(path) if debug_vect_name(r.msg) == "DHAT"]) == 50
    # Ctrl-C (SIGINT -> KeyboardInterrupt) inside a with-block.
    rc, path = _run_child(tmp_path, "with w:\n    os.kill(os.getpid(), signal.SIGINT)\n    import time; time.sleep(5)\n")
    assert rc != 0
    assert len([r for r in iter_tlog(path) if debug_vect_name(r.msg) == "DHAT"]) == 50
