"""``hexdob-gcs analyze``: robust stability of the DOB loop (thesis ch. 5, CONTROL.md).

Prints ‖Δ·Q‖∞ for Δ = e^(−s·Td) − 1 over τ and Td, the smallest stable τ (τ_min), the
τ recommended for the margin (smallest τ with ‖Δ·Q‖∞ ≤ margin) and the Q bandwidth.
``--json`` prints one JSON object instead. With ``--model``/``--log``, the τ an identified
model allows over its confidence region. This module parses the options and prints; the
analysis is :func:`hexdob_gcs.control.robust.delay_analysis` and
:func:`hexdob_gcs.identify.recommend.analyze_identified`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.config import (
    ControllerConfig,
    VehicleConfig,
    load_controller_config,
    load_vehicle_config,
)
from hexdob_gcs.control.identify import IdentifyError
from hexdob_gcs.control.lti import TransferFunction
from hexdob_gcs.control.qfilter import q_bandwidth_rad_s
from hexdob_gcs.control.robust import delay_analysis, freq_data_analysis
from hexdob_gcs.control.stability import DEFAULT_DELAY_VARIATION, DEFAULT_MARGIN, outer_loop_tf
from hexdob_gcs.identify.logs import LogError
from hexdob_gcs.identify.pipeline import DEFAULT_DRAWS, identify_logs, outer_from_controller
from hexdob_gcs.identify.recommend import analyze_identified, recommend_settings
from hexdob_gcs.identify.snippet import read_identified
from hexdob_gcs.jsonutil import json_clean
from hexdob_gcs.named_controllers import nominal_from_config

DEFAULT_TAUS_S = (0.04, 0.05, 0.10, 0.25)


class AnalyzeInputError(Exception):
    """A bad --model / --log input: one line for stderr."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``analyze`` subcommand."""
    opt.add_controller_config(parser, flag="--config",
                              help="controller TOML (defaults: configs/controller.toml); repeat to layer files "
                              "(later keys win); supplies delay_s, model_delay_s, the model, q_a0, q_a1, "
                              "hinf_margin unless given below")
    parser.add_argument("--delay-s", type=float, default=None,
                        help="extra inner-loop delay Td (s); default 0.1 or the config's delay_s")
    parser.add_argument("--tau-s", type=float, action="append", default=None,
                        help="Q-filter tau (s) to tabulate; repeatable (default 0.04 0.05 0.10 0.25)")
    parser.add_argument("--q-a0", type=float, default=None, help="Q-filter a0 (default 1)")
    parser.add_argument("--q-a1", type=float, default=None, help="Q-filter a1 (default 2)")
    parser.add_argument("--margin", type=float, default=None,
                        help=f"recommend the smallest tau with ||dQ||inf <= margin (default {DEFAULT_MARGIN})")
    opt.add_vehicle_config(parser, help="vehicle TOML (default configs/vehicle.toml): "
                           "attitude gains and J for the full-loop check")
    parser.add_argument("--delta-file", metavar="CSV",
                        help="measured uncertainty Delta(jw) as CSV rows 'w_rad_s,re,im' or "
                        "'w_rad_s,mag' ('#' comments): adds ||Delta*Q||inf and tau_min for it")
    parser.add_argument("--model", metavar="FILE", default=None,
                        help="identified model: the JSON of `identify --json` or the snippet of "
                        "`identify --write`; adds tau over its confidence region and measured FRF")
    parser.add_argument("--log", metavar="LOG", nargs="+", default=None,
                        help="flight log(s): run `identify` on them first, then as --model")
    opt.add_system_id(parser, help="--log: the vehicle's system id")
    opt.add_seed(parser, default=0, of="the bootstrap (--log)")
    parser.add_argument("--draws", type=int, default=DEFAULT_DRAWS,
                        help=f"--log: bootstrap draws (default {DEFAULT_DRAWS}, as identify and in flight)")
    parser.add_argument("--delay-variation", type=float, default=None, metavar="F",
                        help="the identified model's tau budget for the delay varying in flight (default: "
                             "the one it was identified with, so the tau is identify's)")
    parser.add_argument("--loop-rate", type=float, default=None, metavar="HZ",
                        help="control loop rate for the identified model (default the model's, or 100)")
    opt.add_json(parser, what="the analysis")


def load_delta_csv(path: str) -> tuple[Any, Any]:
    """Read ``w_rad_s,re,im`` or ``w_rad_s,mag`` rows; returns ``(w, delta)`` arrays."""
    try:
        data = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
    except (OSError, ValueError) as exc:
        raise AnalyzeInputError(f"--delta-file {path}: {exc}") from None
    if data.shape[1] == 3:
        return data[:, 0], data[:, 1] + 1j * data[:, 2]
    if data.shape[1] == 2:
        return data[:, 0], data[:, 1]
    raise AnalyzeInputError(f"--delta-file {path}: expected 2 or 3 columns, "
                     f"got {data.shape[1]}")


def _positive(name: str, v: float) -> float:
    if not (math.isfinite(v) and v > 0.0):
        raise AnalyzeInputError(f"{name} must be a positive number, got {v!r}")
    return v


def full_loop_models(vehicle: VehicleConfig, ctrl: ControllerConfig
                     ) -> tuple[TransferFunction, TransferFunction, float]:
    """Λn, the outer-loop O(s) = C(s)/s² and the delay the DOB models (s), as configured."""
    outer = outer_loop_tf(ctrl.mpc_xy_p, ctrl.mpc_xy_vel_p, ctrl.mpc_xy_vel_i,
                          ctrl.mpc_xy_vel_d, ctrl.vel_deriv_lpf_hz)
    return nominal_from_config(vehicle, ctrl).tf, outer, ctrl.model_delay_s


def format_report(res: dict[str, Any]) -> str:
    """Human-readable text of :func:`~hexdob_gcs.control.robust.delay_analysis`'s result."""
    taus = [h["tau_s"] for h in res["hinf"]]
    lines = [
        f"DOB robust stability: ||Delta*Q||inf < 1 with Delta = exp(-s*Td) - 1, "
        f"Q = {res['q_a0']:g} / ((tau s)^2 + {res['q_a1']:g} tau s + {res['q_a0']:g})",
        "",
        "||Delta*Q||inf        " + "".join(f"tau={t:<8.3g}" for t in taus) + "  tau_min",
    ]
    for row in res["table"]:
        mark = " <" if math.isclose(row["delay_s"], res["delay_s"]) else "  "
        cells = "".join(
            f"{n['norm']:<6.3f}{'!' if n['norm'] >= 1.0 else ' '}   " for n in row["norms"]
        )
        lines.append(f"  Td = {row['delay_s']:<6.3g} s{mark}    {cells}  {row['tau_min_s']:.4f} s")
    lines += [
        "  (! = fails the small-gain test; < = the chosen delay)",
        "",
        f"Td = {res['delay_s']:g} s:",
        f"  tau_min         = {res['tau_min_s']:.4f} s   (smallest tau with ||Delta*Q||inf < 1)",
        f"  tau_recommended = {res['tau_recommended_s']:.4f} s   (smallest tau with "
        f"||Delta*Q||inf <= margin {res['margin']:g}; norm there {res['hinf_at_recommended']:.3f})",
        f"  Q bandwidth     = {res['q_bandwidth_rad_s']:.2f} rad/s = {res['q_bandwidth_hz']:.2f} Hz "
        "(-3 dB) at the recommended tau",
    ]
    fl = res.get("full_loop")
    if fl is not None:
        lines += [
            "",
            "With the outer position loop closed (PX4-like cascade of the controller config),",
            "T = (Q + Ln*O)/(1 + Ln*O) replaces Q (Ln*O = inner model x cascade / s^2):",
            "  ||Delta*T||inf  " + "".join(
                f"tau={h['tau_s']:<.3g}: {h['norm']:.3f}{'!' if h['norm'] >= 1.0 else ''}   "
                for h in fl["hinf"]).rstrip(),
            f"  tau_min (full loop) = {fl['tau_min_s']:.4f} s; at the recommended tau "
            f"||Delta*T||inf = {fl['hinf_at_recommended']:.3f}",
        ]
    fd = res.get("freq_data")
    if fd is not None:
        lines += [
            "",
            f"Measured Delta from {fd['file']}:",
            "  ||Delta*Q||inf  " + "".join(
                f"tau={h['tau_s']:<.3g}: {h['norm']:.3f}{'!' if h['norm'] >= 1.0 else ''}   "
                for h in fd["hinf"]).rstrip(),
            f"  tau_min = {fd['tau_min_s']:.4f} s, tau for margin {res['margin']:g} = "
            f"{fd['tau_recommended_s']:.4f} s",
        ]
    lines += [
        "",
        "Why: the margin keeps a factor 1/margin on the small-gain bound for what the pure",
        "delay model leaves out (sampling, the outer position loop, model error); the",
        "thesis's tau = 0.25 s is safe but its DOB bandwidth is "
        f"{q_bandwidth_rad_s(0.25, res['q_a0'], res['q_a1']):.2f} rad/s only.",
    ]
    return "\n".join(lines)


def load_identified(args: argparse.Namespace) -> dict[str, Any]:
    """The identify result of ``--model FILE`` (JSON or snippet) or ``--log LOG…``."""
    if args.log:
        try:
            return identify_logs(args.log, system_id=args.system_id, seed=args.seed,
                                 n_draws=args.draws, loop_rate_hz=args.loop_rate or 100.0,
                                 outer=outer_from_controller(args.config),
                                 delay_variation=(args.delay_variation if args.delay_variation is not None
                                                  else DEFAULT_DELAY_VARIATION))
        except (LogError, IdentifyError) as exc:
            raise AnalyzeInputError(f"--log: {exc}") from None
    try:
        return read_identified(str(args.model))
    except LogError as exc:
        raise AnalyzeInputError(f"--model {exc}") from None


def format_identified(ident: dict[str, Any]) -> str:
    lines = ["", "Identified model (" + ", ".join(str(s) for s in ident["source"]) + "):"]
    for ax, a in ident["axes"].items():
        if a["status"] != "ok":
            lines.append(f"  {ax}: refused: {a['reason']}")
            continue
        m = a["model"]
        params = ", ".join(f"{k} = {v:.4g}" for k, v in m["params"].items())
        lines.append(f"  {ax}: {m['kind']}, Td = {m['delay_s'] * 1e3:.1f} ms, K = {m['gain']:.3f}, {params}; "
                     f"{a['draws']} bootstrap draws")
        for form, label in (("thesis", "thesis form (DOB models no delay)"),
                            ("delayed", "delayed form (DOB models the fitted delay)")):
            t = a["tau"][form]
            cells = "   ".join(f"tau={h['tau_s']:.3g}: {h['norm_region']:.3f}{'!' if h['norm_region'] >= 1 else ''}"
                               for h in a["hinf"][form])
            lines.append(f"    {label}: worst-case ||Delta*Q||inf  {cells}")
            frf = t.get("frf_trusted") or t.get("frf")
            lines.append(f"      tau_min = {t['tau_min_s']:.4f} s, recommended tau = {t['tau_recommended_s']:.3f} s "
                         f"(point {t['point']['tau_recommended_s']:.3f}, region {t['region']['tau_recommended_s']:.3f}"
                         + (f", FRF {frf['tau_recommended_s']:.3f}" if frf else "") + f"; bound by {t['bound_by']})")
    rec = ident.get("recommendation")
    if rec:
        lines.append("  controller: " + ", ".join(f"{k} = {v}" for k, v in rec["controller"].items()))
        diff = ident.get("differs") or {}
        if diff:
            lines.append("  (not identify's answer: " + "; ".join(
                f"{k} {v['asked']} here, {v['identified']} when identified" for k, v in diff.items()) + ")")
        else:
            lines.append("  (the settings the model was identified with: the same answer as identify)")
        if rec.get("no_tau"):
            lines.append(f"  no usable tau: {rec['no_tau']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> ExitCode:
    """Entry point of ``hexdob-gcs analyze``."""
    try:
        return _run(args)
    except AnalyzeInputError as exc:
        print(f"hexdob-gcs analyze: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT


def _run(args: argparse.Namespace) -> ExitCode:
    cfg = load_controller_config(args.config, override_tau=True) if args.config else None
    delay = args.delay_s if args.delay_s is not None else (cfg.analysis_delay_s if cfg else 0.1)
    if not (math.isfinite(delay) and delay >= 0.0):
        raise AnalyzeInputError(f"--delay-s must be >= 0, got {delay!r}")
    a0 = _positive("--q-a0", args.q_a0 if args.q_a0 is not None else (cfg.q_a0 if cfg else 1.0))
    a1 = _positive("--q-a1", args.q_a1 if args.q_a1 is not None else (cfg.q_a1 if cfg else 2.0))
    margin = args.margin if args.margin is not None else (cfg.hinf_margin if cfg else DEFAULT_MARGIN)
    if not (0.0 < margin < 1.0):
        raise AnalyzeInputError(f"--margin must be in (0, 1), got {margin!r}")
    taus = [_positive("--tau-s", t) for t in (args.tau_s or list(DEFAULT_TAUS_S))]
    vehicle = load_vehicle_config(args.vehicle_config)
    models = full_loop_models(vehicle, cfg if cfg is not None else load_controller_config(
        None, override_tau=True))
    ident = None
    if args.model or args.log:
        if args.model and args.log:
            raise AnalyzeInputError("give --model or --log, not both")
        raw = load_identified(args)
        rate = args.loop_rate or float(raw.get("loop_rate_hz", 100.0))
        # the model's own settings unless asked otherwise: the same tau as identify wrote
        own = recommend_settings(raw)
        m_id = margin if args.margin is not None or own["margin"] is None else float(own["margin"])
        a0_id = a0 if args.q_a0 is not None else float(own["q_a0"])
        a1_id = a1 if args.q_a1 is not None else float(own["q_a1"])
        ident = analyze_identified(raw, taus, a0_id, a1_id, m_id, rate, delay_variation=args.delay_variation)
        if args.delay_s is None and ident.get("recommendation"):
            # the pure-delay table at the delay the DOB does not model
            delay = float(ident["recommendation"]["controller"]["delay_s"])
    res = delay_analysis(delay, taus, a0, a1, margin, models)
    if ident is not None:
        res["identified"] = ident
    if args.delta_file:
        w, delta = load_delta_csv(args.delta_file)
        try:
            res["freq_data"] = {"file": args.delta_file, **freq_data_analysis(w, delta, taus, a0, a1, margin)}
        except ValueError as exc:
            raise AnalyzeInputError(f"--delta-file {args.delta_file}: {exc}") from None
    if args.json:
        print(json.dumps(json_clean(res), allow_nan=False))
    else:
        print(format_report(res))
        if ident is not None:
            print(format_identified(ident))
    return ExitCode.OK
