"""A flight's forward endpoints (``fly --forward URL``): opened before anything flies, the
app's d̂, u_r and u published to them, closed with the flight.

The endpoints get the vehicle's traffic as it is (:mod:`hexdob_gcs.link.forward`), and
the app's own figures at :data:`TELEMETRY_HZ` (loop time of the vehicle), from the app's
own system and component id (the link's, 245/190 by default; 255 where the app took
ArduPilot's GCS id), in the ``.tlog``'s names:

=================  ======================================  =====================
message            name                                    content
=================  ======================================  =====================
DEBUG_VECT         ``DHAT``, ``U_R``, ``U``                NED x, y (m/s²), z = 0
NAMED_VALUE_FLOAT  ``DHAT_N``, ``DHAT_E``, ``UR_N``,       the same, one value
                   ``UR_E``, ``U_N``, ``U_E``              each (graphs)
NAMED_VALUE_FLOAT  ``DOB_ON``                              1 when the DOB acts
=================  ======================================  =====================

MAVProxy: ``graph NAMED_VALUE_FLOAT[DHAT_N].value NAMED_VALUE_FLOAT[DHAT_E].value``;
QGroundControl: its MAVLink inspector, the app's system id.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import AsyncIterator, Sequence
from typing import Any

from hexdob_gcs.flight.loopstats import LoopSample
from hexdob_gcs.link.codec import MavCodec
from hexdob_gcs.link.forward_io import Forwarder

#: How often the app's own figures go to the endpoints (Hz, on the vehicle's clock).
TELEMETRY_HZ = 10.0


class ForwardTelemetry:
    """A loop sample listener: d̂, u_r, u to the forwarder every 1/:data:`TELEMETRY_HZ` s of
    vehicle time (packing about 10 small messages, about 40 µs, once per 100 ms)."""

    def __init__(self, forwarder: Forwarder, link: Any, rate_hz: float = TELEMETRY_HZ) -> None:
        self.forwarder = forwarder
        self.link = link
        self.period_s = 1.0 / rate_hz
        self.codec = MavCodec(link.source_system or 245, getattr(getattr(link, "codec", None),
                                                                  "source_component", 190))
        self._next_t = -math.inf
        self.sent = 0

    def __call__(self, s: LoopSample) -> None:
        d = s.diag
        if d is None or not math.isfinite(s.t_s):
            return
        if s.t_s < self._next_t - 2.0 * self.period_s:  # the vehicle's clock went back (a reboot)
            self._next_t = -math.inf
        if s.t_s < self._next_t:
            return
        self._next_t = max(self._next_t, s.t_s - self.period_s) + self.period_s
        mav = self.codec.mav
        own = self.link.source_system
        if own and own != mav.srcSystem:  # the app adopted the vehicle's GCS id
            mav.srcSystem = own
        t_us = int(s.t_s * 1e6)
        t_ms = (t_us // 1000) & 0xFFFFFFFF
        pack = self.codec.pack
        out = [pack(mav.debug_vect_encode(name.encode(), t_us, float(v[0]), float(v[1]), 0.0))
               for name, v in (("DHAT", d.d_hat_m_s2), ("U_R", d.u_r_m_s2), ("U", d.u_m_s2))]
        for name, v in (("DHAT_N", d.d_hat_m_s2[0]), ("DHAT_E", d.d_hat_m_s2[1]), ("UR_N", d.u_r_m_s2[0]),
                        ("UR_E", d.u_r_m_s2[1]), ("U_N", d.u_m_s2[0]), ("U_E", d.u_m_s2[1]),
                        ("DOB_ON", 1.0 if d.dob_enabled else 0.0)):
            if math.isfinite(v):
                out.append(pack(mav.named_value_float_encode(t_ms, name.encode(), float(v))))
        self.forwarder.send_own(b"".join(out), len(out))
        self.sent += 1


@contextlib.asynccontextmanager
async def forwarding(link: Any, urls: Sequence[str]) -> AsyncIterator[Forwarder | None]:
    """The forward endpoints of ``urls`` on ``link`` (None for none), open inside the block.

    Raises :class:`~hexdob_gcs.link.base.LinkError` naming an endpoint that cannot be opened
    or a backend that cannot forward, before the block runs.
    """
    if not urls:
        yield None
        return
    fwd = Forwarder(urls)
    try:
        fwd.attach(link)
        await fwd.open()
        yield fwd
    finally:
        await fwd.close()
