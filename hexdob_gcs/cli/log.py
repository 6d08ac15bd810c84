"""``hexdob-gcs log``: look into and export ``.tlog`` flight logs; fetch the vehicle's own.

::

    hexdob-gcs log download --connect URL [--list | --id N | --latest | --all] [--out DIR]

    hexdob-gcs log info FLIGHT.tlog            # what is in it: time span, messages, d̂, events
    hexdob-gcs log csv FLIGHT.tlog -o out.csv  # one row per control period (vehicle time)
    hexdob-gcs log csv FLIGHT.tlog -o imu.csv --type HIGHRES_IMU   # one message type, all fields
    hexdob-gcs log plot FLIGHT.tlog --out flight.png   # error, d̂, wind estimate on time (PNG)

The per-period CSV has the columns of :data:`hexdob_gcs.tlog.DIAG_COLUMNS`: vehicle time,
the position the controller used, the setpoint, d̂, u_r, u (m/s², NED), the SITL's true
disturbance when the log holds it, tilt, thrust, DOB on/off and the watchdog level.

``log plot`` draws (:func:`hexdob_gcs.plots.flight_figure`; the ``plot`` extra) the
horizontal position error, d̂ (and the SITL's true disturbance when logged) and the wind
estimate (``WIND_SPD``/``WIND_DIR``, when logged) against vehicle time, with the app's
markers and STATUSTEXTs marked and the stretches without the DOB shaded. Exit 2 for a
file that is not a tlog, an empty one or an output that cannot be written; 1 for a tlog
without the app's per-period diagnostics.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from hexdob_gcs.cli import log_download
from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.tlog import DIAG_COLUMNS, debug_vect_name, diagnostics_rows, iter_tlog


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="log_command", metavar="ACTION")
    info = sub.add_parser("info", help="summarise a .tlog")
    info.add_argument("file", metavar="FILE.tlog")
    opt.add_json(info)
    c = sub.add_parser("csv", help="export a .tlog to CSV")
    c.add_argument("file", metavar="FILE.tlog")
    c.add_argument("-o", "--output", metavar="OUT.csv", default=None, help="output file (default: stdout)")
    c.add_argument("--type", metavar="MSG", default=None,
                   help="export every message of this MAVLink type with all its fields instead of the per-period table")
    pl = sub.add_parser("plot", help="draw a flight's position error, d̂ and wind estimate against time (PNG)")
    pl.add_argument("file", metavar="FILE.tlog")
    pl.add_argument("--out", "-o", metavar="FILE.png", required=True, help="the PNG to write")
    log_download.add_arguments(sub.add_parser(
        "download", help="list and fetch the vehicle's onboard logs over MAVLink (resumable)"))


def run(args: argparse.Namespace) -> ExitCode:
    cmd = getattr(args, "log_command", None)
    if cmd is None:
        print("hexdob-gcs log: say what to do: 'log info FILE', 'log csv FILE -o OUT.csv', "
              "'log plot FILE --out OUT.png' or 'log download --connect URL'", file=sys.stderr)
        return ExitCode.BAD_INPUT
    if cmd == "download":
        return log_download.run(args)
    path = Path(args.file)
    if not path.is_file():
        print(f"hexdob-gcs log: no such log file {str(path)!r}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    if cmd == "plot":
        return plot_command(path, args.out)
    if cmd == "info":
        info = log_info(path)
        if args.json:
            import json

            from hexdob_gcs.jsonutil import json_clean

            print(json.dumps(json_clean(info), allow_nan=False))
        else:
            print(format_info(info))
        return ExitCode.OK
    if args.type:
        n = export_messages_csv(path, args.type, args.output)
    else:
        n = export_diagnostics_csv(path, args.output)
    if args.output:
        print(f"wrote {n} rows to {args.output}", file=sys.stderr)
    if n == 0:
        what = f"no {args.type} messages" if args.type else "no control-period diagnostics (DHAT records)"
        print(f"hexdob-gcs log: {what} in {path}", file=sys.stderr)
        return ExitCode.INCOMPLETE
    return ExitCode.OK


def _open_out(output: str | None) -> Any:
    if output is None:
        return sys.stdout
    return open(output, "w", newline="", encoding="utf-8")


def export_diagnostics_csv(path: str | Path, output: str | None) -> int:
    """Write the per-period table; returns the number of rows."""
    rows = diagnostics_rows(path)
    f = _open_out(output)
    try:
        w = csv.writer(f)
        w.writerow(DIAG_COLUMNS)
        for r in rows:
            vals = [r.t_s] + [r.values.get(c, math.nan) for c in DIAG_COLUMNS[1:]]
            w.writerow(["" if isinstance(v, float) and math.isnan(v) else f"{v:.6g}" for v in vals])
    finally:
        if f is not sys.stdout:
            f.close()
    return len(rows)


def export_messages_csv(path: str | Path, msg_type: str, output: str | None) -> int:
    """Write every ``msg_type`` message with its fields (plus log time and source ids)."""
    n = 0
    f = _open_out(output)
    try:
        w = csv.writer(f)
        fields: list[str] | None = None
        for rec in iter_tlog(path, (msg_type,)):
            m = rec.msg
            if fields is None:
                fields = list(m.get_fieldnames())
                w.writerow(["t_unix_s", "src_system", "src_component", *fields])
            row = [f"{rec.t_unix_s:.6f}", m.get_srcSystem(), m.get_srcComponent()]
            for name in fields:
                v = getattr(m, name)
                if isinstance(v, bytes | str):
                    v = debug_vect_name(m) if name == "name" else (v.decode("ascii", "replace") if isinstance(v, bytes) else v)
                elif isinstance(v, list):
                    v = " ".join(str(x) for x in v)
                row.append(v)
            w.writerow(row)
            n += 1
    finally:
        if f is not sys.stdout:
            f.close()
    return n


def log_info(path: str | Path) -> dict[str, Any]:
    """Counts by type and direction, time spans, d̂ statistics, STATUSTEXTs and mode changes."""
    counts: Counter[str] = Counter()
    by_source: Counter[str] = Counter()
    t_first = t_last = math.nan
    texts: list[str] = []
    modes: list[str] = []
    last_mode: tuple[int, int] | None = None
    records = 0
    for rec in iter_tlog(path):
        records += 1
        m = rec.msg
        t = m.get_type()
        counts[t] += 1
        by_source[f"{m.get_srcSystem()}/{m.get_srcComponent()}"] += 1
        if not math.isfinite(t_first):
            t_first = rec.t_unix_s
        t_last = rec.t_unix_s
        if t == "STATUSTEXT":
            txt = m.text if isinstance(m.text, str) else m.text.decode("ascii", "replace")
            texts.append(txt.rstrip("\x00"))
        elif t == "HEARTBEAT" and m.get_srcSystem() != 245 and m.type != 6:
            key = (int(m.base_mode), int(m.custom_mode))
            if key != last_mode:
                modes.append(f"base_mode {key[0]} custom_mode 0x{key[1]:08x}")
                last_mode = key
    rows = diagnostics_rows(path)
    dhat = [math.hypot(r.values.get("dhat_n_m_s2", math.nan), r.values.get("dhat_e_m_s2", math.nan)) for r in rows]
    dhat = [d for d in dhat if math.isfinite(d)]
    err = []
    for r in rows:
        v = r.values
        if all(k in v for k in ("pos_n_m", "pos_e_m", "sp_n_m", "sp_e_m")):
            err.append(math.hypot(v["pos_n_m"] - v["sp_n_m"], v["pos_e_m"] - v["sp_e_m"]))
    return {
        "file": str(path),
        "records": records,
        "wall_span_s": t_last - t_first if records else 0.0,
        "vehicle_span_s": rows[-1].t_s - rows[0].t_s if rows else 0.0,
        "control_periods": len(rows),
        "messages": dict(counts.most_common()),
        "sources": dict(by_source.most_common()),
        "dhat_max_m_s2": max(dhat) if dhat else math.nan,
        "dhat_mean_m_s2": sum(dhat) / len(dhat) if dhat else math.nan,
        "horizontal_error_rms_m": math.sqrt(sum(e * e for e in err) / len(err)) if err else math.nan,
        "horizontal_error_max_m": max(err) if err else math.nan,
        "statustext": texts,
        "vehicle_modes": modes,
    }


def format_info(info: dict[str, Any]) -> str:
    def f(v: Any) -> str:
        return "-" if isinstance(v, float) and not math.isfinite(v) else (f"{v:.3f}" if isinstance(v, float) else str(v))

    lines = [
        f"{info['file']}: {info['records']} records over {f(info['wall_span_s'])} s (wall)",
        f"control periods: {info['control_periods']} over {f(info['vehicle_span_s'])} s of vehicle time",
        f"horizontal error: RMS {f(info['horizontal_error_rms_m'])} m, max {f(info['horizontal_error_max_m'])} m",
        f"|d^|: mean {f(info['dhat_mean_m_s2'])} m/s2, max {f(info['dhat_max_m_s2'])} m/s2",
        "sources (system/component): " + ", ".join(f"{k}: {v}" for k, v in info["sources"].items()),
        "messages:",
    ]
    lines += [f"  {k:<28} {v}" for k, v in info["messages"].items()]
    if info["vehicle_modes"]:
        lines.append("vehicle modes: " + " -> ".join(info["vehicle_modes"]))
    if info["statustext"]:
        lines.append("STATUSTEXT:")
        lines += [f"  {t}" for t in info["statustext"]]
    return "\n".join(lines)


# ------------------------------------------------------------------------------ log plot
#: the wind estimate's NAMED_VALUE_FLOATs (speed m/s, direction deg), when the app logs them
WIND_NAMES = ("WIND_SPD", "WIND_DIR")
#: markers drawn as events, with their words (value -> text)
_MARKER_TEXT = {"EXCITE": {1.0: "identify start", 0.0: "identify end", -1.0: "identify aborted"},
                "EXC_AXIS": {1.0: "roll manoeuvre", 2.0: "pitch manoeuvre"},
                "FENCE": {1.0: "geofence"}}


def _extras(path: Path) -> tuple[int, dict[str, list[tuple[float, float]]], list[tuple[float, str]]]:
    """One pass for what :func:`~hexdob_gcs.tlog.diagnostics_rows` does not give: the
    record count, the wind estimate series by name, and the events (markers, and the
    app's STATUSTEXTs placed on the vehicle clock by the diagnostics around them)."""
    import numpy as np

    records = 0
    wind: dict[str, list[tuple[float, float]]] = {n: [] for n in WIND_NAMES}
    events: list[tuple[float, str]] = []
    texts: list[tuple[float, str]] = []
    clock: list[tuple[float, float]] = []  # (log wall time, vehicle time) of each DHAT
    for rec in iter_tlog(path):
        records += 1
        m = rec.msg
        t = m.get_type()
        if t == "DEBUG_VECT" and debug_vect_name(m) == "DHAT":
            clock.append((rec.t_unix_s, m.time_usec / 1e6))
        elif t == "NAMED_VALUE_FLOAT":
            name = debug_vect_name(m)
            if name in wind:
                wind[name].append((m.time_boot_ms / 1e3, float(m.value)))
            elif name in _MARKER_TEXT:
                words = _MARKER_TEXT[name].get(float(m.value))
                if words and name != "EXC_AXIS":
                    events.append((m.time_boot_ms / 1e3, words))
        elif t == "STATUSTEXT" and m.get_srcSystem() == 245:
            txt = m.text if isinstance(m.text, str) else m.text.decode("ascii", "replace")
            if not txt.startswith("link:"):
                texts.append((rec.t_unix_s, txt.rstrip("\x00")))
    if clock and texts:
        cw, cv = np.array(clock).T
        events += [(float(np.interp(tw, cw, cv)), txt) for tw, txt in texts]
    return records, wind, sorted(events)


def flight_series(path: Path) -> tuple[Any, str]:
    """The :class:`~hexdob_gcs.plots.FlightSeries` of a tlog, or (None, why not)."""
    import numpy as np

    from hexdob_gcs.plots import FlightSeries

    records, wind, events = _extras(path)
    if records == 0:
        return None, "not a MAVLink .tlog (no record could be read)"
    rows = diagnostics_rows(path)
    if not rows:
        return None, "no control-period diagnostics (DHAT records): a log 'fly' or 'demo' wrote has them"

    def col(*names: str) -> Any:
        return np.array([[r.values.get(n, math.nan) for n in names] for r in rows], dtype=float)

    pos, sp = col("pos_n_m", "pos_e_m"), col("sp_n_m", "sp_e_m")
    true = col("wind_true_n_m_s2", "wind_true_e_m_s2")
    spd, wdir = (np.array(wind[n], dtype=float).reshape(-1, 2) for n in WIND_NAMES)
    return FlightSeries(
        title=f"{path.name}: position error, d̂" + (" and the wind estimate" if len(spd) else ""),
        t_s=np.array([r.t_s for r in rows]), err_ne_m=pos - sp, dhat_ne=col("dhat_n_m_s2", "dhat_e_m_s2"),
        true_ne=true if np.isfinite(true).any() else None, dob_on=col("dob_on")[:, 0],
        wind_t_s=spd[:, 0] if len(spd) else None, wind_speed_m_s=spd[:, 1] if len(spd) else None,
        wind_dir_t_s=wdir[:, 0] if len(wdir) else None, wind_dir_deg=wdir[:, 1] if len(wdir) else None,
        events=events), ""


def plot_command(path: Path, out: str) -> ExitCode:
    """``log plot FILE --out PNG``: one line naming the file on any problem, no traceback."""
    from hexdob_gcs import plots

    def fail(msg: str, code: ExitCode = ExitCode.BAD_INPUT) -> ExitCode:
        print(f"hexdob-gcs log plot: {msg}", file=sys.stderr)
        return code

    why = plots.unwritable(out)
    if why:
        return fail(f"--out {out}: {why}")
    try:
        plots.pyplot()
    except plots.PlotUnavailable as exc:
        return fail(str(exc))
    if path.stat().st_size == 0:
        return fail(f"{path}: the file is empty")
    try:
        series, why = flight_series(path)
    except OSError as exc:
        return fail(f"{path}: {exc.strerror or exc}")
    if series is None:
        return fail(f"{path}: {why}", ExitCode.BAD_INPUT if why.startswith("not a") else ExitCode.INCOMPLETE)
    try:
        drawn = plots.flight_figure(series, out)
    except OSError as exc:
        return fail(f"--out {out}: {exc.strerror or exc}")
    print(f"plot: {drawn}", file=sys.stderr)
    return ExitCode.OK
