"""PX4's real SITL (SIH) through ``sitl.peers.Px4Sitl``: instances, system ids, links, ULog."""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from pathlib import Path

import pytest

from sitl.peers import PeerStartError, Px4Sitl
from sitl.peers.common import InstanceLock, pid_alive
from sitl.peers.px4 import WindNotSupported
from sitl.peers.pytest_plugin import PeerGcs

pytestmark = [pytest.mark.integration, pytest.mark.slow]

Factory = Callable[..., Awaitable[Px4Sitl]]
MAV_CMD_ARM = 400


@pytest.mark.parametrize("build", ["1.17", "1.18"])
async def test_nonzero_instance_reports_system_id_instance_plus_one(px4_factory: Factory, build: str) -> None:
    px = await px4_factory(params={"MPC_XY_VEL_MAX": 7.5}, build=build)
    assert px.new_romfs == (build == "1.18") and px.has_wind == (build == "1.18")
    i = px.instance
    assert i is not None and i >= 1 and px.system_id == i + 1
    assert px.mavsdk_url == f"udpin://127.0.0.1:{14540 + i}"
    assert px.gcs_url == f"udpout:127.0.0.1:{18570 + i}"
    assert px.truth_url == f"udpin:127.0.0.1:{19410 + i}"
    # the offboard/API link (what MAVSDK listens on) hears system i+1
    api = await PeerGcs.connect(px.client_url, target_system=i + 1)
    try:
        hb = await api.heartbeat()
        assert hb.get_srcSystem() == i + 1 and hb.autopilot == 12  # MAV_AUTOPILOT_PX4
    finally:
        api.close()
    # the GCS link, talking first (udpout), reads the boot parameter back
    gcs = await PeerGcs.connect(px.gcs_url, target_system=i + 1)
    try:
        await gcs.heartbeat()
        assert await gcs.get_param("MPC_XY_VEL_MAX") == pytest.approx(7.5)
        # ready means armable: PX4 arms (and disarms) at once
        assert await gcs.command(MAV_CMD_ARM, 1) == 0
        assert await gcs.command(MAV_CMD_ARM, 0) == 0
    finally:
        gcs.close()
    # SIH ground truth on its own port
    truth = await PeerGcs.connect(px.truth_url, target_system=i + 1)
    try:
        m = await truth.conn.wait_type("HIL_STATE_QUATERNION", 10.0)
        assert abs(m.lat * 1e-7 - px.home[0]) < 1e-3  # type: ignore[index]
    finally:
        truth.close()
    assert px.ready_wall_s is not None and px.ready_wall_s < px.ready_timeout_s


async def test_stop_leaves_no_process_and_frees_the_instance(px4_factory: Factory) -> None:
    px = await px4_factory()
    pid, workdir, i = px.pid, px.workdir, px.instance
    assert pid is not None and pid_alive(pid) and workdir is not None and workdir.exists()
    assert "Ready for takeoff" in (px.log_path.read_text() if px.log_path else "")
    await px.stop()
    assert not pid_alive(pid) and not workdir.exists()
    assert i is not None
    lock = InstanceLock("px4", i)
    assert lock.acquire()
    lock.release()


async def test_two_px4_at_once_and_a_busy_fixed_instance(px4_factory: Factory) -> None:
    import asyncio

    a, b = await asyncio.gather(px4_factory(), px4_factory())
    assert a.instance != b.instance and a.system_id != b.system_id
    with pytest.raises(PeerStartError, match=f"instance {a.instance} is busy"):
        await Px4Sitl(instance=a.instance, folder=a.folder).start()


async def test_ulog_on_keeps_a_ulg_and_off_writes_none(px4_factory: Factory) -> None:
    import asyncio

    on, off = await asyncio.gather(px4_factory(ulog=True), px4_factory(ulog=False, keep_files=True))
    for px in (on, off):  # arm and disarm both: PX4 logs at least while armed
        gcs = await PeerGcs.connect(px.gcs_url, target_system=px.system_id)
        try:
            await gcs.heartbeat()
            assert await gcs.command(MAV_CMD_ARM, 1) == 0
            assert await gcs.command(MAV_CMD_ARM, 0) == 0
        finally:
            gcs.close()
    await on.stop()
    await off.stop()
    assert on.ulog_paths and all(p.stat().st_size > 1000 for p in on.ulog_paths)
    assert off.ulog_paths == []
    for px in (on, off):  # kept on request: clean up
        import shutil

        assert px.workdir is not None
        shutil.rmtree(px.workdir)


def test_a_build_by_its_name_and_its_own_variable(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sitl.peers.common import PeerNotFound
    from sitl.peers.px4 import require_px4_build

    monkeypatch.setenv("HEXDOB_PX4_118_SITL", str(tmp_path / "nowhere"))
    with pytest.raises(PeerNotFound, match="build 1.18.*HEXDOB_PX4_118_SITL=.*nowhere"):
        Px4Sitl(build="1.18")
    with pytest.raises(ValueError, match="one of 1.17, 1.18"):
        require_px4_build("1.16")
    with pytest.raises(ValueError, match="one way"):
        Px4Sitl(build="1.17", folder=tmp_path)


def test_wind_is_refused_for_sih() -> None:
    # the v1.17 build has no wind at all; v1.18's SIH takes only a steady horizontal one
    from sitl.peers.px4 import DEFAULT_PX4_117, px4_has_wind

    if DEFAULT_PX4_117.is_dir() and not px4_has_wind(DEFAULT_PX4_117):
        with pytest.raises(WindNotSupported, match="SIH simulator has no wind"):
            Px4Sitl(wind="steady-5", folder=DEFAULT_PX4_117)
    with pytest.raises(WindNotSupported, match="gust"):
        Px4Sitl(wind="gust-1cos")
    Px4Sitl(wind="calm")  # calm is fine
