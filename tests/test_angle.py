"""FFT angle estimation and detections -> point cloud, on RD cubes synthesised here."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.constants import speed_of_light
from scipy.signal.windows import hann

from mmemp.baselines.angle import FftBeamformer, detections_to_pointcloud
from mmemp.baselines.cfar import CfarKind, run_cfar
from mmemp.pointcloud import PointCloud, label_from_cells
from simtest.radar.presets import load_preset


def direction(az: float, el: float) -> np.ndarray:
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def synth_rd_cube(preset, targets, noise_std=0.0, rng=None) -> np.ndarray:
    """Point targets -> ADC cube [C, chirp, sample] -> RD cube [C, range, doppler].

    Each target is (range_m, azimuth_rad, elevation_rad, radial_velocity_mps, amplitude). Beat
    ``exp(+j 2 pi S tau t_fast)``, slow time ``exp(-j 2 pi f_D t_slow)`` with ``t_slow = (k n_tx +
    m) T_c``, spatial ``exp(-j 2 pi u.p_c / lambda)``; complex noise of std ``noise_std`` per
    ADC sample. Processing: unit-sum periodic Hann windows, FFT over samples, IFFT x K over
    chirps, fftshift along Doppler.
    """
    n_c, n_k, n_s = preset.n_virtual, preset.chirps_per_tx, preset.samples_per_chirp
    t_fast = np.arange(n_s) / preset.sample_rate_hz
    m = np.repeat(np.arange(preset.n_tx), preset.n_rx)
    t_slow = (np.arange(n_k)[None, :] * preset.n_tx + m[:, None]) * preset.chirp_period_s  # [C, K]
    adc = np.zeros((n_c, n_k, n_s), dtype=np.complex128)
    for rng_m, az, el, v, amp in targets:
        tau = 2 * rng_m / speed_of_light
        f_d = 2 * v / preset.wavelength_m
        spatial = np.exp(-2j * np.pi * preset.virtual_positions_m @ direction(az, el) / preset.wavelength_m)
        slow = np.exp(-2j * np.pi * f_d * t_slow)
        beat = np.exp(2j * np.pi * preset.slope_hz_per_s * tau * t_fast)
        adc += amp * spatial[:, None, None] * slow[:, :, None] * beat[None, None, :]
    if noise_std > 0:
        white = rng.standard_normal(adc.shape) + 1j * rng.standard_normal(adc.shape)
        adc += noise_std / math.sqrt(2) * white
    wr, wd = hann(n_s, sym=False), hann(n_k, sym=False)
    x = np.fft.fft(adc * (wr / wr.sum()), axis=2)
    x = np.fft.ifft(x * (wd / wd.sum())[None, :, None], axis=1) * n_k
    x = np.fft.fftshift(x, axes=1)
    return x.transpose(0, 2, 1).astype(np.complex64)


def peak_cell(cube: np.ndarray, range_m: float, v: float, preset) -> tuple[int, int]:
    """The strongest cell within two bins of a target's nominal cell."""
    n_d = cube.shape[2]
    r0 = int(round(range_m / preset.range_resolution_m))
    d0 = int(round(v / preset.velocity_resolution_mps)) % n_d + n_d // 2
    power = (np.abs(cube) ** 2).sum(axis=0)
    rs = np.arange(r0 - 2, r0 + 3)
    ds = np.arange(d0 - 2, d0 + 3) % n_d
    sub = power[np.ix_(rs, ds)]
    i, j = np.unravel_index(np.argmax(sub), sub.shape)
    return int(rs[i]), int(ds[j])


def estimate_at_peak(preset, target, beamformer=None, velocity_override=None):
    cube = synth_rd_cube(preset, [target])
    r, d = peak_cell(cube, target[0], target[3], preset)
    v_cell = (d - cube.shape[2] // 2) * preset.velocity_resolution_mps
    bf = beamformer or FftBeamformer(preset)
    v_in = v_cell if velocity_override is None else velocity_override
    return bf(cube[:, r, d][None, :], np.array([v_in]))


@pytest.mark.parametrize("name", ["default", "cascade"])
def test_azimuth_within_half_resolution(name):
    preset = load_preset(name)
    rng = np.random.default_rng(4)
    half_res = preset.azimuth_resolution_rad / 2
    v_max = preset.max_velocity_mps
    worst = 0.0
    for _ in range(12):
        az = rng.uniform(-math.radians(60), math.radians(60))
        target = (rng.uniform(5, 40), az, 0.0, rng.uniform(-0.9, 0.9) * v_max, 1.0)
        est = estimate_at_peak(preset, target)
        worst = max(worst, abs(est.azimuth_rad[0] - az))
    # Without noise the refined peak is far better than the bound.
    assert worst < half_res / 4, (math.degrees(worst), math.degrees(half_res))
    # With thermal noise at 10 dB per channel and cell the bound still holds.
    n_s, n_k = preset.samples_per_chirp, preset.chirps_per_tx
    wr, wd = hann(n_s, sym=False), hann(n_k, sym=False)
    cell_noise = (wr**2).sum() / wr.sum() ** 2 * (wd**2).sum() / wd.sum() ** 2
    amp = math.sqrt(10 * cell_noise)
    for _ in range(6):
        az = rng.uniform(-math.radians(60), math.radians(60))
        target = (rng.uniform(5, 40), az, 0.0, rng.uniform(-0.9, 0.9) * v_max, amp)
        cube = synth_rd_cube(preset, [target], noise_std=1.0, rng=rng)
        r, d = peak_cell(cube, target[0], target[3], preset)
        v_cell = (d - n_k // 2) * preset.velocity_resolution_mps
        est = FftBeamformer(preset)(cube[:, r, d][None, :], np.array([v_cell]))
        assert abs(est.azimuth_rad[0] - az) < half_res


def test_tdm_compensation_is_what_makes_moving_targets_right():
    preset = load_preset("default")
    az = math.radians(20)
    target = (15.0, az, 0.0, 0.8 * preset.max_velocity_mps, 1.0)
    good = estimate_at_peak(preset, target)
    bad = estimate_at_peak(preset, target, velocity_override=0.0)
    assert abs(good.azimuth_rad[0] - az) < preset.azimuth_resolution_rad / 8
    assert abs(bad.azimuth_rad[0] - az) > preset.azimuth_resolution_rad / 4


@pytest.mark.parametrize("name,cases", [("cascade", [(0, 5), (-20, -6), (30, 3)]),
                                        ("default", [(10, 10), (-30, -15), (0, 20)])])
def test_elevation_within_half_resolution(name, cases):
    preset = load_preset(name)
    for az_deg, el_deg in cases:
        target = (20.0, math.radians(az_deg), math.radians(el_deg), 1.0, 1.0)
        est = estimate_at_peak(preset, target)
        assert abs(est.elevation_rad[0] - math.radians(el_deg)) < preset.elevation_resolution_rad / 2
        assert abs(est.azimuth_rad[0] - math.radians(az_deg)) < preset.azimuth_resolution_rad / 2


def test_alias_resolution_cascade():
    preset = load_preset("cascade")
    v_true = 1.6 * preset.max_velocity_mps  # reads as v_true - 2 v_max
    az = math.radians(-15)
    target = (18.0, az, 0.0, v_true, 1.0)
    plain = estimate_at_peak(preset, target, beamformer=FftBeamformer(preset, dealias=False))
    resolved = estimate_at_peak(preset, target, beamformer=FftBeamformer(preset, dealias=True))
    assert resolved.fold[0] == 1
    assert abs(resolved.radial_velocity_mps[0] - v_true) < preset.velocity_resolution_mps
    assert abs(resolved.azimuth_rad[0] - az) < preset.azimuth_resolution_rad / 2
    v_read = v_true - 2 * preset.max_velocity_mps
    assert abs(plain.radial_velocity_mps[0] - v_read) < preset.velocity_resolution_mps


def test_cfar_to_pointcloud_recovers_targets_and_snr():
    """End to end: noise + three targets -> CA-CFAR -> points at the right place, speed and SNR."""
    preset = load_preset("default")
    rng = np.random.default_rng(9)
    noise_std = 1.0
    # per-channel noise power of one RD cell with unit-sum windows
    wr, wd = hann(preset.samples_per_chirp, sym=False), hann(preset.chirps_per_tx, sym=False)
    cell_noise = noise_std**2 * (wr**2).sum() / wr.sum() ** 2 * (wd**2).sum() / wd.sum() ** 2
    snr_db = 20.0
    amp = math.sqrt(cell_noise * 10 ** (snr_db / 10))
    dr, dv = preset.range_resolution_m, preset.velocity_resolution_mps
    targets = [(60 * dr, math.radians(-25), 0.0, 10 * dv, amp),  # on bin centres
               (130 * dr, math.radians(5), 0.0, -17 * dv, amp),
               (200 * dr, math.radians(40), 0.0, 3 * dv, amp)]
    cube = synth_rd_cube(preset, targets, noise_std, rng)
    power = (np.abs(cube) ** 2).sum(axis=0)
    det = run_cfar(power, CfarKind.CA, pfa=1e-5, n_channels=preset.n_virtual)
    cloud = detections_to_pointcloud(cube, det.mask, preset, noise_power=preset.n_virtual * cell_noise)
    assert isinstance(cloud, PointCloud) and len(cloud) >= 3
    for rng_m, az, el, v, _ in targets:
        truth = rng_m * direction(az, el)
        near = np.linalg.norm(cloud.xyz_m - truth, axis=1) < 2.0
        assert near.any()
        best = np.flatnonzero(near)[np.argmax(cloud.snr_db[near])]
        assert abs(cloud.range_m[best] - rng_m) < dr / 2
        assert abs(cloud.radial_velocity_mps[best] - v) < dv / 2
        assert abs(cloud.azimuth_rad[best] - az) < preset.azimuth_resolution_rad / 2
        assert abs(cloud.snr_db[best] - snr_db) < 1.5
    # the median-based noise estimate agrees with the true noise level
    auto = detections_to_pointcloud(cube, det.mask, preset)
    assert np.max(np.abs(auto.snr_db - cloud.snr_db)) < 0.5


def test_pointcloud_select_concatenate_save_load(tmp_path):
    rng = np.random.default_rng(2)
    n = 50
    cloud = PointCloud.from_spherical(
        range_m=rng.uniform(1, 40, n), azimuth_rad=rng.uniform(-1, 1, n),
        elevation_rad=rng.uniform(-0.2, 0.2, n),
        radial_velocity_mps=rng.normal(size=n), snr_db=rng.uniform(10, 30, n),
        range_bin=rng.integers(0, 256, n), doppler_bin=rng.integers(0, 64, n))
    # xyz is range times the unit direction of (az, el) in the radar frame
    np.testing.assert_allclose(np.linalg.norm(cloud.xyz_m, axis=1), cloud.range_m)
    np.testing.assert_allclose(np.arctan2(cloud.xyz_m[:, 1], cloud.xyz_m[:, 0]), cloud.azimuth_rad)
    assert not cloud.labelled and len(cloud) == n
    with pytest.raises(ValueError):
        cloud.xyz_m[0, 0] = 1.0  # read-only
    frac = rng.uniform(size=(256, 64))
    oid = rng.integers(-1, 5, size=(256, 64))
    labelled = label_from_cells(cloud, frac, oid)
    assert np.array_equal(labelled.is_multipath, frac[cloud.range_bin, cloud.doppler_bin] > 0.5)
    assert np.array_equal(labelled.object_id, oid[cloud.range_bin, cloud.doppler_bin])
    near = labelled.select(labelled.range_m < 20)
    assert len(near) == int(np.sum(cloud.range_m < 20)) and near.labelled
    both = PointCloud.concatenate([near, labelled.select(labelled.range_m >= 20)])
    assert len(both) == n and both.labelled
    assert len(PointCloud.concatenate([near, cloud])) == len(near) + n  # labels dropped, points kept
    path = both.save(tmp_path / "frame_000")
    back = PointCloud.load(path)
    for name, a in both.arrays().items():
        assert np.array_equal(getattr(back, name), a), name
    empty = PointCloud.load(PointCloud.empty().save(tmp_path / "empty.npz"))
    assert len(empty) == 0 and not empty.labelled
