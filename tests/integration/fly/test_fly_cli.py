"""``hexdob-gcs fly`` as a user runs it: bad input, no vehicle, refusals, Ctrl-C."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.api import connect
from hexdob_gcs.link.base import CommandDenied
from hexdob_gcs.tlog import debug_vect_name, iter_tlog
from hexdob_gcs.types import FlightMode
from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration]

PX4_HOLD = 0x03040000


def test_fly_cli_bad_url(flyh: Any, tmp_path: Path) -> None:
    log = tmp_path / "x.tlog"
    rc, summary, err = flyh.fly_cli("ci_hover", "--connect", "carrier-pigeon://nest:1", "--log", str(log), timeout_s=30)
    assert rc == 3
    assert "bad URL" in err and "carrier-pigeon" in err
    assert log.exists()  # the log is created and closed, even if empty


def test_fly_cli_no_vehicle_says_what_was_tried(flyh: Any) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    rc, summary, err = flyh.fly_cli("ci_hover", "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "1", timeout_s=30)
    assert rc == 3
    assert "no vehicle" in err and str(port) in err, err


def test_fly_cli_mission_error_names_step_and_field(flyh: Any, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[[step]]\ntype = "takeoff"\n[[step]]\ntype = "goto"\nposition_ned_m = [1.0, 2.0]\n')
    rc, summary, err = flyh.fly_cli(str(bad), "--sitl", "calm", timeout_s=30)
    assert rc == 2
    assert "step 2 (goto).position_ned_m" in err and "3 values" in err, err
    rc, _, err = flyh.fly_cli("no-such-mission", timeout_s=30)
    assert rc == 2 and "no mission 'no-such-mission'" in err and "hover" in err  # and the ones there are


async def test_fly_vehicle_refusal_carries_the_reason() -> None:
    sitl = SitlProcess(wind="calm", seed=1, lockstep=True)
    async with sitl, connect(sitl.client_url, clock="lockstep") as vehicle:
        with pytest.raises(CommandDenied) as ei:
            await vehicle.link.set_mode(FlightMode.POSCTL)  # the SITL has no RC: refused
        assert ei.value.result == 2
        assert "not available" in str(ei.value), str(ei.value)


def test_fly_cli_ctrl_c_leaves_vehicle_in_hold_and_log_intact(repo: Path, tmp_path: Path) -> None:
    log = tmp_path / "int.tlog"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hexdob_gcs", "fly", "hover", "--sitl", "calm", "--log", str(log)],
        cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stderr is not None
        seen = []
        for line in proc.stderr:  # event-driven: wait for the take-off to be reported
            seen.append(line)
            if "step 1 (takeoff) done" in line:
                break
        else:
            raise AssertionError("".join(seen))
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=30)
        rest = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 130, rest
    assert "interrupted" in rest
    recs = list(iter_tlog(log))
    assert any(r.msg.get_type() == "DEBUG_VECT" and debug_vect_name(r.msg) == "DHAT" for r in recs)
    i_cmd = next(i for i, r in enumerate(recs) if r.msg.get_type() == "COMMAND_LONG" and r.msg.command == 176
                 and r.msg.get_srcSystem() == 245 and int(r.msg.param2) == 4 and int(r.msg.param3) == 3)
    assert any(r.msg.get_type() == "HEARTBEAT" and r.msg.get_srcSystem() == 1 and r.msg.custom_mode == PX4_HOLD
               and r.msg.base_mode & 128 for r in recs[i_cmd:]), "no armed HOLD heartbeat after Ctrl-C"
