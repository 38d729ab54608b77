"""The frozen split (scenes/splits/frozen.toml): no test scene in train or validation, the unseen
test geometries in neither, every part non-empty, the main job's scene in test; strict reading."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from mmemp.split import SplitError, Subset, Use, load_split

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def split():
    return load_split()


def _fit(split):
    return split.sequences("train") + split.sequences("validation")


def test_every_part_and_study_non_empty(split):
    for sub in Subset:
        assert split.sequences(sub), sub
    # every study that fits something has all three parts (the main job only runs its test scene)
    for use in (Use.REFINE, Use.PER_OBJECT, Use.GENERATOR):
        for sub in ("validation", "test"):
            assert split.sequences(sub, uses=use), (use, sub)
    for use in (Use.REFINE, Use.GENERATOR):
        assert split.sequences("train", uses=use), use


def test_no_test_scene_in_train_or_validation(split):
    fit = {s.scene_hash for s in _fit(split)}
    for t in split.sequences("test"):
        assert t.scene_hash not in fit, t.name
    assert split.leaks() == []


def test_unseen_test_geometries_absent_from_train_and_validation(split):
    fit = {s.geometry_hash for s in _fit(split)}
    unseen = [t for t in split.sequences("test") if t.unseen]
    assert {Path(t.scene).name for t in unseen} >= {"tunnel.toml", "car_park.toml"}
    for t in unseen:
        assert t.geometry_hash not in fit, t.name
    # and the seen-geometry test drives do share their static world with a training drive
    seen = {t.name: t for t in split.sequences("test", uses="refine") if not t.unseen}
    assert {"sc_v5", "uc_v12", "hw_v20", "il_v1"} <= set(seen)
    for name in ("sc_v5", "uc_v12", "hw_v20", "il_v1"):
        assert seen[name].geometry_hash in fit, name


def test_main_job_scene_is_test(split):
    main = split.sequences(uses="main")
    assert main and all(s.subset is Subset.TEST for s in main)
    uc = (ROOT / "scenes" / "urban_crossing.toml").resolve()
    (s,) = [s for s in main if s.scene == uc]
    assert s.ego is None and s.document["scene"]["seed"] == 11  # what scripts/demo.sh simulates
    from simtest.scenario.loader import load_scene

    assert s.scene_hash == load_scene(uc).sha256  # the hash its store's manifest records


def test_training_drives_keep_their_parameters(split):
    """The shipped networks were trained on these ten drives: the split must not change them."""
    names = [s.name for s in split.sequences("train", uses="refine")]
    assert names == ["sc_t8", "uc_t8", "sc_t3", "uc_t10", "uc_t3", "sc_t14", "hw_t15", "hw_t25", "il_t05", "il_t2"]
    d = split.get("sc_t8").document
    assert d["scene"]["seed"] == 21 and d["frames"]["count"] == 40
    assert d["sensors"]["radar"]["position_m"] == [2.0, 0.0, 0.8]
    assert d["ego"]["waypoints_xy_m"][0] == [-2.0, 0.0] and d["ego"]["speeds_mps"] == 8.0
    assert d["ego"]["waypoints_xy_m"][1][1] == pytest.approx(1.0)  # curve_m at the midpoint
    assert "camera" not in d["sensors"] and "camera" in split.get("ucc_v5").document["sensors"]


def test_geometry_hash_ignores_names_order_and_movers(tmp_path):
    src = (ROOT / "scenes" / "urban_crossing.toml").read_text()
    doc = tomllib.loads(src)
    from mmemp.refine.scenes import dump_toml

    renamed = dict(doc, objects=[dict(o, name=o["name"] + "_x") for o in reversed(doc["objects"])],
                   actors=doc["actors"][:1])
    moved = dict(doc, objects=[dict(o, position_m=[o["position_m"][0] + 0.5, *o["position_m"][1:]])
                               if o["name"] == "pole" else o for o in doc["objects"]])
    for name, d in (("renamed", renamed), ("moved", moved)):
        (tmp_path / f"{name}.toml").write_text(dump_toml(d))
    (tmp_path / "split.toml").write_text(f'''
[split]
name = "t"
[[sequence]]
name = "a"
split = "train"
uses = ["refine"]
scene = "{ROOT / 'scenes' / 'urban_crossing.toml'}"
[[sequence]]
name = "b"
split = "test"
uses = ["refine"]
scene = "renamed.toml"
unseen = true
[[sequence]]
name = "c"
split = "test"
uses = ["refine"]
scene = "moved.toml"
unseen = true
''')
    sp = load_split(tmp_path / "split.toml")
    a, b, c = (sp.get(n) for n in "abc")
    assert a.geometry_hash == b.geometry_hash != c.geometry_hash
    assert len({a.scene_hash, b.scene_hash, c.scene_hash}) == 3
    # b is flagged unseen but shares a's static world: the split reports the leak
    (leak,) = sp.leaks()
    assert "'b'" in leak and "'a'" in leak


def test_a_test_scene_in_validation_is_a_leak(tmp_path):
    """Another seed of the main job's scene file in validation: the same scene hash, a leak."""
    uc = ROOT / "scenes" / "urban_crossing.toml"
    (tmp_path / "s.toml").write_text(f'''
[split]
name = "t"
[[sequence]]
name = "main"
split = "test"
uses = ["main"]
scene = "{uc}"
[[sequence]]
name = "uc_s99"
split = "validation"
uses = ["generator"]
scene = "{uc}"
seed = 99
[[sequence]]
name = "uc_v5"
split = "train"
uses = ["refine"]
scene = "{uc}"
ego = {{ speed_mps = 5.0 }}
''')
    sp = load_split(tmp_path / "s.toml")
    assert sp.get("uc_s99").document["scene"]["seed"] == 99
    assert sp.get("uc_v5").scene_hash != sp.get("main").scene_hash  # an ego drive is another file
    assert sp.leaks() == ["test sequence 'main' has the scene of 'uc_s99'"]
    with pytest.raises(SplitError, match="duplicate sequence name 'main'"):
        (tmp_path / "d.toml").write_text((tmp_path / "s.toml").read_text().replace('"uc_s99"', '"main"'))
        load_split(tmp_path / "d.toml")


@pytest.mark.parametrize("entry, message", [
    ('split = "training"', r"\[sequence\[0\]\.split\] 'training' is not one of train, validation, test"),
    ('split = "train"\nuses = ["refin"]', r"\[sequence\[0\]\.uses\] 'refin' is not one of"),
    ('split = "train"\nuses = ["refine"]\nsped = 3', r"\[sequence\[0\]\] unknown key 'sped'"),
    ('split = "train"\nuses = ["refine"]\nego = { sped_mps = 3.0 }', r"\[sequence\[0\]\.ego\]"),
    ('split = "train"\nuses = ["refine"]\nunseen = true', r"\[sequence\[0\]\.unseen\] only a test sequence"),
])
def test_strict_reading(tmp_path, entry, message):
    scene = ROOT / "scenes" / "urban_crossing.toml"
    body = f'[split]\nname = "t"\n[[sequence]]\nname = "a"\nscene = "{scene}"\n{entry}\n'
    if "uses" not in entry:
        body += 'uses = ["refine"]\n'
    (tmp_path / "s.toml").write_text(body)
    with pytest.raises(SplitError, match=message) as exc:
        load_split(tmp_path / "s.toml")
    assert str(exc.value).startswith(str(tmp_path / "s.toml")) and "\n" not in str(exc.value)


def test_unknown_part_asked(split):
    with pytest.raises(SplitError, match=r"frozen.toml: \[split\] 'val' is not one of train, validation, test"):
        split.sequences("val")


def test_missing_scene_file(tmp_path):
    (tmp_path / "s.toml").write_text('[split]\nname = "t"\n[[sequence]]\nname = "a"\nsplit = "test"\n'
                                     'uses = ["main"]\nscene = "nope.toml"\n')
    with pytest.raises(SplitError, match=r"\[sequence\[0\]\.scene\] scene file 'nope.toml' not found"):
        load_split(tmp_path / "s.toml")


def test_unseen_ego_drive_sharing_a_training_static_world_is_a_leak(tmp_path):
    """Scene hashes of ego drives always differ (the sequence name is written into the file); a test drive on a
    copy of a training drive's scene file, declared unseen, still drives through the same static world."""
    import shutil

    shutil.copyfile(ROOT / "scenes" / "street_canyon.toml", tmp_path / "canyon_copy.toml")
    sc = ROOT / "scenes" / "street_canyon.toml"
    body = f'''
[split]
name = "t"
[[sequence]]
name = "sc_train"
split = "train"
uses = ["refine"]
scene = "{sc}"
seed = 21
frames = 4
ego = {{ speed_mps = 8.0, radar_mount_m = [2.0, 0.0, 0.8], start_xy_m = [-2.0, 0.0] }}
[[sequence]]
name = "sc_test"
split = "test"
uses = ["refine"]
scene = "canyon_copy.toml"
seed = 7
frames = 4
ego = {{ speed_mps = 5.0, curve_m = 1.0 }}
unseen = true
'''
    (tmp_path / "s.toml").write_text(body)
    sp = load_split(tmp_path / "s.toml")
    a, t = sp.get("sc_train"), sp.get("sc_test")
    assert a.scene_hash != t.scene_hash and a.family != t.family  # neither the old check nor the family sees it
    assert a.static_world_hash == t.static_world_hash
    st = sp.geometry_status(t)
    assert st["category"] == "seen" and st["declared"] == "unseen" and st["same_static_world"] == ["sc_train"]
    (leak,) = sp.leaks()
    assert "'sc_test'" in leak and "sc_train" in leak and "static world" in leak
    # declared seen, it is no leak, and its category says seen
    (tmp_path / "s.toml").write_text(body.replace("unseen = true\n", ""))
    sp = load_split(tmp_path / "s.toml")
    assert sp.leaks() == [] and sp.geometry_status("sc_test")["category"] == "seen"


def test_procedural_variants_are_one_family(tmp_path):
    """A generator variant (objects moved: another static world) is of its template's family: a test drive on the
    template declared unseen is a leak by family; a refinement-only test drive is not scored with the generator's
    training drives."""
    from mmemp.split import family_of

    variant = ROOT / "reports" / "generator" / "scenes" / "street_canyon_v0.toml"
    sc = ROOT / "scenes" / "street_canyon.toml"
    assert family_of(variant) == "street_canyon" == family_of(sc)
    assert family_of(ROOT / "scenes" / "car_park.toml") == "car_park"
    (tmp_path / "s.toml").write_text(f'''
[split]
name = "t"
[[sequence]]
name = "v0"
split = "train"
uses = ["generator"]
scene = "{variant}"
[[sequence]]
name = "gen_test"
split = "test"
uses = ["generator"]
scene = "{sc}"
seed = 7
unseen = true
[[sequence]]
name = "refine_test"
split = "test"
uses = ["refine"]
scene = "{sc}"
seed = 7
frames = 4
ego = {{ speed_mps = 5.0 }}
unseen = true
''')
    sp = load_split(tmp_path / "s.toml")
    assert sp.get("v0").static_world_hash != sp.get("gen_test").static_world_hash
    st = sp.geometry_status("gen_test")
    assert st["category"] == "seen" and st["same_family"] == ["v0"] and st["same_static_world"] == []
    assert sp.geometry_status("refine_test")["category"] == "unseen"
    (leak,) = sp.leaks()
    assert "'gen_test'" in leak and "family 'street_canyon'" in leak


def test_declared_categories_of_the_frozen_split(split):
    """Every test drive's declared category is the one its family and static world give; the generator's shipped
    street canyon and crossing share their static world with the refinement train drives behind the shipped
    networks, so they are seen; the car park and the tunnel are the unseen geometries."""
    cats = {t.name: split.geometry_status(t) for t in split.sequences("test")}
    for name, st in cats.items():
        assert st["declared"] == st["category"], name
    assert {n for n, st in cats.items() if st["category"] == "unseen"} == {"tu_v12", "cp_v5", "car_park_s17"}
    for name, train in (("street_canyon_s7", "sc_t8"), ("urban_crossing_s11", "uc_t8")):
        assert train in cats[name]["same_static_world"], name
        assert any(n.endswith(("_v0", "_v1", "_v2")) for n in cats[name]["same_family"]), name
