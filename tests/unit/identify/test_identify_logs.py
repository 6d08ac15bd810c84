"""Log readers and the identify / analyze commands end to end on real files."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from synth import fly, lag
from synth_logs import write_tlog, write_ulog

from hexdob_gcs.cli import main
from hexdob_gcs.config import load_controller_config
from hexdob_gcs.identify.logs import LogError, read_log, sniff_format
from hexdob_gcs.tlog import TlogWriter


@pytest.fixture(scope="module")
def flight():
    return fly(*lag(0.2), 0.08, rng=np.random.default_rng(11), noise_rad=math.radians(0.2), duration_s=32.0)


@pytest.fixture(scope="module")
def tlog(tmp_path_factory, flight):
    return write_tlog(tmp_path_factory.mktemp("t") / "app.tlog", flight, echo_delay_s=0.02)


def test_own_tlog_maps_sent_targets_to_the_vehicle_clock(tlog, flight) -> None:
    lg = read_log(tlog)
    assert lg.fmt == "tlog" and lg.vehicle_system == 1
    assert "SET_ATTITUDE_TARGET from system 245" in lg.command_source
    # each target maps to the vehicle time of its period within a fraction of a step
    # (its own time_boot_ms is the app's clock, 123 s off)
    err = lg.t_cmd_s - flight.t_cmd_s[: lg.t_cmd_s.size]
    assert np.max(np.abs(err)) < 1.5e-3
    assert np.allclose(lg.roll_cmd_rad, flight.cmd_rad[: lg.t_cmd_s.size], atol=1e-6)
    # the vehicle's echo 20 ms after the send is reported as part of the delay
    assert lg.send_to_setpoint_s == pytest.approx(0.02, abs=0.002)


def test_targets_stamped_with_the_state_they_answer_are_taken_at_that_time(tmp_path, flight) -> None:
    # the app stamps each target with the vehicle time of the state it answers: the reader
    # takes that stamp (exact, whatever the host's timing) instead of mapping host time
    lg = read_log(write_tlog(tmp_path / "echo.tlog", flight, stamp="echo", speedup=0.5))
    assert "each at the vehicle time of the state it answers" in lg.command_source
    att_ms = np.round(flight.t_att_s * 1000)
    assert np.all(np.isin(np.round(lg.t_cmd_s * 1000), att_ms))
    err = lg.t_cmd_s - flight.t_cmd_s[: lg.t_cmd_s.size]
    assert np.max(np.abs(err)) < 1.5e-3
    # a sender clock at the vehicle's rate, 0.3 s or 23.7 ms behind it, is no echo
    for stamp in ("lagging", "near", "own"):
        lg = read_log(write_tlog(tmp_path / f"{stamp}.tlog", flight, stamp=stamp))
        assert "mapped to the vehicle clock" in lg.command_source, stamp
        assert np.max(np.abs(lg.t_cmd_s - flight.t_cmd_s[: lg.t_cmd_s.size])) < 1.5e-3


def test_late_answers_are_dropped_and_a_reboot_is_left_to_the_stream_check() -> None:
    from hexdob_gcs.identify.logs import _late_answers

    t = np.array([0.0, 0.01, 0.02, 0.015, 0.03, 0.03, -5.0, -4.99])
    assert _late_answers(t).tolist() == [False, False, False, True, False, False, False, False]


def test_third_party_tlog_prefers_the_vehicle_echo(tmp_path, flight) -> None:
    p = write_tlog(tmp_path / "gcs.tlog", flight, diagnostics=False, echo_delay_s=0.0, app_system=255)
    lg = read_log(p)
    assert lg.command_source.startswith("ATTITUDE_TARGET from system 1")


def test_identify_cli_json_write_and_analyze(tlog, tmp_path, capsys) -> None:
    snip = tmp_path / "model.toml"
    assert main(["identify", str(tlog), "--axis", "roll", "--json", "--write", str(snip), "--draws", "60"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["schema"] == "hexdob-identify/1"
    a = res["axes"]["roll"]
    assert a["status"] == "ok"
    assert abs(a["model"]["delay_s"] - (0.08 + 0.0)) < 0.01
    for key in ("excitation", "selection", "intervals", "bootstrap", "frf", "tau"):
        assert key in a
    assert len(a["frf"]["omega_rad_s"]) == len(a["frf"]["coherence"]) > 10
    assert a["intervals"]["delay_s"]["low"] <= a["model"]["delay_s"] <= a["intervals"]["delay_s"]["high"]
    assert set(a["tau"]) == {"thesis", "delayed"}
    assert a["tau"]["thesis"]["tau_recommended_s"] > a["tau"]["delayed"]["tau_recommended_s"]
    # the snippet layers over the default controller config
    cfg = load_controller_config([None, snip]) if False else load_controller_config(
        ["configs/controller.toml", str(snip)])
    rec = res["recommendation"]["controller"]
    assert cfg.nominal_model == rec["nominal_model"]
    assert cfg.model_delay_s == pytest.approx(rec["model_delay_s"])
    assert cfg.q_tau_s == pytest.approx(rec["q_tau_s"]) and cfg.delay_s == pytest.approx(rec["delay_s"])
    assert "# roll:" in snip.read_text() and str(tlog) in snip.read_text()
    # analyze reads both forms of the model file
    js = tmp_path / "model.json"
    js.write_text(json.dumps(res))
    for model_file in (js, snip):
        assert main(["analyze", "--model", str(model_file), "--json"]) == 0
        an = json.loads(capsys.readouterr().out)
        t = an["identified"]["axes"]["roll"]["tau"]
        assert t["thesis"]["tau_recommended_s"] == pytest.approx(a["tau"]["thesis"]["tau_recommended_s"], abs=2e-3)
    assert main(["analyze", "--model", str(snip)]) == 0
    assert "worst-case ||Delta*Q||inf" in capsys.readouterr().out


def test_tau_budgets_the_delay_varying_in_flight(tlog, tmp_path, capsys) -> None:
    from hexdob_gcs.control.stability import DEFAULT_DELAY_VARIATION, tau_recommended_delay

    recs = {}
    for f in (0.0, DEFAULT_DELAY_VARIATION, 3.0):
        snip = tmp_path / f"m{f}.toml"
        assert main(["identify", str(tlog), "--axis", "roll", "--json", "--draws", "40",
                     "--delay-variation", str(f), "--write", str(snip)]) == 0
        rec = json.loads(capsys.readouterr().out)["recommendation"]
        recs[f] = rec
        td = rec["nominal"]["delay_s"]
        # the delay left unmodelled: interval half-width + one period + f x the fitted delay
        assert rec["delay_allowance_s"] == pytest.approx(f * td)
        c = rec["controller"]
        assert c["delay_s"] == pytest.approx(rec["delay_uncertainty_s"] + 0.01 + f * td, abs=1e-4)
        assert c["q_tau_s"] >= tau_recommended_delay(c["delay_s"]) - 1e-3
        # the snippet says which margin its tau is for, and loads
        cfg = load_controller_config(["configs/controller.toml", str(snip)])
        assert cfg.hinf_margin == 0.5 and cfg.q_tau_s == pytest.approx(c["q_tau_s"])
    taus = [recs[f]["controller"]["q_tau_s"] for f in (0.0, DEFAULT_DELAY_VARIATION, 3.0)]
    assert taus[0] <= taus[1] < taus[2]
    for bad in ("-0.5", "nan", "11"):
        assert main(["identify", str(tlog), "--delay-variation", bad]) == 2
        err = capsys.readouterr().err
        assert "--delay-variation must be a fraction in [0, 10]" in err, err


def test_ulog_is_read_with_pyulog(tmp_path, flight) -> None:
    p = write_ulog(tmp_path / "px4.ulg", flight)
    assert sniff_format(p) == "ulog"
    lg = read_log(p)
    assert lg.command_source.startswith("vehicle_attitude_setpoint")
    assert lg.t_att_s[0] == pytest.approx(5.0)
    assert main(["identify", str(p), "--axis", "roll", "--draws", "40", "--json"]) == 0


def _run_err(capsys, *argv: str) -> str:
    assert main(["identify", *argv]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.startswith("hexdob-gcs identify: ")
    return err


def test_bad_logs_exit_2_naming_the_problem(tmp_path, tlog, flight, capsys) -> None:
    assert "no such log file" in _run_err(capsys, str(tmp_path / "missing.tlog"))
    (tmp_path / "empty.tlog").write_bytes(b"")
    assert "empty" in _run_err(capsys, str(tmp_path / "empty.tlog"))
    (tmp_path / "notes.txt").write_text("hello, not a log at all\n")
    assert "not a flight log" in _run_err(capsys, str(tmp_path / "notes.txt"))
    # truncated to its first records: too short
    data = tlog.read_bytes()
    (tmp_path / "cut.tlog").write_bytes(data[:3001])
    assert "cut.tlog" in _run_err(capsys, str(tmp_path / "cut.tlog"))
    # no attitude messages
    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    with TlogWriter(tmp_path / "hb.tlog") as w:
        for i in range(50):
            w.write_packet(veh.heartbeat_encode(13, 12, 0, 0, 4).pack(veh), 1.7e9 + i)
    assert "no ATTITUDE" in _run_err(capsys, str(tmp_path / "hb.tlog"))
    # no excitation: a hover without manoeuvres
    calm = fly(*lag(0.2), 0.08, rng=np.random.default_rng(1), exc_count=0, wind_m_s2=0.02, duration_s=20.0)
    p = write_tlog(tmp_path / "hover.tlog", calm)
    err = _run_err(capsys, str(p))
    assert "no usable excitation" in err and "manoeuvre(s)" in err
    # time going backwards (a reboot in the middle)
    f2 = fly(*lag(0.2), 0.08, rng=np.random.default_rng(2), duration_s=20.0)
    f2.t_att_s[1200:] -= 5.0
    p = write_tlog(tmp_path / "reboot.tlog", f2)
    assert "time goes backwards" in _run_err(capsys, str(p))
    # the wrong --system-id
    assert "--system-id 7" in _run_err(capsys, str(tlog), "--system-id", "7")


def test_truncated_tlog_keeps_what_is_whole(tmp_path, tlog) -> None:
    data = tlog.read_bytes()
    (tmp_path / "t.tlog").write_bytes(data[: len(data) - 17])
    lg = read_log(tmp_path / "t.tlog")
    assert any("truncated" in n for n in lg.notes)


def test_dataflash_magic_is_recognised(tmp_path) -> None:
    p = tmp_path / "x.bin"
    p.write_bytes(b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", 128, 89, b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns"))
    assert sniff_format(p) == "dataflash"
    with pytest.raises(LogError, match="ATT"):
        read_log(p)
