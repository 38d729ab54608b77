"""Radar ground truth: per path, per range-Doppler cell, and the radar-visible cloud.

Definitions (docs/truth.md): a *real* return travels radar -> one object -> radar (one
interaction); a *multipath* return has two or more interactions.

Cell truth is the energy each path alone would put in each cell of the integrated RDM
(noise free), computed exactly from the window responses: for path p with amplitude A_p
at fractional bins (beta_r, beta_d), E_p(r, d) = C |A_p|^2 |W_r(r - beta_r)|^2 |W_d(d - beta_d)|^2.
Summing over paths incoherently gives each cell's real and multipath energy; interference
between paths in one cell cannot be attributed to either and is left out of the split
(the simulated RDM itself is the coherent sum). A path is attributed to every object it
touched when the dominant object of a cell is chosen.

Motion inside the frame (paths with ``delay_rate``, :mod:`simtest.radar.synthesis`): a path's
beat frequency drifts across the frame and its RD kernel is no longer separable, so a
migrating path's kernel is the separable one at its mean range over the frame
(:func:`cell_kernels`), replaced near its peak by the exact kernel, computed by the same
Taylor expansion as the synthesis, order by order separable (:func:`migration_corrections`);
it agrees with the path's own RDM to ~1e-6 of its peak. Its SNR uses the separable kernel.
``range_m`` is the range at the frame start.

Path SNR is what an ideal detector sees at the path's best cell, straddle loss included:
SNR_p = |A_p|^2 max_r |W_r(r - beta_r)|^2 max_d |W_d(d - beta_d)|^2 / N_cell, the peak of the
path's own cell kernel sampled at the grid bins (not the continuous on-bin value |A_p|^2),
over the expected noise power N_cell of one cell of one channel. It is per channel: the
integrated cell and its noise both carry the factor of the channel count. A path on a bin
centre loses nothing; at half a bin the unit-sum periodic Hann window loses about 1.4 dB per
axis (up to ~2.8 dB in both). The kernel is separable, so the maximum of the product is the
product of the per-axis maxima, and equals the noise-free RDM of the path alone at its
strongest cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simtest.radar.paths import RadarPaths
from simtest.radar.presets import RadarPreset
from simtest.radar.processing import hann_power_kernel, noise_cell_power_w, window
from simtest.radar.synthesis import migration_bins, migration_orders, migration_rate, path_amplitudes


@dataclass(frozen=True)
class CellTruth:
    """Per-cell truth maps [range, doppler] of the integrated RDM."""

    energy_real_w: np.ndarray       # float32
    energy_multipath_w: np.ndarray  # float32
    multipath_fraction: np.ndarray  # float32, NaN where the cell has no path energy
    dominant_object: np.ndarray     # int16, -1 where no path energy

    @property
    def energy_w(self) -> np.ndarray:
        return self.energy_real_w + self.energy_multipath_w


@dataclass(frozen=True)
class PathTruth:
    """Per-path truth arrays, P paths (only paths inside the IF band)."""

    n_interactions: np.ndarray        # [P] int8
    objects: np.ndarray               # [P, D] int16, -1 none
    first_point_world_m: np.ndarray   # [P, 3]
    apparent_position_world_m: np.ndarray  # [P, 3]
    range_m: np.ndarray               # [P]
    radial_velocity_mps: np.ndarray   # [P]
    power_w: np.ndarray               # [P] per-channel received power |A_p|^2
    snr_db: np.ndarray                # [P] best-cell SNR per channel, straddle loss included (module doc)


def path_bins(paths: RadarPaths, preset: RadarPreset) -> tuple[np.ndarray, np.ndarray]:
    """Fractional (range bin, shifted Doppler bin) [P] of each path."""
    f_fast = preset.slope_hz_per_s * paths.tau_s - paths.doppler_hz
    beta_r = f_fast * preset.samples_per_chirp / preset.sample_rate_hz
    beta_d = paths.doppler_hz * preset.chirps_per_tx * preset.chirp_repetition_s + preset.chirps_per_tx // 2
    return beta_r, beta_d


def _kernel(beta: np.ndarray, n: int) -> np.ndarray:
    """[P, n] |W(bin - beta)|^2 with circular offsets."""
    return hann_power_kernel(beta, n)  # periodic in n, so circular offsets come for free


_MIN_MIGRATION_BINS = 1e-4     # below this a path's range kernel is its frame-start one


def cell_kernels(paths: RadarPaths, preset: RadarPreset) -> tuple[np.ndarray, np.ndarray]:
    """Separable window power responses of each path: range [P, R] and Doppler [P, D].

    A migrating path (``delay_rate``, module doc) gets the range kernel at its mean range over
    the frame (the chirps weighted by the Doppler window's power); near its peak the exact
    kernel replaces it (:func:`migration_corrections`), and far from it the two differ at the
    second order of the migration times a sidelobe.
    """
    beta_r, beta_d = _kernel_bins(paths, preset)
    return _kernel(beta_r, preset.samples_per_chirp), _kernel(beta_d, preset.chirps_per_tx)


def _kernel_bins(paths: RadarPaths, preset: RadarPreset) -> tuple[np.ndarray, np.ndarray]:
    """The (range, Doppler) bins [P] at which :func:`cell_kernels` centres each path's kernels."""
    beta_r, beta_d = path_bins(paths, preset)
    K = preset.chirps_per_tx
    mig_bins = migration_bins(paths, preset)
    if np.any(np.abs(mig_bins) > _MIN_MIGRATION_BINS):
        w2 = window(K) ** 2
        k_mean = (w2 * np.arange(K)).sum() / w2.sum() + (preset.n_tx - 1) / (2 * preset.n_tx)
        beta_r = beta_r + mig_bins / K * k_mean
    return beta_r, beta_d


def _kernel_peak(beta: np.ndarray, n: int) -> np.ndarray:
    """[P] max over the n bins of ``hann_power_kernel(beta, n)``, from the two bins either side of each tone.

    The Hann response falls monotonically over its main lobe (2 bins each side) and its side lobes
    lie 31 dB under it, so the maximum is at floor(beta) or floor(beta) + 1 (mod n). Both are
    evaluated with :func:`simtest.radar.processing.hann_power_kernel`'s own arithmetic, term for
    term, so the peak has its bits: O(P) instead of the kernel's O(P n).
    """
    beta = np.asarray(beta, dtype=np.float64).reshape(-1)
    if not len(beta):
        return np.zeros(0)
    r = np.arange(-1, n + 1)
    cr_all, sr_all = np.cos(np.pi * r / n), np.sin(np.pi * r / n)
    c, s = np.cos(np.pi / n), np.sin(np.pi / n)
    frac = np.abs(beta - np.round(beta))
    b = np.where(frac < 1e-7, beta + 1e-7, beta)
    cb, sb = np.cos(np.pi * b / n), np.sin(np.pi * b / n)
    lead = (np.sin(np.pi * b) / n) ** 2
    best = np.zeros(len(b))
    j0 = np.mod(np.floor(b).astype(np.int64), n)
    for j in (j0, np.mod(j0 + 1, n)):
        # bin j: 1 / sin(pi (r - beta) / n) at r = j - 1, j, j + 1 (entries j, j + 1, j + 2 of r)
        im, i0, ip = (1.0 / (sr_all[j + k] * cb - cr_all[j + k] * sb) for k in range(3))
        re = i0 - 0.5 * c * (ip + im)
        imag = 0.5 * s * (ip - im)
        best = np.maximum(best, lead * (re * re + imag * imag))
    return best


def straddle_gain(paths: RadarPaths, preset: RadarPreset) -> np.ndarray:
    """[P] peak of each path's own cell kernel over the grid, max_r |W_r|^2 max_d |W_d|^2, in (0, 1].

    1 for a path on a bin centre in both axes; the straddle (scalloping) loss is -10 log10 of it.
    (The kernels' peaks only, :func:`_kernel_peak`: the same values as the maxima of :func:`cell_kernels`.)
    """
    beta_r, beta_d = _kernel_bins(paths, preset)
    return _kernel_peak(beta_r, preset.samples_per_chirp) * _kernel_peak(beta_d, preset.chirps_per_tx)


MIGRATION_TRUTH_EPS = 1e-5  # Taylor remainder of a migrating path's exact kernel, relative to its amplitude
MIGRATION_HALF_WINDOW = 8   # the exact kernel replaces the separable one within +-this many bins of the path
_CHUNK = 2048               # migrating paths per block


def migrating(paths: RadarPaths, preset: RadarPreset) -> np.ndarray:
    """[P] True for paths whose range moves by more than 1e-4 bins in the frame."""
    return np.abs(migration_bins(paths, preset)) > _MIN_MIGRATION_BINS


def migration_corrections(paths: RadarPaths, preset: RadarPreset, kr: np.ndarray, kd: np.ndarray):
    """Exact-minus-separable kernels of migrating paths near their peaks, chunk by chunk.

    Yields (index [n], flat cell index [n, W, W] into the [R, D] grid, correction [n, W, W]),
    W = 2 :data:`MIGRATION_HALF_WINDOW` + 1, for the paths of ``paths`` (all migrating) whose
    separable kernels are ``kr`` [P, R] and ``kd`` [P, D] (:func:`cell_kernels`).

    The exact kernel of path p is |X_p(r, d)|^2, X_p the range-Doppler processing (same windows
    and FFTs as :func:`simtest.radar.processing.range_doppler`) of its unit tone with the
    migration cross term exp(i g (k + mu) s), expanded in the Taylor series of
    :func:`simtest.radar.synthesis.synthesize_adc`, which separates order by order:
    X_p = sum_n (i g Z)^n / n! R_n(r) D_n(d), R_n the windowed range FFT of sigma^n e^{i s b'},
    D_n the Doppler one of kappa^n e^{i k a'}. mu is the mean TX slot offset (the channels'
    own differ by under 0.01 range bins at half a bin of migration); orders stop at
    :data:`MIGRATION_TRUTH_EPS`. The two kernels have the same range marginal and differ by
    the tilt, which falls off with the window's sidelobes: beyond the window the separable
    kernel is kept (1e-6 of the peak at 30 m/s, ``tests/test_intraframe_motion.py``).
    """
    R, K = preset.samples_per_chirp, preset.chirps_per_tx
    beta_r, beta_d = path_bins(paths, preset)
    g = migration_rate(paths, preset)
    mid = beta_r + migration_bins(paths, preset) / 2  # the window's centre
    kc, sc = (K - 1) / 2, (R - 1) / 2
    mu = (preset.n_tx - 1) / (2 * preset.n_tx)
    kappa = np.arange(K) + mu - kc
    sigma = np.arange(R) - sc
    zk, zs = np.abs(kappa).max(), np.abs(sigma).max()
    wr, wd = window(R), window(K)
    off = np.arange(-MIGRATION_HALF_WINDOW, MIGRATION_HALF_WINDOW + 1)
    for start in range(0, len(paths), _CHUNK):
        idx = np.arange(start, min(start + _CHUNK, len(paths)))
        gi = g[idx]
        # the tone at frame start (bins beta) with the migration's linear parts, as in the synthesis
        a = -2 * np.pi * (beta_d[idx] - K // 2) / K + gi * sc
        b = 2 * np.pi * beta_r[idx] / R + gi * kc
        ri = np.mod(np.round(mid[idx]).astype(np.int64)[:, None] + off, R)          # [n, W]
        di = np.mod(np.round(beta_d[idx]).astype(np.int64)[:, None] + off, K)      # [n, W]
        e_s = np.exp(1j * np.outer(b, np.arange(R)))
        e_k = np.exp(1j * np.outer(a, np.arange(K)))
        n_ord = migration_orders(float(np.abs(gi).max() * zk * zs), MIGRATION_TRUTH_EPS)
        X = np.zeros((len(idx), len(off), len(off)), complex)
        coef = np.ones(len(idx), complex)
        for n in range(n_ord + 1):
            if n:
                coef = coef * 1j * gi * zk * zs / n
            rn = np.take_along_axis(np.fft.fft(wr * (sigma / zs) ** n * e_s, axis=1), ri, axis=1)
            dn = np.take_along_axis(np.fft.fftshift(np.fft.ifft(wd * (kappa / zk) ** n * e_k, axis=1) * K, axes=1),
                                    di, axis=1)
            X += (coef[:, None] * rn)[:, :, None] * dn[:, None, :]
        sep = np.take_along_axis(kr[idx], ri, axis=1)[:, :, None] * np.take_along_axis(kd[idx], di, axis=1)[:, None, :]
        yield idx, ri[:, :, None] * K + di[:, None, :], (X.real**2 + X.imag**2) - sep


def cell_energy(paths: RadarPaths, preset: RadarPreset) -> np.ndarray:
    """Noise-free energy [R, D] of the integrated RDM, paths summed incoherently [W]."""
    amp = path_amplitudes(paths, preset)
    e = preset.n_virtual * np.abs(amp) ** 2
    kr, kd = cell_kernels(paths, preset)
    out = kr.T @ (e[:, None] * kd)
    mig = np.flatnonzero(migrating(paths, preset))
    R, D = preset.samples_per_chirp, preset.chirps_per_tx
    for idx, cells, corr in migration_corrections(paths.select(mig), preset, kr[mig], kd[mig]):
        out += np.bincount(cells.reshape(-1), weights=(e[mig][idx][:, None, None] * corr).reshape(-1),
                           minlength=R * D).reshape(R, D)
    return out


def _live(paths: RadarPaths, preset: RadarPreset) -> tuple[RadarPaths, np.ndarray]:
    """The paths inside the IF band and their amplitudes A_p exp(j2pi fc tau_p) [P_live]."""
    amp = path_amplitudes(paths, preset)
    live = amp != 0
    return paths.select(live), amp[live]


def frame_truth(paths: RadarPaths, preset: RadarPreset, n_objects: int,
                T_world_radar: np.ndarray) -> tuple[CellTruth, PathTruth]:
    """:func:`cell_truth` and :func:`path_truth` of one frame, the in-band paths selected once for both."""
    live = _live(paths, preset)
    return _cell_truth(*live, preset), _path_truth(*live, preset, T_world_radar)


def cell_truth(paths: RadarPaths, preset: RadarPreset, n_objects: int) -> CellTruth:
    return _cell_truth(*_live(paths, preset), preset)


def _cell_truth(paths: RadarPaths, amp: np.ndarray, preset: RadarPreset) -> CellTruth:
    """:func:`cell_truth` of in-band ``paths`` with their amplitudes ``amp`` (:func:`_live`)."""
    e_p = preset.n_virtual * np.abs(amp) ** 2
    kr, kd = cell_kernels(paths, preset)
    weighted = e_p[:, None] * kd        # [P, D]

    # column 0 real, 1 multipath (one product for the two), 2 + k the k-th object that any path of
    # this frame touches: one product over only the paths that touch it (a path touches at most
    # max_depth objects, so this costs about max_depth products over all paths, however many
    # objects a city frame sees)
    present = np.unique(paths.objects[paths.objects >= 0])
    n_obj = len(present)
    mp = paths.is_multipath
    two = np.stack([~mp, mp], axis=1).astype(np.float64)
    touch = np.zeros((len(paths), n_obj), bool)   # touch[p, k]: path p touches object present[k]
    rows, cols = np.nonzero(paths.objects >= 0)
    touch[rows, np.searchsorted(present, paths.objects[rows, cols])] = True
    R, D = preset.samples_per_chirp, preset.chirps_per_tx
    # explicit shapes: a frame with no path (noise only) is a valid frame with zero energy
    e = np.empty((R, 2 + n_obj, D))
    e[:, :2] = (kr.T @ (two[:, :, None] * weighted[:, None, :]).reshape(len(paths), 2 * D)).reshape(R, 2, D)
    for k in range(n_obj):
        on = np.flatnonzero(touch[:, k])
        e[:, 2 + k] = kr[on].T @ weighted[on]
    mig = np.flatnonzero(migrating(paths, preset))
    if len(mig):
        gm = np.concatenate([two[mig], touch[mig]], axis=1)
        for idx, cells, corr in migration_corrections(paths.select(mig), preset, kr[mig], kd[mig]):
            w = e_p[mig][idx][:, None, None] * corr
            for col in np.flatnonzero(gm[idx].any(axis=0)):
                on = gm[idx, col] > 0
                e[:, col] += np.bincount(cells[on].reshape(-1), weights=w[on].reshape(-1),
                                         minlength=R * D).reshape(R, D)
    e_real, e_mp, per_obj = e[:, 0], e[:, 1], e[:, 2:].transpose(1, 0, 2)
    total = e_real + e_mp
    # "no energy": below 1e-12 of the strongest cell, i.e. numerically zero side-lobe tails
    has = total > total.max(initial=0.0) * 1e-12
    if n_obj:
        dominant = np.where(has, present[per_obj.argmax(axis=0)], -1).astype(np.int16)
    else:
        dominant = np.full(has.shape, -1, np.int16)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(has, e_mp / total, np.nan)
    return CellTruth(e_real.astype(np.float32), e_mp.astype(np.float32), frac.astype(np.float32), dominant)


def path_truth(paths: RadarPaths, preset: RadarPreset, T_world_radar: np.ndarray) -> PathTruth:
    return _path_truth(*_live(paths, preset), preset, T_world_radar)


def _path_truth(paths: RadarPaths, amp: np.ndarray, preset: RadarPreset, T_world_radar: np.ndarray) -> PathTruth:
    """:func:`path_truth` of in-band ``paths`` with their amplitudes ``amp`` (:func:`_live`)."""
    rng_m = paths.range_m
    app_radar = paths.apparent_direction_radar() * rng_m[:, None]
    app_world = app_radar @ T_world_radar[:3, :3].T + T_world_radar[:3, 3]
    power = np.abs(amp) ** 2
    noise = noise_cell_power_w(preset.noise_power_w, preset.samples_per_chirp, preset.chirps_per_tx)
    peak = power * straddle_gain(paths, preset)
    snr = 10 * np.log10(np.maximum(peak, 1e-300) / noise)
    return PathTruth(
        n_interactions=paths.n_interactions.astype(np.int8), objects=paths.objects.astype(np.int16),
        first_point_world_m=paths.vertices_world_m[:, :1, :].reshape(len(paths), 3).astype(np.float32),
        apparent_position_world_m=app_world.astype(np.float32), range_m=rng_m.astype(np.float32),
        radial_velocity_mps=paths.radial_velocity(preset.fc_hz).astype(np.float32),
        power_w=power.astype(np.float32), snr_db=snr.astype(np.float32))


def radar_truth_cloud(pt: PathTruth) -> dict[str, np.ndarray]:
    """Radar-visible truth cloud: first-interaction points of single-bounce paths (world)."""
    real = pt.n_interactions == 1
    return {"xyz_world_m": pt.first_point_world_m[real], "object_id": pt.objects[real, 0],
            "snr_db": pt.snr_db[real], "radial_velocity_mps": pt.radial_velocity_mps[real]}


def path_cell_kernel(range_m: np.ndarray, radial_velocity_mps: np.ndarray, preset: RadarPreset,
                     range_bin: np.ndarray, doppler_bin: np.ndarray, migrate: bool = False) -> np.ndarray:
    """[P, N] each path's RD power kernel at N cells, as :func:`cell_truth` weighs it.

    For paths given by their :class:`PathTruth` figures, ``range_m`` and ``radial_velocity_mps``
    [P] (frame-start range, monostatic: tau = 2 r / c, f_D = 2 v / lambda and, with ``migrate``
    as the simulator's ``[solver] intra_frame_motion``, off by default, d tau / dt = -2 v / c), at the cells
    (``range_bin``, ``doppler_bin``) [N] (Doppler bins zero-centred at D // 2). Times the
    per-channel power and the channel count, summed over paths, it is the cell truth.
    """
    from scipy.constants import speed_of_light

    r = np.asarray(range_m, np.float64)
    v = np.asarray(radial_velocity_mps, np.float64)
    P = len(r)
    u = np.tile([1.0, 0.0, 0.0], (P, 1))
    paths = RadarPaths(a=np.ones(P, complex), tau_s=2 * r / speed_of_light, doppler_hz=2 * v / preset.wavelength_m,
                       u_tx_radar=u, u_rx_radar=u, interaction_types=np.ones((P, 1), np.uint8),
                       objects=np.zeros((P, 1), np.int32), vertices_world_m=np.zeros((P, 1, 3)),
                       delay_rate=-2 * v / speed_of_light if migrate else None)
    rb = np.asarray(range_bin, np.int64)
    db = np.asarray(doppler_bin, np.int64)
    R, D = preset.samples_per_chirp, preset.chirps_per_tx
    kr, kd = cell_kernels(paths, preset)
    out = kr[:, rb] * kd[:, db]
    mig = np.flatnonzero(migrating(paths, preset))
    if len(mig):
        W = 2 * MIGRATION_HALF_WINDOW + 1
        for idx, cells, corr in migration_corrections(paths.select(mig), preset, kr[mig], kd[mig]):
            r0, d0 = cells[:, 0, 0] // D, cells[:, 0, 0] % D      # the window's first cell per path
            o_r = np.mod(rb[None, :] - r0[:, None], R)
            o_d = np.mod(db[None, :] - d0[:, None], D)
            inside = (o_r < W) & (o_d < W)
            rows = np.arange(len(idx))[:, None]
            add = np.where(inside, corr[rows, np.minimum(o_r, W - 1), np.minimum(o_d, W - 1)], 0.0)
            out[mig[idx]] += add
    return out
