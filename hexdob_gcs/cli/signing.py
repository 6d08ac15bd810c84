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

Exit status: 0 done; 2 bad arguments or key file; 3 no vehicle; 4 the vehicle did not
take (or drop) the key.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from typing import Any

EXIT_OK, EXIT_ARGS, EXIT_CONNECT, EXIT_REFUSED = 0, 2, 3, 4


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=("setup", "check", "remove"))
    p.add_argument("--connect", metavar="URL", required=True, help="vehicle URL (pymavlink or MAVSDK form)")
    p.add_argument("--signing-key", metavar="FILE", required=True, help="file holding the passphrase")
    p.add_argument("--system-id", type=int, default=None, metavar="N", help="vehicle system id (default: the only one)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="wait this long for the vehicle (s)")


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


async def _run(args: argparse.Namespace, key: bytes) -> tuple[int, str]:
    from hexdob_gcs.link import ConnectTimeout, LinkError, open_link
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
                    return EXIT_REFUSED, f"the vehicle did not come back unsigned ({counts})"
                return EXIT_OK, f"signing removed: the vehicle talks unsigned again ({counts})"
            if n < 2 or good == 0:
                what = "take the key" if args.action == "setup" else "sign with this key"
                return EXIT_REFUSED, f"the vehicle did not {what} ({counts})"
            return EXIT_OK, f"signing {'set up' if args.action == 'setup' else 'checked'}: {counts}"
    except ConnectTimeout as exc:
        return EXIT_CONNECT, f"no vehicle: {exc}"
    except LinkError as exc:
        return EXIT_CONNECT, f"link error: {exc}"


def run(args: argparse.Namespace) -> int:
    from hexdob_gcs.link.signing import SigningKeyError, load_signing_key
    from hexdob_gcs.link.urls import parse_url

    try:
        key = load_signing_key(args.signing_key)
        parse_url(args.connect)
    except SigningKeyError as exc:
        print(f"hexdob-gcs signing: {exc}", file=sys.stderr)
        return EXIT_ARGS
    except ValueError as exc:
        print(f"hexdob-gcs signing: bad URL: {exc}", file=sys.stderr)
        return EXIT_ARGS
    code, text = asyncio.run(_run(args, key))
    print(f"hexdob-gcs signing {args.action}: {text}", file=sys.stderr if code else sys.stdout)
    return code
