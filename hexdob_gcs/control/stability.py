"""Robust stability of the DOB loop by the small-gain theorem (thesis ch. 5).

The real inner loop is ``Λp = Λn (1 + Δ)``; with a pure extra delay Td,
``Δ(s) = e^(−s·Td) − 1`` (eq. 5.4). The DOB loop's complementary sensitivity is Q
(eq. 5.5), so the loop is robustly stable when ``‖Δ·Q‖∞ < 1`` (eq. 5.6).

Td here is the delay the observer does *not* model. The thesis's observer models none
(``Δ = e^(−s·Tp) − 1`` for the whole loop delay Tp); when the DOB carries the identified
delay in its command path (``AccelDOB(model_delay_s=Td_model)``), the nominal model is
``Λn·e^(−s·Td_model)`` and only the remainder Tp − Td_model (the model error) enters Δ,
so the bound on τ falls with it.

For Q of eq. 4.4 the norm depends on Td/τ only, and it falls as τ grows, so the
smallest stable τ (``τ_min``) and the τ that meets a stated margin (default
``‖Δ·Q‖∞ ≤ 0.5``, i.e. a factor two on the small-gain bound) are found by bisection.

The norm is evaluated on a dense log grid and refined around the peak; this reproduces
CONTROL.md's table (Td = 0.1 s: 1.03 at τ = 0.04 s, 0.48 at τ = 0.10 s, 0.20 at τ = 0.25 s).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hexdob_gcs.control.lti import TransferFunction
from hexdob_gcs.control.qfilter import q_mag, q_tf

FloatArray = NDArray[np.float64]

#: Default robustness margin: recommend the smallest τ with ‖Δ·Q‖∞ ≤ this.
DEFAULT_MARGIN = 0.5

#: The fraction of the fitted delay that τ is budgeted for on top of the fit's own
#: uncertainty (see :func:`hexdob_gcs.identify.recommend.recommend`): the delay of a real vehicle's chain varies in
#: flight (ArduPilot's SITL at speed-up 2: 28 to 43 ms between flights, axes and winds;
#: PX4's SIH 20 to 47 ms run to run), and the τ that keeps the margin for one flight's
#: interval alone sits at the edge of stability. Calibrated on ArduPilot's SITL (second
#: order + 38 ms, 30 s holds, m): τ 0.020 s diverged in sine-5-3; 0.047 s (an allowance
#: of 1.0) held sine 0.08 and the gust 0.22 max but 0.52 and 0.66 in Dryden turbulence
#: (ArduPilot's own 0.04); 0.060 s held Dryden 0.032 and 0.076 s 0.029; 0.065 s (1.5)
#: sine 0.11, gust 0.36 max.
DEFAULT_DELAY_VARIATION = 1.5


class TauBelowBound(ValueError):
    """A Q-filter τ below the small-gain stability bound was asked for.

    Pure (a ``ValueError``): the config layer wraps it into a ``ConfigError`` that names
    the key and the file (``hexdob_gcs.config.TauConfigError``, still a ``TauBelowBound``).

    Attributes
    ----------
    tau_s : float
        The τ asked for (s).
    bound_s : float
        The smallest τ (s) with ``‖Δ·Q‖∞ < 1`` for the analysis delay.
    delay_s : float
        The unmodelled delay Td (s) of ``Δ = e^(−s·Td) − 1`` the bound is for.
    """

    def __init__(self, tau_s: float, bound_s: float, delay_s: float) -> None:
        self.tau_s = tau_s
        self.bound_s = bound_s
        self.delay_s = delay_s
        super().__init__(tau_below_bound_message(tau_s, bound_s, delay_s))

    def __reduce__(self) -> tuple[type, tuple[float, float, float]]:
        return (type(self), (self.tau_s, self.bound_s, self.delay_s))


def tau_below_bound_message(tau_s: float, bound_s: float, delay_s: float) -> str:
    """The text of :class:`TauBelowBound` (also used by the config layer's wrapper)."""
    return (f"q_tau_s = {tau_s:.4g} s is below the robust-stability bound tau_min = "
            f"{bound_s:.4f} s for delay_s = {delay_s:.4g} s (||dQ||inf >= 1); use "
            f"q_tau_s >= {bound_s:.4f} s or pass an explicit override")


def delay_delta(w_rad_s: ArrayLike, delay_s: float) -> NDArray[np.complex128]:
    """``Δ(jω) = e^(−jω·Td) − 1`` (multiplicative uncertainty of a pure delay)."""
    w = np.asarray(w_rad_s, dtype=float)
    return np.asarray(np.exp(-1j * w * delay_s) - 1.0, dtype=np.complex128)


def _delay_norm_at(w: FloatArray, delay_s: float, tau_s: float, a0: float, a1: float
                   ) -> FloatArray:
    # |e^{-jωT} - 1| = 2|sin(ωT/2)|: exact and cheaper than complex exponentials.
    return np.asarray(2.0 * np.abs(np.sin(0.5 * w * delay_s)) * q_mag(w, tau_s, a0, a1),
                      dtype=float)


def _refine_max(f: Callable[[FloatArray], FloatArray], w: FloatArray) -> float:
    vals = f(w)
    k = int(np.argmax(vals))
    best = float(vals[k])
    lo = w[max(k - 1, 0)]
    hi = w[min(k + 1, w.size - 1)]
    for _ in range(3):
        ww = np.linspace(lo, hi, 201)
        vv = f(ww)
        j = int(np.argmax(vv))
        best = max(best, float(vv[j]))
        lo, hi = ww[max(j - 1, 0)], ww[min(j + 1, ww.size - 1)]
    return best


def hinf_delay(delay_s: float, tau_s: float, a0: float = 1.0, a1: float = 2.0,
               n: int = 4000) -> float:
    """``‖Δ·Q‖∞`` for ``Δ = e^(−s·Td) − 1`` and Q(τ, a0, a1).

    The grid spans 1e-3/τ … 1e3/τ and 1e-2/Td … 1e2·(2π/Td) (log spaced), then the peak
    is refined locally; the result is the supremum to well under 0.1 %.
    """
    if delay_s <= 0.0:
        return 0.0
    lo = min(1e-3 / tau_s, 1e-2 / delay_s)
    hi = max(1e3 / tau_s, 1e2 * 2.0 * math.pi / delay_s)
    w = np.logspace(math.log10(lo), math.log10(hi), n)
    return _refine_max(lambda ww: _delay_norm_at(ww, delay_s, tau_s, a0, a1), w)


def hinf_freq_data(w_rad_s: ArrayLike, delta: ArrayLike, tau_s: float, a0: float = 1.0,
                   a1: float = 2.0) -> float:
    """``max |Δ(jω)·Q(jω)|`` over measured frequency data ``(ω_k, Δ(jω_k))``.

    ``delta`` is complex (or its magnitude); only ``|Δ|`` matters for the small gain.
    The result is only as good as the frequency coverage of the data.
    """
    w = np.asarray(w_rad_s, dtype=float).ravel()
    d = np.abs(np.asarray(delta).ravel())
    if w.shape != d.shape or w.size == 0:
        raise ValueError("frequency data needs equally long, non-empty w and delta arrays")
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(d))):
        raise ValueError("frequency data must be finite")
    return float(np.max(d * q_mag(w, tau_s, a0, a1)))


def _bisect_tau(norm_of_tau: Callable[[float], float], level: float,
                tau_lo: float = 1e-4, tau_hi: float = 100.0, tol_s: float = 1e-6) -> float:
    """Smallest τ with norm(τ) < level (norm decreasing in τ); scan then bisect."""
    taus = np.logspace(math.log10(tau_lo), math.log10(tau_hi), 61)
    vals = [norm_of_tau(float(t)) for t in taus]
    bad = [i for i, v in enumerate(vals) if v >= level]
    if not bad:
        return float(taus[0])
    i = bad[-1]
    if i == len(taus) - 1:
        raise ValueError(f"no tau up to {tau_hi} s gives ||dQ||inf < {level}")
    lo, hi = float(taus[i]), float(taus[i + 1])
    while hi - lo > tol_s:
        mid = 0.5 * (lo + hi)
        if norm_of_tau(mid) >= level:
            lo = mid
        else:
            hi = mid
    return hi


@functools.lru_cache(maxsize=256)
def tau_min_delay(delay_s: float, a0: float = 1.0, a1: float = 2.0) -> float:
    """Smallest τ (s) with ``‖Δ·Q‖∞ < 1`` for a pure delay Td (0 for Td = 0)."""
    if delay_s <= 0.0:
        return 0.0
    return _bisect_tau(lambda t: hinf_delay(delay_s, t, a0, a1, n=1500), 1.0)


@functools.lru_cache(maxsize=256)
def tau_recommended_delay(delay_s: float, a0: float = 1.0, a1: float = 2.0,
                          margin: float = DEFAULT_MARGIN, round_to_s: float = 1e-3) -> float:
    """Smallest τ (s) with ``‖Δ·Q‖∞ ≤ margin``, rounded up to ``round_to_s``."""
    if not (0.0 < margin < 1.0):
        raise ValueError(f"margin must be in (0, 1), got {margin!r}")
    if delay_s <= 0.0:
        return round_to_s
    t = _bisect_tau(lambda tt: hinf_delay(delay_s, tt, a0, a1, n=1500), margin)
    return math.ceil(t / round_to_s - 1e-9) * round_to_s


def tau_min_freq_data(w_rad_s: ArrayLike, delta: ArrayLike, a0: float = 1.0, a1: float = 2.0,
                      level: float = 1.0) -> float:
    """Smallest τ with ``max |Δ·Q| < level`` for measured ``Δ`` frequency data."""
    return _bisect_tau(lambda t: hinf_freq_data(w_rad_s, delta, t, a0, a1), level)


@dataclass(frozen=True)
class BodeData:
    """Magnitudes (dB) of ``Δ⁻¹`` and of Q for several τ on one grid (thesis Fig. 5.4)."""

    w_rad_s: FloatArray
    delta_inv_db: FloatArray
    q_db: dict[float, FloatArray]


def bode_data(delay_s: float, taus_s: list[float], a0: float = 1.0, a1: float = 2.0,
              w_rad_s: ArrayLike | None = None) -> BodeData:
    """Bode magnitudes of ``Δ⁻¹`` (Δ = e^(−sTd) − 1) and ``Q(τ)`` for each τ."""
    w = np.logspace(-1, 3, 800) if w_rad_s is None else np.asarray(w_rad_s, dtype=float)
    dmag = np.abs(delay_delta(w, delay_s))
    with np.errstate(divide="ignore"):
        dinv_db = -20.0 * np.log10(np.maximum(dmag, 1e-300))
    qs = {float(t): 20.0 * np.log10(np.abs(q_tf(t, a0, a1).freqresp(w))) for t in taus_s}
    return BodeData(w_rad_s=w, delta_inv_db=np.asarray(dinv_db, dtype=float), q_db=qs)


def outer_loop_tf(kp_pos: float, kp_vel: float, ki_vel: float, kd_vel: float,
                  vel_deriv_lpf_hz: float) -> TransferFunction:
    """``O(s) = C(s)/s²``: position error → acceleration command of the cascade.

    ``C(s) = (K_v + K_i/s)(K_p + s) + K_d·s²·ω_c/(s + ω_c)`` (P on position, PID on
    velocity with a low-passed derivative on the measurement), divided by s² because
    the loop closes through the double integrator ``x = a/s²``.
    """
    wc = 2.0 * math.pi * vel_deriv_lpf_hz
    num = np.polyadd(
        np.polymul(np.polymul([kp_vel, ki_vel], [1.0, kp_pos]), [1.0, wc]),
        [kd_vel * wc, 0.0, 0.0, 0.0],
    )
    den = np.polymul([1.0, 0.0, 0.0, 0.0], [1.0, wc])
    return TransferFunction.of(num, den)


def hinf_delay_full_loop(delay_s: float, tau_s: float, nominal: TransferFunction,
                         outer: TransferFunction, a0: float = 1.0, a1: float = 2.0,
                         n: int = 4000, model_delay_s: float = 0.0) -> float:
    """``‖Δ·T‖∞`` with the outer position loop closed (a tighter test than ‖Δ·Q‖∞).

    With the perturbation at the inner loop's output, ``a = P(1 + Δ)u`` where
    ``P = Λn·e^(−s·Tm)`` is the nominal model with the delay the DOB models
    (``model_delay_s`` = Tm, 0 in the thesis), the DOB command
    ``u = (u_r − Q Λn⁻¹ a)/(1 − Q e^(−s·Tm))`` and the cascade ``u_r = −O·a``, the loop
    seen by Δ has the complementary sensitivity

        ``T = (Q·e^(−s·Tm) + P·O) / (1 + P·O)``

    which is ``Q·e^(−s·Tm)`` (same magnitude as Q: the thesis's eq. 5.5) when the outer
    loop is open. The outer loop adds gain near its crossover, so the DOB's real
    stability bound on τ is larger than ‖Δ·Q‖∞ alone says.
    """
    if delay_s <= 0.0:
        return 0.0
    lo = min(1e-3 / tau_s, 1e-2 / delay_s)
    hi = max(1e3 / tau_s, 1e2 * 2.0 * math.pi / delay_s)
    w = np.logspace(math.log10(lo), math.log10(hi), n)
    q = q_tf(tau_s, a0, a1)

    def f(ww: FloatArray) -> FloatArray:
        lag = np.exp(-1j * ww * model_delay_s) if model_delay_s > 0.0 else 1.0
        lo_ = nominal.freqresp(ww) * lag * outer.freqresp(ww)
        t = (q.freqresp(ww) * lag + lo_) / (1.0 + lo_)
        return np.asarray(2.0 * np.abs(np.sin(0.5 * ww * delay_s)) * np.abs(t), dtype=float)

    return _refine_max(f, w)


@functools.lru_cache(maxsize=64)
def tau_min_full_loop(delay_s: float, nominal: TransferFunction, outer: TransferFunction,
                      a0: float = 1.0, a1: float = 2.0, level: float = 1.0,
                      model_delay_s: float = 0.0) -> float:
    """Smallest τ with ``‖Δ·T‖∞ < level`` with the outer loop closed (s).

    ``model_delay_s``: the delay the DOB models (see :func:`hinf_delay_full_loop`).
    """
    if delay_s <= 0.0:
        return 0.0
    return _bisect_tau(
        lambda t: hinf_delay_full_loop(delay_s, t, nominal, outer, a0, a1, n=1500,
                                       model_delay_s=model_delay_s), level)
