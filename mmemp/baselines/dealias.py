"""Doppler de-aliasing for TDM-MIMO: which velocity fold a detection's snapshot belongs to.

Definition. A TDM-MIMO radar with ``n_tx`` transmitters fires TX m in slot m of every
repetition (slot length ``T_c``, repetition ``n_tx T_c``), so its Doppler FFT is unambiguous
over ``[-v_max, v_max)`` with ``v_max = lambda / (4 n_tx T_c)``. A target at
``v = v_cell + k 2 v_max`` (fold k, integer) lands in the cell of ``v_cell``. Its channels of
TX m carry the slot phase ``exp(-j 2 pi f_D m T_c)``, ``f_D = 2 v / lambda``; compensating with
the cell's velocity leaves

    exp(-j 2 pi k m / n_tx)          on every channel of TX m,

a phase known for each fold hypothesis k. The right k makes the virtual array coherent again;
a wrong one leaves a phase step between the TX sub-arrays that no single direction explains.
The test: compensate the snapshot with each hypothesis, beamform, and keep the k whose angle
spectrum peaks highest (a generalised likelihood ratio test for one target in white noise).

What this can and cannot tell apart:

- Folds equal modulo ``n_tx`` give identical phases, so only ``n_tx`` folds are distinct; of
  ``-K..K`` the smallest ``|k|`` of each residue is kept (:func:`fold_candidates`). With the
  ``default`` preset's 3 TX that is ``k in {-1, 0, 1}``: velocities within ``+-3 v_max``
  (+-54 m/s), which covers highway traffic; ``k = +-2`` read as ``-+1``.
- In the ``default`` array TX1 is raised half a wavelength: its alias phase is exactly an
  elevation offset, and TX0/TX2 do not overlap, so with free elevation a wrong fold costs only
  ~1.0 dB of peak power (worst azimuth). Road targets lie within a few degrees of the radar's
  horizon and the array resolves elevation only to ~57 deg, so the test scores each hypothesis
  by its peak within ``|elevation| <= elevation_limit_rad`` (30 deg by default); there a wrong
  fold costs >= 3.6 dB at every azimuth in +-70 deg (``FftBeamformer.fold_gap_db``; 3.2 dB for
  ``cascade``). The angle itself is still taken from the full spectrum of the chosen fold.
- Noise: a fold other than 0 is accepted only when its score beats fold 0's by
  ``margin_db`` (2.0 dB by default); an ambiguous test keeps k = 0, the unaliased reading.
- Multipath ghosts leave along one direction and return along another, so their TX phases
  (departure) disagree with their RX phases (arrival) whatever the fold: the test's answer
  for them is close to a guess (their angle and velocity were not a direction's anyway).

Measured, synthetic (``python benchmarks/dealias.py``): snapshots made with the simulator's
phase model -- array phase ``exp(-j 2 pi u.p / lambda)``, TDM slot phase of the true velocity,
complex white noise per channel; the cell velocity is the folded velocity's Doppler bin;
azimuth uniform in +-60 deg, elevation in +-5 deg; ``default`` preset, margin 2.0 dB, 2000
trials per entry. Fraction of trials whose fold is right, by per-channel SNR of the cell:

    SNR dB   v in [-15, 15] m/s (k=0)   v in [20, 30] (k=+1)   v in [-30, -20] (k=-1)   az err (k=+-1)
       0            1.000                    0.413                   0.424                8.8 deg
       3            1.000                    0.717                   0.714                1.8 deg
       5            1.000                    0.846                   0.825                1.1 deg
       8            1.000                    0.953                   0.953                0.7 deg
      10            1.000                    0.977                   0.982                0.5 deg
      12            1.000                    0.996                   0.995                0.4 deg
      15+           1.000                    1.000                   1.000               <0.3 deg

(median azimuth error of the aliased bands). The margin trades one column against the others:
at 1.5 dB the aliased bands are right 0.95 at 5 dB but k=0 drops to 0.998 at 0 dB; at 0 dB
margin k=0 is right only 0.920 at 0 dB SNR.

Measured, ray-traced (``simtest radar scenes/highway.toml -o runs/hw --frames 3``, then
``python benchmarks/dealias.py --store runs/hw``): ego at 25 m/s, CA-CFAR detections, each
scored against the strongest truth path within a bin of its cell. Single-bounce cells: fold
right 0.994 of 355 unaliased and 0.748 of 318 aliased ones (the rest kept at 0); at margin
1.5 dB 0.977 and 0.805, at 2.5 dB 0.997 and 0.629. Multipath-dominated cells: 0.67 and 0.31.
The Doppler ego velocity (RANSAC, ``mmemp.baselines.ego_velocity.doppler_ego_velocity``) of the
three frames is off by 0.35-0.70 m/s with the folds and 23-31 m/s without them. On the CI store
(``mmemp.regress``: urban, ego 5 m/s, nothing aliased) the test keeps fold 0 for 0.993 of the
single-bounce cells and 0.917 of the multipath ones; the frame-level static prior
(``mmemp.baselines.angle.static_scene_folds``, opt-in) raises the highway's aliased
single-bounce cells to 0.969 and the CI store's to 0.998 / 0.990 (see its notes for why it is
off by default).

Shapes: D detections, C virtual channels (``c = tx n_rx + rx``), H fold hypotheses.
Velocities in m/s, positive approaching (the simulator's convention).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "choose_fold",
    "doppler_fold",
    "fold_candidates",
    "fold_compensation",
    "static_folds",
    "tdm_compensation",
    "unfold_velocity",
]


def fold_candidates(max_fold: int, n_tx: int) -> np.ndarray:
    """The distinguishable folds of ``-max_fold .. max_fold`` [H] int64, 0 first.

    Folds equal modulo ``n_tx`` have the same TX phases; the one of smallest ``|k|`` is kept
    (the positive one on a tie, which happens only for even ``n_tx``).
    """
    if max_fold < 0 or n_tx < 1:
        raise ValueError(f"max_fold must be >= 0 and n_tx >= 1, got {max_fold} and {n_tx}")
    ks = sorted(range(-max_fold, max_fold + 1), key=lambda k: (abs(k), -k))
    seen: set[int] = set()
    out = []
    for k in ks:
        if k % n_tx not in seen:
            seen.add(k % n_tx)
            out.append(k)
    return np.asarray(out, dtype=np.int64)


def fold_compensation(folds: np.ndarray, tx_index: np.ndarray, n_tx: int) -> np.ndarray:
    """[H, C] complex factors ``exp(+j 2 pi k m / n_tx)`` that remove fold k's residual TDM phase.

    Args:
        folds: [H] fold hypotheses k (integers).
        tx_index: [C] TX slot m of each virtual channel.
        n_tx: number of TDM slots per repetition.
    """
    k = np.asarray(folds, dtype=np.float64)[:, None]
    m = np.asarray(tx_index, dtype=np.float64)[None, :]
    return np.exp(2j * np.pi * k * m / n_tx)


def tdm_compensation(velocity_mps: np.ndarray, folds: np.ndarray, tx_index: np.ndarray, *,
                     wavelength_m: float, chirp_period_s: float, n_tx: int) -> np.ndarray:
    """[D, H, C] complex factors undoing the TDM slot phase of ``velocity + k 2 v_max``.

    ``exp(+j 2 pi f_D m T_c)`` with ``f_D = 2 (v + k 2 v_max) / lambda``; equal to the cell
    velocity's compensation times :func:`fold_compensation`.

    Args:
        velocity_mps: [D] velocity of each detected cell [m/s].
        folds: [H] fold hypotheses.
        tx_index: [C] TX slot of each channel.
        wavelength_m: carrier wavelength [m]; chirp_period_s: one TDM slot [s].
    """
    v = np.asarray(velocity_mps, dtype=np.float64)
    m = np.asarray(tx_index, dtype=np.float64)
    cell = np.exp(2j * np.pi * (2.0 * v / wavelength_m)[:, None] * (m * chirp_period_s)[None, :])  # [D, C]
    return cell[:, None, :] * fold_compensation(folds, tx_index, n_tx)[None, :, :]


def choose_fold(scores: np.ndarray, folds: np.ndarray, margin_db: float) -> np.ndarray:
    """Index [D] into ``folds`` of the chosen hypothesis per detection.

    The highest score wins if it is fold 0's, or if it beats fold 0's by at least ``margin_db``;
    otherwise (an ambiguous test) fold 0 is kept.

    Args:
        scores: [D, H] non-negative test scores (peak beam power of each hypothesis).
        folds: [H] fold hypotheses; must contain 0.
        margin_db: how much a non-zero fold must beat fold 0 by [dB].
    """
    s = np.asarray(scores, dtype=np.float64)
    zero = np.flatnonzero(np.asarray(folds) == 0)
    if zero.size != 1:
        raise ValueError("folds must contain 0 exactly once")
    i0 = int(zero[0])
    best = np.argmax(s, axis=1)
    rows = np.arange(len(s))
    clear = s[rows, best] >= s[:, i0] * 10.0 ** (margin_db / 10.0)
    return np.where(clear, best, i0)


def unfold_velocity(velocity_mps: np.ndarray, fold: np.ndarray, max_velocity_mps: float) -> np.ndarray:
    """[D] unfolded radial velocity ``v + k 2 v_max`` [m/s]."""
    return np.asarray(velocity_mps, dtype=np.float64) + 2.0 * max_velocity_mps * np.asarray(fold)


def doppler_fold(radial_velocity_mps: np.ndarray, doppler_bin: np.ndarray, *, n_doppler: int,
                 velocity_resolution_mps: float, max_velocity_mps: float) -> np.ndarray:
    """[N] int64 fold of points whose radial velocity was unfolded from their Doppler bin.

    A point cloud records the fold implicitly: its ``radial_velocity_mps`` is the cell
    velocity ``(doppler_bin - n_doppler // 2) dv`` plus ``k 2 v_max``; this reads k back.
    """
    cell = (np.asarray(doppler_bin) - n_doppler // 2) * velocity_resolution_mps
    k = (np.asarray(radial_velocity_mps, dtype=np.float64) - cell) / (2.0 * max_velocity_mps)
    return np.rint(k).astype(np.int64)


def static_folds(direction: np.ndarray, cell_velocity_mps: np.ndarray, v_radar_mps: np.ndarray,
                 max_velocity_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Fold a static point would have, and how far the cell is from that static prediction.

    A static point in unit direction u reads ``u . v_radar`` (positive approaching); its cell
    velocity is that minus ``k 2 v_max``.

    Args:
        direction: [D, 3] unit directions (radar frame).
        cell_velocity_mps: [D] velocity of each detected cell [m/s].
        v_radar_mps: [3] radar velocity (radar frame) [m/s].
        max_velocity_mps: v_max of the preset [m/s].

    Returns:
        (fold [D] int64, residual [D] = cell velocity + fold 2 v_max - u . v_radar [m/s], within
        +-v_max).
    """
    step = 2.0 * max_velocity_mps
    pred = np.asarray(direction, dtype=np.float64) @ np.asarray(v_radar_mps, dtype=np.float64)
    v = np.asarray(cell_velocity_mps, dtype=np.float64)
    k = np.rint((pred - v) / step).astype(np.int64)
    return k, v + k * step - pred
