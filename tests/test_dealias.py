"""TDM Doppler de-aliasing: folds recovered from the ray-traced simulator, a naive twin of the
fold test, and the Doppler ego velocity at highway speed."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from mmemp.baselines.angle import FftBeamformer, detections_to_pointcloud
from mmemp.baselines.dealias import (
    choose_fold,
    doppler_fold,
    fold_candidates,
    fold_compensation,
    tdm_compensation,
    unfold_velocity,
)
from mmemp.odometry.sceneflow import doppler_ego_velocity
from simtest.radar.presets import load_preset


@pytest.fixture(scope="module")
def preset():
    return load_preset("default")


def snapshots(preset, az, el, v, snr_db, rng):
    """[D, C] cell snapshots of point targets (the simulator's phase model) and their cell velocity [D].

    Array phase ``exp(-j 2 pi u.p_c / lambda)``, TDM slot phase ``exp(-j 2 pi f_D m T_c)`` of the
    true velocity, unit complex noise per channel, amplitude sqrt(SNR); the cell is the Doppler
    bin of the folded velocity.
    """
    az, el, v = (np.atleast_1d(np.asarray(a, float)) for a in (az, el, v))
    u = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    m = np.repeat(np.arange(preset.n_tx), preset.n_rx)
    x = np.exp(-2j * np.pi * (u @ preset.virtual_positions_m.T) / preset.wavelength_m)
    x *= np.exp(-2j * np.pi * (2 * v / preset.wavelength_m)[:, None] * m[None, :] * preset.chirp_period_s)
    x *= np.sqrt(10 ** (np.asarray(snr_db, float) / 10))
    x += (rng.standard_normal(x.shape) + 1j * rng.standard_normal(x.shape)) / math.sqrt(2)
    dv, v_max = preset.velocity_resolution_mps, preset.max_velocity_mps
    v_cell = np.round((np.mod(v + v_max, 2 * v_max) - v_max) / dv) * dv
    return x, v_cell


# -- the ray-traced simulator ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def simulated(tmp_path_factory, preset):
    """One frame of two point targets moving radially at 1.5 and 0.5 v_max (real simulator)."""
    from conftest import scene_toml

    from simtest.radar.simulator import RadarSimulator, frame_rng
    from simtest.scenario import load_scene
    from simtest.world.radio_scene import RadioScene

    v_max = preset.max_velocity_mps
    targets = {"fast": (16.0, math.radians(20.0), 1.5 * v_max), "slow": (23.0, math.radians(-25.0), 0.5 * v_max)}
    objects = []
    for name, (r, az, v) in targets.items():
        pos = [r * math.cos(az), r * math.sin(az), 1.0]  # radar at 1 m: elevation 0
        vel = [-v * math.cos(az), -v * math.sin(az), 0.0]  # approaching along the line of sight
        objects.append({"name": name, "shape": "point", "rcs_m2": 5.0, "position_m": pos, "velocity_mps": vel})
    path = tmp_path_factory.mktemp("dealias") / "two_points.toml"
    path.write_text(scene_toml(objects, name="two_points"))
    with warnings.catch_warnings():  # the scene is meant to alias: its speed warning is expected
        warnings.simplefilter("ignore")
        sc = load_scene(path)
    frame = RadarSimulator(sc.radar.preset, noise=True)(RadioScene(sc), 0.0, frame_rng(sc.seed, 0))
    return targets, frame


def peak_cell(rd_cube, preset, r, v):
    """Strongest cell within two bins of the target's range and folded velocity."""
    n_d = rd_cube.shape[2]
    v_max = preset.max_velocity_mps
    v_read = np.mod(v + v_max, 2 * v_max) - v_max
    r0 = int(round(r / preset.range_resolution_m))
    d0 = int(round(v_read / preset.velocity_resolution_mps)) + n_d // 2
    power = (np.abs(rd_cube) ** 2).sum(axis=0)
    rs, ds = np.arange(r0 - 2, r0 + 3), np.arange(d0 - 2, d0 + 3) % n_d
    i, j = np.unravel_index(np.argmax(power[np.ix_(rs, ds)]), (5, 5))
    return int(rs[i]), int(ds[j])


def test_simulated_target_beyond_vmax_is_unfolded(simulated, preset):
    targets, frame = simulated
    cube = frame.rd_cube
    mask = np.zeros(cube.shape[1:], dtype=bool)
    cells = {name: peak_cell(cube, preset, r, v) for name, (r, _, v) in targets.items()}
    for rc in cells.values():
        mask[rc] = True
    cloud = detections_to_pointcloud(cube, mask, preset)
    plain = detections_to_pointcloud(cube, mask, preset, beamformer=FftBeamformer(preset, dealias=False))
    folds = doppler_fold(cloud.radial_velocity_mps, cloud.doppler_bin, n_doppler=cube.shape[2],
                         velocity_resolution_mps=preset.velocity_resolution_mps,
                         max_velocity_mps=preset.max_velocity_mps)
    for name, (_r, az, v) in targets.items():
        i = int(np.flatnonzero((cloud.range_bin == cells[name][0]) & (cloud.doppler_bin == cells[name][1]))[0])
        assert abs(cloud.radial_velocity_mps[i] - v) <= preset.velocity_resolution_mps, name
        assert abs(cloud.azimuth_rad[i] - az) <= preset.azimuth_resolution_rad / 2, name
        assert folds[i] == (1 if name == "fast" else 0)
        if name == "fast":
            # without the test the target reads 2 v_max slower and its angle is pulled off
            v_read = v - 2 * preset.max_velocity_mps
            assert abs(plain.radial_velocity_mps[i] - v_read) <= preset.velocity_resolution_mps
            assert abs(plain.azimuth_rad[i] - az) > abs(cloud.azimuth_rad[i] - az) + math.radians(1.0)
        else:
            assert plain.radial_velocity_mps[i] == cloud.radial_velocity_mps[i]
            assert plain.azimuth_rad[i] == pytest.approx(cloud.azimuth_rad[i], abs=1e-6)


# -- the pure functions ----------------------------------------------------------------------------

def test_fold_candidates_keep_one_fold_per_residue():
    assert fold_candidates(2, 3).tolist() == [0, 1, -1]  # +-2 read as -+1 with three TX slots
    assert fold_candidates(2, 12).tolist() == [0, 1, -1, 2, -2]
    assert fold_candidates(3, 2).tolist() == [0, 1]
    assert fold_candidates(0, 3).tolist() == [0]
    with pytest.raises(ValueError):
        fold_candidates(-1, 3)


def test_fold_phase_is_the_slot_phase_of_two_vmax(preset):
    """Compensating v + k 2 v_max equals compensating v times the fold's TX phase."""
    m = np.repeat(np.arange(preset.n_tx), preset.n_rx)
    v = np.array([-7.3, 0.0, 11.9])
    folds = np.array([0, 1, -1, 2])
    got = tdm_compensation(v, folds, m, wavelength_m=preset.wavelength_m, chirp_period_s=preset.chirp_period_s,
                           n_tx=preset.n_tx)
    v_true = unfold_velocity(v[:, None], folds[None, :], preset.max_velocity_mps)  # [D, H]
    direct = np.exp(2j * np.pi * (2 * v_true / preset.wavelength_m)[..., None] * (m * preset.chirp_period_s))
    np.testing.assert_allclose(got, direct, atol=1e-9)
    # folds 2 and -1 are the same phases with three slots
    fc = fold_compensation(np.array([2, -1]), m, preset.n_tx)
    np.testing.assert_allclose(fc[0], fc[1], atol=1e-12)


def test_choose_fold_needs_the_margin():
    folds = np.array([0, 1, -1])
    scores = np.array([[10.0, 13.0, 1.0],   # +1.1 dB over fold 0: ambiguous at 1.5 dB, keep 0
                       [10.0, 15.0, 1.0],   # +1.8 dB: fold 1
                       [10.0, 1.0, 30.0],   # fold -1
                       [10.0, 9.0, 9.5]])   # fold 0 best
    assert folds[choose_fold(scores, folds, 1.5)].tolist() == [0, 1, -1, 0]
    assert folds[choose_fold(scores, folds, 0.0)].tolist() == [1, 1, -1, 0]
    with pytest.raises(ValueError):
        choose_fold(scores, np.array([1, 2, 3]), 1.5)


def test_doppler_fold_reads_back_the_fold():
    n_d, dv, v_max = 64, 36.0 / 64, 18.0
    bins = np.array([5, 32, 60])
    k = np.array([1, 0, -1])
    v = unfold_velocity((bins - n_d // 2) * dv, k, v_max)
    got = doppler_fold(v, bins, n_doppler=n_d, velocity_resolution_mps=dv, max_velocity_mps=v_max)
    assert got.tolist() == [1, 0, -1]


# -- fast test against a naive twin ---------------------------------------------------------------

def naive_fold_scores(bf: FftBeamformer, preset, x, v_cell, n_uz=201):
    """[D, H] fold-test scores by explicit loops over detections, hypotheses and channels.

    Steering sum ``sum_c x_c exp(+j 2 pi f_D m_c T_c) exp(+j pi (u_y y_c + u_z z_c))`` on the
    FFT's azimuth grid and, per azimuth bin, a fine elevation grid over ``|u_z| <= sin(30 deg)``
    within the visible region (its edges included), max over both.
    """
    lam = preset.wavelength_m
    yz = preset.virtual_positions_m[:, 1:] / (lam / 2)
    u_y = np.fft.fftfreq(bf.m_y) * 2.0
    limit = np.minimum(math.sin(math.radians(30)), np.sqrt(1.0 - u_y**2))  # window and visible region
    uz = np.linspace(-1.0, 1.0, n_uz)[:, None] * limit[None, :]  # [n_uz, m_y], edges included
    uy = np.broadcast_to(u_y, uz.shape)
    out = np.zeros((len(x), len(bf.fold_hypotheses)))
    for d in range(len(x)):
        for h, k in enumerate(bf.fold_hypotheses):
            v = v_cell[d] + k * 2 * preset.max_velocity_mps
            beam = np.zeros(uy.shape, dtype=complex)
            for c in range(preset.n_virtual):
                m = c // preset.n_rx
                slot = np.exp(2j * np.pi * (2 * v / lam) * m * preset.chirp_period_s)
                beam += x[d, c] * slot * np.exp(1j * np.pi * (uy * yz[c, 0] + uz * yz[c, 1]))
            out[d, h] = np.max(np.abs(beam) ** 2)
    return out


def test_fold_test_matches_naive_twin(preset):
    rng = np.random.default_rng(11)
    n = 40
    az = rng.uniform(-math.radians(60), math.radians(60), n)
    el = rng.uniform(-math.radians(5), math.radians(5), n)
    v = rng.uniform(-30, 30, n)
    x, v_cell = snapshots(preset, az, el, v, rng.uniform(0, 20, n)[:, None], rng)
    bf = FftBeamformer(preset)
    fast = bf.fold_scores(x, v_cell)
    slow = naive_fold_scores(bf, preset, x, v_cell)
    # the closed-form elevation maximum is the limit of the fine grid (single precision)
    np.testing.assert_allclose(fast, slow, rtol=2e-3)
    pick_fast = choose_fold(fast, bf.fold_hypotheses, bf.fold_margin_db)
    pick_slow = choose_fold(slow, bf.fold_hypotheses, bf.fold_margin_db)
    ratio_db = 10 * np.log10(slow.max(axis=1) / slow[:, 0])
    clear = np.abs(ratio_db - bf.fold_margin_db) > 0.05
    assert np.array_equal(pick_fast[clear], pick_slow[clear])
    est = bf(x, v_cell)
    assert np.array_equal(est.fold, bf.fold_hypotheses[pick_fast])


def test_folds_right_at_cfar_snr_and_unaliased_never_hurt(preset):
    """Highway-like speeds, 15 dB per channel: every fold right; fold-0 targets at 0 dB stay fold 0."""
    rng = np.random.default_rng(5)
    bf = FftBeamformer(preset)
    assert bf.dealias and bf.fold_gap_db > 3.0
    n = 400
    az = rng.uniform(-math.radians(60), math.radians(60), n)
    v = np.concatenate([rng.uniform(20, 30, n // 2), rng.uniform(-30, -20, n // 2)])
    x, v_cell = snapshots(preset, az, np.zeros(n), v, 15.0, rng)
    est = bf(x, v_cell)
    assert np.all(np.abs(est.radial_velocity_mps - v) <= preset.velocity_resolution_mps)
    assert np.max(np.abs(est.azimuth_rad - az)) < preset.azimuth_resolution_rad / 2
    x0, v0 = snapshots(preset, az, np.zeros(n), rng.uniform(-15, 15, n), 0.0, rng)
    assert np.mean(bf(x0, v0).fold == 0) >= 0.99


# -- the Doppler ego velocity at highway speed -------------------------------------------------------

def test_ego_velocity_uses_unfolded_velocities(preset):
    """A radar at 25 m/s (> v_max) over static scatterers: right only with the folds resolved.

    Scatterers within +-40 deg of the road ahead all approach faster than v_max (25 cos 40 deg =
    19 m/s), so every folded reading is off by 2 v_max.
    """
    rng = np.random.default_rng(2)
    n = 150
    v_radar = np.array([25.0, 0.0, 0.0])
    az = rng.uniform(-math.radians(40), math.radians(40), n)
    el = rng.uniform(-math.radians(3), math.radians(3), n)
    r = rng.uniform(5, 45, n)
    u = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    v_static = u @ v_radar  # positive approaching
    snr = rng.uniform(3, 25, n)
    x, v_cell = snapshots(preset, az, el, v_static, snr[:, None], rng)
    on = FftBeamformer(preset)(x, v_cell)
    off = FftBeamformer(preset, dealias=False)(x, v_cell)
    xyz = r[:, None] * u
    v_on, _ = doppler_ego_velocity(xyz, on.radial_velocity_mps)
    v_off, _ = doppler_ego_velocity(xyz, off.radial_velocity_mps)
    assert np.linalg.norm(v_on - v_radar) < 0.3
    assert np.linalg.norm(v_off - v_radar) > 5.0
    # a third of the points with their fold left at 0 (as the test does at low SNR): outliers of
    # the plain fit, inliers at their corrected fold with the fold step
    step = 2 * preset.max_velocity_mps
    wrong = np.arange(n) % 3 == 0
    vr = np.where(wrong, v_cell, on.radial_velocity_mps)
    v_plain, res_plain = doppler_ego_velocity(xyz, vr)
    v_step, res_step = doppler_ego_velocity(xyz, vr, fold_step_mps=step)
    assert np.linalg.norm(v_plain - v_radar) < 0.3 and np.linalg.norm(v_step - v_radar) < 0.3
    assert np.all(np.abs(res_plain[wrong]) > 30.0)
    assert np.median(np.abs(res_step[wrong])) < 0.3
    assert np.all(np.abs(res_step) <= step / 2 + 1e-9)


def test_static_scene_prior_gives_static_points_their_fold(preset):
    """At low SNR the test leaves many aliased static points at fold 0; the frame prior fixes them."""
    from mmemp.baselines.angle import static_scene_folds

    rng = np.random.default_rng(8)
    n = 200
    v_radar = np.array([25.0, 0.0, 0.0])
    az = rng.uniform(-math.radians(40), math.radians(40), n)
    u = np.stack([np.cos(az), np.sin(az), np.zeros(n)], axis=1)
    x, v_cell = snapshots(preset, az, np.zeros(n), u @ v_radar, rng.uniform(0, 8, n)[:, None], rng)
    bf = FftBeamformer(preset)
    est = bf(x, v_cell)
    prior = static_scene_folds(bf, x, v_cell, est)
    truth = np.rint((u @ v_radar - v_cell) / (2 * preset.max_velocity_mps))
    assert np.mean(est.fold == truth) < 0.9  # the test alone misses some at these SNRs
    assert np.mean(prior.fold == truth) >= 0.97
    again = (est.fold == 0) & (prior.fold != 0)
    assert again.any()
    forced = bf(x[again], v_cell[again], folds=prior.fold[again])
    np.testing.assert_allclose(prior.azimuth_rad[again], forced.azimuth_rad)
    err_prior, err_test = (np.median(np.abs(e.azimuth_rad[again] - az[again])) for e in (prior, est))
    assert err_prior < err_test
