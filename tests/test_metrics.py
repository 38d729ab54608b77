"""Geometric metrics against naive all-pairs twins and known cases; ghost scores; save/load."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mmemp.metrics import GeometryResult, GhostResult, evaluate_clouds, ghost_scores, median_over_frames
from mmemp.pointcloud import PointCloud


def naive_metrics(p: np.ndarray, t: np.ndarray, delta: float) -> dict:
    """All-pairs distance matrix, the obvious definitions."""
    d = np.sqrt(((p[:, None, :] - t[None, :, :]) ** 2).sum(axis=-1))  # [N_p, N_t]
    d_pt, d_tp = d.min(axis=1), d.min(axis=0)
    return {
        "chamfer_m": 0.5 * (d_pt.mean() + d_tp.mean()),
        "modified_hausdorff_m": max(d_pt.mean(), d_tp.mean()),
        "median_nn_pred_to_truth_m": np.median(d_pt),
        "median_nn_truth_to_pred_m": np.median(d_tp),
        "clutter_count": int(sum(1 for row in d if not (row <= delta).any())),
        "rpcdl_pct": 100.0 * np.mean([(col <= delta).any() for col in d.T]),
        "d_pt": d_pt,
        "d_tp": d_tp,
    }


@pytest.mark.parametrize("n_p,n_t,seed", [(300, 500, 0), (1, 40, 1), (257, 3, 2), (400, 400, 3)])
def test_fast_matches_all_pairs(n_p, n_t, seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-5, 5, size=(n_p, 3))
    t = rng.uniform(-5, 5, size=(n_t, 3)) * [1.0, 1.0, 0.2]
    fast = evaluate_clouds(p, t, delta_m=1.0)
    ref = naive_metrics(p, t, 1.0)
    np.testing.assert_allclose(fast.nn_pred_to_truth_m, ref["d_pt"], rtol=1e-12)
    np.testing.assert_allclose(fast.nn_truth_to_pred_m, ref["d_tp"], rtol=1e-12)
    for key in ("chamfer_m", "modified_hausdorff_m", "median_nn_pred_to_truth_m", "median_nn_truth_to_pred_m",
                "rpcdl_pct"):
        assert getattr(fast, key) == pytest.approx(ref[key], rel=1e-12), key
    assert fast.clutter_count == ref["clutter_count"]


def test_identical_clouds_give_zero():
    rng = np.random.default_rng(5)
    p = rng.normal(size=(1000, 3)) * 10
    r = evaluate_clouds(p, p.copy())
    assert r.chamfer_m == 0 and r.modified_hausdorff_m == 0
    assert r.median_nn_pred_to_truth_m == 0 and r.median_nn_truth_to_pred_m == 0
    assert r.clutter_count == 0 and r.rpcdl_pct == 100.0


def test_shift_by_half_metre():
    """A sparse cloud (spacing >> 0.5 m) shifted by 0.5 m: every nearest neighbour is the twin."""
    g = np.arange(0, 50, 5.0)
    p = np.stack(np.meshgrid(g, g, [0.0, 5.0], indexing="ij"), axis=-1).reshape(-1, 3)
    shift = np.array([0.3, 0.4, 0.0])  # |shift| = 0.5 m
    r = evaluate_clouds(p + shift, p)
    assert r.chamfer_m == pytest.approx(0.5, abs=1e-12)
    assert r.modified_hausdorff_m == pytest.approx(0.5, abs=1e-12)
    assert r.median_nn_truth_to_pred_m == pytest.approx(0.5, abs=1e-12)
    assert r.clutter_count == 0 and r.rpcdl_pct == 100.0
    far = evaluate_clouds(p + 1.5 * shift / 0.5, p)  # 1.5 m shift: every point is clutter
    assert far.clutter_count == len(p) and far.rpcdl_pct == 0.0


def test_clutter_and_rpcdl_constructed():
    truth = np.array([[0, 0, 0], [10, 0, 0], [20, 0, 0], [30, 0, 0]], float)
    pred = np.array([
        [0.5, 0, 0],     # covers truth 0
        [10, 0.99, 0],   # covers truth 1 (within 1 m)
        [10, -0.2, 0],   # also near truth 1
        [15, 0, 0],      # clutter: 5 m from any truth point
        [20, 0, 1.01],   # clutter: just beyond delta, truth 2 uncovered
        [40, 0, 0],      # clutter
    ])
    labels = np.array([False, False, True, True, True, False])
    r = evaluate_clouds(pred, truth, delta_m=1.0, pred_is_multipath=labels)
    assert r.clutter_count == 3
    assert r.rpcdl_pct == pytest.approx(50.0)  # truth 0 and 1 of 4
    assert np.array_equal(r.is_clutter, [False, False, False, True, True, True])
    assert np.array_equal(r.truth_covered, [True, True, False, False])
    assert r.n_pred_multipath == 3 and r.n_clutter_multipath == 2
    wider = evaluate_clouds(pred, truth, delta_m=1.1)
    assert wider.clutter_count == 2 and wider.rpcdl_pct == pytest.approx(75.0)


def test_labels_taken_from_pointcloud():
    n = 4
    cloud = PointCloud.from_spherical(np.array([1.0, 2, 3, 4]), np.zeros(n), np.zeros(n), np.zeros(n),
                                      np.zeros(n))
    cloud = cloud.with_labels(np.array([True, False, False, True]), np.zeros(n), np.full(n, -1))
    r = evaluate_clouds(cloud, np.array([[1.0, 0, 0]]))
    assert r.n_pred_multipath == 2 and r.n_clutter_multipath == 1


def test_empty_clouds_defined():
    pts = np.random.default_rng(0).normal(size=(5, 3))
    none = np.zeros((0, 3))
    both = evaluate_clouds(none, none)
    assert both.chamfer_m == 0.0 and both.modified_hausdorff_m == 0.0 and both.rpcdl_pct is None
    no_pred = evaluate_clouds(none, pts)
    assert no_pred.chamfer_m is None and no_pred.rpcdl_pct == 0.0 and no_pred.clutter_count == 0
    assert np.all(np.isinf(no_pred.nn_truth_to_pred_m))
    no_truth = evaluate_clouds(pts, none)
    assert no_truth.modified_hausdorff_m is None and no_truth.rpcdl_pct is None
    assert no_truth.clutter_count == 5
    for r in (both, no_pred, no_truth):
        json.loads(r.to_json())  # strict JSON: no NaN, no Infinity


def test_geometry_result_save_load(tmp_path):
    rng = np.random.default_rng(8)
    labels = rng.random(30) < 0.3
    r = evaluate_clouds(rng.normal(size=(30, 3)), rng.normal(size=(20, 3)), pred_is_multipath=labels)
    path = r.save(tmp_path / "run")
    assert path.name == "metrics.json" and (tmp_path / "run" / "metrics.npz").exists()
    doc = json.loads(path.read_text())
    assert doc["metric"] == "geometry" and doc["chamfer_m"] == pytest.approx(r.chamfer_m)
    back = GeometryResult.load(tmp_path / "run")
    assert back.to_dict() == r.to_dict()
    assert np.array_equal(back.nn_pred_to_truth_m, r.nn_pred_to_truth_m)
    empty = evaluate_clouds(np.zeros((0, 3)), rng.normal(size=(3, 3)))
    empty.save(tmp_path / "empty")
    assert GeometryResult.load(tmp_path / "empty").chamfer_m is None


def test_ghost_scores():
    marks = np.array([True, True, True, False, False, False, False])
    ghost = np.array([True, True, False, True, False, False, False])
    g = ghost_scores(marks, ghost)
    assert (g.ghost_marked, g.real_marked, g.noise_marked, g.n_ghost, g.n_real, g.n_noise) == (2, 1, 0, 3, 4, 0)
    assert g.precision == pytest.approx(2 / 3) and g.recall == pytest.approx(2 / 3)
    assert g.f1 == pytest.approx(2 / 3) and g.real_lost == pytest.approx(1 / 4)
    nothing_marked = ghost_scores(np.zeros(7, bool), ghost)
    assert nothing_marked.precision is None and nothing_marked.recall == 0.0 and nothing_marked.f1 is None
    no_ghosts = ghost_scores(marks, np.zeros(7, bool))
    assert no_ghosts.recall is None and no_ghosts.precision == 0.0
    assert ghost_scores(ghost, ghost).f1 == 1.0


def _ghost_scores_naive(marks, is_ghost, is_noise):
    """Point-by-point twin of ghost_scores: classify each point, then count."""
    tally = {(c, m): 0 for c in ("real", "ghost", "noise") for m in (True, False)}
    for m, g, z in zip(marks, is_ghost, is_noise):
        tally[("noise" if z else "ghost" if g else "real", bool(m))] += 1
    marked = sum(tally[(c, True)] for c in ("real", "ghost", "noise"))
    ghosts = tally[("ghost", True)] + tally[("ghost", False)]
    real = tally[("real", True)] + tally[("real", False)]
    return (tally[("ghost", True)] / marked if marked else None, tally[("ghost", True)] / ghosts if ghosts else None,
            tally[("real", True)] / real if real else None, tally[("noise", True)])


def test_ghost_scores_three_classes_against_naive_twin():
    # noise points marked neither count as hits nor as real points lost, but they dilute precision
    marks = np.array([True, True, False, True, False, True, False])
    ghost = np.array([True, False, True, False, False, False, False])
    noise = np.array([False, False, False, True, True, True, False])
    g = ghost_scores(marks, ghost, noise)
    assert (g.precision, g.recall, g.real_lost, g.noise_marked) == (0.25, 0.5, 0.5, 2)
    assert (g.n_real, g.n_ghost, g.n_noise, g.n_marked) == (2, 2, 3, 4)
    rng = np.random.default_rng(5)
    for _ in range(20):
        n = int(rng.integers(0, 40))
        z = rng.random(n) < 0.2
        gh = (rng.random(n) < 0.4) & ~z
        m = rng.random(n) < 0.5
        r = ghost_scores(m, gh, z)
        assert (r.precision, r.recall, r.real_lost, r.noise_marked) == _ghost_scores_naive(m, gh, z)
    with pytest.raises(ValueError, match="both ghost and noise"):
        ghost_scores(marks, ghost | noise, noise)


def test_median_over_frames_counts_the_frames_it_leaves_out():
    # a frame with no prediction has no Chamfer distance; the median skips it and says so
    r = median_over_frames([1.0, None, 3.0, 0.0, None], n_pred=[5, 0, 4, 0, 7], n_truth=[3, 6, 2, 0, 0])
    assert r == {"median": 1.0, "n_frames_used": 3, "n_empty_pred_frames": 1, "n_empty_truth_frames": 1,
                 "n_empty_both_frames": 1}
    assert median_over_frames([], [], [])["median"] is None


def test_clutter_split_by_point_class():
    pred = np.array([[0.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0], [30.0, 0, 0]])
    mp = np.array([False, True, True, False])
    noise = np.array([False, False, True, True])
    r = evaluate_clouds(pred, np.zeros((1, 3)), pred_is_multipath=mp, pred_is_noise=noise)
    # points 1..3 are clutter: one ghost, two noise (one of them with the raw multipath label), no real
    assert (r.n_clutter_real, r.n_clutter_ghost, r.n_clutter_noise) == (0, 1, 2)
    assert (r.n_pred_ghost, r.n_pred_noise, r.n_clutter_multipath) == (1, 2, 2)


def test_ghost_result_save_load(tmp_path):
    rng = np.random.default_rng(1)
    g = ghost_scores(rng.random(50) < 0.4, rng.random(50) < 0.3)
    g.save(tmp_path)
    back = GhostResult.load(tmp_path)
    assert back.to_dict() == g.to_dict() and np.array_equal(back.marks, g.marks)
    assert math.isclose(json.loads((tmp_path / "ghost.json").read_text())["precision"], g.precision)


def test_point_classes_from_cells_and_their_round_trip(tmp_path):
    """real / ghost / noise from the cell truth: noise is decided by path energy against the noise power,
    before the multipath fraction, so a faint multipath-only cell is noise, not a ghost."""
    from types import SimpleNamespace

    from mmemp.pipeline.truth import label_points
    from mmemp.pointcloud import POINT_CLASSES

    noise_w = 1.0
    real_e = np.array([[5.0, 0.0, 0.2, 0.0]])
    mp_e = np.array([[1.0, 4.0, 0.0, 0.5]])  # cells: real, ghost, faint real (noise), faint multipath (noise)
    with np.errstate(invalid="ignore"):
        frac = mp_e / (real_e + mp_e)
    cells = SimpleNamespace(energy_real_w=real_e, energy_multipath_w=mp_e, multipath_fraction=frac,
                            dominant_object=np.zeros((1, 4), np.int16))
    n = 4
    cloud = PointCloud.from_spherical(np.arange(1.0, 5.0), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
                                      range_bin=np.zeros(n, int), doppler_bin=np.arange(n))
    raw = label_points(cloud, cells)
    assert raw.is_noise is None and raw.is_ghost is None and raw.point_class is None
    assert np.array_equal(raw.is_multipath, [False, True, False, True])
    lab = label_points(cloud, cells, noise_w)
    assert [POINT_CLASSES[c] for c in lab.point_class] == ["real", "ghost", "noise", "noise"]
    assert np.array_equal(lab.is_ghost, [False, True, False, False])
    assert np.array_equal(lab.is_real, [True, False, False, False])
    back = PointCloud.load(lab.save(tmp_path / "c"))
    assert np.array_equal(back.is_noise, lab.is_noise)
    assert np.array_equal(back.select(np.array([1, 3])).point_class, [1, 2])
    assert PointCloud.concatenate([lab, raw]).is_noise is None  # kept only when every cloud has it
    assert np.array_equal(PointCloud.concatenate([lab, lab]).is_ghost, np.tile(lab.is_ghost, 2))
    with pytest.raises(ValueError, match="label field"):
        PointCloud(**{k: v for k, v in cloud.arrays().items()}, is_noise=np.zeros(n, bool))
