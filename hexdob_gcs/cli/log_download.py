"""``hexdob-gcs log download``: list and fetch the vehicle's own logs over MAVLink.

::

    hexdob-gcs log download --connect tcp:127.0.0.1:5760 --list        # what the vehicle has
    hexdob-gcs log download --connect URL                              # the latest (default)
    hexdob-gcs log download --connect URL --id 3 --id 4 --out logs/
    hexdob-gcs log download --connect URL --all

Over LOG_REQUEST_LIST / LOG_ENTRY / LOG_REQUEST_DATA / LOG_DATA / LOG_REQUEST_END (the
pymavlink backend; MAVLink FTP is not used). A log goes to ``DIR/log_<id>_<UTC time>.bin``
(ArduPilot dataflash) or ``.ulg`` (PX4) through ``NAME.part``, renamed only once every
byte of the listed size arrived; a run that stops keeps the ``.part`` and the next run
continues it. Exit 0 every log asked for is here; 1 a log did not complete ("N of M
bytes, run again to resume"), the vehicle has no logs or not the one asked for; 2 bad
arguments; 3 no vehicle. See ``docs/logs.md``.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import sys
from pathlib import Path
from typing import Any

from hexdob_gcs.cli import exits
from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.logdl.core import LogEntry
from hexdob_gcs.logdl.partfile import PartError
from hexdob_gcs.logdl.progress import human_bytes
from hexdob_gcs.progress import Progress

EXT = {"ardupilot": "bin", "px4": "ulg"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    opt.add_connect(p, required=True)
    opt.add_system_id(p)
    opt.add_timeout(p)
    p.add_argument("--list", action="store_true", help="list the vehicle's logs and fetch nothing")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--id", type=int, action="append", metavar="N", help="fetch log N (repeatable)")
    which.add_argument("--latest", action="store_true", help="fetch the newest log (the default)")
    which.add_argument("--all", action="store_true", help="fetch every log")
    p.add_argument("--out", metavar="DIR", default=".", help="where the logs go (default: here)")
    p.add_argument("--retries", type=int, default=5, metavar="N",
                   help="re-requests of a stalled transfer before giving up (default 5)")
    p.add_argument("--idle", type=opt.positive_s, default=1.5, metavar="S",
                   help="a request that brings nothing for S seconds is stalled (default 1.5)")


def log_name(entry: LogEntry, autopilot: str) -> str:
    """``log_<id>_<YYYY-mm-dd_HH-MM-SS>.<bin|ulg>`` (UTC; no time when the vehicle has none)."""
    ext = EXT.get(autopilot, "bin")
    if entry.time_utc > 0:
        t = dt.datetime.fromtimestamp(entry.time_utc, dt.UTC).strftime("%Y-%m-%d_%H-%M-%S")
        return f"log_{entry.id}_{t}.{ext}"
    return f"log_{entry.id}.{ext}"


def list_text(entries: list[LogEntry], vehicle: str) -> str:
    lines = [f"{len(entries)} log(s) on {vehicle}:", f"  {'id':>4}  {'size':>10}  time (UTC)"]
    for e in entries:
        t = (dt.datetime.fromtimestamp(e.time_utc, dt.UTC).strftime("%Y-%m-%d %H:%M:%S")
             if e.time_utc > 0 else "-")
        lines.append(f"  {e.id:>4}  {human_bytes(e.size):>10}  {t}")
    return "\n".join(lines)


def _select(args: argparse.Namespace, entries: list[LogEntry]) -> tuple[list[LogEntry], str]:
    """The entries asked for, or ``([], why)``."""
    if args.all:
        return entries, ""
    if args.id:
        by_id = {e.id: e for e in entries}
        missing = [i for i in args.id if i not in by_id]
        if missing:
            have = ", ".join(str(e.id) for e in entries)
            return [], f"no log {', '.join(map(str, missing))} on the vehicle (it has {have})"
        return [by_id[i] for i in args.id], ""
    return [max(entries, key=lambda e: (e.time_utc, e.id))], ""


async def _fetch(client: Any, entries: list[LogEntry], out: Path, autopilot: str,
                 args: argparse.Namespace) -> ExitCode:
    code = ExitCode.OK
    todo = []
    for e in entries:
        final = out / log_name(e, autopilot)
        if final.is_file() and final.stat().st_size == e.size:
            print(f"{final}: already here ({e.size} bytes)")
        else:
            todo.append((e, final))
    bar = Progress(len(todo), total_work=sum(e.size for e, _ in todo))
    for e, final in todo:
        bar.start(final.name, work=e.size)
        res = await client.download(e, final, idle_s=args.idle, retries=args.retries,
                                    on_progress=_on_bytes(bar))
        for n in res.notes:
            bar.message(f"note: {n}")
        if res.ok:
            bar.advance(f"{human_bytes(e.size)} in {res.elapsed_s:.1f} s", work=e.size)
            bar.message(f"{res.message} in {res.elapsed_s:.1f} s ({res.rate_kB_s:.0f} kB/s)", sys.stdout)
        else:
            bar.advance("incomplete", work=e.size)
            bar.message(f"hexdob-gcs log download: log {e.id}: {res.message}")
            code = ExitCode.INCOMPLETE
    bar.done()
    return code


def _on_bytes(bar: Progress) -> Any:
    """The transfer's ``on_progress(received, size, now)`` into the bar: what a resumed
    ``.part`` held at the first call is skipped work (not in the rate)."""
    first = True

    def on_progress(received: int, size: int, now: float) -> None:
        nonlocal first
        if first and received > 0:
            bar.skip(received)
        first = False
        r = 1.0 / bar.per_unit_s() if bar.per_unit_s() > 0 else float("nan")
        rate = f", {human_bytes(r)}/s" if r == r else ""
        bar.update(received, note=f"{100 * received / max(size, 1):5.1f} % {human_bytes(received)} of "
                                  f"{human_bytes(size)}{rate}")

    return on_progress


async def download(args: argparse.Namespace) -> tuple[ExitCode, str]:
    """Connect, list, fetch; (exit status, an error line or "")."""
    from hexdob_gcs.link import open_link
    from hexdob_gcs.link.base import LinkError
    from hexdob_gcs.logdl.mavlink import LogClient

    out = Path(args.out)
    try:
        link = open_link(args.connect, "pymavlink", target_system=args.system_id, stream_rate_hz=2.0)
        async with link:
            await link.wait_vehicle(timeout_s=args.timeout)
            client = LogClient(link)  # type: ignore[arg-type]  # the pymavlink backend has send_message
            try:
                lister = await client.list_logs()
                if lister.error:
                    return ExitCode.INCOMPLETE, lister.error
                entries = lister.sorted_entries()
                autopilot = link.autopilot.value
                vehicle = f"system {link.target_system} ({autopilot})"
                if args.list:
                    print(list_text(entries, vehicle))
                    return ExitCode.OK, ""
                if not entries:
                    return ExitCode.INCOMPLETE, f"{vehicle} has no logs"
                chosen, why = _select(args, entries)
                if not chosen:
                    return ExitCode.INCOMPLETE, why
                return await _fetch(client, chosen, out, autopilot, args), ""
            finally:
                client.close()
    except PartError as exc:
        return ExitCode.INCOMPLETE, str(exc)
    except LinkError as exc:
        known = exits.for_error(exc)
        if known is None:
            raise
        return known


def run(args: argparse.Namespace) -> ExitCode:
    if args.retries < 0:
        print("hexdob-gcs log download: --retries must be 0 or more", file=sys.stderr)
        return ExitCode.BAD_INPUT
    if not args.list:
        try:
            Path(args.out).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f"hexdob-gcs log download: --out {args.out}: {exc.strerror or exc}", file=sys.stderr)
            return ExitCode.BAD_INPUT
    code, err = asyncio.run(download(args))
    if err:
        print(f"hexdob-gcs log download: {err}", file=sys.stderr)
    return code
