"""What the vehicle does on its own when the app is gone: read, judged, and set if asked.

An offboard app will stop one day (the laptop sleeps, the process is killed, the radio
drops for good). What the vehicle does then is decided by its own parameters, so the app
reads them before it takes control and says, in the autopilot's words, what will happen
in two cases:

*the app's targets stop* (the app is alive but stops streaming)
    PX4: after ``COM_OF_LOSS_T`` the offboard-loss failsafe runs ``COM_OBL_RC_ACT``.
    ArduPilot: after ``GUID_TIMEOUT`` GUIDED_NOGPS levels and holds its climb rate: it
    drifts with the wind. The app never lets this happen on purpose: when it decides to
    stop it first commands the vehicle's own hold (:mod:`hexdob_gcs.flight.handover`).
*the app is gone or the link is lost* (no heartbeat, no targets)
    PX4: the offboard-loss failsafe as above (and ``NAV_DLL_ACT`` after ``COM_DL_LOSS_T``).
    ArduPilot: only the GCS failsafe can act: ``FS_GCS_ENABLE`` after ``FS_GCS_TIMEOUT``,
    and it counts heartbeats only from the GCS id (``MAV_GCS_SYSID`` .. ``MAV_GCS_SYSID_HI``;
    ``SYSID_MYGCS`` in older firmware): a vehicle whose GCS id is not the app's never
    notices that the app is gone.

The judgement (:func:`assess`) is pure: parameter values in, a :class:`FailsafeReport`
out (what happens, whether it is safe, and the exact parameters to set when it is not).
:func:`read_failsafe_params` reads them over a link, :func:`configure_failsafe` writes
the fixes, reads them back and says what it changed.

Why these values (:func:`assess` asks for them, ``--configure-failsafe`` sets them):

- ArduPilot ``FS_GCS_ENABLE`` = 1 (RTL; LAND when RTL cannot run) where it is 0; any
  action the user chose that holds, returns or lands is kept.
- ArduPilot ``FS_GCS_TIMEOUT`` < ``GUID_TIMEOUT`` (2 s, ArduPilot's minimum, against 3 s):
  the failsafe then acts while the vehicle still flies the app's last attitude target,
  which leans into the wind, instead of after it has levelled and started to drift (with
  the defaults, 5 s against 3 s, the vehicle drifted 35 m before RTL turned it back). The
  app sends its heartbeat at least every 0.25 s of the vehicle's time, so a lost packet or
  two cannot trip it.
- ArduPilot ``MAV_GCS_SYSID``: the app speaks as the vehicle's GCS id by default; with an
  explicit ``--source-system`` the vehicle's id is set to the app's.
- PX4 ``COM_OF_LOSS_T`` within (0, 5] s (1 s is PX4's default; the app's own watchdog
  follows it up to 5 s) and ``COM_OBL_RC_ACT`` one
  that holds, returns or lands (5 Hold where it is not: PX4's own position hold).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from hexdob_gcs.link.base import CommandDenied
from hexdob_gcs.types import Autopilot

#: ArduPilot FS_GCS_ENABLE: what the GCS failsafe does (ArduCopter 4.x).
ARDUPILOT_GCS_ACTIONS = {
    0: "nothing (disabled)",
    1: "RTL (LAND where RTL cannot run)",
    2: "RTL (continues a mission only in AUTO)",
    3: "SmartRTL, else RTL",
    4: "SmartRTL, else LAND",
    5: "LAND",
    6: "the mission's DO_LAND_START, else RTL",
    7: "BRAKE, else LAND",
}
#: PX4 COM_OBL_RC_ACT: the offboard-loss action.
PX4_OBL_ACTIONS = {
    0: "Position mode",
    1: "Altitude mode",
    2: "Manual (stabilized)",
    3: "Return",
    4: "Land",
    5: "Hold",
    6: "Terminate (motors off: it falls)",
    7: "Disarm (it falls)",
}
#: PX4 NAV_DLL_ACT: the data-link-loss action.
PX4_DLL_ACTIONS = {0: "nothing (disabled)", 1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm"}

#: COM_OBL_RC_ACT values that keep the vehicle where it is or bring it down or home.
PX4_SAFE_OBL = (0, 3, 4, 5)
#: FS_OPTIONS bit 3: continue landing on any failsafe (harmless here); bit 1 continue in AUTO;
#: bit 4 continue in pilot-controlled modes: none applies to GUIDED_NOGPS, an autopilot mode.
ARDUPILOT_FS_OPTIONS_MAX = 0xFFFF

#: What --configure-failsafe sets, and the bounds the check holds.
ARDUPILOT_FS_GCS_TIMEOUT_S = 2.0  # its minimum (range 2..120 s)
ARDUPILOT_GCS_ACTION = 1  # RTL
PX4_OF_LOSS_MAX_S = 5.0  # the app's own watchdog stop follows it up to 5 s
PX4_OBL_ACTION = 5  # Hold

ARDUPILOT_PARAMS = ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_OPTIONS", "GUID_TIMEOUT", "FENCE_ENABLE",
                    "FENCE_ACTION", "FENCE_RADIUS")
#: the GCS id: this firmware's names first, then the older one
ARDUPILOT_GCS_ID_PARAMS = ("MAV_GCS_SYSID", "SYSID_MYGCS")
ARDUPILOT_GCS_ID_HI = "MAV_GCS_SYSID_HI"
PX4_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "NAV_RCL_ACT", "NAV_DLL_ACT", "COM_DL_LOSS_T")
#: PX4 NAV_RCL_ACT: the RC-loss action, which PX4 runs instead of a pilot mode it cannot
#: fly without RC (measured on PX4 v1.18's SITL, no RC, COM_OBL_RC_ACT = 0: AUTO.RTL 1.8 s
#: after the app was killed, 3.0 m from where it was, landed at home)
PX4_RCL_ACTIONS = {0: "nothing (disabled)", 1: "Hold", 2: "Return", 3: "Land", 4: "Return", 5: "Terminate",
                   6: "Disarm"}
PX4_SAFE_RCL = (1, 2, 3, 4)
#: optional: informative only, never a reason to refuse
OPTIONAL_PARAMS = frozenset({"FENCE_ENABLE", "FENCE_ACTION", "FENCE_RADIUS", "NAV_DLL_ACT", "COM_DL_LOSS_T",
                             ARDUPILOT_GCS_ID_HI, "FS_OPTIONS"})

#: each parameter's sane range (a value outside it is reported, never guessed at)
RANGES: dict[str, tuple[float, float]] = {
    "FS_GCS_ENABLE": (0, 7), "FS_GCS_TIMEOUT": (2, 120), "FS_OPTIONS": (0, ARDUPILOT_FS_OPTIONS_MAX),
    "GUID_TIMEOUT": (0.1, 60), "MAV_GCS_SYSID": (1, 255), "SYSID_MYGCS": (1, 255),
    ARDUPILOT_GCS_ID_HI: (0, 255), "FENCE_ENABLE": (0, 3), "FENCE_ACTION": (0, 7), "FENCE_RADIUS": (0, 10000),
    "COM_OF_LOSS_T": (0, 60), "COM_OBL_RC_ACT": (0, 7), "NAV_DLL_ACT": (0, 6), "COM_DL_LOSS_T": (0, 300),
    "NAV_RCL_ACT": (0, 6),
}


@dataclass(frozen=True)
class FailsafeFix:
    """One parameter to set, and why."""

    name: str
    value: float
    was: float | None
    why: str


@dataclass
class FailsafeReport:
    """What the vehicle does on its own, and whether the app may take control.

    ``safe`` is True when, with the app gone, the vehicle's own failsafe holds, returns or
    lands it soon enough; ``fixes`` then is empty. ``problems`` says why not, in words
    naming the parameters; ``unreadable`` the parameters that could not be read or were
    out of range (the check refuses rather than guess).
    """

    autopilot: str
    own_system_id: int
    targets_stop: str = ""
    app_gone: str = ""
    link_lost: str = ""
    safe: bool = False
    problems: list[str] = field(default_factory=list)
    fixes: list[FailsafeFix] = field(default_factory=list)
    unreadable: list[str] = field(default_factory=list)
    params: dict[str, float | None] = field(default_factory=dict)
    #: the failsafe's delay after the app is gone (s), and which parameter gives it
    takeover_s: float | None = None
    takeover_param: str = ""
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def fix_text(self) -> str:
        """The parameters to set, as ``NAME=VALUE`` words (for a command line or a GCS)."""
        return " ".join(f"{f.name}={f.value:g}" for f in self.fixes)

    def text(self) -> str:
        """The check's answer for a person, several lines."""
        lines = [f"failsafe check ({self.autopilot}, the app as MAVLink system {self.own_system_id}):"]
        lines.append(f"  if the app's targets stop: {self.targets_stop}")
        lines.append(f"  if the app is gone:        {self.app_gone}")
        lines.append(f"  if the link is lost:       {self.link_lost}")
        lines += [f"  note: {n}" for n in self.notes]
        if self.safe:
            lines.append("  verdict: SAFE: the vehicle's own failsafe takes over when the app is gone")
            return "\n".join(lines)
        lines.append("  verdict: UNSAFE: " + "; ".join(self.problems))
        if self.fixes:
            lines.append("  set: " + self.fix_text() + "  (or fly with --configure-failsafe, which sets them)")
            lines += [f"    {f.name}={f.value:g} (now {_fmt(f.was)}): {f.why}" for f in self.fixes]
        return "\n".join(lines)


def _fmt(v: float | None) -> str:
    return "not reported" if v is None else f"{v:g}"


def _bad_values(params: Mapping[str, float | None], names: tuple[str, ...]) -> list[str]:
    out = []
    for n in names:
        v = params.get(n)
        if v is None:
            if n not in OPTIONAL_PARAMS:
                out.append(f"{n} not reported by the vehicle (or the read timed out)")
            continue
        lo, hi = RANGES.get(n, (-math.inf, math.inf))
        if not math.isfinite(v) or not lo <= v <= hi:
            out.append(f"{n} = {v:g} is out of its range [{lo:g}, {hi:g}]")
    return out


def assess(autopilot: Autopilot, params: Mapping[str, float | None], own_system_id: int) -> FailsafeReport:
    """Judge the vehicle's failsafe parameters (pure).

    Parameters
    ----------
    autopilot
        The vehicle's flavour; :attr:`Autopilot.GENERIC` is never safe (nothing to read).
    params
        Parameter name -> value (None: not reported or not read in time).
    own_system_id
        The app's MAVLink system id (its heartbeats' source).
    """
    if autopilot is Autopilot.ARDUPILOT:
        return _assess_ardupilot(params, own_system_id)
    if autopilot is Autopilot.PX4:
        return _assess_px4(params, own_system_id)
    rep = FailsafeReport(autopilot.value, own_system_id, "unknown", "unknown", "unknown")
    rep.problems.append("the autopilot is neither PX4 nor ArduPilot: its failsafe cannot be read")
    return rep


def _ardupilot_gcs_id(params: Mapping[str, float | None]) -> tuple[str, float | None]:
    for n in ARDUPILOT_GCS_ID_PARAMS:
        if params.get(n) is not None:
            return n, params[n]
    return ARDUPILOT_GCS_ID_PARAMS[0], None


def _assess_ardupilot(params: Mapping[str, float | None], own: int) -> FailsafeReport:
    id_name, gcs_id = _ardupilot_gcs_id(params)
    rep = FailsafeReport("ardupilot", own, params={k: params.get(k) for k in (*ARDUPILOT_PARAMS, id_name,
                                                                               ARDUPILOT_GCS_ID_HI)})
    rep.unreadable = _bad_values(params, (*ARDUPILOT_PARAMS, id_name, ARDUPILOT_GCS_ID_HI))
    guid = params.get("GUID_TIMEOUT")
    rep.targets_stop = (f"GUIDED_NOGPS flies the last target for GUID_TIMEOUT = {_fmt(guid)} s, then levels and "
                        "drifts with the wind; the app commands BRAKE (or LAND) itself before it stops")
    if rep.unreadable:
        rep.app_gone = rep.link_lost = "unknown: " + "; ".join(rep.unreadable)
        rep.problems.append("cannot tell what the vehicle does: " + "; ".join(rep.unreadable))
        return rep
    assert guid is not None
    enable = int(params["FS_GCS_ENABLE"] or 0)
    timeout = float(params["FS_GCS_TIMEOUT"] or 0.0)
    assert gcs_id is not None
    hi = params.get(ARDUPILOT_GCS_ID_HI) or 0.0
    lo_id, hi_id = int(gcs_id), max(int(gcs_id), int(hi))
    sees_app = lo_id <= own <= hi_id
    ids = f"{id_name} = {lo_id}" + (f"..{ARDUPILOT_GCS_ID_HI} = {hi_id}" if hi_id > lo_id else "")
    fence = ""
    if params.get("FENCE_ENABLE") and params.get("FENCE_RADIUS"):
        fence = f" until the fence ({params['FENCE_RADIUS']:g} m, FENCE_ACTION = {_fmt(params.get('FENCE_ACTION'))})"
    drift = f"stays in GUIDED_NOGPS: levels after {guid:g} s and drifts downwind{fence}"
    if enable == 0:
        rep.app_gone = f"{drift} (FS_GCS_ENABLE = 0: no GCS failsafe)"
        rep.problems.append("FS_GCS_ENABLE = 0: nothing takes over when the app is gone")
        rep.fixes.append(FailsafeFix("FS_GCS_ENABLE", ARDUPILOT_GCS_ACTION, 0.0,
                                     "the GCS failsafe: RTL (LAND where RTL cannot run) when the app's heartbeat stops"))
    elif not sees_app:
        rep.app_gone = (f"{drift} (its GCS failsafe counts heartbeats only from {ids}; the app is system {own}, "
                        "so it never notices the app is gone)")
        rep.problems.append(f"{ids} is not the app's system id {own}")
    else:
        rep.app_gone = f"GCS failsafe after FS_GCS_TIMEOUT = {timeout:g} s: {ARDUPILOT_GCS_ACTIONS[enable]}"
        rep.takeover_s, rep.takeover_param = timeout, "FS_GCS_TIMEOUT"
    if not sees_app:
        rep.fixes.append(FailsafeFix(id_name, float(own), float(lo_id),
                                     f"the vehicle's GCS id must be the app's ({own}) for its GCS failsafe to see "
                                     f"the app (or fly with --source-system {lo_id})"))
    if enable != 0 and sees_app and timeout >= guid:
        rep.app_gone += (f", but only {timeout - guid:g} s after GUID_TIMEOUT = {guid:g} s has levelled it: "
                         "it drifts downwind meanwhile")
        rep.problems.append(f"FS_GCS_TIMEOUT = {timeout:g} s is not shorter than GUID_TIMEOUT = {guid:g} s")
    if timeout >= guid:
        want = ARDUPILOT_FS_GCS_TIMEOUT_S
        if want < guid:
            rep.fixes.append(FailsafeFix("FS_GCS_TIMEOUT", want, timeout,
                                         f"act while the vehicle still flies the app's last target (before "
                                         f"GUID_TIMEOUT = {guid:g} s levels it); {want:g} s is ArduPilot's minimum"))
        else:
            rep.fixes.append(FailsafeFix("GUID_TIMEOUT", want + 1.0, guid,
                                         "keep the app's last target until the GCS failsafe acts"))
    rep.link_lost = rep.app_gone
    if enable != 0 and sees_app:
        rep.notes.append(f"after the app hands over to BRAKE and exits, the GCS failsafe goes on to "
                         f"{ARDUPILOT_GCS_ACTIONS[enable]} (BRAKE is not a pilot's mode)")
    rep.safe = not rep.problems
    if rep.safe:
        rep.fixes.clear()
    return rep


def _assess_px4(params: Mapping[str, float | None], own: int) -> FailsafeReport:
    rep = FailsafeReport("px4", own, params={k: params.get(k) for k in PX4_PARAMS})
    rep.unreadable = _bad_values(params, PX4_PARAMS)
    if rep.unreadable:
        rep.targets_stop = rep.app_gone = rep.link_lost = "unknown: " + "; ".join(rep.unreadable)
        rep.problems.append("cannot tell what the vehicle does: " + "; ".join(rep.unreadable))
        return rep
    loss = float(params["COM_OF_LOSS_T"] or 0.0)
    act = int(params["COM_OBL_RC_ACT"] or 0)
    rcl = int(params["NAV_RCL_ACT"] or 0)
    what = PX4_OBL_ACTIONS[act]
    if act in (0, 1, 2):  # a pilot's mode: without RC PX4 runs its RC-loss action instead
        what += (f" with a pilot's RC; without one the RC-loss action NAV_RCL_ACT = {rcl}: "
                 f"{PX4_RCL_ACTIONS.get(rcl, str(rcl))}")
    rep.targets_stop = f"offboard-loss failsafe after COM_OF_LOSS_T = {loss:g} s: {what}"
    rep.takeover_s, rep.takeover_param = loss, "COM_OF_LOSS_T"
    dll, dll_t = params.get("NAV_DLL_ACT"), params.get("COM_DL_LOSS_T")
    rep.app_gone = rep.targets_stop
    rep.link_lost = rep.targets_stop
    if dll is not None and int(dll) != 0:
        rep.link_lost += f"; after COM_DL_LOSS_T = {_fmt(dll_t)} s the data-link failsafe: " \
                         f"{PX4_DLL_ACTIONS.get(int(dll), str(int(dll)))}"
    if act == 0 and rcl not in PX4_SAFE_RCL:
        rep.problems.append(f"COM_OBL_RC_ACT = 0 (Position mode) without a pilot's RC runs NAV_RCL_ACT = {rcl} "
                            f"({PX4_RCL_ACTIONS.get(rcl, str(rcl))})")
        rep.fixes.append(FailsafeFix("COM_OBL_RC_ACT", PX4_OBL_ACTION, 0.0,
                                     "Hold: PX4's own position hold when offboard is lost, RC or not"))
    elif act not in PX4_SAFE_OBL:
        rep.problems.append(f"COM_OBL_RC_ACT = {act} ({PX4_OBL_ACTIONS[act]}) neither holds, returns nor lands")
        rep.fixes.append(FailsafeFix("COM_OBL_RC_ACT", PX4_OBL_ACTION, float(act),
                                     "Hold: PX4's own position hold when offboard is lost"))
    if not 0.0 < loss <= PX4_OF_LOSS_MAX_S:
        rep.problems.append(f"COM_OF_LOSS_T = {loss:g} s: the vehicle flies a stale target that long")
        rep.fixes.append(FailsafeFix("COM_OF_LOSS_T", 1.0, loss, "PX4's default: the failsafe acts 1 s after "
                                     "the last target"))
    rep.safe = not rep.problems
    return rep


def param_names(autopilot: Autopilot) -> tuple[str, ...]:
    """The parameters :func:`assess` reads for this autopilot."""
    if autopilot is Autopilot.ARDUPILOT:
        return (*ARDUPILOT_PARAMS, *ARDUPILOT_GCS_ID_PARAMS, ARDUPILOT_GCS_ID_HI)
    if autopilot is Autopilot.PX4:
        return PX4_PARAMS
    return ()


async def read_failsafe_params(link: Any, autopilot: Autopilot, timeout_s: float = 1.5) -> dict[str, float | None]:
    """Read :func:`param_names` over ``link`` (``get_param``, all at once); None where not
    answered. The GCS id's older name (``SYSID_MYGCS``) is asked only when the newer one
    is missing."""

    async def read(name: str) -> float | None:
        try:
            v = await link.get_param(name, timeout_s=timeout_s)
        except Exception:  # a link error is a read that failed: reported as not reported
            return None
        return float(v) if v is not None else None

    names = [n for n in param_names(autopilot) if n != "SYSID_MYGCS"]
    out = dict(zip(names, await asyncio.gather(*(read(n) for n in names)), strict=True))
    if autopilot is Autopilot.ARDUPILOT and out.get("MAV_GCS_SYSID") is None:
        out["SYSID_MYGCS"] = await read("SYSID_MYGCS")
    return out


async def configure_failsafe(link: Any, report: FailsafeReport, timeout_s: float = 2.0) -> list[str]:
    """Write ``report.fixes``, read each back, and say what changed (one line each).

    Raises :class:`~hexdob_gcs.link.base.CommandDenied` naming the parameter when a write
    is not echoed with the value asked for.
    """
    done = []
    for fix in report.fixes:
        got = await link.set_param(fix.name, float(fix.value), timeout_s=timeout_s)
        if got is None:
            got = await link.get_param(fix.name, timeout_s=timeout_s)
        if got is None or abs(float(got) - fix.value) > 1e-3 * max(1.0, abs(fix.value)):
            raise CommandDenied("configure failsafe", 4,
                                f"could not set {fix.name} = {fix.value:g} (the vehicle has {_fmt(got)}); "
                                f"set {report.fix_text()} by hand")
        done.append(f"{fix.name}: {_fmt(fix.was)} -> {float(got):g} ({fix.why})")
    return done


#: What the pre-flight check may do: refuse, configure the vehicle, or let the user fly anyway.
POLICIES = ("check", "configure", "accept")


@dataclass
class Preflight:
    """The check run before the app takes control: its ``report`` (after any
    configuration), the ``changes`` it made (one line each) and the ``policy`` it ran with."""

    report: FailsafeReport
    changes: list[str]
    policy: str
    identity: str = ""  # the GCS id the app took, in words ("" when it kept its own)

    def text(self) -> str:
        lines = [self.report.text()]
        lines += [f"  changed {c}" for c in self.changes]
        if not self.report.safe and self.policy == "accept":
            lines.append("  flying anyway: the risk was accepted (--accept-failsafe-risk)")
        return "\n".join(lines)


async def preflight(link: Any, policy: str = "check", timeout_s: float = 1.5, *,
                    adopt_gcs_id: bool = False) -> Preflight:
    """Read and judge the vehicle's failsafe; with ``policy="configure"`` set the fixes,
    read them back and judge again (see :data:`POLICIES`).

    ``adopt_gcs_id`` (the app's id was not given): on ArduPilot the app speaks as the
    vehicle's GCS id from the parameters read (``MAV_GCS_SYSID``, older ``SYSID_MYGCS``),
    so its GCS failsafe counts the app's heartbeat; :attr:`Preflight.identity` says so.
    """
    if policy not in POLICIES:
        raise ValueError(f"failsafe policy {policy!r}: use one of {', '.join(POLICIES)}")
    params = await read_failsafe_params(link, link.autopilot, timeout_s)
    identity = _adopt_gcs_id(link, params) if adopt_gcs_id else ""
    report = assess(link.autopilot, params, link.source_system)
    changes: list[str] = []
    if not report.safe and policy == "configure" and report.fixes and not report.unreadable:
        changes = await configure_failsafe(link, report)
        params = await read_failsafe_params(link, link.autopilot, timeout_s)
        report = assess(link.autopilot, params, link.source_system)
    return Preflight(report, changes, policy, identity)


def _adopt_gcs_id(link: Any, params: Mapping[str, float | None]) -> str:
    if link.autopilot is not Autopilot.ARDUPILOT:
        return ""
    name, value = _ardupilot_gcs_id(params)
    if value is None or not 1 <= int(value) <= 255 or int(value) == link.source_system:
        return ""
    if link.set_source_system(int(value)):
        return f"speaking as MAVLink system {int(value)}, the vehicle's GCS id ({name})"
    return ""
