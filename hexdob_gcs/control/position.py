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


Vec3 = tuple[float, float, float]


def _floats3(v: FloatArray | Vec3) -> Vec3:
    x, y, z = v
    return float(x), float(y), float(z)


class PositionCascade:
    """Position P → velocity PID, all three NED axes (horizontal pair shares the limits).

    The state is plain floats; :meth:`update` / :meth:`integrate` take and return numpy
    arrays, :meth:`update_floats` / :meth:`integrate_floats` (the controller's path) the
    same on tuples of floats, with the same arithmetic.
    """

    def __init__(self, gains: CascadeGains, xy_integrator: bool = True) -> None:
        self.gains = gains
        self.xy_integrator = xy_integrator
        self._kp_xy, self._kp_z = float(gains.xy_p), float(gains.z_p)
        self._kv_xy, self._kv_z = float(gains.xy_vel_p), float(gains.z_vel_p)
        self._ki_xy = float(gains.xy_vel_i) if xy_integrator else 0.0
        self._ki_z = float(gains.z_vel_i)
        self._kd_xy, self._kd_z = float(gains.xy_vel_d), float(gains.z_vel_d)
        self._vel_max_xy = float(gains.xy_vel_max_m_s)
        self._vel_max_up = float(gains.z_vel_max_up_m_s)
        self._vel_max_dn = float(gains.z_vel_max_dn_m_s)
        self._rc_s = 1.0 / (2.0 * math.pi * gains.vel_deriv_lpf_hz)
        self._arw_gain = 2.0 / self._kv_xy
        self.reset()

    def reset(self) -> None:
        """Zero the integrators and the derivative memory."""
        self._int = (0.0, 0.0, 0.0)  # integrator *output*, m/s²
        self._vel_prev: Vec3 | None = None
        self._vel_dot = (0.0, 0.0, 0.0)

    @property
    def vel_int(self) -> FloatArray:
        """The velocity integrators' output (NED, m/s²), a copy."""
        return np.array(self._int)

    @vel_int.setter
    def vel_int(self, value: FloatArray | Vec3) -> None:
        self._int = _floats3(value)

    def update(self, dt_s: float, pos: FloatArray, vel: FloatArray, pos_sp: FloatArray,
               vel_ff: FloatArray, acc_ff: FloatArray) -> CascadeOutput:
        """Compute the acceleration setpoint for this period (does not integrate yet)."""
        acc, vel_sp, vel_err = self.update_floats(dt_s, _floats3(pos), _floats3(vel),
                                                  _floats3(pos_sp), _floats3(vel_ff), _floats3(acc_ff))
        return CascadeOutput(np.array(acc), np.array(vel_sp), np.array(vel_err))

    def update_floats(self, dt_s: float, pos: Vec3, vel: Vec3, pos_sp: Vec3, vel_ff: Vec3,
                      acc_ff: Vec3) -> tuple[Vec3, Vec3, Vec3]:
        """:meth:`update` on tuples of floats (NED, m, m/s, m/s²).

        Returns ``(accel_sp, vel_sp, vel_err)``, the fields of :class:`CascadeOutput`.
        """
        kp_xy, kp_z = self._kp_xy, self._kp_z
        px, py, pz = pos
        vx, vy, vz = vel
        sx = kp_xy * (pos_sp[0] - px) + vel_ff[0]
        sy = kp_xy * (pos_sp[1] - py) + vel_ff[1]
        sz = kp_z * (pos_sp[2] - pz) + vel_ff[2]
        h = math.hypot(sx, sy)
        if h > self._vel_max_xy:
            f = self._vel_max_xy / h
            sx, sy = sx * f, sy * f
        sz = min(max(sz, -self._vel_max_up), self._vel_max_dn)
        # Derivative of the measured velocity, first-order low-passed.
        prev = self._vel_prev
        if prev is None:
            dx = dy = dz = 0.0
        else:
            alpha = dt_s / (dt_s + self._rc_s)
            dx, dy, dz = self._vel_dot
            dx += alpha * ((vx - prev[0]) / dt_s - dx)
            dy += alpha * ((vy - prev[1]) / dt_s - dy)
            dz += alpha * ((vz - prev[2]) / dt_s - dz)
        self._vel_dot = (dx, dy, dz)
        self._vel_prev = vel
        ex, ey, ez = sx - vx, sy - vy, sz - vz
        kv_xy, kd_xy = self._kv_xy, self._kd_xy
        ix, iy, iz = self._int
        acc = (kv_xy * ex + ix - kd_xy * dx + acc_ff[0],
               kv_xy * ey + iy - kd_xy * dy + acc_ff[1],
               self._kv_z * ez + iz - self._kd_z * dz + acc_ff[2])
        return acc, (sx, sy, sz), (ex, ey, ez)

    def bleed_xy_integrator(self, fraction: float) -> None:
        """Remove ``fraction`` (0..1) of the horizontal integrator's output (m/s²)."""
        keep = 1.0 - min(max(fraction, 0.0), 1.0)
        ix, iy, iz = self._int
        self._int = (ix * keep, iy * keep, iz)

    def shift_xy_integrator(self, dx_m_s2: float, dy_m_s2: float) -> None:
        """Add ``(dx, dy)`` (m/s², NED) to the horizontal integrator's output."""
        ix, iy, iz = self._int
        self._int = (ix + float(dx_m_s2), iy + float(dy_m_s2), iz)

    def integrate(self, dt_s: float, vel_err: FloatArray, acc_xy_wanted: FloatArray,
                  acc_xy_produced: FloatArray, thrust_low: bool, thrust_high: bool) -> None:
        """Advance the integrators with PX4-style anti-windup.

        Parameters
        ----------
        vel_err : velocity error used this period (NED, m/s).
        acc_xy_wanted, acc_xy_produced : horizontal command before and after limits.
        thrust_low, thrust_high : the vertical thrust hit its lower / upper limit.
        """
        wx, wy = acc_xy_wanted
        qx, qy = acc_xy_produced
        self.integrate_floats(dt_s, _floats3(vel_err), (float(wx), float(wy)),
                              (float(qx), float(qy)), thrust_low, thrust_high)

    def integrate_floats(self, dt_s: float, vel_err: Vec3, acc_xy_wanted: tuple[float, float],
                         acc_xy_produced: tuple[float, float], thrust_low: bool,
                         thrust_high: bool) -> None:
        """:meth:`integrate` on tuples of floats (m/s, m/s²)."""
        ex, ey, ez = vel_err
        # NED: a positive z error asks for more downward acceleration = less thrust.
        if (thrust_low and ez >= 0.0) or (thrust_high and ez <= 0.0):
            ez = 0.0
        wx, wy = acc_xy_wanted
        qx, qy = acc_xy_produced
        if wx * wx + wy * wy > qx * qx + qy * qy:  # cut by the limits: track what was produced
            arw = self._arw_gain
            ex -= arw * (wx - qx)
            ey -= arw * (wy - qy)
        ki_xy = self._ki_xy
        ix, iy, iz = self._int
        iz += self._ki_z * ez * dt_s
        self._int = (ix + ki_xy * ex * dt_s, iy + ki_xy * ey * dt_s,
                     min(max(iz, -GRAVITY_M_S2), GRAVITY_M_S2))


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
