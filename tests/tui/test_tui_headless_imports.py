"""The headless modules never import textual (checked in a fresh interpreter)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

HEADLESS = [
    "hexdob_gcs.control",
    "hexdob_gcs.link",
    "hexdob_gcs.flight.loop",
    "hexdob_gcs.api",
    "hexdob_gcs.flight.mission",
    "hexdob_gcs.tlog",
    "hexdob_gcs.cli.fly",
    "hexdob_gcs.flight.autoid",
    "hexdob_gcs.flight.excite",
    "hexdob_gcs.identify",
    "hexdob_gcs.proxy",
    "hexdob_gcs.sweep",
    "hexdob_gcs.bench",
    "hexdob_gcs.cli.signing",
    "sitl",
    # the console's data side and its control process are headless too
    "hexdob_gcs.tui.backend",
    "hexdob_gcs.tui.live",
    "hexdob_gcs.tui.proc",
    "hexdob_gcs.cli.demo",
]


def _submodules(pkg: str) -> list[str]:
    """The package and its direct .py modules that exist in this tree."""
    spec = importlib.util.find_spec(pkg)
    assert spec is not None, f"{pkg} is missing"
    names = [pkg]
    if spec.submodule_search_locations:
        from pathlib import Path

        for loc in spec.submodule_search_locations:
            for f in sorted(Path(loc).glob("*.py")):
                if f.stem not in ("__init__", "__main__"):
                    names.append(f"{pkg}.{f.stem}")
    return names


def test_tui_headless_modules_do_not_import_textual() -> None:
    mods = [m for pkg in HEADLESS for m in _submodules(pkg)]
    assert "hexdob_gcs.flight.loop" in mods and "sitl.server" in mods
    code = (
        "import importlib, json, sys\n"
        f"mods = {mods!r}\n"
        "bad = {}\n"
        "for m in mods:\n"
        "    importlib.import_module(m)\n"
        "    hit = sorted(k for k in sys.modules if k == 'textual' or k.startswith('textual.'))\n"
        "    if hit: bad[m] = hit[:3]; break\n"
        "print(json.dumps({'bad': bad, 'n': len(mods)}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["bad"] == {}, f"textual imported by {result['bad']}"
    assert result["n"] >= len(HEADLESS)
