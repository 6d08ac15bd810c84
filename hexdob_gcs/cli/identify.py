"""``hexdob-gcs identify LOG…``: fit the attitude loop from flight logs, choose τ from the fit.

::

    hexdob-gcs identify flight.tlog                      # both axes, model chosen on held-out data
    hexdob-gcs identify px4.ulg --axis roll --model lag --json
    hexdob-gcs identify a.tlog b.tlog --write model.toml # controller snippet for --controller-config

Per axis it prints the delay Td, the time constants (or ωn, ζ), the gain, their bootstrap
intervals, the fit on held-out manoeuvres, which model won and why, the excitation it
found, the measured frequency response with its coherence, and the τ recommended for the
margin over the whole confidence region, for both forms of the DOB (thesis form: the DOB
models no delay; delayed form: it models the fitted delay).

``--json`` prints one object (schema ``hexdob-identify/1``, see :func:`identify_logs`);
it is also what ``hexdob-gcs analyze --model`` reads. ``--write FILE`` writes a TOML
snippet with ``[controller]`` keys (nominal model, ``model_delay_s``, ``delay_s`` = the
delay uncertainty the DOB does not model, ``q_tau_s``) plus an ``[identify]`` table with
the fit and its confidence region (ignored by the controller, read by ``analyze``).

Exit codes: 0 a model was fitted, 2 bad input (no such file, wrong format, no attitude,
no excitation, gaps, time going backwards), with one line on stderr naming the problem.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hexdob_gcs.control.identify import (
    AxisResult,
    Bootstrap,
    IdentifyError,
    Interval,
    Model,
    PidGains,
    identify_axis,
)
from hexdob_gcs.control.robust import (
    RobustTau,
    analysis_grid,
    delta_envelope,
    model_delta,
    nominal_of,
    tau_for_delta,
)
from hexdob_gcs.control.stability import (
    DEFAULT_DELAY_VARIATION,
    DEFAULT_MARGIN,
    tau_min_delay,
    tau_recommended_delay,
)
from hexdob_gcs.identify.logs import AttitudeLog, LogError, read_log
from hexdob_gcs.jsonutil import json_clean

SCHEMA = "hexdob-identify/1"
AXES = ("roll", "pitch")
MODEL_CHOICES = ("auto", "lag", "second-order", "pid")
FRF_TABLE_HZ = (0.2, 0.5, 1.0, 2.0, 3.0, 5.0)




def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``hexdob-gcs identify``."""
    p.add_argument("logs", nargs="+", metavar="LOG", help=".tlog, .ulg or dataflash .bin (several are pooled)")
    p.add_argument("--axis", choices=("roll", "pitch", "both"), default="both")
    p.add_argument("--model", choices=MODEL_CHOICES, default="auto",
                   help="report this model (auto: chosen on held-out manoeuvres); pid = thesis "
                   "eq. 2.18 from --vehicle-config's attitude gains and inertia")
    p.add_argument("--vehicle-config", metavar="TOML", default=None,
                   help="vehicle config with att_p/i/d_gain and inertia: adds the eq. 2.18 (pid) "
                   "candidate (default for --model pid: configs/vehicle.toml)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--write", metavar="FILE", default=None,
                   help="write a [controller] TOML snippet for --controller-config")
    p.add_argument("--margin", type=float, default=DEFAULT_MARGIN,
                   help=f"recommend the smallest tau with ||dQ||inf <= margin (default {DEFAULT_MARGIN})")
    p.add_argument("--delay-variation", type=float, default=DEFAULT_DELAY_VARIATION, metavar="F",
                   help="budget tau for the delay varying in flight by F x the fitted delay "
                        f"(default {DEFAULT_DELAY_VARIATION:g}; 0 for a lockstep SITL log, whose chain cannot vary)")
    p.add_argument("--loop-rate", type=float, default=100.0, metavar="HZ",
                   help="control loop rate the model is for (default 100): tau >= 2 periods")
    p.add_argument("--system-id", type=int, default=None, metavar="N",
                   help="the vehicle's MAVLink system id in a .tlog (default: found)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    p.add_argument("--draws", type=int, default=200, help="bootstrap draws (default 200)")
    p.add_argument("--level", type=float, default=0.95, help="interval level (default 0.95)")


# ---------------------------------------------------------------------------------------
# The analysis as a JSON-able dict
# ---------------------------------------------------------------------------------------


def _model_dict(m: Model) -> dict[str, Any]:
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


def _interval_dict(i: Interval) -> dict[str, float]:
    return {"low": i.low, "high": i.high, "point": i.point}


def _boot_dict(b: Bootstrap) -> dict[str, Any]:
    s = b.summary()
    s["draws_models"] = [{"delay_s": d.delay_s, "gain": d.gain, "params": d.params} for d in b.draws]
    return s


def _tau_dict(t: RobustTau) -> dict[str, Any]:
    return t.as_dict()


#: Coherence above which the measured FRF bounds τ (the band's looser 0.6 is reported only):
#: with a handful of Welch averages a γ² of 0.6-0.9 still leaves errors of tens of percent
#: in |H|, which would set τ by estimation noise rather than by the vehicle.
FRF_BOUND_COHERENCE = 0.9


def axis_taus(point: Model, draws: Sequence[Model], frf_w: np.ndarray | None, frf_h: np.ndarray | None,
              band: tuple[float, float] | None, *, margin: float, a0: float, a1: float, dt_s: float,
              nominal: Model | None = None, coherence: np.ndarray | None = None) -> dict[str, Any]:
    """τ_min and the recommended τ for both DOB forms: point, region, FRF and the pick.

    The recommendation is the larger of the region's (worst case over the bootstrap draws)
    and the measured FRF's on its coherent band where ``γ² ≥ 0.9``, and at least two
    control periods. The FRF over the whole band (``γ² ≥ 0.6``) is reported too.
    """
    w = analysis_grid(dt_s)
    nom = nominal or nominal_of(point)
    out: dict[str, Any] = {}
    for form in ("thesis", "delayed"):
        md = 0.0 if form == "thesis" else point.delay_s
        env_p = np.abs(model_delta(w, point, nom, md))
        env = np.maximum(env_p, delta_envelope(w, draws, nom, md)) if draws else env_p
        kw = {"form": form, "model_delay_s": md, "margin": margin, "a0": a0, "a1": a1,
              "min_tau_s": 2.0 * dt_s}
        res: dict[str, Any] = {
            "point": _tau_dict(tau_for_delta(w, env_p, source="point estimate", **kw)),  # type: ignore[arg-type]
            "region": _tau_dict(tau_for_delta(w, env, source=f"worst case over {len(draws)} bootstrap draws",
                                              **kw)),  # type: ignore[arg-type]
        }
        pick, why = res["region"], "confidence region"
        if frf_w is not None and frf_h is not None and band is not None and all(map(math.isfinite, band)):
            sel = (frf_w >= band[0]) & (frf_w <= band[1]) & np.isfinite(frf_h)
            if np.any(sel):
                n = nom.freqresp(frf_w, with_delay=False) / nom.gain * np.exp(-1j * frf_w * md)
                dm = np.abs(frf_h / n - 1.0)
                res["frf"] = _tau_dict(tau_for_delta(frf_w[sel], dm[sel], source=(
                    f"measured FRF on the coherent band ({int(sel.sum())} points)"), **kw))  # type: ignore[arg-type]
                strong = sel & (coherence >= FRF_BOUND_COHERENCE) if coherence is not None else sel
                if np.any(strong):
                    res["frf_trusted"] = _tau_dict(tau_for_delta(frf_w[strong], dm[strong], source=(
                        f"measured FRF where gamma^2 >= {FRF_BOUND_COHERENCE:g} ({int(strong.sum())} "
                        "points)"), **kw))  # type: ignore[arg-type]
                    if res["frf_trusted"]["tau_recommended_s"] > pick["tau_recommended_s"]:
                        pick, why = res["frf_trusted"], "measured FRF (larger than the region's)"
        res["tau_min_s"] = max(res["region"]["tau_min_s"], res.get("frf_trusted", {}).get("tau_min_s", 0.0))
        res["tau_recommended_s"] = pick["tau_recommended_s"]
        res["bound_by"] = why
        out[form] = res
    return out


def _axis_dict(r: AxisResult, *, margin: float, a0: float, a1: float, dt_ctrl_s: float,
               forced: str | None) -> dict[str, Any]:
    sel = r.selection
    chosen = r.chosen.model
    boot = r.bootstraps.get(chosen.kind)
    cands = {}
    for c in sel.candidates:
        b = r.bootstraps.get(c.kind)
        cands[c.kind] = {
            "model": _model_dict(c.fit_all.model),
            "fit_all": {"nrmse": c.fit_all.nrmse, "vaf_pct": c.fit_all.vaf_pct, "n": c.fit_all.n,
                        "bic": c.fit_all.bic, "residual_std_deg": math.degrees(c.fit_all.residual_std_rad)},
            "fit_set": {"nrmse": c.fit.nrmse, "vaf_pct": c.fit.vaf_pct, "n": c.fit.n},
            "validation": {"nrmse": c.validation.nrmse, "vaf_pct": c.validation.vaf_pct, "n": c.validation.n},
            "score": c.score,
            "n_params": c.fit.model.n_params,
            "intervals": {k: _interval_dict(v) for k, v in b.intervals.items()} if b else None,
        }
    f = r.frf
    exc = r.excitation
    d = r.data
    taus = axis_taus(chosen, boot.draws if boot else (), f.omega_rad_s, f.h, f.band_rad_s,
                     margin=margin, a0=a0, a1=a1, dt_s=dt_ctrl_s, coherence=f.coherence)
    return {
        "status": "ok",
        "data": {"dt_s": d.dt_s, "command_rate_hz": d.command_rate_hz, "response_rate_hz": d.response_rate_hz,
                 "segments": len(d.segments), "duration_s": d.duration_s,
                 "gaps": [{"stream": g.stream, "start_s": g.start_s, "end_s": g.end_s} for g in d.gaps]},
        "excitation": {"manoeuvres": exc.count, "active_s": exc.active_s,
                       "amplitude_deg": math.degrees(exc.amplitude_rad), "band_hz": list(exc.band_hz),
                       "noise_deg": math.degrees(exc.noise_rad), "description": exc.describe(),
                       "windows": [{"t0_s": w.t0_s, "duration_s": (w.stop - w.start) * d.dt_s,
                                    "amplitude_deg": math.degrees(w.amplitude_rad)} for w in exc.windows]},
        "selection": {"chosen": sel.chosen, "reported": chosen.kind, "forced": forced,
                      "reason": sel.reason,
                      "criterion": "lowest n_v*ln(RSS_v/n_v) + k*ln(n_v) on held-out manoeuvres "
                                   "(every third is held out; k = fitted parameters)",
                      "fit_windows": list(sel.fit_windows), "validation_windows": list(sel.validation_windows),
                      "candidates": cands},
        "model": _model_dict(chosen),
        "intervals": {k: _interval_dict(v) for k, v in boot.intervals.items()} if boot else None,
        "bootstrap": _boot_dict(boot) if boot else None,
        "frf": {"omega_rad_s": f.omega_rad_s.tolist(), "re": f.h.real.tolist(), "im": f.h.imag.tolist(),
                "coherence": f.coherence.tolist(), "band_rad_s": list(f.band_rad_s),
                "threshold": f.threshold, "averages": f.averages},
        "tau": taus,
    }


def _pid_from_vehicle(path: str | None) -> PidGains:
    from hexdob_gcs.config import load_vehicle_config

    v = load_vehicle_config(path)
    return PidGains(v.inertia_pitch_kg_m2, v.att_p_gain, v.att_i_gain, v.att_d_gain)


def identify_logs(paths: Sequence[str], *, axis: str = "both", model: str = "auto",
                  margin: float = DEFAULT_MARGIN, loop_rate_hz: float = 100.0,
                  system_id: int | None = None, seed: int = 0, n_draws: int = 200,
                  level: float = 0.95, vehicle_config: str | None = None,
                  q_a0: float = 1.0, q_a1: float = 2.0,
                  delay_variation: float = DEFAULT_DELAY_VARIATION) -> dict[str, Any]:
    """Read the logs and identify each axis; the ``--json`` object.

    Raises :class:`LogError` for an unreadable log, :class:`IdentifyError` when no axis
    could be identified (the message gives each axis's reason).
    """
    t0 = time.perf_counter()
    logs: list[AttitudeLog] = [read_log(p, system_id) for p in paths]
    pid = None
    if vehicle_config is not None or model == "pid":
        pid = _pid_from_vehicle(vehicle_config)
    kinds = ["lag", "second-order"] + (["pid"] if pid is not None else [])
    rng = np.random.default_rng(seed)
    axes = AXES if axis == "both" else (axis,)
    dt_ctrl = 1.0 / loop_rate_hz
    out_axes: dict[str, Any] = {}
    results: dict[str, AxisResult] = {}
    for ax in axes:
        try:
            r = identify_axis(ax, [lg.axis(ax) for lg in logs], rng, kinds=kinds,
                              force=None if model == "auto" else model, pid=pid, n_draws=n_draws,
                              level=level)
        except IdentifyError as exc:
            out_axes[ax] = {"status": "refused", "problem": exc.problem, "reason": str(exc)}
            continue
        try:
            out_axes[ax] = _axis_dict(r, margin=margin, a0=q_a0, a1=q_a1, dt_ctrl_s=dt_ctrl,
                                      forced=None if model == "auto" else model)
        except ValueError as exc:  # no tau keeps the margin over this fit (stability.tau_for_margin)
            out_axes[ax] = {"status": "refused", "problem": "margin",
                            "reason": f"no Q-filter tau keeps ||dQ||inf <= {margin:g} over the {ax} fit and its "
                                      f"confidence region ({exc}): fly a longer or larger excitation, or "
                                      f"lower --margin"}
            continue
        results[ax] = r
    res: dict[str, Any] = {
        "schema": SCHEMA,
        "logs": [{"path": lg.path, "format": lg.fmt, "command_source": lg.command_source,
                  "response_source": lg.response_source, "vehicle_system": lg.vehicle_system,
                  "send_to_setpoint_s": lg.send_to_setpoint_s, "notes": list(lg.notes)} for lg in logs],
        "seed": seed, "draws": n_draws, "level": level, "margin": margin, "loop_rate_hz": loop_rate_hz,
        "q_a0": q_a0, "q_a1": q_a1,
        "axes": out_axes,
    }
    if not results:
        why = "; ".join(f"{ax}: {v['reason']}" for ax, v in out_axes.items())
        first = next(iter(out_axes.values()))
        raise IdentifyError(first.get("problem", "fit"), why)
    res["recommendation"] = recommend(res, loop_rate_hz=loop_rate_hz, margin=margin, a0=q_a0, a1=q_a1,
                                      delay_variation=delay_variation)
    res["run_time_s"] = time.perf_counter() - t0
    return res


# ---------------------------------------------------------------------------------------
# One model for the controller (both axes), and the snippet
# ---------------------------------------------------------------------------------------


def _region(ax: dict[str, Any]) -> tuple[Model, list[Model]]:
    point = model_from_dict(ax["model"])
    draws = []
    if ax.get("bootstrap"):
        for d in ax["bootstrap"]["draws_models"]:
            draws.append(Model(point.kind, {k: float(v) for k, v in d["params"].items()},
                               float(d["delay_s"]), float(d["gain"]), point.pid))
    return point, draws


def _frf(ax: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, tuple[float, float], np.ndarray | None]:
    f = ax["frf"]
    w = np.asarray(f["omega_rad_s"], float)
    h = np.asarray(f["re"], float) + 1j * np.asarray(f["im"], float)
    lo, hi = f["band_rad_s"]
    coh = np.asarray(f["coherence"], float) if f.get("coherence") is not None else None
    return (w, h, (float("nan") if lo is None else float(lo), float("nan") if hi is None else float(hi)),
            coh)


def recommend(res: dict[str, Any], *, loop_rate_hz: float, margin: float, a0: float = 1.0,
              a1: float = 2.0, delay_variation: float = DEFAULT_DELAY_VARIATION) -> dict[str, Any]:
    """One nominal model, delay and τ for the controller (it uses one Λn on both axes).

    Each fitted axis's point model is tried as the nominal against every fitted axis's
    confidence region and FRF (delayed form: the DOB models the nominal's delay); the
    nominal with the smallest worst-case τ wins. ``delay_s`` (the delay the DOB does not
    model, for the config's own pure-delay check) is the largest distance from the
    modelled delay to any axis's delay interval plus one control period; ``q_tau_s`` is the
    worst-case recommendation, raised if needed so that the config's pure-delay analysis
    at ``delay_s`` also meets the margin.

    ``delay_variation`` (a fraction, default :data:`DEFAULT_DELAY_VARIATION`) adds that
    share of the nominal's delay to ``delay_s``: the delay of a real vehicle's chain (its
    link, the machine's load, the flight condition) varies in flight by more than one
    flight's bootstrap can show, and the fit's own interval then gives a τ at the edge of
    stability. 0 for a chain that cannot vary (the bundled SITL in lockstep, where each
    target carries the vehicle time of the state it answers).
    """
    if not (math.isfinite(delay_variation) and 0.0 <= delay_variation <= 10.0):
        raise ValueError(f"delay_variation must be a fraction in [0, 10], got {delay_variation!r}")
    dt = 1.0 / loop_rate_hz
    fitted = {k: v for k, v in res["axes"].items() if v.get("status") == "ok"}
    best: dict[str, Any] | None = None
    for src, ax in fitted.items():
        nom_point, _ = _region(ax)
        nominal = nominal_of(nom_point)
        per_axis = {}
        worst_tau = 0.0
        worst_thesis = 0.0
        delay_unc = 0.0
        for other, ax2 in fitted.items():
            point2, draws2 = _region(ax2)
            # the other axis's data against this nominal (delay and gain carried in Δ)
            w, h, band, coh = _frf(ax2)
            rel = axis_taus(nom_point, [point2, *draws2], w, h, band, margin=margin, a0=a0, a1=a1,
                            dt_s=dt, nominal=nominal, coherence=coh)
            per_axis[other] = {f: rel[f]["tau_recommended_s"] for f in ("thesis", "delayed")}
            worst_tau = max(worst_tau, rel["delayed"]["tau_recommended_s"])
            worst_thesis = max(worst_thesis, rel["thesis"]["tau_recommended_s"])
            iv = (ax2.get("intervals") or {}).get("delay_s")
            if iv:
                lo, hi = iv["low"], iv["high"]
            elif draws2:
                dd = np.asarray([d.delay_s for d in draws2])
                lev = float(res.get("level", 0.95))
                lo, hi = (float(np.percentile(dd, 50 * (1 - lev))), float(np.percentile(dd, 50 * (1 + lev))))
            else:
                lo, hi = point2.delay_s, point2.delay_s
            delay_unc = max(delay_unc, abs(hi - nom_point.delay_s), abs(nom_point.delay_s - lo))
        cand = {"axis": src, "nominal": _model_dict(nom_point), "tau_delayed_s": worst_tau,
                "tau_thesis_s": worst_thesis, "per_axis": per_axis, "delay_uncertainty_s": delay_unc}
        if best is None or worst_tau < best["tau_delayed_s"]:
            best = cand
    assert best is not None
    nom = model_from_dict(best["nominal"])
    allowance = delay_variation * max(nom.delay_s, 0.0)
    delay_s = round(best["delay_uncertainty_s"] + dt + allowance, 4)
    q_tau = max(best["tau_delayed_s"], tau_recommended_delay(delay_s, a0, a1, margin), 2.0 * dt)
    q_tau = math.ceil(q_tau * 1000 - 1e-9) / 1000
    ctrl: dict[str, Any] = {"nominal_model": nom.kind}
    notes = []
    if nom.kind == "lag":
        ctrl["lag_time_constant_s"] = round(nom.params["T_s"], 5)
    elif nom.kind == "second-order":
        ctrl["second_order_omega_rad_s"] = round(min(nom.params["omega_rad_s"], 0.99 * math.pi * loop_rate_hz), 4)
        ctrl["second_order_zeta"] = round(min(max(nom.params["zeta"], 0.05), 5.0), 4)
    elif nom.kind == "pid":
        scale = nom.params.get("gain_scale", 1.0)
        if abs(scale - 1.0) > 0.05:
            notes.append(f"the fit scales the vehicle config's attitude gains by {scale:.3f}: set "
                         "att_p_gain, att_i_gain, att_d_gain to match, or use the lag model")
    ctrl["model_delay_s"] = round(nom.delay_s, 4)
    ctrl["delay_s"] = delay_s
    ctrl["q_tau_s"] = q_tau
    thesis_delay = round(nom.delay_s + best["delay_uncertainty_s"] + dt + allowance, 4)
    return {"axis": best["axis"], "nominal": best["nominal"], "controller": ctrl,
            "tau_delayed_s": best["tau_delayed_s"], "tau_thesis_s": best["tau_thesis_s"],
            "thesis_form": {"model_delay_s": 0.0, "delay_s": thesis_delay,
                            "q_tau_s": max(math.ceil(best["tau_thesis_s"] * 1000 - 1e-9) / 1000,
                                           tau_recommended_delay(thesis_delay, a0, a1, margin))},
            "per_axis": best["per_axis"], "delay_uncertainty_s": best["delay_uncertainty_s"],
            "delay_variation": delay_variation, "delay_allowance_s": allowance,
            "config_tau_min_s": tau_min_delay(delay_s, a0, a1), "notes": notes}


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(float(v)) if math.isfinite(v) else "nan"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def snippet_text(res: dict[str, Any]) -> str:
    """The ``--write`` TOML: ``[controller]`` keys with comments, then ``[identify]`` data."""
    rec = res["recommendation"]
    ctrl = rec["controller"]
    lines = [
        "# Inner-loop model identified by `hexdob-gcs identify` from:",
        *[f"#   {lg['path']} ({lg['format']}; command: {lg['command_source']})" for lg in res["logs"]],
        f"# seed {res['seed']}, {res['draws']} bootstrap draws, {100 * res['level']:g} % intervals, "
        f"margin {res['margin']:g}, loop rate {res['loop_rate_hz']:g} Hz.",
    ]
    for ax, a in res["axes"].items():
        if a["status"] != "ok":
            lines.append(f"# {ax}: refused: {a['reason']}")
            continue
        m = a["model"]
        iv = a.get("intervals") or {}

        def fmt(name: str, scale: float = 1.0, unit: str = "", iv: dict[str, Any] = iv,
                m: dict[str, Any] = m) -> str:
            v = m["params"].get(name, m.get(name))
            txt = f"{name} = {v * scale:.4g}{unit}"
            if name in iv:
                txt += f" [{iv[name]['low'] * scale:.4g}, {iv[name]['high'] * scale:.4g}]"
            return txt

        parts = [fmt("delay_s"), fmt("gain")] + [fmt(k) for k in m["params"]]
        val = a["selection"]["candidates"][m["kind"]]["validation"]
        lines.append(f"# {ax}: {m['kind']}: " + ", ".join(parts)
                     + f"; held-out NRMSE {val['nrmse']:.3f} (VAF {val['vaf_pct']:.1f} %)")
        lines.append(f"#   chosen because: {a['selection']['reason']}")
    lines += [
        f"# Nominal model from the {rec['axis']} axis; tau keeps ||Delta*Q||inf <= {res['margin']:g} "
        "over every axis's confidence region and measured FRF.",
        f"# delay_s = the delay the DOB does not model: interval half-width + one control period + "
        f"{rec.get('delay_variation', 0.0):g} x the fitted delay (its variation in flight, --delay-variation).",
        f"# Thesis form instead (DOB models no delay): model_delay_s = 0.0, delay_s = "
        f"{rec['thesis_form']['delay_s']}, q_tau_s = {rec['thesis_form']['q_tau_s']}.",
        *[f"# note: {n}" for n in rec["notes"]],
        "",
        "[controller]",
    ]
    lines += [f"{k} = {_toml_value(v)}" for k, v in ctrl.items()]
    # the margin q_tau_s was chosen for: later recommendations from this config keep it
    lines.append(f"hinf_margin = {_toml_value(float(res['margin']))}")
    lines += ["", "# The fit and its confidence region, for `hexdob-gcs analyze --model` (the controller "
              "ignores this table).", "[identify]", f"schema = {_toml_value(SCHEMA)}",
              f"margin = {_toml_value(float(res['margin']))}",
              f"loop_rate_hz = {_toml_value(float(res['loop_rate_hz']))}",
              f"nominal_axis = {_toml_value(rec['axis'])}"]
    for ax, a in res["axes"].items():
        if a["status"] != "ok":
            continue
        m = a["model"]
        lines += ["", f"[identify.{ax}]", f"kind = {_toml_value(m['kind'])}",
                  f"delay_s = {_toml_value(float(m['delay_s']))}", f"gain = {_toml_value(float(m['gain']))}"]
        lines += [f"{k} = {_toml_value(float(v))}" for k, v in m["params"].items()]
        if m.get("pid"):
            lines += [f"pid_{k} = {_toml_value(float(v))}" for k, v in m["pid"].items()]
        b = a.get("bootstrap")
        if b:
            dm = b["draws_models"]
            lines.append(f"draws_delay_s = {_toml_value([float(d['delay_s']) for d in dm])}")
            lines.append(f"draws_gain = {_toml_value([float(d['gain']) for d in dm])}")
            for k in m["params"]:
                lines.append(f"draws_{k} = {_toml_value([float(d['params'][k]) for d in dm])}")
        w, h, band, coh = _frf(a)
        if all(map(math.isfinite, band)):
            sel = (w >= band[0]) & (w <= band[1])
            lines.append(f"frf_omega_rad_s = {_toml_value(w[sel].tolist())}")
            lines.append(f"frf_re = {_toml_value(h[sel].real.tolist())}")
            lines.append(f"frf_im = {_toml_value(h[sel].imag.tolist())}")
            if coh is not None:
                lines.append(f"frf_coherence = {_toml_value(coh[sel].tolist())}")
            lines.append(f"frf_band_rad_s = {_toml_value(list(band))}")
    return "\n".join(lines) + "\n"


def result_from_snippet(path: str) -> dict[str, Any]:
    """Rebuild the parts of the identify JSON that ``analyze`` needs from a ``--write`` snippet."""
    import tomllib

    try:
        raw = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise LogError(path, f"cannot read the model snippet: {exc}") from None
    ident = raw.get("identify")
    if not isinstance(ident, dict) or ident.get("schema") != SCHEMA:
        raise LogError(path, "not an identify snippet (no [identify] table with schema "
                       f"{SCHEMA!r}); pass the file written by `hexdob-gcs identify --write`")
    axes: dict[str, Any] = {}
    for ax in AXES:
        t = ident.get(ax)
        if not isinstance(t, dict):
            continue
        kind = t["kind"]
        reserved = {"kind", "delay_s", "gain"}
        params = {k: float(v) for k, v in t.items() if k not in reserved and not k.startswith(("draws_", "frf_", "pid_"))}
        pid = {k[4:]: float(v) for k, v in t.items() if k.startswith("pid_")} or None
        model = {"kind": kind, "delay_s": float(t["delay_s"]), "gain": float(t["gain"]), "params": params}
        if pid:
            model["pid"] = pid
        draws = []
        if "draws_delay_s" in t:
            for i in range(len(t["draws_delay_s"])):
                draws.append({"delay_s": t["draws_delay_s"][i], "gain": t["draws_gain"][i],
                              "params": {k: t[f"draws_{k}"][i] for k in params}})
        frf = {"omega_rad_s": t.get("frf_omega_rad_s", []), "re": t.get("frf_re", []),
               "im": t.get("frf_im", []), "band_rad_s": t.get("frf_band_rad_s", [None, None]),
               "coherence": t.get("frf_coherence")}
        axes[ax] = {"status": "ok", "model": model, "bootstrap": {"draws_models": draws} if draws else None,
                    "frf": frf, "intervals": None}
    if not axes:
        raise LogError(path, "the [identify] table holds no fitted axis")
    return {"schema": SCHEMA, "axes": axes, "margin": float(ident.get("margin", DEFAULT_MARGIN)),
            "loop_rate_hz": float(ident.get("loop_rate_hz", 100.0)), "logs": [{"path": path}],
            "controller": raw.get("controller", {})}


# ---------------------------------------------------------------------------------------
# Text report
# ---------------------------------------------------------------------------------------


def _iv_text(a: dict[str, Any], name: str, scale: float = 1.0, unit: str = "", digits: int = 4) -> str:
    m = a["model"]
    v = m["params"].get(name, m.get(name))
    s = f"{v * scale:.{digits}g}{unit}"
    iv = (a.get("intervals") or {}).get(name)
    if iv:
        s += f"  [{iv['low'] * scale:.{digits}g}, {iv['high'] * scale:.{digits}g}]"
    return s


def format_report(res: dict[str, Any]) -> str:
    """Human-readable text of :func:`identify_logs`'s result."""
    lines = []
    for lg in res["logs"]:
        lines.append(f"{lg['path']} ({lg['format']})")
        lines.append(f"  command:  {lg['command_source']}")
        lines.append(f"  response: {lg['response_source']}")
        if lg.get("send_to_setpoint_s") is not None:
            lines.append(f"  app send -> vehicle setpoint stamp: {lg['send_to_setpoint_s'] * 1e3:.1f} ms")
        lines += [f"  note: {n}" for n in lg.get("notes", [])]
    lvl = 100 * res["level"]
    for ax, a in res["axes"].items():
        lines.append("")
        if a["status"] != "ok":
            lines.append(f"{ax}: REFUSED ({a['problem']}): {a['reason']}")
            continue
        m = a["model"]
        lines.append(f"{ax}: {m['kind']} model ({lvl:g} % bootstrap intervals, "
                     f"{a['bootstrap']['draws'] if a['bootstrap'] else 0} draws)")
        lines.append(f"  delay Td        {_iv_text(a, 'delay_s', 1e3, ' ms')}")
        if m["kind"] == "lag":
            lines.append(f"  time constant T {_iv_text(a, 'T_s', 1e3, ' ms')}")
        elif m["kind"] == "second-order":
            lines.append(f"  omega_n         {_iv_text(a, 'omega_rad_s', 1.0, ' rad/s')}")
            lines.append(f"  zeta            {_iv_text(a, 'zeta')}")
        else:
            lines.append(f"  gain scale c    {_iv_text(a, 'gain_scale')}" if "gain_scale" in m["params"]
                         else "  eq. 2.18 gains as configured")
        lines.append(f"  DC gain K       {_iv_text(a, 'gain')}")
        sel = a["selection"]
        lines.append("  held-out fit:   " + "; ".join(
            f"{k} NRMSE {c['validation']['nrmse']:.3f} VAF {c['validation']['vaf_pct']:.1f} % "
            f"score {c['score']:.0f}" for k, c in sel["candidates"].items()))
        lines.append(f"  chosen: {sel['chosen']}" + (f" (reported: {sel['reported']}, forced by --model)"
                                                      if sel["forced"] else "")
                     + f": lowest held-out score n_v ln(RSS_v/n_v) + k ln(n_v) over manoeuvres "
                     f"{sel['validation_windows']}")
        lines.append(f"  excitation: {a['excitation']['description']}")
        lines.append(f"  data: {a['data']['duration_s']:.1f} s in {a['data']['segments']} segment(s) at "
                     f"{1 / a['data']['dt_s']:.0f} Hz" + (f", {len(a['data']['gaps'])} gap(s) cut"
                                                          if a["data"]["gaps"] else ""))
        f = a["frf"]
        w = np.asarray(f["omega_rad_s"])
        h = np.asarray(f["re"]) + 1j * np.asarray(f["im"])
        coh = np.asarray(f["coherence"])
        pm = model_from_dict(m)
        band = f["band_rad_s"]
        band_txt = (f"{band[0] / (2 * math.pi):.2f}-{band[1] / (2 * math.pi):.2f} Hz"
                    if band[0] is not None and math.isfinite(band[0]) else "none")
        lines.append(f"  frequency response (Welch, {f['averages']} averages; coherent band "
                     f"gamma^2 >= {f['threshold']:g}: {band_txt}):")
        lines.append("      f Hz    |H| dB   phase deg  gamma^2   model |P| dB  phase deg")
        for fz in FRF_TABLE_HZ:
            k = int(np.argmin(np.abs(w - 2 * math.pi * fz)))
            p = pm.freqresp([w[k]])[0]
            lines.append(f"    {w[k] / (2 * math.pi):6.2f}  {20 * math.log10(max(abs(h[k]), 1e-12)):8.2f}  "
                         f"{math.degrees(np.angle(h[k])):9.1f}  {coh[k]:7.2f}   {20 * math.log10(abs(p)):9.2f}"
                         f"  {math.degrees(np.angle(p)):9.1f}")
        for form, label in (("thesis", "thesis form (DOB models no delay)"),
                            ("delayed", f"delayed form (DOB models Td = {m['delay_s'] * 1e3:.1f} ms)")):
            t = a["tau"][form]
            extra = (f", FRF {t['frf']['tau_recommended_s']:.3f} s (where gamma^2 >= "
                     f"{FRF_BOUND_COHERENCE:g}: {t['frf_trusted']['tau_recommended_s']:.3f} s)"
                     if "frf_trusted" in t else (f", FRF {t['frf']['tau_recommended_s']:.3f} s"
                                                 if "frf" in t else ""))
            lines.append(f"  tau for margin {res['margin']:g}, {label}: {t['tau_recommended_s']:.3f} s "
                         f"(point {t['point']['tau_recommended_s']:.3f} s, region "
                         f"{t['region']['tau_recommended_s']:.3f} s{extra}; bound by {t['bound_by']}; "
                         f"tau_min {t['tau_min_s']:.4f} s)")
    rec = res.get("recommendation")
    if rec:
        c = rec["controller"]
        lines += ["", f"controller (one model for both axes, nominal from {rec['axis']}): "
                  + ", ".join(f"{k} = {v}" for k, v in c.items())]
        lines += [f"  note: {n}" for n in rec["notes"]]
    if "run_time_s" in res:
        lines.append(f"(identified in {res['run_time_s']:.1f} s)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``hexdob-gcs identify``."""
    def fail(msg: str) -> int:
        print(f"hexdob-gcs identify: {msg}", file=sys.stderr)
        return 2

    if not (0.0 < args.margin < 1.0):
        return fail(f"--margin must be in (0, 1), got {args.margin!r}")
    if not (math.isfinite(args.loop_rate) and args.loop_rate > 0):
        return fail(f"--loop-rate must be a positive number of Hz, got {args.loop_rate!r}")
    if not (math.isfinite(args.delay_variation) and 0.0 <= args.delay_variation <= 10.0):
        return fail(f"--delay-variation must be a fraction in [0, 10] (1: the delay may double), "
                    f"got {args.delay_variation!r}")
    if args.draws < 20:
        return fail(f"--draws must be at least 20 for percentile intervals, got {args.draws}")
    if not (0.5 <= args.level < 1.0):
        return fail(f"--level must be in [0.5, 1), got {args.level!r}")
    try:
        res = identify_logs(args.logs, axis=args.axis, model=args.model, margin=args.margin,
                            loop_rate_hz=args.loop_rate, system_id=args.system_id, seed=args.seed,
                            n_draws=args.draws, level=args.level, vehicle_config=args.vehicle_config,
                            delay_variation=args.delay_variation)
    except LogError as exc:
        return fail(str(exc))
    except IdentifyError as exc:
        where = ", ".join(args.logs)
        return fail(f"{where}: {exc}")
    if args.write:
        try:
            Path(args.write).write_text(snippet_text(res), encoding="utf-8")
        except OSError as exc:
            return fail(f"--write {args.write}: {exc}")
    if args.json:
        print(json.dumps(json_clean(res), allow_nan=False))
    else:
        print(format_report(res))
        if args.write:
            print(f"wrote {args.write}")
    return 0
