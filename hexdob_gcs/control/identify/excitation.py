"""Stage 2: the manoeuvres, where the command departs from its slow trend (:func:`find_excitation`)."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from hexdob_gcs.control.identify.errors import IdentifyError
from hexdob_gcs.control.identify.resample import Resampled, Segment

FloatArray = NDArray[np.float64]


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


def _runs(on: NDArray[np.bool_], gap_n: int) -> list[list[int]]:
    """``[start, stop)`` of the runs of excited samples, merged across quiet stretches of
    at most ``gap_n`` samples."""
    idx = np.nonzero(on)[0]
    runs: list[list[int]] = [[int(idx[0]), int(idx[0]) + 1]]
    for k in idx[1:]:
        if k - runs[-1][1] <= gap_n:
            runs[-1][1] = int(k) + 1
        else:
            runs.append([int(k), int(k) + 1])
    return runs


def _padded_pieces(runs: list[list[int]], n: int, pre_n: int, post_n: int, max_n: int
                   ) -> Iterator[tuple[int, int]]:
    """Each run padded by ``pre_n`` before and ``post_n`` after (never into the previous
    window nor past the next run's padding), cut into pieces of at most ``max_n`` samples."""
    prev_stop = 0
    for ri, (a, b) in enumerate(runs):
        nxt = runs[ri + 1][0] if ri + 1 < len(runs) else n
        lo = max(prev_stop, a - pre_n, 0)
        hi = min(b + post_n, n, max(nxt - pre_n, b + 1))
        pieces = [(lo, hi)]
        if hi - lo > max_n:
            k = int(math.ceil((hi - lo) / max_n))
            edges = np.linspace(lo, hi, k + 1).round().astype(int)
            pieces = list(zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True))
        prev_stop = hi
        yield from pieces


@dataclass(frozen=True)
class _SegmentExcitation:
    windows: list[Window]
    amplitude_rad: float  # largest departure in the segment (0 if none above the threshold)
    noise_rad: float
    parts: list[FloatArray]  # the command in each window


def _known_mask(seg: Segment, known_s: Sequence[tuple[float, float]]) -> NDArray[np.bool_]:
    """The samples of ``seg`` inside one of the ``known_s`` spans ``(t0_s, t1_s)``."""
    t = seg.t_s
    on = np.zeros(seg.n, dtype=bool)
    for t0, t1 in known_s:
        on |= (t >= t0) & (t < t1)
    return on


def _segment_excitation(si: int, seg: Segment, dt: float, *, min_amplitude_rad: float, trend_hz: float,
                        pre_s: float, post_s: float, merge_s: float, max_window_s: float,
                        known_s: Sequence[tuple[float, float]] | None = None) -> _SegmentExcitation:
    """The manoeuvre windows of one segment (see :func:`find_excitation`)."""
    dev = _trend_departure(seg.u, dt, trend_hz)
    mad = float(np.median(np.abs(dev - np.median(dev)))) * 1.4826
    thr = max(min_amplitude_rad, 4.0 * mad)
    on = np.abs(dev) > thr if known_s is None else _known_mask(seg, known_s)
    if not on.any():
        return _SegmentExcitation([], 0.0, mad, [])
    runs = _runs(on, int(round(merge_s / dt)) if known_s is None else 1)
    pre_n, post_n = int(round(pre_s / dt)), int(round(post_s / dt))
    max_n = max(int(round(max_window_s / dt)), pre_n + post_n + 2)
    windows: list[Window] = []
    parts: list[FloatArray] = []
    # manoeuvres flown at a known time are windows whatever the command's size; the
    # refusal below still asks for min_amplitude_rad off the trend inside them
    known = known_s is not None
    for p0, p1 in _padded_pieces(runs, seg.n, pre_n, post_n, max_n):
        if p1 - p0 < max(8, int(round(0.5 / dt))):
            continue
        act = float(np.count_nonzero(on[p0:p1])) * dt
        if act < 2.0 * dt or (known and float(np.max(np.abs(dev[p0:p1]))) < min_amplitude_rad):
            continue
        windows.append(Window(si, int(p0), int(p1), seg.t0_s + p0 * dt, act,
                              float(np.max(np.abs(dev[p0:p1])))))
        parts.append(seg.u[p0:p1])
    return _SegmentExcitation(windows, float(np.max(np.abs(dev))), mad, parts)


def _refuse_if_unusable(exc: Excitation, data: Resampled, *, min_amplitude_rad: float, min_windows: int,
                        min_active_s: float, min_band_hz: float) -> None:
    problems = []
    if exc.count < min_windows:
        problems.append(f"at least {min_windows} manoeuvres (one is held out for validation)")
    if exc.active_s < min_active_s:
        problems.append(f"at least {min_active_s:g} s of excited command")
    if exc.count and exc.band_hz[1] < min_band_hz:
        problems.append(f"command content up to at least {min_band_hz:g} Hz (doublets of "
                        "0.2-0.5 s per half, a 3-2-1-1, or a chirp)")
    if problems:
        raise IdentifyError(
            "excitation",
            f"no usable excitation: found {exc.describe()} in {data.duration_s:.1f} s of data "
            f"(threshold {math.degrees(max(min_amplitude_rad, 4 * exc.noise_rad)):.2f} deg); need "
            + ", ".join(problems)
            + f"; fly 3-5 repeated doublets or 3-2-1-1s of 3-5 deg (at least "
            f"{math.degrees(min_amplitude_rad):g} deg) on this axis in a steady hover")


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
    known_s: Sequence[tuple[float, float]] | None = None,
) -> Excitation:
    """Manoeuvre windows where the command has content.

    ``known_s``: the manoeuvres' own spans ``(t0_s, t1_s)`` on the data's clock, when the
    flight says when it flew them (the identify step's ``EXC_AXIS`` markers, or its
    schedule in flight): those are the excited samples, whatever else the command does
    meanwhile (a wind's sway of the closed loop raises the threshold above manoeuvres the
    vehicle did fly). A manoeuvre whose command departs less than ``min_amplitude_rad``
    from its trend is left out.

    A sample is *excited* when the command departs from its slow trend (a zero-phase
    high-pass at ``trend_hz``: what a position loop does is slower) by more than
    ``max(min_amplitude_rad, 4·noise)`` (noise: the robust spread of that departure).
    Excited runs closer than ``merge_s`` are merged, padded with ``pre_s`` before and
    ``post_s`` after (the response must settle inside the window), and long ones (chirps)
    cut into pieces of at most ``max_window_s``.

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
        se = _segment_excitation(si, seg, dt, min_amplitude_rad=min_amplitude_rad, trend_hz=trend_hz,
                                 pre_s=pre_s, post_s=post_s, merge_s=merge_s, max_window_s=max_window_s,
                                 known_s=known_s)
        noises.append(se.noise_rad)
        amp_all = max(amp_all, se.amplitude_rad)
        for w in se.windows:
            active_all += w.active_s
        windows += se.windows
        excited_parts += se.parts
    band = (0.0, 0.0)
    if excited_parts:
        bands = [_energy_band(x, dt) for x in excited_parts]
        band = (float(np.median([b[0] for b in bands])), float(np.median([b[1] for b in bands])))
    noise = float(np.median(noises)) if noises else 0.0
    exc = Excitation(tuple(windows), amp_all, active_all, band, noise)
    _refuse_if_unusable(exc, data, min_amplitude_rad=min_amplitude_rad, min_windows=min_windows,
                        min_active_s=min_active_s, min_band_hz=min_band_hz)
    return exc
