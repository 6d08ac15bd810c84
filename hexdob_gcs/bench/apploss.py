"""What the vehicle does on its own when the offboard app is gone (``python -m hexdob_gcs.bench.apploss``).

One *case* is one flight of the real app, ``hexdob-gcs fly`` run as a **subprocess** (so
it can be killed), against a real autopilot SITL that this module starts itself
(:class:`~sitl.peers.ArduPilotSitl` or :class:`~sitl.peers.Px4Sitl`, loopback only) and
watches from a second MAVLink port, in the chosen wind::

    result = await run_case("ardupilot", "kill", wind="steady-5", event_after_s=25, observe_s=60)
    print(table([result]))

    python -m hexdob_gcs.bench.apploss --peer ardupilot --case kill --json out.json
    python -m hexdob_gcs.bench.apploss --peer ardupilot --case kill,blackout,sigint -- --accept-failsafe-risk

The mission (written to a temporary folder) takes off to :data:`TAKEOFF_ALT_M` and holds
for longer than ``event_after_s + observe_s``, so the app is still holding when
``event_after_s`` of *vehicle* time into the hold the app goes away in one of three ways:

``kill``
    SIGKILL to the app's process group (the app, and a ``mavsdk_server`` child if any);
``blackout``
    the app talks to the vehicle through the project's fault proxy
    (:class:`~hexdob_gcs.proxy.FaultProxy`, run in this process with the ``clean``
    profile) and at the event both directions are blacked out for good
    (``FaultProxy.blackout`` of :data:`FOREVER_S`); the app process stays alive (it may
    exit by itself; it is stopped after the observation if it has not);
``sigint``
    SIGINT to the app's process group (what Ctrl-C in a terminal does); the app exits by
    itself (``on_exit`` of the mission: ``hold``).

The app's own arguments pass through (``app_args``, or everything after ``--`` on the
command line). A flight the app refuses before take-off (exit code 4, the vehicle never
armed) ends the case at once with ``status = "refused"`` and the app's reason.

Then for ``observe_s`` seconds of vehicle time the observer records, from its own
connection (ArduPilot: SERIAL1, ``ArduPilotSitl.gcs_url``, as system 247 so that it never
counts as the ground station ``MAV_GCS_SYSID``; PX4: its GCS link's remote port,
``Px4Sitl.gcs_listen_url``, without sending a heartbeat): the flight modes (HEARTBEAT at 10 Hz,
``custom_mode``, :func:`hexdob_gcs.link.flavours.mode_name`), armed state,
``EXTENDED_SYS_STATE.landed_state``, STATUSTEXTs and the position: the simulator's truth
(ArduPilot ``SIM_STATE`` through :meth:`ArduPilotSitl.record_truth`, PX4 SIH
``HIL_STATE_QUATERNION`` on :attr:`Px4Sitl.truth_url`), else ``LOCAL_POSITION_NED``.

Figures (times in vehicle seconds from the event; distances horizontal, from the truth
position at the event unless said otherwise):

- ``mode_change_s`` / ``mode_after``: the first heartbeat after the event in a mode other
  than the app's (ArduPilot ``GUIDED_NOGPS``, PX4 ``OFFBOARD``), and that mode;
- ``max_dist_m``: over the whole window; ``max_dist_until_own_mode_m``: until
  ``mode_change_s + 5`` (None when the vehicle never left the app's mode);
- ``height_lost_m`` (largest drop below the height at the event, ≥ 0),
  ``height_lost_until_own_mode_m``;
- ``landed`` (ON_GROUND, or within 0.5 m of the home height at the end), ``disarmed``,
  ``disarm_s``; ``final_dist_from_home_m`` (home: the truth position when the vehicle
  armed); ``dist_at_s`` (distance 10, 20, 40, 60 s after the event), ``downwind_m`` (the
  displacement at the end along the wind's air velocity, for a steady wind);
- the app: ``app_exit_s`` (vehicle time of its exit, None if it was still running at the
  end and was stopped), ``app_exit_code`` (negative: killed by that signal),
  ``app_stderr_tail``; for ``sigint``: ``own_mode_before_app_exit``.

The result is plain JSON (:func:`run_case` returns it; :func:`table` makes a markdown
table of several). PX4's SIH runs in real time (``speedup`` applies to ArduPilot only)
and takes only a steady wind, and only on the v1.18 build: on a build without SIH wind
the case flies in calm air and says so in ``notes``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import re
import shlex
import signal
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20.common import MAV_CMD_SET_MESSAGE_INTERVAL

from hexdob_gcs.link.flavours import mode_name
from hexdob_gcs.progress import Progress
from hexdob_gcs.types import Autopilot
from sitl.peers.px4 import px4_param_value

SCHEMA = "hexdob-gcs/apploss/1"
PEERS = ("ardupilot", "px4")
CASES = ("kill", "blackout", "sigint")
#: The app's own mode on each autopilot (what it flies offboard in).
APP_MODE = {"ardupilot": "GUIDED_NOGPS", "px4": "OFFBOARD"}
TAKEOFF_ALT_M = 10.0
TAKEOFF_CLIMB_M_S = 2.0
TAKEOFF_SETTLE_S = 2.0
#: The hold lasts this much longer than ``event_after_s + observe_s`` (vehicle s).
HOLD_MARGIN_S = 60.0
#: A blackout "for good" (s of proxy time; ``ProxyCore.blackout`` needs a finite length).
FOREVER_S = 1e9
#: The window the "until the vehicle's own mode took over" figures extend past that moment.
OWN_MODE_EXTRA_S = 5.0
#: Distances reported at these times after the event (vehicle s), when inside the window.
DIST_AT_S = (10.0, 20.0, 40.0, 60.0)
#: Observer's MAVLink identity: not 255 (MAV_GCS_SYSID) and not the launchers' 246.
OBSERVER_SYSID, OBSERVER_COMPID = 247, 191
EXIT_DENIED = 4  # hexdob-gcs fly: refused by the vehicle
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_LANDED_STATE_ON_GROUND = 1
LANDED_STATES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
#: The app's progress line when a step ends (``fly`` without ``--json``).
_STEP_DONE = re.compile(r"step (\d+) \((\w+)\) done")
_TAIL_LINES = 400
_FAILSAFE_PARAMS = {
    "ardupilot": ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_OPTIONS", "GUID_TIMEOUT", "MAV_GCS_SYSID", "SYSID_MYGCS"),
    "px4": ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "NAV_DLL_ACT", "COM_DL_LOSS_T", "NAV_RCL_ACT", "COM_RCL_EXCEPT"),
}


class AppLossError(RuntimeError):
    """The harness could not run a case (the peer did not start, a bounded wait ran out)."""


# ---------------------------------------------------------------------------------- records


@dataclass(slots=True)
class _Beat:
    t_s: float
    custom_mode: int
    mode: str
    armed: bool


@dataclass
class _Observation:
    """Everything the observer saw, on the vehicle's clock (s since boot)."""

    autopilot: Autopilot
    sysid: int
    t_boot_s: float = 0.0
    beats: list[_Beat] = field(default_factory=list)
    statustexts: list[tuple[float, int, str]] = field(default_factory=list)
    lpos: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, n, e, d
    truth: list[tuple[float, float, float, float]] = field(default_factory=list)  # PX4 only (ArduPilot: recorder)
    landed: list[tuple[float, int]] = field(default_factory=list)
    rc: list[tuple[float, list[int]]] = field(default_factory=list)  # t, raw channels 1-4 (µs)
    #: ``len(beats)`` at the event: heartbeats from this index on arrived after it (their
    #: vehicle time may still equal the event's: the clock moves with ATTITUDE only)
    event_beat_index: int | None = None
    px4_home: tuple[float, float, float] | None = None
    #: another clock of the same vehicle (ArduPilot: the launcher's ATTITUDE); :meth:`now` is the later
    other_clock: Callable[[], float] | None = None

    def now(self) -> float:
        """The vehicle time (s since boot) everything is stamped with."""
        return self.t_boot_s if self.other_clock is None else max(self.t_boot_s, self.other_clock())

    def on_message(self, m: Any) -> None:
        if m.get_srcSystem() != self.sysid or m.get_srcComponent() != 1:
            return  # ArduPilot routes the app's and the launcher's messages too
        kind = m.get_type()
        tb = getattr(m, "time_boot_ms", None)
        if kind in ("ATTITUDE", "LOCAL_POSITION_NED", "SYSTEM_TIME") and tb is not None:
            self.t_boot_s = max(self.t_boot_s, tb * 1e-3)
        if kind == "HEARTBEAT":
            if int(m.type) == 6:  # MAV_TYPE_GCS: not the autopilot
                return
            cm = int(m.custom_mode)
            armed = bool(int(m.base_mode) & MAV_MODE_FLAG_SAFETY_ARMED)
            self.beats.append(_Beat(self.now(), cm, mode_name(self.autopilot, cm), armed))
        elif kind == "LOCAL_POSITION_NED":
            self.lpos.append((float(m.time_boot_ms) * 1e-3, float(m.x), float(m.y), float(m.z)))
        elif kind == "EXTENDED_SYS_STATE":
            self.landed.append((self.now(), int(m.landed_state)))
        elif kind == "STATUSTEXT":
            self.statustexts.append((self.now(), int(m.severity), str(m.text)))
        elif kind == "RC_CHANNELS":
            self.rc.append((self.now(), [int(m.chan1_raw), int(m.chan2_raw), int(m.chan3_raw), int(m.chan4_raw)]))

    def on_px4_truth(self, m: Any) -> None:
        if m.get_type() != "HIL_STATE_QUATERNION" or self.px4_home is None:
            return
        from sitl.peers.ardupilot import latlon_to_ne_m

        lat0, lon0, alt0 = self.px4_home
        n, e = latlon_to_ne_m(int(m.lat), int(m.lon), round(lat0 * 1e7), round(lon0 * 1e7))
        self.truth.append((self.now(), n, e, -(m.alt * 1e-3 - alt0)))


@dataclass
class _App:
    """The app's subprocess and what it printed."""

    proc: asyncio.subprocess.Process
    argv: list[str]
    t_start_wall: float
    start_vehicle_s: float = 0.0
    stdout: deque[str] = field(default_factory=lambda: deque(maxlen=_TAIL_LINES))
    stderr: deque[str] = field(default_factory=lambda: deque(maxlen=_TAIL_LINES))
    hold_start_wall: float | None = None
    hold_start_vehicle_s: float | None = None
    exit_wall: float | None = None
    exit_vehicle_s: float | None = None
    stopped_by_harness: bool = False
    tasks: list[asyncio.Task[Any]] = field(default_factory=list)

    @property
    def running(self) -> bool:
        return self.proc.returncode is None


# ---------------------------------------------------------------------------------- helpers


def _app_command() -> list[str]:
    """``hexdob-gcs`` beside this interpreter (the venv's), else ``python -m hexdob_gcs``."""
    exe = Path(sys.executable).parent / "hexdob-gcs"
    if exe.is_file() and os.access(exe, os.X_OK):
        return [str(exe)]
    return [sys.executable, "-m", "hexdob_gcs"]


def write_mission(folder: Path, hold_s: float, *, alt_m: float = TAKEOFF_ALT_M) -> Path:
    """A take-off to ``alt_m``, a hold of ``hold_s`` and a landing, as a mission TOML file."""
    path = folder / "apploss.toml"
    path.write_text(
        "# written by hexdob_gcs.bench.apploss: take off, hold (the app goes away during it), land\n"
        "[mission]\n"
        'name = "apploss"\n'
        "dob = true\n"
        "speed_m_s = 1.0\n"
        f"climb_speed_m_s = {TAKEOFF_CLIMB_M_S!r}\n"
        'on_exit = "hold"\n\n'
        "[[step]]\n"
        'type = "takeoff"\n'
        f"alt_m = {float(alt_m)!r}\n"
        f"settle_s = {TAKEOFF_SETTLE_S!r}\n\n"
        "[[step]]\n"
        'type = "hold"\n'
        f"duration_s = {float(hold_s)!r}\n\n"
        "[[step]]\n"
        'type = "land"\n', encoding="utf-8")
    return path


def _r(x: float | None, nd: int = 2) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), nd)


def _hdist(a: Sequence[float], b: Sequence[float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _at(samples: Sequence[tuple[float, float, float, float]], t: float) -> tuple[float, float, float, float] | None:
    """The last sample at or before ``t`` (else the first after it; None when empty)."""
    best = None
    for s in samples:
        if s[0] <= t:
            best = s
        else:
            return best if best is not None else s
    return best


async def _read_params(conn: Any, sysid: int, names: Sequence[str], px4: bool,
                       timeout_s: float = 1.0) -> dict[str, float]:
    """Best effort PARAM_REQUEST_READ of each name (missing ones are left out)."""
    out: dict[str, float] = {}
    if conn is None or not conn.is_open:
        return out
    for name in names:
        for _ in range(2):
            try:
                conn.mav.param_request_read_send(sysid, 1, name.encode("ascii"), -1)
                m = await conn.wait_type("PARAM_VALUE", timeout_s, lambda m, n=name: m.param_id == n)
            except TimeoutError:
                continue
            except ConnectionError:
                return out
            out[name] = px4_param_value(m) if px4 else float(m.param_value)
            break
    return out


async def _ask_streams(conn: Any, sysid: int, rates_hz: Mapping[int, float], timeout_s: float = 1.5) -> dict[int, int]:
    """SET_MESSAGE_INTERVAL for each message id (three tries each); id → MAV_RESULT (-1: no ACK)."""
    res: dict[int, int] = {}
    for msg_id, hz in rates_hz.items():
        res[msg_id] = -1
        for _ in range(3):
            conn.mav.command_long_send(sysid, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
            try:
                ack = await conn.wait_type("COMMAND_ACK", timeout_s,
                                           lambda m: m.command == MAV_CMD_SET_MESSAGE_INTERVAL)
            except TimeoutError:
                continue
            res[msg_id] = int(ack.result)
            break
    return res


def _wind_air_velocity(wind: str) -> tuple[float, float] | None:
    """The horizontal air velocity (north, east) of a wind that is steady, else None."""
    try:
        from sitl.wind import load_wind

        w = load_wind(wind)
        vs = [w.update(t, (0.0, 0.0, -10.0)).velocity_ned_m_s for t in (0.0, 13.0, 47.0)]
    except Exception:  # an unknown wind: the launcher reports it; no downwind figure
        return None
    if any(abs(v[i] - vs[0][i]) > 1e-6 for v in vs for i in (0, 1)):
        return None
    return float(vs[0][0]), float(vs[0][1])


def _signal_name(code: int | None) -> str | None:
    if code is None or code >= 0:
        return None
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


# ---------------------------------------------------------------------------------- the case


async def run_case(peer: str, case: str, *, wind: str = "steady-5", event_after_s: float = 25.0,
                   observe_s: float = 60.0, app_args: Sequence[str] = (),
                   peer_params: Mapping[str, float] | None = None, speedup: float = 5.0,
                   start_timeout_s: float = 150.0) -> dict[str, Any]:
    """Fly one case (see the module docstring) and return its JSON-able result.

    ``start_timeout_s`` bounds the wall time from the app's start to the start of its hold
    (connection, parameters, arming, take-off). Raises :class:`AppLossError` when the
    peer cannot be started or a bounded wait runs out, ``ValueError`` for bad arguments,
    :class:`~sitl.peers.PeerNotFound` when the autopilot binary is absent.
    """
    if peer not in PEERS:
        raise ValueError(f"peer {peer!r}: use one of {', '.join(PEERS)}")
    if case not in CASES:
        raise ValueError(f"case {case!r}: use one of {', '.join(CASES)}")
    if not (event_after_s >= 0.0 and math.isfinite(event_after_s)):
        raise ValueError(f"event_after_s must be ≥ 0, got {event_after_s}")
    if not (observe_s > 0.0 and math.isfinite(observe_s)):
        raise ValueError(f"observe_s must be > 0, got {observe_s}")
    if peer == "ardupilot":
        return await _run_ardupilot(case, wind, event_after_s, observe_s, list(app_args), dict(peer_params or {}),
                                    speedup, start_timeout_s)
    return await _run_px4(case, wind, event_after_s, observe_s, list(app_args), dict(peer_params or {}),
                          start_timeout_s)


def _skeleton(peer: str, case: str, wind: str, event_after_s: float, observe_s: float, speedup: float,
              app_args: Sequence[str], peer_params: Mapping[str, float]) -> dict[str, Any]:
    """Every key of a result, None until measured (so a short result is still complete)."""
    return {
        "schema": SCHEMA, "peer": peer, "case": case, "wind": wind, "wind_flown": wind,
        "event_after_s": event_after_s, "observe_s": observe_s, "speedup": speedup,
        "app_args": list(app_args), "peer_params": dict(peer_params), "app_mode": APP_MODE[peer],
        "status": "error", "error": "", "notes": [], "refused": False, "refusal": None,
        "position_source": None, "app_command": None, "mission": None, "connect_url": None,
        "failsafe_params_before": {}, "failsafe_params_after": {},
        "app_start_s": None, "hold_start_s": None, "hold_start_source": None, "event_s": None, "event_wall_s": None,
        "mode_at_event": None, "armed_at_event": None, "rc_channels_1_4_at_event_us": None, "position_at_event_ned_m": None, "height_at_event_m": None,
        "mode_change_s": None, "mode_after": None, "modes": [], "statustexts": [],
        "max_dist_m": None, "max_dist_until_own_mode_m": None, "dist_at_s": {},
        "final_dist_from_event_m": None, "final_displacement_ne_m": None, "downwind_m": None,
        "height_lost_m": None, "height_lost_until_own_mode_m": None, "final_height_m": None,
        "landed": None, "landed_state": None, "disarmed": None, "disarm_s": None,
        "home_ned_m": None, "final_dist_from_home_m": None,
        "observed_s": None, "n_position_samples": 0, "track": [],
        "app_exit_code": None, "app_exit_signal": None, "app_exit_s": None, "app_alive_at_end": None,
        "app_stopped_by_harness": False, "own_mode_before_app_exit": None,
        "app_stderr_tail": "", "app_stdout_tail": "", "app_summary": None,
        "proxy": None, "wall_s": None,
    }


async def _run_ardupilot(case: str, wind: str, event_after_s: float, observe_s: float, app_args: list[str],
                         peer_params: dict[str, float], speedup: float, start_timeout_s: float) -> dict[str, Any]:
    from sitl.peers import ArduPilotSitl
    from sitl.peers.common import PeerStartError
    from sitl.peers.mavconn import MavConn

    res = _skeleton("ardupilot", case, wind, event_after_s, observe_s, speedup, app_args, peer_params)
    t0 = time.monotonic()
    ap = ArduPilotSitl(speedup=speedup, wind=wind, params=peer_params)
    try:
        await ap.start()
    except PeerStartError as exc:
        raise AppLossError(f"ArduPilot SITL did not start: {exc}") from None
    obs_conn = None
    try:
        obs = _Observation(Autopilot.ARDUPILOT, ap.system_id, other_clock=lambda: ap.time_boot_s)
        host, _, port = ap.gcs_url.removeprefix("tcp:").rpartition(":")
        obs_conn = await MavConn.tcp(host, int(port), src_system=OBSERVER_SYSID, src_component=OBSERVER_COMPID)
        obs_conn.add_listener(obs.on_message)
        # HEARTBEAT at 10 Hz (mode changes to 0.1 s), ATTITUDE (clock), LOCAL_POSITION_NED,
        # EXTENDED_SYS_STATE, RC_CHANNELS; SERIAL1's rates are its own (the app's SERIAL0 is not touched)
        acks = await _ask_streams(obs_conn, ap.system_id, {0: 10.0, 30: 10.0, 32: 10.0, 245: 2.0, 65: 1.0})
        if acks.get(0) != 0:
            res["notes"].append(f"ArduPilot did not accept HEARTBEAT at 10 Hz on SERIAL1 (result {acks.get(0)}): "
                                "mode change times are to its default 1 Hz")
        res["failsafe_params_before"] = await _read_params(ap.conn, ap.system_id, _FAILSAFE_PARAMS["ardupilot"], False)

        with ap.record_truth() as rec:
            await _fly_case(res, case, "ardupilot", ap.client_url, obs, obs.now, lambda: [
                (s.time_boot_s, *s.position_ned_m) for s in rec.samples], speedup, app_args,
                event_after_s, observe_s, start_timeout_s)
        res["failsafe_params_after"] = await _read_params(ap.conn, ap.system_id, _FAILSAFE_PARAMS["ardupilot"], False)
    finally:
        if obs_conn is not None:
            obs_conn.close()
        await ap.stop()
    res["wall_s"] = _r(time.monotonic() - t0, 1)
    return res


async def _run_px4(case: str, wind: str, event_after_s: float, observe_s: float, app_args: list[str],
                   peer_params: dict[str, float], start_timeout_s: float) -> dict[str, Any]:
    from sitl.peers import Px4Sitl
    from sitl.peers.common import PeerStartError
    from sitl.peers.px4 import WindNotSupported

    res = _skeleton("px4", case, wind, event_after_s, observe_s, 1.0, app_args, peer_params)
    t0 = time.monotonic()
    try:
        px = Px4Sitl(wind=wind, params=peer_params)
        if wind != "calm" and not px.has_wind:
            raise WindNotSupported(f"wind {wind!r}: this PX4 build has no SIH wind")
    except WindNotSupported as exc:
        res["notes"].append(f"flown in calm air: {exc}")
        res["wind_flown"] = "calm"
        px = Px4Sitl(wind="calm", params=peer_params)
    res["notes"].append("PX4's SIH runs in real time: speedup does not apply")
    try:
        await px.start()
    except PeerStartError as exc:
        raise AppLossError(f"PX4 SITL did not start: {exc}") from None
    conns: list[Any] = []
    try:
        i = px.instance
        assert i is not None
        obs = _Observation(Autopilot.PX4, px.system_id)
        obs.px4_home = px.home
        # the GCS link's remote port: PX4 streams there by itself; nothing is sent but
        # parameter reads (no heartbeat: the observer must not look like a ground station)
        gcs = await _udp_listen(14560 + i)
        conns.append(gcs)
        gcs.add_listener(obs.on_message)
        truth = await _udp_listen(19410 + i)
        conns.append(truth)
        truth.add_listener(obs.on_px4_truth)
        try:
            await gcs.wait_type("HEARTBEAT", 10.0, lambda m: m.get_srcSystem() == px.system_id)
        except TimeoutError:
            raise AppLossError(f"no PX4 heartbeat on its GCS link (udp 14560+{i}) in 10 s") from None
        # HEARTBEAT at 10 Hz (PX4's default is 1 Hz), EXTENDED_SYS_STATE: commands from system
        # 247 on this link, never a heartbeat (PX4 counts a GCS by its heartbeats)
        acks = await _ask_streams(gcs, px.system_id, {0: 10.0, 245: 2.0})
        if acks.get(0) != 0:
            res["notes"].append(f"PX4 did not accept HEARTBEAT at 10 Hz on its GCS link (result {acks.get(0)}): "
                                "mode change times are to its default 1 Hz")
        res["failsafe_params_before"] = await _read_params(gcs, px.system_id, _FAILSAFE_PARAMS["px4"], True)

        await _fly_case(res, case, "px4", px.client_url, obs, obs.now, lambda: list(obs.truth), 1.0, app_args,
                        event_after_s, observe_s, start_timeout_s)
        res["failsafe_params_after"] = await _read_params(gcs, px.system_id, _FAILSAFE_PARAMS["px4"], True)
    finally:
        for c in conns:
            c.close()
        await px.stop()
    res["wall_s"] = _r(time.monotonic() - t0, 1)
    return res


async def _udp_listen(port: int, timeout_s: float = 3.0) -> Any:
    """Bind 127.0.0.1:port for the observer, retrying while the launcher's own listener there
    (closed as it became ready) is still being torn down by the event loop."""
    from sitl.peers.mavconn import MavConn

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return await MavConn.udp_listen("127.0.0.1", port, src_system=OBSERVER_SYSID,
                                            src_component=OBSERVER_COMPID)
        except OSError as exc:
            if time.monotonic() > deadline:
                raise AppLossError(f"cannot listen on UDP 127.0.0.1:{port} for the observer: {exc}") from None
            await asyncio.sleep(0.05)  # the socket closes on a later loop iteration


async def _wait_vehicle_time(now: Callable[[], float], t: float, wall_timeout_s: float, what: str,
                             stop: Callable[[], bool] | None = None) -> bool:
    """Until the vehicle clock reaches ``t`` (True) or ``stop()`` (False); AppLossError after the bound."""
    deadline = time.monotonic() + wall_timeout_s
    while now() < t:
        if stop is not None and stop():
            return False
        if time.monotonic() > deadline:
            raise AppLossError(f"{what}: the vehicle clock is at {now():.2f} s, {t:.2f} s not reached in "
                               f"{wall_timeout_s:g} s of wall time")
        await asyncio.sleep(0.01)  # polling the observer's clock, fed by its own listener
    return True


async def _start_app(argv: list[str], now: Callable[[], float]) -> _App:
    from sitl.peers.common import pdeathsig_preexec

    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    proc = await asyncio.create_subprocess_exec(
        *argv, stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        env=env, start_new_session=True,  # its own process group: Ctrl-C semantics, and no stray children
        preexec_fn=pdeathsig_preexec(os.getpid()))
    app = _App(proc, argv, time.monotonic(), start_vehicle_s=now())

    async def pump(stream: asyncio.StreamReader | None, sink: deque[str], watch: bool) -> None:
        if stream is None:
            return
        while True:
            line = await stream.readline()
            if not line:
                return
            text = line.decode("utf-8", errors="replace").rstrip("\n")
            sink.append(text)
            if watch and app.hold_start_wall is None:
                m = _STEP_DONE.search(text)
                if m and m.group(2) == "takeoff":
                    app.hold_start_wall = time.monotonic()
                    app.hold_start_vehicle_s = now()

    async def waiter() -> None:
        await proc.wait()
        app.exit_wall = time.monotonic()
        app.exit_vehicle_s = now()

    app.tasks = [asyncio.create_task(pump(proc.stdout, app.stdout, False)),
                 asyncio.create_task(pump(proc.stderr, app.stderr, True)),
                 asyncio.create_task(waiter())]
    return app


def _signal_group(app: _App, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(app.proc.pid, sig)  # the group this harness created (start_new_session)


async def _stop_app(app: _App, timeout_s: float = 5.0) -> None:
    if app.running:
        app.stopped_by_harness = True
        _signal_group(app, signal.SIGTERM)
        try:
            await asyncio.wait_for(asyncio.shield(app.proc.wait()), timeout_s)
        except TimeoutError:
            _signal_group(app, signal.SIGKILL)
            await asyncio.wait_for(app.proc.wait(), timeout_s)
    else:
        _signal_group(app, signal.SIGKILL)  # a child it left behind (mavsdk_server)
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(asyncio.gather(*app.tasks, return_exceptions=True), 5.0)


def _hold_start_fallback(obs: _Observation, samples: Sequence[tuple[float, float, float, float]],
                         home_d: float | None, now_s: float) -> float | None:
    """Without the app's progress lines (``--json``): first at 95 % of the height, in its mode, + settle."""
    if home_d is None:
        return None
    app_beats = [b for b in obs.beats if b.armed]
    if not app_beats:
        return None
    for t, _, _, d in samples:
        if home_d - d >= 0.95 * TAKEOFF_ALT_M:
            t_hold = t + TAKEOFF_SETTLE_S
            return t_hold if now_s >= t_hold else None
    return None


async def _fly_case(res: dict[str, Any], case: str, peer: str, vehicle_url: str, obs: _Observation,
                    now: Callable[[], float], truth: Callable[[], list[tuple[float, float, float, float]]],
                    speedup: float, app_args: list[str], event_after_s: float, observe_s: float,
                    start_timeout_s: float) -> None:
    from hexdob_gcs.proxy import FaultProxy

    rate = max(speedup, 0.05)
    app: _App | None = None
    with tempfile.TemporaryDirectory(prefix="hexdob-apploss-") as tmp:
        mission = write_mission(Path(tmp), event_after_s + observe_s + HOLD_MARGIN_S)
        res["mission"] = {"takeoff_alt_m": TAKEOFF_ALT_M, "climb_speed_m_s": TAKEOFF_CLIMB_M_S,
                          "settle_s": TAKEOFF_SETTLE_S, "hold_s": event_after_s + observe_s + HOLD_MARGIN_S,
                          "on_exit": "hold"}
        async with contextlib.AsyncExitStack() as stack:
            proxy = None
            url = vehicle_url
            if case == "blackout":
                listen = "tcpin:127.0.0.1:0" if vehicle_url.startswith("tcp:") else "udpin:127.0.0.1:0"
                proxy = await stack.enter_async_context(
                    FaultProxy(listen, vehicle_url, "clean", seed=0, stats_interval_s=0, connect_timeout_s=15.0))
                url = proxy.app_url
            res["connect_url"] = url
            argv = [*_app_command(), "fly", str(mission), "--connect", url, "--autopilot", peer, *app_args]
            res["app_command"] = argv
            app = await _start_app(argv, now)
            res["app_start_s"] = _r(app.start_vehicle_s, 3)
            try:
                await _through_event(res, case, obs, now, truth, app, proxy, rate, event_after_s, observe_s,
                                     start_timeout_s)
            finally:
                await _stop_app(app)
            if proxy is not None:
                st = proxy.stats()
                res["proxy"] = {**(res.get("proxy") or {}),
                                "uplink_frames_out_end": st["uplink"]["frames_out"],
                                "downlink_frames_out_end": st["downlink"]["frames_out"],
                                "uplink_dropped_blackout": st["uplink"]["dropped"]["blackout"],
                                "downlink_dropped_blackout": st["downlink"]["dropped"]["blackout"]}
    _app_outcome(res, app)
    _figures(res, obs, truth())


async def _through_event(res: dict[str, Any], case: str, obs: _Observation, now: Callable[[], float],
                         truth: Callable[[], list[tuple[float, float, float, float]]], app: _App,
                         proxy: Any, rate: float, event_after_s: float, observe_s: float,
                         start_timeout_s: float) -> None:
    # 1) until the hold has begun (the app's "step 1 (takeoff) done", else the observer's estimate)
    deadline = time.monotonic() + start_timeout_s
    quiet = "--json" in app.argv  # fly --json prints no progress lines
    while app.hold_start_vehicle_s is None:
        if not app.running:
            await asyncio.sleep(0.2)  # the last lines of its stderr
            _early_exit(res, app, obs, "before its hold began")
            return
        if time.monotonic() > deadline:
            res["error"] = (f"the app's hold did not begin within {start_timeout_s:g} s of wall time "
                            f"(vehicle clock {now():.1f} s)")
            return
        samples = truth()
        home = _home(obs, samples)
        t_hold = _hold_start_fallback(obs, samples, None if home is None else home[2], now())
        # the observer's estimate: with --json, or when the app has printed no "done" line
        # 10 s of vehicle time after the estimate (its progress format changed)
        if t_hold is not None and (quiet or now() > t_hold + 10.0):
            app.hold_start_vehicle_s = t_hold
            res["hold_start_source"] = "observer"
            if not quiet:
                res["notes"].append("the app printed no 'step 1 (takeoff) done' line: hold start estimated "
                                    f"from the height ({TAKEOFF_ALT_M * 0.95:g} m + {TAKEOFF_SETTLE_S:g} s)")
            break
        await asyncio.sleep(0.02)  # polling the app's progress, read by its own task
    if res["hold_start_source"] is None:
        res["hold_start_source"] = "app stderr"
    hold_start = app.hold_start_vehicle_s
    assert hold_start is not None
    res["hold_start_s"] = _r(hold_start, 3)
    # 2) until event_after_s of vehicle time into the hold
    t_ev = hold_start + event_after_s
    reached = await _wait_vehicle_time(now, t_ev, event_after_s / rate * 4.0 + 30.0, "waiting for the event",
                                       stop=lambda: not app.running)
    if not reached:
        await asyncio.sleep(0.2)
        _early_exit(res, app, obs, "during its hold, before the event")
        return
    # 3) the event
    t_event = now()
    obs.event_beat_index = len(obs.beats)
    if case == "kill":
        _signal_group(app, signal.SIGKILL)
    elif case == "sigint":
        _signal_group(app, signal.SIGINT)
    else:
        assert proxy is not None
        proxy.blackout(FOREVER_S)  # both directions, from now on
        st = proxy.stats()
        res["proxy"] = {"profile": st["profile"], "blackout_s": FOREVER_S,
                        "uplink_frames_out_at_event": st["uplink"]["frames_out"],
                        "downlink_frames_out_at_event": st["downlink"]["frames_out"]}
    res["event_s"] = _r(t_event, 3)
    res["event_wall_s"] = _r(time.monotonic() - app.t_start_wall, 2)
    # 4) observe
    await _wait_vehicle_time(now, t_event + observe_s, observe_s / rate * 4.0 + 30.0, "observing")
    res["app_alive_at_end"] = app.running
    res["status"] = "ok"


def _early_exit(res: dict[str, Any], app: _App, obs: _Observation, when: str) -> None:
    code = app.proc.returncode
    ever_armed = any(b.armed for b in obs.beats)
    reason = next((x.split("hexdob-gcs fly:", 1)[1].strip() for x in reversed(app.stderr)
                   if "hexdob-gcs fly:" in x), "")
    if code == EXIT_DENIED and not ever_armed:
        res["status"] = "refused"
        res["refused"] = True
        res["refusal"] = reason or "exit code 4 (refused) before take-off"
        res["error"] = f"the app refused to fly (exit code 4) before take-off: {res['refusal']}"
    else:
        res["status"] = "app_exited_early"
        res["error"] = (f"the app exited {when} (exit code {code}, "
                        f"{'after arming' if ever_armed else 'never armed'}): {reason or 'no reason printed'}")


def _home(obs: _Observation, samples: Sequence[tuple[float, float, float, float]]) -> tuple[float, float, float] | None:
    """The truth position when the vehicle armed (else the first sample): home."""
    if not samples:
        return None
    t_arm = next((b.t_s for b in obs.beats if b.armed), None)
    s = _at(samples, t_arm) if t_arm is not None else samples[0]
    assert s is not None
    return (s[1], s[2], s[3])


def _app_outcome(res: dict[str, Any], app: _App | None) -> None:
    if app is None:
        return
    code = app.proc.returncode
    res["app_exit_code"] = code
    res["app_exit_signal"] = _signal_name(code)
    res["app_stopped_by_harness"] = app.stopped_by_harness
    ev = res["event_s"]
    if ev is not None and app.exit_vehicle_s is not None and not app.stopped_by_harness:
        res["app_exit_s"] = _r(app.exit_vehicle_s - ev, 3)
    res["app_stderr_tail"] = "\n".join(list(app.stderr)[-40:])
    res["app_stdout_tail"] = "\n".join(list(app.stdout)[-40:])
    text = "\n".join(app.stdout).strip()
    if text.startswith("{"):
        with contextlib.suppress(ValueError):
            s = json.loads(text.splitlines()[-1])
            res["app_summary"] = {k: s.get(k) for k in ("exit_code", "error", "taken_over", "failsafes", "steps")}


def _figures(res: dict[str, Any], obs: _Observation, truth_samples: list[tuple[float, float, float, float]]) -> None:
    """The figures of the module docstring, from what was observed."""
    samples = truth_samples if len(truth_samples) >= 2 else obs.lpos
    res["position_source"] = ("truth" if samples is truth_samples else "LOCAL_POSITION_NED") if samples else None
    home = _home(obs, samples)
    res["home_ned_m"] = None if home is None else [_r(x, 3) for x in home]
    t_ev = res["event_s"]
    _timeline(res, obs, t_ev if t_ev is not None else 0.0)
    if t_ev is None:
        return
    t_end = t_ev + float(res["observe_s"])
    change = _modes_after_event(res, obs, t_ev, t_end)
    p_ev = _at(samples, t_ev)
    win = [s for s in samples if t_ev <= s[0] <= t_end + 1e-6]
    res["n_position_samples"] = len(win)
    if p_ev is None or not win:
        res["status"] = "error" if res["status"] == "ok" else res["status"]
        res["error"] = res["error"] or "no position samples around the event"
        return

    def height(s: Sequence[float]) -> float:
        return (home[2] - s[3]) if home is not None else -s[3]

    res["observed_s"] = _r(win[-1][0] - t_ev, 3)
    res["position_at_event_ned_m"] = [_r(x, 3) for x in p_ev[1:]]
    res["height_at_event_m"] = _r(height(p_ev), 3)
    _drift(res, win, p_ev, height, change, t_ev)
    _where_it_ended(res, obs, win, p_ev, home, height, t_end)
    res["track"] = _track(win, p_ev, height, t_ev)
    exit_s = res.get("app_exit_s")
    if res["case"] == "sigint":
        res["own_mode_before_app_exit"] = (res["mode_change_s"] is not None and exit_s is not None
                                           and res["mode_change_s"] <= exit_s)


_Sample = tuple[float, float, float, float]
"""A position sample: vehicle time (s), north, east, down (m)."""


def _timeline(res: dict[str, Any], obs: _Observation, ref: float) -> None:
    """The mode timeline (changes only) and the status texts since the app started, in
    seconds from ``ref`` (the event, when there is one)."""
    modes: list[dict[str, Any]] = []
    last: tuple[str, bool] | None = None
    for b in obs.beats:
        if (b.mode, b.armed) != last:
            modes.append({"t_s": _r(b.t_s - ref, 2), "mode": b.mode, "armed": b.armed})
            last = (b.mode, b.armed)
    res["modes"] = modes
    t_from = res["app_start_s"] if res["app_start_s"] is not None else -math.inf
    res["statustexts"] = [{"t_s": _r(t - ref, 2), "severity": sev, "text": txt}
                          for t, sev, txt in obs.statustexts if t >= t_from][:200]


def _modes_after_event(res: dict[str, Any], obs: _Observation, t_ev: float, t_end: float) -> Any:
    """The mode and arming at the event, the pilot's sticks, the vehicle's first mode
    other than the app's and its disarm after it; that mode change's heartbeat (or None)."""
    k = obs.event_beat_index if obs.event_beat_index is not None else sum(b.t_s <= t_ev for b in obs.beats)
    before = obs.beats[:k]
    if before:
        res["mode_at_event"] = before[-1].mode
        res["armed_at_event"] = before[-1].armed
    after = [b for b in obs.beats[k:] if b.t_s <= t_end + 1e-6]
    rc = [c for t, c in obs.rc if t <= t_ev]
    res["rc_channels_1_4_at_event_us"] = rc[-1] if rc else None
    change = next((b for b in after if b.mode != res["app_mode"]), None)
    if change is not None:
        res["mode_change_s"] = _r(change.t_s - t_ev, 3)
        res["mode_after"] = change.mode
    disarm = next((b for b in after if not b.armed), None)
    res["disarmed"] = disarm is not None
    res["disarm_s"] = None if disarm is None else _r(disarm.t_s - t_ev, 3)
    return change


def _drift(res: dict[str, Any], win: Sequence[_Sample], p_ev: _Sample, height: Callable[[Sequence[float]], float],
           change: Any, t_ev: float) -> None:
    """How far the vehicle went from where it was at the event (``t_ev``, s), and how much
    height it lost: over the window, until its own mode took over, at the DIST_AT_S marks."""
    h_ev = height(p_ev)
    res["max_dist_m"] = _r(max(_hdist(s[1:3], p_ev[1:3]) for s in win), 2)
    res["height_lost_m"] = _r(max(0.0, h_ev - min(height(s) for s in win)), 2)
    if change is not None:
        t_own = change.t_s + OWN_MODE_EXTRA_S
        part = [s for s in win if s[0] <= t_own]
        if part:
            res["max_dist_until_own_mode_m"] = _r(max(_hdist(s[1:3], p_ev[1:3]) for s in part), 2)
            res["height_lost_until_own_mode_m"] = _r(max(0.0, h_ev - min(height(s) for s in part)), 2)
    observe_s = float(res["observe_s"])
    res["dist_at_s"] = {f"{k:g}": _r(_hdist(s[1:3], p_ev[1:3]), 2)
                        for k in DIST_AT_S if k <= observe_s + 1e-6
                        for s in [_at(win, t_ev + k)] if s is not None and s[0] >= t_ev + k - 1.0}


def _where_it_ended(res: dict[str, Any], obs: _Observation, win: Sequence[_Sample], p_ev: _Sample,
                    home: Sequence[float] | None, height: Callable[[Sequence[float]], float], t_end: float) -> None:
    """Where the window ended: from the event point, downwind, above and from home, landed."""
    end = win[-1]
    dn, de = end[1] - p_ev[1], end[2] - p_ev[2]
    res["final_dist_from_event_m"] = _r(math.hypot(dn, de), 2)
    res["final_displacement_ne_m"] = [_r(dn, 2), _r(de, 2)]
    air = _wind_air_velocity(res["wind_flown"])
    if air is not None and math.hypot(*air) > 1e-6:
        res["downwind_m"] = _r((dn * air[0] + de * air[1]) / math.hypot(*air), 2)
    res["final_height_m"] = _r(height(end), 2)
    if home is not None:
        res["final_dist_from_home_m"] = _r(_hdist(end[1:3], home[:2]), 2)
    landed_end = [s for t, s in obs.landed if t <= t_end + 1e-6]
    res["landed_state"] = LANDED_STATES.get(landed_end[-1], str(landed_end[-1])) if landed_end else None
    res["landed"] = bool((landed_end and landed_end[-1] == MAV_LANDED_STATE_ON_GROUND)
                         or (home is not None and height(end) < 0.5))


def _track(win: Sequence[_Sample], p_ev: _Sample, height: Callable[[Sequence[float]], float],
           t_ev: float) -> list[list[float | None]]:
    """A 1 Hz track relative to the event position: [t, north, east, height]."""
    track, nxt = [], t_ev
    for s in win:
        if s[0] >= nxt:
            track.append([_r(s[0] - t_ev, 2), _r(s[1] - p_ev[1], 2), _r(s[2] - p_ev[2], 2), _r(height(s), 2)])
            nxt += 1.0
    return track



# ---------------------------------------------------------------------------------- goals

#: Issue 22's goals: drift before the vehicle holds or lands (m), by case and autopilot.
GOAL_DRIFT_M = {("ardupilot", "kill"): 10.0, ("ardupilot", "blackout"): 10.0, ("px4", "kill"): 5.0,
                ("px4", "blackout"): 5.0, ("ardupilot", "sigint"): 1.0, ("px4", "sigint"): 1.0}
#: ... and the vehicle's failsafe delay it must take over within, plus this (s).
GOAL_TAKEOVER_MARGIN_S = 1.0
TAKEOVER_PARAM = {"ardupilot": "FS_GCS_TIMEOUT", "px4": "COM_OF_LOSS_T"}


def goals(r: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Each goal of a result: what it asks, what was measured, met or not (None: not measured)."""
    peer, case = r.get("peer"), r.get("case")
    out: list[dict[str, Any]] = []
    observed = r.get("observed_s") is not None
    # never in its own mode within the window: the drift is the whole window's
    drift = r.get("max_dist_until_own_mode_m") if r.get("mode_change_s") is not None else r.get("max_dist_m")
    if case == "sigint":
        before = r.get("own_mode_before_app_exit")
        out.append({"goal": "own hold or landing before the app exits", "measured": before,
                    "met": None if before is None else bool(before)})
    else:
        name = TAKEOVER_PARAM.get(str(peer), "")
        limit = (r.get("failsafe_params_after") or {}).get(name)
        took = r.get("mode_change_s")
        bound = None if limit is None else float(limit) + GOAL_TAKEOVER_MARGIN_S
        if took is None:  # observed and nothing took over: missed; not observed: not measured
            met = False if observed else None
        else:
            met = None if bound is None else took <= bound
        out.append({"goal": f"failsafe within {name} + {GOAL_TAKEOVER_MARGIN_S:g} s"
                            + (f" ({bound:g} s)" if bound is not None else ""), "measured": took, "met": met})
    lim = GOAL_DRIFT_M.get((str(peer), str(case)))
    if lim is not None:
        out.append({"goal": f"drift <= {lim:g} m before it holds or lands", "measured": drift,
                    "met": None if drift is None else drift <= lim})
    return out


def goals_cell(r: Mapping[str, Any]) -> str:
    gs = goals(r)
    if any(g["met"] is None for g in gs):
        return "not measured"
    return "met" if all(g["met"] for g in gs) else "MISSED: " + "; ".join(g["goal"] for g in gs if not g["met"])


# ---------------------------------------------------------------------------------- report


def _cell(v: Any, fmt: str = "{:.1f}") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return fmt.format(v)
    return str(v)


def table(results: Sequence[Mapping[str, Any]]) -> str:
    """A markdown table of results (one row per case)."""
    head = ["peer", "case", "wind", "event (s into hold)", "mode change (s)", "mode after",
            "max dist (m)", "max dist to own mode +5 s (m)", "dist 40 s (m)", "downwind (m)", "height lost (m)",
            "landed / disarmed", "final from home (m)", "app exit (s, code)", "own mode before app exit", "goals",
            "status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        code = r.get("app_exit_code")
        sig = r.get("app_exit_signal")
        if r.get("app_stopped_by_harness"):
            exit_cell = f"alive, stopped ({code})"
        else:
            exit_cell = f"{_cell(r.get('app_exit_s'), '{:.2f}')}, {sig or code}"
        status = r.get("status", "?")
        if status != "ok":
            status = f"{status}: {r.get('error', '')}"
        row = [r.get("peer"), r.get("case"), r.get("wind_flown", r.get("wind")), _cell(r.get("event_after_s"), "{:g}"),
               _cell(r.get("mode_change_s"), "{:.2f}"), r.get("mode_after") or "(none)", _cell(r.get("max_dist_m")),
               _cell(r.get("max_dist_until_own_mode_m")), _cell((r.get("dist_at_s") or {}).get("40")),
               _cell(r.get("downwind_m")), _cell(r.get("height_lost_m")),
               f"{_cell(r.get('landed'))} / {_cell(r.get('disarmed'))}", _cell(r.get("final_dist_from_home_m")),
               exit_cell, _cell(r.get("own_mode_before_app_exit")) if r.get("case") == "sigint" else "-",
               goals_cell(r), status]
        lines.append("| " + " | ".join(str(c).replace("|", "/").replace("\n", " ") for c in row) + " |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- CLI


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep or not name.strip():
            raise ValueError
        return name.strip().upper(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, e.g. FS_GCS_ENABLE=1, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m hexdob_gcs.bench.apploss",
        description="Fly 'hexdob-gcs fly' (a subprocess) against a real autopilot SITL in wind, make the app go "
                    "away during its hold (kill: SIGKILL; blackout: the link through the fault proxy cut for good; "
                    "sigint: Ctrl-C) and record what the vehicle does on its own. Arguments after '--' go to "
                    "'hexdob-gcs fly'.")
    p.add_argument("--peer", choices=PEERS, default="ardupilot")
    p.add_argument("--case", default="kill", help=f"one or more of {', '.join(CASES)}, comma separated, or 'all'")
    p.add_argument("--wind", default="steady-5", help="wind name (configs/wind/) or TOML file (default steady-5)")
    p.add_argument("--event-after-s", type=float, default=25.0, help="vehicle s into the hold (default 25)")
    p.add_argument("--observe-s", type=float, default=60.0, help="vehicle s observed after the event (default 60)")
    p.add_argument("--speedup", type=float, default=5.0, help="ArduPilot's SITL speed-up (default 5)")
    p.add_argument("--peer-param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="autopilot parameter at boot (repeatable)")
    p.add_argument("--app-arg", action="append", default=[], metavar="ARG",
                   help="one argument for 'hexdob-gcs fly' (repeatable; --app-arg=--flag for flags)")
    p.add_argument("--json", metavar="PATH", default=None, help="write the results as JSON")
    p.add_argument("--md", metavar="PATH", default=None, help="write the markdown table")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """0: every case ran; 1: a case did not (refused, app exited early, error); 2: bad arguments; 3: no SITL."""

    args_in = list(sys.argv[1:] if argv is None else argv)
    app_tail: list[str] = []
    if "--" in args_in:
        k = args_in.index("--")
        args_in, app_tail = args_in[:k], args_in[k + 1:]
    p = build_parser()
    args = p.parse_args(args_in)
    cases = list(CASES) if args.case == "all" else [c.strip() for c in args.case.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad or not cases:
        p.error(f"--case: {', '.join(bad) or 'none given'}: use {', '.join(CASES)} or all")
    command = ["python", "-m", "hexdob_gcs.bench.apploss", *(sys.argv[1:] if argv is None else argv)]
    return _run_and_report("apploss", [args.peer], cases, command, args.json, args.md, wind=args.wind,
                           event_after_s=args.event_after_s, observe_s=args.observe_s,
                           app_args=[*args.app_arg, *app_tail], peer_params=dict(args.peer_param),
                           speedup=args.speedup)


def _run_and_report(prog: str, peers: Sequence[str], cases: Sequence[str], command: Sequence[str],
                    json_path: str | None, md_path: str | None, **kw: Any) -> int:
    """:func:`run_cases`, then :func:`write_results`; the exit status (0 all ran, 1 one did
    not, 2 a bad argument, 3 no SITL)."""
    from sitl.peers.common import PeerNotFound

    try:
        results = run_cases(peers, cases, **kw)
    except PeerNotFound as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 3
    except ValueError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    write_results(results, command, json_path, md_path)
    return 0 if all(r["status"] == "ok" for r in results) else 1


def run_cases(peers: Sequence[str], cases: Sequence[str], **kw: Any) -> list[dict[str, Any]]:
    """:func:`run_case` for each peer and case, in turn (each its own SITL), saying each on
    stderr; a case that could not run is a result with its ``error``."""
    results: list[dict[str, Any]] = []
    bar = Progress(len(peers) * len(cases))
    for peer in peers:
        for case in cases:
            bar.start(f"apploss: {peer} {case} in {kw.get('wind', 'steady-5')} (event "
                      f"{kw.get('event_after_s', 25.0):g} s into the hold, observe {kw.get('observe_s', 60.0):g} s)")
            try:
                r = asyncio.run(run_case(peer, case, **kw))
            except AppLossError as exc:
                r = _skeleton(peer, case, kw.get("wind", "steady-5"), kw.get("event_after_s", 25.0),
                              kw.get("observe_s", 60.0), kw.get("speedup", 5.0), kw.get("app_args", ()),
                              kw.get("peer_params") or {})
                r["error"] = str(exc)
            results.append(r)
            bar.message(f"apploss: {peer} {case}: {r['status']}{(': ' + r['error']) if r['error'] else ''}; "
                        f"goals {goals_cell(r)}")
            bar.advance(str(r["status"]))
    bar.done()
    return results


def write_results(results: Sequence[Mapping[str, Any]], command: Sequence[str], json_path: str | None,
                  md_path: str | None) -> None:
    """Print the table; write the JSON document and the markdown table where asked."""
    text = table(results)
    print(text)
    if md_path:
        Path(md_path).write_text(text + "\n", encoding="utf-8")
    if json_path:
        doc = {"schema": SCHEMA, "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
               "command": list(command), "results": list(results),
               "goals": [{"peer": r["peer"], "case": r["case"], "goals": goals(r)} for r in results]}
        Path(json_path).write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")


def run_bench(args: argparse.Namespace) -> int:
    """``hexdob-gcs bench --app-loss PEERS``: the cases against each peer, the vehicle
    configured by the app's own check (``--configure-failsafe``)."""

    peers = [x.strip() for x in args.app_loss.split(",") if x.strip()]
    cases = [x.strip() for x in args.app_loss_cases.split(",") if x.strip()]
    bad = [x for x in peers if x not in PEERS] + [x for x in cases if x not in CASES]
    if bad or not peers or not cases:
        print(f"hexdob-gcs bench: --app-loss {args.app_loss} --app-loss-cases {args.app_loss_cases}: "
              f"use peers {', '.join(PEERS)} and cases {', '.join(CASES)}", file=sys.stderr)
        return 2
    json_path = None if args.json in (None, "-") else args.json
    return _run_and_report("hexdob-gcs bench", peers, cases, ["hexdob-gcs", "bench", *sys.argv[2:]], json_path,
                           args.md, wind=args.app_loss_wind, event_after_s=args.app_loss_event_s,
                           observe_s=args.app_loss_observe_s,
                           app_args=["--configure-failsafe", *shlex.split(args.app_loss_fly_args)],
                           speedup=args.peer_speedup)


if __name__ == "__main__":
    sys.exit(main())
