"""A store's world rebuilt from its scene file: the static meshes for the true map, the actors' boxes.

The store's manifest names its scene file and the file's SHA-256 (``scene_file``, ``scene_sha256``); the
scene is loaded again and :func:`simtest.world.model.build_world` rebuilds the very objects the simulator
traced, with the store's object ids (static objects first, then actors and traffic). A scene file that
changed since the store was made is refused: its meshes would not be the store's.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmemp.errors import MmempError

__all__ = ["ActorBox", "actor_boxes", "static_mesh", "store_world"]

_ROOT = Path(__file__).resolve().parents[2]


def store_world(manifest: dict, where: str | Path = "store"):
    """The :class:`~simtest.world.model.World` of a store's scene (``manifest``: the store's manifest dict).

    Raises:
        MmempError: the scene file is missing or its SHA-256 is not the one the store recorded.
    """
    from simtest.scenario.loader import ScenarioWarning, load_scene
    from simtest.world.model import build_world

    name = manifest.get("scene_file")
    if not name:
        raise MmempError(f"{where}: the manifest names no scene file; the true map needs the store's scene")
    path = Path(name)
    if not path.is_absolute() and not path.is_file():
        path = _ROOT / path
    if not path.is_file():
        raise MmempError(f"{where}: scene file {name} (named by the manifest) is missing; the true map and the "
                         "actor boxes are rebuilt from it")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        scenario = load_scene(path)
    want = manifest.get("scene_sha256")
    if want and scenario.sha256 != want:
        raise MmempError(f"{where}: scene file {path.name} changed since the store was made (SHA-256 "
                         f"{scenario.sha256[:12]}, the store has {str(want)[:12]}); regenerate the store")
    return build_world(scenario)


def static_mesh(world):
    """One :class:`trimesh.Trimesh` in the world frame of every static object that does not move (a scene
    object with a velocity is left out, as are actors and traffic)."""
    import trimesh

    parts = []
    for o in world.objects:
        if o.kind != "static" or o.motion.moving:
            continue
        m = o.visual_mesh_local.copy()
        m.apply_transform(o.motion.pose(0.0))
        parts.append(m)
    if not parts:
        raise MmempError("the scene has no static object: there is no map to score against")
    return trimesh.util.concatenate(parts)


@dataclass(frozen=True)
class ActorBox:
    """An actor's footprint: its id (as in the points' labels), its column in the truth stream's object arrays,
    its kind, the body-frame centre of its mesh's x-y bounds and their extents [m]."""

    object_id: int
    index: int
    kind: str
    centre_body_m: tuple[float, float]
    length_m: float
    width_m: float


def actor_boxes(world) -> list[ActorBox]:
    """The footprint of every actor and traffic vehicle (objects whose kind is not ``static``), from the x-y
    bounds of the mesh the simulator traced (the sizes of :data:`simtest.world.actors.ACTOR_SIZES`, or a
    traffic vehicle's own length and width)."""
    out = []
    for j, o in enumerate(world.objects):
        if o.kind == "static":
            continue
        lo, hi = np.asarray(o.visual_mesh_local.bounds, float)
        out.append(ActorBox(int(o.object_id), j, o.kind, (float(lo[0] + hi[0]) / 2, float(lo[1] + hi[1]) / 2),
                            float(hi[0] - lo[0]), float(hi[1] - lo[1])))
    return out
