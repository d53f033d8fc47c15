"""No file-level import cycle in backend/ or frontend/src/ (issue 22).

import-linter holds the layers between packages and forbids cycles among a package's children; this
test looks at single files across the whole tree, both languages, every import (also the ones inside
functions, which only hide a cycle from the interpreter), apart from `if TYPE_CHECKING:` blocks.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's components of more than one node (iterative: the graph has hundreds of nodes)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root, edges in graph.items():
        if root in index:
            continue
        work = [(root, iter(sorted(edges)))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    v = stack.pop()
                    on_stack.discard(v)
                    comp.append(v)
                    if v == node:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def _python_modules() -> dict[str, Path]:
    mods = {}
    for path in (ROOT / "backend").rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


def _type_checking_lines(tree: ast.Module) -> set[int]:
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.body:
                lines.update(range(child.lineno, (child.end_lineno or child.lineno) + 1))
    return lines


def python_graph() -> dict[str, set[str]]:
    mods = _python_modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        skip = _type_checking_lines(tree)
        for node in ast.walk(tree):
            if getattr(node, "lineno", None) in skip:
                continue
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)] if node.level else []
                stem = ".".join([*base, node.module] if node.module else base)
                # `from pkg import sub` depends on the submodule, not on the package's __init__
                targets = [f"{stem}.{a.name}" if f"{stem}.{a.name}" in mods else stem for a in node.names]
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    graph[mod].add(t)
    return graph


_TS_IMPORT = re.compile(r"""(?:^|\n)\s*(?:import|export)\b[^;]*?\bfrom\s*["'](\.[^"']+)["']|import\(\s*["'](\.[^"']+)["']\s*\)""")


def typescript_graph() -> dict[str, set[str]]:
    src = ROOT / "frontend" / "src"
    files = {p.resolve(): p.relative_to(src).as_posix() for p in src.rglob("*.ts")}
    graph: dict[str, set[str]] = {name: set() for name in files.values()}
    for path, name in files.items():
        for m in _TS_IMPORT.finditer(path.read_text()):
            spec = m.group(1) or m.group(2)
            target = (path.parent / spec).resolve()
            for cand in (target.with_suffix(".ts"), target / "index.ts", target):
                if cand in files:
                    graph[name].add(files[cand])
                    break
    return graph


def test_the_cycle_finder_finds_a_cycle():
    assert _strongly_connected({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _strongly_connected({"a": {"b"}, "b": set()}) == []


def test_the_graphs_see_the_imports():
    py = python_graph()
    assert "backend.algorithms.geometry" in py["backend.algorithms.trajectory"]
    ts = typescript_graph()
    assert "urlstate.ts" in ts["main.ts"]


def test_no_file_level_import_cycle_in_backend():
    assert _strongly_connected(python_graph()) == []


def test_no_file_level_import_cycle_in_frontend():
    assert _strongly_connected(typescript_graph()) == []
