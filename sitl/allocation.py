"""Hexarotor mixer (thesis eq. 2.2), its pseudo-inverse, saturation and the PWM map (eq. 2.1).

Geometry (FRD body frame, read from eq. 2.2 and the text under it: roll comes from
(F1, F5, F6) against (F2, F3, F4), pitch from (F1, F2) against (F4, F5)):

====== ================= ================= ===========
motor  x (forward)       y (right)         spin sign s
====== ================= ================= ===========
1      +√3/2·l           +l/2              +1
2      +√3/2·l           −l/2              −1
3      0                 −l                +1
4      −√3/2·l           −l/2              −1
5      −√3/2·l           +l/2              +1
6      0                 +l                −1
====== ================= ================= ===========

A rotor pushes along body −z, so motor i gives roll torque −yᵢ·Fᵢ, pitch torque +xᵢ·Fᵢ
and yaw torque sᵢ·(b/k)·Fᵢ (b/k: ``yaw_drag_ratio_m``):

    U = [T, τ_roll, τ_pitch, τ_yaw]ᵀ = Z(b, k, l) · Π,   Π = [F1 … F6]ᵀ

Z is 4×6; the allocation Π = Z⁺·U uses the Moore-Penrose pseudo-inverse (eq. 2.3 with
Z⁻¹ read as Z⁺). Saturation keeps roll/pitch first: yaw is scaled down, then the
collective shifted, then each motor clipped to [0, F_max].
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sitl.fused import saturate6, wrench6

SQRT3_2 = math.sqrt(3.0) / 2.0

#: Unit geometry: (x/l, y/l, spin sign) of motors 1..6.
MOTOR_LAYOUT: tuple[tuple[float, float, float], ...] = (
    (SQRT3_2, 0.5, 1.0),
    (SQRT3_2, -0.5, -1.0),
    (0.0, -1.0, 1.0),
    (-SQRT3_2, -0.5, -1.0),
    (-SQRT3_2, 0.5, 1.0),
    (0.0, 1.0, -1.0),
)


def mixer_matrix(arm_length_m: float, yaw_drag_ratio_m: float) -> NDArray[np.float64]:
    """Z(b, k, l) of eq. 2.2 (4×6): motor thrusts (N) → [T (N), τ_roll, τ_pitch, τ_yaw (N·m)]."""
    z = np.zeros((4, 6))
    for i, (xu, yu, s) in enumerate(MOTOR_LAYOUT):
        z[0, i] = 1.0
        z[1, i] = -yu * arm_length_m
        z[2, i] = xu * arm_length_m
        z[3, i] = s * yaw_drag_ratio_m
    return z


def allocation_matrix(arm_length_m: float, yaw_drag_ratio_m: float) -> NDArray[np.float64]:
    """Z⁺ (6×4), the pseudo-inverse of :func:`mixer_matrix`: U → motor thrusts (N)."""
    return np.asarray(np.linalg.pinv(mixer_matrix(arm_length_m, yaw_drag_ratio_m)), dtype=np.float64)


class Mixer:
    """Allocation with saturation, written with Python floats for the 1 kHz hot path.

    Parameters
    ----------
    arm_length_m, yaw_drag_ratio_m
        l and b/k of eq. 2.2.
    max_motor_thrust_n
        F_max of one motor (N); motors are clipped to ``[0, F_max]``.
    """

    def __init__(self, arm_length_m: float, yaw_drag_ratio_m: float, max_motor_thrust_n: float) -> None:
        self.max_motor_thrust_n = float(max_motor_thrust_n)
        self.z = mixer_matrix(arm_length_m, yaw_drag_ratio_m)
        self.z_pinv = allocation_matrix(arm_length_m, yaw_drag_ratio_m)
        # Columns of Z⁺ as tuples of floats: motor i = sum_j col_j[i]·U_j.
        self._cols = tuple(tuple(float(v) for v in self.z_pinv[:, j]) for j in range(4))
        self._rows = tuple(tuple(float(v) for v in self.z[j, :]) for j in range(4))

    def allocate(self, thrust_n: float, tau_roll: float, tau_pitch: float, tau_yaw: float) -> list[float]:
        """Motor thrusts (N, 6) for the wrench U, saturated with roll/pitch priority."""
        f, _ = self.allocate_flag(thrust_n, tau_roll, tau_pitch, tau_yaw)
        return f

    def allocate_flag(
        self, thrust_n: float, tau_roll: float, tau_pitch: float, tau_yaw: float
    ) -> tuple[list[float], bool]:
        """Like :meth:`allocate`, also saying whether saturation changed the wrench.

        When it did not, ``Z·Π = U`` exactly (Z has full row rank), so callers can skip
        recomputing the wrench. The allocation is :func:`sitl.fused.saturate6` (yaw scaled
        down, collective shifted, motors clipped, when a motor is out of range), which the
        plant's fused step runs too.
        """
        a, b, c, d = self._cols  # six motors each
        f0, f1, f2, f3, f4, f5, saturated = saturate6(
            self.max_motor_thrust_n, a[0], a[1], a[2], a[3], a[4], a[5], b[0], b[1], b[2], b[3], b[4], b[5],
            c[0], c[1], c[2], c[3], c[4], c[5], d[0], d[1], d[2], d[3], d[4], d[5],
            thrust_n, tau_roll, tau_pitch, tau_yaw)
        return [f0, f1, f2, f3, f4, f5], saturated

    def wrench(self, motor_thrust_n: list[float] | tuple[float, ...]) -> tuple[float, float, float, float]:
        """U = Z·Π: (T, τ_roll, τ_pitch, τ_yaw) of the given motor thrusts
        (:func:`sitl.fused.wrench6`)."""
        _, r1, r2, r3 = self._rows
        return wrench6(*r1, *r2, *r3, *motor_thrust_n)


def pwm_from_thrust(thrust_n: float, slope_n_per_us: float = 0.025628, offset_n: float = -29.7089) -> float:
    """PWM (µs) of eq. 2.1 inverted: F = slope·PWM + offset ⇒ PWM = (F − offset) / slope."""
    return (thrust_n - offset_n) / slope_n_per_us


def thrust_from_pwm(pwm_us: float, slope_n_per_us: float = 0.025628, offset_n: float = -29.7089) -> float:
    """Motor thrust (N) of eq. 2.1 for a PWM width (µs), floored at zero."""
    return max(0.0, slope_n_per_us * pwm_us + offset_n)
