"""Mission files: validation names step and field; references are smooth and within limits."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hexdob_gcs.flight.mission import (
    GotoStep,
    HoldStep,
    LineReference,
    PathReference,
    PathStep,
    TakeoffStep,
    load_mission,
    parse_mission,
)
from hexdob_gcs.schema import ConfigError

MISSIONS = Path(__file__).resolve().parents[3] / "configs" / "missions"


@pytest.mark.parametrize("name", ["hover.toml", "figure8.toml", "ci_hover.toml"])
def test_app_shipped_missions_load(name: str) -> None:
    m = load_mission(MISSIONS / name)
    assert isinstance(m.steps[0], TakeoffStep)
    assert m.steps[-1].__class__.__name__ == "LandStep"


def test_app_mission_defaults_and_overrides() -> None:
    m = parse_mission(
        {
            "mission": {"dob": False, "speed_m_s": 2.0},
            "step": [
                {"type": "takeoff", "alt_m": 3.0},
                {"type": "hold", "duration_s": 5, "dob": True, "speed_m_s": 0.5},
                {"type": "goto", "position_ned_m": [1, 2, -3]},
            ],
        }
    )
    hold = m.steps[1]
    assert isinstance(hold, HoldStep)
    assert m.dob_for(m.steps[0]) is False
    assert m.dob_for(hold) is True
    assert m.speed_for(hold) == 0.5
    assert m.speed_for(m.steps[2]) == 2.0
    goto = m.steps[2]
    assert isinstance(goto, GotoStep) and goto.position_ned_m == (1.0, 2.0, -3.0)
    assert m.step_name(2) == "step 3 (goto)"


@pytest.mark.parametrize(
    ("steps", "where", "what"),
    [
        ([{"type": "takeoff"}, {"type": "goto", "position_ned_m": [1, 2]}], "step 2 (goto).position_ned_m", "3 values"),
        ([{"type": "hover"}], "step 1.type", "not a step type"),
        ([{"type": "hold", "duration_s": -1}], "step 1 (hold).duration_s", "out of range"),
        ([{"type": "hold", "duraton_s": 3}], "step 1 (hold).duraton_s", "unknown key"),
        ([{"type": "takeoff"}, {"type": "hold"}, {"type": "path", "shape": "star"}], "step 3 (path).shape", "not one of"),
        ([{"type": "goto", "position_ned_m": [0, 0, 2]}], "step 1 (goto).position_ned_m[2]", "below the ground"),
        ([{"type": "land", "speed_m_s": "fast"}], "step 1 (land).speed_m_s", "expected a number"),
        ([{"type": "hold", "dob": 1}], "step 1 (hold).dob", "true or false"),
    ],
)
def test_app_mission_errors_name_step_and_field(steps: list[dict[str, object]], where: str, what: str) -> None:
    with pytest.raises(ConfigError) as ei:
        parse_mission({"step": steps}, source="m.toml")
    msg = str(ei.value)
    assert where in msg, msg
    assert what in msg, msg
    assert msg.startswith("m.toml: ")


def test_app_mission_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such mission file"):
        load_mission(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[[step]\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_mission(bad)
    empty = tmp_path / "empty.toml"
    empty.write_text("[mission]\nname='x'\n")
    with pytest.raises(ConfigError, match="at least one"):
        load_mission(empty)
    top = tmp_path / "top.toml"
    top.write_text("steps = 1\n")
    with pytest.raises(ConfigError, match="steps: unknown top-level key"):
        load_mission(top)


def _numeric_derivative(f, t: float, h: float = 1e-4) -> float:  # type: ignore[no-untyped-def]
    return (f(t + h) - f(t - h)) / (2 * h)


def test_app_line_reference_respects_limits_and_ends_at_rest() -> None:
    ref = LineReference((0.0, 0.0, 0.0), (4.0, 3.0, -2.0), speed_m_s=1.0, climb_speed_m_s=0.3)
    ts = [i * 0.01 for i in range(int(ref.duration_s * 100) + 200)]
    for t in ts:
        sp = ref.setpoint(t)
        vh = math.hypot(sp.velocity_ned_m_s[0], sp.velocity_ned_m_s[1])
        assert vh <= 1.0 + 1e-9
        assert abs(sp.velocity_ned_m_s[2]) <= 0.3 + 1e-9
    assert ref.setpoint(0.0).position_ned_m == (0.0, 0.0, 0.0)
    end = ref.setpoint(ref.duration_s + 1.0)
    assert end.position_ned_m == pytest.approx((4.0, 3.0, -2.0), abs=1e-9)
    assert end.velocity_ned_m_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    # velocity is the derivative of position (feedforward consistent)
    for t in (1.0, ref.duration_s / 2, ref.duration_s - 1.0):
        dn = _numeric_derivative(lambda x: ref.setpoint(x).position_ned_m[0], t)
        assert dn == pytest.approx(ref.setpoint(t).velocity_ned_m_s[0], abs=1e-3)


def test_app_line_reference_short_move_is_triangle() -> None:
    ref = LineReference((0.0, 0.0, -1.0), (0.1, 0.0, -1.0), speed_m_s=2.0, climb_speed_m_s=1.0, accel_m_s2=0.5)
    assert ref.duration_s == pytest.approx(2 * math.sqrt(0.1 / 0.5))
    assert ref.setpoint(ref.duration_s).position_ned_m[0] == pytest.approx(0.1)


@pytest.mark.parametrize("shape", ["figure8", "circle", "line"])
def test_app_path_reference_is_closed_and_smooth(shape: str) -> None:
    step = PathStep(shape=shape, size_m=1.5, period_s=10.0, laps=2)
    ref = PathReference((1.0, -1.0, -2.0), step.shape, step.size_m, step.period_s, step.laps)
    start, end = ref.setpoint(0.0), ref.setpoint(ref.duration_s)
    assert start.position_ned_m == pytest.approx((1.0, -1.0, -2.0), abs=1e-9)
    assert end.position_ned_m == pytest.approx((1.0, -1.0, -2.0), abs=1e-6)
    assert start.velocity_ned_m_s == pytest.approx((0, 0, 0), abs=1e-9)
    assert end.velocity_ned_m_s == pytest.approx((0, 0, 0), abs=1e-9)
    for t in (0.3, 4.0, 9.0, 14.0, ref.duration_s - 0.3):
        for axis in (0, 1):
            d = _numeric_derivative(lambda x, a=axis: ref.setpoint(x).position_ned_m[a], t)
            assert d == pytest.approx(ref.setpoint(t).velocity_ned_m_s[axis], abs=1e-3)
            dd = _numeric_derivative(lambda x, a=axis: ref.setpoint(x).velocity_ned_m_s[a], t)
            assert dd == pytest.approx(ref.setpoint(t).accel_ned_m_s2[axis], abs=1e-3)
    # a figure-8 reaches size_m north and size_m/2 east
    if shape == "figure8":
        ns = [ref.setpoint(i * 0.05).position_ned_m[0] - 1.0 for i in range(int(ref.duration_s / 0.05))]
        assert max(ns) == pytest.approx(1.5, abs=1e-3)
