"""The package's import graph: no cycles, also through imports inside functions, and no stage
importing a later stage of the dataflow."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parent.parent / "autopath_data"

# Dataflow order (docs/architecture.md): a module may import its own stage and earlier ones.
# The root package holds only ``__version__`` and a lazy ``open_dataset`` alias; edges to it
# are not counted. ``cli`` is the shared CLI base (argparse, error lines), used by every stage's
# command module.
STAGES = [
    {"errors", "config", "geometry", "fields", "cli"},
    {"worlds"},
    {"queries"},
    {"solvers"},
    {"canonical"},
    {"dataset"},
    {"pipeline"},
    {"inspect", "train", "planner"},
    {"evaluate"},
    {"__init__"},
]
ROOT = "autopath_data"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for p in PKG.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = mod.split(".")
                    anchor = anchor if is_pkg else anchor[:-1]
                    anchor = anchor[: len(anchor) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            for t in targets:
                if t in modules and t != mod and t != ROOT:
                    graph[mod].add(t)
    return graph


def _stage(mod: str) -> int:
    parts = mod.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    for i, names in enumerate(STAGES):
        if top in names:
            return i
    raise AssertionError(f"{mod}: not in any stage of STAGES")


def test_no_import_cycles_even_inside_functions():
    graph = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            # A package's __init__ importing its own submodules is not a cycle of concern.
            if n.startswith(m + ".") or m.startswith(n + ".") and n == m.rsplit(".", 1)[0]:
                continue
            if state.get(n) == 1:
                cycle = stack[stack.index(n) :] + [n]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_no_stage_imports_a_later_stage():
    bad = [
        f"{m} -> {n}"
        for m, targets in _graph().items()
        for n in targets
        if m != "autopath_data" and _stage(n) > _stage(m)
    ]
    assert not bad, bad
