"""The plain-float frame helpers equal the numpy forms; the loop's finiteness checks are exact."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexdob_gcs import frames
from hexdob_gcs.flight.loop import _finite, state_is_finite, target_problem
from hexdob_gcs.types import AttitudeTarget, VehicleState


def _random_quats(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 4)) * rng.uniform(0.1, 10.0, size=(n, 1))


def test_quat_normalize_floats_equals_the_array_form() -> None:
    for q in _random_quats(500):
        want = q / np.linalg.norm(q)
        got = frames.quat_normalize_floats(tuple(q.tolist()))
        np.testing.assert_allclose(got, want, rtol=1e-15, atol=1e-16)
        assert got == frames.quat_normalize_floats(q) == tuple(frames.quat_normalize(list(q)).tolist())
    for bad in ((0.0, 0.0, 0.0, 0.0), (math.nan, 1.0, 0.0, 0.0), (math.inf, 0.0, 0.0, 0.0)):
        with pytest.raises(ValueError, match="zero or not finite"):
            frames.quat_normalize_floats(bad)
    with pytest.raises(ValueError):
        frames.quat_normalize_floats((1.0, 0.0, 0.0))


def test_dcm_to_quat_floats_inverts_quat_to_dcm_on_every_branch() -> None:
    for q in _random_quats(2000, 1):
        qn = q / np.linalg.norm(q)
        qn = qn if qn[0] >= 0 else -qn
        r = frames.quat_to_dcm(qn)
        got = frames.dcm_to_quat_floats(*r.ravel().tolist())
        np.testing.assert_allclose(got, qn, atol=1e-14)
        assert got == tuple(frames.dcm_to_quat(r).tolist())


def test_tilt_and_euler_equal_the_matrix_forms() -> None:
    for q in _random_quats(500, 2):
        r = frames.quat_to_dcm(q)
        assert frames.tilt_rad(tuple(q.tolist())) == pytest.approx(
            math.acos(max(-1.0, min(1.0, float(r[2, 2])))), abs=1e-7)  # acos near 0: 1e-16 -> 1e-8
        roll, pitch, yaw = frames.euler_from_quat(q)
        assert roll == pytest.approx(math.atan2(r[2, 1], r[2, 2]), abs=1e-12)
        assert pitch == pytest.approx(-math.asin(max(-1.0, min(1.0, r[2, 0]))), abs=1e-7)
        assert yaw == pytest.approx(math.atan2(r[1, 0], r[0, 0]), abs=1e-12)


def test_loop_finiteness_checks_are_exact() -> None:
    assert _finite(1.0, 2.0, 3)
    assert _finite(1e308, 1e308)  # finite values whose sum overflows
    assert _finite()
    assert not _finite(1.0, math.nan)
    assert not _finite(math.inf, -math.inf)  # sum is NaN
    assert not _finite(1e308, 1e308, math.inf)
    st = VehicleState(0.0, (1e308, 1e308, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert state_is_finite(st)
    assert not state_is_finite(VehicleState(0.0, (0.0, 0.0, 0.0), (0.0, math.nan, 0.0), (1.0, 0.0, 0.0, 0.0)))


def test_target_problem_norm_and_tilt() -> None:
    q = frames.quat_from_euler(math.radians(20.0), math.radians(-10.0), 1.0)
    ok = AttitudeTarget(tuple(q.tolist()), 0.5, 0.0, 0.0, 0.0)
    assert target_problem(ok, tilt_max_deg=30.0) is None
    assert "tilt" in (target_problem(ok, tilt_max_deg=10.0) or "")
    assert "norm" in (target_problem(AttitudeTarget((1.01, 0.0, 0.0, 0.0), 0.5, 0.0, 0.0, 0.0),
                                     tilt_max_deg=30.0) or "")


def test_inertial_accel_floats_equals_the_array_form() -> None:
    rng = np.random.default_rng(3)
    for q in _random_quats(200, seed=5):
        qn = frames.quat_normalize_floats(tuple(q.tolist()))
        f = tuple(rng.normal(scale=12.0, size=3).tolist())
        want = frames.inertial_accel_from_imu(qn, f)
        got = frames.inertial_accel_from_imu_floats(qn, f)  # type: ignore[arg-type]
        assert got == pytest.approx(tuple(want.tolist()), abs=1e-12)
    # at rest, level: the accelerometer's -g reads as no acceleration
    assert frames.inertial_accel_from_imu_floats((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -frames.GRAVITY_M_S2)) == (0.0, 0.0, 0.0)


def test_hub_finiteness_check_fast_path_is_exact() -> None:
    from hexdob_gcs.link.hub import _require_finite

    _require_finite("x", (1.0, -2.0, 3.0), 5.0)
    _require_finite("x", (1e308, 1e308), math.inf)  # a sum that overflows is still finite values
    for bad, limit in (((1.0, math.nan, 0.0), 5.0), ((math.inf, 0.0), math.inf), ((6.0, 0.0), 5.0),
                       ((0.0, -6.0), 5.0), ((math.nan,), math.inf)):
        with pytest.raises(ValueError):
            _require_finite("x", bad, limit)
