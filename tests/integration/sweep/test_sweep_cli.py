"""``hexdob-gcs sweep`` stopped with Ctrl-C resumes where it stopped; ``tune`` writes a
controller config that loads; ``--plot`` draws the map."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.cli import main
from hexdob_gcs.config import load_controller_config

from .conftest import SMALL_SPEC, stored_metrics, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _lines(p: Path) -> int:
    return len(p.read_text().splitlines()) if p.exists() else 0


@pytest.mark.timeout(300)
def test_ctrl_c_then_the_same_command_resumes(small_spec: Path, tmp_path: Path, reference: dict[str, Any]) -> None:
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "hexdob_gcs", "sweep", str(small_spec), "--workers", "1", "--out", str(out),
           "--no-progress"]
    results = out / "flights.jsonl"
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        wait_for(lambda: _lines(results) >= 2, 180, "two stored flights", proc)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "run the same command again" in err
    done = stored_metrics(results)  # every line whole, no flight twice
    assert 2 <= len(done) < 8
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stderr
    assert f"{len(done)} already in" in again.stderr and f"{8 - len(done)} to fly" in again.stderr
    assert stored_metrics(results) == reference


@pytest.mark.timeout(300)
def test_tune_writes_a_loadable_config_and_reports_the_gain(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "tune.toml"
    spec.write_text(SMALL_SPEC.replace("[grid.controller]\nq_tau_s = [0.07, 0.12]\n", "")
                    .replace("seeds = 2", "seeds = 1")
                    + "\n[tune]\ntau_s = { low = 0.08, high = 0.3 }\na1 = [2.0]\ncoarse = 2\nrefine = 0\n")
    written = tmp_path / "tuned.toml"
    rc = main(["tune", str(spec), "--workers", "2", "--out", str(tmp_path / "t"), "--write", str(written),
               "--no-progress"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "better than current" in cap.out and "current config" in cap.out
    cfg = load_controller_config(written)
    assert 0.08 <= cfg.q_tau_s <= 0.3 and cfg.q_a1 == 2.0
    assert cfg.delay_s == pytest.approx(0.15)  # the largest delay of the spec, none modelled
    text = written.read_text()
    assert text.startswith("# written by hexdob-gcs tune") and "[controller]" in text


@pytest.mark.timeout(300)
def test_plot_draws_the_tau_delay_map(small_spec: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib", reason="--plot needs the optional plot extra (matplotlib)")
    png = tmp_path / "map.png"
    rc = main(["sweep", str(small_spec), "--workers", "1", "--out", str(tmp_path / "o"), "--plot", str(png),
               "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert len(summary["cells"]) == 4 and all(c["n"] == 2 for c in summary["cells"])
