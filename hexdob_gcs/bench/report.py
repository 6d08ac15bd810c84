"""The benchmark's JSON record and its table.

JSON schema (``hexdob-gcs-bench/1``), one object::

    {
      "schema": "hexdob-gcs-bench/1",
      "created_utc": "2026-12-13T23:50:00Z",
      "command": "hexdob-gcs bench --seeds 1 ...",
      "config": {"scenarios": [...], "controllers": [...], "seeds": [0, ...],
                 "duration_s": 60.0 | null, "backend": "pymavlink", "lockstep": true,
                 "lockstep_period_s": 0.01, "git": "<sha or null>"},
      "runs": [                               # one per (scenario, controller, seed)
        {"scenario": "thesis-sines", "controller": "dob", "seed": 0,
         "ok": true, "error": null,           # false + the reason when the run failed
         "metric": "rms_xy" | "track_mean_3d",# headline metric of the scenario
         "primary_m": 0.12,                   # value of the headline metric (m)
         "rms_xy_m": 0.12, "max_xy_m": 0.31,  # horizontal error after warm-up (m)
         "track_mean_3d_m": 0.14,             # mean 3-D distance to the setpoint (m)
         "dhat_rms_err_m_s2": 0.4 | null,     # RMS ‖d̂ − d_true‖ (null: no DOB)
         "d_true_rms_m_s2": 3.1,              # RMS ‖d_true‖, for scale
         "settle_s": 0.8 | null,              # worst d̂ settling to 10 % of a step
         "settle_ok": true | false | null,    # null: no step/no DOB; false: never settled
         "settle_transient_s": 0.5 | null,    # restarted vs running observer (transient only)
         "n_steps": 1,
         "tilt_max_deg": 21.0, "tilt_actual_max_deg": 20.5,
         "thrust_max_norm": 0.6, "thrust_min_norm": 0.3,
         "saturated": false, "saturated_frac": 0.0,
         "samples": 5500, "sim_s": 75.0, "wall_s": 9.1, "speed_x": 8.2}
      ],
      "summary": [                            # one per (scenario, controller)
        {"scenario": ..., "controller": ..., "n": 3, "metric": "rms_xy",
         "primary_m": mean over seeds, "primary_std_m": ..., "rms_xy_m": mean,
         "max_xy_m": max, "track_mean_3d_m": mean, "dhat_rms_err_m_s2": mean | null,
         "settle_s": max | null, "tilt_max_deg": max, "saturated": any,
         "ratio_to_pid": primary_m / pid's primary_m (same scenario) | null,
         "ratio_to_oracle": primary_m / oracle's primary_m | null}
      ],
      "goals": [{"goal": "dob/pid thesis-sines", "value": 0.2, "limit": 0.25, "met": true}]
    }

Ratios are null when the reference controller was not run (or failed) in that scenario.
All numbers are finite or null: no NaN or Infinity is written.
"""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
from collections.abc import Callable, Iterable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from hexdob_gcs.jsonutil import json_clean

SCHEMA = "hexdob-gcs-bench/1"

GOALS_VS_PID: tuple[tuple[str, float], ...] = (
    ("thesis-sines", 0.25),
    ("gust-1cos", 0.25),
    ("dryden-moderate", 0.25),
    ("steady-5", 1.0),
)
DYNAMIC_SCENARIOS = ("thesis-sines", "gust-1cos", "dryden-moderate")


def _finite(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def run_record(scenario: str, controller: str, seed: int, metrics: dict[str, Any] | None,
               *, tracking: bool, sim_s: float, wall_s: float, error: str | None = None) -> dict[str, Any]:
    """One JSON run record from :meth:`RunMetrics.as_dict` output (``None`` on failure)."""
    rec: dict[str, Any] = {
        "scenario": scenario,
        "controller": controller,
        "seed": seed,
        "ok": metrics is not None and error is None,
        "error": error,
        "metric": "track_mean_3d" if tracking else "rms_xy",
    }
    keys = ("rms_xy_m", "max_xy_m", "track_mean_3d_m", "dhat_rms_err_m_s2", "d_true_rms_m_s2",
            "settle_s", "settle_transient_s", "n_steps", "tilt_max_deg", "tilt_actual_max_deg", "thrust_max_norm",
            "thrust_min_norm", "saturated", "saturated_frac", "samples")
    m = metrics or {}
    for k in keys:
        rec[k] = _finite(m.get(k))
    settle = m.get("settle_s")
    rec["settle_ok"] = None if settle is None else bool(math.isfinite(settle))
    rec["primary_m"] = rec["track_mean_3d_m"] if tracking else rec["rms_xy_m"]
    rec["sim_s"] = round(sim_s, 3)
    rec["wall_s"] = round(wall_s, 3)
    rec["speed_x"] = round(sim_s / wall_s, 2) if wall_s > 0 else None
    return rec


def _mean(xs: list[float]) -> float | None:
    return statistics.fmean(xs) if xs else None


def summarize(runs: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (scenario, controller) means over seeds and the ratios to pid and oracle."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in runs:
        groups.setdefault((r["scenario"], r["controller"]), []).append(r)
    out: list[dict[str, Any]] = []
    for (scn, ctl), rs in groups.items():
        ok = [r for r in rs if r["ok"] and r["primary_m"] is not None]

        def vals(k: str, rows: list[dict[str, Any]] = ok) -> list[float]:
            return [float(r[k]) for r in rows if r.get(k) is not None]

        prim = vals("primary_m")
        settles = [r for r in ok if r.get("settle_ok") is not None]
        if settles and all(r["settle_ok"] for r in settles):
            settle: float | None = max(float(r["settle_s"]) for r in settles)
        else:
            settle = None
        out.append({
            "scenario": scn,
            "controller": ctl,
            "n": len(ok),
            "failed": len(rs) - len(ok),
            "metric": rs[0]["metric"],
            "primary_m": _mean(prim),
            "primary_std_m": statistics.pstdev(prim) if len(prim) > 1 else 0.0 if prim else None,
            "rms_xy_m": _mean(vals("rms_xy_m")),
            "max_xy_m": max(vals("max_xy_m"), default=None),
            "track_mean_3d_m": _mean(vals("track_mean_3d_m")),
            "dhat_rms_err_m_s2": _mean(vals("dhat_rms_err_m_s2")),
            "settle_s": settle,
            "settle_ok": None if not settles else all(r["settle_ok"] for r in settles),
            "settle_transient_s": max(vals("settle_transient_s"), default=None),
            "tilt_max_deg": max(vals("tilt_max_deg"), default=None),
            "thrust_max_norm": max(vals("thrust_max_norm"), default=None),
            "saturated": any(bool(r["saturated"]) for r in ok),
            "saturated_frac": _mean(vals("saturated_frac")),
            "speed_x": _mean(vals("speed_x")),
        })
    by = {(s["scenario"], s["controller"]): s for s in out}
    for s in out:
        for ref in ("pid", "oracle"):
            ref_row = by.get((s["scenario"], ref)) or {}
            num, den = s["primary_m"], ref_row.get("primary_m")
            ratio = num / den if (num is not None and den) else None
            s[f"ratio_to_{ref}"] = _finite(ratio)
    return out


def evaluate_goals(summary: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The issue's measured goals, from the summary (only those whose runs exist)."""
    by = {(s["scenario"], s["controller"]): s for s in summary}
    goals: list[dict[str, Any]] = []

    def add(name: str, value: float | None, limit: float) -> None:
        if value is not None:
            goals.append({"goal": name, "value": round(value, 4), "limit": limit,
                          "met": bool(value <= limit)})

    for scn, lim in GOALS_VS_PID:
        add(f"dob/pid {scn}", (by.get((scn, "dob")) or {}).get("ratio_to_pid"), lim)
    for (scn, ctl), s in sorted(by.items()):
        if ctl == "dob" and scn != "calm":
            add(f"dob/oracle {scn}", s.get("ratio_to_oracle"), 1.5)
    for scn in DYNAMIC_SCENARIOS:
        d, th = by.get((scn, "dob")), by.get((scn, "dob-thesis"))
        if d and th and d["primary_m"] is not None and th["primary_m"]:
            add(f"dob/dob-thesis {scn}", d["primary_m"] / th["primary_m"], 0.5)
    return goals


def git_sha(root: Path) -> str | None:
    try:
        r = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                           capture_output=True, text=True, timeout=5, check=False)
        return r.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def build_report(runs: list[dict[str, Any]], config: dict[str, Any], command: str,
                 extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The whole JSON object of the module docstring."""
    summary = summarize(runs)
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "created_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "command": command,
        "config": config,
        "runs": runs,
        "summary": summary,
        "goals": evaluate_goals(summary),
    }
    if extra:
        doc.update(extra)
    return doc


def dumps(doc: dict[str, Any]) -> str:
    """JSON text; refuses NaN/Infinity so the file is strict JSON."""
    return json.dumps(json_clean(doc, 6), indent=1, allow_nan=False)


def _fmt(x: Any, nd: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def table(summary: list[dict[str, Any]]) -> str:
    """A plain-text (Markdown) table of the summary, one row per (scenario, controller)."""
    head = ["scenario", "controller", "n", "err m", "rms xy m", "max xy m", "d̂ err m/s²",
            "settle s", "tilt° max", "sat", "×pid", "×oracle"]
    rows = []
    for s in summary:
        err = s["primary_m"]
        settle = _fmt(s["settle_s"], 2) if s["settle_ok"] is not False else "never"
        rows.append([
            s["scenario"], s["controller"], str(s["n"]) + (f" ({s['failed']} failed)" if s["failed"] else ""),
            _fmt(err) + (" 3d" if s["metric"] == "track_mean_3d" else ""),
            _fmt(s["rms_xy_m"]), _fmt(s["max_xy_m"]), _fmt(s["dhat_rms_err_m_s2"], 2),
            settle, _fmt(s["tilt_max_deg"], 1), _fmt(s["saturated"]),
            _fmt(s["ratio_to_pid"], 2), _fmt(s["ratio_to_oracle"], 2),
        ])
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["| " + " | ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)) + " |",
             "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    lines += ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |" for r in rows]
    return "\n".join(lines)


def goals_text(goals: list[dict[str, Any]]) -> str:
    return "\n".join(
        f"  {'MET ' if g['met'] else 'MISS'} {g['goal']}: {g['value']:.3f} (goal ≤ {g['limit']})" for g in goals
    )


def markdown(doc: dict[str, Any]) -> str:
    """The summary table, the goals and the reproducing command, as Markdown."""
    cfg = doc.get("config", {})
    lines = [f"Command: `{doc.get('command', 'hexdob-gcs bench')}` (git {cfg.get('git')}, "
             f"{doc.get('created_utc')}; seeds {cfg.get('seeds')}, lockstep SITL over MAVLink, "
             f"{cfg.get('backend')} backend)", "",
             "err m: RMS horizontal error after the 5 s warm-up (fig8-wind: mean 3-D tracking error), "
             "mean over seeds; ×pid, ×oracle: ratios of err.", "", table(doc["summary"]), ""]
    if doc.get("goals"):
        lines += ["Goals:", "", *[f"- {'met' if g['met'] else '**missed**'}: {g['goal']} = {g['value']:.3f} (≤ {g['limit']})"
                                   for g in doc["goals"]], ""]
    for p in doc.get("plots", []):
        lines.append(f"- plot: `{p}`")
    return "\n".join(lines)


def write_out(path: str, text: str) -> None:
    """Write a report (JSON or Markdown) to ``path``, creating its folder; ``-`` prints it."""
    if path == "-":
        print(text)
        return
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text + "\n", encoding="utf-8")


def write_reports(doc: dict[str, Any], json_path: str | None, md_path: str | None,
                  markdown_of: Callable[[dict[str, Any]], str], what: str) -> int:
    """Write a bench document's JSON (and Markdown, ``markdown_of(doc)``) where asked, and
    say how many of its runs failed: the status a bench mode exits with (0, or 1 with a
    line on stderr naming ``what`` failed)."""
    if json_path:
        write_out(json_path, dumps(doc))
    if md_path:
        write_out(md_path, markdown_of(doc))
    failed = sum(1 for r in doc["runs"] if not r["ok"])
    if failed:
        print(f"{what}: {failed} run(s) failed (see 'error' in the JSON)", file=sys.stderr)
        return 1
    return 0

