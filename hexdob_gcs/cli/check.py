"""``hexdob-gcs check``: what the vehicle does on its own if the app is gone.

Reads the vehicle's failsafe parameters and prints the pre-flight check that ``fly``,
missions and the console run before they take control
(:mod:`hexdob_gcs.flight.failsafe`); ``--configure-failsafe`` sets what it asks for.
Exit 0 when the vehicle's own failsafe takes over, 4 when it would not (the parameters
to set are printed), 3 when there is no vehicle, 2 for a bad argument.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from typing import Any

from hexdob_gcs.cli.fly import (
    EXIT_CONFIG,
    EXIT_CONNECT,
    EXIT_DENIED,
    EXIT_OK,
    add_failsafe_arguments,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", metavar="URL", required=True, help="the vehicle (pymavlink or MAVSDK URL form)")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default=None,
                   help="force the flavour (default: from the vehicle's heartbeat)")
    p.add_argument("--system-id", type=int, default=None, metavar="N", help="the vehicle's MAVLink system id")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="wait this long for the vehicle (s)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    add_failsafe_arguments(p)
    p.set_defaults(failsafe="check")


async def check(args: argparse.Namespace) -> tuple[int, dict[str, Any]]:
    """Connect, read, judge (and configure if asked); (exit status, report dict)."""
    from hexdob_gcs.flight import failsafe as fs
    from hexdob_gcs.link import open_link
    from hexdob_gcs.link.base import CommandDenied, ConnectTimeout, LinkError, UnsupportedUrl

    if args.failsafe == "accept":
        return EXIT_CONFIG, {"error": "--accept-failsafe-risk means nothing to check: it is for fly"}
    ids = {"source_system": args.source_system} if args.source_system is not None else {}
    try:
        link = open_link(args.connect, args.backend, autopilot=args.autopilot, target_system=args.system_id, **ids)
        async with link:
            await link.wait_vehicle(timeout_s=args.timeout)
            try:
                pre = await fs.preflight(link, args.failsafe, adopt_gcs_id=args.source_system is None)
            except CommandDenied as exc:  # a write not echoed
                return EXIT_DENIED, {"error": f"--configure-failsafe: {exc}"}
    except UnsupportedUrl as exc:
        return EXIT_CONNECT, {"error": f"bad URL: {exc}"}
    except ConnectTimeout as exc:
        return EXIT_CONNECT, {"error": f"no vehicle: {exc}"}
    except LinkError as exc:
        return EXIT_CONNECT, {"error": f"link error: {exc}"}
    out = {"report": pre.report.as_dict(), "changes": pre.changes, "text": pre.text(), "identity": pre.identity}
    return (EXIT_OK if pre.report.safe else EXIT_DENIED), out


def run(args: argparse.Namespace) -> int:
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
