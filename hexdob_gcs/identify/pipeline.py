"""From attitude logs to the identify result: fit each axis, recommend one model and τ.

:func:`identify_logs` is ``hexdob-gcs identify``: read the logs (:mod:`.logs`), identify
each axis (:func:`hexdob_gcs.control.identify.identify_axis`), turn each fit into its
JSON entry (:func:`axis_result_dict`, with the τ of :func:`.recommend.axis_taus`) and add
the recommendation for the controller (:func:`.recommend.recommend`). In-flight
identification builds the same result from a recording with :func:`axis_result_dict` and
:func:`finish_result`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hexdob_gcs.config import load_controller_config, load_vehicle_config
from hexdob_gcs.control.identify import AxisResult, IdentifyError, PidGains, identify_axis
from hexdob_gcs.control.stability import DEFAULT_DELAY_VARIATION, DEFAULT_MARGIN
from hexdob_gcs.identify.logs import AttitudeLog, read_log
from hexdob_gcs.identify.recommend import axis_taus, recommend
from hexdob_gcs.identify.result import AXES, SCHEMA, bootstrap_dict, interval_dict, model_dict
from hexdob_gcs.progress import Progress

#: Bootstrap draws of every identification (``identify``, ``analyze --log``, in flight):
#: the same data and seed give the same intervals and τ wherever they are asked.
DEFAULT_DRAWS = 200

#: The selection criterion, in words (reported with every selection).
CRITERION = ("lowest n_v*ln(RSS_v/n_v) + k*ln(n_v) on held-out manoeuvres "
             "(every third is held out; k = fitted parameters)")


def _data_dict(r: AxisResult) -> dict[str, Any]:
    d = r.data
    return {"dt_s": d.dt_s, "command_rate_hz": d.command_rate_hz, "response_rate_hz": d.response_rate_hz,
            "segments": len(d.segments), "duration_s": d.duration_s,
            "gaps": [{"stream": g.stream, "start_s": g.start_s, "end_s": g.end_s} for g in d.gaps]}


def _excitation_dict(r: AxisResult) -> dict[str, Any]:
    exc = r.excitation
    return {"manoeuvres": exc.count, "active_s": exc.active_s,
            "amplitude_deg": math.degrees(exc.amplitude_rad), "band_hz": list(exc.band_hz),
            "noise_deg": math.degrees(exc.noise_rad), "description": exc.describe(),
            "windows": [{"t0_s": w.t0_s, "duration_s": (w.stop - w.start) * r.data.dt_s,
                         "amplitude_deg": math.degrees(w.amplitude_rad)} for w in exc.windows]}


def _candidates_dict(r: AxisResult) -> dict[str, Any]:
    cands = {}
    for c in r.selection.candidates:
        b = r.bootstraps.get(c.kind)
        cands[c.kind] = {
            "model": model_dict(c.fit_all.model),
            "fit_all": {"nrmse": c.fit_all.nrmse, "vaf_pct": c.fit_all.vaf_pct, "n": c.fit_all.n,
                        "bic": c.fit_all.bic, "residual_std_deg": math.degrees(c.fit_all.residual_std_rad)},
            "fit_set": {"nrmse": c.fit.nrmse, "vaf_pct": c.fit.vaf_pct, "n": c.fit.n},
            "validation": {"nrmse": c.validation.nrmse, "vaf_pct": c.validation.vaf_pct, "n": c.validation.n},
            "score": c.score,
            "n_params": c.fit.model.n_params,
            "intervals": {k: interval_dict(v) for k, v in b.intervals.items()} if b else None,
        }
    return cands


def axis_result_dict(r: AxisResult, *, margin: float, a0: float, a1: float, dt_ctrl_s: float,
                     forced: str | None) -> dict[str, Any]:
    """One identified axis as its entry of the identify result (``status "ok"``).

    ``margin``, ``a0``, ``a1``: the small-gain margin and the Q-filter's coefficients the
    τ are for; ``dt_ctrl_s``: the control period (s); ``forced``: the kind ``--model``
    forced (None when chosen on the held-out manoeuvres). Raises ``ValueError`` when no τ
    keeps the margin over the fit (:func:`hexdob_gcs.control.stability.tau_min_freq_data`).
    """
    sel = r.selection
    chosen = r.chosen.model
    boot = r.bootstraps.get(chosen.kind)
    f = r.frf
    taus = axis_taus(chosen, boot.draws if boot else (), f.omega_rad_s, f.h, f.band_rad_s,
                     margin=margin, a0=a0, a1=a1, dt_s=dt_ctrl_s, coherence=f.coherence)
    return {
        "status": "ok",
        "data": _data_dict(r),
        "excitation": _excitation_dict(r),
        "selection": {"chosen": sel.chosen, "reported": chosen.kind, "forced": forced,
                      "reason": sel.reason, "criterion": CRITERION,
                      "fit_windows": list(sel.fit_windows), "validation_windows": list(sel.validation_windows),
                      "candidates": _candidates_dict(r)},
        "model": model_dict(chosen),
        "intervals": {k: interval_dict(v) for k, v in boot.intervals.items()} if boot else None,
        "bootstrap": bootstrap_dict(boot) if boot else None,
        "frf": {"omega_rad_s": f.omega_rad_s.tolist(), "re": f.h.real.tolist(), "im": f.h.imag.tolist(),
                "coherence": f.coherence.tolist(), "band_rad_s": list(f.band_rad_s),
                "threshold": f.threshold, "averages": f.averages},
        "tau": taus,
    }


def pid_from_vehicle(path: str | None) -> PidGains:
    """The eq. 2.18 gains and inertia of a vehicle config (default ``configs/vehicle.toml``)."""
    v = load_vehicle_config(path)
    return PidGains(v.inertia_pitch_kg_m2, v.att_p_gain, v.att_i_gain, v.att_d_gain)


def log_entry(lg: AttitudeLog) -> dict[str, Any]:
    """The ``logs`` entry of one read log: path, format, where command and response came from."""
    return {"path": lg.path, "format": lg.fmt, "command_source": lg.command_source,
            "response_source": lg.response_source, "vehicle_system": lg.vehicle_system,
            "send_to_setpoint_s": lg.send_to_setpoint_s, "notes": list(lg.notes)}


def finish_result(res: dict[str, Any], *, loop_rate_hz: float, margin: float, a0: float, a1: float,
                  delay_variation: float, started_s: float, outer: Sequence[float] | None = None
                  ) -> dict[str, Any]:
    """Add the recommendation and the run time (s since ``started_s``, ``perf_counter``).

    Raises :class:`~hexdob_gcs.control.identify.IdentifyError` when no axis of
    ``res["axes"]`` holds a model (the message gives each axis's reason, the problem code
    is the first axis's).
    """
    out_axes = res["axes"]
    if not any(v.get("status") == "ok" for v in out_axes.values()):
        why = "; ".join(f"{ax}: {v['reason']}" for ax, v in out_axes.items())
        first = next(iter(out_axes.values()))
        raise IdentifyError(first.get("problem", "fit"), why)
    res["recommendation"] = recommend(res, loop_rate_hz=loop_rate_hz, margin=margin, a0=a0, a1=a1,
                                      delay_variation=delay_variation, outer=outer)
    res["run_time_s"] = time.perf_counter() - started_s
    return res


def _identify_one(ax: str, logs: Sequence[AttitudeLog], rng: np.random.Generator, *, kinds: list[str],
                  force: str | None, pid: PidGains | None, n_draws: int, level: float, margin: float,
                  a0: float, a1: float, dt_ctrl_s: float, fits: dict[str, AxisResult] | None = None
                  ) -> dict[str, Any]:
    """One axis's entry: the fit's, or a refusal naming the problem (``fits`` given: the
    fit itself is kept there by axis, for the plots)."""
    known = [(t0, t1) for lg in logs for a, t0, t1 in lg.manoeuvres if a == ax]
    flown = any(lg.manoeuvres for lg in logs)
    try:
        r = identify_axis(ax, [lg.axis(ax) for lg in logs], rng, kinds=kinds, force=force, pid=pid,
                          n_draws=n_draws, level=level, known_s=known if flown else None)
    except IdentifyError as exc:
        return {"status": "refused", "problem": exc.problem, "reason": str(exc)}
    if fits is not None:
        fits[ax] = r
    try:
        return axis_result_dict(r, margin=margin, a0=a0, a1=a1, dt_ctrl_s=dt_ctrl_s, forced=force)
    except ValueError as exc:  # no tau keeps the margin over this fit (stability.tau_for_margin)
        return {"status": "refused", "problem": "margin",
                "reason": f"the model fitted, but no Q-filter tau keeps ||dQ||inf <= {margin:g} over the {ax} "
                          f"fit and its confidence region ({exc}): fly a longer or larger excitation (a "
                          f"tighter region), or allow a larger --margin (below 1)"}


def excitation_pieces(logs: Sequence[AttitudeLog]) -> tuple[list[AttitudeLog], list[str]]:
    """The data the fit uses: each log cut to the identify steps it marks (else whole).

    In flight the fit sees the identify step alone; a log of that flight marks the step
    (``EXCITE``), so ``identify`` on it fits the same data. Returns the pieces and a note
    per log that was cut.
    """
    out: list[AttitudeLog] = []
    notes: list[str] = []
    for lg in logs:
        if not lg.excite_spans:
            out.append(lg)
            continue
        for t0, t1 in lg.excite_spans:
            kc = (lg.t_cmd_s >= t0) & (lg.t_cmd_s <= t1)
            ka = (lg.t_att_s >= t0) & (lg.t_att_s <= t1)
            out.append(dataclasses.replace(
                lg, t_cmd_s=lg.t_cmd_s[kc], roll_cmd_rad=lg.roll_cmd_rad[kc], pitch_cmd_rad=lg.pitch_cmd_rad[kc],
                t_att_s=lg.t_att_s[ka], roll_rad=lg.roll_rad[ka], pitch_rad=lg.pitch_rad[ka],
                manoeuvres=tuple(m for m in lg.manoeuvres if t0 <= m[1] <= t1)))
        spans = ", ".join(f"{a:.1f}-{b:.1f} s" for a, b in lg.excite_spans)
        notes.append(f"{lg.path}: fitted on the identify step(s) it marks ({spans} of vehicle time, "
                     f"{len(lg.manoeuvres)} manoeuvres at their logged times), as in flight; the rest is not used")
    return out, notes


def identify_attitude(logs: Sequence[AttitudeLog], *, axes: Sequence[str] = AXES, model: str = "auto",
                      pid: PidGains | None = None, margin: float = DEFAULT_MARGIN, loop_rate_hz: float = 100.0,
                      seed: int = 0, n_draws: int = DEFAULT_DRAWS, level: float = 0.95, q_a0: float = 1.0,
                      q_a1: float = 2.0, delay_variation: float = DEFAULT_DELAY_VARIATION,
                      outer: Sequence[float] | None = None, log_entries: list[dict[str, Any]] | None = None,
                      progress: Progress | None = None, fits: dict[str, AxisResult] | None = None
                      ) -> dict[str, Any]:
    """The one identification pipeline: ``identify``, ``analyze --log`` and in-flight fits.

    The data (:func:`excitation_pieces`), the manoeuvres (the logged ones, else found),
    the candidates (lag and second-order; eq. 2.18 only when ``pid`` gains are given),
    the bootstrap (``seed``, ``n_draws``), the τ and the recommendation
    (:func:`.recommend.recommend`, with ``outer`` the position loop's gains for the
    full-loop bound) are the same wherever it is asked; the result records every
    setting it used, so ``analyze --model`` recomputes the same τ from a snippet.
    ``progress`` (sized by the caller, :func:`fit_work` per axis) is told each axis;
    ``fits`` receives each axis's fit (:class:`~hexdob_gcs.control.identify.AxisResult`).
    """
    t0 = time.perf_counter()
    pieces, notes = excitation_pieces(logs)
    kinds = ["lag", "second-order"] + (["pid"] if pid is not None else [])
    rng = np.random.default_rng(seed)
    force = None if model == "auto" else model
    out_axes = {}
    for ax in axes:
        if progress is not None:
            progress.start(f"fitting {ax} ({n_draws} bootstrap draws)", work=fit_work(n_draws))
        out_axes[ax] = _identify_one(ax, pieces, rng, kinds=kinds, force=force, pid=pid, n_draws=n_draws,
                                     level=level, margin=margin, a0=q_a0, a1=q_a1, dt_ctrl_s=1.0 / loop_rate_hz,
                                     fits=fits)
        if progress is not None:
            progress.advance(str(out_axes[ax].get("status")))
    entries = log_entries if log_entries is not None else [log_entry(lg) for lg in logs]
    for e, note in zip(entries, notes, strict=False):
        e.setdefault("notes", []).append(note)
    res: dict[str, Any] = {
        "schema": SCHEMA, "logs": entries, "seed": seed, "draws": n_draws, "level": level, "margin": margin,
        "loop_rate_hz": loop_rate_hz, "q_a0": q_a0, "q_a1": q_a1, "delay_variation": delay_variation,
        "outer": list(outer) if outer is not None else None, "kinds": kinds, "axes": out_axes,
    }
    return finish_result(res, loop_rate_hz=loop_rate_hz, margin=margin, a0=q_a0, a1=q_a1,
                         delay_variation=delay_variation, started_s=t0, outer=outer)


def read_work(path: str) -> float:
    """Reading a log, in the time-left's units (~ seconds: about 0.5 s a megabyte)."""
    try:
        return 0.2 + 0.5 * Path(path).stat().st_size / 1e6
    except OSError:
        return 0.2


def fit_work(n_draws: int) -> float:
    """Fitting an axis, in the same units (the bootstrap is most of it)."""
    return 0.5 + 0.025 * n_draws


def outer_from_controller(path: str | Sequence[str] | None) -> list[float]:
    """The position loop's gains ``[xy_p, xy_vel_p, xy_vel_i, xy_vel_d, vel_deriv_lpf_hz]``
    of a controller config (default ``configs/controller.toml``)."""
    c = load_controller_config(path, override_tau=True)
    return [c.mpc_xy_p, c.mpc_xy_vel_p, c.mpc_xy_vel_i, c.mpc_xy_vel_d, c.vel_deriv_lpf_hz]


def identify_logs(paths: Sequence[str], *, axis: str = "both", model: str = "auto",
                  margin: float = DEFAULT_MARGIN, loop_rate_hz: float = 100.0,
                  system_id: int | None = None, seed: int = 0, n_draws: int = DEFAULT_DRAWS,
                  level: float = 0.95, vehicle_config: str | None = None,
                  q_a0: float = 1.0, q_a1: float = 2.0,
                  delay_variation: float = DEFAULT_DELAY_VARIATION,
                  outer: Sequence[float] | None = None, progress: Progress | None = None,
                  fits: dict[str, AxisResult] | None = None) -> dict[str, Any]:
    """Read the logs and identify each axis; the ``identify --json`` object.

    Parameters
    ----------
    paths
        ``.tlog``, ``.ulg`` or dataflash ``.bin`` files; several are pooled.
    axis
        ``"roll"``, ``"pitch"`` or ``"both"``.
    model
        ``"auto"`` (chosen on held-out manoeuvres) or the kind to report.
    margin, q_a0, q_a1
        Small-gain margin and Q-filter coefficients the τ are for.
    loop_rate_hz
        Control loop rate (Hz) the model is for.
    system_id
        The vehicle's MAVLink system id in a ``.tlog`` (None: found).
    seed, n_draws, level
        Bootstrap seed, draws and interval level.
    vehicle_config
        Vehicle TOML whose attitude gains add the eq. 2.18 candidate.
    delay_variation, outer
        :func:`~hexdob_gcs.identify.recommend.recommend`'s (``outer``: the position
        loop's gains for the full-loop bound on τ, :func:`outer_from_controller`).
    progress, fits
        A :class:`~hexdob_gcs.progress.Progress` (sized here: each log read, each axis
        fitted) and where to keep each axis's fit (:func:`identify_attitude`).

    Raises :class:`~hexdob_gcs.identify.logs.LogError` for an unreadable log,
    :class:`~hexdob_gcs.control.identify.IdentifyError` when no axis could be identified
    (the message gives each axis's reason). :func:`identify_attitude` does the rest.
    """
    axes = AXES if axis == "both" else (axis,)
    if progress is not None:
        progress.resize(len(paths) + len(axes), sum(map(read_work, paths)) + len(axes) * fit_work(n_draws))
    logs: list[AttitudeLog] = []
    for p in paths:
        if progress is not None:
            progress.start(f"reading {p}", work=read_work(p))
        logs.append(read_log(p, system_id))
        if progress is not None:
            progress.advance()
    pid = None
    if vehicle_config is not None or model == "pid":
        pid = pid_from_vehicle(vehicle_config)
    return identify_attitude(logs, axes=axes, model=model, pid=pid, margin=margin, loop_rate_hz=loop_rate_hz,
                             seed=seed, n_draws=n_draws, level=level, q_a0=q_a0, q_a1=q_a1,
                             delay_variation=delay_variation, outer=outer, progress=progress, fits=fits)
