"""The beamformer's pruned peak search against a full-grid reference, on random and simulated snapshots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mmemp.baselines.angle import FftBeamformer, _parabola
from mmemp.baselines.cfar import CfarKind, run_cfar
from mmemp.baselines.dealias import choose_fold
from simtest.radar.presets import load_preset
from tests.test_angle import synth_rd_cube


def reference_grid_power(bf: FftBeamformer, preset, x: np.ndarray, velocity: float, fold: int) -> np.ndarray:
    """[m_z, m_y] beam power of one snapshot on the FFT grid, by direct sums in double precision.

    ``B(u) = sum_c x_c exp(+j 2 pi f_D m_c T_c) exp(+j pi (u_y y_c + u_z z_c))`` with ``f_D`` of
    ``velocity + fold 2 v_max``, positions in half wavelengths from the array's corner; 0 outside
    the visible region ``u_y^2 + u_z^2 <= 1``.
    """
    yz = preset.virtual_positions_m[:, 1:] / (preset.wavelength_m / 2)
    yz = np.round(yz - yz.min(axis=0))
    m = np.repeat(np.arange(preset.n_tx), preset.n_rx)
    v = velocity + fold * 2 * bf.max_velocity_mps
    xc = x * np.exp(2j * np.pi * (2 * v / preset.wavelength_m) * m * preset.chirp_period_s)
    u_y, u_z = bf._u_y, bf._u_z
    steer_y = np.exp(1j * np.pi * u_y[:, None] * yz[None, :, 0])  # [m_y, C]
    steer_z = np.exp(1j * np.pi * u_z[:, None] * yz[None, :, 1])  # [m_z, C]
    beam = (steer_z * xc[None, :]) @ steer_y.T  # [m_z, m_y]
    power = np.abs(beam) ** 2
    power[(u_z[:, None] ** 2 + u_y[None, :] ** 2) > 1.0] = 0.0
    return power


def reference_estimate(bf: FftBeamformer, preset, x: np.ndarray, v: np.ndarray):
    """Fold test, grid peak and parabolic refinement from the full reference grids, one detection at a time.

    Returns (hypothesis index [D], peak (kz, ky) [D, 2], u_y [D], u_z [D], peak power [D], scores [D, H],
    and the relative gap between each chosen grid's two largest values [D]).
    """
    out = {k: [] for k in ("h", "k", "uy", "uz", "peak", "score", "gap")}
    for xd, vd in zip(x, v):
        grids = [reference_grid_power(bf, preset, xd, vd, int(k)) for k in bf.fold_hypotheses]
        score = np.array([g[bf._window].max() for g in grids])
        h = int(choose_fold(score[None], bf.fold_hypotheses, bf.fold_margin_db)[0]) if len(grids) > 1 else 0
        g = grids[h]
        kz, ky = np.unravel_index(np.argmax(g), g.shape)
        top2 = np.sort(g.ravel())[-2:]
        u_y = bf._u_y[ky] + _parabola(g[kz][None], np.array([ky]))[0] * (2.0 / bf.m_y)
        u_z = bf._u_z[kz] + _parabola(g[:, ky][None], np.array([kz]))[0] * (2.0 / bf.m_z)
        for key, val in zip(out, (h, (kz, ky), u_y, u_z, g[kz, ky], score, (top2[1] - top2[0]) / top2[1])):
            out[key].append(val)
    return {k: np.asarray(val) for k, val in out.items()}


def angles(u_y: np.ndarray, u_z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norm = np.maximum(np.hypot(u_y, u_z), 1.0)
    u_y, u_z = u_y / norm, u_z / norm
    return np.arctan2(u_y, np.sqrt(np.clip(1 - u_y**2 - u_z**2, 0, None))), np.arcsin(np.clip(u_z, -1, 1))


def check_against_reference(bf: FftBeamformer, preset, x: np.ndarray, v: np.ndarray) -> None:
    ref = reference_estimate(bf, preset, x, v)
    est = bf(x, v)
    np.testing.assert_allclose(bf.fold_scores(x, v), ref["score"], rtol=2e-5)
    # a fold decided by more than float rounding is the reference's
    ratio_db = 10 * np.log10(ref["score"].max(axis=1) / ref["score"][:, 0])
    clear = np.abs(ratio_db - bf.fold_margin_db) > 1e-3
    assert np.array_equal(est.fold[clear], bf.fold_hypotheses[ref["h"][clear]])
    same = clear & (est.fold == bf.fold_hypotheses[ref["h"]]) & (ref["gap"] > 1e-4)
    assert same.mean() > 0.9
    np.testing.assert_allclose(est.beam_power[same], ref["peak"][same], rtol=2e-5)
    az, el = angles(ref["uy"], ref["uz"])
    assert np.max(np.abs(est.azimuth_rad[same] - az[same])) < 1e-5
    assert np.max(np.abs(est.elevation_rad[same] - el[same])) < 1e-5


@pytest.mark.parametrize("name", ["awr2243_cascade"])
def test_pruned_search_equals_full_grid_on_random_snapshots(name):
    """Noise-like snapshots (the flattest spectra, the least pruning) and targets in noise."""
    preset = load_preset(name)
    bf = FftBeamformer(preset)
    assert not bf._closed_form and bf._phased_rows.size and bf._coherent_rows.size
    rng = np.random.default_rng(3)
    n = 24
    noise = (rng.standard_normal((n, preset.n_virtual)) + 1j * rng.standard_normal((n, preset.n_virtual))) / 2**0.5
    yz = preset.virtual_positions_m[:, 1:] / (preset.wavelength_m / 2)
    u = np.stack([rng.uniform(-0.8, 0.8, n), rng.uniform(-0.3, 0.3, n)], axis=1)
    v = rng.uniform(-1, 1, n) * 3 * bf.max_velocity_mps
    m = np.repeat(np.arange(preset.n_tx), preset.n_rx)
    slot = np.exp(-2j * np.pi * (2 * v[:, None] / preset.wavelength_m) * m[None, :] * preset.chirp_period_s)
    target = 3.0 * np.exp(-1j * np.pi * u @ yz.T) * slot
    v_cell = (v + bf.max_velocity_mps) % (2 * bf.max_velocity_mps) - bf.max_velocity_mps
    x = np.concatenate([noise, noise + target]).astype(np.complex64)
    check_against_reference(bf, preset, x, np.concatenate([rng.uniform(-1, 1, n) * bf.max_velocity_mps, v_cell]))


def test_pruned_search_equals_full_grid_on_a_simulated_frame():
    """CA-CFAR detections of a synthesised cascade RD cube: targets, their sidelobes, noise cells."""
    preset = load_preset("awr2243_cascade")
    bf = FftBeamformer(preset)
    rng = np.random.default_rng(8)
    dv = preset.velocity_resolution_mps
    targets = [(rng.uniform(4, 40), math.radians(rng.uniform(-60, 60)), math.radians(rng.uniform(-10, 10)),
                rng.uniform(-40, 40) * dv, 0.05) for _ in range(6)]
    cube = synth_rd_cube(preset, targets, noise_std=1.0, rng=rng)
    power = (np.abs(cube) ** 2).sum(axis=0)
    det = run_cfar(power, CfarKind.CA, pfa=1e-3, n_channels=preset.n_virtual)
    r, d = np.nonzero(det.mask)
    assert 6 <= len(r) <= 400
    pick = rng.choice(len(r), min(40, len(r)), replace=False)
    x = cube[:, r[pick], d[pick]].T
    v = (d[pick] - cube.shape[2] // 2) * dv
    check_against_reference(bf, preset, x, v)


@pytest.mark.parametrize("name", ["default", "awr2243_cascade"])
def test_estimates_do_not_depend_on_the_batch(name):
    """A detection's estimate is the same whether it is beamformed alone or among others (the grid
    power is formed element-wise; only vector and scalar paths of a transcendental may differ)."""
    preset = load_preset(name)
    bf = FftBeamformer(preset)
    rng = np.random.default_rng(5)
    x = (rng.standard_normal((37, preset.n_virtual)) + 1j * rng.standard_normal((37, preset.n_virtual))
         ).astype(np.complex64)
    v = rng.uniform(-1, 1, 37) * bf.max_velocity_mps
    whole = bf(x, v)
    for chunk in (1, 5, 16):
        part = bf(x, v, chunk=chunk)
        assert np.array_equal(part.fold, whole.fold), chunk
        for name in ("azimuth_rad", "elevation_rad", "beam_power"):
            np.testing.assert_allclose(getattr(part, name), getattr(whole, name), rtol=1e-6, atol=1e-9)


def test_zero_snapshot_takes_the_first_grid_point():
    """All-zero beams: every column is a candidate and the peak is grid point (0, 0), as argmax gives it."""
    preset = load_preset("awr2243_cascade")
    bf = FftBeamformer(preset)
    est = bf(np.zeros((2, preset.n_virtual), dtype=np.complex64), np.zeros(2))
    assert np.all(est.beam_power == 0) and np.all(est.fold == 0)
    az, el = angles(np.full(2, bf._u_y[0]), np.full(2, bf._u_z[0]))
    np.testing.assert_allclose(est.azimuth_rad, az)
    np.testing.assert_allclose(est.elevation_rad, el)


def test_closed_form_pruned_peak_equals_the_whole_profile():
    """default: the peak and argmax of the row-pair profile from the pruned bins are the whole profile's."""
    preset = load_preset("default")
    bf = FftBeamformer(preset)
    assert bf._closed_form and bf._rows.size == 2
    rng = np.random.default_rng(12)
    f = (rng.standard_normal((2, 300, bf.m_y)) + 1j * rng.standard_normal((2, 300, bf.m_y))).astype(np.complex64)
    f[:, :100] *= np.exp(1j * np.pi * np.linspace(0, 3, bf.m_y)).astype(np.complex64)  # peaked profiles
    f[:, 290:] = 0  # all-zero beams: the first bin
    bound = bf._pair_bound(f)
    for limit in (bf._window_limit, bf._visible_limit):
        p, _ = bf._profile(f, limit)
        assert np.all(bound >= p)
        peak, at = bf._pair_peak(f, bound, np.arange(300), limit)
        assert np.array_equal(peak, p.max(axis=1)) and np.array_equal(at, p.argmax(axis=1))
