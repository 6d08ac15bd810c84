"""The bundled SITL ↔ FaultProxy ↔ a pymavlink client, over loopback UDP on ephemeral ports.

The client is a real MAVLink endpoint: pymavlink's parser and packer on an asyncio UDP
socket in the test's event loop (the proxy runs there too, so nothing blocks it). It
counts what a ground station counts: messages per source, sequence gaps (lost frames),
and frames its parser rejects (CRC). Every wait is on a received message, with a deadline.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import signal
import socket
import tempfile
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hexdob_gcs.proxy import FaultProxy
from sitl.launcher import SitlProcess

VEHICLE = (1, 1)
AP_DIR = Path("/work/shared/peers/ardupilot")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "tests/integration/proxy" in str(item.fspath):
            item.add_marker(pytest.mark.integration)


class Client(asyncio.DatagramProtocol):
    """A pymavlink ground station on a UDP socket (sends to the proxy's app side)."""

    def __init__(self, system: int = 255, component: int = 190) -> None:
        self.mav: Any = mavlink2.MAVLink(None, system, component)
        self.mav.robust_parsing = True
        self.transport: asyncio.DatagramTransport | None = None
        self.remote: tuple[str, int] | None = None
        self.msgs: list[Any] = []
        self.bad_crc = 0
        self.bad_other = 0
        self.sent = 0
        self.last_seq: dict[tuple[int, int], int] = {}
        self.received: dict[tuple[int, int], int] = {}
        self.lost: dict[tuple[int, int], int] = {}
        self.times_ms: list[int] = []  # time_boot_ms of the vehicle's frames, in arrival order
        self.changed = asyncio.Event()

    def connection_made(self, transport: Any) -> None:
        self.transport = transport
        # a big receive buffer, so a busy machine stalling this loop does not lose frames here
        with contextlib.suppress(OSError):
            transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)

    def datagram_received(self, data: bytes, addr: Any) -> None:
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                if "CRC" in str(getattr(m, "reason", "")):
                    self.bad_crc += 1
                else:
                    self.bad_other += 1
                continue
            self.msgs.append(m)
            src = (m.get_srcSystem(), m.get_srcComponent())
            seq = m.get_seq()
            if src in self.last_seq:
                self.lost[src] = self.lost.get(src, 0) + (seq - self.last_seq[src] - 1) % 256
            self.last_seq[src] = seq
            self.received[src] = self.received.get(src, 0) + 1
            if src == VEHICLE and hasattr(m, "time_boot_ms"):
                self.times_ms.append(int(m.time_boot_ms))
        # a datagram is self-contained (as the SITL parses): a torn frame never eats the next
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        self.changed.set()

    @property
    def frames_seen(self) -> int:
        """Every frame that reached the parser: good ones and ones it rejected by CRC."""
        return len(self.msgs) + self.bad_crc

    def of(self, kind: str) -> list[Any]:
        return [m for m in self.msgs if m.get_type() == kind and (m.get_srcSystem(), m.get_srcComponent()) == VEHICLE]

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None and self.remote is not None
        self.transport.sendto(data, self.remote)

    def send(self, msg: Any) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sent += 1
        self.send_raw(buf)

    def heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(6, 8, 0, 0, 4))

    async def wait_until(self, cond: Callable[[], bool], timeout_s: float = 20.0, what: str = "") -> None:
        async def _wait() -> None:
            while not cond():
                self.changed.clear()
                await self.changed.wait()

        try:
            await asyncio.wait_for(_wait(), timeout_s)
        except TimeoutError:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or cond}") from None

    async def barrier(self, proxy: FaultProxy, timeout_s: float = 20.0, retry_s: float = 0.5) -> None:
        """REQUEST_MESSAGE(HOME_POSITION) until a COMMAND_ACK arrives (resent on loss).

        Done when an ACK newer than the call has arrived and the proxy has read every
        frame this client sent (so a late ACK of an earlier request cannot end it while
        a request is still in the proxy's socket). The SITL answers in order on one
        socket, so everything it sent before the ACK is here too.
        """
        n_acks = len(self.of("COMMAND_ACK"))
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s

        def done() -> bool:
            return len(self.of("COMMAND_ACK")) > n_acks and proxy.stats()["uplink"]["frames_in"] >= self.sent

        while not done():
            if loop.time() > deadline:
                raise AssertionError(f"no COMMAND_ACK within {timeout_s} s")
            self.send(self.mav.command_long_encode(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0))
            with contextlib.suppress(AssertionError):  # no ACK yet: ask again
                await self.wait_until(done, retry_s, "ACK")


@dataclass
class Rig:
    sitl: SitlProcess
    proxy: FaultProxy
    client: Client

    async def barrier(self, timeout_s: float = 20.0, retry_s: float = 0.5) -> None:
        await self.client.barrier(self.proxy, timeout_s, retry_s)

    async def freeze(self) -> tuple[int, int, dict[str, Any]]:
        """Barrier, then stop both directions at once and account for what was forwarded.

        Returns ``(downlink frames sent, uplink frames sent, the SITL's exit counts)``
        once the client has every downlink frame the proxy sent and the SITL has exited.
        """
        await self.barrier()
        self.proxy.blackout(1e6, "both")
        s = self.proxy.stats()
        down, up = int(s["downlink"]["frames_out"]), int(s["uplink"]["frames_out"])
        await self.client.wait_until(lambda: self.client.frames_seen >= down, 20.0,
                                     f"all {down} frames the proxy sent")
        await self.sitl.stop()
        counts = self.sitl.exit_counts()
        assert counts, f"the SITL logged no exit counts (exit code {self.sitl.returncode})"
        return down, up, counts


@pytest.fixture
def rig() -> Callable[..., Any]:
    """``async with rig(profile, seed=1, overrides=None, speed=3.0) as r``: SITL, proxy, client."""

    @contextlib.asynccontextmanager
    async def make(profile: Any = "clean", *, seed: int = 1, overrides: dict[str, Any] | None = None,
                   speed: float = 3.0, sitl_seed: int = 5) -> AsyncIterator[Rig]:
        loop = asyncio.get_running_loop()
        async with SitlProcess(wind="calm", seed=sitl_seed, gcs=False, speed=speed, stop_timeout_s=30.0) as sitl, \
                FaultProxy("udpin:127.0.0.1:0", sitl.client_url, profile, seed=seed, overrides=overrides,
                           stats_interval_s=0) as proxy:
            tr, client = await loop.create_datagram_endpoint(Client, local_addr=("127.0.0.1", 0))
            try:
                client.remote = ("127.0.0.1", int(proxy.app_url.rsplit(":", 1)[1]))
                client.heartbeat()  # the proxy learns the client from its first valid frame
                await proxy.wait_app(10.0)
                await proxy.wait_vehicle(20.0)
                yield Rig(sitl, proxy, client)
            finally:
                tr.close()

    return make


# -- ArduPilot's real SITL over TCP --------------------------------------------------------


def _free_instance() -> int:
    """An ArduPilot instance number whose SERIAL0..2 TCP ports are free now."""
    for n in range(23, 90, 3):
        base = 5760 + 10 * n
        try:
            for port in (base, base + 2, base + 3):
                with socket.socket() as s:
                    s.bind(("127.0.0.1", port))
        except OSError:
            continue
        return n
    raise RuntimeError("no free ArduPilot instance ports")


@pytest.fixture
async def arducopter() -> AsyncIterator[int]:
    """ArduPilot's real Copter SITL (loopback only); yields its SERIAL0 TCP port."""
    binary = AP_DIR / "arducopter"
    if not binary.is_file():
        pytest.skip(f"ArduPilot SITL binary not found at {binary}")
    n = _free_instance()
    work = tempfile.mkdtemp(prefix="hexdob-ap-proxy-")
    env = dict(os.environ, LD_PRELOAD=str(AP_DIR / "lo_bind.so"))
    proc = await asyncio.create_subprocess_exec(
        str(binary), "--model", "hexa", "--speedup", "1", "-I", str(n),
        "--defaults", f"{AP_DIR / 'copter.parm'},{AP_DIR / 'copter-hexa.parm'}", "-w",
        cwd=work, env=env, stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.DEVNULL,
        stderr=asyncio.subprocess.DEVNULL)
    try:
        yield 5760 + 10 * n
    finally:
        if proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
            try:
                await asyncio.wait_for(proc.wait(), 5.0)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                await proc.wait()
        shutil.rmtree(work, ignore_errors=True)


@pytest.fixture
async def client_of() -> AsyncIterator[Callable[..., Any]]:
    """``await client_of(proxy)``: a :class:`Client` that sends to the proxy's app side."""
    made: list[asyncio.DatagramTransport] = []

    async def make(proxy: FaultProxy) -> Client:
        loop = asyncio.get_running_loop()
        tr, client = await loop.create_datagram_endpoint(Client, local_addr=("127.0.0.1", 0))
        made.append(tr)
        client.remote = ("127.0.0.1", int(proxy.app_url.rsplit(":", 1)[1]))
        return client

    yield make
    for tr in made:
        tr.close()
