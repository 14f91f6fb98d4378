"""The layout rules of the README, checked on the source: no import cycles, and each
layer imports only what it may (every import counts, also one inside a function)."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.conftest import ROOT

PACKAGE = ROOT / "flexinspect"


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = path
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for alias in node.names:
                    if f"{node.module}.{alias.name}" in mods:
                        graph[name].add(f"{node.module}.{alias.name}")
                if node.module in mods:
                    graph[name].add(node.module)
            elif isinstance(node, ast.Import):
                graph[name] |= {a.name for a in node.names if a.name in mods}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles() -> None:
    assert _cycles(_graph()) == []


def test_the_cycle_finder_finds_one() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _imports_from(prefix: str) -> set[tuple[str, str]]:
    return {(m, t) for m, ts in _graph().items() if m.startswith(prefix) for t in ts}


def test_vision_imports_no_backend_and_sim_no_station() -> None:
    vision = {
        (m, t)
        for m, t in _imports_from("flexinspect.vision")
        if t.startswith(("flexinspect.station", "flexinspect.sim", "flexinspect.cli"))
    }
    assert vision == set()
    sim = {
        (m, t) for m, t in _imports_from("flexinspect.sim") if t.startswith("flexinspect.station")
    }
    assert sim == set()


def test_the_procedure_knows_no_backend() -> None:
    backends = {
        (m, t)
        for m, t in _imports_from("flexinspect.procedure")
        if t.startswith(("flexinspect.station.", "flexinspect.sim"))
        and t not in ("flexinspect.station.base", "flexinspect.station.instrumented")
    }
    assert backends == set()


def test_only_the_modbus_modules_import_pymodbus() -> None:
    users = set()
    for name, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            mods = (
                [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else []
            )
            if any(m == "pymodbus" or m.startswith("pymodbus.") for m in mods):
                users.add(name)
    assert users <= {"flexinspect.station.modbus", "flexinspect.station.modbus_server"}
