"""One control period (:mod:`hexdob_gcs.control.period`): its decisions, and the control
loop and the in-process engine flying the same states to the same targets, bit for bit.

The engine (:mod:`hexdob_gcs.bench.engine`) and the loop
(:class:`hexdob_gcs.flight.loop.ControlLoop`) both decide a period with
:func:`~hexdob_gcs.control.period.control_period`. The cross-check records what an engine
flight fed its periods (every state, the true disturbance the loop had read by then) and
what it sent, then flies a real :class:`ControlLoop` on its lockstep clock over an
in-memory link that answers each target with the next recorded state: the loop's targets
and the bench recorder's trace must equal the engine's exactly, including periods with a
non-finite state, a controller that raises and a target the check rejects.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
from typing import Any

import numpy as np
import pytest

import hexdob_gcs.bench.engine as engine
from hexdob_gcs.bench.metrics import Trace
from hexdob_gcs.bench.runs import (
    ENGAGE_AT_S,
    LOCKSTEP_PERIOD_S,
    BenchController,
    RunSpec,
    make_bench_controller,
)
from hexdob_gcs.bench.scenarios import load_scenario
from hexdob_gcs.control.period import Fallback, Outcome, control_period, period_dt
from hexdob_gcs.flight.loop import ControlLoop, LoopSample, level_target
from hexdob_gcs.types import (
    AttitudeTarget,
    ControlDiagnostics,
    Setpoint,
    Snapshot,
    VehicleInfo,
    VehicleState,
    VehicleStatus,
    WindTruth,
)

STATE = VehicleState(1.0, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
LAST = VehicleState(0.99, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
SP = Setpoint(position_ned_m=(0.0, 0.0, -2.0))
DIAG = ControlDiagnostics((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.0, 0.4, False, False, True)
TARGET = level_target(0.4)


def _update(dt_s: float, state: VehicleState, sp: Setpoint) -> tuple[AttitudeTarget, ControlDiagnostics]:
    return TARGET, DIAG


def _fails(dt_s: float, state: VehicleState, sp: Setpoint) -> tuple[AttitudeTarget, ControlDiagnostics]:
    raise ValueError("boom")


def _never(dt_s: float, state: VehicleState, sp: Setpoint) -> tuple[AttitudeTarget, ControlDiagnostics]:
    raise AssertionError("the controller must not run")


def _ok(target: AttitudeTarget) -> str | None:
    return None


# -- the decision -----------------------------------------------------------------------------
def test_an_engaged_period_sends_the_checked_target() -> None:
    p = control_period(_update, STATE, SP, 0.01, state_ok=True, engaged=True, last_state=LAST, check=_ok)
    assert p == (Outcome.SEND, TARGET, DIAG, None, None, STATE)


def test_not_engaged_streams_the_idle_target_from_this_state() -> None:
    p = control_period(_never, STATE, SP, 0.01, state_ok=True, engaged=False, last_state=LAST, check=_ok)
    assert (p.outcome, p.target, p.diag, p.fallback, p.fallback_from) == (
        Outcome.IDLE, None, None, Fallback.IDLE, STATE)


@pytest.mark.parametrize(("engaged", "fallback"), [(True, Fallback.HOLD), (False, Fallback.IDLE)])
def test_a_bad_state_falls_back_from_the_last_finite_one(engaged: bool, fallback: Fallback) -> None:
    p = control_period(_never, STATE, SP, 0.01, state_ok=False, engaged=engaged, last_state=LAST, check=_ok)
    assert (p.outcome, p.target, p.fallback, p.fallback_from) == (Outcome.BAD_STATE, None, fallback, LAST)


def test_a_controller_that_raises_holds_level_and_says_why() -> None:
    p = control_period(_fails, STATE, SP, 0.01, state_ok=True, engaged=True, last_state=LAST, check=_ok)
    assert (p.outcome, p.target, p.diag, p.fallback, p.fallback_from) == (
        Outcome.CONTROLLER_ERROR, None, None, Fallback.HOLD, STATE)
    assert p.problem == repr(ValueError("boom"))


def test_a_rejected_target_holds_level_with_the_checks_reason() -> None:
    p = control_period(_update, STATE, SP, 0.01, state_ok=True, engaged=True, last_state=LAST,
                       check=lambda t: "tilt 80 deg")
    assert (p.outcome, p.target, p.diag, p.problem, p.fallback) == (
        Outcome.INVALID_TARGET, TARGET, DIAG, "tilt 80 deg", Fallback.HOLD)


def test_the_time_step_is_the_state_interval_within_a_quarter_and_ten_periods() -> None:
    assert period_dt(1.0, -math.inf, 0.01) == 0.01  # no last state: one period
    assert period_dt(1.02, 1.0, 0.01) == pytest.approx(0.02)
    assert period_dt(1.0, 1.0, 0.01) == 0.0025  # a repeated time: a quarter period
    assert period_dt(3.0, 1.0, 0.01) == 0.1  # a gap: ten periods at most


# -- the engine and the loop, bit for bit --------------------------------------------------------
BAD_STATE_AT = 350  # periods (1-based) of the faulted flight: engaged from ~301
RAISE_AT = 380  # controller updates (1-based)
REJECT_AT = 400


class _RecordingWire(engine.LockstepWire):
    """The engine's wire, recording each state it hands the loop (with the truth the loop has
    read by then) and each target; optionally a non-finite state at one period."""

    bad_at: int | None = None
    flights: list[_RecordingWire] = []

    def __init__(self, core: Any) -> None:
        super().__init__(core)
        self.sent: list[AttitudeTarget] = []
        self.fed: list[tuple[VehicleState, WindTruth | None]] = []
        _RecordingWire.flights.append(self)

    def send(self, target: AttitudeTarget) -> None:
        self.sent.append(target)
        super().send(target)

    def state(self) -> tuple[VehicleState, WindTruth]:
        st, truth = super().state()
        if len(self.fed) + 1 == self.bad_at:
            st = dataclasses.replace(st, velocity_ned_m_s=(math.nan, 0.0, 0.0))
        self.fed.append((st, self.truth))
        return st, truth


def _faulty(ctl: BenchController) -> BenchController:
    """The controller raises at update RAISE_AT and returns an 80° target at REJECT_AT."""
    inner_update = ctl.update
    calls = [0]

    def update(dt_s: float, state: VehicleState, sp: Setpoint) -> tuple[AttitudeTarget, ControlDiagnostics]:
        calls[0] += 1
        target, diag = inner_update(dt_s, state, sp)
        if calls[0] == RAISE_AT:
            raise ValueError("a controller bug")
        if calls[0] == REJECT_AT:
            c, s = math.cos(math.radians(40.0)), math.sin(math.radians(40.0))
            target = AttitudeTarget((c, s, 0.0, 0.0), target.thrust_norm, math.radians(80.0), 0.0, 0.0)
        return target, diag

    ctl.update = update  # type: ignore[method-assign,assignment]
    return ctl


class _ReplayLink:
    """A lockstep vehicle that answers each target with the next recorded state.

    The first target after a state (or, before any, the priming target) is that state's
    answer and brings the next state on the next turn of the event loop (as over a socket);
    any later one (a re-send) steps nothing. (Not the echo protocol's rule, which keys on
    the target's stamp: the level hold after a non-finite state is stamped with the last
    finite one.) ``answers[k]`` is the answer to state ``k - 1``; ``answers[0]`` the prime.
    """

    stamps_targets = True

    def __init__(self, fed: list[tuple[VehicleState, WindTruth | None]]) -> None:
        self.fed = fed
        self.next_k = 0
        self.answers: list[AttitudeTarget] = []
        self._state: VehicleState | None = None
        self._truth: WindTruth | None = None
        self._arrival = math.nan
        self._new = asyncio.Event()

    vehicle_info = VehicleInfo(system_id=1, bundled_sitl=True)

    async def wait_vehicle_info(self, timeout_s: float) -> VehicleInfo:
        return self.vehicle_info

    async def get_param(self, name: str, timeout_s: float = 2.0) -> float | None:
        return 1.0

    async def set_param(self, name: str, value: float, timeout_s: float = 2.0) -> float | None:
        return value

    def add_listener(self, listener: Any) -> Any:
        return lambda: None

    def set_state_hook(self, hook: Any) -> bool:
        return False

    def states_since(self, t_s: float) -> list[VehicleState]:
        return []

    async def stop_setpoints(self) -> None:
        return None

    @property
    def snapshot(self) -> Snapshot:
        return Snapshot(state=self._state, status=VehicleStatus(), truth=self._truth, t_mono_s=self._arrival)

    def truth(self) -> WindTruth | None:
        return self._truth

    def send_attitude_target_nowait(self, target: AttitudeTarget, *, answers_t_s: float | None = None) -> None:
        if len(self.answers) > self.next_k:
            return  # this state has its answer: a re-send steps nothing
        self.answers.append(target)
        if self.next_k < len(self.fed):
            asyncio.get_running_loop().call_soon(self._publish)

    def _publish(self) -> None:
        self._state, self._truth = self.fed[self.next_k]
        self.next_k += 1
        self._arrival = asyncio.get_running_loop().time()
        self._new.set()

    async def next_state(self, after_t_s: float, timeout_s: float) -> VehicleState:
        from hexdob_gcs.link.base import TelemetryTimeout

        async def newer() -> VehicleState:
            while self._state is None or not self._state.t_s > after_t_s:
                self._new.clear()
                await self._new.wait()
            return self._state

        try:
            return await asyncio.wait_for(newer(), timeout_s)
        except TimeoutError:
            raise TelemetryTimeout(f"no state after {after_t_s}") from None


async def _fly_loop(spec: RunSpec, fed: list[tuple[VehicleState, WindTruth | None]], faulty: bool
                    ) -> tuple[_ReplayLink, BenchController, dict[str, Any]]:
    link = _ReplayLink(fed)
    ctl = make_bench_controller(spec.controller, spec, link.truth, dt_s=LOCKSTEP_PERIOD_S)
    if faulty:
        ctl = _faulty(ctl)
    loop = ControlLoop(link, ctl, rate_hz=1.0 / LOCKSTEP_PERIOD_S, clock="lockstep")  # type: ignore[arg-type]
    loop.setpoint = Setpoint(position_ned_m=spec.scenario.start_ned_m)
    first: list[float] = []
    periods = [0, -math.inf]

    def engage_as_the_engine(s: LoopSample) -> None:
        # the engine's engage rule (armed and in OFFBOARD after its second period)
        if s.state is None or not s.t_s > periods[1]:
            return  # a watchdog sample or a re-send: not a period of a new state
        periods[0] += 1
        periods[1] = s.t_s
        if not first:
            first.append(s.t_s - engine.ENGAGE_FIRST_STATE_LAG_S)
        if periods[0] > engine.OFFBOARD_AT_PERIOD and not loop.engaged and s.t_s - first[0] >= ENGAGE_AT_S - 1e-9:
            loop.engage()
        if len(link.answers) == len(fed) + 1:  # the priming target and one answer per state
            loop.stop()

    loop.add_sample_listener(engage_as_the_engine)
    await asyncio.wait_for(loop.run(), 120.0)
    return link, ctl, loop.stats()


@pytest.mark.parametrize(("controller", "faulty"), [("dob", False), ("oracle", False), ("dob", True)])
def test_the_loop_flies_the_engines_states_to_the_engines_targets(
        monkeypatch: pytest.MonkeyPatch, controller: str, faulty: bool) -> None:
    scn = dataclasses.replace(load_scenario("gust-1cos").with_duration(2.0), takeoff_s=2.0, warmup_s=0.5)
    spec = RunSpec(scn, controller, 3)
    _RecordingWire.flights = []
    _RecordingWire.bad_at = BAD_STATE_AT if faulty else None
    monkeypatch.setattr(engine, "LockstepWire", _RecordingWire)
    if faulty:
        monkeypatch.setattr(engine, "make_bench_controller", lambda *a, **k: _faulty(make_bench_controller(*a, **k)))
    eng = engine.fly_inprocess(spec)
    (wire,) = _RecordingWire.flights
    counts = eng.loop_stats or {}
    if faulty:
        assert {k: counts[k] for k in ("bad_states", "controller_errors", "invalid_targets")} == {
            "bad_states": 1, "controller_errors": 1, "invalid_targets": 1}, eng.loop_stats
    fed = wire.fed
    assert len(fed) == len(wire.sent)  # the target of the last state was not sent: the flight was over
    link, ctl, stats = asyncio.run(_fly_loop(spec, fed, faulty))
    if stats["watchdog_hold_events"]:
        pytest.skip(f"the machine stalled the loop for 0.3 s (watchdog hold): {stats}")
    # every state answered once, with the engine's own target for it
    loop_targets = link.answers[:len(wire.sent)]
    assert len(loop_targets) == len(wire.sent), (len(loop_targets), len(wire.sent))
    mismatch = [k for k, (a, b) in enumerate(zip(loop_targets, wire.sent, strict=True)) if a != b]
    assert not mismatch, f"{len(mismatch)} of {len(wire.sent)} targets differ, first at period {mismatch[0]}"
    if faulty:
        assert (stats["bad_states"], stats["controller_errors"], stats["invalid_targets"]) == (1, 1, 1), stats
    # and the bench recorder saw the same flight
    mine, theirs = Trace.from_rows(ctl.aligned_rows()), eng.trace
    assert len(mine) == len(theirs) > 100
    for f in dataclasses.fields(mine):
        a, b = np.asarray(getattr(mine, f.name)), np.asarray(getattr(theirs, f.name))
        assert np.array_equal(a, b, equal_nan=True), f.name
