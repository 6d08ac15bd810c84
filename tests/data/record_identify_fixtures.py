"""Record the identify fixtures in this folder (tests/integration/identify/test_identify_fixtures.py).

The fixtures were produced, from the project root, with::

    nice -n 10 .venv/bin/python tests/data/record_identify_fixtures.py

(``--only px4`` or ``--only mavproxy`` records one pair; ``--out DIR`` writes elsewhere).
Everything runs on 127.0.0.1. Two flights, one at a time, each the same mission: take-off
to 2 m, the ``identify`` mission step (roll then pitch doublets, 4 each, 0.5 s a half,
2.5 s settle, fit off), hold 2 s, land; flown by the app (``connect()``, pymavlink
backend) with its own ``.tlog``.

``px4_identify.ulg`` / ``px4_identify.tlog``
    PX4's own SITL (SIH, ``sitl.peers.px4.Px4Sitl(ulog=True)``, real time), the app's
    ``pid`` controller and 5 deg doublets: with the DOB controller (or 3 deg) the app's
    roll command wanders about 2 deg (robust spread above 0.3 Hz; pitch 0.7) in SIH's
    hover, and identify's excitation threshold (4x that spread) does not see 3 deg
    doublets on roll. PX4's ULog of the flight (logged from arming to disarming; a custom
    ``etc/logging/logger_topics.txt`` in the run directory's ``etc/``, which PX4 sees as
    ``rootfs/etc/``, keeps it to the attitude topics and a few others: 1.6 MB instead of
    ~15 MB) and the app's ``.tlog`` of it.
``mavproxy_identify.tlog`` / ``app_identify.tlog``
    The bundled SITL (``sitl.launcher.SitlProcess``, calm, lockstep with ``--idle-s 2``;
    ``--no-sitl-lockstep`` flies it in real time), the DOB controller and 3 deg doublets,
    with MAVProxy between the app and the vehicle (``mavproxy.py
    --master=udpin:127.0.0.1:API --out=udpout:127.0.0.1:APP --logfile=...
    --non-interactive --daemon --streamrate=-1 --default-modules=``; without
    ``--streamrate=-1`` MAVProxy asks for its own 4 Hz streams): MAVProxy's own tlog and
    the app's tlog of the same flight. Lockstep because MAVProxy forwards fine in it and
    its forwarding pauses (a Python process on a loaded machine) then change nothing: in
    real time its receive stamps of the app's targets jitter (95th percentile 12 ms) and
    moved the fitted roll omega by 11 %, outside the intervals.

Every ``.tlog`` is trimmed afterwards to the records from 3 s before the identify step's
first manoeuvre (the EXCITE marker in the app's log) to 3 s after its last, and to the
MAVLink messages identify reads (HEARTBEAT, ATTITUDE, ATTITUDE_QUATERNION,
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, SET_ATTITUDE_TARGET, ATTITUDE_TARGET,
POSITION_TARGET_LOCAL_NED, DEBUG_VECT, NAMED_VALUE_FLOAT), each record byte for byte as
its logger wrote it, so each fixture stays well under 5 MB.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import shutil
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from hexdob_gcs.api import connect, run_mission  # noqa: E402
from hexdob_gcs.flight.mission import parse_mission  # noqa: E402
from hexdob_gcs.tlog import TlogFrames, debug_vect_name, iter_tlog, packet_message_id  # noqa: E402
from sitl.peers.common import stop_process  # noqa: E402

HERE = Path(__file__).resolve().parent
MAVPROXY = Path(sys.executable).parent / "mavproxy.py"

def mission(amplitude_deg: float) -> Any:
    return parse_mission({"mission": {"name": "identify-fixture", "climb_speed_m_s": 1.0}, "step": [
        {"type": "takeoff", "alt_m": 2.0, "settle_s": 3.0},
        {"type": "identify", "amplitude_deg": amplitude_deg, "repetitions": 4, "half_period_s": 0.5,
         "settle_s": 2.5, "fit": False},
        {"type": "hold", "duration_s": 2.0},
        {"type": "land"},
    ]})


#: PX4's logger topics (``<topic> <interval ms>``): what identify reads at full rate, a few
#: others at a low one (a short log that still shows the flight in any ULog viewer).
PX4_LOGGER_TOPICS = """vehicle_attitude 0
vehicle_attitude_setpoint 0
vehicle_angular_velocity 10
vehicle_rates_setpoint 10
vehicle_local_position 100
vehicle_status 200
actuator_motors 100
offboard_control_mode 200
"""

#: MAVLink ids kept in the trimmed tlogs (what identify reads, plus the app's markers).
KEEP_IDS = frozenset((0, 30, 31, 32, 33, 82, 83, 85, 250, 251))
#: Seconds kept before the first and after the last manoeuvre of the identify step.
MARGIN_S = 3.0


def excite_window(app_tlog: Path) -> tuple[float, float]:
    """Host time (s, the tlog's own stamps) of the identify step's start and end: the
    records of the app's EXCITE markers."""
    mk = [r.t_unix_s for r in iter_tlog(app_tlog, ("NAMED_VALUE_FLOAT",)) if debug_vect_name(r.msg) == "EXCITE"]
    if len(mk) < 2:
        raise SystemExit(f"{app_tlog}: no EXCITE start/end markers ({len(mk)} found)")
    return mk[0], mk[-1]


def trim_tlog(src: Path, dst: Path, host_lo_s: float, host_hi_s: float) -> dict[str, Any]:
    """Copy the records of ``src`` with a host stamp in ``[lo, hi]`` and a kept id to ``dst``."""
    data = src.read_bytes()
    parts = []
    for t_us, raw in TlogFrames(data):
        if packet_message_id(raw) in KEEP_IDS and host_lo_s <= t_us * 1e-6 <= host_hi_s:
            parts.append(struct.pack(">Q", t_us) + raw)
    out = b"".join(parts)
    dst.write_bytes(out)
    return {"from": str(src), "to": str(dst), "bytes_in": len(data), "bytes_out": len(out),
            "records": len(parts)}


# ---------------------------------------------------------------------------------------
# PX4's SITL: its .ulg and the app's .tlog
# ---------------------------------------------------------------------------------------


async def record_px4(out: Path, work: Path, controller: str, amplitude_deg: float) -> dict[str, Any]:
    from sitl.peers.px4 import Px4Sitl

    class Px4WithTopics(Px4Sitl):
        """PX4 with a custom logger topic list (``etc/logging/logger_topics.txt``, seen as ``rootfs/etc/...``)."""

        def _make_rundir(self, folder: Path, i: int) -> Path:
            run = super()._make_rundir(folder, i)
            d = run / "etc" / "logging"  # PX4 links rootfs/etc to this private copy
            d.mkdir(exist_ok=True)
            (d / "logger_topics.txt").write_text(PX4_LOGGER_TOPICS, encoding="utf-8")
            return run

    tlog = work / "px4_app.tlog"
    px = Px4WithTopics(ulog=True)
    t_wall = time.monotonic()
    try:
        async with px:
            async with connect(px.client_url, "pymavlink", controller=controller, tlog=tlog,
                               connect_timeout_s=20.0) as vehicle:
                steps = await run_mission(vehicle, mission(amplitude_deg))
                armed = vehicle.link.snapshot.status.armed
            await asyncio.sleep(2.0)  # the logger closes its file at disarm
        ulgs = px.ulog_paths
        if not ulgs:
            raise SystemExit(f"PX4 wrote no .ulg (run directory {px.workdir})")
        ulg = max(ulgs, key=lambda p: p.stat().st_size)
        shutil.copyfile(ulg, out / "px4_identify.ulg")
    finally:
        if px.workdir is not None:
            shutil.rmtree(px.workdir, ignore_errors=True)
    lo, hi = excite_window(tlog)
    trim = trim_tlog(tlog, out / "px4_identify.tlog", lo - MARGIN_S, hi + MARGIN_S)
    return {"steps": [(s.name, s.completed, round(s.duration_s, 2)) for s in steps], "armed_after": armed,
            "ulg_files": [str(p) for p in ulgs], "ulg_bytes": (out / "px4_identify.ulg").stat().st_size,
            "tlog": trim, "wall_s": round(time.monotonic() - t_wall, 1)}


# ---------------------------------------------------------------------------------------
# The bundled SITL behind MAVProxy: MAVProxy's .tlog and the app's .tlog
# ---------------------------------------------------------------------------------------


async def record_mavproxy(out: Path, work: Path, controller: str, amplitude_deg: float,
                          lockstep: bool) -> dict[str, Any]:
    from sitl.launcher import SitlProcess, free_udp_port

    if not MAVPROXY.exists():
        raise SystemExit(f"no MAVProxy at {MAVPROXY}")
    app_tlog = work / "app.tlog"
    mp_tlog = work / "mavproxy.tlog"
    t_wall = time.monotonic()
    # lockstep: the SITL's clock waits for each target, so MAVProxy's forwarding pauses
    # (a Python process on a loaded machine) change neither the flight nor either log's
    # mapping of the targets to the vehicle clock; idle 2 s (not 0.5) rides out a pause
    extra = ["--idle-s", "2"] if lockstep else []
    async with SitlProcess(wind="calm", seed=7, lockstep=lockstep, gcs=False, extra_args=extra) as sitl:
        app_port = free_udp_port()
        mp_out = work / "mavproxy.out"
        with mp_out.open("wb") as mp_log:
            proc = await asyncio.create_subprocess_exec(
                sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{sitl.api_port}",
                f"--out=udpout:127.0.0.1:{app_port}", f"--logfile={mp_tlog}", "--non-interactive",
                "--daemon", "--source-system=250", "--streamrate=-1", "--default-modules=", cwd=str(work),
                stdin=asyncio.subprocess.DEVNULL, stdout=mp_log, stderr=asyncio.subprocess.STDOUT)
            try:
                async with connect(f"udpin:127.0.0.1:{app_port}", "pymavlink", controller=controller, tlog=app_tlog,
                                   connect_timeout_s=30.0, watchdog_stop_s=1.8 if lockstep else None) as vehicle:
                    steps = await run_mission(vehicle, mission(amplitude_deg))
                    armed = vehicle.link.snapshot.status.armed
                    clock = vehicle.loop.clock
                await asyncio.sleep(1.0)
            finally:
                await stop_process(proc, 10.0)
    lo, hi = excite_window(app_tlog)
    trims = [trim_tlog(mp_tlog, out / "mavproxy_identify.tlog", lo - MARGIN_S, hi + MARGIN_S),
             trim_tlog(app_tlog, out / "app_identify.tlog", lo - MARGIN_S, hi + MARGIN_S)]
    return {"steps": [(s.name, s.completed, round(s.duration_s, 2)) for s in steps], "armed_after": armed,
            "clock": clock, "tlogs": trims, "wall_s": round(time.monotonic() - t_wall, 1),
            "mavproxy_output_tail": mp_out.read_text(errors="replace")[-600:]}


async def main_async(a: argparse.Namespace) -> dict[str, Any]:
    a.out.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="hexdob-idfix-") as tmp:
        work = Path(tmp)
        if a.only in (None, "px4"):
            res["px4"] = await record_px4(a.out, work, a.px4_controller, a.px4_amplitude_deg)
        if a.only in (None, "mavproxy"):
            res["mavproxy"] = await record_mavproxy(a.out, work, a.sitl_controller, a.sitl_amplitude_deg,
                                                   a.sitl_lockstep)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", choices=("px4", "mavproxy"), default=None)
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--px4-controller", default="pid", help="the app's controller on PX4 (default pid)")
    ap.add_argument("--px4-amplitude-deg", type=float, default=5.0, help="doublet amplitude on PX4 (default 5)")
    ap.add_argument("--sitl-controller", default="dob", help="the app's controller on the bundled SITL (default dob)")
    ap.add_argument("--sitl-amplitude-deg", type=float, default=3.0,
                    help="doublet amplitude on the bundled SITL (default 3)")
    ap.add_argument("--sitl-lockstep", action=argparse.BooleanOptionalAction, default=True,
                    help="the bundled SITL in lockstep behind MAVProxy (default on)")
    print(json.dumps(asyncio.run(main_async(ap.parse_args())), indent=1, default=str))


if __name__ == "__main__":
    main()
