"""Acceleration disturbance observer (thesis ch. 4, with CONTROL.md's corrections).

Per horizontal NED axis::

    d̂ = Q·Λn⁻¹ · a_meas − Q · e^(−s·Td_model) · u_sent

- ``a_meas`` is the **measured inertial acceleration** (NED, gravity removed:
  ``VehicleState.accel_ned_m_s2``), never the measured attitude: a wind force moves the
  centre of mass without tilting the airframe, so only the acceleration sees it
  (CONTROL.md care 1).
- ``u_sent`` is the horizontal acceleration command **actually sent** after the tilt
  and thrust limits (care 4): d̂ then stays the estimate of what the plant did beyond
  the command, whatever the saturation did, and cannot wind up.
- ``Td_model`` (``model_delay_s``) is the part of the inner loop's pure delay the
  observer models. Discretely it is a delay line of the sent command at the control
  period, ``z^(−n)`` plus linear interpolation for the fraction of a period
  (:class:`~hexdob_gcs.control.lti.FractionalDelay`), so
  ``d̂ = Q·Λn⁻¹·a_meas − Q·z^(−n)·u_sent``. With ``model_delay_s = 0`` this is the
  thesis's observer, bit for bit.

Why model the delay: the real loop is ``Λp = Λn·e^(−s·Tp)``. Without a delay in the
command path the observer compares ``a`` with the *undelayed* command, so the whole
delay is model error, ``Δ = e^(−s·Tp) − 1`` (CONTROL.md: that is the case
``Td_model = 0``), and the small-gain test ``‖Δ·Q‖∞ < 1`` forces τ up with Tp. With the
identified delay put into the command path, ``Λn·e^(−s·Td_model)`` is the nominal model
and only the error of that model is left:
``Δ = e^(−s·(Tp − Td_model)) − 1`` for a delay error (``delay_s`` in the config is that
unmodelled remainder). A smaller Δ admits a smaller τ, i.e. a faster observer. The
outer loop still sees the whole delay; the full-loop check in
:mod:`hexdob_gcs.control.stability` is unchanged by this.

Why NED and not the thesis's attitude domain: the thesis undoes G (``Θ = G a``),
applies Λn⁻¹ to Θ and maps back with G⁻¹. With the same scalar Λn on roll and pitch
and G slowly varying compared to Q, ``G⁻¹ Λn⁻¹ G = Λn⁻¹``, so filtering the NED
acceleration directly is the same thing, and it works at any yaw (care 5).

Causality: at period k the observer uses ``a_meas(k)`` and the command sent in period
k − 1 (the one that produced it); the controller then sends ``u(k) = u_r(k) − d̂(k)``.
Both filters are discretised once per (model, τ, period) (Tustin by default) and stepped
by hand. Every switch (:meth:`AccelDOB.set_q`, :meth:`AccelDOB.set_model`,
:meth:`AccelDOB.set_period`) is bumpless: the new filters start in the steady state of
the last inputs, so d̂ does not jump.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from hexdob_gcs.control.lti import METHODS, DiscreteFilter, FractionalDelay, discretize
from hexdob_gcs.control.nominal import NominalModel
from hexdob_gcs.control.qfilter import QFilterSpec

FloatArray = NDArray[np.float64]

#: Sent commands the delay line always keeps (s), so a longer modelled delay switched in
#: later starts from the real command history.
COMMAND_HISTORY_S = 1.0


def _unit(g: float) -> float:
    """A DC gain within 1e-9 of one is one (keeps the unit-gain switch exact)."""
    return 1.0 if abs(g - 1.0) < 1e-9 else g


def check_model_delay(model_delay_s: float) -> float:
    """``model_delay_s`` as a float; ``ValueError`` unless finite and >= 0 (s)."""
    if not (isinstance(model_delay_s, int | float) and math.isfinite(model_delay_s)
            and model_delay_s >= 0.0):
        raise ValueError(f"model_delay_s must be a finite delay >= 0 s, got {model_delay_s!r}")
    return float(model_delay_s)


class AccelDOB:
    """Two-channel (NED x, y) acceleration DOB.

    Parameters
    ----------
    nominal : NominalModel
        Λn of the inner loop (without its delay).
    q : QFilterSpec
        The Q-filter (τ, a0, a1).
    dt_s : float
        Control period the filters are discretised at (s).
    method : {"tustin", "zoh"}
        Discretisation.
    channels : int
        Independent axes (2: NED x, y).
    model_delay_s : float
        Pure delay (s) the observer puts into its command path, ``Q·e^(−s·Td_model)``;
        0 is the thesis's observer.

    Raises
    ------
    ValueError
        Improper ``Q·Λn⁻¹`` (Λn of higher relative degree than Q), a bad period, method
        or delay.
    """

    def __init__(self, nominal: NominalModel, q: QFilterSpec, dt_s: float,
                 method: str = "tustin", channels: int = 2, *,
                 model_delay_s: float = 0.0) -> None:
        if method not in METHODS:
            raise ValueError(f"discretisation method {method!r} is not one of {', '.join(METHODS)}")
        self.method = method
        self.channels = channels
        self.frozen = False
        self._d_hat: tuple[float, ...] = (0.0,) * channels
        self._a_last: tuple[float, ...] = (0.0,) * channels
        self._install(nominal, q, dt_s, check_model_delay(model_delay_s), carry=None)

    # -- construction ----------------------------------------------------------------
    def _filters(self, nominal: NominalModel, q: QFilterSpec, dt_s: float
                 ) -> tuple[DiscreteFilter, DiscreteFilter]:
        if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a positive finite period, got {dt_s!r}")
        qtf = q.tf()
        qlinv = qtf * nominal.tf.inverse()
        if not qlinv.is_proper:
            raise ValueError(
                f"Q·Λn⁻¹ is improper: the Q-filter's relative degree (2) must be at least the "
                f"nominal model's ({nominal.relative_degree})"
            )
        return (DiscreteFilter(discretize(qlinv, dt_s, self.method), self.channels),
                DiscreteFilter(discretize(qtf, dt_s, self.method), self.channels))

    def _install(self, nominal: NominalModel, q: QFilterSpec, dt_s: float,
                 model_delay_s: float, carry: FractionalDelay | None) -> None:
        """Build everything first (may raise), then swap it in (nothing half-changed)."""
        f_accel, f_cmd = self._filters(nominal, q, dt_s)
        if carry is None:
            line = FractionalDelay(model_delay_s, dt_s, self.channels, COMMAND_HISTORY_S)
        else:
            line = carry.resampled(model_delay_s, dt_s)
        self.nominal = nominal
        self.q = q
        self._dt_s = float(dt_s)
        self._f_accel, self._f_cmd, self._line = f_accel, f_cmd, line

    def _switch(self, nominal: NominalModel, q: QFilterSpec, dt_s: float,
                model_delay_s: float) -> None:
        """Swap in new filters, started in the steady state of the last inputs.

        The accel filter starts at the steady state of the last measured acceleration
        (output ``g_a·a_last``) and the command filter at that of
        ``(g_a·a_last − d̂)/g_q`` (``g`` the DC gains, 1 for the forms of
        :mod:`~hexdob_gcs.control.nominal`), so the output is d̂ now and moves to the
        new estimate through Q, smoothly.
        """
        d = self._d_hat
        self._install(nominal, q, dt_s, model_delay_s, carry=self._line)
        g_a = _unit(self._f_accel.model.dc_gain())
        g_q = _unit(self._f_cmd.model.dc_gain())
        a_last = np.array(self._a_last)
        self._f_accel.reset(a_last)
        self._f_cmd.reset((g_a * a_last - np.array(d)) / g_q)
        self._d_hat = d

    # -- getters ---------------------------------------------------------------------
    @property
    def d_hat(self) -> FloatArray:
        """The latest estimate (m/s², NED), a copy."""
        return np.array(self._d_hat)

    @property
    def tau_s(self) -> float:
        """Q-filter time constant (s)."""
        return self.q.tau_s

    @property
    def dt_s(self) -> float:
        """Period the filters are discretised at (s)."""
        return self._dt_s

    @property
    def model_delay_s(self) -> float:
        """Pure delay modelled in the command path (s)."""
        return self._line.delay_s

    # -- switches --------------------------------------------------------------------
    def set_q(self, q: QFilterSpec) -> None:
        """Change the Q-filter without a jump in d̂ (see :meth:`_switch`)."""
        self._switch(self.nominal, q, self._dt_s, self._line.delay_s)

    def set_model(self, nominal: NominalModel, q: QFilterSpec | None = None,
                  model_delay_s: float | None = None) -> None:
        """Switch Λn (and optionally Q and the modelled delay) without a jump in d̂.

        The delay line keeps the command history, resampled to the new delay.
        """
        delay = self._line.delay_s if model_delay_s is None else check_model_delay(model_delay_s)
        self._switch(nominal, self.q if q is None else q, self._dt_s, delay)

    def set_period(self, dt_s: float) -> None:
        """Re-discretise every filter and the delay line for period ``dt_s`` (s), bumplessly."""
        self._switch(self.nominal, self.q, dt_s, self._line.delay_s)

    def reset(self) -> None:
        """Zero both filter states, the command history and the estimate."""
        self._f_accel.reset(None)
        self._f_cmd.reset(None)
        self._line.reset(None)
        self._d_hat = (0.0,) * self.channels
        self._a_last = (0.0,) * self.channels

    # -- the period ------------------------------------------------------------------
    def update(self, accel_meas_m_s2: FloatArray, u_sent_prev_m_s2: FloatArray) -> FloatArray:
        """One period: measured NED acceleration now, command sent last period → d̂.

        When :attr:`frozen` the filters do not advance and the last d̂ is returned (the
        watchdog uses this while telemetry is stale or the vehicle is held level).
        Non-finite input raises ``ValueError`` before any state changes.
        """
        if self.frozen:
            return np.array(self._d_hat)
        a = np.array(accel_meas_m_s2, dtype=float)
        u = np.array(u_sent_prev_m_s2, dtype=float)
        if a.shape != (self.channels,) or u.shape != (self.channels,):
            raise ValueError(f"DOB inputs must be {self.channels} numbers each, got "
                             f"{a.shape} and {u.shape}")
        if not (np.isfinite(a).all() and np.isfinite(u).all()):
            raise ValueError(f"DOB inputs must be finite, got accel {a} and command {u}")
        return np.array(self._advance(tuple(a.tolist()), tuple(u.tolist())))

    def update_floats(self, accel_meas_m_s2: tuple[float, ...],
                      u_sent_prev_m_s2: tuple[float, ...]) -> tuple[float, ...]:
        """:meth:`update` on plain floats (the controller's path): d̂ as a tuple (m/s², NED).

        ``accel_meas_m_s2`` and ``u_sent_prev_m_s2`` are tuples of ``channels`` floats;
        a non-finite one still raises ``ValueError`` before any state changes (checked
        by one sum, the full check only when that sum is not finite).
        """
        if self.frozen:
            return self._d_hat
        if not math.isfinite(sum(accel_meas_m_s2) + sum(u_sent_prev_m_s2)):
            return tuple(self.update(np.array(accel_meas_m_s2), np.array(u_sent_prev_m_s2)).tolist())
        return self._advance(accel_meas_m_s2, u_sent_prev_m_s2)

    def _advance(self, a: tuple[float, ...], u: tuple[float, ...]) -> tuple[float, ...]:
        """Step both filters and the delay line with checked inputs."""
        self._a_last = a
        ya = self._f_accel.step_floats(a)
        yq = self._f_cmd.step_floats(self._line.step_floats(u))
        if len(ya) == 2 and len(yq) == 2:  # NED x, y: the common case, unrolled
            d: tuple[float, ...] = (ya[0] - yq[0], ya[1] - yq[1])
        else:
            d = tuple([x - y for x, y in zip(ya, yq, strict=True)])
        self._d_hat = d
        return d
