"""The package's layering (DESIGN.md "Layers"), read from the source: no import circles between
hexdrake's modules (an import inside a function counts), the pure layers never import pydrake,
and the lower layers never import the ones above them (diagrams/ never runs/ or commands/)."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "hexdrake"
PURE = ("terrain", "locomotion", "localization", "mapping", "planning", "slam", "evaluation")
PURE += ("messages", "sharing", "team")


def _modules() -> dict[str, Path]:
    mods = {}
    for p in PACKAGE.rglob("*.py"):
        parts = ("hexdrake", *p.relative_to(PACKAGE).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


def _imports(path: Path, mods) -> set[str]:
    """hexdrake modules and third-party top-level packages imported anywhere in the file."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            subs = [f"{node.module}.{a.name}" for a in node.names]
            found = [s for s in subs if s in mods]  # `from pkg import submodule`
            out.update(found)
            if len(found) < len(subs):
                out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def import_graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: {d for d in _imports(p, mods) if d != m} for m, p in mods.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), among graph's keys."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v] & graph.keys():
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


@pytest.mark.timeout(30)
def test_the_cycle_finder_finds_a_hand_made_circle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(g) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.timeout(30)
def test_no_import_circles():
    assert cycles(import_graph()) == []


@pytest.mark.timeout(30)
def test_pure_layers_import_no_pydrake():
    graph = import_graph()
    bad = {
        m: sorted(d for d in deps if d.split(".")[0] == "pydrake")
        for m, deps in graph.items()
        if m.split(".")[1:2] and m.split(".")[1] in PURE
    }
    assert {m: d for m, d in bad.items() if d} == {}


@pytest.mark.timeout(30)
def test_lower_layers_do_not_import_the_upper_ones():
    above = {
        "diagrams": ("hexdrake.runs", "hexdrake.commands", "hexdrake.cli"),
        "systems": ("hexdrake.diagrams", "hexdrake.runs", "hexdrake.commands"),
        "runs": ("hexdrake.commands", "hexdrake.cli"),
    }
    for layer in PURE:
        above[layer] = (
            "hexdrake.systems",
            "hexdrake.diagrams",
            "hexdrake.runs",
            "hexdrake.commands",
        )
    wrong = []
    for m, deps in import_graph().items():
        layer = m.split(".")[1] if m.count(".") else ""
        for d in deps:
            if any(d == a or d.startswith(a + ".") for a in above.get(layer, ())):
                wrong.append(f"{m} -> {d}")
    assert wrong == []
