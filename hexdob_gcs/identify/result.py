"""The identify result as plain data: schema ``hexdob-identify/1`` and its conversions.

The result of :func:`hexdob_gcs.identify.pipeline.identify_logs` (the JSON of
``hexdob-gcs identify --json``) holds, per axis, the fitted model as a dict, its bootstrap
draws and the measured frequency response as lists. These functions turn the fit's
dataclasses (:mod:`hexdob_gcs.control.identify`) into those dicts and back, so the
recommendation, the snippet, ``analyze`` and in-flight identification read the same
entries the same way.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hexdob_gcs.control.identify import Bootstrap, Interval, Model, PidGains

#: Schema name of the identify JSON and of the ``[identify]`` table of a snippet.
SCHEMA = "hexdob-identify/1"
#: The axes identified, in report order.
AXES = ("roll", "pitch")


def model_dict(m: Model) -> dict[str, Any]:
    """A :class:`~hexdob_gcs.control.identify.Model` as the JSON model entry.

    Keys ``kind``, ``delay_s`` (s), ``gain`` (K), ``params`` (shape parameters by name)
    and, for the eq. 2.18 model, ``pid`` (inertia kg·m², P, I, D gains).
    """
    out: dict[str, Any] = {"kind": m.kind, "delay_s": m.delay_s, "gain": m.gain, "params": dict(m.params)}
    if m.pid is not None:
        out["pid"] = {"inertia_kg_m2": m.pid.inertia_kg_m2, "p_gain": m.pid.p_gain,
                      "i_gain": m.pid.i_gain, "d_gain": m.pid.d_gain}
    return out


def model_from_dict(d: dict[str, Any]) -> Model:
    """Inverse of the JSON model entries (``kind``, ``delay_s``, ``gain``, ``params``[, ``pid``])."""
    pid = PidGains(**d["pid"]) if d.get("pid") else None
    return Model(str(d["kind"]), {k: float(v) for k, v in d["params"].items()}, float(d["delay_s"]),
                 float(d.get("gain", 1.0)), pid)


def interval_dict(i: Interval) -> dict[str, float]:
    """A bootstrap interval as ``{"low", "high", "point"}`` (the parameter's unit)."""
    return {"low": i.low, "high": i.high, "point": i.point}


def bootstrap_dict(b: Bootstrap) -> dict[str, Any]:
    """The bootstrap summary with every draw's model (``draws_models``: delay, gain, params)."""
    s = b.summary()
    s["draws_models"] = [{"delay_s": d.delay_s, "gain": d.gain, "params": d.params} for d in b.draws]
    return s


def region_of(ax: dict[str, Any]) -> tuple[Model, list[Model]]:
    """The point model and the bootstrap draws (the confidence region) of one axis entry."""
    point = model_from_dict(ax["model"])
    draws = []
    if ax.get("bootstrap"):
        for d in ax["bootstrap"]["draws_models"]:
            draws.append(Model(point.kind, {k: float(v) for k, v in d["params"].items()},
                               float(d["delay_s"]), float(d["gain"]), point.pid))
    return point, draws


def frf_of(ax: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, tuple[float, float], np.ndarray | None]:
    """The measured frequency response of one axis entry.

    Returns ``(omega_rad_s, H, band_rad_s, coherence)``: the band is ``(nan, nan)`` when
    no stretch was coherent, the coherence ``None`` when the entry has none (a snippet
    written without it).
    """
    f = ax["frf"]
    w = np.asarray(f["omega_rad_s"], float)
    h = np.asarray(f["re"], float) + 1j * np.asarray(f["im"], float)
    lo, hi = f["band_rad_s"]
    coh = np.asarray(f["coherence"], float) if f.get("coherence") is not None else None
    return (w, h, (float("nan") if lo is None else float(lo), float("nan") if hi is None else float(hi)),
            coh)


def fitted_axes(res: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The axis entries of a result that hold a model (``status == "ok"``)."""
    return {k: v for k, v in res["axes"].items() if v.get("status") == "ok"}


def finite_band(band: tuple[float, float]) -> bool:
    """True when a ``band_rad_s`` has both ends (a coherent stretch was found)."""
    return all(map(math.isfinite, band))
