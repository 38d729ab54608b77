"""Hostile inputs that used to get through: each is one ``error:`` line (exit 2, no traceback) naming the file,
the key and the fix, or, for a legal oddity, one ``warning:`` line.

Campaign files (a base scene that is no scene, repeated base names, a split seed no sequence has), scene files
(a zero scatterer cell, a solver that traces nothing, a pedestrian given a material), mmEMP's released layout
(a damaged ``.mat``), maps of absurd values, points of another store, and stores with stray or damaged parts
that ``simtest verify`` must list.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import TINY_OBJECTS, scene_toml

from simtest.cli import main as simtest_main

ROOT = Path(__file__).resolve().parents[1]
CORNER = ROOT / "scenes" / "corner_reflector.toml"


def one_error(main, argv: list[str], capsys) -> str:
    """``main(argv)`` exits 2 with exactly one ``error:`` line on stderr (and no traceback)."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


# -- campaigns ------------------------------------------------------------------------------------------------

def _campaign(tmp_path: Path, bases: str, body: str = "") -> Path:
    p = tmp_path / "c.toml"
    p.write_text(f'[campaign]\nname = "t"\nseed = 5\nframes = 1\n\n{bases}\n{body}\n')
    return p


@pytest.mark.parametrize("content, needle", [
    ("root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1::/usr/sbin:/usr/sbin/nologin\n", "invalid TOML"),
    ("# Notes\n\nSome *Markdown* text, not a scene.\n", "invalid TOML"),
    ('[campaign]\nname = "other"\n', "is not a scene file: it has no [scene], [frames] or [radar] table"),
    (b"\xff\xfe\x00binary", "not UTF-8"),
])
def test_a_base_scene_that_is_not_a_scene_file_is_one_line(tmp_path, capsys, content, needle):
    base = tmp_path / "base.md"
    base.write_bytes(content if isinstance(content, bytes) else content.encode())
    camp = _campaign(tmp_path, f'[[base]]\nscene = "{base.name}"\n', "[grid]\nseed = [1, 2]")
    for extra in (["--dry-run"], ["--workers", "1", "-q"]):
        err = one_error(simtest_main, ["campaign", str(camp), "-o", str(tmp_path / "o"), *extra], capsys)
        assert f"{camp}: [base[0].scene]" in err and needle in err and "give a scene file" in err, err
    assert not (tmp_path / "o").exists()  # refused before anything is written


@pytest.mark.parametrize("bases", [
    f'[[base]]\nscene = "{CORNER}"\nname = "a"\n\n[[base]]\nscene = "{CORNER}"\nname = "a"\n',
    f'[[base]]\nscene = "{CORNER}"\n\n[[base]]\nscene = "{CORNER}"\n',  # both named after the file
])
def test_two_bases_of_one_name_are_one_line(tmp_path, capsys, bases):
    camp = _campaign(tmp_path, bases)
    err = one_error(simtest_main, ["campaign", str(camp), "-o", str(tmp_path / "o"), "--dry-run"], capsys)
    assert "[base[1].name]" in err and "is used twice" in err, err


def test_a_split_seed_no_sequence_has_is_refused_naming_split_and_seed(tmp_path, capsys):
    bases = f'[[base]]\nscene = "{CORNER}"\nname = "corner"\n'
    camp = _campaign(tmp_path, bases, '[grid]\nseed = [1, 2]\n\n[split]\nby = "seed"\nvalidation = [2]\ntest = [5]')
    err = one_error(simtest_main, ["campaign", str(camp), "-o", str(tmp_path / "o"), "--dry-run"], capsys)
    assert "[split.test] seed 5 is the seed of no sequence (seeds: 1, 2;" in err, err
    # the seeds the grid has are accepted, and split as asked
    camp.write_text(camp.read_text().replace("test = [5]", "test = [1]"))
    assert simtest_main(["campaign", str(camp), "-o", str(tmp_path / "o"), "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()[1:-1]  # the table's rows, without its header and count line
    assert sorted(line.split()[1] for line in out) == ["test", "validation"]


# -- scene files ----------------------------------------------------------------------------------------------

POINT_ONLY = [TINY_OBJECTS[0]]


@pytest.mark.parametrize("cell, ok", [(0.0, False), (1e-300, False), (0.0005, False), (0.001, True), (0.2, True)])
def test_scatterer_cell_must_be_a_positive_size(tmp_path, capsys, cell, ok):
    scene = tmp_path / "s.toml"
    scene.write_text(scene_toml(TINY_OBJECTS, solver={"scatterer_cell_m": cell}))
    if ok:
        assert simtest_main(["check", str(scene)]) == 0
        capsys.readouterr()
        return
    err = one_error(simtest_main, ["check", str(scene)], capsys)
    assert err.startswith(f"error: {scene}: [solver.scatterer_cell_m] must be >= 0.001 m, got "), err


def test_a_solver_that_follows_no_reflection_is_refused_where_meshes_would_return_nothing(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(scene_toml(TINY_OBJECTS, solver={"specular": False, "diffuse": False}))
    err = one_error(simtest_main, ["check", str(scene)], capsys)
    assert f"{scene}: [solver.diffuse] specular = false with diffuse = false" in err and "'floor'" in err, err
    assert "set specular or diffuse to true" in err
    for solver in ({"specular": False}, {"diffuse": False}):  # one of the two is a legal choice
        scene.write_text(scene_toml(TINY_OBJECTS, solver=solver))
        assert simtest_main(["check", str(scene)]) == 0
    # point targets alone return by their direct path whatever the two flags say
    scene.write_text(scene_toml(POINT_ONLY, solver={"specular": False, "diffuse": False}))
    assert simtest_main(["check", str(scene)]) == 0
    capsys.readouterr()


def _with_pedestrian(extra: str) -> str:
    return (scene_toml(TINY_OBJECTS) + '\n[[actors]]\nname = "walker"\nkind = "pedestrian"\n'
            f"waypoints_xy_m = [[8.0, -3.0], [8.0, 3.0]]\nspeeds_mps = 1.4\n{extra}")


@pytest.mark.parametrize("extra, warned", [
    ('material = "glass"\n', "material = 'glass'"),
    ("scattering_coefficient = 0.9\n", "scattering_coefficient = 0.9"),
    ('material = "metal"\nscattering_coefficient = 0.5\n', "material = 'metal', scattering_coefficient = 0.5"),
    ("", None),
])
def test_a_pedestrian_given_a_material_is_one_warning_line(tmp_path, capsys, extra, warned):
    scene = tmp_path / "s.toml"
    scene.write_text(_with_pedestrian(extra))
    assert simtest_main(["check", str(scene)]) == 0  # legal: the scene loads
    err = capsys.readouterr().err
    if warned is None:
        assert "pedestrian" not in err, err
        return
    lines = [line for line in err.splitlines() if "pedestrian" in line]
    assert len(lines) == 1 and lines[0].startswith(f"warning: {scene}: [actors[0]] pedestrian 'walker': "), err
    assert warned in lines[0] and "point scatterer of its rcs_m2" in lines[0]


def test_a_car_keeps_its_material_without_a_warning(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(_with_pedestrian("").replace('kind = "pedestrian"', 'kind = "car"') + 'material = "glass"\n')
    assert simtest_main(["check", str(scene)]) == 0
    assert "not used" not in capsys.readouterr().err


# -- mmEMP's released layout and maps of absurd values ----------------------------------------------------------

def _mmemp_folder(root: Path, maps: dict[int, object]) -> Path:
    """A folder of mmEMP's layout: ``data/NNNNN.mat`` of each map (bytes: written as they are) and its labels."""
    import numpy as np
    import scipy.io

    (root / "data").mkdir(parents=True)
    (root / "label").mkdir()
    for i, m in maps.items():
        name = f"{i:05d}.mat"
        if isinstance(m, bytes):
            (root / "data" / name).write_bytes(m)
            continue
        scipy.io.savemat(root / "data" / name, {"DopplerFFTOutinte": m}, do_compression=True)
        scipy.io.savemat(root / "label" / name, {"binary_matrix": (np.asarray(m) > 100).astype(np.int64)})
    return root


def _map(value: float | None = None):
    import numpy as np

    rng = np.random.default_rng(3)
    m = 92.0 + 3.0 * rng.standard_normal((256, 64))
    m[40:44, 10:12] = 125.0
    if value is not None:
        m[7, 9] = value
    return m


def _compressed_mat() -> bytes:
    import io

    import scipy.io

    buf = io.BytesIO()
    scipy.io.savemat(buf, {"DopplerFFTOutinte": _map()}, do_compression=True)
    return buf.getvalue()


@pytest.mark.parametrize("content", [
    b"",                                              # zero bytes
    b"# a text file\nnot MATLAB at all\n",           # text
    b"root:x:0:0:root:/root:/bin/bash\n" * 8,         # another text
    "truncated",                                      # a real file cut short
    "flipped",                                        # a real file with damaged compressed bytes
])
def test_a_damaged_mat_file_of_the_mmemp_layout_is_one_line(tmp_path, capsys, content):
    from mmemp.cli import main as mmemp_main
    from mmemp.datasets import open_folder
    from mmemp.datasets.base import DatasetError

    if content == "truncated":
        content = _compressed_mat()[:300]
    elif content == "flipped":
        raw = bytearray(_compressed_mat())
        raw[200:210] = bytes(10)
        content = bytes(raw)
    folder = _mmemp_folder(tmp_path / "seq", {1: content, 2: _map()})
    bad = folder / "data" / "00001.mat"
    with pytest.raises(DatasetError, match=f"^{bad}: not a readable MATLAB v5 file"):
        open_folder(folder).frame(1)
    assert open_folder(folder).frame(2).rdm_db.shape == (256, 64)  # the intact frame reads
    err = one_error(mmemp_main, ["enhance", str(folder), "-q", "-o", str(tmp_path / "cells")], capsys)
    assert err.startswith(f"error: {bad}: not a readable MATLAB v5 file") and "re-export it" in err, err


@pytest.mark.parametrize("value", [1e308, -1e308, 5000.0, float("inf"), float("nan")])
def test_a_map_of_absurd_values_is_refused_naming_file_and_frame(tmp_path, capsys, value):
    from mmemp.cli import main as mmemp_main

    folder = _mmemp_folder(tmp_path / "seq", {1: _map(), 2: _map(value)})
    err = one_error(mmemp_main, ["enhance", str(folder), "-q", "-o", str(tmp_path / "cells")], capsys)
    assert err.startswith(f"error: {folder / 'data' / '00002.mat'}: [DopplerFFTOutinte] frame 2 holds "), err
    assert ("NaN or infinite" in err) if abs(value) == float("inf") or value != value else "outside" in err


def test_maps_in_the_range_of_recorded_and_simulated_data_are_read(tmp_path):
    from mmemp.datasets import open_folder

    folder = _mmemp_folder(tmp_path / "seq", {1: _map(-3076.5), 2: _map(999.0)})  # an empty cell; a hot one
    assert [open_folder(folder).frame(i).rdm_db[7, 9] for i in (1, 2)] == [-3076.5, 999.0]


def _store_with(tiny_radar_store: Path, tmp_path: Path, frame: int, value: float) -> Path:
    """A copy of the tiny store whose ``rdm_db`` of ``frame`` holds ``value`` in one cell, with records to match
    (a store written by other code: digests alone cannot catch it)."""
    import hashlib
    import json
    import shutil

    import numpy as np
    import zarr

    store = tmp_path / "store"
    shutil.copytree(tiny_radar_store, store)
    arr = zarr.open_array(store / "data.zarr" / "radar" / "rdm_db", mode="r+")
    row = np.asarray(arr[frame])
    row[3, 5] = value
    arr[frame] = row
    rec_path = store / "frames" / "radar" / f"{frame:06d}.json"
    rec = json.loads(rec_path.read_text())
    group = zarr.open_group(store / "data.zarr", mode="r")
    joint = hashlib.sha256()
    for path in rec["arrays"] + rec["ragged"]:
        b = np.ascontiguousarray(np.asarray(group[path][frame] if path in rec["arrays"] else group[path][...]))
        joint.update(b.tobytes())
        rec["digests"][path] = hashlib.sha256(b.tobytes()).hexdigest()
    rec["digest"] = joint.hexdigest()
    rec_path.write_text(json.dumps(rec))
    return store


@pytest.mark.parametrize("value", [3e38, -3e38, 2000.0])
def test_a_store_map_of_absurd_values_is_refused_by_the_methods(tiny_radar_store, tmp_path, capsys, value):
    from mmemp.cli import main as mmemp_main

    store = _store_with(tiny_radar_store, tmp_path, 1, value)
    for argv in (["baseline", str(store), "--method", "ca-cfar", "-q", "-o", str(tmp_path / "pts")],
                 ["enhance", str(store), "-q", "-o", str(tmp_path / "gen")]):
        err = one_error(mmemp_main, argv, capsys)
        assert f"{store}: radar frame 1: array radar/rdm_db holds " in err and "outside -3100 to 1000 dB" in err, err


# -- points of another store ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ca_points(tiny_radar_store, tmp_path_factory) -> Path:
    """CA-CFAR points of the intact tiny store, written outside it."""
    from mmemp.cli import main as mmemp_main

    out = tmp_path_factory.mktemp("hostile_points") / "ca"
    assert mmemp_main(["baseline", str(tiny_radar_store), "--method", "ca-cfar", "-q", "-o", str(out)]) == 0
    return out


def _points_claiming(points: Path, dst: Path, **store) -> Path:
    import json
    import shutil

    shutil.copytree(points, dst)
    doc = json.loads((dst / "points.json").read_text())
    doc["store"].update(store)
    for key in [k for k, v in store.items() if v is None]:
        del doc["store"][key]
    (dst / "points.json").write_text(json.dumps(doc))
    return dst


def test_points_record_the_identity_of_their_sequence(tiny_radar_store, ca_points):
    import json

    ident = json.loads((ca_points / "points.json").read_text())["store"]
    manifest = json.loads((tiny_radar_store / "manifest.json").read_text())
    assert {k: ident[k] for k in ("scene_sha256", "seed", "n_frames", "scene", "preset")} == {
        "scene_sha256": manifest["scene_sha256"], "seed": manifest["seed"], "n_frames": 2, "scene": "test",
        "preset": manifest["preset"]["name"]}


@pytest.mark.parametrize("claim, says", [
    ({"n_frames": 3}, "[store.n_frames] points were made from another sequence (n_frames 3, "),
    ({"scene": "other_scene"}, "[store.scene] points were made from another sequence (scene other_scene, "),
    ({"preset": "cascade"}, "[store.preset] points were made from another sequence (preset cascade, "),
    ({"scene_sha256": "ab" * 32}, "[store.scene_sha256] points were made from another sequence"),
])
def test_points_naming_another_store_are_refused_by_evaluate_and_refine(tiny_radar_store, ca_points, tmp_path,
                                                                          capsys, claim, says):
    from mmemp.cli import main as mmemp_main

    pdir = _points_claiming(ca_points, tmp_path / "p", **claim)
    err = one_error(mmemp_main, ["evaluate", str(tiny_radar_store), "--points", str(pdir), "-q"], capsys)
    assert err.startswith(f"error: {pdir / 'points.json'}: ") and says in err and str(tiny_radar_store) in err, err
    assert not (pdir / "metrics.json").exists()
    err = one_error(mmemp_main, ["refine", str(tiny_radar_store), "--points", str(pdir), "--rule", "percentile",
                                 "-o", str(tmp_path / "r")], capsys)
    assert says in err, err
    assert not (tmp_path / "r" / "points.json").exists()


@pytest.mark.parametrize("claim", [
    {"path": "/elsewhere/store"},       # the store was moved or copied: the same sequence
    {"scene": None, "preset": None},    # written before the names were recorded: compared on what it has
])
def test_points_of_the_same_sequence_are_still_scored(tiny_radar_store, ca_points, tmp_path, capsys, claim):
    from mmemp.cli import main as mmemp_main

    pdir = _points_claiming(ca_points, tmp_path / "p", **claim)
    assert mmemp_main(["evaluate", str(tiny_radar_store), "--points", str(pdir), "-q"]) == 0
    assert (pdir / "metrics.json").is_file()
    capsys.readouterr()


@pytest.mark.parametrize("claim, says", [
    ({"n_frames": "2"}, "[store.n_frames] expected the store's radar frame count"),
    ({"preset": 7}, "[store.preset] expected the store's preset name"),
])
def test_points_identity_of_the_wrong_type_is_one_line(tiny_radar_store, ca_points, tmp_path, capsys, claim, says):
    from mmemp.cli import main as mmemp_main

    pdir = _points_claiming(ca_points, tmp_path / "p", **claim)
    err = one_error(mmemp_main, ["evaluate", str(tiny_radar_store), "--points", str(pdir), "-q"], capsys)
    assert says in err, err


# -- simtest verify ---------------------------------------------------------------------------------------------

@pytest.fixture
def store(tiny_radar_store, tmp_path) -> Path:
    import shutil

    dst = tmp_path / "store"
    shutil.copytree(tiny_radar_store, dst)
    return dst


def verify_lines(store: Path, capsys) -> list[str]:
    """``simtest verify``: exit 2, every stderr line an ``error:`` line."""
    assert simtest_main(["verify", str(store)]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert lines and all(line.startswith("error: ") for line in lines), lines
    return lines


def test_a_zeroed_combined_digest_of_a_record_is_listed(store, capsys):
    import json

    for rec_path in (store / "frames" / "radar" / "000001.json", store / "frames" / "truth.json"):
        rec = json.loads(rec_path.read_text())
        rec["digest"] = "0" * 64
        rec_path.write_text(json.dumps(rec))
    lines = verify_lines(store, capsys)
    assert len(lines) == 2, lines
    assert "frames/radar/000001.json: radar frame 1: [digest] does not match its arrays" in lines[0]
    assert "frames/truth.json: stream truth: [digest] does not match its arrays" in lines[1]


def test_stray_entries_of_the_store_root_are_listed_and_its_outputs_accepted(store, tmp_path, capsys):
    from mmemp.cli import main as mmemp_main

    # what the commands write into a store by default, and a points directory written there with -o
    assert mmemp_main(["baseline", str(store), "--method", "ca-cfar", "-q"]) == 0
    assert mmemp_main(["baseline", str(store), "--method", "ca-cfar", "-q", "-o", str(store / "my_points")]) == 0
    assert simtest_main(["preview", str(store)]) == 0
    (store / "report").mkdir()
    (store / "report" / "README.md").write_text("# report\n")
    (store / "test.mcap").write_bytes(b"\x89MCAP0\r\n")
    assert simtest_main(["verify", str(store)]) == 0, capsys.readouterr().err
    assert capsys.readouterr().out.strip().endswith(": ok")
    (store / "README.txt").write_text("notes\n")
    (store / "old_copy").mkdir()
    (store / "old_copy" / "x.bin").write_bytes(b"x")
    (store / "manifest.json.tmp").write_text("{}")
    lines = verify_lines(store, capsys)
    assert len(lines) == 3, lines
    assert any(f"{store / 'README.txt'}: stray file" in line for line in lines), lines
    assert any(f"{store / 'old_copy'}: stray directory" in line for line in lines), lines
    assert any(f"{store / 'manifest.json.tmp'}: left by an interrupted write" in line for line in lines), lines


@pytest.mark.parametrize("name, says", [
    ("c/7/0/0", "not one of its chunks"),       # a chunk of a frame the array does not have
    ("c/0/1/0", "not one of its chunks"),       # outside the grid on the range axis
    ("c/2", "not one of its chunks"),           # a chunk key of the wrong rank
    ("c/0/0x", "not one of its chunks"),
    ("notes.txt", "not one of its chunks"),
])
def test_a_stray_chunk_inside_an_array_is_listed(store, capsys, name, says):
    stray = store / "data.zarr" / "radar" / "rdm_db" / name
    stray.parent.mkdir(parents=True, exist_ok=True)
    stray.write_bytes(b"\x00" * 16)
    lines = verify_lines(store, capsys)
    assert len(lines) == 1 and f"{stray}: stray file in array radar/rdm_db ({says})" in lines[0], lines


@pytest.mark.parametrize("where, body, says", [
    ("radar/junk", '{"zarr_format": 3, "node_type": ', "stray array or group, with a damaged zarr.json"),
    ("truth/extra", None, "stray array (in no record of the store)"),
    ("imu_old", '{"zarr_format": 3, "node_type": "group", "attributes": {}}', "stray group"),
    ("radar/empty_dir", "", "stray directory in data.zarr (no zarr.json"),
])
def test_a_stray_array_folder_in_data_zarr_is_listed(store, capsys, where, body, says):
    import shutil

    target = store / "data.zarr" / where
    if body is None:  # a valid array, copied from the store under another name
        shutil.copytree(store / "data.zarr" / "truth" / "cells" / "energy_real_w", target)
    elif body == "":
        target.mkdir()
    else:
        target.mkdir()
        (target / "zarr.json").write_text(body)
    lines = verify_lines(store, capsys)
    assert len(lines) == 1 and lines[0].startswith(f"error: {target}: {says}"), lines


def test_verify_lists_every_problem_of_a_store_at_once(store, capsys):
    import json

    (store / "README.txt").write_text("notes\n")
    (store / "data.zarr" / "radar" / "rdm_db" / "c" / "9").mkdir()
    (store / "data.zarr" / "radar" / "rdm_db" / "c" / "9" / "0").write_bytes(b"")
    (store / "data.zarr" / "radar" / "junk").mkdir()
    (store / "data.zarr" / "radar" / "junk" / "zarr.json").write_text("{")
    rec_path = store / "frames" / "radar" / "000000.json"
    rec = json.loads(rec_path.read_text())
    rec["digest"] = "0" * 64
    rec_path.write_text(json.dumps(rec))
    lines = verify_lines(store, capsys)
    assert len(lines) == 4, lines
    for needle in ("README.txt: stray file", "rdm_db/c/9/0: stray file in array", "junk: stray array or group",
                   "000000.json: radar frame 0: [digest] does not match"):
        assert sum(needle in line for line in lines) == 1, (needle, lines)


def test_verify_names_a_store_map_of_absurd_values(tiny_radar_store, tmp_path, capsys):
    store = _store_with(tiny_radar_store, tmp_path, 0, 3e38)
    lines = verify_lines(store, capsys)
    assert len(lines) == 1 and "radar frame 0: array radar/rdm_db holds " in lines[0], lines
