"""The vehicle's identity and parameter fingerprint read over a link (hexdob_gcs.flight.models),
on links that answer, answer in part, refuse or never answer: bounded and never raising."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from hexdob_gcs.flight.models import link_info, param_fingerprint, read_params, vehicle_identity
from hexdob_gcs.link.base import LinkError
from hexdob_gcs.link.hub import uid2_bytes
from hexdob_gcs.types import Autopilot, VehicleInfo


class FakeLink:
    """What the readers use of a VehicleLink: autopilot, system id, AUTOPILOT_VERSION, get_param.

    ``params`` answers; a name missing never answers (the read times out); ``refuse``
    makes every read a LinkError, as a backend without parameters does.
    """

    def __init__(self, autopilot: Autopilot = Autopilot.ARDUPILOT, info: VehicleInfo | None = None,
                 params: dict[str, float] | None = None, refuse: bool = False) -> None:
        self.autopilot = autopilot
        self.target_system = 3
        self.vehicle_info = info
        self.params = params or {}
        self.refuse = refuse
        self.asked: list[str] = []

    async def wait_vehicle_info(self, timeout_s: float) -> VehicleInfo | None:
        return self.vehicle_info

    async def get_param(self, name: str, timeout_s: float = 2.0) -> float | None:
        self.asked.append(name)
        if self.refuse:
            raise LinkError("this backend cannot read parameters")
        if name not in self.params:
            await asyncio.Event().wait()  # never answers: the reader's bound ends it
        return self.params[name]


async def test_a_uid_is_a_strong_identity_without_reading_the_frame() -> None:
    link = FakeLink(info=VehicleInfo(system_id=3, uid=0xABC, flight_sw_version=(4 << 24) | (6 << 16)))
    ident = await vehicle_identity(link, timeout_s=0.05)
    assert not ident.weak and ident.key == "ardupilot-uid-0000000000000abc"
    assert ident.system_id == 3 and "4.6.0" in ident.label and link.asked == []
    uid2 = FakeLink(Autopilot.PX4, VehicleInfo(system_id=3, uid2=bytes(range(1, 19))))
    assert (await vehicle_identity(uid2, timeout_s=0.05)).key == "px4-uid2-" + bytes(range(1, 19)).hex()


async def test_no_uid_falls_back_to_the_frame_parameters_and_is_weak() -> None:
    link = FakeLink(info=VehicleInfo(system_id=3), params={"FRAME_CLASS": 2.0})  # FRAME_TYPE never answers
    ident = await asyncio.wait_for(vehicle_identity(link, timeout_s=0.05), 2.0)
    assert ident.weak and ident.key == "ardupilot-sys3-frame_class-2"
    assert sorted(link.asked) == ["FRAME_CLASS", "FRAME_TYPE"]
    silent = FakeLink(Autopilot.PX4, info=None)
    ident = await asyncio.wait_for(vehicle_identity(silent, timeout_s=0.05), 2.0)
    assert ident.weak and ident.key == "px4-sys3" and "no AUTOPILOT_VERSION" in ident.label


async def test_the_fingerprint_reads_the_attitude_parameters_and_never_raises() -> None:
    params = {"ATC_RAT_RLL_P": 0.135, "ATC_ANGLE_MAX": 30.0, "INS_GYRO_FILTER": 20.0}
    fp = await asyncio.wait_for(param_fingerprint(FakeLink(params=params), timeout_s=0.05), 2.0)
    assert fp.known and fp.values == params
    bundled = FakeLink(info=VehicleInfo(system_id=1, bundled_sitl=True), params={"SIM_ATT_DELAY": 0.1})
    assert (await param_fingerprint(bundled, timeout_s=0.05)).values == {"SIM_ATT_DELAY": pytest.approx(0.1)}
    assert "SIM_ATT_DELAY" not in FakeLink().asked  # only the bundled SITL is asked for it
    refused = await param_fingerprint(FakeLink(refuse=True), timeout_s=0.05)
    assert refused.digest == "" and not refused.known
    assert (await param_fingerprint(FakeLink(Autopilot.GENERIC), timeout_s=0.05)).digest == ""


async def test_read_params_is_bounded_even_when_every_read_hangs() -> None:
    class Hangs(FakeLink):
        async def get_param(self, name: str, timeout_s: float = 2.0) -> float | None:
            await asyncio.Event().wait()  # ignores its own timeout
            return None

    got = await asyncio.wait_for(read_params(Hangs(), ["ATC_RAT_RLL_P", "MOT_SPIN_MIN"], timeout_s=0.05), 2.0)
    assert got == {"ATC_RAT_RLL_P": None, "MOT_SPIN_MIN": None}
    assert await read_params(Hangs(), [], timeout_s=0.05) == {}


@pytest.mark.parametrize(("field", "want"), [
    (list(range(18)), bytes(range(18))), ([0] * 18, b""), (None, b""), ("ab", b"ab"), (object(), b""),
])
def test_uid2_as_the_backends_give_it(field: Any, want: bytes) -> None:
    assert uid2_bytes(field) == want


def test_link_info_names_the_transport() -> None:
    assert link_info("tcp:127.0.0.1:5760", "pymavlink", 100.0).scheme == "tcp"
    assert link_info("serial:///dev/ttyUSB0:57600", "mavsdk", 50.0).scheme == "serial"
    assert link_info("/dev/ttyACM0,115200", "pymavlink", 100.0).scheme == "serial"
    info = link_info("bogus://x", "pymavlink", 100.0)
    assert info.scheme == "bogus" and info.backend == "pymavlink" and info.loop_rate_hz == 100.0
