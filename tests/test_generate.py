"""Multi-sensor sequences: clocks, Doppler against truth velocity, determinism, kill and resume."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from simtest.pipeline import generate
from simtest.scenario import load_scene
from simtest.store import open_sequence, verify_sequence

ROOT = Path(__file__).resolve().parents[1]

RIG = """
[scene]
name = "rig"
seed = 4

[frames]
count = {frames}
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
width = 160
height = 120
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

[[actors]]
name = "oncoming"
kind = "car"
position_m = [25.0, 0.5, 0.0]
velocity_mps = [-6.0, 0.0, 0.0]
rpy_deg = [0.0, 0.0, 180.0]

[[actors]]
name = "walker"
kind = "pedestrian"
waypoints_xy_m = [[12.0, -3.0], [12.0, 3.0]]
speeds_mps = 1.5
"""


@pytest.fixture
def rig_scene(tmp_path):
    def make(frames=3):
        p = tmp_path / f"rig{frames}.toml"
        p.write_text(RIG.format(frames=frames))
        return p
    return make


def store_digest(root: Path) -> str:
    r = open_sequence(root)
    h = hashlib.sha256()
    for path in ("radar/rd_cube", "radar/rdm_db", "truth/cells/multipath_fraction", "imu/gyro_radps",
                 "imu/accel_mps2", "truth/radar/T_world_object"):
        h.update(np.ascontiguousarray(r.array(path)).tobytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def rig_store(tmp_path_factory):
    d = tmp_path_factory.mktemp("rig")
    (d / "rig.toml").write_text(RIG.format(frames=3))
    return generate(load_scene(d / "rig.toml"), d / "store", progress=False)


def test_clocks_truth_and_doppler(rig_store):
    out = rig_store
    r = open_sequence(out)
    assert verify_sequence(out) == []
    # one clock: radar frames at the scene's times, truth sampled at the same instants, IMU at its rate
    t_radar = np.array([r.time_s(i) for i in r.complete_frames()])
    assert np.allclose(t_radar, [0.0, 0.1, 0.2])
    truth = r.truth("radar")
    assert np.array_equal(truth.time_s, t_radar)
    imu = r.imu()
    assert np.allclose(np.diff(imu.t_s), 1 / 200) and imu.t_s[0] == 0.0 and imu.t_s[-1] == pytest.approx(0.3)
    assert np.array_equal(r.truth("imu").time_s, imu.t_s)
    cams = r.complete_frames("camera")
    assert len(cams) == 6 and np.allclose([r.camera(i).time_s for i in cams], np.arange(6) / 20)
    assert np.array_equal(r.truth("camera").time_s, [r.camera(i).time_s for i in cams])
    # the radar pose in the store is the ego pose times the mount
    T_ego_radar = np.asarray(r.manifest["T_ego_radar"])
    for i in range(3):
        assert np.allclose(r.T_world_radar(i), truth.T_world_ego[i] @ T_ego_radar, atol=1e-9)
    # every single-bounce return from the oncoming car's body (its wheels spin) has the Doppler of
    # its truth velocity on the line of sight
    from simtest.world.actors import vehicle_mesh, vehicle_wheels

    names = r.object_names
    car = names.index("oncoming")
    centres, _, half = vehicle_wheels(vehicle_mesh(4.5, 1.8, 1.5).bounds)
    for i in range(3):
        pt = r.paths(i)
        T = truth.T_world_object[i, car]
        body = (pt.first_point_world_m.astype(np.float64) - T[:3, 3]) @ T[:3, :3]
        wheel = np.any([np.all(np.abs(body - c) <= half + 1e-3, axis=1) for c in centres], axis=0)
        m = (pt.objects[:, 0] == car) & (pt.n_interactions == 1) & ~wheel
        assert m.sum() >= 1
        radar_pos = r.T_world_radar(i)[:3, 3]
        los = pt.first_point_world_m[m] - radar_pos
        los /= np.linalg.norm(los, axis=1, keepdims=True)
        v_rel = truth.v_world_object[i, car] - truth.v_world_ego[i]  # radar has no rotation here
        expect = -(los @ v_rel)
        assert np.allclose(pt.radial_velocity_mps[m], expect, atol=0.02)
        # ... and the car's strongest cell sits in that Doppler bin
        cells = r.cells(i)
        e = np.where(cells.dominant_object == car, cells.energy_real_w, 0)
        _, di = np.unravel_index(np.argmax(e), e.shape)
        assert abs(r.preset.velocity_axis_mps()[di] - np.median(expect)) <= r.preset.velocity_resolution_mps


def test_same_seed_same_store_and_kill_resume(rig_scene, tmp_path):
    scene = rig_scene(frames=4)
    a = generate(load_scene(scene), tmp_path / "a", progress=False)
    b = generate(load_scene(scene), tmp_path / "b", progress=False)
    assert store_digest(a) == store_digest(b)
    c = generate(load_scene(scene), tmp_path / "c", progress=False, seed=99)
    assert store_digest(c) != store_digest(a)

    # kill a real run after its first radar frame, then resume it
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    k = tmp_path / "k"
    proc = subprocess.Popen([sys.executable, "-m", "simtest.cli", "generate", str(scene), "-o", str(k), "-q"],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (k / "frames" / "radar" / "000000.json").exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = open_sequence(k).complete_frames()
    assert 1 <= len(done) < 4, done
    assert any("incomplete" in p for p in verify_sequence(k))
    res = subprocess.run([sys.executable, "-m", "simtest.cli", "generate", str(scene), "-o", str(k), "-q",
                          "--resume"], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert verify_sequence(k) == []
    assert store_digest(k) == store_digest(a)


def test_mcap_export_reads_back(rig_store, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from simtest.cli import main

    out = tmp_path / "x.mcap"
    assert main(["export-mcap", str(rig_store), "-o", str(out)]) == 0
    r = open_sequence(rig_store)
    imu = r.imu()
    seen: dict[str, list] = {}
    with open(out, "rb") as fh:
        for _, channel, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            seen.setdefault(channel.topic, []).append(msg)
    assert len(seen["/imu"]) == len(imu.t_s) and len(seen["/tf"]) == 3
    assert seen["/imu"][7].angular_velocity.z == pytest.approx(imu.gyro_radps[7, 2])
    pt = r.paths(1)
    n_real = int(((pt.snr_db >= 0) & (pt.n_interactions == 1)).sum())
    cloud = seen["/radar/truth_cloud"][1]
    assert cloud.width == n_real and [f.name for f in cloud.fields][:3] == ["x", "y", "z"]
    xyz = np.frombuffer(cloud.data, np.float32).reshape(n_real, -1)[:, :3]
    assert np.isfinite(xyz).all() and np.linalg.norm(xyz, axis=1).max() < 60


def test_mcap_export_carries_the_rdm_and_the_detections_of_a_points_directory(rig_store, tmp_path, capsys):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from mmemp.cli import main as mmemp_main
    from simtest.cli import main

    pts = tmp_path / "os"
    assert mmemp_main(["baseline", str(rig_store), "--method", "os-cfar", "-o", str(pts), "-q"]) == 0
    out = tmp_path / "d.mcap"
    assert main(["export-mcap", str(rig_store), "-o", str(out), "--points", str(pts)]) == 0
    r = open_sequence(rig_store)
    seen: dict[str, list] = {}
    with open(out, "rb") as fh:
        for _, channel, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            seen.setdefault(channel.topic, []).append(msg)
    frames = r.complete_frames("radar")
    rdm = seen["/radar/rdm"][0]
    R, D = r.rdm_db(frames[0]).shape
    img = np.frombuffer(rdm.data, np.uint8).reshape(rdm.height, rdm.width)
    assert (rdm.height, rdm.width, rdm.encoding) == (R, D, "mono8")
    # the strongest cell is the brightest, the median cell is black
    r0, d0 = np.unravel_index(np.argmax(r.rdm_db(frames[0])), (R, D))
    assert img[r0, d0] == img.max() > 0 and np.median(img) == 0
    det = seen["/detections/os"]
    n0 = len(np.load(pts / f"{frames[0]:06d}.npz")["xyz_m"])
    assert len(det) == len(frames) and det[0].width == n0
    classes = np.frombuffer(det[0].data, np.float32).reshape(n0, -1)[:, -1]
    assert set(np.unique(classes)) <= {0.0, 1.0, 2.0} and (classes == 0).any()
    capsys.readouterr()
    assert main(["export-mcap", str(rig_store), "-o", str(tmp_path / "e.mcap"), "--points", str(tmp_path)]) == 2
    assert "not a points directory" in capsys.readouterr().err


def test_actor_point_projects_onto_its_mask_with_exact_depth(rig_store):
    from simtest.camera.intrinsics import T_camera_cv
    from simtest.world.actors import ACTOR_SIZES

    r = open_sequence(rig_store)
    car = r.object_names.index("oncoming")
    truth = r.truth("camera")
    L, W, H = ACTOR_SIZES["car"]
    # centre of the car's front face, in its body frame (see simtest.world.actors.vehicle_mesh)
    clearance, body_h = 0.2 * H, 0.55 * H
    p_body = np.array([L / 2, 0.0, (clearance + body_h) / 2, 1.0])
    hits = 0
    for i in r.complete_frames("camera"):
        cam = r.camera(i)
        assert np.allclose(cam.T_world_camera, truth.T_world_ego[i] @ np.asarray(r.manifest["T_ego_camera"]))
        p_world = truth.T_world_object[i, car] @ p_body
        p_cv = np.linalg.inv(cam.T_world_camera @ T_camera_cv) @ p_world
        uv = cam.K @ (p_cv[:3] / p_cv[2])
        u, v = int(round(uv[0])), int(round(uv[1]))
        assert 0 <= u < 160 and 0 <= v < 120
        assert cam.instance_id[v, u] == car
        # depth of the flat face is exact at the pixel centre: compare against the face plane there
        ray = np.linalg.inv(cam.K) @ np.array([u, v, 1.0])
        n_cv = (np.linalg.inv(cam.T_world_camera @ T_camera_cv) @ truth.T_world_object[i, car])[:3, 0]
        z_plane = (n_cv @ p_cv[:3]) / (n_cv @ ray)
        assert cam.depth_m[v, u] == pytest.approx(z_plane, abs=0.01)
        assert cam.depth_m[v, u] == pytest.approx(p_cv[2], abs=0.1)
        hits += 1
    assert hits == 6


def test_camera_truth_cloud_lies_on_the_surfaces(rig_store):
    from mmemp.pipeline.truth import camera_truth

    r = open_sequence(rig_store)
    car = r.object_names.index("oncoming")
    truth = r.truth("radar")
    for i in r.complete_frames("radar"):
        cloud = camera_truth(r, i)
        assert len(cloud["xyz_m"]) > 30
        T = r.T_world_radar(i)
        world = cloud["xyz_m"] @ T[:3, :3].T + T[:3, 3]
        on_car = cloud["object_id"] == car
        assert on_car.sum() >= 3
        # car features, in the car's body frame, lie inside its box (4.5 x 1.8 x 1.5 m, origin on the ground)
        Tc = truth.T_world_object[i, car]
        body = (world[on_car] - Tc[:3, 3]) @ Tc[:3, :3]
        assert np.all(np.abs(body[:, 0]) <= 2.25 + 0.02) and np.all(np.abs(body[:, 1]) <= 0.9 + 0.02)
        assert np.all((body[:, 2] >= -0.02) & (body[:, 2] <= 1.5 + 0.02))
        # floor features lie on z = 0
        floor = cloud["object_id"] == r.object_names.index("floor")
        assert np.allclose(world[floor, 2], 0.0, atol=0.01)
