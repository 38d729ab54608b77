"""The applications' metrics (mmemp.apps) against hand-computed cases, and one end-to-end run on a tiny store."""

from __future__ import annotations

import numpy as np
import pytest

from mmemp.apps.detection import (
    Box,
    Detection,
    DetectorConfig,
    FrameResult,
    average_precision,
    detect,
    evaluate_frames,
    match_frame,
    rotated_iou,
    score_frame,
    truth_boxes,
)
from mmemp.apps.drift import drift, trajectory_errors
from mmemp.apps.mapping import accumulate, map_scores, sample_faces, visible_faces
from mmemp.pointcloud import PointCloud

# --- rotated IoU ---------------------------------------------------------------------------------------------


def test_rotated_iou_of_known_boxes():
    a = Box(0.0, 0.0, 4.0, 2.0, 0.0)
    assert rotated_iou(a, a) == pytest.approx(1.0, abs=1e-6)
    # shifted 1 m along its length: intersection 3 x 2 = 6, union 8 + 8 - 6 = 10
    assert rotated_iou(a, Box(1.0, 0.0, 4.0, 2.0, 0.0)) == pytest.approx(0.6, abs=1e-6)
    # the same box turned by 180 deg is the same rectangle
    assert rotated_iou(a, Box(0.0, 0.0, 4.0, 2.0, np.pi)) == pytest.approx(1.0, abs=1e-6)
    # a 2 x 2 square and itself turned by 45 deg: the octagon 8 (sqrt 2 - 1)
    inter = 8 * (np.sqrt(2) - 1)
    sq = Box(0.0, 0.0, 2.0, 2.0, 0.0)
    assert rotated_iou(sq, Box(0.0, 0.0, 2.0, 2.0, np.pi / 4)) == pytest.approx(inter / (8 - inter), abs=1e-5)
    # a box across another one at right angles: a 2 x 2 overlap of two 4 x 2 boxes
    assert rotated_iou(a, Box(0.0, 0.0, 4.0, 2.0, np.pi / 2)) == pytest.approx(4 / 12, abs=1e-6)
    assert rotated_iou(a, Box(10.0, 0.0, 4.0, 2.0, 0.3)) == 0.0
    assert rotated_iou(a, Box(0.0, 0.0, 0.0, 2.0, 0.0)) == 0.0


# --- AP --------------------------------------------------------------------------------------------------------


def _det(box: Box, score: float, ghost: float | None = 0.0) -> Detection:
    return Detection(box, score, 5, ghost, np.arange(5))


def test_ap_of_a_perfect_list_is_one():
    gts = [[Box(5.0, 0.0, 4.5, 1.8, 0.1), Box(12.0, 3.0, 0.5, 0.5, 0.0)], [Box(6.0, 0.5, 4.5, 1.8, 0.2)]]
    frames = [score_frame([_det(b, 1.0 + i) for i, b in enumerate(g)], g) for g in gts]
    ev = evaluate_frames(frames)
    assert ev["ap_30"] == pytest.approx(1.0) and ev["ap_50"] == pytest.approx(1.0)
    assert ev["false_alarms"] == 0 and ev["n_targets"] == 3


def test_ap_of_a_half_wrong_list():
    g = [Box(0.0, 0.0, 4.0, 2.0, 0.0), Box(10.0, 0.0, 4.0, 2.0, 0.0)]
    wrong = [Box(0.0, 20.0, 4.0, 2.0, 0.0), Box(0.0, -20.0, 4.0, 2.0, 0.0)]
    # ranked hit, miss, hit, miss: precision 1 at recall 1/2, 2/3 at recall 1 -> AP = 1/2 + 1/2 * 2/3
    dets = [_det(g[0], 4.0), _det(wrong[0], 3.0, ghost=0.8), _det(g[1], 2.0), _det(wrong[1], 1.0, ghost=0.2)]
    f = score_frame(dets, g)
    assert average_precision([f["results"][0.5]]) == pytest.approx(0.5 + 0.5 * 2 / 3)
    assert f["false_alarms"] == 2 and f["ghost_false_alarms"] == 1
    # the false alarms ranked below the hits cost nothing
    dets = [_det(g[0], 4.0), _det(g[1], 3.0), _det(wrong[0], 2.0), _det(wrong[1], 1.0)]
    assert average_precision([score_frame(dets, g)["results"][0.5]]) == pytest.approx(1.0)
    # half the targets found, nothing wrong: AP 1/2
    assert average_precision([match_frame([_det(g[0], 1.0)], g, iou_threshold=0.5)]) == pytest.approx(0.5)
    # a box shifted by 1 m along a 4 m length has IoU 0.6: a hit at 0.5, not at 0.7
    shifted = [_det(Box(1.0, 0.0, 4.0, 2.0, 0.0), 1.0)]
    assert match_frame(shifted, g[:1], iou_threshold=0.5).hit.tolist() == [True]
    assert match_frame(shifted, g[:1], iou_threshold=0.7).hit.tolist() == [False]
    # a detection on a don't-care box is neither hit nor false alarm
    f = score_frame([_det(wrong[0], 1.0)], g, dont_care=[wrong[0]])
    assert f["false_alarms"] == 0 and f["results"][0.3].ignored.tolist() == [True]
    assert average_precision([FrameResult(np.zeros(0), np.zeros(0, bool), np.zeros(0, bool), 0)]) is None


def test_detector_boxes_a_rectangle_of_points():
    rng = np.random.default_rng(0)
    # a 4 x 2 m rectangle's outline yawed by 0.4 rad at (10, 3), and a far-away single point
    t = np.linspace(-1, 1, 40)
    outline = np.concatenate([np.c_[2 * t, np.full_like(t, 1)], np.c_[2 * t, np.full_like(t, -1)],
                              np.c_[np.full_like(t, 2), t], np.c_[np.full_like(t, -2), t]])
    c, s = np.cos(0.4), np.sin(0.4)
    xy = outline @ np.array([[c, s], [-s, c]]) + [10.0, 3.0]
    xyz = np.c_[np.vstack([xy, [[30.0, -10.0]]]), np.zeros(len(xy) + 1)]
    cloud = PointCloud.from_spherical(np.linalg.norm(xyz, axis=1), np.arctan2(xyz[:, 1], xyz[:, 0]),
                                      np.zeros(len(xyz)), rng.normal(0, 0.1, len(xyz)), np.full(len(xyz), 10.0))
    dets = detect(cloud, DetectorConfig(eps_m=0.5, min_samples=3))
    assert len(dets) == 1 and dets[0].n_points == len(xy) and dets[0].ghost_fraction is None
    assert rotated_iou(dets[0].box, Box(10.0, 3.0, 4.0, 2.0, 0.4)) > 0.97


def test_truth_box_in_the_radar_frame():
    from mmemp.apps.scene import ActorBox

    actor = ActorBox(object_id=1, index=0, kind="car", centre_body_m=(0.5, 0.0), length_m=4.5, width_m=1.8)
    T_obj = np.eye(4)
    yaw = 0.3
    T_obj[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    T_obj[:3, 3] = [20.0, 5.0, 0.0]
    T_radar = np.eye(4)
    T_radar[:3, 3] = [2.0, 1.0, 0.6]
    (b,) = truth_boxes([actor], T_radar, T_obj[None])
    assert b.x_m == pytest.approx(18.0 + 0.5 * np.cos(yaw)) and b.y_m == pytest.approx(4.0 + 0.5 * np.sin(yaw))
    assert b.yaw_rad == pytest.approx(yaw) and (b.length_m, b.width_m) == (4.5, 1.8)


# --- mapping -----------------------------------------------------------------------------------------------------


SQUARE_V = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 2.0, 0.0], [0.0, 2.0, 0.0]])
SQUARE_F = np.array([[0, 1, 2], [0, 2, 3]])


def test_chamfer_of_a_map_against_itself_and_a_shifted_copy():
    pts = sample_faces(SQUARE_V, SQUARE_F, 0.05, rng=1)
    assert abs(len(pts) - 4.0 / 0.05 ** 2) < 60  # 1600 expected
    assert np.all((pts[:, :2] >= 0) & (pts[:, :2] <= 2)) and np.all(pts[:, 2] == 0)
    s = map_scores(pts, pts)
    assert s["accuracy_mean_m"] == 0 and s["completeness_mean_m"] == 0 and s["chamfer_m"] == 0
    # shifted off the plane by 0.3 m: every nearest neighbour is the point's own copy, 0.3 m away
    s = map_scores(pts + [0.0, 0.0, 0.3], pts)
    assert s["accuracy_mean_m"] == pytest.approx(0.3) and s["completeness_mean_m"] == pytest.approx(0.3)
    assert s["chamfer_m"] == pytest.approx(0.3) and s["accuracy_median_m"] == pytest.approx(0.3)
    # half of the map only: accurate, but the missing half costs completeness
    half = pts[pts[:, 0] < 1.0]
    s = map_scores(half, pts)
    assert s["accuracy_mean_m"] == 0 and s["completeness_mean_m"] > 0.2
    assert map_scores(np.zeros((0, 3)), pts)["chamfer_m"] is None


def test_accumulate_carries_clouds_into_the_world():
    T = np.tile(np.eye(4), (2, 1, 1))
    T[1, :3, 3] = [1.0, 0.0, 0.0]
    T[1, :3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # turned by 90 deg
    pts, cls = accumulate([np.array([[1.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]])], T)
    assert np.allclose(pts, [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0]]) and cls is None


def test_visibility_behind_a_wall():
    # a floor strip from x = 0 to 10 and a 2 m wall across it at x = 5; the radar at x = 0, 1 m up, looking +x
    floor = np.array([[0.0, -1, 0], [10.0, -1, 0], [10.0, 1, 0], [0.0, 1, 0]])
    wall = np.array([[5.0, -3, 0], [5.0, 3, 0], [5.0, 3, 2], [5.0, -3, 2]])
    v = np.vstack([floor, wall])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    import trimesh

    vs, fs = trimesh.remesh.subdivide_to_size(v, f, max_edge=0.5)
    seen = visible_faces(vs, fs, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]), 50.0, occluders=(v, f))
    cx = vs[fs].mean(axis=1)
    on_floor = cx[:, 2] < 1e-9
    assert seen[on_floor & (cx[:, 0] < 4.9)].all()
    assert not seen[on_floor & (cx[:, 0] > 5.1)].any()
    on_wall = np.abs(cx[:, 0] - 5.0) < 1e-9
    assert seen[on_wall].all()
    # out of range, or behind the radar: not seen
    assert not visible_faces(vs, fs, np.array([[0.0, 0.0, 1.0]]), np.array([[-1.0, 0.0, 0.0]]), 50.0)[
        on_floor & (cx[:, 0] > 1)].any()
    assert not visible_faces(vs, fs, np.array([[-100.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]), 50.0).any()


# --- drift -------------------------------------------------------------------------------------------------------


def _straight(n: int = 61, length_m: float = 30.0):
    s = np.linspace(0.0, length_m, n)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = s
    return s, T, np.arange(n) * 0.1


def test_drift_of_a_constant_heading_error():
    s, T_true, t = _straight()
    theta = np.radians(2.0)
    T_est = T_true.copy()  # travels at a heading off by theta, orientation reported as the truth's
    T_est[:, 0, 3], T_est[:, 1, 3] = s * np.cos(theta), s * np.sin(theta)
    d = drift(T_est, T_true, t, 10.0)
    assert d["drift_m"] == pytest.approx(2 * 10.0 * np.sin(theta / 2), rel=1e-6)  # 0.349 m per 10 m
    assert d["drift_pct"] == pytest.approx(100 * 2 * np.sin(theta / 2), rel=1e-6)
    assert d["drift_deg"] == pytest.approx(0.0, abs=1e-9) and d["n_segments"] > 30
    e = trajectory_errors(T_est, T_true, t, 10.0, align=False)
    assert e["ate_rmse_m"] == pytest.approx(np.sqrt(np.mean((2 * s * np.sin(theta / 2)) ** 2)), rel=1e-6)
    assert trajectory_errors(T_true, T_true, t)["drift_m"] == pytest.approx(0.0, abs=1e-12)
    # a drive shorter than one segment has no drift
    assert drift(T_est[:10], T_true[:10], t[:10], 10.0)["drift_m"] is None


# --- end to end ----------------------------------------------------------------------------------------------------


TINY_DRIVE = """
[scene]
name = "apps_tiny"
seed = 5

[frames]
count = 3
period_s = 0.1

[ego]
waypoints_xy_m = [[0.0, 0.0], [20.0, 0.0]]
speeds_mps = 5.0

[sensors.radar]
preset = "default"
position_m = [2.0, 0.0, 0.6]

[sensors.imu]
position_m = [0.2, 0.0, 0.5]
preset = "consumer"

[solver]
max_depth = 2
samples_per_src = 100000
rcs_samples = 20000

[[objects]]
name = "road"
shape = "plane"
size_m = [40.0, 16.0]
position_m = [15.0, 0.0, 0.0]
material = "concrete"
scattering_coefficient = 0.2

[[objects]]
name = "wall"
shape = "box"
size_m = [20.0, 1.0, 4.0]
position_m = [15.0, 6.0, 2.0]
material = "concrete"
scattering_coefficient = 0.3

[[actors]]
name = "car"
kind = "car"
waypoints_xy_m = [[14.0, -2.0], [24.0, -2.0]]
speeds_mps = 3.0
material = "metal"
"""


@pytest.fixture(scope="module")
def tiny_drive(tmp_path_factory):
    from tests.conftest import generated_store

    store = generated_store(tmp_path_factory, "apps_tiny", TINY_DRIVE)
    from mmemp.apps.drives import ensure_points

    ensure_points(store, "os-cfar")
    return store


def test_end_to_end_on_a_tiny_store(tiny_drive):
    from mmemp.apps.drives import TRUTH, method_clouds
    from mmemp.apps.mapping import true_map
    from mmemp.apps.scene import actor_boxes, static_mesh, store_world
    from mmemp.studies.detection import drive_frames, summarise_frames

    seq, clouds = method_clouds(tiny_drive, TRUTH)
    world = store_world(seq.reader.manifest, tiny_drive)
    (car,) = actor_boxes(world)
    assert car.kind == "car" and car.length_m == pytest.approx(4.5, abs=0.01)
    tm = true_map(static_mesh(world), seq.T_world_radar, seq.reader.preset.max_range_m, spacing_m=0.2)
    # the road in front and the wall's near face are seen; the wall's far face and top are not
    assert tm.area_m2 > 100 and len(tm.points) > 1000
    p = tm.points
    assert np.any((np.abs(p[:, 1] - 5.5) < 1e-6) & (p[:, 2] > 0.1))
    assert not np.any((p[:, 1] > 6.45) & (p[:, 0] > 5.5) & (p[:, 0] < 24.5) & (p[:, 2] > 0.1) & (p[:, 2] < 3.9))
    # nor the road behind the wall
    assert not np.any((p[:, 1] > 7.0) & (p[:, 0] > 8.0) & (p[:, 0] < 20.0) & (p[:, 2] < 0.01))
    assert np.any((p[:, 1] < -1.0) & (p[:, 0] > 8.0) & (p[:, 0] < 20.0) & (p[:, 2] < 0.01))
    # the radar-visible truth cloud lies on the static map (the car aside) along the exact poses
    pts, _ = accumulate([c.select(np.asarray(c.object_id) != car.object_id) for c in clouds], seq.T_world_radar)
    s = map_scores(pts, tm.points)
    assert s["accuracy_median_m"] < 0.15
    # the truth cloud's car is found in every frame: its visible faces (rear and side) give a box smaller than the
    # car's footprint (IoU about 0.2: no hit at 0.3), the wall gives false alarms
    from mmemp.apps.detection import truth_boxes

    T_obj = np.asarray(seq.reader.truth("radar").T_world_object)
    cfg = DetectorConfig(eps_m=1.0, min_samples=3, min_z_m=0.2 - float(seq.T_ego_radar[2, 3]))
    for k, c in enumerate(clouds):
        (box,) = truth_boxes([car], seq.T_world_radar[k], T_obj[seq.frames[k]])
        assert 0.1 < max(rotated_iou(d.box, box) for d in detect(c, cfg)) < 0.3
    truth = summarise_frames(drive_frames(tiny_drive, TRUTH, DetectorConfig(eps_m=1.0, min_samples=3)))
    assert truth["n_targets"] == 3 and truth["ap_30"] == 0.0 and truth["false_alarms"] >= 6
    assert truth["ghost_false_alarms"] == 0  # the truth cloud has no ghost
    cfar = summarise_frames(drive_frames(tiny_drive, "os-cfar", DetectorConfig(eps_m=1.0, min_samples=3)))
    assert cfar["n_frames"] == 3 and cfar["ghost_false_alarms"] <= cfar["false_alarms"]
