"""The paper's campaign on the paper's radar (scenes/campaigns/paper_cascade.toml): its counts, splits,
determinism, scenes and Doppler bound, and the seeded geometry instances of the campaign format. No simulation."""

from __future__ import annotations

import hashlib
import tomllib
from pathlib import Path

import pytest

from simtest.campaign import load_campaign
from simtest.campaign.doppler import speed_bound
from simtest.campaign.runner import check_scenes, write_scenes
from simtest.campaign.spec import subset
from simtest.errors import ScenarioError

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGN = ROOT / "scenes" / "campaigns" / "paper_cascade.toml"
UNSEEN_BASES = {"tunnel_test", "car_park_test", "etoile_test"}


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    """Every sequence's index row, its scene written and loaded (family and static-world hash set)."""
    camp = load_campaign(CAMPAIGN)
    out = tmp_path_factory.mktemp("paper")
    r = write_scenes(camp, out)
    check_scenes(camp, r, warn=False)
    return [r[q.name] for q in camp.sequences]


def _by(rows, split):
    return [r for r in rows if r["split"] == split]


def test_counts_splits_and_worlds(rows):
    test, val, train = _by(rows, "test"), _by(rows, "validation"), _by(rows, "train")
    test_worlds = {r["static_world_hash"] for r in test}
    val_worlds = {r["static_world_hash"] for r in val}
    train_worlds = {r["static_world_hash"] for r in train}
    fit_families = {r["family"] for r in train + val}
    unseen = {r["static_world_hash"] for r in test
              if r["family"] not in fit_families and r["static_world_hash"] not in train_worlds | val_worlds}
    assert len(test) >= 12 and len(test_worlds) >= 4 and len(unseen) >= 2
    assert all(r["spec"]["frames"] >= 20 for r in test)
    assert len(val) >= 6 and not val_worlds & (test_worlds | train_worlds)
    # every training drive in a geometry instance of its own, none shared with test or validation
    assert len(train_worlds) == len(train) and not train_worlds & (test_worlds | val_worlds)
    # the seen test families are trained on; the unseen ones are exactly the declared bases
    assert {r["spec"]["base"] for r in test if r["static_world_hash"] in unseen} == UNSEEN_BASES
    assert {r["family"] for r in test} - fit_families == {"paper_tunnel", "paper_car_park", "paper_etoile"}


def test_split_rules_of_mmemp_agree(rows):
    """mmemp.split computes the same family and static-world hash from each written scene, finds no leak and
    calls exactly the declared bases unseen."""
    from mmemp.split import family_of
    from mmemp.studies.paper_data import campaign_split

    split = campaign_split(rows, UNSEEN_BASES)
    for r, seq in zip(rows, split.all, strict=True):
        assert family_of(r["scene_file"]) == r["family"] == seq.family
        assert seq.static_world_hash == r["static_world_hash"]
    assert split.leaks() == []
    cats = {s.name: split.geometry_status(s)["category"] for s in split.sequences("test")}
    assert {n for n, c in cats.items() if c == "unseen"} == {r["name"] for r in rows
                                                            if r["spec"]["base"] in UNSEEN_BASES}


def test_rows_carry_the_manifest_scene_hash(rows):
    """Munich and Etoile include mesh files: the row's scene hash is the loader's (bytes and included files), the
    one a store's manifest records, not the bytes' alone."""
    from simtest.scenario import load_scene

    for base in ("munich_test", "etoile_test", "lab_test"):
        r = next(x for x in rows if x["spec"]["base"] == base)
        assert r["scene_sha256"] == load_scene(r["scene_file"]).sha256
        own = hashlib.sha256(Path(r["scene_file"]).read_bytes()).hexdigest()
        assert (r["scene_sha256"] == own) is (base == "lab_test")


def test_every_drive_on_the_cascade_inside_its_doppler(rows):
    from simtest.radar.presets import load_preset

    v_max = load_preset("awr2243_cascade").max_velocity_mps
    assert 5.7 < v_max < 5.9
    for r in rows:
        doc = tomllib.loads(Path(r["scene_file"]).read_text())
        assert doc["sensors"]["radar"]["preset"] == "awr2243_cascade"
        assert "camera" in doc["sensors"] and "imu" in doc["sensors"]
        b = speed_bound(doc)
        assert b is not None and b["closing_mps"] <= v_max, (r["name"], b)
        assert b["ego_mps"] <= (2.5 if r["family"] in ("paper_lab", "paper_office") else 3.0)
    # the bound can fail: the 12 m/s tunnel of the default radar is beyond the cascade's Doppler
    assert speed_bound(tomllib.loads((ROOT / "scenes" / "tunnel.toml").read_text()))["closing_mps"] > v_max
    assert speed_bound({"ego": {"speeds_mps": 1.0}, "actors": [{"kind": "pedestrian", "speeds_mps": 1.6}]}
                       )["closing_mps"] == pytest.approx(1.0 + 1.6 * 3.125)


def test_expansion_is_deterministic(rows, tmp_path):
    one, two = load_campaign(CAMPAIGN), load_campaign(CAMPAIGN)
    assert [q.to_dict() for q in one.sequences] == [q.to_dict() for q in two.sequences]
    again = write_scenes(two, tmp_path)
    check_scenes(two, again, warn=False)
    assert [again[r["name"]]["scene_sha256"] for r in rows] == [r["scene_sha256"] for r in rows]
    assert [again[r["name"]]["static_world_hash"] for r in rows] == [r["static_world_hash"] for r in rows]
    assert len({r["name"] for r in rows}) == len(rows)


def _campaign(tmp_path: Path, base_extra: str, vary: str = "") -> Path:
    lab = ROOT / "scenes" / "paper_office.toml"
    p = tmp_path / "c.toml"
    p.write_text(f'[campaign]\nname = "t"\nseed = 3\nframes = 2\n\n[[base]]\nscene = "{lab}"\nname = "office"\n'
                 f"{base_extra}\n{vary}")
    return p


VARY = '[[base.vary]]\nobjects = ["desk_*"]\noffset_m = [0.3, 0.3, 0.0]\nmaterials = ["wood", "metal"]\nkeep = 0.5\n'


def test_geometry_instances_edit_only_what_they_name(tmp_path):
    camp = load_campaign(_campaign(tmp_path, "instances = 4", VARY))
    assert len(camp.sequences) == 4
    base = tomllib.loads((ROOT / "scenes" / "paper_office.toml").read_text())
    desks = {t["name"]: t for t in base["objects"] if t["name"].startswith("desk_")}
    seen_removed = seen_moved = False
    for q in camp.sequences:
        edits = q.geometry["objects"]
        assert set(edits) == set(desks)
        for e in edits.values():
            assert all(abs(d) <= 0.3 for d in e["offset_m"]) and e["offset_m"][2] == 0.0
            assert e["material"] in ("wood", "metal")
            seen_removed |= e["removed"]
            seen_moved |= any(e["offset_m"])
    assert seen_removed and seen_moved
    rows = write_scenes(camp, tmp_path / "out")
    check_scenes(camp, rows, warn=False)
    q = camp.sequences[0]
    text = Path(rows[q.name]["scene_file"]).read_text()
    assert text.startswith("# Variant 1 of scenes/paper_office.toml")
    doc = tomllib.loads(text)
    kept = {t["name"]: t for t in doc["objects"]}
    for name, e in q.geometry["objects"].items():
        if e["removed"]:
            assert name not in kept
        else:
            want = [round(a + b, 6) for a, b in zip(desks[name]["position_m"], e["offset_m"], strict=True)]
            assert kept[name]["position_m"] == pytest.approx(want, abs=1e-9)
            assert kept[name]["material"] == e["material"]
    others = [t for t in base["objects"] if not t["name"].startswith("desk_")]
    assert all(kept[t["name"]] == t for t in others)
    assert len({r["static_world_hash"] for r in rows.values()}) == 4


def test_subset_renames_shortened_drives():
    camp = load_campaign(CAMPAIGN)
    small = subset(camp, ["tunnel_test"], frames=3, per_base=1)
    assert len(small.sequences) == 1 and small.sequences[0].frames == 3
    full = next(q for q in camp.sequences if q.base == "tunnel_test")
    assert small.sequences[0].name != full.name and small.sequences[0].values == full.values
    with pytest.raises(ScenarioError, match="no base named 'nope'"):
        subset(camp, ["nope"])


@pytest.mark.parametrize("extra, vary, msg", [
    ("instances = 2", "", "repeat one geometry"),
    ("", VARY, "needs instances"),
    ("instances = 2", VARY.replace("desk_*", "sofa_*"), "'sofa_\\*' matches no static object"),
    ("instances = 2", VARY.replace("[0.3, 0.3, 0.0]", "[9.0, 0.0, 0.0]"), "offset_m"),
    ("instances = 2", VARY.replace('"metal"]', '"unobtainium"]'), "materials"),
    ("instances = 2", VARY.replace("keep = 0.5", "keep = 1.5"), "keep"),
    ("instances = 2", '[[base.vary]]\nobjects = ["desk_*"]\n', "varies nothing"),
])
def test_geometry_mistakes_are_one_line(tmp_path, extra, vary, msg):
    path = _campaign(tmp_path, extra, vary)
    with pytest.raises(ScenarioError, match=msg) as exc:
        load_campaign(path)
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)


def test_existing_campaigns_keep_their_sequences():
    """A base without instances writes the scene as before (no header) and its name carries no geometry."""
    camp = load_campaign(ROOT / "scenes" / "campaigns" / "corner_seeds.toml")
    assert all(q.geometry is None and "geometry" not in q.to_dict() for q in camp.sequences)
    digest = hashlib.sha256(CAMPAIGN.read_bytes()).hexdigest()
    assert load_campaign(CAMPAIGN).sha256 == digest


def _drive(name, split, world, family, category=None, frames=20, closing=5.0):
    d = {"name": name, "split": split, "static_world_hash": world, "family": family, "frames": frames,
         "preset": "awr2243_cascade", "within_doppler": closing <= 5.79, "disk_bytes": 20 * frames,
         "radar_bytes": 16 * frames, "seconds": 1.0, "cpu_seconds": 0.5}
    if category:
        d["category"] = category
    return d


def test_data_step_requirements_are_computed_from_the_drives():
    from mmemp.studies.paper_data import summarise

    test = [_drive(f"t{i}", "test", f"w{i % 4}", "lab" if i % 4 < 2 else f"u{i % 4}",
                   "seen" if i % 4 < 2 else "unseen") for i in range(12)]
    val = [_drive(f"v{i}", "validation", f"v{i}", "lab") for i in range(6)]
    train = [_drive(f"r{i}", "train", f"r{i}", "lab", frames=8) for i in range(6)]
    s = summarise({"drives": test + val + train})
    assert s["requirements_met"] and s["n_test_drives"] == 12 and s["categories"] == {"seen": 6, "unseen": 6}
    assert s["splits"]["train"]["frames"] == 48 and s["disk_bytes_per_frame"] == 20 and s["radar_bytes_per_frame"] == 16
    bad = summarise({"drives": test[:-1] + val + train[:-1] + [_drive("r5", "train", "w0", "lab", frames=8)]})
    req = bad["requirements"]
    assert not bad["requirements_met"] and not req["test_drives"]["met"] and not req["train_worlds_disjoint"]["met"]
    assert req["unseen_test_worlds"]["met"] and req["validation_worlds_own"]["met"]
    slow = summarise({"drives": test[:-1] + [_drive("t11", "test", "w3", "u3", "unseen", frames=12, closing=6.0)]
                      + val + train})["requirements"]
    assert not slow["test_frames_min"]["met"] and not slow["within_doppler"]["met"] and slow["test_drives"]["met"]


def _boxes_overlap(ca, ra, ha, cb, rb, hb) -> bool:
    """Two rectangles (centre [2], unit axes [2, 2] as rows, half sizes [2]) overlap: no separating axis."""
    import numpy as np

    d = cb - ca
    for axis in (*ra, *rb):
        reach = sum(h * abs(float(np.dot(u, axis))) for h, u in zip(ha, ra)) + \
            sum(h * abs(float(np.dot(u, axis))) for h, u in zip(hb, rb))
        if abs(float(np.dot(d, axis))) > reach:
            return False
    return True


def test_no_actor_drives_through_the_ego(rows):
    """Over every frame of every drive, each actor's footprint keeps clear of the ego's: the ego's box runs from
    1 m behind its origin to 0.3 m ahead of the radar (the front-most sensor), 2 m wide; an actor's box is its
    kind's (a car 4.6 x 1.9 m, a truck 8 x 2.5 m, a cyclist 1.8 x 0.8 m, a pedestrian 0.6 m square) about its
    pose. A slowed lead car that the ego caught up with once put the camera and the radar inside it."""
    import numpy as np

    from simtest.scenario import load_scene
    from simtest.world.scenario_world import actors_and_ego

    half = {"car": (2.3, 0.95), "truck": (4.0, 1.25), "cyclist": (0.9, 0.4), "pedestrian": (0.3, 0.3)}
    for r in rows:
        sc = load_scene(r["scene_file"])
        actors, ego, _ = actors_and_ego(sc, 1)
        ts = sc.frames.start_s + sc.frames.period_s * np.arange(sc.frames.count)
        front = float(sc.radar.position_m[0]) + 0.3
        he = np.array([(front + 1.0) / 2, 1.0])
        for a, cfg in zip(actors, sc.actors, strict=False):
            ha = np.array(half.get(cfg.kind, (2.3, 0.95)))
            for t in ts:
                Te, Ta = ego.pose(t), a.motion.pose(t)
                ce = Te[:2, 3] + Te[:2, 0] * (front - 1.0) / 2
                axes_e = np.stack([Te[:2, 0], Te[:2, 1]]) / np.linalg.norm(Te[:2, :2], axis=0)[:, None]
                axes_a = np.stack([Ta[:2, 0], Ta[:2, 1]]) / np.linalg.norm(Ta[:2, :2], axis=0)[:, None]
                assert not _boxes_overlap(ce, axes_e, he, Ta[:2, 3], axes_a, ha), (
                    r["name"], cfg.name, round(float(t), 2))
