"""The console against the real SITL (lockstep, loopback UDP): keys in, vehicle out."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from textual.widgets import Input

from hexdob_gcs.tui.app import ConsoleApp, refresh_stats
from hexdob_gcs.tui.live import LiveBackend
from hexdob_gcs.tui.widgets import ControlPanel, LinkPanel, LogPanel, PositionPanel
from hexdob_gcs.types import LandedState

pytestmark = [pytest.mark.integration, pytest.mark.slow]

CI_HOVER = Path(__file__).resolve().parents[2] / "configs" / "missions" / "ci_hover.toml"


def _backend(wind: str = "thesis-sines", seed: int = 3, **kw: object) -> LiveBackend:
    return LiveBackend(sitl={"wind": wind, "seed": seed, "lockstep": True}, clock="lockstep", **kw)


def _text(app: ConsoleApp, cls: type) -> str:
    return str(app.query_one(cls).render())


def _log(app: ConsoleApp) -> str:
    return "\n".join(app.query_one(LogPanel).lines_text)


@pytest.mark.timeout(240)
async def test_tui_live_takeoff_dob_off_on_land(wait_for: Callable[..., Any], error_recorder: Any) -> None:
    wait_until = wait_for
    backend = _backend()
    app = ConsoleApp(backend, refresh_hz=10.0)
    rec = error_recorder
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await wait_until(pilot, lambda: app.backend_ready, 60, "the SITL and the link")
            backend.loop.add_sample_listener(rec)
            await wait_until(pilot, lambda: "● linked" in _text(app, LinkPanel), 10, "link shown")
            assert "disarmed" in _text(app, LinkPanel)

            # take-off: the vehicle arms, goes OFFBOARD and climbs to 2 m
            await pilot.press("t")
            await wait_until(pilot, lambda: app.view.activity == "holding", 90, "take-off to end")
            snap = backend.link.snapshot
            assert snap.status.armed and snap.status.landed_state == LandedState.IN_AIR
            assert snap.state is not None and abs(snap.state.position_ned_m[2] + 2.0) < 0.25
            await pilot.pause(0.3)
            assert "OFFBOARD" in _text(app, LinkPanel) and "ARMED" in _text(app, LinkPanel)
            assert "holding" in _text(app, PositionPanel)
            assert "DOB ON" in _text(app, ControlPanel)
            # which model is flown, and from where: the default airframe's shipped one
            assert "model shipped" in _text(app, ControlPanel)
            assert "DOB model: model shipped for px4-uid-" in _log(app)

            # hold with the DOB, then without it: the vehicle drifts with the wind
            rec.start("dob on")
            await backend._call(lambda: backend.hold_for(8.0))
            rec.stop()
            await pilot.press("d")
            await wait_until(pilot, lambda: not app.view.dob.enabled, 10, "DOB off")
            await pilot.pause(0.3)
            assert "DOB OFF" in _text(app, ControlPanel)
            await backend._call(lambda: backend.hold_for(3.0))  # the drift builds up
            rec.start("dob off")
            await backend._call(lambda: backend.hold_for(8.0))
            rec.stop()
            assert rec.rms("dob off") > 2.0 * rec.rms("dob on"), rec.errors.keys()
            await pilot.press("d")
            await wait_until(pilot, lambda: app.view.dob.enabled, 10, "DOB back on")
            await pilot.pause(0.3)
            assert "DOB ON" in _text(app, ControlPanel)

            # the screen kept refreshing while the loop ran (10 Hz asked; wall time, so the
            # bound only catches a stalled or runaway screen: 6.6 Hz seen with the CPU saturated)
            rs = refresh_stats(app)
            assert 3.0 <= rs["hz"] <= 13.0, rs

            # land: descends, touches down, disarms
            await pilot.press("l")
            await wait_until(pilot, lambda: app.view.activity == "landed", 90, "landing")
            snap = backend.link.snapshot
            assert not snap.status.armed
            assert snap.state is not None and snap.state.position_ned_m[2] > -0.2
            await pilot.pause(0.3)
            assert "disarmed" in _text(app, LinkPanel)
            assert "landed" in _log(app)
            stats = await backend.loop_stats()
            assert stats["invalid_targets"] == 0 and stats["watchdog_stop_events"] == 0
            await pilot.press("q")
            await wait_until(pilot, lambda: backend._done.done(), 20, "backend closed")
    finally:
        await backend.close()


@pytest.mark.timeout(120)
async def test_tui_live_refusals_say_why(tmp_path: Path, wait_for: Callable[..., Any]) -> None:
    wait_until = wait_for
    backend = _backend(wind="calm", seed=1, log_dir=str(tmp_path))
    app = ConsoleApp(backend, refresh_hz=10.0, mission_dir="")
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[[step]]\ntype = "takeoff"\n[[step]]\ntype = "goto"\nposition_ned_m = [1.0, 2.0]\n')
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await wait_until(pilot, lambda: app.backend_ready, 60, "the SITL and the link")
            tau_min = backend.controller.tau_min_s
            # land on the ground: refused by the console, with the reason
            await pilot.press("l")
            await wait_until(pilot, lambda: "land refused: not in the air" in _log(app), 10, "land refusal")
            # τ down the ladder until the stability bound refuses it, showing the bound
            for _ in range(8):
                await pilot.press("minus")
                await app.workers.wait_for_complete()
            assert f"stability bound {tau_min:.3f} s" in _log(app)
            assert backend.controller.q_tau_s >= tau_min
            await pilot.pause(0.3)
            assert f"≥{tau_min:.3f}" in _text(app, ControlPanel)
            # a broken mission file: refused with the step and the field
            await pilot.press("m")
            await pilot.pause()
            # type by setting the field: each pilot key press waits for the process to go
            # idle, which a lockstep loop in the same process never does (≈2 s per key)
            app.screen.query_one(Input).value = str(bad)
            await pilot.press("enter")
            await wait_until(pilot, lambda: "mission refused" in _log(app), 10, "mission refusal")
            assert "step 2 (goto).position_ned_m" in _log(app)
            # log start/stop writes a .tlog
            await pilot.press("r")
            await wait_until(pilot, lambda: app.view.log_path is not None, 10, "log started")
            await pilot.press("r")
            await wait_until(pilot, lambda: app.view.log_path is None, 10, "log stopped")
            logged = app.outcomes[-1].text.removeprefix("log closed: ")
            assert logged.endswith(".tlog") and logged.startswith(str(tmp_path))
            # disarming on the ground when already disarmed: the vehicle state says why
            await pilot.press("x")
            await wait_until(pilot, lambda: "disarm refused: already disarmed" in _log(app), 10, "disarm refusal")
    finally:
        await backend.close()


@pytest.mark.timeout(180)
async def test_tui_process_backend_takeoff_and_land(wait_for: Callable[..., Any]) -> None:
    """What `console`/`demo` run: the loop in a child process, the screen fed by views."""
    from hexdob_gcs.tui.proc import ProcessBackend

    wait_until = wait_for
    backend = ProcessBackend(sitl={"wind": "steady-5", "seed": 2, "lockstep": True}, clock="lockstep")
    app = ConsoleApp(backend, refresh_hz=10.0)
    try:
        async with app.run_test(size=(80, 24)) as pilot:
            await wait_until(pilot, lambda: app.backend_ready, 60, "the control process")
            await pilot.press("t")
            await wait_until(pilot, lambda: app.view.activity == "holding", 90, "take-off")
            v = app.view
            assert v.status.armed and v.position_ned_m is not None
            assert abs(v.position_ned_m[2] + 2.0) < 0.25
            assert "OFFBOARD" in _text(app, LinkPanel)
            assert len(v.history.t_s) > 10 and v.diag is not None and v.dob.enabled
            await pilot.press("l")
            await wait_until(pilot, lambda: app.view.activity == "landed", 90, "landing")
            assert not app.view.status.armed
            await pilot.press("q")
            await wait_until(pilot, lambda: bool(backend.exit_report()), 30, "the exit report")
            assert "targets sent" in backend.exit_report()[0]
    finally:
        await backend.close()


@pytest.mark.timeout(180)
async def test_tui_live_mission_file_flies_and_lands(wait_for: Callable[..., Any]) -> None:
    """The mission key flies a file with the same step runner as `hexdob-gcs fly`."""
    wait_until = wait_for
    mission = CI_HOVER
    backend = _backend(wind="steady-5", seed=4)
    app = ConsoleApp(backend, refresh_hz=10.0, mission_dir="")
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await wait_until(pilot, lambda: app.backend_ready, 60, "the SITL and the link")
            await pilot.press("m")
            await pilot.pause()
            app.screen.query_one(Input).value = str(mission)  # see the refusals test
            await pilot.press("enter")
            await wait_until(pilot, lambda: "ci-hover 2/3" in _text(app, PositionPanel)
                             or "step 2 (hold)" in _log(app), 90, "the hold step")
            await wait_until(pilot, lambda: "mission ci-hover: done" in _log(app), 120, "the mission")
            log = _log(app)
            assert "step 1 (takeoff) done" in log and "step 3 (land) done" in log, log
            snap = backend.link.snapshot
            assert not snap.status.armed
            assert snap.state is not None and snap.state.position_ned_m[2] > -0.2
    finally:
        await backend.close()
