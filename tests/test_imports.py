"""The import graph of ``mmemp``: method packages never import a study, and nothing imports in a circle.

Every module under ``mmemp/`` is parsed (``ast``); its imports are every ``import`` / ``from ... import``
statement anywhere in the file -- top level and inside functions (the lazy imports that keep ``--help``
fast are imports all the same), relative ones resolved -- except those under ``if TYPE_CHECKING:``,
which never run. Three rules (docs/studies.md):

* no module outside ``mmemp.studies`` imports ``mmemp.studies`` (``mmemp.cli`` registers the study
  commands by name in ``COMMAND_MODULES``, not by an import);
* the *package-level* graph of the method packages and ``mmemp.studies`` (one node per package; the
  shared top-level modules ``mmemp.data``, ``errors``, ``pointcloud``, ``split``, ``regress`` are floors
  below them, not nodes) has no cycle, once the known back edges below are set aside. Each of those is
  one lazy import in a module outside the studies' reach when this test was written; the test fails
  when one disappears too, so the list only shrinks;
* inside each subpackage, the module-level graph has no cycle.
"""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "mmemp"
STUDIES = "mmemp.studies"
#: the packages whose import graph must be acyclic
PACKAGES = tuple(f"mmemp.{p}" for p in ("baselines", "datasets", "labels", "metrics", "models", "odometry",
                                         "pipeline", "recon", "refine", "report", "studies"))
#: (importer package, imported package): importing module and what it takes. Known circles, to be cut by
#: moving the shared piece down a floor.
KNOWN_BACK_EDGES = {
    ("mmemp.odometry", "mmemp.refine"): "odometry.sceneflow's flow training reads drives with refine.sequence",
    ("mmemp.datasets", "mmemp.models"): "datasets.mmemp_layout's export reads label matrices with models.labels",
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imports_of(source: str, module: str, is_package: bool) -> set[str]:
    """Absolute names of the modules a file imports (``from a import b`` gives ``a`` and ``a.b``)."""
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
            out.add(name)
            out.update(f"{name}.{a.name}" for a in node.names)
    return {n for n in out if n == "mmemp" or n.startswith("mmemp.")}


def _modules() -> dict[str, set[str]]:
    known = {_module_name(p) for p in ROOT.rglob("*.py")}
    graph = {}
    for p in sorted(ROOT.rglob("*.py")):
        name = _module_name(p)
        raw = imports_of(p.read_text(), name, p.name == "__init__.py")
        # ``from mmemp.x import name`` names a module only when x.name is one
        graph[name] = {n for n in raw if n in known} - {name}
    return graph


GRAPH = _modules()


def _unit(module: str) -> str:
    """The first-level unit of ``mmemp`` a module belongs to (``mmemp.refine.run`` -> ``mmemp.refine``)."""
    return ".".join(module.split(".")[:2])


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    try:
        tuple(graphlib.TopologicalSorter(edges).static_order())
    except graphlib.CycleError as exc:
        return list(exc.args[1])
    return None


def test_the_parser_sees_lazy_relative_and_from_imports():
    src = ("from __future__ import annotations\nimport mmemp.errors\nfrom typing import TYPE_CHECKING\n"
           "from . import sibling\nfrom ..pipeline import points\nif TYPE_CHECKING:\n    from mmemp.studies import x\n"
           "def f():\n    from mmemp.models.infer import enhance_sequence\n    import numpy\n")
    got = imports_of(src, "mmemp.refine.run", is_package=False)
    assert got == {"mmemp.errors", "mmemp.refine", "mmemp.refine.sibling", "mmemp.pipeline",
                   "mmemp.pipeline.points", "mmemp.models.infer", "mmemp.models.infer.enhance_sequence"}
    # and a circle is found where there is one
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) is not None and _cycle({"a": {"b"}, "b": set()}) is None
    assert len(GRAPH) > 50 and "mmemp.studies.common" in GRAPH["mmemp.studies.ablation"]


def test_no_method_module_imports_a_study():
    bad = sorted(f"{m} imports {n}" for m, ns in GRAPH.items() if not m.startswith(STUDIES)
                 for n in ns if n == STUDIES or n.startswith(STUDIES + "."))
    assert not bad, "method code must not import a study (move the shared piece into the method): " + "; ".join(bad)


def _package_edges() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {p: set() for p in PACKAGES}
    for m, ns in GRAPH.items():
        if _unit(m) in PACKAGES:
            edges[_unit(m)].update(_unit(n) for n in ns if _unit(n) in PACKAGES and _unit(n) != _unit(m))
    return edges


def test_the_method_packages_import_each_other_without_a_circle():
    edges = _package_edges()
    gone = sorted(f"{a} -> {b}" for a, b in KNOWN_BACK_EDGES if b not in edges[a])
    assert not gone, f"cut, so remove from KNOWN_BACK_EDGES: {', '.join(gone)}"
    for a, b in KNOWN_BACK_EDGES:
        edges[a].discard(b)
    cycle = _cycle(edges)
    assert cycle is None, f"package-level import circle: {' -> '.join(cycle)} (move the shared piece down a floor)"


@pytest.mark.parametrize("package", sorted({_unit(m) for m in GRAPH if m.count(".") >= 2}))
def test_no_module_level_circle_inside_a_package(package):
    inside = {m: {n for n in ns if n.startswith(package + ".")} for m, ns in GRAPH.items()
              if m.startswith(package + ".")}
    cycle = _cycle(inside)
    assert cycle is None, f"module-level import circle in {package}: {' -> '.join(cycle)}"
