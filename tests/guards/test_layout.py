"""The layout holds (issue 17): no import circle, no import of another package's
private names, no function over 80 lines outside the marked hot paths, and the
public facade ``hexdob_gcs.api`` only re-exports.

``python tests/guards/layout.py`` prints the same figures for a tree.
"""

from __future__ import annotations

import ast
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("hexdob_layout", Path(__file__).with_name("layout.py"))
assert _spec is not None and _spec.loader is not None
layout = importlib.util.module_from_spec(_spec)
sys.modules["hexdob_layout"] = layout
_spec.loader.exec_module(layout)


@pytest.fixture(scope="module")
def tree() -> object:
    return layout.measure(ROOT)


def test_no_import_circle_even_through_imports_inside_functions(tree: object) -> None:
    found = layout.circles(tree)
    assert not found, "import circles: " + "; ".join(" <-> ".join(g) for g in found)


def test_no_module_imports_another_packages_private_names(tree: object) -> None:
    assert not tree.private_imports, (  # type: ignore[attr-defined]
        "private names imported across packages (make them public or move them down a layer): "
        + ", ".join(tree.private_imports))  # type: ignore[attr-defined]


def test_no_function_over_80_lines_outside_the_marked_hot_paths(tree: object) -> None:
    long = [f"{s.name} ({s.path}, {s.lines} lines)" for s in tree.functions  # type: ignore[attr-defined]
            if s.lines > layout.MAX_FUNCTION_LINES and not s.marked]
    assert not long, ("functions over 80 lines: split them into named steps, or mark a hot path "
                      f"with '{layout.HOT_PATH_MARK}: <reason>' above the def: " + "; ".join(long))


def test_every_hot_path_mark_gives_its_reason() -> None:
    bare = []
    for path in [*ROOT.glob("hexdob_gcs/**/*.py"), *ROOT.glob("sitl/**/*.py")]:
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if layout.HOT_PATH_MARK in line:
                reason = line.split(layout.HOT_PATH_MARK, 1)[1].lstrip(":").strip()
                if len(reason) < 10:
                    bare.append(f"{path.relative_to(ROOT)}:{i}")
    assert not bare, "hot-path marks without a reason: " + ", ".join(bare)


def test_the_api_facade_only_reexports() -> None:
    module = ast.parse((ROOT / "hexdob_gcs" / "api.py").read_text())
    for node in module.body:
        if isinstance(node, ast.Import | ast.ImportFrom):
            continue
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            continue  # the docstring
        if isinstance(node, ast.Assign) and [getattr(t, "id", "") for t in node.targets] == ["__all__"]:
            continue
        pytest.fail(f"hexdob_gcs/api.py line {node.lineno}: the facade defines something; "
                    "it belongs in hexdob_gcs/flight/ (api.py re-exports only)")
    import hexdob_gcs.api as api

    for name in api.__all__:
        assert hasattr(api, name), name


def test_the_layout_measure_sees_a_circle_and_a_long_function(tmp_path: Path) -> None:
    """The guard itself can fail: a made-up tree with a circle held by an import
    inside a function, a private import and an 81-line function is caught."""
    pkg = tmp_path / "hexdob_gcs"
    (pkg / "a").mkdir(parents=True)
    (tmp_path / "sitl").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "__init__.py").write_text("")
    (pkg / "x.py").write_text("from hexdob_gcs.a.y import _hidden\n")
    body = "\n".join(f"    v{i} = {i}" for i in range(80))
    (pkg / "a" / "y.py").write_text("def f():\n    from hexdob_gcs import x\n" + body + "\n_hidden = 1\n")
    lay = layout.measure(tmp_path)
    assert layout.circles(lay) == [["hexdob_gcs.a.y", "hexdob_gcs.x"]]
    assert lay.private_imports == ["hexdob_gcs.x: hexdob_gcs.a.y._hidden"]
    assert [s.name for s in lay.functions if s.lines > 80] == ["hexdob_gcs.a.y.f"]
