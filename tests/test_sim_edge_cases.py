"""Legal scenes at the edges of the simulator, and the straddle-aware truth SNR."""

from __future__ import annotations

import numpy as np
import pytest

from simtest.radar.paths import RadarPaths
from simtest.radar.presets import load_preset
from simtest.radar.processing import integrate, noise_cell_power_w, range_doppler
from simtest.radar.synthesis import synthesize_adc
from simtest.truth.radar import path_bins, path_truth


def path_at_bins(p, range_bin: float, doppler_bin: float, a: complex = 1e-6) -> RadarPaths:
    """One boresight path whose tone falls at fractional (range bin, shifted Doppler bin)."""
    f_d = (doppler_bin - p.chirps_per_tx // 2) / (p.chirps_per_tx * p.chirp_repetition_s)
    tau = (range_bin * p.sample_rate_hz / p.samples_per_chirp + f_d) / p.slope_hz_per_s
    u = np.array([[1.0, 0.0, 0.0]])
    return RadarPaths(a=np.array([a], complex), tau_s=np.array([tau]), doppler_hz=np.array([f_d]),
                      u_tx_radar=u, u_rx_radar=u, interaction_types=np.array([[2]], np.uint8),
                      objects=np.array([[0]], np.int32), vertices_world_m=np.array([[[5.0, 0.0, 0.0]]]))


def hann_straddle_loss_db(n: int, offset: float) -> float:
    """Loss [dB] of a tone ``offset`` bins off centre, straight from the window's DFT."""
    w = np.hanning(n + 1)[:-1]  # periodic Hann
    k = np.arange(n)
    on = abs(np.sum(w)) ** 2
    off = abs(np.sum(w * np.exp(2j * np.pi * k * offset / n))) ** 2
    return float(10 * np.log10(on / off))


def rdm_snr_db(paths: RadarPaths, p) -> float:
    """Peak cell of the noise-free RDM of ``paths`` over the integrated noise power of a cell [dB]."""
    rdm = integrate(range_doppler(synthesize_adc(paths, p, dtype=np.complex128)))
    noise = p.n_virtual * noise_cell_power_w(p.noise_power_w, p.samples_per_chirp, p.chirps_per_tx)
    return float(10 * np.log10(rdm.max() / noise))


@pytest.mark.parametrize("preset", ["default", "cascade"])
def test_truth_snr_includes_straddle_loss(preset):
    p = load_preset(preset)
    noise = noise_cell_power_w(p.noise_power_w, p.samples_per_chirp, p.chirps_per_tx)
    on = path_at_bins(p, 40.0, 20.0)
    beta_r, beta_d = path_bins(on, p)
    assert beta_r[0] == pytest.approx(40.0, abs=1e-6) and beta_d[0] == pytest.approx(20.0, abs=1e-6)
    t_on = path_truth(on, p, np.eye(4))
    on_bin_db = 10 * np.log10(t_on.power_w[0] / noise)
    assert t_on.snr_db[0] == pytest.approx(on_bin_db, abs=1e-3)  # no loss on a bin centre

    half = path_at_bins(p, 40.5, 20.5)
    t_half = path_truth(half, p, np.eye(4))
    loss = hann_straddle_loss_db(p.samples_per_chirp, 0.5) + hann_straddle_loss_db(p.chirps_per_tx, 0.5)
    assert 2.6 < loss < 3.0  # ~1.4 dB per axis
    assert 10 * np.log10(t_half.power_w[0] / noise) - t_half.snr_db[0] == pytest.approx(loss, abs=0.01)
    # and it is what the simulated RDM of each path alone shows at its best cell
    for paths, truth in ((on, t_on), (half, t_half)):
        assert truth.snr_db[0] == pytest.approx(rdm_snr_db(paths, p), abs=0.1)


def test_truth_snr_matches_rdm_at_random_offsets():
    p = load_preset("default")
    rng = np.random.default_rng(4)
    for rb, db in zip(rng.uniform(5, 200, 5), rng.uniform(2, 60, 5)):
        one = path_at_bins(p, rb, db)
        assert path_truth(one, p, np.eye(4)).snr_db[0] == pytest.approx(rdm_snr_db(one, p), abs=0.1)


def test_frame_without_paths_is_noise_only_and_stored(write_scene, tmp_path):
    """A 2 cm box at 45 m returns no path: the frame is valid, its truth empty, its RDM noise."""
    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene
    from simtest.store import open_sequence, verify_sequence

    path = write_scene([{"name": "tiny", "shape": "box", "size_m": [0.02, 0.02, 0.02],
                         "position_m": [45.0, 0.0, 1.0], "material": "metal"}], name="empty")
    sc = load_scene(path)
    p = sc.radar.preset
    out = simulate_radar(sc, tmp_path / "store", progress=False)
    assert verify_sequence(out) == []
    r = open_sequence(out)
    pt, ct = r.paths(0), r.cells(0)
    assert len(pt.range_m) == 0 and pt.objects.shape[0] == 0 and pt.first_point_world_m.shape == (0, 3)
    assert r.truth_cloud(0)["xyz_world_m"].shape == (0, 3)
    assert not ct.energy_w.any() and (ct.dominant_object == -1).all() and np.isnan(ct.multipath_fraction).all()
    # the RDM is thermal noise: its mean cell power is the expected integrated noise of a cell
    noise = p.n_virtual * noise_cell_power_w(p.noise_power_w, p.samples_per_chirp, p.chirps_per_tx)
    power = 10 ** (r.rdm_db(0).astype(np.float64) / 10)
    assert power.mean() / noise == pytest.approx(1.0, rel=0.02)
    assert power.max() / noise < 10  # nothing stands out of the noise


def test_empty_paths_through_every_stage():
    from simtest.radar.simulator import RadarSimulator, frame_rng
    from simtest.truth.radar import cell_energy, radar_truth_cloud

    p = load_preset("default")
    empty = RadarPaths.concat([])
    assert len(empty) == 0
    f = RadarSimulator(p, noise=False).from_paths(empty, 0.0, np.eye(4), frame_rng(0, 0), n_objects=0)
    assert f.rd_cube.shape == (p.n_virtual, p.samples_per_chirp, p.chirps_per_tx) and not f.rd_cube.any()
    assert cell_energy(empty, p).shape == (p.samples_per_chirp, p.chirps_per_tx)
    assert len(radar_truth_cloud(f.paths)["snr_db"]) == 0
