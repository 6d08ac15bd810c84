"""``hexdob-gcs fly MISSION``: fly a mission file offboard and print what happened.

Examples::

    hexdob-gcs fly configs/missions/hover.toml --connect udpin:0.0.0.0:14540
    hexdob-gcs fly hover --sitl thesis-sines --seed 3 --controller pid --log hover.tlog
    hexdob-gcs fly figure8 --sitl calm --backend mavsdk --json

``MISSION`` is a path or the name of a file in ``configs/missions/``. With ``--sitl WIND``
the bundled SITL is started first on ephemeral loopback ports (lockstep for pymavlink:
each target advances the plant one period, so the flight runs as fast as the CPU allows;
a fast clock ``--speed`` for MAVSDK, which re-sends setpoints by itself and would break
lockstep). The summary gives, per step, RMS and max horizontal error, d̂ statistics
(and its error against the SITL's true disturbance), and every failsafe seen.

The ``tilt`` column is the largest tilt the app commanded in the step (degrees from
level; the vehicle's own tilt limit caps it).

Exit status (:class:`hexdob_gcs.cli.exits.ExitCode`): 0 done; 2 bad mission, config or
arguments; 3 no connection (bad URL, no vehicle); 4 vehicle refused a command (the reason
from COMMAND_ACK/STATUSTEXT); 5 flight aborted (failsafe, lost telemetry) or taken over;
130 Ctrl-C, which says what it left: nothing connected yet, or the mode the vehicle was
handed back in. The log is closed intact in every case.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hexdob_gcs.cli import exits
from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.config import CONFIG_DIR
from hexdob_gcs.jsonutil import json_clean

MISSIONS_DIR = CONFIG_DIR / "missions"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", metavar="MISSION", help="mission TOML file, or a name in configs/missions/")
    opt.add_connect(p, default=None)  # the default follows --backend (opt.default_url)
    opt.add_backend(p)
    opt.add_controller(p)
    opt.add_autopilot(p, help="force the autopilot flavour (default: from the heartbeat; with --sitl: px4)")
    p.add_argument("--log", metavar="PATH", default=None, help="write a .tlog (both directions + d̂, u_r, u)")
    opt.add_json(p)
    opt.add_sitl_wind(p, help="start the bundled SITL with this wind (name in configs/wind/ or a file)")
    opt.add_sitl_speed(p, help="SITL clock speed-up when not in lockstep (default 4 with --backend mavsdk)")
    opt.add_lockstep(p, negatable=True, help="force SITL lockstep (default with pymavlink)")
    opt.add_seed(p, default=1, of="the SITL's random draws")
    opt.add_sitl_args(p, help="extra argument for hexdob-sitl (repeatable)")
    f = p.add_argument_group("geofence: a cylinder around the take-off point (overrides the mission's [geofence])")
    f.add_argument("--fence-radius-m", type=float, default=None, metavar="R", help="horizontal radius (m)")
    f.add_argument("--fence-max-alt-m", type=float, default=None, metavar="H", help="ceiling above take-off (m)")
    f.add_argument("--fence-min-alt-m", type=float, default=0.0, metavar="H",
                   help="floor above take-off (m), applied once climbed through (default 0: none)")
    f.add_argument("--fence-land-after-s", type=float, default=5.0, metavar="S",
                   help="at the fence: hold this long, then land (default 5 s)")
    _add_peer_arguments(p)
    opt.add_system_id(p, help="MAVLink system id of the vehicle to fly (default: the only autopilot on the link; "
                              "PX4 instance i is system i + 1)")
    opt.add_configs(p)
    p.add_argument("--override-tau", action="store_true", help="accept a q_tau_s below the stability bound")
    p.add_argument("--rate", type=float, default=None, metavar="HZ", help="control rate (default from the controller config)")
    p.add_argument("--clock", choices=("auto", "telemetry", "vehicle", "lockstep", "monotonic"), default=None,
                   help="loop clock (default auto: lockstep against a lockstep SITL, else a period per "
                        "new telemetry state)")
    p.add_argument("--on-exit", choices=("hold", "land", "none"), default=None,
                   help="mode a still-flying vehicle is left in (default: the mission's on_exit)")
    opt.add_timeout(p)
    opt.add_forward(p)
    opt.add_failsafe(p)
    opt.add_signing_key(p, help="MAVLink 2 signing: FILE holds a passphrase (its SHA-256 is the key, as MAVProxy's "
                                "'signing setup'); sign everything, accept only signed messages (pymavlink backend)")
    p.add_argument("--identify", action="store_true",
                   help="after the take-off, excite roll and pitch, fit the inner-loop model (the vehicle holds "
                        "meanwhile) and switch the DOB to it if the fit passes its checks (hexdob_gcs.flight.autoid)")
    p.add_argument("--identify-set", metavar="KEY=VALUE", action="append", default=[],
                   help="a field of that identify step (mission step 'identify'), e.g. amplitude_deg=3, "
                        "signal=3211, axes=roll, half_period_s=0.4 (repeatable)")
    opt.add_no_identify(p)
    opt.add_link_rate(p)
    p.add_argument("--write-model", metavar="FILE", default=None,
                   help="save the fitted model as an 'identify --write' snippet for the next flight's "
                        "--controller-config (only a fit that passed its checks)")


def _add_peer_arguments(p: argparse.ArgumentParser) -> None:
    """``--sitl-peer`` and its options (the real autopilots' own SITL, :mod:`sitl.peers`)."""
    g = p.add_argument_group("the real autopilots' own SITL (../shared/peers, or $HEXDOB_ARDUPILOT_SITL / "
                             "$HEXDOB_PX4_SITL)")
    g.add_argument("--sitl-peer", choices=("ardupilot", "px4"), default=None,
                   help="start ArduPilot's ArduCopter SITL (hexa) or PX4's SITL (SIH quad) and fly it")
    g.add_argument("--wind", metavar="WIND", default="calm",
                   help="--sitl-peer ardupilot: drive SIM_WIND_* from this wind file on simulated time "
                        "(uniform air velocity only: constant, velocity sines, gusts, turbulence)")
    g.add_argument("--speedup", type=float, default=None, metavar="K",
                   help="--sitl-peer ardupilot: simulation speed-up (default 5; PX4's SIH runs at 1)")
    g.add_argument("--peer-instance", type=int, default=None, metavar="N",
                   help="the peer's instance (ports move with it: ArduPilot N >= 3, TCP 5760+10N; PX4 i, UDP "
                        "14540+i, system id i+1); default: the first free one")
    g.add_argument("--peer-param", action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of the peer autopilot at boot (repeatable)")


def resolve_mission_path(name: str) -> Path:
    p = Path(name)
    if p.exists() or p.suffix == ".toml" or "/" in name:
        return p
    return MISSIONS_DIR / f"{name}.toml"


@dataclass
class Progress:
    """How far the command got, for the line Ctrl-C prints (:func:`interrupted_text`)."""

    url: str | None = None  #: waiting for a vehicle there
    vehicle: Any = None  #: connected (a :class:`hexdob_gcs.flight.vehicle.Vehicle`)
    on_exit: str = "hold"  #: what a still-flying vehicle is left in


def run(args: argparse.Namespace) -> ExitCode:
    from hexdob_gcs.flight.mission import load_mission
    from hexdob_gcs.schema import ConfigError

    path = resolve_mission_path(args.mission)
    if not path.exists():
        there = ", ".join(sorted(p.stem for p in MISSIONS_DIR.glob("*.toml")))
        print(f"hexdob-gcs fly: no mission {args.mission!r} ({path} does not exist): give a TOML file or one "
              f"of {there} ({MISSIONS_DIR})", file=sys.stderr)
        return ExitCode.BAD_INPUT
    try:
        mission = load_mission(path)
    except ConfigError as exc:
        print(f"hexdob-gcs fly: mission error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    args.progress = Progress(on_exit=args.on_exit or mission.defaults.on_exit)
    try:
        code, summary = asyncio.run(fly(args, mission))
    except KeyboardInterrupt:
        print(f"hexdob-gcs fly: interrupted; {interrupted_text(args.progress)}; log closed", file=sys.stderr)
        return ExitCode.INTERRUPTED
    if args.json:
        print(json.dumps(json_clean(summary), default=_json_default, allow_nan=False))
    elif summary.get("steps") or not summary.get("error"):
        print(format_summary(summary))
    if code != ExitCode.OK and summary.get("error"):
        print(f"hexdob-gcs fly: {summary['error']}", file=sys.stderr)
    return code


def interrupted_text(progress: Progress) -> str:
    """What Ctrl-C left: nothing connected yet, or the mode the vehicle is in."""
    vehicle = progress.vehicle
    if vehicle is None:
        return "nothing connected yet" + (f" (waiting for a vehicle on {progress.url})" if progress.url else "")
    if vehicle.handed_back is not None:
        return hand_back_text(vehicle.handed_back)
    status = vehicle.link.snapshot.status
    where = f"the vehicle is in {status.mode.value}, {'armed' if status.armed else 'disarmed'}"
    if vehicle.taken_over:
        return f"{where}: taken over before ({vehicle.taken_over})"
    if progress.on_exit == "none" and status.armed:
        return f"{where}: left as it was (on_exit = none)"
    return f"{where}: nothing to hand back"


def hand_back_text(res: Any) -> str:
    """One line for a :class:`hexdob_gcs.flight.handover.HandBack`, naming the mode."""
    text = f"vehicle handed back: {res.how}"
    if res.mode in res.how:
        return text
    return f"{text}; " + (f"it is in {res.mode}" if res.confirmed else f"its last heartbeat said {res.mode}")


def _json_default(o: Any) -> Any:
    return str(o)


async def fly(args: argparse.Namespace, mission: Any) -> tuple[ExitCode, dict[str, Any]]:
    """Run the mission; returns (exit status, summary dict). Never raises for user errors."""
    from hexdob_gcs.schema import ConfigError

    summary: dict[str, Any] = {"mission": mission.defaults.name, "source": mission.source,
                               "controller": args.controller, "backend": args.backend, "steps": [],
                               "error": "", "log": args.log}
    if not hasattr(args, "progress"):  # called as a library function
        args.progress = Progress(on_exit=args.on_exit or mission.defaults.on_exit)
    t_wall0 = time.monotonic()
    try:
        mission, problem = _prepare(args, mission)
        forward = opt.forward_problem(args)
        if problem:
            summary["error"] = problem
            code = ExitCode.BAD_INPUT
        elif forward is not None:
            code, summary["error"] = forward
        elif args.sitl_peer is not None:
            code = await _fly_with_peer(args, mission, summary)
        elif args.sitl is not None:
            code = await _fly_with_sitl(args, mission, summary)
        else:
            url = args.connect or opt.default_url(args.backend)
            code = await _fly_url(args, mission, url, args.clock or "auto", summary)
    except ConfigError as exc:
        summary["error"] = f"config error: {exc}"
        code = ExitCode.BAD_INPUT
    summary["wall_s"] = time.monotonic() - t_wall0
    summary["exit_code"] = code
    return code, summary


def _prepare(args: argparse.Namespace, mission: Any) -> tuple[Any, str]:
    """Check everything that can be checked before a SITL or a link starts (fail fast and
    clearly): the configs (a ConfigError), the geofence, the signing key, options that
    belong to the other kind of SITL. Returns (the mission to fly, the problem or "");
    sets ``args.fence`` and ``args.link_options``."""
    opt.check_configs(args, override_tau=args.override_tau)
    if getattr(args, "identify", False):
        from hexdob_gcs.flight import autoid

        mission = autoid.with_identify(mission, autoid.parse_sets(args.identify_set or []))
    args.fence = None
    if args.fence_radius_m is not None or args.fence_max_alt_m is not None:
        from hexdob_gcs.control.geofence import Geofence

        if args.fence_radius_m is None or args.fence_max_alt_m is None:
            return mission, "geofence: give both --fence-radius-m and --fence-max-alt-m"
        try:
            args.fence = Geofence(args.fence_radius_m, args.fence_max_alt_m, args.fence_min_alt_m,
                                  args.fence_land_after_s)
        except ValueError as exc:
            return mission, f"--fence-*: {exc}"
    args.link_options = {}
    if args.signing_key is not None:
        from hexdob_gcs.link.signing import SigningKeyError, load_signing_key

        try:
            args.link_options["signing_key"] = load_signing_key(args.signing_key)
        except SigningKeyError as exc:
            return mission, str(exc)
        if args.backend == "mavsdk":
            return mission, ("--signing-key: the MAVSDK backend cannot sign MAVLink 2 messages "
                             "(mavsdk 4 has no signing API); use --backend pymavlink")
    misplaced = _misplaced_options(args)
    if not misplaced and args.sitl_peer is not None and args.sitl is not None:
        misplaced = "give --sitl (the bundled SITL) or --sitl-peer (a real autopilot's SITL), not both"
    return mission, misplaced


def _misplaced_options(args: argparse.Namespace) -> str:
    """The bundled SITL takes ``--sitl WIND`` and ``--speed``, a peer ``--wind`` and
    ``--speedup``: an option of the other kind is refused rather than ignored."""
    if args.sitl_peer is None and (args.wind != "calm" or args.speedup is not None or args.peer_param
                                   or args.peer_instance is not None):
        given = [o for o, v in (("--wind", args.wind != "calm"), ("--speedup", args.speedup is not None),
                                ("--peer-param", bool(args.peer_param)),
                                ("--peer-instance", args.peer_instance is not None)) if v]
        return (f"{' and '.join(given)} belong to --sitl-peer (ArduPilot's or PX4's own SITL); the bundled "
                "SITL takes its wind as --sitl WIND and its speed as --speed")
    if args.sitl_peer is not None and (args.speed is not None or args.lockstep is not None):
        return ("--speed and --lockstep belong to the bundled SITL (--sitl); a peer's speed is --speedup, "
                "its wind --wind")
    return opt.sitl_wind_problem("--sitl", args.sitl)


#: Wall time (s) a lockstep SITL started by ``--sitl`` waits without setpoints before it free-runs.
LOCKSTEP_IDLE_S = 2.0


async def _fly_with_sitl(args: argparse.Namespace, mission: Any, summary: dict[str, Any]) -> ExitCode:
    from sitl.launcher import SitlProcess

    lockstep = args.lockstep if args.lockstep is not None else args.backend == "pymavlink"
    speed = args.speed if args.speed is not None else (1.0 if lockstep else 4.0)
    autopilot = args.autopilot or "px4"
    summary["sitl"] = {"wind": args.sitl, "seed": args.seed, "lockstep": lockstep, "speed": speed,
                       "autopilot": autopilot}
    try:
        extra = list(args.sitl_arg)
        if args.signing_key is not None and "--signing-key" not in extra:
            extra += ["--signing-key", args.signing_key]  # the SITL signs with the same key
        if lockstep and not any(a.startswith("--idle-s") for a in extra):
            # A CPU stall longer than the SITL's idle time (0.5 s by default) would let it
            # free-run mid-flight and break the one-target-per-state pairing; 2 s rides out
            # a loaded machine and still lets the SITL's own failsafe act if we die.
            extra += ["--idle-s", str(LOCKSTEP_IDLE_S)]
        sitl_cm = SitlProcess(wind=args.sitl, seed=args.seed, lockstep=lockstep, speed=speed,
                              autopilot=autopilot, extra_args=extra)
        async with sitl_cm as sitl:
            url = sitl.mavsdk_url if args.backend == "mavsdk" else sitl.client_url
            clock = args.clock or "auto"
            if args.autopilot is None:
                args.autopilot = autopilot
            return await _fly_url(args, mission, url, clock, summary)
    except (OSError, RuntimeError, TimeoutError) as exc:
        if summary.get("error"):
            raise
        summary["error"] = f"could not start the SITL: {exc}"
        return ExitCode.NO_CONNECTION


PEER_NAMES = {"ardupilot": "ArduPilot", "px4": "PX4"}


def _peer_params(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name.strip():
                raise ValueError
            out[name.strip().upper()] = float(value)
        except ValueError:
            raise ValueError(f"--peer-param {item!r}: use NAME=VALUE, e.g. --peer-param GUID_TIMEOUT=3") from None
    return out


async def _fly_with_peer(args: argparse.Namespace, mission: Any, summary: dict[str, Any]) -> ExitCode:
    """Start ArduPilot's or PX4's own SITL (owned, loopback only, always stopped) and fly it."""
    from sitl.peers import ArduPilotSitl, PeerNotFound, PeerStartError, Px4Sitl, WindNotExpressible
    from sitl.peers.px4 import WindNotSupported

    try:
        params = _peer_params(args.peer_param)
    except ValueError as exc:
        summary["error"] = str(exc)
        return ExitCode.BAD_INPUT
    peer: Any
    try:
        if args.sitl_peer == "ardupilot":
            speedup = args.speedup if args.speedup is not None else 5.0
            peer = ArduPilotSitl(speedup=speedup, wind=args.wind, params=params, instance=args.peer_instance)
        else:
            if args.speedup not in (None, 1.0):
                summary["error"] = "--speedup: PX4's SIH simulation runs in real time only"
                return ExitCode.BAD_INPUT
            speedup = 1.0
            peer = Px4Sitl(params=params, wind=args.wind, instance=args.peer_instance)
    except (WindNotExpressible, WindNotSupported) as exc:
        summary["error"] = f"--wind {args.wind}: {exc}"
        return ExitCode.BAD_INPUT
    except PeerNotFound as exc:
        summary["error"] = f"--sitl-peer {args.sitl_peer}: {exc}"
        return ExitCode.NO_CONNECTION
    except (ValueError, OSError) as exc:
        summary["error"] = f"--sitl-peer {args.sitl_peer}: {exc}"
        return ExitCode.BAD_INPUT
    summary["sitl_peer"] = {"autopilot": args.sitl_peer, "wind": args.wind, "speedup": speedup, "params": params}
    if not args.json:  # a long wait: ArduPilot's EKF and GPS take 10 s and more
        print(f"starting {PEER_NAMES[args.sitl_peer]}'s own SITL (wind {args.wind}) and waiting until it can "
              "take off (EKF, GPS fix, pre-arm checks)…", file=sys.stderr, flush=True)
    try:
        async with peer:
            url = peer.mavsdk_url if args.backend == "mavsdk" else peer.client_url
            summary["sitl_peer"].update(instance=peer.instance, system_id=peer.system_id, url=url)
            if args.autopilot is None:
                args.autopilot = args.sitl_peer
            return await _fly_url(args, mission, url, args.clock or "auto", summary)
    except PeerNotFound as exc:
        summary["error"] = f"--sitl-peer {args.sitl_peer}: {exc}"
        return ExitCode.NO_CONNECTION
    except PeerStartError as exc:
        summary["error"] = f"--sitl-peer {args.sitl_peer} did not start: {exc}"
        return ExitCode.NO_CONNECTION


async def _fly_url(args: argparse.Namespace, mission: Any, url: str, clock: str,
                   summary: dict[str, Any]) -> ExitCode:
    """Connect to ``url``, fly the mission, fill ``summary``; the exit status."""
    from hexdob_gcs.api import connect
    from hexdob_gcs.link.base import LinkError
    from hexdob_gcs.schema import ConfigError

    summary["url"] = url
    summary["clock"] = clock
    args.progress.url = url
    vehicle = None
    try:
        async with connect(url, args.backend, args.controller, **_connect_options(args, mission, clock)) as vehicle:
            args.progress.vehicle = vehicle
            _connected(args, vehicle, url, mission, summary)
            code = await _fly_mission(args, vehicle, mission, summary)
    except (LinkError, ConfigError, ValueError) as exc:
        known = exits.for_error(exc)
        if known is None:
            raise
        code, summary["error"] = known
    if vehicle is not None:
        summary["loop"] = vehicle.loop.stats()
    return code


def _connect_options(args: argparse.Namespace, mission: Any, clock: str) -> dict[str, Any]:
    """The keyword arguments of :func:`hexdob_gcs.api.connect` from the command line."""
    return {
        "autopilot": args.autopilot,
        "rate_hz": args.rate,
        "clock": clock,
        "vehicle_config": args.vehicle_config,
        "controller_config": args.controller_config,
        "override_tau": args.override_tau,
        "tlog": args.log,
        "on_exit": args.on_exit or mission.defaults.on_exit,
        "connect_timeout_s": args.timeout,
        "system_id": args.system_id,
        "link_options": getattr(args, "link_options", None),
        "failsafe": getattr(args, "failsafe", "check"),
        "source_system": getattr(args, "source_system", None),
        "model": opt.model_policy(args, mission),
        "link_rate_bps": getattr(args, "link_rate_bps", None),
        "forward": getattr(args, "forward", None) or [],
    }


def _connected(args: argparse.Namespace, vehicle: Any, url: str, mission: Any, summary: dict[str, Any]) -> None:
    """Record the pre-flight check and, unless --json, say what is flown and follow the
    in-flight identification."""
    vehicle.on_hand_back = lambda res: _said_hand_back(args, res)
    if vehicle.preflight is not None:
        summary["failsafe_check"] = vehicle.preflight.report.as_dict()
        summary["failsafe_changes"] = vehicle.preflight.changes
    if args.json:
        return
    print(f"connected to {url} ({vehicle.link.autopilot.value}, {args.backend}); "
          f"flying {mission.defaults.name!r} with {args.controller}", file=sys.stderr)
    if vehicle.preflight is not None:
        print(vehicle.preflight.text(), file=sys.stderr)
    if vehicle.model_choice is not None:
        print(f"DOB model: {vehicle.model_choice.text}", file=sys.stderr)
    from hexdob_gcs.flight import autoid

    autoid.watch(vehicle, lambda text, sev: print(f"  {text}", file=sys.stderr))


async def _fly_mission(args: argparse.Namespace, vehicle: Any, mission: Any, summary: dict[str, Any]) -> ExitCode:
    """Fly the steps; a step that stops is the summary's error and the exit status."""
    from hexdob_gcs.api import FlightAborted, TakenOver, run_mission
    from hexdob_gcs.link.base import CommandDenied

    def on_step(i: int, st: Any) -> None:
        if not args.json:
            print(f"  {mission.step_name(i)} done: RMS {st.rms_err_m:.3f} m, "
                  f"max {st.max_err_m:.3f} m", file=sys.stderr)

    if getattr(args, "fence", None) is not None:
        vehicle.set_geofence(args.fence)
    code = ExitCode.OK
    try:
        await run_mission(vehicle, mission, on_step)
    except TakenOver as exc:
        summary["error"] = f"taken over: {exc}"
        summary["taken_over"] = str(exc)
        code = ExitCode.ABORTED
    except FlightAborted as exc:
        summary["error"] = f"flight aborted: {exc}"
        code = ExitCode.ABORTED
    except CommandDenied as exc:
        summary["error"] = f"vehicle refused: {exc}"
        code = ExitCode.REFUSED
    finally:
        _fill_summary(summary, vehicle)
        _fill_identify(summary, vehicle, getattr(args, "write_model", None))
    return code


def _said_hand_back(args: argparse.Namespace, res: Any) -> None:
    if not args.json:
        print(f"  {hand_back_text(res)}", file=sys.stderr)


def _fill_summary(summary: dict[str, Any], vehicle: Any) -> None:
    summary["steps"] = [s.as_dict() for s in vehicle.steps]
    summary["failsafes"] = [{"kind": e.kind, "text": e.text, "severity": e.severity} for e in vehicle.failsafes()]
    summary["events"] = [{"kind": e.kind, "text": e.text} for e in vehicle.events]
    summary["loop"] = vehicle.loop.stats()
    summary["autopilot"] = vehicle.link.autopilot.value
    quality = getattr(vehicle.link, "link_quality", None)
    if quality is not None:
        summary["link"] = quality().as_dict()
        plan = getattr(vehicle, "stream_plan", None)
        if plan is not None and isinstance(summary["link"], dict):
            summary["link"]["streams"] = plan.as_dict()
        keeper = getattr(vehicle, "link_keeper", None)
        if keeper is not None and isinstance(summary["link"], dict):
            summary["link"]["model_changes"] = list(keeper.changes)
    if vehicle.model_choice is not None:
        summary["model"] = vehicle.model_choice.as_dict()
    _fill_wind(summary, vehicle)
    if vehicle.taken_over:
        summary["taken_over"] = vehicle.taken_over
    if getattr(vehicle, "forwarder", None) is not None:
        summary["forward"] = vehicle.forwarder.stats()
    if vehicle.geofence is not None:
        fz = vehicle.geofence
        summary["geofence"] = {"radius_m": fz.radius_m, "max_alt_m": fz.max_alt_m, "min_alt_m": fz.min_alt_m,
                               "land_after_s": fz.land_after_s,
                               "breaches": [e.text for e in vehicle.fence_breaches]}


def wind_lines(w: dict[str, Any] | None) -> list[str]:
    """The summary's wind line: the last estimate, and the flight's errors against the truth."""
    if not w or not w.get("estimate"):
        return []
    e = w["estimate"]
    line = (f"wind: {_f(e['speed_m_s'], '{:.1f}')} m/s from {_f(e['from_deg'], '{:03.0f}')}° "
            f"±{_f(e['speed_sigma_m_s'], '{:.1f}')} (drag {_f(e['drag_linear_per_s'], '{:.3f}')} 1/s + "
            f"{_f(e['drag_quadratic_per_m'], '{:.4f}')} 1/m·|v|{'' if e['excited'] else ', not learnt yet'})")
    for who in ("ours", "autopilot"):
        err = (w.get("flight") or {}).get(f"{who}_vs_truth")
        if err:
            line += (f"; {who} vs truth: speed RMS {_f(err['speed_rms_error_m_s'], '{:.2f}')} m/s, "
                     f"direction RMS {_f(err['dir_rms_error_deg'], '{:.1f}')}°")
    return [line]


def _fill_wind(summary: dict[str, Any], vehicle: Any) -> None:
    """The wind in m/s (flight.windwatch): ours, the autopilot's, the truth, per step."""
    watch = getattr(vehicle, "wind", None)
    if watch is not None:
        summary["wind"] = watch.summary(vehicle.steps)


def _fill_identify(summary: dict[str, Any], vehicle: Any, write_model: str | None) -> None:
    """The identification runs (``--identify``, identify steps) and ``--write-model``."""
    from hexdob_gcs.flight import autoid

    runs = autoid.results(vehicle)
    if not runs and write_model is None:
        return
    summary["identify"] = [r.as_dict() for r in runs]
    ctrl = vehicle.loop.controller
    if hasattr(ctrl, "nominal"):  # the model the DOB flies now, after any switch
        summary["controller_model"] = {"nominal": ctrl.nominal.describe(), "kind": ctrl.nominal.kind,
                                       "model_delay_s": ctrl.model_delay_s, "q_tau_s": ctrl.q_tau_s,
                                       "analysis_delay_s": ctrl.analysis_delay_s}
    if write_model is None:
        return
    text = next((r.snippet() for r in reversed(runs) if r.passed), None)
    if text is None:
        summary["model_file"] = None
        summary["model_file_note"] = (f"--write-model {write_model}: not written, no fit passed its checks"
                                      if runs else f"--write-model {write_model}: not written, nothing was identified")
        return
    try:
        Path(write_model).write_text(text, encoding="utf-8")
    except OSError as exc:
        summary["model_file"] = None
        summary["model_file_note"] = f"--write-model {write_model}: {exc.strerror or exc}"
        return
    summary["model_file"] = write_model


#: Under the step table: what its ``tilt`` column is (``StepStats.max_tilt_deg``, the
#: largest tilt of the attitude targets the app sent in the step).
TILT_LEGEND = "   tilt: the largest tilt the app commanded in the step, degrees from level"


def _f(v: Any, fmt: str = "{:.3f}") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return fmt.format(v)


def link_text(q: dict[str, Any]) -> str:
    """The summary's link line, from ``LinkQuality.as_dict()``."""
    def ms(v: Any) -> str:
        return _f(v * 1e3 if v is not None else None, "{:.0f}")

    line = (f"link: rtt {ms(q.get('rtt_s'))} ms (p95 {ms(q.get('rtt_p95_s'))}), one-way down {ms(q.get('downlink_s'))}"
            f" / up {ms(q.get('uplink_s'))} ms, jitter {ms(q.get('jitter_s'))} ms, loss "
            f"{_f(q['loss_link'] * 100 if q.get('loss_link') is not None else None, '{:.1f}')} %, "
            f"TIMESYNC answered {q.get('timesync_answered', 0)}/{q.get('timesync_sent', 0)} [{q.get('source')}]")
    return line + (f" ({q['note']})" if q.get("note") else "")


def _link_lines(s: dict[str, Any]) -> list[str]:
    """The summary's link lines: the meter's figures, the DOB's model changes, forwarding."""
    lines = []
    if s.get("link"):
        lines.append(link_text(s["link"]))
        changes = s["link"].get("model_changes") or []
        if changes:
            last = changes[-1]
            lines.append(f"link in the DOB's model: {len(changes)} change(s), last for a round trip of "
                         f"{last['round_trip_s'] * 1e3:.0f} ms: models {last['model_delay_s'] * 1e3:.0f} ms, "
                         f"tau {last['q_tau_s']:.3f} s")
    if s.get("forward"):
        from hexdob_gcs.link.forward import summary_line

        lines.append(summary_line(s["forward"]))
    return lines


def format_summary(s: dict[str, Any]) -> str:
    """The human summary: a table of steps, loop timing, failsafes."""
    lines = [f"mission {s.get('mission')!r}: controller {s.get('controller')}, backend {s.get('backend')}, "
             f"{s.get('url', '-')}"]
    if s.get("sitl_peer"):
        sp = s["sitl_peer"]
        lines.append(f"SITL peer: {sp['autopilot']} (its own SITL), wind {sp['wind']}, x{sp['speedup']:g}, "
                     f"instance {sp.get('instance')}, system {sp.get('system_id')}")
    if s.get("sitl"):
        si = s["sitl"]
        lines.append(f"SITL: wind {si['wind']}, seed {si['seed']}, "
                     f"{'lockstep' if si['lockstep'] else 'speed x' + str(si['speed'])}, {si['autopilot']}")
    if not s.get("steps"):
        return "\n".join([*lines, f"ERROR: {s['error']}" if s.get("error") else "no steps flown"])
    lines.append(f"{'#':>2} {'step':<14} {'dob':<4} {'dur s':>7} {'RMS m':>7} {'max m':>7} "
                 f"{'d^ mean n,e m/s2':>17} {'|d^|max':>8} {'d^ err':>7} {'tilt':>5}  status")
    for st in s.get("steps", []):
        mean = st["dhat_mean_m_s2"]
        lines.append(
            f"{st['index'] + 1:>2} {st['name']:<14} {'on' if st['dob'] else 'off':<4} {_f(st['duration_s'], '{:.1f}'):>7} "
            f"{_f(st['rms_horizontal_error_m']):>7} {_f(st['max_horizontal_error_m']):>7} "
            f"{_f(mean[0], '{:+.2f}'):>8},{_f(mean[1], '{:+.2f}'):>8} {_f(st['dhat_max_m_s2'], '{:.2f}'):>8} "
            f"{_f(st['dhat_rms_error_vs_truth_m_s2'], '{:.2f}'):>7} {_f(st['max_tilt_deg'], '{:.1f}'):>5}  "
            f"{'ok' if st['completed'] else 'FAILED: ' + st['error']}"
        )
    lines.append(TILT_LEGEND)
    loop = s.get("loop")
    if loop:
        from hexdob_gcs.flight.loop import clock_text

        lat, jit = loop["latency_ms"], loop["jitter_ms"]
        if loop["clock"] == "monotonic":
            timing = f"period jitter p99 {_f(jit['p99'], '{:.2f}')} / max {_f(jit['max'], '{:.2f}')} ms"
        else:  # on the vehicle's clock the wall period is whatever the vehicle takes
            ratio = loop["elapsed_vehicle_s"] / loop["elapsed_wall_s"] if loop["elapsed_wall_s"] else math.nan
            timing = f"vehicle time x{_f(ratio, '{:.1f}')} of wall time"
        lines.append(
            f"loop: {clock_text(loop)}, {loop['sent']} targets, "
            f"latency (telemetry in -> target out) median {_f(lat['median'], '{:.2f}')} / p99 {_f(lat['p99'], '{:.2f}')}"
            f" / max {_f(lat['max'], '{:.2f}')} ms, {timing}, missed deadlines {loop['missed_deadlines']}, "
            f"invalid targets {loop['invalid_targets']}, "
            f"vehicle {_f(loop['elapsed_vehicle_s'], '{:.1f}')} s in {_f(loop['elapsed_wall_s'], '{:.1f}')} s wall"
        )
    lines += _link_lines(s)
    lines += wind_lines(s.get("wind"))
    for run in s.get("identify") or []:
        lines += run.get("lines", [])
    if s.get("model"):
        lines.append(f"DOB model: {s['model']['text']}")
    if s.get("model_file") or s.get("model_file_note"):
        lines.append(f"model: wrote {s['model_file']}" if s.get("model_file") else s["model_file_note"])
    gf = s.get("geofence")
    if gf:
        lines.append(f"geofence: radius {gf['radius_m']:g} m, {gf['min_alt_m']:g}-{gf['max_alt_m']:g} m: "
                     + ("; ".join(gf["breaches"]) if gf["breaches"] else "never reached"))
    lines += [e["text"] for e in s.get("events") or [] if e.get("text", "").startswith("model guard: ")]
    fs = s.get("failsafes") or []
    lines.append("failsafes: " + ("none" if not fs else "; ".join(f["text"] for f in fs)))
    if s.get("log"):
        lines.append(f"log: {s['log']}")
    if s.get("error"):
        lines.append(f"ERROR: {s['error']}")
    return "\n".join(lines)
