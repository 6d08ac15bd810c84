"""Keep the telemetry streams an ArduPilot vehicle sends at the rates the app asked for.

ArduPilot streams nothing but HEARTBEAT until asked (SET_MESSAGE_INTERVAL per message),
and another client may change the rates later. The :class:`StreamKeeper` asks for each
stream the app needs once, then checks every :data:`ARDUPILOT_STREAM_CHECK_S` that each
still arrives at :data:`STREAM_RATE_OK` of its rate and asks again only for those that do
not. A stream the vehicle refuses (COMMAND_ACK DENIED, UNSUPPORTED or FAILED: ArduPilot
answers so for a message id it does not have, with a STATUSTEXT "No ap_message for
mavlink id (N)" each time) is never asked for again. The SITL-only stream (the true wind,
DEBUG_VECT) is asked for only when AUTOPILOT_VERSION says the vehicle is the bundled SITL.

Both backends use it; they differ only in how they send one request.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Any

from pymavlink.dialects.v20.common import MAV_CMD_SET_MESSAGE_INTERVAL

from hexdob_gcs.link.flavours import (
    ARDUPILOT_STREAM_CHECK_S,
    STREAM_RATE_OK,
    ardupilot_stream_requests,
)
from hexdob_gcs.link.streamplan import StreamPlan

log = logging.getLogger(__name__)

REFUSED_RESULTS = (2, 3, 4)  # MAV_RESULT DENIED, UNSUPPORTED, FAILED

RequestInterval = Callable[[int, float], Awaitable[int]]
"""``(message id, interval µs) -> MAV_RESULT`` (-1 when no COMMAND_ACK came)."""


class StreamKeeper:
    """Ask for the app's streams once each, then keep them at their rate.

    Parameters
    ----------
    hub
        The link's :class:`~hexdob_gcs.link.hub.TelemetryHub` (message counts, vehicle info).
    request
        Sends one SET_MESSAGE_INTERVAL and returns the vehicle's MAV_RESULT.
    rate_hz
        The fast streams' rate (Hz), read when :meth:`run` starts.
    check_s
        Period of the rate check (s).
    """

    def __init__(self, hub: Any, request: RequestInterval, rate_hz: Callable[[], float],
                 check_s: float = ARDUPILOT_STREAM_CHECK_S) -> None:
        self.hub = hub
        self.check_s = check_s
        self.request = request
        self.rate_hz = rate_hz
        self.wanted: dict[str, tuple[int, float]] = {}  # name -> (message id, interval µs)
        self.refused: dict[str, int] = {}  # name -> MAV_RESULT
        self.requests_sent = 0
        #: streams that fit the link (:mod:`hexdob_gcs.link.streamplan`); None: all at ``rate_hz``
        self.plan: StreamPlan | None = None

    async def _ask(self, name: str, msg_id: int, interval_us: float) -> None:
        self.requests_sent += 1
        result = await self.request(msg_id, interval_us)
        if result in REFUSED_RESULTS:
            self.refused[name] = result
            self.wanted.pop(name, None)
            log.warning("the vehicle refused stream %s (message %d, result %d): not asking again",
                        name, msg_id, result)
        elif result != 0:
            log.debug("stream %s: no answer (%d); asking again at the next check", name, result)

    async def run(self) -> None:
        """Ask for every stream, then check them forever (cancel to stop)."""
        info = self.hub.info
        bundled = bool(info is not None and info.bundled_sitl)
        off: list[tuple[str, int]] = []
        for name, msg_id, us in ardupilot_stream_requests(self.rate_hz(), bundled):
            hz = self.plan.rates_hz.get(name) if self.plan is not None else None
            if hz is not None and hz <= 0.0:
                off.append((name, msg_id))  # not carried by this link: turned off, not kept
                continue
            self.wanted[name] = (msg_id, 1e6 / hz if hz is not None else us)
        for name, msg_id in off:
            await self._ask(name, msg_id, -1.0)
        for name, (msg_id, us) in list(self.wanted.items()):
            await self._ask(name, msg_id, us)
        clock = self.hub.clock
        while True:
            counts0 = dict(self.hub.message_counts)
            t0 = clock()
            await asyncio.sleep(self.check_s)
            dt = clock() - t0
            counts = self.hub.message_counts
            for name, (msg_id, us) in list(self.wanted.items()):
                got_hz = (counts.get(name, 0) - counts0.get(name, 0)) / dt
                if got_hz < STREAM_RATE_OK * 1e6 / us:
                    await self._ask(name, msg_id, us)


#: The bundled SITL's state messages (and its true wind) by name and MAVLink id.
STATE_MESSAGES = {"LOCAL_POSITION_NED": 32, "ATTITUDE_QUATERNION": 31, "HIGHRES_IMU": 105, "DEBUG_VECT": 250}
#: Every stream a plan may set, by name and MAVLink id.
PLAN_MESSAGES = {**STATE_MESSAGES, "ATTITUDE": 30}


async def request_plan(link: Any, plan: StreamPlan) -> list[str]:
    """SET_MESSAGE_INTERVAL for each stream of ``plan`` over ``link``'s ``command_long``
    (both backends): its rate, or off (interval −1) for a stream the link does not carry;
    returns what was refused, one line each. PX4 and the bundled SITL stream without
    asking: this is what lowers them (ArduPilot's :class:`StreamKeeper` takes the plan
    itself)."""
    refused: list[str] = []
    for name, hz in plan.rates_hz.items():
        msg_id = PLAN_MESSAGES.get(name)
        if msg_id is None:
            continue
        try:
            await link.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), 1e6 / hz if hz > 0 else -1.0))
        except Exception as exc:
            refused.append(f"{name}: {exc}")
    return refused


async def request_state_rates(link: Any, rate_hz: float) -> list[str]:
    """SET_MESSAGE_INTERVAL for :data:`STATE_MESSAGES` at ``rate_hz`` over ``link``'s
    ``command_long`` (both backends); returns what was refused, one line each."""
    refused: list[str] = []
    for name, msg_id in STATE_MESSAGES.items():
        try:
            await link.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), 1e6 / rate_hz))
        except Exception as exc:
            refused.append(f"{name}: {exc}")
    return refused
