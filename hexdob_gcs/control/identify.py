"""Identification of the inner (attitude) loop from flight data: command → response.

Pure: numpy and scipy only, no I/O, no clocks. The log readers at the edge
(:mod:`hexdob_gcs.identify.logs`) hand it plain arrays on the **vehicle's** clock
(seconds), one axis at a time (roll or pitch, radians); everything here returns frozen
dataclasses.

Pipeline (IDENTIFY.md):

1. :func:`resample` puts command and response on one uniform grid (the slower of the two
   rates, at most 100 Hz): the command by zero-order hold (setpoints are held between
   sends; the value over each grid interval is the one in force at its middle), the
   response by linear interpolation. Gaps longer than ``max_gap_samples``
   sample periods of either stream split the data into segments instead of being
   bridged; non-monotonic time is an :class:`IdentifyError` naming the index.
2. :func:`find_excitation` finds the manoeuvres (doublets, 3-2-1-1, steps, chirps): the
   stretches where the command departs from its own slow trend by more than
   ``min_amplitude_rad``; a log without enough of them is refused, saying what it found.
3. :func:`fit_model` fits one model by simulated output error (never one-step
   prediction: the DOB needs the simulation model), per manoeuvre window with a
   per-window offset:

   - ``"lag"``: ``K e^(−s·Td) / (T s + 1)``
   - ``"second-order"``: ``K ωn² e^(−s·Td) / (s² + 2ζωn s + ωn²)``
   - ``"pid"``: thesis eq. 2.18 from given attitude gains and inertia,
     ``K e^(−s·Td) (cD s² + cP s + cI) / (J s³ + cD s² + cP s + cI)``, fitting the delay
     and K (``fit_gain_scale=False``) or also the gain scale ``c``.

   The delay is searched on a grid of whole sample periods (the shape parameters
   optimised at each), refined by a parabola through the best three, then all parameters
   are polished jointly. A fractional delay is simulated exactly for a held (ZOH)
   command by splitting the input matrix over the sample (modified z-transform), so the
   cost is smooth in ``Td``.
4. :func:`select_model` fits every candidate on the fit manoeuvres and scores it on the
   held-out ones (every third manoeuvre): ``score = n_v·ln(RSS_v/n_v) + k·ln(n_v)``, the
   held-out error with BIC's parameter penalty; the lowest score wins.
5. :func:`bootstrap` refits on residual moving-block resamples (seeded generator
   injected) and gives percentile intervals for every parameter.
6. :func:`frequency_response`: Welch ``H = S_uy / S_uu`` and the coherence
   ``γ² = |S_uy|² / (S_uu S_yy)``, with the coherent band ``γ² ≥ 0.6``.

The robust choice of τ from the fitted model and its bootstrap draws is in
:mod:`hexdob_gcs.control.robust`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import linalg, optimize, signal

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Model kinds, simplest first (ties in the selection go to the simpler one).
MODEL_KINDS = ("lag", "second-order", "pid")
#: Default grid rate cap (Hz): the slower stream's rate, at most this.
MAX_RATE_HZ = 100.0
#: Coherence that marks a trusted frequency (Tischler's CIFER practice).
COHERENCE_MIN = 0.6


class IdentifyError(ValueError):
    """Identification refused: ``problem`` is a short code, the message says why and the fix.

    Codes: ``"time"`` (non-monotonic or non-finite time), ``"short"`` (too little usable
    data), ``"excitation"`` (no usable manoeuvre), ``"data"`` (bad arrays), ``"fit"``
    (the optimiser found no model).
    """

    def __init__(self, problem: str, message: str) -> None:
        self.problem = problem
        super().__init__(message)


# ---------------------------------------------------------------------------------------
# Resampling
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Segment:
    """One gap-free stretch on the uniform grid: ``t_s[k] = t0_s + k·dt_s``.

    ``u`` is the command and ``y`` the response (rad), same length.
    """

    t0_s: float
    dt_s: float
    u: FloatArray
    y: FloatArray

    @property
    def n(self) -> int:
        return int(self.u.size)

    @property
    def duration_s(self) -> float:
        return self.n * self.dt_s

    @property
    def t_s(self) -> FloatArray:
        return np.asarray(self.t0_s + self.dt_s * np.arange(self.n), dtype=float)


@dataclass(frozen=True)
class Gap:
    """A hole in one stream that split the data (vehicle time, s)."""

    stream: str
    start_s: float
    end_s: float

    @property
    def length_s(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True)
class Resampled:
    """Result of :func:`resample`: the segments, the grid period and what was cut."""

    segments: tuple[Segment, ...]
    dt_s: float
    command_rate_hz: float
    response_rate_hz: float
    gaps: tuple[Gap, ...]
    span_s: float

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.segments))


def _check_stream(name: str, t: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    if t.ndim != 1 or v.ndim != 1 or t.size != v.size:
        raise IdentifyError("data", f"{name}: time and value arrays must be 1-D and equally long "
                            f"(got {t.shape} and {v.shape})")
    if t.size < 2:
        raise IdentifyError("short", f"{name}: only {t.size} sample(s); need a flight of several "
                            "seconds with manoeuvres")
    if not np.all(np.isfinite(t)):
        k = int(np.nonzero(~np.isfinite(t))[0][0])
        raise IdentifyError("time", f"{name}: time stamp {k} is not finite")
    d = np.diff(t)
    back = np.nonzero(d < 0.0)[0]
    if back.size:
        k = int(back[0])
        raise IdentifyError(
            "time", f"{name}: time goes backwards at sample {k + 1} ({t[k]:.3f} s -> "
            f"{t[k + 1]:.3f} s of vehicle time); the log mixes boots or clocks: cut it there")
    keep = np.ones(t.size, dtype=bool)
    keep[:-1] = d > 0.0  # equal stamps: keep the last value
    ok = np.isfinite(v)
    keep &= ok
    return t[keep], v[keep]


def _median_period(t: FloatArray) -> float:
    d = np.diff(t)
    d = d[d > 0]
    return float(np.median(d)) if d.size else math.inf


def resample(
    t_cmd_s: ArrayLike,
    cmd: ArrayLike,
    t_resp_s: ArrayLike,
    resp: ArrayLike,
    *,
    rate_hz: float | None = None,
    max_gap_samples: float = 5.0,
    min_segment_s: float = 2.0,
    min_total_s: float = 5.0,
) -> Resampled:
    """Command and response on one uniform grid, split at gaps.

    Parameters
    ----------
    t_cmd_s, cmd : array_like
        Command time stamps (vehicle clock, s) and values (rad).
    t_resp_s, resp : array_like
        Response time stamps (vehicle clock, s) and values (rad).
    rate_hz : float, optional
        Grid rate (Hz); default the slower stream's median rate, at most 100 Hz.
    max_gap_samples : float
        A hole longer than this many median periods of its stream splits the data.
    min_segment_s, min_total_s : float
        Shorter segments are dropped; less than ``min_total_s`` in all is refused.

    Raises
    ------
    IdentifyError
        ``"time"`` for non-monotonic or non-finite stamps (naming the sample),
        ``"short"`` when too little gap-free overlap remains.
    """
    tc, uc = _check_stream("command", np.asarray(t_cmd_s, float), np.asarray(cmd, float))
    tr, yr = _check_stream("response", np.asarray(t_resp_s, float), np.asarray(resp, float))
    pc, pr = _median_period(tc), _median_period(tr)
    if not (math.isfinite(pc) and math.isfinite(pr)):
        raise IdentifyError("short", "command or response has fewer than two distinct time stamps")
    fc, fr = 1.0 / pc, 1.0 / pr
    f = min(fc, fr, MAX_RATE_HZ) if rate_hz is None else float(rate_hz)
    if not (math.isfinite(f) and f > 0.0):
        raise IdentifyError("data", f"grid rate must be a positive number of Hz, got {rate_hz!r}")
    dt = 1.0 / f
    # usable intervals of each stream: between gaps
    gaps: list[Gap] = []

    def intervals(name: str, t: FloatArray, period: float) -> list[tuple[float, float]]:
        lim = max_gap_samples * max(period, dt)
        d = np.diff(t)
        cut = np.nonzero(d > lim)[0]
        out = []
        start = float(t[0])
        for k in cut:
            gaps.append(Gap(name, float(t[k]), float(t[k + 1])))
            out.append((start, float(t[k])))
            start = float(t[k + 1])
        out.append((start, float(t[-1])))
        return out

    ic = intervals("command", tc, pc)
    ir = intervals("response", tr, pr)
    segs: list[Segment] = []
    for a0, a1 in ic:
        for b0, b1 in ir:
            lo, hi = max(a0, b0), min(a1, b1)
            if hi - lo < min_segment_s:
                continue
            n = int(math.floor((hi - lo) / dt + 1e-9)) + 1
            grid = lo + dt * np.arange(n)
            # the command held over [t_k, t_k + dt) is the last one issued before the
            # interval's middle: a change at c lands on the grid point nearest to c, so the
            # sampling adds no delay on average (at t_k itself it would add dt/2), and
            # stamps on the grid's own lattice (lockstep) cannot fall either side of it by
            # rounding, whatever the grid's phase
            k = np.searchsorted(tc, grid + 0.5 * dt, side="right") - 1
            u = uc[np.clip(k, 0, tc.size - 1)]
            y = np.interp(grid, tr, yr)
            segs.append(Segment(float(lo), dt, np.ascontiguousarray(u), np.ascontiguousarray(y)))
    segs.sort(key=lambda s: s.t0_s)
    span = float(min(tc[-1], tr[-1]) - max(tc[0], tr[0]))
    total = float(sum(s.duration_s for s in segs))
    if total < min_total_s:
        gap_text = (f"; {len(gaps)} gap(s) longer than {max_gap_samples:g} samples split it "
                    f"(longest {max(g.length_s for g in gaps):.2f} s)") if gaps else ""
        raise IdentifyError(
            "short", f"only {total:.1f} s of gap-free data where command and response overlap "
            f"(overlap span {max(span, 0.0):.1f} s){gap_text}; need at least {min_total_s:g} s "
            f"in segments of at least {min_segment_s:g} s")
    return Resampled(tuple(segs), dt, fc, fr, tuple(gaps), span)


def resample_many(
    series: Sequence[tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike]],
    *,
    rate_hz: float | None = None,
    max_gap_samples: float = 5.0,
    min_segment_s: float = 2.0,
    min_total_s: float = 5.0,
) -> Resampled:
    """:func:`resample` of several logs ``(t_cmd_s, cmd, t_resp_s, resp)`` onto one grid
    rate (the slowest log's), their segments pooled (each log keeps its own clock)."""
    if not series:
        raise IdentifyError("data", "no data given")
    if rate_hz is None:
        rates = []
        for t_c, c, t_r, r in series:
            tc, _ = _check_stream("command", np.asarray(t_c, float), np.asarray(c, float))
            tr, _ = _check_stream("response", np.asarray(t_r, float), np.asarray(r, float))
            rates.append(min(1.0 / _median_period(tc), 1.0 / _median_period(tr), MAX_RATE_HZ))
        rate_hz = min(rates)
    parts = [resample(*ser, rate_hz=rate_hz, max_gap_samples=max_gap_samples,
                      min_segment_s=min_segment_s, min_total_s=0.0) for ser in series]
    if len(parts) == 1 and parts[0].duration_s >= min_total_s:
        return parts[0]
    segs = tuple(s for part in parts for s in part.segments)
    gaps = tuple(g for part in parts for g in part.gaps)
    out = Resampled(segs, parts[0].dt_s, min(p.command_rate_hz for p in parts),
                    min(p.response_rate_hz for p in parts), gaps, float(sum(p.span_s for p in parts)))
    if out.duration_s < min_total_s:
        gap_text = (f"; {len(gaps)} gap(s) longer than {max_gap_samples:g} samples split it "
                    f"(longest {max(g.length_s for g in gaps):.2f} s)") if gaps else ""
        raise IdentifyError(
            "short", f"only {out.duration_s:.1f} s of gap-free data where command and response "
            f"overlap (overlap span {max(out.span_s, 0.0):.1f} s){gap_text}; need at least "
            f"{min_total_s:g} s in segments of at least {min_segment_s:g} s")
    return out


# ---------------------------------------------------------------------------------------
# Excitation
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Window:
    """One manoeuvre window: samples ``[start, stop)`` of segment ``segment``."""

    segment: int
    start: int
    stop: int
    t0_s: float
    active_s: float  # time the command was excited inside it (s)
    amplitude_rad: float  # peak departure of the command from its trend


@dataclass(frozen=True)
class Excitation:
    """What :func:`find_excitation` found (also reported when it refuses)."""

    windows: tuple[Window, ...]
    amplitude_rad: float  # largest departure from the trend over all the data
    active_s: float  # excited time in all
    band_hz: tuple[float, float]  # 5 % … 95 % of the excited command's energy
    noise_rad: float  # robust noise level of the command's trend departure

    @property
    def count(self) -> int:
        return len(self.windows)

    def describe(self) -> str:
        return (f"{self.count} manoeuvre(s), {self.active_s:.1f} s excited, peak "
                f"{math.degrees(self.amplitude_rad):.2f} deg off the trend, command energy "
                f"{self.band_hz[0]:.2f}-{self.band_hz[1]:.2f} Hz")


def _trend_departure(u: FloatArray, dt_s: float, corner_hz: float) -> FloatArray:
    """``u`` minus its slow trend: a zero-phase 2nd-order Butterworth high-pass."""
    if u.size < 16 or corner_hz * 2.0 * dt_s >= 1.0:
        return np.asarray(u - np.median(u), dtype=float)
    sos = signal.butter(2, corner_hz, btype="highpass", fs=1.0 / dt_s, output="sos")
    return np.asarray(signal.sosfiltfilt(sos, u - u[0]), dtype=float)


def _energy_band(x: FloatArray, dt: float) -> tuple[float, float]:
    if x.size < 8:
        return (0.0, 0.0)
    spec = np.abs(np.fft.rfft(x - x.mean())) ** 2
    freq = np.fft.rfftfreq(x.size, dt)
    c = np.cumsum(spec)
    if c[-1] <= 0.0:
        return (0.0, 0.0)
    c /= c[-1]
    k_lo = int(np.searchsorted(c, 0.05))
    k_hi = min(int(np.searchsorted(c, 0.95)), freq.size - 1)
    return (float(freq[k_lo]), float(freq[k_hi]))


def find_excitation(
    data: Resampled,
    *,
    min_amplitude_rad: float = math.radians(0.5),
    trend_hz: float = 0.3,
    pre_s: float = 0.5,
    post_s: float = 2.0,
    merge_s: float = 1.0,
    max_window_s: float = 10.0,
    min_windows: int = 2,
    min_active_s: float = 1.0,
    min_band_hz: float = 0.5,
) -> Excitation:
    """Manoeuvre windows where the command has content.

    A sample is *excited* when the command departs from its slow trend (a zero-phase
    high-pass at ``trend_hz``: what a position loop does is slower) by more than
    ``max(min_amplitude_rad, 4·noise)`` (noise: the robust spread of that departure). Excited runs closer than ``merge_s`` are merged, padded
    with ``pre_s`` before and ``post_s`` after (the response must settle inside the
    window), and long ones (chirps) cut into pieces of at most ``max_window_s``.

    Raises
    ------
    IdentifyError
        ``"excitation"`` when fewer than ``min_windows`` windows, less than
        ``min_active_s`` of excited time, or command energy below ``min_band_hz`` were
        found; the message gives what was found and what is needed.
    """
    dt = data.dt_s
    windows: list[Window] = []
    amp_all = 0.0
    active_all = 0.0
    excited_parts: list[FloatArray] = []
    noises: list[float] = []
    for si, seg in enumerate(data.segments):
        u = seg.u
        dev = _trend_departure(u, dt, trend_hz)
        mad = float(np.median(np.abs(dev - np.median(dev)))) * 1.4826
        noises.append(mad)
        thr = max(min_amplitude_rad, 4.0 * mad)
        on = np.abs(dev) > thr
        if not on.any():
            continue
        amp_all = max(amp_all, float(np.max(np.abs(dev))))
        # runs of excited samples, merged across short quiet stretches
        idx = np.nonzero(on)[0]
        runs: list[list[int]] = [[int(idx[0]), int(idx[0]) + 1]]
        gap_n = int(round(merge_s / dt))
        for k in idx[1:]:
            if k - runs[-1][1] <= gap_n:
                runs[-1][1] = int(k) + 1
            else:
                runs.append([int(k), int(k) + 1])
        pre_n, post_n = int(round(pre_s / dt)), int(round(post_s / dt))
        max_n = max(int(round(max_window_s / dt)), pre_n + post_n + 2)
        prev_stop = 0
        for ri, (a, b) in enumerate(runs):
            nxt = runs[ri + 1][0] if ri + 1 < len(runs) else seg.n
            lo = max(prev_stop, a - pre_n, 0)
            hi = min(b + post_n, seg.n, max(nxt - pre_n, b + 1))
            pieces = [(lo, hi)]
            if hi - lo > max_n:
                k = int(math.ceil((hi - lo) / max_n))
                edges = np.linspace(lo, hi, k + 1).round().astype(int)
                pieces = list(zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True))
            for p0, p1 in pieces:
                if p1 - p0 < max(8, int(round(0.5 / dt))):
                    continue
                act = float(np.count_nonzero(on[p0:p1])) * dt
                if act < 2.0 * dt:
                    continue
                windows.append(Window(si, int(p0), int(p1), seg.t0_s + p0 * dt, act,
                                      float(np.max(np.abs(dev[p0:p1])))))
                active_all += act
                excited_parts.append(seg.u[p0:p1])
            prev_stop = hi
    band = (0.0, 0.0)
    if excited_parts:
        bands = [_energy_band(x, dt) for x in excited_parts]
        band = (float(np.median([b[0] for b in bands])), float(np.median([b[1] for b in bands])))
    noise = float(np.median(noises)) if noises else 0.0
    exc = Excitation(tuple(windows), amp_all, active_all, band, noise)
    problems = []
    if exc.count < min_windows:
        problems.append(f"at least {min_windows} manoeuvres (one is held out for validation)")
    if exc.active_s < min_active_s:
        problems.append(f"at least {min_active_s:g} s of excited command")
    if exc.count and band[1] < min_band_hz:
        problems.append(f"command content up to at least {min_band_hz:g} Hz (doublets of "
                        "0.2-0.5 s per half, a 3-2-1-1, or a chirp)")
    if problems:
        raise IdentifyError(
            "excitation",
            f"no usable excitation: found {exc.describe()} in {data.duration_s:.1f} s of data "
            f"(threshold {math.degrees(max(min_amplitude_rad, 4 * noise)):.2f} deg); need "
            + ", ".join(problems)
            + f"; fly 3-5 repeated doublets or 3-2-1-1s of 3-5 deg (at least "
            f"{math.degrees(min_amplitude_rad):g} deg) on this axis in a steady hover")
    return exc


# ---------------------------------------------------------------------------------------
# Models and simulation
# ---------------------------------------------------------------------------------------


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


@dataclass
class _Windows:
    """Manoeuvre windows stacked in a padded 2-D array for one vectorised lfilter call."""

    u: FloatArray  # (W, L) command minus its first value, zero-padded
    u0: FloatArray  # (W,) first command value
    y: FloatArray  # (W, L) response, zero-padded
    mask: NDArray[np.bool_]  # (W, L) valid samples
    dt_s: float
    ids: tuple[int, ...] = field(default_factory=tuple)

    @property
    def count(self) -> int:
        return int(self.u.shape[0])

    @property
    def n(self) -> int:
        return int(self.mask.sum())

    def subset(self, rows: Sequence[int]) -> _Windows:
        r = np.asarray(list(rows), dtype=int)
        return _Windows(self.u[r], self.u0[r], self.y[r], self.mask[r], self.dt_s,
                        tuple(self.ids[i] for i in r) if self.ids else tuple(r.tolist()))


#: Command history simulated before each window (s) so the model starts in the state the
#: vehicle was in, not at rest (the position loop moves the command all the time).
WARMUP_S = 3.0


def _stack(data: Resampled, windows: Sequence[Window], warmup_s: float = WARMUP_S) -> _Windows:
    pre = [min(w.start, int(round(warmup_s / data.dt_s))) for w in windows]
    lens = [w.stop - w.start + p for w, p in zip(windows, pre, strict=True)]
    L = max(lens)
    W = len(windows)
    u = np.zeros((W, L))
    y = np.zeros((W, L))
    mask = np.zeros((W, L), dtype=bool)
    u0 = np.zeros(W)
    for i, (w, p) in enumerate(zip(windows, pre, strict=True)):
        seg = data.segments[w.segment]
        uu = seg.u[w.start - p:w.stop]
        u0[i] = uu[0]
        u[i, :uu.size] = uu - uu[0]
        y[i, :uu.size] = seg.y[w.start - p:w.stop]
        mask[i, p:uu.size] = True
    return _Windows(u, u0, y, mask, data.dt_s, tuple(range(W)))


def _simulate_unit(model: Model, win: _Windows) -> FloatArray:
    """Unit-gain response to (u − u0), plus u0 (steady state at the window start)."""
    num, den = model.tf()
    m, b, a = delayed_zoh_filter(num, den, win.dt_s, model.delay_s)
    u = win.u
    if m > 0:
        u = np.concatenate([np.zeros((u.shape[0], m)), u[:, :-m]], axis=1) if m < u.shape[1] \
            else np.zeros_like(u)
    z = signal.lfilter(b, a, u, axis=1)
    return np.asarray(z + win.u0[:, None], dtype=float)


def _linear_fit(z: FloatArray, win: _Windows, gain: float | None = None
                ) -> tuple[float, FloatArray, FloatArray]:
    """Gain K (unless given) and per-window offsets b minimising ‖y − (K z + b)‖."""
    msk = win.mask
    cnt = msk.sum(axis=1)
    zm = np.where(msk, z, 0.0).sum(axis=1) / cnt
    ym = np.where(msk, win.y, 0.0).sum(axis=1) / cnt
    zc = np.where(msk, z - zm[:, None], 0.0)
    yc = np.where(msk, win.y - ym[:, None], 0.0)
    if gain is None:
        den = float((zc * zc).sum())
        k = float((zc * yc).sum() / den) if den > 0 else 1.0
    else:
        k = gain
    b = ym - k * zm
    r = np.where(msk, win.y - (k * z + b[:, None]), 0.0)
    return k, b, r


# parameter vectors: log-scaled positives for the optimiser
def _shape_names(kind: str, fit_gain_scale: bool) -> tuple[str, ...]:
    if kind == "lag":
        return ("T_s",)
    if kind == "second-order":
        return ("omega_rad_s", "zeta")
    if kind == "pid":
        return ("gain_scale",) if fit_gain_scale else ()
    raise ValueError(f"unknown model kind {kind!r}; use one of {', '.join(MODEL_KINDS)}")


_BOUNDS = {"T_s": (1e-3, 5.0), "omega_rad_s": (0.3, 300.0), "zeta": (0.05, 5.0),
           "gain_scale": (0.05, 20.0)}


def _model_from(kind: str, names: tuple[str, ...], x: FloatArray, delay_s: float, gain: float,
                pid: PidGains | None) -> Model:
    params = {n: float(math.exp(v)) for n, v in zip(names, x, strict=True)}
    return Model(kind, params, float(delay_s), float(gain), pid)


@dataclass(frozen=True)
class Fit:
    """One fitted model and its fit statistics on the data it was fitted to."""

    model: Model
    rss: float
    n: int
    nrmse: float  # sqrt(RSS / Σ(y − ȳ_w)²) on the fit data
    vaf_pct: float
    residual_std_rad: float
    offsets_rad: tuple[float, ...]

    @property
    def bic(self) -> float:
        k = self.model.n_params + len(self.offsets_rad)
        return float(self.n * math.log(max(self.rss, 1e-300) / self.n) + k * math.log(self.n))


def _stats(win: _Windows, r: FloatArray) -> tuple[float, float, float]:
    msk = win.mask
    cnt = msk.sum(axis=1)
    ym = np.where(msk, win.y, 0.0).sum(axis=1) / cnt
    tss = float((np.where(msk, win.y - ym[:, None], 0.0) ** 2).sum())
    rss = float((r * r).sum())
    nrmse = math.sqrt(rss / tss) if tss > 0 else math.inf
    return rss, nrmse, 100.0 * (1.0 - rss / tss) if tss > 0 else -math.inf


def _fit_windows(kind: str, win: _Windows, *, pid: PidGains | None, fit_gain_scale: bool,
                 max_delay_s: float, start: Model | None = None, fixed_gain: float | None = None
                 ) -> Fit:
    names = _shape_names(kind, fit_gain_scale)
    lb = np.array([math.log(_BOUNDS[n][0]) for n in names])
    ub = np.array([math.log(_BOUNDS[n][1]) for n in names])
    dt = win.dt_s

    def resid(x: FloatArray, delay: float) -> FloatArray:
        m = _model_from(kind, names, x, delay, 1.0, pid)
        z = _simulate_unit(m, win)
        _, _, r = _linear_fit(z, win, fixed_gain)
        return r[win.mask]

    def polish(x0: FloatArray, d0: float, d_lo: float, d_hi: float) -> tuple[FloatArray, float]:
        lo = np.concatenate([lb, [d_lo]])
        hi = np.concatenate([ub, [d_hi]])
        p0 = np.clip(np.concatenate([x0, [d0]]), lo + 1e-9, hi - 1e-9)
        res = optimize.least_squares(lambda p: resid(p[:-1], p[-1]), p0, bounds=(lo, hi),
                                     x_scale=np.concatenate([np.ones(len(names)), [dt]]),
                                     diff_step=1e-4, xtol=1e-10, ftol=1e-10, max_nfev=200)
        return res.x[:-1], float(res.x[-1])

    if start is not None:
        x0 = np.array([math.log(start.params[n]) for n in names])
        x, d = polish(x0, start.delay_s, max(0.0, start.delay_s - 4 * dt),
                      min(max_delay_s, start.delay_s + 4 * dt))
    else:
        # grid over whole-sample delays; shape optimised at each (warm-started)
        n_grid = int(math.floor(max_delay_s / dt + 1e-9)) + 1
        costs = np.full(n_grid, np.inf)
        xs: list[FloatArray | None] = [None] * n_grid

        def at(j: int, x_start: FloatArray, many: bool) -> None:
            d = j * dt
            if names:
                best = None
                for xi in (_starts(kind, names, x_start) if many else [x_start]):
                    r = optimize.least_squares(lambda x, d=d: resid(x, d), np.clip(xi, lb, ub),
                                               bounds=(lb, ub), diff_step=1e-4, max_nfev=40,
                                               ftol=1e-6, xtol=1e-6)
                    if best is None or r.cost < best.cost:
                        best = r
                assert best is not None
                costs[j], xs[j] = 2.0 * best.cost, best.x
            else:
                rr = resid(np.zeros(0), d)
                costs[j], xs[j] = float(rr @ rr), np.zeros(0)

        # coarse pass every other sample (warm-started, fresh starts every 10), then the
        # neighbours of the best at full resolution
        x_prev = _initial_shape(kind, names)
        for j in range(0, n_grid, 2):
            at(j, x_prev, j % 10 == 0)
            x_prev = xs[j]  # type: ignore[assignment]
        jb = int(np.argmin(costs))
        for j in (jb - 1, jb + 1):
            if 0 <= j < n_grid and not math.isfinite(costs[j]):
                at(j, xs[jb], False)  # type: ignore[arg-type]
        j = int(np.argmin(costs))
        for jj in (j - 1, j + 1):
            if 0 <= jj < n_grid and not math.isfinite(costs[jj]):
                at(jj, xs[j], False)  # type: ignore[arg-type]
        d0 = j * dt
        if 0 < j < n_grid - 1 and math.isfinite(costs[j - 1]) and math.isfinite(costs[j + 1]):
            c0, c1, c2 = costs[j - 1], costs[j], costs[j + 1]
            den = c0 - 2.0 * c1 + c2
            if den > 0:
                d0 = (j + 0.5 * (c0 - c2) / den) * dt
        x, d = polish(xs[j], d0, max(0.0, (j - 1) * dt),  # type: ignore[arg-type]
                      min(max_delay_s, (j + 1) * dt))
    m = _model_from(kind, names, x, d, 1.0, pid)
    z = _simulate_unit(m, win)
    k, b, r = _linear_fit(z, win, fixed_gain)
    model = replace(m, gain=k)
    rss, nrmse, vaf = _stats(win, r)
    n = win.n
    return Fit(model, rss, n, nrmse, vaf, math.sqrt(rss / max(n - 1, 1)), tuple(float(v) for v in b))


def _initial_shape(kind: str, names: tuple[str, ...]) -> FloatArray:
    if kind == "lag":
        return np.array([math.log(0.1)])
    if kind == "second-order":
        return np.array([math.log(10.0), math.log(0.8)])
    return np.zeros(len(names))


def _starts(kind: str, names: tuple[str, ...], prev: FloatArray) -> list[FloatArray]:
    if kind == "second-order":
        return [prev, np.array([math.log(5.0), math.log(1.0)]), np.array([math.log(20.0), math.log(0.5)])]
    if kind == "lag":
        return [prev, np.array([math.log(0.03)]), np.array([math.log(0.4)])]
    return [prev]


def evaluate(model: Model, data: Resampled, windows: Sequence[Window]) -> Fit:
    """Statistics of a fixed model on windows (offsets re-estimated, gain kept)."""
    win = _stack(data, windows)
    z = _simulate_unit(replace(model, gain=1.0), win)
    _, b, r = _linear_fit(z, win, model.gain)
    rss, nrmse, vaf = _stats(win, r)
    return Fit(model, rss, win.n, nrmse, vaf, math.sqrt(rss / max(win.n - 1, 1)),
               tuple(float(v) for v in b))


def fit_model(
    kind: str,
    data: Resampled,
    windows: Sequence[Window],
    *,
    pid: PidGains | None = None,
    fit_gain_scale: bool = True,
    max_delay_s: float = 0.5,
) -> Fit:
    """Fit one model kind to the manoeuvre windows by simulated output error.

    Parameters
    ----------
    kind : {"lag", "second-order", "pid"}
    data, windows
        From :func:`resample` and :func:`find_excitation`.
    pid : PidGains, optional
        Required for ``"pid"`` (eq. 2.18 from the gains and inertia).
    fit_gain_scale : bool
        ``"pid"`` only: also fit a common scale of P, I, D (else the delay and K only).
    max_delay_s : float
        Upper end of the delay grid (s).
    """
    if kind == "pid" and pid is None:
        raise IdentifyError("data", "the pid (eq. 2.18) model needs the attitude gains and inertia")
    if not windows:
        raise IdentifyError("excitation", "no manoeuvre windows to fit")
    win = _stack(data, windows)
    try:
        return _fit_windows(kind, win, pid=pid, fit_gain_scale=fit_gain_scale, max_delay_s=max_delay_s)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise IdentifyError("fit", f"{kind} model: the fit failed ({exc})") from None


# ---------------------------------------------------------------------------------------
# Model selection on held-out manoeuvres
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Candidate:
    """One model kind: fitted on the fit manoeuvres, scored on the held-out ones, and
    refitted on all of them (``fit_all``, the estimate that is reported)."""

    kind: str
    fit: Fit  # on the fit windows
    validation: Fit  # the fit-window model on the held-out windows
    score: float  # n_v ln(RSS_v / n_v) + k ln(n_v)
    fit_all: Fit


@dataclass(frozen=True)
class Selection:
    candidates: tuple[Candidate, ...]
    chosen: str
    reason: str
    fit_windows: tuple[int, ...]
    validation_windows: tuple[int, ...]

    def candidate(self, kind: str) -> Candidate:
        for c in self.candidates:
            if c.kind == kind:
                return c
        raise KeyError(kind)


def split_windows(n: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Fit / validation indices: every third manoeuvre (the 2nd, 5th, …) is held out."""
    if n < 2:
        raise IdentifyError("excitation", "need at least 2 manoeuvres to hold one out")
    val = tuple(i for i in range(n) if i % 3 == 1)
    fit = tuple(i for i in range(n) if i % 3 != 1)
    return fit, val


def select_model(
    data: Resampled,
    exc: Excitation,
    kinds: Sequence[str] = ("lag", "second-order"),
    *,
    pid: PidGains | None = None,
    fit_gain_scale: bool = True,
    max_delay_s: float = 0.5,
) -> Selection:
    """Fit each kind on the fit manoeuvres, score it on the held-out ones, refit on all.

    The criterion: the lowest ``n_v·ln(RSS_v/n_v) + k·ln(n_v)`` over the held-out samples
    (``k`` = fitted parameters of the model): the held-out error, penalised per parameter
    as BIC does, so a richer model must earn its extra parameters on data it never saw.
    """
    wins = exc.windows
    fit_i, val_i = split_windows(len(wins))
    out = []
    for kind in kinds:
        f = fit_model(kind, data, [wins[i] for i in fit_i], pid=pid, fit_gain_scale=fit_gain_scale,
                      max_delay_s=max_delay_s)
        v = evaluate(f.model, data, [wins[i] for i in val_i])
        k = f.model.n_params
        score = v.n * math.log(max(v.rss, 1e-300) / v.n) + k * math.log(v.n)
        all_win = _stack(data, wins)
        fa = _fit_windows(kind, all_win, pid=pid, fit_gain_scale=fit_gain_scale,
                          max_delay_s=max_delay_s, start=f.model)
        out.append(Candidate(kind, f, v, float(score), fa))
    best = min(out, key=lambda c: (c.score, kinds.index(c.kind)))
    parts = [f"{c.kind}: held-out NRMSE {c.validation.nrmse:.3f} (VAF {c.validation.vaf_pct:.1f} %), "
             f"{c.fit.model.n_params} parameters, score {c.score:.1f}" for c in out]
    reason = (f"{best.kind} has the lowest held-out score n_v ln(RSS_v/n_v) + k ln(n_v) on "
              f"{len(val_i)} held-out manoeuvre(s) ({'; '.join(parts)})")
    return Selection(tuple(out), best.kind, reason, fit_i, val_i)


# ---------------------------------------------------------------------------------------
# Bootstrap
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Interval:
    low: float
    high: float
    point: float

    @property
    def half_width(self) -> float:
        return 0.5 * (self.high - self.low)

    def contains(self, v: float) -> bool:
        return self.low <= v <= self.high


@dataclass(frozen=True)
class Bootstrap:
    """Bootstrap draws of one model kind and the percentile intervals they give."""

    kind: str
    draws: tuple[Model, ...]
    intervals: dict[str, Interval]
    level: float
    method: str
    block_len: int
    failed: int

    def summary(self) -> dict[str, object]:
        return {"kind": self.kind, "draws": len(self.draws), "failed": self.failed,
                "level": self.level, "method": self.method, "block_samples": self.block_len,
                "intervals": {k: {"low": v.low, "high": v.high, "point": v.point}
                              for k, v in self.intervals.items()}}


def _block_len(r: FloatArray, mask: NDArray[np.bool_]) -> int:
    """Moving-block length: twice the median (over windows) lag where the residual
    autocorrelation first drops below 0.2, at least 1 and at most 200 samples."""
    lags = []
    for row, m in zip(r, mask, strict=True):
        x = row[m]
        if x.size < 16:
            continue
        x = x - x.mean()
        ac = np.correlate(x, x, mode="full")[x.size - 1:]
        if ac[0] <= 0:
            continue
        ac = ac / ac[0]
        below = np.nonzero(ac < 0.2)[0]
        lags.append(int(below[0]) if below.size else x.size // 4)
    best = float(np.median(lags)) if lags else 1.0
    return int(min(max(1, round(2 * best)), 200))


def bootstrap(
    fit: Fit,
    data: Resampled,
    windows: Sequence[Window],
    rng: np.random.Generator,
    *,
    n_draws: int = 200,
    level: float = 0.95,
    method: str = "residual-block",
    fit_gain_scale: bool = True,
    max_delay_s: float = 0.5,
) -> Bootstrap:
    """Percentile intervals by refitting on resampled data.

    ``method="residual-block"`` (default): keep the command, add to the fitted response a
    moving-block resample of the residuals (blocks keep their correlation), refit.
    ``method="manoeuvre"``: resample the manoeuvre windows themselves with replacement.
    Each refit starts from the point estimate.
    """
    if method not in ("residual-block", "manoeuvre"):
        raise ValueError(f"bootstrap method {method!r} is not residual-block or manoeuvre")
    win = _stack(data, windows)
    model = fit.model
    z = _simulate_unit(replace(model, gain=1.0), win)
    _, b, r = _linear_fit(z, win, model.gain)
    yhat = model.gain * z + b[:, None]
    L = _block_len(r, win.mask)
    pooled = np.concatenate([row[m] for row, m in zip(r, win.mask, strict=True)])
    draws: list[Model] = []
    failed = 0
    for _ in range(n_draws):
        if method == "residual-block":
            ystar = win.y.copy()
            for i in range(win.count):
                m_i = win.mask[i]
                n_i = int(m_i.sum())
                k = int(math.ceil(n_i / L))
                starts = rng.integers(0, max(pooled.size - L, 1), size=k)
                rs = np.concatenate([pooled[s:s + L] for s in starts])[:n_i]
                ystar[i, m_i] = yhat[i, m_i] + rs
            w2 = _Windows(win.u, win.u0, ystar, win.mask, win.dt_s, win.ids)
        else:
            pick = rng.integers(0, win.count, size=win.count)
            w2 = win.subset(pick.tolist())
        try:
            f2 = _fit_windows(model.kind, w2, pid=model.pid, fit_gain_scale=fit_gain_scale,
                              max_delay_s=max_delay_s, start=model)
            draws.append(f2.model)
        except (np.linalg.LinAlgError, ValueError):
            failed += 1
    if not draws:
        raise IdentifyError("fit", "every bootstrap refit failed")
    names = ["delay_s", "gain", *model.params]
    lo_q, hi_q = 50.0 * (1.0 - level), 50.0 * (1.0 + level)
    ints = {}
    point = model.summary()
    for nme in names:
        vals = np.array([d.summary()[nme] for d in draws])
        ints[nme] = Interval(float(np.percentile(vals, lo_q)), float(np.percentile(vals, hi_q)),
                             float(point[nme]))
    return Bootstrap(model.kind, tuple(draws), ints, level, method, L, failed)


# ---------------------------------------------------------------------------------------
# Nonparametric frequency response
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FrequencyResponse:
    """Welch estimate of ``H(jω) = S_uy/S_uu`` with coherence, averaged over segments."""

    omega_rad_s: FloatArray
    h: ComplexArray
    coherence: FloatArray
    averages: int
    coherent: NDArray[np.bool_]  # γ² ≥ threshold
    band_rad_s: tuple[float, float]  # coherent stretch around the command's peak power
    threshold: float
    input_psd: FloatArray  # S_uu (rad²/Hz, summed over the averages)

    def at(self, omega_rad_s: float) -> tuple[complex, float]:
        """``H`` and ``γ²`` at the nearest grid frequency."""
        k = int(np.argmin(np.abs(self.omega_rad_s - omega_rad_s)))
        return complex(self.h[k]), float(self.coherence[k])


def frequency_response(data: Resampled, *, window_s: float = 10.0,
                       threshold: float = COHERENCE_MIN) -> FrequencyResponse:
    """Welch cross/auto spectra over every segment (Hann windows, 50 % overlap, summed).

    The window is ``window_s`` or a third of the longest segment, whichever is shorter,
    so there are always several averages (coherence from one average is 1 and means
    nothing).
    """
    dt = data.dt_s
    longest = max(s.n for s in data.segments)
    nper = int(min(round(window_s / dt), max(longest // 3, 16)))
    nper = max(16, nper)
    suu = syy = None
    suy = None
    avgs = 0
    freq = None
    for seg in data.segments:
        if seg.n < nper:
            continue
        f, pxx = signal.welch(seg.u, fs=1.0 / dt, nperseg=nper, detrend="linear")
        _, pyy = signal.welch(seg.y, fs=1.0 / dt, nperseg=nper, detrend="linear")
        _, pxy = signal.csd(seg.u, seg.y, fs=1.0 / dt, nperseg=nper, detrend="linear")
        k = 1 + max(0, (seg.n - nper) // (nper // 2))
        suu = pxx * k if suu is None else suu + pxx * k
        syy = pyy * k if syy is None else syy + pyy * k
        suy = pxy * k if suy is None else suy + pxy * k
        avgs += k
        freq = f
    if freq is None or suu is None or syy is None or suy is None:
        raise IdentifyError("short", "no segment is long enough for a spectral estimate")
    sel = freq > 0
    f = freq[sel]
    suu, syy, suy = suu[sel], syy[sel], suy[sel]
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.where(suu > 0, suy / suu, np.nan + 0j)
        coh = np.where((suu > 0) & (syy > 0), np.abs(suy) ** 2 / (suu * syy), 0.0)
    coh = np.clip(np.nan_to_num(coh), 0.0, 1.0)
    ok = coh >= threshold
    # the coherent band: the contiguous coherent stretch around the frequency where the
    # command has most power (the excitation), not a stretch where nothing was excited
    band = (math.nan, math.nan)
    if np.any(ok):
        k0 = int(np.argmax(np.where(ok, suu, -np.inf)))
        lo = hi = k0
        while lo > 0 and ok[lo - 1]:
            lo -= 1
        while hi + 1 < ok.size and ok[hi + 1]:
            hi += 1
        band = (float(2 * math.pi * f[lo]), float(2 * math.pi * f[hi]))
    return FrequencyResponse(2.0 * math.pi * f, np.asarray(h, np.complex128), coh, avgs, ok,
                             band, threshold, np.asarray(suu, float))


# ---------------------------------------------------------------------------------------
# Whole-axis driver
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisResult:
    """Everything identified on one axis."""

    axis: str
    data: Resampled
    excitation: Excitation
    selection: Selection
    chosen: Fit
    bootstraps: dict[str, Bootstrap]
    frf: FrequencyResponse


def identify_axis(
    axis: str,
    series: Sequence[tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike]],
    rng: np.random.Generator,
    *,
    kinds: Sequence[str] = ("lag", "second-order"),
    force: str | None = None,
    pid: PidGains | None = None,
    fit_gain_scale: bool = True,
    n_draws: int = 200,
    level: float = 0.95,
    rate_hz: float | None = None,
    max_delay_s: float = 0.5,
    bootstrap_all: bool = False,
) -> AxisResult:
    """Resample, find the excitation, fit and select, bootstrap and estimate the FRF.

    ``series`` holds one ``(t_cmd_s, cmd_rad, t_resp_s, resp_rad)`` per log (vehicle
    clock, s; rad).

    ``force`` picks the reported model regardless of the selection (``--model``); the
    selection is still run and reported. ``bootstrap_all`` bootstraps every candidate
    (their intervals are reported too), else only the chosen one.
    """
    data = resample_many(series, rate_hz=rate_hz)
    exc = find_excitation(data)
    kinds = list(kinds)
    if force is not None and force not in kinds:
        kinds.append(force)
    sel = select_model(data, exc, kinds, pid=pid, fit_gain_scale=fit_gain_scale,
                       max_delay_s=max_delay_s)
    chosen_kind = force or sel.chosen
    chosen = sel.candidate(chosen_kind).fit_all
    boots = {}
    for c in sel.candidates:
        if bootstrap_all or c.kind == chosen_kind:
            boots[c.kind] = bootstrap(c.fit_all, data, exc.windows, rng, n_draws=n_draws, level=level,
                                      fit_gain_scale=fit_gain_scale, max_delay_s=max_delay_s)
    frf = frequency_response(data)
    return AxisResult(axis, data, exc, sel, chosen, boots, frf)
