"""``python -m sitl.peers``: run ArduPilot's or PX4's own SITL until Ctrl-C / SIGTERM.

::

    python -m sitl.peers ardupilot --wind steady-5 --speedup 5 --param GUID_OPTIONS=8
    python -m sitl.peers px4 --instance 3
    python -m sitl.peers px4 --wind steady-5         # PX4 v1.18's SIH: SIH_WIND_N = 5

It prints one JSON line when the autopilot is ready (its URLs: ``client_url`` for
``hexdob-gcs fly --connect``, ``gcs_url`` for MAVProxy/QGC), drives the wind (ArduPilot;
PX4 v1.18 takes a steady one at boot), and stops the autopilot cleanly on Ctrl-C or SIGTERM. Exit codes: 0 stopped on request,
2 bad arguments (wind, parameter), 3 no binary, 4 the autopilot failed to start or died.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
from collections.abc import Sequence

from hexdob_gcs.schema import ConfigError
from sitl.peers.ardupilot import ArduPilotSitl
from sitl.peers.common import PeerNotFound, PeerStartError
from sitl.peers.px4 import Px4Sitl, WindNotSupported
from sitl.peers.windsched import WindNotExpressible


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.strip().upper(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: value {value!r} is not a number") from None


def _home(text: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {text!r}") from None
    return vals


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sitl.peers",
                                description="Run ArduPilot's or PX4's own SITL as a peer of hexdob-gcs: prints "
                                            "one JSON ready line with its URLs, stops on Ctrl-C/SIGTERM.")
    sub = p.add_subparsers(dest="peer", required=True)
    a = sub.add_parser("ardupilot", help="ArduCopter SITL, hexa frame (HEXDOB_ARDUPILOT_SITL or ../shared/peers)")
    a.add_argument("--wind", default="calm", help="wind name (configs/wind/) or TOML path (default calm); "
                   "only uniform horizontal air velocities can be expressed")
    a.add_argument("--speedup", type=float, default=1.0, help="simulation speed-up (default 1)")
    a.add_argument("--instance", type=int, default=None, help="instance N ≥ 3 (default: first free)")
    a.add_argument("--home", type=_home, default=None, help="LAT,LON,ALT_M,YAW_DEG")
    a.add_argument("--keep-files", action="store_true", help="keep the run directory (log, logs/)")
    a.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="parameter at boot (repeatable)")
    x = sub.add_parser("px4", help="PX4 SITL with SIH (HEXDOB_PX4_SITL, else ../shared/peers/px4-1.18, "
                       "else ../shared/peers/px4)")
    x.add_argument("--instance", type=int, default=None, help="instance i (system id i+1; default: first free ≥ 1)")
    x.add_argument("--ulog", action="store_true", help="keep PX4's ULog on (paths printed at exit)")
    x.add_argument("--wind", default="calm", help="wind name (configs/wind/) or TOML path (default calm); "
                   "PX4 v1.18's SIH takes one steady horizontal wind (SIH_WIND_N/E, e.g. steady-5), "
                   "the v1.17 build only calm")
    x.add_argument("--home", type=_home, default=None, help="LAT,LON,ALT_M")
    x.add_argument("--keep-files", action="store_true", help="keep the run directory")
    x.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="parameter at boot (PX4_PARAM_<NAME>; repeatable)")
    return p


def _make(args: argparse.Namespace) -> ArduPilotSitl | Px4Sitl:
    params = dict(args.param)
    if args.peer == "ardupilot":
        if args.home is not None and len(args.home) != 4:
            raise ValueError("--home: expected LAT,LON,ALT_M,YAW_DEG")
        return ArduPilotSitl(speedup=args.speedup, wind=args.wind, instance=args.instance, params=params,
                             home=args.home, keep_files=args.keep_files)
    if args.home is not None and len(args.home) != 3:
        raise ValueError("--home: expected LAT,LON,ALT_M")
    home = None if args.home is None else (args.home[0], args.home[1], args.home[2])
    return Px4Sitl(instance=args.instance, params=params, ulog=args.ulog, wind=args.wind, home=home,
                   keep_files=args.keep_files)


async def _run(peer: ArduPilotSitl | Px4Sitl) -> int:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        async with peer:
            print(json.dumps(peer.ready_line()), flush=True)
            while not stop.is_set():
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), 1.0)
                if not peer.running:
                    print(f"error: the autopilot exited ({peer.proc.returncode if peer.proc else None}); "
                          f"log {peer.log_path}", file=sys.stderr)
                    return 4
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    if isinstance(peer, Px4Sitl) and peer.ulog:
        print(json.dumps({"ulog_paths": [str(p) for p in peer.ulog_paths]}), flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        peer = _make(args)
    except (WindNotExpressible, WindNotSupported, ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(_run(peer))
    except PeerNotFound as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except WindNotSupported as exc:  # PX4: the build found at start has no SIH wind
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (PeerStartError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 4


if __name__ == "__main__":
    sys.exit(main())
