"""``hexdob-gcs proxy``: a fault-injecting MAVLink proxy between a ground station/app and a vehicle."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
import textwrap
from typing import Any

from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.proxy.profile import FAULT_KEYS, RADIO_KEYS, builtin_profiles, parse_override

DESCRIPTION = """\
Forward MAVLink between a ground station or app (--listen) and a vehicle (--vehicle),
injecting seeded faults per MAVLink frame and per direction: uplink = GCS -> vehicle,
downlink = vehicle -> GCS. Datagrams and TCP streams are cut into frames (MAVLink 1 and 2,
signed or not); bytes that are not a frame, and frames of messages the dialect does not
know, are forwarded untouched and counted. Statistics are printed on exit (Ctrl-C, or
--duration-s) and logged every --stats-interval-s.

URLs are the app's: udpin:H:P (bind, reply to the last sender of a valid frame),
udpout:H:P (send to H:P), tcp:H:P (connect; reconnects), tcpin:H:P (listen, one client),
in pymavlink or MAVSDK spelling (udpin://H:P ...). --listen pty[:BAUD] stands for a
telemetry radio's serial port: a pseudo-terminal whose device (/dev/pts/N) the app opens
as it would a USB radio (--connect /dev/pts/N,57600), paced at BAUD (default 57600, 8N1)."""


def _key_lines(keys: dict[str, tuple[Any, str]]) -> str:
    return "\n".join(
        textwrap.fill(doc, width=88, initial_indent=f"  {name:<20} {_default_text(default):>9}  ",
                      subsequent_indent=" " * 34)
        for name, (default, doc) in keys.items()
    )


def _epilog() -> str:
    keys = _key_lines(FAULT_KEYS)
    radio_keys = _key_lines(RADIO_KEYS)
    return f"""\
profiles:
  Built-in (configs/link-faults/): {', '.join(builtin_profiles())}.
  A profile file is TOML: optional 'description', 'clock' and the tables [both],
  [uplink], [downlink]; a key in [uplink]/[downlink] overrides the same key of [both].
  clock = "proxy" (default): blackout times are seconds since the proxy started;
  clock = "vehicle": seconds of the forwarded time_boot_ms since the first one seen.
  Unknown keys and values out of range are refused, naming the key.

  keys of [both], [uplink], [downlink] (probabilities are per frame):
{keys}

  keys of [radio] (what the two directions of a radio share):
{radio_keys}

  Per frame, in this order: blackout, the radio's buffer (rate_bps: drop-tail when
  queue_bytes are full; then the frame's air time, lost on the air or not), loss, burst
  loss, corruption, delay + jitter, reorder hold-back, duplication. Each fault draws from
  its own stream of --seed, so for one seed loss30 and loss30-jitter drop the same frames.

examples:
  # between the app and ArduPilot's SITL (TCP SERIAL0 on 5760); the app connects to
  # udpin:127.0.0.1:14551, where the proxy sends:
  hexdob-gcs proxy --vehicle tcp:127.0.0.1:5760 --listen udpout:127.0.0.1:14551 \\
      --profile loss30-jitter --seed 1
  hexdob-gcs fly hover --connect udpin:127.0.0.1:14551 --autopilot ardupilot

  # between QGroundControl (listening on UDP 14550) and a vehicle sending to UDP 14555,
  # with a 3 s downlink blackout 20 s in and 2 % duplicates:
  hexdob-gcs proxy --vehicle udpin:0.0.0.0:14555 --listen udpout:127.0.0.1:14550 \\
      --profile loss10 --set 'downlink.blackouts=[[20, 3]]' --set both.duplicate=0.02

  # a SiK radio between the app and the bundled SITL: the app opens the pty the proxy
  # prints, as it would a USB telemetry radio:
  hexdob-gcs proxy --listen pty:57600 --vehicle udpin:127.0.0.1:14540 --profile sik-57k6
  hexdob-gcs fly hover --connect /dev/pts/7,57600

exit codes: 0 ok (also after Ctrl-C: the proxy stops cleanly and prints its statistics),
2 profile or option error, 3 bad URL or a socket that cannot be opened."""


def _default_text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, tuple):
        return "[]"
    if isinstance(v, str):
        return f'"{v}"'
    return f"{v:g}" if isinstance(v, float) else str(v)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the ``proxy`` subcommand."""
    p.description = DESCRIPTION
    p.epilog = _epilog()
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument("--listen", required=True, metavar="URL",
                   help="the ground-station/app side, e.g. udpin:127.0.0.1:14560, udpout:127.0.0.1:14550, or "
                   "pty[:BAUD] (a pseudo-terminal standing for a telemetry radio's serial port)")
    p.add_argument("--vehicle", required=True, metavar="URL",
                   help="the vehicle side, e.g. udpin:127.0.0.1:14540 (the vehicle sends there) or tcp:127.0.0.1:5760")
    p.add_argument("--profile", default="clean", metavar="NAME|FILE",
                   help="built-in profile name or TOML file (default clean)")
    opt.add_seed(p, default=0, of="every random draw")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a profile key, e.g. both.loss=0.1, uplink.delay_s=0.05, clock=vehicle, "
                   "'both.blackouts=[[10,2]]' (TOML values; repeatable)")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--stats-interval-s", type=float, default=30.0,
                   help="log a statistics line this often (s; 0 = never; default 30)")
    opt.add_json(p, what="the final statistics")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def format_stats(stats: dict[str, Any]) -> str:
    """A two-column table of the per-direction counters."""
    rows = [
        ("frames in", "frames_in"), ("frames out", "frames_out"), ("bytes in", "bytes_in"),
        ("bytes out", "bytes_out"), ("dropped", "dropped_total"),
    ]
    radio = [("air bytes", "air_bytes"), ("max queue, bytes", "queue_max_bytes"),
             ("queueing delay mean, ms", "queue_delay_mean_ms"), ("queueing delay max, ms", "queue_delay_max_ms")]
    lines = [f"profile {stats['profile']} (seed {stats['seed']}), {stats['elapsed_s']:.1f} s",
             f"{'':<26}{'uplink':>12}{'downlink':>12}"]
    up, down = stats["uplink"], stats["downlink"]
    for label, key in rows:
        lines.append(f"{label:<26}{up[key]:>12}{down[key]:>12}")
    for reason in up["dropped"]:
        if up["dropped"][reason] or down["dropped"][reason]:
            lines.append(f"{'  dropped, ' + reason:<26}{up['dropped'][reason]:>12}{down['dropped'][reason]:>12}")
    def cell(v: Any) -> str:
        return f"{v:>12.2f}" if isinstance(v, float) else f"{v:>12}"

    for label, key in [("duplicated", "duplicated"), ("held back (reorder)", "reorder_held"),
                       ("reordered (overtaking)", "reordered"), ("corrupted", "corrupted"),
                       ("corrupted bits", "corrupted_bits"), ("delayed", "delayed"),
                       ("delay p50, ms", "delay_p50_ms"), ("delay p99, ms", "delay_p99_ms"),
                       ("unknown-id frames in", "unknown_frames_in"), ("signed frames in", "signed_frames_in"),
                       ("garbage bytes in", "garbage_bytes_in"), ("bad-CRC candidates in", "bad_crc_in"),
                       ("queued at exit", "queued")] + (radio if up["air_frames"] or down["air_frames"] else []):
        lines.append(f"{label:<26}{cell(up[key])}{cell(down[key])}")
    if stats.get("radio", {}).get("half_duplex"):
        lines.append(f"half duplex: the channel changed direction {stats['radio']['turnarounds']} times")
    if stats.get("vehicle_time_s") is not None:
        lines.append(f"vehicle clock: {stats['vehicle_time_s']:.3f} s since the first time_boot_ms")
    if stats.get("internal_errors"):
        lines.append(f"internal errors: {stats['internal_errors']}")
    return "\n".join(lines)


async def _serve(args: argparse.Namespace, overrides: dict[str, Any]) -> dict[str, Any]:
    from hexdob_gcs.proxy.transport import FaultProxy

    proxy = FaultProxy(args.listen, args.vehicle, args.profile, seed=args.seed, overrides=overrides,
                       stats_interval_s=args.stats_interval_s)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    try:
        async with proxy:
            print(f"hexdob-gcs proxy: profile {proxy.profile.name} (seed {args.seed}); "
                  f"the app connects with {proxy.app_url} (MAVSDK: {proxy.app_url_mavsdk}); the vehicle side "
                  f"{proxy.vehicle} is reached with {proxy.vehicle_side_url}",
                  file=sys.stderr, flush=True)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), args.duration_s)
            return proxy.stats()
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(sig)


def run(args: argparse.Namespace) -> ExitCode:
    from hexdob_gcs.proxy.profile import load_profile
    from hexdob_gcs.proxy.transport import ProxyOpenError, ProxyUrlError

    logging.basicConfig(level=getattr(logging, args.log_level), format="%(asctime)s %(name)s: %(message)s")
    if args.duration_s is not None and not args.duration_s > 0:
        print(f"hexdob-gcs proxy: --duration-s must be > 0, got {args.duration_s}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    overrides = dict(parse_override(text) for text in args.overrides)
    load_profile(args.profile, overrides, "--set")  # a profile error exits 2 before any socket opens
    try:
        stats = asyncio.run(_serve(args, overrides))
    except (ProxyUrlError, ProxyOpenError) as exc:
        print(f"hexdob-gcs proxy: {exc}", file=sys.stderr)
        return ExitCode.NO_CONNECTION
    if args.json:
        print(json.dumps(stats, sort_keys=True))
    else:
        print(format_stats(stats))
    return ExitCode.OK
