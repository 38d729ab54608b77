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


@functools.cache
def itu_ranges_ghz() -> dict[str, list[tuple[float, float]]]:
    """Material name -> list of (f_min, f_max) ranges in GHz where ITU parameters exist."""
    spec = importlib.util.find_spec("sionna")
    if spec is None or not spec.submodule_search_locations:
        return {}
    for base in spec.submodule_search_locations:
        path = Path(base) / "rt" / "radio_materials" / "itu.py"
        if path.exists():
            break
    else:
        return {}
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "ITU_MATERIALS_PROPERTIES" for t in node.targets):
            table = ast.literal_eval(node.value)
            return {name: sorted(ranges) for name, ranges in table.items() if name != "vacuum"}
    return {}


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
