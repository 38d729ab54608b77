"""Motion inside a radar frame: range migration, Doppler of the interaction points, micro-Doppler."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh
from scipy.constants import speed_of_light

from simtest.motion.articulated import SEGMENTS, WalkingModel
from simtest.radar.paths import RadarPaths, vertex_path_rate
from simtest.radar.presets import load_preset
from simtest.radar.processing import integrate, range_doppler, window
from simtest.radar.synthesis import migration_bins, synthesize_adc, synthesize_adc_direct
from simtest.scenario import Shape
from simtest.truth.radar import cell_energy, cell_truth
from simtest.world.actors import vehicle_mesh, vehicle_wheels, wheel_velocity
from simtest.world.model import ConstantVelocityMotion, Motion, RadioModel, World, WorldObject, point_cube


def target(r_m: float, v_mps: float, preset, migrate: bool = True, a: complex = 1e-5) -> RadarPaths:
    """A point target on boresight at ``r_m`` approaching at ``v_mps`` (first order in the frame)."""
    fd = 2 * v_mps / preset.wavelength_m
    u = np.array([[1.0, 0.0, 0.0]])
    return RadarPaths(a=np.array([a]), tau_s=np.array([2 * r_m / speed_of_light]), doppler_hz=np.array([fd]),
                      u_tx_radar=u, u_rx_radar=u, interaction_types=np.array([[1]], np.uint8),
                      objects=np.array([[0]], np.int32), vertices_world_m=np.array([[[r_m, 0.0, 0.0]]]),
                      delay_rate=np.array([-2 * v_mps / speed_of_light]) if migrate else None)


def peak_bin(chirp: np.ndarray, pad: int = 64) -> float:
    """Fractional range bin of the strongest tone in one chirp's samples [S] (zero-padded FFT)."""
    S = len(chirp)
    spec = np.abs(np.fft.fft(chirp * window(S), S * pad))
    return float(np.argmax(spec)) / pad


@pytest.mark.parametrize("migrate", [True, False])
def test_target_at_30_mps_migrates_by_the_predicted_range_bins(migrate):
    p = load_preset("default")
    v = 30.0
    adc = synthesize_adc(target(20.0, v, p, migrate), p, dtype=np.complex128)
    first, last = peak_bin(adc[0, 0]), peak_bin(adc[0, -1])
    # chirp starts K-1 repetitions apart: the range shrinks by v (K - 1) T_rep
    predicted = -v * (p.chirps_per_tx - 1) * p.chirp_repetition_s / p.range_resolution_m if migrate else 0.0
    assert abs((last - first) - predicted) < 0.02
    if migrate:
        assert predicted < -0.5  # more than half a bin: a real effect at 30 m/s
        whole = migration_bins(target(20.0, v, p), p)[0]
        assert whole == pytest.approx(-v * p.chirps_per_tx * p.chirp_repetition_s / p.range_resolution_m, rel=1e-9)


def test_migrating_synthesis_matches_the_exact_dense_twin_and_the_plain_loop():
    p = load_preset("default")
    rng = np.random.default_rng(3)
    n = 40
    u = np.tile([1.0, 0.0, 0.0], (n, 1))
    v = rng.uniform(-40, 40, n)
    r = rng.uniform(3, 45, n)
    paths = RadarPaths(a=(rng.normal(size=n) + 1j * rng.normal(size=n)) * 1e-6, tau_s=2 * r / speed_of_light,
                       doppler_hz=2 * v / p.wavelength_m, u_tx_radar=u, u_rx_radar=u,
                       interaction_types=np.ones((n, 1), np.uint8), objects=np.zeros((n, 1), np.int32),
                       vertices_world_m=np.zeros((n, 1, 3)), delay_rate=-2 * v / speed_of_light)
    fast = synthesize_adc(paths, p, dtype=np.complex128)
    dense = synthesize_adc_direct(paths, p, dtype=np.complex128)
    assert np.linalg.norm(fast - dense) / np.linalg.norm(dense) < 1e-5  # orders at 1e-6 (ORDER_EPS)
    # the plain signal model: each chirp's beat frequency at its own time
    S = p.samples_per_chirp
    t_fast = np.arange(S) / p.sample_rate_hz
    m, rx, k = 1, 2, 37  # one channel, one chirp
    c = m * p.n_rx + rx
    t_slow = (k * p.n_tx + m) * p.chirp_period_s
    g = 10 ** ((p.tx_gain_dbi + p.rx_gain_dbi) / 10)
    want = np.zeros(S, complex)
    for i in range(n):
        tau = paths.tau_s[i] + paths.delay_rate[i] * t_slow
        f_beat = p.slope_hz_per_s * tau - paths.doppler_hz[i]
        if not 0 <= p.slope_hz_per_s * paths.tau_s[i] - paths.doppler_hz[i] < p.sample_rate_hz:
            continue
        ph = np.exp(-2j * np.pi * (p.tx_positions_m[m, 0] + p.rx_positions_m[rx, 0]) / p.wavelength_m)
        want += (np.sqrt(p.tx_power_w * g) * paths.a[i] * np.exp(2j * np.pi * p.fc_hz * paths.tau_s[i]) * ph
                 * np.exp(-2j * np.pi * paths.doppler_hz[i] * t_slow) * np.exp(2j * np.pi * f_beat * t_fast))
    assert np.linalg.norm(fast[c, k] - want) / np.linalg.norm(want) < 1e-5


def test_cell_truth_equals_rdm_of_each_migrating_path_alone():
    p = load_preset("default")
    rng = np.random.default_rng(4)
    n = 5
    paths = RadarPaths.concat([target(r, v, p, a=complex(rng.normal(), rng.normal()) * 1e-6)
                               for r, v in zip(rng.uniform(5, 40, n), (30.0, -25.0, 12.0, 3.0, 0.0))])
    for i in range(n):
        one = paths.select(np.arange(n) == i)
        rdm = integrate(range_doppler(synthesize_adc(one, p, dtype=np.complex128)))
        assert np.abs(cell_energy(one, p) - rdm).max() < 1e-5 * rdm.max()
    # and the per-group split of the whole frame is the same sum
    ct = cell_truth(paths, p, n_objects=1)
    assert np.allclose(ct.energy_real_w, cell_energy(paths, p), rtol=1e-5, atol=1e-9 * ct.energy_real_w.max())


def test_path_rate_of_a_translating_reflector_is_twice_its_radial_speed():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 1, 3)) * 10
    v = rng.normal(size=(50, 1, 3))
    rate = vertex_path_rate(x, np.ones(50, int), np.zeros(3), np.zeros(3), v)
    u = x[:, 0] / np.linalg.norm(x[:, 0], axis=1, keepdims=True)
    assert np.allclose(rate, 2 * np.sum(u * v[:, 0], axis=1))
    # a double bounce radar -> x1 -> x2 -> radar, with the radar moving too
    x2 = np.array([[[10.0, 0, 0], [10.0, 5.0, 0]]])
    vv = np.array([[[1.0, 0, 0], [0, 1.0, 0]]])
    vr = np.array([0.5, 0.0, 0.0])
    got = vertex_path_rate(x2, np.array([2]), np.zeros(3), vr, vv)[0]
    a, b = x2[0, 0], x2[0, 1]
    ua, uab, ub = a / np.linalg.norm(a), (b - a) / np.linalg.norm(b - a), -b / np.linalg.norm(b)
    want = ua @ (vv[0, 0] - vr) + uab @ (vv[0, 1] - vv[0, 0]) + ub @ (vr - vv[0, 1])
    assert got == pytest.approx(want)


def test_rolling_wheel_top_moves_at_twice_the_car_and_its_contact_point_is_at_rest():
    wheels = vehicle_wheels(vehicle_mesh(4.5, 1.8, 1.5).bounds)
    centres, radius, _ = wheels
    c = centres[0]
    rel = wheel_velocity(np.array([c + [0, 0, radius], c - [0, 0, radius], c]), 10.0, wheels)
    world = rel + np.array([10.0, 0, 0])
    assert np.allclose(world, [[20.0, 0, 0], [0, 0, 0], [10.0, 0, 0]])


class Yaw(Motion):
    """Turning in place about the vertical axis through the body origin at ``omega`` [rad/s]."""

    moving = True

    def __init__(self, T0, omega):
        super().__init__(T0)
        self.omega = omega

    def pose(self, t_s):
        c, s = np.cos(self.omega * t_s), np.sin(self.omega * t_s)
        T = self._T.copy()
        T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ self._T[:3, :3]
        return T

    def angular_velocity(self, t_s):
        return np.array([0.0, 0.0, self.omega])


def one_object_scene(obj: WorldObject, samples: int = 200_000):
    from simtest.scenario import load_scene
    from simtest.world.radio_scene import RadioScene

    sc = load_scene("scenes/corner_reflector.toml")
    sc = replace(sc, solver=replace(sc.solver, samples_per_src=samples, max_depth=1, rcs_samples=10_000))
    world = World([obj], Motion(np.eye(4)))
    return sc, RadioScene(sc, world)


def test_yawing_car_doppler_spread_is_omega_times_extent():
    from simtest.radar.simulator import RadarSimulator, frame_rng

    omega, L = 0.6, 4.5
    box = trimesh.creation.box(extents=(1.8, L, 1.5))  # broadside: its length across the line of sight
    T0 = np.eye(4)
    T0[:3, 3] = (12.0, 0.0, 0.8)
    obj = WorldObject(0, "car", "static", RadioModel(Shape.BOX, box, material="metal", scattering_coefficient=0.5,
                                                     thickness_m=0.01), box, Yaw(T0, omega))
    sc, world = one_object_scene(obj)
    p = sc.radar.preset
    paths = world.paths_at(0.0)
    frame = RadarSimulator(p, noise=False)(world, 0.0, frame_rng(0, 0))
    vr = frame.paths.radial_velocity_mps[frame.paths.n_interactions == 1]
    # points across the face: v_r = omega y, so the returns span omega L (two-way Doppler 2 omega L / lambda)
    assert vr.max() - vr.min() == pytest.approx(omega * L, abs=2 * p.velocity_resolution_mps)
    assert np.median(vr) == pytest.approx(0.0, abs=p.velocity_resolution_mps)
    # the RDM shows the spread: the face's Doppler cells within 20 dB of its peak
    rdm = integrate(frame.rd_cube)
    profile = rdm.max(axis=0)
    lit = np.flatnonzero(profile > profile.max() * 1e-2)
    spread = (lit.max() - lit.min()) * p.velocity_resolution_mps
    assert spread == pytest.approx(omega * L, abs=3 * p.velocity_resolution_mps)
    # Sionna's Doppler (micro_doppler off) is the object centre's velocity (zero): no spread at all
    sc0 = replace(sc, solver=replace(sc.solver, micro_doppler=False))
    from simtest.world.radio_scene import RadioScene

    frozen = RadioScene(sc0, World([obj], Motion(np.eye(4)))).paths_at(0.0)
    assert np.abs(frozen.doppler_hz).max() < 1e-6 * np.abs(paths.doppler_hz).max() + 1e-3


def test_walking_person_micro_doppler_spans_the_limb_speeds():
    from simtest.radar.simulator import RadarSimulator, frame_rng

    v_walk = 1.4
    model = WalkingModel()
    T0 = np.eye(4)
    T0[:3, 3] = (10.0, 0.0, 0.0)
    person = WorldObject(0, "walker", "pedestrian", RadioModel(Shape.POINT, point_cube([0.0, 0.0, 1.05]), rcs_m2=1.0),
                         point_cube([0.0, 0.0, 1.05]), ConstantVelocityMotion(T0, [-v_walk, 0.0, 0.0]))
    sc, world = one_object_scene(person)
    p = sc.radar.preset
    sim = RadarSimulator(p, noise=False)
    tc = model.cycle_s(v_walk)
    spectro, peaks, seg_speed = [], [], []
    for i in range(8):
        t = i * tc / 8
        f = sim(world, t, frame_rng(0, i))
        dop = integrate(f.rd_cube).sum(axis=0)
        spectro.append(dop)
        peaks.append(p.velocity_axis_mps()[np.argmax(dop)])
        _, vrel = model.scatterers(t, v_walk)
        seg_speed.append(v_walk + vrel[:, 0])  # approaching speed of each segment (it walks towards the radar)
        assert len(f.paths.range_m) >= len(SEGMENTS)
    spectro = np.array(spectro)
    v_axis = p.velocity_axis_mps()
    # the torso line: every frame's strongest Doppler is the walking speed
    assert np.all(np.abs(np.array(peaks) - v_walk) <= p.velocity_resolution_mps)
    # the spread: the fastest Doppler with energy reaches the feet's peak speed (2-4 x the walk)
    lit = spectro.max(axis=0) > spectro.max() * 10 ** (-30 / 10)  # the feet carry 3 % each: -15 dB
    top = v_axis[lit].max()
    feet = [SEGMENTS.index("foot_l"), SEGMENTS.index("foot_r")]
    foot = np.array(seg_speed)[:, feet].max()  # the feet's fastest approach in the frames simulated
    cycle = np.array([model.scatterers(t, v_walk)[1][feet, 0] for t in np.linspace(0, tc, 200)]) + v_walk
    assert 2.0 * v_walk < cycle.max() < 4.0 * v_walk  # the model's foot peak speed
    assert top == pytest.approx(foot, abs=2 * p.velocity_resolution_mps)
    assert v_axis[lit].min() <= 0.5  # planted feet: at rest


def test_translating_box_doppler_equals_sionnas():
    from simtest.world.radio_scene import RadioScene

    box = trimesh.creation.box(extents=(1.8, 4.5, 1.5))
    T0 = np.eye(4)
    T0[:3, 3] = (12.0, 2.0, 0.8)
    obj = WorldObject(0, "car", "static", RadioModel(Shape.BOX, box, material="metal", scattering_coefficient=0.5,
                                                     thickness_m=0.01), box,
                      ConstantVelocityMotion(T0, [-8.0, 1.5, 0.0]))
    sc, _ = one_object_scene(obj, samples=50_000)
    sc = replace(sc, solver=replace(sc.solver, intra_frame_motion=True))
    ours = RadioScene(sc, World([obj], Motion(np.eye(4)))).paths_at(0.0)
    sc0 = replace(sc, solver=replace(sc.solver, intra_frame_motion=False, micro_doppler=False))
    sionna = RadioScene(sc0, World([obj], Motion(np.eye(4)))).paths_at(0.0)
    assert len(ours) == len(sionna) > 10
    # without rotation, every point of the box moves at its centre's velocity: the same Doppler
    assert np.allclose(ours.doppler_hz, sionna.doppler_hz, rtol=1e-4, atol=1e-2)  # Sionna: float32
    assert np.allclose(ours.delay_rate, -sc.radar.preset.wavelength_m * ours.doppler_hz / speed_of_light)
    assert sionna.delay_rate is None


def test_path_cell_kernel_from_path_truth_gives_the_cell_truth():
    from simtest.truth.radar import path_cell_kernel, path_truth

    p = load_preset("default")
    paths = RadarPaths.concat([target(r, v, p) for r, v in ((12.3, 30.0), (30.7, -22.0), (21.0, 0.0))])
    want = cell_energy(paths, p)
    pt = path_truth(paths, p, np.eye(4))
    r, d = np.nonzero(want > want.max() * 1e-6)
    got = (pt.power_w[:, None] * path_cell_kernel(pt.range_m, pt.radial_velocity_mps, p, r, d, migrate=True)
           ).sum(0) * p.n_virtual
    assert np.allclose(got, want[r, d], rtol=1e-3, atol=want.max() * 1e-6)


def _switched_scene(tmp_path, line: str):
    from pathlib import Path

    text = Path("scenes/corner_reflector.toml").read_text()
    path = tmp_path / "switch.toml"
    path.write_text(text.replace("[solver]\n", f"[solver]\n{line}\n", 1))
    return path


def test_loader_reads_the_motion_switches_and_refuses_a_bad_one_in_one_line(tmp_path):
    import subprocess
    from pathlib import Path

    from simtest.scenario import load_scene

    sc = load_scene(_switched_scene(tmp_path, "intra_frame_motion = true\nmicro_doppler = false"))
    assert sc.solver.intra_frame_motion and not sc.solver.micro_doppler
    default = load_scene("scenes/corner_reflector.toml").solver
    assert default.micro_doppler and not default.intra_frame_motion  # migration costs frame time: opt-in
    bad = _switched_scene(tmp_path, 'intra_frame_motion = "yes"')
    out = subprocess.run([str(Path(".venv/bin/simtest").resolve()), "check", str(bad)], capture_output=True, text=True)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "intra_frame_motion" in out.stderr and "Traceback" not in out.stderr


def test_ghost_labels_energy_follows_the_stores_migration_switch():
    """The Radar-Ghost labeller's per-path energy is the cell truth's, with migration when the store had it."""
    from mmemp.datasets.ghost_dataset import path_cell_energy
    from simtest.truth.radar import path_truth

    p = load_preset("default")
    paths = RadarPaths.concat([target(r, v, p) for r, v in ((12.3, 30.0), (30.7, -22.0))])
    want = cell_energy(paths, p)
    pt = path_truth(paths, p, np.eye(4))
    r, d = np.nonzero(want > want.max() * 1e-3)
    got = path_cell_energy(pt, p, r, d, migrate=True).sum(0) * p.n_virtual
    assert np.allclose(got, want[r, d], rtol=1e-3, atol=want.max() * 1e-6)
    frozen = path_cell_energy(pt, p, r, d).sum(0) * p.n_virtual
    assert np.abs(frozen - want[r, d]).max() > want.max() * 1e-2  # half a bin of migration is not negligible
