"""Sensors: IMU (specific force, gyro) with noise and bias; mocap-like position estimate.

- IMU: ``f_meas = f_true + b_a + n_a``, ``ω_meas = ω_true + b_g + n_g``. Each bias starts
  from N(0, σ_b²) per axis and walks (``bias_walk_per_sqrt_s``, advanced at the sensor
  rate); ``n`` is white at the sensor rate.

Every random draw happens in :meth:`Sensors.tick`, at the sensor rate in simulated time,
and is held until the next tick: reading a sensor never consumes randomness, so a run is
the same for a seed however often (and on whatever wall clock) the MAVLink face reads.
- Position/velocity: the truth of ``position_latency_s`` ago (a history kept at the
  sensor rate, linearly interpolated), plus white noise, like the thesis's motion capture.
- Attitude estimate: truth attitude (optionally perturbed by a small random rotation)
  and bias-free rates (an estimator removes the gyro bias), with gyro white noise.

All randomness comes from the one generator handed in.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from hexdob_gcs.types import fast_init
from sitl.plant_config import SensorParams

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

#: Sensor periods of standard normals drawn per call to the generator.
_BLOCK_TICKS = 64


@fast_init
@dataclass(frozen=True, slots=True)
class ImuSample:
    """IMU reading at ``t_s`` (s): specific force (m/s², FRD) and body rates (rad/s, FRD)."""

    t_s: float
    specific_force_frd_m_s2: Vec3
    gyro_frd_rad_s: Vec3


@fast_init
@dataclass(frozen=True, slots=True)
class PositionSample:
    """Position (m) and velocity (m/s) estimate, NED, stamped with the time it describes."""

    t_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3


@fast_init
@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """Attitude estimate ``[w,x,y,z]`` (body FRD → NED) and body rates (rad/s, FRD)."""

    t_s: float
    q_wxyz: Quat
    rates_frd_rad_s: Vec3


class Sensors:
    """Noise, bias and latency on top of the plant's truth.

    Parameters
    ----------
    params
        noise levels, latency.
    rng
        the generator every draw comes from.
    sample_period_s
        period of :meth:`tick` (bias walk and history), s.
    """

    def __init__(self, params: SensorParams, rng: np.random.Generator, sample_period_s: float) -> None:
        self.p = params
        self.rng = rng
        self.period_s = float(sample_period_s)
        ab, gb = params.accel_bias_m_s2, params.gyro_bias_rad_s
        self.accel_bias = [float(v) for v in rng.normal(0.0, 1.0, 3) * ab]
        self.gyro_bias = [float(v) for v in rng.normal(0.0, 1.0, 3) * gb]
        self._walk = params.bias_walk_per_sqrt_s * math.sqrt(self.period_s)
        n_hist = max(2, int(math.ceil(params.position_latency_s / self.period_s)) + 3)
        self._hist: deque[tuple[float, Vec3, Vec3]] = deque(maxlen=n_hist)
        # the params are frozen: read them once, not per sample
        self._na, self._ng = params.accel_noise_m_s2, params.gyro_noise_rad_s
        self._sp, self._sv = params.position_noise_m, params.velocity_noise_m_s
        self._lat, self._sa = params.position_latency_s, params.attitude_noise_rad
        # The draws of _BLOCK_TICKS periods at a time: the generator is this object's own,
        # so the numbers and their order are those of one draw per period (``normal(0, σ,
        # n)`` is ``σ·standard_normal(n)``, and numpy's cumulative sum adds in order, as
        # the per-period walk did): per period the bias walk (6) and the white noise (18).
        self._n: list[float] = self.rng.standard_normal(18).tolist()
        self._rows_n: list[list[float]] = []
        self._rows_ab: list[list[float]] = []
        self._rows_gb: list[list[float]] = []
        self._j = 0

    def _refill(self) -> None:
        """Draw the next _BLOCK_TICKS periods: noise rows and the walked biases after each."""
        w = self._walk
        if w > 0.0:
            blk = self.rng.standard_normal((_BLOCK_TICKS, 24))
            walk = np.empty((_BLOCK_TICKS + 1, 6))
            walk[0, :3] = self.accel_bias
            walk[0, 3:] = self.gyro_bias
            np.multiply(blk[:, :6], w, out=walk[1:])
            biases = np.cumsum(walk, axis=0)[1:]
            self._rows_ab = biases[:, :3].tolist()
            self._rows_gb = biases[:, 3:].tolist()
            self._rows_n = blk[:, 6:].tolist()
        else:
            self._rows_n = self.rng.standard_normal((_BLOCK_TICKS, 18)).tolist()
        self._j = 0

    def tick(self, t_s: float, position_ned_m: Vec3, velocity_ned_m_s: Vec3) -> None:
        """Advance the bias walk and record the truth for the delayed estimate."""
        j = self._j
        if j >= len(self._rows_n):
            self._refill()
            j = 0
        if self._walk > 0.0:
            self.accel_bias = self._rows_ab[j]
            self.gyro_bias = self._rows_gb[j]
        self._n = self._rows_n[j]
        self._j = j + 1
        self._hist.append((t_s, position_ned_m, velocity_ned_m_s))

    def imu(self, t_s: float, specific_force_frd_m_s2: Vec3, rates_frd_rad_s: Vec3) -> ImuSample:
        """One noisy IMU reading of the given truth (noise held over the sensor period)."""
        n = self._n
        na, ng = self._na, self._ng
        ab, gb = self.accel_bias, self.gyro_bias
        f0, f1, f2 = specific_force_frd_m_s2
        w0, w1, w2 = rates_frd_rad_s
        return ImuSample(
            t_s,
            (f0 + ab[0] + na * n[0], f1 + ab[1] + na * n[1], f2 + ab[2] + na * n[2]),
            (w0 + gb[0] + ng * n[3], w1 + gb[1] + ng * n[4], w2 + gb[2] + ng * n[5]),
        )

    def position(self, t_s: float, position_ned_m: Vec3, velocity_ned_m_s: Vec3) -> PositionSample:
        """The truth of ``position_latency_s`` ago with white noise; stamped with that time."""
        lat = self._lat
        t_want = t_s - lat
        p, v, t_used = position_ned_m, velocity_ned_m_s, t_s
        h = self._hist
        if lat > 0.0 and h:
            first = h[0]
            if t_want <= first[0]:
                t_used, p, v = first
            else:
                # bracket t_want between two records (or the last record and now)
                t0, p0, v0 = first
                t1, p1, v1 = t_s, position_ned_m, velocity_ned_m_s
                for item in reversed(h):
                    if item[0] <= t_want:
                        t0, p0, v0 = item
                        break
                    t1, p1, v1 = item
                s = 0.0 if t1 <= t0 else (t_want - t0) / (t1 - t0)
                a0, a1, a2 = p0
                b0, b1, b2 = p1
                p = (a0 + s * (b0 - a0), a1 + s * (b1 - a1), a2 + s * (b2 - a2))
                a0, a1, a2 = v0
                b0, b1, b2 = v1
                v = (a0 + s * (b0 - a0), a1 + s * (b1 - a1), a2 + s * (b2 - a2))
                t_used = t_want
        n = self._n
        sp, sv = self._sp, self._sv
        x, y, z = p
        u, w, r = v
        pn = (x + sp * n[6], y + sp * n[7], z + sp * n[8])
        vn = (u + sv * n[9], w + sv * n[10], r + sv * n[11])
        return PositionSample(t_used, pn, vn)

    def attitude(self, t_s: float, q_wxyz: Quat, rates_frd_rad_s: Vec3) -> AttitudeSample:
        """Estimator output: truth attitude (± noise) and bias-free noisy rates."""
        n = self._n
        sa, ng = self._sa, self._ng
        q = q_wxyz
        if sa > 0.0:
            # small rotation δ = (1, ½·n·σ) applied in the body frame, then renormalised
            dx, dy, dz = 0.5 * sa * n[12], 0.5 * sa * n[13], 0.5 * sa * n[14]
            w, x, y, z = q
            qw = w - x * dx - y * dy - z * dz
            qx = x + w * dx + y * dz - z * dy
            qy = y - x * dz + w * dy + z * dx
            qz = z + x * dy - y * dx + w * dz
            s = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            q = (qw * s, qx * s, qy * s, qz * s)
        w0, w1, w2 = rates_frd_rad_s
        # the gyro's own white noise (the estimator removes only its bias)
        return AttitudeSample(t_s, q, (w0 + ng * n[3], w1 + ng * n[4], w2 + ng * n[5]))
