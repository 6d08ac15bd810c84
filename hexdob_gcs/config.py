"""Vehicle and controller configuration: TOML → frozen, validated dataclasses.

``configs/vehicle.toml`` (table ``[vehicle]``) describes the thesis hexarotor;
``configs/controller.toml`` (table ``[controller]``) the position loop, the DOB, its
nominal model and its limits. Unknown keys and out-of-range values fail with the key
path and the allowed range (:mod:`hexdob_gcs.schema`). Several controller files can be
given (a user config, then a model snippet written by ``identify --write``): they are
merged key by key, later files winning, and every error names the file that set the key.

A Q-filter τ below the robust-stability bound for the configured (unmodelled) delay is
refused with :class:`TauConfigError` (a :class:`~hexdob_gcs.schema.ConfigError` and a
:class:`~hexdob_gcs.control.stability.TauBelowBound`) unless the caller passes an explicit
override, which prints a warning on stderr.

This is the edge: the control core (:mod:`hexdob_gcs.control`) never sees these classes;
:mod:`hexdob_gcs.named_controllers` turns them into its plain values.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hexdob_gcs.control.stability import (
    TauBelowBound,
    tau_below_bound_message,
    tau_min_delay,
    tau_recommended_delay,
)
from hexdob_gcs.frames import GRAVITY_M_S2
from hexdob_gcs.schema import ConfigError, from_dict, load_toml, load_toml_table, spec

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
DEFAULT_VEHICLE_TOML = CONFIG_DIR / "vehicle.toml"
DEFAULT_CONTROLLER_TOML = CONFIG_DIR / "controller.toml"

#: The thesis's own conservative choice (ch. 5), used by the "dob-thesis" controller.
THESIS_TAU_S = 0.25

#: Forms of the nominal inner-loop model Λn (``controller.nominal_model``).
NOMINAL_MODELS = ("pid", "lag", "second-order")


@dataclass(frozen=True)
class VehicleConfig:
    """The airframe the controller flies (default: the thesis hexarotor, Table 7.1, ch. 6)."""

    mass_kg: float = field(default=3.99, metadata=spec(0.05, 200.0, "take-off mass (kg)"))
    inertia_kg_m2: tuple[float, float, float] = field(
        default=(0.0282, 0.0282, 0.0282),
        metadata=spec(1e-5, 100.0, "principal inertia Jxx, Jyy, Jzz (kg·m²)", lo_open=True),
    )
    arm_length_m: float = field(default=0.275, metadata=spec(0.02, 5.0, "centre to motor (m)"))
    motor_count: int = field(default=6, metadata=spec(3, 12, "number of rotors"))
    max_motor_thrust_kgf: float = field(
        default=1.8, metadata=spec(0.01, 100.0, "maximum thrust of one motor (kgf)")
    )
    motor_map_slope_n_per_us: float = field(
        default=0.025628, metadata=spec(1e-6, 10.0, "thesis eq. 2.1: F = slope·PWM + offset")
    )
    motor_map_offset_n: float = field(
        default=-29.7089, metadata=spec(-1000.0, 1000.0, "thesis eq. 2.1 offset (N)")
    )
    pwm_min_us: float = field(default=1000.0, metadata=spec(500.0, 2500.0, "PWM lower end (µs)"))
    pwm_max_us: float = field(default=2000.0, metadata=spec(500.0, 2500.0, "PWM upper end (µs)"))
    att_p_gain: float = field(
        default=8.46, metadata=spec(0.0, 1e4, "roll/pitch attitude PID P (N·m/rad)", lo_open=True)
    )
    att_i_gain: float = field(
        default=28.2, metadata=spec(0.0, 1e4, "roll/pitch attitude PID I (N·m/(rad·s))", lo_open=True)
    )
    att_d_gain: float = field(
        default=0.846, metadata=spec(0.0, 1e4, "roll/pitch attitude PID D (N·m·s/rad)", lo_open=True)
    )
    tilt_max_deg: float = field(
        default=45.0, metadata=spec(1.0, 80.0, "hard tilt limit of the airframe (deg)")
    )
    hover_thrust_norm: float | None = field(
        default=None,
        metadata=spec(0.0, 0.95, "normalized hover thrust; absent = m·g / (n·T_max)", lo_open=True),
    )

    def __post_init__(self) -> None:
        if self.pwm_max_us <= self.pwm_min_us:
            raise ConfigError("pwm_max_us", f"{self.pwm_max_us} must exceed pwm_min_us = {self.pwm_min_us}")
        if self.hover_thrust_norm is None and self.derived_hover_thrust_norm >= 0.95:
            raise ConfigError(
                "max_motor_thrust_kgf",
                f"hover needs {self.derived_hover_thrust_norm:.2f} of full thrust (mass {self.mass_kg} kg); "
                "the vehicle cannot hold position: raise max_motor_thrust_kgf or lower mass_kg",
            )
        j, p, i, d = self.inertia_pitch_kg_m2, self.att_p_gain, self.att_i_gain, self.att_d_gain
        if d * p <= j * i:
            raise ConfigError("att_d_gain", f"attitude loop unstable: needs D·P > J·I, got {d * p:.4g} <= {j * i:.4g}")

    @property
    def max_total_thrust_n(self) -> float:
        """All motors at full thrust (N)."""
        return self.motor_count * self.max_motor_thrust_kgf * GRAVITY_M_S2

    @property
    def derived_hover_thrust_norm(self) -> float:
        """Normalized thrust that balances gravity: m·g / (n·T_max) (0.369 for the thesis)."""
        return self.mass_kg * GRAVITY_M_S2 / self.max_total_thrust_n

    def effective_hover_thrust_norm(self, vehicle_param: float | None = None) -> float:
        """The hover thrust to fly with (normalized).

        An explicit ``hover_thrust_norm`` in the config wins; else the vehicle's own
        parameter (``vehicle_param``: MOT_THST_HOVER / MPC_THR_HOVER) when given; else
        :attr:`derived_hover_thrust_norm`. ``ValueError`` for a ``vehicle_param``
        outside (0, 1).
        """
        if self.hover_thrust_norm is not None:
            return self.hover_thrust_norm
        if vehicle_param is not None:
            v = vehicle_param
            if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v)
                                           and 0.0 < v < 1.0):
                raise ValueError(f"the vehicle's hover thrust parameter must be in (0, 1), got {v!r}")
            return float(v)
        return self.derived_hover_thrust_norm

    @property
    def inertia_pitch_kg_m2(self) -> float:
        """The one J used for Λn on both horizontal axes (mean of Jxx and Jyy)."""
        return 0.5 * (self.inertia_kg_m2[0] + self.inertia_kg_m2[1])


@dataclass(frozen=True)
class ControllerConfig:
    """Position loop (PX4-like defaults, BENCHMARKS.md), DOB and limits."""

    loop_rate_hz: float = field(default=100.0, metadata=spec(5.0, 1000.0, "control loop rate (Hz)"))
    # PX4 multicopter position controller defaults (gains in acceleration units).
    mpc_xy_p: float = field(default=0.95, metadata=spec(0.0, 20.0, "MPC_XY_P (1/s)"))
    mpc_xy_vel_p: float = field(default=1.8, metadata=spec(0.0, 50.0, "MPC_XY_VEL_P_ACC (1/s)", lo_open=True))
    mpc_xy_vel_i: float = field(default=0.4, metadata=spec(0.0, 50.0, "MPC_XY_VEL_I_ACC (1/s²)"))
    mpc_xy_vel_d: float = field(default=0.2, metadata=spec(0.0, 10.0, "MPC_XY_VEL_D_ACC (-)"))
    position_gains: str = field(
        default="vehicle",
        metadata=spec(doc="horizontal position/velocity gains: 'vehicle' = the vehicle's own tuned ones when "
                      "it reports them (PX4 MPC_XY_*, ArduPilot PSC_NE_* / PSC_*XY_*), else the mpc_xy_* "
                      "here; 'config' = always the mpc_xy_* here", choices=("vehicle", "config")),
    )
    mpc_z_p: float = field(default=1.0, metadata=spec(0.0, 20.0, "MPC_Z_P (1/s)"))
    mpc_z_vel_p: float = field(default=4.0, metadata=spec(0.0, 50.0, "MPC_Z_VEL_P_ACC (1/s)"))
    mpc_z_vel_i: float = field(default=2.0, metadata=spec(0.0, 50.0, "MPC_Z_VEL_I_ACC (1/s²)"))
    mpc_z_vel_d: float = field(default=0.0, metadata=spec(0.0, 10.0, "MPC_Z_VEL_D_ACC (-)"))
    xy_vel_max_m_s: float = field(default=12.0, metadata=spec(0.1, 50.0, "MPC_XY_VEL_MAX (m/s)"))
    z_vel_max_up_m_s: float = field(default=3.0, metadata=spec(0.1, 20.0, "MPC_Z_VEL_MAX_UP (m/s)"))
    z_vel_max_dn_m_s: float = field(default=1.5, metadata=spec(0.1, 20.0, "MPC_Z_VEL_MAX_DN (m/s)"))
    vel_deriv_lpf_hz: float = field(
        default=5.0, metadata=spec(0.1, 500.0, "low-pass on the velocity derivative (Hz)")
    )
    tilt_max_deg: float = field(default=35.0, metadata=spec(1.0, 80.0, "commanded tilt limit (deg)"))
    thrust_min_norm: float = field(default=0.12, metadata=spec(0.0, 1.0, "MPC_THR_MIN"))
    thrust_max_norm: float = field(default=1.0, metadata=spec(0.0, 1.0, "MPC_THR_MAX", lo_open=True))
    yaw_rate_max_deg_s: float = field(
        default=90.0, metadata=spec(1.0, 1000.0, "slew limit of the yaw setpoint (deg/s)")
    )
    attitude_map: str = field(
        default="exact", metadata=spec(doc="acceleration → attitude map", choices=("exact", "small-angle"))
    )
    # DOB
    q_tau_s: float | None = field(
        default=None,
        metadata=spec(0.0, 10.0, "Q-filter time constant (s); absent = recommended", lo_open=True),
    )
    q_a0: float = field(default=1.0, metadata=spec(0.0, 100.0, "Q-filter a0 (eq. 4.4)", lo_open=True))
    q_a1: float = field(default=2.0, metadata=spec(0.0, 100.0, "Q-filter a1 (eq. 4.4)", lo_open=True))
    delay_s: float = field(
        default=0.1,
        metadata=spec(0.0, 2.0, "unmodelled inner-loop delay Td for the stability analysis (s), "
                      "Δ = e^(−s·Td) − 1"),
    )
    hinf_margin: float = field(
        default=0.5, metadata=spec(0.0, 0.99, "recommend the smallest tau with ||dQ||inf <= this", lo_open=True)
    )
    q_tau_override: bool = field(
        default=False, metadata=spec(doc="accept a q_tau_s below the stability bound (unsafe)")
    )
    discretization: str = field(
        default="tustin", metadata=spec(doc="filter discretisation", choices=("tustin", "zoh"))
    )
    dob_blend_s: float = field(
        default=0.5, metadata=spec(0.0, 10.0, "ramp time of the DOB correction on enable/disable (s)")
    )
    nominal_model: str = field(
        default="pid", metadata=spec(doc="inner-loop model Λn", choices=NOMINAL_MODELS)
    )
    lag_time_constant_s: float = field(
        default=0.1, metadata=spec(0.001, 5.0, "Λn = 1/(T s + 1) time constant (nominal_model = lag)")
    )
    second_order_omega_rad_s: float = field(
        default=10.0,
        metadata=spec(0.1, 1000.0, "Λn = ωn²/(s² + 2ζωn s + ωn²) natural frequency (rad/s)"),
    )
    second_order_zeta: float = field(
        default=0.8, metadata=spec(0.05, 5.0, "Λn second-order damping ratio ζ")
    )
    model_delay_s: float = field(
        default=0.0, metadata=spec(0.0, 2.0, "pure delay the DOB models in its command path (s)")
    )

    def __post_init__(self) -> None:
        nyquist = 0.5 * self.loop_rate_hz
        if self.vel_deriv_lpf_hz >= nyquist:
            raise ConfigError(
                "vel_deriv_lpf_hz",
                f"{self.vel_deriv_lpf_hz} Hz is not below the Nyquist frequency {nyquist} Hz "
                f"of loop_rate_hz = {self.loop_rate_hz}",
            )
        if self.thrust_min_norm >= self.thrust_max_norm:
            raise ConfigError("thrust_min_norm", f"{self.thrust_min_norm} must be below thrust_max_norm = {self.thrust_max_norm}")
        nyquist_rad_s = math.pi * self.loop_rate_hz
        if self.nominal_model == "second-order" and self.second_order_omega_rad_s >= nyquist_rad_s:
            raise ConfigError(
                "second_order_omega_rad_s",
                f"{self.second_order_omega_rad_s} rad/s is not below the Nyquist frequency "
                f"{nyquist_rad_s:.4g} rad/s of loop_rate_hz = {self.loop_rate_hz}",
            )
        if self.q_tau_s is not None and self.q_tau_s < self.dt_s:
            raise ConfigError(
                "q_tau_s",
                f"{self.q_tau_s} s is shorter than the control period {self.dt_s:.4g} s; the "
                "discrete Q-filter cannot represent it (use q_tau_s >= 1/loop_rate_hz)",
            )

    @property
    def dt_s(self) -> float:
        """Control period (s)."""
        return 1.0 / self.loop_rate_hz

    @property
    def analysis_delay_s(self) -> float:
        """Td used by the stability analysis: ``delay_s`` (the delay the DOB does not model)."""
        return self.delay_s

    def tau_min_s(self) -> float:
        """Smallest stable τ for the configured delay and Q coefficients (s)."""
        return tau_min_delay(self.analysis_delay_s, self.q_a0, self.q_a1)

    def tau_recommended_s(self) -> float:
        """The recommended τ (s): smallest with ‖ΔQ‖∞ ≤ hinf_margin, and ≥ 2 control periods."""
        t = tau_recommended_delay(self.analysis_delay_s, self.q_a0, self.q_a1, self.hinf_margin)
        return max(t, 2.0 * self.dt_s)

    def effective_q_tau_s(self) -> float:
        """The τ the "dob" controller uses: q_tau_s, or the recommendation when absent."""
        return self.q_tau_s if self.q_tau_s is not None else self.tau_recommended_s()


class TauConfigError(ConfigError, TauBelowBound):
    """A configured τ below the stability bound: a ``ConfigError`` naming the key and file.

    Also a :class:`~hexdob_gcs.control.stability.TauBelowBound` (``tau_s``, ``bound_s``,
    ``delay_s``), so code catching either sees it.
    """

    def __init__(self, tau_s: float, bound_s: float, delay_s: float,
                 key_path: str = "controller.q_tau_s", source: str | None = None) -> None:
        self.tau_s = tau_s
        self.bound_s = bound_s
        self.delay_s = delay_s
        self.key_path = key_path
        self.source = source
        where = f"{source}: " if source else ""
        # Both bases set the message from different arguments: set it once, here.
        ValueError.__init__(self, f"{where}{key_path}: {tau_below_bound_message(tau_s, bound_s, delay_s)}")

    @classmethod
    def wrap(cls, err: TauBelowBound, key_path: str = "controller.q_tau_s",
             source: str | None = None) -> TauConfigError:
        """The config-layer error for the control core's ``err``."""
        return cls(err.tau_s, err.bound_s, err.delay_s, key_path, source)

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.tau_s, self.bound_s, self.delay_s, self.key_path, self.source))


def check_tau(ctrl: ControllerConfig, tau_s: float, override: bool,
              key_path: str = "controller.q_tau_s", source: str | None = None) -> None:
    """Refuse τ below the stability bound unless ``override`` (then warn on stderr).

    Raises :class:`TauConfigError` naming ``key_path`` and ``source``.
    """
    bound = ctrl.tau_min_s()
    if tau_s < bound:
        if not override:
            raise TauConfigError(tau_s, bound, ctrl.analysis_delay_s, key_path, source)
        err = TauConfigError(tau_s, bound, ctrl.analysis_delay_s, key_path)
        print(f"warning: override accepted: {err}", file=sys.stderr)


def load_vehicle_config(path: str | Path | None = None) -> VehicleConfig:
    """Read ``[vehicle]`` from ``path`` (None → ``configs/vehicle.toml`` or the defaults)."""
    p = Path(path) if path is not None else DEFAULT_VEHICLE_TOML
    if path is None and not p.exists():
        return VehicleConfig()
    return load_toml(VehicleConfig, p, section="vehicle")


ControllerPaths = str | Path | Sequence[str | Path] | None


def controller_config_paths(path: ControllerPaths) -> list[Path]:
    """The controller config files ``path`` names (one, several), or the default file for
    None or an empty sequence (none when it is missing)."""
    if path is None:
        return [DEFAULT_CONTROLLER_TOML] if DEFAULT_CONTROLLER_TOML.exists() else []
    if isinstance(path, str | Path):
        return [Path(path)]
    paths = [Path(p) for p in path]
    return paths if paths else controller_config_paths(None)


#: The ``[controller]`` keys that say which inner-loop model the DOB flies (and its τ): a
#: controller config that sets one of them gives the model (:func:`model_keys_set`).
MODEL_KEYS: tuple[str, ...] = ("nominal_model", "lag_time_constant_s", "second_order_omega_rad_s",
                               "second_order_zeta", "model_delay_s", "delay_s", "q_tau_s")


def model_keys_set(path: ControllerPaths) -> list[tuple[str, str]]:
    """``(key, file)`` for each :data:`MODEL_KEYS` key the given controller config files set
    (none for ``None``: the shipped default config gives no vehicle's model). Raises
    :class:`ConfigError` for a file that cannot be read, as :func:`load_controller_config`."""
    if path is None or (not isinstance(path, str | Path) and not list(path)):
        return []  # the shipped default config gives no vehicle's model
    out = []
    for p in controller_config_paths(path):
        table = load_toml_table(p, "controller")
        out += [(k, str(p)) for k in MODEL_KEYS if k in table]
    return out


def load_controller_config(path: ControllerPaths = None, override_tau: bool = False
                           ) -> ControllerConfig:
    """Read ``[controller]`` from ``path``: one file, several, or None (the default file).

    With several files, their ``[controller]`` tables are merged key by key, later files
    overriding earlier ones (e.g. a user config, then the model snippet written by
    ``identify --write``); the merged table is validated as one, and an error names the
    key and the file that set it (all the files when no file set it). None or an empty
    sequence reads ``configs/controller.toml`` (or the defaults when it is missing).

    A ``q_tau_s`` below the stability bound of the merged config raises
    :class:`TauConfigError` naming ``controller.q_tau_s``, the file and the bound, unless
    ``override_tau`` (or ``q_tau_override = true``), which prints a warning instead.
    """
    paths = controller_config_paths(path)
    merged: dict[str, Any] = {}
    source_of: dict[str, str] = {}
    for p in paths:
        for key, value in load_toml_table(p, "controller").items():
            merged[key] = value
            source_of[key] = str(p)
    everywhere = ", ".join(str(p) for p in paths) or None

    def source(key_path: str) -> str | None:
        key = key_path.removeprefix("controller.").split(".")[0].split("[")[0]
        return source_of.get(key, everywhere)

    try:
        cfg = from_dict(ControllerConfig, merged, "controller")
    except ConfigError as exc:
        raise ConfigError(exc.key_path, exc.message, source(exc.key_path)) from None
    if override_tau and not cfg.q_tau_override:
        cfg = dataclasses.replace(cfg, q_tau_override=True)
    if cfg.q_tau_s is not None:
        check_tau(cfg, cfg.q_tau_s, cfg.q_tau_override, source=source("controller.q_tau_s"))
    if not math.isfinite(cfg.effective_q_tau_s()):
        raise ConfigError("controller.q_tau_s", "could not determine a stable tau",
                          source("controller.q_tau_s"))
    return cfg
