"""City-scale scenes: [[include]] of Mitsuba XML scenes and mesh files, street checks, one frame.

Geometry comes from Sionna RT's own ``simple_street_canyon`` (7 shapes, 74 triangles: six
buildings and a floor), so the tests stay fast; the shipped city scenes are loaded by
``tests/test_scenario.py``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from simtest.errors import ScenarioError
from simtest.scenario import load_scene
from simtest.scenario.include import sionna_scenes

CANYON_XML = sionna_scenes().get("simple_street_canyon")
pytestmark = pytest.mark.skipif(CANYON_XML is None, reason="Sionna RT's scenes are not installed")
MAP = '{ marble = "concrete", brick = "concrete" }'


def write(tmp_path: Path, include: str, rig: str = "", name: str = "city") -> Path:
    """A scene with one radar at the origin (or the rig given) and the include table given."""
    radar = rig or '[radar]\nposition_m = [0.0, 0.0, 1.5]\n'
    text = (f'[scene]\nname = "{name}"\nseed = 1\n\n[frames]\ncount = 1\nperiod_s = 0.1\n\n{radar}\n'
            f'[solver]\nmax_depth = 2\nsamples_per_src = 50000\n\n[[include]]\n{include}\n')
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def xml_shapes(xml: Path) -> dict[str, tuple[str, Path]]:
    """Shape name -> (bsdf id, PLY path) read from the XML text with a regex (a naive twin of the reader)."""
    text = xml.read_text()
    out = {}
    for sid, body in re.findall(r'<shape type="ply" id="([^"]+)">(.*?)</shape>', text, re.S):
        fname = re.search(r'name="filename" value="([^"]+)"', body).group(1)
        bsdf = re.search(r'<ref id="([^"]+)"', body).group(1)
        out[sid.removeprefix("mesh-")] = (bsdf, xml.parent / fname)
    return out


def test_xml_include_gives_one_object_per_shape_with_its_material(tmp_path):
    sc = load_scene(write(tmp_path, f'file = "sionna:simple_street_canyon"\nmaterials = {MAP}'))
    truth = xml_shapes(CANYON_XML)
    assert sorted(o.name for o in sc.objects) == sorted(truth)
    expect = {"glass": "glass", "wood": "wood", "marble": "concrete", "brick": "concrete", "concrete": "concrete"}
    from simtest.world.model import build_world

    world = build_world(sc)
    for o, wo in zip(sc.objects, world.objects):
        bsdf, ply = truth[o.name]
        assert o.material == expect[bsdf], o.name
        assert wo.radio.material == o.material and wo.name == o.name and wo.object_id == o.object_id
        # the object's mesh, placed at its pose, is the PLY's triangles where the file has them
        raw = trimesh.load(ply, force="mesh", process=False)
        placed = wo.radio.mesh_local.vertices + wo.motion.pose(0.0)[:3, 3]
        assert np.allclose(placed, raw.vertices, atol=1e-5)
        assert np.array_equal(wo.radio.mesh_local.faces, raw.faces)
        assert np.allclose(o.position_m, raw.bounds.mean(axis=0), atol=1e-5)  # pose: centre of its box
    # every shape of the file, as in Sionna's own loader, and the XML's colours for the camera
    assert {o.name: o.color_rgb for o in sc.objects}["building_1"] == pytest.approx((0.168, 0.139, 0.509))


def test_include_transform_crop_and_prefix(tmp_path):
    sc = load_scene(write(tmp_path, f'file = "sionna:simple_street_canyon"\nmaterials = {MAP}\nprefix = "sc."\n'
                                    'position_m = [100.0, 0.0, 0.0]\nrpy_deg = [0.0, 0.0, 90.0]\n'
                                    'crop_xy_m = [60.0, -100.0, 99.0, 100.0]'))
    raw = {n: trimesh.load(p, force="mesh", process=False) for n, (_, p) in xml_shapes(CANYON_XML).items()}
    # yaw 90 deg: (x, y) -> (100 - y, x); the crop keeps shapes reaching x < 99, i.e. file y > 1
    kept = sorted(f"sc.{n}" for n, m in raw.items() if m.bounds[1][1] > 1.0)
    assert sorted(o.name for o in sc.objects) == kept and 0 < len(kept) < len(raw)
    for o in sc.objects:
        v = raw[o.name.removeprefix("sc.")].vertices
        lo, hi = np.min(v, axis=0), np.max(v, axis=0)
        centre = np.array([100.0 - (lo[1] + hi[1]) / 2, (lo[0] + hi[0]) / 2, (lo[2] + hi[2]) / 2])
        assert np.allclose(o.position_m, centre, atol=1e-4)


def test_two_includes_of_one_file_need_a_prefix(tmp_path):
    inc = f'file = "sionna:simple_street_canyon"\nmaterials = {MAP}'
    path = write(tmp_path, inc + "\n\n[[include]]\n" + inc)
    assert "[include[1].prefix] simple_street_canyon.xml: shape name 'building_1' is taken" in _error(path)
    second = inc + '\nprefix = "b."\nposition_m = [0.0, 200.0, 0.0]'
    sc = load_scene(write(tmp_path, inc + "\n\n[[include]]\n" + second))
    assert len(sc.objects) == 14 and "b.building_1" in sc.object_names()


def test_mesh_file_include_names_nodes_and_keeps_colours(tmp_path):
    house = trimesh.creation.box(extents=(10.0, 8.0, 12.0))
    house.apply_translation((20.0, 10.0, 6.0))
    house.visual.face_colors = (200, 40, 40, 255)
    tower = trimesh.creation.cylinder(radius=2.0, height=20.0)
    scene = trimesh.Scene()
    scene.add_geometry(house, node_name="house", geom_name="g_house")
    scene.add_geometry(tower, node_name="tower", geom_name="g_tower",
                       transform=trimesh.transformations.translation_matrix((20.0, -15.0, 10.0)))
    scene.export(tmp_path / "town.glb")
    sc = load_scene(write(tmp_path, 'file = "town.glb"\nmaterial = "concrete"\nscattering_coefficient = 0.5'))
    by = {o.name: o for o in sc.objects}
    assert set(by) == {"house", "tower"}
    assert by["house"].material == "concrete" and by["house"].scattering_coefficient == 0.5
    assert np.allclose(by["tower"].position_m, (20.0, -15.0, 10.0), atol=1e-6)  # the node transform applied
    assert by["house"].color_rgb == pytest.approx((200 / 255, 40 / 255, 40 / 255))


def test_obj_include_with_its_own_texture_is_what_the_camera_shows(tmp_path):
    """A wall textured red on its left half and blue on its right, 10 m ahead of the camera."""
    import PIL.Image
    from trimesh.visual import TextureVisuals

    from simtest.camera.render_world import WorldCamera
    from simtest.world.model import build_world

    img = np.zeros((64, 64, 3), np.uint8)
    img[:, :32], img[:, 32:] = (230, 20, 20), (20, 20, 230)
    wall = trimesh.Trimesh([[10, 3, 0], [10, -3, 0], [10, -3, 4], [10, 3, 4]], [[0, 1, 2], [0, 2, 3]],
                           visual=TextureVisuals(uv=[[0, 0], [1, 0], [1, 1], [0, 1]], image=PIL.Image.fromarray(img)),
                           process=False)
    wall.export(tmp_path / "wall.obj")
    rig = ('[ego]\nposition_m = [0.0, 0.0, 0.0]\n\n[sensors.radar]\nposition_m = [0.0, 0.0, 1.0]\n\n'
           '[sensors.camera]\nposition_m = [0.0, 0.0, 2.0]\nwidth = 64\nheight = 48\nspp = 1\n')
    sc = load_scene(write(tmp_path, 'file = "wall.obj"\nmaterial = "concrete"', rig=rig))
    world = build_world(sc)
    assert world.objects[0].image is not None and world.objects[0].image.shape == (64, 64, 3)
    f = WorldCamera(world, sc.camera).render(0.0)
    row = f.rgb[24]
    # u runs from y = +3 (image left) to y = -3 (image right): red left of the centre, blue right of it
    left, right = row[20:28].astype(int), row[36:44].astype(int)
    assert np.all(left[:, 0] > 2 * left[:, 2]) and np.all(right[:, 2] > 2 * right[:, 0]), (left, right)
    assert np.all(f.instance_id[24, 20:44] == 0)


def _error(path: Path) -> str:
    with pytest.raises(ScenarioError) as exc:
        load_scene(path)
    text = str(exc.value)
    assert "\n" not in text and text.startswith(str(path)), text
    return text


def _xml(tmp_path: Path, shapes: str, bsdfs: str = "") -> None:
    (tmp_path / "town.xml").write_text(f'<scene version="2.1.0">\n{bsdfs}\n{shapes}\n</scene>\n')


CONCRETE = '<bsdf type="itu-radio-material" id="stone"><string name="type" value="concrete"/></bsdf>'


def test_xml_to_world_transforms_and_primitives(tmp_path):
    trimesh.creation.box(extents=(1.0, 2.0, 3.0)).export(tmp_path / "unit.ply")
    _xml(tmp_path, '<shape type="ply" id="mesh-kiosk"><string name="filename" value="unit.ply"/>'
                   '<transform name="to_world"><scale value="2"/><rotate z="1" angle="90"/>'
                   '<translate x="10" y="0" z="3"/></transform><ref id="stone" name="bsdf"/></shape>'
                   '<shape type="rectangle" id="lawn"><transform name="to_world"><scale x="5" y="4" z="1"/>'
                   '<translate value="0, 20, 0"/></transform><bsdf type="itu-radio-material">'
                   '<string name="type" value="wood"/></bsdf></shape>', CONCRETE)
    sc = load_scene(write(tmp_path, 'file = "town.xml"'))
    from simtest.world.model import build_world

    by = {o.name: o for o in build_world(sc).objects}
    # scaled 2x (2, 4, 6), turned 90 deg about z (4, 2, 6), then moved to (10, 0, 3): applied in file order
    b = by["kiosk"].radio.mesh_local.bounds + by["kiosk"].motion.pose(0.0)[:3, 3]
    assert np.allclose(b, [[8.0, -1.0, 0.0], [12.0, 1.0, 6.0]], atol=1e-9)
    lawn = by["lawn"].radio.mesh_local.bounds + by["lawn"].motion.pose(0.0)[:3, 3]
    assert np.allclose(lawn, [[-5.0, 16.0, 0.0], [5.0, 24.0, 0.0]]) and by["lawn"].radio.material == "wood"
    assert by["lawn"].texture == "road" and by["kiosk"].texture == "facade"


def test_scene_digest_covers_the_included_files(tmp_path):
    import hashlib
    import os

    _box_town(tmp_path)
    path = write(tmp_path, 'file = "town.xml"')
    first = load_scene(path).sha256
    assert first != hashlib.sha256(path.read_bytes()).hexdigest() and load_scene(path).sha256 == first
    b = trimesh.creation.box(extents=(20.0, 10.0, 16.0))  # the block one metre taller
    b.apply_translation((30.0, 0.0, 8.0))
    b.export(tmp_path / "block.ply")
    st = os.stat(tmp_path / "block.ply")
    os.utime(tmp_path / "block.ply", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert load_scene(path).sha256 != first


def test_missing_xml_is_one_line(tmp_path):
    text = _error(write(tmp_path, 'file = "missing.xml"'))
    assert "[include[0].file] 'missing.xml' not found" in text
    text = _error(write(tmp_path, 'file = "sionna:atlantis"'))
    assert "Sionna RT ships no scene 'atlantis'" in text and "simple_street_canyon" in text


def test_missing_mesh_of_a_shape_names_the_shape(tmp_path):
    _xml(tmp_path, '<shape type="ply" id="mesh-tower"><string name="filename" value="meshes/tower.ply"/>'
                   '<ref id="stone" name="bsdf"/></shape>', CONCRETE)
    text = _error(write(tmp_path, 'file = "town.xml"'))
    assert "town.xml: shape 'tower': mesh file 'meshes/tower.ply' not found" in text


def test_mesh_with_no_faces_names_file_and_shape(tmp_path):
    trimesh.Trimesh(vertices=np.eye(3), faces=np.zeros((0, 3), int)).export(tmp_path / "flat.ply")
    _xml(tmp_path, '<shape type="ply" id="mesh-kiosk"><string name="filename" value="flat.ply"/>'
                   '<ref id="stone" name="bsdf"/></shape>', CONCRETE)
    text = _error(write(tmp_path, 'file = "town.xml"'))
    assert "[include[0].file] town.xml: shape 'kiosk' has a mesh with no faces" in text


def test_material_without_parameters_at_77_ghz_names_the_shape(tmp_path):
    text = _error(write(tmp_path, 'file = "sionna:simple_street_canyon"\nmaterials = { brick = "concrete" }'))
    assert "simple_street_canyon.xml: shape 'building_" in text
    assert "material 'marble' has no ITU parameters at 77 GHz (only 1-60, 100-400, 110-330 GHz)" in text
    assert "[include[0].materials]" in text
    # a mapping onto a material that itself has none at the carrier fails at its own key
    text = _error(write(tmp_path, 'file = "sionna:simple_street_canyon"\nmaterials = { marble = "brick" }'))
    assert "[include[0].materials.marble] material 'brick' has no ITU parameters at 77 GHz" in text
    text = _error(write(tmp_path, 'file = "sionna:simple_street_canyon"\nmaterials = { granite = "concrete" }'))
    assert "has no material 'granite'; its materials: brick, concrete, glass, marble, wood" in text


def test_unsupported_xml_is_refused(tmp_path):
    _xml(tmp_path, '<shape type="sphere" id="ball"><ref id="stone" name="bsdf"/></shape>', CONCRETE)
    assert "shape 'ball' has type 'sphere', which is not supported" in _error(write(tmp_path, 'file = "town.xml"'))
    (tmp_path / "town.xml").write_text('<!DOCTYPE x [<!ENTITY a "aaaa">]><scene>&a;</scene>')
    assert "has a DTD or entities" in _error(write(tmp_path, 'file = "town.xml"'))
    (tmp_path / "town.xml").write_text("<scene><shape")
    assert "is not valid XML" in _error(write(tmp_path, 'file = "town.xml"'))


def test_cli_check_gives_one_error_line(tmp_path):
    import subprocess
    import sys

    path = write(tmp_path, 'file = "sionna:simple_street_canyon"')
    r = subprocess.run([sys.executable, "-m", "simtest.cli", "check", str(path)], capture_output=True, text=True,
                       timeout=120)
    lines = r.stderr.splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"error: {path}"), r.stderr
    assert "shape 'building_" in lines[0]


# -- paths through buildings ------------------------------------------------------------------
def _box_town(tmp_path: Path) -> None:
    """One 20 x 10 x 15 m building centred at (30, 0) and a ground, as an XML scene with PLYs."""
    b = trimesh.creation.box(extents=(20.0, 10.0, 15.0))
    b.apply_translation((30.0, 0.0, 7.5))
    b.export(tmp_path / "block.ply")
    g = trimesh.Trimesh(vertices=[[-100, -100, 0], [100, -100, 0], [100, 100, 0], [-100, 100, 0]],
                        faces=[[0, 1, 2], [0, 2, 3]], process=False)
    g.export(tmp_path / "ground.ply")
    _xml(tmp_path, '<shape type="ply" id="mesh-block"><string name="filename" value="block.ply"/>'
                   '<ref id="stone" name="bsdf"/></shape><shape type="ply" id="mesh-ground">'
                   '<string name="filename" value="ground.ply"/><ref id="stone" name="bsdf"/></shape>', CONCRETE)


RIG = ('[ego]\nwaypoints_xy_m = [[0.0, -30.0], [0.0, 30.0]]\nspeeds_mps = 5.0\n\n[sensors.radar]\n'
       'position_m = [2.0, 0.0, 0.6]\n')


def _actor(waypoints, kind: str = "car", speed: float = 4.0) -> str:
    return f'\n[[actors]]\nname = "walker"\nkind = "{kind}"\nwaypoints_xy_m = {waypoints}\nspeeds_mps = {speed}\n'


@pytest.mark.parametrize("y0, kind", [(0.0, "car"), (4.5, "car"), (5.5, "car"), (5.5, "pedestrian")])
def test_path_through_a_building_names_actor_and_time(tmp_path, y0, kind):
    """A straight path along x at y0 towards the block (x from 20 to 40, |y| <= 5)."""
    _box_town(tmp_path)
    half = {"car": 0.9, "pedestrian": 0.25}[kind]
    path = write(tmp_path, 'file = "town.xml"' + _actor(f"[[0.0, {y0}], [50.0, {y0}]]", kind), rig=RIG)
    if abs(y0) - half >= 5.0:  # the vehicle's side passes clear of the wall
        load_scene(path)
        return
    text = _error(path)
    m = re.search(r"\[actors\[0\]\.waypoints_xy_m\] actor 'walker' passes through 'block' at t = ([\d.]+) s", text)
    assert m, text
    # constant speed on a straight line: it reaches the wall x = 20 at 20 m / 4 m/s = 5 s
    assert float(m.group(1)) == pytest.approx(5.0, abs=0.15), text


def test_ego_through_a_building_and_street_paths(tmp_path):
    _box_town(tmp_path)
    ego = RIG.replace("[[0.0, -30.0], [0.0, 30.0]]", "[[30.0, -30.0], [30.0, 30.0]]")
    text = _error(write(tmp_path, 'file = "town.xml"', rig=ego))
    assert "[ego.waypoints_xy_m] the ego passes through 'block' at t = " in text
    t = float(re.search(r"at t = ([\d.]+) s", text).group(1))
    assert t == pytest.approx(25.0 / 5.0, abs=0.15)  # from y = -30 to the wall at y = -5
    # round the block (the ground is no obstacle), and a fixed radar outside it
    ok = RIG.replace("[[0.0, -30.0], [0.0, 30.0]]", "[[0.0, -30.0], [12.0, 10.0], [30.0, 12.0], [45.0, 30.0]]")
    assert load_scene(write(tmp_path, 'file = "town.xml"', rig=ok)).objects
    inside = '[radar]\nposition_m = [30.0, 0.0, 1.0]\n'
    assert "[radar.position_m] the ego passes through 'block' at t = 0.00 s" in _error(
        write(tmp_path, 'file = "town.xml"', rig=inside))


def test_footprint_test_against_a_naive_twin():
    """Random straight paths past a rotated block: the first blocked sample against exact rectangle overlap."""
    from simtest.scenario.streets import Footprints

    rng = np.random.default_rng(4)
    for trial in range(40):
        yaw = rng.uniform(0, math.pi)
        box = trimesh.creation.box(extents=(12.0, 6.0, 10.0),
                                   transform=trimesh.transformations.euler_matrix(0, 0, yaw))
        fp = Footprints([(0, np.asarray(box.vertices), np.asarray(box.faces))])
        a, b = rng.uniform(-20, 20, 2), rng.uniform(-20, 20, 2)
        n = int(np.linalg.norm(b - a) / 0.1) + 2
        s = np.linspace(0, 1, n)[:, None]
        xy = a + s * (b - a)
        u = (b - a) / np.linalg.norm(b - a)
        left = np.broadcast_to([-u[1], u[0]], xy.shape)
        hit = fp.first_blocked(xy, left, -1.0, 0.9)
        # naive: is any of the three lines' sample inside the rotated rectangle (in its own frame)?
        c, sn = math.cos(yaw), math.sin(yaw)
        inside = np.zeros(n, bool)
        for off in (0.0, 0.9, -0.9):
            p = xy + off * left
            lx, ly = c * p[:, 0] + sn * p[:, 1], -sn * p[:, 0] + c * p[:, 1]
            inside |= (np.abs(lx) < 6.0) & (np.abs(ly) < 3.0)
        first = int(np.argmax(inside)) if inside.any() else None
        if first is None:
            assert hit is None, trial
        else:  # crossing found on the step before the first sample inside, or at it
            assert hit is not None and first - 1 <= hit[0] <= first, (trial, hit, first)
        # a path at the block's top height passes over it
        assert fp.first_blocked(xy, left, 5.0, 0.9) is None


# -- one frame of radar and camera -------------------------------------------------------------
def surface_distance(mesh: trimesh.Trimesh, pts: np.ndarray, tol_m: float = 0.05) -> np.ndarray:
    """[N] distance of each point to the planes of the triangles whose inside (grown by tol_m) it projects to."""
    tri = mesh.vertices[mesh.faces]                       # [T, 3, 3]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    ok = area2 > 1e-12
    tri, n, area2 = tri[ok], n[ok] / area2[ok, None], area2[ok]
    d = np.einsum("tk,ntk->nt", n, pts[:, None, :] - tri[None, :, 0])          # [N, T] signed
    q = pts[:, None, :] - d[..., None] * n[None]                               # projections
    inside = np.ones(d.shape, bool)
    for e in range(3):
        a, b = tri[:, e], tri[:, (e + 1) % 3]
        edge = np.cross(b - a, n)                                             # outward-ish edge normal
        edge /= np.linalg.norm(edge, axis=1)[:, None]
        inside &= np.einsum("tk,ntk->nt", edge, q - a[None]) <= tol_m
    return np.where(inside, np.abs(d), np.inf).min(axis=1)


def test_one_frame_radar_and_camera_on_street_canyon(tmp_path):
    from simtest.camera.intrinsics import T_camera_cv
    from simtest.camera.render_world import WorldCamera
    from simtest.radar.simulator import RadarSimulator, frame_rng
    from simtest.world.radio_scene import RadioScene

    rig = ('[ego]\nposition_m = [-40.0, 0.0, 0.0]\n\n[sensors.radar]\nposition_m = [0.0, 0.0, 1.0]\n'
           'rpy_deg = [0.0, 0.0, 40.0]\n\n[sensors.camera]\nposition_m = [0.0, 0.0, 1.5]\nrpy_deg = [0.0, 0.0, 40.0]\n'
           'width = 96\nheight = 72\nspp = 1\n')
    sc = load_scene(write(tmp_path, f'file = "sionna:simple_street_canyon"\nmaterials = {MAP}', rig=rig))
    radio = RadioScene(sc)
    world = radio.world
    f = RadarSimulator(sc.radar.preset)(radio, 0.0, frame_rng(sc.seed, 0))
    pt = f.paths
    names = world.names()
    single = (pt.n_interactions == 1) & (pt.snr_db > 10)
    hit = pt.objects[single, 0]
    assert single.sum() >= 20
    assert {names[i] for i in hit} & {f"building_{k}" for k in range(1, 7)}  # facades, named
    radar = world.T_world_radar(0.0)[:3, 3]
    meshes = {o.object_id: trimesh.Trimesh(o.radio.mesh_local.vertices + o.motion.pose(0.0)[:3, 3],
                                           o.radio.mesh_local.faces, process=False) for o in world.objects}
    for oid in np.unique(hit):
        pts = pt.first_point_world_m[single][hit == oid]
        # the first interaction lies on the named shape, at the path's range
        assert np.max(surface_distance(meshes[oid], pts, 0.3)) < 0.3, names[oid]
        rng_m = np.linalg.norm(pts - radar, axis=1)
        assert np.allclose(pt.range_m[single][hit == oid], rng_m, atol=0.3)
    assert np.any([names[i].startswith("building_") for i in hit])
    # the camera: instance ids are the same objects, and depth puts each pixel on its object's surface
    cam = WorldCamera(world, sc.camera, seed=sc.seed)
    fr = cam.render(0.0)
    seen = set(np.unique(fr.instance_id)) - {-1}
    assert any(names[i].startswith("building_") for i in seen) and "floor" in {names[i] for i in seen}
    k = cam.intrinsics
    T = world.T_world_camera(0.0) @ T_camera_cv
    v, u = np.nonzero(fr.instance_id >= 0)
    z = fr.depth_m[v, u].astype(float)
    p_cv = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=1)
    p_w = p_cv @ T[:3, :3].T + T[:3, 3]
    for oid in seen:
        sel = fr.instance_id[v, u] == oid
        dist = surface_distance(meshes[oid], p_w[sel][:200])
        assert np.max(dist) < 0.05 + 1e-3 * np.max(z[sel]), names[oid]
