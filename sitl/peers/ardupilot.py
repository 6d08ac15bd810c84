"""ArduPilot's own ArduCopter SITL (hexa) as a peer: started, watched, winded and stopped here.

::

    async with ArduPilotSitl(speedup=5, wind="steady-5", params={"GUID_OPTIONS": 8}) as ap:
        link = open_link(ap.client_url)            # tcp:127.0.0.1:5790 (SERIAL0)
        ...                                        # MAVProxy may use ap.gcs_url (SERIAL1)
        ap.truth_ned_m()                           # simulator truth, NED from the EKF origin

What it does, in order (each step bounded, with a clear :class:`PeerStartError`):

1. finds the binary (``$HEXDOB_ARDUPILOT_SITL``, a path to ``arducopter`` or to its folder,
   else ``../shared/peers/ardupilot/arducopter``; :class:`PeerNotFound` names both) and
   refuses to run without ``lo_bind.so`` beside it (every listener on 127.0.0.1);
2. picks a free instance N ≥ 3 (a lock file per instance for launchers of this project;
   TCP 5760+10N, 5762+10N, 5763+10N and UDP 5501+10N unbound), runs
   ``arducopter --model hexa --defaults copter.parm,copter-hexa.parm,hexdob.parm -w
   --speedup K -I N`` in a fresh temporary directory (it writes ``eeprom.bin`` and
   ``logs/``) with stdout+stderr in ``arducopter.log``; on a bind failure (another program
   took a port in the meantime) it tries the next instance;
3. SERIAL0 waits for its first client before the simulation runs and serves one client
   at a time: the launcher connects to it, which starts the simulation, then opens its own
   MAVLink link on SERIAL2 (5763+10N) and closes SERIAL0 again, so the app gets SERIAL0
   (``client_url``) and SERIAL1 (``gcs_url``) stays free for a second GCS or a test;
4. ``params`` go into the boot defaults file (so even reboot-only parameters hold from
   the start) and are read back (PARAM_REQUEST_READ → PARAM_VALUE) before it is ready;
5. waits until the vehicle can take off in GUIDED: ``EKF_STATUS_REPORT`` with attitude,
   horizontal and vertical velocity, relative and absolute horizontal position, absolute
   vertical position and both predicted horizontal positions, no constant-position mode,
   ``SYS_STATUS`` pre-arm checks healthy, a 3D GPS fix, the EKF origin and home known.
   (The pre-arm bit alone comes ~20 s of simulated time earlier; ArduPilot then arms,
   but refuses GUIDED take-off and silently stays in STABILIZE after acknowledging a
   change to GUIDED.) Bounded in simulated time (``ready_timeout_sim_s``) and in wall
   time (scaled with 1/speedup);
6. drives ``SIM_WIND_*`` from a wind file on simulated time (``ATTITUDE.time_boot_ms``
   on its own link), see :mod:`sitl.peers.windsched` and :meth:`ArduPilotSitl.start_wind`.

Stopping (always, also on errors and cancellation): SIGTERM, SIGKILL after
``stop_timeout_s``, the lock released, the directory removed unless ``keep_files``.
ArduPilot also exits by itself when its parent process goes away, and the child gets
SIGKILL from the kernel (``PR_SET_PDEATHSIG``) if this process is killed.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import statistics
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20.common import MAV_CMD_SET_MESSAGE_INTERVAL

from sitl.peers.common import (
    SHARED_PEERS,
    InstanceLock,
    PeerNotFound,
    PeerProcess,
    PeerStartError,
    env_or_default,
    log_tail,
    say_waiting,
    spawn_owned,
    tcp_port_free,
    udp_port_free,
)
from sitl.peers.mavconn import MavConn, MavConnClosed
from sitl.peers.windsched import ArduPilotWindSchedule, SimWind, wind_changed
from sitl.wind import Wind, load_wind

ARDUPILOT_ENV = "HEXDOB_ARDUPILOT_SITL"
DEFAULT_ARDUPILOT = SHARED_PEERS / "ardupilot" / "arducopter"

# EKF_STATUS_FLAGS
EKF_ATTITUDE = 1
EKF_VELOCITY_HORIZ = 2
EKF_VELOCITY_VERT = 4
EKF_POS_HORIZ_REL = 8
EKF_POS_HORIZ_ABS = 16
EKF_POS_VERT_ABS = 32
EKF_CONST_POS_MODE = 128
EKF_PRED_POS_HORIZ_REL = 256
EKF_PRED_POS_HORIZ_ABS = 512
EKF_UNINITIALIZED = 1024
EKF_GPS_GLITCH = 32768
#: What "can take off in GUIDED" needs, found by experiment (see the module docstring).
EKF_READY_FLAGS = (EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_VELOCITY_VERT | EKF_POS_HORIZ_REL
                   | EKF_POS_HORIZ_ABS | EKF_POS_VERT_ABS | EKF_PRED_POS_HORIZ_REL | EKF_PRED_POS_HORIZ_ABS)
EKF_BAD_FLAGS = EKF_CONST_POS_MODE | EKF_UNINITIALIZED | EKF_GPS_GLITCH
_EKF_NAMES = {1: "attitude", 2: "vel_horiz", 4: "vel_vert", 8: "pos_horiz_rel", 16: "pos_horiz_abs",
              32: "pos_vert_abs", 64: "pos_vert_agl", 128: "const_pos_mode", 256: "pred_pos_horiz_rel",
              512: "pred_pos_horiz_abs", 1024: "uninitialized", 32768: "gps_glitch"}
MAV_SYS_STATUS_PREARM_CHECK = 1 << 28

#: ArduPilot's metres per 1e-7 degree of latitude (Location::LOCATION_SCALING_FACTOR).
LOCATION_SCALING_FACTOR_M = 0.011131884502145034

LAUNCHER_SYSID = 246  # not 255 (MAV_GCS_SYSID): the launcher must not mask the GCS failsafe
LAUNCHER_COMPID = 25  # MAV_COMP_ID_USER1
MAV_CMD_REQUEST_MESSAGE = 512
MSG_ATTITUDE, MSG_SIM_STATE, MSG_EKF_STATUS_REPORT = 30, 108, 193
MSG_SYS_STATUS, MSG_GPS_RAW_INT, MSG_GPS_GLOBAL_ORIGIN, MSG_HOME_POSITION = 1, 24, 49, 242
MAV_PARAM_TYPE_REAL32 = 9

#: SIM_WIND_TC is the cut-off *period* of ArduPilot's first-order smoothing of SIM_WIND_SPD
#: and SIM_WIND_DIR: time constant TC/(2π) (measured: TC = 1 s → 63 % after 0.16 s).
#: 0.15 s gives τ ≈ 24 ms, half of the default wind step, so the 0.05 s staircase is rounded
#: off without a lag that matters (the default TC = 5 s would be τ ≈ 0.8 s).
DEFAULT_WIND_TC_S = 0.15


def find_ardupilot() -> Path | None:
    """The ``arducopter`` binary to use, or None (see :func:`require_ardupilot`)."""
    p, _ = env_or_default(ARDUPILOT_ENV, DEFAULT_ARDUPILOT)
    if p is None:
        return None
    if p.is_dir():
        p = p / "arducopter"
    return p.resolve() if p.is_file() and os.access(p, os.X_OK) else None


def require_ardupilot() -> Path:
    """The binary, or :class:`PeerNotFound` naming where it was looked for."""
    p = find_ardupilot()
    if p is not None:
        return p
    env = os.environ.get(ARDUPILOT_ENV)
    if env:
        where = (f"${ARDUPILOT_ENV}={env} holds no executable arducopter (give the binary or its folder); "
                 f"the default {DEFAULT_ARDUPILOT} is not used while the variable is set")
    else:
        where = (f"${ARDUPILOT_ENV} is not set and there is no executable {DEFAULT_ARDUPILOT}; "
                 f"set {ARDUPILOT_ENV} to the arducopter binary or its folder")
    raise PeerNotFound(f"no ArduPilot SITL binary: {where}")


def decode_ekf_flags(flags: int) -> str:
    """``EKF_STATUS_REPORT.flags`` as names (``attitude|vel_horiz|…``)."""
    names = [n for bit, n in _EKF_NAMES.items() if flags & bit]
    return "|".join(names) if names else "none"


def ekf_ready(flags: int) -> bool:
    """All of :data:`EKF_READY_FLAGS` and none of :data:`EKF_BAD_FLAGS`."""
    return (flags & EKF_READY_FLAGS) == EKF_READY_FLAGS and not (flags & EKF_BAD_FLAGS)


def latlon_to_ne_m(lat_e7: int, lon_e7: int, lat0_e7: int, lon0_e7: int) -> tuple[float, float]:
    """North/east (m) of a point from an origin, both in 1e-7 degrees, as ArduPilot computes it."""
    dn = (lat_e7 - lat0_e7) * LOCATION_SCALING_FACTOR_M
    lat_mid = math.radians((lat_e7 + lat0_e7) * 0.5e-7)
    de = (lon_e7 - lon0_e7) * LOCATION_SCALING_FACTOR_M * max(math.cos(lat_mid), 0.01)
    return dn, de


@dataclass(frozen=True, slots=True)
class TruthSample:
    """The simulator's true state (``SIM_STATE``), NED from the EKF origin.

    ``time_boot_s`` is ArduPilot's simulated time of the ``ATTITUDE`` sent in the same
    stream slot (SIM_STATE carries none): within one main-loop tick (2.5 ms) of the truth.
    """

    time_boot_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class WindCommand:
    """One wind setting sent: at simulated ``time_boot_s``, for schedule time ``schedule_t_s``."""

    time_boot_s: float
    schedule_t_s: float
    speed_m_s: float
    from_dir_deg: float
    turb_m_s: float


class TruthRecorder:
    """Collects :class:`TruthSample` s until :meth:`stop` (or the end of a ``with`` block)."""

    def __init__(self, owner: ArduPilotSitl) -> None:
        self.samples: list[TruthSample] = []
        self._owner = owner
        owner._recorders.append(self)

    def stop(self) -> list[TruthSample]:
        with contextlib.suppress(ValueError):
            self._owner._recorders.remove(self)
        return self.samples

    def __enter__(self) -> TruthRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class ArduPilotSitl(PeerProcess):
    """ArduCopter's SITL (hexa) in a subprocess, as an async context manager.

    Parameters
    ----------
    speedup
        ``--speedup`` (simulated / wall time; real-time paced, not lockstep).
    params
        parameters set at boot (defaults file) and verified by PARAM_VALUE before ready.
    wind
        a bundled wind name (``configs/wind/<name>.toml``), a TOML path or a loaded wind;
        refused at construction with :class:`~sitl.peers.windsched.WindNotExpressible`
        when ArduPilot cannot express it.
    instance
        a fixed instance number (default: the first free one ≥ 3).
    home
        ``(lat_deg, lon_deg, alt_m, yaw_deg)`` for ``--home`` (default: ArduPilot's own).
    binary
        the ``arducopter`` path (default :func:`require_ardupilot`).
    wait_ready
        wait for the EKF in :meth:`start` (default True).
    ready_timeout_sim_s
        bound on simulated time from boot to ready (s).
    ready_timeout_wall_s
        bound on wall time from spawn to ready (s); default ``30 + 250/speedup``.
    telemetry_rate_hz
        rate of the launcher's clock (ATTITUDE) and truth (SIM_STATE), simulated Hz.
    wind_step_s, wind_tc_s
        simulated-time step of the wind schedule and the ``SIM_WIND_TC`` set (s).
    keep_files
        keep the run directory (log, eeprom.bin, logs/) after stop.
    stop_timeout_s
        SIGTERM → SIGKILL grace (s).
    """

    system_id = 1

    def __init__(self, *, speedup: float = 1.0, params: Mapping[str, float] | None = None,
                 wind: str | Path | Wind = "calm", instance: int | None = None,
                 home: Sequence[float] | None = None, binary: str | Path | None = None,
                 wait_ready: bool = True, ready_timeout_sim_s: float = 120.0,
                 ready_timeout_wall_s: float | None = None, telemetry_rate_hz: float = 20.0,
                 wind_step_s: float = 0.05, wind_tc_s: float = DEFAULT_WIND_TC_S,
                 keep_files: bool = False, stop_timeout_s: float = 5.0) -> None:
        if not (0.05 <= speedup <= 100.0):
            raise ValueError(f"speedup must be in [0.05, 100], got {speedup}")
        if instance is not None and not (3 <= instance <= 99):
            raise ValueError(f"instance must be in [3, 99] (0-2 clash with tools on default ports), got {instance}")
        if home is not None and len(home) != 4:
            raise ValueError("home must be (lat_deg, lon_deg, alt_m, yaw_deg)")
        if not (1.0 <= telemetry_rate_hz <= 200.0):
            raise ValueError(f"telemetry_rate_hz must be in [1, 200], got {telemetry_rate_hz}")
        if not (0.01 <= wind_step_s <= 1.0):
            raise ValueError(f"wind_step_s must be in [0.01, 1], got {wind_step_s}")
        for k in params or {}:
            if not (1 <= len(k) <= 16) or not all(c.isupper() or c.isdigit() or c == "_" for c in k):
                raise ValueError(f"parameter name {k!r}: ArduPilot names are 1-16 characters of A-Z, 0-9, _")
        self.speedup = float(speedup)
        self.params = {k: float(v) for k, v in (params or {}).items()}
        self._wind_spec: str | Path | Wind = wind
        self.schedule = self._schedule_for(wind)
        self._fixed_instance = instance
        self._home_arg = None if home is None else ",".join(repr(float(x)) for x in home)
        self._binary_arg = None if binary is None else Path(binary)
        self.wait_ready_on_start = wait_ready
        self.ready_timeout_sim_s = float(ready_timeout_sim_s)
        self.ready_timeout_wall_s = (float(ready_timeout_wall_s) if ready_timeout_wall_s is not None
                                     else 30.0 + 250.0 / self.speedup)
        self.telemetry_rate_hz = float(telemetry_rate_hz)
        self.wind_step_s = float(wind_step_s)
        self.wind_tc_s = float(wind_tc_s)
        self._init_process(stop_timeout_s, keep_files)

        self.binary: Path | None = None
        self.conn: MavConn | None = None
        self.home: tuple[float, float, float] | None = None  # lat deg, lon deg, alt m AMSL
        self.origin_e7: tuple[int, int, float] | None = None  # lat e7, lon e7, alt m AMSL
        self.time_boot_s: float = 0.0
        self.ready_sim_s: float | None = None
        self.ready_wall_s: float | None = None
        self.statustexts: list[tuple[float, str]] = []
        self.param_values: dict[str, float] = {}
        self.wind_log: list[tuple[float, float, float, float]] = []
        self.wind_commands: list[WindCommand] = []
        self.wind_epoch_boot_s: float | None = None
        self._truth: TruthSample | None = None
        self._recorders: list[TruthRecorder] = []
        self._last_ekf_flags: int | None = None
        self._prearm_ok = False
        self._gps_fix = 0
        self._wind_active = False
        self._wind_next_s = 0.0
        self._wind_sent: SimWind | None = None
        self._wind_pending: dict[str, tuple[float, float]] = {}  # name → (value, wall time sent)
        self._wind_latency_s: list[float] = []
        self._remove_listener: Any = None

    # ------------------------------------------------------------------ URLs and state

    @property
    def serial0_port(self) -> int:
        return 5760 + 10 * self._need_instance()

    @property
    def serial1_port(self) -> int:
        return 5762 + 10 * self._need_instance()

    @property
    def serial2_port(self) -> int:
        return 5763 + 10 * self._need_instance()

    @property
    def client_url(self) -> str:
        """The app's link: SERIAL0, pymavlink form (``tcp:127.0.0.1:5760+10N``)."""
        return f"tcp:127.0.0.1:{self.serial0_port}"

    @property
    def mavsdk_url(self) -> str:
        """SERIAL0 in MAVSDK form (``tcp://127.0.0.1:5760+10N``)."""
        return f"tcp://127.0.0.1:{self.serial0_port}"

    @property
    def gcs_url(self) -> str:
        """SERIAL1, free for a second GCS (MAVProxy) or a test (``tcp:127.0.0.1:5762+10N``)."""
        return f"tcp:127.0.0.1:{self.serial1_port}"

    def _need_instance(self) -> int:
        if self.instance is None:
            raise RuntimeError("no instance yet: start the launcher first")
        return self.instance

    def log_text(self) -> str:
        """Everything ArduPilot printed so far."""
        return log_tail(self.log_path, 10**9)

    def ready_line(self) -> dict[str, Any]:
        """What a user needs to connect (the CLI prints it as JSON)."""
        return {"peer": "ardupilot", "system_id": self.system_id, "instance": self.instance,
                "client_url": self.client_url, "mavsdk_url": self.mavsdk_url, "gcs_url": self.gcs_url,
                "speedup": self.speedup, "pid": self.pid, "log_path": str(self.log_path),
                "wind": self.schedule.name, "home": self.home, "ready_sim_s": self.ready_sim_s,
                "ready_wall_s": self.ready_wall_s}

    # ------------------------------------------------------------------ lifecycle

    async def _start(self) -> None:
        """Spawn, start the simulation, open the launcher's link, verify parameters, wait ready."""
        self.binary = (self._binary_arg.resolve() if self._binary_arg is not None else require_ardupilot())
        folder = self.binary.parent
        lo_bind = folder / "lo_bind.so"
        if not lo_bind.is_file():
            raise PeerStartError(f"refusing to start ArduPilot without {lo_bind} (it keeps every listener on "
                                 "127.0.0.1); build it from lo_bind.c: gcc -shared -fPIC -O2 -o lo_bind.so "
                                 "lo_bind.c -ldl")
        defaults = [folder / "copter.parm", folder / "copter-hexa.parm"]
        for d in defaults:
            if not d.is_file():
                raise PeerStartError(f"missing ArduPilot defaults file {d}")
        self.workdir = Path(tempfile.mkdtemp(prefix="hexdob-ardupilot-"))
        self.log_path = self.workdir / "arducopter.log"
        boot = self.workdir / "hexdob.parm"
        boot.write_text("".join(f"{k} {v!r}\n" for k, v in self._boot_params().items()), encoding="ascii")
        env = dict(os.environ)
        env["LD_PRELOAD"] = str(lo_bind)
        tried: set[int] = set()
        for _attempt in range(8):
            n = self._take_instance(tried)
            argv = [str(self.binary), "--model", "hexa", "--speedup", repr(self.speedup), "-I", str(n),
                    "--defaults", ",".join(str(p) for p in [*defaults, boot]), "-w"]
            if self._home_arg is not None:
                argv += ["--home", self._home_arg]
            self._log_file = self.log_path.open("wb")
            self._t_spawn = time.monotonic()
            self.proc = await spawn_owned(argv, cwd=self.workdir, env=env, log=self._log_file)
            outcome = await self._wait_log(f"SERIAL0 on TCP port {5760 + 10 * n}", 15.0)
            if outcome == "ok":
                break
            await self._discard_attempt()
            if outcome != "bind" or self._fixed_instance is not None:
                raise PeerStartError(f"ArduPilot did not open SERIAL0 on instance {n} ({outcome}); log "
                                     f"{self.log_path}:\n{log_tail(self.log_path)}")
            tried.add(n)  # someone took a port between the check and the bind: next instance
        else:
            raise PeerStartError(f"no ArduPilot instance could bind its ports (tried {sorted(tried)})")
        await self._connect()
        await self._verify_boot_params()
        if self.wait_ready_on_start:
            await self.wait_ready()
            self.start_wind()

    def _boot_params(self) -> dict[str, float]:
        p: dict[str, float] = {"SIM_WIND_T": 1.0, "SIM_WIND_TC": self.wind_tc_s, "SIM_WIND_SPD": 0.0,
                               "SIM_WIND_DIR": 0.0, "SIM_WIND_TURB": 0.0}
        p.update(self.params)
        return p

    def _take_instance(self, tried: set[int]) -> int:
        candidates = [self._fixed_instance] if self._fixed_instance is not None else list(range(3, 100))
        for n in candidates:
            if n in tried:
                continue
            lock = InstanceLock("ardupilot", n)
            if not lock.acquire():
                continue
            ports_free = (all(tcp_port_free(p) for p in (5760 + 10 * n, 5762 + 10 * n, 5763 + 10 * n))
                          and udp_port_free(5501 + 10 * n))
            if ports_free:
                self._lock, self.instance = lock, n
                return n
            lock.release()
        if self._fixed_instance is not None:
            raise PeerStartError(f"ArduPilot instance {self._fixed_instance} is busy (another launcher holds it "
                                 f"or one of TCP {5760 + 10 * self._fixed_instance}/{5762 + 10 * self._fixed_instance}/"
                                 f"{5763 + 10 * self._fixed_instance}, UDP {5501 + 10 * self._fixed_instance} is bound)")
        raise PeerStartError("no free ArduPilot instance in 3..99")

    async def _discard_attempt(self) -> None:
        await self._end_process(keep_workdir=True)  # the next attempt runs in the same directory
        self.proc = None
        self.instance = None

    async def _wait_log(self, line: str, timeout_s: float) -> str:
        """Poll the log for ``line``: 'ok', 'bind' (a port was taken), 'exit', 'timeout'."""
        deadline = time.monotonic() + timeout_s
        while True:
            text = log_tail(self.log_path, 20000)
            if line in text:
                return "ok"
            if "bind failed" in text:
                return "bind"
            if self.proc is not None and self.proc.returncode is not None:
                return f"exit {self.proc.returncode}"
            if time.monotonic() > deadline:
                return "timeout"
            await asyncio.sleep(0.02)  # polling a file that has no change notification

    async def _connect(self) -> None:
        host = "127.0.0.1"
        # 1) the first SERIAL0 client starts the simulation
        try:
            _, w0 = await asyncio.wait_for(asyncio.open_connection(host, self.serial0_port), 5.0)
        except (OSError, TimeoutError) as exc:
            raise PeerStartError(f"cannot connect to ArduPilot SERIAL0 {host}:{self.serial0_port}: {exc}\n"
                                 f"{log_tail(self.log_path)}") from None
        try:
            outcome = await self._wait_log(f"SERIAL2 on TCP port {self.serial2_port}", 15.0)
            if outcome != "ok":
                raise PeerStartError(f"ArduPilot did not open SERIAL2 ({outcome}):\n{log_tail(self.log_path)}")
            # 2) the launcher's own link on SERIAL2
            try:
                self.conn = await MavConn.tcp(host, self.serial2_port, src_system=LAUNCHER_SYSID,
                                              src_component=LAUNCHER_COMPID)
            except OSError as exc:
                raise PeerStartError(f"cannot connect to ArduPilot SERIAL2: {exc}\n{log_tail(self.log_path)}") from None
            self._remove_listener = self.conn.add_listener(self._on_message)
            try:
                await self.conn.wait_type("HEARTBEAT", 10.0, lambda m: m.get_srcSystem() == self.system_id)
            except TimeoutError:
                raise PeerStartError(f"no HEARTBEAT from ArduPilot on SERIAL2 in 10 s:\n{log_tail(self.log_path)}") from None
        finally:
            # 3) leave SERIAL0 to the app
            w0.close()
            with contextlib.suppress(OSError):
                await w0.wait_closed()
        self._request_streams()
        try:
            await self.conn.wait_type("ATTITUDE", 10.0)
        except TimeoutError:
            raise PeerStartError("ArduPilot sent no ATTITUDE after SET_MESSAGE_INTERVAL") from None

    def _request_streams(self) -> None:
        assert self.conn is not None
        us = 1e6 / self.telemetry_rate_hz
        for msg_id, interval_us in ((MSG_ATTITUDE, us), (MSG_SIM_STATE, us), (MSG_EKF_STATUS_REPORT, 250_000.0),
                                    (MSG_SYS_STATUS, 500_000.0), (MSG_GPS_RAW_INT, 500_000.0)):
            self.conn.mav.command_long_send(self.system_id, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            msg_id, interval_us, 0, 0, 0, 0, 0)

    async def stop(self) -> int | None:
        """Stop everything this launcher started (idempotent); return the exit code."""
        self._wind_active = False
        if self.conn is not None:
            self.conn.close()
        return await self._end_process()

    # ------------------------------------------------------------------ messages

    def _on_message(self, m: Any) -> None:
        kind = m.get_type()
        if m.get_srcSystem() != self.system_id:
            return
        if kind == "ATTITUDE":
            self.time_boot_s = m.time_boot_ms * 1e-3
            if self._wind_active:
                self._wind_tick()
        elif kind == "SIM_STATE":
            self._on_sim_state(m)
        elif kind == "EKF_STATUS_REPORT":
            self._last_ekf_flags = int(m.flags)
        elif kind == "SYS_STATUS":
            self._prearm_ok = bool(m.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK)
        elif kind == "GPS_RAW_INT":
            self._gps_fix = int(m.fix_type)
        elif kind == "GPS_GLOBAL_ORIGIN":
            self.origin_e7 = (int(m.latitude), int(m.longitude), m.altitude * 1e-3)
        elif kind == "HOME_POSITION":
            self.home = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
        elif kind == "PARAM_VALUE":
            self.param_values[m.param_id] = float(m.param_value)
            pend = self._wind_pending.get(m.param_id)
            if pend is not None and abs(pend[0] - m.param_value) <= 1e-4 * max(1.0, abs(pend[0])):
                # one way ≈ half the round trip, in simulated seconds
                self._wind_latency_s.append(0.5 * (time.monotonic() - pend[1]) * self.speedup)
                del self._wind_latency_s[:-20]
                del self._wind_pending[m.param_id]
        elif kind == "STATUSTEXT":
            self.statustexts.append((self.time_boot_s, str(m.text)))
            del self.statustexts[:-200]

    def _on_sim_state(self, m: Any) -> None:
        if self.origin_e7 is None:
            return
        lat = int(getattr(m, "lat_int", 0)) or int(m.lat)
        lon = int(getattr(m, "lon_int", 0)) or int(m.lon)
        lat0, lon0, alt0 = self.origin_e7
        dn, de = latlon_to_ne_m(lat, lon, lat0, lon0)
        s = TruthSample(self.time_boot_s, (dn, de, -(float(m.alt) - alt0)),
                        (float(m.vn), float(m.ve), float(m.vd)),
                        (float(m.q1), float(m.q2), float(m.q3), float(m.q4)))
        self._truth = s
        for r in self._recorders:
            r.samples.append(s)

    def truth_ned_m(self) -> TruthSample | None:
        """The latest simulator truth (None before the EKF origin is known)."""
        return self._truth

    def record_truth(self) -> TruthRecorder:
        """Start collecting truth samples (``with ap.record_truth() as rec: ...; rec.samples``)."""
        return TruthRecorder(self)

    # ------------------------------------------------------------------ readiness

    def ready_state(self) -> dict[str, Any]:
        """What the readiness check sees now (for messages and the CLI)."""
        return {"time_boot_s": round(self.time_boot_s, 3),
                "ekf_flags": None if self._last_ekf_flags is None else decode_ekf_flags(self._last_ekf_flags),
                "prearm_ok": self._prearm_ok, "gps_fix_type": self._gps_fix,
                "origin": self.origin_e7 is not None, "home": self.home is not None}

    def is_ready(self) -> bool:
        return (self._last_ekf_flags is not None and ekf_ready(self._last_ekf_flags) and self._prearm_ok
                and self._gps_fix >= 3 and self.origin_e7 is not None and self.home is not None)

    async def wait_ready(self) -> None:
        """Wait until the vehicle can arm and take off in GUIDED (see the module docstring)."""
        conn = self._need_conn()
        wall_deadline = self._t_spawn + self.ready_timeout_wall_s
        asked_origin = -1e9
        if not self.is_ready():
            say_waiting(f"ArduPilot SITL (instance {self.instance}) to be ready to fly in GUIDED: its "
                        f"EKF, a 3D GPS fix, origin and home, pre-arm checks (some 40 s of simulated "
                        f"time, {40.0 / self.speedup:.0f} s at speedup {self.speedup:g}; at most "
                        f"{self.ready_timeout_sim_s:g} s simulated, {self.ready_timeout_wall_s:g} s wall)")
        while not self.is_ready():
            if self.time_boot_s > self.ready_timeout_sim_s:
                raise PeerStartError(self._not_ready_text(f"{self.ready_timeout_sim_s:g} s of simulated time"))
            now = time.monotonic()
            if now > wall_deadline:
                raise PeerStartError(self._not_ready_text(
                    f"{self.ready_timeout_wall_s:g} s of wall time (speedup {self.speedup:g}; "
                    f"simulated {self.time_boot_s:.1f} s)"))
            if (self._last_ekf_flags is not None and ekf_ready(self._last_ekf_flags)
                    and (self.origin_e7 is None or self.home is None) and self.time_boot_s - asked_origin > 2.0):
                asked_origin = self.time_boot_s
                for mid in (MSG_GPS_GLOBAL_ORIGIN, MSG_HOME_POSITION):
                    conn.mav.command_long_send(self.system_id, 1, MAV_CMD_REQUEST_MESSAGE, 0, mid, 0, 0, 0, 0, 0, 0)
            try:
                await conn.wait(lambda m: True, min(2.0, max(0.05, wall_deadline - now)))
            except TimeoutError:
                if not self.running:
                    raise PeerStartError(f"ArduPilot exited ({self.proc.returncode if self.proc else None}) "
                                         f"before it was ready:\n{log_tail(self.log_path)}") from None
            except MavConnClosed:
                raise PeerStartError(f"ArduPilot closed its SERIAL2 link before it was ready:\n"
                                     f"{log_tail(self.log_path)}") from None
        self.ready_sim_s = self.time_boot_s
        self.ready_wall_s = time.monotonic() - self._t_spawn

    def _not_ready_text(self, bound: str) -> str:
        texts = "; ".join(t for _, t in self.statustexts[-8:])
        return (f"ArduPilot SITL (instance {self.instance}) was not ready to fly in GUIDED after {bound}: "
                f"{self.ready_state()}; last STATUSTEXTs: {texts or 'none'}; log {self.log_path}:\n"
                f"{log_tail(self.log_path, 1500)}")

    def _need_conn(self) -> MavConn:
        if self.conn is None or not self.conn.is_open:
            raise PeerStartError("the launcher's ArduPilot link is not open (not started, or stopped)")
        return self.conn

    # ------------------------------------------------------------------ parameters

    async def _verify_boot_params(self) -> None:
        for name, value in self._boot_params().items():
            try:
                got = await self.get_param(name, timeout_s=1.5, tries=2)
            except KeyError:
                raise PeerStartError(f"parameter {name}: ArduPilot has no such parameter (it ignored it in the "
                                     f"boot defaults file {self.workdir}/hexdob.parm)") from None
            if not _same(got, value):
                raise PeerStartError(f"parameter {name}: asked {value:g} at boot, ArduPilot has {got:g}")

    async def get_param(self, name: str, timeout_s: float = 3.0, tries: int = 3) -> float:
        """Read a parameter (PARAM_REQUEST_READ → PARAM_VALUE); ``KeyError`` if ArduPilot has none."""
        conn = self._need_conn()
        for _ in range(tries):
            conn.mav.param_request_read_send(self.system_id, 1, name.encode("ascii"), -1)
            try:
                m = await conn.wait_type("PARAM_VALUE", timeout_s, lambda m: m.param_id == name)
            except TimeoutError:
                continue
            return float(m.param_value)
        raise KeyError(f"ArduPilot has no parameter {name!r} (no PARAM_VALUE in {tries}×{timeout_s:g} s)")

    async def set_param(self, name: str, value: float, timeout_s: float = 3.0, tries: int = 3) -> float:
        """PARAM_SET and wait for the PARAM_VALUE echo; return the value ArduPilot holds.

        Raises ``KeyError`` when ArduPilot never echoes (no such parameter) and
        ``ValueError`` when it holds another value (out of its range, integer rounding).
        """
        conn = self._need_conn()
        v = float(value)
        for _ in range(tries):
            conn.mav.param_set_send(self.system_id, 1, name.encode("ascii"), v, MAV_PARAM_TYPE_REAL32)
            try:
                m = await conn.wait_type("PARAM_VALUE", timeout_s, lambda m: m.param_id == name)
            except TimeoutError:
                continue
            got = float(m.param_value)
            if not _same(got, v):
                raise ValueError(f"parameter {name}: set {v:g}, ArduPilot holds {got:g}")
            return got
        raise KeyError(f"ArduPilot has no parameter {name!r} (no PARAM_VALUE echo in {tries}×{timeout_s:g} s)")

    # ------------------------------------------------------------------ wind

    @staticmethod
    def _schedule_for(wind: str | Path | Wind) -> ArduPilotWindSchedule:
        if isinstance(wind, (str, Path)):
            w = load_wind(wind)
            return ArduPilotWindSchedule(w, name=w.name)
        return ArduPilotWindSchedule(wind)

    def set_wind(self, wind: str | Path | Wind) -> None:
        """Drive another wind from now on (schedule time restarts at 0)."""
        self.schedule = self._schedule_for(wind)
        self._wind_spec = wind
        if self._wind_active:
            self.start_wind()

    def start_wind(self, epoch_boot_s: float | None = None) -> None:
        """Start (or restart) the schedule: schedule time 0 = simulated ``epoch_boot_s`` (default now)."""
        self._need_conn()
        self.wind_epoch_boot_s = self.time_boot_s if epoch_boot_s is None else float(epoch_boot_s)
        self._wind_next_s = self.time_boot_s
        self._wind_sent = None  # a new schedule: send everything, direction in [0, 360) again
        self._wind_active = True
        self._wind_tick()

    def stop_wind(self) -> None:
        """Stop sending wind updates (ArduPilot keeps the last setting)."""
        self._wind_active = False

    @property
    def wind_lead_s(self) -> float:
        """How far ahead the schedule is evaluated (s): hold delay + smoothing lag + link latency.

        A value held for one step lags its centre by ``step/2``; ArduPilot's smoothing by
        ``SIM_WIND_TC/(2π)``; PARAM_SET reaches the simulation about half the measured
        PARAM_SET → PARAM_VALUE round trip later (median of the last 20, wall time ×
        speed-up).
        """
        lat = statistics.median(self._wind_latency_s) if self._wind_latency_s else 0.0
        return 0.5 * self.wind_step_s + self.wind_tc_s / (2.0 * math.pi) + lat

    def schedule_time_s(self, time_boot_s: float) -> float:
        """Schedule time (s) of a simulated time (``time_boot_s``, ArduPilot's ``time_boot_ms``/1000)."""
        epoch = self.wind_epoch_boot_s if self.wind_epoch_boot_s is not None else 0.0
        return time_boot_s - epoch

    def air_velocity_ned_m_s(self, time_boot_s: float) -> tuple[float, float, float]:
        """The mean air velocity the schedule asks for at simulated ``time_boot_s`` (NED, m/s)."""
        return self.schedule.air_velocity_ned_m_s(self.schedule_time_s(time_boot_s))

    def _wind_tick(self) -> None:
        t = self.time_boot_s
        if t < self._wind_next_s or self.conn is None or not self.conn.is_open:
            return
        k = math.floor((t - self._wind_next_s) / self.wind_step_s) + 1
        self._wind_next_s += k * self.wind_step_s
        ts = self.schedule_time_s(t) + self.wind_lead_s
        prev = self._wind_sent
        w = self.schedule.sim_wind(ts, None if prev is None else prev.from_dir_deg)
        ch_s, ch_d, ch_t = wind_changed(prev, w)
        if not (ch_s or ch_d or ch_t):
            return
        # keep what did not change, so the log says exactly what ArduPilot was told
        sent = SimWind(w.speed_m_s if ch_s or prev is None else prev.speed_m_s,
                       w.from_dir_deg if ch_d or prev is None else prev.from_dir_deg,
                       w.turb_m_s if ch_t or prev is None else prev.turb_m_s)
        mav = self.conn.mav
        for changed, name, value in ((ch_d, "SIM_WIND_DIR", sent.from_dir_deg), (ch_t, "SIM_WIND_TURB", sent.turb_m_s),
                                     (ch_s, "SIM_WIND_SPD", sent.speed_m_s)):
            if changed:
                mav.param_set_send(self.system_id, 1, name.encode("ascii"), value, MAV_PARAM_TYPE_REAL32)
                self._wind_pending[name] = (value, time.monotonic())
        self._wind_sent = sent
        self.wind_log.append((t, sent.speed_m_s, sent.from_dir_deg, sent.turb_m_s))
        self.wind_commands.append(WindCommand(t, ts, sent.speed_m_s, sent.from_dir_deg, sent.turb_m_s))


def _same(got: float, want: float) -> bool:
    """Equal as ArduPilot stores it (float32 rounding; an integer parameter must get an integer)."""
    return abs(got - want) <= 1e-5 * max(1.0, abs(want))
