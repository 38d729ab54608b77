"""Odometry: Kabsch (exactness, reflections, torch twin), ICP, Doppler ego velocity, the inertial
network's windows, the EKF's consistency, the scene-flow network and the trajectory metrics."""

from __future__ import annotations

import numpy as np
import pytest

from mmemp.odometry.kabsch import icp, kabsch, kabsch_torch
from mmemp.odometry.lie import T_inv, make_T, relative_T, se3_error, so3_exp


def _random_T(rng: np.random.Generator, angle: float = 1.0, shift: float = 3.0) -> np.ndarray:
    axis = rng.normal(size=3)
    return make_T(so3_exp(axis / np.linalg.norm(axis) * angle), rng.uniform(-shift, shift, 3))


def test_kabsch_recovers_transform_exactly():
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = _random_T(rng, angle=rng.uniform(0, np.pi))
        a = rng.normal(size=(50, 3)) * 5
        b = a @ T[:3, :3].T + T[:3, 3]
        et, er = se3_error(kabsch(a, b), T)
        assert et < 1e-9 and er < 1e-9


def test_kabsch_weights_ignore_outliers():
    rng = np.random.default_rng(1)
    T = _random_T(rng)
    a = rng.normal(size=(40, 3)) * 4
    b = a @ T[:3, :3].T + T[:3, 3]
    b[:10] += rng.normal(size=(10, 3)) * 5  # corrupted correspondences, weight zero
    w = np.r_[np.zeros(10), np.ones(30)]
    et, er = se3_error(kabsch(a, b, w), T)
    assert et < 1e-9 and er < 1e-9


def test_reflection_fix_on_coplanar_points():
    # coplanar sources: H has a zero singular value and the unfixed formula can return a mirror
    rng = np.random.default_rng(2)
    found_reflection = False
    for _ in range(50):
        T = _random_T(rng, angle=rng.uniform(0.5, 3.0))
        a = np.c_[rng.normal(size=(30, 2)) * 3, np.zeros(30)]
        b = a @ T[:3, :3].T + T[:3, 3]
        fixed = kabsch(a, b)
        assert np.linalg.det(fixed[:3, :3]) == pytest.approx(1.0)
        assert max(se3_error(fixed, T)) < 1e-8
        raw = kabsch(a, b, allow_reflection=True)
        found_reflection |= np.linalg.det(raw[:3, :3]) < 0
    assert found_reflection, "the unfixed formula never produced a reflection in 50 coplanar draws"


def test_reflection_fix_on_mirrored_target_is_best_proper_rotation():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(60, 3)) * np.array([4.0, 2.0, 1.0])
    b = a * np.array([1.0, -1.0, 1.0])  # a mirror image: no rotation maps a onto b
    T = kabsch(a, b)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    assert np.linalg.det(kabsch(a, b, allow_reflection=True)[:3, :3]) == pytest.approx(-1.0)

    def cost(M):
        return np.sum((a @ M[:3, :3].T + M[:3, 3] - b) ** 2)

    # no proper rotation from a dense random sample does better (naive twin of the optimum)
    best = min(cost(kabsch(a, a @ so3_exp(rng.normal(size=3) * 2).T)) for _ in range(1))
    others = [cost(make_T(so3_exp(v), b.mean(0) - so3_exp(v) @ a.mean(0))) for v in rng.normal(size=(3000, 3)) * 2]
    assert cost(T) <= min(others) + 1e-9
    assert best >= 0


def test_kabsch_torch_matches_numpy_and_has_gradients():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(4)
    a = rng.normal(size=(3, 20, 3))
    Ts = [_random_T(rng) for _ in range(3)]
    b = np.stack([a[i] @ Ts[i][:3, :3].T + Ts[i][:3, 3] for i in range(3)]) + rng.normal(size=a.shape) * 0.01
    w = rng.uniform(0.1, 1.0, (3, 20))
    ta = torch.tensor(a, requires_grad=True)
    R, t = kabsch_torch(ta, torch.tensor(b), torch.tensor(w), eps=0.0)
    for i in range(3):
        ref = kabsch(a[i], b[i], w[i])
        assert np.allclose(R[i].detach().numpy(), ref[:3, :3], atol=1e-9)
        assert np.allclose(t[i].detach().numpy(), ref[:3, 3], atol=1e-9)
    (R.sum() + t.sum()).backward()
    assert torch.isfinite(ta.grad).all()


def test_icp_recovers_small_motion_of_structured_cloud():
    rng = np.random.default_rng(5)
    # two walls and a floor patch, like a street
    wall = np.c_[rng.uniform(0, 30, 300), np.full(300, 6.0), rng.uniform(0, 5, 300)]
    wall2 = np.c_[rng.uniform(0, 30, 300), np.full(300, -6.0), rng.uniform(0, 5, 300)]
    poles = np.c_[np.repeat([5.0, 12.0, 20.0], 40), np.repeat([3.0, -2.0, 4.0], 40), np.tile(np.linspace(0, 4, 40), 3)]
    src = np.concatenate([wall, wall2, poles])
    T = make_T(so3_exp([0.0, 0.0, 0.02]), [-0.5, 0.05, 0.0])
    dst = src @ T[:3, :3].T + T[:3, 3]
    est = icp(src, dst)
    et, er = se3_error(est, T)
    assert et < 0.01 and er < 1e-3


def test_doppler_ego_velocity_with_movers():
    from mmemp.odometry.sceneflow import doppler_ego_velocity, moving_labels

    rng = np.random.default_rng(6)
    x = rng.uniform(-1, 1, (200, 3)) * [20, 15, 2] + [25, 0, 0]
    v = np.array([8.0, 0.3, 0.0])
    u = x / np.linalg.norm(x, axis=1, keepdims=True)
    vr = u @ v
    vr[:20] += rng.uniform(3, 8, 20)  # movers
    est, res = doppler_ego_velocity(x, vr)
    assert np.allclose(est, v, atol=1e-3)  # a 1e-3 ridge keeps degenerate geometries finite
    mov = moving_labels(x, vr, est)
    assert mov[:20].all() and not mov[20:].any()


def test_relative_T_convention():
    rng = np.random.default_rng(7)
    T = np.stack([_random_T(rng) for _ in range(3)])
    rel = relative_T(T)
    p_prev = rng.normal(size=3)
    world = T[0][:3, :3] @ p_prev + T[0][:3, 3]
    in_cur = T_inv(T[1])[:3, :3] @ world + T_inv(T[1])[:3, 3]
    assert np.allclose(rel[0][:3, :3] @ p_prev + rel[0][:3, 3], in_cur)


def test_inertial_windows_and_double_integral_feature():
    pytest.importorskip("torch")
    from mmemp.odometry.inertial import InertialConfig, InertialModel, make_windows, random_trajectory

    rng = np.random.default_rng(8)
    cfg = InertialConfig()
    x, d = make_windows(random_trajectory(rng, duration_s=12.0), rng, cfg, stride_s=1.0)
    assert x.shape[1:] == (6, cfg.n_samples) and d.shape == (len(x), 3)
    assert np.abs(d[:, 2]).max() < 1e-3  # planar drives: no vertical displacement
    m = InertialModel(cfg)
    disp, sigma = m.predict(x[:4])
    assert disp.shape == (4, 3) and np.all(sigma > 0)


def test_shipped_inertial_weights_are_calibrated():
    from mmemp.odometry.inertial import DEFAULT_WEIGHTS, InertialModel

    if not DEFAULT_WEIGHTS.exists():
        pytest.skip("no shipped inertial weights")
    info = InertialModel.load().info
    # vertical displacement is observable: small error; every axis roughly calibrated
    assert info["val_rmse_m"][2] < 0.25
    for frac in info["val_within_2sigma"]:
        assert 0.8 < frac <= 1.0


def test_ekf_consistency_and_fusion_gain():
    from mmemp.odometry.consistency import nees_monte_carlo

    r = nees_monte_carlo(3, duration_s=4.0, seed=3)
    s = r.summary()
    # a consistent filter gives ANEES near 6; allow a factor of two either way for 3 short runs
    assert 2.0 < s["anees_rel_mean"] < 12.0
    assert 1.0 < s["anees_pose_mean"] < 12.0
    assert r.rel_trans_rmse_m < r.vio_rel_trans_rmse_m


def test_flow_network_shapes_and_proper_rotation():
    pytest.importorskip("torch")
    from mmemp.odometry.sceneflow import FlowConfig, FlowModel

    rng = np.random.default_rng(9)
    m = FlowModel(FlowConfig(max_points=64))
    x = rng.uniform(-1, 1, (100, 3)) * [20, 10, 2] + [20, 0, 0]
    prev = m.prepare(x, rng.normal(size=100), rng.uniform(5, 30, 100))
    cur = m.prepare(x + [0.5, 0, 0], rng.normal(size=100), rng.uniform(5, 30, 100))
    r = m.estimate(prev, cur, 0.1)
    assert r.flow_m.shape == (64, 3) and r.moving_prob.shape == (64,)
    assert np.linalg.det(r.T_pc[:3, :3]) == pytest.approx(1.0, abs=1e-6)


def _static_scene_pair(rng, v_radar, dt, n=300):
    """A static scene seen from a radar moving at v_radar (radar frame): clouds and radial velocities."""
    x = rng.uniform(-1, 1, (n, 3)) * [20, 15, 2] + [25, 0, 0.5]
    u = x / np.linalg.norm(x, axis=1, keepdims=True)
    vr = u @ v_radar + rng.normal(0, 0.05, n)  # positive approaching
    x_c = x - v_radar * dt
    u_c = x_c / np.linalg.norm(x_c, axis=1, keepdims=True)
    return x, vr, x_c, u_c @ v_radar + rng.normal(0, 0.05, n)


def test_flow_prior_is_the_doppler_translation_over_the_time_step():
    pytest.importorskip("torch")
    from mmemp.odometry.sceneflow import FlowModel

    rng = np.random.default_rng(4)
    v = np.array([9.0, -1.0, 0.0])
    x, vr, _, _ = _static_scene_pair(rng, v, 0.1)
    m = FlowModel()
    prev = m.prepare(x, vr, rng.uniform(5, 30, len(x)))
    assert np.allclose(m.prior(prev, 0.1), -v * 0.1, atol=0.01)
    assert np.allclose(m.prior(prev, 0.2), -v * 0.2, atol=0.02)
    with pytest.raises(ValueError, match="time step"):
        m.prior(prev, 0.0)


def test_shipped_flow_model_recovers_ego_motion_of_a_static_scene():
    pytest.importorskip("torch")
    from mmemp.odometry.sceneflow import DEFAULT_WEIGHTS, FlowModel

    if not DEFAULT_WEIGHTS.exists():
        pytest.skip("no shipped scene-flow weights")
    rng = np.random.default_rng(5)
    m = FlowModel.load()
    for v, dt in (([5.0, 0.0, 0.0], 0.1), ([12.0, 0.5, 0.0], 0.1), ([8.0, 0.0, 0.0], 0.2)):
        v = np.asarray(v)
        x, vr, x_c, vr_c = _static_scene_pair(rng, v, dt)
        snr = rng.uniform(5, 30, len(x))
        r = m.estimate(m.prepare(x, vr, snr), m.prepare(x_c, vr_c, snr), dt)
        # a static scene: T_p^c moves every point by -v dt
        assert np.linalg.norm(r.T_pc[:3, 3] + v * dt) < 0.15, (v, dt, r.T_pc[:3, 3])


def test_ate_with_evo():
    pytest.importorskip("evo")
    from mmemp.odometry.metrics import ate, chain

    rng = np.random.default_rng(10)
    steps = np.stack([make_T(so3_exp([0, 0, 0.01]), [0.5, 0.0, 0.0]) for _ in range(30)])
    truth = chain(steps, np.eye(4))
    t = np.arange(31) * 0.1
    assert ate(truth, truth, t)["rmse_m"] < 1e-9
    moved = np.stack([_random_T(rng) @ T for T in [np.eye(4)]])[0] @ truth  # a rigidly moved copy
    assert ate(moved, truth, t)["rmse_m"] < 1e-6
    assert ate(moved, truth, t, align=False)["rmse_m"] > 0.1
