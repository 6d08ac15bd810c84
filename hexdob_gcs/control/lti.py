"""Small LTI toolkit: polynomial transfer functions, discretisation, cheap stepping.

Transfer functions are ``(num, den)`` pairs of coefficient sequences in descending powers
of ``s`` (the numpy / scipy convention). :func:`discretize` turns one into a discrete
state-space model once (with :func:`scipy.signal.cont2discrete`); :class:`DiscreteFilter`
then steps it by hand, several independent channels at once (one per horizontal axis),
with the update written out once as plain float arithmetic on the model's coefficients
(about a microsecond per period for the DOB's filters, no numpy or scipy call). Pure:
numpy and scipy only, no clocks.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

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


def _compile_step(model: DiscreteSS, channels: int) -> Callable[..., tuple[float, ...]]:
    """The compiled update of ``model`` (:func:`_compiled_step`), shared by equal models."""
    return _compiled_step(tuple(tuple(float(v) for v in row) for row in model.a.tolist()),
                          tuple(float(v) for v in model.b.tolist()),
                          tuple(float(v) for v in model.c.tolist()), float(model.d), channels)


@functools.lru_cache(maxsize=128)
def _compiled_step(a: tuple[tuple[float, ...], ...], b: tuple[float, ...], c: tuple[float, ...],
                   d: float, channels: int) -> Callable[..., tuple[float, ...]]:
    """The period update of ``x+ = A x + B u``, ``y = C x + D u`` for ``channels`` inputs,
    written out as plain floats (``a``, ``b``, ``c``, ``d``: the model's A, B, C, D).

    Returns ``step(s, u_0, …, u_{channels−1}) -> (y_0, …)``: ``s`` is the state as a flat
    list of floats, channel-major (channel ``j``'s ``n`` states at ``s[j*n:(j+1)*n]``),
    updated in place to ``x+ = A x + B u``; ``y = C x + D u`` uses the state before the
    update. The coefficients are compiled in as constants (their ``repr``,
    exact for a finite float), so one period costs ``2·n·(n + 1)`` float multiply-adds
    per channel and no numpy call: for the DOB's orders (2 and 4) about a microsecond,
    where the ``(n, channels)`` matrix products cost several. Same arithmetic as the
    matrix form, summed left to right (rounding differs from BLAS at the 1e-16 level).
    """
    n = len(b)
    def k(v: float) -> str:
        return f"({v!r})"

    us = [f"u{j}" for j in range(channels)]
    xs = [[f"x{j}_{i}" for i in range(n)] for j in range(channels)]
    lines = [f"def step(s, {', '.join(us)}):"]
    if n:
        lines.append(f"    {', '.join(x for row in xs for x in row)}, = s")
        new = [" + ".join(f"{k(a[i][m])}*{xs[j][m]}" for m in range(n)) + f" + {k(b[i])}*{us[j]}"
               for j in range(channels) for i in range(n)]
        lines.append(f"    s[:] = ({', '.join(new)},)")
        ys = ["(" + " + ".join(f"{k(c[m])}*{xs[j][m]}" for m in range(n)) + f") + {k(d)}*{us[j]}"
              for j in range(channels)]
    else:
        ys = [f"{k(d)}*{us[j]}" for j in range(channels)]
    lines.append(f"    return ({', '.join(ys)},)")
    scope: dict[str, Any] = {}
    exec(compile("\n".join(lines), f"<DiscreteFilter step, order {n}>", "exec"), scope)
    fn: Callable[..., tuple[float, ...]] = scope["step"]
    return fn


class DiscreteFilter:
    """Steps a :class:`DiscreteSS` for ``channels`` independent inputs (e.g. NED x, y).

    The state is ``n`` floats per channel; :meth:`step` (numpy in and out) and
    :meth:`step_floats` (plain floats, the control period's path) advance it by the
    same compiled update (:func:`_compile_step`). Output at step k uses the input at
    step k (direct feedthrough ``D``).
    """

    __slots__ = ("_d", "_n", "_s", "_step", "model", "channels")

    def __init__(self, model: DiscreteSS, channels: int = 2) -> None:
        self.model = model
        self.channels = channels
        self._n = model.order
        self._d = float(model.d)
        self._s = [0.0] * (self._n * channels)
        self._step = _compile_step(model, channels)

    @property
    def state(self) -> FloatArray:
        """A copy of the ``(n, channels)`` state."""
        return np.array(self._s, dtype=float).reshape(self.channels, self._n).T.copy()

    def reset(self, u: Sequence[float] | FloatArray | None = None) -> None:
        """Zero the state, or with ``u`` set it to the steady state of a constant input."""
        if u is None:
            self._s = [0.0] * (self._n * self.channels)
            return
        ua = np.asarray(u, dtype=float).reshape(self.channels)
        s: list[float] = []
        for i in range(self.channels):
            s.extend(float(v) for v in self.model.steady_state(float(ua[i])))
        self._s = s

    def _inputs(self, u: FloatArray) -> list[float]:
        return [float(v) for v in np.asarray(u, dtype=float).reshape(self.channels)]

    def output(self, u: FloatArray) -> FloatArray:
        """The output for input ``u`` without advancing the state."""
        return np.array(self._step(list(self._s), *self._inputs(u)), dtype=float)

    def step(self, u: FloatArray) -> FloatArray:
        """Advance one period with input ``u`` (shape ``(channels,)``); return ``y``."""
        return np.array(self._step(self._s, *self._inputs(u)), dtype=float)

    def step_floats(self, u: Sequence[float]) -> tuple[float, ...]:
        """:meth:`step` on plain floats: ``u`` one finite float per channel (not checked)."""
        return self._step(self._s, *u)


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
    The ring holds one tuple of floats per sample; :meth:`step_floats` is the control
    period's path (no numpy), :meth:`step` the same on arrays.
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
        zero = (0.0,) * channels
        self._buf: list[tuple[float, ...]] = [zero] * size  # ring of the last `size` inputs
        self._head = 0  # index of the newest input

    @property
    def samples(self) -> float:
        """The delay in samples, ``n + f``."""
        return self.n + self.frac

    def reset(self, u: FloatArray | None = None) -> None:
        """Fill the history with zeros, or with the constant input ``u`` (its steady state)."""
        if u is None:
            row = (0.0,) * self.channels
        else:
            row = tuple(float(v) for v in np.asarray(u, dtype=float).reshape(self.channels))
        self._buf = [row] * len(self._buf)

    def history(self) -> FloatArray:
        """The stored inputs, newest first: row j is ``u(k − j)`` (a copy)."""
        buf, head, size = self._buf, self._head, len(self._buf)
        return np.array([buf[(head - j) % size] for j in range(size)], dtype=float)

    def step(self, u: FloatArray) -> FloatArray:
        """Push ``u(k)`` (shape ``(channels,)``) and return ``u(k − m)``."""
        row = tuple(float(v) for v in np.asarray(u, dtype=float).reshape(self.channels))
        return np.array(self.step_floats(row), dtype=float)

    def step_floats(self, u: tuple[float, ...]) -> tuple[float, ...]:
        """:meth:`step` on plain floats: ``u`` one float per channel; ``u`` itself when
        there is no delay."""
        buf = self._buf
        head = self._head + 1
        if head == len(buf):
            head = 0
        self._head = head
        buf[head] = u
        n = self.n
        frac = self.frac
        if frac == 0.0:
            return u if n == 0 else buf[head - n]  # a negative index wraps like the ring
        y = buf[head - n]
        y1 = buf[head - n - 1]
        g = 1.0 - frac
        if len(y) == 2 and len(y1) == 2:  # NED x, y: the common case, unrolled
            return (g * y[0] + frac * y1[0], g * y[1] + frac * y1[1])
        return tuple([g * a + frac * b for a, b in zip(y, y1, strict=True)])

    def resampled(self, delay_s: float, dt_s: float) -> FractionalDelay:
        """A new delay of ``delay_s`` at ``dt_s`` whose history is this one's, resampled.

        The stored inputs are interpolated in time onto the new grid (the oldest one held
        beyond what is stored), so switching the delay or the period does not restart the
        command path from zero.
        """
        new = FractionalDelay(delay_s, dt_s, self.channels, self.history_s)
        hist = self.history()
        ages_old = np.arange(hist.shape[0]) * self.dt_s  # age of each stored input (s)
        size = len(new._buf)
        ages_new = np.arange(size) * new.dt_s
        rows = np.column_stack([np.interp(ages_new, ages_old, hist[:, c])
                                for c in range(self.channels)])
        new._head = 0
        for j in range(size):
            new._buf[(-j) % size] = tuple(float(v) for v in rows[j])
        return new
