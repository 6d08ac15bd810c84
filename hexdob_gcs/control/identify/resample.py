"""Stage 1: command and response on one uniform grid, split at gaps (:func:`resample`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hexdob_gcs.control.identify.errors import IdentifyError

FloatArray = NDArray[np.float64]

#: Default grid rate cap (Hz): the slower stream's rate, at most this.
MAX_RATE_HZ = 100.0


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


def _intervals(name: str, t: FloatArray, lim_s: float, gaps: list[Gap]) -> list[tuple[float, float]]:
    """The stretches ``(start_s, end_s)`` of a stream between holes longer than ``lim_s``;
    each hole is appended to ``gaps``."""
    d = np.diff(t)
    cut = np.nonzero(d > lim_s)[0]
    out = []
    start = float(t[0])
    for k in cut:
        gaps.append(Gap(name, float(t[k]), float(t[k + 1])))
        out.append((start, float(t[k])))
        start = float(t[k + 1])
    out.append((start, float(t[-1])))
    return out


def _grid_segments(ic: list[tuple[float, float]], ir: list[tuple[float, float]], tc: FloatArray,
                   uc: FloatArray, tr: FloatArray, yr: FloatArray, dt: float, min_segment_s: float
                   ) -> list[Segment]:
    """Command (held) and response (interpolated) on the grid of period ``dt`` (s) over
    every overlap of a command and a response stretch of at least ``min_segment_s``, in
    time order."""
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
    return segs


def _too_short(total_s: float, span_s: float, gaps: Sequence[Gap], max_gap_samples: float,
               min_total_s: float, min_segment_s: float) -> IdentifyError:
    """The refusal of too little gap-free overlap (``"short"``), saying what the gaps cut."""
    gap_text = (f"; {len(gaps)} gap(s) longer than {max_gap_samples:g} samples split it "
                f"(longest {max(g.length_s for g in gaps):.2f} s)") if gaps else ""
    return IdentifyError(
        "short", f"only {total_s:.1f} s of gap-free data where command and response overlap "
        f"(overlap span {max(span_s, 0.0):.1f} s){gap_text}; need at least {min_total_s:g} s "
        f"in segments of at least {min_segment_s:g} s")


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
    ic = _intervals("command", tc, max_gap_samples * max(pc, dt), gaps)
    ir = _intervals("response", tr, max_gap_samples * max(pr, dt), gaps)
    segs = _grid_segments(ic, ir, tc, uc, tr, yr, dt, min_segment_s)
    span = float(min(tc[-1], tr[-1]) - max(tc[0], tr[0]))
    total = float(sum(s.duration_s for s in segs))
    if total < min_total_s:
        raise _too_short(total, span, gaps, max_gap_samples, min_total_s, min_segment_s)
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
        raise _too_short(out.duration_s, out.span_s, gaps, max_gap_samples, min_total_s, min_segment_s)
    return out
