"""Link-fault profiles: the built-ins, validation with key paths, overrides; the CLI's errors and help."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.cli import main
from hexdob_gcs.proxy.profile import (
    FAULT_KEYS,
    PROFILE_DIR,
    DirectionFaults,
    builtin_profiles,
    load_profile,
    parse_override,
)
from hexdob_gcs.schema import ConfigError

REPO = Path(__file__).resolve().parents[3]


def test_the_builtin_profiles_are_files_and_say_what_the_issue_asks() -> None:
    assert set(builtin_profiles()) == {"clean", "loss10", "loss30", "loss30-jitter", "bursty", "blackout2",
                                       "blackout5", "corrupt", "sik-57k6", "sik-250k", "wifi", "cellular",
                                       "radio40", "delay-step"}
    assert PROFILE_DIR == REPO / "configs" / "link-faults"
    for name in builtin_profiles():
        p = load_profile(name)
        assert p.name == name and p.description
    assert load_profile("clean").uplink == DirectionFaults() == load_profile("clean").downlink
    lj = load_profile("loss30-jitter")
    for d in (lj.uplink, lj.downlink):  # 30 % loss and 50 ms +- 20 ms both ways
        assert (d.loss, d.delay_s, d.jitter_s, d.jitter_dist) == (0.30, 0.050, 0.020, "uniform")
    assert load_profile("loss10").downlink.loss == 0.10 and load_profile("loss30").uplink.loss == 0.30
    b2, b5 = load_profile("blackout2"), load_profile("blackout5")
    assert b2.clock == "vehicle" and b2.uplink.blackouts == b2.downlink.blackouts == ((30.0, 2.0),)
    assert b5.downlink.blackouts == ((30.0, 5.0),)
    assert load_profile("corrupt").downlink.corrupt > 0
    assert load_profile("bursty").uplink.burst_p_good_bad > 0
    # a path works as well as a name
    assert load_profile(PROFILE_DIR / "loss30.toml") == load_profile("loss30")


def test_unknown_keys_and_bad_values_name_the_key_and_the_file(tmp_path: Path) -> None:
    f = tmp_path / "mine.toml"
    f.write_text("[both]\nloss = 0.1\nlosss = 0.2\n")
    with pytest.raises(ConfigError, match=r"mine\.toml: both\.losss: unknown key; allowed keys here are: air_latency_s, blackouts"):
        load_profile(f)
    f.write_text("[downlink]\nloss = 1.5\n")
    with pytest.raises(ConfigError, match=r"downlink\.loss: 1\.5 is out of range; allowed \[0\.0, 1\.0\]"):
        load_profile(f)
    f.write_text("[uplink]\nblackouts = [[1.0, 0.0]]\n")
    with pytest.raises(ConfigError, match=r"uplink\.blackouts\[0\]: .*duration_s must be > 0"):
        load_profile(f)
    f.write_text("[uplink]\nblackouts = [[1.0]]\n")
    with pytest.raises(ConfigError, match=r"uplink\.blackouts\[0\]: expected an array of 2 values"):
        load_profile(f)
    f.write_text('clock = "gps"\n')
    with pytest.raises(ConfigError, match=r"clock: 'gps' is not one of proxy, vehicle"):
        load_profile(f)
    f.write_text("[sideways]\nloss = 0.1\n")
    with pytest.raises(ConfigError, match=r"sideways: unknown key; allowed keys here are: both, clock, description"):
        load_profile(f)
    f.write_text("[both\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_profile(f)
    with pytest.raises(ConfigError, match=r"'loss99' is not a built-in profile \(blackout2, .*\) nor a TOML file"):
        load_profile("loss99")
    with pytest.raises(ConfigError, match="no such file"):
        load_profile(tmp_path / "absent.toml")


def test_direction_tables_override_both_and_overrides_override_the_file(tmp_path: Path) -> None:
    f = tmp_path / "mix.toml"
    f.write_text("[both]\nloss = 0.2\ndelay_s = 0.1\n[uplink]\nloss = 0.0\n")
    p = load_profile(f)
    assert (p.uplink.loss, p.uplink.delay_s, p.downlink.loss, p.downlink.delay_s) == (0.0, 0.1, 0.2, 0.1)
    q = load_profile(f, dict(parse_override(t) for t in ["downlink.loss=0.5", "clock=vehicle",
                                                         "both.blackouts=[[5, 2]]"]))
    assert (q.downlink.loss, q.uplink.loss, q.clock, q.uplink.blackouts) == (0.5, 0.0, "vehicle", ((5.0, 2.0),))
    with pytest.raises(ConfigError, match=r"override: both\.loss: 2\.0 is out of range"):
        load_profile("clean", {"both.loss": 2.0})
    with pytest.raises(ConfigError, match="TABLE.KEY with TABLE one of both, uplink, downlink"):
        load_profile("clean", {"left.loss": 0.1})
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        parse_override("both.loss")
    assert parse_override("jitter_dist=normal") == ("jitter_dist", "normal")


def test_help_explains_every_key_and_gives_the_two_examples(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["proxy", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for key in FAULT_KEYS:
        assert key in text
    for name in builtin_profiles():
        assert name in text
    assert "--vehicle tcp:127.0.0.1:5760" in text and "QGroundControl" in text
    assert 'clock = "proxy" (default)' in text


def test_cli_errors_exit_2_for_profiles_and_3_for_urls(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["proxy", "--listen", "udpin:127.0.0.1:0", "--vehicle", "udpin:127.0.0.1:0", "--profile", "nope"]) == 2
    assert "'nope' is not a built-in profile" in capsys.readouterr().err
    assert main(["proxy", "--listen", "udpin:127.0.0.1:0", "--vehicle", "udpin:127.0.0.1:0",
                 "--set", "both.loss=2"]) == 2
    assert "config error: --set: both.loss: 2 is out of range" in capsys.readouterr().err
    assert main(["proxy", "--listen", "udpfoo:127.0.0.1:0", "--vehicle", "udpin:127.0.0.1:0"]) == 3
    err = capsys.readouterr().err
    assert "--listen" in err and "accepted forms" in err and "Traceback" not in err


async def test_cli_runs_forwards_and_prints_json_stats_on_sigint(mav_peer: Callable[..., Any]) -> None:
    app = await mav_peer()
    vehicle = await mav_peer(1, 1)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "hexdob_gcs", "proxy", "--listen", f"udpout:127.0.0.1:{app.address[1]}",
        "--vehicle", "udpin:127.0.0.1:0", "--profile", "loss10", "--seed", "4", "--json",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, env=env, cwd=str(REPO))
    try:
        assert proc.stderr is not None and proc.stdout is not None
        ready = ""
        while "the app connects with" not in ready:
            line = await asyncio.wait_for(proc.stderr.readline(), 30.0)
            assert line, f"the proxy exited: {ready}"
            ready = line.decode()
        assert f"udpin:127.0.0.1:{app.address[1]}" in ready
        port = int(ready.rsplit(":", 1)[1])
        vehicle.remote = ("127.0.0.1", port)
        for batch in range(10):  # 20 frames at a time, so no socket buffer overflows
            for i in range(20 * batch, 20 * batch + 20):
                vehicle.send(vehicle.mav.attitude_encode(i, 0, 0, 0, 0, 0, 0))
            # at 10 % loss some frame of the batch gets through (all 20 lost: p = 1e-20)
            await app.wait_until(lambda b=batch: any(m.time_boot_ms >= 20 * b for m in app.msgs),
                                 what=f"a frame of batch {batch}")
        proc.send_signal(signal.SIGINT)
        out, err = await asyncio.wait_for(proc.communicate(), 30.0)
        assert proc.returncode == 0, err.decode()[-2000:]
        stats = json.loads(out)
        down = stats["downlink"]
        assert down["frames_in"] <= 200 and down["frames_out"] >= len(app.msgs)
        assert down["dropped"]["loss"] == down["frames_in"] - down["frames_out"] > 0
        assert stats["profile"] == "loss10" and stats["seed"] == 4
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
