"""Sans-IO MAVLink forwarding: the vehicle's frames out to other ground stations, theirs in.

Operators fly with QGroundControl or MAVProxy open beside the app. The app holds the
vehicle's link, so it forwards, the way mavlink-router does:

* every frame from the vehicle goes to every endpoint, byte for byte (system and
  component ids, sequence numbers and MAVLink 2 signatures as they came);
* every frame from an endpoint goes to the vehicle, and to the *other* endpoints
  (mavlink-router does the same: two ground stations see each other's heartbeats and
  commands), never back to the endpoint it came from. There is one vehicle, so nothing
  is routed by ``target_system``: everything an endpoint says is for the vehicle;
* the app's own telemetry for the endpoints (:meth:`ForwardRouter.own`: d̂, u_r, u)
  goes to every endpoint, never to the vehicle.

What arrives is cut into frames by :class:`~hexdob_gcs.proxy.framing.FrameSplitter`
(datagram mode for UDP, stream mode for TCP): a frame of a known message id must pass
its CRC; bytes that are no frame (garbage, a bad CRC) are dropped and counted, never
passed on. An endpoint is held to a flood guard, two token buckets (frames/s and
bytes/s, :class:`FloodGuard`): what arrives beyond them is dropped and counted. The
byte bucket is checked on the whole datagram or chunk *before* it is split, so a
flood costs O(1) per datagram, not a parse.

While the app has stopped its own GCS heartbeat on purpose (so ArduPilot's GCS failsafe
sees it gone, :meth:`ForwardRouter.hold_heartbeats_of`), an endpoint's HEARTBEAT from the
same system id is held back too and counted: a QGroundControl speaking as 255 would
otherwise keep that failsafe from acting.

No sockets, no clock, no awaits here: the caller passes ``now`` and the functions that
send (each returns False when it dropped the bytes, e.g. a full TCP buffer).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

from hexdob_gcs.proxy.framing import FrameSplitter

#: Flood guard defaults per endpoint (frames/s, bytes/s) and the burst each bucket holds (s).
FLOOD_FRAMES_PER_S = 2000.0
FLOOD_BYTES_PER_S = 400_000.0
FLOOD_BURST_S = 0.5
MSG_ID_HEARTBEAT = 0

#: A sender: the bytes to send; False when they were dropped (no peer, buffer full).
Sink = Callable[[bytes], bool]


@dataclass(slots=True)
class EndpointCounters:
    """What one endpoint sent and received through the router."""

    frames_in: int = 0  # frames from the endpoint passed on (to the vehicle)
    bytes_in: int = 0
    frames_out: int = 0  # frames handed to the endpoint (vehicle's, other endpoints', the app's)
    bytes_out: int = 0
    dropped_flood_frames: int = 0  # beyond the flood guard
    dropped_flood_bytes: int = 0
    dropped_garbage_bytes: int = 0  # no frame, or a bad CRC
    bad_crc: int = 0
    dropped_out_frames: int = 0  # the endpoint's transport refused them (no peer yet, buffer full)
    held_heartbeats: int = 0  # the endpoint's heartbeats held back while the app's own are stopped

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class TokenBucket:
    """A token bucket: ``rate`` tokens per second, at most ``burst`` stored; starts full."""

    __slots__ = ("rate", "burst", "tokens", "t")

    def __init__(self, rate: float, burst: float) -> None:
        self.rate = float(rate)
        self.burst = float(burst)
        self.tokens = float(burst)
        self.t: float | None = None

    def take(self, n: float, now: float) -> bool:
        """Take ``n`` tokens at time ``now`` (s); False (nothing taken) if there are not enough."""
        t = self.t
        if t is not None and now > t:
            self.tokens = min(self.burst, self.tokens + (now - t) * self.rate)
        if t is None or now > t:
            self.t = now
        if self.tokens >= n:
            self.tokens -= n
            return True
        return False


class FloodGuard:
    """Frames/s and bytes/s token buckets for one endpoint (:data:`FLOOD_FRAMES_PER_S`,
    :data:`FLOOD_BYTES_PER_S`, each holding :data:`FLOOD_BURST_S` worth)."""

    __slots__ = ("frames", "bytes")

    def __init__(self, frames_per_s: float = FLOOD_FRAMES_PER_S, bytes_per_s: float = FLOOD_BYTES_PER_S,
                 burst_s: float = FLOOD_BURST_S) -> None:
        self.frames = TokenBucket(frames_per_s, max(1.0, frames_per_s * burst_s))
        self.bytes = TokenBucket(bytes_per_s, max(280.0, bytes_per_s * burst_s))


class Endpoint:
    """One forward endpoint as the router sees it: a name, a sender, a splitter, a guard
    and its counters."""

    def __init__(self, name: str, send: Sink, *, stream: bool, guard: FloodGuard) -> None:
        self.name = name
        self.send = send
        self.splitter = FrameSplitter(stream=stream)
        self.guard = guard
        self.counters = EndpointCounters()

    def put(self, data: bytes, frames: int) -> None:
        """Hand ``frames`` frames (``data``) to the endpoint, counted."""
        c = self.counters
        if self.send(data):
            c.frames_out += frames
            c.bytes_out += len(data)
        else:
            c.dropped_out_frames += frames


class ForwardRouter:
    """The forwarding rules (module docstring) between one vehicle and its endpoints.

    Parameters
    ----------
    to_vehicle
        Sends bytes to the vehicle (the app's link); its return value is ignored.
    vehicle_stream
        The vehicle's link is a byte stream (TCP, serial), not datagrams.
    """

    def __init__(self, to_vehicle: Callable[[bytes], object], *, vehicle_stream: bool = False) -> None:
        self.to_vehicle = to_vehicle
        self.endpoints: list[Endpoint] = []
        self.vehicle_splitter = FrameSplitter(stream=vehicle_stream)
        self.vehicle_frames = 0
        self.vehicle_garbage_bytes = 0
        self.own_frames = 0
        self._held_system = 0  # 0: nothing held

    def add_endpoint(self, name: str, send: Sink, *, stream: bool = False,
                     guard: FloodGuard | None = None) -> Endpoint:
        ep = Endpoint(name, send, stream=stream, guard=guard or FloodGuard())
        self.endpoints.append(ep)
        return ep

    def hold_heartbeats_of(self, system_id: int) -> None:
        """Hold back endpoints' HEARTBEATs from ``system_id`` (0: hold none)."""
        self._held_system = int(system_id)

    # -- vehicle -> endpoints ---------------------------------------------------------

    def from_vehicle(self, data: bytes) -> None:
        """Bytes from the vehicle: its frames to every endpoint (one send each)."""
        if not self.endpoints:
            return
        sp = self.vehicle_splitter
        garbage0 = sp.stats.garbage_bytes
        frames = [u.data for u in sp.feed(data) if u.is_frame]
        self.vehicle_garbage_bytes += sp.stats.garbage_bytes - garbage0
        if not frames:
            return
        self.vehicle_frames += len(frames)
        out = b"".join(frames)
        for ep in self.endpoints:
            ep.put(out, len(frames))

    # -- endpoint -> vehicle (and the other endpoints) --------------------------------

    def from_endpoint(self, ep: Endpoint, data: bytes, now: float) -> int:
        """Bytes from endpoint ``ep`` at time ``now`` (s): its valid frames within the flood
        guard to the vehicle and the other endpoints. Returns the frames passed on."""
        c = ep.counters
        guard = ep.guard
        if not guard.bytes.take(len(data), now):
            c.dropped_flood_bytes += len(data)
            if ep.splitter.stream:  # the stream lost bytes: start again at the next frame
                ep.splitter.flush()
            return 0
        sp = ep.splitter
        garbage0, bad0 = sp.stats.garbage_bytes, sp.stats.bad_crc
        passed: list[bytes] = []
        held = self._held_system
        for u in sp.feed(data):
            if not u.is_frame:
                continue
            if not guard.frames.take(1, now):
                c.dropped_flood_frames += 1
                continue
            if held and u.msgid == MSG_ID_HEARTBEAT and u.sysid == held:
                c.held_heartbeats += 1
                continue
            passed.append(u.data)
        c.dropped_garbage_bytes += sp.stats.garbage_bytes - garbage0
        c.bad_crc += sp.stats.bad_crc - bad0
        if not passed:
            return 0
        out = b"".join(passed)
        c.frames_in += len(passed)
        c.bytes_in += len(out)
        self.to_vehicle(out)
        for other in self.endpoints:
            if other is not ep:
                other.put(out, len(passed))
        return len(passed)

    # -- the app's own telemetry ------------------------------------------------------

    def own(self, data: bytes, frames: int = 1) -> None:
        """The app's own frames for the endpoints only (never the vehicle)."""
        self.own_frames += frames
        for ep in self.endpoints:
            ep.put(data, frames)

    # -- figures ----------------------------------------------------------------------

    def stats(self) -> dict[str, object]:
        """Counters for a summary: the vehicle's side and one entry per endpoint."""
        return {
            "vehicle_frames": self.vehicle_frames,
            "vehicle_garbage_bytes": self.vehicle_garbage_bytes,
            "own_frames": self.own_frames,
            "endpoints": {ep.name: ep.counters.as_dict() for ep in self.endpoints},
        }


def summary_line(stats: dict[str, object]) -> str:
    """One line for ``fly``'s text summary from :meth:`ForwardRouter.stats` (and its ``note``)."""
    eps = stats.get("endpoints") or {}
    assert isinstance(eps, dict)
    parts = []
    for name, c in eps.items():
        part = (f"{name} out {c['frames_out']} frames ({c['bytes_out'] / 1e3:.0f} kB), "
                f"in {c['frames_in']} ({c['bytes_in'] / 1e3:.1f} kB)")
        extra = []
        if c["dropped_flood_frames"] or c["dropped_flood_bytes"]:
            extra.append(f"flood dropped {c['dropped_flood_frames']} frames + {c['dropped_flood_bytes']} B")
        if c["dropped_garbage_bytes"]:
            extra.append(f"garbage {c['dropped_garbage_bytes']} B")
        if c["dropped_out_frames"]:
            extra.append(f"unsent {c['dropped_out_frames']}")
        if c["held_heartbeats"]:
            extra.append(f"held heartbeats {c['held_heartbeats']}")
        parts.append(part + (f" [{'; '.join(extra)}]" if extra else ""))
    note = stats.get("note")
    return "forward: " + ("; ".join(parts) if parts else "no endpoints") + (f" ({note})" if note else "")
