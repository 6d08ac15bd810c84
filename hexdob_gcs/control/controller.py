"""The controller the app flies: PX4-like cascade, with or without the acceleration DOB.

One period (:meth:`Controller.update`)::

    u_r  = cascade(position, velocity)                      (m/s², NED x, y)
    d̂    = DOB(a_meas(k), u_sent(k−1))                      (previous command)
    u    = u_r − β·d̂            β ramps 0↔1 on enable/disable (bumpless)
    sent = limit(u, a_z)        tilt and thrust limits, vertical first
    sent = limit(sent ⊕ exc)    identification only: the attitude offset of
                                :meth:`Controller.set_excitation`, limited again
    target = exact (or small-angle) map of ``sent`` to quaternion + normalized thrust

and the DOB is told ``sent``, never the unclamped ``u`` (no wind-up).

PX4 PositionControl style: the controller is built from plain values
(:class:`~hexdob_gcs.control.position.CascadeGains`, :class:`DobSpec`,
:class:`ControlLimits`), changed at run time by setters (:meth:`Controller.set_q_tau`,
:meth:`Controller.set_model`, :meth:`Controller.set_period`, the DOB switches), stepped by
:meth:`Controller.update` and read by getters. It knows nothing of the app's config
files: ``hexdob_gcs.named_controllers.make_controller`` builds the named controllers
(``"dob"``, ``"dob-thesis"``, ``"pid"``, ``"pid-noi"``, ``"oracle"``) from them.

Pure: numpy/scipy only, no clocks; NaN or infinite inputs raise ``ValueError`` before
any state changes, and every target returned is finite and within the limits.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from hexdob_gcs.control.attitude_map import (
    attitude_from_accel,
    attitude_from_accel_floats,
    attitude_small_angle,
    attitude_small_angle_floats,
    g_matrix,
    limit_accel,
    limit_accel_floats,
    limit_constants,
)
from hexdob_gcs.control.dob import AccelDOB, check_model_delay
from hexdob_gcs.control.lti import METHODS
from hexdob_gcs.control.nominal import NominalModel
from hexdob_gcs.control.position import CascadeGains, PositionCascade, YawSlew
from hexdob_gcs.control.qfilter import QFilterSpec
from hexdob_gcs.control.stability import (
    TauBelowBound,
    outer_loop_tf,
    tau_min_delay,
    tau_min_full_loop,
)
from hexdob_gcs.frames import GRAVITY_M_S2, quat_from_euler, quat_to_dcm, yaw_from_quat
from hexdob_gcs.types import AttitudeTarget, ControlDiagnostics, Setpoint, VehicleState

#: Acceleration → attitude maps :class:`Controller` accepts.
ATTITUDE_MAPS = ("exact", "small-angle")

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


def _finite3(name: str, v: Any) -> tuple[float, float, float]:
    """:func:`_finite_vec` for 3 numbers, as a tuple of floats (the period's fast path)."""
    try:
        x0, x1, x2 = v
        t = (float(x0), float(x1), float(x2))
    except (TypeError, ValueError):
        t = None
    # one sum sees any NaN/inf (the full check also runs when finite values overflow it)
    if t is None or not math.isfinite(t[0] + t[1] + t[2]):
        y0, y1, y2 = _finite_vec(name, v, 3).tolist()  # raises with the message, or all finite
        t = (y0, y1, y2)
    return t


def _finite4(name: str, v: Any) -> tuple[float, float, float, float]:
    """:func:`_finite_vec` for 4 numbers, as a tuple of floats."""
    try:
        x0, x1, x2, x3 = v
        t = (float(x0), float(x1), float(x2), float(x3))
    except (TypeError, ValueError):
        t = None
    if t is None or not math.isfinite(t[0] + t[1] + t[2] + t[3]):
        y0, y1, y2, y3 = _finite_vec(name, v, 4).tolist()
        t = (y0, y1, y2, y3)
    return t


def _finite(name: str, v: object, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    x = float(v)
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise ValueError(f"{name} = {x!r} must be {'>' if lo_open else '>='} {lo}")
    if hi is not None and x > hi:
        raise ValueError(f"{name} = {x!r} must be <= {hi}")
    return x


@dataclass(frozen=True)
class DobSpec:
    """The observer and its τ checks, as plain values.

    Attributes
    ----------
    nominal : NominalModel
        Λn, the inner loop without its delay.
    q : QFilterSpec
        Q-filter (τ, a0, a1); ``q.tau_s`` is the τ the controller starts with.
    model_delay_s : float
        Pure delay (s) the observer models in its command path (0: thesis form).
    analysis_delay_s : float
        Unmodelled delay Td (s) of ``Δ = e^(−s·Td) − 1`` the τ checks use.
    method : {"tustin", "zoh"}
        Discretisation of the observer's filters.
    blend_s : float
        Ramp time (s) of the DOB correction on enable/disable (0: switch at once).
    margin : float
        The ‖Δ·Q‖∞ bound that τ recommendations for this observer keep, in (0, 1)
        (an in-flight identification proposes τ for it).
    """

    nominal: NominalModel
    q: QFilterSpec
    model_delay_s: float = 0.0
    analysis_delay_s: float = 0.1
    method: str = "tustin"
    blend_s: float = 0.5
    margin: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.nominal, NominalModel):
            raise ValueError(f"nominal must be a NominalModel, got {type(self.nominal).__name__}")
        if not isinstance(self.q, QFilterSpec):
            raise ValueError(f"q must be a QFilterSpec, got {type(self.q).__name__}")
        check_model_delay(self.model_delay_s)
        _finite("analysis_delay_s", self.analysis_delay_s, 0.0)
        _finite("blend_s", self.blend_s, 0.0)
        if not (math.isfinite(self.margin) and 0.0 < self.margin < 1.0):
            raise ValueError(f"margin must be in (0, 1), got {self.margin!r}")
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r} is not one of {', '.join(METHODS)}")


@dataclass(frozen=True)
class ControlLimits:
    """What the controller may command (PX4 names in brackets).

    Attributes
    ----------
    hover_thrust_norm : float
        Normalized thrust that balances gravity, in (0, 1) [MPC_THR_HOVER].
    tilt_max_deg : float
        Commanded tilt limit (deg), in (0, 90) [MPC_TILTMAX_AIR].
    thrust_min_norm, thrust_max_norm : float
        Normalized thrust range, ``0 <= min < max <= 1`` [MPC_THR_MIN, MPC_THR_MAX].
    yaw_rate_max_deg_s : float
        Slew limit of the yaw setpoint (deg/s), > 0.
    """

    hover_thrust_norm: float
    tilt_max_deg: float = 35.0
    thrust_min_norm: float = 0.12
    thrust_max_norm: float = 1.0
    yaw_rate_max_deg_s: float = 90.0

    def __post_init__(self) -> None:
        _finite("hover_thrust_norm", self.hover_thrust_norm, 0.0, 1.0, lo_open=True)
        _finite("tilt_max_deg", self.tilt_max_deg, 0.0, 89.0, lo_open=True)
        _finite("thrust_min_norm", self.thrust_min_norm, 0.0, 1.0)
        _finite("thrust_max_norm", self.thrust_max_norm, 0.0, 1.0, lo_open=True)
        _finite("yaw_rate_max_deg_s", self.yaw_rate_max_deg_s, 0.0, lo_open=True)
        if self.thrust_min_norm >= self.thrust_max_norm:
            raise ValueError(f"thrust_min_norm = {self.thrust_min_norm} must be below "
                             f"thrust_max_norm = {self.thrust_max_norm}")


class Controller:
    """A position controller producing attitude targets (see module docstring).

    Parameters
    ----------
    name : str
        Label (``"dob"``, ``"pid"``, …) for logs and screens.
    gains : CascadeGains
        Position/velocity cascade (PX4 MPC_* values).
    dob : DobSpec
        Observer (Λn, Q and its τ, modelled delay, discretisation, blend) and the
        analysis delay of the τ checks.
    limits : ControlLimits
        Hover thrust, tilt, thrust range, yaw rate.
    dt_s : float
        Control period (s) the observer is discretised for (:meth:`set_period`).
    has_dob : bool
        The DOB correction can be applied; otherwise the observer only monitors.
    xy_integrator : bool
        Horizontal velocity integrator on (``"pid-noi"`` has it off).
    oracle : bool
        Feed :meth:`set_disturbance_feedforward` forward instead of d̂.
    attitude_map : {"exact", "small-angle"}
        Acceleration → attitude map.
    q_tau_override : bool
        Accept a starting τ below the small-gain bound (with a ``RuntimeWarning``).

    Raises
    ------
    TauBelowBound
        ``dob.q.tau_s`` below the bound for ``dob.analysis_delay_s`` without override.
    ValueError
        A bad period, τ shorter than it, or an observer that cannot be built.
    """

    def __init__(self, name: str, gains: CascadeGains, dob: DobSpec, limits: ControlLimits,
                 dt_s: float, *, has_dob: bool, xy_integrator: bool = True,
                 oracle: bool = False, attitude_map: str = "exact",
                 q_tau_override: bool = False) -> None:
        if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a positive period, got {dt_s!r}")
        if attitude_map not in ATTITUDE_MAPS:
            raise ValueError(f"attitude_map {attitude_map!r} is not one of {', '.join(ATTITUDE_MAPS)}")
        self.name = name
        self._dt_s = float(dt_s)
        self.has_dob = has_dob
        self.is_oracle = oracle
        self._gains = gains
        self._limits = limits
        self._q_a0 = dob.q.a0
        self._q_a1 = dob.q.a1
        self._blend_s = dob.blend_s
        self._analysis_delay_s = float(dob.analysis_delay_s)
        self._margin = float(dob.margin)
        self._tilt_max_rad = math.radians(limits.tilt_max_deg)
        self._tau_min_s = tau_min_delay(self._analysis_delay_s, dob.q.a0, dob.q.a1)
        self._cascade = PositionCascade(gains, xy_integrator=xy_integrator)
        self._xy_integrator = xy_integrator
        self._yaw = YawSlew(math.radians(limits.yaw_rate_max_deg_s))
        q_tau_s = dob.q.tau_s
        self._check_tau(q_tau_s, q_tau_override, full_loop=False)
        self._dob = AccelDOB(dob.nominal, dob.q, self._dt_s, dob.method,
                             model_delay_s=dob.model_delay_s)
        if has_dob:
            self._warn_full_loop(q_tau_s)
        self._map = attitude_small_angle if attitude_map == "small-angle" else attitude_from_accel
        self._map_floats = (attitude_small_angle_floats if attitude_map == "small-angle"
                            else attitude_from_accel_floats)
        self._f_min, self._f_max, self._tan_tilt = limit_constants(
            limits.hover_thrust_norm, self._tilt_max_rad, limits.thrust_min_norm,
            limits.thrust_max_norm)
        self._dob_enabled = has_dob
        self._user_frozen = False
        self._hold_frozen = False
        self._ff: tuple[float, float] | None = None
        self._exc: tuple[float, float] | None = None
        self._hand_back: tuple[float, float] | None = None
        self.reset()

    # -- getters --------------------------------------------------------------------
    @property
    def dob_enabled(self) -> bool:
        """Whether the DOB correction is (being ramped) on."""
        return self._dob_enabled

    @property
    def dt_s(self) -> float:
        """Control period (s) the observer is discretised for."""
        return self._dt_s

    @property
    def q_tau_s(self) -> float:
        """Current Q-filter time constant (s)."""
        return self._dob.tau_s

    @property
    def model_delay_s(self) -> float:
        """Pure delay (s) the observer models in its command path."""
        return self._dob.model_delay_s

    @property
    def margin(self) -> float:
        """The ‖Δ·Q‖∞ bound τ recommendations keep (:attr:`DobSpec.margin`)."""
        return self._margin

    @property
    def analysis_delay_s(self) -> float:
        """Unmodelled delay Td (s) the τ checks use (``Δ = e^(−s·Td) − 1``)."""
        return self._analysis_delay_s

    @property
    def nominal(self) -> NominalModel:
        """The observer's nominal model Λn."""
        return self._dob.nominal

    @property
    def hover_thrust_norm(self) -> float:
        """Normalized hover thrust the thrust map and :meth:`hold_level` use."""
        return self._limits.hover_thrust_norm

    @property
    def tilt_max_deg(self) -> float:
        """Commanded tilt limit (deg)."""
        return self._limits.tilt_max_deg

    @property
    def limits(self) -> ControlLimits:
        """All the command limits."""
        return self._limits

    @property
    def gains(self) -> CascadeGains:
        """The cascade's gains."""
        return self._gains

    @property
    def tau_min_s(self) -> float:
        """Smallest stable τ (s) for the analysis delay (small-gain bound)."""
        return self._tau_min_s

    @property
    def tau_min_full_loop_s(self) -> float:
        """Smallest τ (s) with ‖Δ·T‖∞ < 1 once the outer position loop is closed.

        Tighter than :attr:`tau_min_s` (the thesis's ‖Δ·Q‖∞ test, which ignores the
        outer loop); a τ between the two is accepted with a ``RuntimeWarning``.
        """
        g = self._gains
        outer = outer_loop_tf(g.xy_p, g.xy_vel_p, g.xy_vel_i if self._xy_integrator else 0.0,
                              g.xy_vel_d, g.vel_deriv_lpf_hz)
        return tau_min_full_loop(self._analysis_delay_s, self._dob.nominal.tf, outer,
                                 self._q_a0, self._q_a1, model_delay_s=self._dob.model_delay_s)

    @property
    def excitation_rad(self) -> tuple[float, float]:
        """The attitude excitation added to the commands (roll, pitch; rad), (0, 0) if none."""
        return self._exc if self._exc is not None else (0.0, 0.0)

    @property
    def d_hat_m_s2(self) -> tuple[float, float]:
        """Latest disturbance estimate (NED x, y; m/s²)."""
        d = self._dob.d_hat
        return float(d[0]), float(d[1])

    def new_observer(self) -> AccelDOB:
        """A fresh observer built like this controller's own, zero state.

        Same Λn, modelled delay, Q (at the current τ), period and discretisation (the
        bench runs one as a shadow to record d̂ while the correction is off).
        """
        return AccelDOB(self._dob.nominal, self._dob.q, self._dt_s, self._dob.method,
                        model_delay_s=self._dob.model_delay_s)

    # -- setters ----------------------------------------------------------------------
    def _warn_full_loop(self, tau_s: float) -> None:
        bound = self.tau_min_full_loop_s
        if tau_s < bound:
            warnings.warn(
                f"q_tau_s = {tau_s:.4g} s passes the ||dQ||inf test but is below the "
                f"full-loop bound {bound:.4f} s (outer position loop closed): expect a "
                "poorly damped or unstable loop", RuntimeWarning, stacklevel=3)

    def _check_tau(self, tau_s: float, override: bool, full_loop: bool = True, *,
                   tau_min_s: float | None = None, delay_s: float | None = None,
                   dt_s: float | None = None) -> None:
        """Refuse a τ that is not a time, is shorter than the period, or is below the bound.

        ``tau_min_s``/``delay_s``/``dt_s`` check against values about to be switched in
        (default: the current ones). Raises before anything changed.
        """
        if isinstance(tau_s, bool) or not (isinstance(tau_s, int | float)
                                           and math.isfinite(tau_s) and tau_s > 0.0):
            raise ValueError(f"q_tau_s must be a positive finite time, got {tau_s!r}")
        dt = self._dt_s if dt_s is None else dt_s
        bound = self._tau_min_s if tau_min_s is None else tau_min_s
        delay = self._analysis_delay_s if delay_s is None else delay_s
        if tau_s < dt:
            raise ValueError(
                f"q_tau_s = {tau_s} s is shorter than the control period {dt} s"
            )
        if tau_s < bound:
            err = TauBelowBound(tau_s, bound, delay)
            if not override:
                raise err
            warnings.warn(f"override accepted: {err}", RuntimeWarning, stacklevel=3)
        elif full_loop and self.has_dob:
            self._warn_full_loop(tau_s)

    def set_q_tau(self, tau_s: float, override: bool = False) -> None:
        """Change τ live, bumplessly; raises :class:`TauBelowBound` (``bound_s``) unless ``override``."""
        self._check_tau(tau_s, override)
        self._dob.set_q(QFilterSpec(tau_s, self._q_a0, self._q_a1))

    def set_model(self, nominal: NominalModel, model_delay_s: float, q_tau_s: float, *,
                  analysis_delay_s: float | None = None, override: bool = False) -> None:
        """Switch the observer to another model (e.g. the one fitted after take-off).

        Bumpless: the new filters start in the steady state of the last inputs, so d̂
        (and the command) does not jump; the command history is carried over to the new
        delay line. Everything is checked before anything changes.

        Parameters
        ----------
        nominal : NominalModel
            The new Λn (without its delay).
        model_delay_s : float
            Pure delay (s) the observer models in its command path.
        q_tau_s : float
            New Q-filter τ (s); a0, a1 are kept.
        analysis_delay_s : float, optional
            New unmodelled delay Td (s) for the τ checks (default: keep the current one).
        override : bool
            Accept a τ below the bound for the (new) analysis delay, with a warning.

        Raises
        ------
        TauBelowBound
            ``q_tau_s`` below the small-gain bound for the analysis delay (no override).
        ValueError
            A bad model (improper ``Q·Λn⁻¹``, unstable), delay or τ.
        """
        if not isinstance(nominal, NominalModel):
            raise ValueError(f"nominal must be a NominalModel, got {type(nominal).__name__}")
        delay_model = check_model_delay(model_delay_s)
        delay_an = (self._analysis_delay_s if analysis_delay_s is None
                    else _finite("analysis_delay_s", analysis_delay_s, 0.0))
        tau_min = tau_min_delay(delay_an, self._q_a0, self._q_a1)
        self._check_tau(q_tau_s, override, full_loop=False, tau_min_s=tau_min, delay_s=delay_an)
        q = QFilterSpec(float(q_tau_s), self._q_a0, self._q_a1)
        self._dob.set_model(nominal, q, delay_model)  # raises on a bad model, state kept
        self._analysis_delay_s = delay_an
        self._tau_min_s = tau_min
        if self.has_dob and q.tau_s >= tau_min:
            self._warn_full_loop(q.tau_s)

    def set_period(self, dt_s: float) -> None:
        """Re-discretise the observer (filters and delay line) for period ``dt_s`` (s).

        Bumpless, like :meth:`set_q_tau`. For a loop whose real rate (the vehicle's
        telemetry) differs from the configured one. Raises ``ValueError`` for a period
        that is not positive and finite or longer than τ.
        """
        if isinstance(dt_s, bool) or not (isinstance(dt_s, int | float) and math.isfinite(dt_s)
                                          and dt_s > 0.0):
            raise ValueError(f"dt_s must be a positive finite period, got {dt_s!r}")
        if self.q_tau_s < dt_s:
            raise ValueError(f"q_tau_s = {self.q_tau_s} s is shorter than the control period "
                             f"{dt_s} s: raise q_tau_s first")
        self._dob.set_period(float(dt_s))
        self._dt_s = float(dt_s)

    def set_dob_enabled(self, enabled: bool) -> None:
        """Switch the DOB correction on or off, ramped over ``DobSpec.blend_s`` (no jump)."""
        if enabled and not self.has_dob:
            raise ValueError(f"controller {self.name!r} has no DOB to enable")
        self._dob_enabled = bool(enabled)

    def set_dob_hand_back(self, accel_ned_m_s2: tuple[float, float] | None) -> None:
        """When the DOB is next ramped out, hand ``accel_ned_m_s2`` (NED x, y; m/s²: the
        disturbance it was cancelling, e.g. a slow mean of d̂) to the position loop's
        integrator, in proportion to the ramp: the reverse of the bleed on enable, so the
        cascade holds the wind at once instead of winding up again (seen: 0.36 m RMS for
        seconds after the DOB went off in a steady 5 m/s wind). ``None`` cancels it.

        Raises ``ValueError`` for a non-finite value; a controller whose DOB is off and
        not ramping keeps it for its next ramp-out."""
        if accel_ned_m_s2 is None:
            self._hand_back = None
            return
        x, y = _finite_vec("DOB hand-back", accel_ned_m_s2, 2).tolist()
        self._hand_back = (x, y)

    def set_dob_frozen(self, frozen: bool) -> None:
        """Watchdog: stop (or resume) integrating d̂; the last d̂ is held meanwhile."""
        self._user_frozen = bool(frozen)
        self._dob.frozen = self._user_frozen or self._hold_frozen

    def set_excitation(self, roll_rad: float, pitch_rad: float) -> None:
        """Add an identification excitation to the attitude target from the next period on.

        ``roll_rad`` and ``pitch_rad`` (rad) are offsets on the target's ZYX roll and pitch:
        the closed-loop command is mapped to its attitude, the offsets are added there, and
        the sum is mapped back to the horizontal acceleration it commands at the same
        vertical specific force and heading (exactly, for either map). That acceleration
        then goes through the tilt and thrust limits like any command, so the target sent
        is the offset attitude whenever the limits allow (the offset is scaled down with
        the rest when they do not), and **the DOB is told that command** (what was sent,
        CONTROL.md care 4): d̂ keeps estimating the disturbance alone and cannot wind up
        on the excitation. The position loop keeps running on its own command (its
        anti-windup sees the command without the offset). ``(0, 0)`` stops it; so do
        :meth:`reset` and engaging again.

        Raises ``ValueError`` for a non-finite offset or one of the tilt limit or more.
        """
        r = _finite("excitation roll_rad", roll_rad)
        p = _finite("excitation pitch_rad", pitch_rad)
        if math.hypot(r, p) >= self._tilt_max_rad:
            raise ValueError(f"excitation of {math.degrees(math.hypot(r, p)):.2f} deg reaches the tilt "
                             f"limit {self._limits.tilt_max_deg} deg")
        self._exc = (r, p) if (r != 0.0 or p != 0.0) else None

    def _excited(self, sent: np.ndarray, yaw_sp: float) -> tuple[np.ndarray, bool, bool]:
        """``sent`` with the excitation's attitude offset, limited: (accel NED, tilt
        limited, thrust limited)."""
        assert self._exc is not None
        hover = self._limits.hover_thrust_norm
        base = self._map((float(sent[0]), float(sent[1]), float(sent[2])), yaw_sp, hover)
        roll = base.roll_rad + self._exc[0]
        pitch = base.pitch_rad + self._exc[1]
        f_up = GRAVITY_M_S2 - float(sent[2])
        if self._map is attitude_small_angle:
            a_xy = g_matrix(f_up, yaw_sp) @ np.array([roll, pitch])
            ax, ay = float(a_xy[0]), float(a_xy[1])
        else:
            # body z (down) of the offset attitude, in NED; the exact map tilts the thrust
            # along −z_b with the same vertical specific force
            z = quat_to_dcm(quat_from_euler(roll, pitch, yaw_sp))[:, 2]
            cz = max(float(z[2]), 1e-6)
            ax, ay = -f_up * float(z[0]) / cz, -f_up * float(z[1]) / cz
        lim = limit_accel((ax, ay, float(sent[2])), hover, self._tilt_max_rad,
                          self._limits.thrust_min_norm, self._limits.thrust_max_norm)
        return np.array(lim.accel_ned_m_s2), lim.tilt_saturated, lim.thrust_saturated

    def set_disturbance_feedforward(self, accel_ned_m_s2: tuple[float, float] | None) -> None:
        """Oracle only: the true disturbance (equivalent accel, NED x, y; m/s²) to cancel."""
        if accel_ned_m_s2 is None:
            self._ff = None
            return
        try:
            x0, x1 = accel_ned_m_s2
            ff: tuple[float, float] | None = (float(x0), float(x1))
        except (TypeError, ValueError):
            ff = None
        if ff is None or not math.isfinite(ff[0] + ff[1]):
            y0, y1 = _finite_vec("disturbance feedforward", accel_ned_m_s2, 2).tolist()
            ff = (y0, y1)
        self._ff = ff

    def reset(self) -> None:
        """Forget all dynamic state: integrators, derivative, DOB, blend, yaw slew."""
        self._cascade.reset()
        self._dob.reset()
        self._yaw.reset(None)
        self._u_sent = (0.0, 0.0)
        self._blend = 1.0 if self._dob_enabled else 0.0
        self._exc = None
        self._hand_back = None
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
        self._u_sent = (0.0, 0.0)
        self._yaw.reset(yaw)
        qd = quat_from_euler(0.0, 0.0, yaw)
        return AttitudeTarget((float(qd[0]), float(qd[1]), float(qd[2]), float(qd[3])),
                              float(self.hover_thrust_norm), 0.0, 0.0, float(yaw))

    # -- the period ---------------------------------------------------------------------
    # layout: hot path: the float-path controller update, once per control period; its stages
    # stay inline on plain floats (a call per stage is a measurable share of an engine period)
    def update(self, dt_s: float, state: VehicleState, setpoint: Setpoint
               ) -> tuple[AttitudeTarget, ControlDiagnostics]:
        """One control period; raises ``ValueError`` on NaN/inf input (state unchanged).

        ``dt_s`` (s) drives the integrators, the derivative and the ramps (capped at
        :data:`MAX_INTEGRATION_DT_S`); the DOB filters are discretised for the period
        of :attr:`dt_s` and advance one step per call, so call this at that rate
        (jitter of a few ms is harmless; :meth:`set_period` when the rate differs).
        """
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a positive finite period, got {dt_s!r}")
        # Plain floats throughout: numpy's per-call cost on 2- and 3-vectors would be most
        # of the period. Every input is checked before any state changes.
        pos = _finite3("state.position_ned_m", state.position_ned_m)
        vel = _finite3("state.velocity_ned_m_s", state.velocity_ned_m_s)
        w, x, y, z = _finite4("state.q_wxyz", state.q_wxyz)
        n2 = w * w + x * x + y * y + z * z
        if n2 < 1e-12:
            raise ValueError("state.q_wxyz is a zero quaternion")
        acc_meas = _finite3("state.accel_ned_m_s2", state.accel_ned_m_s2)
        pos_sp = _finite3("setpoint.position_ned_m", setpoint.position_ned_m)
        vel_ff = _finite3("setpoint.velocity_ned_m_s", setpoint.velocity_ned_m_s)
        acc_ff = _finite3("setpoint.accel_ned_m_s2", setpoint.accel_ned_m_s2)
        yaw_sp_req = float(setpoint.yaw_rad)
        if not math.isfinite(yaw_sp_req):
            raise ValueError(f"setpoint.yaw_rad must be finite, got {setpoint.yaw_rad!r}")
        dt = min(float(dt_s), MAX_INTEGRATION_DT_S)

        # Coming back from a hold: resume the observer unless the watchdog froze it.
        if self._hold_frozen:
            self._hold_frozen = False
            self._dob.frozen = self._user_frozen

        cascade = self._cascade
        (u_rx, u_ry, a_z), _, vel_err = cascade.update_floats(dt, pos, vel, pos_sp, vel_ff, acc_ff)
        d_hat = self._dob.update_floats((acc_meas[0], acc_meas[1]), self._u_sent)

        target_blend = 1.0 if self._dob_enabled else 0.0
        blend_s = self._blend_s
        blend_old = self._blend
        if blend_s <= 0.0:
            self._blend = target_blend
        else:
            step = dt / blend_s
            self._blend += max(-step, min(step, target_blend - self._blend))
        blend = self._blend
        if blend > blend_old and not self.is_oracle:
            # Hand the wind over from the integrator to the DOB: while PID flew alone its
            # integrator wound up to cancel the wind; left there, it and the ramping DOB
            # cancel the wind twice (a 0.9 m excursion in a constant 2 m/s² wind, linear
            # axis sim). Bleed it in proportion to the ramp, so it reaches zero as the DOB
            # takes the full correction. Disabling hands nothing back: the integrator winds
            # up again, as PID alone would.
            cascade.bleed_xy_integrator((blend - blend_old) / (1.0 - blend_old))
        elif blend < blend_old and self._hand_back is not None:
            hb, f = self._hand_back, blend_old - blend  # set_dob_hand_back: the wind to the integrator
            cascade.shift_xy_integrator(-f * hb[0], -f * hb[1])
            if blend <= 0.0:
                self._hand_back = None
        d_report: tuple[float, ...]
        if self.is_oracle:
            d_report = self._ff if self._ff is not None else (0.0, 0.0)
            ux, uy = u_rx - d_report[0], u_ry - d_report[1]
        else:
            d_report = d_hat
            ux, uy = u_rx - blend * d_hat[0], u_ry - blend * d_hat[1]

        limits = self._limits
        sx, sy, sz, tilt_sat, thrust_sat = limit_accel_floats(ux, uy, a_z, self._f_min,
                                                              self._f_max, self._tan_tilt)
        f_up = GRAVITY_M_S2 - sz
        f_up_wanted = GRAVITY_M_S2 - a_z
        cascade.integrate_floats(dt, vel_err, (ux, uy), (sx, sy),
                                 thrust_low=f_up_wanted < f_up - 1e-12,
                                 thrust_high=f_up_wanted > f_up + 1e-12)

        yaw_now = math.atan2(2.0 * (w * z + x * y), n2 - 2.0 * (y * y + z * z))
        yaw_sp = self._yaw.update(dt, yaw_sp_req, yaw_now)
        if self._exc is not None:
            sent, exc_tilt_sat, exc_thrust_sat = self._excited(np.array([sx, sy, sz]), yaw_sp)
            sx, sy, sz = (float(v) for v in sent)
            tilt_sat = tilt_sat or exc_tilt_sat
            thrust_sat = thrust_sat or exc_thrust_sat
        q_t, thrust_map, roll, pitch, yaw, tilt = self._map_floats(sx, sy, sz, yaw_sp,
                                                                   limits.hover_thrust_norm)
        thrust = min(max(thrust_map, limits.thrust_min_norm), limits.thrust_max_norm)
        thrust_sat = thrust_sat or thrust != thrust_map
        self._u_sent = (sx, sy)

        # defensive: never pass NaN on (one sum sees any; the full check names it)
        if (not math.isfinite(q_t[0] + q_t[1] + q_t[2] + q_t[3] + thrust + roll + pitch + yaw)
                and not all(math.isfinite(v) for v in (*q_t, thrust, roll, pitch, yaw))):
            raise ValueError("controller produced a non-finite target "
                                 f"{AttitudeTarget(q_t, thrust, roll, pitch, yaw)}")
        target = AttitudeTarget(q_t, thrust, roll, pitch, yaw)
        diag = ControlDiagnostics(  # positional (cheaper): the fields in their order
            (u_rx, u_ry),  # u_r_m_s2
            (sx, sy),  # u_m_s2
            (d_report[0], d_report[1]),  # d_hat_m_s2
            math.degrees(tilt),  # tilt_deg
            thrust,  # thrust_norm
            tilt_sat,  # tilt_saturated
            thrust_sat,  # thrust_saturated
            self._dob_enabled,  # dob_enabled
        )
        return target, diag
