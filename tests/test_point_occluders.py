"""Point targets' occluder cubes (``occluder_m``): declared, traced as declared, and a target hidden behind another
point target's cube is warned of by ``simtest check`` and the simulation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import scene_toml

from simtest.cli import main
from simtest.errors import ScenarioError
from simtest.scenario import load_scene
from simtest.scenario.limits import POINT_OCCLUDER_M
from simtest.world.model import build_world
from simtest.world.radio_scene import RadioScene, point_shadow_message

SOLVER = {"max_depth": 1, "rcs_samples": 2000}


def targets(positions, occluder_m=None, velocities=None) -> list[dict]:
    out = []
    for i, p in enumerate(positions):
        o = {"name": f"t{int(p[0])}", "shape": "point", "rcs_m2": 10.0, "position_m": [float(x) for x in p]}
        if occluder_m is not None:
            o["occluder_m"] = occluder_m
        if velocities is not None:
            o["velocity_mps"] = velocities[i]
        out.append(o)
    return out


def load(tmp_path, objects, **kw):
    path = tmp_path / "scene.toml"
    path.write_text(scene_toml(objects, solver=SOLVER, **kw))
    return load_scene(path)


def traced(scenario):
    """(warnings raised while building the radio scene, object ids of the paths at t = 0)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rs = RadioScene(scenario)
    p = rs.paths_at(0.0)
    return [str(w.message) for w in caught], p, sorted(set(p.objects[p.objects >= 0].tolist()))


BORESIGHT = [(10, 0, 1), (20, 0, 1), (40, 0, 1)]   # the radar at (0, 0, 1)


def test_targets_on_one_line_of_sight_warn_and_give_one_path_with_the_default_occluder(tmp_path):
    sc = load(tmp_path, targets(BORESIGHT))
    assert all(o.occluder_m == POINT_OCCLUDER_M == 0.1 for o in sc.objects)
    caught, paths, ids = traced(sc)
    assert ids == [0] and len(paths) == 1
    assert len(caught) == 1 and "\n" not in caught[0]
    msg = caught[0]
    assert str(sc.source) in msg
    assert "'t20' behind 't10' (0.1 m) at every frame" in msg
    assert "'t40' behind 't10' (0.1 m), 't20' (0.1 m) at every frame" in msg
    assert "'t10' behind" not in msg and "occluder_m = 0" in msg


def test_no_occluder_gives_every_target_its_path_and_no_warning(tmp_path):
    caught, paths, ids = traced(load(tmp_path, targets(BORESIGHT, occluder_m=0.0)))
    assert caught == [] and ids == [0, 1, 2] and len(paths) == 3
    # each path is its target's: delay 2 r / c, amplitude of the radar equation for 10 m^2 (a ~ 1 / r^2)
    order = np.argsort(paths.tau_s)
    r = paths.tau_s[order] * 299792458.0 / 2
    np.testing.assert_allclose(r, [10.0, 20.0, 40.0], atol=1e-3)
    amp = np.abs(paths.a[order])
    np.testing.assert_allclose(amp / amp[0], [1.0, 0.25, 0.0625], rtol=1e-3)


def test_no_occluder_changes_nothing_of_a_lone_target_but_its_cube(tmp_path):
    one = [(15, 2, 1)]
    _, a, _ = traced(load(tmp_path, targets(one)))
    _, b, _ = traced(load(tmp_path, targets(one, occluder_m=0.0)))
    assert len(a) == len(b) == 1
    np.testing.assert_allclose(b.a, a.a, rtol=1e-5)
    np.testing.assert_allclose(b.tau_s, a.tau_s, rtol=1e-7)


def test_targets_off_each_others_line_of_sight_do_not_warn(tmp_path):
    caught, _, ids = traced(load(tmp_path, targets([(10, 0, 1), (20, 3, 1), (40, -5, 1)])))
    assert caught == [] and ids == [0, 1, 2]


def test_a_moving_target_is_warned_of_at_the_frames_it_crosses_behind_another(tmp_path):
    # t20 walks across the line of sight of t10 at 2 m/s: on it (y = 0) at t = 1 s, frame 2 of 4
    sc = load(tmp_path, targets([(10, 0, 1), (20, -2, 1)], velocities=[[0.0, 0.0, 0.0], [0.0, 2.0, 0.0]]),
              frames={"count": 4, "period_s": 0.5})
    msg = point_shadow_message(sc, build_world(sc))
    assert msg is not None and "'t20' behind 't10' (0.1 m) at 1 of 4 frames from frame 2" in msg
    # the cube's half edge is 5 cm: 12 cm off the line at 20 m (6 cm at the cube) the far target stays visible
    sc = load(tmp_path, targets([(10, 0, 1), (20, -2.12, 1)], velocities=[[0.0, 0.0, 0.0], [0.0, 2.0, 0.0]]),
              frames={"count": 4, "period_s": 0.5})
    assert point_shadow_message(sc, build_world(sc)) is None


def test_simtest_check_warns_in_one_line_and_still_says_ok(tmp_path, capsys):
    path = tmp_path / "scene.toml"
    path.write_text(scene_toml(targets(BORESIGHT), solver=SOLVER))
    assert main(["check", str(path)]) == 0
    out, err = capsys.readouterr()
    assert ": ok: " in out
    lines = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(lines) == 1 and "'t40' behind 't10'" in lines[0]
    path.write_text(scene_toml(targets(BORESIGHT, occluder_m=0.0), solver=SOLVER))
    assert main(["check", str(path)]) == 0
    assert "warning" not in capsys.readouterr().err


@pytest.mark.parametrize("extra, message", [
    ("occluder_m = -0.1", "[objects[0].occluder_m] must be >= 0"),
    ('occluder_m = "big"', "[objects[0].occluder_m]"),
])
def test_bad_occluder_gives_one_line_errors(tmp_path, extra, message):
    text = scene_toml(targets([(10, 0, 1)]), solver=SOLVER) + extra + "\n"
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as e:
        load_scene(path)
    assert message in str(e.value) and "\n" not in str(e.value) and "bad.toml" in str(e.value)


def test_occluder_is_a_point_target_key_only(tmp_path):
    box = {"name": "wall", "shape": "box", "size_m": [1.0, 1.0, 1.0], "position_m": [10.0, 0.0, 1.0],
           "material": "concrete", "occluder_m": 0.0}
    path = tmp_path / "bad.toml"
    path.write_text(scene_toml([box], solver=SOLVER))
    with pytest.raises(ScenarioError, match="unknown key 'occluder_m'"):
        load_scene(path)


def test_radar_inside_a_declared_occluder_is_an_error_and_none_is_not(tmp_path):
    near = [(0.3, 0, 1)]
    with pytest.raises(ScenarioError, match="closer to the radar than its 1 m occluder cube"):
        load(tmp_path, targets(near, occluder_m=1.0))
    assert load(tmp_path, targets(near, occluder_m=0.0)).objects[0].occluder_m == 0.0
