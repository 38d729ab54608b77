"""DVIR on synthetic boxes with known answers: accuracy, the paper formulation's degeneracy, failure reasons."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mmemp.recon.dvir import DvirConfig, Variant, _linear_init, _plane_basis, depth_prior, solve
from mmemp.recon.lm import lm_solve
from mmemp.recon.synthetic import synthetic_window, two_frame
from mmemp.recon.triangulate import triangulate

LOOSE = DvirConfig(strict=False)


def _err(res, truth) -> tuple[float, float]:
    P = res.points_at(0.0)
    return (float(np.median(np.linalg.norm(P - truth.P[res.track_ids], axis=1))),
            float(np.linalg.norm(res.velocity_world - truth.v)))


def test_ground_plane_recovers_a_crossing_car():
    win, truth = synthetic_window(n_features=50, pixel_noise_px=0.5, seed=1)
    res = solve(win, Variant.GROUND_PLANE)
    assert res.ok, res.reason
    e3, ev = _err(res, truth)
    assert e3 < 0.10 and ev < 0.1                     # 3-D error < 10 cm, translation < 1 cm per 0.1 s
    assert res.quality["depth_sigma_m"] < 0.1 and res.quality["n_contact_used"] > 10
    assert abs(res.velocity_world[2]) < 1e-12          # parallel to the road


def test_ground_plane_without_ego_motion():
    """A zero baseline does not hurt the ground-plane variant: the road contact fixes the scale.

    Less accurate than with ego motion: with the camera still, the silhouette's bottom row hardly
    moves, so its quantisation (up to half a pixel, ~0.3 m of depth here) does not average out.
    """
    win, truth = synthetic_window(ego_speed_mps=0.0, pixel_noise_px=0.5, seed=2)
    res = solve(win, Variant.GROUND_PLANE)
    assert res.ok, res.reason
    e3, ev = _err(res, truth)
    assert e3 < 0.3 and ev < 0.2


def test_paper_rays_shows_the_scale_freedom():
    win, _ = synthetic_window(n_features=8, pixel_noise_px=0.0, seed=3)
    res = solve(two_frame(win), Variant.PAPER_RAYS, LOOSE)
    q = res.quality
    assert not res.ok and res.forced and res.reason.startswith("scale unobservable")
    # a null vector of the Jacobian is the two-view scale family (k P, R^T (k t' - t))
    assert q["sv_min"] < 1e-4 * q["sv_next"]
    assert q["null_scale_alignment"] > 0.99
    # and the solution stays wherever it starts: depths follow the initial depth x0.5, x1, x2
    d = np.array(q["init_depths_m"])
    assert d[0] < 0.7 * d[1] < 0.7 * 0.7 * d[2]
    with pytest.raises(AssertionError):
        assert solve(two_frame(win), Variant.PAPER_RAYS).ok   # strict: left out


def test_paper_literal_is_unique_but_biased():
    win, truth = synthetic_window(n_features=8, pixel_noise_px=0.0, seed=3)
    res = solve(two_frame(win), Variant.PAPER_LITERAL, LOOSE)
    q = res.quality
    d = np.array(q["init_depths_m"])
    assert np.ptp(d) < 0.01 * d.mean()                     # one solution whatever the start...
    true_depth = np.median(np.linalg.norm(truth.P - win.T_world_cv[(len(win.times_s) - 1) // 2, :3, 3], axis=1))
    assert abs(q["depth_m"] - true_depth) > 0.3 * true_depth  # ...but not the right one


def test_const_velocity_needs_a_non_constant_ego_velocity():
    win, _ = synthetic_window(pixel_noise_px=0.5, seed=4)
    res = solve(win, Variant.CONST_VELOCITY)
    assert not res.ok and res.reason.startswith("constant ego velocity")
    win, truth = synthetic_window(pixel_noise_px=0.5, seed=4, window=15, ego_accel_mps2=-4.0, lateral_m=-2.0)
    res = solve(win, Variant.CONST_VELOCITY)
    assert res.ok, res.reason
    e3, _ = _err(res, truth)
    assert e3 < 0.5


@pytest.mark.parametrize("variant", list(Variant))
def test_degenerate_inputs_give_reasons(variant):
    win, _ = synthetic_window(n_features=20, pixel_noise_px=0.5, seed=5)

    def run(w):
        w = two_frame(w) if variant.two_frame else w
        res = solve(w, variant)
        assert not res.ok and res.reason and len(res.points_world) == 0
        return res.reason

    assert run(replace(win, uv=win.uv[:1], track_ids=win.track_ids[:1])).startswith("too few features")
    nan = win.uv.copy()
    nan[1:] = np.nan
    assert run(replace(win, uv=nan)).startswith("too few features")
    far = replace(win, contour=np.where(win.contour >= 0, 240, -1), plane_offset_m=np.full(len(win.times_s), -1.4))
    assert run(far).startswith("object too far")
    static_cam = replace(win, T_world_cv=np.repeat(win.T_world_cv[(len(win.times_s) - 1) // 2][None],
                                                   len(win.times_s), axis=0))
    if variant is Variant.GROUND_PLANE:
        no_contact = replace(win, contact_ok=np.zeros_like(win.contact_ok))
        assert run(no_contact).startswith("no ground contact")
    else:
        assert run(static_cam).startswith("near-zero baseline")


def test_nan_pixels_are_dropped_not_propagated():
    win, truth = synthetic_window(n_features=40, pixel_noise_px=0.5, seed=6)
    uv = win.uv.copy()
    uv[:5, :, 0] = np.nan                 # u missing, v present: the observation is unusable
    res = solve(replace(win, uv=uv), Variant.GROUND_PLANE)
    assert res.ok and np.all(np.isfinite(res.points_world)) and not np.isin(np.arange(5), res.track_ids).any()


def test_depth_prior_from_the_road_contact():
    win, truth = synthetic_window(pixel_noise_px=0.0, seed=7)
    d, src = depth_prior(win)
    assert src == "ground contact"
    ref = (len(win.times_s) - 1) // 2
    near_face = truth.box_min[0] - win.T_world_cv[ref, 0, 3]
    assert abs(d[ref] - near_face) < 0.05 * near_face


def test_linear_init_is_exact_without_noise():
    win, truth = synthetic_window(pixel_noise_px=0.0, seed=8, window=15, ego_accel_mps2=-4.0, lateral_m=-2.0)
    P, q = _linear_init(win, win.uv, np.eye(3), np.full(len(win.times_s), 10.0), prior_weight=1e-9)
    assert np.allclose(q, truth.v, atol=1e-3) and np.allclose(P, truth.P, atol=1e-2)
    # the plane-basis version too, velocity parallel to the road
    P, q = _linear_init(win, win.uv, _plane_basis(win.plane_normal), np.full(len(win.times_s), 10.0), 1e-9)
    assert np.allclose(_plane_basis(win.plane_normal) @ q, truth.v, atol=1e-3)


def test_lm_matches_scipy_on_a_small_problem():
    """The block-arrow Levenberg-Marquardt against scipy's dense least_squares (its slow, obvious twin)."""
    from scipy.optimize import least_squares

    from mmemp.recon.dvir import _MultiFrame, contact_observations

    win, _ = synthetic_window(n_features=8, window=5, pixel_noise_px=0.5, seed=9)
    B = _plane_basis(win.plane_normal)
    prob = _MultiFrame(win, win.uv, B, contact_observations(win, win.uv), DvirConfig())
    P0, q0 = _linear_init(win, win.uv, B, np.full(5, 18.0))
    ours = lm_solve(prob.residual, prob.jacobian, prob.block, P0, q0, loss="soft_l1", f_scale=3.0, max_iter=100)
    N = len(P0)
    ref = least_squares(lambda x: prob.residual(x[:3 * N].reshape(N, 3), x[3 * N:]),
                        np.concatenate([P0.ravel(), q0]), loss="soft_l1", f_scale=3.0, xtol=1e-12, ftol=1e-12)
    assert ours.cost == pytest.approx(ref.cost, rel=1e-6)
    assert np.allclose(ours.q, ref.x[3 * N:], atol=1e-4)


def test_static_triangulation_multiview():
    rng = np.random.default_rng(0)
    win, _ = synthetic_window(pixel_noise_px=0.0, seed=10, object_velocity=(0.0, 0.0, 0.0))
    X = np.c_[rng.uniform(10, 30, 30), rng.uniform(-5, 5, 30), rng.uniform(0, 4, 30)]
    from mmemp.recon.geometry import project

    uv, _ = project(X[:, None, :], win.K, win.T_world_cv[None])
    tri = triangulate(uv + 0.3 * rng.standard_normal(uv.shape), win.T_world_cv, win.K, min_parallax_deg=0.1)
    assert tri.ok.mean() > 0.8
    assert np.median(np.linalg.norm(tri.X_world[tri.ok] - X[tri.ok], axis=1)) < 0.5
    one = uv.copy()
    one[:, 1:] = np.nan
    assert set(triangulate(one, win.T_world_cv, win.K).reason) == {"fewer than two observations"}


def test_triangulation_of_no_tracks_is_empty():
    """A frame window where the tracker kept no background track (the view blocked) triangulates nothing, without
    failing."""
    import numpy as np

    from mmemp.recon.triangulate import triangulate

    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    T = np.repeat(np.eye(4)[None], 3, axis=0)
    T[:, 0, 3] = [0.0, 0.5, 1.0]
    tri = triangulate(np.zeros((0, 3, 2)), T, K)
    assert tri.X_world.shape == (0, 3) and tri.ok.shape == (0,)
