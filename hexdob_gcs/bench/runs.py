"""Fly one benchmark run: a (scenario, controller, seed) against the SITL in lockstep.

Every run starts a fresh SITL process (``sitl.launcher.SitlProcess``, lockstep, the
scenario's wind file and the run's seed) and flies it with the app's own flight
procedures (:func:`hexdob_gcs.api.connect`, :meth:`~hexdob_gcs.api.Vehicle.takeoff`,
:meth:`~hexdob_gcs.api.Vehicle.hold` or :meth:`~hexdob_gcs.api.Vehicle.follow`,
:meth:`~hexdob_gcs.api.Vehicle.land`) over MAVLink (pymavlink backend), the control loop
on the lockstep clock. The controller that ``connect`` builds for the vehicle
(``make_controller``) is wrapped by :class:`BenchController`, which

- feeds the ``oracle`` the SITL's true disturbance (DEBUG_VECT ``WIND_TRUE``, the link's
  ``Snapshot.truth``) through ``set_disturbance_feedforward`` before each update,
- flies a DOB controller with its DOB on from the start, as a user would (only the
  Fig. 7.2 flight, ``dob_on_at_s > 0``, and ``dob-off`` hold it off, d̂ frozen at 0),
- runs a shadow copy of the observer restarted at record time 0 on the same inputs,
  whose output (recorded, never applied) gives d̂'s settling time from a step; a period
  or model switch of the controller is mirrored into it,
- records one :class:`~hexdob_gcs.bench.metrics.Trace` row per control period until the
  recorded flight is over.

The flight (vehicle time τ since the controller engaged, see :class:`BenchPlan`)::

    τ = 0        the controller engages, ENGAGE_AT_S after the first lockstep state
    0 .. D       Vehicle.takeoff: straight up to the start height at CLIMB_M_S
                 (api.climb_reference, D ≈ 9 s for 10 m), from the engage point
    D .. T       hold the top of the climb (T = the scenario's takeoff_s)
    T            record time 0: hover on, or the figure-8 starts about the top
    T + duration the recorded flight ends; Vehicle.land, disarm

Fairness in lockstep: the wind is a function of simulated time and the seed, and the
SITL restarts its physics at the first setpoint, so engaging at a fixed simulated time
after it (``Vehicle.takeoff(start_at_t_s=...)``) makes every controller of a scenario
meet the same wind, however long arming took in wall time.

The same plan is flown without procedures by :meth:`BenchController` itself when it is
not told to follow the loop's setpoint (``follow_loop=False``): the in-process engine
(:mod:`hexdob_gcs.bench.engine`) and the link-fault runs use that, and agree with the
MAVLink flight (``tests/bench/test_bench_engine_agreement.py``).
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass, field
from typing import Any

from hexdob_gcs import frames
from hexdob_gcs.bench.flight import fly_bench, land_step
from hexdob_gcs.bench.metrics import RunMetrics, Trace, compute_metrics
from hexdob_gcs.bench.scenarios import Scenario
from hexdob_gcs.schema import ConfigError
from hexdob_gcs.types import AttitudeTarget, ControlDiagnostics, Setpoint, VehicleState

CONTROLLERS: tuple[str, ...] = ("dob", "dob-thesis", "pid", "pid-noi", "oracle")
"""The default comparison (BENCHMARKS.md)."""
EXTRA_CONTROLLERS: tuple[str, ...] = ("dob-off",)
"""``dob-off``: the ``dob`` controller with its DOB disabled all flight (plots)."""


def check_controllers(names: list[str] | tuple[str, ...], key: str = "--controller") -> list[str]:
    """The bench controllers ``names``, checked: an unknown one is a ConfigError naming
    ``key`` (an option, or a spec's ``sweep.controllers``, indexed) and the known ones."""
    for i, c in enumerate(names):
        if c not in CONTROLLERS + EXTRA_CONTROLLERS:
            where = key if key.startswith("--") else f"{key}[{i}]"
            raise ConfigError(where, f"unknown controller {c!r}; known: {', '.join(CONTROLLERS + EXTRA_CONTROLLERS)}")
    return list(names)

ENGAGE_AT_S = 3.0
"""Vehicle time after the first state the loop saw at which the controller takes over (s).

The SITL restarts its physics (boot pose, wind at t = 0, generator re-seeded) at the
first setpoint of a lockstep flight from the ground; arming and the OFFBOARD switch
then take a wall time that varies from run to run. Engaging at a fixed simulated time
after that restart makes every controller of a scenario meet the same wind."""
SITL_IDLE_S = 10.0
"""``--idle-s`` of the bench's SITL: a CPU stall of the shared machine must not let the
plant free-run in the middle of a lockstep flight."""
CLIMB_M_S = 2.0
"""Take-off climb speed limit (m/s) given to :meth:`~hexdob_gcs.api.Vehicle.takeoff`."""
LAND_DESCENT_M_S = 2.0
"""Descent speed limit of the landing after the recorded flight (m/s)."""
OFFBOARD_STREAM_S = 0.02
"""How long idle targets stream before the OFFBOARD switch (s of vehicle and wall time):
the bundled SITL needs one setpoint younger than 0.5 s; PX4 wants more (the procedure's
default, 0.5 s of wall time, is most of ENGAGE_AT_S in lockstep)."""
FIGURE8_LEAD_S = 1.0
"""A figure-8 needs the climb over this long (s) before record time 0: the path step is
armed (``start_at_t_s``) after the take-off step has ended."""
LOCKSTEP_PERIOD_S = 0.01


def climb_alt_m(scenario: Scenario) -> float:
    """How far the take-off climbs (m): the start height above the take-off point (NED origin)."""
    return -scenario.start_ned_m[2]


def climb_duration_s(scenario: Scenario) -> float:
    """Duration (s) of the take-off climb reference."""
    from hexdob_gcs.api import climb_reference

    return climb_reference((0.0, 0.0, 0.0), climb_alt_m(scenario), CLIMB_M_S).duration_s


def check_plan(scenario: Scenario) -> None:
    """Refuse a scenario the flight procedures cannot fly on the plan's schedule."""
    if scenario.path == "figure8":
        need = climb_duration_s(scenario) + FIGURE8_LEAD_S
        if scenario.takeoff_s < need - 1e-9:
            raise ConfigError("takeoff_s", f"{scenario.takeoff_s} s: a figure-8 scenario needs the "
                                           f"{climb_duration_s(scenario):.1f} s climb to "
                                           f"{climb_alt_m(scenario):g} m and {FIGURE8_LEAD_S:g} s more "
                                           f"(takeoff_s >= {need:.1f})")


def takeoff_settle_s(scenario: Scenario) -> float:
    """``settle_s`` of the take-off step: it ends at record time 0 (hover) or
    :data:`FIGURE8_LEAD_S` before it (figure-8), never before the climb's end."""
    lead = FIGURE8_LEAD_S if scenario.path == "figure8" else 0.0
    return max(0.0, scenario.takeoff_s - lead - climb_duration_s(scenario))


class Figure8Reference:
    """The scenario's figure-8 about ``center_ned_m`` (NED, m) at heading ``yaw_rad``,
    as a loop reference: ``setpoint(t)`` with t the record time (s)."""

    def __init__(self, scenario: Scenario, center_ned_m: tuple[float, float, float], yaw_rad: float) -> None:
        self.scenario = scenario
        self.center_ned_m = center_ned_m
        self.yaw_rad = yaw_rad

    def setpoint(self, t_s: float) -> Setpoint:
        return self.scenario.path_setpoint(t_s, self.center_ned_m, self.yaw_rad)


class BenchPlan:
    """The bench's flight as a function of τ = vehicle time since the engage (s), built
    from the state of the engage period exactly as the procedures build it (see the
    module docstring): the climb of :func:`hexdob_gcs.api.climb_reference`, the hold at
    its top, the scenario's path about the top from record time 0."""

    def __init__(self, scenario: Scenario, engage_state: VehicleState) -> None:
        from hexdob_gcs.api import climb_reference
        from hexdob_gcs.flight.mission import HoldReference

        self.scenario = scenario
        self.climb = climb_reference(engage_state.position_ned_m, climb_alt_m(scenario), CLIMB_M_S,
                                     frames.yaw_from_quat(engage_state.q_wxyz))
        self.top_ned_m = self.climb.setpoint(self.climb.duration_s).position_ned_m
        self.hold = HoldReference(self.top_ned_m, self.climb.yaw_rad)
        self.path = Figure8Reference(scenario, self.top_ned_m, self.climb.yaw_rad) \
            if scenario.path == "figure8" else None
        self.takeoff_end_s = self.climb.duration_s + takeoff_settle_s(scenario)

    def setpoint(self, tau_s: float) -> Setpoint:
        t_rec = tau_s - self.scenario.takeoff_s
        if self.path is not None and t_rec >= 0.0:
            return self.path.setpoint(t_rec)
        if tau_s < self.takeoff_end_s:
            return self.climb.setpoint(tau_s)
        return self.hold.setpoint(tau_s - self.takeoff_end_s)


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
    landed: bool | None = None
    """The landing after the recorded flight disarmed the vehicle (None: not flown)."""
    land_error: str = ""
    steps: list[dict[str, Any]] = field(default_factory=list)
    """The flight procedures' steps (:meth:`hexdob_gcs.api.StepStats.as_dict`)."""
    engage_after_first_s: float = math.nan
    """Vehicle time from the first state the loop saw to the controller's first update (s):
    ENGAGE_AT_S + one period in lockstep, the same for every run."""


class BenchController:
    """A project controller with the bench's oracle feed, DOB switch, shadow observer and
    recorder (and, unless ``follow_loop``, the bench's own flight plan).

    ``follow_loop=True``: the setpoint the control loop passes (the flight procedures'
    references) is flown and recorded. ``False``: the loop's setpoint is ignored and
    :class:`BenchPlan` is flown, built from the first state it is given (the engine and
    the link-fault runs, which have no procedures).

    Everything it does not define is delegated to the wrapped controller, so the control
    loop (watchdog: ``hold_level``, ``set_dob_frozen``; ...) sees the real one.
    """

    def __init__(self, inner: Any, spec: RunSpec, truth_source: Any, *, oracle: bool,
                 dob_allowed: bool = True, follow_loop: bool = False) -> None:
        self.inner = inner
        self.spec = spec
        self.follow_loop = follow_loop
        self._truth_source = truth_source  # callable -> WindTruth | None
        self._oracle = oracle
        self._dob_allowed = dob_allowed and bool(getattr(inner, "has_dob", False))
        self._t_start_s: float | None = None
        self.plan: BenchPlan | None = None
        self.rows: dict[str, list[Any]] = {k: [] for k in (
            "t_s", "position_ned_m", "setpoint_ned_m", "d_hat_m_s2", "d_true_m_s2", "u_r_m_s2",
            "u_m_s2", "tilt_cmd_deg", "tilt_actual_deg", "roll_deg", "pitch_deg", "thrust_norm",
            "saturated", "dob_on", "d_hat0_m_s2")}
        self._append = tuple(col.append for col in self.rows.values())  # in the rows' order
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
        self._shadow = inner.new_observer() if self._has_dob else None
        self._shadow_started = False
        self._truth_by_t: dict[float, tuple[float, float]] = {}
        self._u_prev = (0.0, 0.0)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    @property
    def t0_s(self) -> float | None:
        """Vehicle time (s) of record time 0, once the first update happened."""
        return None if self._t_start_s is None else self._t_start_s + self.spec.scenario.takeoff_s

    # -- switches of the controller: mirrored into the shadow observer ------------------
    def set_period(self, dt_s: float) -> None:
        self.inner.set_period(dt_s)
        self._sync_shadow()

    def set_q_tau(self, tau_s: float, override: bool = False) -> None:
        self.inner.set_q_tau(tau_s, override)
        self._sync_shadow()

    def set_model(self, *args: Any, **kwargs: Any) -> None:
        self.inner.set_model(*args, **kwargs)
        self._sync_shadow()

    def _sync_shadow(self) -> None:
        """The shadow observer built like the controller's own again (its Λn, delay, Q,
        period): a fresh one before record time 0, the running one switched bumplessly
        after (its d̂ carries on)."""
        if self._shadow is None:
            return
        fresh = self.inner.new_observer()
        if not self._shadow_started:
            self._shadow = fresh
            return
        self._shadow.set_model(fresh.nominal, fresh.q, fresh.model_delay_s)
        if abs(self._shadow.dt_s - fresh.dt_s) > 1e-12:
            self._shadow.set_period(fresh.dt_s)

    # -- the period ----------------------------------------------------------------------
    def update(self, dt_s: float, state: VehicleState, setpoint: Setpoint
               ) -> tuple[AttitudeTarget, ControlDiagnostics]:
        if self._t_start_s is None:
            self._t_start_s = state.t_s
            if not self.follow_loop:
                self.plan = BenchPlan(self.spec.scenario, state)
        t0 = self._t_start_s + self.spec.scenario.takeoff_s
        t_rec = state.t_s - t0
        if self.plan is not None:
            sp = self.plan.setpoint(state.t_s - self._t_start_s)
        else:
            sp = setpoint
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
        if not self.done.is_set():
            self._record(t_rec, state, sp, target, diag, d_true, d0)
            self.last_t_s = t_rec
            if t_rec >= self.spec.scenario.duration_s:
                self.done.set()  # the recorded flight is over (the landing is not recorded)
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
        if not self._shadow_started:
            self._shadow.reset()
            self._shadow_started = True
        a = state.accel_ned_m_s2
        u = self._u_prev
        d = self._shadow.update_floats((float(a[0]), float(a[1])), (float(u[0]), float(u[1])))
        return (d[0], d[1])

    def _record(self, t_rec: float, state: VehicleState, sp: Setpoint, target: AttitudeTarget,
                diag: ControlDiagnostics, d_true: tuple[float, float],
                d0: tuple[float, float]) -> None:
        # One normalisation for the three angles: frames.euler_from_quat's roll and pitch
        # and frames.tilt_rad, the same expressions on the same unit quaternion.
        q = frames.quat_normalize_floats(state.q_wxyz)
        roll, pitch, _ = frames.euler_from_unit_quat(q)
        (a_t, a_pos, a_sp, a_dhat, a_dtrue, a_ur, a_u, a_tc, a_ta, a_roll, a_pitch, a_th,
         a_sat, a_dob, a_d0) = self._append
        a_t(t_rec)
        a_pos(state.position_ned_m)
        a_sp(sp.position_ned_m)
        a_dhat(diag.d_hat_m_s2)
        a_dtrue(d_true)
        a_ur(diag.u_r_m_s2)
        a_u(diag.u_m_s2)
        a_tc(diag.tilt_deg)
        a_ta(math.degrees(frames.tilt_from_unit_quat(q)))
        a_roll(math.degrees(roll))
        a_pitch(math.degrees(pitch))
        a_th(target.thrust_norm)
        a_sat(bool(diag.tilt_saturated or diag.thrust_saturated))
        a_dob(bool(diag.dob_enabled))
        a_d0(d0)


def recorded_flight(ctl: BenchController, spec: RunSpec) -> tuple[Trace, RunMetrics, bool, float]:
    """What ``ctl`` recorded of a flight of ``spec``: its trace, the metrics after the
    scenario's warm-up, whether a DOB flew, and the recorded span of vehicle time (s)."""
    trace = Trace.from_rows(ctl.aligned_rows())
    has_dob = bool(getattr(ctl.inner, "has_dob", False)) and spec.controller != "dob-off"
    metrics = compute_metrics(trace, spec.scenario.warmup_s, has_dob=has_dob)
    sim = float(trace.t_s[-1] - trace.t_s[0]) if len(trace) else 0.0
    return trace, metrics, has_dob, sim


def base_controller(name: str) -> str:
    """The :func:`~hexdob_gcs.named_controllers.make_controller` name of a bench controller."""
    return "dob" if name == "dob-off" else name


def wrap_controller(name: str, inner: Any, spec: RunSpec, truth_source: Any, *,
                    follow_loop: bool = False) -> BenchController:
    """Wrap the controller built for bench controller ``name`` (``dob-off``: the DOB never on)."""
    return BenchController(inner, spec, truth_source, oracle=(base_controller(name) == "oracle"),
                           dob_allowed=(name != "dob-off"), follow_loop=follow_loop)


def make_bench_controller(name: str, spec: RunSpec, truth_source: Any, *, dt_s: float,
                          vehicle_cfg: Any = None, ctrl_cfg: Any = None,
                          follow_loop: bool = False) -> BenchController:
    """``make_controller(name)`` (``dob-off`` = ``dob`` with the DOB never enabled), wrapped.

    Without ``follow_loop`` the wrapper flies :class:`BenchPlan` itself (for callers that
    drive the loop without the flight procedures)."""
    from hexdob_gcs.config import load_controller_config, load_vehicle_config
    from hexdob_gcs.named_controllers import make_controller

    check_plan(spec.scenario)
    vcfg = vehicle_cfg if vehicle_cfg is not None else load_vehicle_config()
    ccfg = ctrl_cfg if ctrl_cfg is not None else load_controller_config()
    inner = make_controller(base_controller(name), vcfg, ccfg, dt_s)
    return wrap_controller(name, inner, spec, truth_source, follow_loop=follow_loop)


class _Procedures:
    """The bench's plan flown with the flight procedures on a connected vehicle whose loop
    flies the wrapped controller (``follow_loop=True``): :func:`fly_bench`'s steps."""

    def __init__(self, spec: RunSpec, truth_source: Any, *, budget_s: float,
                 engage_at_s: float = ENGAGE_AT_S, period_s: float = LOCKSTEP_PERIOD_S,
                 stream_s: float = OFFBOARD_STREAM_S) -> None:
        self.spec = spec
        self.truth_source = truth_source
        self.budget_s = budget_s
        self.engage_at_s = engage_at_s
        self.period_s = period_s
        self.stream_s = stream_s
        self.ctl: BenchController | None = None
        self.first_t_s = math.nan

    def wrap(self, inner: Any) -> BenchController:
        """``connect``'s controller wrapper: the bench's recorder around the vehicle's controller."""
        self.ctl = wrap_controller(self.spec.controller, inner, self.spec, self.truth_source, follow_loop=True)
        return self.ctl

    async def takeoff(self, vehicle: Any) -> None:
        """Engage ``engage_at_s`` after the first state the loop saw, then climb
        (:meth:`~hexdob_gcs.api.Vehicle.takeoff`) and hold until record time 0."""
        scn = self.spec.scenario
        first = await vehicle.loop.wait_for(lambda s: math.isfinite(s.t_s), 15.0)
        self.first_t_s = first.t_s
        await vehicle.start_offboard(stream_s=self.stream_s)
        await vehicle.takeoff(climb_alt_m(scn), climb_speed_m_s=CLIMB_M_S, settle_s=takeoff_settle_s(scn),
                              start_at_t_s=first.t_s + self.engage_at_s)

    async def record(self, vehicle: Any) -> None:
        """The recorded flight: the figure-8 from record time 0, or the hold at the top."""
        ctl = self.ctl
        assert ctl is not None and ctl.t0_s is not None  # the controller has flown the take-off
        scn, t0, period_s = self.spec.scenario, ctl.t0_s, self.period_s
        if scn.path == "figure8":
            sp = vehicle.loop.setpoint
            ref = Figure8Reference(scn, sp.position_ned_m, sp.yaw_rad)
            # the trigger period is the one before record time 0: the path starts at t_rec = 0
            await vehicle.follow(ref, scn.duration_s + 2.0 * period_s, name="path:figure8",
                                 start_at_t_s=t0 - 1.5 * period_s)
        else:
            last = vehicle.loop.last_sample
            now = last.t_s if last is not None else t0
            await vehicle.hold(max(0.0, t0 + scn.duration_s - now) + 2.0 * period_s)
        if not ctl.done.is_set():
            raise RuntimeError(f"the flight procedures ended at record t = {ctl.last_t_s:.2f} s, before "
                               f"the recorded {scn.duration_s:g} s")

    def timed_out(self, vehicle: Any) -> TimeoutError:
        st = vehicle.loop.stats()
        reached = self.ctl.last_t_s if self.ctl is not None else math.nan
        return TimeoutError(
            f"run did not finish in {self.budget_s:.0f} s wall (reached record t = {reached:.1f} s; "
            f"loop: {st.get('periods')} periods, {st.get('sent')} sent, watchdog {st.get('watchdog')}, "
            f"last problem {st.get('last_problem')!r})")


async def fly(spec: RunSpec, *, backend: str = "pymavlink", timeout_s: float | None = None,
              vehicle_config: Any = None, controller_config: Any = None,
              sitl_args: list[str] | None = None, land: bool = True) -> RunResult:
    """Fly one run against a fresh lockstep SITL with the flight procedures; return its
    trace and metrics.

    ``vehicle_config``/``controller_config``: config files as :func:`hexdob_gcs.api.connect`
    takes them (default the project's; controller configs may be a list, later keys win).
    The vehicle's own hover thrust and tilt limit are not read (the bench flies the
    configured vehicle, as the in-process engine does).
    """
    # the flight layer and the SITL launcher: kept out of the engine's and the sweep's imports
    from hexdob_gcs.api import FlightAborted, connect
    from hexdob_gcs.link import open_link
    from sitl.launcher import SitlProcess

    scn = spec.scenario
    check_plan(scn)
    sim_total = ENGAGE_AT_S + scn.takeoff_s + scn.duration_s + (10.0 if land else 0.0)
    budget = timeout_s if timeout_s is not None else 60.0 + 2.0 * sim_total
    t_wall0 = time.monotonic()
    async with SitlProcess(wind=scn.wind_arg(), seed=spec.seed, lockstep=True,
                           extra_args=["--idle-s", str(SITL_IDLE_S), *(sitl_args or [])]) as sitl:
        url = sitl.client_url if backend == "pymavlink" else sitl.mavsdk_url
        link = open_link(url, backend)
        plan = _Procedures(spec, lambda: link.snapshot.truth, budget_s=budget)
        vehicle = connect(url, backend, base_controller(spec.controller), link=link,
                          rate_hz=1.0 / LOCKSTEP_PERIOD_S, clock="lockstep", vehicle_config=vehicle_config,
                          controller_config=controller_config, vehicle_params=False, connect_timeout_s=15.0,
                          controller_wrapper=plan.wrap, failsafe="configure")
        flight = await fly_bench(vehicle, takeoff=plan.takeoff, record=plan.record,
                                 land=land_step(LAND_DESCENT_M_S, catch=FlightAborted, named=False) if land else None,
                                 budget_s=budget, on_timeout=plan.timed_out)
    wall = time.monotonic() - t_wall0
    ctl = plan.ctl
    assert ctl is not None
    engaged_after = (ctl.t0_s - scn.takeoff_s - plan.first_t_s) if ctl.t0_s is not None else math.nan
    trace, metrics, has_dob, sim = recorded_flight(ctl, spec)
    stats = flight.stats_end
    return RunResult(spec, trace, metrics, has_dob, sim, wall, int(stats.get("lockstep_resends_suppressed", 0)),
                     {k: stats.get(k) for k in ("periods", "sent", "missed_deadlines", "watchdog_hold_events",
                                                 "controller_errors", "invalid_targets")},
                     landed=flight.landed, land_error=flight.land_error, steps=flight.steps,
                     engage_after_first_s=engaged_after)
