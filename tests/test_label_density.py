"""The label-density study: the tracker knob sets the density of the VI labels, which stay on truth cells.

On a tiny simulated camera drive (8 frames, 320 x 240): three density levels must give strictly
increasing labelled points (and cells) per frame, and at every level most labelled cells must be
cells of the cell truth (precision against :func:`mmemp.labels.truth_label`). Plus the paired test's
direction handling and the recipe's checks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mmemp.errors import MmempError
from mmemp.labels import read_label, truth_label
from mmemp.studies import label_density as ld
from simtest.store import open_sequence

SCENE = """
[scene]
name = "label_density_small"
seed = 3

[frames]
count = 8
period_s = 0.1

[ego]
waypoints_xy_m = [[0.0, 0.0], [20.0, 0.0]]
speeds_mps = 5.0

[sensors.radar]
position_m = [2.0, 0.0, 0.6]

[sensors.camera]
position_m = [1.6, 0.0, 1.4]
rate_hz = 10.0
width = 320
height = 240
hfov_deg = 60.0
spp = 1

[solver]
max_depth = 1
samples_per_src = 20000
rcs_samples = 5000

[[objects]]
name = "road"
shape = "plane"
size_m = [60.0, 30.0]
position_m = [20.0, 0.0, 0.0]
material = "concrete"

[[objects]]
name = "wall"
shape = "box"
size_m = [30.0, 1.0, 8.0]
position_m = [15.0, 6.0, 4.0]
material = "concrete"

[[objects]]
name = "wall_right"
shape = "box"
size_m = [30.0, 1.0, 8.0]
position_m = [15.0, -6.0, 4.0]
material = "wood"

[[actors]]
name = "car"
kind = "car"
waypoints_xy_m = [[14.0, -4.0], [14.0, 4.0]]
speeds_mps = 6.0
"""

LEVELS = (ld.DensityLevel("sparse", {"max_background": 40, "max_per_object": 8, "min_distance_px": 12.0}),
          ld.DensityLevel("default", {}),
          ld.DensityLevel("surface", {"max_background": 6000, "max_per_object": 800, "min_distance_px": 1.5,
                                      "quality": 0.0005, "object_quality": 0.0005, "object_min_distance_px": 1.5}))


def _settings() -> ld.Settings:
    return ld.Settings(train=("a",), validation=("b",), test=("c",), frames=None, test_frames=None, levels=LEVELS,
                       truth_seeds=(0,), pose_seed=0, noise_seed=0, window=5, train_config={}, delta_m=1.0)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    from conftest import generated_store

    return generated_store(tmp_path_factory, "label_density", SCENE)


@pytest.fixture(scope="module")
def labelled(store):
    s = _settings()
    return {lv.name: ld.label_set(store, lv, s) for lv in LEVELS}


def test_density_knob_is_monotonic(labelled):
    per = [ld._summarise_labels(labelled[lv.name][1]) for lv in LEVELS]
    pts = [p["labelled_per_frame"] for p in per]
    cells = [p["cells_per_frame"] for p in per]
    assert all(b > 1.5 * a for a, b in zip(pts, pts[1:])), pts
    assert all(b > a for a, b in zip(cells, cells[1:])), cells
    assert pts[0] > 0


def test_labels_stay_on_truth_cells(store, labelled):
    reader = open_sequence(store)
    for lv in LEVELS:
        source, stats = labelled[lv.name]
        hit = n = 0
        for row in stats:  # recount the stored label matrices against the cell truth, not the stats
            lab = np.asarray(read_label(store, source, row["index"]).label, bool)
            tru = truth_label(reader.cells(row["index"]), reader.preset)
            hit, n = hit + int((lab & tru).sum()), n + int(lab.sum())
            assert row["n_cells"] == int(lab.sum())
        assert n > 0
        assert hit / n >= 0.6, (lv.name, hit / n)
        assert ld._summarise_labels(stats)["precision"] == pytest.approx(hit / n)


def test_labels_are_reused_and_rebuilt_on_new_settings(store, labelled):
    source, stats = labelled["default"]
    meta = store / "labels" / source / "meta.json"
    before = meta.stat().st_mtime_ns
    assert ld.label_set(store, LEVELS[1], _settings())[1] == stats
    assert meta.stat().st_mtime_ns == before
    changed = ld.DensityLevel("default", {"max_background": 50})
    again = ld.label_set(store, changed, _settings())[1]
    assert meta.stat().st_mtime_ns != before
    assert ld._summarise_labels(again)["labelled_per_frame"] < ld._summarise_labels(stats)["labelled_per_frame"]
    ld.label_set(store, LEVELS[1], _settings())  # leave the fixture's level as it was


def test_paired_test_direction():
    rng = np.random.default_rng(0)
    b = {i: float(v) for i, v in enumerate(rng.uniform(1, 2, 20))}
    a = {i: v + 0.5 + 0.01 * i for i, v in b.items()}
    higher = ld.paired_test(a, b, higher_better=True)
    assert higher["better"] and not higher["worse"] and higher["frames_better"] == 20 and higher["p"] < 1e-3
    lower = ld.paired_test(a, b, higher_better=False)  # a distance: a's larger values are worse
    assert lower["worse"] and not lower["better"] and lower["frames_worse"] == 20
    a[3] = None  # undefined frames are left out
    assert ld.paired_test(a, b, True)["n"] == 19
    same = ld.paired_test(b, b, True)
    assert same["p"] is None and not same["better"] and not same["worse"]


def test_recipe_errors_name_the_key(tmp_path):
    from mmemp.studies.recipe import load_recipe

    base = ('study = "label_density"\nseeds = [0]\n[data]\ntrain = ["urban_crossing_v0"]\n'
            'validation = ["urban_crossing_v3"]\ntest = ["urban_crossing_s11"]\n')
    bad = tmp_path / "reports" / "x" / "study.toml"
    bad.parent.mkdir(parents=True)
    bad.write_text(base + '[[density]]\nname = "a"\nmax_featurs = 10\n')
    with pytest.raises(MmempError, match=r"\[density\[0\]\.max_featurs\] unknown key"):
        ld._settings(load_recipe(bad, data_dir=tmp_path / "data", known_keys=ld.RECIPE_KEYS))
    bad.write_text(base + '[[density]]\nname = "a"\n[train]\nepochs = 0\n')
    with pytest.raises(MmempError, match=r"\[train\]"):
        ld._settings(load_recipe(bad, data_dir=tmp_path / "data", known_keys=ld.RECIPE_KEYS))
    bad.write_text(base + '[[density]]\nname = "a"\n[train]\nmoving_weight = 8\n')
    with pytest.raises(MmempError, match=r"\[train\.moving_weight\]"):
        ld._settings(load_recipe(bad, data_dir=tmp_path / "data", known_keys=ld.RECIPE_KEYS))
    bad.write_text(base + '[[density]]\nname = "a"\n')
    recipe = load_recipe(bad, data_dir=tmp_path / "data", known_keys=ld.RECIPE_KEYS)
    with pytest.raises(MmempError, match=r"\[data\] sequence 'street_canyon_s7' has no camera"):
        ld.check_sequences(recipe, ("urban_crossing_v0", "street_canyon_s7"))  # refused before any simulation
    with pytest.raises(MmempError, match=r"\[data\].*no sequence named 'nowhere'"):
        ld.check_sequences(recipe, ("nowhere",))
    ld.check_sequences(recipe, ("urban_crossing_v0", "urban_crossing_s11"))
    shipped = load_recipe(Path(ld.__file__).resolve().parents[2] / "reports" / "label_density" / "study.toml",
                          data_dir=tmp_path / "d", small=True, known_keys=ld.RECIPE_KEYS)
    s = ld._settings(shipped)
    assert [lv.name for lv in s.levels] == ["paper", "surface"] and s.frames == 15
