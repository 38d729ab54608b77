"""Opt-in store options of a scene's ``[store]`` table: ``rd_cube = "cells"`` keeps only the RD cube's strong cells."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import TINY_OBJECTS, scene_toml

from simtest.cli import main
from simtest.errors import ScenarioError, StoreError
from simtest.pipeline import simulate_radar
from simtest.scenario import CubeMode, load_scene
from simtest.store import open_sequence, verify_sequence
from simtest.store.zarr_store import cube_from_cells, kept_cells

FRAMES = {"count": 2, "period_s": 0.1}


def _scene(tmp_path, name: str, store: str = "") -> object:
    path = tmp_path / f"{name}.toml"
    path.write_text(scene_toml(TINY_OBJECTS, frames=FRAMES) + store)
    return load_scene(path)


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("cube_cells")
    full = simulate_radar(_scene(root, "full"), root / "full", progress=False)
    cells = simulate_radar(_scene(root, "cells", '\n[store]\nrd_cube = "cells"\n'), root / "cells", progress=False)
    return full, cells


def test_default_scene_has_no_store_entry(stores):
    full, _ = stores
    assert "store" not in json.loads((full / "manifest.json").read_text())
    r = open_sequence(full)
    assert r.cube_mode == "full" and r.has("radar/rd_cube") and not r.has("radar/cube_cells")


def test_cells_store_keeps_the_rule_and_the_rdm(stores):
    full, cells = stores
    a, b = open_sequence(full), open_sequence(cells)
    assert b.cube_mode == "cells" and b.cube_keep_db == 3.0 and not b.has("radar/rd_cube")
    for i in range(FRAMES["count"]):
        rdm = a.rdm_db(i)
        assert np.array_equal(rdm, b.rdm_db(i))  # bit for bit
        # the rule, written out naively: every cell above the frame's median + 3 dB, none other
        med = np.median(rdm.astype(np.float64))
        want = [r * rdm.shape[1] + d for r in range(rdm.shape[0]) for d in range(rdm.shape[1])
                if float(rdm[r, d]) > med + 3.0]
        idx, values = b.cube_cells(i)
        assert idx.dtype == np.int32 and idx.tolist() == want
        assert 0 < len(idx) < rdm.size // 2  # a median rule keeps fewer than half the cells
        dense, kept = a.rd_cube(i), b.rd_cube(i)
        assert kept.dtype == np.complex64 and kept.shape == dense.shape
        mask = np.zeros(rdm.size, bool)
        mask[idx] = True
        mask = mask.reshape(rdm.shape)
        assert np.array_equal(kept[:, mask], dense[:, mask])  # the kept cells exactly
        assert not np.any(kept[:, ~mask])  # zero elsewhere
        assert values.shape == (len(idx), dense.shape[0])
        # the strongest cell is kept and its channel vector is the full store's
        r, d = np.unravel_index(np.argmax(rdm), rdm.shape)
        assert np.array_equal(b.cube_cell(i, r, d), dense[:, r, d])
        # the RDM is the channel power sum of the kept cells (dBW), within float32 rounding
        p = np.sum(np.abs(values.astype(np.complex128)) ** 2, axis=1)
        assert np.allclose(10 * np.log10(p), rdm.ravel()[idx], atol=1e-3)
        weak = np.unravel_index(np.argmin(rdm), rdm.shape)
        with pytest.raises(StoreError, match="is not kept"):
            b.cube_cell(i, *weak)
    # the truth and the paths are the same arrays; the records differ only by the cube
    ra, rb = a.record(0), b.record(0)
    for path in ra["digests"]:
        if path != "radar/rd_cube":
            assert ra["digests"][path] == rb["digests"][path]
    assert {p for p in rb["ragged"] if "cube_cells" in p} == {"radar/cube_cells/f000000/index",
                                                             "radar/cube_cells/f000000/values"}
    assert a.record(None, "truth")["digest"] == b.record(None, "truth")["digest"]


def test_cells_store_verifies_and_catches_damage(stores, tmp_path):
    import shutil

    _, cells = stores
    assert verify_sequence(cells) == [] and main(["verify", str(cells)]) == 0
    copy = tmp_path / "copy"
    shutil.copytree(cells, copy)
    target = next(p for p in sorted((copy / "data.zarr/radar/cube_cells/f000001/values").rglob("*"))
                  if p.is_file() and p.name != "zarr.json")
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0xFF
    target.write_bytes(bytes(data))
    problems = verify_sequence(copy)
    assert problems and "radar frame 1" in problems[0] and "cube_cells" in problems[0]
    with pytest.raises(StoreError, match="radar frame 1"):
        open_sequence(copy).rd_cube(1)


def test_cells_store_kill_and_resume(stores, tmp_path):
    _, cells = stores
    sc = _scene(tmp_path, "cells", '\n[store]\nrd_cube = "cells"\n')
    part = simulate_radar(sc, tmp_path / "part", progress=False)
    (part / "frames" / "radar" / "000001.json").unlink()
    assert "1 of 2 frames incomplete" in verify_sequence(part)[0]
    simulate_radar(sc, part, resume=True, progress=False)
    assert verify_sequence(part) == []
    a, b = open_sequence(cells), open_sequence(part)
    for i in range(2):
        assert a.record(i)["digest"] == b.record(i)["digest"]
        assert np.array_equal(a.rd_cube(i), b.rd_cube(i))


def test_kept_cells_and_dense_round_trip():
    rng = np.random.default_rng(0)
    rdm = rng.normal(0, 3, (8, 4)).astype(np.float32)
    idx = kept_cells(rdm, 2.0)
    assert np.array_equal(idx, np.flatnonzero(rdm.astype(np.float64).ravel() > np.median(rdm) + 2.0))
    values = (rng.normal(size=(len(idx), 3)) + 1j * rng.normal(size=(len(idx), 3))).astype(np.complex64)
    cube = cube_from_cells(idx, values, (3, 8, 4))
    assert np.array_equal(cube.reshape(3, -1)[:, idx].T, values)
    assert np.count_nonzero(cube) == values.size


def test_store_table_is_checked(tmp_path):
    sc = _scene(tmp_path, "k", '\n[store]\nrd_cube = "cells"\ncube_keep_db = 6.0\n')
    assert sc.store.rd_cube is CubeMode.CELLS and sc.store.cube_keep_db == 6.0
    assert _scene(tmp_path, "d").store.default
    with pytest.raises(ScenarioError, match=r"\[store.rd_cube\] .sparse. is not one of full, cells"):
        _scene(tmp_path, "bad", '\n[store]\nrd_cube = "sparse"\n')
    with pytest.raises(ScenarioError, match=r"store.*unknown key"):
        _scene(tmp_path, "typo", '\n[store]\nrd_cub = "cells"\n')


def test_methods_on_a_cells_store_refuse_what_the_cube_cannot_give(stores, capsys):
    """On a cells store the methods never beamform the zeros outside the kept cells: CFAR detections outside them,
    and the generator's cube features, are refused in one line; inside them the points equal the full store's."""
    from mmemp.cli import main as mmemp_main
    from mmemp.errors import MmempError
    from mmemp.pipeline.points import check_cube_cells

    full, cells = stores
    rf, rc = open_sequence(full), open_sequence(cells)
    idx, _ = rc.cube_cells(0)
    R, D = rc.rdm_db(0).shape
    inside = np.zeros((R, D), bool)
    inside.flat[idx[:5]] = True
    check_cube_cells(rc, 0, inside)  # kept cells: nothing to say
    check_cube_cells(rf, 0, ~inside)  # a full store keeps every cell
    outside = np.ones((R, D), bool)
    outside.flat[idx] = False
    with pytest.raises(MmempError) as e:
        check_cube_cells(rc, 0, outside)
    assert "\n" not in str(e.value) and "rd_cube" in str(e.value)
    # the shipped generator's cube features need the whole cube
    assert mmemp_main(["enhance", str(cells), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rdm" in err[0] and "rd_cube" in err[0]
