"""Seconds per radar frame on a scene, split by stage (median over frames).

    python benchmarks/radar_frame.py [scene.toml] [frames] [rays|scatterers] [--preset NAME] [--frozen] [--migration]
        [--threads N] [--label L]

The third argument overrides the scene's ``[solver] diffuse_model``; ``--preset`` the radar
preset (e.g. ``awr2243_cascade``); ``--frozen`` turns ``[solver] micro_doppler``
and ``intra_frame_motion`` off (Sionna's Doppler of object centres, delays frozen in the frame:
the earlier model), ``--migration`` turns ``intra_frame_motion`` on (range migration), for a
before/after on one machine. ``--threads N`` sets ``SIMTEST_THREADS`` (the synthesis NUFFT's
threads; default: the cores this process may use, :func:`simtest.radar.synthesis.synthesis_threads`).

``synthesis`` is the ADC cube up to the hardware's output: the paths' NUFFT (``nufft``), the
thermal noise (``noise``) and the hardware chain (``hardware``), each timed around its call.
With more than one thread the truth and the thermal noise run beside the NUFFT on threads of their
own (:meth:`simtest.radar.simulator.RadarSimulator.from_paths`): ``truth`` and ``noise`` are then their
own run times, which overlap ``synthesis`` and ``fft``, and ``total`` is less than the stages' sum.
The first frame (Dr.Jit kernel compilation) is reported apart and left out of the medians.
Last line: ``nufft_s=N synthesis_s=S synthesis_over_paths=R total_s=T`` (goals on this 2-core CPU,
``street_canyon``: with ``--preset awr2243_cascade`` N <= 0.3, S <= 0.45, T <= 1.2; ``default`` T <= 0.75).
The figures go to ``benchmarks/results/radar_frame_SCENE_PRESET[.L].json`` (``benchmarks/_results.py``).
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

from _results import Run, pop_label, timed

STAGES = ("paths", "nufft", "noise", "hardware", "synthesis", "fft", "truth", "total")


def main() -> None:
    from dataclasses import replace

    args = sys.argv[1:]
    if {"-h", "--help"} & set(args):
        print(__doc__)
        return
    label = pop_label(args)
    if "--threads" in args:
        i = args.index("--threads")
        os.environ["SIMTEST_THREADS"] = args[i + 1]
        del args[i:i + 2]
    import simtest.radar.simulator as simulator
    from simtest.radar.simulator import RadarSimulator, frame_rng
    from simtest.scenario import load_scene
    from simtest.world.radio_scene import RadioScene

    # the three parts of the simulator's `synthesis` stage, timed where it calls them
    clock: dict[str, float] = {}
    for fn, key in (("synthesize_adc", "nufft"), ("thermal_noise", "noise"), ("apply_hardware", "hardware")):
        setattr(simulator, fn, timed(getattr(simulator, fn), clock, key))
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
    run = Run(f"radar_frame_{Path(scene).stem}_{sc.radar.preset.name}", label)
    print(f"diffuse_model={sc.solver.diffuse_model.value} preset={sc.radar.preset.name} "
          f"micro_doppler={sc.solver.micro_doppler} intra_frame_motion={sc.solver.intra_frame_motion}")
    t0 = time.perf_counter()
    world = RadioScene(sc)
    print(f"scene build: {time.perf_counter() - t0:.2f} s ({len(sc.objects)} objects)")
    sim = RadarSimulator(sc.radar.preset)
    rows = []
    for i in range(n + 1):
        t = sc.frames.start_s + i * sc.frames.period_s
        clock.clear()
        t0 = time.perf_counter()
        f = sim(world, t, frame_rng(sc.seed, i))
        total = time.perf_counter() - t0
        row = dict(f.timings_s, **clock, total=total, n_paths=len(f.paths.range_m))
        row = {k: row[k] for k in (*STAGES, "n_paths") if k in row}
        tag = "warm-up" if i == 0 else f"frame {i}"
        print(f"{tag:>8}: " + " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                       for k, v in row.items()))
        if i:
            rows.append(row)
    med = {k: statistics.median(r[k] for r in rows) for k in STAGES}
    print("median s: " + " ".join(f"{k}={v:.3f}" for k, v in med.items()))
    import simtest.radar.synthesis as synthesis

    threads = getattr(synthesis, "synthesis_threads", lambda: 1)()  # 1: a tree from before the setting
    figures = {"nufft_s": med["nufft"], "synthesis_s": med["synthesis"],
               "synthesis_over_paths": med["synthesis"] / med["paths"], "total_s": med["total"]}
    path = run.write(figures, med, frames=n, threads=threads, preset=sc.radar.preset.name, scene=scene,
                     n_paths=statistics.median(r["n_paths"] for r in rows))
    print(f"nufft threads {threads}; figures written to {path}")
    print(" ".join(f"{k}={v:.3f}" for k, v in figures.items()))


if __name__ == "__main__":
    main()
