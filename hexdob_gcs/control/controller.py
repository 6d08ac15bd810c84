"""The controllers the app flies: PX4-like cascade, with or without the acceleration DOB.

One period (:meth:`Controller.update`)::

    u_r  = cascade(position, velocity)                      (m/s², NED x, y)
    d̂    = DOB(a_meas(k), u_sent(k−1))                      (previous command)
    u    = u_r − β·d̂            β ramps 0↔1 on enable/disable (bumpless)
    sent = limit(u, a_z)        tilt and thrust limits, vertical first
    target = exact (or small-angle) map of ``sent`` to quaternion + normalized thrust

and the DOB is told ``sent``, never the unclamped ``u`` (no wind-up). Names:

- ``"dob"``: DOB with τ from the config (absent → the recommended τ for its margin);
- ``"dob-thesis"``: DOB with the thesis's τ = 0.25 s;
- ``"pid"``: the cascade with its velocity integrator; the DOB runs as a monitor
  (d̂ is reported in the diagnostics, never applied);
- ``"pid-noi"``: the same without the horizontal integrator;
- ``"oracle"``: ``"pid"`` plus the true disturbance as feedforward
  (:meth:`Controller.set_disturbance_feedforward`).

Pure: numpy/scipy only, no clocks; NaN or infinite inputs raise ``ValueError`` before
any state changes, and every target returned is finite and within the limits.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from hexdob_gcs.config import THESIS_TAU_S, ControllerConfig, VehicleConfig
from hexdob_gcs.control.attitude_map import attitude_from_accel, attitude_small_angle, limit_accel
from hexdob_gcs.control.dob import AccelDOB
from hexdob_gcs.control.nominal import NominalModel, first_order_lag, pid_attitude_loop
from hexdob_gcs.control.position import CascadeGains, PositionCascade, YawSlew
from hexdob_gcs.control.qfilter import QFilterSpec
from hexdob_gcs.control.stability import (
    TauBelowBound,
    outer_loop_tf,
    tau_min_delay,
    tau_min_full_loop,
)
from hexdob_gcs.frames import GRAVITY_M_S2, quat_from_euler, yaw_from_quat
from hexdob_gcs.types import AttitudeTarget, ControlDiagnostics, Setpoint, VehicleState

CONTROLLER_NAMES = ("dob", "dob-thesis", "pid", "pid-noi", "oracle")

#: Longest dt the integrators accept in one step (s): a stalled loop must not kick them.
MAX_INTEGRATION_DT_S = 0.1


def _finite_vec(name: str, v: object, n: int) -> np.ndarray:
    try:
        vals = [float(x) for x in v]  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {n} numbers, got {v!r}") from None
    if len(vals) != n:
        raise ValueError(f"{name} must be {n} numbers, got {len(vals)}")
    for x in vals:
        if not math.isfinite(x):
            raise ValueError(f"{name} must be finite, got {tuple(vals)}")
    return np.array(vals)


def nominal_from_config(vehicle: VehicleConfig, ctrl: ControllerConfig) -> NominalModel:
    """Λn as configured: eq. 2.18 from the vehicle's attitude gains, or the lag model."""
    if ctrl.nominal_model == "lag":
        return first_order_lag(ctrl.lag_time_constant_s, ctrl.lag_delay_s)
    return pid_attitude_loop(vehicle.inertia_pitch_kg_m2, vehicle.att_p_gain,
                             vehicle.att_i_gain, vehicle.att_d_gain)


class Controller:
    """A position controller producing attitude targets (see module docstring)."""

    def __init__(self, name: str, vehicle: VehicleConfig, ctrl: ControllerConfig, dt_s: float,
                 q_tau_s: float, has_dob: bool, xy_integrator: bool = True,
                 oracle: bool = False) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a positive period, got {dt_s!r}")
        self.name = name
        self.vehicle = vehicle
        self.ctrl = ctrl
        self.dt_s = dt_s
        self.has_dob = has_dob
        self.is_oracle = oracle
        self.hover_thrust_norm = vehicle.hover_thrust_norm
        self._tilt_max_rad = math.radians(min(ctrl.tilt_max_deg, vehicle.tilt_max_deg))
        self._tau_min_s = tau_min_delay(ctrl.analysis_delay_s, ctrl.q_a0, ctrl.q_a1)
        self._cascade = PositionCascade(
            CascadeGains(
                xy_p=ctrl.mpc_xy_p, xy_vel_p=ctrl.mpc_xy_vel_p, xy_vel_i=ctrl.mpc_xy_vel_i,
                xy_vel_d=ctrl.mpc_xy_vel_d, z_p=ctrl.mpc_z_p, z_vel_p=ctrl.mpc_z_vel_p,
                z_vel_i=ctrl.mpc_z_vel_i, z_vel_d=ctrl.mpc_z_vel_d,
                xy_vel_max_m_s=ctrl.xy_vel_max_m_s, z_vel_max_up_m_s=ctrl.z_vel_max_up_m_s,
                z_vel_max_dn_m_s=ctrl.z_vel_max_dn_m_s, vel_deriv_lpf_hz=ctrl.vel_deriv_lpf_hz,
            ),
            xy_integrator=xy_integrator,
        )
        self._xy_integrator = xy_integrator
        self._yaw = YawSlew(math.radians(ctrl.yaw_rate_max_deg_s))
        self._check_tau(q_tau_s, ctrl.q_tau_override, full_loop=False)
        self._dob = AccelDOB(nominal_from_config(vehicle, ctrl),
                             QFilterSpec(q_tau_s, ctrl.q_a0, ctrl.q_a1), dt_s, ctrl.discretization)
        if has_dob:
            self._warn_full_loop(q_tau_s)
        self._map = attitude_small_angle if ctrl.attitude_map == "small-angle" else attitude_from_accel
        self._dob_enabled = has_dob
        self._user_frozen = False
        self._hold_frozen = False
        self._ff: np.ndarray | None = None
        self.reset()

    # -- properties of the contract -------------------------------------------------
    @property
    def dob_enabled(self) -> bool:
        """Whether the DOB correction is (being ramped) on."""
        return self._dob_enabled

    @property
    def q_tau_s(self) -> float:
        """Current Q-filter time constant (s)."""
        return self._dob.tau_s

    @property
    def tau_min_s(self) -> float:
        """Smallest stable τ (s) for the configured delay (small-gain bound)."""
        return self._tau_min_s

    @property
    def tau_min_full_loop_s(self) -> float:
        """Smallest τ (s) with ‖Δ·T‖∞ < 1 once the outer position loop is closed.

        Tighter than :attr:`tau_min_s` (the thesis's ‖Δ·Q‖∞ test, which ignores the
        outer loop); a τ between the two is accepted with a ``RuntimeWarning``.
        """
        c = self.ctrl
        outer = outer_loop_tf(c.mpc_xy_p, c.mpc_xy_vel_p, c.mpc_xy_vel_i if self._xy_integrator
                              else 0.0, c.mpc_xy_vel_d, c.vel_deriv_lpf_hz)
        return tau_min_full_loop(c.analysis_delay_s, self._dob.nominal.tf, outer, c.q_a0, c.q_a1)

    @property
    def d_hat_m_s2(self) -> tuple[float, float]:
        """Latest disturbance estimate (NED x, y; m/s²)."""
        d = self._dob.d_hat
        return float(d[0]), float(d[1])

    # -- commands ---------------------------------------------------------------------
    def _warn_full_loop(self, tau_s: float) -> None:
        bound = self.tau_min_full_loop_s
        if tau_s < bound:
            warnings.warn(
                f"q_tau_s = {tau_s:.4g} s passes the ||dQ||inf test but is below the "
                f"full-loop bound {bound:.4f} s (outer position loop closed): expect a "
                "poorly damped or unstable loop", RuntimeWarning, stacklevel=3)

    def _check_tau(self, tau_s: float, override: bool, full_loop: bool = True) -> None:
        if not (math.isfinite(tau_s) and tau_s > 0.0):
            raise ValueError(f"q_tau_s must be a positive finite time, got {tau_s!r}")
        if tau_s < self.dt_s:
            raise ValueError(
                f"q_tau_s = {tau_s} s is shorter than the control period {self.dt_s} s"
            )
        if tau_s < self._tau_min_s:
            err = TauBelowBound(tau_s, self._tau_min_s, self.ctrl.analysis_delay_s)
            if not override:
                raise err
            warnings.warn(f"override accepted: {err}", RuntimeWarning, stacklevel=3)
        elif full_loop and self.has_dob:
            self._warn_full_loop(tau_s)

    def set_q_tau(self, tau_s: float, override: bool = False) -> None:
        """Change τ live; raises :class:`TauBelowBound` (``bound_s``) unless ``override``."""
        self._check_tau(tau_s, override)
        self._dob.set_q(QFilterSpec(tau_s, self.ctrl.q_a0, self.ctrl.q_a1))

    def set_dob_enabled(self, enabled: bool) -> None:
        """Switch the DOB correction on or off, ramped over ``dob_blend_s`` (no jump)."""
        if enabled and not self.has_dob:
            raise ValueError(f"controller {self.name!r} has no DOB to enable")
        self._dob_enabled = bool(enabled)

    def set_dob_frozen(self, frozen: bool) -> None:
        """Watchdog: stop (or resume) integrating d̂; the last d̂ is held meanwhile."""
        self._user_frozen = bool(frozen)
        self._dob.frozen = self._user_frozen or self._hold_frozen

    def set_disturbance_feedforward(self, accel_ned_m_s2: tuple[float, float] | None) -> None:
        """Oracle only: the true disturbance (equivalent accel, NED x, y; m/s²) to cancel."""
        if accel_ned_m_s2 is None:
            self._ff = None
            return
        self._ff = _finite_vec("disturbance feedforward", accel_ned_m_s2, 2)

    def reset(self) -> None:
        """Forget all dynamic state: integrators, derivative, DOB, blend, yaw slew."""
        self._cascade.reset()
        self._dob.reset()
        self._yaw.reset(None)
        self._u_sent = np.zeros(2)
        self._blend = 1.0 if self._dob_enabled else 0.0
        self._hold_frozen = False
        self._dob.frozen = self._user_frozen

    def hold_level(self, state: VehicleState | None) -> AttitudeTarget:
        """Level attitude at the current (or last commanded) heading, hover thrust.

        The DOB is frozen until the next :meth:`update` (the vehicle is not flying the
        commands the observer expects meanwhile); the command it remembers is level.
        """
        yaw = self._yaw.yaw_rad if self._yaw.yaw_rad is not None else 0.0
        if state is not None:
            try:
                q = _finite_vec("state.q_wxyz", state.q_wxyz, 4)
                yaw = yaw_from_quat(q)
            except ValueError:
                pass  # keep the last heading: a bad state must not stop the hold
        self._hold_frozen = True
        self._dob.frozen = True
        self._u_sent = np.zeros(2)
        self._yaw.reset(yaw)
        qd = quat_from_euler(0.0, 0.0, yaw)
        return AttitudeTarget((float(qd[0]), float(qd[1]), float(qd[2]), float(qd[3])),
                              float(self.hover_thrust_norm), 0.0, 0.0, float(yaw))

    # -- the period ---------------------------------------------------------------------
    def update(self, dt_s: float, state: VehicleState, setpoint: Setpoint
               ) -> tuple[AttitudeTarget, ControlDiagnostics]:
        """One control period; raises ``ValueError`` on NaN/inf input (state unchanged).

        ``dt_s`` (s) drives the integrators, the derivative and the ramps (capped at
        :data:`MAX_INTEGRATION_DT_S`); the DOB filters are discretised for the period
        given to :func:`make_controller` and advance one step per call, so call this
        at that rate (jitter of a few ms is harmless).
        """
        if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a positive finite period, got {dt_s!r}")
        pos = _finite_vec("state.position_ned_m", state.position_ned_m, 3)
        vel = _finite_vec("state.velocity_ned_m_s", state.velocity_ned_m_s, 3)
        q = _finite_vec("state.q_wxyz", state.q_wxyz, 4)
        if float(q @ q) < 1e-12:
            raise ValueError("state.q_wxyz is a zero quaternion")
        acc_meas = _finite_vec("state.accel_ned_m_s2", state.accel_ned_m_s2, 3)
        pos_sp = _finite_vec("setpoint.position_ned_m", setpoint.position_ned_m, 3)
        vel_ff = _finite_vec("setpoint.velocity_ned_m_s", setpoint.velocity_ned_m_s, 3)
        acc_ff = _finite_vec("setpoint.accel_ned_m_s2", setpoint.accel_ned_m_s2, 3)
        yaw_sp_req = float(setpoint.yaw_rad)
        if not math.isfinite(yaw_sp_req):
            raise ValueError(f"setpoint.yaw_rad must be finite, got {setpoint.yaw_rad!r}")
        dt = min(float(dt_s), MAX_INTEGRATION_DT_S)

        # Coming back from a hold: resume the observer unless the watchdog froze it.
        if self._hold_frozen:
            self._hold_frozen = False
            self._dob.frozen = self._user_frozen

        casc = self._cascade.update(dt, pos, vel, pos_sp, vel_ff, acc_ff)
        u_r = casc.accel_sp_ned_m_s2[:2].copy()
        d_hat = self._dob.update(acc_meas[:2], self._u_sent)

        target_blend = 1.0 if self._dob_enabled else 0.0
        blend_s = self.ctrl.dob_blend_s
        blend_old = self._blend
        if blend_s <= 0.0:
            self._blend = target_blend
        else:
            step = dt / blend_s
            self._blend += max(-step, min(step, target_blend - self._blend))
        if self._blend > blend_old and not self.is_oracle:
            # Hand the wind over from the integrator to the DOB: while PID flew alone its
            # integrator wound up to cancel the wind; left there, it and the ramping DOB
            # cancel the wind twice (a 0.9 m excursion in a constant 2 m/s² wind, linear
            # axis sim). Bleed it in proportion to the ramp, so it reaches zero as the DOB
            # takes the full correction. Disabling hands nothing back: the integrator winds
            # up again, as PID alone would.
            self._cascade.bleed_xy_integrator((self._blend - blend_old) / (1.0 - blend_old))
        if self.is_oracle:
            d_used = self._ff if self._ff is not None else np.zeros(2)
            d_report = d_used
        else:
            d_used = self._blend * d_hat
            d_report = d_hat
        u = u_r - d_used

        lim = limit_accel((float(u[0]), float(u[1]), float(casc.accel_sp_ned_m_s2[2])),
                          self.hover_thrust_norm, self._tilt_max_rad,
                          self.ctrl.thrust_min_norm, self.ctrl.thrust_max_norm)
        sent = np.array(lim.accel_ned_m_s2)
        f_up = GRAVITY_M_S2 - sent[2]
        f_up_wanted = GRAVITY_M_S2 - casc.accel_sp_ned_m_s2[2]
        self._cascade.integrate(dt, casc.vel_err_ned_m_s, u, sent[:2],
                                thrust_low=f_up_wanted < f_up - 1e-12,
                                thrust_high=f_up_wanted > f_up + 1e-12)

        w, x, y, z = (float(c) for c in q)
        n2 = w * w + x * x + y * y + z * z
        yaw_now = math.atan2(2.0 * (w * z + x * y), n2 - 2.0 * (y * y + z * z))
        yaw_sp = self._yaw.update(dt, yaw_sp_req, yaw_now)
        att = self._map((float(sent[0]), float(sent[1]), float(sent[2])), yaw_sp,
                        self.hover_thrust_norm)
        thrust = min(max(att.thrust_norm, self.ctrl.thrust_min_norm), self.ctrl.thrust_max_norm)
        thrust_sat = lim.thrust_saturated or thrust != att.thrust_norm
        self._u_sent = sent[:2].copy()

        target = AttitudeTarget(att.q_wxyz, float(thrust), float(att.roll_rad),
                                float(att.pitch_rad), float(att.yaw_rad))
        vals = (*target.q_wxyz, target.thrust_norm, target.roll_rad, target.pitch_rad,
                target.yaw_rad)
        if not all(math.isfinite(v) for v in vals):  # defensive: never pass NaN on
            raise ValueError(f"controller produced a non-finite target {target}")
        diag = ControlDiagnostics(
            u_r_m_s2=(float(u_r[0]), float(u_r[1])),
            u_m_s2=(float(sent[0]), float(sent[1])),
            d_hat_m_s2=(float(d_report[0]), float(d_report[1])),
            tilt_deg=math.degrees(att.tilt_rad),
            thrust_norm=float(thrust),
            tilt_saturated=lim.tilt_saturated,
            thrust_saturated=thrust_sat,
            dob_enabled=self._dob_enabled,
        )
        return target, diag


def make_controller(name: str, vehicle: VehicleConfig, ctrl: ControllerConfig,
                    dt_s: float) -> Controller:
    """Build one of :data:`CONTROLLER_NAMES` for period ``dt_s`` (s).

    Raises ``ValueError`` for an unknown name and :class:`TauBelowBound` when the
    configured τ is below the stability bound without ``ctrl.q_tau_override``.
    """
    if name not in CONTROLLER_NAMES:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLER_NAMES)}")
    tau = ctrl.effective_q_tau_s()
    if name == "dob":
        return Controller(name, vehicle, ctrl, dt_s, tau, has_dob=True)
    if name == "dob-thesis":
        return Controller(name, vehicle, ctrl, dt_s, THESIS_TAU_S, has_dob=True)
    # Non-DOB controllers run the observer as a monitor at a safe τ.
    safe_tau = max(tau, ctrl.tau_min_s(), 2.0 * dt_s) if not ctrl.q_tau_override else tau
    if name == "pid":
        return Controller(name, vehicle, ctrl, dt_s, safe_tau, has_dob=False)
    if name == "pid-noi":
        return Controller(name, vehicle, ctrl, dt_s, safe_tau, has_dob=False, xy_integrator=False)
    return Controller(name, vehicle, ctrl, dt_s, safe_tau, has_dob=False, oracle=True)
