"""PX4 v1.18's SIH wind through ``Px4Sitl``: the wind → ``SIH_WIND_N/E`` conversion and refusals
(no binary needed), then the real 1.18 build booted with ``steady-5`` (skipped, saying why, when
there is no PX4 build with SIH wind).

Signs: the project's wind is the air velocity (NED, where the air moves TO); SIH's parameters
give where it blows FROM. ``steady-5`` (air velocity ``[-5, 0, 0]``: 5 m/s from the north,
toward the south) is ``SIH_WIND_N = +5, SIH_WIND_E = 0``.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from pathlib import Path

import pytest

from sitl.peers.common import REPO_ROOT, PeerNotFound, pid_alive
from sitl.peers.px4 import (
    PX4_ENV,
    Px4Sitl,
    WindNotSupported,
    find_px4,
    patch_gcs_line,
    px4_has_wind,
    require_px4_with_wind,
    sih_wind_params,
)
from sitl.peers.pytest_plugin import PeerGcs
from sitl.wind import CompositeWind, ConstantWind, OneMinusCosineGust, SinesWind

GCS_LINE_117 = "mavlink start -x -u $udp_gcs_port_local -r 4000000 -f\n"
GCS_LINE_118 = "mavlink start -x -u $udp_gcs_port_local -r 4000000 -f $mavlink_network_interface_arg\n"


def _fake_build(root: Path, *, wind: bool) -> Path:
    """A folder shaped like a PX4 SITL build; its 'binary' names SIH_WIND_N when ``wind``."""
    (root / "bin").mkdir(parents=True)
    px4 = root / "bin" / "px4"
    px4.write_bytes(b"\x7fELF\0fake\0SIH_T_MAX\0" + (b"SIH_WIND_E\0SIH_WIND_N\0" if wind else b"") + b"SIM_X\0")
    px4.chmod(0o755)
    (root / "etc" / "init.d-posix").mkdir(parents=True)
    (root / "etc" / "init.d-posix" / "px4-rc.mavlink").write_text(GCS_LINE_118 if wind else GCS_LINE_117)
    (root / "commands.txt").write_text("param\nmavlink\n")
    return root


# --------------------------------------------------------------------------- no binary needed


def test_steady_wind_becomes_sih_params_blowing_from() -> None:
    assert sih_wind_params("steady-5") == {"SIH_WIND_N": 5.0, "SIH_WIND_E": 0.0}  # from the north
    assert sih_wind_params("calm") == {"SIH_WIND_N": 0.0, "SIH_WIND_E": 0.0}
    # air moving east at 3 m/s = a wind from the west = SIH_WIND_E −3 (SIH_WIND_E +5 pushes west)
    assert sih_wind_params(ConstantWind((0.0, 3.0, 0.0))) == {"SIH_WIND_N": 0.0, "SIH_WIND_E": -3.0}
    assert sih_wind_params(ConstantWind((2.0, -4.0, 0.0))) == {"SIH_WIND_N": -2.0, "SIH_WIND_E": 4.0}
    # steady parts add up; a gust of amplitude 0 and a sine of amplitude 0 are steady
    both = CompositeWind([ConstantWind((-1.0, 0.0, 0.0)), OneMinusCosineGust((-2.0, 1.0, 0.0), 0.0),
                          SinesWind("velocity", (0.0, 0.5, 0.0), [])], name="sum")
    assert sih_wind_params(both) == pytest.approx({"SIH_WIND_N": 3.0, "SIH_WIND_E": -1.5})
    assert all(str(v) != "-0.0" for v in sih_wind_params("steady-5").values())


@pytest.mark.parametrize(("wind", "why"), [
    ("gust-1cos", "gust"), ("sine-5-3", "varies in time"), ("fig8-wind", "varies in time"),
    ("dryden-light", "turbulence"), ("thesis-sines", "varies in time"), ("tether-pull", "force"),
    (ConstantWind((0.0, 0.0, 1.0), name="updraft"), "vertical"),
    (ConstantWind((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), name="push"), "acceleration"),
])
def test_a_wind_that_is_not_steady_is_refused_naming_what_is_supported(wind: object, why: str) -> None:
    with pytest.raises(WindNotSupported, match=why) as e:
        sih_wind_params(wind)  # type: ignore[arg-type]
    assert "supported on PX4: calm, steady-5" in str(e.value) and "SIH_WIND_N/E" in str(e.value)


def test_build_detection_and_the_launcher_refusals(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    new, old = _fake_build(tmp_path / "new", wind=True), _fake_build(tmp_path / "old", wind=False)
    assert px4_has_wind(new) and px4_has_wind(new / "bin" / "px4") and not px4_has_wind(old)
    assert not px4_has_wind(tmp_path / "nowhere")
    # the env var may name the folder or the binary, and it beats the defaults
    monkeypatch.setenv(PX4_ENV, str(new / "bin" / "px4"))
    assert find_px4() == new.resolve() and require_px4_with_wind() == new.resolve()
    # a 1.18-like build: steady wind in, its boot parameters ready; not steady: refused
    px = Px4Sitl(wind="steady-5", folder=new)
    assert px.has_wind and px.sih_wind == {"SIH_WIND_N": 5.0, "SIH_WIND_E": 0.0}
    assert Px4Sitl(wind="calm", folder=new).sih_wind == {}
    with pytest.raises(WindNotSupported, match="gust"):
        Px4Sitl(wind="gust-1cos", folder=new)
    with pytest.raises(ValueError, match="give the wind one way"):
        Px4Sitl(wind="steady-5", folder=new, params={"SIH_WIND_N": 3.0})
    # a build without SIH wind: only calm, and the message says what would do
    assert not Px4Sitl(wind="calm", folder=old).has_wind
    with pytest.raises(WindNotSupported, match="SIH simulator has no wind model") as e:
        Px4Sitl(wind="steady-5", folder=old)
    assert "px4-1.18" in str(e.value) and "only 'calm'" in str(e.value)
    # no build with wind anywhere: a PeerNotFound naming the places (what the fixture skips on)
    monkeypatch.setenv(PX4_ENV, str(old))
    import sitl.peers.px4 as px4mod

    monkeypatch.setattr(px4mod, "DEFAULT_PX4S", (tmp_path / "none-1", tmp_path / "none-2"))
    with pytest.raises(PeerNotFound, match=f"SIH wind.*{PX4_ENV}={old}.*none-1.*none-2"):
        require_px4_with_wind()


def test_gcs_line_gets_its_remote_port_in_both_romfs() -> None:
    pre, post = "# head\n", "mavlink stream -r 50 -s ATTITUDE -u $udp_gcs_port_local\n"
    assert patch_gcs_line(pre + GCS_LINE_117 + post, 14563) == \
        pre + "mavlink start -x -u $udp_gcs_port_local -r 4000000 -f -o 14563\n" + post
    assert patch_gcs_line(pre + GCS_LINE_118 + post, 14563) == \
        pre + "mavlink start -x -u $udp_gcs_port_local -r 4000000 -f -o 14563 $mavlink_network_interface_arg\n" + post
    from sitl.peers.common import PeerStartError

    with pytest.raises(PeerStartError, match="GCS remote port"):
        patch_gcs_line(pre + post, 14563)


async def _cli(*args: str, env: dict[str, str]) -> tuple[int, str, str]:
    p = await asyncio.create_subprocess_exec(sys.executable, "-m", "sitl.peers", *args, cwd=str(REPO_ROOT),
                                             env={**os.environ, **env}, stdout=asyncio.subprocess.PIPE,
                                             stderr=asyncio.subprocess.PIPE)
    out, err = await asyncio.wait_for(p.communicate(), 30.0)
    assert p.returncode is not None
    return p.returncode, out.decode(), err.decode()


async def test_cli_refuses_an_unsteady_wind_and_any_wind_on_a_build_without(tmp_path: Path) -> None:
    new, old = _fake_build(tmp_path / "new", wind=True), _fake_build(tmp_path / "old", wind=False)
    rc, out, err = await _cli("px4", "--wind", "dryden-light", env={PX4_ENV: str(new)})
    assert rc == 2 and "turbulence" in err and "steady-5" in err and "Traceback" not in err and out == ""
    rc, out, err = await _cli("px4", "--wind", "steady-5", env={PX4_ENV: str(old)})
    assert rc == 2 and "no wind model" in err and "Traceback" not in err and out == ""


# --------------------------------------------------------------------------- the real 1.18 build


@pytest.fixture(scope="module")
def px4_wind_folder() -> Path:
    try:
        return require_px4_with_wind()
    except PeerNotFound as exc:
        pytest.skip(f"PX4 SITL with SIH wind (v1.18) not available: {exc}")


@pytest.mark.integration
@pytest.mark.slow
async def test_px4_118_boots_with_steady_5_as_sih_wind_and_changes_it_in_flight(px4_wind_folder: Path) -> None:
    px = Px4Sitl(wind="steady-5", folder=px4_wind_folder, ready_timeout_s=25.0)
    try:
        await px.start()  # reads SIH_WIND_N/E back (onboard link) before it is ready
        assert px.has_wind and px.new_romfs and px.sih_wind == {"SIH_WIND_N": 5.0, "SIH_WIND_E": 0.0}
        log = px.log_path.read_text(errors="replace") if px.log_path else ""
        assert "SIH_WIND_N: curr: 0.0000 -> new: 5.0000" in log and "SDLOG_BACKEND: curr: 3 -> new: 0" in log
        assert "SDLOG_MODE" not in log  # 1.18: the backend alone turns logging off
        gcs = await PeerGcs.connect(px.gcs_url, target_system=px.system_id)
        try:  # read back independently, on the GCS link
            await gcs.heartbeat()
            assert await gcs.get_param("SIH_WIND_N") == pytest.approx(5.0)  # from the north, pushes south
            assert await gcs.get_param("SIH_WIND_E") == pytest.approx(0.0)
            # in flight: air moving east at 3 m/s is a wind from the west, SIH_WIND_E −3
            assert await px.set_wind(ConstantWind((0.0, 3.0, 0.0), name="east-3")) == \
                {"SIH_WIND_N": 0.0, "SIH_WIND_E": -3.0}
            assert await gcs.get_param("SIH_WIND_N") == pytest.approx(0.0)
            assert await gcs.get_param("SIH_WIND_E") == pytest.approx(-3.0)
            assert px.wind_name == "east-3"
            with pytest.raises(WindNotSupported, match="gust"):
                await px.set_wind("gust-1cos")
            assert await gcs.get_param("SIH_WIND_E") == pytest.approx(-3.0)  # unchanged by the refusal
        finally:
            gcs.close()
        assert px.ulog_paths == []
    finally:
        await px.stop()
    assert not px.running


@pytest.mark.integration
@pytest.mark.slow
async def test_cli_px4_steady_5_on_118_prints_its_wind_and_stops_on_sigterm(px4_wind_folder: Path) -> None:
    p = await asyncio.create_subprocess_exec(sys.executable, "-m", "sitl.peers", "px4", "--wind", "steady-5",
                                             cwd=str(REPO_ROOT), env={**os.environ, PX4_ENV: str(px4_wind_folder)},
                                             stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    assert p.stdout is not None and p.stderr is not None
    try:
        line = await asyncio.wait_for(p.stdout.readline(), 30.0)
        assert line, (await p.stderr.read()).decode()
        ready = json.loads(line)
        assert ready["peer"] == "px4" and ready["has_wind"] is True and ready["wind"] == "steady-5"
        assert ready["sih_wind"] == {"SIH_WIND_N": 5.0, "SIH_WIND_E": 0.0}
        p.send_signal(signal.SIGTERM)
        rc = await asyncio.wait_for(p.wait(), 20.0)
    finally:
        if p.returncode is None:
            p.kill()
            await p.wait()
    assert rc == 0 and not pid_alive(int(ready["pid"]))
