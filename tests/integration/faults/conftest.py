"""Shared rig of the fault tests: the bundled SITL, the fault proxy, the app, and taps.

Everything here is real: the SITL is a subprocess on loopback UDP (ephemeral ports), the
proxy is :class:`hexdob_gcs.proxy.FaultProxy` in the test's event loop, the app is
:func:`hexdob_gcs.api.connect` or the bench's link-fault flight. The taps only watch:

- :class:`TargetTap` decodes every SET_ATTITUDE_TARGET the app's link sends (its packet
  listener, the bytes that go on the wire) and checks each with the app's own rule
  (:func:`hexdob_gcs.flight.loop.target_problem`);
- :class:`StateTap` keeps the LOCAL_POSITION_NED the vehicle sent for each of its times,
  as the app received them, and every call of the controller (vehicle time, dt, the
  state's position), to tell whether the controller ever ran on a repeated, older or
  mixed state.

Test modules cannot import this file (importlib import mode): they get the helpers from
the ``faults`` fixture.
"""

from __future__ import annotations

import asyncio
import math
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs import frames
from hexdob_gcs.flight.loop import target_problem
from hexdob_gcs.types import AttitudeTarget, FlightMode, Heartbeat
from sitl.launcher import SitlProcess
from sitl.peers.pytest_plugin import ardupilot_binary, ardupilot_factory  # noqa: F401  (fixtures by name)

SET_ATTITUDE_TARGET = 82
COMMAND_LONG = 76


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "tests/integration/faults" in str(item.fspath):
            item.add_marker(pytest.mark.integration)
            item.add_marker(pytest.mark.slow)


def _parser() -> Any:
    mav = mavlink2.MAVLink(None, 0, 0)
    mav.robust_parsing = True
    return mav


@dataclass
class SentTarget:
    """One SET_ATTITUDE_TARGET as it left the app."""

    index: int
    time_boot_ms: int
    target: AttitudeTarget
    problem: str | None


@dataclass
class TargetTap:
    """Every SET_ATTITUDE_TARGET (and COMMAND_LONG) the app's link puts on the wire."""

    tilt_max_deg: float = 45.0
    thrust_min: float = 0.0
    thrust_max: float = 1.0
    targets: list[SentTarget] = field(default_factory=list)
    commands: list[Any] = field(default_factory=list)
    _mav: Any = field(default_factory=_parser)

    def attach(self, link: Any, loop: Any | None = None) -> TargetTap:
        if loop is not None:
            self.tilt_max_deg, self.thrust_min, self.thrust_max = loop.tilt_max_deg, loop.thrust_min, loop.thrust_max
        link.add_packet_listener(self._on_packet)
        return self

    def _on_packet(self, direction: str, data: bytes) -> None:
        if direction != "out" or len(data) < 10 or data[0] != 0xFD:
            return
        msgid = int.from_bytes(data[7:10], "little")
        if msgid not in (SET_ATTITUDE_TARGET, COMMAND_LONG):
            return
        for m in self._mav.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_LONG":
                self.commands.append(m)
            elif m.get_type() == "SET_ATTITUDE_TARGET":
                q = tuple(float(v) for v in m.q)
                roll, pitch, yaw = (frames.euler_from_quat(q) if all(math.isfinite(v) for v in q)
                                    and any(q) else (math.nan, math.nan, math.nan))
                t = AttitudeTarget((q[0], q[1], q[2], q[3]), float(m.thrust), float(roll), float(pitch), float(yaw))
                problem = target_problem(t, tilt_max_deg=self.tilt_max_deg, thrust_min=self.thrust_min,
                                         thrust_max=self.thrust_max)
                self.targets.append(SentTarget(len(self.targets), int(m.time_boot_ms), t, problem))

    @property
    def count(self) -> int:
        return len(self.targets)

    def bad(self) -> list[SentTarget]:
        return [t for t in self.targets if t.problem is not None]

    def mode_commands_since(self, n: int) -> list[Any]:
        return [c for c in self.commands[n:] if int(c.command) == 176]


@dataclass
class StateTap:
    """What the vehicle said (positions by time) and what the controller was given."""

    positions: dict[int, set[tuple[float, float, float]]] = field(default_factory=dict)
    calls: list[tuple[float, float, tuple[float, float, float]]] = field(default_factory=list)  # (t_s, dt_s, pos)
    published: list[float] = field(default_factory=list)  # every state the hub assembled, in order
    _mav: Any = field(default_factory=_parser)

    def attach(self, link: Any, controller: Any) -> StateTap:
        link.add_packet_listener(self._on_packet)
        from hexdob_gcs.types import VehicleState

        link.add_listener(lambda ev: self.published.append(ev.t_s) if isinstance(ev, VehicleState) else None)
        inner = controller.update

        def update(dt_s: float, state: Any, setpoint: Any) -> Any:
            self.calls.append((float(state.t_s), float(dt_s), tuple(state.position_ned_m)))
            return inner(dt_s, state, setpoint)

        controller.update = update
        return self

    def _on_packet(self, direction: str, data: bytes) -> None:
        if direction != "in" or len(data) < 10 or data[0] != 0xFD or int.from_bytes(data[7:10], "little") != 32:
            return
        for m in self._mav.parse_buffer(data) or []:
            if m.get_type() == "LOCAL_POSITION_NED":
                self.positions.setdefault(int(m.time_boot_ms), set()).add((float(m.x), float(m.y), float(m.z)))

    def repeated_or_older(self) -> list[tuple[float, float]]:
        """(previous t, t) of every controller call not strictly after the one before."""
        ts = [c[0] for c in self.calls]
        return [(a, b) for a, b in zip(ts, ts[1:], strict=False) if b <= a]

    def mixed(self) -> list[tuple[int, list[int]]]:
        """Controller calls whose position is not one the vehicle sent for that time:
        (time ms, the times whose position it was)."""
        owner: dict[tuple[float, float, float], list[int]] = {}
        for t_ms, ps in self.positions.items():
            for p in ps:
                owner.setdefault(p, []).append(t_ms)
        out = []
        for t_s, _, pos in self.calls:
            t_ms = int(round(t_s * 1000.0))
            if pos not in self.positions.get(t_ms, set()):
                out.append((t_ms, sorted(owner.get(pos, []))))
        return out

    def published_backwards(self) -> int:
        """States the hub published older than the one before (its snapshot going back)."""
        return sum(1 for a, b in zip(self.published, self.published[1:], strict=False) if b < a)


def restarted(sitl: SitlProcess, **overrides: Any) -> SitlProcess:
    """A new SITL process on the same client ports as ``sitl`` (a vehicle that rebooted).

    Same wind, seed and options; the clients' ``udpin`` sockets stay where they are and
    learn the new process's source port from its first datagram.
    """
    args = list(sitl.args)

    def opt(name: str, default: str) -> str:
        return args[args.index(name) + 1] if name in args else default

    extra: list[str] = []
    known = {"--api", "--gcs", "--wind", "--seed", "--speed", "--autopilot", "--exit-with-parent", "--lockstep"}
    i = 0
    while i < len(args):
        a = args[i]
        if a in known:
            i += 1 if a in ("--exit-with-parent", "--lockstep") else 2
            continue
        extra.append(a)
        i += 1
    kw: dict[str, Any] = dict(wind=opt("--wind", "calm"), seed=int(opt("--seed", "0")),
                              lockstep="--lockstep" in args, speed=float(opt("--speed", "1.0")),
                              autopilot=opt("--autopilot", "px4"), gcs=sitl.gcs_port is not None,
                              extra_args=extra, api_port=sitl.api_port, gcs_port=sitl.gcs_port)
    kw.update(overrides)
    return SitlProcess(**kw)


async def wait_event(link: Any, pred: Callable[[Any], bool], timeout_s: float, what: str) -> Any:
    """The first event of ``link`` (state, heartbeat, text, ...) for which ``pred`` holds."""
    fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()

    def on_event(ev: Any) -> None:
        if not fut.done() and pred(ev):
            fut.set_result(ev)

    remove = link.add_listener(on_event)
    try:
        return await asyncio.wait_for(fut, timeout_s)
    except TimeoutError:
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}") from None
    finally:
        remove()


async def wait_mode(link: Any, modes: tuple[FlightMode, ...], timeout_s: float) -> FlightMode:
    """Until a heartbeat of ``link`` shows one of ``modes`` (now or later)."""
    if link.snapshot.status.mode in modes:
        return link.snapshot.status.mode  # type: ignore[no-any-return]
    hb = await wait_event(link, lambda ev: isinstance(ev, Heartbeat) and ev.mode in modes, timeout_s,
                          f"mode {'/'.join(m.value for m in modes)}")
    return hb.mode  # type: ignore[no-any-return]


async def vehicle_seconds(link: Any, duration_s: float, timeout_s: float = 30.0) -> float:
    """Wait until ``duration_s`` of vehicle time has passed on ``link``; returns the time reached."""
    st = await link.next_state(-math.inf, timeout_s)
    end = st.t_s + duration_s
    while st.t_s < end:
        st = await link.next_state(st.t_s, timeout_s)
    return float(st.t_s)


@pytest.fixture(scope="session")
def faults() -> types.SimpleNamespace:
    """The helpers above, for the test modules."""
    return types.SimpleNamespace(TargetTap=TargetTap, StateTap=StateTap, restarted=restarted,
                                 wait_event=wait_event, wait_mode=wait_mode, vehicle_seconds=vehicle_seconds)
