"""Summaries and plots of sweep records (pure numpy, matplotlib only for the plot).

:func:`summarize` groups records into cells (by default every parameter except the seed)
and gives the mean, 95th percentile and worst value of a metric in each; a flight that
failed or whose metric is missing counts as infinitely bad (it never hides in a mean).
:func:`plot_map` draws the mean metric over two parameters, one panel per scenario, with
the small-gain stability bound τ_min(Td) (‖Δ·Q‖∞ = 1), the full-loop bound and the τ
recommended for the margin on top when the axes are τ and the attitude delay.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hexdob_gcs.plots import PlotUnavailable as PlotUnavailable  # matplotlib: one lazy import
from hexdob_gcs.plots import pyplot
from hexdob_gcs.sweep.spec import metric_of

TAU_KEY = "controller.q_tau_s"
DELAY_KEY = "plant.attitude.attitude_delay_s"


def record_value(rec: Mapping[str, Any], metric: str = "auto") -> float:
    """The metric of one record (``inf`` for a failed flight or a missing value)."""
    if rec.get("error") or not rec.get("metrics"):
        return math.inf
    name = metric_of(bool(rec.get("tracking")), metric)
    v = rec["metrics"].get(name)
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else math.inf


def p95(values: Sequence[float]) -> float:
    """95th percentile (linear interpolation; ``inf`` propagates)."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return math.nan
    if not np.all(np.isfinite(a)):
        k = math.ceil(0.95 * a.size) - 1
        return float(np.sort(a)[k])
    return float(np.percentile(a, 95.0))


def _sort_key(v: Any) -> tuple[int, Any]:
    return (0, v) if isinstance(v, int | float) else (1, repr(v))


def summarize(records: Iterable[Mapping[str, Any]], by: Sequence[str] | None = None,
              metric: str = "auto") -> list[dict[str, Any]]:
    """Rows of ``{**cell, n, failed, mean, p95, worst}`` per cell, sorted by the cell values.

    ``by``: the parameters that make a cell (default: every parameter but ``seed``).
    """
    recs = list(records)
    if by is None:
        keys: list[str] = []
        for r in recs:
            for k in r.get("params", {}):
                if k != "seed" and k not in keys:
                    keys.append(k)
        by = keys
    groups: dict[tuple[Any, ...], list[float]] = {}
    fails: dict[tuple[Any, ...], int] = {}
    for r in recs:
        p = r.get("params", {})
        cell = tuple(_hashable(p.get(k)) for k in by)
        v = record_value(r, metric)
        groups.setdefault(cell, []).append(v)
        fails[cell] = fails.get(cell, 0) + (1 if r.get("error") else 0)
    rows = []
    for cell in sorted(groups, key=lambda c: tuple(_sort_key(v) for v in c)):
        vals = groups[cell]
        finite = all(math.isfinite(v) for v in vals)
        rows.append({**dict(zip(by, cell, strict=True)), "n": len(vals), "failed": fails[cell],
                     "mean": float(np.mean(vals)) if finite else math.inf,
                     "p95": p95(vals), "worst": float(max(vals))})
    return rows


def _hashable(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "inf" if math.isinf(v) else f"{v:.4g}"
    if isinstance(v, tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def table(rows: Sequence[Mapping[str, Any]], metric_label: str = "RMS error, m") -> str:
    """A plain-text table of :func:`summarize` rows."""
    if not rows:
        return "(no results)"
    cols = [k for k in rows[0] if k not in ("n", "failed", "mean", "p95", "worst")]
    head = [*(c.split(".")[-1] for c in cols), "n", "mean", "p95", "worst"]
    body = [[*(_fmt(r[c]) for c in cols), str(r["n"]) + (f" ({r['failed']} failed)" if r["failed"] else ""),
             _fmt(r["mean"]), _fmt(r["p95"]), _fmt(r["worst"])] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    line = "  ".join(h.rjust(w) for h, w in zip(head, widths, strict=True))
    out = [f"{metric_label}: mean / p95 / worst per cell", line, "-" * len(line)]
    out += ["  ".join(c.rjust(w) for c, w in zip(b, widths, strict=True)) for b in body]
    return "\n".join(out)


# ------------------------------------------------------------------------------ plot


def stability_curves(delays_s: Sequence[float], *, a0: float, a1: float, margin: float,
                     model_delay_s: float, ctrl_cfg: Any, vehicle_cfg: Any) -> dict[str, list[float]]:
    """τ_min (‖Δ·Q‖∞ = 1), the full-loop τ bound and the recommended τ over plant delays (s)."""
    from hexdob_gcs.control.stability import (
        outer_loop_tf,
        tau_min_delay,
        tau_min_full_loop,
        tau_recommended_delay,
    )
    from hexdob_gcs.named_controllers import nominal_from_config

    c = ctrl_cfg
    outer = outer_loop_tf(c.mpc_xy_p, c.mpc_xy_vel_p, c.mpc_xy_vel_i, c.mpc_xy_vel_d, c.vel_deriv_lpf_hz)
    nominal = nominal_from_config(vehicle_cfg, c).tf
    out: dict[str, list[float]] = {"delay_s": [], "tau_min_s": [], "tau_full_loop_s": [], "tau_recommended_s": []}
    for d in delays_s:
        td = max(0.0, float(d) - model_delay_s)
        out["delay_s"].append(float(d))
        out["tau_min_s"].append(tau_min_delay(td, a0, a1))
        out["tau_full_loop_s"].append(tau_min_full_loop(td, nominal, outer, a0, a1, model_delay_s=model_delay_s))
        out["tau_recommended_s"].append(tau_recommended_delay(td, a0, a1, margin) if td > 0 else 0.0)
    return out


def plot_map(records: Sequence[Mapping[str, Any]], path: str | Path, *, x: str = TAU_KEY,
             y: str = DELAY_KEY, metric: str = "auto", ctrl_cfg: Any = None, vehicle_cfg: Any = None,
             title: str = "") -> Path:
    """Mean metric over ``x`` × ``y`` (log colour), one panel per scenario; PNG at ``path``.

    With τ on one axis and the attitude delay on the other, the curves τ_min(Td),
    the full-loop bound and the recommended τ are drawn (``ctrl_cfg``/``vehicle_cfg``: the
    base configs, for a0, a1, the margin, the modelled delay and the outer loop).
    """
    plt = pyplot()
    from matplotlib.colors import LogNorm
    recs = [r for r in records if x in r.get("params", {}) and y in r.get("params", {})]
    if not recs:
        raise ValueError(f"no record has both {x!r} and {y!r}: plot other parameters (--x/--y)")
    scenarios = sorted({str(r["params"].get("scenario")) for r in recs})
    fig, axes = plt.subplots(1, len(scenarios), figsize=(4.6 * len(scenarios), 4.0), squeeze=False)
    for ax, scn in zip(axes[0], scenarios, strict=True):
        sub = [r for r in recs if str(r["params"].get("scenario")) == scn]
        xs = sorted({float(r["params"][x]) for r in sub})
        ys = sorted({float(r["params"][y]) for r in sub})
        z = np.full((len(ys), len(xs)), np.nan)
        acc: dict[tuple[int, int], list[float]] = {}
        for r in sub:
            i, j = ys.index(float(r["params"][y])), xs.index(float(r["params"][x]))
            acc.setdefault((i, j), []).append(record_value(r, metric))
        for (i, j), vals in acc.items():
            v = float(np.mean(vals))
            z[i, j] = v if math.isfinite(v) else np.nan
        finite = z[np.isfinite(z)]
        norm = LogNorm(vmin=max(float(finite.min()), 1e-4), vmax=float(finite.max())) if finite.size and finite.min() > 0 else None
        mesh = ax.pcolormesh(_edges(xs), _edges(ys), np.ma.masked_invalid(z), shading="flat", norm=norm,
                             cmap="viridis")
        fig.colorbar(mesh, ax=ax, label="mean " + (metric if metric != "auto" else "RMS error") + ", m")
        if ctrl_cfg is not None and vehicle_cfg is not None and {x, y} == {TAU_KEY, DELAY_KEY}:
            dgrid = np.linspace(min(ys if y == DELAY_KEY else xs), max(ys if y == DELAY_KEY else xs), 25)
            cur = stability_curves(list(dgrid), a0=ctrl_cfg.q_a0, a1=ctrl_cfg.q_a1, margin=ctrl_cfg.hinf_margin,
                                   model_delay_s=ctrl_cfg.model_delay_s, ctrl_cfg=ctrl_cfg, vehicle_cfg=vehicle_cfg)
            for key, style, label in (("tau_min_s", "r-", "τ_min(Td): ‖ΔQ‖∞ = 1"),
                                      ("tau_full_loop_s", "m--", "full-loop bound ‖ΔT‖∞ = 1"),
                                      ("tau_recommended_s", "w-", f"recommended τ (‖ΔQ‖∞ ≤ {ctrl_cfg.hinf_margin:g})")):
                taus, ds = cur[key], cur["delay_s"]
                if x == TAU_KEY:
                    ax.plot(taus, ds, style, lw=1.6, label=label)
                else:
                    ax.plot(ds, taus, style, lw=1.6, label=label)
            ax.set_xlim(_edges(xs)[0], _edges(xs)[-1])
            ax.set_ylim(_edges(ys)[0], _edges(ys)[-1])
            ax.legend(fontsize=7, loc="upper left")
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        ax.set_title(scn)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _edges(vals: Sequence[float]) -> np.ndarray:
    v = np.asarray(vals, dtype=float)
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if v[0] != 0 else np.array([-0.5, 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
