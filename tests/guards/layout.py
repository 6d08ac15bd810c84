"""Measure the layout of the tree: packages, the largest class and function,
long functions, imports inside functions and import circles.

Run ``python tests/guards/layout.py [ROOT]`` to print the figures the closing
notes of a restructuring quote; ``tests/guards/test_layout.py`` holds the
tree to them.
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

PACKAGES = ("hexdob_gcs", "sitl")
#: A function longer than this is doing two things (ARCHITECTURE.md).
MAX_FUNCTION_LINES = 80
#: The comment that marks a function long on purpose, followed by the reason.
HOT_PATH_MARK = "# layout: hot path"


@dataclass
class Span:
    name: str
    path: str
    lines: int
    marked: bool = False


@dataclass
class Layout:
    modules: dict[str, int] = field(default_factory=dict)
    functions: list[Span] = field(default_factory=list)
    classes: list[Span] = field(default_factory=list)
    inner_imports: int = 0
    #: every import, inside functions too (what a circle held together by
    #: imports inside functions shows in)
    all_imports: dict[str, set[str]] = field(default_factory=lambda: defaultdict(set))
    private_imports: list[str] = field(default_factory=list)


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(mod: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = mod.split(".")
    if not is_pkg:
        base = base[:-1]
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _top_package(name: str, modules: dict[str, int] | None = None) -> str:
    """The package a module belongs to, for the private-name rule:
    ``hexdob_gcs.flight`` for ``hexdob_gcs.flight.loop``, and the top
    package for a loose module (``hexdob_gcs.fly`` -> ``hexdob_gcs``)."""
    parts = name.split(".")
    return ".".join(parts[:2]) if len(parts) > 2 else parts[0]


def measure(root: Path) -> Layout:
    out = Layout()
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            mod = module_name(root, path)
            text = path.read_text()
            lines = text.splitlines()
            out.modules[mod] = len(lines)
            tree = ast.parse(text)
            is_pkg = path.name == "__init__.py"
            for node in ast.walk(tree):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    n = (node.end_lineno or node.lineno) - node.lineno + 1
                    above = lines[max(0, node.lineno - 1 - len(node.decorator_list) - 3):
                                  node.lineno - 1 - len(node.decorator_list)]
                    inside = lines[node.lineno - 1: node.lineno + 2]
                    marked = any(HOT_PATH_MARK in s for s in above + inside)
                    out.functions.append(Span(f"{mod}.{node.name}", str(path.relative_to(root)), n, marked))
                    for sub in ast.walk(node):
                        if isinstance(sub, ast.Import | ast.ImportFrom):
                            target = (_resolve(mod, is_pkg, sub) if isinstance(sub, ast.ImportFrom)
                                      else sub.names[0].name)
                            if target.split(".")[0] in PACKAGES:
                                out.inner_imports += 1
                elif isinstance(node, ast.ClassDef):
                    n = (node.end_lineno or node.lineno) - node.lineno + 1
                    out.classes.append(Span(f"{mod}.{node.name}", str(path.relative_to(root)), n))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    for alias in node.names:
                        if alias.name.split(".")[0] in PACKAGES:
                            out.all_imports[mod].add(alias.name)
                if isinstance(node, ast.ImportFrom):
                    target = _resolve(mod, is_pkg, node)
                    if target.split(".")[0] not in PACKAGES:
                        continue
                    out.all_imports[mod].add(target)
                    for alias in node.names:
                        out.all_imports[mod].add(f"{target}.{alias.name}")
                    if _top_package(target) == _top_package(mod):
                        continue
                    for alias in node.names:
                        if alias.name.startswith("_") and not alias.name.startswith("__"):
                            out.private_imports.append(f"{mod}: {target}.{alias.name}")
    return out


def circles(layout: Layout) -> list[list[str]]:
    """Strongly connected groups of modules in the import graph, imports
    inside functions counted (a circle held by them is still one).  A package's
    ``__init__`` is left out: importing its own submodules to re-export
    them is not a circle."""
    known = {m for m in layout.modules
             if not any(o.startswith(m + ".") for o in layout.modules)}
    graph = {m: {t for t in layout.all_imports.get(m, ()) if t in known and t != m} for m in known}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        work = [(v, iter(sorted(graph[v])))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        while work:
            node, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[node] = min(low[node], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    group = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        group.append(w)
                        if w == node:
                            break
                    if len(group) > 1:
                        found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return found


def report(root: Path) -> str:
    lay = measure(root)
    pkgs: dict[str, list[int]] = defaultdict(list)
    for mod, n in lay.modules.items():
        parts = mod.split(".")
        is_pkg = any(o.startswith(mod + ".") for o in lay.modules)
        if len(parts) == 1:
            key = parts[0] + "/ (package)"
        elif is_pkg or len(parts) > 2:
            key = ".".join(parts[:2]).replace(".", "/") + "/"
        else:
            key = parts[0] + "/ (loose modules)"
        pkgs[key].append(n)
    fn = max(lay.functions, key=lambda s: s.lines)
    cl = max(lay.classes, key=lambda s: s.lines)
    long = [s for s in lay.functions if s.lines > MAX_FUNCTION_LINES]
    out = [f"tree of {root}:"]
    for key in sorted(pkgs):
        out.append(f"  {key:28s} {len(pkgs[key]):3d} modules {sum(pkgs[key]):6d} lines")
    out.append(f"largest class:    {cl.name} ({cl.lines} lines)")
    out.append(f"largest function: {fn.name} ({fn.lines} lines)")
    out.append(f"functions over {MAX_FUNCTION_LINES} lines: {len(long)} "
               f"({sum(1 for s in long if s.marked)} marked hot paths)")
    out.append(f"own-module imports inside functions: {lay.inner_imports}")
    out.append(f"imports of another package's private names: {len(lay.private_imports)}")
    for p in lay.private_imports:
        out.append("  " + p)
    cs = circles(lay)
    out.append(f"import circles (imports inside functions count): {len(cs)}")
    for g in cs:
        out.append("  " + " <-> ".join(g))
    return "\n".join(out)


if __name__ == "__main__":
    print(report(Path(sys.argv[1] if len(sys.argv) > 1 else ".").resolve()))
