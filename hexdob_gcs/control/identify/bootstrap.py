"""Stage 5: percentile intervals by refitting on resampled data (:func:`bootstrap`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from hexdob_gcs.control.identify.errors import IdentifyError
from hexdob_gcs.control.identify.excitation import Window
from hexdob_gcs.control.identify.fit import (
    Fit,
    StackedWindows,
    fit_windows,
    linear_fit,
    simulate_unit,
    stack_windows,
)
from hexdob_gcs.control.identify.model import Model
from hexdob_gcs.control.identify.resample import Resampled

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Interval:
    """A percentile interval ``[low, high]`` of one parameter and its point estimate (its unit)."""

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
    win = stack_windows(data, windows)
    model = fit.model
    z = simulate_unit(replace(model, gain=1.0), win)
    _, b, r = linear_fit(z, win, model.gain)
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
            w2 = StackedWindows(win.u, win.u0, ystar, win.mask, win.dt_s, win.ids)
        else:
            pick = rng.integers(0, win.count, size=win.count)
            w2 = win.subset(pick.tolist())
        try:
            f2 = fit_windows(model.kind, w2, pid=model.pid, fit_gain_scale=fit_gain_scale,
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
