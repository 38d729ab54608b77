"""Seconds per radar frame on a scene, split by stage (median over frames).

    python benchmarks/radar_frame.py [scene.toml] [frames] [rays|scatterers]

The third argument overrides the scene's ``[solver] diffuse_model``.

The first frame (Dr.Jit kernel compilation) is reported apart and left out of the medians.
Last line: ``synthesis_over_paths=R total_s=T`` (goal on a 2-core CPU: R <= 0.25, T <= 3).
"""

from __future__ import annotations

import statistics
import sys
import time

from simtest.radar.simulator import RadarSimulator, frame_rng
from simtest.scenario import load_scene
from simtest.world.radio_scene import RadioScene


def main() -> None:
    scene = sys.argv[1] if len(sys.argv) > 1 else "scenes/street_canyon.toml"
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 6
    sc = load_scene(scene)
    if len(sys.argv) > 3:
        from dataclasses import replace

        from simtest.scenario.loader import DiffuseModel

        sc = replace(sc, solver=replace(sc.solver, diffuse_model=DiffuseModel(sys.argv[3])))
    print(f"diffuse_model={sc.solver.diffuse_model.value}")
    t0 = time.perf_counter()
    world = RadioScene(sc)
    print(f"scene build: {time.perf_counter() - t0:.2f} s ({len(sc.objects)} objects)")
    sim = RadarSimulator(sc.radar.preset)
    rows = []
    for i in range(n + 1):
        t = sc.frames.start_s + i * sc.frames.period_s
        t0 = time.perf_counter()
        f = sim(world, t, frame_rng(sc.seed, i))
        total = time.perf_counter() - t0
        row = dict(f.timings_s, total=total, n_paths=len(f.paths.range_m))
        tag = "warm-up" if i == 0 else f"frame {i}"
        print(f"{tag:>8}: " + " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                       for k, v in row.items()))
        if i:
            rows.append(row)
    med = {k: statistics.median(r[k] for r in rows) for k in ("paths", "synthesis", "fft", "truth", "total")}
    print("median s: " + " ".join(f"{k}={v:.3f}" for k, v in med.items()))
    print(f"synthesis_over_paths={med['synthesis'] / med['paths']:.3f} total_s={med['total']:.3f}")


if __name__ == "__main__":
    main()
