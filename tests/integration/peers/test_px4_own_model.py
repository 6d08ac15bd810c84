"""The vehicle's own model on PX4's own SITL (SIH quadrotor, calm), as ``fly`` flies a new
user's first flight: no model given, an empty store: the cascade alone holds (DOB held
off), the identify step fits PX4's attitude loop, the DOB flies the fit and its check
against the cascade alone keeps it and stores it under PX4's uid; the next connection to
the same vehicle flies from the store. The DOB's acceleration on PX4 is its own EKF
velocity's difference (``TelemetryHub.horizontal_accel_source``): on HIGHRES_IMU the check
dropped the fit (0.32 m against the cascade's 0.14 m). Skipped, saying why, without PX4."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.api import connect
from hexdob_gcs.flight import ownmodel
from hexdob_gcs.identify.store import ModelStore

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(360)]


async def test_px4_is_identified_from_the_defaults_kept_by_the_check_then_flown_from_the_store(
        px4_factory: Any, tmp_path: Path) -> None:
    px = await px4_factory()
    store = ModelStore(tmp_path / "store")
    opts: dict[str, Any] = {"on_exit": "land", "failsafe": "configure", "connect_timeout_s": 30.0,
                            "model": "auto", "model_store": store}
    async with connect(px.client_url, "pymavlink", "dob", **opts) as vehicle:
        choice = vehicle.model_choice
        assert choice.source == "identify" and vehicle.dob_inhibited, choice.text
        assert vehicle.link.hub.horizontal_accel_source() == "velocity"
        await vehicle.takeoff(2.0, climb_speed_m_s=1.0, settle_s=2.0)
        run = await ownmodel.identify_now(vehicle)
        assert run.applied, run.lines()
        if not (choice.verdict or {}).get("kept", True):
            # SIH's GPS wander (0.26-0.32 m for the cascade alone between holds) and a loaded
            # machine can put one verify hold over its limit: identify again, as a user presses
            # i, and the second fit must be kept
            run = await ownmodel.identify_now(vehicle)
            assert run.applied, run.lines()
        for ax, m in run.models.items():  # PX4's attitude loop: about 9.5 rad/s, 60 ms
            assert m["kind"] == "second-order" and 0.03 <= m["delay_s"] <= 0.12, (ax, m)
            assert 5.0 < m["params"]["omega_rad_s"] < 15.0, (ax, m)
        v = choice.verdict
        assert v is not None and v["kept"], (choice.text, v)
        assert not vehicle.dob_inhibited and choice.source == "identified", choice.text
        assert choice.stored_path is not None and choice.stored_path.is_file()
        assert choice.stored_path == store.path_of(choice.identity.key)
        await vehicle.land()
        assert not vehicle.link.snapshot.status.armed
    # asyncio closes a UDP socket on the loop's next iteration (call_soon), after the link's
    # close has returned: one zero-length yield frees the port (not a wait for time)
    await asyncio.sleep(0)
    async with connect(px.client_url, "pymavlink", "dob", **opts) as again:
        assert again.model_choice.source == "stored", again.model_choice.text
        assert again.model_choice.path == choice.stored_path and not again.dob_inhibited
        # the 1.18 build's pymavlink flight of test_real_px4 (this test flies that build):
        # an instance other than 0, found without being told its system id
        assert px.system_id != 1 and again.link.target_system == px.system_id
        assert again.loop.controller.hover_thrust_norm == pytest.approx(0.5, abs=0.15)  # MPC_THR_HOVER
        await again.takeoff(1.5, climb_speed_m_s=1.0, settle_s=1.0)
        st = await again.hold(6.0)
        assert st.rms_err_m < 1.0, st.as_dict()
        stats = again.loop.stats()
        assert stats["invalid_targets"] == 0 and stats["states_reused"] == 0 and again.loop.clock == "telemetry"
        await again.land()
        assert not again.link.snapshot.status.armed
