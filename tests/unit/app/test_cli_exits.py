"""Every command exits by one table (:mod:`hexdob_gcs.cli.exits`): run each with a bad
argument, a bad config, a bad URL or an unreachable vehicle and check the code; a static
check that the command modules return table members, never bare integers; the README
states the same table. No SITL is started."""

from __future__ import annotations

import ast
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from hexdob_gcs.cli import main
from hexdob_gcs.cli.exits import MEANINGS, ExitCode, for_error, for_start
from hexdob_gcs.cli.main import SUBCOMMANDS
from hexdob_gcs.tlog import TlogWriter

ROOT = Path(__file__).resolve().parents[3]
CLI = ROOT / "hexdob_gcs" / "cli"
#: Command modules being rewritten by the identification split (issue 17 item 3); they
#: join the static check once they return table members.
PENDING: set[str] = set()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("exits")
    bad = d / "bad.toml"
    bad.write_text("[vehicle]\nno_such_key = 1\n", encoding="utf-8")
    key = d / "key.txt"
    key.write_text("a long enough secret phrase\n", encoding="utf-8")
    empty = d / "empty.tlog"
    TlogWriter(empty).close()
    return {"bad": str(bad), "key": str(key), "empty": str(empty), "missing": str(d / "missing.toml"),
            "out": str(d / "out.csv"), "free": f"udpin:127.0.0.1:{_free_udp_port()}",
            "store": str(d / "models")}


# (argv with {placeholders} of the files fixture, the code the table gives it)
CASES: list[tuple[list[str], ExitCode]] = [
    ([], ExitCode.BAD_INPUT),
    (["demo", "--headless", "--duration-s", "3"], ExitCode.BAD_INPUT),
    (["demo", "--wind", "stedy-5"], ExitCode.BAD_INPUT),
    (["demo", "--controller", "nosuch"], ExitCode.BAD_INPUT),
    (["console", "--refresh-hz", "100"], ExitCode.BAD_INPUT),
    (["console", "--vehicle-config", "{bad}"], ExitCode.BAD_INPUT),
    (["console", "--connect", "bad://x"], ExitCode.NO_CONNECTION),
    (["fly", "hover", "--seeed", "3"], ExitCode.BAD_INPUT),
    (["fly", "hover", "--vehicle-config", "{bad}"], ExitCode.BAD_INPUT),
    (["fly", "hover", "--system-id", "0"], ExitCode.BAD_INPUT),
    (["fly", "hover", "--connect", "bad://x"], ExitCode.NO_CONNECTION),
    (["fly", "hover", "--connect", "{free}", "--timeout", "0.3"], ExitCode.NO_CONNECTION),
    (["check", "--connect", "{free}", "--accept-failsafe-risk"], ExitCode.BAD_INPUT),
    (["check", "--connect", "{free}", "--timeout", "-1"], ExitCode.BAD_INPUT),
    (["check", "--connect", "bad://x"], ExitCode.NO_CONNECTION),
    (["check", "--connect", "{free}", "--timeout", "0.3"], ExitCode.NO_CONNECTION),
    (["analyze", "--vehicle-config", "{bad}"], ExitCode.BAD_INPUT),
    (["bench", "--controller", "pidd"], ExitCode.BAD_INPUT),
    (["bench", "--vehicle-config", "{bad}"], ExitCode.BAD_INPUT),
    (["log", "info", "{missing}"], ExitCode.BAD_INPUT),
    (["log", "csv", "{empty}", "-o", "{out}"], ExitCode.INCOMPLETE),
    (["signing", "check", "--connect", "{free}", "--signing-key", "{missing}"], ExitCode.BAD_INPUT),
    (["signing", "check", "--connect", "bad://x", "--signing-key", "{key}"], ExitCode.NO_CONNECTION),
    (["signing", "check", "--connect", "{free}", "--signing-key", "{key}", "--timeout", "0.3"],
     ExitCode.NO_CONNECTION),
    (["identify", "{missing}"], ExitCode.BAD_INPUT),
    (["models", "list"], ExitCode.OK),
    (["models", "show", "nosuch"], ExitCode.BAD_INPUT),
    (["models", "import", "{bad}"], ExitCode.BAD_INPUT),
    (["models", "forget"], ExitCode.BAD_INPUT),
    (["link", "probe", "--connect", "bad://x"], ExitCode.NO_CONNECTION),
    (["link", "probe", "--connect", "{free}", "--duration", "0"], ExitCode.BAD_INPUT),
    (["link", "probe", "--connect", "{free}", "--timeout", "0.3"], ExitCode.NO_CONNECTION),
    (["proxy", "--listen", "udpin:127.0.0.1:0", "--vehicle", "udpin:127.0.0.1:0", "--profile", "nope"],
     ExitCode.BAD_INPUT),
    (["proxy", "--listen", "udpfoo:127.0.0.1:0", "--vehicle", "udpin:127.0.0.1:0"], ExitCode.NO_CONNECTION),
    (["sweep", "{missing}"], ExitCode.BAD_INPUT),
    (["sweep", "configs/sweeps/tau-delay.toml", "--workers", "0"], ExitCode.BAD_INPUT),
    (["tune", "{missing}"], ExitCode.BAD_INPUT),
]


def test_every_command_has_a_case() -> None:
    assert {argv[0] for argv, _ in CASES if argv} == set(SUBCOMMANDS)


@pytest.mark.parametrize(("argv", "code"), CASES, ids=[" ".join(a) or "(none)" for a, _ in CASES])
def test_each_command_exits_by_the_table(argv: list[str], code: ExitCode, files: dict[str, str],
                                         capsys: pytest.CaptureFixture[str],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("HEXDOB_MODEL_STORE", files["store"])  # models: never the user's own store
    try:
        rc = main([a.format(**files) for a in argv])
    except SystemExit as exc:  # argparse
        rc = int(exc.code or 0)
    err = capsys.readouterr().err
    assert rc in set(ExitCode), rc
    assert rc == code, (rc, err[-2000:])
    assert "Traceback" not in err, err


def _int_returns(tree: ast.AST) -> list[int]:
    """Lines of ``return 3`` and ``return 3, ...`` (a bare integer as an exit status)."""
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Return) and node.value is not None:
            v = node.value.elts[0] if isinstance(node.value, ast.Tuple) and node.value.elts else node.value
            if isinstance(v, ast.Constant) and type(v.value) is int:
                bad.append(node.lineno)
    return bad


def test_command_modules_return_table_members_only() -> None:
    checked = []
    for path in sorted(CLI.glob("*.py")):
        if path.stem in PENDING:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        assert not _int_returns(tree), f"{path.name}: bare integer returned at lines {_int_returns(tree)}"
        consts = [t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets
                  if isinstance(t, ast.Name) and t.id.startswith("EXIT")]
        consts += [t.id for n in tree.body if isinstance(n, ast.Assign) for e in n.targets
                   if isinstance(e, ast.Tuple) for t in e.elts if isinstance(t, ast.Name) and t.id.startswith("EXIT")]
        assert not consts, f"{path.name}: exit codes of its own {consts}: use hexdob_gcs.cli.exits.ExitCode"
        checked.append(path.stem)
    assert {"fly", "check", "signing", "console", "demo", "main"} <= set(checked)
    for name, (module, _) in SUBCOMMANDS.items():
        assert module.startswith("hexdob_gcs.cli."), f"{name}: its command line belongs in hexdob_gcs/cli/"


def test_the_errors_map_to_the_table() -> None:
    from hexdob_gcs.flight.errors import FlightAborted, TakenOver
    from hexdob_gcs.link.base import CommandDenied, ConnectTimeout, LinkError, UnsupportedUrl
    from hexdob_gcs.schema import ConfigError

    assert for_error(UnsupportedUrl("x"))[0] is ExitCode.NO_CONNECTION  # type: ignore[index]
    assert for_error(ConnectTimeout("x"))[0] is ExitCode.NO_CONNECTION  # type: ignore[index]
    assert for_error(LinkError("x"))[0] is ExitCode.NO_CONNECTION  # type: ignore[index]
    assert for_error(CommandDenied("arm", 4, "no"))[0] is ExitCode.REFUSED  # type: ignore[index]
    assert for_error(ConfigError("k", "bad"))[0] is ExitCode.BAD_INPUT  # type: ignore[index]
    assert for_error(TakenOver("pilot"))[0] is ExitCode.ABORTED  # type: ignore[index]
    assert for_error(FlightAborted("lost"))[0] is ExitCode.ABORTED  # type: ignore[index]
    assert for_error(KeyError("bug")) is None
    assert for_start(RuntimeError("SITL exited"))[0] is ExitCode.NO_CONNECTION
    assert for_start(KeyError("bug"))[0] is ExitCode.INCOMPLETE
    assert set(MEANINGS) == set(ExitCode)


def test_the_readme_states_the_table() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"Exit codes \(every command\):(.*?)\n\n", text, re.S)
    assert m, "the README's exit-code lines"
    for c in ExitCode:
        assert re.search(rf"(?<![\d.]){int(c)}(?![\d.])", m.group(1)), f"README: exit code {int(c)} missing"


def test_every_commands_parser_is_headless() -> None:
    """Building any command's parser (``hexdob-gcs console --help`` too) never imports textual."""
    code = ("import sys\nfrom hexdob_gcs.cli.main import SUBCOMMANDS, build_parser\n"
            "for c in SUBCOMMANDS: build_parser(c)\n"
            "import hexdob_gcs.cli.console, hexdob_gcs.cli.options, hexdob_gcs.cli.exits\n"
            "print(sorted(k for k in sys.modules if k.split('.')[0] == 'textual'))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout
