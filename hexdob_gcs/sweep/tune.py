"""``hexdob-gcs tune SPEC.toml``: choose τ and a1 (and optionally the velocity gains) from flights.

The spec's winds, seeds and plant variations (its ``[grid]`` / ``[random]`` axes over
``plant.*`` and ``vehicle.*``) are the *cells*; a candidate controller is flown on all of
them (the ``dob`` controller, in-process, on the sweep machinery) and scored by the 95th
percentile of its RMS error (tracking error on figure-8 paths) over every flight.

Only candidates that keep the robust-stability margin for *every* delay of the spec are
flown: with the unmodelled delay Td = plant attitude delay − the modelled delay,
‖Δ·Q‖∞ ≤ ``margin`` (default the config's ``hinf_margin``) and the full-loop ‖Δ·T‖∞ <
``full_loop_level`` (the position loop closed, ``control/stability.py``).

Search: a coarse grid (τ log-spaced over ``tau_s``, × ``a1``, × velocity gains when
``velocity_gains = true``), then a finer grid around the best. The current config (the
spec's base controller config, its own τ) is flown on the same cells, and the gain is
printed. The chosen config is written as a complete ``[controller]`` TOML usable as
``--controller-config`` (``delay_s`` set to the largest unmodelled delay covered).

``[tune]`` keys (all optional)::

    [tune]
    tau_s = { low = 0.05, high = 0.4 }   # τ search range (s)
    a1 = [1.4, 2.0, 2.8]                 # Q damping coefficients to try
    velocity_gains = false               # also try mpc_xy_vel_p × (0.75, 1, 1.33), mpc_xy_vel_i × (0.5, 1, 2)
    model_delay_s = [0.0, 0.15]          # also choose the delay the DOB models (s; at most the smallest plant delay)
    margin = 0.5                         # ‖ΔQ‖∞ ≤ margin for every delay
    full_loop_level = 1.0                # ‖ΔT‖∞ < this for every delay
    coarse = 6                           # τ points of the coarse pass
    refine = 5                           # τ points of the refine pass
    output = "tuned-controller.toml"     # relative to --out
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hexdob_gcs.config import ControllerConfig, VehicleConfig, load_controller_config
from hexdob_gcs.control.stability import hinf_delay, hinf_delay_full_loop, outer_loop_tf
from hexdob_gcs.named_controllers import nominal_from_config
from hexdob_gcs.schema import ConfigError, from_dict, spec
from hexdob_gcs.sweep.report import p95, record_value
from hexdob_gcs.sweep.spec import Axis, SweepSpec, describe, load_spec
from hexdob_gcs.sweep.store import ResultStore

TUNED_KEYS = ("q_tau_s", "q_a1", "mpc_xy_vel_p", "mpc_xy_vel_i")
VEL_P_FACTORS = (0.75, 1.0, 4.0 / 3.0)
VEL_I_FACTORS = (0.5, 1.0, 2.0)


@dataclass(frozen=True)
class TauRange:
    low: float = field(default=0.05, metadata=spec(0.005, 5.0, "smallest tau tried (s)"))
    high: float = field(default=0.4, metadata=spec(0.005, 5.0, "largest tau tried (s)"))


@dataclass(frozen=True)
class TuneSection:
    """The ``[tune]`` table (see the module docstring)."""

    tau_s: TauRange = field(default_factory=TauRange)
    a1: tuple[float, ...] = field(default=(1.4, 2.0, 2.8), metadata=spec(0.3, 10.0, "Q-filter a1 values"))
    velocity_gains: bool = False
    model_delay_s: tuple[float, ...] = field(default=(), metadata=spec(0.0, 2.0, "modelled delays to try (s)"))
    margin: float | None = field(default=None, metadata=spec(0.0, 0.99, "||dQ||inf limit", lo_open=True))
    full_loop_level: float = field(default=1.0, metadata=spec(0.0, 1.0, "||dT||inf limit", lo_open=True))
    coarse: int = field(default=6, metadata=spec(2, 40, "tau points of the coarse pass"))
    refine: int = field(default=5, metadata=spec(0, 40, "tau points of the refine pass"))
    output: str = "tuned-controller.toml"

    def __post_init__(self) -> None:
        if not self.tau_s.high > self.tau_s.low:
            raise ConfigError("tau_s.high", f"{self.tau_s.high} must be above low = {self.tau_s.low}")
        if not self.a1:
            raise ConfigError("a1", "needs at least one value")


@dataclass(frozen=True)
class Candidate:
    tau_s: float
    a1: float
    vel_p: float
    vel_i: float
    model_delay_s: float = 0.0

    def overrides(self) -> dict[str, float]:
        return {"q_tau_s": self.tau_s, "q_a1": self.a1, "mpc_xy_vel_p": self.vel_p, "mpc_xy_vel_i": self.vel_i,
                "model_delay_s": self.model_delay_s}


def spec_delays(sp: SweepSpec) -> list[float]:
    """The plant attitude delays (s) the spec's flights meet."""
    vals = {float(p["plant.attitude.attitude_delay_s"]) for p in sp.points() if "plant.attitude.attitude_delay_s" in p}
    return sorted(vals) or [float(sp.base_plant["attitude"]["attitude_delay_s"])]


def feasible(c: Candidate, delays_s: list[float], base_ctrl: dict[str, Any], base_vehicle: dict[str, Any],
             margin: float, level: float) -> tuple[bool, float, float]:
    """(ok, worst ‖ΔQ‖∞, worst ‖ΔT‖∞) of a candidate over the delays."""
    ctrl = from_dict(ControllerConfig, {**base_ctrl, **c.overrides(), "q_tau_override": True}, "controller")
    veh = from_dict(VehicleConfig, base_vehicle, "vehicle")
    outer = outer_loop_tf(ctrl.mpc_xy_p, ctrl.mpc_xy_vel_p, ctrl.mpc_xy_vel_i, ctrl.mpc_xy_vel_d, ctrl.vel_deriv_lpf_hz)
    nominal = nominal_from_config(veh, ctrl).tf
    worst_dq = worst_full = 0.0
    for d in delays_s:
        td = max(0.0, d - ctrl.model_delay_s)
        worst_dq = max(worst_dq, hinf_delay(td, c.tau_s, ctrl.q_a0, c.a1, n=1500))
        worst_full = max(worst_full, hinf_delay_full_loop(td, c.tau_s, nominal, outer, ctrl.q_a0, c.a1, n=1500,
                                                          model_delay_s=ctrl.model_delay_s))
    return worst_dq <= margin and worst_full < level, worst_dq, worst_full


def tau_boundary(a1: float, vel_p: float, vel_i: float, delays_s: list[float], base_ctrl: dict[str, Any],
                 base_vehicle: dict[str, Any], margin: float, level: float, lo: float, hi: float,
                 step_s: float = 1e-3, model_delay_s: float = 0.0) -> float | None:
    """Smallest τ in [lo, hi] (to ``step_s``, rounded up) that keeps the margin, or None."""
    def ok(t: float) -> bool:
        return feasible(Candidate(t, a1, vel_p, vel_i, model_delay_s), delays_s, base_ctrl, base_vehicle,
                        margin, level)[0]

    if not ok(hi):
        return None
    if ok(lo):
        return round(lo, 4)
    a, b = lo, hi
    while b - a > step_s:
        m = 0.5 * (a + b)
        a, b = (a, m) if ok(m) else (m, b)
    t = math.ceil(b / step_s - 1e-9) * step_s
    return round(min(t, hi), 4)


def _with_candidates(sp: SweepSpec, cands: list[Candidate]) -> list[Any]:
    """Flights of the spec's cells for each candidate (controller dob, tuned keys set)."""
    flights: list[Any] = []
    sec = dataclasses.replace(sp.section, controllers=("dob",))
    for c in cands:
        axes = [Axis(f"controller.{k}", (v,)) for k, v in c.overrides().items()]
        sub = dataclasses.replace(sp, section=sec, extra_axes=axes)
        flights += sub.flights()
    return flights


def _baseline_flights(sp: SweepSpec) -> list[Any]:
    sec = dataclasses.replace(sp.section, controllers=("dob",))
    return dataclasses.replace(sp, section=sec, extra_axes=[]).flights()


def _score(store: Any, flights: list[Any], metric: str) -> dict[str, float]:
    vals = [record_value(store.records[f.key], metric) if f.key in store.records else math.inf for f in flights]
    finite = all(math.isfinite(v) for v in vals)
    return {"p95": p95(vals), "mean": float(np.mean(vals)) if finite else math.inf,
            "worst": float(max(vals)) if vals else math.nan, "n": len(vals)}


def write_config(path: Path, ctrl: Any, header: list[str]) -> None:
    """A complete ``[controller]`` table of ``ctrl`` (a ControllerConfig), loadable as is."""
    lines = [f"# {h}" for h in header] + ["[controller]"]
    for f in dataclasses.fields(ctrl):
        v = getattr(ctrl, f.name)
        if v is None:
            continue
        if isinstance(v, bool):
            text = "true" if v else "false"
        elif isinstance(v, str):
            text = f'"{v}"'
        elif isinstance(v, float):
            text = repr(round(v, 6))
        else:
            text = repr(v)
        lines.append(f"{f.name} = {text}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


@dataclass
class _Tuning:
    """One ``tune`` of a spec: its cells' delays, the limits, the candidates' checks."""

    sp: SweepSpec
    tune: TuneSection
    delays: list[float]
    margin: float
    models: tuple[float, ...]
    info: dict[Candidate, tuple[float, float]] = field(default_factory=dict)  # (||dQ||, ||dT||)

    @property
    def base(self) -> dict[str, Any]:
        return self.sp.base_ctrl

    def screen(self, cands: list[Candidate]) -> list[Candidate]:
        """The candidates that keep the margin for every delay (each one's norms noted)."""
        ok = []
        for c in cands:
            good, dq, full = feasible(c, self.delays, self.base, self.sp.base_vehicle, self.margin,
                                      self.tune.full_loop_level)
            self.info[c] = (dq, full)
            if good:
                ok.append(c)
        return ok

    def gains(self) -> list[tuple[float, float]]:
        vp0, vi0 = float(self.base["mpc_xy_vel_p"]), float(self.base["mpc_xy_vel_i"])
        if not self.tune.velocity_gains:
            return [(vp0, vi0)]
        return [(vp0 * a, vi0 * b) for a in VEL_P_FACTORS for b in VEL_I_FACTORS]

    def taus(self) -> list[float]:
        return [float(t) for t in np.geomspace(self.tune.tau_s.low, self.tune.tau_s.high, self.tune.coarse)]

    def coarse(self) -> list[Candidate]:
        """The coarse grid, and the smallest τ that keeps the margin per a1 (and gains,
        model): usually where the best is."""
        tune, gains = self.tune, self.gains()
        cands = [Candidate(round(t, 4), a, vp, vi, m) for t in self.taus() for a in tune.a1 for vp, vi in gains
                 for m in self.models]
        for a in tune.a1:
            for vp, vi in gains:
                for m in self.models:
                    tb = tau_boundary(a, vp, vi, self.delays, self.base, self.sp.base_vehicle, self.margin,
                                      tune.full_loop_level, tune.tau_s.low, tune.tau_s.high, model_delay_s=m)
                    if tb is not None:
                        cands.append(Candidate(tb, a, vp, vi, m))
        return list(dict.fromkeys(cands))

    def fine(self, best: Candidate, flown: dict[Candidate, Any]) -> list[Candidate]:
        """The refine pass's grid about ``best`` (τ between its coarse neighbours, a1 half
        way to its neighbours), without what was flown."""
        taus = self.taus()
        i = taus.index(min(taus, key=lambda t: abs(t - best.tau_s)))
        lo, hi = taus[max(i - 1, 0)], taus[min(i + 1, len(taus) - 1)]
        a_sorted = sorted(self.tune.a1)
        j = a_sorted.index(best.a1)
        a_ref = sorted({best.a1, 0.5 * (best.a1 + a_sorted[max(j - 1, 0)]),
                        0.5 * (best.a1 + a_sorted[min(j + 1, len(a_sorted) - 1)])})
        fine = [Candidate(round(float(t), 4), round(a, 4), best.vel_p, best.vel_i, best.model_delay_s)
                for t in np.geomspace(lo, hi, self.tune.refine) for a in a_ref]
        return [c for c in dict.fromkeys(fine) if c not in flown]


def _tuning(sp: SweepSpec) -> _Tuning:
    """The spec's ``[tune]`` checked against its axes and delays."""
    try:
        tune = from_dict(TuneSection, sp.tune, "tune")
    except ConfigError as exc:
        raise ConfigError(exc.key_path, exc.message, sp.source) from None
    tuned_axes = {f"controller.{k}" for k in TUNED_KEYS[:2] + (TUNED_KEYS[2:] if tune.velocity_gains else ())}
    if tune.model_delay_s:
        tuned_axes.add("controller.model_delay_s")
    clash = sorted(tuned_axes & set(sp.axes))
    if clash:
        raise ConfigError(f"grid.{clash[0]}", "is what tune chooses: remove it from the spec's axes", sp.source)
    base = sp.base_ctrl
    margin = tune.margin if tune.margin is not None else float(base["hinf_margin"])
    delays = spec_delays(sp)
    models = tune.model_delay_s or (float(base["model_delay_s"]),)
    for i, m in enumerate(models):
        if m > min(delays) + 1e-9:
            raise ConfigError(f"tune.model_delay_s[{i}]", f"{m} s models more delay than the smallest plant "
                              f"delay of the spec ({min(delays):g} s)", sp.source)
    return _Tuning(sp, tune, delays, margin, models)


def _best(scores: dict[Candidate, dict[str, float]]) -> Candidate:
    return min(scores, key=lambda c: (scores[c]["p95"], scores[c]["mean"]))


#: Flies a list of flights into a store under a label; returns the exit status (0 or 1):
#: the sweep command's (local cluster or a scheduler, progress), given by the command line.
FlyAll = Callable[[list[Any], Any, str], int]


def run(spec_path: str, *, fly: FlyAll, out_dir: Callable[[str], Path], write: str | None = None,
        dry_run: bool = False) -> int:
    """Tune the spec at ``spec_path``: the coarse pass, the refine pass, the ranking (printed)
    and the chosen config (written to ``write``, default ``OUT/[tune].output``); flights are
    flown by ``fly`` into the store at ``out_dir(name)``. Returns 0, or 1 when flights failed."""
    sp = load_spec(spec_path)
    tn = _tuning(sp)
    tune, delays, metric = tn.tune, tn.delays, sp.section.metric
    print(describe(sp).replace(f"{sp.count()} flights", "cells") + "\n  (tune flies the dob controller on every cell)",
          file=sys.stderr)
    print(f"tune: delays {', '.join(f'{d:g}' for d in delays)} s (model delay {tn.base['model_delay_s']:g} s); "
          f"keep ||dQ||inf <= {tn.margin:g} and ||dT||inf < {tune.full_loop_level:g}", file=sys.stderr)
    coarse = tn.coarse()
    coarse_ok = tn.screen(coarse)
    print(f"tune: coarse pass: {len(coarse_ok)} of {len(coarse)} candidates keep the margin", file=sys.stderr)
    if not coarse_ok:
        raise ConfigError("tune.tau_s", f"no candidate in [{tune.tau_s.low}, {tune.tau_s.high}] s keeps the "
                          f"margin for delays up to {max(delays):g} s: raise tau_s.high")
    cells = sp.count() // max(1, len(sp.section.controllers))
    print(f"tune: {cells} cells per candidate; coarse pass + current config = {(len(coarse_ok) + 1) * cells} "
          f"flights, refine pass up to {tune.refine * 3 * cells} more", file=sys.stderr)
    if dry_run:
        print("dry run: nothing flown", file=sys.stderr)
        return 0
    store = ResultStore(out_dir(sp.name + "-tune"))
    base_flights = _baseline_flights(sp)
    by_cand = {c: _with_candidates(sp, [c]) for c in coarse_ok}
    rc = fly(base_flights + [f for fl in by_cand.values() for f in fl], store, "tune coarse")
    scores = {c: _score(store, fl, metric) for c, fl in by_cand.items()}
    best = _best(scores)
    if tune.refine > 0:
        fine_ok = tn.screen(tn.fine(best, scores))
        print(f"tune: refine pass around tau = {best.tau_s:g} s, a1 = {best.a1:g}: {len(fine_ok)} candidates",
              file=sys.stderr)
        by_fine = {c: _with_candidates(sp, [c]) for c in fine_ok}
        rc = max(rc, fly([f for fl in by_fine.values() for f in fl], store, "tune refine"))
        scores.update({c: _score(store, fl, metric) for c, fl in by_fine.items()})
        best = _best(scores)
    store.close()
    cur = _score(store, base_flights, metric)
    gain = _print_ranking(tn, scores, best, cur)
    _write_tuned(spec_path, write, tn, store, scores[best], best, cur, gain)
    return rc


def _print_ranking(tn: _Tuning, scores: dict[Candidate, dict[str, float]], best: Candidate,
                   cur: dict[str, float]) -> float:
    """The twelve best candidates, the current config and the tuned one; the tuned one's
    p95 gain over the current (%)."""
    ranked = sorted(scores, key=lambda c: (scores[c]["p95"], scores[c]["mean"]))
    print("\n  tau_s     a1  vel_p  vel_i  model_s  ||dQ||  ||dT||      p95     mean    worst")
    for c in ranked[:12]:
        s = scores[c]
        dq, full = tn.info[c]
        mark = "  <- chosen" if c == best else ""
        print(f"  {c.tau_s:5.3f}  {c.a1:5.2f}  {c.vel_p:5.2f}  {c.vel_i:5.2f}  {c.model_delay_s:7.3f}  {dq:6.3f}  {full:6.3f}  "
              f"{s['p95']:7.4f}  {s['mean']:7.4f}  {s['worst']:7.4f}{mark}")
    sb = scores[best]
    gain = (1.0 - sb["p95"] / cur["p95"]) * 100.0 if cur["p95"] > 0 and math.isfinite(cur["p95"]) else math.nan
    base_cfg = from_dict(ControllerConfig, {**tn.base}, "controller")
    cur_tau = base_cfg.effective_q_tau_s()
    cur_ok, cur_dq, cur_full = feasible(Candidate(cur_tau, base_cfg.q_a1, base_cfg.mpc_xy_vel_p, base_cfg.mpc_xy_vel_i,
                                                  base_cfg.model_delay_s),
                                        tn.delays, tn.base, tn.sp.base_vehicle, tn.margin, tn.tune.full_loop_level)
    keeps = "keeps" if cur_ok else "does NOT keep"
    print(f"\ncurrent config {keeps} the margin for these delays (||dQ||inf {cur_dq:.3f}, ||dT||inf {cur_full:.3f})")
    print(f"current config (tau = {cur_tau:.3f} s, a1 = {base_cfg.q_a1:g}): p95 {cur['p95']:.4f} m, "
          f"mean {cur['mean']:.4f} m, worst {cur['worst']:.4f} m over {cur['n']} flights")
    gains_text = f", vel_p = {best.vel_p:.3g}, vel_i = {best.vel_i:.3g}" if tn.tune.velocity_gains else ""
    if tn.tune.model_delay_s:
        gains_text += f", model_delay_s = {best.model_delay_s:g}"
    print(f"tuned (tau = {best.tau_s:.3f} s, a1 = {best.a1:g}{gains_text}): p95 {sb['p95']:.4f} m, "
          f"mean {sb['mean']:.4f} m, worst {sb['worst']:.4f} m: p95 {gain:+.1f} % better than current")
    return gain


def _write_tuned(spec_path: str, write: str | None, tn: _Tuning, store: Any, sb: dict[str, float], best: Candidate,
                 cur: dict[str, float], gain: float) -> None:
    """The chosen config: the base with the chosen values and the delay it was checked for."""
    base, delays = tn.base, tn.delays
    td_max = max(0.0, max(delays) - best.model_delay_s)
    out_cfg = from_dict(ControllerConfig, {**base, **best.overrides(), "delay_s": round(td_max, 6),
                                           "hinf_margin": float(base["hinf_margin"]),
                                           # the gains it was chosen with, not a vehicle's own
                                           "position_gains": "config"}, "controller")
    path = Path(write) if write else store.dir / tn.tune.output
    metric = tn.sp.section.metric
    metric_name = "RMS (tracking) error" if metric == "auto" else metric
    dq, full = tn.info[best]
    write_config(path, out_cfg, [
        f"written by hexdob-gcs tune {spec_path}",
        f"chosen over {sb['n']} flights per candidate: p95 {metric_name} {sb['p95']:.4f} m "
        f"(current config {cur['p95']:.4f} m, {gain:+.1f} %)",
        f"for plant delays {', '.join(f'{d:g}' for d in delays)} s: ||dQ||inf <= {dq:.3f}, ||dT||inf <= {full:.3f}",
    ])
    load_controller_config(path)  # it must load as a --controller-config
    print(f"config: {path}")
