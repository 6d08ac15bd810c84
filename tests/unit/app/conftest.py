"""A minimal in-memory vehicle link for unit-testing the control loop's timing logic.

Integration tests use the real SITL; this fake only exists to make the watchdog and
clock rules checkable in milliseconds: a lockstep "plant" that answers each target with
a state one period later (a double integrator driven by the target's tilt), or a
free-running one that publishes states on its own timer.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any

from hexdob_gcs import frames
from hexdob_gcs.link.base import TelemetryTimeout, VehicleLink
from hexdob_gcs.types import (
    AttitudeTarget,
    FlightMode,
    LinkStatus,
    Snapshot,
    VehicleInfo,
    VehicleState,
)


class FakeLink(VehicleLink):
    def __init__(self, *, lockstep: bool = True, period_s: float = 0.01, free_rate_hz: float = 50.0) -> None:
        self.lockstep = lockstep
        self.period_s = period_s
        self.free_rate_hz = free_rate_hz
        self.t_s = 0.0
        self.pos = [0.0, 0.0, -2.0]
        self.vel = [0.0, 0.0, 0.0]
        self.cut = False
        self.sent: list[tuple[float, AttitudeTarget]] = []
        self.stop_calls = 0
        self.deny_arm: str | None = None
        self.hang_after: int | None = None  # after this many sends, next_state never returns
        self._answers: set[asyncio.Task[None]] = set()
        self.stall_at_send: int | None = None  # lockstep: this send is answered late
        self.stall_s = 0.0
        self.pending = False
        self.sends_while_pending = 0
        self.stopped = asyncio.Event()
        self.mode = FlightMode.UNKNOWN
        self.armed = False
        self._state: VehicleState | None = None
        self._arrival = math.nan
        self._cond = asyncio.Condition()
        self._task: asyncio.Task[None] | None = None
        self._listeners: list[Callable[[Any], None]] = []
        self.hookable = False  # offer a state hook (as both real backends do)
        self._hook: Callable[[VehicleState, float], None] | None = None
        self.sent_in_hook: list[int] = []  # per state published with a hook on: targets it drew at once

    async def open(self) -> None:
        if not self.lockstep:
            self._task = asyncio.create_task(self._free_run())

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()

    async def wait_vehicle(self, timeout_s: float = 10.0) -> None:
        return None

    @property
    def vehicle_info(self) -> VehicleInfo | None:
        return VehicleInfo(system_id=1, bundled_sitl=True)  # it imitates the bundled SITL

    async def get_param(self, name: str, timeout_s: float = 2.0) -> float | None:
        return {"SIM_LOCKSTEP": 1.0 if self.lockstep else 0.0}.get(name)

    @property
    def snapshot(self) -> Snapshot:
        from hexdob_gcs.types import VehicleStatus

        return Snapshot(state=self._state, status=VehicleStatus(armed=self.armed, mode=self.mode),
                        t_mono_s=self._arrival)

    @property
    def link_status(self) -> LinkStatus:
        return LinkStatus(connected=True)

    def set_state_hook(self, hook: Callable[[VehicleState, float], None] | None) -> bool:
        if not self.hookable:
            return False
        self._hook = hook
        return True

    async def _publish(self) -> None:
        st = VehicleState(round(self.t_s, 9), tuple(self.pos), tuple(self.vel), (1.0, 0.0, 0.0, 0.0))  # type: ignore[arg-type]
        async with self._cond:
            self._state = st
            self._arrival = time.monotonic()
            if self._hook is not None:
                n = len(self.sent)
                self._hook(st, self._arrival)
                self.sent_in_hook.append(len(self.sent) - n)
            self._cond.notify_all()

    async def _free_run(self) -> None:
        dt = 1.0 / self.free_rate_hz
        t0 = time.monotonic()
        k = 0
        while True:
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * dt - time.monotonic()))
            if self.cut:
                continue
            self.t_s += dt
            await self._publish()

    async def next_state(self, after_t_s: float, timeout_s: float) -> VehicleState:
        if self.hang_after is not None and len(self.sent) >= self.hang_after:
            await asyncio.Event().wait()  # a wait that never returns (a stuck driver)

        async def wait() -> VehicleState:
            async with self._cond:
                await self._cond.wait_for(lambda: self._state is not None and self._state.t_s > after_t_s)
                assert self._state is not None
                return self._state

        try:
            return await asyncio.wait_for(wait(), timeout_s)
        except TimeoutError:
            raise TelemetryTimeout(f"no state after {after_t_s}") from None

    def add_listener(self, listener: Callable[[Any], None]) -> Callable[[], None]:
        self._listeners.append(listener)
        return lambda: None

    async def arm(self) -> None:
        if self.deny_arm is not None:
            from hexdob_gcs.link.base import CommandDenied

            raise CommandDenied("arm", 2, self.deny_arm)
        self.armed = True

    async def disarm(self, force: bool = False) -> None:
        self.armed = False

    async def set_mode(self, mode: FlightMode) -> None:
        self.mode = mode

    reports_handoff = False  # True: say the target was handed on when the call began

    def send_attitude_target_nowait(self, target: AttitudeTarget, *,
                                    answers_t_s: float | None = None) -> float | None:
        if self.pending:
            self.sends_while_pending += 1
        self.sent.append((time.monotonic(), target))
        handed = self.sent[-1][0] if self.reports_handoff else None
        if self.lockstep and not self.cut:
            # level tilt -> horizontal accel g*tan(tilt), crude but enough for a loop test
            r, p, _ = frames.euler_from_quat(target.q_wxyz)
            acc = (-frames.GRAVITY_M_S2 * math.tan(p), frames.GRAVITY_M_S2 * math.tan(r))
            for i in (0, 1):
                self.vel[i] += acc[i] * self.period_s
                self.pos[i] += self.vel[i] * self.period_s
            self.t_s += self.period_s
            if self.stall_at_send is not None and len(self.sent) == self.stall_at_send:
                self.pending = True
                self._stall_task = asyncio.create_task(self._publish_later(self.stall_s))
                return handed
            # the plant answers once the loop is back on the event loop, as over a socket
            task = asyncio.get_running_loop().create_task(self._publish())
            self._answers.add(task)
            task.add_done_callback(self._answers.discard)
        return handed

    async def _publish_later(self, delay_s: float) -> None:
        await asyncio.sleep(delay_s)  # the plant (not the test) is slow to answer
        self.pending = False
        await self._publish()

    async def stop_setpoints(self) -> None:
        self.stop_calls += 1
        self.stopped.set()


class FakeController:
    """Holds level at a fixed thrust; counts calls; can be told to emit garbage."""

    name = "fake"
    has_dob = True

    def __init__(self) -> None:
        self.dt_s = 0.01
        self.periods_set: list[float] = []
        self.updates: list[float] = []
        self.frozen_calls: list[bool] = []
        self.dob_calls: list[bool] = []
        self.resets = 0
        self.emit_nan = False
        self.emit_tilt_deg = 0.0

    def update(self, dt_s: float, state: VehicleState, setpoint: Any) -> tuple[AttitudeTarget, Any]:
        from hexdob_gcs.types import ControlDiagnostics

        self.updates.append(dt_s)
        q = frames.quat_from_euler(math.radians(self.emit_tilt_deg), 0.0, 0.0)
        thrust = float("nan") if self.emit_nan else 0.4
        t = AttitudeTarget(tuple(float(c) for c in q), thrust, math.radians(self.emit_tilt_deg), 0.0, 0.0)  # type: ignore[arg-type]
        return t, ControlDiagnostics((0.0, 0.0), (0.0, 0.0), (0.1, 0.2), self.emit_tilt_deg, 0.4, False, False, True)

    def hold_level(self, state: VehicleState | None) -> AttitudeTarget:
        return AttitudeTarget((1.0, 0.0, 0.0, 0.0), 0.37, 0.0, 0.0, 0.0)

    def set_dob_enabled(self, enabled: bool) -> None:
        self.dob_calls.append(enabled)

    def set_dob_frozen(self, frozen: bool) -> None:
        self.frozen_calls.append(frozen)

    def reset(self) -> None:
        self.resets += 1

    def set_period(self, dt_s: float) -> None:
        self.periods_set.append(dt_s)
        self.dt_s = dt_s


import types  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture
def fakes() -> types.SimpleNamespace:
    """The fake classes (test modules cannot import conftest under importlib mode)."""
    return types.SimpleNamespace(FakeLink=FakeLink, FakeController=FakeController)
