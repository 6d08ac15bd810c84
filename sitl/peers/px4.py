"""PX4's own SITL with its SIH physics as a peer: started, watched and stopped here.

::

    async with Px4Sitl(instance=3) as px4:        # system id 4
        mav.add_any_connection(px4.mavsdk_url)     # udpin://127.0.0.1:14543 (offboard / API link)
        ...                                        # pymavlink GCS: px4.gcs_url (udpout:127.0.0.1:18573)

It does what ``../shared/peers/px4/start.sh`` does, in Python and as the owner of the
process: a fresh run directory in a temporary folder (a private copy of ``etc/`` with
the GCS link's remote port moved off 14550 to 14560+i, a private ``bin/`` with the
``px4-<command>`` links), fresh parameters, ``PX4_PARAM_<NAME>`` for ``params``, then
``bin/px4 -d -i INSTANCE etc`` from ``rootfs/`` with ``PX4_SIM_MODEL=sihsim_quadx``.
The child gets SIGKILL from the kernel if this process dies (``PR_SET_PDEATHSIG``) and
is stopped by its PID (SIGTERM, SIGKILL after ``stop_timeout_s``).

Loopback only: ArduPilot's ``lo_bind.so`` (beside the ArduPilot binary, when present)
is preloaded so PX4's UDP sockets bind 127.0.0.1 instead of 0.0.0.0 (it works: PX4 runs
normally); without it PX4 still sends only to localhost ("MAVLink only on localhost").

Ready = a HEARTBEAT from system ``instance + 1``, ``SYS_STATUS`` with the pre-arm check
bit healthy (PX4 arms at that moment, measured) and a ``HOME_POSITION``; the launcher
listens for them on the GCS link's remote port (14560+i) and then closes it again, so
a user can take either form of :attr:`Px4Sitl.gcs_url`. SIH has no wind: any wind
other than calm is refused.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

from sitl.peers.common import (
    SHARED_PEERS,
    InstanceLock,
    PeerNotFound,
    PeerStartError,
    env_or_default,
    log_tail,
    pid_alive,
    spawn_owned,
    stop_process,
    udp_port_free,
)
from sitl.peers.mavconn import MavConn, MavConnClosed
from sitl.wind import Wind, load_wind

PX4_ENV = "HEXDOB_PX4_SITL"
DEFAULT_PX4 = SHARED_PEERS / "px4"
MAV_SYS_STATUS_PREARM_CHECK = 1 << 28
LAUNCHER_SYSID = 246
LAUNCHER_COMPID = 25
#: Instances 0..19: 14540+i and 14560+i must not overlap across instances.
MAX_INSTANCE = 19


class WindNotSupported(ValueError):
    """PX4's SIH simulates no wind: only a calm wind can be asked for."""


def _px4_folder_ok(p: Path) -> bool:
    return (p / "bin" / "px4").is_file() and os.access(p / "bin" / "px4", os.X_OK) and (p / "etc").is_dir() \
        and (p / "commands.txt").is_file()


def find_px4() -> Path | None:
    """The PX4 SITL folder (holding ``bin/px4``, ``etc/``, ``commands.txt``), or None."""
    p, _ = env_or_default(PX4_ENV, DEFAULT_PX4)
    if p is None:
        return None
    if p.is_file() and p.name == "px4" and p.parent.name == "bin":  # the binary itself
        p = p.parent.parent
    return p.resolve() if _px4_folder_ok(p) else None


def require_px4() -> Path:
    """The PX4 folder, or :class:`PeerNotFound` naming where it was looked for."""
    p = find_px4()
    if p is not None:
        return p
    env = os.environ.get(PX4_ENV)
    if env:
        where = (f"${PX4_ENV}={env} is not a PX4 SITL folder (bin/px4, etc/, commands.txt); "
                 f"the default {DEFAULT_PX4} is not used while the variable is set")
    else:
        where = (f"${PX4_ENV} is not set and {DEFAULT_PX4} holds no PX4 SITL (bin/px4, etc/, commands.txt); "
                 f"set {PX4_ENV} to that folder")
    raise PeerNotFound(f"no PX4 SITL: {where}")


def px4_ports(i: int) -> dict[str, int]:
    """UDP ports of instance ``i``: the ones PX4 binds and the ones it sends to."""
    return {"gcs_in": 18570 + i, "api_in": 14580 + i, "onboard_in": 14280 + i, "gimbal_in": 13030 + i,
            "truth_in": 19450 + i, "api_out": 14540 + i, "gcs_out": 14560 + i, "onboard_out": 14030 + i,
            "gimbal_out": 13280 + i, "truth_out": 19410 + i}


def _is_calm(wind: str | Path | Wind) -> bool:
    w = load_wind(wind) if isinstance(wind, (str, Path)) else wind
    for t in (0.0, 1.0, 7.3, 60.0):
        s = w.update(t, (0.0, 0.0, -5.0))
        if any(abs(v) > 1e-9 for v in (*s.velocity_ned_m_s, *s.accel_ned_m_s2)):
            return False
    return True


class Px4Sitl:
    """PX4 SITL (SIH quadrotor) in a subprocess, as an async context manager.

    Parameters
    ----------
    instance
        PX4 instance ``i`` (ports move by ``i``, system id ``i + 1``); default: the first
        free one from 1 (instance 0's ports are the defaults other tools use).
    params
        parameters at boot (``PX4_PARAM_<NAME>``), read back before ready.
    ulog
        keep PX4's ULog on (``.ulg`` files in :attr:`ulog_paths` after stop; the run
        directory is then kept). Off by default (``SDLOG_BACKEND = 0``: no logger).
    wind
        only ``"calm"`` (SIH has no wind): anything else raises :class:`WindNotSupported`.
    speed_factor
        ``PX4_SIM_SPEED_FACTOR`` (SIH runs at 1.0 by default; PX4 scales its link-loss
        timeouts with it).
    home
        ``(lat_deg, lon_deg, alt_m)`` (``PX4_HOME_LAT/LON/ALT``); default PX4's own.
    folder
        the PX4 SITL folder (default :func:`require_px4`).
    ready_timeout_s, stop_timeout_s
        bounds (wall s).
    keep_files
        keep the run directory after stop.
    """

    def __init__(self, *, instance: int | None = None, params: Mapping[str, float] | None = None,
                 ulog: bool = False, wind: str | Path | Wind = "calm", speed_factor: float = 1.0,
                 home: tuple[float, float, float] | None = None, folder: str | Path | None = None,
                 ready_timeout_s: float = 60.0, stop_timeout_s: float = 10.0, keep_files: bool = False) -> None:
        if instance is not None and not (0 <= instance <= MAX_INSTANCE):
            raise ValueError(f"PX4 instance must be in [0, {MAX_INSTANCE}], got {instance}")
        if not _is_calm(wind):
            name = wind if isinstance(wind, (str, Path)) else getattr(wind, "name", "wind")
            raise WindNotSupported(f"wind {str(name)!r}: PX4's SIH simulator has no wind model, so only 'calm' "
                                   "can be flown against PX4; use ArduPilotSitl (or the bundled SITL) for wind")
        if not (0.1 <= speed_factor <= 20.0):
            raise ValueError(f"speed_factor must be in [0.1, 20], got {speed_factor}")
        for k in params or {}:
            if not k or not all(c.isupper() or c.isdigit() or c == "_" for c in k):
                raise ValueError(f"parameter name {k!r}: PX4 names are A-Z, 0-9 and _")
        self._fixed_instance = instance
        self.params = {k: float(v) for k, v in (params or {}).items()}
        self.ulog = ulog
        self.speed_factor = float(speed_factor)
        self.home_arg = home
        self._folder_arg = None if folder is None else Path(folder)
        self.ready_timeout_s = ready_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.keep_files = keep_files or ulog

        self.folder: Path | None = None
        self.instance: int | None = None
        self.workdir: Path | None = None
        self.log_path: Path | None = None
        self.proc: asyncio.subprocess.Process | None = None
        self.returncode: int | None = None
        self.lo_bind: Path | None = None
        self.ready_wall_s: float | None = None
        self.home: tuple[float, float, float] | None = None
        self.statustexts: list[str] = []
        self._lock: InstanceLock | None = None
        self._log_file: IO[bytes] | None = None
        self._t_spawn = 0.0

    # ------------------------------------------------------------------ URLs

    def _i(self) -> int:
        if self.instance is None:
            raise RuntimeError("no instance yet: start the launcher first")
        return self.instance

    @property
    def system_id(self) -> int:
        """PX4's MAVLink system id: instance + 1."""
        return self._i() + 1

    @property
    def mavsdk_url(self) -> str:
        """Offboard / API link for MAVSDK (``udpin://127.0.0.1:14540+i``)."""
        return f"udpin://127.0.0.1:{14540 + self._i()}"

    @property
    def client_url(self) -> str:
        """The same API link in pymavlink form (``udpin:127.0.0.1:14540+i``)."""
        return f"udpin:127.0.0.1:{14540 + self._i()}"

    @property
    def gcs_url(self) -> str:
        """pymavlink GCS link that talks first (``udpout:127.0.0.1:18570+i``)."""
        return f"udpout:127.0.0.1:{18570 + self._i()}"

    @property
    def gcs_listen_url(self) -> str:
        """The GCS link's remote port, where PX4 sends until a client talks (``udpin:127.0.0.1:14560+i``)."""
        return f"udpin:127.0.0.1:{14560 + self._i()}"

    @property
    def truth_url(self) -> str:
        """SIH ground truth, HIL_STATE_QUATERNION at 25 Hz (``udpin:127.0.0.1:19410+i``)."""
        return f"udpin:127.0.0.1:{19410 + self._i()}"

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.returncode is None and pid_alive(self.proc.pid)

    @property
    def ulog_paths(self) -> list[Path]:
        """The ``.ulg`` files PX4 wrote (``rootfs/log/<date>/*.ulg``; with ``ulog=True``)."""
        if self.workdir is None:
            return []
        return sorted((self.workdir / "rootfs" / "log").glob("*/*.ulg"))

    def ready_line(self) -> dict[str, Any]:
        return {"peer": "px4", "system_id": self.system_id, "instance": self.instance,
                "mavsdk_url": self.mavsdk_url, "client_url": self.client_url, "gcs_url": self.gcs_url,
                "gcs_listen_url": self.gcs_listen_url, "truth_url": self.truth_url, "pid": self.pid,
                "log_path": str(self.log_path), "ulog": self.ulog, "ready_wall_s": self.ready_wall_s}

    # ------------------------------------------------------------------ lifecycle

    async def __aenter__(self) -> Px4Sitl:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        try:
            await self._start()
        except BaseException:
            await self.stop()
            raise

    def _take_instance(self) -> int:
        candidates = [self._fixed_instance] if self._fixed_instance is not None else list(range(1, MAX_INSTANCE + 1))
        for i in candidates:
            lock = InstanceLock("px4", i)
            if not lock.acquire():
                continue
            if all(udp_port_free(p) for p in px4_ports(i).values()):
                self._lock, self.instance = lock, i
                return i
            lock.release()
        if self._fixed_instance is not None:
            raise PeerStartError(f"PX4 instance {self._fixed_instance} is busy (another launcher holds it, or one "
                                 f"of its UDP ports {sorted(px4_ports(self._fixed_instance).values())} is bound)")
        raise PeerStartError(f"no free PX4 instance in 1..{MAX_INSTANCE}")

    def _make_rundir(self, folder: Path, i: int) -> Path:
        run = Path(tempfile.mkdtemp(prefix=f"hexdob-px4-{i}-"))
        shutil.copytree(folder / "etc", run / "etc", symlinks=True)
        for p in (run / "etc").rglob("*"):
            with contextlib.suppress(OSError):
                p.chmod(p.stat().st_mode | 0o200)  # the source may be read-only
        rc = run / "etc" / "init.d-posix" / "px4-rc.mavlink"
        gcs_remote = 14560 + i
        old = "mavlink start -x -u $udp_gcs_port_local -r 4000000 -f\n"
        text = rc.read_text(encoding="utf-8")
        if old not in text:
            raise PeerStartError(f"cannot move PX4's GCS remote port off 14550: no line {old.strip()!r} in {rc}")
        rc.write_text(text.replace(old, f"mavlink start -x -u $udp_gcs_port_local -r 4000000 -f -o {gcs_remote}\n"),
                      encoding="utf-8")
        (run / "rootfs").mkdir()
        b = run / "bin"
        b.mkdir()
        (b / "px4").symlink_to(folder / "bin" / "px4")
        alias = folder / "bin" / "px4-alias.sh"
        if alias.is_file():
            shutil.copy(alias, b / "px4-alias.sh")
        for c in (folder / "commands.txt").read_text(encoding="utf-8").split():
            (b / f"px4-{c}").symlink_to("px4")
        return run

    async def _start(self) -> None:
        folder = self._folder_arg.resolve() if self._folder_arg is not None else require_px4()
        if not _px4_folder_ok(folder):
            raise PeerNotFound(f"{folder} is not a PX4 SITL folder (bin/px4, etc/, commands.txt)")
        self.folder = folder
        i = self._take_instance()
        self.workdir = self._make_rundir(folder, i)
        self.log_path = self.workdir / "px4.log"
        env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_PARAM_")}
        env.update({"PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim",
                    "PATH": f"{self.workdir / 'bin'}{os.pathsep}{env.get('PATH', '')}"})
        if not self.ulog:
            env["PX4_PARAM_SDLOG_BACKEND"] = "0"  # no logger at all (SDLOG_MODE -1 still logs when armed)
            env["PX4_PARAM_SDLOG_MODE"] = "-1"
        if self.speed_factor != 1.0:
            env["PX4_SIM_SPEED_FACTOR"] = repr(self.speed_factor)
        if self.home_arg is not None:
            env["PX4_HOME_LAT"], env["PX4_HOME_LON"], env["PX4_HOME_ALT"] = (repr(float(x)) for x in self.home_arg)
        for k, v in self.params.items():
            env[f"PX4_PARAM_{k}"] = str(int(v)) if float(v).is_integer() else repr(v)
        lo = self._find_lo_bind()
        if lo is not None:
            env["LD_PRELOAD"] = str(lo)
        self.lo_bind = lo
        # listen where PX4's GCS link sends before any client talks to it
        conn = await MavConn.udp_listen("127.0.0.1", 14560 + i, src_system=LAUNCHER_SYSID, src_component=LAUNCHER_COMPID)
        # parameters are read back on the onboard link (14280+i → 14030+i), which nobody else
        # uses: talking on the GCS link would tie it to the launcher's address
        pconn = await MavConn.udp_listen("127.0.0.1", 14030 + i, src_system=LAUNCHER_SYSID,
                                         src_component=LAUNCHER_COMPID)
        try:
            self._log_file = self.log_path.open("wb")
            self._t_spawn = time.monotonic()
            self.proc = await spawn_owned([str(self.workdir / "bin" / "px4"), "-d", "-i", str(i),
                                           str(self.workdir / "etc")], cwd=self.workdir / "rootfs", env=env,
                                          log=self._log_file)
            await self._wait_ready(conn)
            await self._verify_params(pconn)
        finally:
            conn.close()
            pconn.close()
        self.ready_wall_s = time.monotonic() - self._t_spawn

    @staticmethod
    def _find_lo_bind() -> Path | None:
        from sitl.peers.ardupilot import DEFAULT_ARDUPILOT, find_ardupilot

        for d in (find_ardupilot(), DEFAULT_ARDUPILOT):
            if d is not None and (d.parent / "lo_bind.so").is_file():
                return (d.parent / "lo_bind.so").resolve()
        return None

    async def _wait_ready(self, conn: MavConn) -> None:
        sysid = self._i() + 1
        deadline = self._t_spawn + self.ready_timeout_s
        seen = {"hb": False, "prearm": False}

        def on_msg(m: Any) -> None:  # a listener sees every message (a wait could miss some)
            if m.get_srcSystem() != sysid or m.get_srcComponent() != 1:
                return
            kind = m.get_type()
            if kind == "HEARTBEAT":
                seen["hb"] = True
            elif kind == "SYS_STATUS":
                seen["prearm"] = bool(m.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK)
            elif kind == "HOME_POSITION":
                self.home = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
            elif kind == "STATUSTEXT":
                self.statustexts.append(str(m.text))

        remove = conn.add_listener(on_msg)
        try:
            while not (seen["hb"] and seen["prearm"] and self.home is not None):
                now = time.monotonic()
                if now > deadline:
                    raise PeerStartError(
                        f"PX4 SITL (instance {self.instance}) not ready in {self.ready_timeout_s:g} s: "
                        f"heartbeat={seen['hb']}, prearm={seen['prearm']}, home={self.home is not None}; "
                        f"STATUSTEXTs: {'; '.join(self.statustexts[-6:])}; log {self.log_path}:\n"
                        f"{log_tail(self.log_path, 1500)}")
                try:
                    await conn.wait(lambda m: True, min(1.0, deadline - now + 0.01))
                except TimeoutError:
                    if not self.running:
                        raise PeerStartError(f"PX4 exited ({self.proc.returncode if self.proc else None}) before "
                                             f"it was ready:\n{log_tail(self.log_path)}") from None
                except MavConnClosed:
                    raise PeerStartError("the launcher's PX4 listener closed") from None
        finally:
            remove()

    async def _verify_params(self, conn: MavConn) -> None:
        """Read every boot parameter back on the onboard link (PX4 answers on the link that asked)."""
        if not self.params:
            return
        sysid = self._i() + 1
        try:  # the listener learns PX4's address from PX4's own packets
            await conn.wait(lambda m: m.get_srcSystem() == sysid, 10.0)
        except TimeoutError:
            raise PeerStartError("PX4 sent nothing on its onboard link (14280+i → 14030+i) in 10 s") from None
        for name, want in self.params.items():
            got = None
            for _ in range(3):
                conn.mav.param_request_read_send(sysid, 1, name.encode("ascii"), -1)
                try:
                    m = await conn.wait_type("PARAM_VALUE", 3.0, _param_is(name))
                except TimeoutError:
                    continue
                got = _px4_param_value(m)
                break
            if got is None:
                raise PeerStartError(f"PX4 parameter {name}: no PARAM_VALUE (unknown parameter?)")
            if not math.isclose(got, want, rel_tol=1e-5, abs_tol=1e-6):
                raise PeerStartError(f"PX4 parameter {name}: asked {want:g} at boot, PX4 has {got:g}")

    async def stop(self) -> int | None:
        """Stop PX4 (SIGTERM, then SIGKILL), release the instance, clean up (idempotent)."""
        self.returncode = await stop_process(self.proc, self.stop_timeout_s)
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        if self.workdir is not None and not self.keep_files:
            shutil.rmtree(self.workdir, ignore_errors=True)
        return self.returncode


def _param_is(name: str) -> Callable[[Any], bool]:
    return lambda m: bool(m.param_id == name)


def _px4_param_value(m: Any) -> float:
    """PARAM_VALUE's value: PX4 sends integers bytewise in the float (MAV_PARAM_TYPE_INT32 = 6)."""
    import struct

    if int(m.param_type) in (1, 2, 3, 4, 5, 6):  # UINT8..INT32: the float's bytes are the integer
        raw = struct.pack("<f", m.param_value)
        fmt = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}[int(m.param_type)]
        size = struct.calcsize(fmt)
        return float(struct.unpack(fmt, raw[:size])[0])
    return float(m.param_value)
