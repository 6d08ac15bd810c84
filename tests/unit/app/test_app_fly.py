"""``hexdob-gcs fly`` reports a refusal with the vehicle's reason and exit status 4."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

import hexdob_gcs.link as link_pkg
from hexdob_gcs.cli import main
from hexdob_gcs.tlog import iter_tlog


def test_app_fly_arm_refused(fakes: Any, monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    made: list[Any] = []

    def fake_open_link(url: str, backend: str = "pymavlink", **kw: Any) -> Any:
        link = fakes.FakeLink(lockstep=True)
        link.deny_arm = "Arm: Mode not armable"
        made.append(link)
        return link

    monkeypatch.setattr(link_pkg, "open_link", fake_open_link)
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
