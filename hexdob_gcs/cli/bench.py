"""``hexdob-gcs bench``: the wind-rejection suite against peer controllers, and compute figures.

Examples::

    hexdob-gcs bench                                   # public suite x 5 controllers, 1 seed
    hexdob-gcs bench --scenario thesis-sines --controller dob,pid --seeds 3 --json out/b.json
    hexdob-gcs bench --duration 20 --plot out/bench/plots
    hexdob-gcs bench --compute --soak-s 600 --json out/bench/compute.json
    hexdob-gcs bench --peer ardupilot --seeds 1 --json out/bench/peer.json --md out/bench/peer.md

Each run flies a fresh SITL in lockstep over MAVLink (pymavlink backend); every
controller of a scenario sees the same seed. The JSON schema is in
:mod:`hexdob_gcs.bench.report`.
"""

from __future__ import annotations

import argparse
import asyncio
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.progress import Progress
from hexdob_gcs.schema import ConfigError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", action="append", metavar="NAME|FILE",
                   help="scenario name (configs/bench/NAME.toml) or file; repeatable, "
                        "comma-separated allowed (default: the public suite)")
    opt.add_controller(p, several=True, help="controllers, comma-separated and/or repeated "
                                              "(default dob,dob-thesis,pid,pid-noi,oracle; also dob-off)")
    p.add_argument("--seeds", type=int, default=1, metavar="N", help="seeds per scenario (default 1)")
    p.add_argument("--seed-base", type=int, default=0, metavar="S", help="first seed (default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="recorded flight per run in simulated seconds (default: the scenario's)")
    opt.add_json_file(p, what="the report")
    p.add_argument("--md", metavar="PATH", help="write the table and goals as Markdown here")
    p.add_argument("--plot", metavar="DIR", help="draw thesis Figs. 6.2, 6.3, 7.2, 7.3 (PNG) here")
    p.add_argument("--traces", metavar="DIR", help="save every run's trace as .npz here")
    opt.add_backend(p, choices=("pymavlink",),
                    help="link backend of the suite runs: pymavlink (MAVSDK re-sends setpoints "
                         "by itself at 20 Hz, which would step a lockstep plant; it is measured "
                         "in --compute, in real time)")
    opt.add_vehicle_config(p)
    opt.add_controller_config(p, help="controller TOML (default configs/controller.toml); repeatable: later "
                                      "files override earlier keys (e.g. configs/controller.toml, then a model "
                                      "snippet)")
    opt.add_sitl_args(p, help="extra argument for every SITL, e.g. --sitl-arg=--attitude-delay-s=0.05 "
                              "or --sitl-arg=--config=FILE (repeatable; for what-if runs)")
    p.add_argument("--run-timeout", type=float, default=None, metavar="S", help="wall-time limit per run")
    _add_compute_arguments(p)
    _add_peer_arguments(p)
    _add_app_loss_arguments(p)
    _add_link_fault_arguments(p)


def _add_compute_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("compute figures (--compute)")
    g.add_argument("--compute", action="store_true",
                   help="measure loop timing (telemetry -> target latency, jitter, states used twice), CPU "
                        "and memory against the bundled SITL, ArduPilot's and PX4's SITLs in real time, "
                        "SITL speed, and a lockstep soak, instead of the wind suite")
    g.add_argument("--compute-targets", default="sitl,ardupilot,px4", metavar="LIST",
                   help="vehicles of the real-time cases: sitl (bundled), ardupilot, px4 (default all; a "
                        "peer whose binary is absent is skipped with the reason)")
    g.add_argument("--compute-clocks", default="auto", metavar="LIST",
                   help="loop clocks to measure (default auto = telemetry against a real-time vehicle; "
                        "also monotonic, telemetry)")
    g.add_argument("--compute-placement", default="shared", metavar="LIST",
                   help="where the app and the simulator run: pinned (the simulator on one CPU, the app on the "
                        "others, as a vehicle on its own computer), shared (wherever the scheduler puts them); "
                        "default shared; pinned,shared runs each case once per placement")
    g.add_argument("--compute-sim-nice", type=int, default=0, metavar="N",
                   help="run the simulators at this nice value (a separate computer on real hardware; on a "
                        "shared machine the simulator woken by each target preempts the app in its send)")
    g.add_argument("--compute-forward", type=int, default=0, metavar="N",
                   help="attach N forward endpoints (fly --forward udpout:...) to every pymavlink case, each "
                        "read by a ground-station stand-in process sending a heartbeat a second (default 0)")
    g.add_argument("--rates", default="100,250", help="loop rates in Hz against the bundled SITL (default 100,250)")
    g.add_argument("--backends", default="pymavlink,mavsdk",
                   help="backends (default pymavlink,mavsdk; ArduPilot is flown with pymavlink only)")
    g.add_argument("--compute-s", type=float, default=20.0, metavar="S",
                   help="real-time hold per (rate, backend) case (default 20 s)")
    g.add_argument("--soak-s", type=float, default=3600.0, metavar="S",
                   help="simulated length of the lockstep soak flight (default 3600 s; 0 = skip)")


def _add_peer_arguments(p: argparse.ArgumentParser) -> None:
    pg = p.add_argument_group("against a real autopilot (--peer; hexdob_gcs/bench/peer.py)")
    pg.add_argument("--peer", metavar="AUTOPILOT", choices=("ardupilot",),
                    help="fly the scenarios ArduPilot's SITL can express (default steady-5, dryden-light, sine-5-3, "
                         "gust-1cos) on its own hexa, rows dob, pid and ardupilot (its own GUIDED position hold); "
                         "errors from the EKF and from the simulator's truth")
    pg.add_argument("--peer-speedup", type=float, default=5.0, metavar="K",
                    help="ArduPilot's --speedup for --peer (default 5; real-time paced, not lockstep)")
    pg.add_argument("--peer-stream-hz", type=float, default=100.0, metavar="HZ",
                    help="state stream rate asked of ArduPilot, in its simulated time (default 100, "
                         "the app's own for fly and identify)")


def _add_app_loss_arguments(p: argparse.ArgumentParser) -> None:
    al = p.add_argument_group("when the app is gone (--app-loss; hexdob_gcs/bench/apploss.py)")
    al.add_argument("--app-loss", metavar="PEER[,PEER]",
                    help="ardupilot, px4: fly 'hexdob-gcs fly --configure-failsafe' against the peer's own SITL, make "
                         "the app go away in its hold (--app-loss-cases: kill = SIGKILL, blackout = the link cut "
                         "for good, sigint = Ctrl-C) and record what the vehicle does on its own; table and goals")
    al.add_argument("--app-loss-cases", default="kill,blackout,sigint", metavar="LIST")
    al.add_argument("--app-loss-wind", default="steady-5", metavar="WIND",
                    help="a wind the peers can fly (default steady-5; PX4 takes steady winds only)")
    al.add_argument("--app-loss-event-s", type=float, default=25.0, metavar="S",
                    help="vehicle time into the hold at which the app goes (default 25 s)")
    al.add_argument("--app-loss-observe-s", type=float, default=60.0, metavar="S",
                    help="vehicle time observed after it (default 60 s)")
    al.add_argument("--app-loss-fly-args", default="", metavar="'ARGS'",
                    help="more arguments for 'hexdob-gcs fly', one string (e.g. \"--controller-config A.toml\")")


def _add_link_fault_arguments(p: argparse.ArgumentParser) -> None:
    lf = p.add_argument_group("link faults (--link-faults; hexdob_gcs/bench/linkfaults.py)")
    lf.add_argument("--link-faults", metavar="PROFILE[,PROFILE...]",
                    help="fly the scenario (default thesis-sines) through the fault proxy with each profile "
                         "(configs/link-faults/: clean, loss10, loss30, loss30-jitter, blackout2, ... or a TOML "
                         "file) for each controller (default dob,pid) and seed; table of hover RMS and max")
    lf.add_argument("--link-clock", default="lockstep", choices=("lockstep", "realtime"),
                    help="lockstep (default, repeatable): the plant waits for the link, faults cost wall time "
                         "and only a blackout reaches the physics; realtime: the SITL at wall speed, loss and "
                         "delay act on the physics (figures depend on the machine's load)")
    lf.add_argument("--soak", action="store_true",
                    help="with --link-faults PROFILE: one lockstep hover of --soak-s simulated seconds through "
                         "the proxy (memory of app, proxy and SITL, stalls, double stepping) instead of the table")


def _split(values: list[str] | None) -> list[str]:
    out: list[str] = []
    for v in values or []:
        out += [x.strip() for x in v.split(",") if x.strip()]
    return out


def run_work(spec: Any) -> float:
    """A run's length for the time left: its simulated seconds (take-off and record)."""
    return float(spec.scenario.takeoff_s + spec.scenario.duration_s)


def _configs(args: argparse.Namespace) -> tuple[Any, Any]:
    """Load (validate) the configs before anything flies: a bad file is one clear error."""
    from hexdob_gcs.config import load_controller_config, load_vehicle_config

    return load_vehicle_config(args.vehicle_config), load_controller_config(args.controller_config)


async def _suite(args: argparse.Namespace) -> dict[str, Any]:
    """The wind suite: choose, fly every run (a failed run is a record, not the end), report."""
    from hexdob_gcs.bench import report
    from hexdob_gcs.bench.runs import LOCKSTEP_PERIOD_S, RunSpec

    scenarios, controllers, seeds = _suite_choice(args)
    plan = [RunSpec(s, c, seed) for s in scenarios for seed in seeds for c in controllers]
    extra = _plot_runs(args, scenarios, plan, seeds[0]) if args.plot else []
    runs, keep = await _fly_suite(args, plan, extra, seeds[0])
    config = {
        "scenarios": [s.name for s in scenarios],
        "controllers": controllers,
        "seeds": seeds,
        "duration_s": args.duration,
        "backend": args.backend,
        "sitl_args": list(args.sitl_arg),
        "controller_config": args.controller_config,
        "lockstep": True,
        "lockstep_period_s": LOCKSTEP_PERIOD_S,
        "git": args._git_sha,
    }
    cmd = "hexdob-gcs bench " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if len(sys.argv) > 1 else "hexdob-gcs bench"
    doc = report.build_report(runs, config, cmd)
    if args.plot:
        doc["plots"] = _draw_plots(Path(args.plot), keep)
    return doc


def _suite_choice(args: argparse.Namespace) -> tuple[list[Any], list[str], list[int]]:
    """(scenarios, controllers, seeds) of the suite, checked before anything flies."""
    from hexdob_gcs.bench.runs import CONTROLLERS, check_controllers, check_plan
    from hexdob_gcs.bench.scenarios import load_suite

    scenarios = [s.with_duration(args.duration) for s in load_suite(_split(args.scenario) or None)]
    for s in scenarios:
        check_plan(s)
    controllers = check_controllers(_split(args.controller) or list(CONTROLLERS))
    if args.seeds < 1:
        raise ConfigError("--seeds", f"must be at least 1, got {args.seeds}")
    seeds = list(range(args.seed_base, args.seed_base + args.seeds))
    _configs(args)
    return scenarios, controllers, seeds


def _plot_runs(args: argparse.Namespace, scenarios: list[Any], plan: list[Any], seed: int) -> list[tuple[str, Any]]:
    """The runs ``--plot`` needs besides the plan, tagged: the sines without and with the
    DOB, the tether pull with the DOB switched on half-way."""
    from hexdob_gcs.bench.runs import RunSpec
    from hexdob_gcs.bench.scenarios import load_scenario

    sines = next((s for s in scenarios if s.name == "thesis-sines"), None) or \
        load_scenario("thesis-sines").with_duration(args.duration)
    tether = next((s for s in scenarios if s.name == "tether-pull"), None) or \
        load_scenario("tether-pull").with_duration(args.duration)
    extra = [("sines_no_dob", RunSpec(sines, "dob-off", seed))]
    if not any(p.scenario.name == "thesis-sines" and p.controller == "dob" and p.seed == seed for p in plan):
        extra.append(("sines_dob", RunSpec(sines, "dob", seed)))
    extra.append(("toggle", RunSpec(tether, "dob", seed, dob_on_at_s=0.5 * tether.duration_s)))
    return extra


async def _fly_suite(args: argparse.Namespace, plan: list[Any], extra: list[tuple[str, Any]],
                     seed0: int) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Fly the plan (records) and the plot runs (traces only); (records, kept traces)."""
    specs = list(plan) + [p for _, p in extra]
    prog = Progress(len(specs), total_work=sum(run_work(p) for p in specs))
    runs: list[dict[str, Any]] = []
    keep: dict[str, Any] = {}
    traces_dir = Path(args.traces) if args.traces else None
    if traces_dir:
        traces_dir.mkdir(parents=True, exist_ok=True)
    for tag, spec in [(None, p) for p in plan] + [(t, p) for t, p in extra]:
        res = await _fly_run(args, spec, tag, prog, runs)
        if res is None:
            continue
        if traces_dir:
            res.trace.save(str(traces_dir / f"{spec.scenario.name}_{spec.controller}_{spec.seed}{'_' + tag if tag else ''}.npz"))
        if spec.seed == seed0:
            if tag:
                keep[tag] = res.trace
            elif spec.scenario.name == "thesis-sines" and spec.controller == "dob":
                keep["sines_dob"] = res.trace
    prog.done()
    return runs, keep


async def _fly_run(args: argparse.Namespace, spec: Any, tag: str | None, prog: Progress,
                   runs: list[dict[str, Any]]) -> Any:
    """Fly one run; a run of the plan (``tag`` None) appends its record to ``runs``.
    Returns the result, or None when the run failed (its record says why)."""
    from hexdob_gcs.bench import report
    from hexdob_gcs.bench.runs import fly

    label = f"{spec.scenario.name} {spec.controller} seed {spec.seed}" + (f" ({tag})" if tag else "")
    prog.start(label, work=run_work(spec))
    t0 = time.monotonic()
    try:
        res = await fly(spec, backend=args.backend, timeout_s=args.run_timeout,
                        vehicle_config=args.vehicle_config, controller_config=args.controller_config,
                        sitl_args=list(args.sitl_arg))
    except Exception as exc:  # a failed run is a record, not the end of the bench
        err = f"{type(exc).__name__}: {exc}"
        if tag is None:
            runs.append(report.run_record(spec.scenario.name, spec.controller, spec.seed, None,
                                          tracking=spec.scenario.tracking, sim_s=0.0,
                                          wall_s=time.monotonic() - t0, error=err))
        prog.message(f"bench: {label} failed: {err}")
        prog.advance("FAILED")
        return None
    m = res.metrics
    if tag is None:
        rec = report.run_record(spec.scenario.name, spec.controller, spec.seed, m.as_dict(),
                                tracking=spec.scenario.tracking, sim_s=res.sim_s, wall_s=res.wall_s)
        rec["lockstep_resends_dropped"] = res.resends_dropped
        rec["loop"] = res.loop_stats
        rec["landed"] = res.landed
        if res.land_error:
            rec["land_error"] = res.land_error
            prog.message(f"bench: {label}: the landing after the record failed: {res.land_error}")
        runs.append(rec)
    prim = m.track_mean_3d_m if spec.scenario.tracking else m.rms_xy_m
    prog.advance(f"{prim:.3f} m ({res.sim_s / max(res.wall_s, 1e-9):.1f}x)")
    return res


def _draw_plots(out: Path, keep: dict[str, Any]) -> list[str]:
    """Thesis Figs. 6.2, 6.3, 7.2, 7.3 from the kept traces; [] without matplotlib (said why)."""
    from hexdob_gcs.bench import plots

    try:
        paths = plots.draw_all(out, sines_no_dob=keep.get("sines_no_dob"),
                               sines_dob=keep.get("sines_dob"), toggle=keep.get("toggle"))
    except plots.PlotUnavailable as exc:
        print(f"hexdob-gcs bench: {exc}", file=sys.stderr)
        return []
    return [str(p) for p in paths]


def run(args: argparse.Namespace) -> ExitCode:
    from hexdob_gcs.bench import report

    if args.peer:
        from hexdob_gcs.bench import peer

        return ExitCode(peer.run(args))
    if args.app_loss:
        from hexdob_gcs.bench import apploss

        return ExitCode(apploss.run_bench(args))
    if args.link_faults:
        from hexdob_gcs.bench import linkfaults

        return ExitCode(linkfaults.run(args))
    if args.soak:
        raise ConfigError("--soak", "give the profile to soak through with --link-faults PROFILE")
    if args.compute:
        from hexdob_gcs.bench import compute

        doc = asyncio.run(compute.run_compute(args))
        print(compute.format_compute(doc), file=sys.stdout if args.json != "-" else sys.stderr)
        if args.json:
            report.write_out(args.json, report.dumps(doc))
        return ExitCode.OK
    args._git_sha = report.git_sha(Path(__file__).resolve().parents[2])
    doc = asyncio.run(_suite(args))
    out = sys.stderr if args.json == "-" else sys.stdout
    print(report.table(doc["summary"]), file=out)
    if doc["goals"]:
        print("goals:\n" + report.goals_text(doc["goals"]), file=out)
    for p in doc.get("plots", []):
        print(f"plot: {p}", file=out)
    return ExitCode(report.write_reports(doc, args.json, args.md, report.markdown, "hexdob-gcs bench"))
