"""What city scale costs: seconds per radar and camera frame on a city scene against street_canyon.

    python benchmarks/city.py [--city scenes/city_munich.toml] [--canyon scenes/street_canyon.toml]
                              [--frames N]

For each scene: objects, triangles, scene build time, then per frame the radar's paths and
seconds (the whole ``RadarSimulator`` call: ray tracing, synthesis, FFTs, truth) and, for the
city, the camera's seconds at its configured size (RGB at its spp plus the exact depth and
instance pass), each frame followed by one of ``benchmarks/camera.py``'s ten-object street, so
the two see the same machine load. The first frame of each (Dr.Jit kernel compilation) is reported apart and left
out of the medians. Frames are the scene's own, from its first frame time on. Last line:
``city_radar_s=X city_camera_s=Y canyon_radar_s=Z`` (medians; camera budget: <= 1 s at 640 x 480).
"""

from __future__ import annotations

import argparse
import statistics
import time


def _radar(scene: str, frames: int) -> tuple[dict, object, object]:
    from simtest.radar.simulator import RadarSimulator, frame_rng
    from simtest.scenario import load_scene
    from simtest.world.model import build_world
    from simtest.world.radio_scene import RadioScene

    t0 = time.perf_counter()
    sc = load_scene(scene)
    load_s = time.perf_counter() - t0
    world = build_world(sc)
    t0 = time.perf_counter()
    radio = RadioScene(sc, world)
    build_s = time.perf_counter() - t0
    tris = sum(len(o.radio.mesh_local.faces) for o in world.objects)
    print(f"{sc.name}: {len(world.objects)} objects, {tris} triangles, {sc.solver.samples_per_src} rays, "
          f"depth {sc.solver.max_depth}; load {load_s:.2f} s, radio scene {build_s:.2f} s")
    sim = RadarSimulator(sc.radar.preset)
    rows = []
    for i in range(frames + 1):
        t = sc.frames.start_s + i * sc.frames.period_s
        t0 = time.perf_counter()
        f = sim(radio, t, frame_rng(sc.seed, i))
        row = {"s": time.perf_counter() - t0, "paths": len(f.paths.range_m)}
        print(f"  radar {'warm-up' if i == 0 else f'frame {i}':>8}: {row['s']:.2f} s, {row['paths']} paths "
              f"(" + " ".join(f"{k}={v:.2f}" for k, v in f.timings_s.items()) + ")")
        if i:
            rows.append(row)
    med = {"radar_s": statistics.median(r["s"] for r in rows), "paths": statistics.median(r["paths"] for r in rows),
           "triangles": tris, "objects": len(world.objects)}
    return med, sc, world


def _street_renderer(width: int, height: int, spp: int):
    """benchmarks/camera.py's ten-object street: (renderer, poses at frame k) as a same-load reference."""
    import importlib.util
    from pathlib import Path

    import numpy as np

    from simtest.camera import CameraIntrinsics, CameraRenderer
    from simtest.frames import make_pose, rotation_from_rpy

    spec = importlib.util.spec_from_file_location("camera_bench", Path(__file__).with_name("camera.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    objects, poses = mod.street_scene(np.random.default_rng(0))
    renderer = CameraRenderer(CameraIntrinsics.from_fov(width, height, 70.0), objects, spp=spp, seed=0)

    def frame(k: int):
        t = 0.1 * k
        moved = dict(poses)
        for aid, v in ((10, 8.0), (11, -6.0), (12, 5.0)):
            moved[aid] = poses[aid].copy()
            moved[aid][0, 3] += v * t
        cam = make_pose(rotation_from_rpy(0.0, np.radians(2.0), 0.0), [5.0 * t, 0.0, 1.5])
        return renderer.render(cam, moved, frame_index=k)

    return frame


def _camera(sc, world, frames: int) -> tuple[float, float]:
    """Median seconds per frame of the city camera and of the street reference, frames interleaved."""
    from simtest.camera.render_world import WorldCamera

    t0 = time.perf_counter()
    cam = WorldCamera(world, sc.camera, seed=sc.seed)
    print(f"  camera {sc.camera.width} x {sc.camera.height}, {sc.camera.spp} spp: build "
          f"{time.perf_counter() - t0:.2f} s")
    street = _street_renderer(sc.camera.width, sc.camera.height, sc.camera.spp)
    times, ref = [], []
    for i in range(frames + 1):
        t = sc.frames.start_s + i / sc.camera.rate_hz
        t0 = time.perf_counter()
        cam.render(t, frame_index=i)
        s = time.perf_counter() - t0
        t0 = time.perf_counter()
        street(i)
        s_ref = time.perf_counter() - t0
        print(f"  camera {'warm-up' if i == 0 else f'frame {i}':>8}: {s:.2f} s (street reference {s_ref:.2f} s)")
        if i:
            times.append(s)
            ref.append(s_ref)
    return statistics.median(times), statistics.median(ref)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--city", default="scenes/city_munich.toml")
    ap.add_argument("--canyon", default="scenes/street_canyon.toml")
    ap.add_argument("--frames", type=int, default=3, help="timed frames per scene (after one warm-up)")
    args = ap.parse_args()
    city, sc, world = _radar(args.city, args.frames)
    city_cam, street_cam = _camera(sc, world, args.frames) if sc.camera is not None else (float("nan"),) * 2
    del sc, world
    canyon, _, _ = _radar(args.canyon, args.frames)
    for name, m in (("city", city), ("canyon", canyon)):
        print(f"{name}: {m['objects']} objects, {m['triangles']} triangles, median {m['paths']:.0f} paths, "
              f"radar {m['radar_s']:.2f} s/frame")
    print(f"camera: city {city_cam:.2f} s/frame, benchmarks/camera.py's street {street_cam:.2f} s/frame "
          "in the same run")
    print(f"city_radar_s={city['radar_s']:.2f} city_camera_s={city_cam:.2f} canyon_radar_s={canyon['radar_s']:.2f}")


if __name__ == "__main__":
    main()
