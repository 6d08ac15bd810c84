"""PX4-like position cascade: P on position, PID on velocity, height loop, yaw slew.

Written from PX4's documented behaviour (multicopter PositionControl), not its code:

- velocity setpoint ``v_sp = K_p·(p_sp − p) + v_ff``, horizontal norm limited to
  ``xy_vel_max_m_s``, vertical to ``[−z_vel_max_up_m_s, z_vel_max_dn_m_s]`` (NED, down +);
- acceleration ``a_sp = K_v·(v_sp − v) + ∫ − K_d·v̇ + a_ff`` with the derivative on the
  *measured* velocity (low-passed), so setpoint steps do not kick;
- anti-windup as PX4 does it: vertically, the integrator stops when the thrust is
  saturated in the direction the error pushes; horizontally, "tracking" anti-windup: the
  integrated error is reduced by ``(2/K_v)·(a_desired − a_produced)`` when the
  horizontal command is cut by the tilt/thrust limit, so the integrator unwinds towards
  what the vehicle can actually do. The vertical integrator is bounded by g.

All vectors NED (m, m/s, m/s²). Pure; ``update`` takes ``dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hexdob_gcs.frames import GRAVITY_M_S2, wrap_pi

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CascadeGains:
    """Gains and limits of the cascade (PX4 names in the config: MPC_*)."""

    xy_p: float = 0.95
    xy_vel_p: float = 1.8
    xy_vel_i: float = 0.4
    xy_vel_d: float = 0.2
    z_p: float = 1.0
    z_vel_p: float = 4.0
    z_vel_i: float = 2.0
    z_vel_d: float = 0.0
    xy_vel_max_m_s: float = 12.0
    z_vel_max_up_m_s: float = 3.0
    z_vel_max_dn_m_s: float = 1.5
    vel_deriv_lpf_hz: float = 5.0


@dataclass(frozen=True, slots=True)
class CascadeOutput:
    """What the cascade wants: NED acceleration (m/s²) and the velocity error it used."""

    accel_sp_ned_m_s2: FloatArray
    vel_sp_ned_m_s: FloatArray
    vel_err_ned_m_s: FloatArray


class PositionCascade:
    """Position P → velocity PID, all three NED axes (horizontal pair shares the limits)."""

    def __init__(self, gains: CascadeGains, xy_integrator: bool = True) -> None:
        self.gains = gains
        self.xy_integrator = xy_integrator
        self._kp = np.array([gains.xy_p, gains.xy_p, gains.z_p])
        self._kv = np.array([gains.xy_vel_p, gains.xy_vel_p, gains.z_vel_p])
        ki_xy = gains.xy_vel_i if xy_integrator else 0.0
        self._ki = np.array([ki_xy, ki_xy, gains.z_vel_i])
        self._kd = np.array([gains.xy_vel_d, gains.xy_vel_d, gains.z_vel_d])
        self.reset()

    def reset(self) -> None:
        """Zero the integrators and the derivative memory."""
        self.vel_int = np.zeros(3)  # integrator *output*, m/s²
        self._vel_prev: FloatArray | None = None
        self._vel_dot = np.zeros(3)

    def update(self, dt_s: float, pos: FloatArray, vel: FloatArray, pos_sp: FloatArray,
               vel_ff: FloatArray, acc_ff: FloatArray) -> CascadeOutput:
        """Compute the acceleration setpoint for this period (does not integrate yet)."""
        g = self.gains
        vel_sp = self._kp * (pos_sp - pos) + vel_ff
        h = math.hypot(vel_sp[0], vel_sp[1])
        if h > g.xy_vel_max_m_s:
            vel_sp[:2] *= g.xy_vel_max_m_s / h
        vel_sp[2] = min(max(vel_sp[2], -g.z_vel_max_up_m_s), g.z_vel_max_dn_m_s)
        # Derivative of the measured velocity, first-order low-passed.
        if self._vel_prev is None:
            self._vel_dot[:] = 0.0
        else:
            raw = (vel - self._vel_prev) / dt_s
            rc = 1.0 / (2.0 * math.pi * g.vel_deriv_lpf_hz)
            alpha = dt_s / (dt_s + rc)
            self._vel_dot += alpha * (raw - self._vel_dot)
        self._vel_prev = vel.copy()
        vel_err = vel_sp - vel
        acc = self._kv * vel_err + self.vel_int - self._kd * self._vel_dot + acc_ff
        return CascadeOutput(acc, vel_sp, vel_err)

    def bleed_xy_integrator(self, fraction: float) -> None:
        """Remove ``fraction`` (0..1) of the horizontal integrator's output (m/s²)."""
        self.vel_int[:2] *= 1.0 - min(max(fraction, 0.0), 1.0)

    def integrate(self, dt_s: float, vel_err: FloatArray, acc_xy_wanted: FloatArray,
                  acc_xy_produced: FloatArray, thrust_low: bool, thrust_high: bool) -> None:
        """Advance the integrators with PX4-style anti-windup.

        Parameters
        ----------
        vel_err : velocity error used this period (NED, m/s).
        acc_xy_wanted, acc_xy_produced : horizontal command before and after limits.
        thrust_low, thrust_high : the vertical thrust hit its lower / upper limit.
        """
        err = vel_err.copy()
        # NED: a positive z error asks for more downward acceleration = less thrust.
        if (thrust_low and err[2] >= 0.0) or (thrust_high and err[2] <= 0.0):
            err[2] = 0.0
        wanted2 = float(acc_xy_wanted @ acc_xy_wanted)
        produced2 = float(acc_xy_produced @ acc_xy_produced)
        limited = acc_xy_produced if wanted2 > produced2 else acc_xy_wanted
        arw_gain = 2.0 / self._kv[0]
        err[:2] -= arw_gain * (acc_xy_wanted - limited)
        self.vel_int += self._ki * err * dt_s
        self.vel_int[2] = min(max(self.vel_int[2], -GRAVITY_M_S2), GRAVITY_M_S2)


class YawSlew:
    """Moves the yaw setpoint towards the requested heading at a bounded rate."""

    def __init__(self, rate_max_rad_s: float) -> None:
        self.rate_max_rad_s = rate_max_rad_s
        self.yaw_rad: float | None = None

    def reset(self, yaw_rad: float | None = None) -> None:
        self.yaw_rad = yaw_rad

    def update(self, dt_s: float, yaw_target_rad: float, yaw_now_rad: float) -> float:
        """Next yaw setpoint (rad, wrapped); starts from the current heading."""
        if self.yaw_rad is None:
            self.yaw_rad = yaw_now_rad
        err = wrap_pi(yaw_target_rad - self.yaw_rad)
        step = self.rate_max_rad_s * dt_s
        self.yaw_rad = wrap_pi(self.yaw_rad + max(-step, min(step, err)))
        return self.yaw_rad
