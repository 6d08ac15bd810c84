"""MAVLink 2 signing with ArduPilot's own SITL: the key handed over on the trusted port
(SERIAL0, which ArduPilot treats as USB), then a mission flown signed on SERIAL1, where
ArduPilot signs what it sends with that key; a wrong key is refused by the app."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.api import connect, run_mission
from hexdob_gcs.cli import main
from hexdob_gcs.flight.mission import parse_mission
from hexdob_gcs.link.signing import load_signing_key

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(240)]


async def test_the_app_flies_ardupilot_with_signing_on(ardupilot_factory: Any, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    ap = await ardupilot_factory(speedup=5.0)
    key_file = tmp_path / "key.txt"
    key_file.write_text("a long test passphrase for the hexa\n", encoding="ascii")
    wrong = tmp_path / "wrong.txt"
    wrong.write_text("not the key the vehicle holds\n", encoding="ascii")
    # setup on SERIAL0 (the trusted wire); the command runs its own event loop, so in a thread
    rc = await asyncio.to_thread(main, ["signing", "setup", "--connect", ap.client_url,
                                        "--signing-key", str(key_file), "--timeout", "20"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "signing set up" in out.out
    # SERIAL1 with the wrong key: ArduPilot's signed messages fail the check, nothing is accepted
    rc = await asyncio.to_thread(main, ["signing", "check", "--connect", ap.gcs_url,
                                        "--signing-key", str(wrong), "--timeout", "5"])
    out = capsys.readouterr()
    assert rc != 0, out.out
    # a short mission on SERIAL1, signed both ways
    mission = parse_mission({"mission": {"name": "signed", "climb_speed_m_s": 1.0}, "step": [
        {"type": "takeoff", "alt_m": 2.0, "settle_s": 2.0}, {"type": "hold", "duration_s": 3.0},
        {"type": "land"}]})
    async with connect(ap.gcs_url, controller="pid", failsafe="configure",
                       link_options={"signing_key": load_signing_key(key_file)}) as vehicle:
        steps = await run_mission(vehicle, mission)
        assert all(s.completed for s in steps), [s.error for s in steps]
        assert not vehicle.link.snapshot.status.armed
        mav = vehicle.link.codec.mav  # type: ignore[attr-defined]
        assert int(mav.signing.goodsig_count) > 500  # ArduPilot signed its stream with our key
        st = vehicle.link.link_status
        assert st.unsigned_rejected == 0 and st.bad_signature == 0
