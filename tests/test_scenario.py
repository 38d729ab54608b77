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
