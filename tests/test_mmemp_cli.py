"""The ``mmemp`` CLI end to end on a tiny simulated store: baseline, evaluate, sweep, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import scene_toml

from mmemp.baselines.cfar import CfarKind
from mmemp.cli import METHODS, main
from mmemp.errors import MmempError
from mmemp.labels.truth import noise_floor_w
from mmemp.metrics import GeometryResult, GhostResult
from mmemp.pipeline import (
    PointsDirectory,
    PointsWriter,
    SequenceMetrics,
    SweepResult,
    label_points,
    parse_sweep,
    visible_snr_db,
    visible_truth,
)
from mmemp.pipeline.evaluate import format_evaluation
from mmemp.pointcloud import PointCloud
from mmemp.report import find_sweeps
from simtest.pipeline import simulate_radar
from simtest.scenario import load_scene
from simtest.store import open_sequence

ROOT = Path(__file__).resolve().parents[1]
TARGET_WORLD = np.array([12.0, 2.0, 1.0])
OBJ = [{"name": "target", "shape": "point", "rcs_m2": 5.0, "position_m": TARGET_WORLD.tolist(),
        "velocity_mps": [-3.0, 0.0, 0.0]},
       {"name": "floor", "shape": "plane", "size_m": [30.0, 10.0], "position_m": [15.0, 0.0, 0.0],
        "material": "concrete", "scattering_coefficient": 0.2}]


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    """Two frames: a strong approaching point target over a floor (which makes ground-bounce multipath)."""
    root = tmp_path_factory.mktemp("mmemp_cli")
    scene = root / "scene.toml"
    scene.write_text(scene_toml(OBJ, frames={"count": 2, "period_s": 0.1}))
    return simulate_radar(load_scene(scene), root / "store", progress=False)


@pytest.fixture(scope="module")
def ca_points(store) -> Path:
    assert main(["baseline", str(store), "--method", "ca-cfar", "-q"]) == 0
    return store / "points" / "ca-cfar"


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


def test_baseline_points_at_the_target(store, ca_points):
    reader = open_sequence(store)
    pdir = PointsDirectory.open(ca_points)
    doc = json.loads((ca_points / "points.json").read_text())
    assert doc["method"] == "ca-cfar" and doc["complete"] and doc["parameters"]["n_channels"] == 12
    assert doc["parameters"]["pfa"] == pytest.approx(1e-4) and doc["store"]["seed"] == reader.manifest["seed"]
    assert pdir.frames == reader.complete_frames() == [0, 1]
    res_m, res_v = reader.preset.range_resolution_m, reader.preset.velocity_resolution_mps
    for i in pdir.frames:
        cloud, marks = pdir.load(i)
        assert cloud.labelled and marks is None
        assert [f["n_points"] for f in doc["frames"] if f["index"] == i] == [len(cloud)]
        paths = reader.paths(i)
        direct = (paths.n_interactions == 1) & (paths.objects[:, 0] == 0)
        true_range, true_v = float(paths.range_m[direct][0]), float(paths.radial_velocity_mps[direct][0])
        on_target = cloud.select((cloud.object_id == 0) & ~cloud.is_multipath)
        assert len(on_target) >= 1
        best = int(np.argmax(on_target.snr_db))
        assert abs(on_target.range_m[best] - true_range) <= res_m  # the peak within a range bin
        assert abs(on_target.radial_velocity_mps[best] - true_v) <= res_v
        target_radar = TARGET_WORLD - reader.T_world_radar(i)[:3, 3]
        assert np.linalg.norm(on_target.xyz_m[best] - target_radar) < 1.0
        assert np.all(np.abs(on_target.range_m - true_range) <= 2.5 * res_m)  # main-lobe cells only
        # labels are the cell truth at the points' bins
        cells = reader.cells(i)
        frac = cells.multipath_fraction[cloud.range_bin, cloud.doppler_bin]
        assert np.array_equal(cloud.is_multipath, frac >= 0.5)
        assert np.array_equal(cloud.object_id, cells.dominant_object[cloud.range_bin, cloud.doppler_bin])


def _naive(pred: np.ndarray, truth: np.ndarray, delta: float) -> dict[str, float]:
    d = np.linalg.norm(pred[:, None, :] - truth[None, :, :], axis=2)  # all pairs
    a, b = d.min(axis=1), d.min(axis=0)
    return {"chamfer_m": 0.5 * (a.mean() + b.mean()), "modified_hausdorff_m": max(a.mean(), b.mean()),
            "median_nn_pred_to_truth_m": np.median(a), "median_nn_truth_to_pred_m": np.median(b),
            "clutter_count": int((a > delta).sum()), "covered": int((b <= delta).sum())}


def test_evaluate_matches_recomputation(store, ca_points, capsys):
    assert main(["evaluate", str(store), "--points", str(ca_points), "--delta-m", "0.8", "-q"]) == 0
    assert capsys.readouterr().out == f"wrote {ca_points / 'metrics.json'}\n"  # -q: no table, the closing line
    assert main(["evaluate", str(store), "--points", str(ca_points), "--delta-m", "0.8"]) == 0
    out = capsys.readouterr().out
    assert "RPCDL" in out and "all" in out
    assert "left out: 0 with no points, 0 with no truth" in out  # the empty frames beside the medians
    m = SequenceMetrics.load(ca_points)
    reader = open_sequence(store)
    assert m.delta_m == 0.8 and m.truth_snr_db == pytest.approx(visible_snr_db(12)) == pytest.approx(1.70, abs=0.01)
    pdir = PointsDirectory.open(ca_points)
    covered = total = n_mp = 0
    for row in m.frames:
        i = row["index"]
        cloud, _ = pdir.load(i)
        truth = reader.truth_cloud(i)
        keep = truth["snr_db"] >= m.truth_snr_db
        assert 0 < keep.sum() < len(keep)  # the rule drops invisible paths and keeps visible ones
        ref = _naive(cloud.xyz_m, truth["xyz_radar_m"][keep].astype(float), 0.8)
        for key in ("chamfer_m", "modified_hausdorff_m", "median_nn_pred_to_truth_m", "median_nn_truth_to_pred_m"):
            assert row[key] == pytest.approx(ref[key], rel=1e-6), key
        assert row["clutter_count"] == ref["clutter_count"]
        assert row["rpcdl_pct"] == pytest.approx(100 * ref["covered"] / keep.sum())
        assert row["n_multipath"] == int(cloud.is_multipath.sum())
        covered, total, n_mp = covered + ref["covered"], total + int(keep.sum()), n_mp + row["n_multipath"]
        saved = GeometryResult.load(ca_points / "metrics", f"{i:06d}")
        assert saved.chamfer_m == row["chamfer_m"] and len(saved.nn_pred_to_truth_m) == len(cloud)
        ghost = GhostResult.load(ca_points / "metrics", f"ghost_{i:06d}")
        assert ghost.precision is None and ghost.n_marked == 0  # a baseline marks nothing
        assert ghost.recall == (0.0 if ghost.n_ghost else None)
        # the three classes from the cell truth: noise below the expected noise power, ghost = multipath - noise
        cells = reader.cells(i)
        energy = (cells.energy_real_w + cells.energy_multipath_w).astype(float)[cloud.range_bin, cloud.doppler_bin]
        noise = energy < noise_floor_w(reader.preset)
        assert np.array_equal(ghost.is_noise, noise)
        assert np.array_equal(ghost.is_ghost, cloud.is_multipath & ~noise)
        assert row["n_real"] + row["n_ghost"] + row["n_noise"] == row["n_points"]
        assert row["n_clutter_real"] + row["n_clutter_ghost"] + row["n_clutter_noise"] == row["clutter_count"]
    o = m.overall
    assert o["rpcdl_pct"] == pytest.approx(100 * covered / total)  # pooled
    assert o["chamfer_m"] == pytest.approx(np.median([r["chamfer_m"] for r in m.frames]))  # median over frames
    assert o["n_frames_in_medians"] == 2 and o["n_empty_pred_frames"] == o["n_empty_truth_frames"] == 0
    assert o["n_multipath"] == n_mp and o["multipath_fraction"] == pytest.approx(n_mp / o["n_points"])
    assert o["n_ghost"] <= o["n_multipath"] and o["n_noise"] <= o["n_points"]
    assert o["n_checked_frames"] == 0 and o["ghost_recall_checked_frames"] is None


def test_evaluate_scores_spurious_marks(store, ca_points, tmp_path):
    """Marks of another method, on frame 1 only: a remover marking exactly the ghosts scores precision =
    recall = 1 and loses no real point on the checked frame; pooled over all frames, the unchecked frame's
    ghosts count as missed."""
    from mmemp.pipeline import evaluate_points

    reader = open_sequence(store)
    src = PointsDirectory.open(ca_points)
    writer = PointsWriter(tmp_path / "oracle", "oracle", {}, reader)
    n_ghost = {}
    for i in src.frames:
        cloud, _ = src.load(i)
        noise = label_points(cloud, reader.cells(i), noise_floor_w(reader.preset)).is_noise
        ghost = cloud.is_multipath & ~noise
        n_ghost[i] = int(ghost.sum())
        unlabelled = PointCloud(**{k: v for k, v in cloud.arrays().items()
                                   if k not in ("is_multipath", "multipath_fraction", "object_id", "is_noise")})
        writer.add(i, unlabelled, reader.time_s(i), spurious=ghost if i == 1 else None)
    writer.close()
    assert n_ghost[0] > 0 and n_ghost[1] > 0
    o = evaluate_points(store, tmp_path / "oracle", progress=False).overall
    assert o["n_checked_frames"] == 1
    assert o["ghost_precision_checked_frames"] == 1.0 and o["ghost_recall_checked_frames"] == 1.0
    assert o["real_lost_checked_frames"] == 0.0 and o["noise_marked_checked_frames"] == 0
    assert o["ghost_recall_all_frames"] == pytest.approx(n_ghost[1] / (n_ghost[0] + n_ghost[1]))
    assert o["ghost_precision_all_frames"] == 1.0
    pooled = GhostResult.load(tmp_path / "oracle" / "metrics", "ghost_pooled_all_frames")
    assert pooled.ghost_marked == n_ghost[1] and pooled.n_ghost == o["n_ghost"]
    assert "ghost_precision" not in o and "ghost_recall" not in o  # no figure without its frames in its name


def test_empty_prediction_frames_are_counted(store, ca_points, tmp_path):
    """A method that outputs nothing on a frame must not improve its medians unseen."""
    from mmemp.pipeline import evaluate_points

    reader = open_sequence(store)
    src = PointsDirectory.open(ca_points)
    writer = PointsWriter(tmp_path / "gaps", "gaps", {}, reader)
    for i in src.frames:
        cloud, _ = src.load(i)
        writer.add(i, cloud if i == 0 else PointCloud.empty(labelled=True), reader.time_s(i))
    writer.close()
    m = evaluate_points(store, tmp_path / "gaps", progress=False)
    o = m.overall
    assert o["n_empty_pred_frames"] == 1 and o["n_frames_in_medians"] == 1 and o["n_empty_truth_frames"] == 0
    assert o["chamfer_m"] == m.frames[0]["chamfer_m"] and m.frames[1]["chamfer_m"] is None
    assert "1 with no points" in format_evaluation(m)


def test_sweep_writes_json_and_figures(store, tmp_path):
    report = tmp_path / "report"
    for method in METHODS:
        argv = ["baseline", str(store), "--method", method, "--sweep", "2:8:3", "-q", "--report", str(report)]
        assert main(argv) == 0
    points = store / "points"
    sweeps = find_sweeps(points)
    assert [s.method for s in sweeps] == ["ca-cfar", "os-cfar"]
    for method in METHODS:
        sweep = SweepResult.load(points / f"{method}_sweep")
        assert [r["threshold_db"] for r in sweep.rows] == [2.0, 5.0, 8.0]
        counts = sweep.column("points_per_frame")
        assert np.all(np.diff(counts) <= 0) and counts[0] > counts[-1]
        assert np.all(np.diff(sweep.column("pfa")) < 0)
        for r in sweep.rows:
            assert r["n_multipath"] == round(r["multipath_fraction"] * r["n_points"])
        # a higher threshold keeps a subset of the cells of a lower one
        low, high = (PointsDirectory.open(points / f"{method}_sweep" / r["points_dir"]) for r in sweep.rows[::2])
        for i in low.frames:
            (a, _), (b, _) = low.load(i), high.load(i)
            assert set(zip(b.range_bin, b.doppler_bin)) <= set(zip(a.range_bin, a.doppler_bin))
    for name in ("rpcdl_vs_clutter.png", "chamfer_mhd_vs_threshold.png", "ghosts_vs_threshold.png"):
        assert (points / name).stat().st_size > 20_000 and (report / name).exists()
    assert (report / "os-cfar_sweep.json").exists()


def test_parse_sweep():
    assert parse_sweep("1:8") == [float(v) for v in range(1, 9)]
    assert parse_sweep("1:2:0.5") == [1.0, 1.5, 2.0]
    assert parse_sweep("3:3") == [3.0]
    for bad in ("8:1", "1", "a:b", "1:8:0", "1:8:-1", "1:2:3:4", "0:1000:1", "1:nan"):
        with pytest.raises(MmempError):
            parse_sweep(bad)


def test_bad_input_is_one_line(store, tmp_path, capsys):
    assert main(["baseline", str(tmp_path / "missing"), "--method", "ca-cfar"]) == 2
    assert "missing" in _one_error_line(capsys)
    assert main(["baseline", str(store), "--method", "ca-cfar", "--sweep", "8:1"]) == 2
    assert "--sweep" in _one_error_line(capsys)
    assert main(["baseline", str(store), "--method", "cfar"]) == 2
    assert "invalid choice" in _one_error_line(capsys)
    for argv in (["baseline", str(store), "--method", "os-cfar", "--sweep", "1:4", "--pfa", "1e-3"],
                 ["baseline", str(store), "--method", "os-cfar", "--guard", "2"],
                 ["baseline", str(store), "--method", "os-cfar", "--train", "40,40"],
                 ["baseline", str(store), "--method", "os-cfar", "--pfa", "2"],
                 ["baseline", str(store), "--method", "os-cfar", "--report", str(tmp_path)],
                 ["evaluate", str(store), "--points", str(tmp_path / "nope")],
                 ["evaluate", str(store), "--points", str(tmp_path), "--delta-m", "0"],
                 ["evaluate", str(store)]):
        assert main(argv) == 2, argv
        _one_error_line(capsys)
    # a non-empty directory that is not a points directory is not overwritten
    (tmp_path / "keep.txt").write_text("x")
    assert main(["baseline", str(store), "--method", "ca-cfar", "-o", str(tmp_path), "-q"]) == 2
    assert "--force to replace it" in _one_error_line(capsys) and (tmp_path / "keep.txt").exists()
    assert main(["baseline", str(store), "--method", "ca-cfar", "-o", str(tmp_path), "--force", "-q"]) == 2
    assert "points.json" in _one_error_line(capsys) and (tmp_path / "keep.txt").exists()  # --force: outputs only
    # the console script itself: one line, exit 2
    proc = subprocess.run([sys.executable, "-m", "mmemp.cli", "evaluate", str(tmp_path / "missing"), "--points",
                           str(tmp_path)], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2 and proc.stderr.startswith("error: ") and proc.stderr.count("\n") == 1


def test_help_imports_nothing_heavy():
    code = ("import sys; from mmemp.cli import build_parser; build_parser().format_help(); "
            "print(sorted(m for m in ('numpy', 'scipy', 'zarr', 'matplotlib', 'tqdm') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0 and proc.stdout.strip() == "[]", proc.stdout + proc.stderr
    assert set(METHODS) == {k.value for k in CfarKind}


def test_visibility_threshold_is_the_ideal_detectors():
    # 12 and 192 channels, Pfa 1e-4, Pd 0.5 (noncentral chi-square); more channels see deeper
    assert visible_snr_db(12) == pytest.approx(1.70, abs=0.01)
    assert visible_snr_db(192) == pytest.approx(-5.33, abs=0.01)
    assert visible_snr_db(12, pd=0.9) > visible_snr_db(12)


def test_visible_truth_frame(store):
    reader = open_sequence(store)
    t = visible_truth(reader, 0, -1e9)
    raw = reader.truth_cloud(0)
    assert t["xyz_m"].shape == (len(raw["snr_db"]), 3) and t["xyz_m"].dtype == np.float64
    np.testing.assert_allclose(t["xyz_m"], raw["xyz_radar_m"], atol=1e-5)


def test_an_existing_output_is_refused_and_force_replaces_it(store, tmp_path, capsys):
    out = tmp_path / "pts"
    assert main(["baseline", str(store), "--method", "ca-cfar", "-o", str(out), "-q"]) == 0
    assert main(["evaluate", str(store), "--points", str(out), "-q"]) == 0
    capsys.readouterr()
    assert main(["baseline", str(store), "--method", "ca-cfar", "-o", str(out), "-q"]) == 2
    assert "--force to replace it" in _one_error_line(capsys)
    assert (out / "metrics.json").is_file()  # refused: nothing touched
    assert main(["baseline", str(store), "--method", "ca-cfar", "-o", str(out), "--force", "-q"]) == 0
    assert (out / "points.json").is_file() and not (out / "metrics.json").exists()  # replaced, not mixed
