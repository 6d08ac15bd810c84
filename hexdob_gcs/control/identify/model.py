"""The models fitted (lag, second order, eq. 2.18) and their exact ZOH discretisation with a delay."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import linalg, signal

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Model kinds, simplest first (ties in the selection go to the simpler one).
MODEL_KINDS = ("lag", "second-order", "pid")


@dataclass(frozen=True)
class PidGains:
    """Attitude PID gains and inertia of eq. 2.18 (N·m/rad, N·m/(rad·s), N·m·s/rad, kg·m²)."""

    inertia_kg_m2: float
    p_gain: float
    i_gain: float
    d_gain: float


@dataclass(frozen=True)
class Model:
    """A fitted (or true) inner-loop model with its delay and DC gain.

    ``params`` holds the shape parameters by name: ``{"T_s"}`` for ``"lag"``,
    ``{"omega_rad_s", "zeta"}`` for ``"second-order"``, ``{"gain_scale"}`` for ``"pid"``
    (with ``pid`` giving the gains). ``gain`` is K, ``delay_s`` is Td.
    """

    kind: str
    params: dict[str, float]
    delay_s: float
    gain: float = 1.0
    pid: PidGains | None = None

    def tf(self) -> tuple[FloatArray, FloatArray]:
        """``(num, den)`` of the undelayed, unit-gain model (descending powers of s)."""
        if self.kind == "lag":
            return np.array([1.0]), np.array([self.params["T_s"], 1.0])
        if self.kind == "second-order":
            w, z = self.params["omega_rad_s"], self.params["zeta"]
            return np.array([w * w]), np.array([1.0, 2.0 * z * w, w * w])
        if self.kind == "pid":
            g = self.pid
            if g is None:
                raise ValueError("a pid model needs its gains")
            c = self.params.get("gain_scale", 1.0)
            return (np.array([c * g.d_gain, c * g.p_gain, c * g.i_gain]),
                    np.array([g.inertia_kg_m2, c * g.d_gain, c * g.p_gain, c * g.i_gain]))
        raise ValueError(f"unknown model kind {self.kind!r}")

    def freqresp(self, w_rad_s: ArrayLike, with_delay: bool = True) -> ComplexArray:
        """``K·Λ(jω)·e^(−jω·Td)`` (or without the delay)."""
        w = np.asarray(w_rad_s, dtype=float)
        num, den = self.tf()
        s = 1j * w
        h = self.gain * np.polyval(num, s) / np.polyval(den, s)
        if with_delay:
            h = h * np.exp(-s * self.delay_s)
        return np.asarray(h, dtype=np.complex128)

    def step_response(self, t_s: ArrayLike) -> FloatArray:
        """Unit-step response at ``t_s`` (s), delay included."""
        t = np.asarray(t_s, dtype=float)
        num, den = self.tf()
        tt = np.clip(t - self.delay_s, 0.0, None)
        end = float(np.max(tt)) if tt.size else 0.0
        if end <= 0.0:
            return np.zeros_like(tt)
        # on a uniform grid (lsim needs one), then interpolated at the times asked for
        grid = np.linspace(0.0, end, max(2, min(200_001, tt.size * 4 + 1)))
        _, y = signal.step((num, den), T=grid)
        return np.asarray(self.gain * np.interp(tt, grid, y), dtype=float)

    @property
    def n_params(self) -> int:
        """Free parameters fitted (shape + delay + gain)."""
        return len(self.params) + 2

    def summary(self) -> dict[str, float]:
        out = {"delay_s": self.delay_s, "gain": self.gain}
        out.update(self.params)
        return out


_SS_CACHE: dict[tuple[tuple[float, ...], tuple[float, ...], float], tuple[FloatArray, ...]] = {}


def _discrete_base(num: FloatArray, den: FloatArray, dt_s: float) -> tuple[FloatArray, ...]:
    """``(A, B, C, Φ = e^(A·dt), Γ(dt), den_z)`` of a strictly proper model (cached)."""
    key = (tuple(num.tolist()), tuple(den.tolist()), dt_s)
    hit = _SS_CACHE.get(key)
    if hit is not None:
        return hit
    # controllable canonical form of num/den (den made monic)
    den = np.trim_zeros(den, "f")
    num = np.trim_zeros(num, "f")
    if num.size >= den.size:
        raise ValueError("model must be strictly proper")
    n = den.size - 1
    dn = den / den[0]
    a = np.zeros((n, n))
    a[0, :] = -dn[1:]
    if n > 1:
        a[1:, :-1] = np.eye(n - 1)
    b = np.zeros(n)
    b[0] = 1.0
    c = np.zeros(n)
    c[n - num.size:] = num / den[0]
    phi, g = _gamma(a, b, dt_s)
    den_z = np.real(np.poly(phi))
    out = (a, b, c, phi, g, np.asarray(den_z, float))
    if len(_SS_CACHE) > 4096:
        _SS_CACHE.clear()
    _SS_CACHE[key] = out
    return out


def _gamma(a: FloatArray, b: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
    """``(e^(A h), ∫₀ʰ e^(Aσ) dσ B)`` by one matrix exponential of the augmented matrix."""
    n = a.shape[0]
    if n == 1:
        ah = float(a[0, 0]) * h
        ex = math.exp(ah)
        g = (math.expm1(ah) / float(a[0, 0]) if ah != 0.0 else h) * float(b[0])
        return np.array([[ex]]), np.array([g])
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a * h
    m[:n, n] = b * h
    e = _expm_small(m)
    return e[:n, :n], e[:n, n]


def _expm_small(m: FloatArray) -> FloatArray:
    """Matrix exponential of a small matrix: scaling and squaring with a degree-12 Taylor
    sum (the scaled norm is ≤ 0.5, so the truncation error is below 1e-14); an order of
    magnitude cheaper than :func:`scipy.linalg.expm` for the 2×2…4×4 matrices here."""
    nrm = float(np.abs(m).sum(axis=1).max())
    if not math.isfinite(nrm):
        return np.asarray(linalg.expm(m), dtype=float)
    sq = max(0, math.ceil(math.log2(nrm / 0.5))) if nrm > 0.5 else 0
    x = m / (2.0 ** sq)
    out = np.eye(m.shape[0])
    term = np.eye(m.shape[0])
    for k in range(1, 13):
        term = term @ x / k
        out = out + term
    for _ in range(sq):
        out = out @ out
    return out


def _numerator(c: FloatArray, phi: FloatArray, g: FloatArray, den_z: FloatArray) -> FloatArray:
    """Numerator (descending powers of z, length n+1, leading 0) of ``C (zI − Φ)⁻¹ g``.

    From the Markov parameters ``h_i = C Φ^(i−1) g``: ``b_j = Σ_{i≤j} a_(j−i) h_i``.
    """
    n = phi.shape[0]
    h = np.empty(n)
    v = g.copy()
    for i in range(n):
        h[i] = c @ v
        v = phi @ v
    out = np.zeros(n + 1)
    for j in range(1, n + 1):
        out[j] = sum(den_z[j - i] * h[i - 1] for i in range(1, j + 1))
    return out


def delayed_zoh_filter(num: ArrayLike, den: ArrayLike, dt_s: float, delay_s: float
                       ) -> tuple[int, FloatArray, FloatArray]:
    """Exact discretisation of ``num/den · e^(−s·Td)`` for a zero-order-held input.

    Returns ``(m, b, a)``: delay the input by ``m`` whole samples, then filter it with
    ``scipy.signal.lfilter(b, a, ·)``. The fractional part ``f = Td − m·dt`` splits each
    held input between two periods (modified z-transform): over one period the state
    gets ``Γ(dt − f)`` of the current input and ``Γ(dt) − Γ(dt − f)`` of the previous one,
    ``Γ(h) = ∫₀ʰ e^(Aσ) dσ B``; so the output is smooth in ``Td`` and exact at the samples.
    """
    if delay_s < 0.0:
        raise ValueError("delay must be >= 0")
    a_c, b_c, c_c, phi, g_full, den_z = _discrete_base(np.asarray(num, float),
                                                        np.asarray(den, float), dt_s)
    m = int(math.floor(delay_s / dt_s + 1e-12))
    f = min(max(delay_s - m * dt_s, 0.0), dt_s)
    if f <= 1e-12 * dt_s:
        g_b, g_a = g_full, None
    else:
        _, g_b = _gamma(a_c, b_c, dt_s - f)
        g_a = g_full - g_b
    nb = _numerator(c_c, phi, g_b, den_z)
    if g_a is None:
        return m, nb, den_z
    na = _numerator(c_c, phi, g_a, den_z)
    bb = np.concatenate([nb, [0.0]]) + np.concatenate([[0.0], na])
    return m, bb, np.concatenate([den_z, [0.0]])
