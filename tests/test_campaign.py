"""Campaigns: deterministic, validated expansion; a local-Ray run equal to `simtest generate`; resume."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from simtest.campaign import load_campaign
from simtest.campaign.runner import write_scenes
from simtest.cli import main
from simtest.scenario import load_scene
from simtest.store.digest import digests

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "scenes" / "campaigns" / "corner_seeds.toml"
CORNER = ROOT / "scenes" / "corner_reflector.toml"


def _campaign(tmp_path: Path, body: str, name: str = "c.toml", scene: Path = CORNER) -> Path:
    p = tmp_path / name
    p.write_text(f'[campaign]\nname = "t"\n\n[[base]]\nscene = "{scene}"\nname = "corner"\n\n{body}\n')
    return p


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


@pytest.mark.parametrize("body, needle", [
    ("[grid]\nsed = [1]", "[grid] unknown key 'sed' (did you mean 'seed'?)"),
    ("[grid]\nscattering = { floor = [1.5] }", "[grid.scattering.floor[0].v] must be <= 1"),
    ("[grid]\nscattering = { flor = [0.5] }", "no object, actor or material of the base scene is named 'flor'"),
    ("[random]\ndraws = 2\nseed = { min = 5, max = 1 }", "[random.seed.max] max (1) must be >= min (5)"),
    ("[split]\nby = \"geometry\"\ntest = [\"nowhere\"]", "[split.test] unknown base 'nowhere'"),
    ("[grid]\nseed = [1, 1]", "are identical"),
])
def test_bad_campaigns_are_one_line_and_exit_2(tmp_path, capsys, body, needle):
    p = _campaign(tmp_path, body)
    assert main(["campaign", str(p), "-o", str(tmp_path / "out"), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and needle in err, err


def test_local_ray_run_equals_generate_and_resume_redoes_only_the_deleted_store(tmp_path):
    camp = _campaign(tmp_path, "[grid]\nseed = [1, 2]", scene=_light_corner(tmp_path))
    camp.write_text(camp.read_text().replace('name = "t"', 'name = "t"\nframes = 2'))
    out = tmp_path / "run"
    assert main(["campaign", str(camp), "-o", str(out), "--workers", "2", "-q"]) == 0
    index = json.loads((out / "index.json").read_text())
    rows = index["sequences"]
    assert [r["status"] for r in rows] == ["done", "done"] and all(r["frames"] == 2 for r in rows)
    # the seed draws thermal noise only: same truth (geometry, paths, cell energies), different radar cubes
    assert rows[0]["truth_digest"] == rows[1]["truth_digest"]
    assert rows[0]["store_digest"] != rows[1]["store_digest"]
    for r in rows:
        man = json.loads((out / r["name"] / "manifest.json").read_text())
        assert man["scene_sha256"] == r["scene_sha256"] and man["seed"] == r["spec"]["values"]["seed"]

    # the same scene file through `simtest generate` gives the same truth and store
    ref = tmp_path / "ref"
    assert main(["generate", rows[1]["scene_file"], "-o", str(ref), "-q"]) == 0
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
    assert main(["generate", row["scene_file"], "-o", str(ref), "-q"]) == 0
    d = digests(ref)
    assert d["truth_digest"] == row["truth_digest"] and d["store_digest"] == row["store_digest"]
