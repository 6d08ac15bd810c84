"""The bench recorder's attitude columns are frames' own angles (one normalisation for three)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexdob_gcs import frames
from hexdob_gcs.bench.runs import RunSpec, make_bench_controller
from hexdob_gcs.bench.scenarios import load_scenario
from hexdob_gcs.types import AttitudeTarget, ControlDiagnostics, Setpoint, VehicleState


def test_recorded_roll_pitch_tilt_equal_frames() -> None:
    spec = RunSpec(load_scenario("dryden-light").with_duration(2.0), "dob", 0)
    ctl = make_bench_controller("dob", spec, lambda: None, dt_s=0.01)
    rng = np.random.default_rng(4)
    qs = [tuple((rng.normal(size=4) * rng.uniform(0.5, 2.0)).tolist()) for _ in range(300)]
    qs.append((1.0, 0.0, 0.0, 0.0))
    target = AttitudeTarget((1.0, 0.0, 0.0, 0.0), 0.4, 0.0, 0.0, 0.0)
    diag = ControlDiagnostics((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.0, 0.4, False, False, True)
    for q in qs:
        st = VehicleState(1.0, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), q)
        ctl._record(0.0, st, Setpoint((0.0, 0.0, -5.0)), target, diag, (0.0, 0.0), (0.0, 0.0))
    for q, roll, pitch, tilt in zip(qs, ctl.rows["roll_deg"], ctl.rows["pitch_deg"],
                                    ctl.rows["tilt_actual_deg"], strict=True):
        r, p, _ = frames.euler_from_quat(q)
        assert roll == math.degrees(r)
        assert pitch == math.degrees(p)
        assert tilt == math.degrees(frames.tilt_rad(q))
        assert tilt == pytest.approx(math.degrees(math.acos(min(1.0, frames.quat_to_dcm(q)[2, 2]))), abs=1e-6)
