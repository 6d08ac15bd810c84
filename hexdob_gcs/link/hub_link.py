"""The half of :class:`~hexdob_gcs.link.base.VehicleLink` both backends share.

The pymavlink and the MAVSDK link each assemble what they hear in a
:class:`~hexdob_gcs.link.hub.TelemetryHub`; everything a caller reads (the vehicle's
identity, its states, the link's health, the thrust semantics) is answered from there,
and the raw-packet taps are one list of listeners. :class:`HubLink` holds that once; the
backends keep only how bytes or MAVSDK callbacks reach the hub and how commands leave.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable

from hexdob_gcs.link.base import Listener, PacketListener, VehicleLink
from hexdob_gcs.link.flavours import ThrustSemantics, thrust_semantics
from hexdob_gcs.link.hub import TelemetryHub
from hexdob_gcs.types import (
    Autopilot,
    Heartbeat,
    LinkQuality,
    LinkStatus,
    Snapshot,
    VehicleInfo,
    VehicleState,
)

log = logging.getLogger(__name__)


class HubLink(VehicleLink):
    """A :class:`VehicleLink` whose telemetry lives in ``self.hub``.

    A subclass sets :attr:`hub` and calls :meth:`_init_packet_taps` in its ``__init__``.
    """

    hub: TelemetryHub

    def _init_packet_taps(self) -> None:
        self._packet_listeners: list[PacketListener] = []
        self._raw_tap: Callable[[bytes], None] | None = None

    def set_raw_tap(self, tap: Callable[[bytes], None] | None) -> Callable[[], None]:
        """Hand every chunk of raw bytes from the vehicle to ``tap`` (one tap: the forwarder,
        :mod:`hexdob_gcs.link.forward_io`), after the link has parsed it; returns the remover."""
        self._raw_tap = tap

        def remove() -> None:
            if self._raw_tap is tap:
                self._raw_tap = None

        return remove

    def _tap_raw(self, data: bytes) -> None:
        tap = self._raw_tap
        if tap is not None:
            try:
                tap(data)
            except Exception:
                log.exception("raw tap %r failed", tap)

    @property
    def autopilot(self) -> Autopilot:  # type: ignore[override]
        return self.hub.autopilot

    @property
    def target_system(self) -> int:
        """The vehicle's system id (-1 until a vehicle was found when none was given)."""
        return self.hub.target_system

    @property
    def vehicle_info(self) -> VehicleInfo | None:
        return self.hub.info

    @property
    def heartbeat(self) -> Heartbeat | None:
        return self.hub.heartbeat

    @property
    def snapshot(self) -> Snapshot:
        return self.hub.snapshot

    @property
    def link_status(self) -> LinkStatus:
        return self.hub.link_status

    def link_quality(self) -> LinkQuality:
        return self.hub.link_quality()

    async def next_state(self, after_t_s: float, timeout_s: float) -> VehicleState:
        return await self.hub.next_state(after_t_s, timeout_s)

    def states_since(self, after_t_s: float) -> list[VehicleState]:
        return self.hub.states_since(after_t_s)

    def add_listener(self, listener: Listener) -> Callable[[], None]:
        return self.hub.add_listener(listener)

    def add_packet_listener(self, listener: PacketListener) -> Callable[[], None]:
        self._packet_listeners.append(listener)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._packet_listeners.remove(listener)

        return remove

    def _emit_packet(self, direction: str, data: bytes) -> None:
        """Hand one raw packet (``"in"`` or ``"out"``) to every packet listener; a listener
        that raises is logged, never lets the link down."""
        for cb in list(self._packet_listeners):
            try:
                cb(direction, data)
            except Exception:
                log.exception("packet listener %r failed", cb)

    @property
    def thrust_semantics(self) -> ThrustSemantics:
        """What the vehicle does with the thrust field (ArduPilot: from GUID_OPTIONS)."""
        guid = self.hub.params.get("GUID_OPTIONS")
        return thrust_semantics(self.autopilot, None if guid is None else int(guid))
