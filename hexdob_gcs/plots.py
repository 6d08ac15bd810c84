"""Pictures (PNG) of an identification and of a flight; matplotlib is the optional ``plot`` extra.

- :func:`identify_figure` (``identify --plot``): per axis, each manoeuvre's measured
  response against the fitted model's simulated output (and the command), and the
  measured frequency response (magnitude and phase, the coherent band shaded) against
  the model's;
- :func:`flight_figure` (``log plot``): the horizontal position error, d̂ (and the SITL's
  true disturbance when logged), the wind estimate when logged, against vehicle time,
  with the app's events marked and the stretches without the DOB shaded.

:func:`pyplot` is the one lazy import of matplotlib (also the bench's thesis figures,
:mod:`hexdob_gcs.bench.plots`, and the sweep's map): without it :class:`PlotUnavailable`
says in one line how to install it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: the line every command prints when matplotlib is missing
INSTALL_HINT = "plots need matplotlib: pip install 'hexdob-gcs[plot]' (or pip install matplotlib)"


class PlotUnavailable(RuntimeError):
    """matplotlib is not installed."""


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display), or :class:`PlotUnavailable`."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise PlotUnavailable(INSTALL_HINT) from exc
    return plt


def unwritable(path: str | Path) -> str:
    """Why a PNG cannot be written at ``path`` ("" when it can), asked before the work."""
    out = Path(path)
    if out.is_dir():
        return "is a folder"
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        return f"no folder {str(parent)!r}"
    if not os.access(parent, os.W_OK) or (out.exists() and not os.access(out, os.W_OK)):
        return "cannot be written (permission denied)"
    return ""


def _save(fig: Any, plt: Any, path: str | Path) -> Path:
    out = Path(path)
    try:
        fig.savefig(out, dpi=110)
    finally:
        plt.close(fig)
    return out


# ------------------------------------------------------------------------------ identify
def _model_title(ax: str, a: dict[str, Any]) -> str:
    m = a["model"]
    p = m["params"]
    shape = {"lag": lambda: f"T {1e3 * p['T_s']:.0f} ms",
             "second-order": lambda: f"ωn {p['omega_rad_s']:.1f} rad/s, ζ {p['zeta']:.2f}"}.get(
        m["kind"], lambda: "eq. 2.18")()
    val = a["selection"]["candidates"].get(m["kind"], {}).get("validation", {})
    vaf = f", held-out VAF {val['vaf_pct']:.0f} %" if "vaf_pct" in val else ""
    return f"{ax}: {m['kind']}, Td {1e3 * m['delay_s']:.0f} ms, {shape}, K {m['gain']:.2f}{vaf}"


def _time_panel(a: Any, fit: Any, model: Any) -> None:
    from hexdob_gcs.control.identify import window_responses

    for i, w in enumerate(window_responses(model, fit.data, fit.excitation.windows)):
        a.plot(w.t_s, np.degrees(w.command), color="0.6", lw=0.8, ls="--", label="command" if i == 0 else None)
        a.plot(w.t_s, np.degrees(w.measured), "C0", lw=1.2, label="measured" if i == 0 else None)
        a.plot(w.t_s, np.degrees(w.model), "C3", lw=1.0, label="model" if i == 0 else None)
    a.set_xlabel("vehicle time (s)")
    a.set_ylabel("angle (deg)")
    a.set_title("manoeuvres: measured vs model (simulated)", fontsize=9)
    a.grid(alpha=0.3)
    a.legend(fontsize=8, loc="upper right")


def _frf_panels(mag: Any, ph: Any, entry: dict[str, Any], model: Any) -> None:
    from hexdob_gcs.identify.result import frf_of

    w, h, band, coh = frf_of(entry)
    k = w > 0
    w, h = w[k], h[k]
    f_hz = w / (2 * math.pi)
    wm = np.geomspace(w.min(), w.max(), 300) if w.size else np.array([1.0])
    pm = model.freqresp(wm)
    mag.semilogx(f_hz, 20 * np.log10(np.maximum(np.abs(h), 1e-12)), "C0.", ms=3, label="measured (Welch)")
    mag.semilogx(wm / (2 * math.pi), 20 * np.log10(np.abs(pm)), "C3", lw=1.2, label="model")
    ph.semilogx(f_hz, np.degrees(np.unwrap(np.angle(h))), "C0.", ms=3, label="measured")
    ph.semilogx(wm / (2 * math.pi), np.degrees(np.unwrap(np.angle(pm))), "C3", lw=1.2, label="model")
    for a in (mag, ph):
        if all(map(math.isfinite, band)):
            a.axvspan(band[0] / (2 * math.pi), band[1] / (2 * math.pi), color="C2", alpha=0.08,
                      label="coherent band" if a is mag else None)
        a.grid(alpha=0.3, which="both")
        a.set_xlabel("f (Hz)")
    mag.set_ylabel("|H| (dB)")
    ph.set_ylabel("phase (deg)")
    mag.set_title("frequency response, magnitude", fontsize=9)
    ph.set_title("frequency response, phase", fontsize=9)
    mag.legend(fontsize=8, loc="lower left")


def identify_figure(res: dict[str, Any], fits: dict[str, Any], path: str | Path) -> Path:
    """The measured and fitted responses of each identified axis (``fits``: the axes'
    :class:`~hexdob_gcs.control.identify.AxisResult`, from
    :func:`~hexdob_gcs.identify.pipeline.identify_logs`'s ``fits=``)."""
    from hexdob_gcs.identify.result import fitted_axes, model_from_dict

    axes = [ax for ax in fitted_axes(res) if ax in fits]
    if not axes:
        raise ValueError("no axis was identified: nothing to draw")
    plt = pyplot()
    fig, grid = plt.subplots(len(axes), 3, figsize=(15, 4.2 * len(axes)), squeeze=False,
                             gridspec_kw={"width_ratios": [2.2, 1, 1]})
    for row, ax in zip(grid, axes, strict=True):
        entry = res["axes"][ax]
        model = model_from_dict(entry["model"])
        _time_panel(row[0], fits[ax], model)
        _frf_panels(row[1], row[2], entry, model)
        row[0].annotate(_model_title(ax, entry), (0, 1.12), xycoords="axes fraction", fontsize=10,
                        fontweight="bold")
    logs = ", ".join(Path(lg["path"]).name for lg in res.get("logs", []))
    fig.suptitle(f"identify: {logs}", fontsize=11)
    fig.tight_layout()
    return _save(fig, plt, path)


# ------------------------------------------------------------------------------ a flight
@dataclass
class FlightSeries:
    """What :func:`flight_figure` draws, as plain arrays on the vehicle clock (s).

    ``err_ne_m``: position minus setpoint, north and east (m); ``dhat_ne``: d̂ (m/s²);
    ``true_ne``: the SITL's true disturbance (m/s², None when not logged); ``dob_on``:
    per row; ``wind_*``: the wind estimate (None when not logged); ``events``: (time,
    text) of the app's markers and messages.
    """

    title: str
    t_s: np.ndarray
    err_ne_m: np.ndarray
    dhat_ne: np.ndarray
    true_ne: np.ndarray | None = None
    dob_on: np.ndarray | None = None
    wind_t_s: np.ndarray | None = None
    wind_speed_m_s: np.ndarray | None = None
    wind_dir_t_s: np.ndarray | None = None
    wind_dir_deg: np.ndarray | None = None
    events: list[tuple[float, str]] = field(default_factory=list)


def _dob_off_spans(t: np.ndarray, on: np.ndarray | None) -> list[tuple[float, float]]:
    if on is None or t.size == 0:
        return []
    off = ~(np.nan_to_num(on, nan=1.0) > 0.5)
    spans, start = [], None
    for ti, o in zip(t, off, strict=True):
        if o and start is None:
            start = ti
        elif not o and start is not None:
            spans.append((float(start), float(ti)))
            start = None
    if start is not None:
        spans.append((float(start), float(t[-1])))
    return spans


def _mark(axes: Sequence[Any], s: FlightSeries) -> None:
    for a in axes:
        for t0, t1 in _dob_off_spans(s.t_s, s.dob_on):
            a.axvspan(t0, t1, color="0.5", alpha=0.12, lw=0)
        for t, _ in s.events:
            a.axvline(t, color="0.4", lw=0.6, ls=":")
    top = axes[0]
    for t, text in s.events:
        top.annotate(text[:40], (t, 1.0), xycoords=("data", "axes fraction"), rotation=90, fontsize=6.5,
                     va="bottom", ha="right", color="0.3")


def flight_figure(s: FlightSeries, path: str | Path) -> Path:
    """Position error, d̂ (and the true disturbance), the wind estimate if any, on time."""
    plt = pyplot()
    wind = s.wind_t_s is not None and s.wind_speed_m_s is not None and s.wind_t_s.size > 0
    n = 3 if wind else 2
    fig, axes = plt.subplots(n, 1, figsize=(12, 2.9 * n + 1.2), sharex=True, squeeze=False)
    ax = axes[:, 0]
    e = s.err_ne_m
    ax[0].plot(s.t_s, e[:, 0], "C0", lw=0.9, label="north")
    ax[0].plot(s.t_s, e[:, 1], "C1", lw=0.9, label="east")
    ax[0].plot(s.t_s, np.hypot(e[:, 0], e[:, 1]), "k", lw=1.1, label="horizontal |e|")
    ax[0].set_ylabel("position error (m)")
    ax[1].plot(s.t_s, s.dhat_ne[:, 0], "C0", lw=1.0, label="d̂ north")
    ax[1].plot(s.t_s, s.dhat_ne[:, 1], "C1", lw=1.0, label="d̂ east")
    if s.true_ne is not None:
        ax[1].plot(s.t_s, s.true_ne[:, 0], "C0", lw=0.8, ls="--", alpha=0.8, label="true north (SITL)")
        ax[1].plot(s.t_s, s.true_ne[:, 1], "C1", lw=0.8, ls="--", alpha=0.8, label="true east (SITL)")
    ax[1].set_ylabel("disturbance (m/s²)")
    if wind:
        ax[2].plot(s.wind_t_s, s.wind_speed_m_s, "C2", lw=1.1, label="wind speed (estimate)")
        ax[2].set_ylabel("wind (m/s)")
        if s.wind_dir_t_s is not None and s.wind_dir_deg is not None and s.wind_dir_t_s.size:
            twin = ax[2].twinx()
            twin.plot(s.wind_dir_t_s, s.wind_dir_deg, "C4.", ms=2, label="direction (deg)")
            twin.set_ylabel("direction (deg)")
            twin.set_ylim(0, 360)
            twin.legend(fontsize=8, loc="upper left")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper right")
    _mark(list(ax), s)
    ax[-1].set_xlabel("vehicle time (s); grey: DOB off, dotted: events")
    fig.suptitle(s.title, fontsize=11)
    fig.tight_layout()
    return _save(fig, plt, path)
