"""The bundled SITL with a signing key: only correctly signed messages are acted on."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.link.signing import enable_signing
from sitl.launcher import REPO_ROOT, SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

PASSPHRASE = "sitl signing test phrase"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    f = tmp_path / "signing.key"
    f.write_text(PASSPHRASE + "\n")
    return f


def _arm_attempt(c: Any, timeout_s: float = 1.0) -> Any:
    """One COMMAND_LONG arm; the ACK, or None if the SITL ignored it."""
    c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        m = c.recv(min(left, 0.5))
        if m is not None and m.get_type() == "COMMAND_ACK" and m.command == 400:
            return m
    return None


async def test_sitl_drops_unsigned_wrong_and_replayed_messages(key_file: Path, mav_client: Any) -> None:
    async with SitlProcess(wind="calm", seed=1, gcs=False,
                           extra_args=["--signing-key", str(key_file)]) as sitl:
        # an unsigned client: hears the vehicle (which signs), but nothing it sends is acted on
        unsigned = mav_client(sitl.client_url)
        hb = unsigned.heartbeat()
        assert hb.get_header().incompat_flags & 1  # MAVLINK_IFLAG_SIGNED
        for _ in range(3):
            assert _arm_attempt(unsigned) is None
        unsigned.close()
        # a client signing with another key: the same
        wrong = mav_client(sitl.client_url)
        enable_signing(wrong.conn.mav, hashlib.sha256(b"not the key").digest())
        wrong.recv(1.0)  # it cannot read the vehicle either, but learns where to send
        for _ in range(3):
            assert _arm_attempt(wrong) is None
        wrong.close()
        # the right key: accepted; the very same signed packet again (a replay): refused
        good = mav_client(sitl.client_url)
        enable_signing(good.conn.mav, KEY)
        good.heartbeat()
        arm = good.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(good.mav)
        good.conn.write(arm)
        assert good.wait("COMMAND_ACK", lambda m: m.command == 400).result == 0
        assert good.heartbeat().base_mode & 128
        good.mav.command_long_send(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)  # disarm (on the ground)
        assert good.wait("COMMAND_ACK", lambda m: m.command == 400).result == 0
        good.conn.write(arm)  # the recorded signed arm, replayed
        good.barrier()  # a fresh signed request: everything before it has been handled
        assert not good.heartbeat().base_mode & 128
    counts = sitl.exit_counts()
    assert counts["api_rx_unsigned"] >= 3  # the unsigned arms (and heartbeats) dropped
    assert counts["api_rx_bad_signature"] >= 4  # the wrongly signed arms, and the replay


def test_fly_with_signing_against_the_signed_sitl(key_file: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "hexdob_gcs.cli", "fly", "ci_hover", "--sitl", "calm",
                        "--signing-key", str(key_file), "--json"],
                       capture_output=True, text=True, timeout=120, cwd=str(REPO_ROOT), check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout)
    assert all(s["completed"] for s in summary["steps"])
