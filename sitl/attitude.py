"""Onboard attitude controller and the delay line of its target path.

Two forms, chosen by ``AttitudeParams.mode``:

``thesis-pid`` (default)
    Eq. 2.17 of the thesis, per body axis: ``τ = P·e + I·∫e dt + D·ė`` with ``e`` the
    angle error (rad) and τ the torque (N·m). With J = 0.0282 kg·m² and P = 8.46,
    I = 28.2, D = 0.846 the closed loop is Λn(s) = (Ds² + Ps + I)/(Js³ + Ds² + Ps + I)
    with a triple pole at −10 rad/s (eq. 2.18). ė is split as ``ṡ − ω``: the body rate ω
    comes straight from the gyro (no lag on the damping), and the target's rate ṡ from a
    finite difference low-passed with ``SETPOINT_RATE_TAU_S`` so a step target gives a
    torque pulse the motors can deliver instead of a one-sample spike.

``px4``
    PX4-like cascade: ``ω_sp = K_angle·e`` (limited), then a rate PID scaled by the
    inertia, ``τ = J·(K_p·(ω_sp − ω) + K_i·∫(ω_sp − ω) − K_d·ω̇)``.

The angle error is the rotation vector of ``q⁻¹ ⊗ q_sp`` (body frame, shortest way), so
small errors are roll/pitch/yaw errors and large ones stay well defined.
Pure floats throughout: it runs at the attitude rate inside the 1 kHz plant step.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from sitl.plant_config import AttitudeParams

#: Time constant (s) of the low-pass on the target's rate used by the D term.
SETPOINT_RATE_TAU_S = 0.005

Quat = tuple[float, float, float, float]


def rotation_error(q: Quat, q_sp: Quat) -> tuple[float, float, float]:
    """Rotation vector (rad, body FRD) taking attitude ``q`` to ``q_sp`` (both ``[w,x,y,z]``)."""
    w0, x0, y0, z0 = q
    w1, x1, y1, z1 = q_sp
    # q_e = conj(q) ⊗ q_sp
    we = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
    xe = w0 * x1 - x0 * w1 - y0 * z1 + z0 * y1
    ye = w0 * y1 + x0 * z1 - y0 * w1 - z0 * x1
    ze = w0 * z1 - x0 * y1 + y0 * x1 - z0 * w1
    if we < 0.0:
        we, xe, ye, ze = -we, -xe, -ye, -ze
    s = math.sqrt(xe * xe + ye * ye + ze * ze)
    if s < 1e-9:
        return (2.0 * xe, 2.0 * ye, 2.0 * ze)
    k = 2.0 * math.atan2(s, we) / s
    return (k * xe, k * ye, k * ze)


def thesis_pid(cp: Any, integrate: bool, ex: float, ey: float, ez: float, wx: float, wy: float, wz: float,
               g0: float, g1: float, g2: float, sr0: float, sr1: float, sr2: float,
               e0: float, e1: float, e2: float, have_prev: bool) -> tuple[float, ...]:
    """One period of the thesis-pid law (eq. 2.17, PID on the angle error) as a pure function:
    :meth:`AttitudeController.update` and the plant's fused segment both run it.

    ``cp``: ``(dt_s, a, 1/dt_s, P, I, D of roll, pitch, yaw, integrator limit)``, ``a`` the
    set-point rate filter's ``dt / (SETPOINT_RATE_TAU_S + dt)``. ``(ex, ey, ez)`` the
    rotation error (rad, :func:`rotation_error`), ``(wx, wy, wz)`` the body rates (rad/s);
    ``g*`` the integrators (N·m), ``sr*`` the filtered set-point rate (rad/s), ``e*`` the
    previous error (when ``have_prev``). ``integrate=False`` holds the integrators (on the
    ground).

    Returns the torques (roll, pitch, yaw; N·m, FRD), then the new ``g*`` and ``sr*``.
    """
    dt_s, a, inv, p0, i0, d0, p1, i1, d1, p2, i2, d2, lim = cp
    if have_prev:
        # ė ≈ ṡ − ω  ⇒  ṡ ≈ Δe/dt + ω; low-pass it (see module docstring)
        sr0 += a * ((ex - e0) * inv + wx - sr0)
        sr1 += a * ((ey - e1) * inv + wy - sr1)
        sr2 += a * ((ez - e2) * inv + wz - sr2)
    if integrate:
        v0 = g0 + i0 * ex * dt_s
        v1 = g1 + i1 * ey * dt_s
        v2 = g2 + i2 * ez * dt_s
        g0 = lim if v0 > lim else (-lim if v0 < -lim else v0)
        g1 = lim if v1 > lim else (-lim if v1 < -lim else v1)
        g2 = lim if v2 > lim else (-lim if v2 < -lim else v2)
    return (p0 * ex + g0 + d0 * (sr0 - wx), p1 * ey + g1 + d1 * (sr1 - wy), p2 * ez + g2 + d2 * (sr2 - wz),
            g0, g1, g2, sr0, sr1, sr2)


class AttitudeController:
    """Attitude target → body torques (N·m).

    Parameters
    ----------
    params
        gains and mode.
    inertia_kg_m2
        (Jxx, Jyy, Jzz), used by the ``px4`` form.
    """

    def __init__(self, params: AttitudeParams, inertia_kg_m2: tuple[float, float, float]) -> None:
        self.params = params
        self.mode = params.mode
        self.inertia = inertia_kg_m2
        rp, yw = params.roll_pitch, params.yaw
        self._pid = ((rp.p, rp.i, rp.d), (rp.p, rp.i, rp.d), (yw.p, yw.i, yw.d))
        self._pid_flat = (rp.p, rp.i, rp.d, rp.p, rp.i, rp.d, yw.p, yw.i, yw.d)
        prp, pyw = params.px4_roll_pitch, params.px4_yaw
        self._px4 = (prp, prp, pyw)
        self._ilim = params.integrator_limit_n_m
        self._px4_mode = self.mode == "px4"
        # the set-point rate filter's constants for the last dt (the attitude period)
        self._rate_dt = 0.0
        self._cp: tuple[float, ...] = ()  # thesis_pid's constants for that dt
        self.reset()

    def reset(self) -> None:
        """Clear integrators and derivative memory (landed, disarmed)."""
        self._integ = [0.0, 0.0, 0.0]
        self._prev_err: tuple[float, float, float] | None = None
        self._sp_rate = [0.0, 0.0, 0.0]
        self._prev_rates: tuple[float, float, float] | None = None

    def update(
        self,
        dt_s: float,
        q_wxyz: Quat,
        rates_frd_rad_s: tuple[float, float, float],
        q_sp_wxyz: Quat,
        integrate: bool = True,
    ) -> tuple[float, float, float]:
        """Torques (roll, pitch, yaw; N·m, FRD) for one attitude period of ``dt_s`` (s).

        ``integrate=False`` holds the integrators (on the ground).
        """
        if self._px4_mode:
            return self._update_px4(dt_s, rotation_error(q_wxyz, q_sp_wxyz), rates_frd_rad_s, integrate)
        ex, ey, ez = rotation_error(q_wxyz, q_sp_wxyz)
        wx, wy, wz = rates_frd_rad_s
        if dt_s != self._rate_dt:
            self._rate_dt = dt_s
            self._cp = (dt_s, dt_s / (SETPOINT_RATE_TAU_S + dt_s), 1.0 / dt_s, *self._pid_flat, self._ilim)
        prev = self._prev_err
        e0, e1, e2 = (0.0, 0.0, 0.0) if prev is None else prev
        self._prev_err = (ex, ey, ez)
        ig, sr = self._integ, self._sp_rate
        t0, t1, t2, ig[0], ig[1], ig[2], sr[0], sr[1], sr[2] = thesis_pid(
            self._cp, integrate, ex, ey, ez, wx, wy, wz, ig[0], ig[1], ig[2], sr[0], sr[1], sr[2],
            e0, e1, e2, prev is not None)
        return (t0, t1, t2)

    def _update_px4(
        self, dt_s: float, err: tuple[float, float, float], rates: tuple[float, float, float], integrate: bool
    ) -> tuple[float, float, float]:
        prev = self._prev_rates
        self._prev_rates = rates
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            g = self._px4[i]
            j = self.inertia[i]
            r_sp = g.angle_p * err[i]
            r_sp = max(-g.rate_max_rad_s, min(g.rate_max_rad_s, r_sp))
            e_r = r_sp - rates[i]
            if integrate:
                v = self._integ[i] + j * g.rate_i * e_r * dt_s
                self._integ[i] = max(-self._ilim, min(self._ilim, v))
            w_dot = 0.0 if prev is None else (rates[i] - prev[i]) / dt_s
            out[i] = j * (g.rate_p * e_r - g.rate_d * w_dot) + self._integ[i]
        return (out[0], out[1], out[2])


class DelayLine:
    """A FIFO that releases each target ``delay_s`` after it was entered (simulated time)."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = float(delay_s)
        self._q: deque[tuple[float, Quat, float]] = deque()

    def push(self, t_s: float, q_wxyz: Quat, thrust_norm: float) -> None:
        """Enter a target at time ``t_s`` (s)."""
        self._q.append((t_s, q_wxyz, thrust_norm))

    def pop_due(self, t_s: float) -> tuple[Quat, float] | None:
        """The newest target whose release time is ≤ ``t_s``, or ``None`` if none is due."""
        out = None
        q = self._q
        limit = t_s - self.delay_s + 1e-9
        while q and q[0][0] <= limit:
            _, qq, th = q.popleft()
            out = (qq, th)
        return out

    def clear(self) -> None:
        """Drop every pending target."""
        self._q.clear()

    def __len__(self) -> int:
        return len(self._q)
