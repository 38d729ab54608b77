"""``mmemp compare``: scored points directories grouped by method, drive and seed; drive-level verdicts."""

import json
import shutil
from pathlib import Path

import pytest

from mmemp.cli import main
from tests.conftest import TINY_OBJECTS, scene_toml


@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> list[Path]:
    """Three tiny radar stores (different seeds, the target moved): three drives."""
    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene

    root = tmp_path_factory.mktemp("compare_drives")
    out = []
    for k in range(3):
        objects = [dict(TINY_OBJECTS[0], position_m=[10.0 + 2 * k, 1.0 + k, 1.0]), *TINY_OBJECTS[1:]]
        scene = root / f"scene{k}.toml"
        scene.write_text(scene_toml(objects, frames={"count": 2, "period_s": 0.1}, seed=5 + k, name=f"d{k}"))
        out.append(simulate_radar(load_scene(scene), root / f"drive{k}", progress=False))
    return out


@pytest.fixture(scope="module")
def scored(drives, tmp_path_factory) -> dict[str, list[Path]]:
    """CA- and OS-CFAR points of every drive, scored against the radar truth."""
    root = tmp_path_factory.mktemp("compare_points")
    out: dict[str, list[Path]] = {"ca-cfar": [], "os-cfar": []}
    for k, store in enumerate(drives):
        for method in out:
            pdir = root / f"{method}_{k}"
            assert main(["baseline", str(store), "--method", method, "-o", str(pdir), "-q"]) == 0
            assert main(["evaluate", str(store), "--points", str(pdir), "-q"]) == 0
            out[method].append(pdir)
    return out


def test_compare_end_to_end_on_three_drives(scored, tmp_path, capsys):
    out = tmp_path / "cmp.json"
    args = [str(p) for p in scored["os-cfar"] + scored["ca-cfar"]]
    assert main(["compare", *args, "--json", str(out), "--boot", "200"]) == 0
    text = capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["baseline"] == "ca-cfar" and doc["methods"] == ["os-cfar", "ca-cfar"]
    assert sorted({r["drive"] for r in doc["inputs"]}) == ["drive0", "drive1", "drive2"]
    (rp,) = [c for c in doc["comparisons"] if c["metric"] == "rpcdl_pct"]
    assert rp["n_drives"] == 3 and rp["n_seeds"] == {"os-cfar": 1, "ca-cfar": 1} and rp["n_frames"] == 12
    assert rp["family"] == 3 and rp["verdict"] == "underpowered (3 drives)"  # 2/2^3 cannot reach 5 %
    e = doc["estimates"]["ca-cfar"]["rpcdl_pct"]
    frames = [f["rpcdl_pct"] for p in scored["ca-cfar"] for f in json.loads((p / "metrics.json").read_text())["frames"]]
    assert e["mean"] == pytest.approx(sum(frames) / len(frames))  # two frames a drive: the drive means' mean
    assert "underpowered (3 drives)" in text and "os-cfar vs ca-cfar" in text


def _fake_drive(src: Path, dst: Path, k: int, shift: float) -> Path:
    """A copy of a scored points directory that claims another drive (store identity k) with RPCDL shifted."""
    shutil.copytree(src, dst)
    pj = json.loads((dst / "points.json").read_text())
    pj["store"] = {**pj["store"], "seed": 1000 + k, "path": f"/data/fake_drive{k}"}
    (dst / "points.json").write_text(json.dumps(pj))
    m = json.loads((dst / "metrics.json").read_text())
    for f in m["frames"]:
        f["rpcdl_pct"] = 50.0 + shift + 0.3 * k + 0.1 * f["index"]
    (dst / "metrics.json").write_text(json.dumps(m))
    return dst


def test_compare_with_seeds_and_enough_drives_gives_holds(scored, tmp_path, capsys):
    """Eight drives, three seeds of a method well above a one-run baseline: the verdict holds."""
    src = scored["ca-cfar"][0]
    args = []
    for k in range(8):
        for s in range(3):
            args.append(f"{_fake_drive(src, tmp_path / f'gen_s{s}_d{k}', k, 10.0 + 0.2 * s)}=gen:{s}")
        args.append(str(_fake_drive(src, tmp_path / f'cfar_d{k}', k, 0.0)))
    assert main(["compare", *args, "--metric", "rpcdl_pct", "--boot", "300", "--json", str(tmp_path / "c.json")]) == 0
    (c,) = json.loads((tmp_path / "c.json").read_text())["comparisons"]
    assert (c["a"], c["b"], c["n_drives"], c["n_seeds"]) == ("gen", "ca-cfar", 8, {"gen": 3, "ca-cfar": 1})
    assert c["delta"] == pytest.approx(10.2)
    assert c["verdict"] == "holds" and c["p_holm"] < 0.05 and c["ci"][0] > 0
    # against itself renamed: no difference, with its MDE
    args2 = [a for a in args if a.endswith("=gen:0")] + [a.replace("=gen:0", "=copy:0") for a in args
                                                         if a.endswith("=gen:0")]
    capsys.readouterr()
    assert main(["compare", *args2, "--metric", "rpcdl_pct", "--boot", "200"]) == 0
    assert "no difference shown (MDE" in capsys.readouterr().out


def test_compare_bad_input_is_one_error_line(scored, tmp_path, capsys):
    one = str(scored["ca-cfar"][0])
    cases = [
        ([one], "one method only"),
        ([one, one + "=x:abc"], "the seed after ':' must be an integer"),
        ([one, one], "is also given by"),
        ([one, str(scored["os-cfar"][0]), "--truth", "camera"], "no metrics_camera.json"),
        ([one, str(tmp_path / "nothing")], "nothing"),
        ([one, str(scored["os-cfar"][0]), "--metric", "bogus"], "--metric bogus"),
        ([one, str(scored["os-cfar"][0]), "--baseline", "zzz"], "--baseline zzz"),
    ]
    for argv, msg in cases:
        capsys.readouterr()
        assert main(["compare", *argv]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and msg in err[0], (argv, err)
