"""Damaged stores are caught: by ``simtest verify`` (every problem one line, exit 2, no traceback)
and by the reader every ``mmemp`` command uses (one ``error:`` line naming the frame and array).

Each test damages a copy of the session's tiny two-frame store (``tiny_radar_store``) the way disks,
copies and hands do: truncated, deleted or flipped chunks, edited or malformed manifests, stray
files, broken ``zarr.json``, edited records, points directories without their store identity.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mmemp.cli import main as mmemp_main
from simtest.cli import main as simtest_main
from simtest.errors import StoreError
from simtest.store import open_sequence, verify_sequence


@pytest.fixture
def store(tiny_radar_store, tmp_path) -> Path:
    dst = tmp_path / "store"
    shutil.copytree(tiny_radar_store, dst)
    return dst


@pytest.fixture(scope="module")
def points(tiny_radar_store, tmp_path_factory) -> Path:
    """CA-CFAR points of the intact store (written outside it, so the store copies stay clean)."""
    out = tmp_path_factory.mktemp("points") / "ca"
    assert mmemp_main(["baseline", str(tiny_radar_store), "--method", "ca-cfar", "-q", "-o", str(out)]) == 0
    return out


def chunk(store: Path, array: str, frame: int) -> Path:
    """The chunk file of ``frame`` of a per-frame array (chunks are one frame each)."""
    files = [p for p in sorted((store / "data.zarr" / array / "c" / str(frame)).rglob("*")) if p.is_file()]
    assert len(files) == 1, files
    return files[0]


def verify_errors(store: Path, capsys) -> list[str]:
    """``simtest verify``: exit 2, every stderr line an ``error:`` line."""
    assert simtest_main(["verify", str(store)]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert lines and all(line.startswith("error: ") for line in lines), lines
    return lines


def one_error(argv: list[str], capsys) -> str:
    """An ``mmemp`` command that exits 2 with exactly one ``error:`` line on stderr."""
    assert mmemp_main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


def baseline(store: Path, tmp_path: Path, *flags: str) -> list[str]:
    return [*flags, "baseline", str(store), "--method", "ca-cfar", "-q", "-o", str(tmp_path / "pts")]


def rewrite_manifest(store: Path, doc) -> None:
    """Replace the manifest *and* its digest: a structurally bad manifest that the digest cannot catch."""
    data = doc.encode() if isinstance(doc, str) else json.dumps(doc).encode()
    (store / "manifest.json").write_bytes(data)
    (store / "manifest.sha256").write_text(f"{hashlib.sha256(data).hexdigest()}  manifest.json\n")


# -- the intact store ------------------------------------------------------------------------------


def test_intact_store_passes_and_records_hold_the_digests_of_what_was_written(tiny_radar_store, capsys):
    assert verify_sequence(tiny_radar_store) == []
    assert simtest_main(["verify", str(tiny_radar_store)]) == 0
    r = open_sequence(tiny_radar_store)
    rec = r.record(1)
    # naive twin of the writer's digests: hash each stored element, and all of them in record order
    joint = hashlib.sha256()
    for path in rec["arrays"] + rec["ragged"]:
        a = np.asarray(r.group[path][1] if path in rec["arrays"] else r.group[path][...])
        b = np.ascontiguousarray(a).tobytes()
        joint.update(b)
        assert rec["digests"][path] == hashlib.sha256(b).hexdigest()
    assert rec["digest"] == joint.hexdigest()
    side = (tiny_radar_store / "manifest.sha256").read_text().split()
    assert side == [hashlib.sha256((tiny_radar_store / "manifest.json").read_bytes()).hexdigest(), "manifest.json"]


# -- chunks ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("damage, array, frame", [
    ("truncate", "radar/rdm_db", 1),
    ("delete", "radar/rd_cube", 0),
    ("flip", "truth/cells/multipath_fraction", 1),
])
def test_damaged_chunk_is_named_by_verify_and_refused_by_mmemp(store, tmp_path, capsys, damage, array, frame):
    target = chunk(store, array, frame)
    data = bytearray(target.read_bytes())
    if damage == "truncate":
        target.write_bytes(bytes(data[: len(data) // 2]))
    elif damage == "delete":
        target.unlink()  # zarr then reads the fill value: only the digest tells
    else:
        data[len(data) // 2] ^= 0x5A
        target.write_bytes(bytes(data))
    lines = verify_errors(store, capsys)
    assert [line for line in lines if f"radar frame {frame}: array {array} " in line], lines
    assert len(lines) == 1, lines  # nothing else is reported
    err = one_error(baseline(store, tmp_path), capsys)
    assert f"radar frame {frame}: array {array} " in err
    assert not (tmp_path / "pts" / "points.json").exists() or not json.loads(
        (tmp_path / "pts" / "points.json").read_text())["complete"]


def test_altered_values_are_refused_unless_no_verify(store, tmp_path, capsys):
    """Valid Zarr data, other values (+1 dB on one frame): only the digest can tell."""
    import zarr

    arr = zarr.open_array(store / "data.zarr" / "radar" / "rdm_db", mode="r+")
    arr[1] = arr[1] + np.float32(1.0)
    assert "radar frame 1: array radar/rdm_db does not match its record's digest" in verify_errors(store, capsys)[0]
    r = open_sequence(store)
    r.rdm_db(0)  # the intact frame still reads
    with pytest.raises(StoreError, match="radar frame 1: array radar/rdm_db"):
        r.rdm_db(1)
    with pytest.raises(StoreError, match="radar frame 1: array radar/rdm_db"):
        r.array("radar/rdm_db")  # a whole-array read checks every complete frame
    assert "radar frame 1: array radar/rdm_db" in one_error(baseline(store, tmp_path), capsys)
    # --no-verify: the digests are skipped (the command computes on the altered data, as asked)
    # (the refused run left its partial output: --force replaces it)
    assert mmemp_main([*baseline(store, tmp_path, "--no-verify"), "--force"]) == 0
    assert json.loads((tmp_path / "pts" / "points.json").read_text())["complete"]
    assert np.array_equal(open_sequence(store, verify=False).rdm_db(1), arr[1])


def test_damaged_ragged_truth_and_whole_stream_are_named(store, capsys):
    import zarr

    zarr.open_array(store / "data.zarr" / "truth" / "paths" / "f000000" / "range_m", mode="r+")[0] = 1.0
    zarr.open_array(store / "data.zarr" / "truth" / "radar" / "T_world_ego", mode="r+")[0, 0, 3] = 5.0
    lines = verify_errors(store, capsys)
    assert any("radar frame 0: array truth/paths/f000000/range_m does not match" in line for line in lines), lines
    assert any("stream truth: array truth/radar/T_world_ego does not match" in line for line in lines), lines
    r = open_sequence(store)
    with pytest.raises(StoreError, match="truth/paths/f000000/range_m"):
        r.paths(0)
    with pytest.raises(StoreError, match="truth/radar/T_world_ego"):
        r.truth("radar")
    r.paths(1)


# -- zarr.json -------------------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["radar/rdm_db", ""])
def test_broken_zarr_json(store, tmp_path, capsys, where):
    (store / "data.zarr" / where / "zarr.json").write_text('{"zarr_format": 3, "node_type": ')
    lines = verify_errors(store, capsys)
    err = one_error(baseline(store, tmp_path), capsys)
    if where:
        assert len(lines) == 2 and all("array radar/rdm_db has damaged metadata" in line for line in lines), lines
        assert "radar frame 0: array radar/rdm_db has damaged metadata" in err
    else:
        assert lines == [line for line in lines if "data.zarr: cannot open" in line] and len(lines) == 1
        assert "data.zarr: cannot open" in err


# -- manifest --------------------------------------------------------------------------------------


@pytest.mark.parametrize("edit", ["n_frames", "preset", "mount", "scene_sha256"])
def test_edited_manifest_is_caught_by_its_digest(store, tiny_radar_store, tmp_path, capsys, edit):
    doc = json.loads((store / "manifest.json").read_text())
    if edit == "n_frames":
        doc["n_frames"] = doc["streams"]["radar"] = 1
    elif edit == "preset":
        doc["preset"]["fc_hz"] *= 1.01
    elif edit == "mount":
        doc["T_ego_radar"][0][3] = 0.5
    else:
        doc["scene_sha256"] = "0" * 64
    (store / "manifest.json").write_text(json.dumps(doc, indent=1, sort_keys=True))
    lines = verify_errors(store, capsys)
    assert len(lines) == 1 and "manifest.json: does not match its digest in manifest.sha256" in lines[0]
    assert "manifest.json: does not match its digest" in one_error(baseline(store, tmp_path), capsys)
    # nor can a resume launder the edit into a fresh digest
    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene

    with pytest.raises(StoreError, match="does not match its digest"):
        simulate_radar(load_scene(tiny_radar_store.parent / "scene.toml"), store, resume=True, progress=False)


def test_missing_or_damaged_digest_sidecar(store, capsys):
    (store / "manifest.sha256").write_text("not a digest\n")
    assert "manifest.sha256: damaged" in verify_errors(store, capsys)[0]
    (store / "manifest.sha256").unlink()
    assert "manifest.sha256: missing" in verify_errors(store, capsys)[0]


@pytest.mark.parametrize("doc, key", [
    ("[]", "a JSON list, not an object"),
    ("{not json", "not JSON"),
    ({"format": "simtest-sequence"}, "[format_version]"),
    ("n_frames=two", "[n_frames] expected a frame count"),
    ("no_preset", "[preset] missing"),
    ("preset_type", "[preset.fc_hz] expected a number"),
    ("preset_unknown", "[preset.chrips] unknown preset field"),
    ("streams", "[streams] expected an object"),
    ("mount", "[T_ego_radar] expected a 4x4 matrix"),
    ("objects", "[objects] expected a list of object names"),
])
def test_malformed_manifest_is_one_line(store, tiny_radar_store, tmp_path, capsys, doc, key):
    good = json.loads((tiny_radar_store / "manifest.json").read_text())
    if isinstance(doc, str) and not doc.startswith(("[", "{")):
        m = json.loads(json.dumps(good))
        if doc == "n_frames=two":
            m["n_frames"] = "two"
        elif doc == "no_preset":
            del m["preset"]
        elif doc == "preset_type":
            m["preset"]["fc_hz"] = "77 GHz"
        elif doc == "preset_unknown":
            m["preset"]["chrips"] = 64
        elif doc == "streams":
            m["streams"] = [2]
        elif doc == "mount":
            m["T_ego_radar"] = [[1, 0, 0], [0, 1, 0]]
        else:
            m["objects"] = "target"
        doc = m
    elif isinstance(doc, dict):
        doc = {**doc, "format_version": 99}
    rewrite_manifest(store, doc)
    lines = verify_errors(store, capsys)
    assert len(lines) == 1 and key in lines[0] and "manifest.json" in lines[0], lines
    assert key in one_error(baseline(store, tmp_path), capsys)


def test_interrupted_manifest_write_resumes(store, tiny_radar_store, capsys):
    """A kill between the manifest's rename and its sidecar's: readers refuse, --resume repairs."""
    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene

    doc = json.loads((store / "manifest.json").read_text())
    doc["frames_complete"]["radar"] = 1
    data = json.dumps(doc, indent=1, sort_keys=True).encode()
    (store / "manifest.sha256.tmp").write_text(f"{hashlib.sha256(data).hexdigest()}  manifest.json\n")
    (store / "manifest.json").write_bytes(data)
    assert "write was interrupted" in verify_errors(store, capsys)[0]
    simulate_radar(load_scene(tiny_radar_store.parent / "scene.toml"), store, resume=True, progress=False)
    assert verify_sequence(store) == [] and not (store / "manifest.sha256.tmp").exists()


# -- records and stray files -----------------------------------------------------------------------


def test_stray_files_are_listed(store, tmp_path, capsys):
    (store / "frames" / "radar" / "notes.txt").write_text("hi")
    (store / "frames" / "radar" / "000007.json").write_text("{}")
    (store / "frames" / "camera").mkdir()
    (store / "frames" / "imu.json").write_text("{}")
    lines = verify_errors(store, capsys)
    for name in ("radar/notes.txt", "radar/000007.json", "frames/camera", "frames/imu.json"):
        assert sum(name in line and "stray" in line for line in lines) == 1, (name, lines)
    assert len(lines) == 4
    # the reader reads records only: harmless strays change no data, the store still computes
    assert open_sequence(store).complete_frames() == [0, 1]
    assert mmemp_main(baseline(store, tmp_path)) == 0


@pytest.mark.parametrize("edit, says", [
    ("copy", "[index] is 0, expected 1"),
    ("drop", "[digests] does not list exactly the record's arrays"),
    ("unlisted", "array radar/rdm_db is not in its record"),
    ("garbage", "damaged record of radar frame 1"),
])
def test_edited_record_is_refused(store, tmp_path, capsys, edit, says):
    rec_path = store / "frames" / "radar" / "000001.json"
    rec = json.loads(rec_path.read_text())
    if edit == "copy":
        shutil.copy(store / "frames" / "radar" / "000000.json", rec_path)
    elif edit == "drop":
        rec["arrays"].remove("radar/rdm_db")
        rec_path.write_text(json.dumps(rec))
    elif edit == "unlisted":
        rec["arrays"].remove("radar/rdm_db")
        del rec["digests"]["radar/rdm_db"]
        rec_path.write_text(json.dumps(rec))
    else:
        rec_path.write_text(rec_path.read_text()[:40])
    lines = verify_errors(store, capsys)
    assert any(says in line for line in lines), lines
    err = one_error(baseline(store, tmp_path), capsys)
    assert says in err and ("frame 1" in err or "000001.json" in err)


# -- points directories ----------------------------------------------------------------------------


@pytest.mark.parametrize("edit, says", [
    ("no_store", "[store] missing"),
    ("seed", "points were made from another sequence (seed"),
    ("frames_all", '[frames] expected a list of frame entries'),
    ("index_str", "[frames[0].index] expected a radar frame index"),
    ("file", "[frames[1].file] expected the file name 000001.npz"),
])
def test_points_json_without_identity_or_with_wrong_types(tiny_radar_store, points, tmp_path, capsys, edit, says):
    pdir = tmp_path / "p"
    shutil.copytree(points, pdir)
    doc = json.loads((pdir / "points.json").read_text())
    if edit == "no_store":
        del doc["store"]
    elif edit == "seed":
        doc["store"]["seed"] += 1
    elif edit == "frames_all":
        doc["frames"] = "all"
    elif edit == "index_str":
        doc["frames"][0]["index"] = "0"
    else:
        doc["frames"][1]["file"] = "../../elsewhere.npz"
    (pdir / "points.json").write_text(json.dumps(doc))
    err = one_error(["evaluate", str(tiny_radar_store), "--points", str(pdir), "-q"], capsys)
    assert says in err and str(pdir) in err


def test_command_lines_print_one_line_per_problem_and_no_traceback(store, tmp_path):
    """The installed entry points, as a user runs them, on a truncated chunk and a stray file."""
    import subprocess
    import sys

    target = chunk(store, "radar/rd_cube", 1)
    target.write_bytes(target.read_bytes()[:64])
    (store / "frames" / "radar" / "copy of 000000.json").write_text("{}")
    bindir = Path(sys.executable).parent
    v = subprocess.run([bindir / "simtest", "verify", str(store)], capture_output=True, text=True)
    assert v.returncode == 2 and "Traceback" not in v.stderr
    lines = v.stderr.splitlines()
    assert len(lines) == 2 and all(line.startswith("error: ") for line in lines), lines
    assert "stray file" in lines[0] and "radar frame 1: array radar/rd_cube is unreadable" in lines[1]
    m = subprocess.run([bindir / "mmemp", "baseline", str(store), "--method", "ca-cfar", "-q", "-o",
                        str(tmp_path / "pts")], capture_output=True, text=True)
    assert m.returncode == 2 and m.stderr.count("\n") == 1, m.stderr
    assert "radar frame 1: array radar/rd_cube is unreadable" in m.stderr
