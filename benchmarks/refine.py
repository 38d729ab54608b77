"""Median milliseconds per frame: the stability check (F = 5, 2 000 points a frame) and the flow network.

Run ``python benchmarks/refine.py``; the last line is ``refine_ms=X flow_ms=Y``.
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
    print(f"stability check: F={F}, {n} points a frame; flow network: {model.config.max_points} points a cloud "
          f"(clouds subsampled by SNR)")
    print(f"refine_ms={refine_ms:.1f} flow_ms={flow_ms:.1f}")


if __name__ == "__main__":
    main()
