"""Handing the vehicle back to its own hold when the app decides to stop.

One procedure, :func:`hand_back`, for every way the app stops flying on its own
decision: the user quits (Ctrl-C, ``q``), a step or the control loop fails, telemetry is
lost. The vehicle is never left in the app's mode (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS,
where it would level and drift with the wind once the targets stop):

1. command the vehicle's own position hold while the app's targets still stream: PX4
   Hold; ArduPilot BRAKE (:func:`hold_modes` says why not LOITER; it refuses without a
   good position estimate: then LAND);
   ``prefer="land"`` asks for LAND at once;
2. wait for a heartbeat that shows it; confirmed, the app stops streaming;
3. not confirmed (the link is gone one way or both): the app stops its heartbeat, so
   ArduPilot's GCS failsafe sees it gone (``FS_GCS_TIMEOUT``), and keeps its hold stream
   until the vehicle's failsafe has taken over, within ``failsafe_wait_s``; PX4's
   offboard-loss failsafe needs the stream to stop, so there it stops at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hexdob_gcs.link.base import CommandDenied, LinkError, VehicleLink
from hexdob_gcs.link.flavours import flight_mode_name
from hexdob_gcs.types import Autopilot, FlightMode, Heartbeat, LandedState

log = logging.getLogger(__name__)

#: The app's own modes: the vehicle follows the app's targets there (ArduPilot
#: GUIDED_NOGPS is OFFBOARD in the app's words).
APP_MODES = (FlightMode.OFFBOARD, FlightMode.GUIDED)
#: Wall time to wait for a heartbeat that shows the commanded mode (s).
CONFIRM_S = 3.0
#: Wall time to keep the hold stream for the vehicle's failsafe when nothing is confirmed
#: and the vehicle does not say how long it waits (s).
FAILSAFE_WAIT_S = 10.0


@dataclass
class HandBack:
    """What :func:`hand_back` did: ``mode`` the vehicle is in after it (its own words),
    ``confirmed`` whether a heartbeat showed it, ``how`` one line for the operator."""

    mode: str
    confirmed: bool
    how: str


async def _heartbeat_where(link: VehicleLink, pred: Callable[[Heartbeat], bool], timeout_s: float) -> bool:
    """Wait (wall s) for a heartbeat satisfying ``pred``; True at once if the latest does."""
    hb = link.heartbeat
    if hb is not None and pred(hb):
        return True
    fut: asyncio.Future[bool] = asyncio.get_running_loop().create_future()

    def on_event(event: Any) -> None:
        if isinstance(event, Heartbeat) and not fut.done() and pred(event):
            fut.set_result(True)

    remove = link.add_listener(on_event)
    try:
        return await asyncio.wait_for(fut, timeout_s)
    except TimeoutError:
        return False
    finally:
        remove()


def _name(link: VehicleLink, mode: FlightMode) -> str:
    """A mode as the vehicle's own autopilot names it (ArduPilot: LOITER, not HOLD)."""
    return flight_mode_name(link.autopilot, mode)


def hold_modes(autopilot: Autopilot, prefer: str) -> tuple[FlightMode, ...]:
    """The modes to try, in order: the vehicle's own hold, then LAND.

    ArduPilot's hold is BRAKE, not LOITER: LOITER climbs or descends with the pilot's
    throttle, and with no pilot at the sticks (RC throttle at its minimum, as in its SITL)
    it descended 10 m to the ground within 5 s of a Ctrl-C; BRAKE stops and holds position
    and height on its own (a pilot takes over with the mode switch). Both need a position
    estimate: without one ArduPilot refuses, and LAND follows.
    """
    if prefer == "land":
        return (FlightMode.LAND,)
    hold = FlightMode.BRAKE if autopilot is Autopilot.ARDUPILOT else FlightMode.HOLD
    return (hold, FlightMode.LAND)


async def hand_back(link: VehicleLink, *, prefer: str = "hold", reason: str = "",
                    request_mode: Callable[[FlightMode], None] | None = None,
                    stop_stream: Callable[[str], None] | None = None,
                    confirm_s: float = CONFIRM_S, command_s: float = CONFIRM_S + 2.0,
                    failsafe_wait_s: float | None = None) -> HandBack:
    """Put the vehicle in its own hold (or LAND) before the app stops (see the module doc).

    Parameters
    ----------
    link
        The vehicle's link; the app's targets must still be streaming (the control loop).
    prefer
        ``"hold"`` (the vehicle's position hold, LAND when refused) or ``"land"``.
    reason
        Why the app stops, for the log.
    request_mode
        Told each mode before it is asked for (so the caller does not take the change for
        a pilot's take-over).
    stop_stream
        Stops the app's target stream (called with a reason) once the vehicle has its own
        mode, or when only its failsafe can take over.
    confirm_s
        Wall time to wait for each mode's heartbeat (s).
    command_s
        Wall time to wait for each mode command's answer (s); its retries end with it, so
        a command sent into a dead link cannot arrive late and override the failsafe.
    failsafe_wait_s
        Unconfirmed: how long (wall s) to keep streaming for the vehicle's GCS failsafe
        (ArduPilot; default :data:`FAILSAFE_WAIT_S`).
    """
    status = link.snapshot.status
    if not status.armed or status.landed_state is LandedState.ON_GROUND:
        return HandBack(_name(link, status.mode), True, "on the ground: nothing to hand over")
    why = f" ({reason})" if reason else ""
    for fm in hold_modes(link.autopilot, prefer):
        if request_mode is not None:
            request_mode(fm)
        try:
            await asyncio.wait_for(link.set_mode(fm), command_s)
        except CommandDenied as exc:
            if exc.result < 0:  # no COMMAND_ACK at all: the link is gone, not a refusal
                log.warning("no answer to %s: %s", _name(link, fm), exc)
                break
            log.warning("the vehicle refused %s: %s", _name(link, fm), exc)
            continue
        except (LinkError, TimeoutError) as exc:
            log.warning("could not command %s: %s", _name(link, fm), exc)
            break  # no answer: the link is gone; a second mode would not get through either
        def shows(hb: Heartbeat, fm: FlightMode = fm) -> bool:
            return hb.mode is fm or not hb.armed

        if await _heartbeat_where(link, shows, confirm_s):
            if stop_stream is not None:
                stop_stream(f"handed over to the vehicle's {_name(link, fm)}{why}")
            mode = _name(link, link.heartbeat.mode if link.heartbeat is not None else fm)
            log.info("vehicle handed over to its own %s%s", mode, why)
            return HandBack(mode, True, f"the vehicle is in its own {mode}")
    return await _leave_to_failsafe(link, why, stop_stream, failsafe_wait_s)


async def _leave_to_failsafe(link: VehicleLink, why: str, stop_stream: Callable[[str], None] | None,
                             failsafe_wait_s: float | None) -> HandBack:
    """Nothing confirmed: make the vehicle's own failsafe see the app gone, and wait for it."""
    suspended = link.suspend_heartbeat(True)
    if link.autopilot is not Autopilot.ARDUPILOT or not suspended:
        # PX4's offboard-loss failsafe acts when the targets stop: stop them now
        if stop_stream is not None:
            stop_stream(f"no hold confirmed: left to the vehicle's offboard-loss failsafe{why}")
        return HandBack(_name(link, link.snapshot.status.mode), False,
                        "no hold confirmed: the target stream stopped for the vehicle's own failsafe")
    wait_s = FAILSAFE_WAIT_S if failsafe_wait_s is None or not math.isfinite(failsafe_wait_s) else failsafe_wait_s
    log.warning("no hold confirmed%s: the app's heartbeat stopped, its hold stream goes on for up to %.1f s "
                "until the vehicle's GCS failsafe takes over", why, wait_s)
    t0 = time.monotonic()
    took = await _heartbeat_where(link, lambda hb: hb.mode not in APP_MODES or not hb.armed, wait_s)
    if stop_stream is not None:
        stop_stream(f"left to the vehicle's GCS failsafe{why}")
    mode = _name(link, link.snapshot.status.mode)
    if took:
        return HandBack(mode, False, f"the vehicle's failsafe took over ({mode}) "
                                     f"{time.monotonic() - t0:.1f} s after the app's heartbeat stopped")
    return HandBack(mode, False, f"no heartbeat showed the vehicle's failsafe within {wait_s:.0f} s; "
                                 "the app's heartbeat and targets have stopped")


def spawn(coro: Any, keep: set[asyncio.Task[Any]]) -> asyncio.Task[Any]:
    """Run ``coro`` as a task kept in ``keep`` until it ends (its errors logged)."""
    task = asyncio.get_running_loop().create_task(coro)
    keep.add(task)

    def done(t: asyncio.Task[Any]) -> None:
        keep.discard(t)
        if not t.cancelled() and t.exception() is not None:
            with contextlib.suppress(Exception):
                log.error("hand-over failed: %r", t.exception())

    task.add_done_callback(done)
    return task
