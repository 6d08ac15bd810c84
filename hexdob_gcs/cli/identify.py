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

``--json`` prints one object (schema ``hexdob-identify/1``, see
:func:`hexdob_gcs.identify.pipeline.identify_logs`); it is also what ``hexdob-gcs analyze
--model`` reads. ``--write FILE`` writes a TOML snippet
(:func:`hexdob_gcs.identify.snippet.snippet_text`) with ``[controller]`` keys (nominal
model, ``model_delay_s``, ``delay_s`` = the delay uncertainty the DOB does not model,
``q_tau_s``) plus an ``[identify]`` table with the fit and its confidence region (ignored
by the controller, read by ``analyze``). This module only parses the options and prints;
the identification is the library :mod:`hexdob_gcs.identify`.

Exit codes: 0 a model was fitted on every axis asked for; 1 (INCOMPLETE) a report but no
model: an axis asked for was refused (e.g. no excitation on it in a plain hover: the
other axis's model alone is not written) or no τ is stable for the model, with what is
missing and how to fly it on stderr; 2 bad input (no such file, wrong format, no
attitude, no excitation on any axis, gaps, time going backwards), with one line on stderr
naming the problem.

A log that holds identify steps (their ``EXCITE``/``EXC_AXIS`` markers, written by
``fly --identify`` and mission steps ``type = "identify"``) is fitted on those steps
alone, with the manoeuvres at their logged times: the same data, windows, candidates,
bootstrap and τ as the in-flight fit of that flight
(:func:`hexdob_gcs.identify.pipeline.identify_attitude`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.control.identify import IdentifyError
from hexdob_gcs.control.robust import FRF_BOUND_COHERENCE
from hexdob_gcs.control.stability import DEFAULT_DELAY_VARIATION, DEFAULT_MARGIN
from hexdob_gcs.identify.logs import LogError
from hexdob_gcs.identify.pipeline import DEFAULT_DRAWS, identify_logs, outer_from_controller
from hexdob_gcs.identify.result import model_from_dict
from hexdob_gcs.identify.snippet import snippet_text
from hexdob_gcs.jsonutil import json_clean
from hexdob_gcs.progress import Progress
from hexdob_gcs.schema import ConfigError

MODEL_CHOICES = ("auto", "lag", "second-order", "pid")
FRF_TABLE_HZ = (0.2, 0.5, 1.0, 2.0, 3.0, 5.0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``hexdob-gcs identify``."""
    p.add_argument("logs", nargs="+", metavar="LOG", help=".tlog, .ulg or dataflash .bin (several are pooled)")
    p.add_argument("--axis", choices=("roll", "pitch", "both"), default="both")
    p.add_argument("--model", choices=MODEL_CHOICES, default="auto",
                   help="report this model (auto: chosen on held-out manoeuvres); pid = thesis "
                   "eq. 2.18 from --vehicle-config's attitude gains and inertia")
    opt.add_vehicle_config(p, metavar="TOML",
                           help="vehicle config with att_p/i/d_gain and inertia: adds the eq. 2.18 (pid) "
                           "candidate (default for --model pid: configs/vehicle.toml)")
    opt.add_json(p, what="the result")
    p.add_argument("--write", metavar="FILE", default=None,
                   help="write a [controller] TOML snippet for --controller-config")
    p.add_argument("--margin", type=float, default=DEFAULT_MARGIN,
                   help=f"recommend the smallest tau with ||dQ||inf <= margin (default {DEFAULT_MARGIN})")
    p.add_argument("--delay-variation", type=float, default=DEFAULT_DELAY_VARIATION, metavar="F",
                   help="budget tau for the delay varying in flight by F x the fitted delay "
                        f"(default {DEFAULT_DELAY_VARIATION:g}; 0 for a lockstep SITL log, whose chain cannot vary)")
    p.add_argument("--loop-rate", type=float, default=100.0, metavar="HZ",
                   help="control loop rate the model is for (default 100): tau >= 2 periods")
    opt.add_system_id(p, help="the vehicle's MAVLink system id in a .tlog (default: found)")
    opt.add_seed(p, default=0, of="the bootstrap")
    p.add_argument("--draws", type=int, default=DEFAULT_DRAWS,
                   help=f"bootstrap draws (default {DEFAULT_DRAWS}, as in flight)")
    opt.add_controller_config(p, help="controller TOML whose position-loop gains (mpc_xy_*) bound tau with "
                              "the outer loop closed (default configs/controller.toml; in flight the "
                              "controller's own gains, which may be the vehicle's)")
    p.add_argument("--level", type=float, default=0.95, help="interval level (default 0.95)")
    p.add_argument("--plot", metavar="FILE.png", default=None,
                   help="draw each axis's measured and fitted responses: the manoeuvres in time (measured vs "
                        "model) and the frequency response (needs the plot extra: pip install 'hexdob-gcs[plot]')")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")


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


def _log_lines(res: dict[str, Any]) -> list[str]:
    lines = []
    for lg in res["logs"]:
        lines.append(f"{lg['path']} ({lg['format']})")
        lines.append(f"  command:  {lg['command_source']}")
        lines.append(f"  response: {lg['response_source']}")
        if lg.get("send_to_setpoint_s") is not None:
            lines.append(f"  app send -> vehicle setpoint stamp: {lg['send_to_setpoint_s'] * 1e3:.1f} ms")
        lines += [f"  note: {n}" for n in lg.get("notes", [])]
    return lines


def _model_lines(a: dict[str, Any], lvl: float, ax: str) -> list[str]:
    """The model, its parameters with intervals, the selection, excitation and data."""
    m = a["model"]
    lines = [f"{ax}: {m['kind']} model ({lvl:g} % bootstrap intervals, "
             f"{a['bootstrap']['draws'] if a['bootstrap'] else 0} draws)"]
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
    return lines


def _frf_lines(a: dict[str, Any]) -> list[str]:
    """The measured frequency response against the model's at :data:`FRF_TABLE_HZ`."""
    f = a["frf"]
    w = np.asarray(f["omega_rad_s"])
    h = np.asarray(f["re"]) + 1j * np.asarray(f["im"])
    coh = np.asarray(f["coherence"])
    pm = model_from_dict(a["model"])
    band = f["band_rad_s"]
    band_txt = (f"{band[0] / (2 * math.pi):.2f}-{band[1] / (2 * math.pi):.2f} Hz"
                if band[0] is not None and math.isfinite(band[0]) else "none")
    lines = [f"  frequency response (Welch, {f['averages']} averages; coherent band "
             f"gamma^2 >= {f['threshold']:g}: {band_txt}):",
             "      f Hz    |H| dB   phase deg  gamma^2   model |P| dB  phase deg"]
    for fz in FRF_TABLE_HZ:
        k = int(np.argmin(np.abs(w - 2 * math.pi * fz)))
        p = pm.freqresp([w[k]])[0]
        lines.append(f"    {w[k] / (2 * math.pi):6.2f}  {20 * math.log10(max(abs(h[k]), 1e-12)):8.2f}  "
                     f"{math.degrees(np.angle(h[k])):9.1f}  {coh[k]:7.2f}   {20 * math.log10(abs(p)):9.2f}"
                     f"  {math.degrees(np.angle(p)):9.1f}")
    return lines


def _tau_lines(a: dict[str, Any], margin: float) -> list[str]:
    lines = []
    for form, label in (("thesis", "thesis form (DOB models no delay)"),
                        ("delayed", f"delayed form (DOB models Td = {a['model']['delay_s'] * 1e3:.1f} ms)")):
        t = a["tau"][form]
        extra = (f", FRF {t['frf']['tau_recommended_s']:.3f} s (where gamma^2 >= "
                 f"{FRF_BOUND_COHERENCE:g}: {t['frf_trusted']['tau_recommended_s']:.3f} s)"
                 if "frf_trusted" in t else (f", FRF {t['frf']['tau_recommended_s']:.3f} s"
                                             if "frf" in t else ""))
        lines.append(f"  tau for margin {margin:g}, {label}: {t['tau_recommended_s']:.3f} s "
                     f"(point {t['point']['tau_recommended_s']:.3f} s, region "
                     f"{t['region']['tau_recommended_s']:.3f} s{extra}; bound by {t['bound_by']}; "
                     f"tau_min {t['tau_min_s']:.4f} s)")
    return lines


def format_report(res: dict[str, Any]) -> str:
    """Human-readable text of :func:`~hexdob_gcs.identify.pipeline.identify_logs`'s result."""
    lines = _log_lines(res)
    lvl = 100 * res["level"]
    for ax, a in res["axes"].items():
        lines.append("")
        if a["status"] != "ok":
            lines.append(f"{ax}: REFUSED ({a['problem']}): {a['reason']}")
            continue
        lines += _model_lines(a, lvl, ax) + _frf_lines(a) + _tau_lines(a, res["margin"])
    rec = res.get("recommendation")
    if rec:
        c = rec["controller"]
        lines += ["", f"controller (one model for both axes, nominal from {rec['axis']}): "
                  + ", ".join(f"{k} = {v}" for k, v in c.items())]
        lines += [f"  note: {n}" for n in rec["notes"]]
    if "run_time_s" in res:
        lines.append(f"(identified in {res['run_time_s']:.1f} s)")
    return "\n".join(lines)


HOW_TO_EXCITE = ("fly the excitation step: `hexdob-gcs fly MISSION --identify` (or a mission step "
                 "type = \"identify\"), which flies doublets on roll, then pitch, and logs when")


def incomplete_reason(res: dict[str, Any]) -> str:
    """Why the result is not a model to fly ("" when it is): an axis asked for was refused
    (the other's model alone says nothing of it), or no τ is stable for the model."""
    why = []
    for ax, a in res["axes"].items():
        if a.get("status") == "ok":
            continue
        if a.get("problem") == "margin":
            why.append(f"{ax}: {a.get('reason')}")
        else:
            why.append(f"{ax} was refused ({a.get('problem')}): {a.get('reason')}")
    rec = res.get("recommendation") or {}
    if rec.get("no_tau"):
        why.append(f"the model fitted, but {rec['no_tau']}")
    if not why:
        return ""
    if any(a.get("problem") in ("excitation", "short") for a in res["axes"].values()):
        why.append(HOW_TO_EXCITE)
    return "; ".join(why)


def _bad_option(args: argparse.Namespace) -> str:
    """The first option out of range, as the line to print ("" when all are good)."""
    if not (0.0 < args.margin < 1.0):
        return f"--margin must be in (0, 1), got {args.margin!r}"
    if not (math.isfinite(args.loop_rate) and args.loop_rate > 0):
        return f"--loop-rate must be a positive number of Hz, got {args.loop_rate!r}"
    if not (math.isfinite(args.delay_variation) and 0.0 <= args.delay_variation <= 10.0):
        return (f"--delay-variation must be a fraction in [0, 10] (1: the delay may double), "
                f"got {args.delay_variation!r}")
    if args.draws < 20:
        return f"--draws must be at least 20 for percentile intervals, got {args.draws}"
    if not (0.5 <= args.level < 1.0):
        return f"--level must be in [0.5, 1), got {args.level!r}"
    return ""


def _plot_problem(path: str) -> str:
    """Why ``--plot`` cannot be drawn, before the fit ("" when it can)."""
    from hexdob_gcs import plots

    why = plots.unwritable(path)
    if why:
        return f"--plot {path}: {why}"
    try:
        plots.pyplot()
    except plots.PlotUnavailable as exc:
        return f"--plot: {exc}"
    return ""


def _draw(res: dict[str, Any], fits: dict[str, Any], path: str) -> str:
    """Draw the figure (``plot: PATH`` on stderr); the error line, or ""."""
    from hexdob_gcs import plots

    try:
        out = plots.identify_figure(res, fits, path)
    except plots.PlotUnavailable as exc:
        return f"--plot: {exc}"
    except ValueError as exc:
        return f"--plot {path}: {exc}"
    except OSError as exc:
        return f"--plot {path}: {exc.strerror or exc}"
    print(f"plot: {out}", file=sys.stderr)
    return ""


def _fit(args: argparse.Namespace, outer: list[float]) -> tuple[dict[str, Any], dict[str, Any]] | str:
    """Read and fit with the progress on stderr: (result, the axes' fits), or the error line."""
    fits: dict[str, Any] = {}
    bar = Progress(0, enabled=not args.no_progress)
    try:
        res = identify_logs(args.logs, axis=args.axis, model=args.model, margin=args.margin,
                            loop_rate_hz=args.loop_rate, system_id=args.system_id, seed=args.seed,
                            n_draws=args.draws, level=args.level, vehicle_config=args.vehicle_config,
                            delay_variation=args.delay_variation, outer=outer, progress=bar, fits=fits)
    except LogError as exc:
        bar.close()
        return str(exc)
    except IdentifyError as exc:
        bar.close()
        return f"{', '.join(args.logs)}: {exc}"
    bar.done()
    return res, fits


def run(args: argparse.Namespace) -> ExitCode:
    """Entry point of ``hexdob-gcs identify``."""
    def fail(msg: str) -> ExitCode:
        print(f"hexdob-gcs identify: {msg}", file=sys.stderr)
        return ExitCode.BAD_INPUT

    bad = _bad_option(args)
    if bad:
        return fail(bad)
    try:
        outer = outer_from_controller(args.controller_config)
    except (ConfigError, OSError, ValueError) as exc:
        return fail(f"--controller-config: {exc}")
    if args.plot:
        why = _plot_problem(args.plot)
        if why:
            return fail(why)
    fitted = _fit(args, outer)
    if isinstance(fitted, str):
        return fail(fitted)
    res, fits = fitted
    if args.plot:
        drawn = _draw(res, fits, args.plot)
        if drawn:
            return fail(drawn)
    missing = incomplete_reason(res)
    if missing:
        # a model from part of the axes asked for (or with no usable tau) is not one to fly
        if args.json:
            print(json.dumps(json_clean({**res, "incomplete": missing}), allow_nan=False))
        else:
            print(format_report(res))
        print(f"hexdob-gcs identify: no model written: {missing}", file=sys.stderr)
        return ExitCode.INCOMPLETE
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
    return ExitCode.OK
