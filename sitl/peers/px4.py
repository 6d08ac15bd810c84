"""PX4's own SITL with its SIH physics as a peer: started, watched and stopped here.

::

    async with Px4Sitl(instance=3) as px4:        # system id 4
        mav.add_any_connection(px4.mavsdk_url)     # udpin://127.0.0.1:14543 (offboard / API link)
        ...                                        # pymavlink GCS: px4.gcs_url (udpout:127.0.0.1:18573)

It does what the build's ``start.sh`` does, in Python and as the owner of the process: a
fresh run directory in a temporary folder (a private copy of ``etc/`` with the GCS link's
remote port moved off 14550 to 14560+i, a private ``bin/`` with the ``px4-<command>``
links), fresh parameters, ``PX4_PARAM_<NAME>`` for ``params``, ``PX4_NET_INTERFACE``
unset (it would bind the links to an interface and broadcast), then ``bin/px4 -d -i
INSTANCE etc`` from ``rootfs/`` with ``PX4_SIM_MODEL=sihsim_quadx``.

Builds: ``../shared/peers/px4-1.18`` (v1.18-dev, SIH with wind) is preferred when present,
else ``../shared/peers/px4`` (v1.17-dev, SIH without wind); ``$HEXDOB_PX4_SITL`` (a folder
or its ``bin/px4``) overrides both. Whether a build has SIH wind is read from its binary
(:func:`px4_has_wind`: the parameter name ``SIH_WIND_N`` among its strings).
The child gets SIGKILL from the kernel if this process dies (``PR_SET_PDEATHSIG``) and
is stopped by its PID (SIGTERM, SIGKILL after ``stop_timeout_s``).

Loopback only: ArduPilot's ``lo_bind.so`` (beside the ArduPilot binary, when present)
is preloaded so PX4's UDP sockets bind 127.0.0.1 instead of 0.0.0.0 (it works: PX4 runs
normally); without it PX4 still sends only to localhost ("MAVLink only on localhost").

Ready = a HEARTBEAT from system ``instance + 1``, ``SYS_STATUS`` with the pre-arm check
bit healthy (PX4 arms at that moment, measured) and a ``HOME_POSITION``; the launcher
listens for them on the GCS link's remote port (14560+i) and then closes it again, so
a user can take either form of :attr:`Px4Sitl.gcs_url`.

Wind: a build with SIH wind takes one *steady*, uniform, horizontal wind, as the boot
parameters ``SIH_WIND_N`` / ``SIH_WIND_E`` (m/s, meteorological: the direction the wind
blows FROM; ``SIH_WIND_N = 5`` pushes the vehicle south). The project's winds are air
velocities (NED, where the air moves TO), so ``SIH_WIND_N = -v_north`` and
``SIH_WIND_E = -v_east`` (:func:`sih_wind_params`; ``steady-5``, air moving south at
5 m/s, is ``SIH_WIND_N = 5``). :meth:`Px4Sitl.set_wind` changes it in flight. Gusts,
sines, turbulence, vertical wind and forces are refused with :class:`WindNotSupported`,
and so is any wind but calm on a build without SIH wind.
"""

from __future__ import annotations

import contextlib
import functools
import math
import mmap
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from sitl.peers.ardupilot import DEFAULT_ARDUPILOT, find_ardupilot
from sitl.peers.common import (
    SHARED_PEERS,
    InstanceLock,
    PeerNotFound,
    PeerProcess,
    PeerStartError,
    log_tail,
    say_waiting,
    spawn_owned,
    udp_port_free,
)
from sitl.peers.mavconn import MavConn, MavConnClosed
from sitl.wind import (
    CompositeWind,
    ConstantWind,
    DrydenWind,
    OneMinusCosineGust,
    SinesWind,
    TetherPull,
    Wind,
    load_wind,
)

PX4_ENV = "HEXDOB_PX4_SITL"
#: v1.18-dev: SIH with wind (``SIH_WIND_N/E``); preferred when present.
DEFAULT_PX4_118 = SHARED_PEERS / "px4-1.18"
#: v1.17-dev: SIH without wind.
DEFAULT_PX4_117 = SHARED_PEERS / "px4"
#: Where PX4 is looked for when ``$HEXDOB_PX4_SITL`` is not set, in order.
DEFAULT_PX4S = (DEFAULT_PX4_118, DEFAULT_PX4_117)
#: The preferred default (the first of :data:`DEFAULT_PX4S`).
DEFAULT_PX4 = DEFAULT_PX4_118
MAV_SYS_STATUS_PREARM_CHECK = 1 << 28
MAV_PARAM_TYPE_REAL32 = 9
LAUNCHER_SYSID = 246
LAUNCHER_COMPID = 25
#: Instances 0..19: 14540+i and 14560+i must not overlap across instances.
MAX_INSTANCE = 19
#: SIH's wind parameters (m/s, the direction the wind blows FROM).
SIH_WIND_PARAMS = ("SIH_WIND_N", "SIH_WIND_E")
#: Below this an air velocity component counts as zero (m/s, m/s²).
_ZERO_TOL = 1e-9

_WIND_ELSEWHERE = ("for gusts, sines, turbulence or forces use ArduPilotSitl (SIM_WIND_*) or the bundled SITL")


class WindNotSupported(ValueError):
    """A wind PX4's SIH cannot fly: anything but calm on a build without SIH wind, and
    anything but one steady horizontal air velocity on a build with it."""


def _px4_folder_ok(p: Path) -> bool:
    return (p / "bin" / "px4").is_file() and os.access(p / "bin" / "px4", os.X_OK) and (p / "etc").is_dir() \
        and (p / "commands.txt").is_file()


def _folder_of(p: Path) -> Path:
    if p.is_file() and p.name == "px4" and p.parent.name == "bin":  # the binary itself
        return p.parent.parent
    return p


def find_px4() -> Path | None:
    """The PX4 SITL folder (holding ``bin/px4``, ``etc/``, ``commands.txt``), or None.

    ``$HEXDOB_PX4_SITL`` (a folder or its ``bin/px4``) when set, else the first of
    :data:`DEFAULT_PX4S` that holds one (the 1.18 build with wind before the 1.17 one).
    """
    env = os.environ.get(PX4_ENV)
    candidates = [_folder_of(Path(env).expanduser())] if env else list(DEFAULT_PX4S)
    for p in candidates:
        if _px4_folder_ok(p):
            return p.resolve()
    return None


#: ``Px4Sitl(build=...)``: each build's own variable (a folder or its ``bin/px4``), then its default.
PX4_BUILDS = {"1.17": ("HEXDOB_PX4_117_SITL", DEFAULT_PX4_117), "1.18": ("HEXDOB_PX4_118_SITL", DEFAULT_PX4_118)}


def require_px4_build(build: str) -> Path:
    """The folder of PX4 build ``"1.17"`` or ``"1.18"``: ``$HEXDOB_PX4_117_SITL`` /
    ``$HEXDOB_PX4_118_SITL`` when set, else its default under ``../shared/peers``;
    :class:`PeerNotFound` naming where it looked (``ValueError`` for another build name)."""
    if build not in PX4_BUILDS:
        raise ValueError(f"PX4 build must be one of {', '.join(PX4_BUILDS)}, got {build!r}")
    var, default = PX4_BUILDS[build]
    env = os.environ.get(var)
    p = _folder_of(Path(env).expanduser()) if env else default
    if _px4_folder_ok(p):
        return p.resolve()
    where = f"${var}={env}" if env else f"{default} (${var} not set)"
    raise PeerNotFound(f"no PX4 SITL build {build}: {where} is not a PX4 SITL folder (bin/px4, etc/, commands.txt)")


def _defaults_text() -> str:
    return " or ".join(str(d) for d in DEFAULT_PX4S)


def require_px4() -> Path:
    """The PX4 folder, or :class:`PeerNotFound` naming where it was looked for."""
    p = find_px4()
    if p is not None:
        return p
    env = os.environ.get(PX4_ENV)
    if env:
        where = (f"${PX4_ENV}={env} is not a PX4 SITL folder (bin/px4, etc/, commands.txt); "
                 f"the defaults {_defaults_text()} are not used while the variable is set")
    else:
        where = (f"${PX4_ENV} is not set and neither {_defaults_text()} holds a PX4 SITL (bin/px4, etc/, "
                 f"commands.txt); set {PX4_ENV} to that folder")
    raise PeerNotFound(f"no PX4 SITL: {where}")


@functools.lru_cache(maxsize=16)
def _binary_has(path: str, _mtime_ns: int, _size: int, needle: bytes) -> bool:
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
        return m.find(needle) >= 0


def px4_has_wind(folder: str | Path) -> bool:
    """Whether the PX4 build in ``folder`` (or its ``bin/px4``) has SIH wind.

    Read from the binary itself: PX4 keeps every parameter name as a NUL-terminated string,
    and ``SIH_WIND_N`` is there exactly when SIH has wind (v1.18-dev, "SIH Simulator: Add
    wind" #26467). The ROMFS (``etc/``) does not name it. A few ms (mmap), cached by the
    binary's size and mtime. False when there is no binary.
    """
    b = _folder_of(Path(folder)) / "bin" / "px4"
    try:
        st = b.stat()
        return _binary_has(str(b.resolve()), st.st_mtime_ns, st.st_size, b"\0SIH_WIND_N\0")
    except (OSError, ValueError):  # missing, unreadable, or empty (mmap of 0 bytes)
        return False


def find_px4_with_wind() -> Path | None:
    """A PX4 SITL folder whose SIH has wind, or None.

    ``$HEXDOB_PX4_SITL`` when it names one with wind, else the first default with wind.
    """
    env = os.environ.get(PX4_ENV)
    candidates = ([_folder_of(Path(env).expanduser())] if env else []) + list(DEFAULT_PX4S)
    for p in candidates:
        if _px4_folder_ok(p) and px4_has_wind(p):
            return p.resolve()
    return None


def require_px4_with_wind() -> Path:
    """:func:`find_px4_with_wind`, or :class:`PeerNotFound` naming the places looked at."""
    p = find_px4_with_wind()
    if p is not None:
        return p
    env = os.environ.get(PX4_ENV)
    looked = ([f"${PX4_ENV}={env}"] if env else []) + [str(d) for d in DEFAULT_PX4S]
    raise PeerNotFound(f"no PX4 SITL with SIH wind (SIH_WIND_N in bin/px4; PX4 v1.18): looked at "
                       f"{', '.join(looked)}")


def px4_ports(i: int) -> dict[str, int]:
    """UDP ports of instance ``i``: the ones PX4 binds and the ones it sends to."""
    return {"gcs_in": 18570 + i, "api_in": 14580 + i, "onboard_in": 14280 + i, "gimbal_in": 13030 + i,
            "truth_in": 19450 + i, "api_out": 14540 + i, "gcs_out": 14560 + i, "onboard_out": 14030 + i,
            "gimbal_out": 13280 + i, "truth_out": 19410 + i}


def _as_wind(wind: str | Path | Wind) -> Wind:
    return load_wind(wind) if isinstance(wind, (str, Path)) else wind


def _wind_name(wind: str | Path | Wind) -> str:
    return str(wind) if isinstance(wind, (str, Path)) else str(getattr(wind, "name", "wind"))


def _is_calm(wind: str | Path | Wind) -> bool:
    w = _as_wind(wind)
    for t in (0.0, 1.0, 7.3, 60.0):
        s = w.update(t, (0.0, 0.0, -5.0))
        if any(abs(v) > 1e-9 for v in (*s.velocity_ned_m_s, *s.accel_ned_m_s2)):
            return False
    return True


def _refuse_unsteady(wind_name: str, where: str, reason: str) -> WindNotSupported:
    return WindNotSupported(
        f"wind {wind_name!r}: component {where} cannot be flown against PX4's SIH: {reason}. SIH's wind is "
        "SIH_WIND_N/E only, one steady, uniform, horizontal air velocity; supported on PX4: calm, steady-5, "
        f"or any wind file of constant horizontal velocity components only; {_WIND_ELSEWHERE}")


def _steady_velocity(w: Wind, wind_name: str, label: str) -> tuple[float, float]:
    """The constant horizontal air velocity (north, east) of ``w``, or :class:`WindNotSupported`."""
    if isinstance(w, CompositeWind):
        n = e = 0.0
        for i, p in enumerate(w.parts):
            pn, pe = _steady_velocity(p, wind_name, f"{label}[{i}]")
            n, e = n + pn, e + pe
        return n, e
    where = f"{wind_name}{label}"
    if isinstance(w, ConstantWind):
        return _constant_velocity(w, wind_name, where)
    if isinstance(w, SinesWind):
        return _sines_velocity(w, wind_name, where)
    if isinstance(w, OneMinusCosineGust):
        if abs(w.amplitude_m_s) > _ZERO_TOL:
            raise _refuse_unsteady(wind_name, f"{where} (gust-1cos)",
                                   f"it is a gust ({w.amplitude_m_s:g} m/s on its mean)")
        if abs(w.mean[2]) > _ZERO_TOL:
            raise _refuse_unsteady(wind_name, f"{where} (gust-1cos)", "its mean has a vertical part")
        return w.mean[0], w.mean[1]
    if isinstance(w, DrydenWind):
        raise _refuse_unsteady(wind_name, f"{where} (dryden)", "it is turbulence (SIH has none)")
    if isinstance(w, TetherPull):
        raise _refuse_unsteady(wind_name, f"{where} (tether)",
                               "a tether pull is an equivalent acceleration (a force), not an air velocity")
    raise _refuse_unsteady(wind_name, f"{where} ({type(w).__name__})",
                           "this wind model is not one the PX4 launcher knows to be steady")


def _constant_velocity(w: ConstantWind, wind_name: str, where: str) -> tuple[float, float]:
    s = w.update(0.0, (0.0, 0.0, 0.0))
    if any(abs(a) > _ZERO_TOL for a in s.accel_ned_m_s2):
        raise _refuse_unsteady(wind_name, f"{where} (constant)",
                               f"it has an equivalent acceleration {list(s.accel_ned_m_s2)} m/s² "
                               "(a force, not an air velocity)")
    if abs(s.velocity_ned_m_s[2]) > _ZERO_TOL:
        raise _refuse_unsteady(wind_name, f"{where} (constant)",
                               f"it has a vertical air velocity ({s.velocity_ned_m_s[2]:g} m/s down)")
    return s.velocity_ned_m_s[0], s.velocity_ned_m_s[1]


def _sines_velocity(w: SinesWind, wind_name: str, where: str) -> tuple[float, float]:
    # _terms: (axis index, amplitude, omega, phase), the model's own parsed terms
    varying = any(abs(amp) > _ZERO_TOL and om != 0.0 for _, amp, om, _ in w._terms)
    if varying:
        raise _refuse_unsteady(wind_name, f'{where} (sines, quantity = "{w.quantity}")',
                               "it varies in time (sinusoids)")
    v = w.value(0.0)
    if w.quantity != "velocity" and any(abs(x) > _ZERO_TOL for x in v):
        raise _refuse_unsteady(wind_name, f'{where} (sines, quantity = "{w.quantity}")',
                               "it is an equivalent acceleration (a force), not an air velocity")
    if w.quantity != "velocity":
        return 0.0, 0.0
    if abs(v[2]) > _ZERO_TOL:
        raise _refuse_unsteady(wind_name, f"{where} (sines)", f"it has a vertical air velocity ({v[2]:g} m/s)")
    return v[0], v[1]


def sih_wind_params(wind: str | Path | Wind) -> dict[str, float]:
    """``{"SIH_WIND_N": …, "SIH_WIND_E": …}`` (m/s) for a steady wind (a name, path or model).

    The project's air velocity is where the air moves TO (NED); SIH's parameters are where
    the wind blows FROM (``SIH_WIND_N = 5``: from the north, pushing the vehicle south), so
    ``SIH_WIND_N = -v_north``, ``SIH_WIND_E = -v_east``. ``steady-5`` (air velocity
    ``[-5, 0, 0]``) is ``SIH_WIND_N = 5, SIH_WIND_E = 0``; calm is both 0.

    Raises :class:`WindNotSupported` (naming the component and what PX4 can fly) for a wind
    that varies in time (gusts, sines, Dryden turbulence), has a vertical part or is a force
    (an equivalent acceleration, a tether); :class:`~hexdob_gcs.schema.ConfigError` for an
    unknown name or a bad file.
    """
    w = _as_wind(wind)
    if _is_calm(w):
        return {"SIH_WIND_N": 0.0, "SIH_WIND_E": 0.0}
    n, e = _steady_velocity(w, _wind_name(wind), "")
    return {"SIH_WIND_N": 0.0 - n, "SIH_WIND_E": 0.0 - e}  # 0.0 - x: never -0.0


def _no_wind_in_build(wind_name: str, folder: Path | None) -> WindNotSupported:
    build = f"the build at {folder}" if folder is not None else "this build"
    return WindNotSupported(
        f"wind {wind_name!r}: PX4's SIH simulator has no wind model in {build} (no SIH_WIND_N/E parameters), "
        f"so only 'calm' can be flown against it; a steady horizontal wind (e.g. steady-5) needs the PX4 "
        f"v1.18 build ({DEFAULT_PX4_118}, or ${PX4_ENV} naming it); {_WIND_ELSEWHERE}")


def patch_gcs_line(text: str, gcs_remote_port: int) -> str:
    """``px4-rc.mavlink`` with ``-o PORT`` added after ``-f`` on the GCS link's line.

    The line is ``mavlink start -x -u $udp_gcs_port_local -r 4000000 -f`` (v1.17) or the
    same with `` $mavlink_network_interface_arg`` at the end (v1.18); it must be there once.
    """
    pat = re.compile(r"^(mavlink start -x -u \$udp_gcs_port_local -r 4000000 -f)"
                     r"( \$mavlink_network_interface_arg)?[ \t]*$", re.MULTILINE)
    new, n = pat.subn(lambda m: f"{m.group(1)} -o {gcs_remote_port}{m.group(2) or ''}", text)
    if n != 1:
        raise PeerStartError(f"cannot move PX4's GCS remote port off 14550: {n} lines "
                             "'mavlink start -x -u $udp_gcs_port_local -r 4000000 -f [$mavlink_network_interface_arg]' "
                             "in px4-rc.mavlink (expected 1)")
    return new


class Px4Sitl(PeerProcess):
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
        directory is then kept). Off by default (``SDLOG_BACKEND = 0``: no logger; the
        v1.17 ROMFS also gets ``SDLOG_MODE = -1``, as before).
    wind
        a name in ``configs/wind/``, a TOML path or a model. On a build with SIH wind
        (:attr:`has_wind`, PX4 v1.18) a steady horizontal wind, given at boot as
        ``SIH_WIND_N/E`` (:func:`sih_wind_params`, read back before ready); on a build
        without, only calm. Anything else raises :class:`WindNotSupported` here (when the
        build is known: ``folder``, or the one :func:`find_px4` finds) or at start.
    speed_factor
        ``PX4_SIM_SPEED_FACTOR`` (SIH runs at 1.0 by default; PX4 scales its link-loss
        timeouts with it).
    home
        ``(lat_deg, lon_deg, alt_m)`` (``PX4_HOME_LAT/LON/ALT``); default PX4's own.
    folder
        the PX4 SITL folder (default :func:`require_px4`).
    build
        ``"1.17"`` or ``"1.18"``: that build (:func:`require_px4_build`) instead of ``folder``.
    ready_timeout_s, stop_timeout_s
        bounds (wall s).
    keep_files
        keep the run directory after stop.
    """

    def __init__(self, *, instance: int | None = None, params: Mapping[str, float] | None = None,
                 ulog: bool = False, wind: str | Path | Wind = "calm", speed_factor: float = 1.0,
                 home: tuple[float, float, float] | None = None, folder: str | Path | None = None,
                 ready_timeout_s: float = 60.0, stop_timeout_s: float = 10.0, keep_files: bool = False,
                 build: str | None = None) -> None:
        if instance is not None and not (0 <= instance <= MAX_INSTANCE):
            raise ValueError(f"PX4 instance must be in [0, {MAX_INSTANCE}], got {instance}")
        if build is not None:
            if folder is not None:
                raise ValueError("give the PX4 build one way: folder= or build=")
            folder = require_px4_build(build)
        self.build = build
        self._folder_arg = None if folder is None else Path(folder)
        self.wind_name = _wind_name(wind)
        #: the boot parameters of the wind (``SIH_WIND_N/E``, m/s); empty when calm
        self.sih_wind: dict[str, float] = {}
        if not _is_calm(wind):
            known = self._folder_arg if self._folder_arg is not None else find_px4()
            if known is not None and not px4_has_wind(known):
                raise _no_wind_in_build(self.wind_name, known)
            self.sih_wind = sih_wind_params(wind)  # refuses what is not steady, whatever the build
            clash = sorted(k for k in (params or {}) if k in SIH_WIND_PARAMS)
            if clash:
                raise ValueError(f"parameters {', '.join(clash)} and wind {self.wind_name!r}: give the wind "
                                 "one way (wind=, or the SIH_WIND_* parameters with wind='calm')")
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
        self.ready_timeout_s = ready_timeout_s
        self._init_process(stop_timeout_s, keep_files or ulog)

        self.folder: Path | None = None
        self.lo_bind: Path | None = None
        #: the run's ROMFS is v1.18's (its mavlink lines end with $mavlink_network_interface_arg)
        self.new_romfs = False
        self.ready_wall_s: float | None = None
        self.home: tuple[float, float, float] | None = None
        self.statustexts: list[str] = []
        self._pconn: MavConn | None = None
        self._pconn_heard = False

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
    def has_wind(self) -> bool:
        """Whether this launcher's PX4 build has SIH wind (``SIH_WIND_N/E``; PX4 v1.18).

        The started build; before start, ``folder`` or the one :func:`find_px4` finds
        (False when there is none).
        """
        build = self.folder or self._folder_arg or find_px4()
        return build is not None and px4_has_wind(build)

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
                "log_path": str(self.log_path), "ulog": self.ulog, "ready_wall_s": self.ready_wall_s,
                "folder": str(self.folder), "has_wind": self.has_wind, "wind": self.wind_name,
                "sih_wind": self.sih_wind}

    # ------------------------------------------------------------------ lifecycle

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
        text = rc.read_text(encoding="utf-8")
        try:
            rc.write_text(patch_gcs_line(text, 14560 + i), encoding="utf-8")
        except PeerStartError as exc:
            raise PeerStartError(f"{exc} ({rc})") from None
        # v1.18's ROMFS: "... $mavlink_network_interface_arg" (PX4_NET_INTERFACE, unset below)
        self.new_romfs = "$mavlink_network_interface_arg" in text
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
        if self.sih_wind and not px4_has_wind(folder):
            raise _no_wind_in_build(self.wind_name, folder)
        i = self._take_instance()
        self.workdir = self._make_rundir(folder, i)
        self.log_path = self.workdir / "px4.log"
        env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_PARAM_")}
        env.pop("PX4_NET_INTERFACE", None)  # v1.18: would bind MAVLink to that interface and broadcast
        env.update({"PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim",
                    "PATH": f"{self.workdir / 'bin'}{os.pathsep}{env.get('PATH', '')}"})
        if not self.ulog:
            env["PX4_PARAM_SDLOG_BACKEND"] = "0"  # no logger at all (SDLOG_MODE -1 still logs when armed)
            if not self.new_romfs:  # v1.17, as before; v1.18: SDLOG_MODE -1 does not stop it anyway
                env["PX4_PARAM_SDLOG_MODE"] = "-1"
        if self.speed_factor != 1.0:
            env["PX4_SIM_SPEED_FACTOR"] = repr(self.speed_factor)
        if self.home_arg is not None:
            env["PX4_HOME_LAT"], env["PX4_HOME_LON"], env["PX4_HOME_ALT"] = (repr(float(x)) for x in self.home_arg)
        for k, v in {**self.params, **self.sih_wind}.items():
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
            self._pconn = pconn  # kept for set_wind (closed by stop)
            await self._wait_ready(conn)
            await self._verify_params(pconn)
        finally:
            conn.close()
        self.ready_wall_s = time.monotonic() - self._t_spawn

    @staticmethod
    def _find_lo_bind() -> Path | None:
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
        say_waiting(f"PX4 SITL (instance {self.instance}) to boot: a heartbeat, pre-arm checks passed "
                    f"and a home position (at most {self.ready_timeout_s:g} s)")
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

    async def _hear_onboard(self, conn: MavConn) -> None:
        """Until PX4 has sent on the onboard link once (the listener learns its address so)."""
        if self._pconn_heard:
            return
        sysid = self._i() + 1
        try:
            await conn.wait(lambda m: m.get_srcSystem() == sysid, 10.0)
        except TimeoutError:
            raise PeerStartError("PX4 sent nothing on its onboard link (14280+i → 14030+i) in 10 s") from None
        self._pconn_heard = True

    async def _verify_params(self, conn: MavConn) -> None:
        """Read every boot parameter back on the onboard link (PX4 answers on the link that asked)."""
        want_all = {**self.params, **self.sih_wind}
        if not want_all:
            return
        sysid = self._i() + 1
        await self._hear_onboard(conn)
        for name, want in want_all.items():
            got = None
            for _ in range(3):
                conn.mav.param_request_read_send(sysid, 1, name.encode("ascii"), -1)
                try:
                    m = await conn.wait_type("PARAM_VALUE", 3.0, _param_is(name))
                except TimeoutError:
                    continue
                got = px4_param_value(m)
                break
            if got is None:
                raise PeerStartError(f"PX4 parameter {name}: no PARAM_VALUE (unknown parameter?)")
            if not math.isclose(got, want, rel_tol=1e-5, abs_tol=1e-6):
                raise PeerStartError(f"PX4 parameter {name}: asked {want:g} at boot, PX4 has {got:g}")

    async def set_wind(self, wind: str | Path | Wind) -> dict[str, float]:
        """Change SIH's steady wind in flight: ``PARAM_SET`` of ``SIH_WIND_N/E``, each read back.

        Over the launcher's own link (the onboard one, 14280+i → 14030+i). SIH applies them
        at once. Returns the parameters set (:func:`sih_wind_params`); raises
        :class:`WindNotSupported` for a wind SIH cannot fly or a build without SIH wind,
        ``RuntimeError`` when PX4 is not running, ``TimeoutError`` when PX4 does not confirm.
        """
        if self._pconn is None or not self._pconn.is_open or not self.running:
            raise RuntimeError("PX4 is not running: start the launcher first")
        if not self.has_wind:
            if _is_calm(wind):
                return {}
            raise _no_wind_in_build(_wind_name(wind), self.folder)
        want = sih_wind_params(wind)
        conn = self._pconn
        await self._hear_onboard(conn)
        sysid = self._i() + 1
        for name, value in want.items():
            def confirms(m: Any, name: str = name, value: float = value) -> bool:
                return bool(m.param_id == name) and math.isclose(px4_param_value(m), value, rel_tol=1e-5,
                                                                 abs_tol=1e-6)

            for _ in range(3):
                conn.mav.param_set_send(sysid, 1, name.encode("ascii"), value, MAV_PARAM_TYPE_REAL32)
                try:
                    await conn.wait_type("PARAM_VALUE", 2.0, confirms)
                    break
                except TimeoutError:
                    continue
            else:
                raise TimeoutError(f"PX4 did not confirm {name} = {value:g} (3 PARAM_SETs, 2 s each)")
        self.sih_wind = {} if _is_calm(wind) else want
        self.wind_name = _wind_name(wind)
        return want

    async def stop(self) -> int | None:
        """Stop PX4 (SIGTERM, then SIGKILL), release the instance, clean up (idempotent)."""
        if self._pconn is not None:
            self._pconn.close()
            self._pconn = None
            self._pconn_heard = False
        return await self._end_process()


def _param_is(name: str) -> Callable[[Any], bool]:
    return lambda m: bool(m.param_id == name)


def px4_param_value(m: Any) -> float:
    """PARAM_VALUE's value: PX4 sends integers bytewise in the float (MAV_PARAM_TYPE_INT32 = 6)."""
    import struct

    if int(m.param_type) in (1, 2, 3, 4, 5, 6):  # UINT8..INT32: the float's bytes are the integer
        raw = struct.pack("<f", m.param_value)
        fmt = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}[int(m.param_type)]
        size = struct.calcsize(fmt)
        return float(struct.unpack(fmt, raw[:size])[0])
    return float(m.param_value)
