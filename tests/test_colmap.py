"""COLMAP's baseline on a tiny simulated camera sequence: static points land on the truth given exact poses."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pycolmap")

from mmemp.recon.colmap import COLMAP, ColmapConfig, colmap_points, colmap_reconstruction  # noqa: E402
from mmemp.recon.evaluate import FeatureTruth, evaluate  # noqa: E402
from mmemp.recon.geometry import optical_poses, project  # noqa: E402
from mmemp.recon.inputs import PoseConfig, ReconInputs  # noqa: E402
from mmemp.recon.triangulate import triangulate  # noqa: E402
from simtest.store import open_sequence  # noqa: E402

SCENE = """
[scene]
name = "colmap_small"
seed = 3

[frames]
count = 5
period_s = 0.1

[ego]
waypoints_xy_m = [[0.0, 0.0], [20.0, 0.0]]
speeds_mps = 10.0

[sensors.radar]
position_m = [2.0, 0.0, 0.6]

[sensors.camera]
# looking to the left, at the wall: the drive gives the wall points a wide baseline (a side camera)
position_m = [1.6, 0.0, 1.4]
rpy_deg = [0.0, 0.0, 90.0]
rate_hz = 10.0
width = 400
height = 300
hfov_deg = 60.0
spp = 1

[solver]
max_depth = 1
samples_per_src = 5000
rcs_samples = 2000

[[objects]]
name = "road"
shape = "plane"
size_m = [60.0, 30.0]
position_m = [20.0, 0.0, 0.0]
material = "concrete"

[[objects]]
name = "wall"
shape = "box"
size_m = [30.0, 1.0, 8.0]
position_m = [14.0, 4.5, 4.0]
material = "concrete"

[[objects]]
name = "wall_right"
shape = "box"
size_m = [30.0, 1.0, 8.0]
position_m = [14.0, -4.5, 4.0]
material = "wood"
"""


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from conftest import generated_store

    return generated_store(tmp_path_factory, "colmap", SCENE)


@pytest.fixture(scope="module")
def exact(store):
    reader = open_sequence(store)
    inputs = ReconInputs.from_store(reader, pose=PoseConfig(kind="truth"))
    return reader, inputs, colmap_points(inputs, ColmapConfig())


def test_static_points_on_the_truth_with_exact_poses(exact):
    reader, inputs, pts = exact
    assert pts.summary["points"] >= 100 and pts.summary["mean_reprojection_error_px"] < 1.0
    rec = colmap_reconstruction(inputs, points=pts)
    truth = FeatureTruth.from_store(reader, rec)
    X, _ = truth.state(np.arange(len(pts.X_world)), float(truth._times[0]))
    err = np.linalg.norm(pts.X_world - X, axis=1)
    depth = np.linalg.norm(pts.X_world - inputs.pose_source.poses(inputs.camera_times_s[:1])[0, :3, 3], axis=1)
    near = np.isfinite(err) & (depth < 15.0)
    assert near.sum() >= 50
    assert np.median(err[near]) < 0.02 and np.percentile(err[near], 90) < 0.05  # on the exact surface point
    ev = evaluate(reader, rec, truth)["sources"][COLMAP]
    assert ev["n_static_points"] > 0 and ev["static_median_m"] < 0.03


@pytest.mark.slow
def test_drifting_poses_move_the_points(store, exact):
    """The given poses are used as they are: a drifting pose source shifts COLMAP's points with it."""
    reader, inputs_exact, pts_exact = exact
    drift = ReconInputs.from_store(reader, pose=PoseConfig(kind="drift", position_rw_m_per_sqrt_s=1.0, seed=1))
    pts = colmap_points(drift, ColmapConfig())
    T_e = inputs_exact.pose_source.poses(inputs_exact.camera_times_s)
    T_d = drift.pose_source.poses(drift.camera_times_s)
    assert np.abs(T_e[:, :3, 3] - T_d[:, :3, 3]).max() > 0.05
    c_e, c_d = np.nanmedian(pts_exact.X_world, 0), np.nanmedian(pts.X_world, 0)
    assert np.linalg.norm(c_e - c_d) > 0.02


def test_observations_in_the_testbed_pixel_convention(exact):
    """COLMAP's points reproject onto their observations through the testbed's K (OpenCV pixel centres),
    and the testbed's own triangulation of the same observations gives the same points (a twin)."""
    _, inputs, pts = exact
    T_wc = optical_poses(inputs.pose_source.poses(inputs.camera_times_s))
    uv_hat, _ = project(pts.X_world[:, None, :], inputs.K, T_wc[None])
    obs = np.isfinite(pts.uv[..., 0])
    r = np.linalg.norm(uv_hat - pts.uv, axis=-1)[obs]
    assert np.median(r) < 0.5
    # a half-pixel slip in the conversion would bias every residual by ~0.7 px
    assert abs(np.median((uv_hat - pts.uv)[obs][:, 0])) < 0.1
    tri = triangulate(pts.uv, T_wc, inputs.K, min_parallax_deg=0.0, max_rms_px=None)
    ok = tri.ok
    assert ok.mean() > 0.9
    d = np.linalg.norm(tri.X_world[ok] - pts.X_world[ok], axis=1)
    assert np.median(d) < 0.01
