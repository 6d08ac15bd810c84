"""The app flies PX4's own SITL (SIH): on a non-default instance (system id != 1), with both
backends, a mission ends with the vehicle disarmed."""

from __future__ import annotations

from typing import Any

import pytest

from hexdob_gcs.api import connect, run_mission
from hexdob_gcs.flight.mission import parse_mission

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(240)]


# the 1.18 build flies pymavlink in tests/integration/peers/test_px4_own_model.py (the same
# asserts, on its second flight), MAVSDK here on the default build (1.18)
@pytest.mark.parametrize(("backend", "build"), [("pymavlink", "1.17"), ("mavsdk", None)])
async def test_px4_mission_on_another_instance_ends_disarmed(px4_factory: Any, backend: str,
                                                             build: str | None) -> None:
    px = await px4_factory(build=build)  # each build's own short flight; MAVSDK on the default one
    assert px.system_id != 1  # found without being told its system id
    url = px.mavsdk_url if backend == "mavsdk" else px.client_url
    # ci_hover with a shorter hold: PX4's SITL runs in real time
    mission = parse_mission({"mission": {"name": "px4-short", "climb_speed_m_s": 1.0}, "step": [
        {"type": "takeoff", "alt_m": 1.5, "settle_s": 3.0}, {"type": "hold", "duration_s": 8.0}, {"type": "land"}]})
    async with connect(url, backend, controller="pid", connect_timeout_s=20.0) as vehicle:
        assert vehicle.link.target_system == px.system_id
        steps = await run_mission(vehicle, mission)
        assert all(s.completed for s in steps)
        assert not vehicle.link.snapshot.status.armed
        st = vehicle.loop.stats()
        assert vehicle.loop.clock == "telemetry" and st["states_reused"] == 0
        assert vehicle.loop.controller.hover_thrust_norm == pytest.approx(0.5, abs=0.15)  # MPC_THR_HOVER
        assert steps[1].rms_err_m < 1.0  # 0.24 m on a quiet machine; MAVSDK's own threads under load
