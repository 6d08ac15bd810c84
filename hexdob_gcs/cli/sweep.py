"""``hexdob-gcs sweep SPEC.toml``: fly a grid or random sample of flights in-process on Dask.

Examples::

    hexdob-gcs sweep configs/sweeps/tau-delay.toml --dry-run        # what it would fly
    hexdob-gcs sweep configs/sweeps/tau-delay.toml                  # local cluster, 1 worker per core
    hexdob-gcs sweep SPEC.toml --workers 1 --out out/sweeps/mine
    hexdob-gcs sweep SPEC.toml --scheduler tcp://127.0.0.1:8786     # an existing cluster
    hexdob-gcs sweep SPEC.toml --plot out/tau-delay.png             # RMS over tau x delay

Results go to ``OUT/flights.jsonl`` (default ``out/sweeps/NAME``), one line per flight,
written as each lands; running the same command again after an interruption flies only
what is missing. The summary (mean, p95, worst per cell) is printed and written to
``OUT/summary.json``. The spec format is in :mod:`hexdob_gcs.sweep.spec`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.schema import ConfigError


def add_common(p: argparse.ArgumentParser) -> None:
    """Options shared by ``sweep`` and ``tune``."""
    p.add_argument("spec", metavar="SPEC.toml", help="sweep spec (see configs/sweeps/)")
    p.add_argument("--out", metavar="DIR", help="results folder (default out/sweeps/NAME)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local cluster: N worker processes, one thread each (default: one per core)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="use this running dask scheduler instead of a local cluster")
    p.add_argument("--dry-run", action="store_true", help="validate, print what would fly, fly nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common(p)
    p.add_argument("--by", metavar="KEYS", help="summary cells: comma-separated parameters "
                                                  "(default: every parameter but the seed)")
    p.add_argument("--metric", default=None, help="metric to summarise (default: the spec's, "
                                                  "auto = RMS, or mean 3-D error for figure-8)")
    p.add_argument("--plot", metavar="PNG", help="draw the mean metric over --x and --y (needs matplotlib)")
    p.add_argument("--x", default="controller.q_tau_s", help="plot x parameter (default controller.q_tau_s)")
    p.add_argument("--y", default="plant.attitude.attitude_delay_s",
                   help="plot y parameter (default plant.attitude.attitude_delay_s)")


def check_common(args: argparse.Namespace) -> None:
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", f"must be at least 1, got {args.workers}")
    if args.workers is not None and args.scheduler:
        raise ConfigError("--workers", "give --workers (local cluster) or --scheduler, not both")
    if args.scheduler and not args.scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        raise ConfigError("--scheduler", f"{args.scheduler!r} is not a scheduler address; use tcp://HOST:PORT")


def out_dir(args: argparse.Namespace, name: str) -> Path:
    return Path(args.out) if args.out else Path("out") / "sweeps" / name


def fly_all(args: argparse.Namespace, flights: list[Any], store: Any, label: str) -> ExitCode:
    """Fly what is missing; OK when every flight is stored, INCOMPLETE when some were lost or failed."""
    from hexdob_gcs.sweep.cluster import run_sweep

    missing = sum(1 for f in {f.key: f for f in flights}.values() if f.key not in store)
    print(f"{label}: {len({f.key for f in flights})} flights, {len({f.key for f in flights}) - missing} "
          f"already in {store.path}, {missing} to fly", file=sys.stderr, flush=True)
    if missing == 0:
        return ExitCode.OK
    try:
        run = run_sweep(flights, store, workers=args.workers, scheduler=args.scheduler,
                        progress=not args.no_progress)
    except KeyboardInterrupt:
        store.close()
        print(f"\n{label}: interrupted; {len(store)} flights are stored in {store.path}: "
              "run the same command again to fly the rest", file=sys.stderr, flush=True)
        raise
    except OSError as exc:
        raise ConfigError("--scheduler", f"cannot reach the dask scheduler: {exc}") from None
    finally:
        store.close()
    print(f"{label}: flew {run.flown} flights in {run.wall_s:.1f} s on {run.workers} workers "
          f"({run.rate_per_s:.2f} flights/s)", file=sys.stderr, flush=True)
    if run.foreign_code:
        print(f"{label}: WARNING: some flights came from workers running other code (fingerprint "
              f"{run.foreign_code}, see 'code' in {store.path}): install the same version of hexdob-gcs "
              "on every worker, and do not edit the sources during a sweep", file=sys.stderr)
    if run.lost:
        print(f"{label}: {len(run.lost)} flights lost (their workers died each time); run again to fly them",
              file=sys.stderr)
    if run.failed:
        print(f"{label}: {run.failed} flights failed (see 'error' in {store.path})", file=sys.stderr)
    return ExitCode.INCOMPLETE if run.lost or run.failed else ExitCode.OK


def run(args: argparse.Namespace) -> ExitCode:
    from hexdob_gcs.sweep import report
    from hexdob_gcs.sweep.spec import describe, load_spec
    from hexdob_gcs.sweep.store import ResultStore

    check_common(args)
    spec = load_spec(args.spec)
    print(describe(spec), file=sys.stderr)
    flights = spec.flights()
    if args.dry_run:
        print(f"dry run: {len(flights)} flights would be flown; nothing flown", file=sys.stderr)
        return ExitCode.OK
    store = ResultStore(out_dir(args, spec.name))
    rc = fly_all(args, flights, store, f"sweep {spec.name!r}")
    keys = {f.key for f in flights}
    recs = [r for r in store if r["key"] in keys]
    metric = args.metric or spec.section.metric
    by = [k.strip() for k in args.by.split(",")] if args.by else None
    rows = report.summarize(recs, by=by, metric=metric)
    print(report.table(rows, metric_label=("RMS / tracking error, m" if metric == "auto" else metric)))
    summary = {"spec": str(args.spec), "name": spec.name, "flights": len(keys), "stored": len(recs),
               "metric": metric, "cells": rows}
    (store.dir / "summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n", encoding="utf-8")
    if args.plot:
        from hexdob_gcs.config import ControllerConfig, VehicleConfig
        from hexdob_gcs.schema import from_dict

        base_ctrl = from_dict(ControllerConfig, {**spec.base_ctrl, "q_tau_override": True}, "controller")
        base_veh = from_dict(VehicleConfig, spec.base_vehicle, "vehicle")
        try:
            p = report.plot_map(recs, args.plot, x=args.x, y=args.y, metric=metric, ctrl_cfg=base_ctrl,
                                vehicle_cfg=base_veh, title=f"sweep {spec.name}")
        except report.PlotUnavailable as exc:
            print(f"hexdob-gcs sweep: {exc}", file=sys.stderr)
            return ExitCode.BAD_INPUT
        except ValueError as exc:
            raise ConfigError("--x/--y", str(exc)) from None
        print(f"plot: {p}")
    return rc
