"""The package layering, read from the source (AST): agent, simhost, planner and viz import
nothing of the project but ``common``; ``common`` imports nothing above it; no module import
cycle. Module-level and function-level imports both count (a lazy import is still an edge)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "quadflock"
# what each package may import of the project, besides itself
ALLOWED = {"common": set(), "agent": {"common"}, "simhost": {"common"}, "planner": {"common"},
           "viz": {"common"}}
# nothing is exempt (the agent's benchmarks live in quadflock/bench, a wiring package like ops)
EXEMPT: set[str] = set()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(mod: str, is_pkg: bool, node: ast.ImportFrom, files) -> list[str]:
    """The modules ``from X import a, b`` reads: ``X.a`` where that is a module (``from
    quadflock.common import a1``), else ``X`` itself (a name defined in X)."""
    if node.level == 0:
        base = node.module or ""
    else:
        pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
        pkg = pkg[:len(pkg) - (node.level - 1)]
        base = ".".join(pkg + ([node.module] if node.module else []))
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (anywhere in its body)."""
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = _resolve(mod, is_pkg, node, files)
            else:
                continue
            deps.update(n for n in names if n in files and n != mod)
        graph[mod] = deps
    return graph


def _package(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else None


def layering_violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, deps in sorted(graph.items()):
        pkg = _package(mod)
        if pkg not in ALLOWED or mod in EXEMPT:
            continue
        for dep in sorted(deps):
            other = _package(dep)
            if other is not None and other != pkg and other not in ALLOWED[pkg]:
                bad.append(f"{mod} imports {dep}")
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_graph_is_read():
    g = import_graph()
    assert "quadflock.agent.main" in g and "quadflock.common.config" in g["quadflock.agent.main"]


def test_layers():
    assert layering_violations(import_graph()) == []


def test_no_import_cycles():
    assert cycles(import_graph()) == []


@pytest.mark.parametrize("edges, found", [
    ({"quadflock.agent.a": {"quadflock.simhost.b"}, "quadflock.simhost.b": set()}, 1),
    ({"quadflock.common.a": {"quadflock.agent.b"}, "quadflock.agent.b": set()}, 1),
    ({"quadflock.agent.a": {"quadflock.common.b"}, "quadflock.common.b": set()}, 0),
    ({"quadflock.ops.a": {"quadflock.agent.b"}, "quadflock.agent.b": set()}, 0),
])
def test_the_layer_check_can_fail(edges, found):
    assert len(layering_violations(edges)) == found


def test_the_cycle_check_can_fail():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(g) == [["a", "b", "c"]]
