"""``hexdob-sitl`` / ``python -m sitl``: the bundled hexarotor SITL as a process.

Prints ONE JSON line on stdout when its sockets are open::

    {"ready": true, "api": "127.0.0.1:14540", "gcs": "127.0.0.1:14550", ...}

(``api``/``gcs``: where a client goes: the port it listens on for ``udpout`` links, the
port it sends to for ``udpin`` links), then logs to stderr. Exit codes: 0 after SIGINT,
SIGTERM or ``--duration-s``; 2 for a bad option, config, wind file or a port in use.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
from collections.abc import Sequence

from hexdob_gcs.link.base import LinkError
from hexdob_gcs.link.signing import SigningKeyError, load_signing_key
from hexdob_gcs.schema import ConfigError
from sitl.clock import __doc__ as CLOCK_DOC
from sitl.server import SitlOptions, SitlServer

EPILOG = (CLOCK_DOC or "").split("\n", 1)[1] + """
Examples
    hexdob-sitl                                   # PX4 face, MAVSDK on udpin://0.0.0.0:14540
    hexdob-sitl --wind steady-5 --lockstep --gcs none --api udpout:127.0.0.1:24540
    hexdob-sitl --autopilot ardupilot --api udpin:127.0.0.1:5760
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hexdob-sitl",
        description="Hexarotor SITL in wind with a PX4-like (or ArduPilot Copter-like) MAVLink face "
                    "that MAVSDK, pymavlink and MAVProxy accept unmodified.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--api", default="udpout:127.0.0.1:14540",
                   help="offboard/API link: udpout:HOST:PORT (send there; MAVSDK listens with "
                        "udpin://0.0.0.0:PORT) or udpin:HOST:PORT (bind, learn the peer from its "
                        "first packet). Default %(default)s")
    p.add_argument("--gcs", default="udpout:127.0.0.1:14550",
                   help="ground-station link (QGC, MAVProxy), same forms, or 'none'. Default %(default)s")
    p.add_argument("--wind", default="calm", help="bundled wind name (configs/wind/NAME.toml) or a TOML file")
    p.add_argument("--seed", type=int, default=0, help="seed of the one random generator (default 0)")
    p.add_argument("--compiled-physics", action="store_true",
                   help="step the plant's physics compiled by numba: the same numbers, faster, "
                        "at the cost of importing numba and loading its cached code at start "
                        "(compiling it, a few seconds, the first time)")
    p.add_argument("--speed", type=float, default=1.0, help="real-time factor K of free running (default 1)")
    p.add_argument("--lockstep", action="store_true",
                   help="each setpoint advances the plant one control period (see below)")
    p.add_argument("--lockstep-period-s", type=float, default=0.01,
                   help="simulated time per setpoint in lockstep (s, default 0.01)")
    p.add_argument("--idle-s", type=float, default=0.5,
                   help="lockstep: wall time without setpoints before free running (s, default 0.5)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                   help="which autopilot the MAVLink face imitates (default px4)")
    p.add_argument("--config", default=None, help="plant config TOML (default configs/sitl.toml)")
    p.add_argument("--attitude-delay-s", type=float, default=None,
                   help="extra delay of the offboard attitude path (s; default from the config, 0.1)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="exit after this much simulated time (s)")
    p.add_argument("--signing-key", metavar="FILE", default=None,
                   help="MAVLink 2 signing: FILE holds a passphrase, its SHA-256 is the key (MAVProxy's "
                        "'signing setup'); everything sent is signed, and unsigned or wrongly signed "
                        "messages from any peer are dropped and counted, never acted on")
    p.add_argument("--exit-with-parent", action="store_true",
                   help="exit when the process that started this one goes away (launchers use it, "
                        "so a killed test or app never leaves a SITL running)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def _check(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    import math

    for name, lo, hi in (("speed", 0.01, 1000.0), ("lockstep_period_s", 0.001, 0.1), ("idle_s", 0.05, 10.0)):
        v = getattr(args, name)
        if not (math.isfinite(v) and lo <= v <= hi):
            parser.error(f"--{name.replace('_', '-')} {v!r} out of range [{lo:g}, {hi:g}]")
    if args.attitude_delay_s is not None and not (math.isfinite(args.attitude_delay_s)
                                                  and 0.0 <= args.attitude_delay_s <= 1.0):
        parser.error(f"--attitude-delay-s {args.attitude_delay_s!r} out of range [0, 1]")
    if args.duration_s is not None and not (math.isfinite(args.duration_s) and args.duration_s > 0):
        parser.error(f"--duration-s {args.duration_s!r} must be a positive number of seconds")


async def _serve(args: argparse.Namespace) -> int:
    key = None
    if args.signing_key is not None:
        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyError as exc:
            print(f"hexdob-sitl: {exc}", file=sys.stderr)
            return 2
    opts = SitlOptions(
        api=args.api, gcs=None if args.gcs.lower() == "none" else args.gcs, wind=args.wind,
        seed=args.seed, speed=args.speed, lockstep=args.lockstep,
        lockstep_period_s=args.lockstep_period_s, idle_s=args.idle_s, autopilot=args.autopilot,
        config=args.config, attitude_delay_s=args.attitude_delay_s, duration_s=args.duration_s,
        signing_key=key, compiled_physics=args.compiled_physics)
    try:
        server = SitlServer(opts)
        info = await server.start()
    except ConfigError as exc:
        print(f"hexdob-sitl: config error: {exc}", file=sys.stderr)
        return 2
    except (LinkError, ValueError) as exc:
        print(f"hexdob-sitl: {exc}", file=sys.stderr)
        return 2
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, server.stop)
    sys.stdout.write(json.dumps(info) + "\n")
    sys.stdout.flush()
    watch = asyncio.create_task(_watch_parent(server)) if args.exit_with_parent else None
    try:
        return await server.run()
    finally:
        if watch is not None:
            watch.cancel()


async def _watch_parent(server: SitlServer) -> None:
    """Stop the server once the parent is gone (re-parented to init or a subreaper)."""
    import os

    parent = os.getppid()
    while True:
        await asyncio.sleep(0.5)
        if os.getppid() != parent:
            logging.getLogger("sitl").warning("parent process %d is gone: stopping", parent)
            server.stop()
            return


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _check(args, parser)
    logging.basicConfig(level=getattr(logging, args.log_level), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return asyncio.run(_serve(args))
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
