"""Fly one benchmark run: a (scenario, controller, seed) against the SITL in lockstep.

Every run starts a fresh SITL process (``sitl.launcher.SitlProcess``, lockstep, the
scenario's wind file and the run's seed), connects with the pymavlink backend
(``hexdob_gcs.link.open_link``) and flies the project's own control loop
(``hexdob_gcs.runner.ControlLoop``, on the vehicle's clock) with a controller made by
``hexdob_gcs.controllers.make_controller``. The controller is wrapped by
:class:`BenchController`, which

- sets the setpoint from vehicle time (take-off ramp, then the scenario's path),
- feeds the ``oracle`` the SITL's true disturbance (DEBUG_VECT ``WIND_TRUE``, the link's
  ``Snapshot.truth``) through ``set_disturbance_feedforward`` before each update,
- flies a DOB controller with its DOB on from the start, as a user would (only the
  Fig. 7.2 flight, ``dob_on_at_s > 0``, and ``dob-off`` hold it off, d̂ frozen at 0),
- runs a shadow copy of the observer restarted at record time 0 on the same inputs,
  whose output (recorded, never applied) gives d̂'s settling time from a step,
- records one :class:`~hexdob_gcs.bench.metrics.Trace` row per control period.

In lockstep the same seed gives the same wind for every controller: the wind is a
function of simulated time and the seed, and the take-off lasts a fixed simulated time.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from typing import Any

from hexdob_gcs import frames
from hexdob_gcs.bench.metrics import RunMetrics, Trace, compute_metrics
from hexdob_gcs.bench.scenarios import Scenario
from hexdob_gcs.types import AttitudeTarget, ControlDiagnostics, Setpoint, VehicleState

CONTROLLERS: tuple[str, ...] = ("dob", "dob-thesis", "pid", "pid-noi", "oracle")
"""The default comparison (BENCHMARKS.md)."""
EXTRA_CONTROLLERS: tuple[str, ...] = ("dob-off",)
"""``dob-off``: the ``dob`` controller with its DOB disabled all flight (plots)."""

ENGAGE_AT_S = 3.0
"""Vehicle time after the first lockstep step at which the controller takes over (s).

The SITL restarts its physics (boot pose, wind at t = 0, generator re-seeded) at the
first setpoint of a lockstep flight from the ground; arming and the OFFBOARD switch
then take a wall time that varies from run to run. Engaging at a fixed simulated time
after that restart makes every controller of a scenario meet the same wind."""
SITL_IDLE_S = 10.0
"""``--idle-s`` of the bench's SITL: a CPU stall of the shared machine must not let the
plant free-run in the middle of a lockstep flight."""
CLIMB_M_S = 2.0
"""Take-off reference climb rate (m/s): the vehicle then holds the start point."""
LOCKSTEP_PERIOD_S = 0.01


@dataclass
class RunSpec:
    """What to fly. ``dob_on_at_s``: record time the DOB is enabled (default 0)."""

    scenario: Scenario
    controller: str
    seed: int
    dob_on_at_s: float = 0.0


@dataclass
class RunResult:
    spec: RunSpec
    trace: Trace
    metrics: RunMetrics
    has_dob: bool
    sim_s: float
    wall_s: float
    resends_dropped: int = 0
    loop_stats: dict[str, Any] | None = None


class BenchController:
    """A project controller with the bench's setpoint, oracle feed, DOB switch and recorder.

    Everything it does not define is delegated to the wrapped controller, so the control
    loop (watchdog: ``hold_level``, ``set_dob_frozen``; ...) sees the real one.
    """

    def __init__(self, inner: Any, spec: RunSpec, truth_source: Any, *, oracle: bool,
                 dob_allowed: bool = True) -> None:
        self.inner = inner
        self.spec = spec
        self._truth_source = truth_source  # callable -> WindTruth | None
        self._oracle = oracle
        self._dob_allowed = dob_allowed and bool(getattr(inner, "has_dob", False))
        self._t_start_s: float | None = None
        self._z0_m = 0.0
        self.rows: dict[str, list[Any]] = {k: [] for k in (
            "t_s", "position_ned_m", "setpoint_ned_m", "d_hat_m_s2", "d_true_m_s2", "u_r_m_s2",
            "u_m_s2", "tilt_cmd_deg", "tilt_actual_deg", "roll_deg", "pitch_deg", "thrust_norm",
            "saturated", "dob_on", "d_hat0_m_s2")}
        self.done = asyncio.Event()
        self.last_t_s = math.nan
        self.truth_age_max_s = 0.0
        self._has_dob = bool(getattr(inner, "has_dob", False))
        # A DOB controller flies as a user flies it: observer and correction on from the
        # start. Only the Fig. 7.2 flight (dob_on_at_s > 0) and ``dob-off`` keep it off,
        # with d̂ held at 0, until dob_on_at_s.
        self._dob_live = not (self._has_dob and (spec.dob_on_at_s > 0.0 or not self._dob_allowed))
        if not self._dob_live:
            inner.set_dob_enabled(False)
            inner.set_dob_frozen(True)
        self._shadow = _shadow_observer(inner) if self._has_dob else None
        self._shadow_started = False
        self._truth_by_t: dict[float, tuple[float, float]] = {}
        self._u_prev = (0.0, 0.0)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    @property
    def t0_s(self) -> float | None:
        """Vehicle time (s) of record time 0, once the first update happened."""
        return None if self._t_start_s is None else self._t_start_s + self.spec.scenario.takeoff_s

    def setpoint_for(self, t_rec_s: float) -> Setpoint:
        scn = self.spec.scenario
        if t_rec_s >= 0.0:
            return scn.setpoint_at(t_rec_s)
        x, y, z = scn.start_ned_m
        t_climb = t_rec_s + scn.takeoff_s
        zr = max(z, self._z0_m - CLIMB_M_S * t_climb)
        vz = -CLIMB_M_S if zr > z else 0.0
        return Setpoint(position_ned_m=(x, y, zr), velocity_ned_m_s=(0.0, 0.0, vz),
                        yaw_rad=scn.setpoint_at(0.0).yaw_rad)

    def update(self, dt_s: float, state: VehicleState, setpoint: Setpoint
               ) -> tuple[AttitudeTarget, ControlDiagnostics]:
        if self._t_start_s is None:
            self._t_start_s = state.t_s
            self._z0_m = state.position_ned_m[2]
        t0 = self._t_start_s + self.spec.scenario.takeoff_s
        t_rec = state.t_s - t0
        sp = self.setpoint_for(t_rec)
        truth = self._truth_source()
        if truth is not None:
            d_true = (float(truth.accel_ned_m_s2[0]), float(truth.accel_ned_m_s2[1]))
            self._truth_by_t[round(truth.t_s, 4)] = d_true
            self.truth_age_max_s = max(self.truth_age_max_s, abs(state.t_s - truth.t_s)) if t_rec >= 0 else 0.0
        else:
            d_true = (math.nan, math.nan)
        if self._oracle:
            self.inner.set_disturbance_feedforward(d_true if truth is not None else None)
        if self._dob_allowed and not self._dob_live and t_rec >= self.spec.dob_on_at_s:
            self.inner.set_dob_frozen(False)
            self.inner.set_dob_enabled(True)
            self._dob_live = True
        target, diag = self.inner.update(dt_s, state, sp)
        d0 = self._shadow_step(t_rec, state)
        self._u_prev = diag.u_m_s2
        self._record(t_rec, state, sp, target, diag, d_true, d0)
        self.last_t_s = t_rec
        if t_rec >= self.spec.scenario.duration_s:
            self.done.set()
        return target, diag

    def aligned_rows(self) -> dict[str, list[Any]]:
        """The rows with ``d_true`` taken at each state's own time when the truth came later.

        The SITL sends WIND_TRUE after the state of the same step, so at update time the
        link's latest truth can be one period old (the oracle lives with that; the metrics
        compare d̂ with the truth of the same instant).
        """
        rows = dict(self.rows)
        t0 = self.t0_s or 0.0
        rows["d_true_m_s2"] = [self._truth_by_t.get(round(t + t0, 4), d)
                               for t, d in zip(self.rows["t_s"], self.rows["d_true_m_s2"], strict=True)]
        return rows

    def _shadow_step(self, t_rec: float, state: VehicleState) -> tuple[float, float]:
        """A copy of the controller's observer restarted from zero at record time 0.

        Same inputs as the real one (measured acceleration, the command sent in the
        previous period), but its output is only recorded: it measures how fast d̂
        settles from a step (0 -> the disturbance) without changing the flight.
        """
        if self._shadow is None or t_rec < 0.0:
            return (math.nan, math.nan)
        import numpy as np

        if not self._shadow_started:
            self._shadow.reset()
            self._shadow_started = True
        d = self._shadow.update(np.asarray(state.accel_ned_m_s2[:2], dtype=float),
                                np.asarray(self._u_prev, dtype=float))
        return (float(d[0]), float(d[1]))

    def _record(self, t_rec: float, state: VehicleState, sp: Setpoint, target: AttitudeTarget,
                diag: ControlDiagnostics, d_true: tuple[float, float],
                d0: tuple[float, float]) -> None:
        r = self.rows
        r["d_hat0_m_s2"].append(d0)
        roll, pitch, _ = frames.euler_from_quat(state.q_wxyz)
        r["t_s"].append(t_rec)
        r["position_ned_m"].append(state.position_ned_m)
        r["setpoint_ned_m"].append(sp.position_ned_m)
        r["d_hat_m_s2"].append(diag.d_hat_m_s2)
        r["d_true_m_s2"].append(d_true)
        r["u_r_m_s2"].append(diag.u_r_m_s2)
        r["u_m_s2"].append(diag.u_m_s2)
        r["tilt_cmd_deg"].append(diag.tilt_deg)
        r["tilt_actual_deg"].append(math.degrees(frames.tilt_rad(state.q_wxyz)))
        r["roll_deg"].append(math.degrees(roll))
        r["pitch_deg"].append(math.degrees(pitch))
        r["thrust_norm"].append(target.thrust_norm)
        r["saturated"].append(bool(diag.tilt_saturated or diag.thrust_saturated))
        r["dob_on"].append(bool(diag.dob_enabled))


def _shadow_observer(inner: Any) -> Any:
    """An observer built like the controller's own (Λn, Q at its τ, its rate)."""
    return inner.new_observer()


def make_bench_controller(name: str, spec: RunSpec, truth_source: Any, *, dt_s: float,
                          vehicle_cfg: Any = None, ctrl_cfg: Any = None) -> BenchController:
    """``make_controller(name)`` (``dob-off`` = ``dob`` with the DOB never enabled), wrapped."""
    from hexdob_gcs.config import load_controller_config, load_vehicle_config
    from hexdob_gcs.controllers import make_controller

    vcfg = vehicle_cfg if vehicle_cfg is not None else load_vehicle_config()
    ccfg = ctrl_cfg if ctrl_cfg is not None else load_controller_config()
    base = "dob" if name == "dob-off" else name
    inner = make_controller(base, vcfg, ccfg, dt_s)
    return BenchController(inner, spec, truth_source, oracle=(base == "oracle"),
                           dob_allowed=(name != "dob-off"))


async def engage_at(link: Any, loop: Any, task: asyncio.Task[Any], at_s: float | None,
                    timeout_s: float = 15.0) -> None:
    """Arm, switch to OFFBOARD while the loop streams idle targets, then engage the loop.

    With ``at_s`` (lockstep), the controller takes over at the first period whose vehicle
    time is ``at_s`` after the first one the loop saw (deterministic, see
    :data:`ENGAGE_AT_S`); otherwise at once.
    """
    first: list[float] = []
    ready = asyncio.Event()
    armed_ok = [False]
    engaged = asyncio.Event()

    def on_sample(s: Any) -> None:
        if not math.isfinite(s.t_s):
            return
        if not first:
            first.append(s.t_s)
        if at_s is not None and armed_ok[0] and not engaged.is_set() and s.t_s - first[0] >= at_s - 1e-9:
            loop.engage()
            engaged.set()
        if at_s is not None and not armed_ok[0] and first and s.t_s - first[0] >= at_s:
            ready.set()  # too late: the handshake did not finish in time

    remove = loop.add_sample_listener(on_sample)
    try:
        await _start_offboard(link, loop, task, timeout_s)
        if at_s is None:
            loop.engage()
            return
        if ready.is_set():
            raise RuntimeError(f"arming and OFFBOARD took longer than {at_s} s of simulated time")
        armed_ok[0] = True
        await asyncio.wait_for(engaged.wait(), timeout_s)
    finally:
        remove()


async def _start_offboard(link: Any, loop: Any, loop_task: asyncio.Task[Any], timeout_s: float) -> None:
    """Arm and switch to OFFBOARD while the loop streams setpoints (PX4 wants them first)."""
    from hexdob_gcs.types import FlightMode

    await link.arm()
    deadline = time.monotonic() + timeout_s
    last: Exception | None = None
    while time.monotonic() < deadline:
        if loop_task.done():
            loop_task.result()
        try:
            await link.set_mode(FlightMode.OFFBOARD)
            return
        except Exception as exc:  # refused until setpoints stream: retry
            last = exc
            await asyncio.sleep(0.05)
    raise RuntimeError(f"OFFBOARD not accepted within {timeout_s} s: {last}")


async def fly(spec: RunSpec, *, backend: str = "pymavlink", timeout_s: float | None = None,
              vehicle_cfg: Any = None, ctrl_cfg: Any = None, sitl_args: list[str] | None = None) -> RunResult:
    """Fly one run against a fresh lockstep SITL and return its trace and metrics."""
    from hexdob_gcs.link import open_link
    from hexdob_gcs.runner import ControlLoop
    from sitl.launcher import SitlProcess

    scn = spec.scenario
    sim_total = scn.takeoff_s + scn.duration_s
    budget = timeout_s if timeout_s is not None else 60.0 + 2.0 * sim_total
    t_wall0 = time.monotonic()
    async with SitlProcess(wind=scn.wind_arg(), seed=spec.seed, lockstep=True,
                           extra_args=["--idle-s", str(SITL_IDLE_S), *(sitl_args or [])]) as sitl:
        url = sitl.client_url if backend == "pymavlink" else sitl.mavsdk_url
        async with open_link(url, backend) as link:
            await link.wait_vehicle(timeout_s=15.0)
            ctl = make_bench_controller(spec.controller, spec, lambda: link.snapshot.truth,
                                        dt_s=LOCKSTEP_PERIOD_S, vehicle_cfg=vehicle_cfg,
                                        ctrl_cfg=ctrl_cfg)
            # "lockstep": one target per answered state, free-running stream drained first
            loop = ControlLoop(link, ctl, rate_hz=1.0 / LOCKSTEP_PERIOD_S, clock="lockstep")
            loop.setpoint = Setpoint(position_ned_m=scn.start_ned_m)
            task = asyncio.create_task(loop.run())
            try:
                await engage_at(link, loop, task, ENGAGE_AT_S)
                done = asyncio.create_task(ctl.done.wait())
                finished, _ = await asyncio.wait({done, task}, timeout=budget,
                                                 return_when=asyncio.FIRST_COMPLETED)
                if task in finished:
                    task.result()
                    raise RuntimeError("control loop ended before the flight was complete")
                if done not in finished:
                    done.cancel()
                    st = loop.stats()
                    raise TimeoutError(
                        f"run did not finish in {budget:.0f} s wall (reached record t = {ctl.last_t_s:.1f} s; "
                        f"loop: {st.get('periods')} periods, {st.get('sent')} sent, watchdog {st.get('watchdog')}, "
                        f"last problem {st.get('last_problem')!r})"
                    )
            finally:
                stats = loop.stats()
                loop.stop()
                try:
                    await asyncio.wait_for(task, 5.0)
                except (TimeoutError, asyncio.CancelledError, Exception):
                    task.cancel()
    wall = time.monotonic() - t_wall0
    trace = Trace.from_rows(ctl.aligned_rows())
    has_dob = bool(getattr(ctl.inner, "has_dob", False)) and spec.controller != "dob-off"
    metrics = compute_metrics(trace, scn.warmup_s, has_dob=has_dob)
    sim = float(trace.t_s[-1] - trace.t_s[0]) if len(trace) else 0.0
    return RunResult(spec, trace, metrics, has_dob, sim, wall, int(stats.get("lockstep_resends_suppressed", 0)),
                     {k: stats.get(k) for k in ("periods", "sent", "missed_deadlines", "watchdog_hold_events",
                                                 "controller_errors", "invalid_targets")})
