"""The exit status of every ``hexdob-gcs`` command: one table.

A command's ``run(args)`` returns a member of :class:`ExitCode`, never a bare integer;
the dispatcher (:mod:`hexdob_gcs.cli.main`) maps argparse errors, config errors and
Ctrl-C to the same members. ``tests/unit/app/test_cli_exits.py`` holds every command
to the table, and the README's exit-code lines are :func:`table_text`.
"""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """What a command's exit status means (the value is the status)."""

    #: done
    OK = 0
    #: it ran to its end, but part of its work failed or found nothing (a bench run or
    #: a sweep flight failed, a log without the records asked for)
    INCOMPLETE = 1
    #: bad arguments or input: an option, a mission, a config, a spec, a profile, a key
    #: or a log file; nothing was connected or flown
    BAD_INPUT = 2
    #: no connection: a bad URL, a socket that cannot be opened, no vehicle answered, a
    #: SITL that could not start, the link lost
    NO_CONNECTION = 3
    #: the vehicle refused (a command, with its reason from COMMAND_ACK/STATUSTEXT; a
    #: signing key), or its failsafe would not take over if the app were gone (``check``)
    REFUSED = 4
    #: a flight aborted (failsafe, telemetry lost, geofence) or taken over by a pilot,
    #: another ground station or the vehicle's own failsafe
    ABORTED = 5
    #: Ctrl-C (the vehicle is handed back to its own hold; the log is closed intact)
    INTERRUPTED = 130


#: One line per code, for ``--help`` and the README.
MEANINGS: dict[ExitCode, str] = {
    ExitCode.OK: "done",
    ExitCode.INCOMPLETE: "ran, but part of the work failed or found nothing (bench runs, sweep flights, "
                         "a log without the records asked for)",
    ExitCode.BAD_INPUT: "bad arguments or input (option, mission, config, spec, profile, key or log file); "
                        "nothing connected",
    ExitCode.NO_CONNECTION: "no connection: bad URL, no vehicle answered, the SITL could not start, link lost",
    ExitCode.REFUSED: "the vehicle refused (with its reason), or check: its failsafe would not take over",
    ExitCode.ABORTED: "flight aborted (failsafe, telemetry lost, geofence) or taken over",
    ExitCode.INTERRUPTED: "Ctrl-C: the vehicle handed back to its own hold, the log closed",
}


def table_text() -> str:
    """The table as plain text, one ``code  meaning`` line each (``hexdob-gcs --help``)."""
    return "\n".join(f"  {int(c):>3}  {MEANINGS[c]}" for c in ExitCode)


def for_error(exc: BaseException) -> tuple[ExitCode, str] | None:
    """The code and the words for an error of connecting to or flying a vehicle, in the
    table's terms; None for an exception that is not one of those (a bug: let it raise).

    One mapping for ``fly``, ``check``, ``signing``, the console and the demo: a bad URL,
    no vehicle and a lost link are :attr:`~ExitCode.NO_CONNECTION`, a refusal
    :attr:`~ExitCode.REFUSED`, a bad config or argument :attr:`~ExitCode.BAD_INPUT`, an
    aborted or taken-over flight :attr:`~ExitCode.ABORTED`.
    """
    # the link package loads pymavlink's dialect (0.1 s): only commands that connect pay
    from hexdob_gcs.flight.errors import FlightAborted, TakenOver
    from hexdob_gcs.link.base import CommandDenied, ConnectTimeout, LinkError, UnsupportedUrl
    from hexdob_gcs.link.streamplan import LinkTooSlow
    from hexdob_gcs.schema import ConfigError

    if isinstance(exc, TakenOver):
        return ExitCode.ABORTED, f"taken over: {exc}"
    if isinstance(exc, FlightAborted):
        return ExitCode.ABORTED, f"flight aborted: {exc}"
    if isinstance(exc, UnsupportedUrl):
        return ExitCode.NO_CONNECTION, f"bad URL: {exc}"
    if isinstance(exc, ConnectTimeout):
        return ExitCode.NO_CONNECTION, f"no vehicle: {exc}"
    if isinstance(exc, CommandDenied):
        return ExitCode.REFUSED, f"vehicle refused: {exc}"
    if isinstance(exc, LinkError):
        return ExitCode.NO_CONNECTION, f"link error: {exc}"
    if isinstance(exc, ConfigError):
        return ExitCode.BAD_INPUT, f"config error: {exc}"
    if isinstance(exc, LinkTooSlow):
        return ExitCode.BAD_INPUT, f"link too slow: {exc}"
    if isinstance(exc, ValueError):  # unknown controller, tau below the bound, ...
        return ExitCode.BAD_INPUT, f"bad argument: {exc}"
    return None


def for_start(exc: BaseException) -> tuple[ExitCode, str]:
    """The code and the words for a console's or the demo's backend that could not
    start: :func:`for_error`'s, else a SITL or socket that could not start
    (OSError, RuntimeError, TimeoutError: :attr:`~ExitCode.NO_CONNECTION`, as ``fly
    --sitl`` has it), else :attr:`~ExitCode.INCOMPLETE` with the exception's type."""
    known = for_error(exc)
    if known is not None:
        return known
    if isinstance(exc, OSError | RuntimeError | TimeoutError):
        return ExitCode.NO_CONNECTION, f"could not start: {type(exc).__name__}: {exc}"
    return ExitCode.INCOMPLETE, f"{type(exc).__name__}: {exc}"
