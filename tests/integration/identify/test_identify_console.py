"""The console's identify key: with the fixed backend (what the key asks for, what the screen
says), and once live against the bundled SITL (lockstep), where the DOB switches model."""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from typing import Any

import pytest
from textual.pilot import Pilot

from hexdob_gcs.tui.app import ConsoleApp
from hexdob_gcs.tui.backend import FixedBackend
from hexdob_gcs.tui.widgets import ControlPanel, LogPanel


def _log(app: ConsoleApp) -> str:
    return "\n".join(app.query_one(LogPanel).lines_text)


async def _wait(pilot: Pilot[Any], pred: Callable[[], bool], timeout_s: float, what: str,
                app: ConsoleApp | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            tail = _log(app)[-3000:] if app is not None else ""
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}; the log:\n{tail}")
        await pilot.pause(0.05)


async def test_identify_console_key_fixed_backend() -> None:
    backend = FixedBackend()
    app = ConsoleApp(backend)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.pause()
        assert "τ 0.250" in str(app.query_one(ControlPanel).render())
        await pilot.press("i")
        await app.workers.wait_for_complete()
        await pilot.pause(0.3)
        assert backend.calls == ["identify"]
        log = _log(app)
        assert "identifying" in log and "APPLIED" in log and "identify roll: lag Td" in log
        assert "τ 0.090" in str(app.query_one(ControlPanel).render())


async def test_identify_console_key_refused_says_why() -> None:
    backend = FixedBackend(in_air=False, refuse={"identify": "not in the air (take off first)"})
    app = ConsoleApp(backend)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.pause()
        await pilot.press("i")
        await app.workers.wait_for_complete()
        await pilot.pause(0.3)
        refused = [o for o in app.outcomes if not o.ok]
        assert len(refused) == 1 and "identify refused: not in the air" in refused[0].text


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(420)
async def test_identify_console_live_identify_after_takeoff_switches_the_dob() -> None:
    # what `hexdob-gcs console --identify` runs: the link and the loop in the control
    # process, against the SITL at 0.17 s of attitude delay in lockstep. Take off (t):
    # the identification follows by itself, the fit is applied, the DOB models the delay.
    from hexdob_gcs.tui.proc import ProcessBackend

    backend = ProcessBackend(sitl={"wind": "calm", "seed": 6, "lockstep": True,
                                   "extra_args": ["--attitude-delay-s", "0.17", "--idle-s", "2"]},
                             clock="lockstep", identify=True)
    app = ConsoleApp(backend, refresh_hz=10.0)
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await _wait(pilot, lambda: app.backend_ready, 60, "the control process and the SITL", app)
            tau0 = app.view.dob.q_tau_s
            await pilot.press("t")
            await _wait(pilot, lambda: app.view.activity == "identifying", 120, "take-off, then identify", app)
            await _wait(pilot, lambda: app.view.activity == "holding", 300, "identify to end", app)
            await pilot.pause(0.5)
            log = _log(app)
            assert "identify roll:" in log and "held-out NRMSE" in log, log[-2000:]
            assert "APPLIED" in log, log[-2000:]
            m = re.search(r"APPLIED: .* \+ ([0-9.]+) ms delay, tau ([0-9.]+) s", log)
            assert m is not None, log[-2000:]
            # the DOB models most of the 0.17 s (a second-order fit takes the rest, and the
            # SITL's own PID loop's lag, into its phase: 2 zeta / omega, some 40 ms)
            assert 0.12 <= float(m.group(1)) * 1e-3 <= 0.18
            await _wait(pilot, lambda: abs(app.view.dob.q_tau_s - float(m.group(2))) < 5e-4, 10,
                        "the screen to show the new tau", app)
            assert app.view.dob.q_tau_s != tau0
            await pilot.press("q")
            await _wait(pilot, lambda: bool(backend.exit_report()), 30, "the exit report", app)
    finally:
        await backend.close()
