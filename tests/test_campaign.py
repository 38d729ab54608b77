"""Campaigns: deterministic, validated expansion; every variation reaches the scene the loader reads; a
local-Ray run equal to `simtest generate`; resume; the index (JSON and Parquet) as training input."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from simtest.campaign import load_campaign
from simtest.campaign.runner import default_threads, write_scenes
from simtest.cli import main
from simtest.errors import ScenarioError
from simtest.scenario import load_scene
from simtest.store.digest import digests

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "scenes" / "campaigns" / "corner_seeds.toml"
CORNER = ROOT / "scenes" / "corner_reflector.toml"
URBAN = ROOT / "scenes" / "urban_crossing.toml"
HIGHWAY = ROOT / "scenes" / "highway.toml"


def _campaign(tmp_path: Path, body: str, name: str = "c.toml", scene: Path = CORNER, base: str = "corner") -> Path:
    p = tmp_path / name
    p.write_text(f'[campaign]\nname = "t"\nseed = 5\n\n[[base]]\nscene = "{scene}"\nname = "{base}"\n\n{body}\n')
    return p


def _generate(scene: str, out: Path) -> None:
    """``simtest generate`` in a process of its own, as a campaign's workers run."""
    import subprocess
    import sys

    subprocess.run([sys.executable, "-m", "simtest.cli", "generate", scene, "-o", str(out), "-q"], check=True,
                   capture_output=True)


def _light_corner(tmp_path: Path) -> Path:
    """The corner reflector scene with a tenth of the rays (a faster simulation, the same geometry)."""
    p = tmp_path / "corner_light.toml"
    p.write_text(CORNER.read_text().replace("samples_per_src = 200000", "samples_per_src = 20000")
                 .replace("rcs_samples = 100000", "rcs_samples = 10000"))
    return p


def test_expansion_is_deterministic_and_hashes_match_the_loader(tmp_path):
    a, b = load_campaign(EXAMPLE), load_campaign(EXAMPLE)
    assert [q.to_dict() for q in a.sequences] == [q.to_dict() for q in b.sequences]
    assert len(a.sequences) == 6  # 3 seeds x 2 floor coefficients x 1 draw
    assert len({q.name for q in a.sequences}) == 6
    rows1 = write_scenes(a, tmp_path / "one")
    rows2 = write_scenes(b, tmp_path / "two")
    assert [r["scene_sha256"] for r in rows1.values()] == [r["scene_sha256"] for r in rows2.values()]
    for r in rows1.values():
        sc = load_scene(r["scene_file"])
        assert sc.sha256 == r["scene_sha256"]
        values = r["spec"]["values"]
        assert sc.seed == values["seed"] and sc.frames.count == 2
        floor = next(o for o in sc.objects if o.name == "floor")
        assert floor.scattering_coefficient == values["scattering.floor"]
        refl = next(o for o in sc.objects if o.name == "reflector")
        assert refl.velocity_mps[0] == pytest.approx(-3.0 * values["actor_speed_scale"])
        assert 0.5 <= values["actor_speed_scale"] <= 1.5
    split = {r["spec"]["values"]["seed"]: r["split"] for r in rows1.values()}
    assert split == {1: "train", 2: "validation", 3: "test"}


@pytest.mark.parametrize("campaign", sorted((ROOT / "scenes" / "campaigns").glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_campaign_writes_scenes_the_loader_reads(tmp_path, campaign):
    from simtest.campaign.runner import check_scenes

    c = load_campaign(campaign)
    rows = write_scenes(c, tmp_path / "o")
    check_scenes(c, rows)
    assert len(rows) == len(c.sequences) and {r["split"] for r in rows.values()} <= {"train", "validation", "test"}
    for r in rows.values():
        assert load_scene(r["scene_file"]).sha256 == r["scene_sha256"]


def test_changing_one_seed_changes_exactly_one_sequence(tmp_path):
    one = load_campaign(_campaign(tmp_path, "[grid]\nseed = [1, 2, 3]", "a.toml"))
    two = load_campaign(_campaign(tmp_path, "[grid]\nseed = [1, 5, 3]", "b.toml"))
    h1 = set(write_scenes(one, tmp_path / "a").keys())
    h2 = set(write_scenes(two, tmp_path / "b").keys())
    assert len(h1 - h2) == 1 and len(h2 - h1) == 1


def test_ego_speed_and_imu_make_a_moving_rig(tmp_path):
    c = load_campaign(_campaign(tmp_path, '[grid]\nego_speed_mps = [0.0, 2.0]\nimu_preset = ["industrial"]\n'
                                          'radar_preset = ["cascade"]'))
    rows = write_scenes(c, tmp_path / "o")
    speeds = []
    for r in rows.values():
        sc = load_scene(r["scene_file"])
        assert sc.imu is not None and sc.imu.preset == "industrial"
        assert sc.radar.preset.name == "cascade"
        assert sc.radar.position_m[2] == 1.0  # the radar keeps its height on the rig
        speeds.append(sc.ego.velocity_mps[0])
    assert sorted(speeds) == [0.0, 2.0]


URBAN_VARIED = """[grid]
seed = [1, 2, 3]
actors_count = [1, 2]

[random]
draws = 2
ego_heading_deg = { min = -8.0, max = 8.0 }
ego_lateral_m = { min = -1.5, max = 1.5 }
radar_height_m = { min = 0.3, max = 1.5 }
radar_yaw_deg = { min = -20.0, max = 20.0 }
radar_pitch_deg = { min = -3.0, max = 3.0 }
actor_kind = { crossing_car = { choices = ["car", "truck", "cyclist"] } }
"""


def _heading(p0, p1) -> float:
    return math.degrees(math.atan2(p1[1] - p0[1], p1[0] - p0[0]))


def test_path_mount_and_actor_variations_expand_deterministically_and_reach_the_loaded_scene(tmp_path):
    camp = _campaign(tmp_path, URBAN_VARIED, scene=URBAN, base="urban")
    a, b = load_campaign(camp), load_campaign(camp)
    assert [q.to_dict() for q in a.sequences] == [q.to_dict() for q in b.sequences]
    assert len(a.sequences) == 12  # 3 seeds x 2 actor counts x 2 draws
    rows = write_scenes(a, tmp_path / "one")
    assert [r["scene_sha256"] for r in rows.values()] == [r["scene_sha256"] for r in write_scenes(b, tmp_path /
                                                                                                  "two").values()]
    base = load_scene(URBAN)
    bw = np.asarray(base.ego.waypoints_xy_m)
    kinds = set()
    for r in rows.values():
        v = r["spec"]["values"]
        sc = load_scene(r["scene_file"])
        assert sc.sha256 == r["scene_sha256"] and sc.seed == v["seed"]
        # the ego path: turned about its start by the heading, then moved left of it by the offset
        w = np.asarray(sc.ego.waypoints_xy_m)
        assert _heading(w[0], w[1]) == pytest.approx(_heading(bw[0], bw[1]) + v["ego_heading_deg"], abs=1e-6)
        left = np.array([-math.sin(math.radians(_heading(w[0], w[1]))), math.cos(math.radians(_heading(w[0], w[1])))])
        assert (w[0] - bw[0]) @ left == pytest.approx(v["ego_lateral_m"], abs=1e-6)
        assert np.linalg.norm(np.diff(w, axis=0), axis=1) == pytest.approx(np.linalg.norm(np.diff(bw, axis=0),
                                                                                           axis=1), abs=1e-6)
        assert sc.ego.speeds_mps == base.ego.speeds_mps
        # the radar mount in the ego frame
        assert sc.radar.position_m == (2.0, 0.0, pytest.approx(v["radar_height_m"]))
        assert sc.radar.rpy_rad == pytest.approx((0.0, math.radians(v["radar_pitch_deg"]),
                                                  math.radians(v["radar_yaw_deg"])))
        # the first actors_count actors, the crossing car of the drawn kind
        assert [x.name for x in sc.actors] == [x.name for x in base.actors][: v["actors_count"]]
        assert sc.actors[0].kind == v["actor_kind.crossing_car"]
        assert {o.name for o in sc.objects} == {o.name for o in base.objects}
        kinds.add(v["actor_kind.crossing_car"])
    assert len(kinds) >= 2  # the draws do vary

    # one grid seed changed: exactly the sequences of that seed change, each draw the same as before
    other = load_campaign(_campaign(tmp_path, URBAN_VARIED.replace("seed = [1, 2, 3]", "seed = [1, 7, 3]"),
                                    "b.toml", scene=URBAN, base="urban"))
    before = {q.name: q.values for q in a.sequences}
    after = {q.name: q.values for q in other.sequences}
    gone, new = set(before) - set(after), set(after) - set(before)
    assert len(gone) == len(new) == 4 and {before[n]["seed"] for n in gone} == {2}
    assert sorted(json.dumps({**before[n], "seed": 7}, sort_keys=True) for n in gone) == sorted(
        json.dumps(after[n], sort_keys=True) for n in new)


def test_one_changed_seed_with_draws_changes_one_sequence(tmp_path):
    body = "[grid]\nseed = [1, 2, 3]\n\n[random]\nradar_height_m = { min = 0.5, max = 1.5 }\n"
    one = load_campaign(_campaign(tmp_path, body, "a.toml"))
    two = load_campaign(_campaign(tmp_path, body.replace("[1, 2, 3]", "[1, 2, 9]"), "b.toml"))
    h1 = {r["name"]: r["scene_sha256"] for r in write_scenes(one, tmp_path / "a").values()}
    h2 = {r["name"]: r["scene_sha256"] for r in write_scenes(two, tmp_path / "b").values()}
    assert len(set(h1) - set(h2)) == 1 and len(set(h2) - set(h1)) == 1
    assert len(set(h1.values()) & set(h2.values())) == 2


def test_radar_scene_mount_and_heading_make_the_radar_pose(tmp_path):
    """A [radar] scene becomes a rig; the radar's world pose is the turned ego times the mount."""
    from simtest.frames import rotation_from_rpy

    c = load_campaign(_campaign(tmp_path, "[grid]\nego_heading_deg = [90.0]\nego_speed_mps = [2.0]\n"
                                          "ego_lateral_m = [1.0]\nradar_height_m = [0.5]\nradar_yaw_deg = [-30.0]"))
    (row,) = write_scenes(c, tmp_path / "o").values()
    sc = load_scene(row["scene_file"])
    assert sc.ego.velocity_mps == pytest.approx((0.0, 2.0, 0.0), abs=1e-9)  # the speed along the turned heading
    assert sc.ego.position_m == pytest.approx((-1.0, 0.0, 0.0), abs=1e-9)   # 1 m left of a heading of +y
    R = rotation_from_rpy(*sc.ego.rpy_rad) @ rotation_from_rpy(*sc.radar.rpy_rad)
    boresight = R @ np.array([1.0, 0.0, 0.0])
    assert math.degrees(math.atan2(boresight[1], boresight[0])) == pytest.approx(60.0)
    p_radar = np.asarray(sc.ego.position_m) + rotation_from_rpy(*sc.ego.rpy_rad) @ np.asarray(sc.radar.position_m)
    assert p_radar == pytest.approx([-1.0, 0.0, 0.5], abs=1e-9)


def test_traffic_count_and_density_reach_highway_env(tmp_path):
    from simtest.motion import simulate_highway

    c = load_campaign(_campaign(tmp_path, "[grid]\ntraffic_vehicles = [3, 9]\ntraffic_density = [0.5, 2.0]\n"
                                          "radar_pitch_deg = [2.0]", scene=HIGHWAY, base="highway"))
    spans = {}
    for r in write_scenes(c, tmp_path / "o").values():
        v = r["spec"]["values"]
        sc = load_scene(r["scene_file"])
        assert sc.traffic.config["vehicles_count"] == v["traffic_vehicles"]
        assert sc.traffic.config["vehicles_density"] == v["traffic_density"]
        assert sc.radar.rpy_rad[1] == pytest.approx(math.radians(2.0))
        if v["traffic_vehicles"] == 9:
            tracks = simulate_highway(sc.traffic.env_id, sc.traffic.config, 0.2, sc.seed)
            assert len(tracks) == 9 + 1  # the traffic and the ego
            x = [t.position_xy_m[0, 0] for t in tracks.values()]
            spans[v["traffic_density"]] = max(x) - min(x)
    assert spans[0.5] > 1.5 * spans[2.0]  # four times the density: the same vehicles on a shorter stretch


def test_a_variant_the_scene_loader_refuses_stops_the_campaign_before_it_runs(tmp_path, capsys):
    from simtest.campaign.runner import check_scenes

    scene = tmp_path / "corner_box.toml"
    scene.write_text(CORNER.read_text() + '\n[[objects]]\nname = "wall"\nshape = "box"\nsize_m = [2.0, 1.0, 3.0]\n'
                     'position_m = [0.0, 3.0, 1.5]\nmaterial = "concrete"\n')
    c = load_campaign(_campaign(tmp_path, "[grid]\nego_lateral_m = [0.0, 3.0]", scene=scene))
    rows = write_scenes(c, tmp_path / "o")
    with pytest.raises(ScenarioError, match=r"sequence corner-\w+: .*the radar is inside box 'wall'"):
        check_scenes(c, rows)
    assert main(["campaign", str(c.source), "-o", str(tmp_path / "run"), "--workers", "1", "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the radar is inside box 'wall'" in err
    assert not (tmp_path / "run" / "index.json").exists()  # nothing ran


def _fake_index(tmp_path: Path) -> Path:
    """An index of five rows (train done, validation done, test done, train failed, train pending) and stores."""
    from simtest.campaign.index import FORMAT, write_index

    rows = []
    for k, (split, status) in enumerate([("train", "done"), ("validation", "done"), ("test", "done"),
                                         ("train", "failed"), ("train", "pending"), ("train", "done")]):
        name = f"s{k}"
        if status == "done":
            (tmp_path / name).mkdir()
            (tmp_path / name / "manifest.json").write_text("{}")
        rows.append({"name": name, "store": name, "split": split, "status": status, "scene_file": f"/x/{name}.toml",
                     "scene_sha256": "0" * 64, "spec": {"name": name, "base": "b", "scene": "b.toml", "frames": 2,
                                                        "values": {"seed": k, "radar_preset": "default"},
                                                        "split": split},
                     **({"truth_digest": "a" * 64, "store_digest": "b" * 64, "frames": 2, "seconds": 1.5, "pid": 7}
                        if status == "done" else {"error": "boom"} if status == "failed" else {})})
    write_index(tmp_path, {"format": FORMAT, "campaign": "t", "campaign_file": "/x/c.toml", "campaign_sha256": "c",
                           "sequences": rows})
    return tmp_path / "index.json"


def test_index_reader_gives_the_done_stores_of_a_split_from_json_and_parquet(tmp_path):
    import pyarrow.parquet as pq

    from simtest.campaign.index import read_index, stores

    idx = _fake_index(tmp_path)
    for path in (idx, tmp_path / "index.parquet", tmp_path):
        assert stores(path) == [tmp_path / n for n in ("s0", "s1", "s2", "s5")]
        assert stores(path, "train") == [tmp_path / "s0", tmp_path / "s5"]
        assert stores(path, "validation") == [tmp_path / "s1"] and stores(path, "test") == [tmp_path / "s2"]
    table = pq.read_table(tmp_path / "index.parquet")
    assert table.column("value.seed").to_pylist() == [0, 1, 2, 3, 4, 5] and str(table.schema.field("value.seed")
                                                                                 .type) == "int64"
    assert table.column("status").to_pylist() == ["done", "done", "done", "failed", "pending", "done"]
    assert table.schema.metadata[b"campaign"] == b"t"
    js, pa_rows = read_index(idx)["sequences"], read_index(tmp_path / "index.parquet")["sequences"]
    for a, b in zip(js, pa_rows):
        assert a == b  # the table copy gives back every field


@pytest.mark.parametrize("damage, needle", [
    (lambda p: p.unlink(), "no campaign index here"),
    (lambda p: p.write_text("{not json"), "damaged campaign index"),
    (lambda p: p.write_text('{"format": "other", "sequences": []}'), "not a campaign index"),
    (lambda p: p.write_text(p.read_text().replace('"split": "test"', '"split": "tset"', 1)), "has split 'tset'"),
    (lambda p: shutil.rmtree(p.parent / "s1"), "sequence s1 is done but its store"),
])
def test_a_missing_or_damaged_index_is_one_line_naming_it(tmp_path, damage, needle):
    from simtest.campaign.index import stores
    from simtest.errors import StoreError

    idx = _fake_index(tmp_path)
    damage(idx)
    with pytest.raises(StoreError) as exc:
        stores(idx)
    assert str(exc.value).startswith(str(idx)) and needle in str(exc.value) and "\n" not in str(exc.value)


def test_train_generator_takes_an_index_for_its_stores(tmp_path, capsys):
    from mmemp.cli import main as mmemp_main
    from mmemp.errors import MmempError
    from mmemp.models.cli import training_stores

    idx = _fake_index(tmp_path)
    assert training_stores([], None, str(idx)) == ([str(tmp_path / "s0"), str(tmp_path / "s5")],
                                                  [str(tmp_path / "s1")])
    assert training_stores([], ["v"], str(idx))[1] == ["v"]  # an explicit --val wins
    assert training_stores(["a", "b"], None, None) == (["a", "b"], None)
    with pytest.raises(MmempError, match="exclude each other"):
        training_stores(["a"], None, str(idx))
    with pytest.raises(MmempError, match="give training stores"):
        training_stores([], None, None)
    missing = tmp_path / "nowhere" / "index.json"
    assert mmemp_main(["train", "generator", "--index", str(missing), "-o", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {missing}: no campaign index here") and err.count("\n") == 1


@pytest.mark.parametrize("body, needle", [
    ("[grid]\nsed = [1]", "[grid] unknown key 'sed' (did you mean 'seed'?)"),
    ("[grid]\nscattering = { floor = [1.5] }", "[grid.scattering.floor[0].v] must be <= 1"),
    ("[grid]\nscattering = { flor = [0.5] }", "no object, actor or material of the base scene is named 'flor'"),
    ("[random]\ndraws = 2\nseed = { min = 5, max = 1 }", "[random.seed.max] max (1) must be >= min (5)"),
    ("[split]\nby = \"geometry\"\ntest = [\"nowhere\"]", "[split.test] unknown base 'nowhere'"),
    ("[grid]\nseed = [1, 1]", "are identical"),
    ("[grid]\nradar_height_m = [6.0]", "[grid.radar_height_m[0].v] must be <= 5 m"),
    ("[grid]\nactor_kind = { reflector = [\"bus\"] }", "'bus' is not one of car, truck, cyclist, pedestrian"),
    ("[grid]\nactor_kind = { reflector = [\"car\"] }", "the scene has no actor named 'reflector'"),
    ("[grid]\nactors_count = [1]", "actors_count: 1 asked for, but the base scene has 0 [[actors]]"),
    ("[grid]\ntraffic_vehicles = [4]", "traffic_vehicles: the base scene has no [traffic]"),
    ("[random]\nego_lateral_m = { min = -60.0, max = 0.0 }", "[random.ego_lateral_m.min] must be >= -50 m"),
])
def test_bad_campaigns_are_one_line_and_exit_2(tmp_path, capsys, body, needle):
    p = _campaign(tmp_path, body)
    assert main(["campaign", str(p), "-o", str(tmp_path / "out"), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and needle in err, err


def test_gpu_without_a_cuda_device_is_one_line_before_anything_runs(tmp_path, capsys):
    from simtest.llvm import cuda_available

    if cuda_available():
        pytest.skip("this machine has a CUDA device")
    p = _campaign(tmp_path, "[grid]\nseed = [1]")
    assert main(["campaign", str(p), "-o", str(tmp_path / "out"), "--gpu", "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "no CUDA device" in err, err
    assert not (tmp_path / "out").exists()


def test_backend_maps_cpu_variant_names_and_refuses_unknown_backends(monkeypatch):
    from simtest.errors import UsageError
    from simtest.llvm import BACKEND_ENV, variant_name

    monkeypatch.delenv(BACKEND_ENV, raising=False)
    assert variant_name("llvm_ad_mono_polarized") == "llvm_ad_mono_polarized"
    monkeypatch.setenv(BACKEND_ENV, "cuda")
    assert variant_name("llvm_ad_mono_polarized") == "cuda_ad_mono_polarized"
    assert variant_name("llvm_ad_rgb") == "cuda_ad_rgb"
    assert variant_name("scalar_rgb") == "scalar_rgb"
    monkeypatch.setenv(BACKEND_ENV, "metal")
    with pytest.raises(UsageError, match="SIMTEST_BACKEND=metal"):
        variant_name("llvm_ad_rgb")


def test_local_ray_run_equals_generate_and_resume_redoes_only_the_deleted_store(tmp_path):
    camp = _campaign(tmp_path, "[grid]\nseed = [1, 2]\n\n[split]\nby = \"seed\"\nvalidation = [2]",
                     scene=_light_corner(tmp_path))
    camp.write_text(camp.read_text().replace('name = "t"', 'name = "t"\nframes = 2'))
    out = tmp_path / "run"
    assert main(["campaign", str(camp), "-o", str(out), "--workers", "2", "-q"]) == 0
    index = json.loads((out / "index.json").read_text())
    rows = index["sequences"]
    assert [r["status"] for r in rows] == ["done", "done"] and all(r["frames"] == 2 for r in rows)
    assert all(0 < r["cpu_seconds"] and r["threads"] == default_threads(2) for r in rows)
    # the seed draws thermal noise only: same truth (geometry, paths, cell energies), different radar cubes
    assert rows[0]["truth_digest"] == rows[1]["truth_digest"]
    assert rows[0]["store_digest"] != rows[1]["store_digest"]
    for r in rows:
        man = json.loads((out / r["name"] / "manifest.json").read_text())
        assert man["scene_sha256"] == r["scene_sha256"] and man["seed"] == r["spec"]["values"]["seed"]

    # the same scene file through `simtest generate` gives the same truth and store
    ref = tmp_path / "ref"
    _generate(rows[1]["scene_file"], ref)
    d = digests(ref)
    assert d["truth_digest"] == rows[1]["truth_digest"] and d["store_digest"] == rows[1]["store_digest"]

    # a deleted store is the only one redone by --resume
    shutil.rmtree(out / rows[0]["name"])
    assert main(["campaign", str(camp), "-o", str(out), "--workers", "1", "-q"]) == 2  # needs --resume
    assert main(["campaign", str(camp), "-o", str(out), "--workers", "1", "--resume", "-q"]) == 0
    again = json.loads((out / "index.json").read_text())["sequences"]
    assert again[1] == rows[1]  # untouched row: same pid, seconds, digests
    assert again[0]["pid"] != rows[0]["pid"] or again[0]["seconds"] != rows[0]["seconds"]
    assert again[0]["truth_digest"] == rows[0]["truth_digest"]
    assert again[0]["store_digest"] == rows[0]["store_digest"]

    # the index as training input: the train split trains, the validation split validates
    from mmemp.cli import main as mmemp_main
    from simtest.campaign.index import stores

    assert stores(out / "index.parquet", "train") == [out / rows[0]["name"]]
    assert stores(out / "index.json", "validation") == [out / rows[1]["name"]]
    run = tmp_path / "train"
    assert mmemp_main(["train", "generator", "--index", str(out / "index.json"), "-o", str(run), "--epochs", "1",
                       "--batch-size", "2", "--mode", "plain", "--features", "rdm", "--base-channels", "4",
                       "--depth", "1", "--threads", "1", "-q"]) == 0
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["train_stores"] == [str(out / rows[0]["name"])] and cfg["val_stores"] == [str(out / rows[1]["name"])]
    assert cfg["train_frames"] == 2 and cfg["val_frames"] == 2 and (run / "best.pt").is_file()


@pytest.mark.slow
def test_a_worker_killed_mid_sequence_is_retried_and_gives_the_undisturbed_store(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    import psutil

    camp = _campaign(tmp_path, "[grid]\nseed = [4]", scene=_light_corner(tmp_path))
    camp.write_text(camp.read_text().replace('name = "t"', 'name = "t"\nframes = 6'))
    out = tmp_path / "run"
    name = load_campaign(camp).sequences[0].name
    proc = subprocess.Popen([sys.executable, "-m", "simtest.cli", "campaign", str(camp), "-o", str(out),
                             "--workers", "1", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and time.monotonic() < deadline and proc.poll() is None:
        if (out / name / "frames" / "radar" / "000001.json").exists():
            workers = [p for p in psutil.Process(proc.pid).children(recursive=True)
                       if "run_sequence" in " ".join(p.cmdline())]
            if workers:
                killed = workers[0].pid
                workers[0].send_signal(signal.SIGKILL)
        time.sleep(0.05)
    stdout, stderr = proc.communicate(timeout=300)
    assert killed is not None, "the worker finished before it could be killed; give the scene more frames"
    assert proc.returncode == 0, stderr
    row = json.loads((out / "index.json").read_text())["sequences"][0]
    assert row["status"] == "done" and row["pid"] != killed and row["frames"] == 6
    ref = tmp_path / "ref"
    _generate(row["scene_file"], ref)
    d = digests(ref)
    assert d["truth_digest"] == row["truth_digest"] and d["store_digest"] == row["store_digest"]


def test_dry_run_prints_a_table_with_a_header_rounded_values_and_the_counts(tmp_path, capsys):
    root = Path(__file__).resolve().parents[1]
    assert main(["campaign", str(root / "scenes" / "campaigns" / "urban_small.toml"), "-o", str(tmp_path / "o"),
                 "--dry-run"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split()[:4] == ["sequence", "split", "frames", "scene"]
    assert lines[-1].startswith("6 sequences (2 train, 2 validation, 2 test)")
    rows = lines[1:-1]
    values = [v.rstrip(",").split("=")[1] for r in rows for v in r.split()[4:] if "=" in v]
    numbers = []
    for v in values:
        try:
            numbers.append(float(v))
        except ValueError:  # a kind name
            continue
    assert len(rows) == 6 and numbers and all(x == float(f"{x:.4g}") for x in numbers)  # 4 significant digits
