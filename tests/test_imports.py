"""Imports run downhill: every import of ``simtest/`` and ``mmemp/`` against the layer order of docs/design.md.

The order is the fenced block under "Layers" in ``docs/design.md``: one layer per line, lowest first, units
separated by blanks (a ``#`` starts a comment). A module's unit is the longest listed name that is the
module or a package above it; the roots ``simtest`` and ``mmemp`` are units of their ``__init__`` only, so
a module outside every listed package has no unit and fails the test.

Every ``.py`` file is parsed (``ast``); its imports are every ``import`` / ``from ... import`` statement
anywhere in the file -- top level and inside functions (the lazy imports that keep ``--help`` fast are
imports all the same), relative ones resolved -- except those under ``if TYPE_CHECKING:``, which never run.
``from a import b`` imports the module ``a.b`` where there is one, else ``a`` (the parent packages that
Python runs first are not counted: every submodule has them). The rules, with no exceptions:

* an import of another unit goes to a unit on a lower line;
* inside a unit, the modules import each other without a circle;
* every module has a unit, and every unit of the order names a module that exists, once.
"""

from __future__ import annotations

import ast
import graphlib
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("simtest", "mmemp")
DESIGN = REPO / "docs" / "design.md"
MARKER = "<!-- layer order, lowest first: tests/test_imports.py reads the block below -->"


def read_layers(text: str) -> list[list[str]]:
    """The layers of the order block after :data:`MARKER` in ``text``, lowest first."""
    if MARKER not in text:
        raise AssertionError(f"{DESIGN}: no layer order (the line {MARKER!r} and a fenced block after it)")
    m = re.search(r"^```[a-z]*\n(.*?)^```", text.split(MARKER, 1)[1], re.S | re.M)
    assert m, f"{DESIGN}: no fenced block after the layer-order marker"
    layers = [line.split("#", 1)[0].split() for line in m.group(1).splitlines()]
    return [layer for layer in layers if layer]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imports_of(source: str, module: str, is_package: bool) -> set[str]:
    """Absolute names a file imports from the two roots (``from a import b`` gives ``a.b``: the module ``a.b``
    where there is one, else the name ``b`` of ``a``)."""
    tree = ast.parse(source)
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            skip.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    package = module if is_package else module.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.update(f"{name}.{a.name}" for a in node.names)
    return {n for n in out if n.split(".")[0] in ROOTS}


def _graph() -> dict[str, set[str]]:
    """Every module of the two roots -> the modules it imports (names resolved to the deepest module)."""
    files = sorted(p for root in ROOTS for p in (REPO / root).rglob("*.py"))
    known = {_module_name(p) for p in files}
    graph = {}
    for p in files:
        name = _module_name(p)
        targets = set()
        for n in imports_of(p.read_text(), name, p.name == "__init__.py"):
            while n not in known and "." in n:
                n = n.rpartition(".")[0]
            if n in known:
                targets.add(n)
        graph[name] = targets - {name}
    return graph


GRAPH = _graph()
LAYERS = read_layers(DESIGN.read_text())
LEVEL = {u: k for k, layer in enumerate(LAYERS) for u in layer}


def unit_of(module: str, units=LEVEL) -> str | None:
    """The longest unit that is ``module`` or a package above it (a root only for itself)."""
    found = [u for u in units if module == u or (module.startswith(u + ".") and u not in ROOTS)]
    return max(found, key=len) if found else None


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    try:
        tuple(graphlib.TopologicalSorter(edges).static_order())
    except graphlib.CycleError as exc:
        return list(exc.args[1])
    return None


def back_edges(graph: dict[str, set[str]], level: dict[str, int]) -> list[str]:
    """``importer -> imported`` for every import of another unit on the same line or above."""
    bad = []
    for m, targets in sorted(graph.items()):
        um = unit_of(m, level)
        for n in sorted(targets):
            un = unit_of(n, level)
            if um is not None and un is not None and un != um and level[un] >= level[um]:
                bad.append(f"{m} ({um}, line {level[um] + 1}) -> {n} ({un}, line {level[un] + 1})")
    return bad


def test_the_parser_sees_lazy_relative_and_from_imports():
    src = ("from __future__ import annotations\nimport mmemp.errors\nfrom typing import TYPE_CHECKING\n"
           "from . import sibling\nfrom ..pipeline import points\nif TYPE_CHECKING:\n    from mmemp.studies import x\n"
           "def f():\n    from mmemp.models.infer import enhance_sequence\n    import numpy\n"
           "    import simtest.store\n")
    got = imports_of(src, "mmemp.refine.run", is_package=False)
    assert got == {"mmemp.errors", "mmemp.refine.sibling", "mmemp.pipeline.points",
                   "mmemp.models.infer.enhance_sequence", "simtest.store"}
    assert len(GRAPH) > 150 and "mmemp.studies.common" in GRAPH["mmemp.studies.ablation"]
    assert "simtest.world.scenario_world" in GRAPH["simtest.world.model"]  # a top-level import, resolved


def test_the_checks_find_what_they_look_for():
    # a circle is found where there is one
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) is not None and _cycle({"a": {"b"}, "b": set()}) is None
    # units: the longest listed prefix; a root only for itself
    level = {"simtest": 0, "simtest.radar": 0, "simtest.truth": 1, "simtest.radar.simulator": 2, "mmemp": 3}
    assert unit_of("simtest.radar.paths", level) == "simtest.radar"
    assert unit_of("simtest.radar.simulator", level) == "simtest.radar.simulator"
    assert unit_of("simtest", level) == "simtest" and unit_of("simtest.camera", level) is None
    # an import up, or sideways into another unit of the same line, is a back edge; down and inside are not
    graph = {"simtest.radar.paths": {"simtest.truth.radar", "simtest.radar.presets"},
             "simtest.truth.radar": {"simtest.radar.paths"}, "simtest.radar.simulator": {"simtest.truth.radar"},
             "simtest.radar.presets": {"simtest"}}
    assert back_edges(graph, level) == ["simtest.radar.paths (simtest.radar, line 1) -> simtest.truth.radar "
                                        "(simtest.truth, line 2)",
                                        "simtest.radar.presets (simtest.radar, line 1) -> simtest (simtest, line 1)"]
    # the order block is read from the page: lines, blanks between units, comments
    text = f"# x\n\n{MARKER}\n```text\na  b   # first\n\nc\n```\n```text\nd\n```\n"
    assert read_layers(text) == [["a", "b"], ["c"]]


def test_the_order_names_every_module_once_and_only_modules_that_exist():
    named = [u for layer in LAYERS for u in layer]
    assert len(named) == len(set(named)), f"named twice: {sorted({u for u in named if named.count(u) > 1})}"
    assert not [u for u in named if u not in GRAPH], f"no such module: {[u for u in named if u not in GRAPH]}"
    orphans = sorted(m for m in GRAPH if unit_of(m) is None)
    assert not orphans, f"modules without a line in docs/design.md's layer order: {orphans}"


def test_every_import_runs_downhill():
    bad = back_edges(GRAPH, LEVEL)
    assert not bad, ("imports of a unit on the same line or above (move the shared piece down, or hand it in "
                     "as an argument):\n" + "\n".join(bad))


def test_simtest_below_mmemp_imports_no_mmemp():
    lowest_mmemp = min(LEVEL[u] for u in LEVEL if u.split(".")[0] == "mmemp")
    below = {u for u in LEVEL if u.split(".")[0] == "simtest" and LEVEL[u] < lowest_mmemp}
    assert "simtest.store" in below and "simtest.pipeline" in below and "simtest.campaign" in below
    bad = sorted(f"{m} -> {n}" for m, ns in GRAPH.items() if unit_of(m) in below for n in ns
                 if n.split(".")[0] == "mmemp")
    assert not bad, "simtest imports mmemp: " + "; ".join(bad)


@pytest.mark.parametrize("unit", sorted(LEVEL))
def test_no_module_level_circle_inside_a_unit(unit):
    inside = {m: {n for n in ns if unit_of(n) == unit} for m, ns in GRAPH.items() if unit_of(m) == unit}
    cycle = _cycle(inside)
    assert cycle is None, f"module-level import circle in {unit}: {' -> '.join(cycle)}"
