"""Timing of the radar baselines and the Chamfer metric on one machine.

Median milliseconds over repeated runs:
- CA-CFAR and OS-CFAR per 256 x 64 range-Doppler power map (12 channels summed, float32, as
  the simulator's ``integrate`` makes it; default window guard (2, 2), train (8, 4));
- angle estimation: ``detections_to_pointcloud`` on a default-preset RD cube with 200
  detected cells (gather, noise power from the map's median, TDM compensation and Doppler-fold
  test over the three distinguishable folds -- on by default --, FFT beamforming, refinement,
  SNR); also printed with de-aliasing off, for reference. Goal: <= 3 ms;
- ``evaluate_clouds`` on a pair of 10^4-point clouds (both KD-tree directions and all scalars).

The last line is ``ca_ms=A os_ms=B chamfer_ms=C angle_ms=W`` (W with de-aliasing); goal ``os_ms`` <= 8.
One thread (BLAS, OpenMP). The figures (wall-clock medians; CPU-time medians beside them, which a busy
shared machine disturbs less) go to ``benchmarks/results/baselines[.L].json``.
Run: ``python benchmarks/baselines.py [--repeats N] [--label L]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from mmemp.baselines import CfarKind, FftBeamformer, detections_to_pointcloud, run_cfar
from mmemp.metrics import evaluate_clouds
from simtest.radar.presets import load_preset

#: CPU-time medians [ms] of the last :func:`median_ms` calls, by the name given (steadier than wall time on a
#: busy shared machine)
CPU_MS: dict[str, float] = {}


def median_ms(fn: Callable[[], object], repeats: int, name: str | None = None) -> float:
    """Wall-clock median [ms] of ``fn()`` over ``repeats`` calls (its CPU-time median goes to ``CPU_MS[name]``)."""
    fn()  # warm caches (threshold factors, FFT plans)
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    if name:
        CPU_MS[name] = 1e3 * float(np.median(cpu))
    return 1e3 * float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--label", help="write benchmarks/results/baselines.LABEL.json")
    args = ap.parse_args()
    from _results import Run
    from threadpoolctl import threadpool_limits

    run = Run("baselines", args.label)
    threadpool_limits(limits=1)
    rng = np.random.default_rng(args.seed)
    preset = load_preset("default")
    n_c, n_r, n_d = preset.n_virtual, preset.samples_per_chirp, preset.chirps_per_tx

    # RD cube: unit complex noise per channel and cell plus 40 point-like targets
    cube = ((rng.standard_normal((n_c, n_r, n_d)) + 1j * rng.standard_normal((n_c, n_r, n_d)))
            / np.sqrt(2)).astype(np.complex64)
    tr, td = rng.integers(5, n_r - 5, 40), rng.integers(0, n_d, 40)
    cube[:, tr, td] += (30 * np.exp(2j * np.pi * rng.random((n_c, 40)))).astype(np.complex64)
    power = np.einsum("crd,crd->rd", cube, cube.conj()).real.astype(np.float32)

    ca_ms = median_ms(lambda: run_cfar(power, CfarKind.CA, pfa=1e-4, n_channels=n_c), args.repeats, "ca")
    os_ms = median_ms(lambda: run_cfar(power, CfarKind.OS, pfa=1e-4, n_channels=n_c), args.repeats, "os")

    mask = np.zeros((n_r, n_d), dtype=bool)
    mask.ravel()[rng.choice(n_r * n_d, 200, replace=False)] = True
    bf = FftBeamformer(preset)
    bf_plain = FftBeamformer(preset, dealias=False)
    angle_ms = median_ms(lambda: detections_to_pointcloud(cube, mask, preset, beamformer=bf), args.repeats,
                         "angle")
    plain_ms = median_ms(lambda: detections_to_pointcloud(cube, mask, preset, beamformer=bf_plain), args.repeats)

    pred = rng.uniform([0, -20, -2], [50, 20, 3], size=(10_000, 3))
    truth = rng.uniform([0, -20, -2], [50, 20, 3], size=(10_000, 3))
    chamfer_ms = median_ms(lambda: evaluate_clouds(pred, truth), args.repeats, "chamfer")

    print(f"ca-cfar      {ca_ms:8.2f} ms per {n_r}x{n_d} RDM")
    print(f"os-cfar      {os_ms:8.2f} ms per {n_r}x{n_d} RDM")
    print(f"angle        {angle_ms:8.2f} ms per RDM with {int(mask.sum())} detections ({n_c} channels), "
          f"folds {bf.fold_hypotheses.tolist()}")
    print(f"angle plain  {plain_ms:8.2f} ms per RDM, de-aliasing off")
    print(f"chamfer      {chamfer_ms:8.2f} ms per 10^4-point pair")
    figures = {"ca_ms": ca_ms, "os_ms": os_ms, "chamfer_ms": chamfer_ms, "angle_ms": angle_ms}
    cpu = {f"cpu_{k}_ms": v for k, v in CPU_MS.items()}
    print("cpu: " + " ".join(f"{k}={v:.2f}" for k, v in cpu.items()))
    print(f"figures written to {run.write(figures, {'angle_plain_ms': plain_ms, **cpu}, repeats=args.repeats)}")
    print(f"ca_ms={ca_ms:.2f} os_ms={os_ms:.2f} chamfer_ms={chamfer_ms:.2f} angle_ms={angle_ms:.2f}")


if __name__ == "__main__":
    main()
