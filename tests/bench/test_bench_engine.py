"""The in-process flight engine: one implementation of the vehicle, determinism, the wire's
rounding, and the single-tick shortcut that must not change a flight."""

from __future__ import annotations

import dataclasses
import struct

import numpy as np
import pytest

from hexdob_gcs.bench.engine import EngineOptions, fly_inprocess
from hexdob_gcs.bench.runs import RunSpec
from hexdob_gcs.bench.scenarios import Scenario, load_scenario
from sitl.core import SimCore
from sitl.plant_config import load_plant_config
from sitl.server import SitlServer


def _short(name: str, duration_s: float = 4.0) -> Scenario:
    return dataclasses.replace(load_scenario(name).with_duration(duration_s), takeoff_s=3.0, warmup_s=1.0)


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def test_the_server_flies_sitl_core() -> None:
    """The MAVLink server's vehicle is a SimCore: stepping a server and a bare core with the
    same commands gives the same plant, bit for bit."""
    srv = SitlServer(api="udpout:127.0.0.1:9", gcs=None, wind="dryden-light", seed=4, lockstep=True)
    assert isinstance(srv.core, SimCore)
    core = SimCore(load_plant_config(), "dryden-light", 4, params={"SIM_LOCKSTEP": 1.0})
    for sim in (srv, core):
        sim.stack.arm(sim.t_s, True, False, True)
        sim.stack.takeoff(sim.t_s, 3.0)
        sim.advance(2.0)
    assert srv.plant.truth == core.plant.truth
    assert srv.core.local_position_ned() == core.local_position_ned()
    assert srv.core.highres_imu() == core.highres_imu()


def test_single_tick_gives_the_same_flight() -> None:
    """The engine's shortcut (flight logic once per lockstep period) flies the same flight
    as ticking the logic every 4 ms, as the MAVLink server does."""
    spec = RunSpec(_short("dryden-light"), "dob", 3)
    a = fly_inprocess(spec, options=EngineOptions(single_tick=True))
    b = fly_inprocess(spec, options=EngineOptions(single_tick=False))
    assert np.array_equal(a.trace.position_ned_m, b.trace.position_ned_m)
    assert np.array_equal(a.trace.d_hat_m_s2, b.trace.d_hat_m_s2)
    assert a.metrics == b.metrics


def test_a_flight_is_determined_by_its_spec_and_seed() -> None:
    scn = _short("dryden-light")
    a = fly_inprocess(RunSpec(scn, "dob", 5))
    b = fly_inprocess(RunSpec(scn, "dob", 5))
    c = fly_inprocess(RunSpec(scn, "dob", 6))
    assert a.metrics == b.metrics
    assert np.array_equal(a.trace.position_ned_m, b.trace.position_ned_m)
    assert a.metrics.rms_xy_m != c.metrics.rms_xy_m  # another seed, another gust


def test_states_carry_what_the_wire_carries() -> None:
    """Positions are float32 values, vehicle time is on the millisecond grid, the take-off
    and the engage follow the bench's timeline (record time 0 after takeoff_s)."""
    scn = _short("steady-5")
    r = fly_inprocess(RunSpec(scn, "pid", 0))
    tr = r.trace
    for v in tr.position_ned_m[::50].ravel():
        assert _f32(float(v)) == float(v)
    assert tr.t_s[0] == pytest.approx(-scn.takeoff_s, abs=1e-9)
    steps = np.diff(tr.t_s)
    assert np.allclose(steps, 0.01, atol=1e-9)
    # one state per period from the warm-up to the end, both included
    assert r.metrics.samples == int(round((scn.duration_s - scn.warmup_s) / 0.01)) + 1
    assert r.loop_stats is not None and r.loop_stats["invalid_targets"] == 0
    # it took off towards the start height
    assert tr.position_ned_m[-1, 2] < 0.5 * scn.start_ned_m[2]


def test_oracle_and_the_plant_config_are_honoured() -> None:
    scn = _short("gust-1cos", 6.0)
    heavy = load_plant_config()
    heavy = dataclasses.replace(heavy, vehicle=dataclasses.replace(heavy.vehicle, mass_kg=5.0))
    base = fly_inprocess(RunSpec(scn, "pid", 1))
    other = fly_inprocess(RunSpec(scn, "pid", 1), plant_cfg=heavy, attitude_delay_s=0.15)
    oracle = fly_inprocess(RunSpec(scn, "oracle", 1))
    assert other.metrics.rms_xy_m != base.metrics.rms_xy_m
    assert other.metrics.thrust_max_norm > base.metrics.thrust_max_norm  # heavier: more thrust
    assert oracle.metrics.rms_xy_m < base.metrics.rms_xy_m  # the true disturbance fed forward
