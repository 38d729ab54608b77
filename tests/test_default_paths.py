"""The commands on their DEFAULT paths, scored against the truth: ``mmemp enhance`` (shipped generator),
``mmemp refine`` (learned rule, the radar scene-flow alignment) and ``mmemp ablation``.

The other refinement tests pin ``--transforms truth``; here nothing is pinned. The store is a
seven-frame radar + IMU drive at 6 m/s past a wall and a pole (``test_refine.RIG``). Into the
generator's points a ghost is injected in every frame: a point labelled multipath, in free space
(above the floor, away from the wall and the pole), at a fresh place each frame, whose radial
velocity is that of a receding point where a static one would approach. The default rule must mark
it, keep the pole's real detections (a static surface seen in every frame), and leave a refined
cloud with a smaller ghost share than its input.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_refine import RIG

SPEED_MPS = 6.0  # RIG's ego speed
POLE_WORLD = np.array([12.0, -3.0, 1.5, 1.0])  # RIG's pole (homogeneous, world frame)


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> dict:
    """The store, the shipped generator's points (``mmemp enhance`` defaults) and those points with ghosts."""
    from mmemp.cli import main as mmemp_main
    from simtest.pipeline import generate
    from simtest.scenario import load_scene

    d = tmp_path_factory.mktemp("default_paths")
    (d / "rig.toml").write_text(RIG)
    store = generate(load_scene(d / "rig.toml"), d / "store", progress=False)
    points = store / "points" / "generator"
    assert mmemp_main(["enhance", str(store), "-q"]) == 0  # default model, threshold and output
    injected = _inject_ghosts(store, points, store / "points" / "generator_ghosts")
    return {"store": store, "points": points, "injected": injected}


def _inject_ghosts(store: Path, points: Path, out: Path, seed: int = 0) -> Path:
    """Copy a points directory with one ghost appended to every frame's cloud (its last point)."""
    from mmemp.pipeline import PointsDirectory, PointsWriter
    from mmemp.pointcloud import PointCloud
    from simtest.store import open_sequence

    reader = open_sequence(store)
    src = PointsDirectory.open(points)
    rng = np.random.default_rng(seed)
    preset = reader.preset
    n_doppler = int(preset.chirps_per_tx)
    writer = PointsWriter(out, src.method, {**src.doc["parameters"], "injected": "one ghost per frame, last"}, reader)
    for f in src.doc["frames"]:
        i = f["index"]
        cloud, _ = src.load(i)
        T_world_radar = reader.T_world_radar(i)
        ego_x = T_world_radar[0, 3]
        # free space: 8-20 m ahead, between y = -1.5 and 4 m (wall face at 5.5 m, pole at y = -3), 1.5-3.5 m up
        p_world = np.array([ego_x + rng.uniform(8, 20), rng.uniform(-1.5, 4.0), rng.uniform(1.5, 3.5), 1.0])
        p = (np.linalg.inv(T_world_radar) @ p_world)[:3]
        # as a detection of an RD cell: at its range-bin centre, with its Doppler bin's velocity
        r_bin = round(float(np.linalg.norm(p)) / preset.range_resolution_m)
        u = p / np.linalg.norm(p)
        static_vr = SPEED_MPS * u[0]  # radar moving along +x, positive approaching: u . v_radar
        d_bin = round(-static_vr / preset.velocity_resolution_mps) + n_doppler // 2  # receding instead
        ghost = PointCloud.from_spherical(
            np.array([r_bin * preset.range_resolution_m]), np.array([np.arctan2(p[1], p[0])]),
            np.array([np.arcsin(u[2])]), np.array([(d_bin - n_doppler // 2) * preset.velocity_resolution_mps]),
            np.array([20.0]), range_bin=np.array([r_bin]), doppler_bin=np.array([d_bin]))
        extra = {} if getattr(cloud, "is_noise", None) is None else {"is_noise": np.zeros(1, bool)}
        ghost = ghost.with_labels(np.ones(1, bool), np.ones(1), np.full(1, -1, np.int64), **extra)
        writer.add(i, PointCloud.concatenate([cloud, ghost]), f["time_s"])
    return writer.close().directory


def _pole_id(store: Path) -> int:
    from simtest.store import open_sequence

    return open_sequence(store).manifest["objects"].index("pole")


def test_default_flow_alignment_tracks_the_true_ego_motion(drive):
    from mmemp.refine.evaluate import frame_transforms
    from mmemp.refine.sequence import load_sequence

    seq = load_sequence(drive["store"], drive["points"])
    T_flow, T_true = frame_transforms(seq, "flow"), frame_transforms(seq, "truth")
    step = np.linalg.norm(T_true[:, :3, 3], axis=1)
    assert np.allclose(step, SPEED_MPS * 0.1, rtol=0.02)
    err = np.linalg.norm(T_flow[:, :3, 3] - T_true[:, :3, 3], axis=1)
    assert np.all(err < 0.1), err  # under a sixth of the 0.6 m step (the Doppler prior alone: the same order)


def test_refine_defaults_mark_the_ghost_keep_the_pole_and_lower_the_ghost_share(drive, tmp_path):
    from mmemp.pipeline import PointsDirectory
    from mmemp.refine.cli import main
    from simtest.store import open_sequence

    out = tmp_path / "refined"
    assert main(["refine", str(drive["store"]), "--points", str(drive["injected"]), "-o", str(out)]) == 0
    params = json.loads((out / "refine.json").read_text())["parameters"]
    assert params["rule"] == "learned" and params["transforms"] == "flow"  # nothing pinned: the defaults ran
    marked, kept = PointsDirectory.open(out), PointsDirectory.open(out / "refined")
    pole = _pole_id(drive["store"])
    reader = open_sequence(drive["store"])
    n_checked = n_in = ghosts_in = n_out = ghosts_out = pole_in = pole_marked = 0
    for i in marked.frames:
        cloud, marks = marked.load(i)
        if marks is None:  # the first F-1 frames have too few predecessors
            continue
        n_checked += 1
        assert cloud.is_multipath[-1] and marks[-1], f"frame {i}: the injected ghost is kept"
        # the pole's real detections that lie on it (within 1 m of its axis; a few others carry angle
        # errors of metres and are fair game): a static surface seen in every frame, kept (the rule's
        # operating point gives up about 5 % of real points: at most one pole point a frame)
        axis = (np.linalg.inv(reader.T_world_radar(i)) @ POLE_WORLD)[:2]
        on_pole = ((np.asarray(cloud.object_id) == pole) & ~cloud.is_multipath
                   & (np.linalg.norm(cloud.xyz_m[:, :2] - axis, axis=1) < 1.0))
        assert on_pole.sum() >= 3, f"frame {i}: the pole is not detected"
        assert marks[on_pole].sum() <= 1, f"frame {i}: {marks[on_pole].sum()} of {on_pole.sum()} pole points marked"
        pole_in, pole_marked = pole_in + int(on_pole.sum()), pole_marked + int(marks[on_pole].sum())
        refined, _ = kept.load(i)
        assert len(refined) == int((~marks).sum())
        n_in, ghosts_in = n_in + len(cloud), ghosts_in + int(cloud.is_multipath.sum())
        n_out, ghosts_out = n_out + len(refined), ghosts_out + int(refined.is_multipath.sum())
    assert n_checked == 3  # 7 frames, F = 5
    assert pole_marked <= 0.1 * pole_in
    assert ghosts_out / n_out < ghosts_in / n_in
    assert n_in - n_out < 0.1 * n_in  # the refinement does not thin the cloud out wholesale


def test_ablation_defaults_refine_with_flow_and_lower_the_ghost_share(drive, tmp_path):
    from mmemp.cli import main as mmemp_main
    from mmemp.models.infer import DEFAULT_MODEL
    from mmemp.pipeline import PointsDirectory

    out = tmp_path / "ablation"
    assert mmemp_main(["ablation", str(drive["store"]), "--model", f"shipped={DEFAULT_MODEL}", "-o", str(out),
                       "-q"]) == 0
    doc = json.loads((out / "ablation.json").read_text())
    plain, refined = doc["rows"]
    assert (plain["refinement"], refined["refinement"]) == (False, True)
    assert refined["rule"] == "learned"
    base = drive["store"] / "points" / "ablation"
    # the ablation's own generator run is the default enhance: the same clouds as the fixture's
    for i in PointsDirectory.open(drive["points"]).frames:
        a, b = PointsDirectory.open(base / "shipped").load(i)[0], PointsDirectory.open(drive["points"]).load(i)[0]
        assert np.array_equal(a.xyz_m, b.xyz_m)
    params = json.loads((base / "shipped_refined" / "refine.json").read_text())["parameters"]
    assert params["transforms"] == "flow"
    # ghost share from the labels of the clouds themselves, over the frames the refinement checked
    marked = PointsDirectory.open(base / "shipped_refined")
    kept = PointsDirectory.open(base / "shipped_refined" / "refined")
    share_in, share_out = [], []
    for i in marked.frames:
        cloud, marks = marked.load(i)
        if marks is not None:
            share_in.append(cloud.is_multipath.mean())
            share_out.append(kept.load(i)[0].is_multipath.mean())
    assert len(share_in) == 3 and np.mean(share_out) < np.mean(share_in)
    assert refined["ghost_pct"] < plain["ghost_pct"] and refined["points_per_frame"] < plain["points_per_frame"]
