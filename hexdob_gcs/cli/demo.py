"""`hexdob-gcs demo`: the bundled SITL in wind, flown with the DOB, in the console.

Starts ``hexdob-sitl`` (``sitl.launcher.SitlProcess``) on ephemeral loopback ports in a
windy scenario (default ``thesis-sines``), connects the console to it, takes off to
2 m and holds with the DOB on. Press ``d`` to switch the DOB off and watch the vehicle
drift with the wind; press it again to see it come back.

``--headless`` flies the same flight without the screen: take off, hold with the DOB
on, then with it off, then land, and print the horizontal error of each phase, the
estimate against the SITL's true disturbance, and the control loop's timing.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hexdob_gcs.cli import exits
from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.console import report_exit
from hexdob_gcs.cli.exits import ExitCode

SETTLE_S = 3.0  # skip this much of each phase: the transient after a DOB switch


@dataclass
class PhaseStats:
    """Errors collected over one phase (vehicle time; m and m/s²)."""

    name: str
    t0_s: float = math.nan
    sq_err_m2: float = 0.0
    max_err_m: float = 0.0
    sq_dhat_err: float = 0.0
    n: int = 0
    n_truth: int = 0
    samples: list[float] = field(default_factory=list)

    def add(self, t_s: float, err_m: float, dhat_err: float | None) -> None:
        if not math.isfinite(self.t0_s):
            self.t0_s = t_s
        if t_s - self.t0_s < SETTLE_S:
            return
        self.n += 1
        self.sq_err_m2 += err_m * err_m
        self.max_err_m = max(self.max_err_m, err_m)
        if dhat_err is not None:
            self.n_truth += 1
            self.sq_dhat_err += dhat_err * dhat_err

    def summary(self) -> dict[str, float | int | str]:
        return {
            "phase": self.name,
            "samples": self.n,
            "rms_err_m": math.sqrt(self.sq_err_m2 / self.n) if self.n else math.nan,
            "max_err_m": self.max_err_m if self.n else math.nan,
            "rms_dhat_minus_true_m_s2": math.sqrt(self.sq_dhat_err / self.n_truth) if self.n_truth else math.nan,
        }


class _Collector:
    """Sample listener (control thread): per-phase horizontal error and d̂ error."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.phase: PhaseStats | None = None
        self.phases: list[PhaseStats] = []

    def start(self, name: str) -> None:
        with self.lock:
            self.phase = PhaseStats(name)
            self.phases.append(self.phase)

    def stop(self) -> None:
        with self.lock:
            self.phase = None

    def __call__(self, s: Any) -> None:
        ph = self.phase
        if ph is None or s.state is None or s.diag is None or not math.isfinite(s.t_s):
            return
        p, sp = s.state.position_ned_m, s.setpoint.position_ned_m
        err = math.hypot(p[0] - sp[0], p[1] - sp[1])
        dh = None
        if s.truth is not None:
            tr = s.truth.accel_ned_m_s2
            dh = math.hypot(s.diag.d_hat_m_s2[0] - tr[0], s.diag.d_hat_m_s2[1] - tr[1])
        ph.add(s.t_s, err, dh)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    opt.add_sitl_wind(parser, flag="--wind", default="thesis-sines",
                      help="wind scenario name (configs/wind/) or TOML file; default %(default)s")
    opt.add_seed(parser, default=1, of="the SITL's random draws")
    parser.add_argument("--headless", action="store_true",
                        help="fly without the screen and print a summary")
    parser.add_argument("--duration-s", type=float, default=None,
                        help="headless: seconds of hold (half DOB on, half off; default 40); "
                             "console: quit after this many seconds (default: until q)")
    parser.add_argument("--alt-m", type=float, default=2.0, help="take-off height (m)")
    opt.add_backend(parser)
    opt.add_controller(parser)
    opt.add_sitl_speed(parser, default=1.0, help="SITL clock speed-up (headless runs may use >1)")
    opt.add_lockstep(parser, negatable=False,
                     help="SITL in lockstep: the plant steps once per target (CI, slow machines)")
    opt.add_autopilot(parser, default="px4", help="the SITL's MAVLink face")
    opt.add_screen(parser)
    opt.add_json(parser, what="the headless summary")


def _live_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    sitl_kwargs: dict[str, Any] = {"wind": args.wind, "seed": args.seed, "speed": args.speed,
                                   "autopilot": args.autopilot,
                                   "lockstep": bool(getattr(args, "lockstep", False))}
    # lockstep: the plant waits for our targets, so time is the vehicle's
    clock = "lockstep" if sitl_kwargs["lockstep"] else "auto"
    return {"backend": args.backend, "controller": args.controller, "rate_hz": args.rate_hz,
            "clock": clock, "sitl": sitl_kwargs, "log_dir": args.log_dir}


#: Default hold of the headless demo (vehicle time, s): half with the DOB on, half off.
HEADLESS_HOLD_S = 40.0


def run_headless(args: argparse.Namespace, say: Callable[[str], None] = lambda text: None) -> dict[str, Any]:
    """Take off, hold DOB on, hold DOB off, land; return the summary (also for tests).

    ``say`` gets one line at the start of each phase (what the demo waits for)."""
    from hexdob_gcs.tui.live import LiveBackend

    backend = LiveBackend(**_live_kwargs(args))
    duration = HEADLESS_HOLD_S if args.duration_s is None else float(args.duration_s)
    if duration <= 2 * SETTLE_S:
        raise ValueError(f"--duration-s {duration:g} too short; use > {2 * SETTLE_S:g} s")
    collector = _Collector()
    result: dict[str, Any] = {"wind": args.wind, "seed": args.seed, "controller": args.controller,
                              "backend": args.backend}
    say(f"starting the bundled SITL (wind {args.wind}, seed {args.seed}) and waiting for its vehicle…")
    backend.start_blocking(timeout_s=60.0)
    try:
        backend.loop.add_sample_listener(collector)
        timeout = 60.0 + 5.0 * duration / max(args.speed, 0.1)
        say(f"taking off to {args.alt_m:g} m…")
        backend.call_blocking(lambda: backend.act_takeoff(args.alt_m), timeout_s=30.0)
        backend.call_blocking(lambda: backend.wait_activity("holding", 60.0), timeout_s=timeout)
        has_dob = bool(getattr(backend.controller, "has_dob", False))
        phases = [("dob on", True), ("dob off", False)] if has_dob else [(args.controller, None)]
        phase_s = duration / len(phases)
        for name, dob in phases:
            say(f"holding {phase_s:g} s of vehicle time with {_phase_words(name, dob)}…")
            if dob is not None:
                backend.call_blocking(functools.partial(backend.act_set_dob, dob), timeout_s=10.0)
            collector.start(name)
            backend.call_blocking(lambda: backend.hold_for(phase_s), timeout_s=timeout)
            collector.stop()
        if has_dob:
            backend.call_blocking(lambda: backend.act_set_dob(True), timeout_s=10.0)
        say("landing (until the vehicle disarms)…")
        backend.call_blocking(lambda: backend.vehicle.land(), timeout_s=timeout)
        result["phases"] = [p.summary() for p in collector.phases]
        result["final_mode"] = backend.link.snapshot.status.mode.value
        result["armed"] = backend.link.snapshot.status.armed
    finally:
        backend.close_blocking()
    s = backend.final_stats or {}
    # controller_period_s: the rate the loop ran at (the vehicle's stream), for clock_text
    result["loop"] = {k: s.get(k) for k in ("clock", "rate_hz", "controller_period_s", "sent", "missed_deadlines",
                                            "jitter_ms", "latency_ms", "watchdog_hold_events")}
    return result


def _phase_words(name: str, dob: bool | None) -> str:
    return name if dob is None else f"the DOB {'on' if dob else 'off'}"


def _print_summary(res: dict[str, Any]) -> None:
    print(f"hexdob-gcs demo (headless): wind {res['wind']}, seed {res['seed']}, "
          f"controller {res['controller']}, {res['backend']}")
    print(f"  {'phase':<10} {'rms err m':>10} {'max err m':>10} {'|d̂-true| rms':>14}")
    for p in res["phases"]:
        print(f"  {p['phase']:<10} {p['rms_err_m']:>10.3f} {p['max_err_m']:>10.3f} "
              f"{p['rms_dhat_minus_true_m_s2']:>14.3f}")
    on = next((p for p in res["phases"] if p["phase"] == "dob on"), None)
    off = next((p for p in res["phases"] if p["phase"] == "dob off"), None)
    if on and off and on["rms_err_m"] > 0:
        print(f"  DOB reduces the RMS horizontal error {off['rms_err_m'] / on['rms_err_m']:.1f}×")
    lp = res["loop"]
    if lp.get("jitter_ms"):
        from hexdob_gcs.flight.loop import clock_text

        j, lat = lp["jitter_ms"], lp["latency_ms"]
        print(f"  loop: {clock_text(lp)}, {lp['sent']} sent, missed "
              f"{lp['missed_deadlines']}, jitter p99 {j['p99']:.2f} ms, latency p99 {lat['p99']:.2f} ms")
    print(f"  landed: mode {res['final_mode']}, armed {res['armed']}")


def problem(args: argparse.Namespace) -> str:
    """What refuses the demo before the SITL starts ("" if nothing): a typo is exit 2."""
    if args.headless and args.duration_s is not None and args.duration_s <= 2 * SETTLE_S:
        return f"--duration-s {args.duration_s:g} too short; use > {2 * SETTLE_S:g} s"
    if args.duration_s is not None and not args.duration_s > 0:
        return f"--duration-s {args.duration_s:g}: give a time in seconds above 0"
    return opt.sitl_wind_problem("--wind", args.wind) or opt.refresh_problem(args)


def run(args: argparse.Namespace) -> ExitCode:
    refused = problem(args)
    if refused:
        print(f"hexdob-gcs demo: {refused}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    if args.headless:
        return _run_headless(args)

    from hexdob_gcs.tui.app import ConsoleApp
    from hexdob_gcs.tui.proc import ProcessBackend

    # the SITL, the link and the control loop live in a child process (see tui/proc.py)
    backend = ProcessBackend(publish_hz=args.refresh_hz, **_live_kwargs(args))
    app = ConsoleApp(backend, refresh_hz=args.refresh_hz, takeoff_alt_m=args.alt_m,
                     autostart="takeoff", duration_s=args.duration_s)
    app.run()
    return report_exit("demo", app, backend)


def _run_headless(args: argparse.Namespace) -> ExitCode:
    from hexdob_gcs.link.base import LinkError
    from hexdob_gcs.schema import ConfigError
    from hexdob_gcs.tui.backend import ActionRefused

    def say(text: str) -> None:
        if not args.json:
            print(f"demo: {text}", file=sys.stderr, flush=True)

    try:
        res = run_headless(args, say)
    except (LinkError, ConfigError, ActionRefused, OSError, RuntimeError, TimeoutError) as exc:
        code, text = exits.for_start(exc)
        print(f"hexdob-gcs demo: {text}", file=sys.stderr)
        return code
    if args.json:
        print(json.dumps(res, indent=2, default=str))
    else:
        _print_summary(res)
    return ExitCode.OK
