"""The camera of a :class:`~simtest.world.model.World`: its objects as textured render objects.

An object with its own texture (an included mesh file's) shows it on its own UVs; one with its
own colour shows its class's procedural texture recoloured to that colour (:func:`tint`); the
others show the procedural texture of their class.
"""

from __future__ import annotations

import numpy as np
import trimesh

from simtest.camera.intrinsics import CameraIntrinsics
from simtest.camera.renderer import CameraFrame, CameraRenderer, RenderObject
from simtest.camera.textures import TILE_M, MaterialClass, make_texture, tint
from simtest.scenario import CameraConfig

_TEXTURE_TAG = 7_000_001  # seed tag of the texture generators


def world_render_objects(world, seed: int = 0) -> list[RenderObject]:
    """The world's objects as textured :class:`RenderObject` (ids are the object ids); the camera and the LiDAR
    both see these."""
    objects = []
    shared: dict[tuple, np.ndarray] = {}  # (class, colour) -> texture of the objects in their own colour
    for o in world.objects:
        cls = MaterialClass(o.texture)
        if o.image is not None:  # the mesh's own texture on its own UVs
            objects.append(RenderObject(o.object_id, o.visual_mesh_local, texture=o.image))
            continue
        mesh = o.visual_mesh_local
        if o.color_rgb is not None:
            # one texture per class and colour, shared (one BSDF for all the city's marble facades)
            key = (cls.value, *o.color_rgb)
            if key not in shared:
                tag = int.from_bytes(np.asarray(o.color_rgb, dtype=np.float64).tobytes()[:8], "little")
                shared[key] = tint(make_texture(cls, np.random.default_rng([seed, _TEXTURE_TAG, tag])), o.color_rgb)
            tex = shared[key]
            # a file's UVs belong to its own texture, not to a procedural tile
            mesh = trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, process=False)
        else:
            tex = make_texture(cls, np.random.default_rng([seed, _TEXTURE_TAG, o.object_id]))
        objects.append(RenderObject(o.object_id, mesh, texture=tex, texture_tile_m=TILE_M[cls]))
    return objects


class WorldCamera:
    """Renders the world from the ego's camera mount; object ids are the instance ids."""

    def __init__(self, world, config: CameraConfig, seed: int = 0):
        self.world = world
        self.intrinsics = CameraIntrinsics.from_fov(config.width, config.height, config.hfov_deg)
        self.renderer = CameraRenderer(self.intrinsics, world_render_objects(world, seed), spp=config.spp, seed=seed)
        self._frame = 0

    def render(self, t_s: float, frame_index: int | None = None) -> CameraFrame:
        idx = self._frame if frame_index is None else frame_index
        self._frame = idx + 1
        return self.renderer.render(self.world.T_world_camera(t_s), self.world.poses(t_s), frame_index=idx)
