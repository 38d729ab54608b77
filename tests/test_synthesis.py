"""FMCW synthesis and processing against their obvious twins (no ray tracer needed)."""

from __future__ import annotations

import numpy as np
import pytest

from simtest.radar.paths import RadarPaths
from simtest.radar.presets import load_preset
from simtest.radar.processing import hann_power_response, hann_response, integrate, range_doppler
from simtest.radar.synthesis import element_gain, synthesize_adc, synthesize_adc_direct
from simtest.truth.radar import cell_energy, cell_truth


def random_paths(rng: np.random.Generator, n: int, preset, multipath_every: int = 3) -> RadarPaths:
    rng_m = rng.uniform(2, 45, n)
    az = rng.uniform(-0.8, 0.8, n)
    el = rng.uniform(-0.2, 0.2, n)
    u = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    types = np.zeros((n, 3), np.uint8)
    types[:, 0] = 2
    types[::multipath_every, 1] = 1
    objects = np.where(types > 0, rng.integers(0, 4, (n, 3)), -1).astype(np.int32)
    return RadarPaths(
        a=(rng.normal(size=n) + 1j * rng.normal(size=n)) * 1e-6, tau_s=2 * rng_m / 299792458.0,
        doppler_hz=rng.uniform(-8000, 8000, n), u_tx_radar=u, u_rx_radar=u,
        interaction_types=types, objects=objects, vertices_world_m=rng.normal(size=(n, 3, 3)))


def naive_adc(paths: RadarPaths, p) -> np.ndarray:
    """The signal model of simtest.radar.synthesis written as a plain loop over paths."""
    C, K, S = p.n_virtual, p.chirps_per_tx, p.samples_per_chirp
    out = np.zeros((C, K, S), np.complex128)
    t_fast = np.arange(S) / p.sample_rate_hz
    lam = p.wavelength_m
    for i in range(len(paths)):
        tau, fd = paths.tau_s[i], paths.doppler_hz[i]
        if not 0 <= p.slope_hz_per_s * tau - fd < p.sample_rate_hz:
            continue
        g = element_gain(paths.u_tx_radar[i:i + 1], p, p.tx_gain_dbi)[0] * element_gain(
            paths.u_rx_radar[i:i + 1], p, p.rx_gain_dbi)[0]
        amp = np.sqrt(p.tx_power_w * g) * paths.a[i] * np.exp(2j * np.pi * p.fc_hz * tau)
        for m in range(p.n_tx):
            for n in range(p.n_rx):
                c = m * p.n_rx + n
                spatial = np.exp(-2j * np.pi * (paths.u_tx_radar[i] @ p.tx_positions_m[m]
                                                + paths.u_rx_radar[i] @ p.rx_positions_m[n]) / lam)
                for k in range(K):
                    t_slow = (k * p.n_tx + m) * p.chirp_period_s
                    # each chirp's own delay (range migration), first order in the motion
                    tau_k = tau + (0.0 if paths.delay_rate is None else paths.delay_rate[i] * t_slow)
                    out[c, k] += amp * spatial * np.exp(-2j * np.pi * fd * t_slow) * np.exp(
                        2j * np.pi * (p.slope_hz_per_s * tau_k - fd) * t_fast)
    return out


def test_fast_synthesis_matches_plain_loop():
    p = load_preset("default")
    paths = random_paths(np.random.default_rng(0), 40, p)
    slow = naive_adc(paths, p)
    for fast in (synthesize_adc(paths, p), synthesize_adc_direct(paths, p)):
        assert np.linalg.norm(fast.astype(np.complex128) - slow) / np.linalg.norm(slow) < 1e-4
        # and cell by cell, relative to the strongest sample
        assert np.abs(fast - slow).max() < 1e-4 * np.abs(slow).max()


def test_migrating_synthesis_matches_plain_loop():
    from dataclasses import replace

    p = load_preset("default")
    rng = np.random.default_rng(7)
    paths = random_paths(rng, 30, p)
    v = rng.uniform(-35, 35, len(paths))  # radial speeds [m/s], approaching positive
    paths = replace(paths, doppler_hz=2 * v / p.wavelength_m, delay_rate=-2 * v / 299792458.0)
    slow = naive_adc(paths, p)
    frozen = naive_adc(replace(paths, delay_rate=None), p)
    assert np.linalg.norm(frozen - slow) / np.linalg.norm(slow) > 0.1  # migration matters at these speeds
    for fast in (synthesize_adc(paths, p, dtype=np.complex128), synthesize_adc_direct(paths, p, dtype=np.complex128)):
        assert np.linalg.norm(fast - slow) / np.linalg.norm(slow) < 1e-5


def test_nufft_and_dense_synthesis_agree_on_many_paths():
    p = load_preset("default")
    paths = random_paths(np.random.default_rng(5), 3000, p)
    a = synthesize_adc(paths, p, dtype=np.complex128)
    b = synthesize_adc_direct(paths, p, dtype=np.complex128)
    assert np.linalg.norm(a - b) / np.linalg.norm(b) < 1e-6


@pytest.mark.parametrize("preset", ["default", "cascade"])
def test_point_target_lands_in_its_range_and_doppler_bin(preset):
    p = load_preset(preset)
    v = 0.6 * p.max_velocity_mps
    r = 23.37
    u = np.array([[1.0, 0.0, 0.0]])
    paths = RadarPaths(a=np.array([1e-5 + 0j]), tau_s=np.array([2 * r / 299792458.0]),
                       doppler_hz=np.array([2 * v / p.wavelength_m]), u_tx_radar=u, u_rx_radar=u,
                       interaction_types=np.array([[2]], np.uint8), objects=np.array([[0]], np.int32),
                       vertices_world_m=np.zeros((1, 1, 3)))
    rdm = integrate(range_doppler(synthesize_adc(paths, p)))
    ri, di = np.unravel_index(np.argmax(rdm), rdm.shape)
    assert abs(p.range_axis_m()[ri] - r) <= p.range_resolution_m
    assert abs(p.velocity_axis_mps()[di] - v) <= p.velocity_resolution_mps
    # unit-sum windows: the peak cell holds the received power per channel (less scalloping)
    power = p.tx_power_w * 10 ** ((p.tx_gain_dbi + p.rx_gain_dbi) / 10) * 1e-10
    assert 0.6 < rdm.max() / (p.n_virtual * power) <= 1.0 + 1e-6


def test_hann_responses_match_fft():
    n = 64
    w = np.hanning(n + 1)[:-1]
    w /= w.sum()
    for beta in (3.0, 3.3, 10.77, 63.5):
        spec = np.fft.fft(w * np.exp(2j * np.pi * np.arange(n) * beta / n))
        delta = beta - np.arange(n)
        assert np.allclose(np.abs(spec) ** 2, np.abs(hann_response(delta, n)) ** 2, atol=1e-12)
        assert np.allclose(np.abs(spec) ** 2, hann_power_response(delta, n), atol=1e-6)


def test_cell_truth_equals_rdm_of_each_path_alone():
    p = load_preset("default")
    paths = random_paths(np.random.default_rng(1), 6, p)
    for i in range(len(paths)):
        one = paths.select(np.arange(len(paths)) == i)
        rdm = integrate(range_doppler(synthesize_adc(one, p, dtype=np.complex128)))
        assert np.allclose(cell_energy(one, p), rdm, rtol=1e-4, atol=rdm.max() * 1e-6)


def test_cell_truth_splits_real_and_multipath():
    p = load_preset("default")
    paths = random_paths(np.random.default_rng(2), 30, p)
    ct = cell_truth(paths, p, n_objects=4)
    mp = paths.is_multipath
    assert np.allclose(ct.energy_real_w, cell_energy(paths.select(~mp), p), rtol=1e-5)
    assert np.allclose(ct.energy_multipath_w, cell_energy(paths.select(mp), p), rtol=1e-5)
    f = ct.multipath_fraction[np.isfinite(ct.multipath_fraction)]
    assert f.min() >= 0 and f.max() <= 1


def cascade_paths(rng: np.random.Generator, n: int, p, migrate: bool) -> RadarPaths:
    """Random paths on ``p`` with received powers spread over 60 dB and, with ``migrate``, delays moving at
    speeds up to 30 m/s (up to 0.5 range bins of migration on ``awr2243_cascade``)."""
    from dataclasses import replace

    paths = random_paths(rng, n, p)
    paths = replace(paths, a=paths.a / np.abs(paths.a) * 10 ** rng.uniform(-9, -6, n))
    if not migrate:
        return paths
    v = rng.uniform(-30, 30, n)
    return replace(paths, doppler_hz=2 * v / p.wavelength_m, delay_rate=-2 * v / 299792458.0)


@pytest.mark.parametrize("migrate", [False, True])
def test_cascade_synthesis_matches_dense_twin(migrate):
    """The frame's complex64 cube on the 192-channel cascade against the dense twin, migration off and on:
    relative error at the NUFFT accuracy, and in every RD cell far under the thermal noise of one cell."""
    from simtest.radar.processing import noise_cell_power_w
    from simtest.radar.synthesis import NUFFT_EPS, migration_bins

    p = load_preset("awr2243_cascade")
    paths = cascade_paths(np.random.default_rng(11), 400, p, migrate)
    if migrate:
        assert np.abs(migration_bins(paths, p)).max() > 0.3
    dense = synthesize_adc_direct(paths, p, dtype=np.complex128)
    fast = synthesize_adc(paths, p)                       # the simulator's call: complex64, default eps
    assert fast.dtype == np.complex64
    rel = np.linalg.norm(fast - dense) / np.linalg.norm(dense)
    assert rel < 5 * NUFFT_EPS[np.dtype(np.complex64)]
    # the dynamic range the truth needs: the error of the strongest cell's frame stays 40 dB under the noise
    # of one RD cell even with that cell 80 dB over it (here the paths are scaled so that it is)
    rd_err = integrate(range_doppler((fast - dense).astype(np.complex64)))
    rd_sig = integrate(range_doppler(dense.astype(np.complex64)))
    noise = p.n_virtual * noise_cell_power_w(p.noise_power_w, p.samples_per_chirp, p.chirps_per_tx)
    scale = 1e8 * noise / rd_sig.max()                    # strongest cell 80 dB over the noise
    assert rd_err.max() * scale < 1e-4 * noise
    # and the complex128 path keeps its reference accuracy (the migration orders run at ORDER_EPS, 1e-6)
    full = synthesize_adc(paths, p, dtype=np.complex128)
    assert np.linalg.norm(full - dense) / np.linalg.norm(dense) < (1e-5 if migrate else 1e-6)


def test_synthesis_bits_do_not_depend_on_threads():
    """1, 2 and 3 NUFFT threads give the same cube bit for bit, frozen and migrating paths."""
    p = load_preset("awr2243_cascade")
    rng = np.random.default_rng(3)
    for migrate in (False, True):
        paths = cascade_paths(rng, 3000, p, migrate)
        one = synthesize_adc(paths, p, threads=1)
        for n in (2, 3):
            assert np.array_equal(synthesize_adc(paths, p, threads=n), one)


def test_synthesis_threads_setting(monkeypatch):
    from simtest.radar.synthesis import synthesis_threads

    monkeypatch.setenv("SIMTEST_THREADS", "3")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert synthesis_threads() == 3
    monkeypatch.delenv("SIMTEST_THREADS")
    assert synthesis_threads() == 1          # a Ray task's setting
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert synthesis_threads() >= 1


def test_straddle_gain_is_the_kernels_peak():
    """The O(P) peak of each path's kernels equals the maximum of the full kernels, bit for bit."""
    from simtest.radar.processing import hann_power_kernel
    from simtest.truth.radar import _kernel_peak, cell_kernels, straddle_gain

    rng = np.random.default_rng(4)
    for n in (8, 64, 256):
        beta = np.concatenate([rng.uniform(-3 * n, 3 * n, 3000), np.arange(-n, 2 * n) + 0.5,
                               np.arange(-n, 2 * n) * 1.0, np.arange(-n, 2 * n) + 1e-8])
        assert np.array_equal(_kernel_peak(beta, n), hann_power_kernel(beta, n).max(axis=1))
    p = load_preset("awr2243_cascade")
    paths = cascade_paths(rng, 500, p, migrate=True)
    kr, kd = cell_kernels(paths, p)
    assert np.array_equal(straddle_gain(paths, p), kr.max(axis=1) * kd.max(axis=1))
    # a path on a bin centre has no straddle loss; half a bin off in range costs Hann's 1.42 dB
    assert _kernel_peak(np.array([10.0]), 64)[0] == pytest.approx(1.0, abs=1e-6)
    assert 10 * np.log10(_kernel_peak(np.array([10.5]), 64)[0]) == pytest.approx(-1.42, abs=0.02)


def test_thermal_noise_power_and_stream():
    """Noise power k T F fs per sample, and the real parts drawn before the imaginary ones (one stream)."""
    from simtest.radar.synthesis import thermal_noise

    p = load_preset("default")
    x = thermal_noise(p, np.random.default_rng(9))
    assert x.dtype == np.complex64
    assert np.mean(np.abs(x.astype(np.complex128)) ** 2) == pytest.approx(p.noise_power_w, rel=0.01)
    shape = x.shape
    draws = np.random.default_rng(9).standard_normal((2, *shape), dtype=np.float32) * np.sqrt(p.noise_power_w / 2)
    np.testing.assert_allclose(x.real, draws[0], rtol=1e-6)
    np.testing.assert_allclose(x.imag, draws[1], rtol=1e-6)
