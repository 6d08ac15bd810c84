"""The in-process flight engine: one benchmark flight as a plain function call, no sockets.

:func:`fly_inprocess` flies a :class:`~hexdob_gcs.bench.runs.RunSpec` with the same parts
as a lockstep MAVLink flight of :func:`hexdob_gcs.bench.runs.fly`:

- the simulated vehicle is :class:`sitl.core.SimCore`, the object the SITL server itself
  owns (plant, wind, sensors, flight stack with its attitude loop and offboard delay,
  parameters), built from the same plant config and seed;
- the controller is :func:`~hexdob_gcs.bench.runs.make_bench_controller` (the bench's own
  setpoint schedule, oracle feed, shadow observer and recorder around
  ``make_controller``);
- the flight procedure is the bench's: a level idle target primes the lockstep plant,
  idle targets stream while the vehicle is armed and switched to OFFBOARD, the controller
  engages :data:`~hexdob_gcs.bench.runs.ENGAGE_AT_S` of vehicle time after the first
  state, resets, takes off at ``CLIMB_M_S`` and flies the scenario for ``takeoff_s +
  duration_s``; every target is checked as the control loop checks it
  (:func:`hexdob_gcs.flight.loop.target_problem`, a level hold instead of a bad target).

What the wire does to the numbers is reproduced, not skipped: each period the target
is applied, the core advances one lockstep period (0.01 s, in autopilot ticks), then the
state is assembled from the fields the SITL would send (:meth:`SimCore.local_position_ned`,
``attitude_quaternion``, ``highres_imu``, ``wind_truth``) rounded as MAVLink rounds them
(float32 for every float, ``time_boot_ms`` to the millisecond, ``time_usec`` to the
microsecond), the way :class:`hexdob_gcs.link.hub.TelemetryHub` assembles a
:class:`~hexdob_gcs.types.VehicleState` (normalised quaternion, inertial acceleration
from the IMU's specific force, the newest of the three time stamps); the target goes
back through ``check_target`` and float32 too. The truth the oracle sees is the previous
state's (the SITL sends WIND_TRUE after the state of a step, so the loop answers before
it is read), as over MAVLink.

Where it cannot agree bit for bit with a MAVLink flight: over MAVLink the loop's first
state is often a free-running one from before the lockstep start, which moves the
engage moment by a period from run to run; the engine engages at one of the two
(:data:`ENGAGE_FIRST_STATE_LAG_S`; ``EngineOptions.engage_lag_s`` picks the other). The agreement test
(``tests/bench/test_bench_engine_agreement.py``) holds the RMS errors of both paths within 2 %.

No asyncio, no threads, no clock: the result depends only on the spec and its seed.
"""

from __future__ import annotations

import contextlib
import math
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from hexdob_gcs.bench.metrics import Trace
from hexdob_gcs.bench.runs import (
    ENGAGE_AT_S,
    LOCKSTEP_PERIOD_S,
    BenchController,
    RunResult,
    RunSpec,
    make_bench_controller,
    recorded_flight,
)
from hexdob_gcs.control.period import Fallback, Outcome, control_period, period_dt
from hexdob_gcs.flight.loop import level_target, state_is_finite, target_problem
from hexdob_gcs.frames import inertial_accel_from_imu_floats, yaw_from_unit_quat
from hexdob_gcs.types import AttitudeTarget, Setpoint, VehicleState, WindTruth
from sitl.core import SimCore, time_boot_ms, time_usec
from sitl.plant_config import load_plant_config

__all__ = [
    "ENGAGE_FIRST_STATE_LAG_S",
    "EngineOptions",
    "LockstepWire",
    "fly_inprocess",
]

ENGAGE_FIRST_STATE_LAG_S = 0.01
"""How much earlier than the first lockstep state the engine's "first state" is (s).

The bench engages ``ENGAGE_AT_S`` after the first state its loop saw. Over MAVLink that
is the first lockstep state or a free-running one from just before the lockstep start
(the SITL streams at 50 Hz until then), so the first engaged state is, from run to run,
the 301st or the 302nd lockstep state (measured against the agreement test's flights);
the engine takes the earlier. With the same engage moment the two paths fly the same
flight (positions equal to the float32 bit, see the agreement test)."""

IDLE_THRUST_NORM = 0.0
"""Thrust of the level target streamed while not engaged (the control loop's default)."""
LOOP_TILT_MAX_DEG = 45.0
"""Tilt limit the control loop checks targets against (its default)."""
ATTITUDE_TARGET_IGNORE_BODY_RATES = 0b111
ARM_AT_PERIOD = 1
"""Arming is sent after this many lockstep periods (any period before the engage gives
the same flight: the vehicle rests on the ground at idle thrust until then)."""
OFFBOARD_AT_PERIOD = 2

_F5 = struct.Struct("<5f")  # a target: q, thrust
_F19 = struct.Struct("<19f")  # a state burst: position, velocity, attitude, rates, IMU force, wind


@dataclass(frozen=True)
class EngineOptions:
    """How :func:`fly_inprocess` records a flight.

    ``shadow``: run the bench's shadow observer (d̂ settling from a restart, the
    ``settle_s`` metric); off saves one observer update per period. ``keep_trace``: return
    the full per-period trace in the result (off: an empty trace, metrics only).
    ``single_tick``: run the SITL's flight logic once per lockstep period instead of every
    4 ms (:meth:`sitl.core.SimCore.advance`; the same flight, faster).
    ``engage_lag_s``: :data:`ENGAGE_FIRST_STATE_LAG_S`, settable to reproduce one given
    MAVLink flight's engage moment (a multiple of the 0.01 s period).
    ``compiled_physics``: step the plant with the numba-compiled physics segment
    (:func:`sitl.fused.compiled`, the same function and numbers as the SITL server's
    interpreted one; ignored without numba).
    """

    shadow: bool = True
    keep_trace: bool = True
    single_tick: bool = True
    engage_lag_s: float = ENGAGE_FIRST_STATE_LAG_S
    compiled_physics: bool = True


def _level_target(yaw_rad: float) -> AttitudeTarget:
    return level_target(IDLE_THRUST_NORM, yaw_rad)


class LockstepWire:
    """The lockstep link seen from the loop: targets in, states and truth out.

    ``truth`` is the SITL's true disturbance the loop has read so far (the previous
    burst's: the engine sets it after the loop answered a state)."""

    def __init__(self, core: Any) -> None:
        self.core = core
        self.truth: WindTruth | None = None  # what the loop has read so far

    def send(self, target: AttitudeTarget) -> None:
        """check_target, float32 on the wire, the SITL applies it at its current time."""
        w, x, y, z = target.q_wxyz
        n = math.sqrt(w * w + x * x + y * y + z * z)
        thrust = min(1.0, max(0.0, float(target.thrust_norm)))
        w32, x32, y32, z32, th32 = _F5.unpack(_F5.pack(w / n, x / n, y / n, z / n, thrust))
        core = self.core
        core.stack.on_attitude_target(core.t_s, (w32, x32, y32, z32), th32,
                                      ATTITUDE_TARGET_IGNORE_BODY_RATES)

    def state(self) -> tuple[VehicleState, WindTruth]:
        """The state the hub assembles from the lockstep burst, and that burst's truth.

        The fields are those :meth:`SimCore.local_position_ned`, ``attitude_quaternion``,
        ``highres_imu`` (its time and specific force: the hub reads no other field) and
        ``wind_truth`` return, read from the instant's one :meth:`SimCore.samples`.
        """
        s = self.core.samples()
        pos, att = s.pos, s.att
        p, v, q, r = pos.position_ned_m, pos.velocity_ned_m_s, att.q_wxyz, att.rates_frd_rad_s
        f = s.imu.specific_force_frd_m_s2
        wa = s.truth.wind_accel_ned_m_s2
        # every float through float32 at once (the same rounding as field by field)
        (px, py, pz, vx, vy, vz, qw, qx, qy, qz, wr, wp, wy, fx, fy, fz, dx, dy, dz
         ) = _F19.unpack(_F19.pack(p[0], p[1], p[2], v[0], v[1], v[2], q[0], q[1], q[2], q[3],
                                   r[0], r[1], r[2], f[0], f[1], f[2], wa[0], wa[1], wa[2]))
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
        ax, ay, az = inertial_accel_from_imu_floats((qw, qx, qy, qz), (fx, fy, fz))  # as the hub does
        # time_boot_ms of the position and attitude, time_usec of the IMU and the truth
        t_ms = time_boot_ms(s.t_s)
        t_us = time_usec(s.t_s)
        t_s = max(t_ms / 1000.0, t_us / 1e6)
        st = VehicleState(t_s, (px, py, pz), (vx, vy, vz), (qw, qx, qy, qz), (wr, wp, wy),
                          (ax, ay, az))
        return st, WindTruth(t_us / 1e6, (dx, dy, dz))


def fly_inprocess(spec: RunSpec, *, vehicle_cfg: Any = None, ctrl_cfg: Any = None,
                  plant_cfg: Any = None, attitude_delay_s: float | None = None,
                  wind_data: Mapping[str, Any] | None = None,
                  options: EngineOptions | None = None) -> RunResult:
    """Fly one run in-process and return its trace and metrics (see the module docstring).

    Parameters
    ----------
    spec
        Scenario, controller name, seed (and the Fig. 7.2 ``dob_on_at_s``).
    vehicle_cfg, ctrl_cfg
        The controller's configs (default: ``configs/vehicle.toml``, ``configs/controller.toml``).
    plant_cfg
        The SITL's plant config (default ``configs/sitl.toml``): what ``--config`` gives the SITL.
    attitude_delay_s
        The SITL's ``--attitude-delay-s`` (s); default the plant config's.
    wind_data
        The scenario's wind file already parsed (a mapping, e.g. read on a sweep's client);
        default: the SITL reads ``spec.scenario.wind_arg()`` itself.
    options
        Recording options (:class:`EngineOptions`).

    Raises ``ValueError`` / ``ConfigError`` for a bad spec (as building the controller
    does). A vehicle that crashes is flown on to the end, as over MAVLink; the result's
    ``loop_stats["disarmed_in_flight"]`` says so.
    """
    with one_blas_thread():
        return _fly(spec, vehicle_cfg, ctrl_cfg, plant_cfg, attitude_delay_s, wind_data,
                    options or EngineOptions())


def one_blas_thread() -> contextlib.AbstractContextManager[Any]:
    """BLAS/LAPACK on one thread while a flight is built and flown (``threadpoolctl``;
    a no-op without it).

    Building a controller solves a few 2×2 and 4×4 systems (the DOB filters' Tustin
    discretisation); with OpenBLAS's thread pool awake, those calls took milliseconds
    each on a loaded 2-core machine and its spinning threads went on burning CPU time
    for a while after, a fifth of a whole flight's. The numbers are the same.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _fly(spec: RunSpec, vehicle_cfg: Any, ctrl_cfg: Any, plant_cfg: Any,
         attitude_delay_s: float | None, wind_data: Mapping[str, Any] | None,
         opts: EngineOptions) -> RunResult:
    t_wall0 = time.perf_counter()
    scn = spec.scenario
    core = SimCore.with_attitude_delay(
        plant_cfg if plant_cfg is not None else load_plant_config(), attitude_delay_s,
        wind=wind_data if wind_data is not None else scn.wind_arg(), seed=spec.seed, face="px4",
        params={"SIM_LOCKSTEP": 1.0, "SIM_LS_ECHO": 1.0, "SIM_LOCKSTEP_T": LOCKSTEP_PERIOD_S},
        compiled_physics=opts.compiled_physics)
    wire = LockstepWire(core)
    ctl = make_bench_controller(spec.controller, spec, lambda: wire.truth, dt_s=LOCKSTEP_PERIOD_S,
                                vehicle_cfg=vehicle_cfg, ctrl_cfg=ctrl_cfg)
    if not opts.shadow:
        ctl._shadow = None
    counters = _fly_periods(core, wire, ctl, scn, opts)
    wall = time.perf_counter() - t_wall0
    trace, metrics, has_dob, sim = recorded_flight(ctl, spec)
    if not opts.keep_trace:
        trace = Trace.from_rows({k: [] for k in ctl.rows})
    return RunResult(spec, trace, metrics, has_dob, sim, wall, 0, counters)


_COUNTED: dict[Outcome, str] = {Outcome.BAD_STATE: "bad_states", Outcome.CONTROLLER_ERROR: "controller_errors",
                                Outcome.INVALID_TARGET: "invalid_targets"}
"""The loop's counter of each period outcome that sends a fallback (IDLE counts nothing)."""


def _check_target(target: AttitudeTarget) -> str | None:
    """The control loop's check with its default limits."""
    return target_problem(target, tilt_max_deg=LOOP_TILT_MAX_DEG)


def _fly_periods(core: Any, wire: LockstepWire, ctl: BenchController, scn: Any, opts: EngineOptions) -> dict[str, int]:
    """Fly the lockstep periods until the controller's recorded flight is done; the counters.

    Each period: the target goes out, the core advances, the state comes back; then the
    control loop's period (:func:`hexdob_gcs.control.period.control_period`, as
    :meth:`hexdob_gcs.flight.loop.ControlLoop._period` flies it), the bench's engage rule
    and its commands between steps.
    """
    inner = ctl.inner
    oracle = bool(getattr(inner, "is_oracle", False))
    period = LOCKSTEP_PERIOD_S
    loop_sp = Setpoint(position_ned_m=scn.start_ned_m)
    stack = core.stack
    max_periods = int((ENGAGE_AT_S + scn.takeoff_s + scn.duration_s + 2.0) / period) + 10
    counters = {"periods": 0, "sent": 0, "invalid_targets": 0, "controller_errors": 0,
                "bad_states": 0, "disarmed_in_flight": 0}
    # prime: the loop's first target (no state yet): level, idle, the setpoint's heading
    target = _level_target(loop_sp.yaw_rad)
    first_t: float | None = None
    last_t = -math.inf
    last_state: VehicleState | None = None
    engaged = pending = armed_ok = False
    send, advance, read_state = wire.send, core.advance, wire.state
    single_tick, engage_lag_s = opts.single_tick, opts.engage_lag_s
    update, hold_level, done = ctl.update, ctl.hold_level, ctl.done.is_set
    for k in range(1, max_periods + 1):
        send(target)
        advance(period, single_tick=single_tick)
        if stack.events:
            stack.pop_events()
        state, burst_truth = read_state()
        # -- one period of the control loop (hexdob_gcs.flight.loop.ControlLoop._period)
        dt = period_dt(state.t_s, last_t, period)
        last_t = state.t_s
        if pending:
            ctl.reset()
            engaged, pending = True, False
        ok = state_is_finite(state)
        if ok:
            last_state = state
            if oracle:
                tr = wire.truth
                inner.set_disturbance_feedforward(
                    (tr.accel_ned_m_s2[0], tr.accel_ned_m_s2[1]) if tr is not None else None)
        p = control_period(update, state, loop_sp, dt, state_ok=ok, engaged=engaged, last_state=last_state,
                           check=_check_target)
        cand, src = p.target, p.fallback_from
        if p.outcome is Outcome.SEND and cand is not None:
            target = cand
        else:
            if p.outcome is not Outcome.IDLE:
                counters[_COUNTED[p.outcome]] += 1
            # the vehicle is never airborne before the engage: the idle target, not a hold
            target = hold_level(src) if p.fallback is Fallback.HOLD else _level_target(
                yaw_from_unit_quat(src.q_wxyz) if src is not None else loop_sp.yaw_rad)
        # -- the bench's engage listener (hexdob_gcs.bench.flight.engage_at)
        if first_t is None:
            first_t = state.t_s - engage_lag_s
        if armed_ok and not engaged and not pending and state.t_s - first_t >= ENGAGE_AT_S - 1e-9:
            pending = True
        # -- commands between steps: arm, then OFFBOARD (as hexdob_gcs.bench.flight.engage_at)
        if k == ARM_AT_PERIOD:
            stack.arm(core.t_s, True, False, core.plant.on_ground)
        elif k == OFFBOARD_AT_PERIOD:
            stack.set_mode_px4(core.t_s, 6, 0)
            armed_ok = stack.armed
        # the link reads the burst's WIND_TRUE after the loop answered its state
        wire.truth = burst_truth
        if done():
            break
        if engaged and not stack.armed and not counters["disarmed_in_flight"]:
            # it crashed (auto-disarmed on the ground): flown on, as over MAVLink
            counters["disarmed_in_flight"] = 1
    else:
        raise RuntimeError(f"flight did not finish within {max_periods} periods")
    counters["sent"] = counters["periods"] = k  # a target sent and a state answered each period
    return counters


# ---------------------------------------------------------------------------- benchmark
SPEED_CASES: dict[str, EngineOptions] = {
    "ticked, shadow (as first built)": EngineOptions(shadow=True, single_tick=False, keep_trace=True),
    "single tick, shadow (bench default)": EngineOptions(shadow=True, single_tick=True, keep_trace=True),
    "single tick, no shadow (sweep default)": EngineOptions(shadow=False, single_tick=True, keep_trace=False),
}


def speed(scenario: str = "dryden-light", controller: str = "dob", duration_s: float = 30.0,
          repeat: int = 3) -> dict[str, float]:
    """Simulated seconds per CPU second of one flight for each :data:`SPEED_CASES` entry
    (best of ``repeat``; CPU time of this process, so a loaded machine counts less)."""
    scn = load_scenario_for_speed(scenario, duration_s)
    sim_s = ENGAGE_AT_S + scn.takeoff_s + scn.duration_s
    fly_inprocess(RunSpec(scn, controller, 0))  # warm: imports, cached stability bounds
    out: dict[str, float] = {}
    for name, opts in SPEED_CASES.items():
        best = math.inf
        for r in range(max(1, repeat)):
            c0 = time.process_time()
            fly_inprocess(RunSpec(scn, controller, r), options=opts)
            best = min(best, time.process_time() - c0)
        out[name] = sim_s / best
    return out


def load_scenario_for_speed(name: str, duration_s: float) -> Any:
    from hexdob_gcs.bench.scenarios import load_scenario

    return load_scenario(name).with_duration(duration_s)


def _main(argv: list[str] | None = None) -> int:
    import argparse
    import json
    from pathlib import Path

    ap = argparse.ArgumentParser(prog="python -m hexdob_gcs.bench.engine",
                                 description="speed of the in-process flight engine")
    ap.add_argument("--scenario", default="dryden-light")
    ap.add_argument("--controller", default="dob")
    ap.add_argument("--duration", type=float, default=30.0, help="recorded seconds per flight")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    res = speed(args.scenario, args.controller, args.duration, args.repeat)
    print(f"in-process engine, {args.controller} in {args.scenario}, 1 kHz physics, 100 Hz control "
          f"(simulated s per CPU s, best of {args.repeat}):")
    for k, v in res.items():
        print(f"  {k:42s} {v:6.1f} x real time")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
