"""Identify the inner loop in flight and switch the DOB to it, if the fit earns it.

Used by ``hexdob-gcs fly --identify``, ``hexdob-gcs console --identify`` and its identify
key, and mission steps ``type = "identify"`` (``fit``/``apply``). One run
(:func:`identify_in_flight`):

1. **Excite** (:func:`hexdob_gcs.flight.excite.excite`: doublets, 3-2-1-1s, steps or a
   chirp on roll, then pitch, around the point held) while a sample listener records,
   each control period, the attitude target sent (at the vehicle time of the state it
   answers: the chain the DOB sees, app → vehicle → response) and the attitude of that
   state.
2. **Fit**, in a worker process (``python -m hexdob_gcs.flight.autoid``; in a thread against a
   lockstep SITL, see :data:`WORKER_NICE`), with exactly the pipeline of ``hexdob-gcs
   identify``: lag + delay and second-order + delay (and eq. 2.18 when the DOB flies that
   form), chosen on held-out manoeuvres, block-bootstrap intervals, Welch FRF and
   coherence, one nominal and τ for both axes over the confidence region
   (:func:`hexdob_gcs.identify.recommend.recommend`). One difference: command and response are
   first high-passed alike (zero phase, well below the excitation's band,
   :func:`detrend_hz_for`): the same linear filter on both leaves the inner loop's
   transfer function as it is and takes out what the position loop and the wind
   compensation put into both, which in a strong wind would hide the manoeuvres from the
   excitation finder. The control loop keeps holding the point meanwhile: nothing heavy
   runs in its thread (the worker process has one BLAS thread and a lower priority).
3. **Assess** (in the worker too), against the controller as it flies now:

   ==================  ==============================================================
   check               passes when
   ==================  ==============================================================
   fit                 every excited axis gave a model (else the reason it was refused)
   held-out NRMSE      the chosen model's error on the held-out manoeuvres ≤ 0.30
   delay interval      the 95 % bootstrap interval of each axis's delay ≤ 30 ms wide
   coherence           mean γ² ≥ 0.6 over 0.2 … f_c Hz, f_c = the smaller of 1.5 Hz and
                       the new Q's corner 1/(2πτ): the band the fit and τ rest on
   tau bound           the new τ ≥ the small-gain bound for the delay left unmodelled,
                       and ≥ the full-loop bound (outer position loop closed)
   robust margin       ‖Δ·Q‖∞ ≤ margin (hinf_margin, 0.5) at the new τ over the whole confidence
                       region of both axes, Δ = P_fit / (Λn·e^(−s·Tm)) − 1
   full loop           ‖Δ·T‖∞ < 1 over that region, T = (Q e^(−s·Tm) + P·O)/(1 + P·O)
                       with the position loop O (the test ‖Δ·Q‖∞ alone ignores it)
   ==================  ==============================================================

   The same two norms are reported for the DOB as configured ("before"), against the
   fitted plant: how much margin the configured model really had.
4. **Apply**, only when every check passes (and ``apply``):
   :meth:`hexdob_gcs.control.controller.Controller.set_model` switches the observer
   bumplessly between two periods. Otherwise the configured model stays and the result
   says why.

Results are kept by the vehicle itself (:attr:`hexdob_gcs.flight.vehicle.Vehicle.identifications`,
read with :func:`results`), so ``fly`` and the console can report them however the run
was started; :meth:`AutoIdResult.snippet` is the controller config
snippet of ``identify --write`` for the next flight's ``--controller-config``.

Headless: no textual here (a test checks it).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import os
import sys
import time
import tomllib
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hexdob_gcs.control import nominal as nm
from hexdob_gcs.control.identify import IdentifyError, Model
from hexdob_gcs.control.lti import TransferFunction
from hexdob_gcs.control.qfilter import q_tf
from hexdob_gcs.control.robust import analysis_grid
from hexdob_gcs.control.stability import (
    DEFAULT_DELAY_VARIATION,
    DEFAULT_MARGIN,
    outer_loop_tf,
    tau_min_delay,
    tau_min_full_loop,
)
from hexdob_gcs.flight.excite import ExcitationAborted, choose_amplitude, excite
from hexdob_gcs.flight.mission import ExciteSpec, IdentifyStep, Mission, TakeoffStep, parse_mission
from hexdob_gcs.flight.stats import StepStats
from hexdob_gcs.flight.vehicle import Vehicle
from hexdob_gcs.identify.pipeline import DEFAULT_DRAWS, identify_attitude
from hexdob_gcs.identify.result import model_from_dict
from hexdob_gcs.identify.snippet import snippet_text
from hexdob_gcs.jsonutil import json_clean
from hexdob_gcs.schema import ConfigError

log = logging.getLogger(__name__)

EventSink = Callable[[str, int], None]
EXECUTORS = ("auto", "process", "thread")
#: Wall-time bound on one fit (s).
FIT_TIMEOUT_S = 600.0
#: The fit worker process's niceness, set before it imports anything: it yields the CPU
#: to a real-time control loop. Against a lockstep SITL the ``"auto"`` executor fits in a
#: thread instead: the plant waits for the loop there, and the loop and the plant hold
#: flat out; a third busy process (niced: it took minutes; not niced: the loop's wall-time
#: watchdogs fired on a loaded 2-core machine) costs more than sharing the app's core
#: with the loop (a period waits at most a GIL switch interval for the fit).
WORKER_NICE = 10
#: The delay variation (share of the fitted delay, :func:`hexdob_gcs.identify.recommend.recommend`)
#: allowed for against a lockstep SITL. Its chain's delay cannot vary, but the fitted model
#: is not the plant above the excitation's band: with none, the bundled SITL at 0.17 s of
#: attitude delay got τ = 0.020 s for a second-order fit that passed every check, and the
#: DOB rang at its tilt limit (d̂ ±16 m/s², the model check reverted it).
LOCKSTEP_DELAY_VARIATION = 0.25


@dataclass(frozen=True)
class Thresholds:
    """The quality checks' bounds (see the module doc)."""

    nrmse_max: float = 0.30
    delay_width_max_s: float = 0.030
    coherence_min: float = 0.6
    coherence_f_lo_hz: float = 0.2
    coherence_f_hi_hz: float = 1.5
    margin_tolerance: float = 0.02
    full_loop_max: float = 1.0


# ---------------------------------------------------------------------------------------
# Per-vehicle results and event sinks: the vehicle's own record (Vehicle.identifications)
# ---------------------------------------------------------------------------------------


def results(vehicle: Vehicle) -> list[AutoIdResult]:
    """Every identification run on ``vehicle`` so far, oldest first."""
    return [r for r in vehicle.identifications.runs if isinstance(r, AutoIdResult)]


def watch(vehicle: Vehicle, on_event: EventSink | None) -> None:
    """Send the progress lines of every run on ``vehicle`` to ``on_event(text, severity)``."""
    vehicle.identifications.on_event = on_event


# ---------------------------------------------------------------------------------------
# The result
# ---------------------------------------------------------------------------------------


def _ms(v: Any) -> str:
    return f"{v * 1e3:.1f} ms" if isinstance(v, int | float) and math.isfinite(v) else "-"


def _num(v: Any, fmt: str = "{:.3f}") -> str:
    return fmt.format(v) if isinstance(v, int | float) and math.isfinite(v) else "-"


@dataclass
class AutoIdResult:
    """One in-flight identification: what was flown, fitted, checked and done.

    ``status``: ``"applied"`` (checks passed, DOB switched), ``"passed"`` (checks passed,
    not applied: ``apply=False`` or no DOB), ``"refused"`` (a check failed),
    ``"no model"`` (the fit itself refused the data), ``"no tau"`` (the model fitted but
    no τ is stable for it: the DOB is held off, the cascade flies alone), ``"aborted"``
    (the excitation
    stopped early), ``"recorded"`` (excitation only, ``fit=False``), ``"failed"`` (the
    fit worker failed).
    """

    status: str
    reason: str
    excite: dict[str, Any] | None = None
    checks: list[dict[str, Any]] = field(default_factory=list)
    models: dict[str, Any] = field(default_factory=dict)
    before: dict[str, Any] = field(default_factory=dict)
    after: dict[str, Any] = field(default_factory=dict)
    controller_after: dict[str, Any] | None = None
    fit_wall_s: float = math.nan
    identify: dict[str, Any] | None = None
    stats: StepStats | None = None  # the excitation step's
    amplitude: dict[str, Any] | None = None  # how the amplitude was chosen (excite.AmplitudeChoice)

    @property
    def applied(self) -> bool:
        return self.status == "applied"

    @property
    def passed(self) -> bool:
        return self.status in ("applied", "passed")

    def snippet(self) -> str | None:
        """The ``identify --write`` controller snippet of the fit (None unless it passed)."""
        if not self.passed or self.identify is None:
            return None
        return snippet_text(self.identify)

    def lines(self) -> list[str]:
        """The summary, a few lines of text."""
        out = []
        if self.amplitude:
            out.append(f"identify: {self.amplitude['text']}")
        for ax, m in self.models.items():
            iv = m.get("intervals") or {}

            def w(name: str, v: Any, scale: float = 1.0, unit: str = "", iv: dict[str, Any] = iv) -> str:
                s = f"{name} {_num(v * scale if isinstance(v, int | float) else v, '{:.4g}')}{unit}"
                if name in iv and iv[name]:
                    lo, hi = iv[name]
                    s += f" [{_num(lo * scale, '{:.4g}')}, {_num(hi * scale, '{:.4g}')}]"
                return s

            parts = [w("delay_s", m["delay_s"], 1e3, " ms").replace("delay_s", "Td")]
            parts += [w(k, v) for k, v in m["params"].items()]
            parts.append(w("gain", m["gain"]).replace("gain", "K"))
            out.append(f"identify {ax}: {m['kind']} " + ", ".join(parts)
                       + f"; held-out NRMSE {_num(m['nrmse_validation'])} (VAF {_num(m['vaf_validation'], '{:.1f}')} %)")
        b, a = self.before, self.after
        if b and a:
            out.append(f"identify: tau {_num(b.get('q_tau_s'))} s -> {_num(a.get('q_tau_s'))} s; "
                       f"||dQ||inf over the fit {_num(b.get('hinf_q'), '{:.2f}')} -> "
                       f"{_num(a.get('hinf_q'), '{:.2f}')} (margin {_num(a.get('margin'), '{:g}')}), "
                       f"full loop ||dT||inf {_num(b.get('hinf_full_loop'), '{:.2f}')} -> "
                       f"{_num(a.get('hinf_full_loop'), '{:.2f}')}; model {b.get('nominal')} "
                       f"+ {_ms(b.get('model_delay_s'))} -> {a.get('nominal')} + {_ms(a.get('model_delay_s'))}")
        for c in self.checks:
            if not c["ok"]:
                out.append(f"identify: check {c['name']} FAILED: {c['text']}")
        verdict = {"applied": "APPLIED", "passed": "PASSED (not applied)", "refused": "NOT APPLIED",
                   "no model": "NOT APPLIED", "no tau": "NOT APPLIED", "aborted": "NOT APPLIED",
                   "failed": "NOT APPLIED",
                   "recorded": "RECORDED"}.get(self.status, self.status.upper())
        out.append(f"identify: {verdict}: {self.reason}")
        return out

    def as_dict(self) -> dict[str, Any]:
        return {"status": self.status, "applied": self.applied, "reason": self.reason,
                "excite": self.excite, "checks": self.checks, "models": self.models,
                "before": self.before, "after": self.after, "controller_after": self.controller_after,
                "fit_wall_s": self.fit_wall_s, "amplitude": self.amplitude, "lines": self.lines()}


# ---------------------------------------------------------------------------------------
# Recording (control thread: cheap)
# ---------------------------------------------------------------------------------------


class Recording:
    """Sample listener: the attitude target sent and the state's attitude, per period."""

    def __init__(self) -> None:
        self.t_s: list[float] = []
        self.q_cmd: list[tuple[float, ...]] = []
        self.q: list[tuple[float, ...]] = []
        #: the excitation's markers ``(t_s, name, value)``, as the tlog gets them (ms)
        self.markers: list[tuple[float, str, float]] = []

    def marker(self, t_s: float, name: str, value: float) -> None:
        """:func:`~hexdob_gcs.flight.excite.excite`'s ``on_marker``: kept at the tlog's
        resolution (whole ms of vehicle time), so the flight's log gives the same windows."""
        self.markers.append((max(0, int(round(t_s * 1e3))) / 1e3, name, float(value)))

    def __call__(self, s: Any) -> None:
        if s.state is None or s.target is None or s.diag is None or not math.isfinite(s.t_s):
            return
        if self.t_s and s.t_s <= self.t_s[-1]:
            return
        self.t_s.append(s.t_s)
        self.q_cmd.append(tuple(s.target.q_wxyz))
        self.q.append(tuple(s.state.q_wxyz))

    def arrays(self) -> dict[str, list[Any]]:
        from hexdob_gcs.identify.logs import roll_pitch_from_quat

        marks = [list(m) for m in self.markers]
        if len(self.t_s) < 2:
            return {"t_s": list(self.t_s), "roll_cmd": [], "pitch_cmd": [], "roll": [], "pitch": [],
                    "markers": marks}
        rc, pc = roll_pitch_from_quat(np.asarray(self.q_cmd))
        r, p = roll_pitch_from_quat(np.asarray(self.q))
        return {"t_s": list(self.t_s), "roll_cmd": rc.tolist(), "pitch_cmd": pc.tolist(),
                "roll": r.tolist(), "pitch": p.tolist(), "markers": marks}


def controller_snapshot(ctrl: Any, margin: float) -> dict[str, Any]:
    """The controller's DOB as plain values (for the worker's "before" and the checks)."""
    nom = ctrl.nominal
    q = ctrl.new_observer().q
    g = ctrl.gains
    return {"name": ctrl.name, "has_dob": bool(ctrl.has_dob), "kind": nom.kind, "nominal": nom.describe(),
            "params": {k: float(v) for k, v in nom.params}, "num": [float(c) for c in nom.tf.num],
            "den": [float(c) for c in nom.tf.den], "model_delay_s": float(ctrl.model_delay_s),
            "q_tau_s": float(ctrl.q_tau_s), "analysis_delay_s": float(ctrl.analysis_delay_s),
            "tau_min_s": float(ctrl.tau_min_s), "dt_s": float(ctrl.dt_s), "a0": float(q.a0),
            "a1": float(q.a1), "margin": float(margin),
            "outer": [float(g.xy_p), float(g.xy_vel_p), float(g.xy_vel_i), float(g.xy_vel_d),
                      float(g.vel_deriv_lpf_hz)]}


# ---------------------------------------------------------------------------------------
# The worker: fit and assess (pure numpy/scipy and the identify pipeline)
# ---------------------------------------------------------------------------------------


def nominal_from(proposal: dict[str, Any]) -> nm.NominalModel:
    """The :class:`~hexdob_gcs.control.nominal.NominalModel` of a recommendation."""
    c = proposal["controller"]
    kind = c["nominal_model"]
    if kind == "lag":
        return nm.first_order_lag(float(c["lag_time_constant_s"]))
    if kind == "second-order":
        return nm.second_order(float(c["second_order_omega_rad_s"]), float(c["second_order_zeta"]))
    m = proposal["nominal"]
    pid = m["pid"]
    scale = float(m["params"].get("gain_scale", 1.0))
    return nm.pid_attitude_loop(float(pid["inertia_kg_m2"]), scale * float(pid["p_gain"]),
                                scale * float(pid["i_gain"]), scale * float(pid["d_gain"]))


def _plants(ax: dict[str, Any]) -> list[Any]:
    point = model_from_dict(ax["model"])
    out = [point]
    for d in (ax.get("bootstrap") or {}).get("draws_models", []):
        out.append(Model(point.kind, {k: float(v) for k, v in d["params"].items()}, float(d["delay_s"]),
                         float(d["gain"]), point.pid))
    return out


def _norms(w: np.ndarray, plants: Sequence[Any], nominal_fr: np.ndarray, model_delay_s: float,
           tau_s: float, a0: float, a1: float, outer: Sequence[float]) -> tuple[float, float]:
    """(‖Δ·Q‖∞, ‖Δ·T‖∞) over the plants, for a DOB with this nominal, delay and τ."""
    lag = np.exp(-1j * w * model_delay_s)
    n = nominal_fr * lag
    env = np.zeros_like(w)
    for p in plants:
        env = np.maximum(env, np.abs(p.freqresp(w, with_delay=True) / n - 1.0))
    q = q_tf(tau_s, a0, a1).freqresp(w)
    po = n * outer_loop_tf(*outer).freqresp(w)
    t = (q * lag + po) / (1.0 + po)
    return float(np.max(env * np.abs(q))), float(np.max(env * np.abs(t)))


def _coherence(ax: dict[str, Any], f_lo_hz: float, f_hi_hz: float) -> float:
    f = ax["frf"]
    w = np.asarray(f["omega_rad_s"], float) / (2.0 * math.pi)
    c = np.asarray([math.nan if v is None else v for v in f["coherence"]], float)
    sel = (w >= f_lo_hz) & (w <= f_hi_hz) & np.isfinite(c)
    return float(np.mean(c[sel])) if np.any(sel) else math.nan


def _model_summary(ax: dict[str, Any]) -> dict[str, Any]:
    m = ax["model"]
    iv = ax.get("intervals") or {}
    cand = ax["selection"]["candidates"][m["kind"]]
    return {"kind": m["kind"], "delay_s": m["delay_s"], "gain": m["gain"], "params": dict(m["params"]),
            "intervals": {k: [v["low"], v["high"]] for k, v in iv.items()},
            "nrmse_validation": cand["validation"]["nrmse"], "vaf_validation": cand["validation"]["vaf_pct"],
            "chosen_by": ax["selection"]["reason"], "manoeuvres": ax["excitation"]["manoeuvres"],
            "excitation": ax["excitation"]["description"]}


def recording_log(rec: dict[str, Any]) -> Any:
    """The recording as the :class:`~hexdob_gcs.identify.logs.AttitudeLog` a log of the
    flight gives: the same arrays on the vehicle clock and the same identify-step markers
    (:func:`~hexdob_gcs.identify.logs.excitation_from_markers`)."""
    from hexdob_gcs.identify.logs import AttitudeLog, excitation_from_markers

    t = np.asarray(rec["t_s"], float)
    spans, mans, _ = excitation_from_markers([(float(m[0]), str(m[1]), float(m[2]))
                                              for m in rec.get("markers", [])])
    return AttitudeLog("in-flight", "recording",
                       "attitude targets sent by the app, at the vehicle time of the state each answers",
                       "the attitude of each state the control loop used", t,
                       np.asarray(rec["roll_cmd"], float), np.asarray(rec["pitch_cmd"], float), t,
                       np.asarray(rec["roll"], float), np.asarray(rec["pitch"], float),
                       excite_spans=spans, manoeuvres=mans)


def fit_recording(rec: dict[str, Any], *, axes: Sequence[str], loop_rate_hz: float, margin: float,
                  a0: float, a1: float, seed: int = 0, n_draws: int = DEFAULT_DRAWS, level: float = 0.95,
                  delay_variation: float = DEFAULT_DELAY_VARIATION,
                  outer: Sequence[float] | None = None) -> dict[str, Any]:
    """``identify``'s result for a recording instead of log files: the one pipeline
    (:func:`hexdob_gcs.identify.pipeline.identify_attitude`), the same candidates, data,
    windows, bootstrap and recommendation as ``identify`` on the flight's log.

    Raises :class:`~hexdob_gcs.control.identify.IdentifyError` when no axis gives a model.
    """
    lg = recording_log(rec)
    t = lg.t_cmd_s
    entry = {"path": f"in-flight recording ({t.size} periods, {t[-1] - t[0]:.1f} s from t = {t[0]:.1f} s)"
             if t.size else "in-flight recording (empty)", "format": lg.fmt,
             "command_source": lg.command_source, "response_source": lg.response_source,
             "vehicle_system": None, "send_to_setpoint_s": None, "notes": []}
    return identify_attitude([lg], axes=axes, margin=margin, loop_rate_hz=loop_rate_hz, seed=seed,
                             n_draws=n_draws, level=level, q_a0=a0, q_a1=a1, delay_variation=delay_variation,
                             outer=outer, log_entries=[entry])


def assess(res: dict[str, Any], snap: dict[str, Any], axes: Sequence[str],
           thresholds: Thresholds = Thresholds()) -> dict[str, Any]:
    """The quality checks, the proposal, and the margins before and after (module doc)."""
    th = thresholds
    checks: list[dict[str, Any]] = []

    def check(name: str, ok: bool, text: str) -> None:
        checks.append({"name": name, "ok": bool(ok), "text": text})

    fitted = {ax: a for ax, a in res["axes"].items() if a.get("status") == "ok"}
    check("fit", all(ax in fitted for ax in axes),
          "; ".join(f"{ax}: " + ("model fitted" if ax in fitted else f"refused: {res['axes'][ax].get('reason')}")
                    for ax in axes))
    models = {ax: _model_summary(a) for ax, a in fitted.items()}
    nr = {ax: m["nrmse_validation"] for ax, m in models.items()}
    check("held-out NRMSE", bool(nr) and all(v is not None and v <= th.nrmse_max for v in nr.values()),
          ", ".join(f"{ax} {_num(v)}" for ax, v in nr.items()) + f" (bound {th.nrmse_max:g})")
    widths = {}
    for ax, m in models.items():
        iv = m["intervals"].get("delay_s")
        widths[ax] = (iv[1] - iv[0]) if iv and None not in iv else math.inf
    check("delay interval", bool(widths) and all(v <= th.delay_width_max_s for v in widths.values()),
          ", ".join(f"{ax} {_ms(v)} wide" for ax, v in widths.items())
          + f" (95 % bootstrap; bound {th.delay_width_max_s * 1e3:g} ms)")
    rec = res.get("recommendation")
    out: dict[str, Any] = {"checks": checks, "models": models, "before": {}, "after": {}, "proposal": None}
    if rec is None or not fitted:
        out["passed"] = False
        return out
    proposal = {"controller": rec["controller"], "nominal": rec["nominal"], "axis": rec["axis"]}
    out["proposal"] = proposal
    c = rec["controller"]
    tau_new = float(c["q_tau_s"])
    md_new = float(c["model_delay_s"])
    an_new = float(c["delay_s"])
    a0, a1, outer, dt = snap["a0"], snap["a1"], snap["outer"], snap["dt_s"]
    new_nom = nominal_from(proposal)
    # the recommendation already holds the full-loop bound of this position loop (it was
    # made with it, as identify's is with the controller config's): the check is below
    fl = tau_min_full_loop(an_new, new_nom.tf, outer_loop_tf(*outer), a0, a1, model_delay_s=md_new)
    f_hi = min(th.coherence_f_hi_hz, 1.0 / (2.0 * math.pi * tau_new))
    coh = {ax: _coherence(a, th.coherence_f_lo_hz, f_hi) for ax, a in fitted.items()}
    check("coherence", all(math.isfinite(v) and v >= th.coherence_min for v in coh.values()),
          ", ".join(f"{ax} mean gamma^2 {_num(v, '{:.2f}')}" for ax, v in coh.items())
          + f" over {th.coherence_f_lo_hz:g}-{f_hi:.2f} Hz (bound {th.coherence_min:g})")
    w = analysis_grid(dt)
    plants = [p for a in fitted.values() for p in _plants(a)]
    cur_fr = TransferFunction.of(snap["num"], snap["den"]).freqresp(w)
    hq_b, ht_b = _norms(w, plants, cur_fr, snap["model_delay_s"], snap["q_tau_s"], a0, a1, outer)
    hq_a, ht_a = _norms(w, plants, new_nom.tf.freqresp(w), md_new, tau_new, a0, a1, outer)
    bound = max(tau_min_delay(an_new, a0, a1), 2.0 * dt)
    check("tau bound", tau_new >= bound and tau_new >= fl,
          f"tau {tau_new:.3f} s vs small-gain bound {bound:.4f} s and full-loop bound {fl:.4f} s "
          f"(delay left unmodelled {an_new * 1e3:.1f} ms)")
    margin = snap["margin"]
    check("robust margin", hq_a <= margin + th.margin_tolerance,
          f"||dQ||inf {hq_a:.3f} over the confidence region at tau {tau_new:.3f} s (margin {margin:g}); "
          f"as configured: {hq_b:.3f} at tau {snap['q_tau_s']:.3f} s")
    check("full loop", ht_a < th.full_loop_max,
          f"||dT||inf {ht_a:.3f} with the position loop closed (< {th.full_loop_max:g}); as configured: {ht_b:.3f}")
    out["before"] = {"nominal": snap["nominal"], "model_delay_s": snap["model_delay_s"], "q_tau_s": snap["q_tau_s"],
                     "analysis_delay_s": snap["analysis_delay_s"], "tau_min_s": snap["tau_min_s"],
                     "hinf_q": hq_b, "hinf_full_loop": ht_b, "margin": margin}
    out["after"] = {"nominal": new_nom.describe(), "model_delay_s": md_new, "q_tau_s": tau_new,
                    "analysis_delay_s": an_new, "tau_min_s": bound, "tau_min_full_loop_s": fl,
                    "hinf_q": hq_a, "hinf_full_loop": ht_a, "margin": margin, "from_axis": rec["axis"]}
    out["passed"] = all(ch["ok"] for ch in checks)
    return out


#: What a fit that yields no usable τ says (a result, never an exception).
NO_TAU = "the model fitted, but no tau is stable for it: flying the cascade alone"


def no_tau_reason(res: dict[str, Any]) -> str:
    """Why the fitted model has no usable τ ("" when it has one): an axis refused for
    the margin, or the recommendation's full-loop test."""
    why = [f"{ax}: {a['reason']}" for ax, a in res.get("axes", {}).items()
           if a.get("status") != "ok" and a.get("problem") == "margin"]
    rec = res.get("recommendation") or {}
    if rec.get("no_tau"):
        why.append(str(rec["no_tau"]))
    return "; ".join(why)


def _fit_and_assess(payload: dict[str, Any]) -> dict[str, Any]:
    snap = payload["controller"]
    o = payload["options"]
    th = Thresholds(**payload.get("thresholds", {}))
    axes = payload["axes"]
    try:
        res = fit_recording(payload["recording"], axes=axes, loop_rate_hz=1.0 / snap["dt_s"],
                            margin=snap["margin"], a0=snap["a0"], a1=snap["a1"],
                            seed=int(o.get("seed", 0)), n_draws=int(o.get("n_draws", DEFAULT_DRAWS)),
                            level=float(o.get("level", 0.95)),
                            delay_variation=float(o.get("delay_variation", DEFAULT_DELAY_VARIATION)),
                            outer=snap["outer"])
    except IdentifyError as exc:
        problem = "no tau" if exc.problem == "margin" else exc.problem
        return {"error": {"problem": problem, "reason": f"{NO_TAU} ({exc})" if problem == "no tau" else str(exc)}}
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:  # e.g. no tau meets the margin
        return {"error": {"problem": "no tau", "reason": f"{NO_TAU} ({exc})"}}
    why = no_tau_reason(res)
    if why:
        return {"error": {"problem": "no tau", "reason": f"{NO_TAU} ({why})"}, "identify": res}
    out = assess(res, snap, axes, th)
    out["identify"] = res
    return out


def fit_and_assess(payload: dict[str, Any]) -> dict[str, Any]:
    """Worker entry: fit the recording and assess it (JSON in, JSON-able out).

    Never raises: a refusal, a model with no usable τ (``problem "no tau"``) and any
    failure of the fit itself are an ``"error"`` entry saying so (the worker process
    and thread print no traceback; the log keeps it at debug level).
    """
    t0 = time.perf_counter()
    try:
        out = _fit_and_assess(payload)
    except Exception as exc:
        log.debug("identify: the fit failed", exc_info=True)
        out = {"error": {"problem": "fit", "reason": f"the fit failed ({type(exc).__name__}: {exc})"}}
    out["fit_s"] = time.perf_counter() - t0
    return dict(json_clean(out))


async def _run_worker(payload: dict[str, Any], executor: str, timeout_s: float,
                      nice: int = 0) -> dict[str, Any]:
    if executor == "thread":
        return await asyncio.wait_for(asyncio.to_thread(fit_and_assess, payload), timeout_s)
    # one BLAS thread and a lower priority: the fit must never take the CPU from the
    # control loop (or a lockstep SITL) on a small machine
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    # lower the priority first, then import numpy/scipy (a second of CPU at start-up)
    boot = (f"import os, runpy\ntry:\n    os.nice({int(nice)})\nexcept OSError:\n    pass\n"
            "runpy.run_module('hexdob_gcs.flight.autoid', run_name='__main__')")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", boot, stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, env=env)
    try:
        out, err = await asyncio.wait_for(proc.communicate(json.dumps(payload).encode()), timeout_s)
    except BaseException:  # timeout, cancel: never leave the worker behind
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        raise
    if proc.returncode != 0:
        tail = err.decode(errors="replace").strip().splitlines()[-3:]
        raise RuntimeError(f"the fit worker exited with status {proc.returncode}: {' | '.join(tail)}")
    return dict(json.loads(out))


# ---------------------------------------------------------------------------------------
# In flight
# ---------------------------------------------------------------------------------------


async def _apply(ctrl: Any, proposal: dict[str, Any], snap: dict[str, Any]) -> dict[str, Any]:
    """Switch the controller to the proposal (between two periods of the loop)."""
    c = proposal["controller"]
    nominal = nominal_from(proposal)
    md, an, tau = float(c["model_delay_s"]), float(c["delay_s"]), float(c["q_tau_s"])
    # set_model checks tau against the full-loop bound of the new model (about 0.1 s of
    # numerics): compute it here in a thread, with the very arguments the controller
    # uses, so its cached value makes the switch itself take a millisecond in the loop
    with contextlib.suppress(Exception):
        await asyncio.to_thread(tau_min_delay, an, snap["a0"], snap["a1"])
        await asyncio.to_thread(tau_min_full_loop, an, nominal.tf, outer_loop_tf(*snap["outer"]),
                                snap["a0"], snap["a1"], model_delay_s=md)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ctrl.set_model(nominal, md, tau, analysis_delay_s=an)
    return {"nominal": ctrl.nominal.describe(), "kind": ctrl.nominal.kind, "model_delay_s": ctrl.model_delay_s,
            "q_tau_s": ctrl.q_tau_s, "analysis_delay_s": ctrl.analysis_delay_s, "tau_min_s": ctrl.tau_min_s,
            "warnings": [str(w.message) for w in caught]}


async def identify_in_flight(vehicle: Vehicle, spec: ExciteSpec | None = None, *, fit: bool = True,
                             apply: bool = True, on_event: EventSink | None = None,
                             thresholds: Thresholds = Thresholds(), margin: float | None = None,
                             seed: int = 0, n_draws: int = DEFAULT_DRAWS, level: float = 0.95,
                             executor: str = "auto", fit_timeout_s: float = FIT_TIMEOUT_S) -> AutoIdResult:
    """Excite, fit, check and (``apply``) switch the DOB; see the module doc.

    ``spec.amplitude = "auto"`` (the default) chooses the amplitude from the tilt margin
    the wind leaves first (:func:`hexdob_gcs.flight.excite.choose_amplitude`; the choice
    is :attr:`AutoIdResult.amplitude`).
    ``executor``: ``"process"`` (a worker process), ``"thread"`` (a thread of this
    process), ``"auto"``: a thread against a lockstep SITL, a process otherwise (see
    :data:`WORKER_NICE`).

    Never raises for a bad fit or an aborted excitation (the result says so, the vehicle
    holds); raises :class:`~hexdob_gcs.api.FlightAborted` when the flight itself fails.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor = {executor!r}: use one of {', '.join(EXECUTORS)}")
    book = vehicle.identifications

    def event(text: str, severity: int = 6) -> None:
        log.info("%s", text)
        for sink in (on_event, book.on_event):
            if sink is not None:
                try:
                    sink(text, severity)
                except Exception as exc:  # a display must never stop the flight
                    log.warning("identify event sink failed: %r", exc)

    def finish(r: AutoIdResult) -> AutoIdResult:
        book.add(r)
        for line in r.lines():
            event(line, 6 if r.status in ("applied", "passed", "recorded") else 4)
        return r

    spec = spec if spec is not None else ExciteSpec()
    loop = vehicle.loop
    ctrl: Any = loop.controller  # the DOB controller (duck-typed: q_tau_s, set_q_tau, set_model)
    if margin is None:  # the controller config's hinf_margin
        margin = float(getattr(ctrl, "margin", DEFAULT_MARGIN))
    snap = controller_snapshot(ctrl, margin) \
        if hasattr(ctrl, "new_observer") else None
    rec = Recording()
    choice = None
    try:
        spec, choice = await choose_amplitude(vehicle, spec.excite_only(), on_event=event)
        remove = loop.add_sample_listener(rec)
        try:
            st = await excite(vehicle, spec, on_event=event, keep_tau=fit, on_marker=rec.marker)
        finally:
            remove()
    except ExcitationAborted as exc:
        stats = getattr(exc, "stats", None)
        return finish(AutoIdResult("aborted", f"{exc}; the configured model is kept",
                                   excite=stats.as_dict() if stats is not None else None, stats=stats,
                                   amplitude=choice.as_dict() if choice is not None else None))
    result = AutoIdResult("recorded", "excitation flown; no fit asked for", excite=st.as_dict(), stats=st,
                          amplitude=choice.as_dict())
    if not fit:
        return finish(result)
    try:
        return finish(await _fit_and_switch(vehicle, result, rec, spec, snap, event, apply=apply,
                                            thresholds=thresholds, seed=seed, n_draws=n_draws, level=level,
                                            executor=executor, fit_timeout_s=fit_timeout_s))
    finally:
        # the excitation's safe tau stays on while fitting; unless the fitted model took
        # over, the configured tau comes back (it flew before: no new check)
        if snap is not None and not result.applied and abs(float(ctrl.q_tau_s) - snap["q_tau_s"]) > 1e-12:
            ctrl.set_q_tau(snap["q_tau_s"], override=True)
            event(f"identify: DOB tau back to the configured {snap['q_tau_s']:.3f} s")


async def _fit_and_switch(vehicle: Vehicle, result: AutoIdResult, rec: Recording, spec: ExciteSpec,
                          snap: dict[str, Any] | None, event: EventSink, *, apply: bool, thresholds: Thresholds,
                          seed: int, n_draws: int, level: float, executor: str,
                          fit_timeout_s: float) -> AutoIdResult:
    ctrl: Any = vehicle.loop.controller
    if snap is None:
        result.status, result.reason = "failed", f"controller {getattr(ctrl, 'name', '?')!r} has no DOB model to fit"
        return result
    axes = ["roll", "pitch"] if spec.axes == "both" else [spec.axes]
    lockstep = getattr(vehicle.loop, "clock", None) == "lockstep"
    # in lockstep each target carries the vehicle time of the state it answers and the
    # plant waits for it: the chain's delay cannot vary, but the model is not the plant
    # above the excitation's band (LOCKSTEP_DELAY_VARIATION)
    payload = {"recording": rec.arrays(), "axes": axes, "controller": snap,
               "options": {"seed": seed, "n_draws": n_draws, "level": level,
                           "delay_variation": LOCKSTEP_DELAY_VARIATION if lockstep else DEFAULT_DELAY_VARIATION},
               "thresholds": dataclasses.asdict(thresholds)}
    if executor == "auto":
        executor = "thread" if lockstep else "process"
    event(f"identify: fitting {len(rec.t_s)} periods in a worker {executor}; holding meanwhile", 6)
    t0 = time.monotonic()
    try:
        out = await _run_worker(payload, executor, fit_timeout_s, WORKER_NICE)
    except Exception as exc:
        log.debug("identify: the fit worker failed", exc_info=True)
        result.status, result.reason = "failed", f"the fit did not finish: {exc}; the configured model is kept"
        result.fit_wall_s = time.monotonic() - t0
        return result
    result.fit_wall_s = time.monotonic() - t0
    if "error" in out:
        result.identify = out.get("identify")
        if out["error"]["problem"] == "no tau":
            result.status, result.reason = "no tau", out["error"]["reason"]
            if snap["has_dob"] and not getattr(vehicle, "dob_inhibited", ""):
                with contextlib.suppress(Exception):
                    vehicle.inhibit_dob(f"identify: {NO_TAU}", 4)
            return result
        result.status = "no model"
        result.reason = f"{out['error']['reason']}; the configured model is kept"
        return result
    result.identify = out["identify"]
    result.checks, result.models = out["checks"], out["models"]
    result.before, result.after = out["before"], out["after"]
    failed = [c["name"] for c in result.checks if not c["ok"]]
    if failed:
        result.status = "refused"
        result.reason = f"failed check(s): {', '.join(failed)}; the configured model is kept"
        return result
    if not apply or not snap["has_dob"]:
        result.status = "passed"
        result.reason = ("all checks passed; not applied (apply = false)" if snap["has_dob"]
                         else f"all checks passed; controller {snap['name']!r} flies no DOB")
        return result
    try:
        result.controller_after = await _apply(ctrl, out["proposal"], snap)
    except ValueError as exc:  # TauBelowBound is a ValueError too
        result.status, result.reason = "refused", f"the controller refused the model: {exc}; it keeps its own"
        return result
    result.status = "applied"
    result.reason = (f"all {len(result.checks)} checks passed; DOB switched bumplessly to "
                     f"{result.controller_after['nominal']} + {_ms(result.controller_after['model_delay_s'])} "
                     f"delay, tau {result.controller_after['q_tau_s']:.3f} s")
    return result


async def run_step(vehicle: Vehicle, step: IdentifyStep) -> StepStats:
    """A mission's identify step (``run_mission``): returns the excitation's StepStats.

    An aborted excitation fails the step and the mission when ``on_abort = "fail"``.
    """
    r = await identify_in_flight(vehicle, step.excite_only(), fit=step.fit, apply=step.apply,
                                 n_draws=step.draws, seed=step.seed)
    if r.stats is None or (r.status == "aborted" and step.on_abort == "fail"):
        # no stats: refused before it began (e.g. an amplitude too large for the tilt
        # limit), a configuration error, whatever on_abort says (every run that flew has them)
        raise ExcitationAborted(r.reason)
    return r.stats


# ---------------------------------------------------------------------------------------
# fly --identify
# ---------------------------------------------------------------------------------------


def parse_sets(items: Sequence[str]) -> dict[str, Any]:
    """``["amplitude_deg=3", "axes=roll"]`` → field values (TOML values; bare words are strings)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError("--identify-set", f"{item!r}: use KEY=VALUE, e.g. amplitude_deg=3")
        try:
            out[key] = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = raw.strip()
    return out


def with_identify(mission: Mission, sets: dict[str, Any] | None = None) -> Mission:
    """The mission with an identify step (fit, apply, continue on abort) after its take-off.

    ``sets`` overrides the step's fields (validated as a mission file would be).
    """
    idx = next((i for i, s in enumerate(mission.steps) if isinstance(s, TakeoffStep)), None)
    if idx is None:
        raise ConfigError("--identify", "the mission has no takeoff step to identify after")
    body = {"type": "identify", "fit": True, "apply": True, "on_abort": "continue", **(sets or {})}
    try:
        step = parse_mission({"step": [body]}).steps[0]
    except ConfigError as exc:
        raise ConfigError(f"--identify-set {exc.key_path.split('.', 1)[-1]}", str(exc).split(": ", 1)[-1]) from None
    steps = (*mission.steps[: idx + 1], step, *mission.steps[idx + 1:])
    return Mission(mission.defaults, steps, mission.source)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m hexdob_gcs.flight.autoid``: the fit worker (JSON payload on stdin, result on stdout).

    :func:`_run_worker` starts it with its priority already lowered.
    """
    raw = sys.stdin.buffer.read()
    dump = os.environ.get("HEXDOB_AUTOID_DUMP")
    if dump:  # keep the payload for offline analysis (python -m hexdob_gcs.flight.autoid < FILE)
        with contextlib.suppress(OSError):
            Path(dump).write_bytes(raw)
    out = fit_and_assess(json.loads(raw))
    sys.stdout.write(json.dumps(out, allow_nan=False))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
