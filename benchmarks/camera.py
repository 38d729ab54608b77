"""Seconds per 640x480 camera frame (RGB at 4 spp + exact depth/instance pass).

Scene: a textured street with ~10 objects (road, two building blocks, four cars, two people,
a pole); the camera drives forward and the cars move, so every frame updates vertex buffers.
Prints per-frame times split by stage (``poses``: the vertex-buffer update and the BVH rebuild it
triggers; ``depth``: the depth and instance pass; ``rgb``: the RGB pass with its numpy mean over
samples and sRGB encoding, ``post``), then ``camera_s=T`` (the median) as the last line. The figures
go to ``camera[.L].json`` (``benchmarks/_results.py``; ``--label L`` for a before/after on one machine).

    python benchmarks/camera.py [--frames N] [--width W] [--height H] [--spp S] [--label L]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np
import trimesh
from _results import Run, pop_label
from _results import timed as timed_fn

from simtest.camera import TILE_M, CameraIntrinsics, CameraRenderer, MaterialClass, RenderObject, make_texture
from simtest.frames import make_pose, rotation_from_rpy


def street_scene(rng: np.random.Generator) -> tuple[list[RenderObject], dict[int, np.ndarray]]:
    """Objects and their initial poses (T_world_object) of a small textured street."""

    def obj(actor_id, mesh, material):
        cls = MaterialClass(material)
        return RenderObject(actor_id, mesh, texture=make_texture(cls, rng), texture_tile_m=TILE_M[cls])

    objects = [
        obj(0, trimesh.creation.box(extents=[80.0, 16.0, 0.1]), "road"),
        obj(1, trimesh.creation.box(extents=[30.0, 8.0, 12.0]), "facade"),
        obj(2, trimesh.creation.box(extents=[30.0, 8.0, 9.0]), "facade"),
        obj(10, trimesh.creation.box(extents=[4.5, 1.8, 1.5]), "vehicle"),
        obj(11, trimesh.creation.box(extents=[4.2, 1.8, 1.4]), "vehicle"),
        obj(12, trimesh.creation.box(extents=[4.8, 1.9, 1.6]), "vehicle"),
        obj(13, trimesh.creation.box(extents=[4.5, 1.8, 1.5]), "vehicle"),
        obj(20, trimesh.creation.cylinder(radius=0.25, height=1.75, sections=16), "person"),
        obj(21, trimesh.creation.cylinder(radius=0.25, height=1.65, sections=16), "person"),
        obj(30, trimesh.creation.cylinder(radius=0.12, height=6.0, sections=16), "generic"),
    ]
    place = {0: (30, 0, -0.05), 1: (25, 12, 6), 2: (25, -12, 4.5), 10: (15, 2, 0.75), 11: (25, -2, 0.7),
             12: (35, 2, 0.8), 13: (12, -5.5, 0.75), 20: (18, 6, 0.875), 21: (22, -6.5, 0.825), 30: (28, 7, 3)}
    poses = {k: make_pose(np.eye(3), v) for k, v in place.items()}
    return objects, poses


def timed(owner, name: str, clock: dict, key: str) -> None:
    """Wrap ``owner.name`` so that it adds its wall time to ``clock[key]``."""
    setattr(owner, name, timed_fn(getattr(owner, name), clock, key))


def main() -> None:
    args = sys.argv[1:]
    label = pop_label(args)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--spp", type=int, default=4)
    a = ap.parse_args(args)

    import simtest.camera.renderer as renderer_mod

    objects, poses = street_scene(np.random.default_rng(0))
    intr = CameraIntrinsics.from_fov(a.width, a.height, 70.0)
    t0 = time.perf_counter()
    renderer = CameraRenderer(intr, objects, spp=a.spp, seed=0)
    print(f"build: {time.perf_counter() - t0:.3f} s ({len(objects)} objects)")
    clock: dict[str, float] = {}
    timed(renderer.visual, "set_poses", clock, "poses")
    timed(renderer, "_render_depth_id", clock, "depth")
    timed(renderer, "_render_rgb", clock, "rgb")
    timed(renderer_mod, "_linear_to_srgb_u8", clock, "post")
    if hasattr(renderer_mod, "sample_mean"):  # a tree from before it has the mean inline
        timed(renderer_mod, "sample_mean", clock, "post")
    rows = []
    for k in range(a.frames + 1):  # frame 0 compiles the kernels; not counted
        t = 0.1 * k
        frame_poses = dict(poses)
        for aid, v in ((10, 8.0), (11, -6.0), (12, 5.0)):
            p = poses[aid].copy()
            p[0, 3] += v * t
            frame_poses[aid] = p
        cam = make_pose(rotation_from_rpy(0.0, np.radians(2.0), 0.0), [5.0 * t, 0.0, 1.5])
        clock.clear()
        t0 = time.perf_counter()
        f = renderer.render(cam, frame_poses, frame_index=k)
        dt = time.perf_counter() - t0
        ids = np.unique(f.instance_id)
        print(f"frame {k}: {dt:.3f} s (" + " ".join(f"{s}={v:.3f}" for s, v in clock.items()) + "), "
              f"{len(ids) - (ids[0] == -1)} actors visible" + (" (warm-up)" if k == 0 else ""))
        if k:
            rows.append(dict(clock, total=dt))
    med = {s: statistics.median(r.get(s, 0.0) for r in rows) for s in ("poses", "depth", "rgb", "post", "total")}
    print("median s: " + " ".join(f"{s}={v:.3f}" for s, v in med.items()))
    Run("camera", label).write({"camera_s": med["total"]}, med, frames=a.frames, width=a.width,
                                      height=a.height, spp=a.spp)
    print(f"camera_s={med['total']:.3f}")


if __name__ == "__main__":
    main()
