"""The one vehicle-link interface the control loop, missions and console talk to.

Two backends implement it: :mod:`hexdob_gcs.link.pymavlink_link` (pymavlink's codec over an
asyncio datagram/stream transport) and :mod:`hexdob_gcs.link.mavsdk_link` (MAVSDK 4).
The control loop never knows which one it talks to.

Usage::

    async with open_link("udpin://0.0.0.0:14540", backend="pymavlink") as link:
        await link.wait_vehicle(timeout_s=10)
        state = await link.next_state(after_t_s=-1.0, timeout_s=1.0)
        await link.send_attitude_target(target)
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from types import TracebackType
from typing import Any, Self

from hexdob_gcs.link.flavours import ThrustSemantics
from hexdob_gcs.types import (
    AttitudeTarget,
    Autopilot,
    FlightMode,
    Heartbeat,
    LinkQuality,
    LinkStatus,
    Snapshot,
    VehicleInfo,
    VehicleState,
)


class LinkError(Exception):
    """Base of every error the link raises."""


class UnsupportedUrl(LinkError, ValueError):
    """The connection URL has an unknown scheme or a malformed address.

    ``reason`` is the why alone (e.g. ``"port 'x' is not a number"``), for a caller that
    words the message its own way (the SITL names its option and its two forms).
    """

    def __init__(self, message: str, reason: str = "") -> None:
        super().__init__(message)
        self.reason = reason or message


class ConnectTimeout(LinkError, TimeoutError):
    """No vehicle answered in time; the message says what was tried."""


class TelemetryTimeout(LinkError, TimeoutError):
    """No new telemetry arrived in time."""


class CommandDenied(LinkError):
    """The vehicle refused a command; ``result`` is the MAV_RESULT, ``reason`` the why."""

    def __init__(self, command: str, result: int, reason: str = "") -> None:
        self.command = command
        self.result = result
        self.reason = reason
        names = {1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed", 5: "in progress", 6: "cancelled"}
        why = f": {reason}" if reason else ""
        super().__init__(f"{command} {names.get(result, f'result {result}')}{why}")


Listener = Callable[[Any], None]
"""Called with every decoded event (VehicleState, Heartbeat, StatusText, CommandResult,
WindTruth, …). Must not block; exceptions are logged and swallowed."""

StateHook = Callable[[VehicleState, float], None]
"""Called with each complete new state and its arrival time (``time.monotonic`` s), on the
event loop thread, inside the link's receive callback. Must not block; exceptions are
logged and swallowed."""

PacketListener = Callable[[str, bytes], None]
"""Called with ``("in" | "out", raw MAVLink packet)`` for every packet of the link (for
``.tlog`` files). Must not block; exceptions are logged and swallowed."""


class VehicleLink(abc.ABC):
    """An async context manager connected to one vehicle (system/component id)."""

    autopilot: Autopilot = Autopilot.GENERIC
    #: True when :meth:`send_attitude_target` puts ``answers_t_s`` into the message.
    stamps_targets: bool = False

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    @abc.abstractmethod
    async def open(self) -> None:
        """Open the transport (does not wait for the vehicle)."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Stop streaming, close the transport. Idempotent."""

    @abc.abstractmethod
    async def wait_vehicle(self, timeout_s: float = 10.0) -> None:
        """Wait for the first heartbeat of an autopilot; :class:`ConnectTimeout` if none."""

    @property
    @abc.abstractmethod
    def snapshot(self) -> Snapshot:
        """Latest telemetry, status and (SITL) truth as one immutable value."""

    @property
    @abc.abstractmethod
    def link_status(self) -> LinkStatus:
        """Connection health: heartbeat age, message rate, lost packets."""

    def link_quality(self) -> LinkQuality:
        """The link as measured in flight (:mod:`hexdob_gcs.link.meter`): TIMESYNC round
        trip, one-way ages of the states, uplink, jitter, loss, bytes/s, and a
        ``revision`` that increases when the delay estimate moves. Both backends measure
        it in their :class:`~hexdob_gcs.link.hub.TelemetryHub`; a backend without one
        says so in ``note``."""
        hub = getattr(self, "hub", None)
        if hub is None:
            return LinkQuality(note=f"{type(self).__name__} does not measure the link")
        return hub.link_quality()

    @abc.abstractmethod
    async def next_state(self, after_t_s: float, timeout_s: float) -> VehicleState:
        """Return the first complete state whose vehicle time ``t_s`` is > ``after_t_s``.

        Raises :class:`TelemetryTimeout` after ``timeout_s`` (monotonic) without one.
        """

    def states_since(self, after_t_s: float) -> list[VehicleState]:
        """Every state newer than ``after_t_s`` the link still holds, oldest first.

        Several states can arrive in one burst (a TCP chunk; a SITL faster than real
        time); a loop that woke up once processes them all, so its filters see every
        sample. Default: the latest state only.
        """
        st = self.snapshot.state
        return [st] if st is not None and st.t_s > after_t_s else []

    @abc.abstractmethod
    def add_listener(self, listener: Listener) -> Callable[[], None]:
        """Register a listener for every decoded event; returns a function to remove it."""

    @abc.abstractmethod
    async def arm(self) -> None:
        """Arm; :class:`CommandDenied` with the vehicle's reason if refused."""

    @abc.abstractmethod
    async def disarm(self, force: bool = False) -> None:
        """Disarm (``force`` = MAVLink's 21196 magic, allowed in the air)."""

    @abc.abstractmethod
    async def set_mode(self, mode: FlightMode) -> None:
        """Change flight mode; :class:`CommandDenied` with the reason if refused."""

    @abc.abstractmethod
    def send_attitude_target_nowait(self, target: AttitudeTarget, *,
                                    answers_t_s: float | None = None) -> float | None:
        """Send one SET_ATTITUDE_TARGET (quaternion + normalized thrust, rates ignored) now.

        Both backends only pack the message and hand one datagram to the operating system,
        so the send never waits: the control loop calls it from wherever the state that
        the target answers was completed (see :meth:`set_state_hook`).

        Returns the monotonic time (s) at which the target was handed on (the datagram's
        send call; MAVSDK's ``set_attitude`` call), or ``None`` when the backend does not
        say. The control loop's telemetry → target latency ends there: how long the send
        call then takes is the operating system's (on a shared CPU the kernel often runs
        the woken vehicle inside it), and is reported beside it.

        ``answers_t_s`` is the vehicle time (s) of the state the target was computed from:
        backends that can stamp the message put it in ``time_boot_ms`` (the bundled
        SITL's lockstep echo, and logs on the vehicle's clock).
        """

    async def send_attitude_target(self, target: AttitudeTarget, *, answers_t_s: float | None = None) -> None:
        """:meth:`send_attitude_target_nowait`, for callers that await their sends."""
        self.send_attitude_target_nowait(target, answers_t_s=answers_t_s)

    def set_state_hook(self, hook: StateHook | None) -> bool:
        """Call ``hook(state, arrival_mono_s)`` the moment a complete new state is assembled,
        before any waiter of :meth:`next_state` wakes (``None`` removes it).

        The control loop flies its period from there, inside the link's receive callback,
        instead of a task switch later. Returns False when the backend has no such hook;
        :meth:`next_state` is then the only way to the states. Default: the backend's
        :class:`~hexdob_gcs.link.hub.TelemetryHub` calls it (both backends have one).
        """
        hub = getattr(self, "hub", None)
        if hub is None:
            return False
        hub.state_hook = hook
        return True

    @abc.abstractmethod
    async def stop_setpoints(self) -> None:
        """Stop any automatic setpoint resend (MAVSDK) so the vehicle's failsafe can act."""

    @property
    def heartbeat(self) -> Heartbeat | None:
        """The latest heartbeat of the vehicle (raw custom_mode, flavour), if any."""
        return None

    @property
    def target_system(self) -> int:
        """The vehicle's MAVLink system id (-1 until found)."""
        return -1

    @property
    def vehicle_info(self) -> VehicleInfo | None:
        """The vehicle's AUTOPILOT_VERSION (None until it answered, or never)."""
        return None

    async def wait_vehicle_info(self, timeout_s: float) -> VehicleInfo | None:
        """Wait up to ``timeout_s`` for the vehicle's AUTOPILOT_VERSION; None if none came."""
        hub = getattr(self, "hub", None)
        return await hub.wait_info(timeout_s) if hub is not None else None

    @property
    def other_autopilots(self) -> list[int]:
        """System ids of other autopilots heard on this link (several vehicles)."""
        hub = getattr(self, "hub", None)
        return list(hub.other_autopilots) if hub is not None else []

    @property
    def thrust_semantics(self) -> ThrustSemantics:
        """What the vehicle does with SET_ATTITUDE_TARGET.thrust (ArduPilot: GUID_OPTIONS)."""
        return ThrustSemantics.UNKNOWN

    async def get_param(self, name: str, timeout_s: float = 2.0) -> float | None:
        """Read one vehicle parameter; None if it does not answer. Optional for backends."""
        raise LinkError(f"{type(self).__name__} cannot read parameters")

    async def set_param(self, name: str, value: float, timeout_s: float = 2.0) -> float | None:
        """Write one vehicle parameter; the value it echoes. Optional for backends."""
        raise LinkError(f"{type(self).__name__} cannot write parameters")

    @property
    def source_system(self) -> int:
        """The app's own MAVLink system id on this link (its heartbeats' source)."""
        return int(getattr(self, "_source_system", 0))

    @source_system.setter
    def source_system(self, system_id: int) -> None:
        self._source_system = int(system_id)

    def set_source_system(self, system_id: int) -> bool:
        """Speak as ``system_id`` from now on; False where the backend cannot change it."""
        return False

    def set_stream_plan(self, plan: Any) -> None:
        """Ask ArduPilot for the streams of ``plan`` (a
        :class:`~hexdob_gcs.link.streamplan.StreamPlan`) instead of all at the stream rate;
        set before the link opens. Other autopilots: :func:`~hexdob_gcs.link.streams.request_plan`."""
        keeper = getattr(self, "_stream_plan_keeper", lambda: None)()
        if keeper is not None and plan is not None:
            keeper.plan = plan

    def suspend_heartbeat(self, suspended: bool) -> bool:
        """Stop (``True``) or restart the app's heartbeat, so a vehicle that counts it (the
        ArduPilot GCS failsafe) sees the app gone; False where the backend cannot."""
        return False

    def add_packet_listener(self, listener: PacketListener) -> Callable[[], None]:
        """Register a listener for every raw packet, both directions; returns a remover.

        Backends that cannot see raw packets keep this default, which never calls it.
        """
        return lambda: None

    async def send_named_values(self, t_s: float, values: dict[str, float]) -> None:  # noqa: B027
        """Optionally forward diagnostics (NAMED_VALUE_FLOAT) to the vehicle; default: nothing."""
