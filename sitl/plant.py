"""The SITL plant: hexarotor body + motors + onboard attitude loop + wind + sensors.

Pure and deterministic (numpy for random draws only, no clocks): the MAVLink face calls
:meth:`Plant.step` to advance simulated time and reads :attr:`Plant.truth`,
:meth:`Plant.imu`, :meth:`Plant.position_estimate`, :meth:`Plant.attitude_estimate`.

Rates inside one :meth:`Plant.step` of ``dt_s`` (1 kHz by default): rigid body and motor
lag every step; attitude controller and mixer at ``attitude.rate_hz`` (500 Hz); wind at
``sim.wind_rate_hz`` (100 Hz, held between updates); sensor bias walk and the estimate
history at ``sim.sensor_rate_hz`` (250 Hz).

Speed (pure Python floats, the state in local variables for a whole call): the general
path is :meth:`RigidBody.run` calling :meth:`Plant._tasks` before each slow-task step;
for the default airframe (equal in-plane drag) with the thesis-pid loop,
:meth:`Plant._step_fused` runs the same operations as segments of
:func:`sitl.fused.segment` between the slow Python tasks (``Plant.fused``; the unit
tests check the two bit for bit). That one function runs interpreted (the SITL server's
default) or compiled by numba (:meth:`Plant.use_compiled_kernel`: the in-process
engine, ``hexdob-sitl --compiled-physics``), the same numbers either way.

Target path: :meth:`set_attitude_target` enters a delay line; each target reaches the
attitude controller ``attitude_delay_s`` (default 0.1 s, the thesis's Td) after it was
set, in simulated time. Normalised thrust maps linearly to total thrust,
``T = thrust_norm · 6 · max_motor_thrust_n``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hexdob_gcs.frames import yaw_from_unit_quat
from sitl.allocation import Mixer
from sitl.attitude import SETPOINT_RATE_TAU_S, AttitudeController, DelayLine
from sitl.dynamics import RigidBody
from sitl.fused import kernel as fused_kernel
from sitl.fused import segment as fused_segment
from sitl.plant_config import PlantConfig, load_plant_config
from sitl.sensors import AttitudeSample, ImuSample, PositionSample, Sensors
from sitl.wind import Wind, WindSample, load_wind

__all__ = [
    "AttitudeSample",
    "ImuSample",
    "Plant",
    "PlantTruth",
    "PositionSample",
    "load_plant_config",
    "load_wind",
]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Vec6 = tuple[float, float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class PlantTruth:
    """Ground truth at ``t_s`` (s since boot). NED world, FRD body, SI units.

    ``wind_force_ned_n`` is the aerodynamic force of the relative airspeed (wind minus
    vehicle velocity: body and rotor drag); ``wind_accel_ned_m_s2`` the equivalent
    acceleration of the whole disturbance, ``wind_force_ned_n / mass`` plus the wind
    profile's own equivalent acceleration: what a perfect DOB would estimate.
    ``motor_pwm_us`` is the commanded PWM of eq. 2.1 (``pwm_disarmed_us`` when disarmed).
    """

    t_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    q_wxyz: Quat
    rates_frd_rad_s: Vec3
    accel_ned_m_s2: Vec3
    specific_force_frd_m_s2: Vec3
    wind_velocity_ned_m_s: Vec3
    wind_force_ned_n: Vec3
    wind_accel_ned_m_s2: Vec3
    motor_thrust_n: Vec6
    motor_pwm_us: Vec6
    on_ground: bool
    armed: bool = False
    thrust_n: float = 0.0


# PlantTruth's slots, set directly: the frozen dataclass's __init__ goes through
# object.__setattr__ per field, twice the cost of the whole truth read otherwise
_new = object.__new__
(_set_t, _set_pos, _set_vel, _set_q, _set_rates, _set_acc, _set_sf, _set_wv, _set_wf, _set_wa,
 _set_mt, _set_pwm, _set_og, _set_armed, _set_th) = (
    PlantTruth.__dict__[f.name].__set__ for f in dataclasses.fields(PlantTruth))


def _new_truth(t_s: float, position_ned_m: Vec3, velocity_ned_m_s: Vec3, q_wxyz: Quat,
               rates_frd_rad_s: Vec3, accel_ned_m_s2: Vec3, specific_force_frd_m_s2: Vec3,
               wind_velocity_ned_m_s: Vec3, wind_force_ned_n: Vec3, wind_accel_ned_m_s2: Vec3,
               motor_thrust_n: Vec6, motor_pwm_us: Vec6, on_ground: bool, armed: bool,
               thrust_n: float) -> PlantTruth:
    """``PlantTruth(...)`` (positional, every field), the same object, built faster."""
    o: PlantTruth = _new(PlantTruth)
    _set_t(o, t_s)
    _set_pos(o, position_ned_m)
    _set_vel(o, velocity_ned_m_s)
    _set_q(o, q_wxyz)
    _set_rates(o, rates_frd_rad_s)
    _set_acc(o, accel_ned_m_s2)
    _set_sf(o, specific_force_frd_m_s2)
    _set_wv(o, wind_velocity_ned_m_s)
    _set_wf(o, wind_force_ned_n)
    _set_wa(o, wind_accel_ned_m_s2)
    _set_mt(o, motor_thrust_n)
    _set_pwm(o, motor_pwm_us)
    _set_og(o, on_ground)
    _set_armed(o, armed)
    _set_th(o, thrust_n)
    return o


def _child(rng: np.random.Generator) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(int(rng.integers(0, 2**63 - 1))))


_SENS_BUF = 8
"""Sensor steps one physics segment records at most (a segment ends before the next)."""


def _every(rate_hz: float, dt_s: float) -> int:
    return max(1, round(1.0 / (rate_hz * dt_s)))


class Plant:
    """Hexarotor SITL plant (see the module docstring).

    Parameters
    ----------
    cfg
        the plant configuration (:func:`load_plant_config`).
    wind
        a wind model (:func:`load_wind`); the plant seeds it from ``rng``.
    rng
        the one generator of the run: wind and sensors get child generators drawn from
        it in a fixed order, so the same seed gives the same run.
    """

    def __init__(self, cfg: PlantConfig, wind: Wind, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.dt_s: float = cfg.sim.dt_s
        self._k = 0
        self.wind = wind
        wind.seed(_child(rng))
        self.sensors = Sensors(cfg.sensors, _child(rng), _every(cfg.sim.sensor_rate_hz, self.dt_s) * self.dt_s)
        self.body = RigidBody(cfg)
        v = cfg.vehicle
        self.mixer = Mixer(v.arm_length_m, v.yaw_drag_ratio_m, v.max_motor_thrust_n)
        self.attitude = AttitudeController(cfg.attitude, v.inertia_kg_m2)
        self.delay = DelayLine(cfg.attitude.attitude_delay_s)
        self._n_att = _every(cfg.attitude.rate_hz, self.dt_s)
        self._n_wind = _every(cfg.sim.wind_rate_hz, self.dt_s)
        self._n_sens = _every(cfg.sim.sensor_rate_hz, self.dt_s)
        self._att_dt = self._n_att * self.dt_s
        self.max_total_thrust_n = v.max_total_thrust_n
        self.mass_kg = v.mass_kg
        self.hover_thrust_norm: float = v.mass_kg * cfg.sim.gravity_m_s2 / v.max_total_thrust_n
        self.armed = False
        self._target: tuple[Quat, float] = (self._level_q(), 0.0)
        self._u_cmd: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._motor_cmd: list[float] = [0.0] * 6
        self._motor_f0: Sequence[float] = [0.0] * 6  # motor thrusts at step _motor_k0
        self._motor_k0 = 0
        self._motor_tau = v.motor_tau_s
        self._att_decay = (1.0 - self.body.motor_alpha) ** self._n_att
        self.saturated = False  # the last allocation hit a motor limit
        self._wind_sample = wind.update(0.0, self.position)
        self._truth: PlantTruth | None = None
        self._truth_k = -1
        self._na = self._nw = self._ns = 0  # next step of each slow task, during step()
        self._sf: Vec3 = (0.0, 0.0, 0.0)
        self._sf_k = -1  # step of _sf (the body's specific force), -1: none
        #: :meth:`step` takes the one-loop :meth:`_step_fused` (same numbers, bit for bit)
        #: for the symmetric airframe and the thesis-pid attitude loop; False: the general
        #: path (body, task hook, controller, mixer as separate calls)
        self.fused = self.body.symmetric and self.attitude.mode == "thesis-pid"
        self._fused_consts = self._make_fused_consts()
        #: the :func:`sitl.fused.segment` :meth:`_step_fused` runs: interpreted, or compiled
        #: after :meth:`use_compiled_kernel` (the same numbers)
        self._kernel = fused_kernel()
        self._sens_buf = self._make_sens_buf()
        self._kernel_consts: Any = self._fused_consts

    # ------------------------------------------------------------------ time, commands

    @property
    def t_s(self) -> float:
        """Simulated time since boot (s): steps × dt, no accumulated rounding."""
        return self._k * self.dt_s

    @property
    def position(self) -> Vec3:
        """True position (m, NED)."""
        b = self.body
        return (b.px, b.py, b.pz)

    @property
    def attitude_delay_s(self) -> float:
        """Extra delay of the attitude target path (s)."""
        return self.delay.delay_s

    def set_attitude_delay(self, delay_s: float) -> None:
        """Change the target-path delay at run time (s, ≥ 0)."""
        if not math.isfinite(delay_s) or delay_s < 0.0:
            raise ValueError(f"attitude_delay_s must be a finite number ≥ 0, got {delay_s!r}")
        self.delay.delay_s = float(delay_s)

    @property
    def on_ground(self) -> bool:
        """Resting on the ground."""
        return self.body.on_ground

    @property
    def attitude_target(self) -> tuple[Quat, float]:
        """The target the attitude controller follows now (after the delay line)."""
        return self._target

    def set_armed(self, armed: bool) -> None:
        """Arm (motors follow targets) or disarm (motors stop; targets dropped)."""
        armed = bool(armed)
        if armed == self.armed:
            return
        self._sync_motors()
        self.armed = armed
        self.attitude.reset()
        self.delay.clear()
        self._target = (self._level_q(), 0.0)
        if not armed:
            self._motor_cmd = [0.0] * 6
            self._u_cmd = (0.0, 0.0, 0.0, 0.0)
        self._truth_k = -1

    def set_attitude_target(self, q_wxyz: Sequence[float], thrust_norm: float) -> None:
        """Enter an attitude target (``[w,x,y,z]``, body → NED) and normalised thrust [0, 1].

        The quaternion is normalised and the thrust clamped to [0, 1]. Raises
        ``ValueError`` for a non-finite or zero quaternion or a non-finite thrust (the
        plant state is untouched).
        """
        if len(q_wxyz) != 4:
            raise ValueError(f"q_wxyz needs 4 values [w, x, y, z], got {len(q_wxyz)}")
        w, x, y, z = float(q_wxyz[0]), float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3])
        n2 = w * w + x * x + y * y + z * z
        if not math.isfinite(n2) or n2 < 1e-12:
            raise ValueError(f"q_wxyz {list(q_wxyz)!r} is zero or not finite")
        th = float(thrust_norm)
        if not math.isfinite(th):
            raise ValueError(f"thrust_norm must be finite, got {thrust_norm!r}")
        s = 1.0 / math.sqrt(n2)
        self.delay.push(self._k * self.dt_s, (w * s, x * s, y * s, z * s),
                        0.0 if th <= 0.0 else (1.0 if th > 1.0 else th))

    def reset_state(
        self,
        position_ned_m: Sequence[float],
        velocity_ned_m_s: Sequence[float] = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
    ) -> None:
        """Place the vehicle (tests, benchmarks): level, at rest unless ``velocity_ned_m_s``.

        If armed, the current target (delayed path cleared) is set to level at
        ``yaw_rad`` with hover thrust, and the motors start at that wrench (already spun up).
        """
        b = self.body
        b.reset((float(position_ned_m[0]), float(position_ned_m[1]), float(position_ned_m[2])), yaw_rad)
        b.vx, b.vy, b.vz = (float(c) for c in velocity_ned_m_s)
        self.attitude.reset()
        self.delay.clear()
        if self.armed:
            self._target = ((b.qw, b.qx, b.qy, b.qz), self.hover_thrust_norm)
            self._command(self._target[1] * self.max_total_thrust_n, (0.0, 0.0, 0.0))
            b.thrust_n, b.tau_roll, b.tau_pitch, b.tau_yaw = self._u_cmd
            self._motor_f0 = list(self._motor_cmd)
        else:
            self._motor_f0 = [0.0] * 6
        self._motor_k0 = self._k
        self._truth_k = -1
        self._sf_k = -1

    def use_compiled_kernel(self, on: bool = True) -> bool:
        """Step with the numba-compiled :func:`sitl.fused.segment` (``on``, when numba is
        installed) or the interpreted one: the same function, the same numbers. Returns
        whether the compiled one is in use."""
        self._kernel = fused_kernel(on)
        self._sens_buf = self._make_sens_buf()
        self._kernel_consts = self._fused_consts if self._kernel is fused_segment else np.array(
            self._fused_consts, dtype=np.float64)
        return self._kernel is not fused_segment

    def _make_sens_buf(self) -> tuple[Any, Callable[[], Any]]:
        """The segment's sensor-step buffer and how to read it as Python floats: a float64
        array for the compiled segment, a list for the interpreted one."""
        if self._kernel is fused_segment:
            lst = [0.0] * (6 * _SENS_BUF)
            return lst, lambda: lst
        arr = np.zeros(6 * _SENS_BUF)
        return arr, arr.tolist

    # ------------------------------------------------------------------ stepping

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps of ``dt_s`` (``n`` ≤ 0: nothing)."""
        n = int(n)
        if n <= 0:
            return
        k = self._k
        n_att, n_wind, n_sens = self._n_att, self._n_wind, self._n_sens
        # next step index of each slow task (all run at k = 0, then every n_*)
        na = self._na = -(-k // n_att) * n_att
        nw = self._nw = -(-k // n_wind) * n_wind
        ns = self._ns = -(-k // n_sens) * n_sens
        nxt = na if na < nw else nw
        if ns < nxt:
            nxt = ns
        if self.fused:
            self._step_fused(k, n, na, nw, ns, nxt)
        else:
            ws = self._wind_sample
            # the body integrates with the state in locals and calls _tasks at each task step
            self.body.run(n, self._u_cmd, ws.velocity_ned_m_s, ws.accel_ned_m_s2, self._tasks, k, nxt)
        self._k = k + n

    def _make_fused_consts(self) -> tuple[float, ...]:
        """The constants of :func:`sitl.fused.segment` (the parts' parameters are read at
        construction), all floats."""
        body, ctl, mixer = self.body, self.attitude, self.mixer
        att_dt = self._att_dt
        cols = tuple(v for col in mixer._cols for v in col)
        return body.step_consts() + tuple(float(v) for v in (
            # attitude loop (sitl.attitude.thesis_pid's constants, as AttitudeController.update makes them)
            att_dt, att_dt / (SETPOINT_RATE_TAU_S + att_dt), 1.0 / att_dt, *ctl._pid_flat, ctl._ilim,
            # mixer and motors
            mixer.max_motor_thrust_n, *cols, self.max_total_thrust_n, self._att_decay, self._motor_tau,
            # the wrench of a saturated allocation: rows 1-3 of Z (as Mixer.wrench reads them)
            *(v for row in mixer._rows[1:] for v in row),
        ))

    # layout: hot path: unpacks the plant into the fused segment's scalars and back around each compiled run
    def _step_fused(self, k0: int, n: int, na: int, nw: int, ns: int, nxt: int) -> None:
        """:meth:`step` as runs of :func:`sitl.fused.segment` (body, attitude loop and mixer
        in one loop) between the slow Python tasks.

        Operation for operation the composition the general path runs —
        :meth:`RigidBody._run_symmetric` calling :meth:`_tasks`, which calls
        :meth:`AttitudeController.update` (thesis-pid) and :meth:`Mixer.allocate_flag` —
        with every state carried through the segments as scalars instead of attributes,
        calls and tuples per attitude period (the same numbers, bit for bit: the unit
        tests fly both). A segment ends at the next wind update or attitude step that takes
        a target off the delay line (run here, before the segment, as :meth:`_tasks` runs
        them), after ``_SENS_BUF`` sensor steps (the segment records the truth of each, the
        sensors are ticked with it here: they only record). The allocation is
        :func:`sitl.fused.saturate6`, what :meth:`Mixer.allocate_flag` runs.
        Taken when ``fused`` (symmetric airframe, thesis-pid).
        """
        body = self.body
        ctl = self.attitude
        sens = self.sensors
        wind = self.wind
        dl = self.delay
        dq = dl._q
        delay_s = dl.delay_s
        armed = self.armed
        c = self._kernel_consts
        kern = self._kernel
        n_att, n_wind, n_sens, dt_task = self._n_att, self._n_wind, self._n_sens, self.dt_s
        aero = body.aero_on
        ws = self._wind_sample
        wvx, wvy, wvz = ws.velocity_ned_m_s
        wax, way, waz = ws.accel_ned_m_s2
        g0, g1, g2 = ctl._integ
        sr0, sr1, sr2 = ctl._sp_rate
        prev = ctl._prev_err
        e0 = e1 = e2 = 0.0
        if prev is not None:
            e0, e1, e2 = prev
        an0, an1, an2 = body.aero_ned_n
        m0, m1, m2, m3, m4, m5 = self._motor_cmd
        f0, f1, f2, f3, f4, f5 = self._motor_f0
        tc, rc, pc, yc = self._u_cmd
        st: tuple[Any, ...] = (
            body.px, body.py, body.pz, body.vx, body.vy, body.vz,
            body.qw, body.qx, body.qy, body.qz, body.wx, body.wy, body.wz,
            body.thrust_n, body.tau_roll, body.tau_pitch, body.tau_yaw, body.ax, body.ay, body.az,
            body.on_ground, body._q_renorm_e2, an0, an1, an2,
            g0, g1, g2, sr0, sr1, sr2, e0, e1, e2, prev is not None,
            m0, m1, m2, m3, m4, m5, f0, f1, f2, f3, f4, f5, self._motor_k0,
            self.saturated, tc, rc, pc, yc)
        (sw, sx, sy, sz), tn = target = self._target
        sb, sb_read = self._sens_buf
        k = k0
        kend = k0 + n
        while k < kend:
            if k == nw:
                self._k = k
                ws = self._wind_sample = wind.update(k * dt_task, (st[0], st[1], st[2]))
                wvx, wvy, wvz = ws.velocity_ned_m_s
                wax, way, waz = ws.accel_ned_m_s2
                nw = k + n_wind
            if k == na and dq and dq[0][0] <= k * dt_task - delay_s + 1e-9:  # DelayLine.pop_due's test
                due = dl.pop_due(k * dt_task)
                if due is not None:
                    (sw, sx, sy, sz), tn = target = due
            # to the next wind update, at most _SENS_BUF sensor steps
            k1 = ns + _SENS_BUF * n_sens
            if nw < k1:
                k1 = nw
            if kend < k1:
                k1 = kend
            if dq:
                # the segment ends before the next attitude step that takes a target
                ka = na + n_att if na == k else na
                h = dq[0][0]
                while ka < k1:
                    if h <= ka * dt_task - delay_s + 1e-9:
                        k1 = ka
                        break
                    ka += n_att
            ns0 = ns
            k, na, ns, nt, st = kern(
                c, n_att, aero, armed, k, k1, na, n_sens, ns, sb, sw, sx, sy, sz, tn,
                wvx, wvy, wvz, wax, way, waz, st)
            if nt:
                # the sensor ticks of the segment, in order (they only record the truth)
                v = sb_read()
                for j in range(0, 6 * nt, 6):
                    sens.tick(ns0 * dt_task, (v[j], v[j + 1], v[j + 2]), (v[j + 3], v[j + 4], v[j + 5]))
                    ns0 += n_sens
        # -- write the state back
        (body.px, body.py, body.pz, body.vx, body.vy, body.vz,
         body.qw, body.qx, body.qy, body.qz, body.wx, body.wy, body.wz,
         body.thrust_n, body.tau_roll, body.tau_pitch, body.tau_yaw, body.ax, body.ay, body.az,
         body.on_ground, body._q_renorm_e2, an0, an1, an2,
         g0, g1, g2, sr0, sr1, sr2, e0, e1, e2, have_prev,
         m0, m1, m2, m3, m4, m5, f0, f1, f2, f3, f4, f5, self._motor_k0,
         self.saturated, tc, rc, pc, yc) = st
        body.aero_ned_n = (an0, an1, an2)
        ig = ctl._integ
        ig[0], ig[1], ig[2] = g0, g1, g2
        sr = ctl._sp_rate
        sr[0], sr[1], sr[2] = sr0, sr1, sr2
        ctl._prev_err = (e0, e1, e2) if have_prev else None
        self._target = target
        self._motor_cmd = [m0, m1, m2, m3, m4, m5]
        self._motor_f0 = [f0, f1, f2, f3, f4, f5]
        self._u_cmd = (tc, rc, pc, yc)
        self._na, self._nw, self._ns = na, nw, ns

    def _tasks(
        self, k: int, px: float, py: float, pz: float, vx: float, vy: float, vz: float,
        qw: float, qx: float, qy: float, qz: float, wx: float, wy: float, wz: float, on_ground: bool,
    ) -> tuple[int, tuple[float, float, float, float], Vec3, Vec3]:
        """The slow tasks due before step ``k`` (the body's state then as arguments): wind,
        sensors, attitude loop in that order; returns the next task step, the command and
        the wind (the :data:`sitl.dynamics.StepHook` protocol)."""
        self._k = k
        if k == self._nw:
            self._wind_sample = self.wind.update(k * self.dt_s, (px, py, pz))
            self._nw = k + self._n_wind
        if k == self._ns:
            self.sensors.tick(k * self.dt_s, (px, py, pz), (vx, vy, vz))
            self._ns = k + self._n_sens
        if k == self._na:
            self._na = k + self._n_att
            # the attitude period: due target, controller, motors' lag state, mixer
            dl = self.delay
            dq = dl._q
            t_s = k * self.dt_s
            if dq and dq[0][0] <= t_s - dl.delay_s + 1e-9:  # DelayLine.pop_due's test
                due = dl.pop_due(t_s)
                if due is not None:
                    self._target = due
            if self.armed:
                q_sp, th = self._target
                t0, t1, t2 = self.attitude.update(
                    self._att_dt, (qw, qx, qy, qz), (wx, wy, wz), q_sp, not on_ground)
                self._command(th * self.max_total_thrust_n, (t0, t1, t2))
        na, nw, ns = self._na, self._nw, self._ns
        nxt = na if na < nw else nw
        ws = self._wind_sample
        return (ns if ns < nxt else nxt), self._u_cmd, ws.velocity_ned_m_s, ws.accel_ned_m_s2

    def _command(self, thrust_n: float, tau: tuple[float, float, float]) -> None:
        self._sync_motors()
        t0, t1, t2 = tau
        f, saturated = self.mixer.allocate_flag(thrust_n, t0, t1, t2)
        self._motor_cmd = f
        self.saturated = saturated
        self._u_cmd = self.mixer.wrench(f) if saturated else (thrust_n, t0, t1, t2)

    def _sync_motors(self) -> None:
        """Bring the per-motor lag state to now (exact for a command held since step _motor_k0)."""
        k = self._k
        if k == self._motor_k0:
            return
        if k - self._motor_k0 == self._n_att:
            # the common case, one attitude period: a precomputed decay
            d = self._att_decay
            c0, c1, c2, c3, c4, c5 = self._motor_cmd
            f0, f1, f2, f3, f4, f5 = self._motor_f0
            self._motor_f0 = [c0 + (f0 - c0) * d, c1 + (f1 - c1) * d, c2 + (f2 - c2) * d,
                              c3 + (f3 - c3) * d, c4 + (f4 - c4) * d, c5 + (f5 - c5) * d]
        else:
            self._motor_f0 = self._motor_thrust_at(k)
        self._motor_k0 = k

    def _motor_thrust_at(self, k: int) -> Vec6:
        c0, c1, c2, c3, c4, c5 = self._motor_cmd
        if self._motor_tau <= 0.0:
            return (c0, c1, c2, c3, c4, c5)
        # the body integrates the lag per step: match its discrete decay (1 − α)^steps
        steps = k - self._motor_k0
        f0, f1, f2, f3, f4, f5 = self._motor_f0
        d = self._att_decay if steps == self._n_att else (1.0 - self.body.motor_alpha) ** steps
        return (c0 + (f0 - c0) * d, c1 + (f1 - c1) * d, c2 + (f2 - c2) * d,
                c3 + (f3 - c3) * d, c4 + (f4 - c4) * d, c5 + (f5 - c5) * d)

    # ------------------------------------------------------------------ outputs

    @property
    def truth(self) -> PlantTruth:
        """Ground truth now (cached until the next step or command)."""
        if self._truth is not None and self._truth_k == self._k:
            return self._truth
        b = self.body
        ws: WindSample = self._wind_sample
        m = self.mass_kg
        fa = b.aero_ned_n
        wa = ws.accel_ned_m_s2
        motors = self._motor_thrust_at(self._k)
        vp = self.cfg.vehicle
        if self.armed:
            # pwm_from_thrust, inlined
            slope, off = vp.pwm_slope_n_per_us, vp.pwm_offset_n
            c0, c1, c2, c3, c4, c5 = self._motor_cmd
            pwm = ((c0 - off) / slope, (c1 - off) / slope, (c2 - off) / slope,
                   (c3 - off) / slope, (c4 - off) / slope, (c5 - off) / slope)
        else:
            dis = vp.pwm_disarmed_us
            pwm = (dis, dis, dis, dis, dis, dis)
        k = self._k
        tr = _new_truth(
            k * self.dt_s,
            (b.px, b.py, b.pz),
            (b.vx, b.vy, b.vz),
            (b.qw, b.qx, b.qy, b.qz),
            (b.wx, b.wy, b.wz),
            (b.ax, b.ay, b.az),
            self._specific_force(),
            ws.velocity_ned_m_s,
            fa,
            (fa[0] / m + wa[0], fa[1] / m + wa[1], fa[2] / m + wa[2]),
            motors,
            pwm,
            b.on_ground,
            self.armed,
            b.thrust_n,
        )
        self._truth = tr
        self._truth_k = k
        return tr

    def imu(self) -> ImuSample:
        """IMU reading now: specific force (m/s², FRD) and gyro (rad/s), noisy and biased."""
        b = self.body
        return self.sensors.imu(self._k * self.dt_s, self._specific_force(), (b.wx, b.wy, b.wz))

    def position_estimate(self) -> PositionSample:
        """Mocap-like position/velocity (NED) with noise and latency; stamped with its time."""
        b = self.body
        return self.sensors.position(self._k * self.dt_s, (b.px, b.py, b.pz), (b.vx, b.vy, b.vz))

    def attitude_estimate(self) -> AttitudeSample:
        """Attitude estimate and bias-free body rates (noisy)."""
        b = self.body
        return self.sensors.attitude(self._k * self.dt_s, (b.qw, b.qx, b.qy, b.qz), (b.wx, b.wy, b.wz))

    def _specific_force(self) -> Vec3:
        """The body's specific force now (truth and IMU read it at the same instants)."""
        if self._sf_k != self._k:
            self._sf = self.body.specific_force_frd()
            self._sf_k = self._k
        return self._sf

    def _level_q(self) -> Quat:
        b = self.body
        yaw = yaw_from_unit_quat((b.qw, b.qx, b.qy, b.qz))
        return (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
