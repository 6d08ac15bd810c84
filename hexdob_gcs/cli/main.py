"""`hexdob-gcs` command line: one subcommand per module, imported only when used.

Each subcommand module exposes ``add_arguments(parser)`` and ``run(args) -> ExitCode``;
the options several commands share are :mod:`hexdob_gcs.cli.options`. Errors the user
can fix (bad config, bad URL, no vehicle) print one clear line on stderr and exit with
the code :mod:`hexdob_gcs.cli.exits` gives them; they never print a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import importlib
import os
import sys
from collections.abc import Sequence

from hexdob_gcs.cli.exits import ExitCode, table_text

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("hexdob_gcs.cli.demo", "fly the bundled SITL in wind with the console (the main job)"),
    "console": ("hexdob_gcs.cli.console", "operator console connected to a vehicle"),
    "fly": ("hexdob_gcs.cli.fly", "fly a mission file offboard with the DOB controller"),
    "check": ("hexdob_gcs.cli.check", "what the vehicle does on its own if the app is gone (its failsafe), "
              "and the parameters to set"),
    "analyze": ("hexdob_gcs.cli.analyze", "robust-stability analysis of the DOB: ||dQ||inf, tau bound"),
    "bench": ("hexdob_gcs.cli.bench", "wind-rejection and compute benchmarks against peer controllers"),
    "log": ("hexdob_gcs.cli.log", "inspect and export .tlog flight logs (CSV); download the vehicle's own logs"),
    "signing": ("hexdob_gcs.cli.signing", "MAVLink 2 signing: hand a key to a vehicle, check it, remove it"),
    "identify": ("hexdob_gcs.cli.identify", "fit the attitude loop (delay, lag) from flight logs and choose tau"),
    "models": ("hexdob_gcs.cli.models", "the per-vehicle model store: list, show, forget, export, import"),
    "link": ("hexdob_gcs.cli.link", "measure the link to a vehicle: round trip, one-way delays, jitter, loss, "
             "throughput (link probe)"),
    "proxy": ("hexdob_gcs.cli.proxy", "fault-injecting MAVLink proxy (loss, delay, corruption, blackouts) for tests and bench"),
    "sweep": ("hexdob_gcs.cli.sweep", "fly a grid or random sample of in-process flights on dask (tau, delays, airframes, winds, seeds)"),
    "tune": ("hexdob_gcs.cli.tune", "choose tau and a1 (and velocity gains) from in-process flights under the stability margin"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    from hexdob_gcs import __version__

    parser = argparse.ArgumentParser(
        prog="hexdob-gcs",
        description="MAVLink ground station and offboard DOB acceleration controller.",
        epilog="exit status (every command):\n" + table_text(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"hexdob-gcs {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only == name:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_module=module)
    return parser


def _subparser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(name)
    return None


def _refuse_unknown(parser: argparse.ArgumentParser, command: str | None, extras: list[str]) -> None:
    """An unknown option: the command's own usage, and the option it most likely meant."""
    sub = _subparser(parser, command) if command else None
    target = sub or parser
    known = [o for a in target._actions for o in a.option_strings]
    hints = []
    for e in extras:
        if e.startswith("-"):
            near = difflib.get_close_matches(e.split("=", 1)[0], known, n=1, cutoff=0.7)
            hints.append(f"{e} (did you mean {near[0]}?)" if near else e)
        else:
            hints.append(e)
    target.error("unrecognized arguments: " + " ".join(hints))


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; its exit status (an :class:`~hexdob_gcs.cli.exits.ExitCode`)."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in args_list if not a.startswith("-")), None)
    parser = build_parser(command if command in SUBCOMMANDS else None)
    args, extras = parser.parse_known_args(args_list)
    if extras:
        _refuse_unknown(parser, command if command in SUBCOMMANDS else None, extras)
    if not getattr(args, "command", None):
        parser.print_help()
        return ExitCode.BAD_INPUT
    mod = importlib.import_module(args._module)
    from hexdob_gcs.schema import ConfigError

    try:
        return int(mod.run(args) or 0)
    except ConfigError as exc:
        print(f"hexdob-gcs {args.command}: config error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt:
        print(f"hexdob-gcs {args.command}: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    except BrokenPipeError:
        # the reader went away (`... | head`): end quietly, as a Unix tool does
        with contextlib.suppress(OSError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return ExitCode.OK


if __name__ == "__main__":
    raise SystemExit(main())
