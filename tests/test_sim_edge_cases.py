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


def fan_of_point_targets(n_az: int, n_el: int, seed: int = 0) -> tuple[list[dict], np.ndarray]:
    """n_az x n_el point targets, each in its own direction (none occludes another), radar at z = 1."""
    rng = np.random.default_rng(seed)
    az = np.radians(np.linspace(-50, 50, n_az))
    el = np.radians(np.linspace(-20, 20, n_el))
    A, E = (g.ravel() for g in np.meshgrid(az, el))
    r = rng.uniform(5.0, 45.0, len(A))
    pos = np.stack([r * np.cos(E) * np.cos(A), r * np.cos(E) * np.sin(A), 1.0 + r * np.sin(E)], axis=1)
    objs = [{"name": f"p{i}", "shape": "point", "rcs_m2": float(rng.uniform(0.5, 20.0)), "position_m": p.tolist()}
            for i, p in enumerate(pos)]
    return objs, r


def check_point_fan(write_scene, n_az: int, n_el: int) -> None:
    from simtest.radar.simulator import RadarSimulator, frame_rng
    from simtest.scenario import load_scene
    from simtest.world.radio_scene import RadioScene

    objs, r = fan_of_point_targets(n_az, n_el)
    path = write_scene(objs, solver={"rcs_samples": 1000, "max_depth": 1}, name=f"fan{len(objs)}")
    sc = load_scene(path)
    world = RadioScene(sc)
    f = RadarSimulator(sc.radar.preset)(world, 0.0, frame_rng(sc.seed, 0))
    pt = f.paths
    # every target is seen once, by its line-of-sight path, at its own range and RCS
    assert sorted(pt.objects[:, 0].tolist()) == list(range(len(objs)))
    order = np.argsort(pt.objects[:, 0])
    assert np.allclose(pt.range_m[order], r, atol=1e-3)
    p = sc.radar.preset
    rcs = np.array([o["rcs_m2"] for o in objs])
    az, el = np.radians(np.linspace(-50, 50, n_az)), np.radians(np.linspace(-20, 20, n_el))
    cos = (np.cos(el)[:, None] * np.cos(az)[None, :]).ravel()  # from boresight, in the fan's order
    g = 10 ** ((p.tx_gain_dbi + p.rx_gain_dbi) / 10) * cos ** (2 * p.pattern_exponent)
    expect = p.tx_power_w * g * p.wavelength_m**2 * rcs / ((4 * np.pi) ** 3 * r**4)
    assert np.allclose(pt.power_w[order], expect, rtol=0.02)
    assert np.isfinite(f.rdm_db).all()


@pytest.mark.slow
def test_thousand_point_targets_simulate(write_scene):
    """1 000 targets once aborted inside Dr.Jit (one RCS call for all: ~100 GB of buffers). Minutes on
    2 cores: the default run checks the batching on a smaller fan below."""
    check_point_fan(write_scene, 50, 20)


def test_point_targets_are_solved_in_batches_each_at_its_range_and_rcs(write_scene, monkeypatch):
    """The batching that lets 1 000 targets run (RCS_BATCH targets per solver call), on 12 targets in
    batches of 5: three calls, the last one partial, every target once at its own range and power."""
    import simtest.world.radio_scene as rs

    calls = []
    solve = rs.RadioScene._convert

    def counting(self, paths, targets=None):
        calls.append(None if targets is None else len(targets))
        return solve(self, paths, targets)

    monkeypatch.setattr(rs, "RCS_BATCH", 5)
    monkeypatch.setattr(rs.RadioScene, "_convert", counting)
    check_point_fan(write_scene, 4, 3)
    assert [c for c in calls if c is not None] == [5, 5, 2]


def test_separated_point_targets_come_back_in_their_bins(write_scene):
    from simtest.radar.simulator import RadarSimulator, frame_rng
    from simtest.scenario import load_scene
    from simtest.world.radio_scene import RadioScene

    targets = [(8.0, 0.0, 3.0), (17.0, 15.0, -5.0), (29.0, -20.0, 8.0), (41.0, 5.0, 0.0)]  # range, az deg, v
    objs = []
    for i, (r, az_deg, v) in enumerate(targets):
        az = np.radians(az_deg)
        u = np.array([np.cos(az), np.sin(az), 0.0])
        objs.append({"name": f"t{i}", "shape": "point", "rcs_m2": 30.0, "position_m": (r * u + [0, 0, 1.0]).tolist(),
                     "velocity_mps": (-v * u).tolist()})
    sc = load_scene(write_scene(objs, name="sep"))
    p = sc.radar.preset
    f = RadarSimulator(p)(RadioScene(sc), 0.0, frame_rng(sc.seed, 0))
    rdm = f.rdm_db
    ra, va = p.range_axis_m(), p.velocity_axis_mps()
    for r, _, v in targets:
        ri = int(np.argmin(np.abs(ra - r)))
        di = int(np.argmin(np.abs(va - v)))
        win = rdm[max(ri - 3, 0):ri + 4, max(di - 3, 0):di + 4]
        pr, pd = np.unravel_index(np.argmax(win), win.shape)
        pr, pd = pr + max(ri - 3, 0), pd + max(di - 3, 0)
        assert abs(ra[pr] - r) <= p.range_resolution_m
        assert abs(va[pd] - v) <= p.velocity_resolution_mps
        assert win.max() > np.median(rdm) + 20  # well above the noise


@pytest.mark.slow
def test_thousand_point_targets_over_a_floor_with_bounces(write_scene):
    """The batched RCS solver with reflections: 1 000 targets over a floor (below all of them), depth 2."""
    from simtest.radar.simulator import RadarSimulator, frame_rng
    from simtest.scenario import load_scene
    from simtest.world.radio_scene import RadioScene

    objs, r = fan_of_point_targets(50, 20, seed=1)
    n = len(objs)
    objs.append({"name": "floor", "shape": "plane", "size_m": [150.0, 150.0], "position_m": [30.0, 0.0, -20.0],
                 "material": "concrete"})
    sc = load_scene(write_scene(objs, solver={"rcs_samples": 2000, "max_depth": 2}, name="fanfloor"))
    f = RadarSimulator(sc.radar.preset)(RadioScene(sc), 0.0, frame_rng(sc.seed, 0))
    pt = f.paths
    first = pt.objects[:, 0]
    direct = (pt.n_interactions == 1) & (first < n)
    assert sorted(first[direct].tolist()) == list(range(n))  # each target once by line of sight
    assert np.allclose(pt.range_m[direct][np.argsort(first[direct])], r, atol=1e-3)
    # and target-floor bounces: paths touching a target and the floor
    bounce = (pt.n_interactions == 2) & (pt.objects < n).any(axis=1) & (pt.objects == n).any(axis=1)
    assert len(np.unique(pt.objects[bounce][pt.objects[bounce] < n])) > n // 2


def test_dotted_object_names_simulate_and_keep_their_names(write_scene, tmp_path):
    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene
    from simtest.store import open_sequence

    path = write_scene([
        {"name": "car.1", "shape": "box", "size_m": [4.5, 1.8, 1.5], "position_m": [15.0, 0.0, 1.0],
         "velocity_mps": [-5.0, 0.0, 0.0], "material": "metal", "scattering_coefficient": 0.3},
        {"name": "sign.a.b", "shape": "point", "rcs_m2": 10.0, "position_m": [25.0, 4.0, 1.0]}], name="dots")
    sc = load_scene(path)
    r = open_sequence(simulate_radar(sc, tmp_path / "store", progress=False))
    assert r.object_names == ["car.1", "sign.a.b"]
    pt = r.paths(0)
    first = pt.objects[:, 0]
    car = pt.range_m[(first == 0) & (pt.n_interactions == 1)]
    assert len(car) and np.all(np.abs(car - 12.75) < 1.0)  # the car's near face, 15 - 2.25 m
    sign = pt.range_m[first == 1]
    assert len(sign) and np.min(np.abs(sign - np.hypot(25.0, 4.0))) < 1e-3
    assert r.manifest["objects"] == ["car.1", "sign.a.b"]


def test_non_finite_rdm_is_never_written(write_scene, tmp_path, monkeypatch):
    import simtest.radar.simulator as simulator
    from simtest.errors import SimtestError
    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene
    from simtest.store import open_sequence

    clean = simulator.thermal_noise

    def noise_with_a_nan(preset, rng):
        x = clean(preset, rng)
        x[3, 5, 7] = np.nan  # one bad ADC sample spreads over a whole range row of the cube
        return x

    monkeypatch.setattr(simulator, "thermal_noise", noise_with_a_nan)
    path = write_scene([{"name": "t", "shape": "point", "rcs_m2": 1.0, "position_m": [10.0, 0.0, 1.0]}], name="nan")
    out = tmp_path / "store"
    with pytest.raises(SimtestError, match=r"radar frame 0: .* radar/rd_cube are NaN or inf") as exc:
        simulate_radar(load_scene(path), out, progress=False)
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)
    assert open_sequence(out).complete_frames("radar") == []  # no record: the frame does not exist
    monkeypatch.setattr(simulator, "thermal_noise", clean)
    simulate_radar(load_scene(path), out, resume=True, progress=False)  # fixed cause: resume completes it
    r = open_sequence(out)
    assert r.complete_frames("radar") == [0] and np.isfinite(r.rd_cube(0)).all()
