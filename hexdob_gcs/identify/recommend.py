"""The τ an identified inner loop allows, and one model, delay and τ for the controller.

:func:`axis_taus` gives, for one fitted axis and both forms of the DOB (thesis form: the
DOB models no delay; delayed form: it models the fitted delay), the τ for the margin from
the point estimate, from the worst case over the bootstrap draws (the confidence region)
and from the measured frequency response on its coherent band. :func:`recommend` picks one
nominal model for both axes (the controller has one Λn) and the ``[controller]`` keys
(``model_delay_s``, ``delay_s``, ``q_tau_s``) that ``identify --write`` writes and in-flight
identification applies. :func:`analyze_identified` is ``analyze --model``'s view of the same:
the per-axis τ and the worst-case ``‖Δ·Q‖∞`` at given τ.

Everything here reads the identify result as plain data (:mod:`.result`); the arithmetic
is :mod:`hexdob_gcs.control.robust`'s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from hexdob_gcs.control import nominal as nm
from hexdob_gcs.control.identify import Model
from hexdob_gcs.control.robust import (
    DOB_FORMS,
    MeasuredFrf,
    analysis_grid,
    nominal_of,
    pick_tau,
    region_envelope,
    robust_taus,
)
from hexdob_gcs.control.stability import (
    DEFAULT_DELAY_VARIATION,
    hinf_freq_data,
    outer_loop_tf,
    tau_min_delay,
    tau_min_full_loop,
    tau_recommended_delay,
)
from hexdob_gcs.identify.result import (
    finite_band,
    fitted_axes,
    frf_of,
    model_dict,
    model_from_dict,
    region_of,
)


def axis_taus(point: Model, draws: Sequence[Model], frf_w: np.ndarray | None, frf_h: np.ndarray | None,
              band: tuple[float, float] | None, *, margin: float, a0: float, a1: float, dt_s: float,
              nominal: Model | None = None, coherence: np.ndarray | None = None) -> dict[str, Any]:
    """τ_min and the recommended τ for both DOB forms: point, region, FRF and the pick.

    Parameters
    ----------
    point, draws
        The fitted model and its bootstrap draws (the confidence region).
    frf_w, frf_h, band, coherence
        The measured frequency response (rad/s, complex), its coherent band (rad/s) and
        γ²; ``None`` (or a non-finite band) for none.
    margin, a0, a1
        The small-gain margin and the Q-filter's coefficients.
    dt_s
        Control period (s): the analysis grid reaches past its Nyquist frequency and τ is
        at least two periods.
    nominal
        The DOB's nominal (default: the point estimate's shape, unit gain, no delay).

    Returns
    -------
    dict
        ``{form: {"point", "region"[, "frf", "frf_trusted"], "tau_min_s",
        "tau_recommended_s", "bound_by"}}`` for ``form`` in ``("thesis", "delayed")``
        (:func:`~hexdob_gcs.control.robust.robust_taus` and
        :func:`~hexdob_gcs.control.robust.pick_tau` as plain data): the recommendation is
        the larger of the region's and the measured FRF's where ``γ² ≥ 0.9``; the FRF
        over the whole coherent band (``γ² ≥ 0.6``) is reported too.
    """
    frf = None
    if frf_w is not None and frf_h is not None and band is not None and finite_band(band):
        frf = MeasuredFrf(frf_w, frf_h, band, coherence)
    taus = robust_taus(point, draws, margin=margin, a0=a0, a1=a1, dt_s=dt_s, min_tau_s=2.0 * dt_s,
                       frf=frf, nominal=nominal)
    out: dict[str, Any] = {}
    for form, t in taus.items():
        res: dict[str, Any] = {k: v.as_dict() for k, v in t.items()}
        pick, why, tau_min = pick_tau(t)
        res["tau_min_s"] = tau_min
        res["tau_recommended_s"] = pick.tau_recommended_s
        res["bound_by"] = why
        out[form] = res
    return out


# ---------------------------------------------------------------------------------------
# One model for the controller (both axes)
# ---------------------------------------------------------------------------------------


def _delay_interval(ax: dict[str, Any], point: Model, draws: Sequence[Model], level: float
                    ) -> tuple[float, float]:
    """The axis's delay interval (s): its bootstrap interval, else the draws' percentiles at
    ``level``, else the point estimate."""
    iv = (ax.get("intervals") or {}).get("delay_s")
    if iv:
        return iv["low"], iv["high"]
    if draws:
        dd = np.asarray([d.delay_s for d in draws])
        return (float(np.percentile(dd, 50 * (1 - level))), float(np.percentile(dd, 50 * (1 + level))))
    return point.delay_s, point.delay_s


def _nominal_candidate(src: str, fitted: dict[str, dict[str, Any]], *, margin: float, a0: float,
                       a1: float, dt: float, level: float) -> dict[str, Any]:
    """Axis ``src``'s point model as the nominal against every fitted axis's region and FRF:
    the worst τ over the axes (both forms) and the largest distance from its delay to an
    axis's delay interval (s)."""
    nom_point, _ = region_of(fitted[src])
    nominal = nominal_of(nom_point)
    per_axis = {}
    worst_tau = 0.0
    worst_thesis = 0.0
    delay_unc = 0.0
    for other, ax2 in fitted.items():
        point2, draws2 = region_of(ax2)
        # the other axis's data against this nominal (delay and gain carried in Δ)
        w, h, band, coh = frf_of(ax2)
        rel = axis_taus(nom_point, [point2, *draws2], w, h, band, margin=margin, a0=a0, a1=a1,
                        dt_s=dt, nominal=nominal, coherence=coh)
        per_axis[other] = {f: rel[f]["tau_recommended_s"] for f in DOB_FORMS}
        worst_tau = max(worst_tau, rel["delayed"]["tau_recommended_s"])
        worst_thesis = max(worst_thesis, rel["thesis"]["tau_recommended_s"])
        lo, hi = _delay_interval(ax2, point2, draws2, level)
        delay_unc = max(delay_unc, abs(hi - nom_point.delay_s), abs(nom_point.delay_s - lo))
    return {"axis": src, "nominal": model_dict(nom_point), "tau_delayed_s": worst_tau,
            "tau_thesis_s": worst_thesis, "per_axis": per_axis, "delay_uncertainty_s": delay_unc}


def _ceil_ms(t_s: float) -> float:
    """``t_s`` rounded up to a whole millisecond (s)."""
    return math.ceil(t_s * 1000 - 1e-9) / 1000


def _model_keys(nom: Model, loop_rate_hz: float) -> tuple[dict[str, Any], list[str]]:
    """The ``[controller]`` keys of the nominal's shape, and a note for an eq. 2.18 fit."""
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
    return ctrl, notes


def _full_loop_bound(ctrl: dict[str, Any], outer: Sequence[float], a0: float, a1: float) -> float:
    """τ_min with the position loop ``outer`` closed, for the ``[controller]`` keys ``ctrl``
    (their nominal as rounded, the delay left unmodelled, the delay modelled)."""
    if ctrl["nominal_model"] == "lag":
        nom = nm.first_order_lag(float(ctrl["lag_time_constant_s"]))
    elif ctrl["nominal_model"] == "second-order":
        nom = nm.second_order(float(ctrl["second_order_omega_rad_s"]), float(ctrl["second_order_zeta"]))
    else:
        return math.nan  # eq. 2.18: its gains are the vehicle config's; the controller checks it
    try:
        return float(tau_min_full_loop(float(ctrl["delay_s"]), nom.tf, outer_loop_tf(*outer), a0, a1,
                                       model_delay_s=float(ctrl["model_delay_s"])))
    except ValueError:  # no tau up to the search's end keeps the full loop stable
        return math.inf


def recommend(res: dict[str, Any], *, loop_rate_hz: float, margin: float, a0: float = 1.0,
              a1: float = 2.0, delay_variation: float = DEFAULT_DELAY_VARIATION,
              outer: Sequence[float] | None = None) -> dict[str, Any]:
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

    ``outer``: the position loop's gains ``(xy_p, xy_vel_p, xy_vel_i, xy_vel_d,
    vel_deriv_lpf_hz)``; ``q_tau_s`` is then raised, if needed, to the full-loop bound
    with that loop closed (the small-gain test on Q alone ignores it). The controller
    checks the same bound when it takes the model, so this is the τ it will fly.

    Returns the ``recommendation`` entry of the identify result: ``controller`` (the keys
    for ``--controller-config``), the nominal and the axis it came from, the τ of both
    forms, the thesis form's keys, per-axis τ and notes.
    """
    if not (math.isfinite(delay_variation) and 0.0 <= delay_variation <= 10.0):
        raise ValueError(f"delay_variation must be a fraction in [0, 10], got {delay_variation!r}")
    dt = 1.0 / loop_rate_hz
    fitted = fitted_axes(res)
    level = float(res.get("level", 0.95))
    best: dict[str, Any] | None = None
    for src in fitted:
        cand = _nominal_candidate(src, fitted, margin=margin, a0=a0, a1=a1, dt=dt, level=level)
        if best is None or cand["tau_delayed_s"] < best["tau_delayed_s"]:
            best = cand
    assert best is not None
    nom = model_from_dict(best["nominal"])
    allowance = delay_variation * max(nom.delay_s, 0.0)
    delay_s = round(best["delay_uncertainty_s"] + dt + allowance, 4)
    q_tau = _ceil_ms(max(best["tau_delayed_s"], tau_recommended_delay(delay_s, a0, a1, margin), 2.0 * dt))
    ctrl, notes = _model_keys(nom, loop_rate_hz)
    ctrl["model_delay_s"] = round(nom.delay_s, 4)
    ctrl["delay_s"] = delay_s
    ctrl["q_tau_s"] = q_tau
    full_loop = math.nan
    no_tau = ""
    if outer is not None:
        full_loop = _full_loop_bound(ctrl, outer, a0, a1)
        if full_loop == math.inf:
            no_tau = ("no tau keeps ||dT||inf < 1 with the position loop closed (the full-loop test) for "
                      "this model")
        elif math.isfinite(full_loop) and q_tau < full_loop:
            ctrl["q_tau_s"] = _ceil_ms(full_loop)
            notes.append(f"q_tau_s raised from {q_tau:.3f} s to the full-loop bound {ctrl['q_tau_s']:.3f} s "
                         "(outer position loop closed)")
    thesis_delay = round(nom.delay_s + best["delay_uncertainty_s"] + dt + allowance, 4)
    return {"axis": best["axis"], "nominal": best["nominal"], "controller": ctrl,
            "tau_delayed_s": best["tau_delayed_s"], "tau_thesis_s": best["tau_thesis_s"],
            "thesis_form": {"model_delay_s": 0.0, "delay_s": thesis_delay,
                            "q_tau_s": max(_ceil_ms(best["tau_thesis_s"]),
                                           tau_recommended_delay(thesis_delay, a0, a1, margin))},
            "per_axis": best["per_axis"], "delay_uncertainty_s": best["delay_uncertainty_s"],
            "delay_variation": delay_variation, "delay_allowance_s": allowance,
            "config_tau_min_s": tau_min_delay(delay_s, a0, a1), "full_loop_tau_min_s": full_loop,
            "outer": list(outer) if outer is not None else None, "no_tau": no_tau, "notes": notes}


# ---------------------------------------------------------------------------------------
# analyze --model
# ---------------------------------------------------------------------------------------


def _region_norms(point: Model, draws: Sequence[Model], taus_s: Sequence[float], w: np.ndarray,
                  q_a0: float, q_a1: float) -> dict[str, list[dict[str, float]]]:
    """Worst-case ``‖Δ·Q‖∞`` over the point and the draws at each τ, for both DOB forms."""
    nom = nominal_of(point)
    table = {}
    for form in DOB_FORMS:
        md = 0.0 if form == "thesis" else point.delay_s
        env = region_envelope(w, point, draws, nom, md)
        table[form] = [{"tau_s": tau, "norm_region": hinf_freq_data(w, env, tau, q_a0, q_a1)}
                       for tau in taus_s]
    return table


def recommend_settings(ident: dict[str, Any]) -> dict[str, Any]:
    """The settings an identify result's recommendation was made with (its own record;
    a result written before they were recorded: the defaults)."""
    return {"margin": ident.get("margin"), "q_a0": ident.get("q_a0", 1.0), "q_a1": ident.get("q_a1", 2.0),
            "delay_variation": ident.get("delay_variation", DEFAULT_DELAY_VARIATION),
            "loop_rate_hz": ident.get("loop_rate_hz", 100.0), "outer": ident.get("outer")}


def analyze_identified(ident: dict[str, Any], taus_s: Sequence[float], q_a0: float, q_a1: float,
                       margin: float, loop_rate_hz: float, *, delay_variation: float | None = None,
                       outer: Sequence[float] | None = None) -> dict[str, Any]:
    """τ_min and the recommended τ of an identified model, per axis and DOB form.

    The fit's uncertainty is carried through: the worst case over the bootstrap draws
    (the confidence region) and the measured FRF on its coherent band as frequency-data
    Δ; ``hinf`` tabulates the worst-case ``‖Δ·Q‖∞`` at each of ``taus_s`` (s). With a
    fitted axis, ``recommendation`` is :func:`recommend`'s with these settings
    (``delay_variation`` and ``outer`` default to the result's own record, so a snippet
    gives back the τ that ``identify`` wrote); ``differs`` names every setting that is
    not the one the model was identified with (then the τ may differ, and that is why).
    """
    dt = 1.0 / loop_rate_hz
    w = analysis_grid(dt)
    out: dict[str, Any] = {"source": [lg.get("path") for lg in ident.get("logs", [])], "axes": {},
                           "loop_rate_hz": loop_rate_hz}
    for ax, a in ident["axes"].items():
        if a.get("status") != "ok":
            out["axes"][ax] = {"status": "refused", "reason": a.get("reason")}
            continue
        point, draws = region_of(a)
        fw, fh, band, coh = frf_of(a)
        t = axis_taus(point, draws, fw, fh, band, margin=margin, a0=q_a0, a1=q_a1, dt_s=dt, coherence=coh)
        out["axes"][ax] = {"status": "ok", "model": a["model"], "draws": len(draws), "tau": t,
                           "hinf": _region_norms(point, draws, taus_s, w, q_a0, q_a1)}
    rec_set = recommend_settings(ident)
    dv = rec_set["delay_variation"] if delay_variation is None else delay_variation
    ol = rec_set["outer"] if outer is None else list(outer)
    asked = {"margin": margin, "q_a0": q_a0, "q_a1": q_a1, "delay_variation": dv, "loop_rate_hz": loop_rate_hz,
             "outer": ol}
    out["differs"] = {k: {"identified": rec_set[k], "asked": v} for k, v in asked.items()
                      if rec_set[k] is not None and v != rec_set[k]}
    if any(v["status"] == "ok" for v in out["axes"].values()):
        out["recommendation"] = recommend(ident, loop_rate_hz=loop_rate_hz, margin=margin, a0=q_a0, a1=q_a1,
                                          delay_variation=dv, outer=ol)
    return out
