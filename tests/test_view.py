"""``simtest view``: a recording written from a small store and read back with the Rerun SDK.

Every stream must be there with one entry per frame (radar, camera) or sample (IMU), at the
store's times, holding the store's values; point classes must follow the cell truth; the
reconstruction's truth distance must recover a displacement put in; bad inputs give one line.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simtest.cli import main
from simtest.store import open_sequence

ROOT = Path(__file__).resolve().parents[1]

SCENE = """
[scene]
name = "view"
seed = 5

[frames]
count = 2
period_s = 0.1

[ego]
waypoints_xy_m = [[0.0, 0.0], [10.0, 0.0]]
speeds_mps = 4.0

[sensors.radar]
position_m = [2.0, 0.0, 0.6]

[sensors.imu]
position_m = [0.0, 0.0, 0.5]
rate_hz = 200.0

[sensors.camera]
position_m = [1.5, 0.0, 1.3]
rate_hz = 20.0
width = 96
height = 64
hfov_deg = 60.0
spp = 1

[solver]
max_depth = 2
samples_per_src = 50000
rcs_samples = 20000

[[objects]]
name = "floor"
shape = "plane"
size_m = [40.0, 12.0]
position_m = [15.0, 0.0, 0.0]
material = "concrete"
scattering_coefficient = 0.2

[[objects]]
name = "wall"
shape = "box"
size_m = [20.0, 0.3, 3.0]
position_m = [15.0, 4.0, 1.5]
material = "concrete"

[[actors]]
name = "oncoming"
kind = "car"
position_m = [18.0, 0.5, 0.0]
velocity_mps = [-6.0, 0.0, 0.0]
rpy_deg = [0.0, 0.0, 180.0]
"""


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    from mmemp.pipeline import BaselineConfig, run_baseline
    from simtest.pipeline import generate
    from simtest.scenario import load_scene

    d = tmp_path_factory.mktemp("view")
    (d / "view.toml").write_text(SCENE)
    out = generate(load_scene(d / "view.toml"), d / "store", progress=False)
    run_baseline(out, BaselineConfig(), progress=False)
    return out


@pytest.fixture(scope="module")
def recording(store, tmp_path_factory):
    """(the .rrd read back, its path) with the CA-CFAR points directory."""
    from simtest.view.readback import read_recording

    rrd = tmp_path_factory.mktemp("rrd") / "view.rrd"
    assert main(["view", str(store), "--points", str(store / "points" / "ca-cfar"), "--save", str(rrd)]) == 0
    return read_recording(rrd), rrd


def _positions(values) -> list[np.ndarray]:
    return [np.asarray(v, float).reshape(-1, 3) for v in values]


def test_every_stream_has_one_entry_per_frame(store, recording):
    rec, rrd = recording
    r = open_sequence(store)
    radar, cams = r.complete_frames("radar"), r.complete_frames("camera")
    t_radar = [r.time_s(i) for i in radar]
    t_cam = [r.camera(i).time_s for i in cams]
    n_imu = len(r.imu().t_s)
    assert len(radar) == 2 and len(cams) == 4 and n_imu > 40
    per_radar = ["world/radar", "world/ego", "radar/rdm/image", "radar/rdm/multipath", "world/radar/paths/real",
                 "world/radar/paths/multipath", "world/radar/truth_visible", "world/radar/points/ca-cfar",
                 "world/objects/oncoming"]
    for ent in per_radar:
        assert rec[ent].rows == len(radar), ent
        assert sorted(rec[ent].frame) == radar, ent
        assert np.allclose(sorted(rec[ent].time_s), t_radar, atol=1e-9), ent
    for ent in ("world/camera", "world/camera/image/rgb", "world/camera/image/depth", "world/camera/image/instances"):
        assert rec[ent].rows == len(cams), ent
        assert np.allclose(sorted(rec[ent].time_s), t_cam, atol=1e-9), ent
        # each image carries the last radar frame at or before it (camera 20 Hz, radar 10 Hz)
        assert sorted(rec[ent].frame) == [0, 0, 1, 1], ent
    for ent in ("imu/accel", "imu/gyro", "imu/accel_true", "imu/gyro_true"):
        assert rec[ent].rows == n_imu and all(f is None for f in rec[ent].frame), ent
    # static: the scene never moves, so one static transform and its mesh; the pinhole; the trajectories
    for name in ("floor", "wall"):
        assert {"Mesh3D:vertex_positions", "Transform3D:translation"} <= rec[f"world/objects/{name}"].static
        assert rec[f"world/objects/{name}"].rows == 0
    assert "Mesh3D:vertex_positions" in rec["world/objects/oncoming"].static
    assert "Pinhole:image_from_camera" in rec["world/camera/image"].static
    assert {"world/trajectories/ego", "world/trajectories/oncoming"} <= set(rec)
    assert "world/trajectories/floor" not in rec
    assert rrd.stat().st_size > 10_000 and not rrd.with_name(rrd.name + ".part").exists()


def test_poses_images_and_imu_are_the_stores(store, recording):
    rec, _ = recording
    r = open_sequence(store)
    car = r.object_names.index("oncoming")
    truth = r.truth("radar")
    got = np.asarray(rec["world/radar"].values("Transform3D:translation"), float).reshape(-1, 3)
    assert np.allclose(got, [r.T_world_radar(i)[:3, 3] for i in (0, 1)], atol=1e-6)
    got = np.asarray(rec["world/objects/oncoming"].values("Transform3D:translation"), float).reshape(-1, 3)
    assert np.allclose(got, truth.T_world_object[:, car, :3, 3], atol=1e-6)
    assert got[1, 0] - got[0, 0] == pytest.approx(-0.6, abs=1e-6)  # -6 m/s over 0.1 s
    # the ego trajectory runs through every ego pose of the radar frames
    strip = np.asarray(rec["world/trajectories/ego"].static_values["LineStrips3D:strips"][0], float)
    for T in truth.T_world_ego:
        assert np.min(np.linalg.norm(strip - T[:3, 3], axis=1)) < 1e-5
    cam = r.camera(2)
    depth = np.frombuffer(_blob(rec["world/camera/image/depth"].values("DepthImage:buffer")[2]), np.float32)
    expect = np.where(np.isfinite(cam.depth_m), cam.depth_m, 0.0).ravel()
    assert np.array_equal(depth, expect)
    inst = np.frombuffer(_blob(rec["world/camera/image/instances"].values("SegmentationImage:buffer")[2]), np.uint16)
    assert np.array_equal(inst.astype(int) - 1, cam.instance_id.ravel())
    rgb = np.frombuffer(_blob(rec["world/camera/image/rgb"].values("Image:buffer")[2]), np.uint8)
    assert np.array_equal(rgb, cam.rgb.ravel())
    imu = r.imu()
    acc = np.asarray(rec["imu/accel"].values("Scalars:scalars"), float)
    assert np.allclose(acc, imu.accel_mps2) and np.allclose(np.asarray(rec["imu/gyro"].values("Scalars:scalars")),
                                                            imu.gyro_radps)


def _blob(v) -> bytes:
    """An image buffer as read back (a list holding one list of bytes)."""
    return bytes(v[0] if isinstance(v[0], list) else v)


def test_points_follow_the_cell_truth(store, recording):
    from mmemp.pipeline import PointsDirectory, visible_snr_db
    from mmemp.pipeline.truth import truth_noise_power_w

    rec, _ = recording
    r = open_sequence(store)
    d = PointsDirectory.open(store / "points" / "ca-cfar")
    n0 = truth_noise_power_w(r.preset)
    classes = rec["world/radar/points/ca-cfar"].values("Points3D:class_ids")
    pos = _positions(rec["world/radar/points/ca-cfar"].values("Points3D:positions"))
    seen = set()
    for k, i in enumerate(d.frames):
        cloud, _ = d.load(i)
        cells = r.cells(i)
        assert len(classes[k]) == len(cloud) and np.allclose(pos[k], cloud.xyz_m, atol=1e-5)
        energy = cells.energy_w[cloud.range_bin, cloud.doppler_bin]
        frac = np.nan_to_num(cells.multipath_fraction[cloud.range_bin, cloud.doppler_bin])
        c = np.asarray(classes[k])
        assert np.all((c == 2) == (energy < n0))                       # noise: less path energy than N0
        assert np.all((c == 1) == ((energy >= n0) & (frac >= 0.5)))     # ghost: multipath-dominated
        assert np.all((c == 0) == ((energy >= n0) & (frac < 0.5)))      # real
        seen |= set(c.tolist())
        # truth beside them: single-bounce first points at or above the visibility SNR
        pt = r.paths(i)
        n_vis = int(np.sum((pt.n_interactions == 1) & (pt.snr_db >= visible_snr_db(r.preset.n_virtual))))
        assert len(_positions(rec["world/radar/truth_visible"].values("Points3D:positions"))[k]) == n_vis > 0
    assert 0 in seen
    # the RDM marks: every marked pixel is a multipath-dominated cell of that frame
    R, D = r.preset.samples_per_chirp, r.preset.chirps_per_tx
    from simtest.view.streams import doppler_repeat

    f = doppler_repeat(R, D)
    for k, i in enumerate((0, 1)):
        xy = np.asarray(rec["radar/rdm/multipath"].values("Points2D:positions")[k], float).reshape(-1, 2)
        cells = r.cells(i)
        rows = (R - 1 - np.floor(xy[:, 1])).astype(int)
        cols = np.floor(xy[:, 0] / f).astype(int)
        assert np.all(np.nan_to_num(cells.multipath_fraction[rows, cols]) >= 0.5)
        assert len(xy) == len(set(zip(rows.tolist(), cols.tolist())))


def test_refine_and_recon_layers(store, tmp_path):
    """A refinement's kept + removed points are its cloud; a displaced feature's truth distance is recovered."""
    from mmemp.pipeline import PointsDirectory
    from mmemp.refine.run import refine_points
    from simtest.view import load_world
    from simtest.view.readback import read_recording

    r = open_sequence(store)
    out, _ = refine_points(store, store / "points" / "ca-cfar", tmp_path / "refined", frames=2, rule="doppler",
                           transforms="truth")
    # a reconstruction written in mmemp's layout: frame 0 one feature 1 m above the car's highest vertex,
    # frame 1 three features on the car's surface
    car = r.object_names.index("oncoming")
    mesh = load_world(r).objects[car].visual_mesh_local
    truth = r.truth("radar")
    root = tmp_path / "rec" / "recon"
    (root / "synthetic").mkdir(parents=True)
    (root / "manifest.json").write_text(json.dumps({"format": "mmemp-recon", "version": 1,
                                                    "sources": ["synthetic"], "frames": [0, 1]}))
    expect_truth = {}
    for i in (0, 1):
        T_o, T_r = truth.T_world_object[i, car], r.T_world_radar(i)
        v_world = np.asarray(mesh.vertices) @ T_o[:3, :3].T + T_o[:3, 3]
        if i == 0:
            top = v_world[np.argmax(v_world[:, 2])]
            x = top[None] + [0.0, 0.0, 1.0]
            expect_truth[i] = (top[None] - T_r[:3, 3]) @ T_r[:3, :3]
        else:
            x = v_world[:3]
        p_r = (x - T_r[:3, 3]) @ T_r[:3, :3]
        n = len(p_r)
        np.savez(root / "synthetic" / f"{i:06d}.npz", points_world_m=x.astype(np.float32),
                 velocity_world_mps=np.zeros((n, 3), np.float32), points_radar_m=p_r.astype(np.float32),
                 radial_velocity_mps=np.zeros(n, np.float32), object_id=np.full(n, car, np.int32),
                 track_id=np.arange(n, dtype=np.int64), dynamic=np.ones(n, bool), time_s=np.float64(r.time_s(i)))
    rrd = tmp_path / "layers.rrd"
    assert main(["view", str(store), "--refine", str(out), "--recon", str(tmp_path / "rec"), "--save", str(rrd)]) == 0
    rec = read_recording(rrd)
    marked = PointsDirectory.open(out)
    for k, i in enumerate(marked.frames):
        cloud, marks = marked.load(i)
        kept = _positions(rec["world/radar/refine/refined/kept"].values("Points3D:positions"))[k]
        removed = _positions(rec["world/radar/refine/refined/removed"].values("Points3D:positions"))[k]
        n_removed = 0 if marks is None else int(marks.sum())
        assert len(removed) == n_removed and len(kept) + len(removed) == len(cloud)
    assert marked.load(0)[1] is None and marked.load(1)[1] is not None  # F = 2: only frame 1 is checked
    counts = rec["refine/refined/removed"].values("Scalars:scalars")
    assert len(counts) == 1 and sum(counts[0]) == int(marked.load(1)[1].sum())
    err = [v[0] for v in rec["recon/synthetic/dyn_error_m"].values("Scalars:scalars")]
    assert err[0] == pytest.approx(1.0, abs=1e-4) and err[1] < 1e-4
    tru0 = _positions(rec["world/radar/recon/synthetic/truth"].values("Points3D:positions"))[0]
    assert np.allclose(tru0, expect_truth[0], atol=1e-4)
    assert rec["world/radar/recon/synthetic/error"].rows == 2


def _err(capsys) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def test_bad_inputs_are_one_line(store, tmp_path, capsys, monkeypatch):
    assert main(["view", str(tmp_path / "nothing"), "--save", str(tmp_path / "a.rrd")]) == 2
    err = _err(capsys)
    assert len(err) == 1 and err[0].startswith("error: ") and "not a sequence store" in err[0]
    assert main(["view", str(store), "--save", str(tmp_path / "no" / "such" / "dir" / "a.rrd")]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "--save" in err[0] and "cannot write" in err[0]
    assert main(["view", str(store), "--save", str(tmp_path / "a.png")]) == 2
    assert ".rrd" in _err(capsys)[0]
    assert main(["view", str(store), "--points", str(tmp_path), "--save", str(tmp_path / "b.rrd")]) == 2
    err = _err(capsys)
    assert len(err) == 1 and err[0].startswith("error: ") and not (tmp_path / "b.rrd").exists()
    assert not (tmp_path / "b.rrd.part").exists()
    assert main(["view", str(store), "--refine", str(store / "points" / "ca-cfar"), "--save",
                 str(tmp_path / "c.rrd")]) == 2
    assert "refine.json" in _err(capsys)[0]
    assert main(["view", str(store), "--recon", str(tmp_path), "--save", str(tmp_path / "d.rrd")]) == 2
    assert "mmemp-recon" in _err(capsys)[0]
    scene = Path(open_sequence(store).manifest["scene_file"])
    text = scene.read_text()
    try:
        scene.write_text(text + "\n# edited\n")
        assert main(["view", str(store), "--save", str(tmp_path / "e.rrd")]) == 2
        err = _err(capsys)
        assert len(err) == 1 and str(scene) in err[0] and "changed since the store" in err[0]
    finally:
        scene.write_text(text)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(store)]) == 2
    assert _err(capsys) == ["error: no display to spawn the viewer; use --save FILE.rrd and open it with "
                            "`rerun FILE.rrd`"]


def test_a_viewer_that_cannot_start_is_one_line(store, capsys, monkeypatch):
    import simtest.view

    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(simtest.view, "_viewer_executable", lambda: "/nonexistent/rerun")
    assert main(["view", str(store)]) == 2
    err = _err(capsys)
    assert len(err) == 1 and err[0].startswith("error: cannot start the Rerun viewer") and "--save" in err[0]


def test_cli_error_has_no_traceback(tmp_path):
    """The command itself, on a directory that is no store: one line, exit status 2, no file left."""
    res = subprocess.run([sys.executable, "-m", "simtest.cli", "view", str(tmp_path), "--save",
                          str(tmp_path / "x.rrd")], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert not list(tmp_path.iterdir())


def test_cli_imports_no_rerun_or_mmemp():
    code = "import sys; import simtest.cli, simtest.view; print('rerun' in sys.modules, 'mmemp' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.stdout.split() == ["False", "False"]
