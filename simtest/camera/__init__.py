"""Camera simulation: pinhole intrinsics, procedural textures and a Mitsuba renderer.

``CameraRenderer(intrinsics, objects).render(T_world_camera, poses)`` turns meshes and poses
into RGB, depth and an exact instance-id image. Importing this package does not load Mitsuba or
Dr.Jit; the renderer loads them when it is constructed.
"""

from simtest.camera.intrinsics import CameraIntrinsics, T_camera_cv
from simtest.camera.renderer import (
    BACKGROUND_ID,
    VARIANT,
    CameraFrame,
    CameraRenderer,
    Lighting,
    RenderObject,
    VisualScene,
    mesh_uv,
    mitsuba_variant,
)
from simtest.camera.textures import TILE_M, MaterialClass, make_texture

__all__ = [
    "BACKGROUND_ID",
    "TILE_M",
    "VARIANT",
    "CameraFrame",
    "CameraIntrinsics",
    "CameraRenderer",
    "Lighting",
    "MaterialClass",
    "RenderObject",
    "T_camera_cv",
    "VisualScene",
    "make_texture",
    "mesh_uv",
    "mitsuba_variant",
]
