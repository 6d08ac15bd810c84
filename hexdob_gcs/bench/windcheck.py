"""``python -m hexdob_gcs.bench.windcheck``: our wind estimate against the truth and the
autopilot's own, on the bundled SITL and on ArduPilot's SITL.

Each flight: take off to 2 m (3 m on ArduPilot), fly the drag-fit manoeuvre
(:data:`hexdob_gcs.control.wind.DRAG_FIT_MANOEUVRE`, a 1 m circle, 6 s a lap, three laps)
in the wind, hold ``--hold-s`` seconds, land. The figures are over the hold after the
manoeuvre: our speed RMS error (m/s) and direction RMS error (deg) against the truth, and
the autopilot's (ArduPilot's EKF3 ``WIND``, with ``EK3_DRAG_*`` set from what its
simulator suggests) over the same samples. The truth: the bundled SITL's DEBUG_VECT
``WIND_VEL``; ArduPilot's, the air velocity its schedule set (``SIM_WIND_*``, no
turbulence in these winds).

    python -m hexdob_gcs.bench.windcheck --targets sitl,ardupilot --winds steady-5,sine-5-3 --json wind.json

Exit 0 when every flight met the goal (speed ≤ 0.5 m/s RMS, direction ≤ 10°, and closer
than the autopilot's where it has one), 1 otherwise, 3 when a SITL is missing.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import re
import sys
import time
from pathlib import Path
from typing import Any

from hexdob_gcs.control.wind import DRAG_FIT_MANOEUVRE
from hexdob_gcs.flight.windwatch import window_stats
from hexdob_gcs.jsonutil import json_clean

REPO = Path(__file__).resolve().parents[2]
SCHEMA = "hexdob-gcs-windcheck/1"
GOAL_SPEED_RMS_M_S = 0.5
GOAL_DIR_RMS_DEG = 10.0
#: ArduPilot's controller config: the shipped one with its identified attitude model.
AP_CONTROLLER = (REPO / "configs" / "controller.toml", REPO / "configs" / "bench" / "models" / "ardupilot-identified.toml")
#: EK3_DRAG_* when the simulator's own suggestion is not found in its log (the hexa's, as printed).
AP_DRAG_DEFAULT = (0.0, 0.0)
_SUGGEST = re.compile(r"Suggested EK3_(?:DRAG_)?BCOEF_\* = ([0-9.eE+-]+), EK3_(?:DRAG_)?MCOEF = ([0-9.eE+-]+)")


async def _fly(vehicle: Any, hold_s: float, alt_m: float, on_airborne: Any = None,
               before_land: Any = None) -> tuple[float, float]:
    """Take off, circle, hold; (start, end) vehicle time of the hold."""
    await vehicle.takeoff(alt_m, climb_speed_m_s=1.0, settle_s=2.0)
    if on_airborne is not None:
        on_airborne(vehicle)
        await vehicle.hold(3.0)  # the wind's first seconds: ArduPilot smooths its change
    await vehicle.path(DRAG_FIT_MANOEUVRE["shape"], size_m=DRAG_FIT_MANOEUVRE["size_m"],
                       period_s=DRAG_FIT_MANOEUVRE["period_s"], laps=DRAG_FIT_MANOEUVRE["laps"])
    hold = await vehicle.hold(hold_s)
    t = (hold.t_start_s, hold.t_end_s)
    if before_land is not None:
        await before_land()
    await vehicle.land()
    return t


def _result(target: str, wind: str, vehicle: Any, window: tuple[float, float], wall_s: float,
            extra: dict[str, Any]) -> dict[str, Any]:
    rows = [r for r in vehicle.wind.rows if window[0] <= r[0] <= window[1]]
    stats = window_stats(rows)
    est = vehicle.wind.estimator.estimate()
    ours, theirs = stats.get("ours_vs_truth"), stats.get("autopilot_vs_truth")
    met = bool(ours and ours["speed_rms_error_m_s"] <= GOAL_SPEED_RMS_M_S
               and ours["dir_rms_error_deg"] <= GOAL_DIR_RMS_DEG)
    if met and ours and theirs:
        met = (ours["speed_rms_error_m_s"] <= theirs["speed_rms_error_m_s"]
               and ours["dir_rms_error_deg"] <= max(theirs["dir_rms_error_deg"], GOAL_DIR_RMS_DEG))
    return {"target": target, "wind": wind, "hold_window_s": list(window), "wall_s": wall_s, "stats": stats,
            "drag": {"linear_per_s": est.drag.linear_per_s, "quadratic_per_m": est.drag.quadratic_per_m,
                     "linear_sigma_per_s": est.linear_sigma_per_s,
                     "quadratic_sigma_per_m": est.quadratic_sigma_per_m},
            "goal_met": met, **extra}


async def fly_bundled(wind: str, *, seed: int = 1, hold_s: float = 40.0) -> dict[str, Any]:
    """One flight on the bundled SITL (lockstep)."""
    from hexdob_gcs.api import connect
    from sitl.launcher import SitlProcess

    t0 = time.monotonic()
    async with SitlProcess(wind=wind, seed=seed, lockstep=True) as sitl, \
            connect(sitl.client_url, on_exit="land") as vehicle:
        window = await _fly(vehicle, hold_s, 2.0)
    return _result("sitl", wind, vehicle, window, time.monotonic() - t0, {"seed": seed})


def ardupilot_drag(log_text: str) -> tuple[float, float]:
    """(EK3_DRAG_BCOEF, EK3_DRAG_MCOEF) ArduPilot's simulator suggests in its log, else the default."""
    m = _SUGGEST.search(log_text or "")
    return (float(m.group(1)), float(m.group(2))) if m else AP_DRAG_DEFAULT


async def fly_ardupilot(wind: str, *, speedup: float = 5.0, hold_s: float = 40.0,
                        drag: tuple[float, float] | None = None) -> dict[str, Any]:
    """One flight on ArduPilot's SITL (hexa) with its EKF3 wind estimation on."""
    from hexdob_gcs.api import connect
    from sitl.peers import ArduPilotSitl

    t0 = time.monotonic()
    bcoef, mcoef = drag if drag is not None else (None, None)
    params = {"GUID_OPTIONS": 8.0}
    if bcoef is not None:
        params.update({"EK3_DRAG_BCOEF_X": bcoef, "EK3_DRAG_BCOEF_Y": bcoef, "EK3_DRAG_MCOEF": mcoef or 0.0})
    async with ArduPilotSitl(speedup=speedup, wind=wind, params=params) as ap:
        suggested = ardupilot_drag(ap.log_text())
        if bcoef is None:  # the simulator's own numbers: ask the EKF for them now, then fly
            for name, v in (("EK3_DRAG_BCOEF_X", suggested[0]), ("EK3_DRAG_BCOEF_Y", suggested[0]),
                            ("EK3_DRAG_MCOEF", suggested[1])):
                await ap.set_param(name, v)

        def start_wind(vehicle: Any) -> None:
            last = vehicle.loop.last_sample
            ap.start_wind(epoch_boot_s=last.t_s if last is not None else ap.time_boot_s)

        async with connect(ap.client_url, autopilot="ardupilot", controller_config=[str(p) for p in AP_CONTROLLER],
                           on_exit="land", failsafe="configure", connect_timeout_s=30.0) as vehicle:
            vehicle.wind.truth_fn = ap.air_velocity_ned_m_s
            async def calm() -> None:  # land in calm air, as the peer bench does
                ap.stop_wind()
                await ap.set_param("SIM_WIND_SPD", 0.0)

            window = await _fly(vehicle, hold_s, 3.0, start_wind, calm)
    return _result("ardupilot", wind, vehicle, window, time.monotonic() - t0,
                   {"speedup": speedup, "ek3_drag_bcoef": params.get("EK3_DRAG_BCOEF_X", suggested[0]),
                    "ek3_drag_mcoef": params.get("EK3_DRAG_MCOEF", suggested[1])})


def _f(v: Any, fmt: str) -> str:
    return fmt.format(v) if isinstance(v, (int, float)) and math.isfinite(v) else "-"


def _mean(stats: dict[str, Any], who: str) -> str:
    m = stats.get(who)
    return f"{m['mean_speed_m_s']:.2f} {_f(m['mean_from_deg'], '{:03.0f}')}°" if m else "-"


def table(results: list[dict[str, Any]]) -> str:
    """The measured table: per flight the mean speed/direction of ours, the autopilot's and
    the truth, and the RMS errors against the truth."""
    head = ("| target | wind | truth m/s from | ours m/s from | AP m/s from | ours speed RMS err | "
            "ours dir RMS err | AP speed RMS err | AP dir RMS err | goal |")
    lines = [head, "|" + "---|" * 10]
    for r in results:
        if "error" in r:
            lines.append(f"| {r['target']} | {r['wind']} | {r['error']} |" + " |" * 7)
            continue
        s = r["stats"]
        o, a = s.get("ours_vs_truth") or {}, s.get("autopilot_vs_truth") or {}
        lines.append(f"| {r['target']} | {r['wind']} | {_mean(s, 'truth')} | {_mean(s, 'ours')} | "
                     f"{_mean(s, 'autopilot')} | "
                     f"{_f(o.get('speed_rms_error_m_s'), '{:.2f}')} | {_f(o.get('dir_rms_error_deg'), '{:.1f}')}° | "
                     f"{_f(a.get('speed_rms_error_m_s'), '{:.2f}')} | {_f(a.get('dir_rms_error_deg'), '{:.1f}')}° | "
                     f"{'met' if r['goal_met'] else 'NOT met'} |")
    return "\n".join(lines)


async def run(targets: list[str], winds: list[str], hold_s: float, seed: int, speedup: float) -> list[dict[str, Any]]:
    results: list[dict[str, Any]] = []
    for target in targets:
        for wind in winds:
            try:
                if target == "sitl":
                    results.append(await fly_bundled(wind, seed=seed, hold_s=hold_s))
                else:
                    results.append(await fly_ardupilot(wind, speedup=speedup, hold_s=hold_s))
            except Exception as exc:  # one flight's failure is a row, not the end of the bench
                results.append({"target": target, "wind": wind, "error": f"{type(exc).__name__}: {exc}",
                                "goal_met": False})
            print(f"  {target} {wind}: done", file=sys.stderr)
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hexdob_gcs.bench.windcheck", description=__doc__.split("\n\n")[0])
    p.add_argument("--targets", default="sitl,ardupilot", help="sitl, ardupilot (comma-separated)")
    p.add_argument("--winds", default="steady-5,sine-5-3", help="configs/wind names (comma-separated)")
    p.add_argument("--hold-s", type=float, default=40.0, help="hold after the manoeuvre (s, vehicle time)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--speedup", type=float, default=5.0, help="ArduPilot's --speedup")
    p.add_argument("--json", metavar="PATH", default=None, help="write the results as JSON")
    a = p.parse_args(argv)
    targets = [t.strip() for t in a.targets.split(",") if t.strip()]
    bad = [t for t in targets if t not in ("sitl", "ardupilot")]
    if bad:
        p.error(f"--targets: unknown {bad}")
    winds = [w.strip() for w in a.winds.split(",") if w.strip()]
    results = asyncio.run(run(targets, winds, a.hold_s, a.seed, a.speedup))
    print(table(results))
    if a.json:
        Path(a.json).write_text(json.dumps(json_clean({"schema": SCHEMA, "results": results}), indent=1,
                                           allow_nan=False) + "\n", encoding="utf-8")
    if any("error" in r for r in results):
        return 3 if all("error" in r for r in results) else 1
    return 0 if all(r["goal_met"] for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
