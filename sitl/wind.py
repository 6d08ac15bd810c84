"""Wind and disturbance models, composable, each described by a TOML file in ``configs/wind/``.

A model answers ``update(t_s, position_ned_m) -> WindSample``: the air velocity (NED, m/s,
the velocity *of the air*, so a wind "from the north" has a negative north component)
and an equivalent acceleration (NED, m/s²) for disturbances given directly as a force per
unit mass (the thesis's own profiles, the tether). The plant turns the air velocity into
a drag force on the relative airspeed and adds ``mass × accel`` as a force.

Models that draw random numbers take their ``numpy.random.Generator`` through
:meth:`Wind.seed`; the plant seeds its wind from its own injected generator, so one seed
fixes a whole run.

TOML layout::

    name = "steady-5"
    description = "..."
    [[component]]
    type = "constant"            # constant | sines | gust-1cos | dryden | tether
    velocity_ned_m_s = [-5.0, 0.0, 0.0]

Several ``[[component]]`` tables add up.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

from hexdob_gcs.schema import ConfigError, from_dict, spec
from hexdob_gcs.types import fast_init

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)

WIND_DIR = Path(__file__).resolve().parent.parent / "configs" / "wind"

#: Dryden discretisations by (V, σ, L, dt), shared between instances (never mutated).
_DISCRETE_CACHE: dict[tuple[float, Vec3, Vec3, float], list[tuple[list[list[float]], list[list[float]], list[float]]]] = {}

#: Wind updates of standard normals a Dryden model draws per call to its generator.
_GUST_BLOCK = 64


@fast_init
@dataclass(frozen=True, slots=True)
class WindSample:
    """Air velocity (NED, m/s) and equivalent disturbance acceleration (NED, m/s²) at one time."""

    velocity_ned_m_s: Vec3 = ZERO3
    accel_ned_m_s2: Vec3 = ZERO3


#: The sample of no wind at all.
_CALM_SAMPLE = WindSample(ZERO3, ZERO3)


@runtime_checkable
class Wind(Protocol):
    """What the plant needs of a wind model."""

    name: str

    def update(self, t_s: float, position_ned_m: Sequence[float]) -> WindSample:
        """Wind at simulated time ``t_s`` (s) and position (m, NED)."""
        ...

    def seed(self, rng: np.random.Generator) -> None:
        """Take the generator stochastic parts draw from (and restart them)."""
        ...


# --------------------------------------------------------------------------- models


class ConstantWind:
    """A constant air velocity and/or equivalent acceleration."""

    def __init__(self, velocity_ned_m_s: Sequence[float] = ZERO3, accel_ned_m_s2: Sequence[float] = ZERO3,
                 name: str = "constant") -> None:
        self.name = name
        self._sample = WindSample(_vec3(velocity_ned_m_s), _vec3(accel_ned_m_s2))

    def update(self, t_s: float, position_ned_m: Sequence[float]) -> WindSample:
        """The constant sample."""
        return self._sample

    def seed(self, rng: np.random.Generator) -> None:
        """Deterministic: nothing to seed."""


@dataclass(frozen=True)
class SineTerm:
    """One sinusoid ``amplitude·sin(2π·freq_hz·t + phase_rad)`` on one NED axis."""

    axis: str = field(default="x", metadata=spec(doc="NED axis", choices=("x", "y", "z")))
    amplitude: float = field(default=0.0, metadata=spec(-1e3, 1e3, "amplitude (m/s or m/s²)"))
    freq_hz: float = field(default=0.1, metadata=spec(0.0, 100.0, "frequency (Hz)"))
    phase_rad: float = field(default=0.0, metadata=spec(-100.0, 100.0, "phase (rad)"))


class SinesWind:
    """Sum of sinusoids on top of an offset, as air velocity or as equivalent acceleration.

    Parameters
    ----------
    quantity
        ``"accel"`` (m/s², the thesis Ch. 6 profile) or ``"velocity"`` (m/s).
    offset
        constant part per NED axis (same unit).
    terms
        the sinusoids.
    """

    def __init__(self, quantity: str, offset: Sequence[float], terms: Sequence[SineTerm],
                 name: str = "sines") -> None:
        if quantity not in ("accel", "velocity"):
            raise ValueError(f"quantity must be 'accel' or 'velocity', got {quantity!r}")
        self.name = name
        self.quantity = quantity
        self.offset = _vec3(offset)
        self._terms = [("xyz".index(t.axis), t.amplitude, 2.0 * math.pi * t.freq_hz, t.phase_rad) for t in terms]

    def value(self, t_s: float) -> Vec3:
        """Offset plus the sinusoids at time ``t_s`` (NED)."""
        v = list(self.offset)
        for ax, amp, w, ph in self._terms:
            v[ax] += amp * math.sin(w * t_s + ph)
        return (v[0], v[1], v[2])

    def update(self, t_s: float, position_ned_m: Sequence[float]) -> WindSample:
        """The profile at ``t_s``."""
        v = self.value(t_s)
        if self.quantity == "accel":
            return WindSample(ZERO3, v)
        return WindSample(v, ZERO3)

    def seed(self, rng: np.random.Generator) -> None:
        """Deterministic: nothing to seed."""


class CompositeWind:
    """The sum of several models (velocities add, accelerations add)."""

    def __init__(self, parts: Sequence[Wind], name: str = "composite") -> None:
        self.name = name
        self.parts = list(parts)

    def update(self, t_s: float, position_ned_m: Sequence[float]) -> WindSample:
        """Sum of the parts' samples."""
        parts = self.parts
        if len(parts) == 1:
            # the common file of one component: its sample is the sum
            return parts[0].update(t_s, position_ned_m)
        if not parts:
            return _CALM_SAMPLE
        vx = vy = vz = ax = ay = az = 0.0
        for p in parts:
            s = p.update(t_s, position_ned_m)
            vx += s.velocity_ned_m_s[0]
            vy += s.velocity_ned_m_s[1]
            vz += s.velocity_ned_m_s[2]
            ax += s.accel_ned_m_s2[0]
            ay += s.accel_ned_m_s2[1]
            az += s.accel_ned_m_s2[2]
        return WindSample((vx, vy, vz), (ax, ay, az))

    def seed(self, rng: np.random.Generator) -> None:
        """Give each part its own child generator, in order (deterministic)."""
        for p in self.parts:
            p.seed(np.random.Generator(np.random.PCG64(int(rng.integers(0, 2**63 - 1)))))


class OneMinusCosineGust:
    """MIL-F-8785C discrete gust on a mean wind: ``v = v_mean + d̂·A·shape(t)``.

    ``shape`` rises as ``½(1 − cos(π·τ/T_b))`` over the build-up ``T_b`` (s), holds 1 for
    ``hold_s``, and falls back with the mirror image; with ``period_s > 0`` it repeats.

    Parameters
    ----------
    mean_velocity_ned_m_s
        mean air velocity (m/s, NED).
    amplitude_m_s
        gust peak on top of the mean (m/s).
    direction_ned
        gust direction (normalised; zero → along the mean wind).
    start_s, build_up_s, hold_s, period_s
        timing (s).
    """

    def __init__(self, mean_velocity_ned_m_s: Sequence[float], amplitude_m_s: float,
                 direction_ned: Sequence[float] = ZERO3, start_s: float = 10.0, build_up_s: float = 1.0,
                 hold_s: float = 2.0, period_s: float = 0.0, name: str = "gust-1cos") -> None:
        self.name = name
        self.mean = _vec3(mean_velocity_ned_m_s)
        d = _vec3(direction_ned)
        if math.hypot(*d) < 1e-9:
            d = self.mean
        n = math.hypot(*d)
        self.dir = (1.0, 0.0, 0.0) if n < 1e-9 else (d[0] / n, d[1] / n, d[2] / n)
        self.amplitude_m_s = float(amplitude_m_s)
        self.start_s, self.build_up_s, self.hold_s = float(start_s), float(build_up_s), float(hold_s)
        self.period_s = float(period_s)

    def shape(self, t_s: float) -> float:
        """Gust shape in [0, 1] at ``t_s``."""
        tau = t_s - self.start_s
        if tau < 0.0:
            return 0.0
        if self.period_s > 0.0:
            tau = tau % self.period_s
        tb, th = self.build_up_s, self.hold_s
        if tau < tb:
            return 0.5 * (1.0 - math.cos(math.pi * tau / tb))
        if tau < tb + th:
            return 1.0
        if tau < 2.0 * tb + th:
            return 0.5 * (1.0 + math.cos(math.pi * (tau - tb - th) / tb))
        return 0.0

    def update(self, t_s: float, position_ned_m: Sequence[float]) -> WindSample:
        """Mean plus gust at ``t_s``."""
        a = self.amplitude_m_s * self.shape(t_s)
        m, d = self.mean, self.dir
        return WindSample((m[0] + a * d[0], m[1] + a * d[1], m[2] + a * d[2]), ZERO3)

    def seed(self, rng: np.random.Generator) -> None:
        """Deterministic: nothing to seed."""


def dryden_low_altitude(w20_m_s: float, altitude_m: float) -> tuple[float, float, float, float, float, float]:
    """MIL-F-8785C low-altitude Dryden intensities and scales at ``altitude_m`` (< 305 m).

    Returns ``(σu, σv, σw, Lu, Lv, Lw)`` (m/s, m): σw = 0.1·W20, σu = σv =
    σw/(0.177 + 0.000823·h)^0.4, Lu = Lv = h/(0.177 + 0.000823·h)^1.2, Lw = h, h in feet.
    """
    h_ft = max(altitude_m, 0.3) / 0.3048
    sw = 0.1 * w20_m_s
    base = 0.177 + 0.000823 * h_ft
    su = sw / base**0.4
    lu_m = h_ft / base**1.2 * 0.3048
    return (su, su, sw, lu_m, lu_m, h_ft * 0.3048)


class DrydenWind:
    """Dryden turbulence (MIL-F-8785C) on a mean wind, exact discretisation.

    Along-wind u, lateral v (to the right of u, horizontal) and vertical w (NED down):

    - H_u(s) = σu·√(2Lu/(πV)) / (1 + (Lu/V)s)
    - H_v,w(s) = σ·√(L/(πV))·(1 + √3(L/V)s) / (1 + (L/V)s)²

    driven by white noise of two-sided intensity π, V = |mean wind| (the filter speed), so
    each output's variance is σ². The filters are discretised exactly for the update
    step (Van Loan's method: zero-order state transition plus the exact integrated noise
    covariance), so the sampled output has variance σ² for any step, and start from the
    stationary distribution (no warm-up).
    """

    def __init__(self, mean_velocity_ned_m_s: Sequence[float], sigma_m_s: Sequence[float],
                 length_m: Sequence[float], name: str = "dryden") -> None:
        self.name = name
        self.mean = _vec3(mean_velocity_ned_m_s)
        self.sigma = _vec3(sigma_m_s)
        self.length = _vec3(length_m)
        v_h = math.hypot(self.mean[0], self.mean[1])
        self.speed_m_s = math.hypot(v_h, self.mean[2])
        if self.speed_m_s < 0.1:
            raise ValueError("dryden needs a mean wind of at least 0.1 m/s (it sets the filter speed V)")
        if min(self.length) <= 0.0:
            raise ValueError("dryden scale lengths must be > 0")
        self.u_hat = (1.0, 0.0) if v_h < 1e-9 else (self.mean[0] / v_h, self.mean[1] / v_h)
        self._cache: dict[float, list[tuple[list[list[float]], list[list[float]], list[float]]]] = {}
        self._rng = np.random.default_rng(0)
        self._t_last: float | None = None
        self._x: list[list[float]] = []
        self._gust = (0.0, 0.0, 0.0)
        self._nbuf: list[float] = []
        self._ni = 0
        self._last_dt = -1.0  # the discretisation of the last update step
        self._last_disc: list[tuple[list[list[float]], list[list[float]], list[float]]] = []

    def _filters(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Continuous (A, B, C) of the u, v, w filters."""
        out = []
        big_v = self.speed_m_s
        for ax in range(3):
            sig, length = self.sigma[ax], self.length[ax]
            tc = length / big_v
            if ax == 0:
                k = sig * math.sqrt(2.0 * length / (math.pi * big_v))
                out.append((np.array([[-1.0 / tc]]), np.array([[1.0]]), np.array([k / tc])))
            else:
                k = sig * math.sqrt(length / (math.pi * big_v))
                a = np.array([[0.0, 1.0], [-1.0 / tc**2, -2.0 / tc]])
                b = np.array([[0.0], [1.0]])
                c = np.array([k / tc**2, k * math.sqrt(3.0) / tc])
                out.append((a, b, c))
        return out

    def _discrete(self, dt_s: float) -> list[tuple[list[list[float]], list[list[float]], list[float]]]:
        key = round(dt_s, 9)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        # shared by every model with the same filters (one per flight of a sweep): scipy's
        # expm wakes the BLAS thread pool, which then spins ~0.1 s of CPU on another core
        gkey = (self.speed_m_s, self.sigma, self.length, key)
        hit = _DISCRETE_CACHE.get(gkey)
        if hit is not None:
            self._cache[key] = hit
            return hit
        res = []
        for a, b, c in self._filters():
            n = a.shape[0]
            m = np.zeros((2 * n, 2 * n))
            m[:n, :n] = -a
            m[:n, n:] = b @ b.T * math.pi
            m[n:, n:] = a.T
            e = expm(m * dt_s)
            ad = e[n:, n:].T
            qd = ad @ e[:n, n:]
            qd = 0.5 * (qd + qd.T)
            lchol = np.linalg.cholesky(qd + 1e-300 * np.eye(n))
            res.append((ad.tolist(), lchol.tolist(), c.tolist()))
        self._cache[key] = res
        if len(_DISCRETE_CACHE) < 256:
            _DISCRETE_CACHE[gkey] = res
        return res

    def stationary_covariances(self) -> list[np.ndarray]:
        """Stationary state covariance P (A P + P Aᵀ + π B Bᵀ = 0) of each filter."""
        return [solve_continuous_lyapunov(a, -math.pi * (b @ b.T)) for a, b, _ in self._filters()]

    def seed(self, rng: np.random.Generator) -> None:
        """Take ``rng`` and restart from a state drawn from the stationary distribution.

        The model draws from ``rng`` ahead of need (in blocks), so ``rng`` must be its own.
        """
        self._rng = rng
        self._x = []
        for p in self.stationary_covariances():
            lp = np.linalg.cholesky(p)
            self._x.append([float(v) for v in lp @ rng.normal(0.0, 1.0, p.shape[0])])
        self._t_last = None
        # standard normals drawn ahead, _GUST_BLOCK updates at a time (the generator is
        # this model's own: same numbers in the same order as five per update)
        self._nbuf = []
        self._ni = 0
        self._discrete(0.01)  # the plant's default wind step: no matrix exponential mid-run
        self._gust = self._output()

    def _output(self) -> Vec3:
        if not self._x:
            return ZERO3
        ys = []
        for x, (_, _, c) in zip(self._x, self._filters(), strict=True):
            ys.append(float(sum(ci * xi for ci, xi in zip(c, x, strict=True))))
        return (ys[0], ys[1], ys[2])

    def gust_uvw(self, t_s: float) -> Vec3:
        """Advance the filters to ``t_s`` and return the gust (u, v, w) in wind axes (m/s)."""
        if not self._x:
            self.seed(self._rng)
        if self._t_last is None:
            self._t_last = t_s
            return self._gust
        dt = t_s - self._t_last
        if dt <= 0.0:
            return self._gust
        self._t_last = t_s
        if dt != self._last_dt:
            self._last_dt = dt
            self._last_disc = self._discrete(dt)
        (au, lu, cu), (av, lv, cv), (aw, lw, cw) = self._last_disc
        i = self._ni
        buf = self._nbuf
        if i + 5 > len(buf):
            buf = self._nbuf = self._rng.standard_normal(5 * _GUST_BLOCK).tolist()
            i = 0
        n0, n1, n2, n3, n4 = buf[i : i + 5]
        self._ni = i + 5
        xu, xv, xw = self._x
        # u: first order; v, w: second order (unrolled 2×2: this runs at the wind rate)
        u0 = au[0][0] * xu[0] + lu[0][0] * n0
        v0 = av[0][0] * xv[0] + av[0][1] * xv[1] + lv[0][0] * n1
        v1 = av[1][0] * xv[0] + av[1][1] * xv[1] + lv[1][0] * n1 + lv[1][1] * n2
        w0 = aw[0][0] * xw[0] + aw[0][1] * xw[1] + lw[0][0] * n3
        w1 = aw[1][0] * xw[0] + aw[1][1] * xw[1] + lw[1][0] * n3 + lw[1][1] * n4
        self._x = [[u0], [v0, v1], [w0, w1]]
        self._gust = (cu[0] * u0, cv[0] * v0 + cv[1] * v1, cw[0] * w0 + cw[1] * w1)
        return self._gust

    def update(self, t_s: float, position_ned_m: Sequence[float]) -> WindSample:
        """Mean wind plus the turbulence rotated from wind axes to NED."""
        gu, gv, gw = self.gust_uvw(t_s)
        ux, uy = self.u_hat
        m = self.mean
        # v axis: horizontal, to the right of the along-wind axis (NED: (−u_y, u_x))
        return WindSample((m[0] + gu * ux - gv * uy, m[1] + gu * uy + gv * ux, m[2] + gw), ZERO3)


class TetherPull:
    """A tether pulling along one axis (thesis Ch. 7): a bias plus random pulls.

    Pulls arrive as a Poisson process (``rate_hz``); each has an amplitude drawn uniformly
    in ``amplitude_m_s2`` and a duration in ``duration_s``, with a ½(1 − cos) rise and fall
    (a ``sin²`` pulse). Pulls overlap additively. A tether only pulls, so the output along
    the axis is never negative. Output: equivalent acceleration (m/s², NED).
    """

    def __init__(self, direction_ned: Sequence[float], bias_m_s2: float, rate_hz: float,
                 amplitude_m_s2: Sequence[float], duration_s: Sequence[float], name: str = "tether") -> None:
        self.name = name
        d = _vec3(direction_ned)
        n = math.hypot(*d)
        if n < 1e-9:
            raise ValueError("tether direction_ned must be non-zero")
        self.dir = (d[0] / n, d[1] / n, d[2] / n)
        self.bias_m_s2 = float(bias_m_s2)
        self.rate_hz = float(rate_hz)
        self.amp = (float(amplitude_m_s2[0]), float(amplitude_m_s2[1]))
        self.dur = (float(duration_s[0]), float(duration_s[1]))
        self.seed(np.random.default_rng(0))

    def seed(self, rng: np.random.Generator) -> None:
        """Take ``rng`` and restart the pull schedule at t = 0."""
        self._rng = rng
        self._pulls: list[tuple[float, float, float]] = []  # (start, duration, amplitude)
        self._next_s = self._draw_gap()

    def _draw_gap(self) -> float:
        return float("inf") if self.rate_hz <= 0.0 else float(self._rng.exponential(1.0 / self.rate_hz))

    def magnitude(self, t_s: float) -> float:
        """Pull along the axis at ``t_s`` (m/s², ≥ 0). Call with non-decreasing times."""
        while self._next_s <= t_s:
            dur = float(self._rng.uniform(*self.dur))
            amp = float(self._rng.uniform(*self.amp))
            self._pulls.append((self._next_s, dur, amp))
            self._next_s += self._draw_gap()
        total = self.bias_m_s2
        keep = []
        for start, dur, amp in self._pulls:
            tau = t_s - start
            if tau < dur:
                keep.append((start, dur, amp))
                if tau >= 0.0:
                    total += amp * math.sin(math.pi * tau / dur) ** 2
        self._pulls = keep
        return max(0.0, total)

    def update(self, t_s: float, position_ned_m: Sequence[float]) -> WindSample:
        """The pull as an equivalent acceleration along the axis."""
        a = self.magnitude(t_s)
        d = self.dir
        return WindSample(ZERO3, (a * d[0], a * d[1], a * d[2]))


def calm() -> CompositeWind:
    """No wind at all."""
    return CompositeWind([], name="calm")


# --------------------------------------------------------------------------- loading


@dataclass(frozen=True)
class ConstantSpec:
    """``type = "constant"``."""

    type: str = "constant"
    velocity_ned_m_s: tuple[float, float, float] = field(default=ZERO3, metadata=spec(-100.0, 100.0, "air velocity (m/s, NED)"))
    accel_ned_m_s2: tuple[float, float, float] = field(default=ZERO3, metadata=spec(-50.0, 50.0, "equivalent acceleration (m/s², NED)"))


@dataclass(frozen=True)
class SinesSpec:
    """``type = "sines"``."""

    type: str = "sines"
    quantity: str = field(default="accel", metadata=spec(doc="what the sines are", choices=("accel", "velocity")))
    offset: tuple[float, float, float] = field(default=ZERO3, metadata=spec(-100.0, 100.0, "constant part (NED)"))
    terms: tuple[SineTerm, ...] = ()


@dataclass(frozen=True)
class GustSpec:
    """``type = "gust-1cos"``."""

    type: str = "gust-1cos"
    mean_velocity_ned_m_s: tuple[float, float, float] = field(default=ZERO3, metadata=spec(-100.0, 100.0, "mean air velocity (m/s, NED)"))
    amplitude_m_s: float = field(default=6.0, metadata=spec(-100.0, 100.0, "gust peak on top of the mean (m/s)"))
    direction_ned: tuple[float, float, float] = field(default=ZERO3, metadata=spec(-1.0, 1.0, "gust direction; zeros = along the mean"))
    start_s: float = field(default=10.0, metadata=spec(0.0, 1e6, "gust start (s)"))
    build_up_s: float = field(default=1.0, metadata=spec(0.01, 100.0, "1-cos build-up time (s)"), )
    hold_s: float = field(default=2.0, metadata=spec(0.0, 1e4, "time at peak (s)"))
    period_s: float = field(default=0.0, metadata=spec(0.0, 1e6, "repeat period (s); 0 = once"))


@dataclass(frozen=True)
class DrydenSpec:
    """``type = "dryden"``: σ and L given directly, or from ``w20_m_s`` + ``altitude_m``."""

    type: str = "dryden"
    mean_velocity_ned_m_s: tuple[float, float, float] = field(default=(-5.0, 0.0, 0.0), metadata=spec(-100.0, 100.0, "mean air velocity (m/s, NED); |mean| is the filter speed V"))
    sigma_m_s: tuple[float, ...] = field(default=(), metadata=spec(0.0, 50.0, "σu, σv, σw (m/s)"))
    length_m: tuple[float, ...] = field(default=(), metadata=spec(0.1, 1e4, "Lu, Lv, Lw (m)"))
    w20_m_s: float = field(default=0.0, metadata=spec(0.0, 100.0, "wind at 20 ft (m/s) for the MIL-F-8785C intensities"))
    altitude_m: float = field(default=10.0, metadata=spec(0.3, 305.0, "altitude for the MIL-F-8785C scales (m)"))


@dataclass(frozen=True)
class TetherSpec:
    """``type = "tether"``."""

    type: str = "tether"
    direction_ned: tuple[float, float, float] = field(default=(1.0, 0.0, 0.0), metadata=spec(-1.0, 1.0, "pull direction (NED)"))
    bias_m_s2: float = field(default=1.0, metadata=spec(0.0, 50.0, "steady pull (m/s²)"))
    rate_hz: float = field(default=0.25, metadata=spec(0.0, 100.0, "mean rate of random pulls (1/s)"))
    amplitude_m_s2: tuple[float, float] = field(default=(0.5, 2.5), metadata=spec(0.0, 50.0, "pull amplitude range (m/s²)"))
    duration_s: tuple[float, float] = field(default=(0.5, 2.0), metadata=spec(0.01, 100.0, "pull duration range (s)"))


def _build_constant(s: ConstantSpec, name: str) -> Wind:
    return ConstantWind(s.velocity_ned_m_s, s.accel_ned_m_s2, name=name)


def _build_sines(s: SinesSpec, name: str) -> Wind:
    return SinesWind(s.quantity, s.offset, s.terms, name=name)


def _build_gust(s: GustSpec, name: str) -> Wind:
    return OneMinusCosineGust(s.mean_velocity_ned_m_s, s.amplitude_m_s, s.direction_ned, s.start_s,
                              s.build_up_s, s.hold_s, s.period_s, name=name)


def _build_dryden(s: DrydenSpec, name: str) -> Wind:
    if s.sigma_m_s or s.length_m:
        if len(s.sigma_m_s) != 3:
            raise ConfigError("sigma_m_s", f"expected 3 values [σu, σv, σw], got {len(s.sigma_m_s)}")
        if len(s.length_m) != 3:
            raise ConfigError("length_m", f"expected 3 values [Lu, Lv, Lw], got {len(s.length_m)}")
        sig, length = s.sigma_m_s, s.length_m
    elif s.w20_m_s > 0.0:
        su, sv, sw, lu, lv, lw = dryden_low_altitude(s.w20_m_s, s.altitude_m)
        sig, length = (su, sv, sw), (lu, lv, lw)
    else:
        raise ConfigError("sigma_m_s", "give sigma_m_s and length_m, or w20_m_s (and altitude_m)")
    if math.hypot(*s.mean_velocity_ned_m_s) < 0.1:
        raise ConfigError("mean_velocity_ned_m_s", "needs |mean| ≥ 0.1 m/s: it is the Dryden filter speed V")
    return DrydenWind(s.mean_velocity_ned_m_s, sig, length, name=name)


def _build_tether(s: TetherSpec, name: str) -> Wind:
    if math.hypot(*s.direction_ned) < 1e-9:
        raise ConfigError("direction_ned", "must be non-zero")
    if s.amplitude_m_s2[0] > s.amplitude_m_s2[1]:
        raise ConfigError("amplitude_m_s2", "expected [low, high] with low ≤ high")
    if s.duration_s[0] > s.duration_s[1]:
        raise ConfigError("duration_s", "expected [low, high] with low ≤ high")
    return TetherPull(s.direction_ned, s.bias_m_s2, s.rate_hz, s.amplitude_m_s2, s.duration_s, name=name)


_BUILDERS: dict[str, tuple[type[Any], Any]] = {
    "constant": (ConstantSpec, _build_constant),
    "sines": (SinesSpec, _build_sines),
    "gust-1cos": (GustSpec, _build_gust),
    "dryden": (DrydenSpec, _build_dryden),
    "tether": (TetherSpec, _build_tether),
}


def wind_from_dict(data: Mapping[str, Any], name: str = "wind") -> CompositeWind:
    """Build a wind from a parsed TOML mapping; errors carry the key path."""
    allowed = {"name", "description", "component"}
    for k in data:
        if k not in allowed:
            raise ConfigError(k, f"unknown key; allowed keys here are: {', '.join(sorted(allowed))}")
    name = str(data.get("name", name))
    comps = data.get("component", [])
    if not isinstance(comps, list):
        raise ConfigError("component", "expected [[component]] tables")
    parts: list[Wind] = []
    for i, c in enumerate(comps):
        path = f"component[{i}]"
        if not isinstance(c, Mapping):
            raise ConfigError(path, "expected a table")
        typ = c.get("type")
        if typ not in _BUILDERS:
            raise ConfigError(f"{path}.type", f"{typ!r} is not one of {', '.join(_BUILDERS)}")
        spec_cls, build = _BUILDERS[typ]
        s = from_dict(spec_cls, c, path)
        try:
            parts.append(build(s, f"{name}[{i}]"))
        except ConfigError as exc:
            raise ConfigError(f"{path}.{exc.key_path}", str(exc).split(": ", 1)[-1]) from None
    return CompositeWind(parts, name=name)


def wind_names() -> list[str]:
    """Names of the bundled wind files (``configs/wind/*.toml``)."""
    return sorted(p.stem for p in WIND_DIR.glob("*.toml"))


def load_wind(name_or_path: str | Path, rng: np.random.Generator | None = None) -> CompositeWind:
    """Load ``configs/wind/<name>.toml`` or a TOML file path.

    ``rng`` seeds the stochastic parts now; the plant reseeds them from its own generator
    anyway. Raises :class:`ConfigError` naming the file and key path.
    """
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = WIND_DIR / f"{name_or_path}.toml"
        if not p.exists():
            raise ConfigError("<wind>", f"no wind named {str(name_or_path)!r}; bundled: {', '.join(wind_names())}")
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError("", f"no such file {str(p)!r}", str(p)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"not valid TOML: {exc}", str(p)) from None
    try:
        w = wind_from_dict(raw, name=p.stem)
    except ConfigError as exc:
        raise ConfigError(exc.key_path, str(exc).split(": ", 1)[-1], str(p)) from None
    w.seed(rng if rng is not None else np.random.default_rng(0))
    return w


def _vec3(v: Sequence[float]) -> Vec3:
    t = tuple(float(x) for x in v)
    if len(t) != 3 or not all(math.isfinite(x) for x in t):
        raise ValueError(f"expected 3 finite numbers, got {v!r}")
    return (t[0], t[1], t[2])
