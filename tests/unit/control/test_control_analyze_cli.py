"""`hexdob-gcs analyze` output, and the purity of the control package."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hexdob_gcs.cli import main


def test_analyze_json_has_the_contract_keys(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "--json", "--delay-s", "0.1"]) == 0
    res = json.loads(capsys.readouterr().out)
    for key in ("delay_s", "q_a0", "q_a1", "tau_min_s", "tau_recommended_s", "margin", "hinf"):
        assert key in res
    assert res["delay_s"] == 0.1 and res["q_a0"] == 1.0 and res["q_a1"] == 2.0 and res["margin"] == 0.5
    norms = {h["tau_s"]: h["norm"] for h in res["hinf"]}
    expected = {0.04: 1.03, 0.05: 0.88, 0.10: 0.48, 0.25: 0.20}
    for tau, want in expected.items():
        assert abs(norms[tau] - want) <= max(0.01 * want, 0.005 + 1e-9)
    assert res["tau_min_s"] == pytest.approx(0.0418, abs=5e-4)
    assert res["tau_recommended_s"] == pytest.approx(0.096)
    assert res["full_loop"]["tau_min_s"] > res["tau_min_s"]


def test_analyze_options_and_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "--delay-s", "0.2", "--tau-s", "0.1", "--tau-s", "0.3",
                 "--margin", "0.4", "--q-a1", "2.0", "--q-a0", "1.0"]) == 0
    out = capsys.readouterr().out
    assert "tau=0.1" in out and "tau=0.3" in out and "tau_min" in out
    assert "tau_recommended" in out and "Q bandwidth" in out and "rad/s" in out and "Hz" in out
    assert "Td = 0.2" in out


def test_analyze_reads_the_config(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "c.toml"
    p.write_text("[controller]\ndelay_s = 0.05\nhinf_margin = 0.6\n", encoding="utf-8")
    assert main(["analyze", "--config", str(p), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["delay_s"] == 0.05 and res["margin"] == 0.6
    p.write_text("[controller]\nbogus = 1\n", encoding="utf-8")
    assert main(["analyze", "--config", str(p)]) == 2
    assert "controller.bogus" in capsys.readouterr().err


def test_importing_control_pulls_in_no_io_packages() -> None:
    code = (
        "import sys\n"
        "import hexdob_gcs.control as c\n"
        "import hexdob_gcs.control.controller, hexdob_gcs.control.axis_sim, hexdob_gcs.config\n"
        "bad = [m for m in ('pymavlink', 'mavsdk', 'textual', 'asyncio', 'grpc', 'rich', 'aiohttp')\n"
        "       if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         check=True)
    assert out.stdout.strip() == "", f"control core imported {out.stdout.strip()}"


def test_analyze_measured_delta_file(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    import numpy as np

    w = np.logspace(-2, 3, 4000)
    d = np.exp(-1j * w * 0.1) - 1.0
    p = tmp_path / "delta.csv"
    np.savetxt(p, np.column_stack([w, d.real, d.imag]), delimiter=",", header="w_rad_s,re,im")
    assert main(["analyze", "--json", "--delta-file", str(p)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["freq_data"]["tau_min_s"] == pytest.approx(res["tau_min_s"], rel=2e-3)
    p.write_text("1,2,3,4\n", encoding="utf-8")
    assert main(["analyze", "--delta-file", str(p)]) == 2
    assert "--delta-file" in (err := capsys.readouterr().err) and "expected 2 or 3 columns, got 4" in err, err
