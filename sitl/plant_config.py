"""Plant configuration: frozen, validated dataclasses read from ``configs/sitl.toml``.

Every number of the simulated hexarotor lives here, with its unit and allowed range. The
defaults are the thesis hexarotor (S. J. Lee, SNU 2015): 3.99 kg, J = diag(0.0282) kg·m²,
F550 arm 0.275 m, 1.8 kgf a motor, motor map F = 0.025628·PWM − 29.7089 N (eq. 2.1),
attitude PID of eq. 2.17 with a triple closed-loop pole at 10 rad/s.

Aerodynamic defaults (our choice, stated so tests can check them):

- body drag ``F_b,i = −½·ρ·CdA_i·|v_r|·v_r,i`` per FRD body axis, with the relative
  airspeed ``v_r = R(q)ᵀ (v_wind − v)``, ρ = 1.225 kg/m³, CdA = (0.10, 0.10, 0.20) m²;
- rotor (induced) drag ``F_r = −k_r·T·(v_r,x, v_r,y, 0)`` in body axes, k_r = 0.01 s/m
  (T total thrust, N).

A level hover in a steady 5 m/s wind therefore feels 0.5·1.225·0.10·25 = 1.531 N of body
drag plus 0.01·39.13·5 = 1.957 N of rotor drag: 3.488 N, an equivalent acceleration of
0.874 m/s² (:func:`sitl.dynamics.aero_force_frd`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from hexdob_gcs.frames import GRAVITY_M_S2
from hexdob_gcs.schema import ConfigError, load_toml, spec

KGF_N = GRAVITY_M_S2  # one kilogram-force in newtons

#: The repository's ``configs/`` folder (the SITL ships with the tree).
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
DEFAULT_PLANT_CONFIG = CONFIG_DIR / "sitl.toml"


@dataclass(frozen=True)
class VehicleParams:
    """Rigid body, rotors and motors of the hexarotor."""

    mass_kg: float = field(default=3.99, metadata=spec(0.05, 100.0, "total mass (kg)"))
    inertia_kg_m2: tuple[float, float, float] = field(
        default=(0.0282, 0.0282, 0.0282),
        metadata=spec(1e-5, 10.0, "principal moments of inertia Jxx, Jyy, Jzz (kg·m²)"),
    )
    arm_length_m: float = field(default=0.275, metadata=spec(0.02, 5.0, "motor arm length l (m)"))
    max_motor_thrust_n: float = field(
        default=1.8 * KGF_N, metadata=spec(0.1, 500.0, "maximum thrust of one motor (N)")
    )
    yaw_drag_ratio_m: float = field(
        default=0.016,
        metadata=spec(0.0, 0.2, "rotor drag/thrust constant ratio b/k of eq. 2.2 (m): yaw torque per newton"),
    )
    motor_tau_s: float = field(
        default=0.005, metadata=spec(0.0, 0.5, "first-order motor thrust time constant (s); 0 = instant")
    )
    pwm_slope_n_per_us: float = field(
        default=0.025628, metadata=spec(1e-4, 1.0, "eq. 2.1 slope: F = slope·PWM + offset (N/µs)")
    )
    pwm_offset_n: float = field(
        default=-29.7089, metadata=spec(-1000.0, 1000.0, "eq. 2.1 offset (N)")
    )
    pwm_disarmed_us: float = field(
        default=1000.0, metadata=spec(0.0, 3000.0, "PWM reported while disarmed (µs)")
    )

    def __post_init__(self) -> None:
        if self.mass_kg * GRAVITY_M_S2 >= 6.0 * self.max_motor_thrust_n:
            raise ConfigError(
                "max_motor_thrust_n",
                f"6 × {self.max_motor_thrust_n:.3f} N cannot lift {self.mass_kg} kg; raise it",
            )

    @property
    def max_total_thrust_n(self) -> float:
        """Six motors at full thrust (N)."""
        return 6.0 * self.max_motor_thrust_n


@dataclass(frozen=True)
class AeroParams:
    """Drag from the relative airspeed (see the module docstring for the formulas)."""

    air_density_kg_m3: float = field(default=1.225, metadata=spec(0.0, 2.0, "air density ρ (kg/m³)"))
    body_cda_frd_m2: tuple[float, float, float] = field(
        default=(0.10, 0.10, 0.20),
        metadata=spec(0.0, 5.0, "drag coefficient × area along body x, y, z (m²)"),
    )
    rotor_drag_s_m: float = field(
        default=0.01,
        metadata=spec(0.0, 1.0, "rotor drag k_r: in-plane force per newton of thrust per m/s (s/m); 0 = off"),
    )


@dataclass(frozen=True)
class PidGains:
    """PID gains of one axis of the thesis attitude loop (torque per angle error)."""

    p: float = field(default=8.46, metadata=spec(0.0, 1e4, "proportional gain (N·m/rad)"))
    i: float = field(default=28.2, metadata=spec(0.0, 1e4, "integral gain (N·m/(rad·s))"))
    d: float = field(default=0.846, metadata=spec(0.0, 1e3, "derivative gain (N·m·s/rad)"))


@dataclass(frozen=True)
class Px4Gains:
    """PX4-like cascade of one axis: angle P → rate PID (rate gains scaled by inertia)."""

    angle_p: float = field(default=6.5, metadata=spec(0.0, 100.0, "angle error → rate setpoint (1/s)"))
    rate_p: float = field(default=20.0, metadata=spec(0.0, 1e3, "rate P as angular accel per rate error (1/s)"))
    rate_i: float = field(default=10.0, metadata=spec(0.0, 1e3, "rate I (1/s²)"))
    rate_d: float = field(default=0.1, metadata=spec(0.0, 10.0, "rate D (dimensionless)"))
    rate_max_rad_s: float = field(default=3.8, metadata=spec(0.01, 50.0, "rate setpoint limit (rad/s)"))


@dataclass(frozen=True)
class AttitudeParams:
    """The onboard attitude controller and the delay of its target path."""

    mode: str = field(
        default="thesis-pid",
        metadata=spec(doc="thesis-pid (eq. 2.17 PID on angle) or px4 (angle P → rate PID)", choices=("thesis-pid", "px4")),
    )
    rate_hz: float = field(default=500.0, metadata=spec(10.0, 10000.0, "attitude loop rate (Hz)"))
    attitude_delay_s: float = field(
        default=0.1, metadata=spec(0.0, 2.0, "extra delay of the attitude target path (s), the thesis's Td")
    )
    roll_pitch: PidGains = field(default_factory=PidGains)
    yaw: PidGains = field(default_factory=lambda: PidGains(p=2.115, i=3.525, d=0.423))
    px4_roll_pitch: Px4Gains = field(default_factory=Px4Gains)
    px4_yaw: Px4Gains = field(default_factory=lambda: Px4Gains(angle_p=2.8, rate_p=10.0, rate_i=5.0, rate_d=0.0, rate_max_rad_s=3.5))
    integrator_limit_n_m: float = field(
        default=1.0, metadata=spec(0.0, 100.0, "|integral term| limit per axis (N·m)")
    )


@dataclass(frozen=True)
class SensorParams:
    """IMU and motion-capture-like position estimate."""

    accel_noise_m_s2: float = field(default=0.05, metadata=spec(0.0, 10.0, "accelerometer white noise σ per sample (m/s²)"))
    accel_bias_m_s2: float = field(default=0.02, metadata=spec(0.0, 5.0, "σ of the accelerometer's constant bias per axis (m/s²)"))
    gyro_noise_rad_s: float = field(default=0.005, metadata=spec(0.0, 5.0, "gyro white noise σ per sample (rad/s)"))
    gyro_bias_rad_s: float = field(default=0.002, metadata=spec(0.0, 1.0, "σ of the gyro's constant bias per axis (rad/s)"))
    bias_walk_per_sqrt_s: float = field(
        default=0.0005, metadata=spec(0.0, 1.0, "random walk of both biases (unit/√s)")
    )
    position_noise_m: float = field(default=0.002, metadata=spec(0.0, 5.0, "motion-capture position noise σ (m)"))
    velocity_noise_m_s: float = field(default=0.01, metadata=spec(0.0, 5.0, "velocity estimate noise σ (m/s)"))
    position_latency_s: float = field(default=0.01, metadata=spec(0.0, 1.0, "position/velocity estimate latency (s)"))
    attitude_noise_rad: float = field(default=0.0, metadata=spec(0.0, 0.5, "attitude estimate noise σ per axis (rad)"))


@dataclass(frozen=True)
class SimParams:
    """Integration, ground and initial state."""

    dt_s: float = field(default=0.001, metadata=spec(1e-5, 0.02, "physics step (s)"))
    wind_rate_hz: float = field(default=100.0, metadata=spec(1.0, 10000.0, "wind model update rate (Hz)"))
    sensor_rate_hz: float = field(default=250.0, metadata=spec(1.0, 10000.0, "bias walk / estimate history rate (Hz)"))
    gravity_m_s2: float = field(default=GRAVITY_M_S2, metadata=spec(0.0, 30.0, "gravity (m/s²)"))
    ground_z_ned_m: float = field(default=0.0, metadata=spec(-1e4, 1e4, "NED z of the ground under the centre of mass (m)"))
    initial_position_ned_m: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0), metadata=spec(-1e5, 1e5, "boot position (m, NED); z is clamped to the ground")
    )
    initial_yaw_deg: float = field(default=0.0, metadata=spec(-360.0, 360.0, "boot heading (deg)"))


@dataclass(frozen=True)
class PlantConfig:
    """Everything the :class:`sitl.plant.Plant` needs."""

    sim: SimParams = field(default_factory=SimParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    aero: AeroParams = field(default_factory=AeroParams)
    attitude: AttitudeParams = field(default_factory=AttitudeParams)
    sensors: SensorParams = field(default_factory=SensorParams)


def load_plant_config(path: str | Path | None = None) -> PlantConfig:
    """Read a plant config TOML (``None`` → ``configs/sitl.toml``, or defaults if absent).

    Raises
    ------
    ConfigError
        naming the file and the key path (``vehicle.mass_kg``) of a bad value.
    """
    if path is None:
        if not DEFAULT_PLANT_CONFIG.exists():
            return PlantConfig()
        path = DEFAULT_PLANT_CONFIG
    return load_toml(PlantConfig, path)


def airframe_uid(cfg: PlantConfig) -> int:
    """The 64-bit uid the SITL reports in AUTOPILOT_VERSION for this airframe (nonzero).

    A hash of the airframe: the vehicle's body, rotors and motors, its drag and its
    attitude controller, so a different airframe is a different vehicle to the app's
    model store, and the same airframe the same one whatever the seed, wind or clock.
    Left out: the attitude-target delay (``SIM_ATT_DELAY``, a parameter the app reads
    into the model's fingerprint instead), the sensors and the integration settings.
    """
    att = dataclasses.asdict(cfg.attitude)
    att.pop("attitude_delay_s")
    frame = {"vehicle": dataclasses.asdict(cfg.vehicle), "aero": dataclasses.asdict(cfg.aero), "attitude": att}
    digest = hashlib.blake2b(json.dumps(frame, sort_keys=True).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") or 1
