"""Seeded geometry instances of a base scene's static objects, and what identifies a static world.

A campaign base with ``instances = N`` (``docs/campaigns.md``) gets N geometry instances: each
``[[base.vary]]`` table names static ``[[objects]]`` of the base scene by name patterns
(:func:`fnmatch.fnmatchcase`) and what may change about each of them:

* ``offset_m = [dx, dy, dz]``: a shift drawn uniformly in +-each component (m, world frame);
* ``yaw_deg = a``: a turn about the vertical drawn uniformly in +-a (deg);
* ``materials = [...]``: the material, one of the list (ITU names; the scene loader checks the carrier);
* ``scattering = { min, max }``: the scattering coefficient, uniform in [min, max] within [0, 1];
* ``keep = p``: the probability that the object stays in the scene (else it is removed).

Instance ``k`` (1 to N) of base ``b`` draws from ``numpy.random.default_rng([campaign seed, b, GEOMETRY_STREAM, k])``,
table by table, object by object in the base file's order, key by key in the order above, so the same campaign
file gives the same instances on every machine. Drawn values are rounded to 1e-6 (a micrometre, a microdegree)
so that the written bytes do not depend on the last bit of a float. The edits are recorded in the sequence's
spec (``geometry``) and applied to the base scene's document (:func:`apply_geometry`).

A sequence's **geometry family** and **static-world hash** are what ``mmemp/split.py`` computes for its
written scene file: an instance's file opens with ``# Variant K of scenes/FAMILY.toml``, so its family is the
base's family (:func:`family_of`, the rule of ``mmemp.split.family_of``), and :func:`static_world_hash` is
``mmemp.split``'s hash over the static objects and included shapes as the scene loader parsed them (names, order,
moving objects, actors, ego and sensors left out). ``tests/test_paper_campaign.py`` checks both against
``mmemp.split`` on every sequence of ``scenes/campaigns/paper_cascade.toml``.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from typing import Any

import numpy as np

from simtest.scenario.identity import family_of, static_world_hash  # noqa: F401 - re-exported

#: the stream of the geometry draws, beyond any grid point index (``MAX_SEQUENCES``), so they never meet a grid draw
GEOMETRY_STREAM = 1_000_003
MAX_OBJECT_SHIFT_M = 5.0    # a desk across an aisle, a parked car along its bay
MAX_INSTANCES = 1000



@dataclass(frozen=True)
class Vary:
    """One ``[[base.vary]]`` table: the object patterns and the ranges of what changes."""

    objects: tuple[str, ...]
    offset_m: tuple[float, float, float] | None = None
    yaw_deg: float | None = None
    materials: tuple[str, ...] = ()
    scattering: tuple[float, float] | None = None
    keep: float | None = None

    def matches(self, name: str) -> bool:
        return any(fnmatch.fnmatchcase(name, p) for p in self.objects)


def _r6(x: float) -> float:
    return round(float(x), 6) + 0.0  # + 0.0: no "-0.0" in the file


def draw_instance(varies: tuple[Vary, ...], static_names: list[str], rng: np.random.Generator) -> dict[str, dict]:
    """The edits of one geometry instance: object name -> {offset_m, yaw_deg, material, scattering_coefficient,
    removed}, only the keys a table gives (a later table's value replaces an earlier one's)."""
    edits: dict[str, dict[str, Any]] = {}
    for v in varies:
        for name in static_names:
            if not v.matches(name):
                continue
            e = edits.setdefault(name, {})
            if v.offset_m is not None:
                e["offset_m"] = [_r6(rng.uniform(-d, d)) if d > 0 else 0.0 for d in v.offset_m]
            if v.yaw_deg is not None:
                e["yaw_deg"] = _r6(rng.uniform(-v.yaw_deg, v.yaw_deg))
            if v.materials:
                e["material"] = v.materials[int(rng.integers(len(v.materials)))]
            if v.scattering is not None:
                e["scattering_coefficient"] = _r6(rng.uniform(*v.scattering))
            if v.keep is not None:
                e["removed"] = bool(rng.uniform() >= v.keep)
    return {k: edits[k] for k in sorted(edits)}


def apply_geometry(doc: dict[str, Any], edits: dict[str, dict]) -> None:
    """Apply an instance's edits to the static ``[[objects]]`` of a scene document, in place."""
    keep = []
    for t in doc.get("objects", []):
        e = edits.get(t.get("name", ""))
        if e is None:
            keep.append(t)
            continue
        if e.get("removed"):
            continue
        if "offset_m" in e:
            pos = [float(v) for v in t.get("position_m", [0.0, 0.0, 0.0])]
            t["position_m"] = [_r6(p + d) for p, d in zip(pos, e["offset_m"], strict=True)]
        if "yaw_deg" in e:
            rpy = [float(a) for a in t.get("rpy_deg", [0.0, 0.0, 0.0])]
            rpy[2] = _r6((rpy[2] + e["yaw_deg"] + 180.0) % 360.0 - 180.0)
            t["rpy_deg"] = rpy
        if "material" in e:
            t["material"] = e["material"]
        if "scattering_coefficient" in e:
            t["scattering_coefficient"] = e["scattering_coefficient"]
        keep.append(t)
    if keep:
        doc["objects"] = keep
    else:
        doc.pop("objects", None)


def static_objects(doc: dict[str, Any]) -> list[str]:
    """Names of the static ``[[objects]]`` of a scene document (no velocity, or a zero one), in file order."""
    out = []
    for t in doc.get("objects", []):
        v = t.get("velocity_mps")
        if "name" in t and (v is None or not any(float(x) for x in v)):
            out.append(t["name"])
    return out


