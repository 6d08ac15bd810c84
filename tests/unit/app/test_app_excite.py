"""The identify step's signals and schedule, its mission schema, fly --identify's step, the tlog markers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexdob_gcs.flight.autoid import parse_sets, with_identify
from hexdob_gcs.flight.excite import (
    AUTO_MIN_AMPLITUDE_DEG,
    Schedule,
    amplitude_for_margin,
    manoeuvre_length_s,
    shape,
)
from hexdob_gcs.flight.mission import ExciteSpec, HoldStep, IdentifyStep, TakeoffStep, parse_mission
from hexdob_gcs.schema import ConfigError
from hexdob_gcs.tlog import TlogWriter, iter_tlog, markers


def _sample(spec: ExciteSpec, dt: float = 0.001) -> tuple[np.ndarray, np.ndarray, np.ndarray, Schedule]:
    sch = Schedule.of(spec)
    t = np.arange(0.0, sch.duration_s, dt)
    rp = np.array([sch.at(x) for x in t])
    return t, np.degrees(rp[:, 0]), np.degrees(rp[:, 1]), sch


def test_app_excite_doublets_timing_amplitude_sign_and_axes() -> None:
    spec = ExciteSpec(amplitude_deg=3.0, half_period_s=0.4, repetitions=3, settle_s=2.0)
    t, roll, pitch, sch = _sample(spec)
    # settle, 3 roll doublets, then 3 pitch doublets, each followed by a settle
    assert [(m.axis, m.number, m.sign) for m in sch.manoeuvres] == [
        ("roll", 1, 1.0), ("roll", 2, -1.0), ("roll", 3, 1.0),
        ("pitch", 1, 1.0), ("pitch", 2, -1.0), ("pitch", 3, 1.0)]
    assert sch.duration_s == pytest.approx(2.0 + 6 * (0.8 + 2.0))
    m0 = sch.manoeuvres[0]
    assert (m0.t0_s, m0.t1_s) == pytest.approx((2.0, 2.8))
    # +A for Δ then −A for Δ, nothing on the other axis, nothing outside the manoeuvres
    first = (t > 2.0005) & (t < 2.3995)
    second = (t > 2.4005) & (t < 2.7995)
    assert np.allclose(roll[first], 3.0) and np.allclose(roll[second], -3.0)
    assert np.allclose(pitch[t < sch.manoeuvres[3].t0_s], 0.0)
    quiet = np.array([sch.active(x) is None for x in t])
    assert np.allclose(roll[quiet], 0.0) and np.allclose(pitch[quiet], 0.0)
    # the second doublet is flipped: what each does to the position cancels pair by pair
    m1 = sch.manoeuvres[1]
    assert math.degrees(sch.at(m1.t0_s + 0.1)[0]) == pytest.approx(-3.0)
    # the pitch block: same shape on pitch only
    m3 = sch.manoeuvres[3]
    sel = (t >= m3.t0_s) & (t < m3.t1_s)
    assert np.max(np.abs(pitch[sel])) == pytest.approx(3.0) and np.allclose(roll[sel], 0.0)


def test_app_excite_3211_and_step_shapes() -> None:
    s3 = ExciteSpec(signal="3211", half_period_s=0.3)
    assert manoeuvre_length_s(s3) == pytest.approx(2.1)
    # 3Δ up (0-0.9 s), 2Δ down (0.9-1.5 s), Δ up (1.5-1.8 s), Δ down (1.8-2.1 s)
    levels = [shape(s3, x) for x in (0.1, 0.85, 0.95, 1.45, 1.55, 1.75, 1.85, 2.05, 2.1, -0.01)]
    assert levels == [1.0, 1.0, -1.0, -1.0, 1.0, 1.0, -1.0, -1.0, 0.0, 0.0]
    st = ExciteSpec(signal="step", half_period_s=1.5)
    assert manoeuvre_length_s(st) == pytest.approx(1.5)
    assert [shape(st, x) for x in (0.0, 1.49, 1.5)] == [1.0, 1.0, 0.0]
    # single axis
    sch = Schedule.of(ExciteSpec(signal="step", axes="pitch", repetitions=4))
    assert {m.axis for m in sch.manoeuvres} == {"pitch"} and len(sch.manoeuvres) == 4


def test_app_excite_chirp_sweeps_log_from_f0_to_f1_and_fades_in_and_out() -> None:
    spec = ExciteSpec(signal="chirp", chirp_f0_hz=0.2, chirp_f1_hz=3.0, chirp_duration_s=20.0,
                      amplitude_deg=2.0, repetitions=1, axes="roll")
    dur = manoeuvre_length_s(spec)
    t = np.arange(0.0, dur, 1e-3)
    x = np.array([shape(spec, v) for v in t])
    assert np.max(np.abs(x)) <= 1.0 + 1e-12
    assert abs(x[0]) < 1e-9 and abs(x[-1]) < 1e-2  # faded: the command never jumps
    # instantaneous frequency from the zero crossings follows f0·(f1/f0)^(t/T): a log sweep
    # from 0.2 Hz to 3 Hz (the middle at their geometric mean)
    zc = t[1:][np.diff(np.signbit(x)) != 0]
    f = 0.5 / np.diff(zc)
    tm = 0.5 * (zc[1:] + zc[:-1])
    expected = 0.2 * (3.0 / 0.2) ** (tm / dur)
    assert np.all(np.abs(f / expected - 1.0) < 0.08)
    assert tm[0] < 3.5 and tm[-1] > 19.5  # the law holds over the whole sweep
    assert np.interp(dur / 2, tm, f) == pytest.approx(math.sqrt(0.2 * 3.0), rel=0.05)


def test_app_excite_identify_step_schema_and_errors() -> None:
    m = parse_mission({"step": [{"type": "takeoff"},
                                {"type": "identify", "signal": "3211", "amplitude_deg": 3, "axes": "roll",
                                 "apply": True, "abort_drift_m": 0.8, "dob": True},
                                {"type": "land"}]})
    st = m.steps[1]
    assert isinstance(st, IdentifyStep) and m.step_name(1) == "step 2 (identify)"
    assert (st.signal, st.amplitude_deg, st.axes, st.apply, st.fit, st.on_abort) == ("3211", 3.0, "roll", True,
                                                                                      True, "fail")
    assert st.excite_only() == ExciteSpec(signal="3211", amplitude_deg=3.0, axes="roll", abort_drift_m=0.8)
    for body, where, what in [
        ({"amplitude_deg": 20}, "amplitude_deg", "out of range"),
        ({"signal": "sine"}, "signal", "not one of"),
        ({"chirp_f0_hz": 2.0, "chirp_f1_hz": 1.0}, "chirp_f1_hz", "must be above"),
        ({"on_abort": "land"}, "on_abort", "not one of"),
        ({"amplitude": 3}, "amplitude", "expected a string"),
            ({"amplitude_typo": 3}, "amplitude_typo", "unknown key"),
        ({"abort_drift_m": 0}, "abort_drift_m", "out of range"),
    ]:
        with pytest.raises(ConfigError) as ei:
            parse_mission({"step": [{"type": "identify", **body}]})
        assert f"step 1 (identify).{where}" in str(ei.value) and what in str(ei.value)


def test_app_excite_fly_identify_inserts_the_step_after_the_takeoff() -> None:
    m = parse_mission({"step": [{"type": "takeoff"}, {"type": "hold", "duration_s": 5}, {"type": "land"}]})
    m2 = with_identify(m, parse_sets(["amplitude_deg=3", "axes=pitch", "signal = \"3211\"", "draws=30"]))
    kinds = [type(s) for s in m2.steps]
    assert kinds[:3] == [TakeoffStep, IdentifyStep, HoldStep]
    st = m2.steps[1]
    assert isinstance(st, IdentifyStep)
    assert (st.fit, st.apply, st.on_abort, st.amplitude_deg, st.axes, st.signal, st.draws) == (
        True, True, "continue", 3.0, "pitch", "3211", 30)
    with pytest.raises(ConfigError) as ei:
        with_identify(m, parse_sets(["amplitude_deg=99"]))
    assert "--identify-set amplitude_deg" in str(ei.value) and "out of range" in str(ei.value)
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_sets(["amplitude_deg"])
    with pytest.raises(ConfigError, match="no takeoff step"):
        with_identify(parse_mission({"step": [{"type": "hold"}]}))


def test_app_excite_auto_amplitude_takes_half_the_tilt_margin_the_wind_leaves() -> None:
    # calm: the amplitude asked for; sine-5-3 on ArduPilot (24 deg of a 30 deg limit): half
    # of the 6 deg left; no margin: not flown (0); never over half the limit
    assert amplitude_for_margin(4.0, 30.0, 0.3) == 4.0
    assert amplitude_for_margin(4.0, 30.0, 24.1) == pytest.approx(2.95)
    assert amplitude_for_margin(4.0, 30.0, 29.0) == 0.0
    assert amplitude_for_margin(4.0, 30.0, 30.0 - 2 * AUTO_MIN_AMPLITUDE_DEG + 0.01) == 0.0
    assert amplitude_for_margin(15.0, 20.0, 0.0) == 10.0
    assert amplitude_for_margin(4.0, 30.0, float("nan")) == 0.0


def test_app_excite_amplitude_knob_is_validated_with_its_name() -> None:
    from hexdob_gcs.flight.mission import parse_mission
    from hexdob_gcs.schema import ConfigError

    with pytest.raises(ConfigError, match="amplitude"):
        parse_mission({"step": [{"type": "identify", "amplitude": "big"}]})
    with pytest.raises(ConfigError, match="probe_s"):
        parse_mission({"step": [{"type": "identify", "probe_s": 0.1}]})
    step = parse_mission({"step": [{"type": "identify", "amplitude": "fixed", "amplitude_deg": 3}]}).steps[0]
    assert step.amplitude == "fixed" and step.amplitude_deg == 3


def test_app_excite_tlog_markers_round_trip(tmp_path) -> None:
    p = tmp_path / "m.tlog"
    with TlogWriter(p) as w:
        w.write_marker(12.345, "EXCITE", 1.0)
        w.write_statustext("identify: start doublet 4deg")
        w.write_marker(15.0, "EXC_AXIS", 2.0)
        w.write_marker(16.0, "EXC_AXIS", 0.0)
        w.write_marker(20.5, "EXCITE", 0.0)
        w.write_statustext("x" * 80)  # cut to MAVLink's 50 characters, not refused
    mk = markers(p)
    assert [(m.t_s, m.name, m.value, m.source_system) for m in mk] == [
        (12.345, "EXCITE", 1.0, 245), (15.0, "EXC_AXIS", 2.0, 245), (16.0, "EXC_AXIS", 0.0, 245),
        (20.5, "EXCITE", 0.0, 245)]
    texts = [r.msg.text for r in iter_tlog(p, ["STATUSTEXT"])]
    assert texts[0] == "identify: start doublet 4deg" and len(texts[1]) == 50
