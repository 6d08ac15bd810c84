"""Stage 3: one model fitted to the manoeuvre windows by simulated output error (:func:`fit_model`).

The windows are stacked into one padded array (:func:`stack_windows`) so that a model is
simulated on all of them by one vectorised ``lfilter`` (:func:`simulate_unit`); the gain
and per-window offsets are linear (:func:`linear_fit`); the delay is searched on a grid
of whole samples, refined by a parabola, then everything is polished jointly
(:func:`fit_windows`). The bootstrap refits through the same functions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy import optimize, signal

from hexdob_gcs.control.identify.errors import IdentifyError
from hexdob_gcs.control.identify.excitation import Window
from hexdob_gcs.control.identify.model import MODEL_KINDS, Model, PidGains, delayed_zoh_filter
from hexdob_gcs.control.identify.resample import Resampled

FloatArray = NDArray[np.float64]


@dataclass
class StackedWindows:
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

    def subset(self, rows: Sequence[int]) -> StackedWindows:
        r = np.asarray(list(rows), dtype=int)
        return StackedWindows(self.u[r], self.u0[r], self.y[r], self.mask[r], self.dt_s,
                        tuple(self.ids[i] for i in r) if self.ids else tuple(r.tolist()))


#: Command history simulated before each window (s) so the model starts in the state the
#: vehicle was in, not at rest (the position loop moves the command all the time).
WARMUP_S = 3.0


def stack_windows(data: Resampled, windows: Sequence[Window], warmup_s: float = WARMUP_S) -> StackedWindows:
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
    return StackedWindows(u, u0, y, mask, data.dt_s, tuple(range(W)))


def simulate_unit(model: Model, win: StackedWindows) -> FloatArray:
    """Unit-gain response to (u − u0), plus u0 (steady state at the window start)."""
    num, den = model.tf()
    m, b, a = delayed_zoh_filter(num, den, win.dt_s, model.delay_s)
    u = win.u
    if m > 0:
        u = np.concatenate([np.zeros((u.shape[0], m)), u[:, :-m]], axis=1) if m < u.shape[1] \
            else np.zeros_like(u)
    z = signal.lfilter(b, a, u, axis=1)
    return np.asarray(z + win.u0[:, None], dtype=float)


def linear_fit(z: FloatArray, win: StackedWindows, gain: float | None = None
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


def fit_stats(win: StackedWindows, r: FloatArray) -> tuple[float, float, float]:
    msk = win.mask
    cnt = msk.sum(axis=1)
    ym = np.where(msk, win.y, 0.0).sum(axis=1) / cnt
    tss = float((np.where(msk, win.y - ym[:, None], 0.0) ** 2).sum())
    rss = float((r * r).sum())
    nrmse = math.sqrt(rss / tss) if tss > 0 else math.inf
    return rss, nrmse, 100.0 * (1.0 - rss / tss) if tss > 0 else -math.inf


def fit_windows(kind: str, win: StackedWindows, *, pid: PidGains | None, fit_gain_scale: bool,
                 max_delay_s: float, start: Model | None = None, fixed_gain: float | None = None
                 ) -> Fit:
    names = _shape_names(kind, fit_gain_scale)
    lb = np.array([math.log(_BOUNDS[n][0]) for n in names])
    ub = np.array([math.log(_BOUNDS[n][1]) for n in names])
    dt = win.dt_s

    def resid(x: FloatArray, delay: float) -> FloatArray:
        m = _model_from(kind, names, x, delay, 1.0, pid)
        z = simulate_unit(m, win)
        _, _, r = linear_fit(z, win, fixed_gain)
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
    z = simulate_unit(m, win)
    k, b, r = linear_fit(z, win, fixed_gain)
    model = replace(m, gain=k)
    rss, nrmse, vaf = fit_stats(win, r)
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
    win = stack_windows(data, windows)
    z = simulate_unit(replace(model, gain=1.0), win)
    _, b, r = linear_fit(z, win, model.gain)
    rss, nrmse, vaf = fit_stats(win, r)
    return Fit(model, rss, win.n, nrmse, vaf, math.sqrt(rss / max(win.n - 1, 1)),
               tuple(float(v) for v in b))


@dataclass(frozen=True)
class WindowResponse:
    """One manoeuvre window as the fit scores it: vehicle time (s), the command, the
    measured response and the model's simulated output (rad, offsets as in the fit)."""

    t_s: FloatArray
    command: FloatArray
    measured: FloatArray
    model: FloatArray


def window_responses(model: Model, data: Resampled, windows: Sequence[Window]) -> list[WindowResponse]:
    """Measured and simulated response of each window (what :func:`evaluate` compares:
    the model's gain kept, each window's offset re-estimated); for the plots."""
    win = stack_windows(data, windows)
    z = simulate_unit(replace(model, gain=1.0), win)
    k, b, _ = linear_fit(z, win, model.gain)
    out = []
    for i, w in enumerate(windows):
        m = win.mask[i]
        seg = data.segments[w.segment]
        out.append(WindowResponse(seg.t0_s + seg.dt_s * np.arange(w.start, w.stop), (win.u[i] + win.u0[i])[m],
                                  win.y[i][m], (k * z[i] + b[i])[m]))
    return out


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
    win = stack_windows(data, windows)
    try:
        return fit_windows(kind, win, pid=pid, fit_gain_scale=fit_gain_scale, max_delay_s=max_delay_s)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise IdentifyError("fit", f"{kind} model: the fit failed ({exc})") from None
