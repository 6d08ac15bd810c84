"""The named controllers, built from the app's configs (the edge of the control core).

:mod:`hexdob_gcs.control` takes plain values only; this module reads them off
:class:`~hexdob_gcs.config.VehicleConfig` and :class:`~hexdob_gcs.config.ControllerConfig`
(plus what the vehicle itself reports, e.g. its hover thrust and tilt limit) and builds
one of :data:`CONTROLLER_NAMES`:

- ``"dob"``: DOB with τ from the config (absent → the recommended τ for its margin);
- ``"dob-thesis"``: DOB with the thesis's τ = 0.25 s;
- ``"pid"``: the cascade with its velocity integrator; the DOB runs as a monitor
  (d̂ is reported in the diagnostics, never applied);
- ``"pid-noi"``: the same without the horizontal integrator;
- ``"oracle"``: ``"pid"`` plus the true disturbance as feedforward
  (:meth:`~hexdob_gcs.control.controller.Controller.set_disturbance_feedforward`).
"""

from __future__ import annotations

import math

from hexdob_gcs.config import THESIS_TAU_S, ControllerConfig, TauConfigError, VehicleConfig
from hexdob_gcs.control.controller import Controller, ControlLimits, DobSpec
from hexdob_gcs.control.nominal import (
    NominalModel,
    first_order_lag,
    pid_attitude_loop,
    second_order,
)
from hexdob_gcs.control.position import CascadeGains
from hexdob_gcs.control.qfilter import QFilterSpec
from hexdob_gcs.control.stability import TauBelowBound
from hexdob_gcs.schema import ConfigError

CONTROLLER_NAMES = ("dob", "dob-thesis", "pid", "pid-noi", "oracle")


def nominal_from_config(vehicle: VehicleConfig, ctrl: ControllerConfig) -> NominalModel:
    """Λn as configured: eq. 2.18 from the vehicle's attitude gains, the lag, or second order."""
    if ctrl.nominal_model == "lag":
        return first_order_lag(ctrl.lag_time_constant_s)
    if ctrl.nominal_model == "second-order":
        return second_order(ctrl.second_order_omega_rad_s, ctrl.second_order_zeta)
    return pid_attitude_loop(vehicle.inertia_pitch_kg_m2, vehicle.att_p_gain,
                             vehicle.att_i_gain, vehicle.att_d_gain)


def cascade_gains_from_config(ctrl: ControllerConfig,
                              xy_gains: tuple[float, float, float, float] | None = None) -> CascadeGains:
    """The cascade's gains and velocity limits (the MPC_* keys); ``xy_gains`` (position P,
    velocity P, I, D), when given, replaces the horizontal ones (the vehicle's own)."""
    xy = xy_gains if xy_gains is not None else (ctrl.mpc_xy_p, ctrl.mpc_xy_vel_p, ctrl.mpc_xy_vel_i,
                                                ctrl.mpc_xy_vel_d)
    return CascadeGains(
        xy_p=xy[0], xy_vel_p=xy[1], xy_vel_i=xy[2], xy_vel_d=xy[3], z_p=ctrl.mpc_z_p, z_vel_p=ctrl.mpc_z_vel_p,
        z_vel_i=ctrl.mpc_z_vel_i, z_vel_d=ctrl.mpc_z_vel_d,
        xy_vel_max_m_s=ctrl.xy_vel_max_m_s, z_vel_max_up_m_s=ctrl.z_vel_max_up_m_s,
        z_vel_max_dn_m_s=ctrl.z_vel_max_dn_m_s, vel_deriv_lpf_hz=ctrl.vel_deriv_lpf_hz,
    )


def limits_from_config(vehicle: VehicleConfig, ctrl: ControllerConfig, *,
                       hover_thrust_norm: float | None = None,
                       tilt_max_deg: float | None = None) -> ControlLimits:
    """The command limits.

    ``hover_thrust_norm`` is the vehicle's own (MOT_THST_HOVER / MPC_THR_HOVER): used
    unless the vehicle config fixes ``hover_thrust_norm``, else the hover thrust is
    derived from mass and motor thrust. ``tilt_max_deg`` is the vehicle's own limit
    (ATC_ANGLE_MAX / MPC_TILTMAX_AIR): it caps the commanded one, as the airframe's
    ``vehicle.tilt_max_deg`` does. ``ValueError`` for a vehicle value out of range.
    """
    tilt = min(ctrl.tilt_max_deg, vehicle.tilt_max_deg)
    if tilt_max_deg is not None:
        t = tilt_max_deg
        if isinstance(t, bool) or not (isinstance(t, int | float) and math.isfinite(t) and t > 0.0):
            raise ValueError(f"the vehicle's tilt limit must be a positive angle (deg), got {t!r}")
        tilt = min(tilt, float(t))
    return ControlLimits(
        hover_thrust_norm=vehicle.effective_hover_thrust_norm(hover_thrust_norm),
        tilt_max_deg=tilt,
        thrust_min_norm=ctrl.thrust_min_norm,
        thrust_max_norm=ctrl.thrust_max_norm,
        yaw_rate_max_deg_s=ctrl.yaw_rate_max_deg_s,
    )


def dob_spec_from_config(vehicle: VehicleConfig, ctrl: ControllerConfig, q_tau_s: float
                         ) -> DobSpec:
    """The observer as configured, at τ = ``q_tau_s`` (s)."""
    return DobSpec(
        nominal=nominal_from_config(vehicle, ctrl),
        q=QFilterSpec(q_tau_s, ctrl.q_a0, ctrl.q_a1),
        model_delay_s=ctrl.model_delay_s,
        analysis_delay_s=ctrl.analysis_delay_s,
        method=ctrl.discretization,
        blend_s=ctrl.dob_blend_s,
        margin=ctrl.hinf_margin,
    )


def make_controller(name: str, vehicle_cfg: VehicleConfig, ctrl_cfg: ControllerConfig,
                    dt_s: float, *, hover_thrust_norm: float | None = None,
                    tilt_max_deg: float | None = None,
                    xy_gains: tuple[float, float, float, float] | None = None) -> Controller:
    """Build one of :data:`CONTROLLER_NAMES` for period ``dt_s`` (s).

    ``hover_thrust_norm`` and ``tilt_max_deg`` are the vehicle's own values (its
    parameters), when known: see :func:`limits_from_config`. ``xy_gains`` are the
    vehicle's own horizontal position gains (position P, velocity P, I, D), which replace
    the config's ``mpc_xy_*`` (the caller decides, by ``position_gains``).

    Raises ``ValueError`` for an unknown name or a bad vehicle value,
    :class:`~hexdob_gcs.config.TauConfigError` (a ``ConfigError`` and a ``TauBelowBound``)
    when the configured τ is below the stability bound without ``ctrl.q_tau_override``,
    and ``ConfigError`` for a τ shorter than the period.
    """
    if name not in CONTROLLER_NAMES:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLER_NAMES)}")
    ctrl = ctrl_cfg
    tau = ctrl.effective_q_tau_s()
    if name == "dob":
        q_tau = tau
    elif name == "dob-thesis":
        q_tau = THESIS_TAU_S
    else:
        # Non-DOB controllers run the observer as a monitor at a safe τ.
        q_tau = max(tau, ctrl.tau_min_s(), 2.0 * dt_s) if not ctrl.q_tau_override else tau
    if q_tau < dt_s:
        raise ConfigError("controller.q_tau_s",
                          f"q_tau_s = {q_tau} s is shorter than the control period {dt_s} s; "
                          "use q_tau_s >= the period or a faster loop")
    gains = cascade_gains_from_config(ctrl, xy_gains)
    limits = limits_from_config(vehicle_cfg, ctrl, hover_thrust_norm=hover_thrust_norm,
                                tilt_max_deg=tilt_max_deg)
    dob = dob_spec_from_config(vehicle_cfg, ctrl, q_tau)
    try:
        return Controller(name, gains, dob, limits, dt_s, has_dob=name.startswith("dob"),
                          xy_integrator=(name != "pid-noi"), oracle=(name == "oracle"),
                          attitude_map=ctrl.attitude_map, q_tau_override=ctrl.q_tau_override)
    except TauBelowBound as exc:
        raise TauConfigError.wrap(exc) from None
