"""The model the app ships for the bundled SITL's default airframe (``configs/models/``).

The bundled SITL's default airframe (``configs/sitl.toml``) is the thesis vehicle, whose
attitude loop the shipped controller config's model describes (``nominal_model = "pid"``
from ``configs/vehicle.toml``, 0.1 s of unmodelled delay). So the app needs no
identification step on it: :mod:`hexdob_gcs.flight.ownmodel` finds this model for it as it
finds a stored one, by the vehicle's identity (the uid of its airframe,
:func:`sitl.plant_config.airframe_uid`) and the fingerprint of its attitude-loop
parameters. Another airframe has another uid, another ``SIM_ATT_DELAY`` another
fingerprint: a vehicle like any other, identified in flight.

One file per autopilot face (the key names the autopilot). ``python -m sitl.shipped_model``
writes them; ``--check`` exits 1 when the files in the tree are not what it would write
(a test runs it), so a change of the airframe or the shipped model cannot leave them stale.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hexdob_gcs.config import CONFIG_DIR, DEFAULT_CONTROLLER_TOML, MODEL_KEYS
from hexdob_gcs.flight.models import BUNDLED_SITL_READS, FINGERPRINT_READS
from hexdob_gcs.identify.snippet import toml_value
from hexdob_gcs.identify.store import (
    AxisSummary,
    LinkInfo,
    VehicleIdentity,
    fingerprint_of,
    model_table_text,
)
from hexdob_gcs.schema import load_toml_table
from hexdob_gcs.types import Autopilot
from sitl.param_table import ParamTable
from sitl.plant_config import airframe_uid, load_plant_config

FACES = ("px4", "ardupilot")
#: The folder the app looks in (:data:`hexdob_gcs.flight.ownmodel.SHIPPED_MODELS_DIR`).
OUT_DIR = CONFIG_DIR / "models"
#: The date the files carry (fixed, so that writing them again changes nothing).
SAVED_UTC = "2026-12-24T00:00:00Z"
SYSTEM_ID = 1


def shipped_model(face: str) -> tuple[str, str]:
    """``(key, text)`` of the shipped model file for the bundled SITL's ``face``."""
    cfg = load_plant_config(None)
    identity = VehicleIdentity.from_vehicle(face, SYSTEM_ID, uid=airframe_uid(cfg),
                                            note="bundled SITL, default airframe")
    table = ParamTable(face, {"SIM_ATT_DELAY": cfg.attitude.attitude_delay_s})
    names = (*FINGERPRINT_READS[Autopilot(face)], *BUNDLED_SITL_READS)
    fp = fingerprint_of({n: table[n] for n in names if n in table})
    shipped = load_toml_table(DEFAULT_CONTROLLER_TOML, "controller")
    delay = float(cfg.attitude.attitude_delay_s)
    reason = "shipped: the thesis vehicle's model (configs/controller.toml), not fitted"
    axes = [AxisSummary(ax, "ok", str(shipped.get("nominal_model", "pid")), delay, reason=reason)
            for ax in ("roll", "pitch")]
    lines = ["# The model hexdob-gcs ships for the bundled SITL's default airframe (configs/sitl.toml):",
             "# the shipped controller config's own model. Written by `python -m sitl.shipped_model`.",
             "[controller]"]
    lines += [f"{k} = {toml_value(shipped[k])}" for k in (*MODEL_KEYS, "hinf_margin") if k in shipped]
    text = "\n".join(lines) + "\n" + model_table_text(identity.key, identity, axes, fp,
                                                      LinkInfo("udpin", "pymavlink", 100.0), SAVED_UTC)
    return identity.key, text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.shipped_model", description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 when the files differ from what would be written")
    p.add_argument("--out", type=Path, default=OUT_DIR, help=f"folder (default {OUT_DIR})")
    args = p.parse_args(argv)
    stale = []
    for face in FACES:
        key, text = shipped_model(face)
        path = args.out / f"{key}.toml"
        if args.check:
            if not path.is_file() or path.read_text(encoding="utf-8") != text:
                stale.append(str(path))
            continue
        args.out.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        print(path)
    if stale:
        print(f"stale shipped model(s): {', '.join(stale)}; run `python -m sitl.shipped_model`", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
