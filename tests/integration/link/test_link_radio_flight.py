"""Flown over a radio (issue 19), against the bundled SITL in real time behind the fault proxy:

- ``hexdob-gcs fly`` on the pty of a SiK-class radio at 57600 baud, the device URL exactly as a
  user gives it: the state streams and the loop rate chosen to fit the radio, the mission
  flown whole, the radio's buffer not overrun;
- a step in the link's delay mid-hold (20 → 120 ms each way): the DOB's model follows it
  (the modelled delay the new round trip, τ not below the bound), the hold goes on;
- a link too slow for any usable state stream refused before anything is opened.

Waits are on the vehicle's own time (holds) and on messages, with deadlines; bounds are
generous (a loaded 2-core machine adds delay).
"""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.api import connect
from hexdob_gcs.control.stability import tau_min_delay
from hexdob_gcs.proxy import FaultProxy
from sitl.launcher import REPO_ROOT, SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.timeout(330)]

SHORT_MISSION = """
[mission]
name = "radio-hover"
dob = true
climb_speed_m_s = 1.0

[[step]]
type = "takeoff"
alt_m = 1.5
settle_s = 2.0

[[step]]
type = "hold"
duration_s = 8.0

[[step]]
type = "land"
"""


async def _fly(*args: str, timeout_s: float = 270.0) -> tuple[int, dict[str, Any], str]:
    """``hexdob-gcs fly ARGS --json`` as a subprocess (the proxy runs on this event loop)."""
    p = await asyncio.create_subprocess_exec(sys.executable, "-m", "hexdob_gcs", "fly", *args, "--json",
                                             cwd=str(REPO_ROOT), stdout=asyncio.subprocess.PIPE,
                                             stderr=asyncio.subprocess.PIPE)
    try:
        out, err = await asyncio.wait_for(p.communicate(), timeout_s)
    except TimeoutError:
        p.kill()
        await p.wait()
        raise
    lines = out.decode().strip().splitlines()
    assert p.returncode is not None
    return p.returncode, (json.loads(lines[-1]) if lines else {}), err.decode()


async def _sample(proxy: FaultProxy, out: list[dict[str, Any]]) -> None:
    """The proxy's counters once a second of the loop's clock (a measurement, not a wait)."""
    while True:
        out.append(proxy.stats())
        await asyncio.sleep(1.0)


async def test_fly_over_a_sik_radio_on_its_serial_device(tmp_path: Path) -> None:
    mission = tmp_path / "hover.toml"
    mission.write_text(SHORT_MISSION, encoding="utf-8")
    async with SitlProcess(wind="calm", seed=4, gcs=False) as sitl, \
            FaultProxy("pty:57600", sitl.client_url, "sik-57k6", seed=2, stats_interval_s=0) as proxy:
        await proxy.wait_vehicle(20.0)
        samples: list[dict[str, Any]] = []
        sampler = asyncio.create_task(_sample(proxy, samples))
        try:
            code, s, err = await _fly(str(mission), "--connect", proxy.app_url, "--timeout", "30")
        finally:
            sampler.cancel()
    assert code == 0, (err[-2000:], s.get("error"))
    assert all(st["completed"] for st in s["steps"]), s["steps"]
    streams = s["link"]["streams"]
    # 57600 baud, half duplex, 20 bytes of radio framing a frame: 10-16 Hz of state and
    # targets fit; the SITL's truth and the Euler angles are not asked for
    assert 10.0 <= streams["state_hz"] <= 16.0 and set(streams["dropped"]) == {"DEBUG_VECT", "ATTITUDE"}, streams
    assert streams["down_Bps"] + streams["up_Bps"] <= 0.75 * 5760
    assert s["loop"]["telemetry_rate_hz"] <= streams["state_hz"] * 1.1
    assert s["link"]["timesync_answered"] >= 3 and math.isfinite(s["link"]["rtt_s"])
    hold = next(st for st in s["steps"] if st["name"] == "hold")
    assert hold["rms_horizontal_error_m"] < 0.5  # calm air, 10-16 Hz through the radio
    # once the app's plan is in force (the last 10 s of the flight: before it, the SITL's
    # default 50 Hz streams fill the radio while the app connects), what it asked for fits
    # the radio: its buffer drops next to nothing (56-62 % of the default streams, docs/radio.md)
    assert len(samples) > 12
    a, b = samples[-11], samples[-1]
    for d, share in (("downlink", 0.05), ("uplink", 0.02)):
        frames = b[d]["frames_in"] - a[d]["frames_in"]
        drops = b[d]["dropped"]["queue"] - a[d]["dropped"]["queue"]
        assert frames > 50 and drops <= share * frames, (d, frames, drops)
    assert s["loop"]["deadline_fallbacks"] <= 0.2 * s["loop"]["sent"]


async def test_a_step_in_the_link_delay_is_followed_by_the_dobs_model() -> None:
    async with SitlProcess(wind="calm", seed=6, gcs=False) as sitl, \
            FaultProxy("udpin:127.0.0.1:0", sitl.client_url, "clean", seed=3, overrides={"both.delay_s": 0.020},
                       stats_interval_s=0) as proxy, \
            connect(proxy.app_url, "pymavlink", "dob", on_exit="land") as vehicle:
        keeper = vehicle.link_keeper
        assert keeper is not None
        await vehicle.takeoff(1.5, climb_speed_m_s=1.0, settle_s=2.0)
        await vehicle.hold(3.0)
        before = len(keeper.changes)
        t_step = time.monotonic()
        proxy.set_profile("clean", {"both.delay_s": 0.120})
        for _ in range(12):  # up to 12 s of vehicle time for the model to follow
            await vehicle.hold(1.0)
            if keeper.changes[before:] and keeper.changes[-1]["round_trip_s"] > 0.2:
                break
        change = keeper.changes[-1]
        assert 0.2 < change["round_trip_s"] < 0.6, keeper.changes
        # a figure, not a timing decision: the bound is generous (the goal, 3 s, is the bench's)
        print(f"20 -> 120 ms each way: the DOB models {change['model_delay_s'] * 1e3:.0f} ms "
              f"{change['t_mono_s'] - t_step:.2f} s after the step, tau {change['q_tau_s']:.3f} s")
        ctl = vehicle.loop.controller
        assert ctl.model_delay_s == pytest.approx(change["model_delay_s"], abs=1e-3)
        assert ctl.model_delay_s > 0.15 and ctl.q_tau_s >= tau_min_delay(ctl.analysis_delay_s)
        hold = await vehicle.hold(5.0)
        assert hold.rms_err_m < 0.5 and vehicle.loop.stats()["watchdog_stop_events"] == 0
        assert [e for e in vehicle.events if e.kind == "link" and "the DOB models" in e.text]
        # back to the short link for the landing (a landing over 240 ms of round trip on a
        # loaded machine once took over its 60 s of vehicle time: noted, not this test's case)
        proxy.set_profile("clean", {"both.delay_s": 0.020})
        await vehicle.land()


def test_a_link_too_slow_for_any_state_stream_is_refused_before_anything_opens(tmp_path: Path) -> None:
    mission = tmp_path / "hover.toml"
    mission.write_text(SHORT_MISSION, encoding="utf-8")
    # no such device: the refusal comes before the app tries to open it
    r = subprocess.run([sys.executable, "-m", "hexdob_gcs", "fly", str(mission), "--connect",
                        "/dev/ttyHEXDOB-NONE,9600"], capture_output=True, text=True, timeout=60,
                       cwd=REPO_ROOT)
    assert r.returncode == 2, r.stderr
    assert "link too slow" in r.stderr and "9600 baud" in r.stderr and "B/s" in r.stderr
    assert "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "hexdob_gcs", "fly", str(mission), "--connect", "udpin:127.0.0.1:9",
                        "--link-rate-bps", "12k"], capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert r.returncode == 2 and "link too slow" in r.stderr and "12000 bit/s" in r.stderr, r.stderr
