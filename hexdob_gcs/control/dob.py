"""Acceleration disturbance observer (thesis ch. 4, with CONTROL.md's corrections).

Per horizontal NED axis::

    d̂ = Q·Λn⁻¹ · a_meas − Q · u_sent

- ``a_meas`` is the **measured inertial acceleration** (NED, gravity removed:
  ``VehicleState.accel_ned_m_s2``), never the measured attitude: a wind force moves the
  centre of mass without tilting the airframe, so only the acceleration sees it
  (CONTROL.md care 1).
- ``u_sent`` is the horizontal acceleration command **actually sent** after the tilt
  and thrust limits (care 4): d̂ then stays the estimate of what the plant did beyond
  the command, whatever the saturation did, and cannot wind up.

Why NED and not the thesis's attitude domain: the thesis undoes G (``Θ = G a``),
applies Λn⁻¹ to Θ and maps back with G⁻¹. With the same scalar Λn on roll and pitch
and G slowly varying compared to Q, ``G⁻¹ Λn⁻¹ G = Λn⁻¹``, so filtering the NED
acceleration directly is the same thing, and it works at any yaw (care 5).

Causality: at period k the observer uses ``a_meas(k)`` and the command sent in period
k − 1 (the one that produced it); the controller then sends ``u(k) = u_r(k) − d̂(k)``.
Both filters are discretised once (Tustin by default) and stepped by hand.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hexdob_gcs.control.lti import DiscreteFilter, discretize
from hexdob_gcs.control.nominal import NominalModel
from hexdob_gcs.control.qfilter import QFilterSpec

FloatArray = NDArray[np.float64]


class AccelDOB:
    """Two-channel (NED x, y) acceleration DOB.

    Parameters
    ----------
    nominal : NominalModel
        Λn of the inner loop.
    q : QFilterSpec
        The Q-filter (τ, a0, a1).
    dt_s : float
        Control period the filters are discretised at (s).
    method : {"tustin", "zoh"}
        Discretisation.
    """

    def __init__(self, nominal: NominalModel, q: QFilterSpec, dt_s: float,
                 method: str = "tustin", channels: int = 2) -> None:
        self.nominal = nominal
        self.dt_s = dt_s
        self.method = method
        self.channels = channels
        self.frozen = False
        self._build(q)

    def _build(self, q: QFilterSpec) -> None:
        self.q = q
        qtf = q.tf()
        qlinv = qtf * self.nominal.tf.inverse()
        if not qlinv.is_proper:
            raise ValueError(
                "Q·Λn⁻¹ is improper: the Q-filter's relative degree must be at least the "
                "nominal model's"
            )
        self._f_accel = DiscreteFilter(discretize(qlinv, self.dt_s, self.method), self.channels)
        self._f_cmd = DiscreteFilter(discretize(qtf, self.dt_s, self.method), self.channels)
        self._d_hat = np.zeros(self.channels)
        if not hasattr(self, "_a_last"):
            self._a_last = np.zeros(self.channels)

    @property
    def d_hat(self) -> FloatArray:
        """The latest estimate (m/s², NED), a copy."""
        return self._d_hat.copy()

    @property
    def tau_s(self) -> float:
        return self.q.tau_s

    def set_q(self, q: QFilterSpec) -> None:
        """Change the Q-filter without a jump in d̂.

        The accel filter starts in the steady state of the last measured acceleration and
        the command filter in that of ``a_last − d̂`` (both filters have unit DC gain),
        so the output is d̂ now and moves to the new estimate through Q, smoothly.
        """
        d = self._d_hat.copy()
        self._build(q)
        self._f_accel.reset(self._a_last)
        self._f_cmd.reset(self._a_last - d)
        self._d_hat = d

    def reset(self) -> None:
        """Zero both filter states and the estimate."""
        self._f_accel.reset(None)
        self._f_cmd.reset(None)
        self._d_hat = np.zeros(self.channels)
        self._a_last = np.zeros(self.channels)

    def update(self, accel_meas_m_s2: FloatArray, u_sent_prev_m_s2: FloatArray) -> FloatArray:
        """One period: measured NED acceleration now, command sent last period → d̂.

        When :attr:`frozen` the filters do not advance and the last d̂ is returned (the
        watchdog uses this while telemetry is stale or the vehicle is held level).
        """
        if self.frozen:
            return self._d_hat.copy()
        a = np.asarray(accel_meas_m_s2, dtype=float)
        u = np.asarray(u_sent_prev_m_s2, dtype=float)
        self._a_last = a.copy()
        self._d_hat = self._f_accel.step(a) - self._f_cmd.step(u)
        return self._d_hat.copy()
