"""Frame conventions: NED/FRD, scalar-first quaternions, ZYX Euler."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from hexdob_gcs import frames

angles = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)
pitches = st.floats(min_value=-1.5, max_value=1.5, allow_nan=False)


@given(angles, pitches, angles)
def test_euler_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = frames.quat_from_euler(roll, pitch, yaw)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    r2, p2, y2 = frames.euler_from_quat(q)
    assert math.isclose(frames.wrap_pi(r2 - roll), 0.0, abs_tol=1e-9)
    assert math.isclose(p2, pitch, abs_tol=1e-9)
    assert math.isclose(frames.wrap_pi(y2 - yaw), 0.0, abs_tol=1e-9)


@given(angles, pitches, angles)
def test_dcm_quat_round_trip_and_orthonormal(roll: float, pitch: float, yaw: float) -> None:
    q = frames.quat_from_euler(roll, pitch, yaw)
    r = frames.quat_to_dcm(q)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    q2 = frames.dcm_to_quat(r)
    assert np.allclose(q2, q if q[0] >= 0 else -q, atol=1e-9)


def test_yaw_90_maps_body_forward_to_east() -> None:
    q = frames.quat_from_euler(0.0, 0.0, math.pi / 2)
    assert np.allclose(frames.body_to_ned(q, [1, 0, 0]), [0, 1, 0], atol=1e-12)


def test_positive_pitch_tilts_thrust_backwards() -> None:
    # Nose up: the thrust (body -z) gains a -x (south) component, so the vehicle brakes/moves south.
    q = frames.quat_from_euler(0.0, math.radians(10), 0.0)
    thrust_dir = frames.body_to_ned(q, [0, 0, -1])
    assert thrust_dir[0] < 0


def test_quat_multiply_matches_dcm_product() -> None:
    a = frames.quat_from_euler(0.1, -0.2, 0.3)
    b = frames.quat_from_euler(-0.4, 0.5, 1.2)
    assert np.allclose(
        frames.quat_to_dcm(frames.quat_multiply(a, b)), frames.quat_to_dcm(a) @ frames.quat_to_dcm(b)
    )


def test_imu_at_rest_gives_zero_inertial_accel() -> None:
    q = frames.quat_from_euler(0.0, 0.0, 1.0)
    acc = frames.inertial_accel_from_imu(q, [0.0, 0.0, -frames.GRAVITY_M_S2])
    assert np.allclose(acc, 0.0, atol=1e-12)


def test_tilt_of_roll_only() -> None:
    assert math.isclose(frames.tilt_rad(frames.quat_from_euler(0.3, 0, 2.0)), 0.3, abs_tol=1e-12)


def test_zero_quaternion_is_refused() -> None:
    import pytest

    with pytest.raises(ValueError, match="zero or not finite"):
        frames.quat_normalize([0, 0, 0, 0])
    with pytest.raises(ValueError):
        frames.quat_normalize([math.nan, 0, 0, 1])


@given(angles, pitches, angles)
def test_unit_quat_forms_are_the_normalising_ones_bit_for_bit(roll: float, pitch: float, yaw: float) -> None:
    """The plant's and the engine's forms (no second normalisation) are the normalising ones'
    arithmetic: bit for bit after the one normalisation, and within an ulp of a second one
    (normalising an already unit quaternion again may move its last bit)."""
    raw = frames.quat_from_euler(roll, pitch, yaw) * 1.7
    q = frames.quat_normalize_floats(raw)
    assert frames.euler_from_unit_quat(q) == frames.euler_from_quat(raw)
    assert frames.yaw_from_unit_quat(q) == frames.yaw_from_quat(raw)
    assert frames.tilt_from_unit_quat(q) == frames.tilt_rad(raw)
    # asin/acos near their ends amplify that last bit: a few 1e-8 rad at the most
    for a, b in zip(frames.euler_from_unit_quat(q), frames.euler_from_quat(q), strict=True):
        assert abs(a - b) <= 1e-7
    assert abs(frames.tilt_from_unit_quat(q) - frames.tilt_rad(q)) <= 1e-7


def test_roll_pitch_rows_match_the_scalar_form() -> None:
    rows = np.array([frames.quat_from_euler(r, p, y) * s
                     for r, p, y, s in [(0.1, -0.2, 0.3, 1.0), (-0.4, 0.5, 1.2, 2.5), (0.0, 0.0, -3.0, 0.3)]])
    roll, pitch = frames.roll_pitch_from_quats(rows)
    for i, q in enumerate(rows):
        r, p, _ = frames.euler_from_quat(q)
        assert math.isclose(roll[i], r, abs_tol=1e-12) and math.isclose(pitch[i], p, abs_tol=1e-12)
    roll0, pitch0 = frames.roll_pitch_from_quats(np.zeros((1, 4)))
    assert math.isnan(roll0[0]) and math.isnan(pitch0[0])  # a zero row is no attitude
