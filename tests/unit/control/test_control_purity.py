"""The control core imports nothing of the app.

``hexdob_gcs.control`` may use numpy, scipy, the standard library, its own modules and two
shared value modules of the package, kept on purpose:

- ``hexdob_gcs.frames``: the one place of the NED/FRD and ``[w, x, y, z]`` quaternion
  conventions (pure math on numpy; ARCHITECTURE.md rule 2: conversions live in one
  module), used by the attitude map, the cascade and the controller;
- ``hexdob_gcs.types``: the plain frozen dataclasses the controller takes and returns
  (``VehicleState``, ``Setpoint``, ``AttitudeTarget``, ``ControlDiagnostics``), so the
  loop, the log and the console share one vocabulary.

Neither imports anything else of the app; this test would see it if one did (they are
imported in the same subprocess). Everything else (config, schema, link, runner, …) is
the edge: :mod:`hexdob_gcs.named_controllers` builds the core's plain values from the configs.
"""

from __future__ import annotations

import subprocess
import sys

ALLOWED = ("hexdob_gcs", "hexdob_gcs.frames", "hexdob_gcs.types")


def test_control_imports_nothing_of_the_app_but_frames_and_types() -> None:
    code = (
        "import importlib, pkgutil, sys\n"
        "import hexdob_gcs.control as c\n"
        "mods = [m.name for m in pkgutil.walk_packages(c.__path__, 'hexdob_gcs.control.')]\n"
        "for m in mods:\n"
        "    importlib.import_module(m)\n"
        f"allowed = {ALLOWED!r}\n"
        "core = lambda m: m == 'hexdob_gcs.control' or m.startswith('hexdob_gcs.control.')\n"
        "app = sorted(m for m in sys.modules if m.split('.')[0] == 'hexdob_gcs'\n"
        "             and m not in allowed and not core(m))\n"
        "print(len(mods), ','.join(app))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         check=True)
    n, _, app = out.stdout.strip().partition(" ")
    assert int(n) >= 9, f"only {n} control modules found"  # the walk really imported them
    assert app == "", f"hexdob_gcs.control imported app modules: {app}"


def test_the_check_sees_an_app_import() -> None:
    """The same probe, on a module that does import the app, reports it (not vacuous)."""
    code = (
        "import sys\n"
        "import hexdob_gcs.named_controllers\n"
        f"allowed = {ALLOWED!r}\n"
        "core = lambda m: m == 'hexdob_gcs.control' or m.startswith('hexdob_gcs.control.')\n"
        "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] == 'hexdob_gcs'\n"
        "      and m not in allowed and not core(m))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         check=True)
    seen = out.stdout.strip().split(",")
    assert "hexdob_gcs.named_controllers" in seen and "hexdob_gcs.config" in seen
