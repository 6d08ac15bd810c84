"""The simulated vehicle without its links: plant + onboard flight logic + parameters + telemetry.

:class:`SimCore` is the one implementation of what the bundled SITL simulates. The MAVLink
server (:class:`sitl.server.SitlServer`) owns one and adds sockets, clocks and stream
schedules around it; the in-process sweep engine (``hexdob_gcs.bench.engine``) steps one
directly, without sockets. Both therefore fly the same physics, the same flight stack
(modes, offboard rules, failsafes, the offboard delay) and read the same sensor samples.

Pure: no I/O, no clocks. Time is the simulated time since boot, :attr:`SimCore.t_s`.

What one autopilot period (:meth:`SimCore.tick`, 4 ms by default) does:
the flight stack runs on the current estimate and returns the attitude target for the
plant's attitude loop; arming follows the stack; the extra offboard delay
(``SIM_ATT_DELAY``) is applied in OFFBOARD only (the onboard hold has none); the target
enters the plant's delay line; the plant steps.

The telemetry *fields* of the messages the vehicle sends (:meth:`SimCore.local_position_ned`,
:meth:`SimCore.attitude_quaternion`, :meth:`SimCore.highres_imu`,
:meth:`SimCore.wind_truth`) are computed here, in the order the MAVLink encoders take
them, from one sensor read per instant (:meth:`SimCore.samples`), so the server's
messages and the engine's states carry the same numbers (the MAVLink wire then rounds
floats to float32 and vehicle time to the millisecond or microsecond).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hexdob_gcs.types import fast_init
from sitl import wind as wind_mod
from sitl.autopilot import Estimate, FlightStack, Mode
from sitl.param_table import ParamTable
from sitl.plant import AttitudeSample, ImuSample, Plant, PlantTruth, PositionSample
from sitl.plant_config import PlantConfig

AUTOPILOT_TICK_S = 0.004
"""Onboard logic and telemetry scheduling granularity (s): 250 Hz."""

HOME_ALT_M = 488.0
"""AMSL altitude of home (PX4 SITL's Zürich field), m."""
MAG_NED_GAUSS = (0.21, 0.01, 0.42)
"""Earth magnetic field at home (gauss, NED)."""


@fast_init
@dataclass(frozen=True, slots=True)
class Samples:
    """The sensor reads of one instant, shared by every message of that instant."""

    t_s: float
    imu: ImuSample
    pos: PositionSample
    att: AttitudeSample
    truth: PlantTruth


def ned_to_frd(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """R(q)ᵀ v: an NED vector in the body frame (pure Python)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return (r00 * v[0] + r10 * v[1] + r20 * v[2], r01 * v[0] + r11 * v[1] + r21 * v[2],
            r02 * v[0] + r12 * v[1] + r22 * v[2])


def time_boot_ms(t_s: float) -> int:
    """A MAVLink ``time_boot_ms`` (uint32, wraps) of simulated time ``t_s``."""
    return round(t_s * 1000) & 0xFFFFFFFF


def time_usec(t_s: float) -> int:
    """A MAVLink ``time_usec`` of simulated time ``t_s``."""
    return round(t_s * 1e6)


class SimCore:
    """Plant + flight stack + parameters of the bundled SITL (see the module docstring).

    Parameters
    ----------
    cfg
        The plant configuration (``attitude.attitude_delay_s`` is the default of
        ``SIM_ATT_DELAY``).
    wind
        A bundled wind name (``configs/wind/NAME.toml``), a wind TOML path, or the parsed
        content of such a file (a mapping: nothing is read from disk).
    seed
        Seed of the run's one generator (wind and sensors draw from it).
    face
        ``"px4"`` or ``"ardupilot"``.
    params
        Start values of parameters (``SIM_LOCKSTEP`` ...), range-checked.
    compiled_physics
        Step the plant with the numba-compiled physics segment when numba is installed
        (:meth:`Plant.use_compiled_kernel`: the same numbers; the in-process engine's
        choice). Off by default: a SITL process start then neither imports numba nor loads
        its compiled code.
    """

    def __init__(self, cfg: PlantConfig, wind: str | Mapping[str, Any] = "calm", seed: int = 0, *,
                 face: str = "px4", params: Mapping[str, float] | None = None,
                 compiled_physics: bool = False) -> None:
        if face not in ("px4", "ardupilot"):
            raise ValueError(f"face must be px4 or ardupilot, got {face!r}")
        self.cfg = cfg
        self.face = face
        self.seed = int(seed)
        if isinstance(wind, Mapping):
            self._wind_data: Mapping[str, Any] | None = wind
            self.wind_name = str(wind.get("name", "wind"))
        else:
            self._wind_data = None
            self.wind_name = str(wind)
        self._calm = wind_mod.calm()
        self.compiled_physics = bool(compiled_physics)
        self.plant = self.make_plant()
        self._base_wind = self.plant.wind
        self._t_offset_s = 0.0
        self.params = ParamTable(face, {"SIM_ATT_DELAY": cfg.attitude.attitude_delay_s, **(params or {})})
        self.stack = FlightStack(self.params, face, self.plant.hover_thrust_norm)
        self.params.on_change(self._param_changed)
        self.steps_per_tick = max(1, round(AUTOPILOT_TICK_S / self.plant.dt_s))
        self.tick_s = self.steps_per_tick * self.plant.dt_s
        self.resets = 0
        self._samples: Samples | None = None

    @classmethod
    def with_attitude_delay(cls, cfg: PlantConfig, attitude_delay_s: float | None, **kwargs: object
                            ) -> SimCore:
        """A core whose plant config carries ``attitude_delay_s`` (``None``: the config's)."""
        if attitude_delay_s is not None:
            cfg = dataclasses.replace(cfg, attitude=dataclasses.replace(
                cfg.attitude, attitude_delay_s=float(attitude_delay_s)))
        return cls(cfg, **kwargs)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ plant
    def make_plant(self) -> Plant:
        """A plant from the config and the seed (wind, sensors and their generator)."""
        rng = np.random.default_rng(self.seed)
        if self._wind_data is not None:
            # a wind given as parsed TOML: exactly what load_wind does with a file
            w = wind_mod.wind_from_dict(self._wind_data, name=self.wind_name)
            w.seed(rng)
        else:
            w = wind_mod.load_wind(self.wind_name, rng)
        plant = Plant(self.cfg, w, rng)
        if self.compiled_physics:
            plant.use_compiled_kernel()
        return plant

    def reinit(self) -> None:
        """Physics from config + seed again (vehicle at its boot pose, wind at t = 0,
        generator re-seeded), simulated time kept monotonic (an offset is added)."""
        self._t_offset_s += self.plant.t_s
        self.plant = self.make_plant()
        self._base_wind = self.plant.wind
        self.rebuild_wind()
        self.plant.set_armed(self.stack.armed)
        self.apply_delay()
        self.stack.reset_controllers()
        self._samples = None
        self.resets += 1

    def rebuild_wind(self) -> None:
        """The plant's wind: the wind model (or calm, SIM_WIND_ON = 0) plus SIM_WIND_SPD/DIR."""
        base = self._base_wind if self.params["SIM_WIND_ON"] >= 0.5 else self._calm
        spd = self.params["SIM_WIND_SPD"]
        if spd > 0.0:
            frm = math.radians(self.params["SIM_WIND_DIR"])
            # the air moves away from where it comes from
            extra = wind_mod.ConstantWind((-spd * math.cos(frm), -spd * math.sin(frm), 0.0), name="SIM_WIND")
            self.plant.wind = wind_mod.CompositeWind([base, extra], name=f"{base.name}+SIM_WIND")
        else:
            self.plant.wind = base

    @property
    def t_s(self) -> float:
        """Simulated time since boot (s): the time base of all telemetry."""
        return self._t_offset_s + self.plant.t_s

    def apply_delay(self) -> None:
        """The extra delay models the offboard computer's path; the onboard hold has none."""
        want = self.params["SIM_ATT_DELAY"] if self.stack.mode is Mode.OFFBOARD else 0.0
        if self.plant.attitude_delay_s != want:
            self.plant.set_attitude_delay(want)

    def _param_changed(self, name: str, value: float) -> None:
        if name == "SIM_ATT_DELAY":
            self.apply_delay()
        elif name in ("SIM_WIND_ON", "SIM_WIND_SPD", "SIM_WIND_DIR"):
            self.rebuild_wind()

    # ------------------------------------------------------------------ stepping
    def estimate(self) -> Estimate:
        """What the onboard logic sees now (the plant's position and attitude estimates)."""
        p = self.plant
        t = self._t_offset_s + p.t_s
        s = self._samples
        if s is not None and s.t_s == t:
            # this instant was read for telemetry already: the same reads (noise is held)
            pos, att = s.pos, s.att
        else:
            pos = p.position_estimate()
            att = p.attitude_estimate()
        return Estimate(t, pos.position_ned_m, pos.velocity_ned_m_s, att.q_wxyz, p.body.on_ground)

    def tick(self, steps: int | None = None) -> None:
        """One autopilot period: flight logic on the current estimate, arming, the offboard
        delay, the target into the plant, ``steps`` physics steps (default: one tick)."""
        stack, plant = self.stack, self.plant
        cmd = stack.update(self.t_s, self.estimate())
        if stack.armed != plant.armed:
            plant.set_armed(stack.armed)
        self.apply_delay()
        if stack.armed:
            plant.set_attitude_target(cmd.q_wxyz, cmd.thrust_norm)
        plant.step(self.steps_per_tick if steps is None else steps)

    def advance(self, sim_s: float, after_tick: Callable[[], None] | None = None, *,
                single_tick: bool = False) -> None:
        """Advance simulated time by ``sim_s`` (rounded to whole physics steps, at least
        one) in autopilot periods of at most one tick (the last one may be shorter),
        calling ``after_tick()`` after each (the server emits its due telemetry there).

        ``single_tick``: run the flight logic once, then all the steps. The plant is the
        same either way (its slow tasks run on their own step grid); the flight is
        identical whenever the logic's output is constant over ``sim_s``, as in an
        OFFBOARD flight on attitude targets driven in lockstep (the target changes only
        between advances) or idle on the ground; only the logic's own supervision
        (auto-disarm after a crash, failsafes) then acts on that coarser grid. The
        in-process engine uses it (its test checks the traces are identical).
        """
        left = max(1, round(sim_s / self.plant.dt_s))
        if single_tick:
            self.tick(left)
            if after_tick is not None:
                after_tick()
            return
        per = self.steps_per_tick
        while left > 0:
            n = per if left > per else left
            self.tick(n)
            if after_tick is not None:
                after_tick()
            left -= n

    # ------------------------------------------------------------------ telemetry
    def samples(self) -> Samples:
        """Sensor reads of the current instant (cached until time moves or the plant is
        re-initialised); reading never consumes randomness."""
        s = self._samples
        p = self.plant
        t = self._t_offset_s + p.t_s
        if s is None or s.t_s != t:
            s = Samples(t, p.imu(), p.position_estimate(), p.attitude_estimate(), p.truth)
            self._samples = s
        return s

    def local_position_ned(self) -> tuple[int, float, float, float, float, float, float]:
        """LOCAL_POSITION_NED fields: time_boot_ms, x, y, z (m), vx, vy, vz (m/s)."""
        s = self.samples()
        p, v = s.pos.position_ned_m, s.pos.velocity_ned_m_s
        return (time_boot_ms(s.t_s), p[0], p[1], p[2], v[0], v[1], v[2])

    def attitude_quaternion(self) -> tuple[int, float, float, float, float, float, float, float]:
        """ATTITUDE_QUATERNION fields: time_boot_ms, q1..q4 ([w,x,y,z]), roll/pitch/yaw speed (rad/s)."""
        s = self.samples()
        q, w = s.att.q_wxyz, s.att.rates_frd_rad_s
        return (time_boot_ms(s.t_s), q[0], q[1], q[2], q[3], w[0], w[1], w[2])

    def highres_imu(self) -> tuple[int, float, float, float, float, float, float, float, float, float,
                                   float, float, float, float, int]:
        """HIGHRES_IMU fields: time_usec, acc (m/s², FRD), gyro (rad/s), mag (gauss),
        abs pressure (hPa), diff pressure, pressure altitude (m), temperature, fields_updated."""
        s = self.samples()
        f, g = s.imu.specific_force_frd_m_s2, s.imu.gyro_frd_rad_s
        mag = ned_to_frd(s.truth.q_wxyz, MAG_NED_GAUSS)
        alt = HOME_ALT_M - s.truth.position_ned_m[2]
        press = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        return (time_usec(s.t_s), f[0], f[1], f[2], g[0], g[1], g[2],
                float(mag[0]), float(mag[1]), float(mag[2]), press, 0.0, alt, 25.0, 0x1BFF)

    def wind_truth(self) -> tuple[int, float, float, float]:
        """DEBUG_VECT "WIND_TRUE" fields: time_usec and the true equivalent disturbance
        acceleration (m/s², NED) of the whole disturbance (what a perfect DOB estimates)."""
        s = self.samples()
        wa = s.truth.wind_accel_ned_m_s2
        return (time_usec(s.t_s), wa[0], wa[1], wa[2])

    def wind_velocity_truth(self) -> tuple[int, float, float, float]:
        """DEBUG_VECT "WIND_VEL" fields: time_usec and the true air velocity (m/s, NED) at
        the vehicle (the velocity *of the air*: ``[-5, 0, 0]`` is 5 m/s from the north)."""
        s = self.samples()
        wv = s.truth.wind_velocity_ned_m_s
        return (time_usec(s.t_s), wv[0], wv[1], wv[2])
