"""The package's layers (``docs/architecture.md``): lower layers never import higher ones, two
packages of one layer never import each other, and no module import graph has a circle.

Every ``import`` counts, at module level or inside a function, so that a deferred import
cannot hide a circle. One deferred import is allowed and documented: ``Model.save`` calls
the ``.osim`` writer.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "osimlite"

# lowest first; a module may import only from its own package or from a lower layer
LAYERS = {
    "osimlite.errors": 0, "osimlite.version": 0,
    "osimlite.xmlsafe": 1, "osimlite.fileio": 1, "osimlite.cli": 1, "osimlite.parallel": 1, "osimlite.lazy": 1,
    "osimlite.model": 2,
    "osimlite.formats": 3,
    "osimlite.ik": 4, "osimlite.demo": 4, "osimlite.convert": 4, "osimlite.analyze": 4,
    "osimlite.scale": 5,
    "osimlite.refine": 6, "osimlite.report": 6,
    "osimlite.validate": 7,  # checks refinement setups with refine's own reader
    "osimlite": 8,          # the public API (osimlite/__init__.py)
    "osimlite.__main__": 8,  # the `osimlite` command: imports each tool lazily, by name (importlib)
}
ALLOWED = {("osimlite.model.model", "osimlite.formats.osim")}   # Model.save → write_model, inside the method


def module_name(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def unit(mod: str) -> str:
    """The layered unit a module belongs to: its top-level package or module under osimlite."""
    parts = mod.split(".")
    return ".".join(parts[:2])


def imports(path: Path) -> set[str]:
    """osimlite modules imported anywhere in ``path`` (resolved to module names)."""
    mod = module_name(path)
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "osimlite"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "osimlite":
                continue
            # `from pkg import sub` names a submodule when one exists
            subs = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in MODULES]
            out |= set(subs) if subs and len(subs) == len(node.names) else {target, *subs}
    out.discard(mod)
    return out


MODULES = {module_name(p): p for p in sorted(PKG.rglob("*.py"))}
GRAPH = {m: imports(p) for m, p in MODULES.items()}


def test_every_unit_has_a_layer():
    missing = sorted({unit(m) for m in MODULES} - set(LAYERS))
    assert not missing, f"expected every top-level module or package in LAYERS, got unlayered {missing}"


@pytest.mark.parametrize("mod", sorted(MODULES))
def test_no_upward_or_sideways_import(mod):
    bad = []
    for target in sorted(GRAPH[mod]):
        a, b = unit(mod), unit(target)
        if a == b or (mod, target) in ALLOWED:
            continue
        if LAYERS[b] >= LAYERS[a]:
            bad.append(f"{target} (layer {LAYERS[b]})")
    assert not bad, f"{mod} (layer {LAYERS[unit(mod)]}) may import only lower layers; got {', '.join(bad)}"


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every back edge of a depth-first walk, as the circle it closes."""
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    return cycles


def test_no_import_circles():
    # a package __init__ importing its own submodules is how packages work; a submodule
    # importing its package's __init__ back closes a circle and is reported
    graph = {m: {t for t in ts if t in MODULES and (m, t) not in ALLOWED} for m, ts in GRAPH.items()}
    cycles = find_cycles(graph)
    assert not cycles, "import circles: " + "; ".join(" → ".join(c) for c in cycles)


def test_the_checks_are_not_vacuous(tmp_path):
    """A deferred (function-level) import is seen, and a circle is found."""
    found = imports(PKG / "model" / "model.py")
    assert "osimlite.formats.osim" in found        # Model.save's, the one allowed
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []
