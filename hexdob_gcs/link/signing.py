"""MAVLink 2 message signing: the key file, the timestamp, what may come unsigned.

The key file holds a passphrase (one line of ASCII text); the 32-byte secret key is its
SHA-256, exactly as MAVProxy's ``signing setup PASSPHRASE`` derives it, so the app, the
bundled SITL, MAVProxy and an autopilot set up by any of them share one key.

With a key, a link signs everything it sends and accepts only correctly signed messages
(pymavlink checks the HMAC and rejects a timestamp not newer than the last one of the
same stream: a replayed message is refused). The one exception is what a local radio
modem sends (RADIO, RADIO_STATUS), which cannot sign, as in MAVProxy.

Timestamps count 10 µs units since 2015-01-01 00:00 UTC (the MAVLink signing epoch).
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Any

#: Unix time of the MAVLink signing epoch (2015-01-01 00:00 UTC).
SIGNING_EPOCH_UNIX_S = 1420070400
#: Messages accepted unsigned on a signed link: a radio modem's own (RADIO, RADIO_STATUS).
UNSIGNED_ALLOWED = frozenset({166, 109})


class SigningKeyError(ValueError):
    """The signing key file is missing, empty or not a passphrase; the message says how to fix it."""


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte secret key of a passphrase: SHA-256 of its ASCII bytes (MAVProxy's rule)."""
    try:
        raw = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise SigningKeyError("the signing passphrase must be ASCII text (MAVProxy's rule)") from None
    return hashlib.sha256(raw).digest()


def load_signing_key(path: str | Path) -> bytes:
    """Read a passphrase file (first line, surrounding whitespace stripped) into a key.

    Raises
    ------
    SigningKeyError
        naming the file and what is wrong with it.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except FileNotFoundError:
        raise SigningKeyError(f"--signing-key {p}: no such file; write the passphrase into it "
                              "(one line), e.g. `echo 'my secret phrase' > key.txt`") from None
    except UnicodeDecodeError:
        raise SigningKeyError(f"--signing-key {p}: not ASCII text; the file holds a passphrase "
                              "(one line of text), not a binary key") from None
    except OSError as exc:
        raise SigningKeyError(f"--signing-key {p}: cannot read it: {exc.strerror or exc}") from None
    lines = text.splitlines()
    passphrase = lines[0].strip() if lines else ""
    if not passphrase:
        raise SigningKeyError(f"--signing-key {p}: the file is empty; write the passphrase on its first line")
    return key_from_passphrase(passphrase)


def signing_timestamp(unix_s: float | None = None) -> int:
    """The signing timestamp now (10 µs units since the MAVLink signing epoch)."""
    now = time.time() if unix_s is None else unix_s
    return int(max(0.0, now - SIGNING_EPOCH_UNIX_S) * 1e5)


def allow_unsigned(_mav: Any, msg_id: int) -> bool:
    """pymavlink's ``allow_unsigned_callback``: only a radio modem's own messages."""
    return msg_id in UNSIGNED_ALLOWED


def enable_signing(mav: Any, key: bytes, link_id: int = 0, timestamp: int | None = None) -> None:
    """Sign what ``mav`` (a pymavlink ``MAVLink`` object) packs and refuse unsigned input."""
    if len(key) != 32:
        raise SigningKeyError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
    mav.signing.secret_key = bytes(key)
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = allow_unsigned
    mav.signing.link_id = int(link_id) & 0xFF
    mav.signing.timestamp = signing_timestamp() if timestamp is None else int(timestamp)
