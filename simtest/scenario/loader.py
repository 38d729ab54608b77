"""Load and validate a scene file.

A scene file has the tables ``[scene]``, ``[frames]``, ``[radar]``, ``[solver]`` and an
array ``[[objects]]``; see ``scenes/corner_reflector.toml`` for a commented example. Whole
meshes (Mitsuba XML scenes, mesh files) come in through ``[[include]]``, one object per
shape (:mod:`simtest.scenario.include`), and no ego or actor path may pass through them
(:mod:`simtest.scenario.streets`).
Every mistake is one :class:`~simtest.errors.ScenarioError` line naming the file, the key
path and the fix. Targets beyond the radar's unambiguous range or velocity are legal
(real scenes have them) and raise a :class:`ScenarioWarning` instead.

The loader is total: for any input (binary, non-UTF-8, a directory or device, over 1 MiB,
nested too deeply, NaN or inf anywhere, strings for numbers, bools for numbers, values
beyond :mod:`simtest.scenario.limits`) it returns a valid :class:`Scenario` or raises that
one line; ``tests/test_scene_fuzz.py`` checks this on generated mutations of the shipped
scenes. Checked at load, not at simulation time: names (:data:`simtest.config.NAME_RE`,
unique, not one of the simulator's device names), materials of objects and actors at the
carrier, IMU presets, camera settings, waypoint paths, highway-env settings, that no
box, cylinder or point-target occluder contains a fixed or constant-velocity radar, that no
path runs through an included building, and that a solver with meshes to trace follows
specular or diffuse reflections. A pedestrian given a ``material`` or ``scattering_coefficient``
is legal but warned of: it returns as a point scatterer of its ``rcs_m2``.

A point target (``shape = "point"``, ``rcs_m2``) stands in the ray tracer as an absorbing cube of
edge ``occluder_m`` around the point (default :data:`~simtest.scenario.limits.POINT_OCCLUDER_M`,
0.1 m; ``0`` for none), which hides from the radar what lies behind it, other point targets
included: ``simtest check`` and the simulation warn when one point target is shadowed by
another's occluder at some frame (:func:`simtest.world.objects.point_shadows`).
"""

from __future__ import annotations

import enum
import hashlib
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simtest.config import Problems, Table, collecting, read_toml_bytes, show
from simtest.errors import ScenarioError
from simtest.radar.presets import RadarPreset, load_preset
from simtest.scenario import limits as L
from simtest.scenario.include import file_digest, read_include, shape_mesh
from simtest.scenario.materials import read_material
from simtest.scenario.rig import (
    ActorConfig,
    CameraConfig,
    ImuConfig,
    LidarConfig,
    MotionConfig,
    MotionKind,
    TrafficConfig,
    _rpy,
    motion_trajectory,
    path_duration_s,
    read_actor,
    read_camera,
    read_imu,
    read_lidar,
    read_motion,
    read_position,
    read_traffic,
    read_velocity,
)


class ScenarioWarning(UserWarning):
    """A legal but probably unintended scene (e.g. a target beyond the unambiguous range)."""


class Shape(enum.Enum):
    BOX = "box"
    CYLINDER = "cylinder"
    PLANE = "plane"
    MESH = "mesh"
    POINT = "point"  # a point scatterer of constant radar cross-section


class DiffuseModel(enum.StrEnum):
    """How diffuse returns become paths (``simtest/radar/diffuse.py``, ``simtest/radar/scatterers.py``)."""

    RAYS = "rays"              # the rays' hit points, merged into cells of ``scatterer_cell_m``
    SCATTERERS = "scatterers"  # fixed surface scatterers carrying the rays' converged energy


@dataclass(frozen=True)
class ObjectConfig:
    """One scene object. Pose of the object's centre in the world at t = 0; SI units."""

    object_id: int
    name: str
    shape: Shape
    position_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    size_m: tuple[float, ...] = ()          # box [lx, ly, lz], plane [lx, ly]
    radius_m: float = 0.0                   # cylinder
    height_m: float = 0.0                   # cylinder
    mesh_file: Path | None = None           # mesh
    scale: float = 1.0                      # mesh
    mesh_part: str = ""                     # included shape: node of mesh_file ("" the whole file)
    mesh_transform: tuple[float, ...] = ()  # included shape: T_world_file [4, 4] row-major (else: centred)
    color_rgb: tuple[float, float, float] | None = None  # included shape: the file's own colour (linear)
    rcs_m2: float = 0.0                     # point
    occluder_m: float = L.POINT_OCCLUDER_M  # point: edge of its absorbing cube in the ray tracer (0: none)
    material: str = ""
    scattering_coefficient: float = 0.0
    thickness_m: float = 0.1

    @property
    def moving(self) -> bool:
        return any(v != 0.0 for v in self.velocity_mps)

    @property
    def included(self) -> bool:
        """A shape of an ``[[include]]``: its mesh is ``mesh_transform`` applied to the file, less ``position_m``."""
        return bool(self.mesh_transform)

    def position_at(self, t_s: float) -> np.ndarray:
        return np.asarray(self.position_m) + np.asarray(self.velocity_mps) * t_s


@dataclass(frozen=True)
class FramesConfig:
    count: int
    period_s: float
    start_s: float = 0.0

    def times_s(self) -> np.ndarray:
        return self.start_s + self.period_s * np.arange(self.count)


@dataclass(frozen=True)
class RadarMount:
    """The radar preset and its mount pose in the ego frame."""

    preset: RadarPreset
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SolverConfig:
    """Path-solver settings. ``samples_per_src``: rays shot from the radar per frame."""

    max_depth: int = 3
    samples_per_src: int = 1_000_000
    specular: bool = True
    diffuse: bool = True
    refraction: bool = False
    rcs_samples: int = 100_000
    scatterer_cell_m: float = 0.2   # diffuse returns merge into fixed scatterers of this size
    diffuse_model: DiffuseModel = DiffuseModel.RAYS
    intra_frame_motion: bool = False  # per-chirp delays: range migration within the frame (docs/motion.md)
    micro_doppler: bool = True        # Doppler from the interaction points' motion: rotation, wheels, limbs


class CubeMode(enum.StrEnum):
    """How a store keeps the RD cube: ``full`` the dense ``radar/rd_cube``, ``cells`` only the cells whose RDM
    is above the frame's median by ``cube_keep_db`` (``radar/cube_cells``, docs/store.md)."""

    FULL = "full"
    CELLS = "cells"


@dataclass(frozen=True)
class StoreConfig:
    """The scene's ``[store]`` table: what a store keeps beyond the default arrays (every key opt-in)."""

    rd_cube: CubeMode = CubeMode.FULL
    cube_keep_db: float = 3.0       # cells kept: RDM > the frame's median + this [dB] (rd_cube = "cells")
    adc: bool = False               # also store each frame's int16 ADC codes (radar/adc_codes; needs [hardware.adc])

    @property
    def default(self) -> bool:
        return self == StoreConfig()


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    seed: int
    frames: FramesConfig
    radar: RadarMount
    solver: SolverConfig
    objects: tuple[ObjectConfig, ...]
    source: Path
    sha256: str
    ego: MotionConfig = MotionConfig(MotionKind.FIXED)
    camera: CameraConfig | None = None
    imu: ImuConfig | None = None
    lidar: LidarConfig | None = None
    actors: tuple[ActorConfig, ...] = ()
    traffic: TrafficConfig | None = None
    store: StoreConfig = StoreConfig()

    def object_names(self) -> list[str]:
        return [o.name for o in self.objects]


_SHAPE_KEYS = {
    Shape.BOX: ("size_m",), Shape.PLANE: ("size_m",), Shape.CYLINDER: ("radius_m", "height_m"),
    Shape.MESH: ("file",), Shape.POINT: ("rcs_m2",),
}
_MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")


def _size(t: Table, key: str, n: int | None = None):
    """A strictly positive length (or ``n`` of them) in metres, at most MAX_SIZE_M."""
    if n is None:
        return t.float(key, positive=True, max=L.MAX_SIZE_M, unit="m")
    return t.vec(key, n, positive=True, max=L.MAX_SIZE_M, unit="m")


def _read_object(t: Table, object_id: int, fc_hz: float, base_dir: Path) -> ObjectConfig:
    name = t.name("name")
    shape = Shape(t.str("shape", choices=tuple(s.value for s in Shape)))
    kw: dict = dict(
        object_id=object_id, name=name, shape=shape, position_m=read_position(t), rpy_rad=_rpy(t),
        velocity_mps=read_velocity(t),
    )
    missing = []
    for key in _SHAPE_KEYS[shape]:
        try:
            t.require(key, f"a '{shape.value}' object needs '{key}'")
        except ScenarioError as exc:
            t.record(exc)  # collecting: go on, so that the keys below are judged too
            missing.append(exc)
    if shape is not Shape.POINT:
        kw["material"] = read_material(t, "material", fc_hz)
        kw["scattering_coefficient"] = t.float("scattering_coefficient", 0.3, min=0.0, max=1.0)
        kw["thickness_m"] = t.float("thickness_m", 0.1, positive=True, max=L.MAX_THICKNESS_M, unit="m")
    if missing:
        raise missing[0]
    if shape is Shape.BOX:
        kw["size_m"] = _size(t, "size_m", 3)
    elif shape is Shape.PLANE:
        kw["size_m"] = _size(t, "size_m", 2)
    elif shape is Shape.CYLINDER:
        kw["radius_m"] = _size(t, "radius_m")
        kw["height_m"] = _size(t, "height_m")
    elif shape is Shape.MESH:
        rel = t.str("file")
        path = (base_dir / rel).resolve()
        if not path.is_file():
            t.fail(f"mesh file '{rel}' not found (looked in {path.parent}); fix the path, "
                   "which is relative to the scene file", "file")
        if path.suffix.lower() not in _MESH_SUFFIXES:
            t.fail(f"mesh file '{rel}' has an unsupported type; use .ply, .obj, .stl, .off or .glb", "file")
        kw["mesh_file"] = path
        kw["scale"] = t.float("scale", 1.0, positive=True, max=L.MAX_MESH_SCALE)
    if shape is Shape.POINT:
        kw["rcs_m2"] = t.float("rcs_m2", positive=True, max=L.MAX_RCS_M2, unit="m^2")
        kw["occluder_m"] = t.float("occluder_m", L.POINT_OCCLUDER_M, min=0.0, max=L.MAX_SIZE_M, unit="m")
    t.done()
    return ObjectConfig(**kw)


def _check_name(t: Table, name: str, names: set[str], what: str) -> None:
    if L.RESERVED_NAME_RE.fullmatch(name):
        t.fail(f"{what} name '{name}' is one the simulator gives its own devices and meshes "
               "(radar_tx, radar_rx, obj<N>, vehicle_<N>); choose another", "name")
    if name in names:
        t.fail(f"duplicate {what} name '{name}'; object and actor names must be unique", "name")
    names.add(name)


def load_scene(path: str | Path) -> Scenario:
    """Read ``path`` into a :class:`Scenario`; raises ScenarioError, warns ScenarioWarning.

    Total: for any file this returns a valid scenario or raises one ScenarioError naming the
    file, the key path and the fix, one line per problem of the file (:func:`simtest.config.collecting`:
    unknown keys first, then missing keys, then values; see :mod:`simtest.scenario.limits` for the
    bounds). Warnings are issued only once the whole file has been validated.
    """
    path = Path(path)
    raw, data = read_toml_bytes(path)
    with collecting(path) as problems:
        return _read_scene(path, raw, data, problems)


def _read_scene(path: Path, raw: dict, data: bytes, problems: Problems) -> Scenario:
    """:func:`load_scene` of a parsed file, its problems gathered in ``problems``."""
    top = Table(raw, path)
    s = top.table("scene", required=True)
    scene_name = s.name("name")
    description = s.str("description", "")
    seed = s.int("seed", 0, min=0, max=L.MAX_SEED)
    fr = top.table("frames", required=True)
    so = top.table("solver")
    rig = top.has("ego") or top.has("sensors")
    if rig and top.has("radar"):
        top.fail("give either [radar] (a radar on its own) or [ego] with [sensors.radar] (a sensor rig), not both")
    if rig:
        ego_t = top.table("ego", required=True)
        sensors = top.table("sensors", required=True)
        rd = sensors.table("radar", required=True)
    else:
        rd = top.table("radar", required=True)

    preset_name = rd.str("preset", "default")
    preset_file = (path.parent / preset_name) if preset_name.endswith(".toml") else preset_name
    try:
        preset = load_preset(preset_file)
    except ScenarioError as exc:  # re-anchor the message at the scene key
        rd.fail(str(exc), "preset")
    frames = FramesConfig(count=fr.int("count", min=1, max=L.MAX_FRAMES),
                          period_s=fr.float("period_s", positive=True, max=L.MAX_PERIOD_S, unit="s"),
                          start_s=fr.float("start_s", 0.0, min=-L.MAX_DURATION_S, max=L.MAX_DURATION_S, unit="s"))
    if frames.period_s < preset.frame_duration_s:
        fr.fail(f"must be >= the radar frame's duration ({preset.frame_duration_s * 1e3:.3g} ms of preset "
                f"'{preset.name}'), got {frames.period_s:g} s", "period_s")
    duration_s = frames.count * frames.period_s
    rig_kw: dict = {}
    if rig:
        radar = RadarMount(preset=preset, position_m=read_position(rd, default=[0, 0, 0]), rpy_rad=_rpy(rd))
        rig_kw["ego"] = read_motion(ego_t, allow_traffic=True)
        if sensors.has("camera"):
            cam_t = sensors.table("camera")
            rig_kw["camera"] = cam = read_camera(cam_t)
            if duration_s * cam.rate_hz > L.MAX_FRAMES:
                cam_t.fail(f"{duration_s:g} s at {cam.rate_hz:g} Hz are {duration_s * cam.rate_hz:.0f} camera "
                           f"frames, more than the limit of {L.MAX_FRAMES}; lower rate_hz", "rate_hz")
        if sensors.has("imu"):
            imu_t = sensors.table("imu")
            rig_kw["imu"] = imu = read_imu(imu_t, path.parent)
            if duration_s * imu.rate_hz > L.MAX_IMU_SAMPLES:
                imu_t.fail(f"{duration_s:g} s at {imu.rate_hz:g} Hz are {duration_s * imu.rate_hz:.0f} IMU "
                           f"samples, more than the limit of {L.MAX_IMU_SAMPLES}; lower rate_hz", "rate_hz")
        if sensors.has("lidar"):
            lidar_t = sensors.table("lidar")
            rig_kw["lidar"] = lidar = read_lidar(lidar_t, path.parent)
            if duration_s * lidar.rate_hz > L.MAX_FRAMES:
                lidar_t.fail(f"{duration_s:g} s at {lidar.rate_hz:g} Hz are {duration_s * lidar.rate_hz:.0f} LiDAR "
                             f"scans, more than the limit of {L.MAX_FRAMES}; lower rate_hz", "rate_hz")
        tables_done = [ego_t, sensors]
    else:
        # a radar on its own: it is the ego, mounted at the ego's origin
        rig_kw["ego"] = MotionConfig(MotionKind.CONSTANT, position_m=read_position(rd), rpy_rad=_rpy(rd),
                                     velocity_mps=read_velocity(rd))
        radar = RadarMount(preset=preset)
        tables_done = []
    if top.has("traffic"):
        tr_t = top.table("traffic")
        rig_kw["traffic"] = tr = read_traffic(tr_t)
        last = frames.start_s + (frames.count - 1) * frames.period_s
        if frames.start_s < 0 or last > tr.duration_s:
            tr_t.fail(f"the traffic covers 0 to {tr.duration_s:g} s but the radar frames run from "
                      f"{frames.start_s:g} to {last:g} s; raise duration_s or use fewer frames", "duration_s")
    if rig_kw["ego"].kind is MotionKind.TRAFFIC and "traffic" not in rig_kw:
        top.fail("[ego] source = \"traffic\" needs a [traffic] table")
    names: set[str] = set()
    objects = []
    for ot in top.tables("objects", max_count=L.MAX_OBJECTS):
        with problems.guard():  # each object on its own: a bad one does not hide the next one's problems
            obj = _read_object(ot, len(objects), preset.fc_hz, path.parent)
            _check_name(ot, obj.name, names, "object")
            objects.append(obj)
    actors = []
    actor_tables = []
    for at in top.tables("actors", max_count=L.MAX_OBJECTS):
        with problems.guard():
            actor = read_actor(at, preset.fc_hz)
            _check_name(at, actor.name, names, "actor")
            actors.append(actor)
            actor_tables.append(at)
    rig_kw["actors"] = tuple(actors)
    include_files = []
    for it in top.tables("include", max_count=L.MAX_OBJECTS):
        file, shapes = read_include(it, path.parent, preset.fc_hz)
        include_files.append(file)
        for sh in shapes:
            if len(objects) >= L.MAX_OBJECTS:
                it.fail(f"the scene has more than {L.MAX_OBJECTS} objects with this include; crop it (crop_xy_m)")
            obj = ObjectConfig(object_id=len(objects), name=sh.name, shape=Shape.MESH, position_m=sh.centre_m,
                               rpy_rad=(0.0, 0.0, 0.0), velocity_mps=(0.0, 0.0, 0.0), mesh_file=sh.file,
                               mesh_part=sh.part, mesh_transform=sh.T_world_file, color_rgb=sh.color_rgb,
                               material=sh.material, scattering_coefficient=sh.scattering_coefficient,
                               thickness_m=sh.thickness_m)
            if obj.name in names or L.RESERVED_NAME_RE.fullmatch(obj.name):
                it.fail(f"{file.name}: shape name '{obj.name}' is taken (by another object or actor, or by the "
                        "simulator's own names); give this include a prefix", "prefix")
            names.add(obj.name)
            objects.append(obj)
    # waypoint paths become trajectories here, so that a path the builder refuses fails at load
    paths = [("ego", ego_t, rig_kw["ego"])] if rig_kw["ego"].kind is MotionKind.WAYPOINTS else []
    paths += [(a.name, at, a.motion) for a, at in zip(actors, actor_tables) if a.motion.kind is MotionKind.WAYPOINTS]
    total = sum(path_duration_s(t, m) for _, t, m in paths)
    if total > L.MAX_PATHS_S:
        top.fail(f"the waypoint paths of the ego and actors take at least {total:.0f} s in all, more than the "
                 f"limit of {L.MAX_PATHS_S:g} s; shorten them or raise their speeds")
    tracks = {name: motion_trajectory(t, m) for name, t, m in paths}  # "ego" or actor name -> Trajectory
    solver = SolverConfig(max_depth=so.int("max_depth", 3, min=1, max=L.MAX_DEPTH),
                          samples_per_src=so.int("samples_per_src", 1_000_000, min=1000, max=L.MAX_SAMPLES),
                          specular=so.bool("specular", True), diffuse=so.bool("diffuse", True),
                          refraction=so.bool("refraction", False),
                          rcs_samples=so.int("rcs_samples", 100_000, min=1000, max=L.MAX_SAMPLES),
                          scatterer_cell_m=so.float("scatterer_cell_m", 0.2, min=L.MIN_CELL_M, max=L.MAX_CELL_M,
                                                    unit="m"),
                          diffuse_model=DiffuseModel(so.str("diffuse_model", "rays",
                                                            choices=tuple(m.value for m in DiffuseModel))),
                          intra_frame_motion=so.bool("intra_frame_motion", False),
                          micro_doppler=so.bool("micro_doppler", True))
    if top.has("store"):
        st = top.table("store")
        rig_kw["store"] = StoreConfig(
            rd_cube=CubeMode(st.str("rd_cube", "full", choices=tuple(m.value for m in CubeMode))),
            cube_keep_db=st.float("cube_keep_db", 3.0, min=0.0, max=L.MAX_CUBE_KEEP_DB, unit="dB"),
            adc=st.bool("adc", False))
        if rig_kw["store"].adc and (preset.hardware is None or preset.hardware.adc is None):
            st.fail(f"= true needs an ADC to quantise as, and preset '{preset.name}' has no [hardware.adc] (bits, "
                    "full_scale_dbm); add one to the preset or use a preset with one (awr2243_cascade)", "adc")
        tables_done.append(st)
    if not objects and not rig_kw["actors"] and "traffic" not in rig_kw and not problems.items:
        top.fail("the scene has no [[objects]], [[actors]] or [traffic]")
    meshes = ([o.name for o in objects if o.shape is not Shape.POINT]
              + [a.name for a in rig_kw["actors"] if a.kind != "pedestrian"] + ["traffic"] * ("traffic" in rig_kw))
    if not solver.specular and not solver.diffuse and meshes:
        so.fail(f"specular = false with diffuse = false: the ray tracer would follow no reflection, so '{meshes[0]}' "
                "and every other box, plane, cylinder, mesh and vehicle would return nothing; set specular or "
                "diffuse to true", "diffuse")
    scenario = Scenario(name=scene_name, description=description, seed=seed,
                        frames=frames, radar=radar, solver=solver, objects=tuple(objects), source=path.resolve(),
                        sha256=scene_digest(data, objects) if include_files else hashlib.sha256(data).hexdigest(),
                        **rig_kw)
    for t in (top, s, fr, rd, so, *tables_done):
        t.done()
    problems.raise_if_any()  # the checks below judge a whole, valid scene
    _check_radar_clear(scenario, top.tables("objects"))
    if include_files:
        paths_t = {"ego": ego_t if rig else rd, **{a.name: at for a, at in zip(actors, actor_tables)}}
        _check_streets(scenario, tracks, paths_t)
    if not solver.diffuse:
        warnings.warn(f"{path}: [solver] diffuse = false: flat faces return nothing to a monostatic "
                      "radar under specular reflection alone", ScenarioWarning, stacklevel=2)
    _warn_unused_actor_keys(path, scenario.actors, actor_tables)
    _warn_ambiguities(scenario, tracks)
    return scenario


def _warn_unused_actor_keys(path: Path, actors: tuple[ActorConfig, ...], tables: list[Table]) -> None:
    """Warn of a pedestrian given a material or scattering coefficient: it is a point scatterer of its ``rcs_m2``."""
    for i, (a, t) in enumerate(zip(actors, tables)):
        unused = [k for k in ("material", "scattering_coefficient") if a.kind == "pedestrian" and t.has(k)]
        if unused:
            given = ", ".join(f"{k} = {show(t.raw(k))}" for k in unused)
            warnings.warn(f"{path}: [actors[{i}]] pedestrian '{a.name}': {given} is not used: a pedestrian "
                          "returns as a point scatterer of its rcs_m2 (no ITU material models a person); remove "
                          f"{' and '.join(unused)} or give another kind", ScenarioWarning, stacklevel=3)


def scene_digest(data: bytes, objects: list[ObjectConfig]) -> str:
    """SHA-256 of a scene file with includes: its bytes and the digest of every file its shapes read."""
    h = hashlib.sha256(data)
    for f in dict.fromkeys(o.mesh_file for o in objects if o.included):  # each file once, in order
        h.update(f"\n{f.name}:{file_digest(f)}".encode())
    return h.hexdigest()


# -- consistency of the geometry ------------------------------------------------------------
def _check_streets(sc: Scenario, tracks: dict, tables: dict[str, Table]) -> None:
    """No ego or actor path may pass through an included shape (:mod:`simtest.scenario.streets`)."""
    from simtest.frames import rotation_from_rpy
    from simtest.scenario.streets import HALF_WIDTH_M, Footprints, sample_trajectory

    inc = [o for o in sc.objects if o.included]
    meshes = []
    for o in inc:
        m, _ = shape_mesh(o.mesh_file, o.mesh_part, o.mesh_transform)
        meshes.append((o.object_id, np.asarray(m.vertices, dtype=float), np.asarray(m.faces)))
    fp = Footprints(meshes)
    movers = [("ego", "ego", sc.ego)] + [(a.name, a.kind, a.motion) for a in sc.actors]
    t0, t1 = _frame_span(sc)
    for name, kind, motion in movers:
        if motion.kind is MotionKind.TRAFFIC:
            continue
        if name in tracks:
            t, xy, left, z = sample_trajectory(tracks[name])
        else:  # fixed or constant velocity, over the frames
            n = max(2, int(np.ceil(np.linalg.norm(motion.velocity_mps) * (t1 - t0) / 0.125)) + 1)
            t = np.linspace(t0, t1, n)
            p = np.asarray(motion.position_m) + np.outer(t, motion.velocity_mps)
            xy, z = p[:, :2], float(p[0, 2])
            left = np.broadcast_to(rotation_from_rpy(*motion.rpy_rad)[:2, 1], xy.shape)
        hit = fp.first_blocked(xy, left, z, HALF_WIDTH_M.get(kind, 0.9))
        if hit is not None:
            k, oid = hit
            who = "the ego" if name == "ego" else f"actor '{name}'"
            key = "waypoints_xy_m" if name in tracks else "position_m"
            tables[name].fail(f"{who} passes through '{sc.objects[oid].name}' at t = {t[k]:.2f} s (x = {xy[k, 0]:.1f}, "
                              f"y = {xy[k, 1]:.1f} m); keep its path on the street", key)


def _radar_track(sc: Scenario) -> tuple[np.ndarray, np.ndarray] | None:
    """(position at t = 0, velocity) of the radar in the world, or None for a non-linear ego."""
    from simtest.frames import rotation_from_rpy

    if sc.ego.kind not in (MotionKind.FIXED, MotionKind.CONSTANT):
        return None
    R = rotation_from_rpy(*sc.ego.rpy_rad)
    p0 = np.asarray(sc.ego.position_m) + R @ np.asarray(sc.radar.position_m)
    return p0, np.asarray(sc.ego.velocity_mps, dtype=float)


def _frame_span(sc: Scenario) -> tuple[float, float]:
    fr = sc.frames
    return fr.start_s, fr.start_s + (fr.count - 1) * fr.period_s


def segment_enters(a: np.ndarray, d: np.ndarray, shape: Shape, dims: tuple[float, ...]) -> float | None:
    """First s in [0, 1] where the point a + s d lies inside a centred solid, else None.

    a, d: [3] in the solid's frame, m. ``shape`` BOX (dims = edges [3]) or CYLINDER
    (dims = (radius, height), axis z). Closed solids; the boundary counts as inside.
    """
    lo, hi = 0.0, 1.0
    half = np.asarray(dims if shape is Shape.BOX else (np.inf, np.inf, dims[1]), dtype=float) / 2
    for k in range(3):  # slabs
        if not np.isfinite(half[k]):
            continue
        if d[k] == 0:
            if abs(a[k]) > half[k]:
                return None
            continue
        s0, s1 = sorted(((-half[k] - a[k]) / d[k], (half[k] - a[k]) / d[k]))
        lo, hi = max(lo, s0), min(hi, s1)
    if shape is Shape.CYLINDER:  # |a_xy + s d_xy|^2 <= r^2
        qa, qb, qc = d[:2] @ d[:2], 2 * a[:2] @ d[:2], a[:2] @ a[:2] - dims[0] ** 2
        if qa == 0:
            if qc > 0:
                return None
        else:
            disc = qb * qb - 4 * qa * qc
            if disc < 0:
                return None
            root = math.sqrt(disc)
            lo, hi = max(lo, (-qb - root) / (2 * qa)), min(hi, (-qb + root) / (2 * qa))
    return lo if lo <= hi else None


def _check_radar_clear(sc: Scenario, tables: list[Table]) -> None:
    """No box, cylinder or point-target occluder may contain the radar during the frames."""
    from simtest.frames import rotation_from_rpy

    track = _radar_track(sc)
    if track is None:
        return
    p_radar0, v_radar = track
    t0, t1 = _frame_span(sc)
    for obj, t in zip(sc.objects, tables):
        if obj.shape in (Shape.PLANE, Shape.MESH):
            continue
        R = rotation_from_rpy(*obj.rpy_rad)
        dv = v_radar - np.asarray(obj.velocity_mps)
        # radar relative to the object, in the object's frame, from t0 to t1
        a = R.T @ (p_radar0 + v_radar * t0 - obj.position_at(t0))
        d = R.T @ (dv * (t1 - t0))
        if obj.shape is Shape.POINT:
            if obj.occluder_m == 0:
                continue
            s = segment_enters(a, d, Shape.BOX, (obj.occluder_m,) * 3)
            what = (f"point target '{obj.name}' is closer to the radar than its {obj.occluder_m:g} m "
                    "occluder cube (which would enclose the radar)")
            fix = f"move it at least {obj.occluder_m:g} m away from the radar or give it a smaller occluder_m"
        else:
            dims = obj.size_m if obj.shape is Shape.BOX else (obj.radius_m, obj.height_m)
            s = segment_enters(a, d, obj.shape, dims)
            what = f"the radar is inside {obj.shape.value} '{obj.name}'"
            fix = "move the object or the radar"
        if s is not None:
            t.fail(f"{what} at t = {t0 + s * (t1 - t0):.3g} s; {fix}", "position_m")


# -- ambiguities (warnings) ------------------------------------------------------------------
def first_frame_outside(t0: float, period: float, n: int, lo: float, hi: float, inside) -> int | None:
    """First k in [0, n) with t0 + k period outside [lo, hi] (the set where ``inside(t)``), else None."""
    if t0 < lo or t0 > hi:
        return 0
    if not math.isfinite(hi):
        return None
    k = int(math.floor((hi - t0) / period)) + 1
    while k < n and inside(t0 + k * period):  # rounding at the edge
        k += 1
    return k if k < n else None


def _interval(qa: float, qb: float, qc: float) -> tuple[float, float]:
    """{t : qa t^2 + qb t + qc <= 0} for qa > 0 as [lo, hi] (empty as lo > hi)."""
    disc = qb * qb - 4 * qa * qc
    if disc < 0:
        return math.inf, -math.inf
    root = math.sqrt(disc)
    return (-qb - root) / (2 * qa), (-qb + root) / (2 * qa)


def ambiguity(r0: np.ndarray, dv: np.ndarray, t0: float, period: float, n: int, max_range_m: float,
              max_velocity_mps: float) -> tuple[str, int, float] | None:
    """The first radar frame where a target moving linearly relative to the radar is ambiguous.

    r0: [3] target minus radar at t = 0 (m); dv: [3] their relative velocity (m/s); frames at
    t0 + k period, k < n. Returns ("range" | "velocity", k, value at frame k) for the first
    frame beyond the unambiguous range (distance, m) or speed (radial speed, m/s; range wins a
    tie), or None. Closed form: both sets of good times are intervals (the distance is convex
    in t, the radial speed |dv . r/|r|| grows monotonically away from the closest approach).
    """
    q, p, c = float(dv @ dv), float(r0 @ dv), float(r0 @ r0)

    def dist(t):
        return float(np.linalg.norm(r0 + dv * t))

    def v_rad(t):
        rel = r0 + dv * t
        return -float(dv @ (rel / max(float(np.linalg.norm(rel)), 1e-9)))

    if q == 0:
        r_lo, r_hi = (-math.inf, math.inf) if c <= max_range_m ** 2 else (math.inf, -math.inf)
    else:
        r_lo, r_hi = _interval(q, 2 * p, c - max_range_m ** 2)
    v2 = max_velocity_mps ** 2
    if q <= v2:
        v_lo, v_hi = -math.inf, math.inf
    else:  # (p + q t)^2 <= v^2 |r0 + dv t|^2, divided by q (q - v^2) > 0
        v_lo, v_hi = _interval(q, 2 * p, (p * p - v2 * c) / (q - v2))
    k_r = first_frame_outside(t0, period, n, r_lo, r_hi, lambda t: dist(t) <= max_range_m)
    k_v = first_frame_outside(t0, period, n, v_lo, v_hi, lambda t: abs(v_rad(t)) <= max_velocity_mps)
    if k_r is not None and (k_v is None or k_r <= k_v):
        return "range", k_r, dist(t0 + k_r * period)
    if k_v is not None:
        return "velocity", k_v, v_rad(t0 + k_v * period)
    return None


def _dealiasing(p: RadarPreset) -> str:
    # the simulator records the folded Doppler as a real radar does; de-aliasing is the method's job
    return (f"the RDM folds it by multiples of {2 * p.max_velocity_mps:.1f} m/s; a detector must de-alias it, "
            f"e.g. by a TDM fold test over the {p.n_tx} TX slots as mmemp's beamformer does")


def _warn_ambiguities(sc: Scenario, tracks: dict) -> None:
    """Warn of compact objects beyond the unambiguous range or speed, and of fast moving rigs."""
    p = sc.radar.preset
    vmax = p.max_velocity_mps
    src = sc.source.name
    track = _radar_track(sc)
    fr = sc.frames
    if track is not None:
        p_radar0, v_radar = track
        for obj in sc.objects:
            if obj.shape in (Shape.PLANE, Shape.MESH):
                continue  # extended surfaces always reach beyond some range
            hit = ambiguity(np.asarray(obj.position_m) - p_radar0, np.asarray(obj.velocity_mps) - v_radar,
                            fr.start_s, fr.period_s, fr.count, p.max_range_m, vmax)
            if hit is None:
                continue
            what, k, value = hit
            if what == "range":
                warnings.warn(f"{src}: [objects] '{obj.name}' is {value:.1f} m from the radar at "
                              f"t={fr.start_s + k * fr.period_s:.2f} s, beyond the unambiguous range "
                              f"{p.max_range_m:.1f} m: the IF filter removes it", ScenarioWarning, stacklevel=3)
            else:
                warnings.warn(f"{src}: [objects] '{obj.name}' has radial speed {value:.1f} m/s, beyond the "
                              f"unambiguous {vmax:.1f} m/s: its Doppler aliases ({_dealiasing(p)})",
                              ScenarioWarning, stacklevel=3)
    if sc.ego.kind is MotionKind.TRAFFIC:
        return  # speeds are known only once highway-env has run
    ego_speed = _max_speed(sc.ego)
    if track is None and ego_speed > vmax:
        warnings.warn(f"{src}: [ego] speed up to {ego_speed:.1f} m/s, beyond the preset's unambiguous "
                      f"+-{vmax:.1f} m/s: static scenery ahead has radial Doppler beyond +-v_max and aliases "
                      f"({_dealiasing(p)})", ScenarioWarning, stacklevel=3)
    times = fr.times_s() if fr.count * (len(sc.actors) + len(sc.objects) + 1) <= 10_000_000 else None
    radar = _radar_states(sc, tracks.get("ego"), times) if times is not None else None
    movers = [(f"[objects] '{o.name}'", o, None) for o in sc.objects if track is None and o.moving]
    movers += [(f"[actors] '{a.name}'", a, tracks.get(a.name)) for a in sc.actors]
    for label, m, traj in movers:
        motion = m.motion if isinstance(m, ActorConfig) else MotionConfig(
            MotionKind.CONSTANT, position_m=m.position_m, velocity_mps=m.velocity_mps)
        if radar is not None:
            pos, vel = _states(motion, traj, times)
            rel = pos - radar[0]
            dist = np.maximum(np.linalg.norm(rel, axis=1), 1e-9)
            v_rad = -np.einsum("ij,ij->i", vel - radar[1], rel) / dist
            k = int(np.argmax(np.abs(v_rad)))
            if abs(v_rad[k]) > vmax:
                warnings.warn(f"{src}: {label} has radial speed {v_rad[k]:.1f} m/s at t={times[k]:.2f} s, beyond "
                              f"the unambiguous +-{vmax:.1f} m/s: its Doppler aliases ({_dealiasing(p)})",
                              ScenarioWarning, stacklevel=3)
            continue
        speed = _max_speed(motion)
        if ego_speed + speed > vmax:
            warnings.warn(f"{src}: {label} moves at up to {speed:.1f} m/s and the ego at up to {ego_speed:.1f} m/s: "
                          f"radial speeds up to {ego_speed + speed:.1f} m/s, beyond the unambiguous +-{vmax:.1f} m/s, "
                          f"alias ({_dealiasing(p)})", ScenarioWarning, stacklevel=3)


def _states(m: MotionConfig, traj, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities [n, 3] of a fixed, constant or waypoint motion at ``times`` [n]."""
    if traj is not None:
        t = np.clip(times, traj.t_start_s, traj.t_end_s)  # before its start / after its end it stands
        moving = (times >= traj.t_start_s) & (times <= traj.t_end_s)
        return traj.position(t), traj.velocity(t) * moving[:, None]
    v = np.broadcast_to(np.asarray(m.velocity_mps, dtype=float), (len(times), 3))
    return np.asarray(m.position_m) + v * times[:, None], v


def _radar_states(sc: Scenario, ego_traj, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Radar positions and velocities [n, 3] (velocity of the ego origin) at ``times``."""
    pos, vel = _states(sc.ego, ego_traj, times)
    if ego_traj is not None:
        R = ego_traj.rotation(np.clip(times, ego_traj.t_start_s, ego_traj.t_end_s))
        return pos + R @ np.asarray(sc.radar.position_m), vel
    from simtest.frames import rotation_from_rpy

    return pos + rotation_from_rpy(*sc.ego.rpy_rad) @ np.asarray(sc.radar.position_m), vel


def _max_speed(m: MotionConfig) -> float:
    """Largest speed of a fixed, constant or waypoint motion (m/s)."""
    if m.kind is MotionKind.WAYPOINTS:
        return max(m.speeds_mps)
    return float(np.linalg.norm(m.velocity_mps))
