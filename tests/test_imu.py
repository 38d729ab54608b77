"""IMU: gravity and lever arm in the measurements, strapdown recovers the motion,
noise statistics match the preset's densities."""

import dataclasses
import math

import numpy as np
import pytest

from simtest.errors import ScenarioError
from simtest.frames import make_pose, rotation_from_rpy_deg
from simtest.imu import (
    G0_MPS2,
    ImuError,
    available_presets,
    imu_state,
    load_preset,
    simulate_imu,
    so3_exp,
    so3_log,
    strapdown,
)
from simtest.imu.presets import PRESET_DIR
from simtest.motion import Trajectory

CONSUMER = load_preset("consumer")
MOUNT = make_pose(rotation_from_rpy_deg([2.0, -3.0, 90.0]), [1.2, -0.3, 0.8])  # rotated, off-centre


def _ego():
    """Accelerating (5 -> 11 m/s), weaving, pitching and rolling ego, samples at 10 Hz."""
    t = np.linspace(0.0, 6.0, 61)
    xyz = np.column_stack([5 * t + 0.5 * t**2, 8 * np.sin(0.4 * t), 0.1 * np.sin(1.3 * t)])
    yaw = np.arctan2(3.2 * np.cos(0.4 * t), 5 + t)
    return Trajectory.from_samples(t, xyz, yaw, pitch_rad=0.05 * np.sin(2 * t),
                                   roll_rad=0.08 * np.cos(1.7 * t))


def _times(t0, duration, rate=200.0):
    return t0 + np.arange(int(round(duration * rate)) + 1) / rate


def _strapdown_error(traj, mount, t):
    imu = simulate_imu(traj, mount, t, CONSUMER, np.random.default_rng(0), noise=False)
    T0, v0 = imu_state(traj, mount, t[0])
    nav = strapdown(t, imu.gyro_radps, imu.accel_mps2, T0[:3, :3], T0[:3, 3], v0)
    T_true, v_true = imu_state(traj, mount, t)
    pos = np.linalg.norm(nav.position_world_m - T_true[:, :3, 3], axis=1)
    att = np.linalg.norm(so3_log(np.swapaxes(nav.R_world_imu, -1, -2) @ T_true[:, :3, :3]), axis=1)
    vel = np.linalg.norm(nav.velocity_world_mps - v_true, axis=1)
    return pos.max(), att.max(), vel.max()


# -- noise-free physics ------------------------------------------------------------


def test_static_level_imu_reads_plus_g_and_zero_rate():
    still = Trajectory.constant_velocity([3.0, -2.0, 1.0], [0, 0, 0], yaw_rad=0.7)
    imu = simulate_imu(still, np.eye(4), _times(0, 1), CONSUMER, np.random.default_rng(0), noise=False)
    np.testing.assert_allclose(imu.accel_mps2, np.broadcast_to([0, 0, G0_MPS2], imu.accel_mps2.shape),
                               atol=1e-12)
    assert np.all(imu.gyro_radps == 0)


def test_static_tilted_imu_reads_gravity_in_its_own_frame():
    still = Trajectory.constant_velocity([0, 0, 0], [0, 0, 0])
    R_bi = rotation_from_rpy_deg([10.0, -20.0, 30.0])
    imu = simulate_imu(still, make_pose(R_bi, [0.5, 0.2, 0.1]), _times(0, 0.1), CONSUMER,
                       np.random.default_rng(0), noise=False)
    np.testing.assert_allclose(imu.accel_mps2[0], R_bi.T @ [0, 0, G0_MPS2], atol=1e-12)
    assert np.linalg.norm(imu.accel_mps2[0]) == pytest.approx(G0_MPS2, rel=1e-14)


def test_lever_arm_on_a_spinning_body_gives_centripetal_acceleration():
    w = 1.3  # rad/s about z, body origin fixed
    t = np.linspace(0.0, 10.0, 401)
    spin = Trajectory.from_samples(t, np.zeros((401, 3)), w * t)
    imu = simulate_imu(spin, make_pose(np.eye(3), [0.8, 0.0, 0.0]), _times(1.0, 2.0), CONSUMER,
                       np.random.default_rng(0), noise=False)
    # The IMU point circles at radius 0.8: acceleration -w^2 r towards the axis, i.e. along -x.
    expected = np.broadcast_to([-(w**2) * 0.8, 0, G0_MPS2], imu.accel_mps2.shape)
    np.testing.assert_allclose(imu.accel_mps2, expected, atol=1e-6)
    np.testing.assert_allclose(imu.gyro_radps, np.broadcast_to([0, 0, w], imu.gyro_radps.shape), atol=1e-9)


def test_specific_force_matches_differentiated_imu_position():
    """The exact lever-arm formula against the second difference of the IMU point's position."""
    ego = _ego()
    t = np.linspace(0.5, 5.5, 13)
    h = 1e-3
    imu = simulate_imu(ego, MOUNT, t, CONSUMER, np.random.default_rng(0), noise=False)
    pos = lambda tt: imu_state(ego, MOUNT, tt)[0][:, :3, 3]  # noqa: E731
    a_world = (pos(t + h) - 2 * pos(t) + pos(t - h)) / h**2
    R_wi = imu_state(ego, MOUNT, t)[0][:, :3, :3]
    f_expected = np.einsum("nji,nj->ni", R_wi, a_world - [0, 0, -G0_MPS2])
    np.testing.assert_allclose(imu.accel_mps2, f_expected, atol=1e-4)
    # Angular rate: the IMU frame's own rate, from its orientation.
    omega_fd = so3_log(np.swapaxes(imu_state(ego, MOUNT, t - h)[0][:, :3, :3], -1, -2)
                       @ imu_state(ego, MOUNT, t + h)[0][:, :3, :3]) / (2 * h)
    np.testing.assert_allclose(imu.gyro_radps, omega_fd, atol=1e-6)


def test_strapdown_reproduces_curved_accelerating_trajectory():
    """Noise-free 200 Hz IMU, strapdown from the true initial state: within 1 cm over 5 s."""
    ego = _ego()
    pos_err, att_err, vel_err = _strapdown_error(ego, MOUNT, _times(0.5, 5.0, 200.0))
    assert pos_err < 0.01  # measured: 2.4e-5 m
    assert att_err < 1e-5  # measured: 4.2e-7 rad
    assert vel_err < 1e-3
    # The integrator is second order: halving the rate quadruples the error.
    pos_err_100, _, _ = _strapdown_error(ego, MOUNT, _times(0.5, 5.0, 100.0))
    assert pos_err_100 / pos_err == pytest.approx(4.0, rel=0.1)


def test_strapdown_reproduces_highway_env_ego_with_a_lane_change():
    pytest.importorskip("highway_env")
    from simtest.motion.traffic import simulate_highway

    def change_lane_then_speed_up(env, _obs):
        idx = env.action_type.actions_indexes
        step = env.steps
        return idx["LANE_LEFT"] if step == 5 else idx["FASTER"] if step == 40 else idx["IDLE"]

    tracks = simulate_highway("highway-v0", {"vehicles_count": 3, "simulation_frequency": 15}, 6.0, seed=1,
                              policy=change_lane_then_speed_up)
    ego = tracks[0].trajectory
    assert np.ptp(tracks[0].position_xy_m[:, 1]) > 3.0  # it did change lane
    pos_err, _, _ = _strapdown_error(ego, MOUNT, _times(0.5, 5.0, 200.0))
    assert pos_err < 0.01


# -- noise ---------------------------------------------------------------------


def _static_runs(preset, seeds, duration_s=10.0):
    still = Trajectory.constant_velocity([0, 0, 0], [0, 0, 0])
    t = _times(0.0, duration_s, preset.rate_hz)
    runs = [simulate_imu(still, np.eye(4), t, preset, np.random.default_rng(s)) for s in seeds]
    stack = lambda name: np.stack([getattr(r, name) for r in runs])  # noqa: E731
    return t, {k: stack(k) for k in ("gyro_radps", "accel_mps2", "gyro_true_radps", "accel_true_mps2",
                                      "gyro_bias_radps", "accel_bias_mps2")}


@pytest.mark.parametrize("name", ["consumer", "industrial"])
def test_white_noise_and_bias_random_walk_match_the_densities(name):
    preset = load_preset(name)
    T = 10.0
    t, d = _static_runs(preset, range(200), T)
    dt = t[1] - t[0]
    for sensor, unit, nd, rw, b0 in (
        ("gyro", "radps", preset.gyro_noise_density_rad_s_rthz, preset.gyro_bias_rw_rad_s2_rthz,
         preset.gyro_bias_sigma_rad_s),
        ("accel", "mps2", preset.accel_noise_density_m_s2_rthz, preset.accel_bias_rw_m_s3_rthz,
         preset.accel_bias_sigma_m_s2),
    ):
        bias = d[f"{sensor}_bias_{unit}"]
        white = d[f"{sensor}_{unit}"] - d[f"{sensor}_true_{unit}"] - bias
        # Per-sample std density * sqrt(rate); integrated: angle / velocity random walk N sqrt(T).
        assert white.std() == pytest.approx(nd / math.sqrt(dt), rel=0.02)
        assert (white[:, 1:].sum(axis=1) * dt).std() == pytest.approx(nd * math.sqrt(T), rel=0.2)
        assert bias[:, 0].std() == pytest.approx(b0, rel=0.2)
        assert (bias[:, -1] - bias[:, 0]).std() == pytest.approx(rw * math.sqrt(T), rel=0.2)


def test_strapdown_attitude_drift_matches_angle_random_walk():
    """Gyro white noise only: the std of the integrated angle error after T is ARW sqrt(T)."""
    preset = dataclasses.replace(CONSUMER, gyro_bias_sigma_rad_s=0.0, gyro_bias_rw_rad_s2_rthz=0.0)
    T = 10.0
    t, d = _static_runs(preset, range(200), T)
    nav = strapdown(t, d["gyro_radps"], d["accel_mps2"], np.eye(3), np.zeros(3), np.zeros(3))
    angle = so3_log(nav.R_world_imu[:, -1])  # [seeds, 3]
    ratio = angle.std() / (preset.gyro_noise_density_rad_s_rthz * math.sqrt(T))
    assert ratio == pytest.approx(1.0, rel=0.2)  # measured: 1.01


def test_strapdown_drift_with_all_error_terms_matches_the_model():
    """Full consumer noise on a level, static IMU: angle and velocity error variances after T are
    N^2 T + sigma0^2 T^2 + K^2 T^3 / 3 (white noise, initial bias, bias random walk)."""
    T = 4.0
    t, d = _static_runs(CONSUMER, range(200), T)
    # Velocity error from the accelerometer alone (gyro ideal), so tilt does not couple gravity in.
    nav = strapdown(t, d["gyro_true_radps"], d["accel_mps2"], np.eye(3), np.zeros(3), np.zeros(3))
    var_v = (CONSUMER.accel_noise_density_m_s2_rthz**2 * T + CONSUMER.accel_bias_sigma_m_s2**2 * T**2
             + CONSUMER.accel_bias_rw_m_s3_rthz**2 * T**3 / 3)
    assert nav.velocity_world_mps[:, -1].std() / math.sqrt(var_v) == pytest.approx(1.0, rel=0.2)
    nav = strapdown(t, d["gyro_radps"], d["accel_true_mps2"], np.eye(3), np.zeros(3), np.zeros(3))
    var_a = (CONSUMER.gyro_noise_density_rad_s_rthz**2 * T + CONSUMER.gyro_bias_sigma_rad_s**2 * T**2
             + CONSUMER.gyro_bias_rw_rad_s2_rthz**2 * T**3 / 3)
    assert so3_log(nav.R_world_imu[:, -1]).std() / math.sqrt(var_a) == pytest.approx(1.0, rel=0.2)


def test_same_seed_same_arrays():
    ego = _ego()
    t = _times(0.5, 2.0)
    a = simulate_imu(ego, MOUNT, t, CONSUMER, np.random.default_rng(42))
    b = simulate_imu(ego, MOUNT, t, CONSUMER, np.random.default_rng(42))
    c = simulate_imu(ego, MOUNT, t, CONSUMER, np.random.default_rng(43))
    for field in dataclasses.fields(a):
        np.testing.assert_array_equal(getattr(a, field.name), getattr(b, field.name))
    assert not np.array_equal(a.gyro_radps, c.gyro_radps)
    np.testing.assert_array_equal(a.gyro_true_radps, c.gyro_true_radps)
    rng = np.random.default_rng(5)
    state = rng.bit_generator.state
    simulate_imu(ego, MOUNT, t, CONSUMER, rng, noise=False)
    assert rng.bit_generator.state == state  # noise-free runs draw nothing


# -- inputs ----------------------------------------------------------------------


def test_presets_load_and_reject_unknown_keys(tmp_path):
    assert {"consumer", "industrial"} <= set(available_presets())
    ind = load_preset("industrial")
    assert ind.gyro_noise_density_rad_s_rthz < CONSUMER.gyro_noise_density_rad_s_rthz
    assert CONSUMER.rate_hz == 200.0
    assert CONSUMER.figures()["gyro_noise_mdps_rthz"] == pytest.approx(8.0, rel=0.05)
    text = (PRESET_DIR / "consumer.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[gyro]", "[gyro]\nbias_sigam_rad_s = 1.0"))
    with pytest.raises(ScenarioError, match=r"\[gyro\] unknown key 'bias_sigam_rad_s'"):
        load_preset(bad)
    bad.write_text(text.replace("bias_sigma_rad_s", "bias_sigam_rad_s"))
    # a required key misspelt is named as the typo, not as a missing key
    with pytest.raises(ScenarioError,
                       match=r"\[gyro\] unknown key 'bias_sigam_rad_s' \(did you mean 'bias_sigma_rad_s'"):
        load_preset(bad)
    with pytest.raises(ScenarioError, match="unknown IMU preset"):
        load_preset("consumr")


def test_bad_imu_inputs_are_rejected():
    ego = _ego()
    with pytest.raises(ImuError, match="uniformly spaced"):
        simulate_imu(ego, MOUNT, [1.0, 1.005, 1.02], CONSUMER, np.random.default_rng(0))
    with pytest.raises(ImuError, match="rotation"):
        simulate_imu(ego, np.diag([1.0, 1.0, -1.0, 1.0]), [1.0], CONSUMER, np.random.default_rng(0))


def test_so3_exp_log_round_trip():
    phi = np.random.default_rng(0).normal(size=(50, 3))
    phi = phi / np.linalg.norm(phi, axis=1, keepdims=True) * np.linspace(1e-9, 3.0, 50)[:, None]
    R = so3_exp(phi)
    np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    np.testing.assert_allclose(so3_log(R), phi, atol=1e-12)
