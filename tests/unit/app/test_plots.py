"""``log plot`` draws a flight (PNG); bad input is one line naming the file and exit 2;
without matplotlib every plot says how to install it (the ``plot`` extra)."""

from __future__ import annotations

import builtins
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.cli import main
from hexdob_gcs.tlog import TlogWriter
from hexdob_gcs.types import ControlDiagnostics, Setpoint, VehicleState

DATA = Path(__file__).resolve().parents[2] / "data"
PNG = b"\x89PNG\r\n\x1a\n"


def _flight_with_wind(path: Path) -> None:
    """A short flight as the app logs it, with the wind estimate and a marker."""
    with TlogWriter(path) as w:
        for k in range(300):
            t = 10.0 + 0.01 * k
            d = ControlDiagnostics((0.1, 0.2), (0.3, 0.4), (-0.9, 0.4), 5.0, 0.4, False, False, k > 100)
            w.write_diagnostics(t, d, setpoint=Setpoint((0.0, 0.0, -2.0)),
                                state=VehicleState(t, (0.01 * k, 0.0, -2.0), (0, 0, 0), (1, 0, 0, 0)))
            if k % 100 == 0:
                w.write_marker(t, "WIND_SPD", 4.0 + 0.01 * k)
                w.write_marker(t, "WIND_DIR", 270.0)
        w.write_marker(11.0, "EXCITE", 1.0)
        w.write_statustext("DOB model: second-order")


def test_log_plot_of_a_flown_tlog(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "flight.png"
    assert main(["log", "plot", str(DATA / "app_identify.tlog"), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG
    assert f"plot: {out}" in capsys.readouterr().err


def test_log_plot_with_the_wind_estimate(tmp_path: Path) -> None:
    import matplotlib.image

    from hexdob_gcs.cli.log import flight_series

    log, out = tmp_path / "f.tlog", tmp_path / "f.png"
    _flight_with_wind(log)
    s, why = flight_series(log)
    assert why == "" and s is not None
    assert s.wind_speed_m_s is not None and list(s.wind_speed_m_s) == pytest.approx([4.0, 5.0, 6.0])
    assert [e[1] for e in s.events] == ["identify start", "DOB model: second-order"]
    assert s.dob_on is not None and s.dob_on[0] == 0.0 and s.dob_on[-1] == 1.0
    assert main(["log", "plot", str(log), "-o", str(out)]) == 0
    assert matplotlib.image.imread(out).shape[0] > 500  # three panels


@pytest.mark.parametrize("content,words", [(b"", "the file is empty"),
                                           (b"this is not a tlog at all\n" * 10, "not a MAVLink .tlog")])
def test_log_plot_bad_log_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                 content: bytes, words: str) -> None:
    log = tmp_path / "bad.tlog"
    log.write_bytes(content)
    assert main(["log", "plot", str(log), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(log) in err and words in err and "Traceback" not in err
    assert not (tmp_path / "x.png").exists()


def test_plot_paths_that_cannot_be_written(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "no" / "such" / "dir" / "x.png"
    assert main(["log", "plot", str(DATA / "app_identify.tlog"), "--out", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bad) in err and "no folder" in err
    # identify refuses before it fits (no time spent)
    assert main(["identify", str(DATA / "app_identify.tlog"), "--plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--plot" in err and "is a folder" in err


def test_log_plot_of_a_tlog_without_diagnostics(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["log", "plot", str(DATA / "mavproxy_identify.tlog"), "--out", str(tmp_path / "x.png")]) == 1
    assert "no control-period diagnostics" in capsys.readouterr().err


def test_without_matplotlib_one_line_says_how_to_install_it(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    real = builtins.__import__

    def no_mpl(name: str, *a: Any, **k: Any) -> Any:
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError(f"No module named {name!r}")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_mpl)
    for argv in (["log", "plot", str(DATA / "app_identify.tlog"), "--out", str(tmp_path / "a.png")],
                 ["identify", str(DATA / "app_identify.tlog"), "--plot", str(tmp_path / "b.png")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "pip install 'hexdob-gcs[plot]'" in err, err
    from hexdob_gcs.bench import plots as bench_plots

    with pytest.raises(bench_plots.PlotUnavailable, match=r"hexdob-gcs\[plot\]"):
        bench_plots.draw_all(tmp_path, sines_no_dob=None, sines_dob=object(), toggle=None)  # type: ignore[arg-type]
