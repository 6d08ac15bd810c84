"""``hexdob-gcs check``: what the vehicle does on its own if the app is gone.

Reads the vehicle's failsafe parameters and prints the pre-flight check that ``fly``,
missions and the console run before they take control
(:mod:`hexdob_gcs.flight.failsafe`); ``--configure-failsafe`` sets what it asks for.
Exit (:class:`~hexdob_gcs.cli.exits.ExitCode`) 0 when the vehicle's own failsafe takes
over, 4 when it would not (the parameters to set are printed), 3 when there is no
vehicle, 2 for a bad argument.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from typing import Any

from hexdob_gcs.cli import exits
from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode


def add_arguments(p: argparse.ArgumentParser) -> None:
    opt.add_connect(p, required=True)
    opt.add_backend(p)
    opt.add_autopilot(p)
    opt.add_system_id(p)
    opt.add_timeout(p)
    opt.add_json(p, what="the report")
    opt.add_failsafe(p)


async def check(args: argparse.Namespace) -> tuple[ExitCode, dict[str, Any]]:
    """Connect, read, judge (and configure if asked); (exit status, report dict)."""
    from hexdob_gcs.flight import failsafe as fs
    from hexdob_gcs.link import open_link
    from hexdob_gcs.link.base import CommandDenied, LinkError

    if args.failsafe == "accept":
        return ExitCode.BAD_INPUT, {"error": "--accept-failsafe-risk means nothing to check: it is for fly"}
    ids = {"source_system": args.source_system} if args.source_system is not None else {}
    try:
        link = open_link(args.connect, args.backend, autopilot=args.autopilot, target_system=args.system_id, **ids)
        async with link:
            await link.wait_vehicle(timeout_s=args.timeout)
            try:
                pre = await fs.preflight(link, args.failsafe, adopt_gcs_id=args.source_system is None)
            except CommandDenied as exc:  # a write not echoed
                return ExitCode.REFUSED, {"error": f"--configure-failsafe: {exc}"}
    except LinkError as exc:
        known = exits.for_error(exc)
        if known is None:
            raise
        return known[0], {"error": known[1]}
    out = {"report": pre.report.as_dict(), "changes": pre.changes, "text": pre.text(), "identity": pre.identity}
    return (ExitCode.OK if pre.report.safe else ExitCode.REFUSED), out


def run(args: argparse.Namespace) -> ExitCode:
    code, out = asyncio.run(check(args))
    if args.json:
        print(json.dumps(out, allow_nan=False, default=str))
    elif "error" in out:
        print(f"hexdob-gcs check: {out['error']}", file=sys.stderr)
    else:
        if out["identity"]:
            print(out["identity"])
        print(out["text"])
    return code
