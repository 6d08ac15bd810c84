"""The plant's fast paths against their general forms.

- :meth:`Plant._step_fused` (one loop: body, attitude loop, mixer) against the general
  path (:meth:`RigidBody.run` calling the plant's task hook): bit for bit; its segment
  compiled by numba against the interpreted one: bit for bit;
- :meth:`RigidBody._run_symmetric` (body z axis only) against :meth:`RigidBody._run_general`
  (full rotation matrix): to rounding;
- the block-drawn sensor and Dryden noise against one draw per period: the same numbers.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from hexdob_gcs.frames import quat_from_euler
from sitl.dynamics import RigidBody
from sitl.plant import Plant
from sitl.plant_config import AeroParams, AttitudeParams, PlantConfig, SensorParams, VehicleParams
from sitl.sensors import Sensors
from sitl.wind import DrydenWind, load_wind

Mk = Callable[..., Plant]


def _state(p: Plant) -> tuple[object, ...]:
    b = p.body
    return (p.truth, p.imu(), p.position_estimate(), p.attitude_estimate(), p.saturated, p._u_cmd,
            tuple(p._motor_cmd), tuple(p._motor_f0), b.aero_ned_n, b._q_renorm_e2,
            tuple(p.attitude._integ), tuple(p.attitude._sp_rate), p.attitude._prev_err)


def _fly(p: Plant, rng: np.random.Generator, periods: int) -> list[tuple[object, ...]]:
    """A rough flight: arm on the ground, random targets (some saturating), odd chunks,
    a disarm/re-arm, a descent to touch down; the state after every chunk."""
    out = []
    hover = p.hover_thrust_norm
    for k in range(periods):
        if k == 5:
            p.set_armed(True)
        if k == periods // 2:
            p.set_armed(False)
        if k == periods // 2 + 3:
            p.set_armed(True)
        if k < 10:
            q, th = (1.0, 0.0, 0.0, 0.0), 0.0
        elif k > periods - 40:
            q, th = (1.0, 0.0, 0.0, 0.0), 0.5 * hover  # descend and touch down
        else:
            roll, pitch, yaw = rng.uniform(-0.6, 0.6, 3)
            if rng.random() < 0.1:
                yaw = 3.0 * rng.choice([-1.0, 1.0])  # a yaw step: the mixer saturates
            q = tuple(float(c) for c in quat_from_euler(float(roll), float(pitch), float(yaw)))
            th = float(rng.uniform(0.6, 1.6) * hover)
        p.set_attitude_target(q, th)
        p.step(int(rng.choice([1, 2, 3, 7, 10, 10, 10, 25])))
        out.append(_state(p))
    return out


CONFIGS = {
    "default": PlantConfig(),
    "odd-rates": PlantConfig(sim=dataclasses.replace(PlantConfig().sim, wind_rate_hz=333.0, sensor_rate_hz=200.0),
                             attitude=AttitudeParams(rate_hz=400.0)),
    "instant-motors-latency": PlantConfig(vehicle=VehicleParams(motor_tau_s=0.0, inertia_kg_m2=(0.02, 0.03, 0.04)),
                                          sensors=SensorParams(position_latency_s=0.0, attitude_noise_rad=0.01)),
    "no-air": PlantConfig(aero=AeroParams(air_density_kg_m3=0.0)),
}


@pytest.mark.parametrize("wind", ["calm", "dryden-moderate", "thesis-sines", "tether-pull"])
@pytest.mark.parametrize("cfg_name", list(CONFIGS))
def test_fused_step_is_the_general_path_bit_for_bit(cfg_name: str, wind: str) -> None:
    cfg = CONFIGS[cfg_name]
    runs = []
    for fused in (True, False):
        p = Plant(cfg, load_wind(wind), np.random.default_rng(11))
        assert p.fused  # every config above is a symmetric airframe with thesis-pid
        p.fused = fused
        runs.append(_fly(p, np.random.default_rng(5), 400))
    assert runs[0] == runs[1]


@pytest.mark.parametrize("wind", ["calm", "dryden-moderate", "thesis-sines", "tether-pull"])
@pytest.mark.parametrize("cfg_name", list(CONFIGS))
def test_compiled_segment_is_the_interpreted_one_bit_for_bit(cfg_name: str, wind: str) -> None:
    """The numba-compiled physics segment (the engine's) flies the interpreted one's
    numbers (the SITL server's), bit for bit."""
    pytest.importorskip("numba")
    cfg = CONFIGS[cfg_name]
    runs = []
    for compiled in (True, False):
        p = Plant(cfg, load_wind(wind), np.random.default_rng(11))
        assert p.use_compiled_kernel(compiled) is compiled
        runs.append(_fly(p, np.random.default_rng(5), 400))
    assert runs[0] == runs[1]


def test_fused_step_is_off_where_it_does_not_apply() -> None:
    px4 = PlantConfig(attitude=AttitudeParams(mode="px4"))
    assert not Plant(px4, load_wind("calm"), np.random.default_rng(0)).fused
    skew = PlantConfig(aero=AeroParams(body_cda_frd_m2=(0.1, 0.13, 0.2)))
    p = Plant(skew, load_wind("calm"), np.random.default_rng(0))
    assert not p.fused and not p.body.symmetric


def _random_body(rng: np.random.Generator, rate_rad_s: float = 3.0) -> tuple[RigidBody, RigidBody]:
    cfg = PlantConfig(vehicle=VehicleParams(inertia_kg_m2=tuple(float(v) for v in rng.uniform(0.01, 0.05, 3))),  # type: ignore[arg-type]
                      aero=AeroParams(body_cda_frd_m2=(0.1, 0.1, float(rng.uniform(0.05, 0.3))),
                                      rotor_drag_s_m=float(rng.uniform(0.0, 0.02))))
    a, b = RigidBody(cfg), RigidBody(cfg)
    assert a.symmetric
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    v = rng.uniform(-8.0, 8.0, 3)
    w = rng.uniform(-rate_rad_s, rate_rad_s, 3)
    for body in (a, b):
        body.reset((0.0, 0.0, -50.0))
        body.qw, body.qx, body.qy, body.qz = (float(c) for c in q)
        body.vx, body.vy, body.vz = (float(c) for c in v)
        body.wx, body.wy, body.wz = (float(c) for c in w)
    return a, b


@pytest.mark.parametrize("seed", range(8))
def test_symmetric_loop_matches_the_general_loop_to_rounding(seed: int) -> None:
    # odd seeds spin fast (the full-matrix branch), even ones slowly (the z-axis branch)
    rng = np.random.default_rng(seed)
    slow = seed % 2 == 0
    a, b = _random_body(rng, 0.05 if slow else 3.0)
    for _ in range(20):
        tau = 0.002 if slow else 2.0
        u = (float(rng.uniform(10.0, 90.0)), *(float(v) for v in rng.uniform(-tau, tau, 3)))
        wv = tuple(float(v) for v in rng.uniform(-10.0, 10.0, 3))
        wa = tuple(float(v) for v in rng.uniform(-3.0, 3.0, 3))
        n = int(rng.integers(1, 30))
        a._run_symmetric(n, u, wv, wa, None, 0, -1)  # type: ignore[arg-type]
        b._run_general(n, u, wv, wa, None, 0, -1)  # type: ignore[arg-type]
        for name in ("px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
                     "thrust_n", "ax", "ay", "az"):
            va, vb = getattr(a, name), getattr(b, name)
            assert va == pytest.approx(vb, rel=1e-12, abs=1e-12), name
        assert a.aero_ned_n == pytest.approx(b.aero_ned_n, rel=1e-12, abs=1e-12)
        assert a.on_ground == b.on_ground
        if slow:
            assert a._q_renorm_e2 <= 4e-16 / 0.75  # the z-axis branch ran


def test_symmetric_loop_takes_the_full_rotation_matrix_when_q_is_off_unit() -> None:
    # a fast spin: the renormalised |q| is off 1 by more than rounding, and the general
    # formula (R not quite orthogonal) is the one to reproduce
    rng = np.random.default_rng(3)
    a, b = _random_body(rng)
    for body in (a, b):
        body.wx, body.wy, body.wz = 9.0, -7.0, 11.0
    u, wv, wa = (40.0, 0.0, 0.0, 0.0), (6.0, -4.0, 1.0), (0.0, 0.0, 0.0)
    a._run_symmetric(200, u, wv, wa, None, 0, -1)
    b._run_general(200, u, wv, wa, None, 0, -1)
    assert a._q_renorm_e2 > 4e-16 / 0.75
    for name in ("px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-13, abs=1e-13), name


def test_sensor_noise_drawn_in_blocks_is_one_draw_per_period() -> None:
    sp = SensorParams(bias_walk_per_sqrt_s=0.01)
    s = Sensors(sp, np.random.default_rng(4), 0.004)
    ref = np.random.default_rng(4)
    ab = list(ref.normal(0.0, 1.0, 3) * sp.accel_bias_m_s2)
    gb = list(ref.normal(0.0, 1.0, 3) * sp.gyro_bias_rad_s)
    assert s.accel_bias == ab and s.gyro_bias == gb
    assert s._n == ref.standard_normal(18).tolist()
    walk = sp.bias_walk_per_sqrt_s * math.sqrt(0.004)
    for k in range(300):  # several blocks
        s.tick(k * 0.004, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        w = ref.normal(0.0, walk, 6)
        for i in range(3):
            ab[i] += float(w[i])
            gb[i] += float(w[3 + i])
        assert s.accel_bias == ab and s.gyro_bias == gb
        assert s._n == ref.standard_normal(18).tolist()


def test_dryden_noise_drawn_in_blocks_is_five_draws_per_update() -> None:
    d = DrydenWind((-8.0, 0.0, 0.0), (2.91, 2.91, 1.54), (67.3, 67.3, 10.0))
    d.seed(np.random.default_rng(9))
    ref = DrydenWind((-8.0, 0.0, 0.0), (2.91, 2.91, 1.54), (67.3, 67.3, 10.0))
    rng = np.random.default_rng(9)
    ref.seed(rng)
    (au, lu, cu), (av, lv, cv), (aw, lw, cw) = ref._discrete(0.01)
    xu, xv, xw = ref._x
    d.gust_uvw(0.0)
    for k in range(1, 400):
        n0, n1, n2, n3, n4 = rng.standard_normal(5).tolist()
        xu = [au[0][0] * xu[0] + lu[0][0] * n0]
        xv = [av[0][0] * xv[0] + av[0][1] * xv[1] + lv[0][0] * n1,
              av[1][0] * xv[0] + av[1][1] * xv[1] + lv[1][0] * n1 + lv[1][1] * n2]
        xw = [aw[0][0] * xw[0] + aw[0][1] * xw[1] + lw[0][0] * n3,
              aw[1][0] * xw[0] + aw[1][1] * xw[1] + lw[1][0] * n3 + lw[1][1] * n4]
        want = (cu[0] * xu[0], cv[0] * xv[0] + cv[1] * xv[1], cw[0] * xw[0] + cw[1] * xw[1])
        assert d.gust_uvw(k * 0.01) == want


def test_the_core_steps_with_the_compiled_segment_only_when_asked() -> None:
    pytest.importorskip("numba")
    from sitl.core import SimCore
    from sitl.fused import segment

    assert SimCore(PlantConfig()).plant._kernel is segment  # the SITL server's default
    core = SimCore(PlantConfig(), compiled_physics=True)
    assert core.plant._kernel is not segment
    core.reinit()
    assert core.plant._kernel is not segment
