"""``hexdob-gcs console --connect URL``: the operator console (:mod:`hexdob_gcs.tui.app`).

The command line only. Everything that can be refused before the screen opens is
refused here, with the exit status of :mod:`hexdob_gcs.cli.exits`: a bad option or
config (2), a URL that cannot be one (3). The screen (textual) is imported only in
:func:`run`, so ``hexdob-gcs console --help`` and the tests of the options stay
headless. The link and the control loop run in a child process
(:class:`hexdob_gcs.tui.proc.ProcessBackend`); if it cannot start, the console shows why
and exits with the status that failure has in the table (3 no vehicle, 2 a config, …).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode


def add_arguments(parser: argparse.ArgumentParser) -> None:
    opt.add_connect(parser)
    opt.add_backend(parser)
    opt.add_controller(parser)
    opt.add_autopilot(parser, help="override the flavour detected from the heartbeat")
    opt.add_system_id(parser)
    opt.add_configs(parser)
    opt.add_screen(parser)
    parser.add_argument("--takeoff-alt-m", type=float, default=2.0, help="take-off height (m, default 2)")
    parser.add_argument("--identify", action="store_true",
                        help="after each take-off, identify the inner loop and switch the DOB to the fit if it "
                             "passes its checks (the i key does it at any time in the air)")
    opt.add_no_identify(parser)
    opt.add_link_rate(parser)
    opt.add_forward(parser)
    opt.add_failsafe(parser)


def problem(args: argparse.Namespace) -> tuple[ExitCode, str] | None:
    """What refuses the command before the screen opens, or None; a bad config raises
    ConfigError (exit 2 by the dispatcher)."""
    from hexdob_gcs.link.urls import parse_url

    refresh = opt.refresh_problem(args)
    if refresh:
        return ExitCode.BAD_INPUT, refresh
    try:
        parse_url(args.connect)
    except ValueError as exc:
        return ExitCode.NO_CONNECTION, f"bad URL: {exc}"
    forward = opt.forward_problem(args)
    if forward is not None:
        return forward
    opt.check_configs(args)
    return None


def run(args: argparse.Namespace) -> ExitCode:
    refused = problem(args)
    if refused is not None:
        print(f"hexdob-gcs console: {refused[1]}", file=sys.stderr)
        return refused[0]
    # textual: only now, with the screen
    from hexdob_gcs.tui.app import ConsoleApp
    from hexdob_gcs.tui.proc import ProcessBackend

    # the link and the control loop run in their own process: the screen cannot delay them
    backend = ProcessBackend(
        publish_hz=args.refresh_hz,
        url=args.connect,
        backend=args.backend,
        controller=args.controller,
        autopilot=args.autopilot,
        system_id=args.system_id,
        vehicle_config=args.vehicle_config,
        controller_config=args.controller_config,
        rate_hz=args.rate_hz,
        log_dir=args.log_dir,
        identify=args.identify,
        failsafe=args.failsafe,
        source_system=args.source_system,
        model=opt.model_policy(args),
        link_rate_bps=args.link_rate_bps,
        forward=args.forward,
    )
    app = ConsoleApp(backend, refresh_hz=args.refresh_hz, takeoff_alt_m=args.takeoff_alt_m)
    app.run()
    return report_exit("console", app, backend)


def report_exit(command: str, app: Any, backend: Any) -> ExitCode:
    """After the screen closed (``app`` a ConsoleApp, ``backend`` its ProcessBackend): the
    session's loop figures, the failure if the backend never started, and the exit
    status (the failure's, from the table)."""
    for line in backend.exit_report():
        print(line)
    if not app.failure:
        return ExitCode.OK
    print(f"hexdob-gcs {command}: {app.failure}", file=sys.stderr)
    code: ExitCode | None = backend.failure_code
    return code if code is not None else ExitCode.INCOMPLETE
