"""``hexdob-gcs bench --peer ardupilot``: the app's controllers against ArduPilot's own hold.

On ArduPilot's own SITL (``sitl.peers.ArduPilotSitl``: ArduCopter 4.8-dev, hexa, its
built-in physics, EKF3 and flight code), for each scenario whose wind ArduPilot can
express (``SIM_WIND_*``: a uniform air velocity, constant, sines, 1-cosine gusts, plus
its own turbulence), each seed and each row:

- ``dob``: the app's controller (DOB on) flying attitude + thrust targets in
  GUIDED_NOGPS, with the app's flight procedures (:func:`hexdob_gcs.api.connect`,
  :meth:`~hexdob_gcs.api.Vehicle.takeoff`, :meth:`~hexdob_gcs.api.Vehicle.hold`,
  :meth:`~hexdob_gcs.api.Vehicle.land`), the loop on the telemetry clock, the vehicle's
  own hover thrust and tilt limit;
- ``pid``: the same with the app's cascade alone (DOB off);
- ``dob-defaults``: exactly what ``hexdob-gcs fly`` does for a new user: no model file, no
  flag, an empty model store (:mod:`hexdob_gcs.flight.ownmodel`): the cascade alone holds
  after the take-off while the attitude loop is identified in the scenario's own wind, then
  the DOB flies the fitted model and it is stored; the hold is recorded after that;
- ``dob-stored``: the second flight, from the model the ``dob-defaults`` run of the same
  scenario and seed stored (no identify step: the run fails if there is one);
- ``ardupilot``: ArduPilot's own GUIDED position hold at the same point: GUIDED, arm,
  ``MAV_CMD_NAV_TAKEOFF`` to the same height, then ``SET_POSITION_TARGET_LOCAL_NED``
  with the position only (type mask 0x0DF8) at 10 Hz, LAND to finish (ARDUPILOT.md).

One run = a fresh ArduPilot (its EKF is ready about 42 s of simulated time after boot).
Timeline (ArduPilot's simulated time): take off to the scenario's height above the
take-off point and settle; then the wind schedule restarts (``start_wind``: schedule
time 0 now) and every row holds :data:`PREROLL_S` in it before record time 0, so each
row meets the same wind at the same record time (to the launcher's 20 Hz clock and its
wind lead compensation). Recorded: ``duration_s``; metrics after ``warmup_s``.

Errors, both against the point held: from the EKF (``LOCAL_POSITION_NED``, what the
controllers fly on) and from the simulator's truth (``SIM_STATE`` through the launcher,
NED from the EKF origin). Headline figure: the RMS horizontal error, and for the gust
its maximum. ArduPilot's SITL is not seeded: the wind schedule is deterministic, but its
turbulence (``SIM_WIND_TURB``, dryden-light) and sensor noise are its own random, so a
"seed" here is a repetition.

JSON schema ``hexdob-gcs-bench-peer/1``::

    {"schema": ..., "created_utc": ..., "command": ..., "config": {...},
     "runs": [{"scenario", "controller", "seed", "ok", "error", "rms_xy_m", "max_xy_m",
               "truth_rms_xy_m", "truth_max_xy_m", "samples", "truth_samples",
               "hold_ned_m", "sim_s", "wall_s", "landed", "loop": {...} | null}],
     "summary": [{"scenario", "controller", "n", "metric", "primary_m", "truth_primary_m",
                  "rms_xy_m", "max_xy_m", "truth_rms_xy_m", "truth_max_xy_m",
                  "ratio_to_ardupilot", "truth_ratio_to_ardupilot"}],
     "goals": [{"goal", "value", "limit", "met"}]}
"""

from __future__ import annotations

import argparse
import asyncio
import math
import shlex
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20.common import MAV_CMD_SET_MESSAGE_INTERVAL

from hexdob_gcs.bench.flight import fly_bench, land_step, takeoff_step
from hexdob_gcs.frames import euler_from_quat
from hexdob_gcs.schema import ConfigError

PEER_SCENARIOS: tuple[str, ...] = ("steady-5", "dryden-light", "sine-5-3", "gust-1cos")
"""The default scenarios: steady 5 m/s, 5 m/s with turbulence, 5 + 3 sin(2πt/8) m/s, the
3 → 9 → 3 m/s gust (issue 9)."""
PEER_ROWS: tuple[str, ...] = ("dob", "pid", "ardupilot")
#: Rows that fly the vehicle's own model (``connect(model="auto")``) from a per-run store.
OWN_MODEL_ROWS: tuple[str, ...] = ("dob-defaults", "dob-stored")
KNOWN_ROWS: tuple[str, ...] = (*PEER_ROWS, *OWN_MODEL_ROWS)
MAX_METRIC_SCENARIOS = ("gust-1cos",)
"""Scenarios whose headline figure is the maximum horizontal error."""
PREROLL_S = 5.0
"""Simulated seconds in the restarted wind schedule before record time 0."""
SETTLE_S = 3.0
"""Simulated seconds held after the take-off before the wind schedule restarts."""
TARGET_RATE_HZ = 10.0
"""How often the ``ardupilot`` row re-sends its position target (simulated Hz)."""
GCS_SYSTEM_ID = 245
"""The app's MAVLink system id (both rows use it)."""
PEER_PARAMS: dict[str, float] = {"GUID_OPTIONS": 8.0}
"""Boot parameters for every row (thrust normalized for the app's attitude targets;
ArduPilot's own position hold ignores it), so all rows fly the same vehicle."""
GOALS: tuple[tuple[str, float], ...] = (("sine-5-3", 0.25), ("gust-1cos", 0.25), ("steady-5", 1.0))
"""dob / ardupilot limits on the headline figure (issues 9 and 10)."""
OWN_MODEL_GOALS: tuple[tuple[str, float], ...] = (("calm", 1.0), ("steady-5", 1.0), ("sine-5-3", 0.25),
                                                  ("gust-1cos", 0.3))
"""dob-defaults and dob-stored / ardupilot limits (issue 18: the first flight of a new user)."""
ROW_GOALS: dict[str, tuple[tuple[str, float], ...]] = {"dob": GOALS, "dob-defaults": OWN_MODEL_GOALS,
                                                       "dob-stored": OWN_MODEL_GOALS}
SCHEMA = "hexdob-gcs-bench-peer/1"

MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_NAV_TAKEOFF = 176, 400, 22
MSG_LOCAL_POSITION_NED, MSG_EXTENDED_SYS_STATE = 32, 245
AP_GUIDED, AP_LAND = 4, 9
MAV_FRAME_LOCAL_NED = 1
POSITION_ONLY_MASK = 0x0DF8  # ignore velocity, acceleration, yaw and yaw rate
MAV_MODE_FLAG_SAFETY_ARMED = 128


class PeerRunError(RuntimeError):
    """A peer run could not be flown to the end (the message says where and why)."""


@dataclass
class PeerRun:
    """One (scenario, row, seed) flight on ArduPilot and its figures (m)."""

    scenario: str
    controller: str
    seed: int
    ok: bool = False
    error: str | None = None
    rms_xy_m: float = math.nan
    max_xy_m: float = math.nan
    truth_rms_xy_m: float = math.nan
    truth_max_xy_m: float = math.nan
    samples: int = 0
    truth_samples: int = 0
    hold_ned_m: tuple[float, float, float] | None = None
    sim_s: float = 0.0
    wall_s: float = 0.0
    landed: bool | None = None
    land_error: str = ""
    loop: dict[str, Any] | None = None
    wind_commands: int = 0
    model: dict[str, Any] | None = None  # the own-model rows: which model was flown (ModelChoice.as_dict)
    guard: list[str] = field(default_factory=list)  # the model guard's reports until the hold ended
    guard_after: list[str] = field(default_factory=list)  # ... and after it (the calm air of the landing)

    def record(self) -> dict[str, Any]:
        d = {k: _finite(v) for k, v in self.__dict__.items()}
        d["hold_ned_m"] = list(self.hold_ned_m) if self.hold_ned_m is not None else None
        return d


@dataclass
class _Recorder:
    """Positions (EKF) and truth against the point held, in record time (s)."""

    warmup_s: float
    duration_s: float
    t0_boot_s: float = math.nan
    ekf: list[tuple[float, float]] = field(default_factory=list)  # (t_rec, horizontal error)
    truth: list[tuple[float, float]] = field(default_factory=list)

    def add(self, kind: str, t_boot_s: float, pos: tuple[float, float, float], sp: tuple[float, float, float]) -> None:
        if not math.isfinite(self.t0_boot_s):
            return
        t = t_boot_s - self.t0_boot_s
        if 0.0 <= t <= self.duration_s:
            e = math.hypot(pos[0] - sp[0], pos[1] - sp[1])
            (self.ekf if kind == "ekf" else self.truth).append((t, e))

    def figures(self, run: PeerRun) -> None:
        for rows, rms_k, max_k in ((self.ekf, "rms_xy_m", "max_xy_m"), (self.truth, "truth_rms_xy_m", "truth_max_xy_m")):
            errs = [e for t, e in rows if t >= self.warmup_s]
            if errs:
                setattr(run, rms_k, math.sqrt(sum(e * e for e in errs) / len(errs)))
                setattr(run, max_k, max(errs))
        run.samples = sum(1 for t, _ in self.ekf if t >= self.warmup_s)
        run.truth_samples = sum(1 for t, _ in self.truth if t >= self.warmup_s)

    @property
    def complete(self) -> bool:
        return bool(self.ekf) and self.ekf[-1][0] >= self.duration_s - 0.5

    app: list[tuple[float, ...]] = field(default_factory=list)  # the app's periods, APP_COLUMNS

    def add_app(self, s: Any) -> None:
        """One period of the app's loop (a :class:`~hexdob_gcs.flight.loop.LoopSample` with a state)."""
        if not math.isfinite(self.t0_boot_s) or s.state is None:
            return
        t = s.t_s - self.t0_boot_s
        if not 0.0 <= t <= self.duration_s:
            return
        d, tg, st = s.diag, s.target, s.state
        roll, pitch, _ = euler_from_quat(st.q_wxyz)
        nan2 = (math.nan, math.nan)
        self.app.append((
            t, st.position_ned_m[0] - s.setpoint.position_ned_m[0], st.position_ned_m[1] - s.setpoint.position_ned_m[1],
            *(d.d_hat_m_s2 if d else nan2), *(d.u_r_m_s2 if d else nan2), *(d.u_m_s2 if d else nan2),
            d.tilt_deg if d else math.nan, float(d.tilt_saturated) if d else math.nan,
            tg.thrust_norm if tg else math.nan, tg.roll_rad if tg else math.nan, tg.pitch_rad if tg else math.nan,
            roll, pitch))

    def save(self, path: Path) -> None:
        """The run's series as ``.npz``: ``ekf`` and ``truth`` (record time s, horizontal error m)
        and, for the app's rows, ``app`` with the columns named in ``app_columns``."""
        import numpy as np

        np.savez_compressed(path, ekf=np.array(self.ekf, dtype=float).reshape(-1, 2),
                            truth=np.array(self.truth, dtype=float).reshape(-1, 2),
                            app=np.array(self.app, dtype=float).reshape(-1, len(APP_COLUMNS)),
                            app_columns=np.array(APP_COLUMNS))


APP_COLUMNS = ("t_s", "err_n_m", "err_e_m", "d_hat_n_m_s2", "d_hat_e_m_s2", "u_r_n_m_s2", "u_r_e_m_s2",
               "u_n_m_s2", "u_e_m_s2", "tilt_deg", "tilt_saturated", "thrust_norm", "roll_target_rad",
               "pitch_target_rad", "roll_rad", "pitch_rad")
"""Columns of a saved peer trace's ``app`` array (``bench --peer ardupilot --traces DIR``)."""


def _finite(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# -- the app's rows ------------------------------------------------------------------------
async def _fly_app(ap: Any, scn: Any, row: str, run: PeerRun, rec: _Recorder, *, vehicle_config: Any,
                   controller_config: Any, stream_hz: float, rate_hz: float | None,
                   model_store: Path | None = None) -> None:
    from hexdob_gcs.api import connect  # the flight layer (pymavlink): only for the app's rows
    from hexdob_gcs.flight import ownmodel
    from hexdob_gcs.identify.store import ModelStore

    own = row in OWN_MODEL_ROWS
    store = ModelStore(model_store) if own and model_store is not None else None

    gains: list[Any] = []
    seen: list[Any] = []  # the vehicle, and the monotonic time the recorded hold ended

    def on_sample(s: Any) -> None:
        if s.diag is not None and s.state is not None:
            rec.add("ekf", s.t_s, s.state.position_ned_m, s.setpoint.position_ned_m)
            rec.add_app(s)

    async def record(vehicle: Any) -> None:
        """The hold in the wind, from PREROLL_S before record time 0; then calm air."""
        loop = vehicle.loop
        if own:
            _own_model_before_record(vehicle, row, run)
            ident = await ownmodel.identify_now(vehicle) if ownmodel.pending(vehicle) else None  # as `fly` would
            run.model = vehicle.model_choice.as_dict() if vehicle.model_choice is not None else None
            if run.model is not None and ident is not None:
                run.model["identify"] = {"status": ident.status, "reason": ident.reason}
        hold = loop.setpoint.position_ned_m
        run.hold_ned_m = hold
        last = loop.last_sample
        t_now = last.t_s if last is not None else ap.time_boot_s
        ap.start_wind(epoch_boot_s=t_now)
        rec.t0_boot_s = t_now + PREROLL_S
        with ap.record_truth() as truth:
            await vehicle.hold(PREROLL_S + scn.duration_s + 0.2)
        seen[:] = [vehicle, time.monotonic()]
        for s in truth.samples:
            rec.add("truth", s.time_boot_s, s.position_ned_m, hold)
        g = getattr(loop.controller, "gains", None)
        if g is not None:  # the horizontal gains flown (the vehicle's own unless the config says "config")
            gains.append([g.xy_p, g.xy_vel_p, g.xy_vel_i, g.xy_vel_d])
        run.wind_commands = len(ap.wind_commands)
        _calm_for_landing(ap)

    vehicle = connect(ap.client_url, "pymavlink", "dob" if own else row, autopilot="ardupilot", clock="auto",
                      rate_hz=rate_hz, vehicle_config=None if own else vehicle_config,
                      controller_config=None if own else controller_config,
                      connect_timeout_s=30.0, on_exit="land", failsafe="configure",
                      link_options={"stream_rate_hz": stream_hz}, model="auto" if own else "config",
                      model_store=store)
    flight = await fly_bench(vehicle, takeoff=takeoff_step(-scn.start_ned_m[2], climb_speed_m_s=1.0, settle_s=SETTLE_S),
                             record=record, land=land_step(), listeners=[on_sample])
    st = flight.stats
    if seen:
        guard = [e for e in seen[0].events if e.text.startswith("model guard")]
        run.guard = [e.text for e in guard if e.t_mono_s <= seen[1]]
        run.guard_after = [e.text for e in guard if e.t_mono_s > seen[1]]
    run.loop = {k: st.get(k) for k in ("clock", "telemetry_rate_hz", "controller_period_s", "latency_ms",
                                       "states_reused", "burst_states", "deadline_fallbacks",
                                       "watchdog_hold_events", "rate_changes")}
    if gains:
        run.loop["xy_gains"] = gains[0]
    run.landed, run.land_error = flight.landed, flight.land_error
    rec.figures(run)
    if not rec.complete:
        raise PeerRunError(f"the hold ended at record t = {rec.ekf[-1][0] if rec.ekf else math.nan:.1f} s")


def _own_model_before_record(vehicle: Any, row: str, run: PeerRun) -> None:
    """The own-model rows' precondition: ``dob-stored`` must fly a stored model (the
    ``dob-defaults`` run before it stored one), ``dob-defaults`` must start without one."""
    choice = vehicle.model_choice
    src = choice.source if choice is not None else "?"
    if row == "dob-stored" and src != "stored":
        raise PeerRunError(f"dob-stored: no stored model was flown ({choice.text if choice else 'no choice'}); "
                           "run dob-defaults of the same scenario and seed first")
    if row == "dob-defaults" and src not in ("identify", "identified"):
        raise PeerRunError(f"dob-defaults: the store was not empty ({choice.text if choice else '?'})")


def _calm_for_landing(ap: Any) -> None:
    """The measurement is over: land in calm air, every row alike.

    In a gusting wind ArduCopter's land detector may not settle (seen: on the ground, still
    armed 28 s of simulated time after LAND in sine-5-3), and the landing is clean-up, not
    part of the figures.
    """
    ap.set_wind("calm")
    ap.start_wind()


# -- ArduPilot's own row -------------------------------------------------------------------
class _Guided:
    """ArduPilot's own GUIDED flight over a plain MAVLink connection on SERIAL0."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.mav = conn.mav

    async def command(self, cmd: int, *params: float, tries: int = 4, timeout_s: float = 1.0) -> int:
        """COMMAND_LONG → COMMAND_ACK result (retried; -1 when never answered)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        for attempt in range(tries):
            self.mav.command_long_send(1, 1, cmd, attempt, *p)
            try:
                ack = await self.conn.wait_type("COMMAND_ACK", timeout_s, lambda m: int(m.command) == cmd)
            except TimeoutError:
                continue
            return int(ack.result)
        return -1

    async def need(self, what: str, cmd: int, *params: float, timeout_s: float = 20.0) -> None:
        """A command that must be accepted, retried while the vehicle is not ready for it."""
        deadline = time.monotonic() + timeout_s
        result = -1
        while time.monotonic() < deadline:
            result = await self.command(cmd, *params)
            if result == 0:
                return
            await asyncio.sleep(0.5)  # the vehicle refused (e.g. not ready yet): ask again
        raise PeerRunError(f"ArduPilot refused {what} (COMMAND_ACK result {result}) for {timeout_s:g} s")

    async def wait_heartbeat(self, pred: Any, timeout_s: float, what: str) -> None:
        try:
            await self.conn.wait_type("HEARTBEAT", timeout_s, lambda m: m.get_srcSystem() == 1 and pred(m))
        except TimeoutError:
            raise PeerRunError(f"ArduPilot: {what} not seen within {timeout_s:g} s") from None

    async def wait_disarmed_after_land(self, ap: Any, sim_s: float, wall_backstop_s: float = 600.0) -> None:
        """Wait for ArduPilot's own disarm after LAND, on its simulated clock.

        LAND descends at LAND_SPEED (0.5 m/s) and disarms once its land detector has seen the
        ground; ``sim_s`` seconds of the vehicle's time are allowed for that, however slowly a
        loaded machine runs the simulation (a wall-clock backstop only catches a stalled one).
        """
        t_sim0 = ap.time_boot_s
        wall_end = time.monotonic() + wall_backstop_s
        last_alt = math.nan
        while True:
            try:
                m = await self.conn.wait_type("HEARTBEAT", 2.0, lambda m: m.get_srcSystem() == 1)
                if not (int(m.base_mode) & MAV_MODE_FLAG_SAFETY_ARMED):
                    return
            except TimeoutError:
                pass
            pos = self.conn.latest.get("LOCAL_POSITION_NED")
            if pos is not None:
                last_alt = -float(pos.z)
            if ap.time_boot_s - t_sim0 > sim_s or time.monotonic() > wall_end:
                raise PeerRunError(
                    f"ArduPilot: the disarm after LAND not seen within {ap.time_boot_s - t_sim0:.1f} s of its "
                    f"simulated time (allowed {sim_s:g} s; last local z up {last_alt:.2f} m)")


async def _heartbeats(mav: Any) -> None:
    while True:
        mav.heartbeat_send(6, 8, 0, 0, 4)  # GCS, MAV_AUTOPILOT_INVALID, active
        await asyncio.sleep(1.0)


async def _fly_guided(ap: Any, scn: Any, run: PeerRun, rec: _Recorder, *, stream_hz: float) -> None:
    from sitl.peers.mavconn import MavConn

    alt = -scn.start_ned_m[2]
    speed = float(ap.speedup)
    conn = await MavConn.open_url(ap.client_url, src_system=GCS_SYSTEM_ID, src_component=190)
    g = _Guided(conn)
    hb = asyncio.create_task(_heartbeats(conn.mav))
    target: list[tuple[float, float, float] | None] = [None]
    sender: asyncio.Task[None] | None = None

    def on_msg(m: Any) -> None:
        if m.get_type() == "LOCAL_POSITION_NED" and target[0] is not None:
            rec.add("ekf", m.time_boot_ms * 1e-3, (m.x, m.y, m.z), target[0])

    remove = conn.add_listener(on_msg)

    async def send_targets() -> None:
        while True:
            t = target[0]
            if t is not None:
                conn.mav.set_position_target_local_ned_send(
                    int(ap.time_boot_s * 1000) & 0xFFFFFFFF, 1, 1, MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK,
                    t[0], t[1], t[2], 0, 0, 0, 0, 0, 0, 0, 0)
            await asyncio.sleep(1.0 / (TARGET_RATE_HZ * speed))

    async def wait_sim(duration_s: float) -> None:
        t_end = ap.time_boot_s + duration_s
        deadline = time.monotonic() + 30.0 + 3.0 * duration_s / speed
        while ap.time_boot_s < t_end:
            if time.monotonic() > deadline:
                raise PeerRunError(f"ArduPilot's clock did not advance {duration_s:g} s")
            await conn.wait_type("LOCAL_POSITION_NED", 5.0)

    try:
        hold = run.hold_ned_m = await _guided_takeoff(g, conn, alt, speed, stream_hz)
        target[0] = hold  # its own position hold at the same point as the app's rows
        sender = asyncio.create_task(send_targets())
        await wait_sim(SETTLE_S)
        t_now = ap.time_boot_s
        ap.start_wind(epoch_boot_s=t_now)
        rec.t0_boot_s = t_now + PREROLL_S
        with ap.record_truth() as truth:
            await wait_sim(PREROLL_S + scn.duration_s + 0.2)
        for s in truth.samples:
            rec.add("truth", s.time_boot_s, s.position_ned_m, hold)
        run.wind_commands = len(ap.wind_commands)
        sender.cancel()
        _calm_for_landing(ap)
        await g.need("LAND", MAV_CMD_DO_SET_MODE, 1, AP_LAND)
        try:
            await g.wait_disarmed_after_land(ap, sim_s=alt / 0.5 + 20.0)
            run.landed = True
        except PeerRunError as exc:
            run.landed = False
            run.land_error = str(exc)
    finally:
        remove()
        for t in (hb, sender):
            if t is not None:
                t.cancel()
        conn.close()
    rec.figures(run)
    if not rec.complete:
        raise PeerRunError(f"the hold ended at record t = {rec.ekf[-1][0] if rec.ekf else math.nan:.1f} s")


async def _guided_takeoff(g: _Guided, conn: Any, alt: float, speed: float, stream_hz: float
                         ) -> tuple[float, float, float]:
    """ArduPilot's own take-off in GUIDED to ``alt`` (m) above where it stands; the hold
    point (NED, m) once it is within 0.3 m of it."""
    for msg_id, hz in ((MSG_LOCAL_POSITION_NED, stream_hz), (MSG_EXTENDED_SYS_STATE, 2.0)):
        await g.command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
    p0 = await conn.wait_type("LOCAL_POSITION_NED", 10.0)
    await g.need("GUIDED", MAV_CMD_DO_SET_MODE, 1, AP_GUIDED)
    await g.wait_heartbeat(lambda m: int(m.custom_mode) == AP_GUIDED, 5.0, "GUIDED")
    await g.need("arming", MAV_CMD_COMPONENT_ARM_DISARM, 1)
    await g.need("take-off", MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt)
    hold = (float(p0.x), float(p0.y), float(p0.z) - alt)
    try:
        await conn.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < hold[2] + 0.3,
                        30.0 + 3.0 * alt / speed)
    except TimeoutError:
        raise PeerRunError(f"ArduPilot's take-off did not reach {alt:g} m") from None
    return hold


# -- one run -------------------------------------------------------------------------------
async def fly_peer(scn: Any, row: str, seed: int, *, speedup: float = 5.0, vehicle_config: Any = None,
                   controller_config: Any = None, stream_hz: float = 100.0, rate_hz: float | None = None,
                   timeout_s: float | None = None, trace_path: Path | None = None,
                   model_store: Path | None = None) -> PeerRun:
    """Fly one row of one scenario on a fresh ArduPilot SITL (see the module docstring); with
    ``trace_path``, its series are saved there (:meth:`_Recorder.save`), a failed run's too."""
    from sitl.peers import ArduPilotSitl

    run = PeerRun(scn.name, row, seed)
    rec = _Recorder(scn.warmup_s, scn.duration_s)
    t0 = time.monotonic()
    sim_total = 60.0 + SETTLE_S + PREROLL_S + scn.duration_s + 40.0 + (90.0 if row == "dob-defaults" else 0.0)
    budget = timeout_s if timeout_s is not None else 120.0 + 3.0 * sim_total / speedup
    try:
        async with ArduPilotSitl(speedup=speedup, wind=scn.wind_arg(), params=PEER_PARAMS) as ap:
            t_sim0 = ap.time_boot_s
            if row == "ardupilot":
                coro = _fly_guided(ap, scn, run, rec, stream_hz=stream_hz)
            else:
                coro = _fly_app(ap, scn, row, run, rec, vehicle_config=vehicle_config,
                                controller_config=controller_config, stream_hz=stream_hz, rate_hz=rate_hz,
                                model_store=model_store)
            await asyncio.wait_for(coro, budget)
            run.sim_s = ap.time_boot_s - t_sim0
        run.ok = True
    except TimeoutError:
        run.error = f"did not finish in {budget:.0f} s of wall time"
    except Exception as exc:  # a failed run is a record, not the end of the bench
        run.error = f"{type(exc).__name__}: {exc}"
    run.wall_s = time.monotonic() - t0
    if trace_path is not None:
        rec.save(trace_path)
    return run


# -- report --------------------------------------------------------------------------------
def headline(scenario: str) -> str:
    return "max_xy" if scenario in MAX_METRIC_SCENARIOS else "rms_xy"


def summarize(runs: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(summary rows per scenario and row, goals) from run records."""
    out: list[dict[str, Any]] = []
    order: list[tuple[str, str]] = []
    for r in runs:
        key = (r["scenario"], r["controller"])
        if key not in order:
            order.append(key)

    def mean(xs: list[float]) -> float | None:
        xs = [x for x in xs if x is not None and math.isfinite(x)]
        return statistics.fmean(xs) if xs else None

    for scn, row in order:
        ok = [r for r in runs if r["scenario"] == scn and r["controller"] == row and r["ok"]]
        m = headline(scn)
        s: dict[str, Any] = {"scenario": scn, "controller": row, "n": len(ok), "metric": m}
        for k in ("rms_xy_m", "max_xy_m", "truth_rms_xy_m", "truth_max_xy_m"):
            s[k] = mean([r[k] for r in ok])
        s["primary_m"] = s[f"{m}_m"]
        s["truth_primary_m"] = s[f"truth_{m}_m"]
        out.append(s)
    by = {(s["scenario"], s["controller"]): s for s in out}
    for s in out:
        ref = by.get((s["scenario"], "ardupilot")) or {}
        for k, rk in (("primary_m", "ratio_to_ardupilot"), ("truth_primary_m", "truth_ratio_to_ardupilot")):
            a, b = s[k], ref.get(k)
            s[rk] = a / b if a is not None and b else None
    goals = []
    for row, row_goals in ROW_GOALS.items():
        for scn, limit in row_goals:
            d = by.get((scn, row))
            if d is not None and d["ratio_to_ardupilot"] is not None:
                v = d["ratio_to_ardupilot"]
                goals.append({"goal": f"{row}/ardupilot {scn} ({headline(scn)})", "value": round(v, 3),
                              "limit": limit, "met": v <= limit, "truth_value": _round(d["truth_ratio_to_ardupilot"])})
    return out, goals


def _round(x: Any, nd: int = 3) -> Any:
    return None if x is None else round(x, nd)


def _m(x: Any) -> str:
    return "-" if x is None else f"{x:.3f}"


def _r(x: Any) -> str:
    return "-" if x is None else f"{x:.2f}"


def table(summary: list[dict[str, Any]]) -> str:
    """Markdown table: headline figure per row (EKF, then truth) and the ratios to ArduPilot."""
    scns: list[str] = []
    rows: list[str] = []
    for s in summary:
        if s["scenario"] not in scns:
            scns.append(s["scenario"])
        if s["controller"] not in rows:
            rows.append(s["controller"])
    by = {(s["scenario"], s["controller"]): s for s in summary}
    others = [r for r in rows if r != "ardupilot"]
    head = ["scenario", "metric"] + [f"{r} (EKF / truth)" for r in rows] + [f"{r}/ardupilot (EKF / truth)" for r in others]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for scn in scns:
        cells = [scn, "max" if headline(scn) == "max_xy" else "RMS"]
        for r in rows:
            c = by.get((scn, r))
            cells.append(f"{_m(c['primary_m'])} / {_m(c['truth_primary_m'])}" if c else "-")
        for r in others:
            c = by.get((scn, r))
            cells.append(f"{_r(c['ratio_to_ardupilot'])} / {_r(c['truth_ratio_to_ardupilot'])}" if c else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def goals_text(goals: list[dict[str, Any]]) -> str:
    return "\n".join(f"- {g['goal']}: {g['value']:.2f} (truth {_r(g['truth_value'])}) <= {g['limit']:g}: "
                     f"{'met' if g['met'] else 'MISSED'}" for g in goals)


def markdown(doc: dict[str, Any]) -> str:
    c = doc["config"]
    lines = [f"# ArduPilot peer benchmark ({doc['created_utc']})", "", f"`{doc['command']}`", "",
             f"ArduPilot SITL hexa at speed-up {c['speedup']:g}, controller config "
             f"{c['controller_config'] or 'default'}, {len(c['seeds'])} repetition(s); errors in m after a "
             f"{c['warmup_s']} warm-up, RMS (gust: max) horizontal, EKF / simulator truth.", "",
             table(doc["summary"]), ""]
    if doc["goals"]:
        lines += ["Goals:", "", goals_text(doc["goals"]), ""]
    app = [r for r in doc["runs"] if r["ok"] and r.get("loop")]
    if app:
        sp = float(c["speedup"])
        lines += ["The app's loop in each run (telemetry → target, wall ms, and in the vehicle's time at "
                  f"speed-up {sp:g}; watchdog holds = telemetry older than 0.3 s of wall time):", "",
                  "| scenario | row | clock | state Hz | latency p50 / p99 ms (vehicle p99) | burst states | "
                  "deadline fallbacks | watchdog holds | landed |", "|---|---|---|---|---|---|---|---|---|"]
        for r in app:
            lp = r["loop"]
            lat = lp.get("latency_ms") or {}
            p50, p99 = lat.get("median"), lat.get("p99")
            lines.append(f"| {r['scenario']} | {r['controller']} | {lp.get('clock')} | {_r(lp.get('telemetry_rate_hz'))} "
                         f"| {_r(p50)} / {_r(p99)} ({_r(None if p99 is None else p99 * sp)}) | {lp.get('burst_states')} "
                         f"| {lp.get('deadline_fallbacks')} | {lp.get('watchdog_hold_events')} | {r.get('landed')} |")
        lines.append("")
    bad = [r for r in doc["runs"] if not r["ok"]]
    for r in bad:
        lines.append(f"- FAILED {r['scenario']} {r['controller']} #{r['seed']}: {r['error']}")
    return "\n".join(lines) + "\n"


# -- the command ---------------------------------------------------------------------------
def _split(values: list[str] | None) -> list[str]:
    out: list[str] = []
    for v in values or []:
        out += [x.strip() for x in v.split(",") if x.strip()]
    return out


async def run_peer(args: argparse.Namespace, progress: Any = None) -> dict[str, Any]:
    """All runs of ``bench --peer ardupilot`` and their summary (the JSON document)."""
    from datetime import UTC, datetime

    from hexdob_gcs.bench.scenarios import load_scenario
    from hexdob_gcs.config import load_controller_config, load_vehicle_config
    from sitl.peers import WindNotExpressible, require_ardupilot
    from sitl.peers.windsched import ArduPilotWindSchedule
    from sitl.wind import load_wind

    if args.peer != "ardupilot":
        raise ConfigError("--peer", f"unknown peer {args.peer!r}; known: ardupilot")
    require_ardupilot()
    scenarios = [load_scenario(n).with_duration(args.duration) for n in (_split(args.scenario) or list(PEER_SCENARIOS))]
    for s in scenarios:
        try:
            ArduPilotWindSchedule(load_wind(s.wind_arg()))
        except WindNotExpressible as exc:
            raise ConfigError("--scenario", f"{s.name}: ArduPilot cannot fly its wind: {exc}") from None
        if s.path != "hover":
            raise ConfigError("--scenario", f"{s.name}: the peer benchmark holds a point (path = \"hover\")")
    rows = _split(args.controller) or list(PEER_ROWS)
    for r in rows:
        if r not in KNOWN_ROWS:
            raise ConfigError("--controller", f"unknown row {r!r} for --peer ardupilot; known: {', '.join(KNOWN_ROWS)}")
    if "dob-stored" in rows and ("dob-defaults" not in rows or rows.index("dob-stored") < rows.index("dob-defaults")):
        raise ConfigError("--controller", "dob-stored flies the model dob-defaults stored: list dob-defaults before it")
    if args.seeds < 1:
        raise ConfigError("--seeds", f"must be at least 1, got {args.seeds}")
    if not 0.5 <= args.peer_speedup <= 20.0:
        raise ConfigError("--peer-speedup", f"{args.peer_speedup}: use 0.5 .. 20 (5 is a good default)")
    load_vehicle_config(args.vehicle_config)
    load_controller_config(args.controller_config)  # a bad config is refused before anything flies
    seeds = list(range(args.seed_base, args.seed_base + args.seeds))
    traces = Path(args.traces) if getattr(args, "traces", None) else None
    if traces:
        traces.mkdir(parents=True, exist_ok=True)
    plan = [(s, r, seed) for s in scenarios for seed in seeds for r in rows]
    runs: list[dict[str, Any]] = []
    # the model stores of this run (the user's is never touched): one per scenario and seed,
    # empty at its first flight, gone when the run ends
    with tempfile.TemporaryDirectory(prefix="hexdob-peer-store-") as folder:
        stores = Path(folder)
        for i, (s, r, seed) in enumerate(plan, 1):
            if progress:
                progress(i, len(plan), f"{s.name} {r} #{seed}", None)
            store = stores / f"{s.name}_{seed}"
            if r == "dob-defaults":
                shutil.rmtree(store, ignore_errors=True)  # a first flight: nothing stored
            res = await fly_peer(s, r, seed, speedup=args.peer_speedup, vehicle_config=args.vehicle_config,
                                 controller_config=args.controller_config, stream_hz=args.peer_stream_hz,
                                 timeout_s=args.run_timeout,
                                 trace_path=traces / f"{s.name}_{r}_{seed}.npz" if traces else None,
                                 model_store=store)
            runs.append(res.record())
            if progress:
                progress(i, len(plan), f"{s.name} {r} #{seed}", res)
    summary, goals = summarize(runs)
    cmd = "hexdob-gcs bench " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if len(sys.argv) > 1 else "hexdob-gcs bench"
    return {
        "schema": SCHEMA,
        "created_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "command": cmd,
        "config": {"peer": "ardupilot", "scenarios": [s.name for s in scenarios], "controllers": rows,
                   "seeds": seeds, "seeded": False, "duration_s": args.duration,
                   "warmup_s": scenarios[0].warmup_s if scenarios else None, "speedup": args.peer_speedup,
                   "stream_hz": args.peer_stream_hz, "controller_config": args.controller_config,
                   "vehicle_config": args.vehicle_config, "preroll_s": PREROLL_S, "params": PEER_PARAMS,
                   "note": "ArduPilot's SITL is not seeded: the wind schedule is deterministic, its turbulence "
                           "(SIM_WIND_TURB) and sensor noise are its own random; a seed is a repetition."},
        "runs": runs,
        "summary": summary,
        "goals": goals,
    }


def run(args: argparse.Namespace) -> int:
    """``hexdob-gcs bench --peer ardupilot``; exit 1 when a run failed."""
    from hexdob_gcs.bench.report import write_reports
    from hexdob_gcs.progress import Progress
    from sitl.peers import PeerNotFound

    bar = Progress(0)  # sized at the first run

    def progress(i: int, n: int, label: str, res: PeerRun | None) -> None:
        if res is None:
            bar.resize(n)
            bar.start(f"peer {label}")
        elif res.ok:
            bar.advance(f"RMS {res.rms_xy_m:.3f} m (truth {res.truth_rms_xy_m:.3f}), max {res.max_xy_m:.3f} m, "
                        f"{res.wall_s:.0f} s")
        else:
            bar.message(f"[peer {i}/{n}] {label}: FAILED {res.error}")
            bar.advance("FAILED")

    try:
        doc = asyncio.run(run_peer(args, progress))
        bar.done()
    except PeerNotFound as exc:
        bar.close()
        print(f"hexdob-gcs bench --peer: {exc}", file=sys.stderr)
        return 3
    out = sys.stderr if args.json == "-" else sys.stdout
    print(table(doc["summary"]), file=out)
    if doc["goals"]:
        print("goals:\n" + goals_text(doc["goals"]), file=out)
    return write_reports(doc, args.json, args.md, markdown, "hexdob-gcs bench --peer")
