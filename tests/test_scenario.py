"""Scene files: valid ones load into frozen configs, bad ones fail in one line naming the key."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from simtest.errors import LLVMNotFoundError, ScenarioError
from simtest.scenario import ScenarioWarning, Shape, load_scene

ROOT = Path(__file__).resolve().parents[1]
BOX = {"name": "car", "shape": "box", "size_m": [4, 2, 1.5], "position_m": [10, 0, 0.75], "material": "metal"}


@pytest.mark.parametrize("scene", sorted((ROOT / "scenes").glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_scenes_load(scene):
    sc = load_scene(scene)
    assert sc.objects and sc.frames.count >= 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.seed = 5  # type: ignore[misc]


def test_objects_parse_with_units(write_scene):
    sc = load_scene(write_scene([dict(BOX, rpy_deg=[0, 0, 90], velocity_mps=[-3, 0, 0])]))
    obj = sc.objects[0]
    assert obj.shape is Shape.BOX and obj.moving
    assert obj.rpy_rad[2] == pytest.approx(1.5707963, abs=1e-6)
    assert obj.position_at(0.5)[0] == pytest.approx(8.5)


@pytest.mark.parametrize("objects, radar, message", [
    ([dict(BOX, sise_m=[1, 1, 1])], None, "[objects[0]] unknown key 'sise_m' (did you mean 'size_m'?)"),
    ([dict(BOX, position_m="here")], None, "[objects[0].position_m] must be a list of 3 numbers"),
    ([dict(BOX, material="brick")], None, "material 'brick' has no ITU parameters at 77 GHz"),
    ([dict(BOX, material="unobtainium")], None, "[objects[0].material] 'unobtainium' is not one of"),
    ([dict(BOX, shape="sphere")], None, "[objects[0].shape] 'sphere' is not one of"),
    ([{"name": "m", "shape": "mesh", "file": "nope.ply", "position_m": [0, 0, 0], "material": "metal"}], None,
     "[objects[0].file] mesh file 'nope.ply' not found"),
    ([BOX], {"preset": "defualt"}, "[radar.preset] unknown radar preset 'defualt'"),
    ([BOX], {"position_m": [0, 0]}, "[radar.position_m] must be a list of 3 numbers"),
    ([dict(BOX, scattering_coefficient=2.0)], None, "[objects[0].scattering_coefficient] must be <= 1, got 2"),
])
def test_bad_input_is_one_line_naming_the_key(write_scene, objects, radar, message):
    path = write_scene(objects, radar=radar)
    with pytest.raises(ScenarioError) as err:
        load_scene(path)
    text = str(err.value)
    assert "\n" not in text and str(path) in text and message in text


def test_type_errors_and_missing_tables(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text('[scene]\nname = "x"\n[frames]\ncount = "three"\nperiod_s = 0.1\n[radar]\nposition_m = [0,0,1]\n')
    with pytest.raises(ScenarioError, match=r"\[frames.count\] must be an integer"):
        load_scene(p)
    p.write_text("[scene\n")
    with pytest.raises(ScenarioError, match="invalid TOML"):
        load_scene(p)
    with pytest.raises(ScenarioError, match="file not found"):
        load_scene(tmp_path / "missing.toml")


def test_targets_beyond_unambiguous_range_or_velocity_warn(write_scene):
    with pytest.warns(ScenarioWarning, match="beyond the unambiguous range"):
        load_scene(write_scene([dict(BOX, position_m=[70, 0, 0.75])]))
    with pytest.warns(ScenarioWarning, match="Doppler aliases"):
        load_scene(write_scene([dict(BOX, velocity_mps=[-30, 0, 0])]))


def test_importing_simtest_does_not_load_drjit():
    code = ("import sys, simtest, simtest.scenario, simtest.store, simtest.cli, simtest.report, simtest.pipeline;"
            "from simtest.scenario import load_scene; load_scene('scenes/street_canyon.toml');"
            "assert 'drjit' not in sys.modules and 'mitsuba' not in sys.modules, 'heavy import'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_llvm_discovery(monkeypatch, tmp_path):
    from simtest import llvm

    monkeypatch.setattr(llvm, "_SEARCH", (str(tmp_path / "libLLVM*.so*"),))
    env: dict[str, str] = {}
    (tmp_path / "libLLVM-15.so.1").write_bytes(b"")
    with pytest.raises(LLVMNotFoundError, match="apt-get install -y libllvm19"):
        llvm.configure_llvm(env)
    (tmp_path / "libLLVM.so.19.1").write_bytes(b"")
    assert llvm.configure_llvm(env) == str(tmp_path / "libLLVM.so.19.1") == env["DRJIT_LIBLLVM_PATH"]
    env = {"DRJIT_LIBLLVM_PATH": str(tmp_path / "libLLVM-15.so.1")}
    with pytest.raises(LLVMNotFoundError, match="is LLVM 15"):
        llvm.configure_llvm(env)


RIG = """[scene]
name = "r"
[frames]
count = 2
period_s = 0.1
[ego]
{ego}
[sensors.radar]
position_m = [2, 0, 0.6]
{extra}
[[objects]]
name = "floor"
shape = "plane"
size_m = [10, 10]
position_m = [5, 0, 0]
material = "concrete"
"""


@pytest.mark.parametrize("ego, extra, message", [
    ("waypoints_xy_m = [[0, 0]]\nspeeds_mps = 1.0", "", "[ego.waypoints_xy_m] must be a list of at least two"),
    ("waypoints_xy_m = [[0, 0], [5, 0]]\nspeeds_mps = [1.0]", "", "[ego.speeds_mps] must be a number or a list of 2"),
    ('source = "traffic"', "", "[ego] source = \"traffic\" needs a [traffic] table"),
    ("position_m = [0, 0, 0]", "[sensors.camera]\nposition_m = [1, 0, 1]\nhfov = 60",
     "[sensors.camera] unknown key 'hfov' (did you mean 'hfov_deg'?)"),
    ("position_m = [0, 0, 0]", "[sensors.imu]\nposition_m = [0, 0, 0]\nrate_hz = -5",
     "[sensors.imu.rate_hz] must be > 0"),
    ("position_m = [0, 0, 0]", '[[actors]]\nname = "a"\nkind = "horse"\nposition_m = [1, 0, 0]',
     "[actors[0].kind] 'horse' is not one of car, truck, cyclist, pedestrian"),
])
def test_rig_errors_name_the_key(tmp_path, ego, extra, message):
    p = tmp_path / "rig.toml"
    p.write_text(RIG.format(ego=ego, extra=extra))
    with pytest.raises(ScenarioError) as err:
        load_scene(p)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_rig_and_lone_radar_are_exclusive(tmp_path):
    p = tmp_path / "both.toml"
    p.write_text(RIG.format(ego="position_m = [0, 0, 0]", extra="[radar]\nposition_m = [0, 0, 1]"))
    with pytest.raises(ScenarioError, match=r"either \[radar\]"):
        load_scene(p)


# -- totality: bounds, names, consistency ------------------------------------------------------
POINT = {"name": "p", "shape": "point", "rcs_m2": 1.0, "position_m": [10, 0, 1]}


@pytest.mark.parametrize("objects, radar, frames, message", [
    ([dict(BOX, size_m=[4, float("nan"), 1])], None, None, "[objects[0].size_m[1]] must be a finite number"),
    ([dict(BOX, position_m=[float("inf"), 0, 0])], None, None, "[objects[0].position_m[0]] must be a finite"),
    ([dict(POINT, rcs_m2=float("nan"))], None, None, "[objects[0].rcs_m2] must be a finite number"),
    ([dict(BOX, thickness_m=0)], None, None, "[objects[0].thickness_m] must be > 0"),
    ([dict(BOX, scattering_coefficient=True)], None, None, "[objects[0].scattering_coefficient] must be a number"),
    ([dict(BOX, velocity_mps=[0, 0, "1.5"])], None, None, "got the string '1.5'; write it without quotes"),
    ([dict(BOX, velocity_mps=[300, 300, 0])], None, None, "speed 424.3 m/s is above the limit of 340 m/s"),
    ([BOX], None, {"count": 10**9}, "[frames.count] must be <= 100000, got 1000000000"),
    ([BOX], None, {"count": True}, "[frames.count] must be an integer"),
    ([BOX], None, {"period_s": float("inf")}, "[frames.period_s] must be a finite number"),
    ([BOX], None, {"period_s": 0.001}, "[frames.period_s] must be >= the radar frame's duration (3.46 ms"),
    ([dict(BOX, name="../car")], None, None, "[objects[0].name] '../car' is not a valid name"),
    ([dict(BOX, name="x" * 65)], None, None, "is not a valid name"),
    ([dict(BOX, name=".car")], None, None, "is not a valid name"),
    ([dict(BOX, name="radar_tx")], None, None, "is one the simulator gives its own devices"),
    ([dict(BOX, name="obj3")], None, None, "is one the simulator gives its own devices"),
    ([dict(POINT, position_m=[0.02, 0, 1.0])], None, None, "point target 'p' is closer to the radar than its"),
    ([dict(BOX, position_m=[0.5, 0, 1.0])], None, None, "the radar is inside box 'car' at t = 0 s"),
    ([dict(BOX, position_m=[5, 0, 1.0], velocity_mps=[-10, 0, 0])], None, {"count": 10},
     "the radar is inside box 'car' at t = 0.3 s"),
    ([{"name": "pole", "shape": "cylinder", "radius_m": 0.2, "height_m": 3, "position_m": [0.1, 0.1, 1],
       "material": "metal"}], None, None, "the radar is inside cylinder 'pole'"),
])
def test_nonsense_is_refused_in_one_line(write_scene, objects, radar, frames, message):
    path = write_scene(objects, radar=radar, frames=frames)
    with pytest.raises(ScenarioError) as err:
        load_scene(path)
    text = str(err.value)
    assert "\n" not in text and str(path) in text and message in text, text


def test_dotted_names_and_near_misses_load(write_scene):
    sc = load_scene(write_scene([dict(BOX, name="car.1"), dict(POINT, position_m=[0.2, 0, 1.0])],
                                frames={"count": 100_000}))
    assert sc.object_names() == ["car.1", "p"] and sc.frames.count == 100_000


def test_huge_frame_count_is_checked_fast(write_scene):
    import time

    t = time.perf_counter()
    with pytest.warns(ScenarioWarning, match=r"'car' is 51.4 m from the radar at t=6.90 s"):
        load_scene(write_scene([dict(BOX, velocity_mps=[6, 0, 0])], frames={"count": 100_000}))
    assert time.perf_counter() - t < 1.0


def _naive_ambiguity(r0, dv, t0, period, n, max_range, max_speed):
    import numpy as np

    for k in range(n):
        rel = r0 + dv * (t0 + k * period)
        dist = float(np.linalg.norm(rel))
        v_rad = -float(np.dot(dv, rel / max(dist, 1e-9)))
        if dist > max_range:
            return "range", k
        if abs(v_rad) > max_speed:
            return "velocity", k
    return None


def test_closed_form_ambiguity_matches_the_frame_loop():
    import numpy as np

    from simtest.scenario.loader import ambiguity

    rng = np.random.default_rng(4)
    hits = set()
    for _ in range(400):
        r0 = rng.uniform(-60, 60, 3)
        dv = rng.uniform(-30, 30, 3) * rng.integers(0, 2)
        t0, period, n = rng.uniform(-2, 2), rng.uniform(0.01, 0.5), int(rng.integers(1, 60))
        got = ambiguity(r0, dv, t0, period, n, 40.0, 18.0)
        want = _naive_ambiguity(r0, dv, t0, period, n, 40.0, 18.0)
        assert (got[:2] if got else None) == want, (r0, dv, t0, period, n)
        hits.add(want[0] if want else None)
    assert hits == {"range", "velocity", None}


def test_point_occluder_matches_the_world():
    from simtest.scenario.limits import POINT_OCCLUDER_M
    from simtest.world.meshes import POINT_TARGET_SIZE_M

    assert POINT_OCCLUDER_M == POINT_TARGET_SIZE_M


@pytest.mark.parametrize("ego, extra, message", [
    ("position_m = [0, 0, 0]", '[[actors]]\nname = "a"\nkind = "car"\nposition_m = [9, 0, 0]\nmaterial = "brick"',
     "[actors[0].material] material 'brick' has no ITU parameters at 77 GHz"),
    ("position_m = [0, 0, 0]", "[sensors.imu]\nposition_m = [0, 0, 0]\npreset = \"consumr\"",
     "[sensors.imu.preset] unknown IMU preset 'consumr'"),
    ("position_m = [0, 0, 0]", "[sensors.camera]\nposition_m = [1, 0, 1]\nwidth = 100000",
     "[sensors.camera.width] must be <= 8192"),
    ("waypoints_xy_m = [[0, 0], [0, 0]]\nspeeds_mps = 1.0", "", "consecutive waypoints must differ"),
    ("waypoints_xy_m = [[0, 0], [5, 0]]\nspeeds_mps = [1.0, nan]", "", "[ego.speeds_mps[1]] must be a finite"),
    ("waypoints_xy_m = [[0, 0], [90000, 0]]\nspeeds_mps = 0.1", "", "more than the limit of 3600 s"),
    ('source = "traffic"', '[traffic]\nenv_id = "parking-v0"\nduration_s = 3', "[traffic.env_id] 'parking-v0'"),
    ('source = "traffic"', '[traffic]\nduration_s = 3\nconfig = { lanes_count = "3" }',
     "[traffic.config.lanes_count] must be an integer, got the string '3'"),
    ('source = "traffic"', '[traffic]\nduration_s = 3\nconfig = { vehicles_count = -1 }',
     "[traffic.config.vehicles_count] must be >= 0"),
    ('source = "traffic"', '[traffic]\nduration_s = 3\nconfig = { lanes_count = 3, initial_lane_id = 3 }',
     "[traffic.config.initial_lane_id] must be < lanes_count (3)"),
    ('source = "traffic"', '[traffic]\nduration_s = 1', "the traffic covers 0 to 1 s but the radar frames"),
    ('source = "traffic"', '[traffic]\nduration_s = 3\nconfig = { lanes_cont = 3 }',
     "unknown highway-env setting 'lanes_cont' for highway-v0 (did you mean 'lanes_count'?)"),
])
def test_rig_nonsense_is_refused(tmp_path, ego, extra, message):
    p = tmp_path / "rig.toml"
    p.write_text(RIG.format(ego=ego, extra=extra).replace("count = 2", "count = 20"))
    with pytest.raises(ScenarioError) as err:
        load_scene(p)
    assert message in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_fast_moving_rig_warns_of_doppler_aliasing(tmp_path):
    p = tmp_path / "fast.toml"
    p.write_text(RIG.format(ego="waypoints_xy_m = [[0, 0], [100, 0]]\nspeeds_mps = 25.0", extra=""))
    with pytest.warns(ScenarioWarning, match=r"\[ego\] speed up to 25.0 m/s.*must de-alias it"):
        load_scene(p)


@pytest.mark.parametrize("args, message", [
    (["radar", "scenes/corner_reflector.toml", "-o", "OUT", "--frames", "0"], "--frames must be between 1"),
    (["generate", "scenes/corner_reflector.toml", "-o", "OUT", "--seed", "-1"], "--seed must be between 0"),
    (["radar", "scenes/corner_reflector.toml", "-o", "README.md"], "-o README.md: exists and is not a directory"),
    (["radar", "scenes/corner_reflector.toml", "-o", "OUT", "--frames", "x"], "invalid int value: 'x'"),
    (["generate", "scenes/highway.toml", "-o", "OUT", "--frames", "40"], "use at most 26 frames"),
])
def test_cli_option_mistakes_are_one_line(tmp_path, monkeypatch, capsys, args, message):
    from simtest.cli import main

    monkeypatch.chdir(ROOT)
    args = [str(tmp_path / "out") if a == "OUT" else a for a in args]
    try:
        code = main(args)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith("error: ") and message in err, err
    assert not (tmp_path / "out").exists()


def test_the_documented_example_errors_are_the_real_ones(tmp_path):
    """docs/scenes.md's example error lines, reproduced by `simtest check` on a scene with both mistakes: every
    problem of the file in one run, one line each, unknown keys first, exit status 2."""
    import os
    import re

    documented = [line for line in (Path(__file__).parents[1] / "docs" / "scenes.md").read_text().splitlines()
                  if line.startswith("error: scenes/x.toml: ")]
    assert len(documented) == 2
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "x.toml").write_text(
        '[scene]\nname = "x"\n[frames]\ncount = 2\nperiod_s = 0.1\n[radar]\nposition_m = [0, 0, 1]\n'
        '[[objects]]\nname = "wall"\nshape = "plane"\nsize_m = [4, 3]\nmaterial = "brick"\nposition_m = [10, 0, 1]\n'
        '[[objects]]\nname = "car"\nshape = "box"\nsize_m = [4, 2, 1.5]\nmaterial = "metal"\n'
        'position_m = [12, 4, 0.75]\n'
        '[[objects]]\nname = "van"\nshape = "box"\nsise_m = [5, 2, 2]\nmaterial = "metal"\nposition_m = [15, -4, 1]\n')
    r = subprocess.run([sys.executable, "-m", "simtest.cli", "check", "scenes/x.toml"], cwd=tmp_path,
                       capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    assert r.returncode == 2 and r.stdout == "" and "Traceback" not in r.stderr
    assert r.stderr.splitlines() == documented
    assert re.search(r"unknown key 'sise_m' \(did you mean 'size_m'\?\)", documented[0])


def test_a_misspelt_required_key_is_named_and_every_problem_listed(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        '[scene]\nname = "t"\n[frames]\ncount = 2\nperiod_s = 0.1\n[radar]\nposition_m = [0, 0, 1]\n'
        '[[objects]]\nname = "wall"\nshape = "box"\nmatrial = "metal"\nsize_m = [1, 1, 1]\nposition_m = [10, 0, 1]\n'
        '[[objects]]\nname = "car"\nshape = "box"\nsize_m = [1, 1, 1]\nmaterial = "metal"\nposition_m = [10, 5, 1]\n'
        'scattering_coefficient = 3\n[solver]\nmax_dpth = 3\n')
    with pytest.raises(ScenarioError) as exc:
        load_scene(path)
    lines = str(exc.value).split("\nerror: ")
    assert lines == [f"{path}: [objects[0]] unknown key 'matrial' (did you mean 'material'?)",
                     f"{path}: [solver] unknown key 'max_dpth' (did you mean 'max_depth'?)",
                     f"{path}: [objects[1].scattering_coefficient] must be <= 1, got 3"]
    path.write_text(path.read_text().replace("[radar]", "[rader]"))
    with pytest.raises(ScenarioError, match=r"unknown key 'rader' \(did you mean 'radar'\?\)"):
        load_scene(path)
