"""The model guard against the public wind suite: does it ever fire where the model fits?

``python -m hexdob_gcs.bench.guardcheck`` flies every scenario of the public suite
(``configs/bench/``) with every controller that flies a DOB (``dob``, ``dob-thesis``)
and each seed in the in-process engine (:func:`hexdob_gcs.bench.engine.fly_inprocess`,
the bundled SITL's own core; it agrees with the lockstep MAVLink flight within 2 %),
take-off included, and feeds the guard's detector (:class:`~hexdob_gcs.control.guard.ModelGuard`)
the periods the live guard would see: d̂, the tilt limit hit (the trace's ``saturated``,
tilt or thrust: counting more periods as saturated than the live guard does), only while
the DOB is on. It prints, per run, the detector's largest counting score (1 is the
threshold), the ring and saturation it saw, and any trip; exit 1 when one tripped.

``--traces DIR...`` replays saved traces instead: the bench's (``hexdob-gcs bench
--traces DIR``, MAVLink lockstep flights) and the ArduPilot peer's (``bench --peer
ardupilot --traces DIR``: its ``app`` array, record time only).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hexdob_gcs.control.guard import GuardSpec, ModelGuard

DOB_CONTROLLERS = ("dob", "dob-thesis")


@dataclass
class Replay:
    """What the detector made of one flight."""

    name: str
    periods: int
    peak_score: float
    ring_max_m_s2: float
    saturation_max: float
    trips_t_s: list[float] = field(default_factory=list)


def replay(name: str, t_s: Any, d_hat: Any, saturated: Any, dob_on: Any, dt_s: float = 0.01,
           spec: GuardSpec | None = None) -> Replay:
    """Feed the detector one flight's periods (arrays: times s, d̂ (N, 2) m/s², saturated,
    DOB on); rearmed after each trip, as the live guard does."""
    g = ModelGuard(dt_s, spec)
    out = Replay(name, int(len(t_s)), 0.0, 0.0, 0.0)
    dh = np.asarray(d_hat, dtype=float)
    sat = np.asarray(saturated, dtype=bool)
    on = np.asarray(dob_on, dtype=bool)
    for i in range(len(t_s)):
        if g.update(float(dh[i, 0]), float(dh[i, 1]), bool(sat[i]), bool(on[i])):
            out.trips_t_s.append(float(t_s[i]))
            g.rearm()
        if g.active_s > g.spec.grace_s:
            out.ring_max_m_s2 = max(out.ring_max_m_s2, g.ring_m_s2)
            out.saturation_max = max(out.saturation_max, g.saturation)
        out.peak_score = max(out.peak_score, g.counting_score)
    return out


def replay_file(path: Path, spec: GuardSpec | None = None) -> Replay | None:
    """A saved trace (bench or ArduPilot peer); None for a run without a DOB flown."""
    with np.load(path) as z:
        if "app" in z.files:  # bench --peer: <scenario>_<row>_<seed>.npz, the DOB on throughout
            if path.stem.rsplit("_", 2)[-2] not in DOB_CONTROLLERS:
                return None
            cols = [str(c) for c in z["app_columns"]]
            a = z["app"]
            col = {c: a[:, i] for i, c in enumerate(cols)}
            dh = np.c_[col["d_hat_n_m_s2"], col["d_hat_e_m_s2"]]
            return replay(f"{path.parent.name}/{path.stem}", col["t_s"], dh, col["tilt_saturated"] > 0.5, np.ones(len(a), bool),
                          spec=spec)
        if not z["dob_on"].any():
            return None
        return replay(f"{path.parent.name}/{path.stem}", z["t_s"], z["d_hat_m_s2"], z["saturated"], z["dob_on"], spec=spec)


def fly_suite(seeds: list[int], scenarios: list[str] | None = None, controllers: tuple[str, ...] = DOB_CONTROLLERS,
              duration_s: float | None = None, spec: GuardSpec | None = None) -> list[Replay]:
    """Fly the suite in-process and replay each flight (see the module docstring)."""
    from dataclasses import replace

    from hexdob_gcs.bench.engine import fly_inprocess
    from hexdob_gcs.bench.runs import RunSpec
    from hexdob_gcs.bench.scenarios import load_suite

    out = []
    for scn in load_suite(scenarios):
        if duration_s is not None:
            scn = replace(scn, duration_s=duration_s)
        for ctl in controllers:
            for seed in seeds:
                res = fly_inprocess(RunSpec(scn, ctl, seed))
                tr = res.trace
                out.append(replay(f"{scn.name} {ctl} seed {seed}", tr.t_s, tr.d_hat_m_s2, tr.saturated,
                                  tr.dob_on, spec=spec))
    return out


def _line(r: Replay) -> str:
    trips = ", ".join(f"{t:.1f}" for t in r.trips_t_s) or "none"
    return (f"{r.name:<40} peak score {r.peak_score:5.2f}  ring max {r.ring_max_m_s2:5.2f} m/s2  "
            f"saturation max {r.saturation_max:4.2f}  trips at t = {trips}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hexdob_gcs.bench.guardcheck", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=1, help="seeds per scenario and controller (default 1)")
    ap.add_argument("--seed-base", type=int, default=0)
    ap.add_argument("--scenario", action="append", help="a scenario of the suite (default all; repeatable)")
    ap.add_argument("--duration", type=float, help="recorded seconds per flight (default the scenario's)")
    ap.add_argument("--traces", nargs="+", metavar="DIR", help="replay the .npz traces in these folders instead")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    if args.traces:
        found = [replay_file(p) for d in args.traces for p in sorted(Path(d).glob("*.npz"))]
        runs = [r for r in found if r is not None]
    else:
        runs = fly_suite(list(range(args.seed_base, args.seed_base + args.seeds)), args.scenario,
                         duration_s=args.duration)
    for r in runs:
        print(_line(r))
    worst = max(runs, key=lambda r: r.peak_score, default=None)
    tripped = [r.name for r in runs if r.trips_t_s]
    if worst is not None:
        print(f"{len(runs)} flights; largest counting score {worst.peak_score:.2f} ({worst.name}), threshold 1; "
              f"largest ring {max(r.ring_max_m_s2 for r in runs):.2f} m/s2 (limit {GuardSpec().ring_limit_m_s2:g} "
              f"with saturation >= {GuardSpec().saturation_confirm:g}, {GuardSpec().ring_alone:g}x alone); "
              f"tripped: {', '.join(tripped) or 'none'}")
    if args.json:
        Path(args.json).write_text(json.dumps([asdict(r) for r in runs], indent=1, default=lambda x: None
                                              if isinstance(x, float) and not math.isfinite(x) else x))
    return 1 if tripped else 0


if __name__ == "__main__":
    sys.exit(main())
