"""A detector for a DOB whose model does not match its vehicle (pure, one step a period).

The DOB's estimate is the filtered model residual: with the vehicle's inner loop
``Λp = Λn·(1 + Δ)`` it is ``d̂ = Q·Λn⁻¹·d_w + Q·Δ·u`` (CONTROL.md). The wind ``d_w`` is
slow next to the inner loop, so what d̂ does **at the inner loop's frequencies** is the
``Q·Δ·u`` term: a model that fits keeps it small (``‖Δ·Q‖∞`` below the margin τ was
chosen for), a model that does not makes the loop ``u → d̂ → u`` ring or grow, and the
vehicle then swings against its tilt limit. Seen on ArduPilot's SITL hexa flown with the
thesis vehicle's model: d̂ swinging ±4 m/s² at 0.8 Hz, the tilt at ArduPilot's 30° limit
in two periods out of three, the hold 35× worse than the cascade alone.

:class:`ModelGuard` watches two signals of each period, while the DOB is flown:

``ring``
    The RMS (both axes, m/s²) of d̂ in the inner loop's band: d̂ through a second-order
    high-pass at ``band_lo_hz`` (a ramp or a step of the wind leaves it at zero) and a
    first-order low-pass at ``band_hi_hz`` (sensor noise), squared and averaged over
    ``window_s``. Its swings from one side to the other (crossings of a band of
    ``±hysteresis × ring_limit``) give the frequency reported.
``saturation``
    The share of periods whose command hit the tilt limit, averaged over ``window_s``.

The **score** is ``ring / ring_limit_m_s2`` (:attr:`ModelGuard.score`). It counts only
while the ring is confirmed by saturation (``saturation ≥ saturation_confirm``) or by a
ring so large that it needs no confirmation (``score ≥ ring_alone``). A score at or above 1 for
``trip_s`` in a row, during which the ring swung ``swings`` times (a ring swings on; a
step or a gust of the wind, which the high-pass also shows, swings once or twice), trips (:meth:`ModelGuard.update` returns True once); the detector then
waits ``grace_s`` (:meth:`ModelGuard.rearm`, called by whoever acted on the trip) before
it counts again, so the caller can try a remedy and see whether it worked.

Plain floats throughout (no numpy per period). Pure: no clocks, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def _pos(name: str, v: float) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class GuardSpec:
    """The detector's thresholds (see the module docstring for what each signal is).

    Attributes
    ----------
    band_lo_hz, band_hi_hz : float
        The inner loop's band (Hz): d̂ is high-passed (2nd order) at ``band_lo_hz`` and
        low-passed (1st order) at ``band_hi_hz``.
    window_s : float
        Averaging time (s) of the ring's mean square and of the saturation share.
    ring_limit_m_s2 : float
        Ring RMS (m/s², both axes) that scores 1.
    saturation_confirm : float
        Share of tilt-saturated periods, in [0, 1], that confirms a ring.
    ring_alone : float
        A score at which the ring counts without saturation (≥ 1).
    trip_s : float
        How long (s) the score must stay at or above 1 to trip.
    swings : int
        How many times the ring must swing from one side to the other (crossings of
        ``±hysteresis × ring_limit``) while the score stays at or above 1: a ring swings
        on, a step or a gust of the wind swings once or twice and is gone.
    hysteresis : float
        The crossing band, as a share of ``ring_limit_m_s2``, in (0, 1].
    sustain : float
        A swing whose peak is below this share of the one before it, in [0, 1), is a
        transient dying out (a stable loop answering a step of the wind, the tilt limit
        included), not a ring: the count of swings starts again. Through the band's filters a
        ring-down with a damping ratio of 0.15 or more (0.5-2 Hz, up to 12 m/s²) never makes
        four swings at 0.7 (tests/unit/control/test_control_guard.py); a ring at the tilt
        limit keeps its size.
    grace_s : float
        After :meth:`ModelGuard.reset` or :meth:`ModelGuard.rearm`: time (s) before
        the detector counts (its filters settle, a remedy takes effect).
    mean_s : float
        Averaging time (s) of d̂'s slow mean (:attr:`ModelGuard.d_hat_mean_m_s2`: the
        wind under the ring, what the cascade must take over when the DOB goes off).
    """

    band_lo_hz: float = 0.4
    band_hi_hz: float = 4.0
    window_s: float = 1.0
    ring_limit_m_s2: float = 1.0
    saturation_confirm: float = 0.2
    ring_alone: float = 2.0
    trip_s: float = 1.0
    swings: int = 4
    hysteresis: float = 0.5
    sustain: float = 0.7
    grace_s: float = 1.0
    mean_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("band_lo_hz", "band_hi_hz", "window_s", "ring_limit_m_s2", "trip_s", "grace_s", "mean_s"):
            _pos(name, getattr(self, name))
        if not self.band_lo_hz < self.band_hi_hz:
            raise ValueError(f"band_lo_hz = {self.band_lo_hz} must be below band_hi_hz = {self.band_hi_hz}")
        if not (math.isfinite(self.saturation_confirm) and 0.0 <= self.saturation_confirm <= 1.0):
            raise ValueError(f"saturation_confirm must be in [0, 1], got {self.saturation_confirm!r}")
        if not (math.isfinite(self.ring_alone) and self.ring_alone >= 1.0):
            raise ValueError(f"ring_alone must be >= 1, got {self.ring_alone!r}")
        if isinstance(self.swings, bool) or not isinstance(self.swings, int) or self.swings < 0:
            raise ValueError(f"swings must be a whole number >= 0, got {self.swings!r}")
        if not (math.isfinite(self.hysteresis) and 0.0 < self.hysteresis <= 1.0):
            raise ValueError(f"hysteresis must be in (0, 1], got {self.hysteresis!r}")
        if not (math.isfinite(self.sustain) and 0.0 <= self.sustain < 1.0):
            raise ValueError(f"sustain must be in [0, 1), got {self.sustain!r}")


class _HighPass2:
    """Second-order Butterworth high-pass (Tustin, prewarped), one axis, direct form II
    transposed; starts at rest on its first input (no step transient)."""

    __slots__ = ("_a1", "_a2", "_b0", "_b1", "_b2", "_primed", "_z1", "_z2")

    def __init__(self, f_hz: float, dt_s: float) -> None:
        k = math.tan(math.pi * f_hz * dt_s)
        q = math.sqrt(2.0)
        n = 1.0 / (1.0 + q * k + k * k)
        self._b0, self._b1, self._b2 = n, -2.0 * n, n
        self._a1 = 2.0 * (k * k - 1.0) * n
        self._a2 = (1.0 - q * k + k * k) * n
        self._z1 = self._z2 = 0.0
        self._primed = False

    def reset(self) -> None:
        self._z1 = self._z2 = 0.0
        self._primed = False

    def step(self, x: float) -> float:
        if not self._primed:
            # the steady state of a constant input x (y = 0; b0 + b1 + b2 = 0)
            self._z1 = -self._b0 * x
            self._z2 = self._b2 * x
            self._primed = True
        y = self._b0 * x + self._z1
        self._z1 = self._b1 * x - self._a1 * y + self._z2
        self._z2 = self._b2 * x - self._a2 * y
        return y


class ModelGuard:
    """The wrong-model detector (see the module docstring); one :meth:`update` a period.

    Parameters
    ----------
    dt_s : float
        The period (s) the filters are designed for (:meth:`set_period` to change it).
    spec : GuardSpec
        Thresholds.
    """

    def __init__(self, dt_s: float, spec: GuardSpec | None = None) -> None:
        self.spec = spec if spec is not None else GuardSpec()
        self._dt_s = 0.0
        self.set_period(dt_s)
        self.reset()

    # -- setters ----------------------------------------------------------------------
    def set_period(self, dt_s: float) -> None:
        """Redesign the filters for period ``dt_s`` (s); their state restarts at rest.

        Raises ``ValueError`` for a period that is not positive and finite, or whose
        Nyquist frequency is not above the band."""
        dt = _pos("dt_s", dt_s)
        if self.spec.band_hi_hz >= 0.5 / dt:
            raise ValueError(f"band_hi_hz = {self.spec.band_hi_hz} Hz is not below the Nyquist "
                             f"frequency {0.5 / dt:g} Hz of dt_s = {dt} s")
        self._dt_s = dt
        self._hp = (_HighPass2(self.spec.band_lo_hz, dt), _HighPass2(self.spec.band_lo_hz, dt))
        self._lp_k = 1.0 - math.exp(-2.0 * math.pi * self.spec.band_hi_hz * dt)
        self._avg_k = 1.0 - math.exp(-dt / self.spec.window_s)
        self._mean_k = 1.0 - math.exp(-dt / self.spec.mean_s)
        self._lp = [0.0, 0.0]

    def reset(self) -> None:
        """Forget everything (the DOB was switched on, a new model): counts after ``grace_s``."""
        for hp in self._hp:
            hp.reset()
        self._lp = [0.0, 0.0]
        self._ms = 0.0
        self._sat = 0.0
        self._mean: list[float] | None = None
        self._side = [0, 0]  # per axis: the side of the crossing band the ring was last on
        self._peak_v = [0.0, 0.0]  # per axis: the largest |ring| of the swing under way
        self._last_peak_v = [0.0, 0.0]  # ... and of the swing before it
        self._last_cross_s = [math.nan, math.nan]
        self._half_period_s = math.nan
        self._over_s = 0.0
        self._over_swings = [0, 0]
        self._grace_s = self.spec.grace_s
        self._peak_score = 0.0
        self.active_s = 0.0

    def rearm(self) -> None:
        """After acting on a trip: forget the ring's average and the count (the filters
        keep running), wait ``grace_s``, then judge afresh."""
        self._ms = 0.0
        self._sat = 0.0
        self._over_s = 0.0
        self._over_swings = [0, 0]
        self._grace_s = self.spec.grace_s

    # -- getters ----------------------------------------------------------------------
    @property
    def dt_s(self) -> float:
        """The period (s) the filters are designed for."""
        return self._dt_s

    @property
    def ring_m_s2(self) -> float:
        """RMS (m/s², both axes) of d̂ in the band, over the last ``window_s``."""
        return math.sqrt(self._ms)

    @property
    def saturation(self) -> float:
        """Share of tilt-saturated periods over the last ``window_s``, in [0, 1]."""
        return self._sat

    @property
    def frequency_hz(self) -> float:
        """The ring's frequency (Hz) from the time between its swings (NaN before two)."""
        return 0.5 / self._half_period_s if self._half_period_s > 0.0 else math.nan

    @property
    def d_hat_mean_m_s2(self) -> tuple[float, float]:
        """d̂'s slow mean (NED x, y; m/s², over ``mean_s``): the wind under any ring."""
        m = self._mean
        return (m[0], m[1]) if m is not None else (0.0, 0.0)

    @property
    def score(self) -> float:
        """``ring / ring_limit``: 1 and above is a ring the guard acts on (if confirmed)."""
        return self.ring_m_s2 / self.spec.ring_limit_m_s2

    @property
    def counting_score(self) -> float:
        """:attr:`score` where it counts (confirmed, past the grace time), else 0."""
        s = self.score
        if self._grace_s > 0.0:
            return 0.0
        if s >= self.spec.ring_alone or self._sat >= self.spec.saturation_confirm:
            return s
        return 0.0

    @property
    def peak_score(self) -> float:
        """The largest :attr:`counting_score` since :meth:`reset` (what a replay reports)."""
        return self._peak_score

    @property
    def over_s(self) -> float:
        """How long (s) the counting score has been at or above 1 without a break."""
        return self._over_s

    @property
    def over_swings(self) -> int:
        """How many swings the ring made in that time (on the axis that swung most)."""
        return max(self._over_swings)

    # -- the period ---------------------------------------------------------------------
    def update(self, d_hat_x: float, d_hat_y: float, tilt_saturated: bool, active: bool = True) -> bool:
        """One period: d̂ (NED x, y; m/s²) and whether the command hit the tilt limit.

        ``active`` False (the DOB not flown this period) resets the detector. Non-finite
        d̂ is skipped. Returns True in the period the detector trips (once; :meth:`rearm`
        or :meth:`reset` to judge again).
        """
        if not active:
            if self.active_s > 0.0:
                self.reset()
            return False
        if not math.isfinite(d_hat_x + d_hat_y):
            return False
        dt = self._dt_s
        self.active_s += dt
        bx = self._hp[0].step(d_hat_x)
        by = self._hp[1].step(d_hat_y)
        k = self._lp_k
        lp = self._lp
        lp[0] += k * (bx - lp[0])
        lp[1] += k * (by - lp[1])
        a = self._avg_k
        self._ms += a * (lp[0] * lp[0] + lp[1] * lp[1] - self._ms)
        self._sat += a * ((1.0 if tilt_saturated else 0.0) - self._sat)
        m = self._mean
        if m is None:
            self._mean = [d_hat_x, d_hat_y]
        else:
            m[0] += self._mean_k * (d_hat_x - m[0])
            m[1] += self._mean_k * (d_hat_y - m[1])
        sx = self._swing(0, lp[0])
        sy = self._swing(1, lp[1])
        if self._grace_s > 0.0:
            self._grace_s -= dt
            return False
        s = self.counting_score
        if s > self._peak_score:
            self._peak_score = s
        sw = self._over_swings
        if s < 1.0:
            self._over_s = 0.0
            sw[0] = sw[1] = 0
            return False
        need_s, need_n = self.spec.trip_s, self.spec.swings
        was = self._over_s >= need_s and max(sw) >= need_n
        self._over_s += dt
        # a swing that died out restarts its axis's count; a sustained one adds to it
        sw[0] = 0 if sx < 0 else sw[0] + sx
        sw[1] = 0 if sy < 0 else sw[1] + sy
        return not was and self._over_s >= need_s and max(sw) >= need_n

    def _swing(self, axis: int, v: float) -> int:
        """1 when the band signal ``v`` of ``axis`` has crossed the band to the other side
        with a swing as large as ``sustain`` of the one before; -1 when it crossed with a
        smaller one (dying out); 0 while it has not crossed."""
        h = self.spec.hysteresis * self.spec.ring_limit_m_s2
        a = abs(v)
        if a > self._peak_v[axis]:
            self._peak_v[axis] = a
        side = 1 if v > h else -1 if v < -h else 0
        last = self._side[axis]
        if side == 0 or side == last:
            return 0
        self._side[axis] = side
        # the swing just ended (on the side it left) against the one before it
        ended, before = self._peak_v[axis], self._last_peak_v[axis]
        self._last_peak_v[axis] = ended
        self._peak_v[axis] = a
        if last == 0:
            return 0
        dying = before > 0.0 and ended < self.spec.sustain * before
        t = self.active_s
        if math.isfinite(self._last_cross_s[axis]):
            half = t - self._last_cross_s[axis]
            hp = self._half_period_s
            self._half_period_s = half if not hp > 0.0 else 0.5 * (hp + half)
        self._last_cross_s[axis] = t
        return -1 if dying else 1
