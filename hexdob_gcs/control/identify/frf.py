"""Stage 6: the nonparametric frequency response and its coherence (:func:`frequency_response`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from hexdob_gcs.control.identify.errors import IdentifyError
from hexdob_gcs.control.identify.resample import Resampled

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Coherence that marks a trusted frequency (Tischler's CIFER practice).
COHERENCE_MIN = 0.6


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
