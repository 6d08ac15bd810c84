"""Measure ``fly --identify`` against plain ``fly`` on the bundled SITL (lockstep).

For each attitude delay, the same mission, wind and seed are flown twice: as configured,
and with ``--identify`` (excite after the take-off, fit, switch the DOB if the checks
pass). Prints a table (fitted model with intervals, τ before/after, ‖Δ·Q‖∞ and the
full-loop norm before/after, hold RMS before/after) and writes the rows as JSON::

    python tests/integration/identify/measure_autoid.py --wind thesis-sines \\
        --delays 0.05 0.10 0.17 --json out/autoid.json
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[3]


def fly(mission: str, wind: str, seed: int, delay_s: float, identify: bool, extra: list[str]) -> dict[str, Any]:
    args = [sys.executable, "-m", "hexdob_gcs", "fly", mission, "--sitl", wind, "--seed", str(seed),
            "--sitl-arg=--attitude-delay-s", f"--sitl-arg={delay_s}", "--json", *extra]
    if identify:
        args.append("--identify")
    t0 = time.monotonic()
    p = subprocess.run(args, capture_output=True, text=True, cwd=REPO, timeout=1800)
    out = p.stdout.strip().splitlines()
    s = json.loads(out[-1]) if out else {"error": p.stderr[-500:]}
    s["_wall_s"] = time.monotonic() - t0
    s["_code"] = p.returncode
    return s


def _hold(s: dict[str, Any]) -> dict[str, Any]:
    return next((st for st in s.get("steps", []) if st["name"] == "hold"), {})


def _f(v: Any, fmt: str = "{:.3f}") -> str:
    return fmt.format(v) if isinstance(v, int | float) and math.isfinite(v) else "-"


def row(delay_s: float, plain: dict[str, Any], ident: dict[str, Any]) -> dict[str, Any]:
    run = (ident.get("identify") or [{}])[0]
    models = {}
    for ax, m in (run.get("models") or {}).items():
        iv = m.get("intervals", {})
        models[ax] = {"kind": m["kind"], "delay_s": m["delay_s"], "delay_iv": iv.get("delay_s"),
                      "params": m["params"], "params_iv": {k: iv.get(k) for k in m["params"]},
                      "gain": m["gain"], "nrmse_validation": m["nrmse_validation"]}
    hp, hi = _hold(plain), _hold(ident)
    return {"attitude_delay_s": delay_s, "status": run.get("status"), "reason": run.get("reason"),
            "models": models, "before": run.get("before"), "after": run.get("after"),
            "hold_rms_plain_m": hp.get("rms_horizontal_error_m"), "hold_max_plain_m": hp.get("max_horizontal_error_m"),
            "hold_tilt_plain_deg": hp.get("max_tilt_deg"),
            "hold_rms_identified_m": hi.get("rms_horizontal_error_m"),
            "hold_max_identified_m": hi.get("max_horizontal_error_m"), "hold_tilt_identified_deg": hi.get("max_tilt_deg"),
            "fit_wall_s": run.get("fit_wall_s"), "errors": [plain.get("error"), ident.get("error")]}


def table(rows: list[dict[str, Any]]) -> str:
    lines = ["| delay s | status | roll model | pitch model | tau s before -> after | ||dQ|| before -> after "
             "| full loop before -> after | hold RMS m as configured | hold RMS m identified |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        def model(ax: str, r: dict[str, Any] = r) -> str:
            m = r["models"].get(ax)
            if not m:
                return "-"
            iv = m["delay_iv"] or [math.nan, math.nan]
            ps = ", ".join(f"{k} {v:.3g}" for k, v in m["params"].items())
            return (f"{m['kind']} Td {m['delay_s'] * 1e3:.1f} [{iv[0] * 1e3:.1f}, {iv[1] * 1e3:.1f}] ms, {ps}, "
                    f"NRMSE {m['nrmse_validation']:.3f}")
        b, a = r["before"] or {}, r["after"] or {}
        lines.append(f"| {r['attitude_delay_s']:.2f} | {r['status']} | {model('roll')} | {model('pitch')} | "
                     f"{_f(b.get('q_tau_s'))} -> {_f(a.get('q_tau_s'))} | {_f(b.get('hinf_q'), '{:.2f}')} -> "
                     f"{_f(a.get('hinf_q'), '{:.2f}')} | {_f(b.get('hinf_full_loop'), '{:.2f}')} -> "
                     f"{_f(a.get('hinf_full_loop'), '{:.2f}')} | {_f(r['hold_rms_plain_m'])} "
                     f"(tilt {_f(r['hold_tilt_plain_deg'], '{:.0f}')}) | {_f(r['hold_rms_identified_m'])} "
                     f"(tilt {_f(r['hold_tilt_identified_deg'], '{:.0f}')}) |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", default="hover")
    ap.add_argument("--wind", default="thesis-sines")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--delays", type=float, nargs="+", default=[0.05, 0.10, 0.17])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("fly_args", nargs="*", help="more fly arguments (after --)")
    a = ap.parse_args()
    rows = []
    for d in a.delays:
        plain = fly(a.mission, a.wind, a.seed, d, False, a.fly_args)
        ident = fly(a.mission, a.wind, a.seed, d, True, a.fly_args)
        rows.append(row(d, plain, ident))
        print(f"delay {d}: plain exit {plain['_code']} ({plain['_wall_s']:.0f} s), identify exit "
              f"{ident['_code']} ({ident['_wall_s']:.0f} s): {rows[-1]['status']}", file=sys.stderr, flush=True)
    print(table(rows))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
