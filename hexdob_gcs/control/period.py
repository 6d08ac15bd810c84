"""One control period: what the loop sends for a state, decided once.

The control loop (:meth:`hexdob_gcs.flight.loop.ControlLoop._period`, over MAVLink) and
the in-process engine (:mod:`hexdob_gcs.bench.engine`) both fly a period through
:func:`control_period`, so an engine flight and a MAVLink flight cannot decide a period
differently::

    state not finite      -> BAD_STATE         a level hold if engaged, else the level
                                               idle target; from the last finite state
    not engaged           -> IDLE              the level idle target (a hold when the
                                               caller knows the vehicle is airborne)
    update raises         -> CONTROLLER_ERROR  a level hold from this state
    its target fails the  -> INVALID_TARGET    a level hold from this state
    caller's check
    otherwise             -> SEND              the controller's target

What a fallback target is made of (``hold_level``, the idle thrust, the heading) and
how a target is sent are the caller's; so are the time step (:func:`period_dt` gives
the rule both use) and the checks themselves (finite state, valid target: the loop's
``state_is_finite`` and ``target_problem``), passed in as plain values and a function.

Pure: no clock, no I/O; the standard library only.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from typing import NamedTuple

from hexdob_gcs.types import AttitudeTarget, ControlDiagnostics, Setpoint, VehicleState

__all__ = [
    "DT_MAX_PERIODS",
    "DT_MIN_PERIODS",
    "Fallback",
    "Outcome",
    "Period",
    "control_period",
    "period_dt",
]

DT_MIN_PERIODS = 0.25
"""The time step given to the controller is at least this many periods."""
DT_MAX_PERIODS = 10.0
"""... and at most this many (a gap of the stream is not integrated as one long step)."""


class Outcome(enum.IntEnum):
    """How a period ended (see the module docstring)."""

    SEND = 0
    IDLE = 1
    BAD_STATE = 2
    CONTROLLER_ERROR = 3
    INVALID_TARGET = 4


class Fallback(enum.IntEnum):
    """What is sent instead of a controller target."""

    HOLD = 0
    """``controller.hold_level(fallback_from)``: level, hover thrust."""
    IDLE = 1
    """The level idle target at ``fallback_from``'s heading (the setpoint's without one),
    unless the caller knows the vehicle is airborne: then a hold as well."""


class Period(NamedTuple):
    """The decision of one period.

    Attributes
    ----------
    outcome
        How the period ended.
    target
        The controller's target (``SEND``; also ``INVALID_TARGET``: the rejected one),
        else ``None``.
    diag
        The controller's diagnostics when it ran (``SEND``, ``INVALID_TARGET``), else ``None``.
    problem
        ``CONTROLLER_ERROR``: ``repr`` of the exception; ``INVALID_TARGET``: the check's
        reason; else ``None``.
    fallback
        What to send instead (``None`` for ``SEND``).
    fallback_from
        The state the fallback is built from: this state, or for ``BAD_STATE`` the last
        finite one (``None`` when there was none).
    """

    outcome: Outcome
    target: AttitudeTarget | None
    diag: ControlDiagnostics | None
    problem: str | None
    fallback: Fallback | None
    fallback_from: VehicleState | None


def period_dt(t_s: float, last_t_s: float, period_s: float) -> float:
    """The controller's time step (s) for a state at vehicle time ``t_s`` (s).

    ``t_s - last_t_s`` (``period_s`` when there is no last state: ``last_t_s`` not
    finite), kept within [:data:`DT_MIN_PERIODS`, :data:`DT_MAX_PERIODS`] periods of
    ``period_s`` (s).
    """
    dt = t_s - last_t_s if math.isfinite(last_t_s) else period_s
    return min(max(dt, DT_MIN_PERIODS * period_s), DT_MAX_PERIODS * period_s)


def control_period(
    update: Callable[[float, VehicleState, Setpoint], tuple[AttitudeTarget, ControlDiagnostics]],
    state: VehicleState,
    setpoint: Setpoint,
    dt_s: float,
    *,
    state_ok: bool,
    engaged: bool,
    last_state: VehicleState | None,
    check: Callable[[AttitudeTarget], str | None],
) -> Period:
    """Decide one period (see the module docstring).

    Parameters
    ----------
    update
        The controller's ``update(dt_s, state, setpoint) -> (target, diagnostics)``; it
        runs only on a finite state while engaged.
    state
        The state of this period (NED position m, velocity m/s, attitude ``[w, x, y, z]``,
        FRD rates rad/s, NED acceleration m/s²; vehicle time s).
    setpoint
        What the controller flies to this period.
    dt_s
        Time step given to ``update`` (s): :func:`period_dt`.
    state_ok
        Every number of ``state`` is finite.
    engaged
        The controller flies (else the loop streams its idle target).
    last_state
        The last finite state before this one, for a fallback from a bad state.
    check
        Why a target must not be sent, or ``None`` when it may.

    Returns
    -------
    Period
        The outcome, the target to send (``SEND``) or what to send instead.
    """
    if not state_ok:
        return Period(Outcome.BAD_STATE, None, None, None,
                      Fallback.HOLD if engaged else Fallback.IDLE, last_state)
    if not engaged:
        return Period(Outcome.IDLE, None, None, None, Fallback.IDLE, state)
    try:
        target, diag = update(dt_s, state, setpoint)
    except Exception as exc:  # the period must go on: a level hold instead
        return Period(Outcome.CONTROLLER_ERROR, None, None, repr(exc), Fallback.HOLD, state)
    problem = check(target)
    if problem is not None:
        return Period(Outcome.INVALID_TARGET, target, diag, problem, Fallback.HOLD, state)
    return Period(Outcome.SEND, target, diag, None, None, state)
