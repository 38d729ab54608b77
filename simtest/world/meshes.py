"""Scene objects as triangle meshes (trimesh), in each object's local frame.

The local frame is centred on the object's centre (the pose of the scene file), so
``T_world_object @ vertex_local`` places it. Planes lie in the local x-y plane with
their normal along +z, so an unrotated plane is a floor and a plane rotated by
roll = 90 deg is a wall. An included shape (``[[include]]``) is its file's triangles placed in
the world by its ``mesh_transform``, less the object's centre (its ``position_m``).
"""

from __future__ import annotations

import numpy as np
import trimesh

from simtest.errors import ScenarioError
from simtest.frames import make_pose, rotation_from_rpy
from simtest.scenario import ObjectConfig, Shape

POINT_TARGET_SIZE_M = 0.1  # display/occlusion cube of a point scatterer


def local_mesh(obj: ObjectConfig) -> trimesh.Trimesh:
    """Triangle mesh of ``obj`` in its local frame [m]."""
    if obj.included:
        return included_mesh(obj)[0]
    if obj.shape is Shape.BOX:
        return trimesh.creation.box(extents=obj.size_m)
    if obj.shape is Shape.PLANE:
        lx, ly = obj.size_m[0] / 2, obj.size_m[1] / 2
        v = np.array([[-lx, -ly, 0], [lx, -ly, 0], [lx, ly, 0], [-lx, ly, 0]], float)
        return trimesh.Trimesh(vertices=v, faces=[[0, 1, 2], [0, 2, 3]], process=False)
    if obj.shape is Shape.CYLINDER:
        return trimesh.creation.cylinder(radius=obj.radius_m, height=obj.height_m, sections=32)
    if obj.shape is Shape.POINT:
        return trimesh.creation.box(extents=[POINT_TARGET_SIZE_M] * 3)
    try:
        mesh = trimesh.load(obj.mesh_file, force="mesh")
    except Exception as exc:  # trimesh raises many types for bad files
        raise ScenarioError(f"{obj.mesh_file}: cannot read mesh of object '{obj.name}': {exc}") from None
    if len(mesh.faces) == 0:
        raise ScenarioError(f"{obj.mesh_file}: mesh of object '{obj.name}' has no faces")
    mesh = mesh.copy()
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.apply_scale(obj.scale)
    return mesh


def included_mesh(obj: ObjectConfig) -> tuple[trimesh.Trimesh, np.ndarray | None]:
    """(mesh in the local frame [m], the file's own texture uint8 [H, W, 3] or None) of an included shape."""
    from simtest.scenario.include import shape_mesh

    mesh, image = shape_mesh(obj.mesh_file, obj.mesh_part, obj.mesh_transform)
    mesh.apply_translation(-np.asarray(obj.position_m))
    return mesh, image


def object_pose(obj: ObjectConfig, t_s: float) -> np.ndarray:
    """T_world_object [4, 4] at time ``t_s`` (constant velocity, fixed orientation)."""
    return make_pose(rotation_from_rpy(*obj.rpy_rad), obj.position_at(t_s))


def world_mesh(obj: ObjectConfig, t_s: float) -> trimesh.Trimesh:
    """The object's mesh placed in the world at ``t_s``."""
    m = local_mesh(obj).copy()
    m.apply_transform(object_pose(obj, t_s))
    return m
