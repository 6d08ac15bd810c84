"""``hexdob-gcs log info|csv`` on a log written by the TlogWriter."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs.cli import main
from hexdob_gcs.tlog import DIAG_COLUMNS, TlogWriter
from hexdob_gcs.types import ControlDiagnostics, Setpoint, VehicleState


def _log(path: Path) -> None:
    vmav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    with TlogWriter(path) as w:
        w.write_packet(vmav.statustext_encode(4, b"Offboard lost: Hold").pack(vmav))
        for k in range(10):
            t = 5.0 + 0.01 * k
            w.write_truth(t, (-1.0, 0.5, 0.0))
            d = ControlDiagnostics((0.1, 0.2), (0.3, 0.4), (-0.9, 0.4 + k * 0.01), 5.0, 0.4, False, False, True)
            w.write_diagnostics(t, d, setpoint=Setpoint((0.0, 0.0, -2.0)),
                                state=VehicleState(t, (0.3, 0.4, -2.0), (0, 0, 0), (1, 0, 0, 0)))


def test_app_log_csv_and_info(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "f.tlog"
    _log(log)
    out = tmp_path / "f.csv"
    assert main(["log", "csv", str(log), "-o", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0]) == list(DIAG_COLUMNS)
    assert len(rows) == 10
    assert float(rows[0]["t_s"]) == 5.0
    assert float(rows[3]["dhat_e_m_s2"]) == pytest.approx(0.43)
    assert float(rows[3]["wind_true_n_m_s2"]) == -1.0
    assert float(rows[3]["pos_e_m"]) == pytest.approx(0.4)
    capsys.readouterr()
    assert main(["log", "info", str(log)]) == 0
    text = capsys.readouterr().out
    assert "control periods: 10" in text
    assert "RMS 0.500 m" in text  # |(0.3, 0.4)| from the setpoint
    assert "Offboard lost: Hold" in text
    assert main(["log", "csv", str(log), "--type", "STATUSTEXT"]) == 0
    assert "Offboard lost: Hold" in capsys.readouterr().out


def test_app_log_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["log", "info", str(tmp_path / "none.tlog")]) == 2
    assert "no such log file" in capsys.readouterr().err
    empty = tmp_path / "e.tlog"
    TlogWriter(empty).close()
    assert main(["log", "csv", str(empty), "-o", str(tmp_path / "e.csv")]) == 1
    assert "no control-period diagnostics" in capsys.readouterr().err
