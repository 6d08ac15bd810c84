"""The states' horizontal acceleration: the IMU's rotated specific force, or (PX4, not the
bundled SITL) the difference of the vehicle's own velocities (``TelemetryHub.horizontal_accel_source``)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from hexdob_gcs.link.flavours import BUNDLED_SITL_VENDOR_ID
from hexdob_gcs.link.hub import TelemetryHub
from hexdob_gcs.types import Autopilot, VehicleInfo

G = 9.80665


def _feed(hub: TelemetryHub, t_s: float, vel: tuple[float, float, float]) -> None:
    ms = int(round(t_s * 1000))
    hub.handle("LOCAL_POSITION_NED", SimpleNamespace(time_boot_ms=ms, x=0.0, y=0.0, z=-2.0, vx=vel[0], vy=vel[1],
                                                     vz=vel[2]), 1, 1)
    hub.handle("ATTITUDE_QUATERNION", SimpleNamespace(time_boot_ms=ms, q1=1.0, q2=0.0, q3=0.0, q4=0.0,
                                                      rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0), 1, 1)
    # level, but the accelerometer reads 0.3 m/s² forward (noise or bias): the IMU's story
    hub.handle("HIGHRES_IMU", SimpleNamespace(time_usec=ms * 1000, xacc=0.3, yacc=0.0, zacc=-G), 1, 1)


def _accels(hub: TelemetryHub) -> list[tuple[float, float, float]]:
    out = []
    for k in range(4):  # velocity north grows 0.5 m/s² (1.5 cm/s per 30 ms)
        _feed(hub, 1.0 + 0.03 * k, (0.015 * k, -0.006 * k, 0.0))
        st = hub.snapshot.state
        assert st is not None and st.t_s == pytest.approx(1.0 + 0.03 * k)
        out.append(st.accel_ned_m_s2)
    return out


@pytest.mark.parametrize(("autopilot", "bundled", "source"), [
    (Autopilot.PX4, False, "velocity"), (Autopilot.PX4, True, "imu"), (Autopilot.ARDUPILOT, False, "imu")])
def test_px4_flies_its_velocity_difference_elsewhere_the_imu(autopilot: Autopilot, bundled: bool,
                                                            source: str) -> None:
    hub = TelemetryHub(target_system=1, autopilot=autopilot)
    assert hub.horizontal_accel_source() == "imu"  # until AUTOPILOT_VERSION says what it is
    vendor = BUNDLED_SITL_VENDOR_ID if bundled else 0
    hub.info = VehicleInfo(system_id=1, vendor_id=vendor, bundled_sitl=bundled)
    assert hub.horizontal_accel_source() == source
    acc = _accels(hub)
    if source == "velocity":
        assert acc[0] == pytest.approx((0.3, 0.0, 0.0), abs=1e-6)  # no earlier velocity yet: the IMU's
        for a in acc[1:]:
            assert a == pytest.approx((0.5, -0.2, 0.0), abs=1e-4)  # vertical stays the IMU's
    else:
        for a in acc:
            assert a == pytest.approx((0.3, 0.0, 0.0), abs=1e-6)


def test_a_gap_in_the_velocities_is_not_an_acceleration_and_the_choice_can_be_forced() -> None:
    hub = TelemetryHub(target_system=1, autopilot=Autopilot.ARDUPILOT)
    hub.accel_source = "velocity"
    _feed(hub, 1.0, (0.0, 0.0, 0.0))
    _feed(hub, 1.5, (1.0, 0.0, 0.0))  # 0.5 s later: over VEL_ACCEL_MAX_DT_S, the IMU's again
    st = hub.snapshot.state
    assert st is not None and st.accel_ned_m_s2 == pytest.approx((0.3, 0.0, 0.0), abs=1e-6)
    _feed(hub, 1.52, (1.01, 0.0, 0.0))
    st = hub.snapshot.state
    assert st is not None and st.accel_ned_m_s2[0] == pytest.approx(0.5, abs=1e-3)
