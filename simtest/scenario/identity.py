"""A scene's geometry identity: its family and its static world.

Procedural variants of one base scene form one geometry *family* (their first line reads ``# Variant K of
scenes/BASE.toml``); the *static-world hash* is a sha256 over the static objects and included shapes of a
loaded scene, independent of names, order, seed, ego and actors. The campaign runner writes both into its
index and the frozen split (``mmemp.split``) judges seen and unseen geometry by them; one definition
serves both.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

__all__ = ["family_of", "static_world_hash"]

_VARIANT_HEADER = re.compile(r"#\s*Variant\s+\d+\s+of\s+(?:\S*/)?([A-Za-z0-9_-]+)\.toml\b")


def family_of(scene: str | Path) -> str:
    """The geometry family of a scene file: ``BASE`` when its first line is ``# Variant K of scenes/BASE.toml``,
    else the file's stem."""
    path = Path(scene)
    try:
        with path.open(encoding="utf-8") as fh:
            first = fh.readline()
    except OSError:
        first = ""
    m = _VARIANT_HEADER.match(first.strip())
    return m.group(1) if m else path.stem


def static_world_hash(objects) -> str:
    """sha256 over a loaded scenario's static objects and included shapes, independent of names and order."""

    def r(v):
        return [round(float(x), 6) for x in v]

    meshes: dict[Path, str] = {}
    rows = []
    for o in objects:
        if o.moving:
            continue
        mesh = ""
        if o.mesh_file is not None:
            if o.mesh_file not in meshes:
                meshes[o.mesh_file] = hashlib.sha256(o.mesh_file.read_bytes()).hexdigest()
            mesh = meshes[o.mesh_file]
        rows.append(json.dumps([o.shape.value, r(o.position_m), r(o.rpy_rad), r(o.size_m), r([o.radius_m]),
                                r([o.height_m]), mesh, r([o.scale]), r([o.rcs_m2]), o.material,
                                r([o.scattering_coefficient]), r([o.thickness_m]), getattr(o, "mesh_part", ""),
                                r(getattr(o, "mesh_transform", ()) or ())]))
    return hashlib.sha256("\n".join(sorted(rows)).encode()).hexdigest()
