"""Median milliseconds per frame: the stability check (F = 5, 2 000 points a frame) and the flow network.

Run ``python benchmarks/refine.py``; the last line is ``refine_ms=X flow_ms=Y``. The line before
gives the whole learned rule per frame (stability and naive counts, expected counts, Doppler
evidence, features and the classifier), ``learned_ms=Z``.
"""

from __future__ import annotations

import time

import numpy as np


def main() -> None:
    from mmemp.odometry.lie import make_T, so3_exp
    from mmemp.odometry.sceneflow import DEFAULT_WEIGHTS, FlowModel
    from mmemp.refine.stability import Rule, decide, velocity_adaptive_stability

    rng = np.random.default_rng(0)
    F, n = 5, 2000
    clouds = [rng.uniform(-1, 1, (n, 3)) * [25, 20, 3] + [25, 0, 0] for _ in range(F)]
    T = np.stack([make_T(so3_exp([0, 0, 0.01 * i]), [-0.8 * i, 0, 0]) for i in range(F)])
    dt = np.arange(F) * 0.1
    ts = []
    for _ in range(30):
        t0 = time.perf_counter()
        r = velocity_adaptive_stability(clouds, T, dt)
        decide(r.counts, Rule.PERCENTILE, 5.0)
        ts.append(time.perf_counter() - t0)
    refine_ms = 1e3 * float(np.median(ts))
    model = FlowModel.load() if DEFAULT_WEIGHTS.exists() else FlowModel()
    snr = rng.uniform(5, 30, n)
    prep = [model.prepare(c, rng.normal(size=n), snr) for c in clouds[:2]]
    fl = []
    for _ in range(15):
        t0 = time.perf_counter()
        model.estimate(prep[0], prep[1], 0.1)
        fl.append(time.perf_counter() - t0)
    flow_ms = 1e3 * float(np.median(fl))
    learned_ms = None
    from mmemp.refine.classifier import DEFAULT_WEIGHTS as CLF_WEIGHTS

    if CLF_WEIGHTS.exists():
        from mmemp.refine.classifier import GhostClassifier, point_features
        from mmemp.refine.stability import doppler_consistency, expected_counts, naive_stability

        clf = GhostClassifier.load()
        u = clouds[0] / np.linalg.norm(clouds[0], axis=1, keepdims=True)
        vr = u @ np.array([8.0, 0.0, 0.0]) + rng.normal(0, 0.1, n)
        lt = []
        for _ in range(15):
            t0 = time.perf_counter()
            r = velocity_adaptive_stability(clouds, T, dt)
            nv = naive_stability(clouds, T, 0.5)
            E = expected_counts(clouds, T, r.radius_m, angle_sigma_rad=0.05, range_sigma_m=0.1)
            dop = doppler_consistency(clouds[0], vr)
            X = point_features(clouds[0], snr, doppler=dop, adaptive=r.counts, naive=nv.counts, expected=E,
                               radius_m=r.radius_m)
            decide(r.counts, Rule.LEARNED, clf.threshold, ghost_probability=clf.predict(X))
            lt.append(time.perf_counter() - t0)
        learned_ms = 1e3 * float(np.median(lt))
    print(f"stability check: F={F}, {n} points a frame; flow network: {model.config.max_points} points a cloud "
          f"(clouds subsampled by SNR)")
    if learned_ms is not None:
        print(f"learned_ms={learned_ms:.1f}")
    print(f"refine_ms={refine_ms:.1f} flow_ms={flow_ms:.1f}")


if __name__ == "__main__":
    main()
