"""How often the TDM Doppler-fold test picks the right fold, against per-channel SNR.

Snapshots of one point target per trial are synthesised with the simulator's phase model
(``simtest.radar.synthesis``): array phase ``exp(-j 2 pi u.p_c / lambda)``, TDM slot phase
``exp(-j 2 pi f_D m T_c)`` of the true velocity, complex white noise of unit power per channel,
target amplitude ``sqrt(SNR)``. The detected cell is the Doppler bin of the folded velocity;
``FftBeamformer`` gets that cell's velocity, as it does from an RDM. Azimuth is uniform in
+-60 deg, elevation in +-5 deg (road targets near the radar horizon).

Velocity bands (``default`` preset, v_max = 18 m/s): highway-like static and moving points,
``[-15, 15]`` m/s (fold 0), ``[20, 30]`` (fold +1), ``[-30, -20]`` (fold -1).

Prints one row per SNR: the fraction of trials whose fold is right in each band and the
median azimuth error of the aliased bands [deg]. The last line is ``worst_k0=A right_k1_at_10db=B``.
Run: ``python benchmarks/dealias.py [--trials N] [--margin-db M] [--preset default]``.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from mmemp.baselines.angle import FftBeamformer
from simtest.radar.presets import load_preset

BANDS = (("k=0", -15.0, 15.0), ("k=+1", 20.0, 30.0), ("k=-1", -30.0, -20.0))


def trial(preset, bf: FftBeamformer, v_lo: float, v_hi: float, snr_db: float, n: int,
          rng: np.random.Generator) -> tuple[float, float]:
    """(fraction of right folds, median |azimuth error| [deg]) over n trials in one band."""
    lam = preset.wavelength_m
    az = rng.uniform(-math.radians(60), math.radians(60), n)
    el = rng.uniform(-math.radians(5), math.radians(5), n)
    v = rng.uniform(v_lo, v_hi, n)
    u = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)  # [n, 3]
    m = np.repeat(np.arange(preset.n_tx), preset.n_rx)
    f_d = 2 * v / lam
    x = np.exp(-2j * np.pi * (u @ preset.virtual_positions_m.T) / lam)
    x *= np.exp(-2j * np.pi * f_d[:, None] * m[None, :] * preset.chirp_period_s)
    x *= math.sqrt(10 ** (snr_db / 10))
    x += (rng.standard_normal(x.shape) + 1j * rng.standard_normal(x.shape)) / math.sqrt(2)
    dv, v_max = preset.velocity_resolution_mps, preset.max_velocity_mps
    v_cell = np.round((np.mod(v + v_max, 2 * v_max) - v_max) / dv) * dv
    true_fold = np.rint((v - v_cell) / (2 * v_max)).astype(int)
    est = bf(x, v_cell)
    return float(np.mean(est.fold == true_fold)), float(np.degrees(np.median(np.abs(est.azimuth_rad - az))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=2000)
    ap.add_argument("--margin-db", type=float, default=None, help="fold margin (default: the beamformer's)")
    ap.add_argument("--preset", default="default")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    preset = load_preset(args.preset)
    kw = {} if args.margin_db is None else {"fold_margin_db": args.margin_db}
    bf = FftBeamformer(preset, dealias=True, **kw)
    print(f"preset {preset.name}: folds {bf.fold_hypotheses.tolist()}, margin {bf.fold_margin_db} dB, "
          f"worst noise-free gap {bf.fold_gap_db:.2f} dB, {args.trials} trials per cell")
    print("snr_db  " + "  ".join(f"{name:>6}" for name, _, _ in BANDS) + "   az_err_deg(k=+-1)")
    worst_k0, right_k1_10 = 1.0, math.nan
    for snr_db in (0, 3, 5, 8, 10, 12, 15, 20, 25):
        fr, err = zip(*(trial(preset, bf, lo, hi, snr_db, args.trials, rng) for _, lo, hi in BANDS), strict=True)
        worst_k0 = min(worst_k0, fr[0])
        if snr_db == 10:
            right_k1_10 = min(fr[1], fr[2])
        print(f"{snr_db:6d}  " + "  ".join(f"{f:6.3f}" for f in fr) + f"   {max(err[1:]):6.2f}")
    print(f"worst_k0={worst_k0:.3f} right_k1_at_10db={right_k1_10:.3f}")


if __name__ == "__main__":
    main()
