"""Small LTI toolkit: polynomial transfer functions, discretisation, cheap stepping.

Transfer functions are ``(num, den)`` pairs of coefficient sequences in descending powers
of ``s`` (the numpy / scipy convention). :func:`discretize` turns one into a discrete
state-space model once (with :func:`scipy.signal.cont2discrete`); :class:`DiscreteFilter`
then steps it by hand with a small matrix-vector update, several independent channels
at once (one per horizontal axis), so the per-period cost is a few numpy operations and
no scipy call. Pure: numpy and scipy only, no clocks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Discretisation methods accepted by :func:`discretize` ("tustin" = bilinear).
METHODS = ("tustin", "zoh")


@dataclass(frozen=True)
class TransferFunction:
    """A continuous SISO transfer function ``num(s) / den(s)`` (descending powers of s)."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    @staticmethod
    def of(num: ArrayLike, den: ArrayLike) -> TransferFunction:
        """Build from coefficient arrays, trimming leading zeros and normalising ``den``."""
        n = np.trim_zeros(np.atleast_1d(np.asarray(num, dtype=float)), "f")
        d = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), "f")
        if d.size == 0:
            raise ValueError("transfer function denominator is zero")
        if n.size == 0:
            n = np.zeros(1)
        lead = d[0]
        return TransferFunction(tuple((n / lead).tolist()), tuple((d / lead).tolist()))

    @property
    def is_proper(self) -> bool:
        """True when ``deg num <= deg den``."""
        return len(self.num) <= len(self.den)

    def __mul__(self, other: TransferFunction) -> TransferFunction:
        return TransferFunction.of(np.polymul(self.num, other.num), np.polymul(self.den, other.den))

    def inverse(self) -> TransferFunction:
        """``den / num`` (may be improper: only use it multiplied by a filter)."""
        return TransferFunction.of(self.den, self.num)

    def dc_gain(self) -> float:
        """Value at ``s = 0`` (``inf`` for a pole at the origin)."""
        d0 = self.den[-1]
        n0 = self.num[-1]
        if d0 == 0.0:
            return float("inf") if n0 != 0.0 else float("nan")
        return n0 / d0

    def freqresp(self, w_rad_s: ArrayLike) -> ComplexArray:
        """Complex response at the angular frequencies ``w_rad_s`` (rad/s)."""
        s = 1j * np.asarray(w_rad_s, dtype=float)
        return np.asarray(np.polyval(self.num, s) / np.polyval(self.den, s), dtype=np.complex128)

    def poles(self) -> ComplexArray:
        """Roots of the denominator."""
        return np.asarray(np.roots(self.den), dtype=np.complex128)


@dataclass(frozen=True)
class DiscreteSS:
    """A discrete SISO state-space model ``x+ = A x + B u``, ``y = C x + D u``."""

    a: FloatArray
    b: FloatArray  # shape (n,)
    c: FloatArray  # shape (n,)
    d: float
    dt_s: float
    method: str

    @property
    def order(self) -> int:
        return int(self.a.shape[0])

    def dc_gain(self) -> float:
        """Gain at ``z = 1``: ``C (I - A)^-1 B + D``."""
        if self.order == 0:
            return self.d
        return float(self.c @ np.linalg.solve(np.eye(self.order) - self.a, self.b) + self.d)

    def steady_state(self, u: float) -> FloatArray:
        """State ``x`` with ``x = A x + B u`` (for a bumpless start at constant input)."""
        if self.order == 0:
            return np.zeros(0)
        return np.asarray(np.linalg.solve(np.eye(self.order) - self.a, self.b * u), dtype=float)


def discretize(tf: TransferFunction, dt_s: float, method: str = "tustin") -> DiscreteSS:
    """Discretise a proper continuous transfer function at period ``dt_s``.

    Parameters
    ----------
    tf : TransferFunction
        Must be proper (``deg num <= deg den``).
    dt_s : float
        Sample period (s), > 0.
    method : {"tustin", "zoh"}
        Bilinear (frequency-warped, preserves stability and DC gain) or zero-order hold.
    """
    if method not in METHODS:
        raise ValueError(f"discretisation method {method!r} is not one of {', '.join(METHODS)}")
    if not (dt_s > 0.0 and np.isfinite(dt_s)):
        raise ValueError(f"dt_s must be a positive finite period, got {dt_s!r}")
    if not tf.is_proper:
        raise ValueError(f"transfer function {tf} is improper; multiply it by a filter first")
    a, b, c, d = signal.tf2ss(tf.num, tf.den)
    if a.size == 0:
        return DiscreteSS(np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(np.squeeze(d)), dt_s, method)
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), dt_s, method=(
        "bilinear" if method == "tustin" else "zoh"))
    return DiscreteSS(
        np.ascontiguousarray(ad, dtype=float),
        np.ascontiguousarray(bd[:, 0], dtype=float),
        np.ascontiguousarray(cd[0, :], dtype=float),
        float(dd[0, 0]),
        dt_s,
        method,
    )


class DiscreteFilter:
    """Steps a :class:`DiscreteSS` for ``channels`` independent inputs (e.g. NED x, y).

    The state is an ``(n, channels)`` array; :meth:`step` costs two small matrix
    products. Output at step k uses the input at step k (direct feedthrough ``D``).
    """

    __slots__ = ("_a", "_b", "_c", "_d", "_x", "model", "channels")

    def __init__(self, model: DiscreteSS, channels: int = 2) -> None:
        self.model = model
        self.channels = channels
        self._a = model.a
        self._b = model.b.reshape(-1, 1)
        self._c = model.c.reshape(1, -1)
        self._d = model.d
        self._x = np.zeros((model.order, channels))

    @property
    def state(self) -> FloatArray:
        """A copy of the ``(n, channels)`` state."""
        return self._x.copy()

    def reset(self, u: Sequence[float] | FloatArray | None = None) -> None:
        """Zero the state, or with ``u`` set it to the steady state of a constant input."""
        if u is None:
            self._x[:] = 0.0
            return
        ua = np.asarray(u, dtype=float).reshape(self.channels)
        for i in range(self.channels):
            self._x[:, i] = self.model.steady_state(float(ua[i]))

    def output(self, u: FloatArray) -> FloatArray:
        """The output for input ``u`` without advancing the state."""
        if self.model.order == 0:
            return np.asarray(self._d * u, dtype=float)
        return np.asarray((self._c @ self._x)[0] + self._d * u, dtype=float)

    def step(self, u: FloatArray) -> FloatArray:
        """Advance one period with input ``u`` (shape ``(channels,)``); return ``y``."""
        y = self.output(u)
        if self.model.order:
            self._x = self._a @ self._x + self._b * u
        return y


def freq_grid(w_min_rad_s: float = 1e-2, w_max_rad_s: float = 1e4, n: int = 20000) -> FloatArray:
    """A log-spaced angular-frequency grid (rad/s)."""
    return np.logspace(np.log10(w_min_rad_s), np.log10(w_max_rad_s), n)


class FractionalDelay:
    """A pure delay of ``delay_s`` at sample period ``dt_s``, for ``channels`` inputs.

    ``y(k) = u(k − m)`` with ``m = delay_s / dt_s`` samples: the integer part ``n`` from a
    ring buffer, the fraction ``f`` by linear interpolation between the two neighbouring
    samples, ``y(k) = (1 − f)·u(k − n) + f·u(k − n − 1)``. Linear interpolation is a
    two-tap FIR: exact at DC, and its gain error at low frequency, about
    ``f(1 − f)(ω·dt)²/2``, is far below the model errors it serves at control rates.
    With ``delay_s = 0`` the output is the input itself (bit for bit).

    The ring keeps at least ``history_s`` of inputs (and always ``n + 2`` samples), so
    :meth:`resampled` can carry the real history over to a longer delay or another
    period. It starts at zero; :meth:`reset` fills it with a constant (a steady state).
    """

    __slots__ = ("delay_s", "dt_s", "channels", "history_s", "n", "frac", "_buf", "_head")

    def __init__(self, delay_s: float, dt_s: float, channels: int = 2,
                 history_s: float = 0.0) -> None:
        if not (isinstance(delay_s, int | float) and np.isfinite(delay_s) and delay_s >= 0.0):
            raise ValueError(f"delay_s must be a finite delay >= 0 s, got {delay_s!r}")
        if not (isinstance(dt_s, int | float) and np.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a positive finite period, got {dt_s!r}")
        if not (np.isfinite(history_s) and history_s >= 0.0):
            raise ValueError(f"history_s must be a finite time >= 0 s, got {history_s!r}")
        self.delay_s = float(delay_s)
        self.dt_s = float(dt_s)
        self.channels = channels
        self.history_s = float(history_s)
        m = self.delay_s / self.dt_s
        n = int(np.floor(m))
        frac = m - n
        # A delay that is a whole number of periods up to rounding is one: no 1e-16 taps.
        if frac < 1e-9:
            frac = 0.0
        elif frac > 1.0 - 1e-9:
            n, frac = n + 1, 0.0
        self.n = n
        self.frac = frac
        size = max(n + 2, int(np.ceil(self.history_s / self.dt_s)) + 1)
        self._buf = np.zeros((size, channels))  # ring of the last `size` inputs
        self._head = 0  # row of the newest input

    @property
    def samples(self) -> float:
        """The delay in samples, ``n + f``."""
        return self.n + self.frac

    def reset(self, u: FloatArray | None = None) -> None:
        """Fill the history with zeros, or with the constant input ``u`` (its steady state)."""
        if u is None:
            self._buf[:] = 0.0
        else:
            self._buf[:] = np.asarray(u, dtype=float).reshape(1, self.channels)

    def history(self) -> FloatArray:
        """The stored inputs, newest first: row j is ``u(k − j)`` (a copy)."""
        size = self._buf.shape[0]
        idx = (self._head - np.arange(size)) % size
        return np.asarray(self._buf[idx], dtype=float)

    def step(self, u: FloatArray) -> FloatArray:
        """Push ``u(k)`` (shape ``(channels,)``) and return ``u(k − m)``."""
        size = self._buf.shape[0]
        self._head = (self._head + 1) % size
        self._buf[self._head] = u
        if self.n == 0 and self.frac == 0.0:
            return np.array(u, dtype=float)
        y = self._buf[(self._head - self.n) % size]
        if self.frac == 0.0:
            return np.array(y, dtype=float)
        y1 = self._buf[(self._head - self.n - 1) % size]
        return np.asarray((1.0 - self.frac) * y + self.frac * y1, dtype=float)

    def resampled(self, delay_s: float, dt_s: float) -> FractionalDelay:
        """A new delay of ``delay_s`` at ``dt_s`` whose history is this one's, resampled.

        The stored inputs are interpolated in time onto the new grid (the oldest one held
        beyond what is stored), so switching the delay or the period does not restart the
        command path from zero.
        """
        new = FractionalDelay(delay_s, dt_s, self.channels, self.history_s)
        hist = self.history()
        ages_old = np.arange(hist.shape[0]) * self.dt_s  # age of each stored input (s)
        size = new._buf.shape[0]
        ages_new = np.arange(size) * new.dt_s
        rows = np.column_stack([np.interp(ages_new, ages_old, hist[:, c])
                                for c in range(self.channels)])
        new._head = 0
        new._buf[(-np.arange(size)) % size] = rows
        return new
