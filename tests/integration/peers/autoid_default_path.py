"""Identify ArduPilot's SITL in flight from the default path: the DOB held off, the cascade alone.

What a new user's first flight does (issue 18): connect with the defaults (the thesis
model, which is wrong for this vehicle), hold the DOB off (``Vehicle.inhibit_dob``), take
off, hold, run :func:`hexdob_gcs.flight.autoid.identify_in_flight` with its defaults
(the amplitude chosen from the tilt margin the wind leaves), then, if the model was
applied, let the DOB in and hold again. Prints one JSON object (the identification, the
holds before and after)::

    python tests/integration/peers/autoid_default_path.py --wind sine-5-3 --json out/sine.json
    python tests/integration/peers/autoid_default_path.py --wind calm --tlog /tmp/calm.tlog

Not a test (a flight of 90-120 s of wall time at speed-up 5): the measurement behind the
identify page of the docs. ``test_peers_autoid.py`` flies a shorter version of it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[3]
if str(REPO) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(REPO))

from hexdob_gcs.api import connect  # noqa: E402
from hexdob_gcs.flight import autoid  # noqa: E402
from hexdob_gcs.flight.mission import ExciteSpec  # noqa: E402
from hexdob_gcs.jsonutil import json_clean  # noqa: E402
from sitl.peers import ArduPilotSitl  # noqa: E402


def _step(st: Any) -> dict[str, Any]:
    d = st.as_dict()
    keep = ("name", "completed", "error", "duration_s", "rms_horizontal_error_m", "max_horizontal_error_m",
            "max_tilt_deg", "rms_err_m", "max_err_m")
    return {k: d.get(k) for k in keep if k in d}


async def fly(wind: str, *, speedup: float, hold_s: float, after_s: float, tlog: str | None,
              instance: int | None, sets: dict[str, Any], n_draws: int) -> dict[str, Any]:
    out: dict[str, Any] = {"wind": wind, "speedup": speedup}
    t0 = time.monotonic()
    async with ArduPilotSitl(speedup=speedup, wind=wind, instance=instance) as ap, \
            connect(ap.client_url, controller="dob", failsafe="configure", tlog=tlog) as vehicle:
        vehicle.inhibit_dob("identifying: the cascade alone until the vehicle's own model is known")
        out["takeoff"] = _step(await vehicle.takeoff(2.0, climb_speed_m_s=0.7, settle_s=3.0))
        out["hold_before"] = _step(await vehicle.hold(hold_s))
        spec = ExciteSpec(**sets) if sets else None
        r = await autoid.identify_in_flight(vehicle, spec, n_draws=n_draws)
        out["identify"] = r.as_dict()
        for line in r.lines():
            print(line, flush=True)
        if r.applied:
            vehicle.allow_dob("the vehicle's own model is flown")
        out["hold_after"] = _step(await vehicle.hold(after_s))
        out["dob_after"] = not bool(vehicle.dob_inhibited)
        try:
            out["land"] = _step(await vehicle.land())
        except Exception as exc:
            out["land"] = {"error": str(exc)}
    out["wall_s"] = time.monotonic() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--wind", default="calm")
    p.add_argument("--speedup", type=float, default=5.0)
    p.add_argument("--hold-s", type=float, default=8.0, help="hold before the identify step (s)")
    p.add_argument("--after-s", type=float, default=30.0, help="hold after it (s)")
    p.add_argument("--tlog", default=None)
    p.add_argument("--instance", type=int, default=None)
    p.add_argument("--draws", type=int, default=100)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="an ExciteSpec field (as fly --identify-set)")
    p.add_argument("--json", default=None, help="also write the result here")
    a = p.parse_args(argv)
    res = asyncio.run(fly(a.wind, speedup=a.speedup, hold_s=a.hold_s, after_s=a.after_s, tlog=a.tlog,
                          instance=a.instance, sets=autoid.parse_sets(a.set), n_draws=a.draws))
    text = json.dumps(json_clean(res), allow_nan=False)
    if a.json:
        Path(a.json).write_text(text, encoding="utf-8")
    for k in ("hold_before", "hold_after"):
        print(k, res.get(k))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
