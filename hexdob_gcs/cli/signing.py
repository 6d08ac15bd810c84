"""``hexdob-gcs signing``: hand a MAVLink 2 signing key to a vehicle, check it, remove it.

::

    echo 'my long secret phrase' > key.txt
    hexdob-gcs signing setup  --connect tcp:127.0.0.1:5760 --signing-key key.txt
    hexdob-gcs signing check  --connect tcp:127.0.0.1:5760 --signing-key key.txt
    hexdob-gcs fly hover      --connect tcp:127.0.0.1:5760 --signing-key key.txt
    hexdob-gcs signing remove --connect tcp:127.0.0.1:5760 --signing-key key.txt

The key file holds a passphrase; the key is its SHA-256 (MAVProxy's ``signing setup``),
so MAVProxy and the app can share it. ``setup`` sends SETUP_SIGNING **in the clear**: do
it over a link you trust (USB, a wire, loopback), never over the radio. It then checks
that the vehicle's messages come back signed with that key. ``check`` connects with the
key and reports what was accepted and refused. ``remove`` sends the all-zero key (the
vehicle stops signing) and checks that unsigned messages come back.

Exit status (:class:`~hexdob_gcs.cli.exits.ExitCode`): 0 done; 2 bad arguments or key
file; 3 bad URL or no vehicle; 4 the vehicle did not take (or drop) the key.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from typing import Any

from hexdob_gcs.cli import exits
from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=("setup", "check", "remove"))
    opt.add_connect(p, required=True)
    opt.add_signing_key(p, required=True, help="file holding the passphrase")
    opt.add_system_id(p)
    opt.add_timeout(p)


async def _heartbeats(link: Any, n: int, timeout_s: float) -> int:
    """Wait for ``n`` more heartbeats of the vehicle; return how many came."""
    got = 0
    done = asyncio.Event()

    def on_event(ev: Any) -> None:
        nonlocal got
        from hexdob_gcs.types import Heartbeat

        if isinstance(ev, Heartbeat):
            got += 1
            if got >= n:
                done.set()

    remove = link.add_listener(on_event)
    try:
        async with asyncio.timeout(timeout_s):
            await done.wait()
    except TimeoutError:
        pass
    finally:
        remove()
    return got


async def _run(args: argparse.Namespace, key: bytes) -> tuple[ExitCode, str]:
    from hexdob_gcs.link import LinkError, open_link
    from hexdob_gcs.link.signing import enable_signing

    signed_from_start = args.action in ("check", "remove")
    opts: dict[str, Any] = {"signing_key": key} if signed_from_start else {}
    try:
        async with open_link(args.connect, target_system=args.system_id, **opts) as link:
            await link.wait_vehicle(timeout_s=args.timeout)
            mav = link.codec.mav  # type: ignore[attr-defined]
            if args.action == "setup":
                await link.setup_vehicle_signing(key)  # type: ignore[attr-defined]
                enable_signing(mav, key, link_id=1)
            elif args.action == "remove":
                await link.setup_vehicle_signing(remove=True)  # type: ignore[attr-defined]
                mav.signing.secret_key = None
                mav.signing.sign_outgoing = False
            good0 = int(mav.signing.goodsig_count)
            n = await _heartbeats(link, 2, 3.5)
            st = link.link_status
            good = int(mav.signing.goodsig_count) - good0
            counts = (f"accepted {n} heartbeats, {good} signed messages; refused {st.unsigned_rejected} unsigned, "
                      f"{st.bad_signature} wrongly signed")
            if args.action == "remove":
                if n < 2:
                    return ExitCode.REFUSED, f"the vehicle did not come back unsigned ({counts})"
                return ExitCode.OK, f"signing removed: the vehicle talks unsigned again ({counts})"
            if n < 2 or good == 0:
                what = "take the key" if args.action == "setup" else "sign with this key"
                return ExitCode.REFUSED, f"the vehicle did not {what} ({counts})"
            return ExitCode.OK, f"signing {'set up' if args.action == 'setup' else 'checked'}: {counts}"
    except LinkError as exc:
        known = exits.for_error(exc)
        if known is None:
            raise
        return known


def run(args: argparse.Namespace) -> ExitCode:
    from hexdob_gcs.link.signing import SigningKeyError, load_signing_key
    from hexdob_gcs.link.urls import parse_url

    try:
        key = load_signing_key(args.signing_key)
        parse_url(args.connect)
    except SigningKeyError as exc:
        print(f"hexdob-gcs signing: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except ValueError as exc:  # UnsupportedUrl: the table's "bad URL", as for fly and check
        print(f"hexdob-gcs signing: bad URL: {exc}", file=sys.stderr)
        return ExitCode.NO_CONNECTION
    code, text = asyncio.run(_run(args, key))
    print(f"hexdob-gcs signing {args.action}: {text}", file=sys.stderr if code else sys.stdout)
    return code
