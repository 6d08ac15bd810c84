"""Frame and attitude helpers: NED world frame, FRD body frame, scalar-first quaternions.

Every conversion between attitude representations in the project lives here.

Conventions
-----------
- World frame NED (x north, y east, z down), body frame FRD (x forward, y right, z down).
- Quaternions are ``[w, x, y, z]`` (scalar first, as MAVLink) and rotate body vectors
  into the world frame: ``v_ned = R(q) @ v_frd``.
- Euler angles are ZYX (yaw ψ, then pitch θ, then roll φ), in radians.

This module is pure (numpy only) and is shared by ``hexdob_gcs`` and ``sitl``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

GRAVITY_M_S2 = 9.80665

FloatArray = NDArray[np.float64]


def quat_normalize_floats(q: ArrayLike) -> tuple[float, float, float, float]:
    """:func:`quat_normalize` as four plain floats ``(w, x, y, z)`` (no numpy for a tuple or list).

    Raises ``ValueError`` for a zero or non-finite quaternion.
    """
    if isinstance(q, tuple | list) and len(q) == 4:
        w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    else:
        w, x, y, z = np.asarray(q, dtype=float).reshape(4).tolist()
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {[w, x, y, z]} is zero or not finite")
    return w / n, x / n, y / n, z / n


def quat_normalize(q: ArrayLike) -> FloatArray:
    """Return ``q`` scaled to unit norm; raise ``ValueError`` for a zero or non-finite quaternion."""
    return np.array(quat_normalize_floats(q))


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Quaternion ``[w, x, y, z]`` of ZYX Euler angles (rad)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_from_unit_quat(q: Sequence[float]) -> tuple[float, float, float]:
    """ZYX Euler angles ``(roll, pitch, yaw)`` in rad of a quaternion ``(w, x, y, z)`` already
    of unit norm (plain floats, not normalised again: the plant's and the telemetry path's).

    The one expression of each angle: :func:`euler_from_quat` and the bench's recorder
    call it, so their numbers agree bit for bit.
    """
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def yaw_from_unit_quat(q: Sequence[float]) -> float:
    """Heading ψ (rad, ZYX) of a unit quaternion ``(w, x, y, z)`` (not normalised again)."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def tilt_from_unit_quat(q: Sequence[float]) -> float:
    """Tilt (rad) of a unit quaternion ``(w, x, y, z)`` (not normalised again): the angle
    between body z and NED z, ``acos(R(q)[2, 2])``."""
    x, y = q[1], q[2]
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


def euler_from_quat(q: ArrayLike) -> tuple[float, float, float]:
    """ZYX Euler angles ``(roll, pitch, yaw)`` in rad of a quaternion ``[w, x, y, z]``."""
    return euler_from_unit_quat(quat_normalize_floats(q))


def yaw_from_quat(q: ArrayLike) -> float:
    """Heading ψ (rad, ZYX) of a quaternion ``[w, x, y, z]``."""
    return euler_from_quat(q)[2]


def roll_pitch_from_quats(q: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """ZYX roll and pitch (rad) of ``[w, x, y, z]`` rows (an ``(n, 4)`` array), each row
    normalised first (a zero row gives NaN): :func:`euler_from_quat` vectorised, for logs."""
    qa = np.asarray(q, dtype=float)
    n = np.linalg.norm(qa, axis=1)
    n[n == 0] = np.nan
    w, x, y, z = (qa / n[:, None]).T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    return np.asarray(roll, float), np.asarray(pitch, float)


def quat_to_dcm(q: ArrayLike) -> FloatArray:
    """Rotation matrix (3x3) taking FRD body vectors to NED for quaternion ``[w, x, y, z]``."""
    w, x, y, z = quat_normalize_floats(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def dcm_to_quat_floats(m00: float, m01: float, m02: float, m10: float, m11: float, m12: float,
                       m20: float, m21: float, m22: float) -> tuple[float, float, float, float]:
    """:func:`dcm_to_quat` of the matrix ``[[m00, m01, m02], [m10, …], …]`` as four plain floats."""
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)  # quat_normalize_floats, inline
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {list(q)} is zero or not finite")
    w, x, y, z = w / n, x / n, y / n, z / n
    return (w, x, y, z) if w >= 0 else (-w, -x, -y, -z)


def dcm_to_quat(r: ArrayLike) -> FloatArray:
    """Quaternion ``[w, x, y, z]`` (w ≥ 0) of a rotation matrix (body → NED)."""
    m = np.asarray(r, dtype=float).reshape(3, 3).tolist()
    return np.array(dcm_to_quat_floats(*m[0], *m[1], *m[2]))


def quat_multiply(p: ArrayLike, q: ArrayLike) -> FloatArray:
    """Hamilton product ``p ⊗ q`` of scalar-first quaternions."""
    pw, px, py, pz = np.asarray(p, dtype=float).reshape(4)
    qw, qx, qy, qz = np.asarray(q, dtype=float).reshape(4)
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def quat_conjugate(q: ArrayLike) -> FloatArray:
    """Conjugate (inverse for a unit quaternion) of ``[w, x, y, z]``."""
    qa = np.asarray(q, dtype=float).reshape(4)
    return np.array([qa[0], -qa[1], -qa[2], -qa[3]])


def body_to_ned(q: ArrayLike, v_frd: ArrayLike) -> FloatArray:
    """Rotate an FRD body vector into NED."""
    return quat_to_dcm(q) @ np.asarray(v_frd, dtype=float).reshape(3)


def ned_to_body(q: ArrayLike, v_ned: ArrayLike) -> FloatArray:
    """Rotate an NED vector into the FRD body frame."""
    return quat_to_dcm(q).T @ np.asarray(v_ned, dtype=float).reshape(3)


def tilt_rad(q: ArrayLike) -> float:
    """Angle (rad) between body z (down) and NED z: the vehicle's tilt."""
    return tilt_from_unit_quat(quat_normalize_floats(q))


def inertial_accel_from_imu(q: ArrayLike, specific_force_frd_m_s2: ArrayLike) -> FloatArray:
    """Inertial acceleration in NED (m/s², gravity removed) from an IMU specific force.

    An accelerometer at rest reads ``[0, 0, -g]`` in FRD; the kinematic acceleration is
    ``a_ned = R(q) f_frd + [0, 0, g]``.
    """
    return body_to_ned(q, specific_force_frd_m_s2) + np.array([0.0, 0.0, GRAVITY_M_S2])


def inertial_accel_from_imu_floats(q_wxyz: tuple[float, float, float, float],
                                   f_frd: tuple[float, float, float]) -> tuple[float, float, float]:
    """:func:`inertial_accel_from_imu` on plain floats, for a unit quaternion ``(w, x, y, z)``
    and a specific force ``(x, y, z)`` in FRD (m/s²): the telemetry path's (no numpy)."""
    w, x, y, z = q_wxyz
    fx, fy, fz = f_frd
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return ((1.0 - 2.0 * (yy + zz)) * fx + 2.0 * (xy - wz) * fy + 2.0 * (xz + wy) * fz,
            2.0 * (xy + wz) * fx + (1.0 - 2.0 * (xx + zz)) * fy + 2.0 * (yz - wx) * fz,
            2.0 * (xz - wy) * fx + 2.0 * (yz + wx) * fy + (1.0 - 2.0 * (xx + yy)) * fz + GRAVITY_M_S2)


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to ``[-π, π)``."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi
