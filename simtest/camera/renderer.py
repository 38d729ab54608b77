"""Mitsuba camera renderer: RGB, depth and an exact instance-id image per frame.

One Mitsuba scene holds the meshes (each with a diffuse BSDF, textured through a ``bitmap``
on UV coordinates); it is built once (:class:`VisualScene`, which the LiDAR casts its rays into
too). Camera rays are generated here from
:class:`~simtest.camera.intrinsics.CameraIntrinsics`, so the images follow its pixel
convention exactly (centres at integer ``(u, v)``, any ``fx``, ``fy``, ``cx``, ``cy``), and
every frame makes two passes:

* **Depth and instance id** -- one ray through each pixel centre,
  ``Scene.ray_intersect_preliminary``; nothing is sampled or filtered, so each pixel is
  exactly one surface. The hit shape pointer is mapped back to its ``actor_id`` through the
  shape's registry index (checked by test). Depth is ``z`` in ``camera_cv`` [m]; where no
  surface is hit the depth is ``+inf`` and the id is :data:`BACKGROUND_ID` (-1).
* **RGB** -- ``spp`` rays per pixel at seeded stratified sub-pixel positions (a box filter:
  each sample counts only for its own pixel, and samples are averaged in a fixed order, so
  the result is bit-for-bit reproducible). Each hit is shaded as a Lambertian surface,
  albedo from ``BSDF.eval_diffuse_reflectance`` (the texture), under a directional sun with
  an exact shadow ray (``Scene.ray_test``) plus a uniform sky of constant radiance, whose
  irradiance is integrated in closed form over the sky and a grey ground hemisphere.
  Rays that miss show the sky's colour.

  The sky term deliberately ignores occlusion: Mitsuba's ``constant`` emitter, sampled at
  4 spp, makes every partly occluded surface (a facade facing a street, the road under a
  car) a field of binary speckle that corner trackers lock onto. The closed form is exact
  for an unoccluded surface and noise-free everywhere, so the only per-sample variation is
  anti-aliasing at edges and in texture detail.

Moving objects: each object's vertex buffer is written as ``T_world_object @ local
vertices`` through ``mi.traverse`` (a scene-parameter update; Mitsuba rebuilds the BVH),
only for actors whose pose changed. The scene itself is never rebuilt.

Variants: this renderer uses ``llvm_ad_rgb`` while the radar uses
``llvm_ad_mono_polarized`` in the same process. Mitsuba keeps objects of one variant alive
across ``set_variant`` calls, but they can only be used while their variant is active
(calls fail with a type error otherwise). So every public method here activates
``llvm_ad_rgb`` on entry and restores the previous variant on exit: a radar scene built
before or after a camera renderer keeps working, in any order (tested).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import trimesh

from simtest.camera.intrinsics import CameraIntrinsics, T_camera_cv
from simtest.llvm import import_mitsuba

VARIANT = "llvm_ad_rgb"
BACKGROUND_ID = -1


@contextmanager
def mitsuba_variant(variant: str = VARIANT) -> Iterator[object]:
    """Activate ``variant`` for the duration of the block, then restore the previous one; yields ``mitsuba``."""
    previous = sys.modules["mitsuba"].variant() if "mitsuba" in sys.modules else None
    mi = import_mitsuba(variant)
    try:
        yield mi
    finally:
        if previous is not None and previous != mi.variant():
            mi.set_variant(previous)


@dataclass(frozen=True, eq=False)
class RenderObject:
    """One mesh to render, belonging to actor ``actor_id``.

    Several objects may share an ``actor_id`` (an actor made of parts); they move together.

    Attributes:
        actor_id: id written into the instance image (>= 0).
        mesh: triangle mesh in the object's local frame [m]; ``T_world_object @ v`` places it.
            If it carries per-vertex UVs (``mesh.visual.uv``) they are used; otherwise UVs come
            from a box projection in the local frame, ``uv = coordinate_m / texture_tile_m``.
        texture: uint8 sRGB image [H, W, 3] repeated over the surface, or None.
        color: diffuse reflectance (linear RGB in [0, 1]) used when ``texture`` is None;
            mid grey when both are None.
        texture_tile_m: metres of surface covered by one repeat of the texture.
    """

    actor_id: int
    mesh: trimesh.Trimesh
    texture: np.ndarray | None = None
    color: tuple[float, float, float] | None = None
    texture_tile_m: float = 2.0


@dataclass(frozen=True)
class Lighting:
    """Sun and sky (linear RGB radiometry; the image is ``clip(radiance)`` encoded as sRGB).

    Attributes:
        sky_rgb: radiance of the uniform sky; its colour in the image and the ambient light.
        sun_direction_world: direction the sunlight travels, in ``world`` (need not be unit).
        sun_irradiance: irradiance of the sun on a surface facing it (per channel).
        ground_albedo: reflectance of the lower hemisphere that bounces sky light onto
            surfaces facing down or sideways.
    """

    sky_rgb: tuple[float, float, float] = (0.45, 0.55, 0.70)
    sun_direction_world: tuple[float, float, float] = (0.4, 0.3, -0.85)
    sun_irradiance: float = 2.5
    ground_albedo: float = 0.25


@dataclass(frozen=True)
class CameraFrame:
    """One rendered frame.

    Attributes:
        rgb: uint8 [H, W, 3], sRGB.
        depth_m: float32 [H, W], ``camera_cv`` z of the surface seen through each pixel centre
            [m]; ``+inf`` where nothing is hit.
        instance_id: int32 [H, W], actor id seen through each pixel centre;
            :data:`BACKGROUND_ID` (-1) for sky.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    instance_id: np.ndarray


@dataclass
class _Part:
    actor_id: int
    key: str  # Mitsuba parameter key of the vertex buffer
    local_vertices: np.ndarray  # [V, 3] float64, object frame
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))


def mesh_uv(mesh: trimesh.Trimesh, tile_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render buffers of ``mesh``: vertices [V, 3] (local, m), faces [F, 3] and UVs [V, 2].

    Uses the mesh's own UVs when it has one per vertex; otherwise every face gets its own
    three vertices, projected onto the local coordinate plane most facing its normal
    (u to the right and v up as seen from outside), divided by ``tile_m``.
    """
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    uv = getattr(getattr(mesh, "visual", None), "uv", None)
    if uv is not None and len(uv) == len(verts):
        return verts, faces, np.asarray(uv, dtype=np.float64)
    n = np.asarray(mesh.face_normals, dtype=np.float64)
    axis = np.argmax(np.abs(n), axis=1)
    sign = np.where(n[np.arange(len(n)), axis] >= 0, 1.0, -1.0)[:, None]
    p = verts[faces]  # [F, 3, 3]
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    u = np.where((axis == 0)[:, None], sign * y, np.where((axis == 1)[:, None], -sign * x, x))
    v = np.where((axis == 2)[:, None], sign * y, z)
    uv = np.stack([u, v], axis=-1).reshape(-1, 2) / tile_m
    return p.reshape(-1, 3), np.arange(3 * len(faces)).reshape(-1, 3), uv


def sample_mean(x: np.ndarray) -> np.ndarray:
    """Mean over the last axis (the samples of a pixel) in float64: ``x.mean(axis=-1, dtype=np.float64)``, bit for bit.

    numpy sums fewer than 8 values one after the other (its pairwise sum starts at 8), so for
    those the sum is built the same way from strided slices, without its casting reduction
    (2-4x faster for 4 spp at 640x480); 8 or more go to numpy.
    """
    n = x.shape[-1]
    if n >= 8:
        return x.mean(axis=-1, dtype=np.float64)
    out = x[..., 0].astype(np.float64)
    for i in range(1, n):
        out += x[..., i]
    out /= n
    return out


def _srgb_to_linear(img_u8: np.ndarray) -> np.ndarray:
    c = img_u8.astype(np.float32) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


SRGB_BLOCK = 1 << 16  # values per block of the sRGB encoding (rows of the image, shared over the threads)


def _srgb_u8(img: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(img, dtype=np.float64), 0.0, 1.0)
    c = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    return np.round(c * 255.0).astype(np.uint8)


def _linear_to_srgb_u8(img: np.ndarray) -> np.ndarray:
    """Linear radiance [H, W, 3] -> sRGB uint8, clipped to [0, 1]; in blocks of rows over
    :func:`~simtest.radar.threads.synthesis_threads` threads (elementwise: the same bytes at any count)."""
    from simtest.radar.threads import in_blocks

    img = np.asarray(img)
    out = np.empty(img.shape, np.uint8)
    row = max(1, img[:1].size)

    def rows(i: int, j: int) -> None:
        out[i:j] = _srgb_u8(img[i:j])

    in_blocks(rows, len(img), max(1, SRGB_BLOCK // row))
    return out


class VisualScene:
    """The Mitsuba scene of a set of :class:`RenderObject` (every sensor that casts visual rays shares it).

    One mesh per object, each with a diffuse BSDF textured through a ``bitmap`` on UV coordinates;
    objects that share a texture array (or a colour) share one BSDF. Built once with the
    ``llvm_ad_rgb`` variant; actors are moved by :meth:`set_poses` (a vertex-buffer update, the BVH
    is rebuilt by Mitsuba), and a hit shape maps back to its actor id by :meth:`actor_of`.
    """

    def __init__(self, objects: Sequence[RenderObject]):
        self.actor_ids = sorted({o.actor_id for o in objects})
        with mitsuba_variant() as mi:
            import drjit as dr

            self._parts: list[_Part] = []
            shapes: dict[str, object] = {}
            # objects that share a texture array (or a colour) share one BSDF: a surface
            # interaction dispatches over the distinct BSDFs, so a city of hundreds of
            # buildings in a few textures shades as fast as a street
            bsdfs: dict[object, object] = {}
            for i, obj in enumerate(objects):
                name = f"obj{i}"
                verts, faces, uv = mesh_uv(obj.mesh, obj.texture_tile_m)
                mesh = mi.Mesh(name, vertex_count=len(verts), face_count=len(faces), has_vertex_normals=False,
                               has_vertex_texcoords=True)
                key = ("tex", id(obj.texture)) if obj.texture is not None else ("rgb", obj.color)
                if key not in bsdfs:
                    bsdfs[key] = self._bsdf(mi, obj)
                mesh.set_bsdf(bsdfs[key])
                p = mi.traverse(mesh)
                v = verts.astype(np.float32)
                f = faces.astype(np.uint32)
                uv32 = uv.astype(np.float32)
                p["vertex_positions"] = dr.ravel(mi.Point3f(v[:, 0], v[:, 1], v[:, 2]))
                p["faces"] = dr.ravel(mi.Vector3u(f[:, 0], f[:, 1], f[:, 2]))
                p["vertex_texcoords"] = dr.ravel(mi.Point2f(uv32[:, 0], uv32[:, 1]))
                p.update()
                shapes[name] = mesh
                self._parts.append(_Part(obj.actor_id, f"{name}.vertex_positions", verts))
            self.scene = mi.load_dict({"type": "scene", **shapes})
            self._params = mi.traverse(self.scene)
            # A ShapePtr holds the shape's registry index; map that index to our actor id.
            reg = np.asarray(dr.reinterpret_array(mi.UInt32, self.scene.shapes_dr()), dtype=np.int64)
            self._registry_to_actor = np.full(int(reg.max(initial=0)) + 1, BACKGROUND_ID, dtype=np.int32)
            for r, shape in zip(reg, self.scene.shapes(), strict=True):
                self._registry_to_actor[r] = self._parts[int(shape.id().removeprefix("obj"))].actor_id

    def actor_of(self, registry: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Actor ids [N] int32 of hit shapes: ``registry`` the shape pointers reinterpreted as uint32 [N],
        ``valid`` [N] bool whether the ray hit; :data:`BACKGROUND_ID` where it did not."""
        reg = np.where(valid, np.asarray(registry, dtype=np.int64), 0)
        return np.where(valid, self._registry_to_actor[reg], BACKGROUND_ID).astype(np.int32)

    @staticmethod
    def _bsdf(mi, obj: RenderObject):
        if obj.texture is not None:
            refl = {"type": "bitmap", "bitmap": mi.Bitmap(_srgb_to_linear(obj.texture)), "raw": True,
                    "filter_type": "bilinear", "wrap_mode": "repeat"}
        else:
            rgb = obj.color if obj.color is not None else (0.5, 0.5, 0.5)
            refl = {"type": "rgb", "value": [float(c) for c in rgb]}
        return mi.load_dict({"type": "diffuse", "reflectance": refl})

    def set_poses(self, poses: Mapping[int, np.ndarray]) -> None:
        """Place the actors: actor id -> T_world_object [4, 4]; actors left out keep their last pose.

        Call with this scene's variant active (:func:`mitsuba_variant`).
        """
        import drjit as dr

        mi = sys.modules["mitsuba"]
        unknown = set(poses) - set(self.actor_ids)
        if unknown:
            raise ValueError(f"poses given for unknown actor ids {sorted(unknown)}; known: {self.actor_ids}")
        changed = False
        for part in self._parts:
            T = poses.get(part.actor_id)
            if T is None:
                continue
            T = np.asarray(T, dtype=np.float64)
            if T.shape != (4, 4):
                raise ValueError(f"pose of actor {part.actor_id} must be [4, 4], got {T.shape}")
            if np.array_equal(T, part.pose):
                continue
            v = (part.local_vertices @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
            self._params[part.key] = dr.ravel(mi.Point3f(v[:, 0], v[:, 1], v[:, 2]))
            part.pose = T.copy()
            changed = True
        if changed:
            self._params.update()


class CameraRenderer:
    """Renders :class:`CameraFrame`s of a fixed set of objects seen from a moving camera.

    Args:
        intrinsics: pinhole intrinsics; see :mod:`simtest.camera.intrinsics`.
        objects: meshes to render; see :class:`RenderObject`.
        spp: RGB samples per pixel.
        seed: base seed of the RGB sub-pixel positions; with ``frame_index`` it fixes them,
            so the same inputs give identical arrays.
        lighting: sun and sky; defaults to ``Lighting()``.
    """

    def __init__(self, intrinsics: CameraIntrinsics, objects: Sequence[RenderObject], spp: int = 4, seed: int = 0,
                 lighting: Lighting | None = None):
        if spp < 1:
            raise ValueError(f"spp must be >= 1, got {spp}")
        for obj in objects:
            if obj.actor_id < 0:
                raise ValueError(f"actor_id must be >= 0 (-1 is the background), got {obj.actor_id}")
            if obj.texture is not None and (obj.texture.dtype != np.uint8 or obj.texture.ndim != 3
                                            or obj.texture.shape[2] != 3):
                raise ValueError(f"texture of actor {obj.actor_id} must be uint8 [H, W, 3], "
                                 f"got {obj.texture.dtype} {obj.texture.shape}")
            if len(obj.mesh.faces) == 0:
                raise ValueError(f"mesh of actor {obj.actor_id} has no faces")
            if not obj.texture_tile_m > 0:
                raise ValueError(f"texture_tile_m of actor {obj.actor_id} must be > 0, got {obj.texture_tile_m}")
        self.intrinsics = intrinsics
        self.spp = int(spp)
        self.seed = int(seed)
        self.lighting = lighting or Lighting()
        self.visual = VisualScene(objects)
        self.actor_ids = self.visual.actor_ids
        self._scene = self.visual.scene

    # --- per frame -----------------------------------------------------------------------

    def render(self, T_world_camera: np.ndarray, poses: Mapping[int, np.ndarray] | None = None,
               frame_index: int = 0) -> CameraFrame:
        """Render one frame.

        Args:
            T_world_camera: [4, 4] pose of the camera body frame (x forward, y left, z up).
            poses: actor id -> T_world_object [4, 4]. Actors left out keep their last pose
                (identity before the first one is given).
            frame_index: with the renderer's seed, selects the RGB sub-pixel positions; pass
                the frame number so consecutive frames are sampled independently.

        Returns:
            :class:`CameraFrame` with rgb [H, W, 3] uint8, depth_m [H, W] float32 (camera_cv z,
            +inf on sky) and instance_id [H, W] int32 (-1 on sky).
        """
        T_world_camera = np.asarray(T_world_camera, dtype=np.float64)
        if T_world_camera.shape != (4, 4):
            raise ValueError(f"T_world_camera must be [4, 4], got {T_world_camera.shape}")
        T_world_cv = T_world_camera @ T_camera_cv
        with mitsuba_variant() as mi:
            self.visual.set_poses(poses or {})
            depth, ids = self._render_depth_id(mi, T_world_cv)
            rgb = self._render_rgb(mi, T_world_cv, frame_index)
        return CameraFrame(rgb=rgb, depth_m=depth, instance_id=ids)

    def _rays(self, mi, T_world_cv: np.ndarray, spp: int, rng_seed: int | None):
        """Camera rays for every pixel, ``spp`` per pixel, lanes ordered (pixel, sample); and |d_cv| for z = 1.

        With ``rng_seed`` None each ray passes through its pixel centre; otherwise through a
        stratified (when ``spp`` is a square) or uniform random point of the pixel, drawn by
        a PCG32 stream per lane from ``rng_seed``.
        """
        import drjit as dr

        k = self.intrinsics
        lane = dr.arange(mi.UInt32, k.width * k.height * spp)
        pixel = lane // spp
        u = mi.Float(pixel % k.width)
        v = mi.Float(pixel // k.width)
        if rng_seed is not None:
            rng = mi.PCG32(size=dr.width(lane), initstate=dr.opaque(mi.UInt64, rng_seed), initseq=lane)
            du, dv = rng.next_float32(), rng.next_float32()
            n = math.isqrt(spp)
            if n * n == spp:
                s = lane % spp
                du = (mi.Float(s % n) + du) / n
                dv = (mi.Float(s // n) + dv) / n
            u += du - 0.5
            v += dv - 0.5
        d_cv = mi.Vector3f((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0)
        norm = dr.norm(d_cv)
        # the pose enters as opaque variables, not literals: one compiled kernel serves every frame
        R = [[dr.opaque(mi.Float, float(T_world_cv[i, j])) for j in range(3)] for i in range(3)]
        d_w = mi.Vector3f(*(R[i][0] * d_cv.x + R[i][1] * d_cv.y + R[i][2] * d_cv.z for i in range(3)))
        origin = mi.Point3f(*(dr.opaque(mi.Float, float(c)) for c in T_world_cv[:3, 3]))
        return mi.Ray3f(origin, d_w / norm), norm

    def _render_depth_id(self, mi, T_world_cv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import drjit as dr

        k = self.intrinsics
        ray, norm = self._rays(mi, T_world_cv, 1, None)
        pi = self._scene.ray_intersect_preliminary(ray, coherent=True)
        hit = pi.is_valid()
        z = dr.select(hit, pi.t / norm, dr.inf)
        reg = dr.select(hit, dr.reinterpret_array(mi.UInt32, pi.shape), 0)
        dr.eval(z, reg, hit)
        valid = np.asarray(hit, dtype=bool)
        depth = np.asarray(z, dtype=np.float32)
        reg = np.asarray(reg, dtype=np.int64)
        ids = self.visual.actor_of(reg, valid)
        return depth.reshape(k.height, k.width), ids.reshape(k.height, k.width)

    def _render_rgb(self, mi, T_world_cv: np.ndarray, frame_index: int) -> np.ndarray:
        import drjit as dr

        k, lt, spp = self.intrinsics, self.lighting, self.spp
        ray, _ = self._rays(mi, T_world_cv, spp, self._frame_seed(frame_index))
        si = self._scene.ray_intersect(ray)
        valid = si.is_valid()
        albedo = si.bsdf().eval_diffuse_reflectance(si, valid)
        n = dr.select(dr.dot(si.n, ray.d) > 0, -si.n, si.n)  # shade both sides of thin surfaces
        sun = np.asarray(lt.sun_direction_world, dtype=np.float64)
        to_sun = -sun / np.linalg.norm(sun)
        to_sun_v = mi.Vector3f(*(float(c) for c in to_sun))
        cos_sun = dr.maximum(dr.dot(n, to_sun_v), 0.0)
        lit = valid & (cos_sun > 0)
        shadowed = self._scene.ray_test(si.spawn_ray(to_sun_v), lit)
        e_sun = dr.select(lit & ~shadowed, cos_sun * (lt.sun_irradiance / math.pi), 0.0)
        # Irradiance / pi from a uniform sky over the upper hemisphere and a ground of albedo
        # rho lit by that sky below: L_sky * ((1 + n_z) / 2 + rho (1 - n_z) / 2).
        sky_w = 0.5 * (1.0 + n.z) + lt.ground_albedo * 0.5 * (1.0 - n.z)
        shade = mi.Color3f(e_sun) + mi.Color3f(*(float(c) for c in lt.sky_rgb)) * sky_w
        rad = dr.select(valid, albedo * shade, mi.Color3f(*(float(c) for c in lt.sky_rgb)))
        # Dr.Jit gives [3, H * W * spp]; the mean over samples runs in numpy, in a fixed order.
        rad = np.asarray(rad, dtype=np.float32).reshape(3, k.height, k.width, spp)
        return _linear_to_srgb_u8(sample_mean(rad).transpose(1, 2, 0))

    def _frame_seed(self, frame_index: int) -> int:
        return int(np.random.SeedSequence([self.seed, int(frame_index)]).generate_state(1, dtype=np.uint64)[0])
