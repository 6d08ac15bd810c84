"""``hexdob-gcs fly`` reports a refusal with the vehicle's reason and exit status 4."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

import hexdob_gcs.link as link_pkg
from hexdob_gcs.cli import main
from hexdob_gcs.tlog import iter_tlog


def _use_link(monkeypatch: pytest.MonkeyPatch, fake: Any) -> None:
    """Make every ``open_link`` the flight layer can reach ``fake`` (the facade imported
    first, so no module binds the fake at its import and keeps it after the test)."""
    import sys

    import hexdob_gcs.api  # noqa: F401

    real = link_pkg.open_link
    for mod in list(sys.modules.values()):
        if mod is not None and getattr(mod, "open_link", None) is real:
            monkeypatch.setattr(mod, "open_link", fake)


def test_app_fly_arm_refused(fakes: Any, monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    made: list[Any] = []

    def fake_open_link(url: str, backend: str = "pymavlink", **kw: Any) -> Any:
        link = fakes.FakeLink(lockstep=True)
        link.deny_arm = "Arm: Mode not armable"
        made.append(link)
        return link

    _use_link(monkeypatch, fake_open_link)
    log = tmp_path / "r.tlog"
    # a generic fake autopilot: its failsafe cannot be read, so the risk is accepted here
    rc = main(["fly", "ci_hover", "--connect", "udpin:127.0.0.1:1", "--clock", "vehicle", "--log", str(log),
               "--accept-failsafe-risk"])
    err = capsys.readouterr().err
    assert rc == 4
    assert "vehicle refused: step 1 (takeoff): arm denied: Arm: Mode not armable" in err, err
    assert made and made[0].sent  # setpoints streamed before the mode switch and the arm
    assert log.exists()
    list(iter_tlog(log))  # closed and readable


def test_app_api_connect_flies_the_fake(fakes: Any) -> None:
    import asyncio

    from hexdob_gcs.api import connect

    async def go() -> Any:
        link = fakes.FakeLink(lockstep=True)
        async with connect("udpin:127.0.0.1:1", link=link, clock="vehicle", controller="pid", failsafe="accept") as v:
            from hexdob_gcs.api import FlightAborted

            with pytest.raises(FlightAborted, match="takeoff"):
                await v.hold(0.5)
            await v.take_over()
            assert link.mode.value == "OFFBOARD" and link.armed
            st = await v.hold(0.5)
            return st

    st = asyncio.run(go())
    assert st.completed and st.n >= 49


def test_app_fly_ctrl_c_before_a_connection_says_nothing_connected(monkeypatch: pytest.MonkeyPatch,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    def interrupted(url: str, backend: str = "pymavlink", **kw: Any) -> Any:
        raise KeyboardInterrupt

    _use_link(monkeypatch, interrupted)
    rc = main(["fly", "ci_hover", "--connect", "udpin:127.0.0.1:1", "--accept-failsafe-risk"])
    err = capsys.readouterr().err
    assert rc == 130, err
    assert "interrupted; nothing connected yet (waiting for a vehicle on udpin:127.0.0.1:1); log closed" in err
    assert "handed back" not in err


def test_app_fly_ctrl_c_on_the_ground_names_the_mode(fakes: Any, monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    import hexdob_gcs.api as api
    from hexdob_gcs.types import FlightMode

    def fake_open_link(url: str, backend: str = "pymavlink", **kw: Any) -> Any:
        link = fakes.FakeLink(lockstep=True)
        link.mode = FlightMode.HOLD
        return link

    async def interrupted_mission(*a: Any, **kw: Any) -> None:
        raise KeyboardInterrupt

    _use_link(monkeypatch, fake_open_link)
    monkeypatch.setattr(api, "run_mission", interrupted_mission)
    rc = main(["fly", "ci_hover", "--connect", "udpin:127.0.0.1:1", "--clock", "vehicle", "--accept-failsafe-risk"])
    err = capsys.readouterr().err
    assert rc == 130, err
    assert "interrupted; the vehicle is in HOLD, disarmed: nothing to hand back; log closed" in err, err


def test_app_fly_hand_back_text_names_the_mode() -> None:
    from types import SimpleNamespace

    from hexdob_gcs.cli.fly import Progress, hand_back_text, interrupted_text
    from hexdob_gcs.flight.handover import HandBack

    assert hand_back_text(HandBack("BRAKE", True, "the vehicle is in its own BRAKE")) == \
        "vehicle handed back: the vehicle is in its own BRAKE"
    unconfirmed = HandBack("GUIDED_NOGPS", False, "no hold confirmed: the target stream stopped for the "
                                                   "vehicle's own failsafe")
    assert hand_back_text(unconfirmed).endswith("; its last heartbeat said GUIDED_NOGPS")
    flown = SimpleNamespace(handed_back=HandBack("HOLD", True, "on the ground: nothing to hand over"))
    assert interrupted_text(Progress(url="udpin:x:1", vehicle=flown)).endswith("; it is in HOLD")
    assert interrupted_text(Progress()) == "nothing connected yet"


def test_app_fly_summary_explains_the_tilt_column() -> None:
    from hexdob_gcs.cli.fly import TILT_LEGEND, format_summary

    step = {"index": 0, "name": "hold", "dob": True, "duration_s": 5.0, "rms_horizontal_error_m": 0.1,
            "max_horizontal_error_m": 0.2, "dhat_mean_m_s2": [0.1, 0.0], "dhat_max_m_s2": 0.3,
            "dhat_rms_error_vs_truth_m_s2": None, "max_tilt_deg": 4.2, "completed": True, "error": ""}
    text = format_summary({"mission": "m", "controller": "dob", "backend": "pymavlink", "steps": [step]})
    lines = text.splitlines()
    assert "tilt" in lines[1] and "4.2" in lines[2] and lines[3] == TILT_LEGEND
    assert "largest tilt the app commanded" in TILT_LEGEND and "degrees" in TILT_LEGEND
