"""The model store's keys read from the bundled SITL over loopback: its identity (the uid of
its airframe, stable across connections, another for another airframe) and the
fingerprint of its attitude-loop parameters (hexdob_gcs.flight.models)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hexdob_gcs.flight.models import link_info, param_fingerprint, vehicle_identity
from hexdob_gcs.identify.vehicle import ParamFingerprint, VehicleIdentity
from hexdob_gcs.link import open_link
from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]


async def _read(sitl: SitlProcess, url: str | None = None) -> tuple[VehicleIdentity, ParamFingerprint]:
    async with open_link(url or sitl.client_url) as link:
        await link.wait_vehicle(timeout_s=10.0)
        return await vehicle_identity(link), await param_fingerprint(link)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_the_bundled_sitl_is_a_strong_identity_stable_across_connections(autopilot: str) -> None:
    async with SitlProcess(autopilot=autopilot, seed=1) as sitl:
        first, fp1 = await _read(sitl)
        second, fp2 = await _read(sitl, sitl.gcs_url)  # another connection: the GCS port
    assert not first.weak and first.uid != 0, first
    assert first.autopilot == autopilot and first.system_id == 1
    assert "bundled SITL" in first.label
    assert first.key == second.key == f"{autopilot}-uid-{first.uid:016x}"
    # its attitude-path delay (and, on the ArduPilot face, its tilt limit) is read back alike
    assert fp1.known and fp1 == fp2
    assert fp1.values["SIM_ATT_DELAY"] == pytest.approx(0.1)
    if autopilot == "ardupilot":
        assert fp1.values["ATC_ANGLE_MAX"] == pytest.approx(30.0)
        assert "MOT_THST_HOVER" not in fp1.values  # learned in flight: not the loop


async def test_another_seed_is_the_same_vehicle_another_airframe_another(tmp_path: Path) -> None:
    heavy = tmp_path / "heavy.toml"
    heavy.write_text("[vehicle]\nmass_kg = 3.2\n", encoding="utf-8")
    async with SitlProcess(seed=1) as sitl:
        default, fp_default = await _read(sitl)
    async with SitlProcess(seed=7, extra_args=["--attitude-delay-s", "0.05"]) as sitl:
        reseeded, fp_delay = await _read(sitl)
    async with SitlProcess(seed=1, extra_args=["--config", str(heavy)]) as sitl:
        other, _ = await _read(sitl)
    assert reseeded.key == default.key  # neither the seed nor the delay is the airframe
    assert fp_delay.digest != fp_default.digest  # ... but the delay is in the fingerprint
    assert other.key != default.key and not other.weak


async def test_a_vehicle_that_does_not_answer_gives_a_weak_identity_and_no_fingerprint() -> None:
    async with open_link("udpin:127.0.0.1:0") as link:
        ident = await vehicle_identity(link, timeout_s=0.3)
        fp = await param_fingerprint(link, timeout_s=0.3)
    assert ident.weak and "weak" in ident.label
    assert fp.digest == "" and not fp.known
    assert link_info("udpin:127.0.0.1:14540", "pymavlink", 100.0).scheme == "udpin"
    assert link_info("udpin://0.0.0.0:14540", "mavsdk", 50.0).scheme == "udpin"
