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

With ``--store DIR`` (a store from ``simtest radar``, e.g. ``scenes/highway.toml``) it scores
the ray-traced frames instead: CA-CFAR detections (Pfa 1e-4, the baseline's default window),
each detection's true velocity taken from the strongest truth path within one range and one
Doppler bin of the cell, and the Doppler ego velocity of each frame with and without the
fold test against the ego's true velocity (rotated into the radar frame); ``--static-prior``
adds the frame-level prior (``mmemp.baselines.angle.static_scene_folds``).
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


def score_store(directory: str, margin_db: float | None, static_prior: bool = False) -> None:
    """Fold accuracy and ego-velocity error on the frames of a simulated store (path truth)."""
    from mmemp.baselines import CfarKind, detections_to_pointcloud, run_cfar
    from mmemp.odometry.sceneflow import doppler_ego_velocity
    from simtest.store import open_sequence

    seq = open_sequence(directory)
    preset = seq.preset
    kw = {} if margin_db is None else {"fold_margin_db": margin_db}
    on, off = FftBeamformer(preset, dealias=True, **kw), FftBeamformer(preset, dealias=False)
    dr, dv, v_max = preset.range_resolution_m, preset.velocity_resolution_mps, preset.max_velocity_mps
    n_d = preset.chirps_per_tx
    truth = seq.truth("radar")
    right: dict[tuple[str, str], list[int]] = {}  # (single-bounce | multipath, true fold) -> [ok]
    snr_right: dict[int, list[int]] = {}  # single-bounce, by point SNR band
    for i in seq.complete_frames("radar"):
        cube = seq.rd_cube(i)
        power = 10.0 ** (seq.rdm_db(i).astype(np.float64) / 10.0)
        mask = run_cfar(power, CfarKind.CA, pfa=1e-4, n_channels=preset.n_virtual).mask
        paths = seq.paths(i)
        p_rbin = np.rint(paths.range_m / dr).astype(int)
        p_read = np.mod(paths.radial_velocity_mps + v_max, 2 * v_max) - v_max
        p_dbin = np.rint(p_read / dv).astype(int) + n_d // 2
        cloud = detections_to_pointcloud(cube, mask, preset, beamformer=on, static_prior=static_prior)
        plain = detections_to_pointcloud(cube, mask, preset, beamformer=off)
        v_cell = (cloud.doppler_bin - n_d // 2) * dv
        fold = np.rint((cloud.radial_velocity_mps - v_cell) / (2 * v_max)).astype(int)
        for j in range(len(cloud)):
            near = (np.abs(p_rbin - cloud.range_bin[j]) <= 1) & (
                np.abs((p_dbin - cloud.doppler_bin[j] + n_d // 2) % n_d - n_d // 2) <= 1)
            if not near.any():
                continue  # noise or sidelobe: no truth velocity
            k = int(np.flatnonzero(near)[np.argmax(paths.power_w[near])])
            true_fold = int(np.rint((paths.radial_velocity_mps[k] - v_cell[j]) / (2 * v_max)))
            ok = int(fold[j] == true_fold)
            kind = "single-bounce" if paths.n_interactions[k] == 1 else "multipath"
            right.setdefault((kind, "k=0" if true_fold == 0 else "k!=0"), []).append(ok)
            if kind == "single-bounce":
                snr_right.setdefault(int(min(cloud.snr_db[j] // 10 * 10, 20)), []).append(ok)
        T = seq.T_world_radar(i)
        v_true = T[:3, :3].T @ truth.v_world_ego[i]
        err = [np.linalg.norm(doppler_ego_velocity(c.xyz_m, c.radial_velocity_mps)[0] - v_true) for c in (cloud, plain)]
        print(f"frame {i}: {len(cloud)} detections, |v_ego| {np.linalg.norm(v_true):.1f} m/s, "
              f"ego-velocity error {err[0]:.2f} m/s with folds, {err[1]:.2f} m/s without")
    print("dominant truth path   true fold   fraction right   detections")
    for (kind, band), oks in sorted(right.items()):
        print(f"  {kind:<18}  {band:<9}   {np.mean(oks):.3f}            {len(oks)}")
    print("single-bounce by point SNR:  " + "  ".join(
        f">={b} dB: {np.mean(v):.3f} ({len(v)})" for b, v in sorted(snr_right.items())))
    single = {b: np.mean(right.get(("single-bounce", b), [np.nan])) for b in ("k=0", "k!=0")}
    print(f"single_k0={single['k=0']:.3f} single_aliased={single['k!=0']:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=2000)
    ap.add_argument("--margin-db", type=float, default=None, help="fold margin (default: the beamformer's)")
    ap.add_argument("--preset", default="default")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--store", default=None, help="score the frames of a simulated store instead")
    ap.add_argument("--static-prior", action="store_true", help="with --store: the frame's static-scene fold prior")
    args = ap.parse_args()
    if args.store:
        score_store(args.store, args.margin_db, args.static_prior)
        return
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
