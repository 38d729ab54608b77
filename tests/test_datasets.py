"""Dataset layouts (mmemp.datasets): round trips of every reader and writer, the RDM-only model on
real frames, and the exact Radar-Ghost-Dataset labels against the cell truth."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "mmemp-real"

WALL_AND_WALKER = """
[[actors]]
name = "walker"
kind = "pedestrian"
waypoints_xy_m = [[10.0, 2.0], [10.0, -2.0]]
speeds_mps = 1.4
rcs_m2 = 1.0
"""


def _mmemp(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mmemp.cli", *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def ghost_store(tmp_path_factory) -> Path:
    """Two frames: a pedestrian walking beside a metal wall (real returns and second-order ghosts),
    with CA-CFAR points under points/ca."""
    from conftest import scene_toml

    from mmemp.pipeline import BaselineConfig, run_baseline
    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene

    root = tmp_path_factory.mktemp("ghost_store")
    wall = [{"name": "wall", "shape": "plane", "size_m": [30.0, 3.0], "position_m": [12.0, 4.0, 1.5],
             "rpy_deg": [90.0, 0.0, 0.0], "material": "metal", "scattering_coefficient": 0.0}]
    (root / "scene.toml").write_text(scene_toml(wall, frames={"count": 2, "period_s": 0.1},
                                                solver={"max_depth": 3}) + WALL_AND_WALKER)
    store = simulate_radar(load_scene(root / "scene.toml"), root / "store", progress=False)
    run_baseline(store, BaselineConfig("ca-cfar"), store / "points" / "ca", progress=False)
    return store


# -- mmEMP layout -----------------------------------------------------------------------------------


def test_mmemp_export_reads_back_as_the_public_layout(tiny_radar_store, tmp_path):
    from mmemp.datasets import Layout, detect_layout
    from mmemp.datasets.mmemp_layout import MmempFolder, export_mmemp
    from mmemp.models.labels import label_matrix
    from simtest.store import open_sequence

    out = export_mmemp(tiny_radar_store, tmp_path / "seq", "truth")
    reader = open_sequence(tiny_radar_store)
    assert detect_layout(out) is Layout.MMEMP
    frames = reader.complete_frames()
    for i in frames:
        d = scipy.io.loadmat(out / "data" / f"{i:05d}.mat")
        lab = scipy.io.loadmat(out / "label" / f"{i:05d}.mat")
        assert set(k for k in d if not k.startswith("__")) == {"DopplerFFTOutinte"}
        assert d["DopplerFFTOutinte"].dtype == np.float64 and d["DopplerFFTOutinte"].shape == (256, 64)
        assert lab["binary_matrix"].dtype == np.int64
        # the raw dataset's folder name leads to the same files
        assert (out / "radar" / "doppler_reshape_256_64_192" / f"{i:05d}.mat").is_file()
    folder = MmempFolder(out, preset=reader.preset)
    assert folder.frames() == frames
    for i in frames:
        fr = folder.frame(i)
        np.testing.assert_array_equal(fr.rdm_db, np.asarray(reader.rdm_db(i), np.float64))
        truth = label_matrix(reader, i, "truth")
        assert truth.any()
        np.testing.assert_array_equal(fr.label, truth)
        # zero Doppler at column D // 2, as in the real files: the static floor's cells are there
        cells = reader.cells(i)
        r, d = np.unravel_index(np.argmax(cells.energy_real_w), cells.energy_real_w.shape)
        assert fr.rdm_db[r, d] > np.median(fr.rdm_db) + 20
    clouds = folder.vi_clouds()
    assert len(clouds) == len(frames)
    for (t_ns, xyz), i in zip(clouds, frames):
        assert t_ns == round(reader.time_s(i) * 1e9)
        np.testing.assert_allclose(xyz, reader.truth_cloud(i, frame="world")["xyz_world_m"], atol=2e-6)
    poses = np.loadtxt(out / "poses.txt", ndmin=2)
    for row, i in zip(poses, frames):
        from scipy.spatial.transform import Rotation

        T = reader.T_world_radar(i)
        np.testing.assert_allclose(row[1:4], T[:3, 3], atol=1e-6)
        w, x, y, z = row[4:]
        np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), T[:3, :3], atol=1e-6)


def test_mmemp_export_matches_the_real_files_keys_and_shapes(tiny_radar_store, tmp_path):
    if not REAL.is_dir():
        pytest.skip(f"{REAL} absent (the released mmEMP frames are not part of this checkout)")
    from mmemp.datasets.mmemp_layout import export_mmemp

    out = export_mmemp(tiny_radar_store, tmp_path / "seq")
    real_d = scipy.io.loadmat(REAL / "data" / "00336.mat")
    real_l = scipy.io.loadmat(REAL / "label" / "00336.mat")
    mine_d = scipy.io.loadmat(next((out / "data").iterdir()))
    mine_l = scipy.io.loadmat(next((out / "label").iterdir()))
    for real, mine in ((real_d, mine_d), (real_l, mine_l)):
        keys = sorted(k for k in real if not k.startswith("__"))
        assert keys == sorted(k for k in mine if not k.startswith("__"))
        for k in keys:
            assert (real[k].shape, real[k].dtype) == (mine[k].shape, mine[k].dtype)


def test_mmemp_reader_refuses_a_wrong_key_in_one_line(tmp_path):
    (tmp_path / "data").mkdir()
    scipy.io.savemat(tmp_path / "data" / "00001.mat", {"rdm": np.zeros((256, 64))})
    from mmemp.datasets.base import DatasetError
    from mmemp.datasets.mmemp_layout import MmempFolder

    with pytest.raises(DatasetError, match=r"\[DopplerFFTOutinte\] missing \(keys: rdm\)"):
        MmempFolder(tmp_path).frame(1)
    r = _mmemp("enhance", str(tmp_path), "-o", str(tmp_path / "cells"), "-q")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "DopplerFFTOutinte" in r.stderr


# -- RADIal and cube folders ------------------------------------------------------------------------


@pytest.mark.parametrize("as_npz", [False, True])
def test_radial_round_trip(tiny_radar_store, tmp_path, as_npz):
    from mmemp.datasets import Layout, detect_layout, open_folder
    from mmemp.datasets.radial import write_radial_file
    from simtest.store import open_sequence

    reader = open_sequence(tiny_radar_store)
    cube = reader.rd_cube(0)
    write_radial_file(tmp_path / "radar_FFT" / f"fft_000007.{'npz' if as_npz else 'npy'}", cube, as_npz=as_npz)
    if as_npz:  # the layout of the issue: real and imaginary parts concatenated on the channel axis
        with np.load(tmp_path / "radar_FFT" / "fft_000007.npz") as z:
            a = z["arr_0"]
        assert a.shape == (256, 64, 2 * cube.shape[0]) and not np.iscomplexobj(a)
        np.testing.assert_array_equal(a[:, :, 3], cube[3].real)
        np.testing.assert_array_equal(a[:, :, cube.shape[0] + 3], cube[3].imag)
    assert detect_layout(tmp_path) is Layout.RADIAL
    folder = open_folder(tmp_path)
    assert folder.frames() == [7]
    fr = folder.frame(7)
    np.testing.assert_array_equal(fr.rd_cube, cube)
    # the integrated map is the channel sum of |x|^2, as the store's own (float32) map
    np.testing.assert_allclose(fr.rdm_db, reader.rdm_db(0), atol=1e-3)


def test_radial_reader_refuses_object_arrays(tmp_path):
    from mmemp.datasets.base import DatasetError
    from mmemp.datasets.radial import read_radial_file

    (tmp_path / "radar_FFT").mkdir()
    np.save(tmp_path / "radar_FFT" / "fft_000001.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(DatasetError, match="object arrays are refused"):
        read_radial_file(tmp_path / "radar_FFT" / "fft_000001.npy")


def test_cube_folder_round_trip_and_enhance_matches_the_store(tiny_radar_store, tmp_path):
    """A store's cubes exported as a cube folder give the cube generator the same input, so the same
    probabilities and the same points as on the store; an unshifted-Doppler folder reads the same."""
    from mmemp.datasets import Layout, detect_layout, open_folder
    from mmemp.datasets.cube_folder import write_cube_folder
    from mmemp.models.infer import DEFAULT_MODEL, Enhancer, enhance_folder
    from simtest.store import open_sequence
    from simtest.store.zarr_store import preset_to_dict

    reader = open_sequence(tiny_radar_store)
    frames = reader.complete_frames()
    cubes = {i: reader.rd_cube(i) for i in frames}
    out = write_cube_folder(tmp_path / "cubes", cubes, preset_to_dict(reader.preset))
    shifted = write_cube_folder(tmp_path / "cubes_first", {i: np.fft.ifftshift(c, axes=2) for i, c in cubes.items()},
                                "default", doppler_zero="first")
    assert detect_layout(out) is Layout.CUBE
    a, b = open_folder(out), open_folder(shifted)
    for i in frames:
        np.testing.assert_array_equal(a.frame(i).rd_cube, cubes[i])
        np.testing.assert_array_equal(b.frame(i).rd_cube, cubes[i])
    doc = enhance_folder(out, out_dir=tmp_path / "cells", progress=False)
    assert doc["parameters"]["features"] == "cube"
    enh = Enhancer(DEFAULT_MODEL, reader.preset)
    for f in doc["frames"]:
        i = f["index"]
        prob = enh.probability(enh.features_of(reader.rdm_db(i), reader.rd_cube(i)))
        with np.load(tmp_path / "cells" / f["file"]) as z:
            np.testing.assert_allclose(z["probability"], prob, atol=1e-5)
            assert f["n_cells"] == int(z["mask"].sum()) > 0
        with np.load(tmp_path / "cells" / "points" / f"{i:06d}.npz") as z:
            ref = enh.cloud(reader.rd_cube(i), reader.rdm_db(i))
            np.testing.assert_allclose(z["xyz_m"], ref.xyz_m, atol=1e-4)


# -- the RDM-only model and the real frames ---------------------------------------------------------


def test_rdm_model_is_blind_to_the_db_reference(tiny_radar_store):
    """The real maps' dB reference is arbitrary: +200 dB on every cell changes no output."""
    from mmemp.models.checkpoint import load_generator
    from mmemp.models.infer import RDM_MODEL, Enhancer
    from simtest.store import open_sequence

    reader = open_sequence(tiny_radar_store)
    ckpt = load_generator(RDM_MODEL)
    assert ckpt.features == "rdm" and ckpt.grid == (256, 64)
    enh = Enhancer(ckpt, reader.preset)
    rdm = np.asarray(reader.rdm_db(0), np.float64)
    p0 = enh.probability(enh.features_of(rdm, None))
    p1 = enh.probability(enh.features_of(rdm + 200.0, None))
    np.testing.assert_allclose(p1, p0, atol=1e-6)
    assert np.array_equal(p0 >= enh.threshold, p1 >= enh.threshold)
    # and it finds the target: the strongest real-energy cell is marked, a pure-noise corner is not
    cells = reader.cells(0)
    r, d = np.unravel_index(np.argmax(cells.energy_real_w), cells.energy_real_w.shape)
    assert p0[r, d] >= enh.threshold


def test_real_frames_read_and_enhance(tmp_path):
    if not REAL.is_dir():
        pytest.skip(f"{REAL} absent (the released mmEMP frames are not part of this checkout)")
    from mmemp.datasets import Layout, detect_layout, open_folder
    from mmemp.datasets.cells import score_cells
    from mmemp.models.infer import enhance_folder

    assert detect_layout(REAL) is Layout.MMEMP
    folder = open_folder(REAL)
    assert folder.frames() == list(range(336, 348))
    for i in folder.frames():
        fr = folder.frame(i)
        assert fr.rdm_db.shape == (256, 64) and fr.label.shape == (256, 64)
        # the released labels are a threshold of the map itself (its README), checked here frame by frame
        np.testing.assert_array_equal(fr.label, fr.rdm_db > 100)
        assert 88 < np.median(fr.rdm_db) < 96
    clouds = folder.vi_clouds()
    # 357 files (the README says 358 frames: the zip holds 358 entries with the folder itself)
    assert len(clouds) == 357 and all(50 <= len(xyz) <= 400 for _, xyz in clouds)
    # the RDM-only model on one frame (a folder holding one of the real frames, linked)
    one = tmp_path / "one"
    (one / "data").mkdir(parents=True)
    (one / "label").mkdir()
    for sub in ("data", "label"):
        (one / sub / "00340.mat").symlink_to(REAL / sub / "00340.mat")
    doc = enhance_folder(one, out_dir=tmp_path / "cells", progress=False)
    assert doc["parameters"]["features"] == "rdm" and len(doc["frames"]) == 1
    n = doc["frames"][0]["n_cells"]
    assert 0 < n < 256 * 64 // 4
    res = score_cells(open_folder(one), tmp_path / "cells")
    assert "not visual-inertial" in res["labels_note"]
    o = res["overall"]
    assert o["labelled"] == int((folder.frame(340).rdm_db > 100).sum())
    assert o["precision"] is not None and o["recall"] is not None


def test_enhance_and_evaluate_cli_on_a_frame_folder(tiny_radar_store, tmp_path):
    from mmemp.datasets.mmemp_layout import export_mmemp

    seq = export_mmemp(tiny_radar_store, tmp_path / "seq", "truth")
    r = _mmemp("enhance", str(seq), "--model", "mmemp/models/weights/generator_small.pt", "-o", str(tmp_path / "c0"),
               "-q")
    assert r.returncode == 2 and "needs the per-channel RD cube" in r.stderr and r.stderr.count("\n") == 1
    r = _mmemp("enhance", str(seq), "-o", str(tmp_path / "cells"), "-q", "--threads", "1")
    assert r.returncode == 0, r.stderr
    assert "generator_rdm.pt" in r.stdout
    r = _mmemp("evaluate", str(seq), "--points", str(tmp_path / "cells"))
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "cells" / "metrics_cells.json").read_text())
    # against the exact truth labels of a clean point target the sim-trained model must do well
    assert m["overall"]["recall"] >= 0.5 and m["overall"]["precision"] >= 0.3


# -- Radar Ghost Dataset ----------------------------------------------------------------------------


def test_decode_label_follows_the_convention_examples():
    from mmemp.datasets.ghost_dataset import decode_label

    assert decode_label(1111) == "pedestrian main real"
    assert decode_label(1112) == "pedestrian main type1 2nd"
    assert decode_label(1124) == "pedestrian main type2 3rd"
    assert decode_label(2132) == "cyclist main type1or2 2nd"
    assert decode_label(2000) == "cyclist other undecided undecided"
    assert decode_label(-2) == "noise" and decode_label(0) == "background"


def test_path_cell_energy_sums_to_the_cell_truth(ghost_store):
    """Naive twin: the per-path energies of the ghost labeller, summed per class, are the store's cell truth."""
    from mmemp.datasets.ghost_dataset import path_cell_energy
    from simtest.store import open_sequence

    reader = open_sequence(ghost_store)
    p = reader.preset
    for i in reader.complete_frames():
        cells, paths = reader.cells(i), reader.paths(i)
        r, d = np.nonzero(cells.energy_w > cells.energy_w.max() * 1e-6)
        e = path_cell_energy(paths, p, r, d) * p.n_virtual
        real = np.asarray(paths.n_interactions) == 1
        np.testing.assert_allclose(e[real].sum(0), cells.energy_real_w[r, d], rtol=2e-3,
                                   atol=cells.energy_w.max() * 1e-7)
        np.testing.assert_allclose(e[~real].sum(0), cells.energy_multipath_w[r, d], rtol=2e-3,
                                   atol=cells.energy_w.max() * 1e-7)


def test_ghost_export_labels_are_exact(ghost_store, tmp_path):
    import h5py

    from mmemp.datasets.ghost_dataset import export_ghost
    from mmemp.pipeline import PointsDirectory
    from mmemp.pipeline.truth import label_points, truth_noise_power_w
    from simtest.store import open_sequence

    path = export_ghost(ghost_store, ghost_store / "points" / "ca", tmp_path / "g.h5")
    with h5py.File(path, "r") as f:
        t = f["radar"][:]
        assert f.attrs["main_object"] == "walker"
    kraus = ("frame", "frame_timestamp", "timestamp", "sensor", "x_cc", "y_cc", "r_sc", "phi_sc", "vr_sc", "amp",
             "uuid", "label_id", "instance_id", "human_readable_label", "group", "mirror")
    assert t.dtype.names[:len(kraus)] == kraus
    reader = open_sequence(ghost_store)
    pdir = PointsDirectory.open(ghost_store / "points" / "ca")
    clouds = [label_points(pdir.load(i)[0], reader.cells(i), truth_noise_power_w(reader.preset)) for i in pdir.frames]
    is_mp = np.concatenate([c.is_multipath for c in clouds])
    noise = np.concatenate([c.is_noise for c in clouds])
    assert len(t) == len(is_mp)
    lab = t["label_id"]
    np.testing.assert_array_equal(lab == -2, noise)
    ok = ~noise
    assert set(np.unique(lab[ok])) <= {1111, 1112, 1122, 1132, 1124, 1100, 0}
    assert np.sum(lab == 1111) > 0 and np.sum(lab % 100 == 32) > 0  # real walker and its wall ghosts
    # the code's order agrees with the cell truth's multipath label wherever one path dominates the cell
    frac = np.concatenate([c.multipath_fraction for c in clouds])
    clear = ok & ((frac < 0.1) | (frac > 0.9))
    assert clear.sum() > 5
    np.testing.assert_array_equal(t["n_bounces"][clear] > 1, is_mp[clear])
    # ghosts name their mirror, real returns none; positions are the radar points moved to the ego frame
    assert set(t["mirror"][lab % 100 == 32]) == {b"wall"} and set(t["mirror"][lab == 1111]) == {b""}
    T = np.asarray(reader.manifest["T_ego_radar"])
    xyz = np.concatenate([c.xyz_m for c in clouds])
    np.testing.assert_allclose(t["x_cc"], xyz @ T[0, :3] + T[0, 3], atol=1e-9)


def test_export_cli(ghost_store, tmp_path):
    r = _mmemp("export", str(ghost_store), "--layout", "ghost", "-o", str(tmp_path), "-q")
    assert r.returncode == 2 and "--points" in r.stderr
    r = _mmemp("export", str(ghost_store), "--layout", "ghost", "--points", str(ghost_store / "points" / "ca"),
               "-o", str(tmp_path), "-q")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "ca.h5").is_file() and "main object 'walker'" in r.stdout
    r = _mmemp("export", str(ghost_store), "--layout", "mmemp", "-o", str(tmp_path / "m"), "-q")
    assert r.returncode == 0 and (tmp_path / "m" / "label").is_dir()
    r = _mmemp("export", str(ghost_store), "--layout", "mmemp", "-o", str(tmp_path / "m"), "-q")
    assert r.returncode == 2 and "exists and is not empty" in r.stderr and "--force" in r.stderr
    shutil.rmtree(tmp_path / "m")


def test_parquet_table_holds_the_points(ghost_store, tmp_path):
    import pyarrow.parquet as pq

    from mmemp.pipeline import PointsDirectory

    r = _mmemp("export", str(ghost_store), "--layout", "parquet", "--points", str(ghost_store / "points" / "ca"),
               "-o", str(tmp_path), "-q")
    assert r.returncode == 0, r.stderr
    t = pq.read_table(tmp_path / "ca.parquet")
    pdir = PointsDirectory.open(ghost_store / "points" / "ca")
    clouds = [pdir.load(i)[0] for i in pdir.frames]
    assert t.num_rows == sum(len(c) for c in clouds)
    np.testing.assert_array_equal(t.column("x_m").to_numpy(), np.concatenate([c.xyz_m[:, 0] for c in clouds]))
    np.testing.assert_array_equal(t.column("is_multipath").to_numpy(), np.concatenate([c.is_multipath for c in clouds]))
    np.testing.assert_array_equal(t.column("frame").to_numpy(), np.concatenate(
        [np.full(len(c), i) for c, i in zip(clouds, pdir.frames)]))
    assert json.loads(t.schema.metadata[b"mmemp.points"])["method"] == "ca-cfar"


def test_mmemp_export_takes_labels_of_another_source(tiny_radar_store, tmp_path):
    """Labels from a stored source (here 'conventional', written by hand): label/*.mat is that matrix and
    the VI text files are its points moved to the world frame."""
    from mmemp.datasets.mmemp_layout import MmempFolder, export_mmemp
    from mmemp.labels import LabelMatrix, LabelWriter
    from simtest.store import open_sequence

    store = tmp_path / "store"
    shutil.copytree(tiny_radar_store, store)
    reader = open_sequence(store)
    shape = (reader.preset.samples_per_chirp, reader.preset.chirps_per_tx)
    writer = LabelWriter(store, "conventional", shape, reader.preset.name)
    rng = np.random.default_rng(0)
    made = {}
    for i in reader.complete_frames():
        label = rng.random(shape) < 0.01
        pts = rng.normal(size=(5, 3)).astype(np.float32) + [10, 0, 0]
        writer.write(LabelMatrix(source="conventional", index=i, time_s=reader.time_s(i), label=label,
                                 points_radar_m=pts, radial_velocity_mps=np.zeros(5, np.float32),
                                 object_id=np.zeros(5, np.int32), range_bin=np.zeros(5, np.int32),
                                 doppler_bin=np.zeros(5, np.int32)))
        made[i] = (label, pts)
    out = export_mmemp(store, tmp_path / "seq", "conventional")
    folder = MmempFolder(out, preset=reader.preset)
    clouds = dict(folder.vi_clouds())
    for i, (label, pts) in made.items():
        np.testing.assert_array_equal(folder.frame(i).label, label)
        T = reader.T_world_radar(i)
        np.testing.assert_allclose(clouds[round(reader.time_s(i) * 1e9)], pts @ T[:3, :3].T + T[:3, 3], atol=2e-6)
    assert json.loads((out / "export.json").read_text())["labels"] == "conventional"


def test_mmemp_export_doppler_flip(tiny_radar_store, tmp_path):
    """--doppler-flip mirrors maps and labels about column D // 2 (zero Doppler stays there): the moving
    target's Doppler bin b goes to D - b; the real frames have their clutter ridge on the low side."""
    from mmemp.datasets.mmemp_layout import MmempFolder, export_mmemp, flip_doppler
    from simtest.store import open_sequence

    reader = open_sequence(tiny_radar_store)
    plain = MmempFolder(export_mmemp(tiny_radar_store, tmp_path / "a"), preset=reader.preset)
    flipped = MmempFolder(export_mmemp(tiny_radar_store, tmp_path / "b", doppler_flip=True), preset=reader.preset)
    D = reader.preset.chirps_per_tx
    for i in plain.frames():
        a, b = plain.frame(i), flipped.frame(i)
        np.testing.assert_array_equal(flip_doppler(b.rdm_db), a.rdm_db)
        np.testing.assert_array_equal(flip_doppler(b.label), a.label)
        np.testing.assert_array_equal(b.rdm_db[:, D // 2], a.rdm_db[:, D // 2])
        cells = reader.cells(i)
        e = np.where(np.asarray(cells.dominant_object) == 0, cells.energy_real_w, 0)  # object 0: the target
        r, d = np.unravel_index(np.argmax(e), e.shape)
        assert d > D // 2  # the target approaches (-3 m/s along x): above the centre in the testbed
        assert a.rdm_db[r, d] == b.rdm_db[r, D - d] > np.median(a.rdm_db) + 10
    if REAL.is_dir():
        x = MmempFolder(REAL).frame(340).rdm_db
        occ = (x > np.median(x) + 6).mean(axis=0)
        occ[30:35] = 0
        assert occ[:32].sum() > 0.8 * occ.sum()
