"""The DOB's acceleration on PX4's SITL against SIH's ground truth (a measurement, not a test).

::

    python -m sitl.peers.px4_dhat --out /tmp/px4dhat          # calm, identify by default, DOB hold
    python -m sitl.peers.px4_dhat --analyse /tmp/px4dhat       # the numbers again from the files

Flies what ``fly`` flies for a new user on PX4 (no model, an empty store: the cascade
alone holds, the identify step, the DOB on the fit and its check against the cascade),
then holds ``--hold-s`` more. Writes the app's tlog (every message both ways), the loop's
samples (d̂, u, the state's acceleration) and SIH's truth (``HIL_STATE_QUATERNION`` on
19410+i: attitude, NED acceleration) as JSON lines, and prints what the app's
acceleration is against the truth: bias, RMS and the 0.05–0.5 Hz band, the EKF's tilt
error, the time offset between HIGHRES_IMU and ATTITUDE_QUATERNION.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from sitl.peers.mavconn import MavConn
from sitl.peers.px4 import Px4Sitl

G = 9.80665


def _q_rot(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> tuple[float, float, float]:
    w, x, y, z = q
    fx, fy, fz = v
    return ((1 - 2 * (y * y + z * z)) * fx + 2 * (x * y - w * z) * fy + 2 * (x * z + w * y) * fz,
            2 * (x * y + w * z) * fx + (1 - 2 * (x * x + z * z)) * fy + 2 * (y * z - w * x) * fz,
            2 * (x * z - w * y) * fx + 2 * (y * z + w * x) * fy + (1 - 2 * (x * x + y * y)) * fz)


def _tilt(q: tuple[float, float, float, float]) -> tuple[float, float]:
    """The body z axis's horizontal lean (north, east components of -z_body), rad."""
    bz = _q_rot(q, (0.0, 0.0, -1.0))
    return bz[0], bz[1]


async def fly(args: argparse.Namespace) -> dict[str, Any]:
    from hexdob_gcs.api import connect
    from hexdob_gcs.flight import ownmodel
    from hexdob_gcs.identify.store import ModelStore

    out = Path(args.out)
    await asyncio.to_thread(out.mkdir, parents=True, exist_ok=True)
    res: dict[str, Any] = {}
    kw: dict[str, Any] = {"wind": args.wind}
    if args.build:
        kw["build"] = args.build
    async with Px4Sitl(**kw) as px:
        truth_f = (out / "truth.jsonl").open("w")
        tconn = await MavConn.open_url(px.truth_url, src_system=250, src_component=190)

        def on_truth(m: Any) -> None:
            if m.get_type() == "HIL_STATE_QUATERNION":
                truth_f.write(json.dumps({"t": m.time_usec * 1e-6, "mono": time.monotonic(),
                                          "q": list(m.attitude_quaternion), "acc_mg": [m.xacc, m.yacc, m.zacc],
                                          "v": [m.vx * 0.01, m.vy * 0.01, m.vz * 0.01]}) + "\n")

        tconn.add_listener(on_truth)
        samples_f = (out / "samples.jsonl").open("w")

        def on_sample(s: Any) -> None:
            if s.state is None or s.diag is None:
                return
            d = s.diag
            samples_f.write(json.dumps({"t": s.t_s, "mono": s.mono_s, "acc": list(s.state.accel_ned_m_s2),
                                        "q": list(s.state.q_wxyz), "pos": list(s.state.position_ned_m),
                                        "sp": list(s.setpoint.position_ned_m), "dhat": list(d.d_hat_m_s2),
                                        "u": list(d.u_m_s2), "ur": list(d.u_r_m_s2), "dob": d.dob_enabled,
                                        "thrust": d.thrust_norm}) + "\n")

        if args.store:
            import shutil

            shutil.copytree(args.store, out / "store", dirs_exist_ok=True)
        store = ModelStore(out / "store")
        opts: dict[str, Any] = {"on_exit": "land", "failsafe": "configure", "connect_timeout_s": 30.0,
                                "model": args.model, "model_store": store, "tlog": str(out / "flight.tlog")}
        if args.controller_config:
            opts["controller_config"] = args.controller_config
        async with connect(px.client_url, "pymavlink", args.controller, **opts) as vehicle:
            vehicle.loop.add_sample_listener(on_sample)
            res["choice_before"] = vehicle.model_choice.text if vehicle.model_choice else None
            await vehicle.takeoff(2.0, climb_speed_m_s=1.0, settle_s=2.0)
            steps = []
            if args.ab:
                res["ab"] = await _ab(vehicle, args)
            elif args.controller == "dob" and args.model == "auto":
                run = await ownmodel.identify_now(vehicle)
                res["identify"] = run.lines()
                res["verdict"] = vehicle.model_choice.verdict
            st = await vehicle.hold(args.hold_s)
            steps.append(st.as_dict())
            res["hold"] = {k: steps[-1].get(k) for k in ("rms_err_m", "max_err_m", "duration_s")}
            res["steps"] = [(s.name, float(getattr(s, "rms_err_m", math.nan))) for s in vehicle.steps]
            res["choice_after"] = vehicle.model_choice.text if vehicle.model_choice else None
            await vehicle.land()
        tconn.close()
        truth_f.close()
        samples_f.close()
    (out / "result.json").write_text(json.dumps(res, indent=1, default=str))
    return res


async def _ab(vehicle: Any, args: argparse.Namespace) -> list[dict[str, Any]]:
    """Alternate holds in one flight: the cascade alone, the DOB on the IMU's acceleration,
    the DOB on the EKF velocity's; ``--ab-reps`` rounds of ``--ab-hold-s`` after 4 s settling."""
    hub = vehicle.link.hub
    rows: list[dict[str, Any]] = []
    for rep in range(args.ab_reps):
        for cond in ("cascade", "imu", "velocity"):
            if cond == "cascade":
                vehicle.inhibit_dob("ab: the cascade alone")
            else:
                hub.accel_source = cond
                vehicle.allow_dob("ab: the DOB")
            await vehicle.hold(4.0)
            st = await vehicle.hold(args.ab_hold_s)
            rows.append({"rep": rep, "cond": cond, "rms_err_m": float(st.rms_err_m), "t_end": vehicle.loop.last_sample.t_s})
            print(rows[-1], flush=True)
    return rows


def _read_tlog(path: Path) -> dict[str, list[Any]]:
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path), dialect="common")
    got: dict[str, list[Any]] = {"imu": [], "att": [], "attq": [], "pos": []}
    while True:
        m = mlog.recv_match(type=["HIGHRES_IMU", "ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED"])
        if m is None:
            break
        ts = getattr(m, "_timestamp", math.nan)
        k = m.get_type()
        if k == "HIGHRES_IMU":
            got["imu"].append((m.time_usec * 1e-6, ts, m.xacc, m.yacc, m.zacc))
        elif k == "ATTITUDE_QUATERNION":
            got["attq"].append((m.time_boot_ms * 1e-3, ts, m.q1, m.q2, m.q3, m.q4))
        elif k == "ATTITUDE":
            got["att"].append((m.time_boot_ms * 1e-3, ts))
        else:
            got["pos"].append((m.time_boot_ms * 1e-3, ts, m.x, m.y))
    return got


def _band(t: np.ndarray, x: np.ndarray, lo: float, hi: float) -> float:
    """RMS of ``x`` in [lo, hi] Hz (uniformly resampled at 20 Hz, FFT mask)."""
    if len(t) < 40:
        return math.nan
    tt = np.arange(t[0], t[-1], 0.05)
    xx = np.interp(tt, t, x)
    xx = xx - xx.mean()
    f = np.fft.rfftfreq(len(xx), 0.05)
    spec = np.fft.rfft(xx)
    spec[(f < lo) | (f > hi)] = 0
    return float(np.sqrt(np.mean(np.fft.irfft(spec, len(xx)) ** 2)))


def analyse(folder: str | Path, t_from: float | None = None) -> dict[str, Any]:
    d = Path(folder)
    truth = [json.loads(x) for x in (d / "truth.jsonl").read_text().splitlines() if x]
    smp = [json.loads(x) for x in (d / "samples.jsonl").read_text().splitlines() if x]
    tl = _read_tlog(d / "flight.tlog")
    # SIH's HIL_STATE_QUATERNION has time_usec 0 and no acceleration: aligned by arrival
    # (monotonic s), the acceleration from its velocity (cm/s), smoothed over 0.2 s
    tt = np.array([r["mono"] for r in truth])
    tv = np.array([r["v"] for r in truth], dtype=float)
    keep = np.concatenate([[True], np.diff(tt) > 1e-4])
    tt, tv, truth = tt[keep], tv[keep], [r for r, k in zip(truth, keep, strict=True) if k]
    kern = np.ones(5) / 5.0
    tvs = np.stack([np.convolve(tv[:, k], kern, mode="same") for k in range(3)], axis=1)
    tacc = np.stack([np.gradient(tvs[:, k], tt) for k in range(3)], axis=1)
    ttilt = np.array([_tilt(tuple(r["q"])) for r in truth])
    dob = [s for s in smp if s["dob"]]
    sel = dob if dob else smp
    if t_from is not None:
        sel = [s for s in sel if s["t"] >= t_from]
    sel = [s for s in sel if math.isfinite(s["mono"])]
    st = np.array([s["mono"] for s in sel])
    sacc = np.array([s["acc"] for s in sel])
    stilt = np.array([_tilt(tuple(s["q"])) for s in sel])
    dh = np.array([s["dhat"] for s in sel])
    out: dict[str, Any] = {"n_truth": len(truth), "n_samples": len(sel), "t": [float(st[0]), float(st[-1])]}
    ok = (st > tt[0]) & (st < tt[-1])
    st, sacc, stilt, dh = st[ok], sacc[ok], stilt[ok], dh[ok]
    tr_acc = np.stack([np.interp(st, tt, tacc[:, k]) for k in range(3)], axis=1)
    tr_tilt = np.stack([np.interp(st, tt, ttilt[:, k]) for k in range(2)], axis=1)
    err = sacc[:, :2] - tr_acc[:, :2]
    terr = stilt - tr_tilt
    for k, ax in enumerate("NE"):
        out[f"acc_err_{ax}"] = {"mean": float(err[:, k].mean()), "rms": float(np.sqrt((err[:, k] ** 2).mean())),
                                "band_0.05-0.5Hz": _band(st, err[:, k], 0.05, 0.5)}
        out[f"tilt_err_{ax}_deg"] = {"mean": math.degrees(terr[:, k].mean()),
                                     "rms": math.degrees(math.sqrt((terr[:, k] ** 2).mean())),
                                     "band_0.05-0.5Hz": math.degrees(_band(st, terr[:, k], 0.05, 0.5))}
        out[f"dhat_{ax}"] = {"mean": float(dh[:, k].mean()), "std": float(dh[:, k].std()),
                             "band_0.05-0.5Hz": _band(st, dh[:, k], 0.05, 0.5)}
        out[f"true_acc_{ax}_std"] = float(tr_acc[:, k].std())
        out[f"corr_dhat_accerr_{ax}"] = float(np.corrcoef(dh[:, k], err[:, k])[0, 1])
    imu_t = np.array([r[0] for r in tl["imu"]])
    att_t = np.array([r[0] for r in tl["attq"]])
    out["imu_hz"] = float((len(imu_t) - 1) / (imu_t[-1] - imu_t[0])) if len(imu_t) > 1 else math.nan
    out["attq_hz"] = float((len(att_t) - 1) / (att_t[-1] - att_t[0])) if len(att_t) > 1 else math.nan
    if len(imu_t) > 1 and len(att_t) > 1:
        # for each IMU sample, the newest ATTITUDE_QUATERNION received before it, time difference
        arr_imu = np.array([r[1] for r in tl["imu"]])
        arr_att = np.array([r[1] for r in tl["attq"]])
        idx = np.searchsorted(arr_att, arr_imu) - 1
        good = idx >= 0
        dt = imu_t[good] - att_t[idx[good]]
        out["imu_minus_att_time_s"] = {"mean": float(dt.mean()), "p5": float(np.percentile(dt, 5)),
                                       "p95": float(np.percentile(dt, 95))}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="/tmp/px4dhat")
    p.add_argument("--analyse", default=None, help="only analyse this folder")
    p.add_argument("--from-t", type=float, default=None, help="analyse from this vehicle time (s)")
    p.add_argument("--wind", default="calm")
    p.add_argument("--build", default=None)
    p.add_argument("--controller", default="dob")
    p.add_argument("--model", default="auto")
    p.add_argument("--controller-config", action="append", default=[])
    p.add_argument("--hold-s", type=float, default=20.0)
    p.add_argument("--ab", action="store_true", help="alternate cascade / DOB-imu / DOB-velocity holds")
    p.add_argument("--ab-reps", type=int, default=3)
    p.add_argument("--ab-hold-s", type=float, default=15.0)
    p.add_argument("--store", default=None, help="copy this model store in first")
    a = p.parse_args(argv)
    if a.analyse is None:
        res = asyncio.run(fly(a))
        print(json.dumps(res, indent=1, default=str))
    print(json.dumps(analyse(a.analyse or a.out, a.from_t), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
