"""The options several commands share are defined once (:mod:`hexdob_gcs.cli.options`):
no command module spells one itself, and each checks the same way in every command."""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

import pytest

from hexdob_gcs.cli import main
from hexdob_gcs.cli.main import build_parser

CLI = Path(__file__).resolve().parents[3] / "hexdob_gcs" / "cli"
#: Being rewritten by the identification split (issue 17 item 3); they adopt the options after.
PENDING: set[str] = set()
SHARED = {"--connect", "--backend", "--autopilot", "--system-id", "--source-system", "--timeout", "--controller",
          "--vehicle-config", "--controller-config", "--seed", "--json", "--signing-key", "--sitl-arg", "--speed",
          "--lockstep", "--configure-failsafe", "--accept-failsafe-risk", "--rate-hz", "--refresh-hz", "--log-dir"}


def test_no_command_spells_a_shared_option_itself() -> None:
    for path in sorted(CLI.glob("*.py")):
        if path.stem in PENDING | {"options"}:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr == "add_argument" and node.args
                    and isinstance(node.args[0], ast.Constant)):
                assert node.args[0].value not in SHARED, (
                    f"{path.name}:{node.lineno}: {node.args[0].value} is hexdob_gcs.cli.options'")


def _option(command: str, flag: str) -> argparse.Action:
    parser = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return next(a for a in sub._actions if flag in a.option_strings)


@pytest.mark.parametrize("flag", ["--system-id", "--timeout", "--connect", "--backend", "--autopilot"])
def test_a_shared_option_checks_the_same_in_every_command(flag: str) -> None:
    commands = [c for c in ("fly", "check", "signing", "console", "demo") if _has(c, flag)]
    assert len(commands) >= 2, commands
    types = {_option(c, flag).type for c in commands}
    assert len(types) == 1, (flag, commands, types)


def _has(command: str, flag: str) -> bool:
    try:
        _option(command, flag)
    except StopIteration:
        return False
    return True


@pytest.mark.parametrize("argv", [
    ["fly", "hover", "--system-id", "256"],
    ["check", "--connect", "udpin:127.0.0.1:1", "--system-id", "0"],
    ["signing", "check", "--connect", "udpin:127.0.0.1:1", "--signing-key", "k", "--system-id", "x"],
    ["console", "--system-id", "300"],
    ["check", "--connect", "udpin:127.0.0.1:1", "--timeout", "0"],
    ["signing", "check", "--connect", "udpin:127.0.0.1:1", "--signing-key", "k", "--timeout", "-1"],
])
def test_a_bad_shared_value_is_a_usage_error_everywhere(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as ei:
        main(argv)
    assert ei.value.code == 2
    err = capsys.readouterr().err
    assert f"hexdob-gcs {argv[0]}: error: argument" in err and "Traceback" not in err
