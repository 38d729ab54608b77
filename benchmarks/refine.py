"""Median milliseconds per frame of the refinement's defaults, 2 000 points a frame, F = 5.

Run ``python benchmarks/refine.py``; the last line is ``refine_ms=X flow_ms=Y learned_ms=Z``:

* ``refine_ms``: Algorithm 1 (velocity-adaptive counts) and the published percentile rule;
* ``flow_ms``: the scene-flow network's per-frame work in a sequence: ``prepare`` of the new cloud
  (its Doppler RANSAC and subsampling) and ``estimate`` against the previous one;
* ``learned_ms``: the whole default rule of ``mmemp refine`` on one frame
  (:func:`mmemp.refine.evaluate.refine_frame` with the shipped classifier and its feature
  configuration: both counts, expected counts, Doppler evidence with its RANSAC, features,
  predictions, marks).

Wall-clock medians over repeats; the line before the last gives the same medians in CPU time of
this process, which a busy shared machine disturbs less, and the learned rule's parts. Goal:
``learned_ms`` <= 20. One thread (torch, BLAS, OpenMP). The figures go to
``benchmarks/results/refine[.L].json`` (``--label L``).
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np


def _median_ms(fn, repeats: int) -> tuple[float, float]:
    """(wall, CPU) median milliseconds of ``fn()`` over ``repeats`` calls, after one warm-up call."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def _scene(rng: np.random.Generator, F: int, n: int, v_mps: float = 8.0, dt_s: float = 0.1):
    """F frames of n points: static points seen from a radar moving at v_mps along x, a fifth of them
    ghosts with random radial velocities. Returns (clouds, T_rel [F-1, 4, 4] between consecutive
    frames, times [F])."""
    from mmemp.odometry.lie import make_T

    world = rng.uniform(-1, 1, (n, 3)) * [25, 20, 3] + [25, 0, 0]
    clouds = []
    for i in range(F):
        x = world + [v_mps * dt_s * i, 0, 0] + rng.normal(0, 0.05, world.shape)  # radar at -v t, frame i
        ghost = rng.random(n) < 0.2
        x[ghost] = rng.uniform(-1, 1, (int(ghost.sum()), 3)) * [25, 20, 3] + [25, 0, 0]
        u = x / np.linalg.norm(x, axis=1, keepdims=True)
        vr = u @ [v_mps, 0.0, 0.0] + rng.normal(0, 0.1, n)
        vr[ghost] = rng.uniform(-10, 10, int(ghost.sum()))
        clouds.append(SimpleNamespace(xyz_m=x, radial_velocity_mps=vr, snr_db=rng.uniform(5, 30, n)))
    clouds = clouds[::-1]  # oldest first, as a sequence
    # T_p^c maps the previous frame into the current one: the radar moved +v dt along x
    T_rel = np.stack([make_T(np.eye(3), [-v_mps * dt_s, 0, 0]) for _ in range(F - 1)])
    return clouds, T_rel, np.arange(F) * dt_s


def main() -> None:
    import sys

    import torch
    from _results import Run, pop_label
    from threadpoolctl import threadpool_limits

    run = Run("refine", pop_label(sys.argv))
    torch.set_num_threads(1)
    threadpool_limits(limits=1)
    from mmemp.odometry.sceneflow import DEFAULT_WEIGHTS, FlowModel
    from mmemp.refine.classifier import GhostClassifier
    from mmemp.refine.evaluate import refine_frame, window_transforms
    from mmemp.refine.stability import (
        Rule,
        decide,
        doppler_consistency,
        expected_counts,
        naive_stability,
        velocity_adaptive_stability,
    )

    rng = np.random.default_rng(0)
    F, n = 5, 2000
    clouds, T_rel, time_s = _scene(rng, F, n)
    k = F - 1
    xyz = [clouds[k - i].xyz_m for i in range(F)]
    T_i0 = window_transforms(T_rel, k, F)
    dt = time_s[k] - time_s[k - np.arange(F)]

    def refine() -> None:
        r = velocity_adaptive_stability(xyz, T_i0, dt)
        decide(r.counts, Rule.PERCENTILE, 5.0)

    refine_ms = _median_ms(refine, 30)

    model = FlowModel.load() if DEFAULT_WEIGHTS.exists() else FlowModel()
    c0, c1 = clouds[k - 1], clouds[k]
    prev = model.prepare(c0.xyz_m, c0.radial_velocity_mps, c0.snr_db)

    def flow() -> None:
        cur = model.prepare(c1.xyz_m, c1.radial_velocity_mps, c1.snr_db)
        model.estimate(prev, cur, 0.1)

    flow_ms = _median_ms(flow, 15)

    clf = GhostClassifier.load()
    cfg = clf.config.refine_config(Rule.LEARNED, clf.threshold)
    seq = SimpleNamespace(time_s=time_s)
    learned_ms = _median_ms(lambda: refine_frame(seq, clouds, T_rel, k, cfg, None, clf), 15)

    # the learned rule's parts, with its feature configuration
    st = cfg.stability
    res = velocity_adaptive_stability(xyz, T_i0, dt, st)
    feats = refine_frame(seq, clouds, T_rel, k, cfg, None, clf)["features"]
    parts = {
        "adaptive": lambda: velocity_adaptive_stability(xyz, T_i0, dt, st),
        "naive": lambda: naive_stability(xyz, T_i0, cfg.naive_radius_m, include_current=st.include_current),
        "expected": lambda: expected_counts(xyz, T_i0, res.radius_m, angle_sigma_rad=cfg.angle_sigma_rad,
                                            range_sigma_m=cfg.range_sigma_m),
        "doppler": lambda: doppler_consistency(c1.xyz_m, c1.radial_velocity_mps, angle_sigma_rad=cfg.angle_sigma_rad,
                                               doppler_sigma_mps=cfg.doppler_sigma_mps, k=cfg.doppler_k),
        "predict": lambda: clf.predict(feats, cfg),
    }
    part_ms = {name: _median_ms(fn, 15)[1] for name, fn in parts.items()}
    print(f"stability check: F={F}, {n} points a frame; flow network: {model.config.max_points} points a cloud "
          f"(clouds subsampled by SNR); classifier: {len(clf.config.features)} features, "
          f"{clf.model.n_iter_} trees")
    print("learned rule parts (cpu ms): " + " ".join(f"{k}={v:.1f}" for k, v in part_ms.items()))
    print(f"cpu: refine_ms={refine_ms[1]:.1f} flow_ms={flow_ms[1]:.1f} learned_ms={learned_ms[1]:.1f}")
    figures = {"refine_ms": refine_ms[0], "flow_ms": flow_ms[0], "learned_ms": learned_ms[0]}
    cpu = {"cpu_refine_ms": refine_ms[1], "cpu_flow_ms": flow_ms[1], "cpu_learned_ms": learned_ms[1],
           **{f"cpu_{k}_ms": v for k, v in part_ms.items()}}
    print(f"figures written to {run.write(figures, cpu, points=n, frames=F)}")
    print(f"refine_ms={refine_ms[0]:.1f} flow_ms={flow_ms[0]:.1f} learned_ms={learned_ms[0]:.1f}")


if __name__ == "__main__":
    main()
