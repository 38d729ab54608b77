"""Seconds per radar frame on a scene, split by stage (median over frames).

    python benchmarks/radar_frame.py [scene.toml] [frames] [rays|scatterers] [--preset NAME] [--frozen] [--migration]

The third argument overrides the scene's ``[solver] diffuse_model``; ``--preset`` the radar
preset (e.g. ``cascade``, goal <= 3 s a frame); ``--frozen`` turns ``[solver] micro_doppler``
and ``intra_frame_motion`` off (Sionna's Doppler of object centres, delays frozen in the frame:
the earlier model), ``--migration`` turns ``intra_frame_motion`` on (range migration), for a
before/after on one machine.

The first frame (Dr.Jit kernel compilation) is reported apart and left out of the medians.
Last line: ``synthesis_over_paths=R total_s=T`` (goals on a 2-core CPU: R <= 0.25, T <= 1.5 on
``street_canyon``; T <= 3 with ``--preset cascade``).
"""

from __future__ import annotations

import statistics
import sys
import time

from simtest.radar.simulator import RadarSimulator, frame_rng
from simtest.scenario import load_scene
from simtest.world.radio_scene import RadioScene


def main() -> None:
    from dataclasses import replace

    args = sys.argv[1:]
    if {"-h", "--help"} & set(args):
        print(__doc__)
        return
    preset = None
    if "--preset" in args:
        i = args.index("--preset")
        preset = args[i + 1]
        del args[i:i + 2]
    frozen = "--frozen" in args
    migration = "--migration" in args
    args = [a for a in args if a not in ("--frozen", "--migration")]
    scene = args[0] if args else "scenes/street_canyon.toml"
    n = int(args[1]) if len(args) > 1 else 6
    sc = load_scene(scene)
    if len(args) > 2:
        from simtest.scenario.loader import DiffuseModel

        sc = replace(sc, solver=replace(sc.solver, diffuse_model=DiffuseModel(args[2])))
    if frozen or migration:
        sc = replace(sc, solver=replace(sc.solver, intra_frame_motion=migration, micro_doppler=not frozen))
    if preset is not None:
        from simtest.radar.presets import load_preset

        sc = replace(sc, radar=replace(sc.radar, preset=load_preset(preset)))
    print(f"diffuse_model={sc.solver.diffuse_model.value} preset={sc.radar.preset.name} "
          f"micro_doppler={sc.solver.micro_doppler} intra_frame_motion={sc.solver.intra_frame_motion}")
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
