"""The simulated LiDAR: range noise, beam geometry, exact object ids, drop-outs, moving objects, the store
stream (round trip, verify, resume, MCAP, viewer), independence of the radar stream, scene-file errors and the
LiDAR label matrices.
"""

from __future__ import annotations

import shutil
import textwrap
from pathlib import Path

import numpy as np
import pytest

from simtest.errors import ScenarioError

RIG = """
[scene]
name = "{name}"
seed = 4

[frames]
count = 2
period_s = 0.1

[ego]
{ego}

[sensors.radar]
position_m = [1.0, 0.0, 1.0]
{lidar}
[solver]
max_depth = 1
samples_per_src = 10000
rcs_samples = 2000
"""
LIDAR = '\n[sensors.lidar]\npreset = "vlp16"\nposition_m = [0.0, 0.0, 1.8]\n'
WALL = '[[objects]]\nname = "wall"\nshape = "box"\nsize_m = [0.5, {w}, 10.0]\nposition_m = [{x}, 0.0, 5.0]\n' \
       'material = "concrete"\n'


def scene(tmp: Path, name: str, objects: str, ego: str = "position_m = [0.0, 0.0, 0.0]", lidar: str = LIDAR) -> Path:
    path = tmp / f"{name}.toml"
    path.write_text(RIG.format(name=name, ego=ego, lidar=lidar) + "\n" + textwrap.dedent(objects))
    return path


def simulator(path: Path):
    from simtest.lidar import LidarSimulator, load_preset
    from simtest.pipeline import lidar_mount
    from simtest.scenario import load_scene
    from simtest.world.model import build_world

    sc = load_scene(path)
    world = build_world(sc)
    return LidarSimulator(world, load_preset(sc.lidar.preset), lidar_mount(sc), seed=sc.seed), world


# -- the sensor -------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def wall_scan(tmp_path_factory):
    """A fixed LiDAR 1.8 m up, a wall whose face is the plane x = 8 m, a 1 m crate at (4, 3, 0.5)."""
    tmp = tmp_path_factory.mktemp("wall")
    objects = WALL.format(w=40.0, x=8.25) + ('[[objects]]\nname = "crate"\nshape = "box"\nsize_m = [1.0, 1.0, 1.0]\n'
                                             'position_m = [4.0, 3.0, 0.5]\nmaterial = "wood"\n')
    sim, world = simulator(scene(tmp, "wall", objects))
    return sim, world, sim.scan(0, 0.0, keep_grid=True)


def test_wall_distance_within_range_noise(wall_scan):
    sim, _, s = wall_scan
    sigma = sim.preset.range_noise_m
    on = s.object_id == 0
    p = s.xyz_m[on].astype(np.float64)
    r = np.linalg.norm(p, axis=1)
    d = p / r[:, None]
    z = sim.T_ego_lidar[2, 3]
    # the wall's face x = 8 m and the sensor 1.8 m up: the true range along each beam is 8 / d_x
    assert np.all(np.abs(p[:, 2] + z - 5.0) <= 5.0 + 0.2)
    err = r - 8.0 / d[:, 0]
    n = len(err)
    assert n > 2000
    assert abs(err.mean()) < 3 * sigma / np.sqrt(n)
    assert abs(err.std() / sigma - 1.0) < 0.2


def test_beam_elevations_and_azimuth_step(wall_scan):
    sim, _, s = wall_scan
    pre = sim.preset
    el_cfg = np.radians(np.linspace(-15.0, 15.0, 16))
    assert pre.beams == 16 and pre.columns == 1800
    np.testing.assert_allclose(pre.elevations_rad, el_cfg)
    p = s.xyz_m.astype(np.float64)
    el = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
    np.testing.assert_allclose(el, el_cfg[s.beam], atol=2e-6)
    col = np.round(s.time_offset_s.astype(np.float64) * pre.columns * pre.rate_hz).astype(int)
    az = np.arctan2(p[:, 1], p[:, 0])
    az_cfg = np.pi - np.radians(0.2) * col
    np.testing.assert_allclose(np.angle(np.exp(1j * (az - az_cfg))), 0.0, atol=2e-6)
    steps = np.diff(np.unique(col))
    assert steps.min() == 1 and len(np.unique(col)) > 300
    assert np.all(s.time_offset_s < 0.1) and s.time_offset_s.min() >= 0


def test_object_ids_exact(wall_scan):
    _, world, s = wall_scan
    crate = world.names().index("crate")
    lo, hi = np.array([3.5, 2.5, 0.0]), np.array([4.5, 3.5, 1.0])
    inside = np.all((s.xyz_world_m >= lo - 1e-3) & (s.xyz_world_m <= hi + 1e-3), axis=1)
    assert inside.sum() > 20
    assert np.all(s.object_id[inside] == crate)
    assert np.all(inside[s.object_id == crate])
    np.testing.assert_allclose(s.xyz_world_m[s.object_id == 0][:, 0], 8.0, atol=1e-3)
    assert set(np.unique(s.object_id)) == {0, crate}


def test_dropouts_follow_the_model(wall_scan, tmp_path):
    from simtest.lidar import detection_probability, load_preset

    g = wall_scan[2].grid
    normal = (g.object_id == 0) & (g.incidence_deg < 20.0)
    assert normal.sum() > 500 and g.detected[normal].all()          # none at normal incidence on the wall
    # a side wall along the x axis at y = 3 m: the incidence grows to grazing as the beams turn forward
    sim, _ = simulator(scene(tmp_path, "side", '[[objects]]\nname = "side"\nshape = "box"\nsize_m = [200.0, 0.2, 10.0]'
                                               '\nposition_m = [0.0, 3.1, 5.0]\nmaterial = "concrete"\n'))
    g = sim.scan(0, 0.0, keep_grid=True).grid
    steep, grazing = g.hit & (g.incidence_deg < 60.0), g.hit & (g.incidence_deg > 80.0)
    assert steep.sum() > 1000 and grazing.sum() > 300
    assert g.detected[steep].all()
    assert (~g.detected[grazing]).mean() > 0.5
    # the observed drop-outs are the model's: count within 4 sigma of its expectation
    p = g.p_detect[g.hit]
    dropped = int((~g.detected[g.hit]).sum())
    assert abs(dropped - (1 - p).sum()) < 4 * np.sqrt((p * (1 - p)).sum()) + 1
    pre = load_preset("vlp16")
    dark, bright = detection_probability(pre, np.array([60.0, 60.0]), np.ones(2), np.array([0.05, 0.8]))
    assert dark < 0.01 < 0.9 < bright


def test_moving_box_points_move_with_it(tmp_path):
    car = ('[[actors]]\nname = "car"\nkind = "car"\nwaypoints_xy_m = [[-10.0, 6.0], [40.0, 6.0]]\nspeeds_mps = 10.0\n')
    sim, world = simulator(scene(tmp_path, "mover", car))
    obj = world.objects[world.names().index("car")]
    scans = [sim.scan(k, 0.1 * k) for k in range(3)]
    c = [s.xyz_world_m[s.object_id == obj.object_id].mean(axis=0) for s in scans]
    for a, b in zip(c, c[1:]):
        assert abs((b - a)[0] - 1.0) < 0.15 and abs((b - a)[1]) < 0.1
    # every point lies on the car at its firing time, up to the pose steps' placement error
    s = scans[1]
    on = s.object_id == obj.object_id
    t = s.time_s + s.time_offset_s[on].astype(np.float64)
    local = np.array([np.linalg.inv(obj.motion.pose(ti)) @ np.append(p, 1.0) for ti, p in zip(t, s.xyz_world_m[on])])
    lo, hi = obj.visual_mesh_local.bounds
    slack = 10.0 / (2 * sim.preset.pose_steps * sim.preset.rate_hz) + 1e-3
    assert np.all(local[:, :3] >= lo - slack) and np.all(local[:, :3] <= hi + slack)
    # the measured points are the exact ones plus noise along the beam
    T = s.T_world_lidar
    meas = s.xyz_m[on].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    assert np.abs(np.linalg.norm(meas - s.xyz_world_m[on], axis=1)).max() < 5 * sim.preset.range_noise_m


# -- scene files ------------------------------------------------------------------------------------------------


def test_scene_file_mistakes_are_one_line(tmp_path, capsys):
    from simtest.cli import main
    from simtest.scenario import load_scene

    bad = scene(tmp_path, "bad", WALL.format(w=10.0, x=8.25), lidar='\n[sensors.lidar]\npreset = "vlp99"\n'
                                                                     'position_m = [0.0, 0.0, 1.8]\n')
    with pytest.raises(ScenarioError) as e:
        load_scene(bad)
    msg = str(e.value)
    assert "\n" not in msg and "bad.toml" in msg and "[sensors.lidar.preset]" in msg and "vlp16" in msg
    assert main(["check", str(bad)]) == 2
    assert "Traceback" not in capsys.readouterr().err
    typo = scene(tmp_path, "typo", WALL.format(w=10.0, x=8.25), lidar='\n[sensors.lidar]\nrate = 10.0\n'
                                                                       'position_m = [0.0, 0.0, 1.8]\n')
    with pytest.raises(ScenarioError, match=r"typo.toml: \[sensors.lidar\] unknown key 'rate' \(did you mean 'rate_hz"):
        load_scene(typo)
    fast = scene(tmp_path, "fast", WALL.format(w=10.0, x=8.25), lidar='\n[sensors.lidar]\nrate_hz = 1000.0\n'
                                                                       'position_m = [0.0, 0.0, 1.8]\n')
    with pytest.raises(ScenarioError, match=r"\[sensors.lidar.rate_hz\]"):
        load_scene(fast)


# -- the store --------------------------------------------------------------------------------------------------

STORE_OBJECTS = WALL.format(w=30.0, x=25.25) + (
    '[[actors]]\nname = "car"\nkind = "car"\nwaypoints_xy_m = [[18.0, -3.0], [2.0, -3.0]]\nspeeds_mps = 8.0\n')
MOVING_EGO = "waypoints_xy_m = [[0.0, 0.0], [10.0, 0.0]]\nspeeds_mps = 3.0"


@pytest.fixture(scope="module")
def stores(tmp_path_factory) -> dict[str, Path]:
    """The same scene (moving ego, wall 24 m ahead of the radar, an approaching car) with and without a LiDAR."""
    from simtest.pipeline import generate
    from simtest.scenario import load_scene

    tmp = tmp_path_factory.mktemp("lidar_stores")
    out = {}
    for name, lidar in (("with", LIDAR), ("without", "")):
        path = scene(tmp, f"street_{name}", STORE_OBJECTS, ego=MOVING_EGO, lidar=lidar)
        out[name] = generate(load_scene(path), tmp / name, progress=False)
    return out


def test_store_round_trip_and_verify(stores, tmp_path):
    from simtest.cli import main
    from simtest.pipeline import generate, lidar_times
    from simtest.scenario import load_scene
    from simtest.store import open_sequence, verify_sequence

    root = stores["with"]
    reader = open_sequence(root)
    assert reader.streams["lidar"] == 2 and reader.manifest["frames_complete"]["lidar"] == 2
    sc = load_scene(reader.manifest["scene_file"])
    sim, _ = simulator(Path(reader.manifest["scene_file"]))
    for i, t in enumerate(lidar_times(sc)):
        scan, direct = reader.lidar(i), sim.scan(i, float(t))
        assert scan.time_s == t
        for name in ("xyz_m", "intensity", "beam", "time_offset_s", "object_id", "xyz_world_m"):
            np.testing.assert_array_equal(getattr(scan, name), getattr(direct, name))
        np.testing.assert_array_equal(scan.T_world_lidar, reader.truth("lidar").T_world_ego[i] @ scan.T_ego_lidar)
        assert reader.lidar(i, truth=False).object_id is None
    assert verify_sequence(root) == []
    assert main(["verify", str(root)]) == 0
    # a killed run: the scan without a record is redone by --resume, identically
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    (copy / "frames" / "lidar" / "000001.json").unlink()
    assert any("lidar: 1 of 2 frames incomplete" in p for p in verify_sequence(copy))
    generate(sc, copy, resume=True, progress=False)
    assert verify_sequence(copy) == []
    assert open_sequence(copy).record(1, "lidar")["digest"] == reader.record(1, "lidar")["digest"]
    # changed on disk after its record: caught
    ragged = copy / "data.zarr" / "lidar" / "points" / "f000000" / "xyz_m" / "c" / "0" / "0"
    ragged.write_bytes(ragged.read_bytes()[:-4] + b"\0\0\0\0")
    assert any("lidar frame 0" in p and "xyz_m" in p for p in verify_sequence(copy))


def test_radar_stream_does_not_depend_on_the_lidar(stores):
    from simtest.store import open_sequence

    a, b = open_sequence(stores["with"]), open_sequence(stores["without"])
    for i in range(2):
        assert a.record(i)["digest"] == b.record(i)["digest"]
    assert "lidar" not in b.streams and "lidar" not in b.manifest
    assert set(b.manifest["frames_complete"]) == {"radar", "camera"}
    assert not (stores["without"] / "frames" / "lidar").exists()
    assert not (stores["without"] / "data.zarr" / "lidar").exists()
    assert not b.has("truth/lidar/time_s") and not b.has("truth/lidar_points")
    assert not any("lidar" in p for p in b.record(None, "truth")["arrays"])


def test_mcap_and_viewer_show_the_points(stores, tmp_path):
    from mcap_ros2.reader import read_ros2_messages

    from simtest.cli import main
    from simtest.export.mcap_export import export_mcap
    from simtest.store import open_sequence
    from simtest.view.readback import read_recording

    reader = open_sequence(stores["with"])
    counts = export_mcap(reader, tmp_path / "x.mcap")
    assert counts["/lidar/points"] == 2
    msgs = [m.ros_msg for m in read_ros2_messages(str(tmp_path / "x.mcap"), topics=["/lidar/points"])]
    assert [m.width for m in msgs] == [reader.lidar(i).xyz_m.shape[0] for i in range(2)]
    assert [f.name for f in msgs[0].fields] == ["x", "y", "z", "intensity", "ring", "time", "object_id"]
    first = np.frombuffer(msgs[0].data, np.float32).reshape(msgs[0].width, 7)
    np.testing.assert_array_equal(first[:, 6], reader.lidar(0).object_id.astype(np.float32))
    rrd = tmp_path / "x.rrd"
    assert main(["view", str(stores["with"]), "--save", str(rrd)]) == 0
    ent = read_recording(rrd)["world/lidar/points"]
    assert ent.rows == 2
    ids = np.asarray(ent.values("Points3D:class_ids")[0])
    np.testing.assert_array_equal(ids, reader.lidar(0).object_id + 1)
    assert "AnnotationContext:context" in ent.static


# -- label matrices ---------------------------------------------------------------------------------------------


def test_label_matrices_mark_the_wall_and_the_car(stores, tmp_path):
    from mmemp.labels import read_label
    from mmemp.labels.lidar import LidarLabelConfig, lidar_labels, write_lidar_labels
    from mmemp.labels.matrix import points_to_cells
    from simtest.store import open_sequence
    from simtest.view import load_world

    reader = open_sequence(stores["with"])
    preset, truth = reader.preset, reader.truth("radar")
    car = reader.object_names.index("car")
    labels = lidar_labels(stores["with"])
    motion = load_world(reader).objects[car].motion  # exact poses between the sensor times
    scans = [reader.lidar(j) for j in reader.complete_frames("lidar")]
    assert [m.index for m in labels] == [0, 1]
    for m in labels:
        i = m.index
        T = reader.T_world_radar(i)
        v_radar = truth.v_world_ego[i]  # no rotation: the radar moves with the ego
        # the wall's face straight ahead, 24 m from the radar, closing at the ego's speed
        wall_rb, wall_db = points_to_cells(np.array([[25.0 - T[0, 3], 0.0, 0.0]]), np.array([v_radar[0]]), preset)
        near = m.label[wall_rb[0] - 1:wall_rb[0] + 2, wall_db[0] - 1:wall_db[0] + 2]
        assert near.any()
        # the car: its LiDAR points (exact, from the truth) carried to the radar frame's time, their exact cells
        # the scan the labels take: the one whose mean firing time is nearest the radar frame's
        scan = min(scans, key=lambda sc: abs(sc.time_s + float(np.mean(sc.time_offset_s, dtype=np.float64)) - m.time_s))
        on = (scan.object_id == car) & (scan.xyz_world_m[:, 2] > LidarLabelConfig().ground_height_m)  # not ground
        T_obj = truth.T_world_object[i, car]
        pts = []
        for p, tp in zip(scan.xyz_world_m[on], scan.time_s + scan.time_offset_s[on]):
            Tp = motion.pose(float(tp))
            pts.append((T_obj @ np.linalg.inv(Tp) @ np.append(p, 1.0))[:3])
        pts = np.asarray(pts)
        rel = pts - T[:3, 3]
        vr = -(rel @ (truth.v_world_object[i, car] - v_radar)) / np.linalg.norm(rel, axis=1)
        rb, db = points_to_cells(rel @ T[:3, :3], vr, preset)
        truth_cells = {(r, d) for r, d in zip(rb, db) if r >= 0}
        assert len(truth_cells) > 5
        hit = [m.label[r - 1:r + 2, d - 1:d + 2].any() for r, d in truth_cells]
        assert np.mean(hit) > 0.8
        # every labelled point moving faster than the wall lies within a bin of a car cell
        fast = (m.doppler_bin > wall_db[0] + 3) & (m.range_bin >= 0)
        assert fast.sum() > 5
        for r, d in zip(m.range_bin[fast], m.doppler_bin[fast]):
            assert any(abs(r - a) <= 1 and abs(d - b) <= 1 for a, b in truth_cells), (i, r, d)
    # the labels read none of the LiDAR's truth, and are a label source on disk
    copy = tmp_path / "copy"
    shutil.copytree(stores["with"], copy)
    shutil.rmtree(copy / "data.zarr" / "truth" / "lidar_points")
    again = lidar_labels(copy)
    for a, b in zip(labels, again):
        np.testing.assert_array_equal(a.label, b.label)
    write_lidar_labels(copy)
    np.testing.assert_array_equal(read_label(copy, "lidar", 1).label, labels[1].label)
