"""The wind in m/s, from the DOB's d̂ and the vehicle's velocity (pure, sans-IO).

The DOB estimates the wind's *equivalent acceleration* ``d`` (m/s², NED north/east). A
multirotor's drag is a force of its **airspeed** ``r = w − v`` (``w`` the air velocity,
``v`` the ground velocity); we model its equivalent acceleration as

    d = (a + b·|r|)·r                                                        (1)

with ``a`` (1/s) a linear term (rotor / momentum drag: ``k_r·T/m``, ArduPilot's
``EK3_DRAG_MCOEF``) and ``b`` (1/m) a quadratic one (body drag ``½ρ·CdA/m``, ArduPilot's
``½ρ/EK3_DRAG_BCOEF``). A linear drag alone (``b = 0``, ``d = −c·(v − w)``) fits only one
airspeed: between 2 and 8 m/s the bundled SITL's secant coefficient ``a + b·|r|`` changes
from 0.13 to 0.22 1/s, so a single ``c`` fitted at 5 m/s reads an 8 m/s gust as 10 m/s.

:class:`WindEstimator` is an extended Kalman filter on ``x = [w_n, w_e, a, b]``: the wind
a random walk, the drag coefficients constant (a slow walk). Its measurement is ``d̂``
compared with (1) evaluated on the velocity passed through the DOB's own lag (its Q
filter, ``(τs + 1)⁻²``), so that the two are compared at the same time. ``a`` and ``b``
are observable only when the airspeed changes by the vehicle's own motion (a manoeuvre:
:data:`DRAG_FIT_MANOEUVRE`); hovering, the wind's speed is known only as well as the
drag, and the reported uncertainty says so.

What the model gets wrong (docs/wind.md): ``d̂`` holds more than drag (the inner loop's
model error while the vehicle accelerates, a thrust mismatch scales it; both are fitted
into ``a``, ``b`` as long as they scale with the same d̂); drag is per body axis on real
airframes and in ArduPilot's SITL (``CdA_x ≠ CdA_y``; ArduPilot squares each axis), not
isotropic as (1); the rotor term grows with thrust (tilt, climb); and the estimate is the
wind of about ``2τ`` ago (the lag of d̂).

:func:`fit_drag` is the batch form (constant wind over a window): a Gauss-Newton fit of
``(w_n, w_e, a, b)`` to recorded d̂ and velocity, for logs and benches.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: The drag-fit manoeuvre the windcheck bench and ``configs/missions/windfit.toml`` fly:
#: a ``path`` circle (radius m, lap s, laps). 1 m/s around the circle, 0.7 m/s² toward
#: its centre: the airspeed changes by ±1 m/s in every direction, slowly enough for the
#: DOB's model error (∝ ω²·(delay error)) to stay small against the drag's change.
DRAG_FIT_MANOEUVRE = {"shape": "circle", "size_m": 1.5, "period_s": 9.0, "laps": 2}

#: Below this airspeed (m/s) the direction of ``r`` is not used (no division by zero).
_MIN_SPEED_M_S = 1e-3


@dataclass(frozen=True, slots=True)
class DragModel:
    """Equivalent acceleration of drag, ``d = (a + b·|r|)·r`` with ``r = w − v`` (m/s).

    Parameters
    ----------
    linear_per_s
        ``a`` (1/s), ≥ 0.
    quadratic_per_m
        ``b`` (1/m), ≥ 0.
    """

    linear_per_s: float
    quadratic_per_m: float = 0.0

    def accel(self, airspeed_ne_m_s: Sequence[float]) -> tuple[float, float]:
        """``d`` (m/s², NED n/e) of an airspeed ``r = w − v`` (m/s, n/e)."""
        rn, re = float(airspeed_ne_m_s[0]), float(airspeed_ne_m_s[1])
        k = self.linear_per_s + self.quadratic_per_m * math.hypot(rn, re)
        return (k * rn, k * re)

    def airspeed(self, accel_m_s2: float) -> float:
        """The airspeed (m/s) whose drag is ``|d| = accel_m_s2`` (inverse of (1); NaN if none)."""
        d = abs(float(accel_m_s2))
        a, b = self.linear_per_s, self.quadratic_per_m
        if not (math.isfinite(d) and math.isfinite(a) and math.isfinite(b)) or a < 0.0 or b < 0.0:
            return math.nan
        if b <= 1e-12:
            return d / a if a > 0.0 else math.nan
        # b s² + a s − d = 0, the positive root in its cancellation-free form
        return 2.0 * d / (a + math.sqrt(a * a + 4.0 * b * d))

    def secant_per_s(self, airspeed_m_s: float) -> float:
        """``a + b·s``: the linear coefficient that fits airspeed ``s`` (1/s)."""
        return self.linear_per_s + self.quadratic_per_m * abs(airspeed_m_s)


def from_direction_deg(wind_n_m_s: float, wind_e_m_s: float) -> float:
    """Meteorological direction (deg in [0, 360), 0 = from the north, 90 = from the east)
    of an air velocity (NED m/s): the air moving south (``w_n < 0``) comes from the north."""
    return math.degrees(math.atan2(-wind_e_m_s, -wind_n_m_s)) % 360.0


def angle_diff_deg(a_deg: float, b_deg: float) -> float:
    """``a − b`` wrapped to [-180, 180) degrees."""
    return (a_deg - b_deg + 180.0) % 360.0 - 180.0


@dataclass(frozen=True, slots=True)
class WindEstimate:
    """One read of :class:`WindEstimator` (NaN fields until it has data).

    ``wind_ne_m_s`` the air velocity (m/s, n/e); ``speed_m_s`` and ``from_deg`` its speed
    and meteorological direction; ``speed_sigma_m_s`` and ``from_sigma_deg`` their 1σ;
    ``drag`` the coefficients flown now with their 1σ (``linear_sigma_per_s``,
    ``quadratic_sigma_per_m``); ``excited`` True once the drag has been learnt from the
    vehicle's motion (its relative 1σ at the current airspeed below a quarter).
    """

    t_s: float
    wind_ne_m_s: tuple[float, float]
    speed_m_s: float
    from_deg: float
    speed_sigma_m_s: float
    from_sigma_deg: float
    drag: DragModel
    linear_sigma_per_s: float
    quadratic_sigma_per_m: float
    excited: bool

    def as_dict(self) -> dict[str, object]:
        return {"t_s": self.t_s, "wind_ne_m_s": list(self.wind_ne_m_s), "speed_m_s": self.speed_m_s,
                "from_deg": self.from_deg, "speed_sigma_m_s": self.speed_sigma_m_s,
                "from_sigma_deg": self.from_sigma_deg, "drag_linear_per_s": self.drag.linear_per_s,
                "drag_quadratic_per_m": self.drag.quadratic_per_m,
                "drag_linear_sigma_per_s": self.linear_sigma_per_s,
                "drag_quadratic_sigma_per_m": self.quadratic_sigma_per_m, "excited": self.excited}


class WindEstimator:
    """Wind (m/s) and drag (``a``, ``b``) from d̂ and the ground velocity: an EKF (sans-IO).

    Call :meth:`update` every control period; read :meth:`estimate` (or the getters).
    Bad input (NaN, inf, dt ≤ 0) is ignored, never raised on. Deterministic: no randomness.

    Parameters
    ----------
    prior
        Drag before any manoeuvre (default ``a = 0.15`` 1/s, ``b = 0.01`` 1/m: a 4 kg
        multirotor's order).
    prior_sigma
        1σ of ``(a, b)`` (1/s, 1/m).
    wind_walk_m_s_per_sqrt_s, direction_walk_m_s_per_sqrt_s
        The random walk of the wind's *rate of change* (m/s² per √s) along the wind (its
        speed) and across it (its direction): the wind is a constant-velocity model
        ``ẇ``, so the estimate leads d̂'s lag. 4 follows a 3 m/s swing over 8 s
        (``sine-5-3``); the direction is held much steadier (0.1), and that is what lets the
        drag be learnt while the speed moves: a motion across the wind changes d̂ by the
        drag's secant ``a + b·|r|``, which a change of speed cannot mimic.
    drag_walk
        Random walk of ``(a, b)`` per √s (they drift only with mass, density, thrust).
    dhat_noise_m_s2
        1σ of d̂'s error against (1) (noise and model error), m/s².
    dhat_corr_s
        Correlation time of that error (s): each step's weight is cut by it, so a
        filtered d̂ sampled fast does not count as independent data.
    dhat_lag_tau_s
        The DOB's Q-filter τ (s): the velocity is lagged by ``(τs + 1)⁻²`` before (1).
    step_s
        Filter step (s); :meth:`update` averages the periods in between.
    """

    def __init__(self, *, prior: DragModel = DragModel(0.15, 0.01), prior_sigma: tuple[float, float] = (0.1, 0.02),
                 wind_walk_m_s_per_sqrt_s: float = 4.0, direction_walk_m_s_per_sqrt_s: float = 0.1,
                 drag_walk: tuple[float, float] = (2e-3, 3e-4),
                 dhat_noise_m_s2: float = 0.04, dhat_corr_s: float = 0.3, dhat_lag_tau_s: float = 0.1,
                 step_s: float = 0.05) -> None:
        self._prior = prior
        self._prior_sigma = (float(prior_sigma[0]), float(prior_sigma[1]))
        self.set_wind_walk(wind_walk_m_s_per_sqrt_s, direction_walk_m_s_per_sqrt_s)
        self._drag_walk = (float(drag_walk[0]), float(drag_walk[1]))
        self._noise = float(dhat_noise_m_s2)
        self._corr_s = float(dhat_corr_s)
        self._step_s = float(step_s)
        #: ground speed (m/s, lagged) from which d̂ also teaches the drag: hovering, a
        #: change of d̂ is a change of wind, never of the drag (which it cannot tell apart)
        self.learn_speed_m_s = 0.3
        #: and only while the wind is steady (|ẇ| m/s²): in a wind that swings, d̂'s lag and
        #: a direction error of a few degrees leak the swing into the cross-wind part
        self.learn_max_wind_rate_m_s2 = 0.3
        self.set_dhat_lag(dhat_lag_tau_s)
        self.set_unmodelled_delay(0.0)
        self.reset()

    # -- setters -------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the wind and go back to the prior drag."""
        # x = [w_n, w_e, a, b, ẇ_n, ẇ_e]
        self._x = np.array([0.0, 0.0, self._prior.linear_per_s, self._prior.quadratic_per_m, 0.0, 0.0])
        self._p = np.diag([100.0, 100.0, self._prior_sigma[0] ** 2, self._prior_sigma[1] ** 2, 1.0, 1.0])
        self._started = False
        self._vf = [0.0, 0.0, 0.0, 0.0]  # the velocity's two lag stages (n, e, n, e)
        self._acc = [0.0] * 6  # this step's sums: dt, d̂ n/e, lagged v n/e, count
        self._cache: WindEstimate | None = None
        self._t_s = math.nan
        self.updates = 0
        self.rejected = 0

    def set_drag(self, model: DragModel, sigma: tuple[float, float] = (0.01, 0.002)) -> None:
        """Fly a known drag (a stored fit) with its 1σ; the wind is kept."""
        self._x[2], self._x[3] = max(model.linear_per_s, 0.0), max(model.quadratic_per_m, 0.0)
        self._p[2:4, :] = 0.0
        self._p[:, 2:4] = 0.0
        self._p[2, 2], self._p[3, 3] = float(sigma[0]) ** 2, float(sigma[1]) ** 2
        self._cache = None

    def set_dhat_lag(self, tau_s: float) -> None:
        """The DOB's Q-filter τ (s), read again after a τ change (guard, re-identification)."""
        tau = float(tau_s)
        self._tau_s = tau if math.isfinite(tau) and tau > 0.0 else 0.0
        self._lead_s = 2.0 * self._tau_s  # Q's group delay at low frequency

    def set_unmodelled_delay(self, delay_s: float) -> None:
        """The inner-loop delay the DOB's model leaves out (s). While the vehicle
        accelerates, d̂ then holds ``Q·(u(t − T) − u(t))`` besides the wind (the command
        arrives ``T`` later than the model says): with the commands given to
        :meth:`update` that term is taken off d̂. 0: none (the model holds the delay)."""
        t = float(delay_s)
        self._td_s = t if math.isfinite(t) and 0.0 < t <= 2.0 else 0.0
        self._u_hist: deque[tuple[float, float, float]] = deque()
        self._u_clock = 0.0
        self._cf = [0.0, 0.0, 0.0, 0.0]

    def _delay_correction(self, dt: float, u: Sequence[float]) -> tuple[float, float]:
        """``Q·(u(t − T) − u(t))`` (m/s², n/e) from the commands seen (0 until T of them)."""
        try:
            un, ue = float(u[0]), float(u[1])
        except (TypeError, ValueError, IndexError):
            return (self._cf[2], self._cf[3])
        if not math.isfinite(un + ue):
            return (self._cf[2], self._cf[3])
        self._u_clock += dt
        hist = self._u_hist
        hist.append((self._u_clock, un, ue))
        t_then = self._u_clock - self._td_s
        while len(hist) > 1 and hist[1][0] <= t_then:
            hist.popleft()
        if hist[0][0] > t_then:  # not T of history yet
            gn = ge = 0.0
        else:
            gn, ge = hist[0][1] - un, hist[0][2] - ue
        f = self._cf
        if self._tau_s > 0.0:
            k = 1.0 - math.exp(-dt / self._tau_s)
            f[0] += k * (gn - f[0])
            f[1] += k * (ge - f[1])
            f[2] += k * (f[0] - f[2])
            f[3] += k * (f[1] - f[3])
        else:
            self._cf = f = [gn, ge, gn, ge]
        return (f[2], f[3])

    def set_wind_walk(self, m_s_per_sqrt_s: float, direction_m_s_per_sqrt_s: float = 0.1) -> None:
        """How fast the wind's rate of change may change along the wind and across it
        (m/s² per √s)."""
        q, qd = float(m_s_per_sqrt_s), float(direction_m_s_per_sqrt_s)
        self._q_wind = q * q if math.isfinite(q) and q >= 0.0 else 16.0
        self._q_dir = qd * qd if math.isfinite(qd) and qd >= 0.0 else 0.01

    # -- update --------------------------------------------------------------------------
    def update(self, dt: float, d_hat_ne_m_s2: Sequence[float], velocity_ne_m_s: Sequence[float],
               t_s: float = math.nan, u_sent_ne_m_s2: Sequence[float] | None = None) -> bool:
        """Feed one control period: ``dt`` (s), d̂ (m/s², n/e), ground velocity (m/s, n/e),
        and the command the DOB was fed (m/s², n/e; for :meth:`set_unmodelled_delay`).

        Returns True when the sample was used (finite, ``0 < dt ≤ 1``).
        """
        try:
            dt = float(dt)
            dn, de = float(d_hat_ne_m_s2[0]), float(d_hat_ne_m_s2[1])
            vn, ve = float(velocity_ne_m_s[0]), float(velocity_ne_m_s[1])
        except (TypeError, ValueError, IndexError):
            self.rejected += 1
            return False
        if not (math.isfinite(dt + dn + de + vn + ve) and 0.0 < dt <= 1.0 and abs(dn) + abs(de) < 100.0
                and abs(vn) + abs(ve) < 200.0):
            self.rejected += 1
            return False
        if self._td_s > 0.0 and u_sent_ne_m_s2 is not None:
            cn, ce = self._delay_correction(dt, u_sent_ne_m_s2)
            dn, de = dn - cn, de - ce
        if not self._started:
            self._vf = [vn, ve, vn, ve]
        elif self._tau_s > 0.0:  # v through (τs + 1)⁻², as d̂ is through Q
            k = 1.0 - math.exp(-dt / self._tau_s)
            f = self._vf
            f[0] += k * (vn - f[0])
            f[1] += k * (ve - f[1])
            f[2] += k * (f[0] - f[2])
            f[3] += k * (f[1] - f[3])
        else:
            self._vf = [vn, ve, vn, ve]
        if math.isfinite(t_s):
            self._t_s = float(t_s)
        acc = self._acc
        acc[0] += dt
        acc[1] += dn
        acc[2] += de
        acc[3] += self._vf[2]
        acc[4] += self._vf[3]
        acc[5] += 1.0
        if not self._started:
            self._start(np.array([dn, de]), np.array(self._vf[2:]))
        elif acc[0] >= self._step_s:
            m = acc[5]
            self._step(acc[0], np.array([acc[1] / m, acc[2] / m]), np.array([acc[3] / m, acc[4] / m]))
        else:
            return True
        self._acc = [0.0] * 6
        self._cache = None
        return True

    def _start(self, d: FloatArray, v: FloatArray) -> None:
        """First sample: the wind from the prior drag, with the prior's uncertainty."""
        drag = DragModel(self._x[2], self._x[3])
        mag = float(np.hypot(*d))
        s = drag.airspeed(mag)
        r = d / mag * s if mag > 1e-9 and math.isfinite(s) else np.zeros(2)
        self._x[:2] = v + r
        f = max(drag.secant_per_s(s), 1e-3) if math.isfinite(s) else 0.1
        sig = self._noise / f + s * self._prior_sigma[0] / f + 0.5
        self._p[:2, :2] = np.eye(2) * sig * sig
        self._started = True

    def _step(self, h: float, d: FloatArray, v: FloatArray) -> None:
        # predict: w += ẇ·h (ẇ walks, along the wind faster than across it)
        f_mat = np.eye(6)
        f_mat[0, 4] = f_mat[1, 5] = h
        x = f_mat @ self._x
        p = f_mat @ self._p @ f_mat.T
        walk = self._wind_walk(x)
        p[4:, 4:] += walk * h
        p[:2, :2] += walk * (h ** 3 / 3.0)
        p[:2, 4:] += walk * (h * h / 2.0)
        p[4:, :2] += walk * (h * h / 2.0)
        p[2, 2] += self._drag_walk[0] ** 2 * h
        p[3, 3] += self._drag_walk[1] ** 2 * h
        r_var = self._noise ** 2 * max(1.0, self._corr_s / h)
        learn = (math.hypot(v[0], v[1]) >= self.learn_speed_m_s
                 and math.hypot(x[4], x[5]) <= self.learn_max_wind_rate_m_s2)
        # two scalar updates in the airspeed's frame: along it with the drag only
        # considered (a change of d̂ along the airspeed is as much a change of the wind's
        # speed as of the drag), then across it, from which the drag is learnt while the
        # vehicle moves (a motion across the airspeed changes d̂ by the secant a + b·|r|)
        r = x[:2] - self._lead_s * x[4:6] - v
        s_r = math.hypot(r[0], r[1])
        u = r / s_r if s_r > 0.5 else np.array([1.0, 0.0])
        for axis, frozen in ((u, True), (np.array([-u[1], u[0]]), not learn)):
            pred, jac = _measure(x, v, self._lead_s)
            hrow = axis @ jac
            innov = float(axis @ (d - pred))
            s_val = float(hrow @ p @ hrow) + r_var
            gain = (p @ hrow) / s_val
            if frozen:  # Schmidt: considered, not updated
                gain[2:4] = 0.0
            xn = x + gain * innov
            xn[2], xn[3] = max(xn[2], 1e-3), max(xn[3], 0.0)
            if not np.all(np.isfinite(xn)):
                self.rejected += 1
                return
            i_kh = np.eye(6) - np.outer(gain, hrow)
            p = i_kh @ p @ i_kh.T + np.outer(gain, gain) * r_var  # Joseph form
            x = xn
        self._x, self._p = x, p
        self.updates += 1

    def _wind_walk(self, x: FloatArray) -> FloatArray:
        """The wind's random walk per second (2×2): its speed walks at ``wind_walk``, its
        direction at ``direction_walk`` (m/s per √s across it); isotropic near calm."""
        speed = math.hypot(x[0], x[1])
        if speed < 1.0:
            return np.eye(2) * self._q_wind
        u = x[:2] / speed
        perp = np.array([-u[1], u[0]])
        return self._q_wind * np.outer(u, u) + self._q_dir * np.outer(perp, perp)

    # -- getters -------------------------------------------------------------------------
    def estimate(self) -> WindEstimate:
        """The wind, its direction and 1σ, and the drag flown now (changes once a step)."""
        if self._cache is None:
            self._cache = self._estimate()
        return self._cache

    def _estimate(self) -> WindEstimate:
        x, p = self._x, self._p
        drag = DragModel(float(x[2]), float(x[3]))
        sa, sb = math.sqrt(max(p[2, 2], 0.0)), math.sqrt(max(p[3, 3], 0.0))
        if not self._started:
            return WindEstimate(self._t_s, (math.nan, math.nan), math.nan, math.nan, math.nan, math.nan,
                                drag, sa, sb, False)
        wn, we = float(x[0]), float(x[1])
        speed = math.hypot(wn, we)
        if speed > _MIN_SPEED_M_S:
            u = np.array([wn, we]) / speed
        else:
            u = np.array([1.0, 0.0])
        pw = p[:2, :2]
        s_sig = math.sqrt(max(float(u @ pw @ u), 0.0))
        perp = np.array([-u[1], u[0]])
        c_sig = math.sqrt(max(float(perp @ pw @ perp), 0.0))
        dir_sig = min(math.degrees(math.atan2(c_sig, max(speed, _MIN_SPEED_M_S))), 180.0)
        f = drag.secant_per_s(speed)
        f_sig = math.sqrt(max(p[2, 2] + 2.0 * speed * p[2, 3] + speed * speed * p[3, 3], 0.0))
        return WindEstimate(self._t_s, (wn, we), speed, from_direction_deg(wn, we) if speed > _MIN_SPEED_M_S
                            else math.nan, s_sig, dir_sig, drag, sa, sb, f > 0.0 and f_sig < 0.25 * f)

    def wind_ne_m_s(self) -> tuple[float, float]:
        """Air velocity (m/s, n/e)."""
        return self.estimate().wind_ne_m_s

    def speed_m_s(self) -> float:
        return self.estimate().speed_m_s

    def from_deg(self) -> float:
        return self.estimate().from_deg

    def drag(self) -> DragModel:
        return DragModel(float(self._x[2]), float(self._x[3]))


def _measure(x: FloatArray, v: FloatArray, lag_s: float) -> tuple[FloatArray, FloatArray]:
    """(1) at state ``x = [w_n, w_e, a, b, ẇ_n, ẇ_e]`` and lagged velocity ``v``, the wind
    taken ``lag_s`` ago (``w − lag·ẇ``, as d̂ sees it): d and ∂d/∂x (2×6)."""
    r = x[:2] - lag_s * x[4:6] - v
    s = float(np.hypot(r[0], r[1]))
    a, b = float(x[2]), float(x[3])
    jac = np.empty((2, 6))
    # ∂/∂w of (a + b s) r = (a + b s) I + b r rᵀ / s; r rᵀ / s → 0 as s → 0
    rr = np.outer(r, r) / s if s > _MIN_SPEED_M_S else np.zeros((2, 2))
    jac[:, :2] = (a + b * s) * np.eye(2) + b * rr
    jac[:, 2] = r
    jac[:, 3] = s * r
    jac[:, 4:] = -lag_s * jac[:, :2]
    return (a + b * s) * r, jac


@dataclass(frozen=True, slots=True)
class DragFit:
    """A batch fit of (1) with a constant wind (:func:`fit_drag`).

    ``drag`` the coefficients, ``wind_ne_m_s`` the wind, ``sigma`` the 1σ of
    ``(w_n, w_e, a, b)``, ``rms_m_s2`` the residual, ``n`` the samples, ``ok`` False
    when the data cannot separate ``a`` from ``b`` (too little change in airspeed) or
    the fit did not converge; ``reason`` says why.
    """

    drag: DragModel
    wind_ne_m_s: tuple[float, float]
    sigma: tuple[float, float, float, float]
    rms_m_s2: float
    n: int
    ok: bool
    reason: str = ""


def fit_drag(d_hat_ne_m_s2: Sequence[Sequence[float]], velocity_ne_m_s: Sequence[Sequence[float]], *,
             dt_s: float, dhat_lag_tau_s: float = 0.1, iterations: int = 20) -> DragFit:
    """Fit ``(w_n, w_e, a, b)`` of (1) to d̂ and the velocity sampled every ``dt_s`` (s).

    The velocity is lagged by ``(τs + 1)⁻²`` as the DOB lags d̂. Non-finite rows are
    dropped. A constant wind is assumed over the window: use a steady stretch.
    """
    d = np.asarray(d_hat_ne_m_s2, dtype=float).reshape(-1, 2)
    v = np.asarray(velocity_ne_m_s, dtype=float).reshape(-1, 2)
    n = min(len(d), len(v))
    d, v = d[:n], _lag(v[:n], dt_s, dhat_lag_tau_s)
    keep = np.all(np.isfinite(d), axis=1) & np.all(np.isfinite(v), axis=1)
    d, v = d[keep], v[keep]
    nan4 = (math.nan,) * 4
    if len(d) < 10:
        return DragFit(DragModel(math.nan, math.nan), (math.nan, math.nan), nan4, math.nan, len(d), False,
                       "fewer than 10 finite samples")
    # a linear start: d = c (w − v) ⇒ d = c·w − c·v, per axis with a shared slope
    vc, dc = v - v.mean(axis=0), d - d.mean(axis=0)
    den = float(np.sum(vc * vc))
    c0 = max(-float(np.sum(vc * dc)) / den, 0.05) if den > 1e-9 else 0.15
    x = np.array([*(v.mean(axis=0) + d.mean(axis=0) / c0), c0, 0.0])
    for _ in range(max(1, iterations)):
        res, jac = _stack(x, d, v)
        try:
            step, *_ = np.linalg.lstsq(jac, res, rcond=None)
        except np.linalg.LinAlgError:
            break
        x = x + step
        x[2], x[3] = max(x[2], 0.0), max(x[3], 0.0)
        if float(np.max(np.abs(step))) < 1e-9:
            break
    res, jac = _stack(x, d, v)
    dof = max(len(res) - 4, 1)
    rms = float(np.sqrt(np.mean(res ** 2)))
    try:
        cov = np.linalg.inv(jac.T @ jac) * float(res @ res) / dof
        sig = tuple(float(math.sqrt(max(c, 0.0))) for c in np.diag(cov))
    except np.linalg.LinAlgError:
        sig = nan4
    ok = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(sig)))
    s = float(np.hypot(x[0] - v[:, 0].mean(), x[1] - v[:, 1].mean()))
    reason = "" if ok else "singular: no change in airspeed"
    if ok and math.hypot(sig[2], s * sig[3]) > 0.25 * (x[2] + x[3] * s):
        ok, reason = False, "the airspeed changed too little to separate the drag from the wind"
    return DragFit(DragModel(float(x[2]), float(x[3])), (float(x[0]), float(x[1])),
                   sig if len(sig) == 4 else nan4, rms, len(d), ok, reason)


def _stack(x: FloatArray, d: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Residuals ``d − h(x)`` (2N) and the Jacobian of ``h`` (2N×4) over all samples."""
    r = x[:2] - v
    s = np.hypot(r[:, 0], r[:, 1])
    a, b = x[2], x[3]
    k = a + b * s
    pred = k[:, None] * r
    safe = np.where(s > _MIN_SPEED_M_S, s, np.inf)
    rr = r[:, :, None] * r[:, None, :] / safe[:, None, None]
    jw = k[:, None, None] * np.eye(2)[None] + b * rr
    jac = np.concatenate([jw, r[:, :, None], (s[:, None] * r)[:, :, None]], axis=2)  # N×2×4
    return (d - pred).reshape(-1), jac.reshape(-1, 4)


def _lag(v: FloatArray, dt_s: float, tau_s: float) -> FloatArray:
    """``v`` through ``(τs + 1)⁻²`` (two first-order lags), started at rest on its first row."""
    if not (tau_s > 0.0 and dt_s > 0.0) or len(v) == 0:
        return v
    k = 1.0 - math.exp(-dt_s / tau_s)
    out = np.empty_like(v)
    f1 = v[0].copy()
    f2 = v[0].copy()
    for i in range(len(v)):
        if np.all(np.isfinite(v[i])):
            f1 += k * (v[i] - f1)
            f2 += k * (f1 - f2)
        out[i] = f2
    return out


__all__ = ["DRAG_FIT_MANOEUVRE", "DragFit", "DragModel", "WindEstimate", "WindEstimator", "angle_diff_deg",
           "fit_drag", "from_direction_deg"]
