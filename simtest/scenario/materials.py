"""ITU-R P.2040 radio materials, validated at the radar frequency without loading Dr.Jit.

The frequency ranges are read from Sionna RT's own table (``sionna/rt/radio_materials/
itu.py``) by parsing the file, so they can never drift from what the solver accepts,
and scene files can be validated without starting the ray tracer.
"""

from __future__ import annotations

import ast
import functools
import importlib.util
from pathlib import Path


def _sionna_file(*parts: str) -> Path | None:
    spec = importlib.util.find_spec("sionna")
    if spec is None or not spec.submodule_search_locations:
        return None
    for base in spec.submodule_search_locations:
        path = Path(base).joinpath(*parts)
        if path.exists():
            return path
    return None


def _literal(path: Path | None, name: str):
    """The literal value assigned to ``name`` anywhere in the Python file ``path``, or None."""
    if path is None:
        return None
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == name for t in node.targets):
            return ast.literal_eval(node.value)
    return None


@functools.cache
def itu_colors() -> dict[str, tuple[float, float, float]]:
    """Material name -> the linear RGB colour Sionna RT shows it in (``ITURadioMaterial.ITU_MATERIAL_COLORS``)."""
    table = _literal(_sionna_file("rt", "radio_materials", "itu_material.py"), "ITU_MATERIAL_COLORS")
    return {k: tuple(float(c) for c in v) for k, v in (table or {}).items()}


@functools.cache
def itu_ranges_ghz() -> dict[str, list[tuple[float, float]]]:
    """Material name -> list of (f_min, f_max) ranges in GHz where ITU parameters exist."""
    table = _literal(_sionna_file("rt", "radio_materials", "itu.py"), "ITU_MATERIALS_PROPERTIES")
    return {name: sorted(ranges) for name, ranges in (table or {}).items() if name != "vacuum"}


def materials_at(fc_hz: float) -> list[str]:
    """Names of the ITU materials that have parameters at ``fc_hz``."""
    f = fc_hz / 1e9
    return sorted(n for n, rs in itu_ranges_ghz().items() if any(lo <= f <= hi for lo, hi in rs))


def read_material(t, key: str, fc_hz: float, default=None) -> str:
    """The ITU material ``t[key]`` (a :class:`simtest.config.Table`), checked at the carrier ``fc_hz``.

    Raises ScenarioError naming the key: not a material, or one without ITU parameters
    at ``fc_hz`` (then the message lists its frequency ranges and the usable materials).
    Without Sionna installed only the type is checked.
    """
    mat = t.str(key) if default is None else t.str(key, default)
    table = itu_ranges_ghz()
    if not table:
        return mat
    known = materials_at(fc_hz)
    if mat not in known:
        if mat in table:
            ranges = ", ".join(f"{lo:g}-{hi:g}" for lo, hi in table[mat])
            t.fail(f"material '{mat}' has no ITU parameters at {fc_hz / 1e9:g} GHz (only {ranges} GHz); "
                   f"use one of {', '.join(known)}", key)
        t.str(key, choices=tuple(known))
    return mat
