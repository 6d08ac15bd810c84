"""Acceleration ↔ attitude maps (thesis eq. 3.5–3.6) and the exact thrust-vector map.

Frames: NED world, FRD body, quaternions ``[w, x, y, z]`` body → NED, ZYX Euler angles.

Small-angle map (thesis)::

    [ẍ, ÿ]ᵀ = G(‖a‖, ψ) [φ, θ]ᵀ,   G = −‖a‖ [[sin ψ, cos ψ], [−cos ψ, sin ψ]]

with ``‖a‖`` the specific-thrust magnitude (m/s²). ``G⁻¹ = Gᵀ/‖a‖²`` because the bracket
is a rotation.

Exact map (what PX4's thrustToAttitude does, written out here): the vehicle can only
push along its body −z, so the specific force ``f = a − g·e_z`` it must produce fixes
body z: ``z_b = −f/‖f‖``. Yaw is kept by building body x from the desired heading,
and ``thrust_norm = ‖f‖ · hover_thrust / g`` (normalized thrust is linear in force).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hexdob_gcs.frames import GRAVITY_M_S2, dcm_to_quat_floats, quat_from_euler

FloatArray = NDArray[np.float64]


def g_matrix(accel_norm_m_s2: float, yaw_rad: float) -> FloatArray:
    """G(‖a‖, ψ) of eq. 3.5: maps ``[roll, pitch]`` (rad) to NED ``[ẍ, ÿ]`` (m/s²)."""
    s, c = math.sin(yaw_rad), math.cos(yaw_rad)
    return -accel_norm_m_s2 * np.array([[s, c], [-c, s]])


def g_inverse(accel_norm_m_s2: float, yaw_rad: float) -> FloatArray:
    """G⁻¹ (eq. 3.6): NED ``[ẍ, ÿ]`` (m/s²) to ``[roll, pitch]`` (rad); needs ‖a‖ > 0."""
    if not accel_norm_m_s2 > 0.0:
        raise ValueError(f"G is singular for ||a|| = {accel_norm_m_s2!r} (needs > 0)")
    s, c = math.sin(yaw_rad), math.cos(yaw_rad)
    return -(1.0 / accel_norm_m_s2) * np.array([[s, -c], [c, s]])


def roll_pitch_small_angle(accel_xy_ned_m_s2: tuple[float, float], accel_norm_m_s2: float,
                           yaw_rad: float) -> tuple[float, float]:
    """Thesis eq. 3.6: desired ``(roll, pitch)`` (rad) for a horizontal NED acceleration."""
    rp = g_inverse(accel_norm_m_s2, yaw_rad) @ np.asarray(accel_xy_ned_m_s2, dtype=float)
    return float(rp[0]), float(rp[1])


@dataclass(frozen=True, slots=True)
class ThrustAttitude:
    """Result of the exact map: attitude, normalized thrust, and the achieved tilt."""

    q_wxyz: tuple[float, float, float, float]
    thrust_norm: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    tilt_rad: float


#: What the ``*_floats`` maps return: ``(q_wxyz, thrust_norm, roll, pitch, yaw, tilt)``
#: (the fields of :class:`ThrustAttitude`; rad).
AttitudeFloats = tuple[tuple[float, float, float, float], float, float, float, float, float]


def attitude_from_accel(accel_ned_m_s2: tuple[float, float, float], yaw_rad: float,
                        hover_thrust_norm: float) -> ThrustAttitude:
    """Exact map from a desired NED inertial acceleration to attitude and thrust.

    Parameters
    ----------
    accel_ned_m_s2 : (ax, ay, az)
        Desired inertial acceleration, NED (m/s²); hover is ``(0, 0, 0)``. The required
        specific force ``(ax, ay, az − g)`` must point up (``az < g``).
    yaw_rad : float
        Heading to keep (rad, ZYX).
    hover_thrust_norm : float
        Normalized thrust that balances gravity (in (0, 1]).

    Notes
    -----
    No limits are applied here: the caller limits tilt and thrust first (see
    :func:`limit_accel`), so that what is sent is what the DOB is told was sent.
    """
    ax, ay, az = accel_ned_m_s2
    return ThrustAttitude(*attitude_from_accel_floats(float(ax), float(ay), float(az),
                                                      float(yaw_rad), hover_thrust_norm))


def attitude_from_accel_floats(ax: float, ay: float, az: float, yaw_rad: float,
                               hover_thrust_norm: float) -> AttitudeFloats:
    """:func:`attitude_from_accel` on plain floats (m/s², rad), returning the fields of
    :class:`ThrustAttitude` as a tuple (:data:`AttitudeFloats`): the controller's path."""
    f_up = GRAVITY_M_S2 - az
    if not f_up > 0.0:
        raise ValueError(f"required specific force does not point up (az = {az} >= g)")
    f_norm = math.sqrt(ax * ax + ay * ay + f_up * f_up)
    # Body z (down) in NED. Scalar arithmetic: this runs every control period and numpy
    # call overhead on 3-vectors would dominate.
    zx, zy, zz = -ax / f_norm, -ay / f_norm, f_up / f_norm
    # Body x: the heading direction, projected perpendicular to z_b: x_b = y_c × z_b with
    # y_c the horizontal right-hand axis of the heading (well defined for tilt < 90°).
    ycx, ycy = -math.sin(yaw_rad), math.cos(yaw_rad)
    xx, xy, xz = ycy * zz, -ycx * zz, ycx * zy - ycy * zx
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx  # y_b = z_b × x_b
    # R = [x_b y_b z_b] (columns), body → NED
    q = dcm_to_quat_floats(xx, yx, zx, xy, yy, zy, xz, yz, zz)
    roll = math.atan2(yz, zz)
    pitch = math.asin(max(-1.0, min(1.0, -xz)))
    yaw = math.atan2(xy, xx)
    tilt = math.acos(max(-1.0, min(1.0, zz)))
    return q, f_norm * hover_thrust_norm / GRAVITY_M_S2, roll, pitch, yaw, tilt


def attitude_small_angle(accel_ned_m_s2: tuple[float, float, float], yaw_rad: float,
                         hover_thrust_norm: float) -> ThrustAttitude:
    """The thesis's map: roll/pitch from G⁻¹, thrust from the vertical balance.

    ``‖a‖`` in G is the specific-thrust magnitude ``g − az`` (small-angle), and the
    thrust is divided by ``cos φ cos θ`` so the vertical component still matches.
    """
    ax, ay, az = accel_ned_m_s2
    return ThrustAttitude(*attitude_small_angle_floats(float(ax), float(ay), float(az),
                                                       float(yaw_rad), hover_thrust_norm))


def attitude_small_angle_floats(ax: float, ay: float, az: float, yaw_rad: float,
                                hover_thrust_norm: float) -> AttitudeFloats:
    """:func:`attitude_small_angle` on plain floats (m/s², rad), returning the fields of
    :class:`ThrustAttitude` as a tuple (:data:`AttitudeFloats`)."""
    f_up = GRAVITY_M_S2 - az
    if not f_up > 0.0:
        raise ValueError(f"required specific force does not point up (az = {az} >= g)")
    roll, pitch = roll_pitch_small_angle((ax, ay), f_up, yaw_rad)
    q = quat_from_euler(roll, pitch, yaw_rad)
    cz = math.cos(roll) * math.cos(pitch)
    return ((float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            f_up / cz * hover_thrust_norm / GRAVITY_M_S2, roll, pitch, yaw_rad,
            math.acos(max(-1.0, min(1.0, cz))))


@dataclass(frozen=True, slots=True)
class LimitedAccel:
    """An acceleration command after the tilt and thrust limits."""

    accel_ned_m_s2: tuple[float, float, float]
    tilt_saturated: bool
    thrust_saturated: bool


def limit_accel(accel_ned_m_s2: tuple[float, float, float], hover_thrust_norm: float,
                tilt_max_rad: float, thrust_min_norm: float, thrust_max_norm: float
                ) -> LimitedAccel:
    """Limit a desired NED acceleration to what the vehicle can produce.

    Vertical first (PX4's priority): the vertical specific force is clamped to the thrust
    range; the horizontal part is then scaled (direction kept) to the tighter of the
    tilt limit and the thrust left over. The returned acceleration is exactly what the
    exact map will produce, so it is what the DOB must be fed.
    """
    ax, ay, az = accel_ned_m_s2
    f_min, f_max, tan_tilt = limit_constants(hover_thrust_norm, tilt_max_rad, thrust_min_norm,
                                             thrust_max_norm)
    ax, ay, az, tilt_sat, thrust_sat = limit_accel_floats(float(ax), float(ay), float(az),
                                                          f_min, f_max, tan_tilt)
    return LimitedAccel((ax, ay, az), tilt_sat, thrust_sat)


def limit_constants(hover_thrust_norm: float, tilt_max_rad: float, thrust_min_norm: float,
                    thrust_max_norm: float) -> tuple[float, float, float]:
    """The limits of :func:`limit_accel` as :func:`limit_accel_floats` takes them.

    Returns ``(f_min, f_max, tan_tilt)``: the vertical specific-force range (m/s²) of
    the thrust range and ``tan`` of the tilt limit (computed once by a caller that
    limits every period).
    """
    f_per_norm = GRAVITY_M_S2 / hover_thrust_norm  # m/s² of specific force per unit thrust
    return thrust_min_norm * f_per_norm, thrust_max_norm * f_per_norm, math.tan(tilt_max_rad)


def limit_accel_floats(ax: float, ay: float, az: float, f_min: float, f_max: float,
                       tan_tilt: float) -> tuple[float, float, float, bool, bool]:
    """:func:`limit_accel` on plain floats (m/s²) with :func:`limit_constants`' limits.

    Returns ``(ax, ay, az, tilt_saturated, thrust_saturated)``.
    """
    f_up = GRAVITY_M_S2 - az
    thrust_sat = False
    if f_up < f_min:
        f_up, thrust_sat = f_min, True
    elif f_up > f_max:
        f_up, thrust_sat = f_max, True
    h = math.hypot(ax, ay)
    h_tilt = f_up * tan_tilt
    h_thrust = math.sqrt(max(f_max * f_max - f_up * f_up, 0.0))
    tilt_sat = False
    if h > h_tilt or h > h_thrust:
        if h_tilt <= h_thrust:
            tilt_sat = True
            lim = h_tilt
        else:
            thrust_sat = True
            lim = h_thrust
        scale = lim / h
        ax, ay = ax * scale, ay * scale
    return ax, ay, GRAVITY_M_S2 - f_up, tilt_sat, thrust_sat
