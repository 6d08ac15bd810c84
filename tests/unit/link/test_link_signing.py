"""MAVLink 2 signing on the pymavlink backend, against a real peer over loopback UDP."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.link import ConnectTimeout, LinkError, TelemetryTimeout, open_link
from hexdob_gcs.link.signing import SigningKeyError, enable_signing, load_signing_key

PASSPHRASE = "correct horse battery staple"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()


def test_key_file_is_a_passphrase_hashed_as_mavproxy_does(tmp_path: Path) -> None:
    f = tmp_path / "key.txt"
    f.write_text(f"  {PASSPHRASE}  \n# ignored second line\n")
    assert load_signing_key(f) == KEY  # MAVProxy: sha256(passphrase.encode('ascii'))
    with pytest.raises(SigningKeyError, match="no such file"):
        load_signing_key(tmp_path / "missing.txt")
    (tmp_path / "empty.txt").write_text("\n")
    with pytest.raises(SigningKeyError, match="empty"):
        load_signing_key(tmp_path / "empty.txt")
    (tmp_path / "bin.key").write_bytes(bytes(range(200, 232)))
    with pytest.raises(SigningKeyError, match="not ASCII"):
        load_signing_key(tmp_path / "bin.key")


async def _signed_link(peer: Any) -> Any:
    link = open_link("udpin:127.0.0.1:0", signing_key=KEY)
    await link.open()
    peer.gcs_addr = link.local_address
    return link


async def test_signed_link_talks_to_a_signed_peer_and_signs_what_it_sends(peer_factory: Any) -> None:
    peer = await peer_factory()
    enable_signing(peer.mav, KEY, link_id=7)
    link = await _signed_link(peer)
    try:
        peer.heartbeat()
        await link.wait_vehicle(2.0)
        peer.telemetry(1.0)
        assert (await link.next_state(-1.0, 1.0)).t_s == pytest.approx(1.0)
        hb = await peer.wait_for("HEARTBEAT", timeout_s=2.5)  # the peer checked its signature
        assert hb.get_signed() and peer.mav.signing.goodsig_count >= 1
        assert link.link_status.signing and link.link_status.unsigned_rejected == 0
    finally:
        await link.close()


async def test_unsigned_wrongly_signed_and_replayed_messages_are_dropped_and_counted(peer_factory: Any) -> None:
    unsigned = await peer_factory()
    link = await _signed_link(unsigned)
    try:
        unsigned.heartbeat()
        unsigned.telemetry(1.0)
        with pytest.raises(ConnectTimeout):
            await link.wait_vehicle(0.5)
        st = link.link_status
        assert st.unsigned_rejected == 5 and link.snapshot.state is None  # heartbeat + 4 telemetry
        # a vehicle signing with another key: dropped as bad signatures
        wrong = await peer_factory()
        enable_signing(wrong.mav, hashlib.sha256(b"another phrase").digest())
        wrong.gcs_addr = link.local_address  # type: ignore[attr-defined]
        wrong.heartbeat()
        wrong.telemetry(2.0)
        with pytest.raises(ConnectTimeout):
            await link.wait_vehicle(0.5)
        assert link.link_status.bad_signature == 5
        # the right key: accepted; the same signed packet again (a replay): refused
        good = await peer_factory(system=3)
        enable_signing(good.mav, KEY)
        good.gcs_addr = link.local_address  # type: ignore[attr-defined]
        good.heartbeat()
        await link.wait_vehicle(2.0)
        good.telemetry(3.0)
        assert (await link.next_state(-1.0, 1.0)).t_s == pytest.approx(3.0)
        replayed = good.last_sent  # the last HIGHRES... message: re-send the whole state
        bad_before = link.link_status.bad_signature
        good.send_raw(replayed)
        with pytest.raises(TelemetryTimeout):
            await link.next_state(3.0, 0.3)
        assert link.link_status.bad_signature == bad_before + 1
    finally:
        await link.close()


def test_mavsdk_backend_refuses_a_signing_key() -> None:
    with pytest.raises(LinkError, match="cannot sign"):
        open_link("udpin://127.0.0.1:14599", backend="mavsdk", signing_key=KEY)
