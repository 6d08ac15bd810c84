"""The options several commands share, each defined once.

A command adds what it takes (``add_connect(p)``, ``add_system_id(p)``, …) instead of
spelling the option again, so ``--system-id`` means and checks the same everywhere.
Where two commands differ on purpose (``--connect`` required by ``check`` and
``signing``, defaulted by ``fly`` and ``console``; the demo's bundled-SITL wind is
``--wind``, ``fly``'s is ``--sitl``), the difference is a parameter of the function.

Nothing here imports more than argparse at import time: the parser of a command that
does not fly (``log``, ``proxy``) must stay quick.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from hexdob_gcs.cli.exits import ExitCode

#: Link backends (``hexdob_gcs.link.open_link``).
BACKENDS = ("pymavlink", "mavsdk")
#: Autopilot flavours.
AUTOPILOTS = ("px4", "ardupilot")
#: Where a vehicle's offboard port is by default (PX4's), pymavlink spelling.
DEFAULT_URL = "udpin:0.0.0.0:14540"
#: How long a command waits for the vehicle's first heartbeat by default (s).
DEFAULT_TIMEOUT_S = 10.0

_URL_FORMS = "pymavlink (udpin:H:P, tcp:H:P, /dev/ttyX,BAUD) or MAVSDK form (udpin://H:P)"

Parser = argparse.ArgumentParser | argparse._ArgumentGroup


# ---- value types (argparse ``type=``: a bad value is a usage error, exit 2) ------------


def positive_s(text: str) -> float:
    """A time in seconds above 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"{text}: give a time in seconds above 0")
    return v


def bit_rate(text: str) -> float:
    """A link rate in bits per second above 0 (``57600``, ``64k``, ``0.25M``)."""
    scale = {"k": 1e3, "m": 1e6}.get(text[-1:].lower(), 1.0)
    try:
        v = float(text[:-1] if scale != 1.0 else text) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a rate in bits/s (e.g. 64000 or 64k)") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"{text}: give a rate in bits/s above 0")
    return v


def system_id(text: str) -> int:
    """A MAVLink system id, 1..255."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number: give a MAVLink system id 1..255") from None
    if not 1 <= v <= 255:
        raise argparse.ArgumentTypeError(f"{v}: a MAVLink system id is 1..255")
    return v


# ---- the vehicle and the link -------------------------------------------------------


def add_connect(p: Parser, *, required: bool = False, default: str | None = DEFAULT_URL) -> None:
    """``--connect URL``: the vehicle.

    ``required``: no default (``check``, ``signing``). ``default=None``: the command
    chooses the default itself (``fly``: :func:`default_url` of its backend); the help
    names :data:`DEFAULT_URL` either way.
    """
    tail = "" if required else f"; default {DEFAULT_URL}"
    p.add_argument("--connect", metavar="URL", required=required, default=None if required else default,
                   help=f"the vehicle's URL, {_URL_FORMS}{tail}")


def default_url(backend: str) -> str:
    """:data:`DEFAULT_URL` in the backend's own spelling."""
    return "udpin://0.0.0.0:14540" if backend == "mavsdk" else DEFAULT_URL


def add_backend(p: Parser, *, choices: tuple[str, ...] = BACKENDS, help: str | None = None) -> None:
    """``--backend``: the link backend (default pymavlink); ``bench`` allows pymavlink only."""
    p.add_argument("--backend", choices=choices, default="pymavlink", help=help)


def add_autopilot(p: Parser, *, default: str | None = None, help: str | None = None) -> None:
    """``--autopilot px4|ardupilot``: by default found from the vehicle's heartbeat; the
    demo's bundled SITL takes ``default="px4"`` (its MAVLink face)."""
    p.add_argument("--autopilot", choices=AUTOPILOTS, default=default,
                   help=help or "force the autopilot flavour (default: from the vehicle's heartbeat)")


def add_system_id(p: Parser, *, help: str | None = None) -> None:
    """``--system-id N``: which vehicle (1..255; default None: the only autopilot there is)."""
    p.add_argument("--system-id", type=system_id, default=None, metavar="N",
                   help=help or "MAVLink system id of the vehicle (default: the only autopilot on the link; "
                                "PX4 instance i is system i + 1)")


def add_forward(p: Parser) -> None:
    """``--forward URL`` (repeatable): another ground station beside the app
    (:mod:`hexdob_gcs.flight.forwarding`); ``args.forward`` is a list."""
    p.add_argument("--forward", action="append", default=[], metavar="URL",
                   help="forward the vehicle's MAVLink to another ground station and its commands to the "
                        "vehicle (repeatable): udpout:127.0.0.1:14550 (QGroundControl), udpin:H:P or tcpin:H:P "
                        "(a MAVProxy that connects in); pymavlink backend")


def forward_problem(args: Any) -> tuple[ExitCode, str] | None:
    """Why ``--forward`` cannot be used (None when it can), checked before anything
    starts: a URL that is no forward endpoint (3, as a bad ``--connect``), the MAVSDK
    backend (2)."""
    urls = getattr(args, "forward", None) or []
    if not urls:
        return None
    if getattr(args, "backend", "pymavlink") == "mavsdk":
        return ExitCode.BAD_INPUT, ("--forward: forwarding is not wired for the MAVSDK backend yet (the app "
                                    "gets decoded messages from it, not the vehicle's frames); use --backend "
                                    "pymavlink")
    from hexdob_gcs.link.forward_io import parse_forward_url  # the link package: only when asked

    for url in urls:
        try:
            parse_forward_url(url)
        except ValueError as exc:
            return ExitCode.NO_CONNECTION, f"bad URL: {exc}"
    return None


def add_timeout(p: Parser, *, default: float = DEFAULT_TIMEOUT_S) -> None:
    """``--timeout S``: how long to wait for the vehicle (s, above 0)."""
    p.add_argument("--timeout", type=positive_s, default=default, metavar="S",
                   help=f"wait this long for the vehicle (s; default {default:g})")


def add_signing_key(p: Parser, *, required: bool = False, help: str | None = None) -> None:
    """``--signing-key FILE``: a file holding the MAVLink 2 signing passphrase."""
    p.add_argument("--signing-key", metavar="FILE", required=required, default=None,
                   help=help or "file holding the MAVLink 2 signing passphrase (its SHA-256 is the key)")


def add_failsafe(p: argparse.ArgumentParser) -> None:
    """The pre-flight failsafe check's options (``fly``, ``check``, ``console``):
    ``--configure-failsafe`` / ``--accept-failsafe-risk`` (``args.failsafe`` is
    ``"check"``, ``"configure"`` or ``"accept"``) and ``--source-system``."""
    g = p.add_argument_group("what the vehicle does if the app is gone (checked before take-off)")
    x = g.add_mutually_exclusive_group()
    x.add_argument("--configure-failsafe", dest="failsafe", action="store_const", const="configure",
                   default="check", help="set the failsafe parameters the check asks for, read them back, "
                                         "and say what changed")
    x.add_argument("--accept-failsafe-risk", dest="failsafe", action="store_const", const="accept",
                   help="fly even though the vehicle would drift or do nothing if the app were gone")
    g.add_argument("--source-system", type=system_id, default=None, metavar="N",
                   help="the app's own MAVLink system id (default: the vehicle's GCS id on ArduPilot, "
                        "MAV_GCS_SYSID, so its GCS failsafe sees the app; 245 on PX4)")


# ---- controller and configs ---------------------------------------------------------


def add_controller(p: Parser, *, several: bool = False, help: str | None = None) -> None:
    """``--controller NAME``: one of the named controllers (default dob). ``several``:
    ``--controller LIST``, comma-separated and repeatable, no default, the command checks
    the names (``bench``: it also has ``dob-off`` and the peers' own controllers)."""
    if several:
        p.add_argument("--controller", action="append", metavar="LIST", help=help)
        return
    # named_controllers pulls in scipy (1.5 s): only the commands that fly pay for it
    from hexdob_gcs.named_controllers import CONTROLLER_NAMES

    p.add_argument("--controller", choices=CONTROLLER_NAMES, default="dob", help=help)


def add_vehicle_config(p: Parser, *, help: str | None = None, metavar: str = "FILE") -> None:
    """``--vehicle-config FILE``: the vehicle TOML (default ``configs/vehicle.toml``)."""
    p.add_argument("--vehicle-config", metavar=metavar, default=None,
                   help=help or "vehicle TOML (default configs/vehicle.toml)")


def add_controller_config(p: Parser, *, flag: str = "--controller-config", help: str | None = None) -> None:
    """``--controller-config FILE`` (repeatable, later keys win; default
    ``configs/controller.toml``). ``flag``: ``analyze`` spells it ``--config``."""
    p.add_argument(flag, metavar="FILE", action="append", default=None,
                   help=help or "controller TOML (default configs/controller.toml); repeat to layer files, "
                                "later keys win (e.g. your config, then a model from 'hexdob-gcs identify --write')")


def add_configs(p: Parser) -> None:
    """``--vehicle-config`` and ``--controller-config``."""
    add_vehicle_config(p)
    add_controller_config(p)


def add_link_rate(p: Parser) -> None:
    """``--link-rate-bps``: what a radio between the app and the vehicle carries."""
    p.add_argument("--link-rate-bps", type=bit_rate, default=None, metavar="BPS",
                   help="the air rate (bits/s, half duplex) of a telemetry radio between the app and the vehicle "
                        "when the URL is not its serial device (whose baud says it): the state streams and the loop "
                        "rate are chosen to fit it, a link too slow for a usable state stream is refused before "
                        "take-off")


def add_no_identify(p: Parser) -> None:
    """``--no-identify``: a vehicle with no model of its own flies the cascade alone."""
    p.add_argument("--no-identify", action="store_true",
                   help="a vehicle with no stored model (and none given with --controller-config) flies the "
                        "cascade alone, without the DOB, instead of being identified after the take-off")


def model_policy(args: argparse.Namespace, mission: Any = None) -> str:
    """``connect(model=...)`` for the command line: the vehicle's own model, identified by
    default unless ``--no-identify`` or the mission's ``identify = "never"``."""
    never = getattr(args, "no_identify", False) or (
        mission is not None and getattr(mission.defaults, "identify", "auto") == "never")
    return "no-identify" if never else "auto"


def check_configs(args: argparse.Namespace, *, override_tau: bool = False) -> None:
    """Load both configs before anything starts: a bad file is a ConfigError (exit 2)."""
    # scipy, as in add_controller
    from hexdob_gcs.config import load_controller_config, load_vehicle_config

    load_vehicle_config(args.vehicle_config)
    load_controller_config(args.controller_config, override_tau=override_tau)


# ---- output and randomness ----------------------------------------------------------


def add_seed(p: Parser, *, default: int, of: str) -> None:
    """``--seed N``: the seed ``of`` what (``"the SITL's random draws"``, ``"the bootstrap"``)."""
    p.add_argument("--seed", type=int, default=default, metavar="N", help=f"seed of {of} (default {default})")


def add_json(p: Parser, *, what: str = "the summary") -> None:
    """``--json``: print ``what`` as one JSON object on stdout instead of text."""
    p.add_argument("--json", action="store_true", help=f"print {what} as one JSON object")


def add_json_file(p: Parser, *, what: str = "the report") -> None:
    """``--json PATH``: write ``what`` as JSON to a file (``-``: stdout) besides the text
    (``bench``; the difference from :func:`add_json` is on purpose: a report is kept)."""
    p.add_argument("--json", metavar="PATH", default=None, help=f"write {what} as JSON here ('-' for stdout)")


# ---- the bundled SITL (sitl/, started by fly --sitl and the demo) -------------------


def add_sitl_wind(p: Parser, *, flag: str = "--sitl", default: str | None = None, help: str | None = None) -> None:
    """The bundled SITL's wind (a name in ``configs/wind/`` or a TOML file): ``fly
    --sitl WIND`` starts the SITL with it, the demo's ``--wind`` always has one."""
    p.add_argument(flag, metavar="WIND", default=default,
                   help=help or "wind of the bundled SITL: a name in configs/wind/ or a TOML file"
                   + (f"; default {default}" if default else ""))


def sitl_wind_problem(flag: str, name: str | None) -> str:
    """Why the bundled SITL cannot take this wind ("" when it can): checked before
    anything starts, so a typo is a usage error (exit 2), not a SITL that dies."""
    if name is None:
        return ""
    from sitl.wind import load_wind  # numpy: only when a SITL is wanted

    try:
        load_wind(name)
    except (OSError, ValueError) as exc:
        return f"{flag} {name}: {exc}"
    return ""


def add_sitl_speed(p: Parser, *, default: float | None = None, help: str | None = None) -> None:
    """``--speed K``: the bundled SITL's clock speed-up when it free-runs."""
    p.add_argument("--speed", type=float, default=default, metavar="K",
                   help=help or "bundled SITL clock speed-up when not in lockstep")


def add_lockstep(p: Parser, *, negatable: bool, help: str) -> None:
    """``--lockstep``: the bundled SITL steps once per target. ``negatable``: also
    ``--no-lockstep``, default None (the command decides: ``fly`` by its backend);
    otherwise a plain flag, default False (the demo)."""
    if negatable:
        p.add_argument("--lockstep", dest="lockstep", action="store_true", default=None, help=help)
        p.add_argument("--no-lockstep", dest="lockstep", action="store_false")
    else:
        p.add_argument("--lockstep", action="store_true", help=help)


def add_sitl_args(p: Parser, *, help: str) -> None:
    """``--sitl-arg ARG`` (repeatable): extra arguments for ``hexdob-sitl``."""
    p.add_argument("--sitl-arg", action="append", default=[], metavar="ARG", help=help)


# ---- the console's screen (console, demo) -------------------------------------------


def add_screen(p: Parser) -> None:
    """``--rate-hz`` (control loop), ``--refresh-hz`` (screen), ``--log-dir`` (the log key)."""
    p.add_argument("--rate-hz", type=float, default=100.0, metavar="HZ", help="control loop rate (default 100)")
    p.add_argument("--refresh-hz", type=float, default=10.0, metavar="HZ",
                   help="screen refresh rate (1-60, default 10)")
    p.add_argument("--log-dir", default=".", help="where the log key writes .tlog files (default .)")


def refresh_problem(args: Any) -> str:
    """Why ``--refresh-hz`` cannot be used ("" when it can): the console takes 1-60 Hz."""
    hz = args.refresh_hz
    return "" if 1.0 <= hz <= 60.0 else f"--refresh-hz {hz:g}: use 1-60 Hz (10-20 recommended)"
