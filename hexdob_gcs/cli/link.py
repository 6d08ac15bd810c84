"""``hexdob-gcs link probe``: measure the link to a vehicle.

::

    hexdob-gcs link probe --connect udpin:127.0.0.1:14540 --duration 10 --json link.json
    hexdob-gcs link probe --connect tcp:127.0.0.1:5760 --backend mavsdk

Connects, lets the link meter (:mod:`hexdob_gcs.link.meter`) measure for ``--duration``
seconds (TIMESYNC about once a second, the states' time stamps, sequence numbers, the
bytes each way), prints a short table and, with ``--json PATH``, writes the measurement
(``-``: JSON on stdout instead of the table). A vehicle that never answers TIMESYNC is
measured from its time stamps alone and the note says so (still exit 0).

Exit status (:class:`~hexdob_gcs.cli.exits.ExitCode`): 0 measured; 2 a bad argument or a
JSON file that cannot be written; 3 a bad URL or no vehicle.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from typing import Any

from hexdob_gcs.cli import exits
from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.jsonutil import json_clean

DEFAULT_DURATION_S = 10.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``hexdob-gcs link``."""
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    probe = sub.add_parser("probe", help="connect, measure the link for a while, print a table (and JSON)")
    opt.add_connect(probe, required=True)
    opt.add_backend(probe)
    opt.add_autopilot(probe)
    opt.add_system_id(probe)
    opt.add_timeout(probe)
    probe.add_argument("--duration", type=opt.positive_s, default=DEFAULT_DURATION_S, metavar="S",
                       help=f"measure this long once the vehicle answered (s; default {DEFAULT_DURATION_S:g})")
    opt.add_json_file(probe, what="the measurement")


async def measure(args: argparse.Namespace) -> tuple[ExitCode, dict[str, Any]]:
    """Connect and measure; (exit status, the report dict). Never raises for user errors."""
    from hexdob_gcs.link import open_link
    from hexdob_gcs.link.base import LinkError

    out: dict[str, Any] = {"url": args.connect, "backend": args.backend, "duration_s": args.duration}
    try:
        link = open_link(args.connect, args.backend, autopilot=args.autopilot, target_system=args.system_id)
        async with link:
            await link.wait_vehicle(timeout_s=args.timeout)
            history = []
            loop = asyncio.get_running_loop()
            end = loop.time() + args.duration
            while (left := end - loop.time()) > 0:
                await asyncio.sleep(min(1.0, left))  # pacing the report, not a synchronisation
                history.append(_brief(link.link_quality()))
            q = link.link_quality()
            hub = getattr(link, "hub", None)
            out.update(autopilot=link.autopilot.value, system_id=link.target_system, quality=q.as_dict(),
                       timesync_answered=q.timesync_answered > 0,
                       counts=dict(hub.meter.counts) if hub is not None else {},
                       packets_lost_total=link.link_status.packets_lost, history=history,
                       measured_at_unix_s=time.time())
    except (LinkError, ValueError) as exc:
        known = exits.for_error(exc)
        if known is None:
            raise
        return known[0], {**out, "error": known[1]}
    return ExitCode.OK, out


def _brief(q: Any) -> dict[str, Any]:
    """One second of the history: the figures a plot needs."""
    d = q.as_dict()
    return {k: d[k] for k in ("t_mono_s", "rtt_s", "downlink_s", "uplink_s", "jitter_s", "loss_link",
                              "rx_bytes_per_s", "tx_bytes_per_s", "source", "revision")}


def _ms(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v * 1e3:.1f} ms"


def _pct(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v * 100:.1f} %"


def _kbit(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v * 8e-3:.1f} kbit/s"


def table_text(out: dict[str, Any]) -> str:
    """The probe's table: RTT, one-way delays, jitter, loss per stream, throughput, note."""
    q = out["quality"]
    streams = ", ".join(f"{name} {_pct(v)} ({q['rates_hz'].get(name) or 0:.0f} Hz)"
                        for name, v in q["loss_streams"].items()) or "-"
    answered = (f"answered {q['timesync_answered']} of {q['timesync_sent']}" if out["timesync_answered"]
                else f"NOT answered ({q['timesync_sent']} sent)")
    rows = [
        ("round trip (TIMESYNC)", f"median {_ms(q['rtt_s'])}, p95 {_ms(q['rtt_p95_s'])}; {answered}"),
        ("one-way down / up", f"{_ms(q['downlink_s'])} / {_ms(q['uplink_s'])}  [{q['source']}]"),
        ("jitter (p95 - p50)", _ms(q["jitter_s"])),
        ("loss", f"link {_pct(q['loss_link'])}; {streams}"),
        ("throughput rx / tx", f"{_kbit(q['rx_bytes_per_s'])} / {_kbit(q['tx_bytes_per_s'])}"),
    ]
    head = (f"link probe {out['url']} ({out['backend']}, {out.get('autopilot', '-')}, system "
            f"{out.get('system_id', '-')}), {out['duration_s']:g} s")
    lines = [head] + [f"  {k:<22} {v}" for k, v in rows]
    if q["note"]:
        lines.append(f"  note: {q['note']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> ExitCode:
    """Entry point of ``hexdob-gcs link``."""
    code, out = asyncio.run(measure(args))
    if "error" in out:
        print(f"hexdob-gcs link {args.action}: {out['error']}", file=sys.stderr)
        return code
    text = json.dumps(json_clean(out), allow_nan=False, indent=1)
    if args.json == "-":
        print(text)
        return code
    print(table_text(out))
    if args.json:
        try:
            with open(args.json, "w", encoding="utf-8") as f:
                f.write(text + "\n")
        except OSError as exc:
            print(f"hexdob-gcs link {args.action}: cannot write {args.json}: {exc.strerror or exc}", file=sys.stderr)
            return ExitCode.BAD_INPUT
    return code
