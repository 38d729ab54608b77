"""The reconstruction of a small simulated sequence: CLI outputs, no truth read, masks, label layout."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from mmemp.labels import read_label, read_meta
from mmemp.recon.cli import main
from mmemp.recon.dvir import Variant
from mmemp.recon.inputs import PoseConfig, ReconInputs
from mmemp.recon.masks import MaskDegradation, segment
from mmemp.recon.output import read_points
from mmemp.recon.pipeline import ReconConfig, reconstruct
from simtest.store import open_sequence

SCENE = """
[scene]
name = "dvir_small"
seed = 5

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
position_m = [15.0, 8.0, 4.0]
material = "concrete"

[[actors]]
name = "car"
kind = "car"
waypoints_xy_m = [[14.0, -8.0], [14.0, 8.0]]
speeds_mps = 8.0
"""


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from conftest import generated_store

    return generated_store(tmp_path_factory, "dvir", SCENE)


def test_cli_writes_points_labels_and_summary(store, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["reconstruct", str(store), "--variant", "ground-plane", "-o", str(out), "-q"]) == 0
    text = capsys.readouterr().out
    assert "ground-plane" in text and "conventional" in text
    man = json.loads((out / "recon" / "manifest.json").read_text())
    assert man["sources"] == ["conventional", "ground-plane"] and man["frames"] == list(range(8))
    pts = read_points(out, "ground-plane", 3)
    n = len(pts["points_world_m"])
    assert n > 50 and pts["points_radar_m"].shape == (n, 3) and pts["radial_velocity_mps"].shape == (n,)
    assert pts["dynamic"].any() and (pts["object_id"][pts["dynamic"]] >= 0).all()
    # moving points have the car's velocity, static ones none
    v = pts["velocity_world_mps"]
    assert np.allclose(v[~pts["dynamic"]], 0) and np.median(v[pts["dynamic"], 1]) == pytest.approx(8.0, abs=1.0)
    for source in ("truth", "conventional", "ground-plane"):
        meta = read_meta(out, source)
        assert meta["shape"] == [256, 64] and meta["frames"] == list(range(8))
        lab = read_label(out, source, 5)
        assert lab.label.shape == (256, 64) and lab.label.dtype == bool and lab.label.any()
    summary = json.loads((out / "recon" / "summary.json").read_text())["sources"]
    gp, conv = summary["ground-plane"], summary["conventional"]
    assert gp["objects_ok"] >= 6 and gp["dyn_cam_median_m"] < 0.4 and gp["trans_median_m"] < 0.05
    assert gp["dyn_cell_recall"] > (conv["dyn_cell_recall"] or 0.0)
    objs = json.loads((out / "recon" / "ground-plane" / "objects.json").read_text())
    assert all("reason" in o and "quality" in o for f in objs for o in f["objects"])


def _untimed(obj: dict) -> dict:
    return {**obj, "quality": {k: v for k, v in obj["quality"].items() if k != "solve_ms"}}


def test_reconstruction_does_not_read_the_truth(store, tmp_path):
    """Change every truth field and the depth maps of a copy: the reconstruction must not change."""
    import zarr

    copy = tmp_path / "copy"
    shutil.copytree(store, copy)
    g = zarr.open_group(copy / "data.zarr", mode="r+")
    rng = np.random.default_rng(0)
    changed = 0

    def perturb(group):
        nonlocal changed
        for _name, item in group.members():
            if isinstance(item, zarr.Group):
                perturb(item)
            elif np.issubdtype(item.dtype, np.floating):
                item[...] = np.asarray(item[...]) + rng.normal(0.0, 3.0, item.shape).astype(item.dtype)
                changed += 1
            elif np.issubdtype(item.dtype, np.integer):
                item[...] = np.asarray(item[...])[::-1] if item.ndim else item[...]
                changed += 1

    perturb(g["truth"])
    g["camera/depth_m"][...] = np.asarray(g["camera/depth_m"][...]) * 0.5
    assert changed > 10
    cfg = ReconConfig(variants=(Variant.GROUND_PLANE, Variant.PAPER_RAYS))
    results = []
    for root in (store, copy):
        r = open_sequence(root, verify=False)  # the copy is altered on purpose: its digests no longer match
        rec = reconstruct(ReconInputs.from_store(r, pose=PoseConfig(seed=3)), cfg)
        results.append(rec)
    a, b = results
    assert a.sources == b.sources
    for s in a.sources:
        for fa, fb in zip(a.frames[s], b.frames[s]):
            assert np.array_equal(fa.points_world, fb.points_world, equal_nan=True)
            assert np.array_equal(fa.velocity_world, fb.velocity_world)
            assert np.array_equal(fa.track_id, fb.track_id)
            assert [_untimed(o) for o in fa.objects] == [_untimed(o) for o in fb.objects]
    # ...while the truth the evaluation reads did change
    assert not np.array_equal(open_sequence(store).truth("camera").T_world_object,
                              open_sequence(copy, verify=False).truth("camera").T_world_object)


def test_mask_degradation(store):
    r = open_sequence(store)
    inst = r.camera(4).instance_id
    car = r.object_names.index("car")
    exact = segment(inst, [car])
    assert set(np.unique(exact)) == {-1, car}
    grown = segment(inst, [car], MaskDegradation(dilate_px=2))
    shrunk = segment(inst, [car], MaskDegradation(erode_px=2))
    assert (shrunk == car).sum() < (exact == car).sum() < (grown == car).sum()
    assert (segment(inst, [car], MaskDegradation(missed_ids=(car,))) == -1).all()
    inp = ReconInputs.from_store(r, masks=MaskDegradation(miss_prob=1.0))
    assert (inp.seg == -1).all()
    rec = reconstruct(inp, ReconConfig(variants=(Variant.GROUND_PLANE,)))
    assert all(not fp.dynamic.any() and not fp.objects for fp in rec.frames["ground-plane"])


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["reconstruct", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.count("\n") == 1
    assert main(["reconstruct", str(tmp_path), "--variant", "bogus"]) == 2
    assert main(["reconstruct", str(tmp_path), "--window", "1"]) == 2
