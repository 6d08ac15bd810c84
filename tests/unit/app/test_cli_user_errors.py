"""What a user who mistypes sees: the command's own usage, a suggestion, a clear refusal with
exit 2, and a quiet end when the reader of the output goes away. No SITL is started."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hexdob_gcs.cli import main

ROOT = Path(__file__).resolve().parents[3]


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = int(exc.code or 0)
    return rc, capsys.readouterr().err


def test_a_mistyped_option_gets_the_commands_usage_and_a_suggestion(capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _run(["fly", "hover", "--seeed", "3"], capsys)
    assert rc == 2 and "hexdob-gcs fly: error" in err and "did you mean --seed?" in err


@pytest.mark.parametrize(("argv", "words"), [
    (["fly", "hover", "--sitl", "steady-5", "--wind", "sine-5-3"], "--wind belong to --sitl-peer"),
    (["fly", "hover", "--sitl", "steady-5", "--speedup", "3"], "--speedup belong to --sitl-peer"),
    (["fly", "hover", "--sitl-peer", "ardupilot", "--speed", "3"], "--speed and --lockstep belong to the bundled"),
    (["fly", "hover", "--sitl", "stedy-5"], "--sitl stedy-5: <wind>: no wind named 'stedy-5'"),
    (["fly", "nosuch"], "no mission 'nosuch'"),
    (["fly", "hover", "--timeout", "-1"], "give a time in seconds above 0"),
    (["check", "--connect", "udpin:127.0.0.1:1", "--source-system", "300"], "a MAVLink system id is 1..255"),
])
def test_options_that_cannot_apply_are_refused_with_exit_2(argv: list[str], words: str,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _run(argv, capsys)
    assert rc == 2 and words in err and "Traceback" not in err, err


def test_a_missing_mission_lists_the_ones_there_are(capsys: pytest.CaptureFixture[str]) -> None:
    _, err = _run(["fly", "nosuch"], capsys)
    assert "ci_hover, figure8, hover" in err and err.count("nosuch.toml") == 1


@pytest.mark.parametrize("argv", [["log", "csv", "tests/data/app_identify.tlog"],
                                  ["identify", "tests/data/app_identify.tlog", "--json"]])
def test_output_into_a_closed_pipe_ends_quietly(argv: list[str]) -> None:
    cmd = f"{sys.executable} -m hexdob_gcs.cli {' '.join(argv)} | head -c 10"
    p = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr, p.stderr
