"""Scene-file parts for moving scenes: the ego, its sensor rig, scripted actors, traffic.

::

    [ego]                       # how the sensor platform moves; one of:
    position_m = [0, 0, 0]      #   fixed or constant velocity (velocity_mps), with rpy_deg
    waypoints_xy_m = [[0, 0], [30, 0]]  # or scripted: speeds_mps (scalar or per waypoint), z_m
    source = "traffic"          #   or the controlled vehicle of [traffic]

    [sensors.radar]   preset, position_m, rpy_deg      (mount in the ego frame)
    [sensors.camera]  position_m, rpy_deg, rate_hz, width, height, hfov_deg, spp
    [sensors.imu]     position_m, rpy_deg, rate_hz, preset
    [sensors.lidar]   position_m, rpy_deg, preset, rate_hz   (a spinning LiDAR, docs/lidar.md)

    [traffic]         env_id, duration_s, config = { ... highway-env config ... }
    [[actors]]        name, kind = car | truck | cyclist | pedestrian, a motion as for [ego],
                      material (radio, vehicles) or rcs_m2 (people)
"""

from __future__ import annotations

import difflib
import enum
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from simtest.config import _REQUIRED, Table, show
from simtest.errors import ScenarioError
from simtest.scenario import limits as L


class MotionKind(enum.Enum):
    FIXED = "fixed"
    CONSTANT = "constant"
    WAYPOINTS = "waypoints"
    TRAFFIC = "traffic"


@dataclass(frozen=True)
class MotionConfig:
    kind: MotionKind
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    waypoints_xy_m: tuple[tuple[float, float], ...] = ()
    speeds_mps: tuple[float, ...] = ()
    z_m: float = 0.0
    start_s: float = 0.0

    def pose_at(self, t_s: float) -> np.ndarray | None:
        """T_world_body for fixed/constant motions; None for the others (needs a trajectory)."""
        from simtest.frames import make_pose, rotation_from_rpy

        if self.kind not in (MotionKind.FIXED, MotionKind.CONSTANT):
            return None
        return make_pose(rotation_from_rpy(*self.rpy_rad), np.asarray(self.position_m) + np.asarray(
            self.velocity_mps) * t_s)


ACTOR_KINDS = ("car", "truck", "cyclist", "pedestrian")


@dataclass(frozen=True)
class ActorConfig:
    name: str
    kind: str
    motion: MotionConfig
    material: str = "metal"
    scattering_coefficient: float = 0.3
    rcs_m2: float = 0.5


@dataclass(frozen=True)
class CameraConfig:
    position_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    rate_hz: float = 10.0
    width: int = 640
    height: int = 480
    hfov_deg: float = 70.0
    spp: int = 4


@dataclass(frozen=True)
class ImuConfig:
    position_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    rate_hz: float = 200.0
    preset: str = "consumer"


@dataclass(frozen=True)
class LidarConfig:
    """A spinning LiDAR's mount in the ego frame, its preset (a name or a resolved ``.toml`` path) and turn rate."""

    position_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    preset: str = "vlp16"
    rate_hz: float = 10.0


@dataclass(frozen=True)
class TrafficConfig:
    env_id: str
    duration_s: float
    config: dict = field(default_factory=dict)


def _rpy(t: Table) -> tuple[float, float, float]:
    return tuple(math.radians(a) for a in t.vec("rpy_deg", 3, [0, 0, 0], min=-L.MAX_ANGLE_DEG,
                                                  max=L.MAX_ANGLE_DEG, unit="deg"))


def read_position(t: Table, key: str = "position_m", default=_REQUIRED) -> tuple[float, float, float]:
    """A point [x, y, z] in metres, each within +-MAX_COORD_M."""
    return t.vec(key, 3, default, min=-L.MAX_COORD_M, max=L.MAX_COORD_M, unit="m")


def read_velocity(t: Table, key: str = "velocity_mps") -> tuple[float, float, float]:
    """A velocity [vx, vy, vz] in m/s whose norm is at most MAX_SPEED_MPS."""
    v = t.vec(key, 3, [0, 0, 0], min=-L.MAX_SPEED_MPS, max=L.MAX_SPEED_MPS, unit="m/s")
    speed = math.sqrt(sum(x * x for x in v))
    if speed > L.MAX_SPEED_MPS:
        t.fail(f"speed {speed:.1f} m/s is above the limit of {L.MAX_SPEED_MPS:g} m/s", key)
    return v


def _waypoints(t: Table) -> tuple[tuple[float, float], ...]:
    raw = t.raw("waypoints_xy_m")
    if (not isinstance(raw, list) or len(raw) < 2
            or any(not isinstance(w, list) or len(w) != 2 for w in raw)):
        t.fail("must be a list of at least two [x, y] points", "waypoints_xy_m")
    if len(raw) > L.MAX_WAYPOINTS:
        t.fail(f"has {len(raw)} points, more than the limit of {L.MAX_WAYPOINTS}", "waypoints_xy_m")
    wp = []
    for i, w in enumerate(raw):
        xy = tuple(t._number(v, f"waypoints_xy_m[{i}]", "a list of [x, y] points") for v in w)
        if any(abs(v) > L.MAX_COORD_M for v in xy):
            t.fail(f"coordinates must lie within +-{L.MAX_COORD_M:g} m, got {list(xy)}", f"waypoints_xy_m[{i}]")
        if wp and xy == wp[-1]:
            t.fail(f"point {i} repeats point {i - 1}: consecutive waypoints must differ", "waypoints_xy_m")
        wp.append(xy)
    return tuple(wp)


def _speeds(t: Table, n: int) -> tuple[float, ...]:
    sp = t.raw("speeds_mps")
    what = f"a number or a list of {n} numbers (one per waypoint)"
    if isinstance(sp, list) and len(sp) != n:
        t.fail(f"must be {what}", "speeds_mps")
    items = [(f"speeds_mps[{i}]", v) for i, v in enumerate(sp)] if isinstance(sp, list) else [("speeds_mps", sp)]
    speeds = []
    for key, v in items:
        x = t._number(v, key, what)
        if x < 0 or x > L.MAX_SPEED_MPS:
            t.fail(f"speeds must be >= 0 and <= {L.MAX_SPEED_MPS:g} m/s, got {x:g}", key)
        speeds.append(x)
    speeds = tuple(speeds) if isinstance(sp, list) else (speeds[0],) * n
    if any(a == 0 and b == 0 for a, b in zip(speeds, speeds[1:])):
        t.fail("two consecutive waypoints with speed 0: that segment is never traversed", "speeds_mps")
    return speeds


def _path_duration_s(wp, speeds) -> float:
    """Time along straight segments (a lower bound of the spline path's), s."""
    return sum(2 * math.dist(a, b) / (va + vb) for a, b, va, vb in zip(wp, wp[1:], speeds, speeds[1:]))


def path_duration_s(t: Table, m: MotionConfig) -> float:
    """Time along a waypoint motion's path (s); ScenarioError above MAX_DURATION_S."""
    duration = _path_duration_s(m.waypoints_xy_m, m.speeds_mps)
    if duration > L.MAX_DURATION_S:
        t.fail(f"the path takes at least {duration:.0f} s at these speeds, more than the limit of "
               f"{L.MAX_DURATION_S:g} s; raise speeds_mps or shorten the path", "waypoints_xy_m")
    return duration


def motion_trajectory(t: Table, m: MotionConfig):
    """The :class:`~simtest.motion.trajectory.Trajectory` of a waypoint motion, built to check it.

    Raises ScenarioError naming the table's ``waypoints_xy_m`` for a path the trajectory
    builder refuses, or one that takes longer than MAX_DURATION_S.
    """
    from simtest.motion.trajectory import Trajectory, TrajectoryError

    path_duration_s(t, m)
    try:
        return Trajectory.from_waypoints(np.asarray(m.waypoints_xy_m), np.asarray(m.speeds_mps), z_m=m.z_m,
                                         t0_s=m.start_s)
    except TrajectoryError as exc:
        t.fail(str(exc), "waypoints_xy_m")


def read_motion(t: Table, allow_traffic: bool) -> MotionConfig:
    """A motion from keys of table ``t`` (see the module doc)."""
    if t.has("source"):
        if not allow_traffic:
            t.fail("only [ego] can follow the traffic; give position_m or waypoints_xy_m", "source")
        src = t.str("source", choices=("traffic",))
        return MotionConfig(MotionKind(src))
    if t.has("waypoints_xy_m"):
        wp = _waypoints(t)
        return MotionConfig(MotionKind.WAYPOINTS, waypoints_xy_m=wp, speeds_mps=_speeds(t, len(wp)),
                            z_m=t.float("z_m", 0.0, min=-L.MAX_COORD_M, max=L.MAX_COORD_M, unit="m"),
                            start_s=t.float("start_s", 0.0, min=-L.MAX_DURATION_S, max=L.MAX_DURATION_S,
                                            unit="s"))
    pos = read_position(t)
    rpy = _rpy(t)
    if t.has("velocity_mps"):
        return MotionConfig(MotionKind.CONSTANT, position_m=pos, rpy_rad=rpy, velocity_mps=read_velocity(t))
    return MotionConfig(MotionKind.FIXED, position_m=pos, rpy_rad=rpy)


def read_actor(t: Table, fc_hz: float) -> ActorConfig:
    """An actor; its material is checked at the radar's carrier ``fc_hz``."""
    from simtest.scenario.materials import read_material

    kind = t.str("kind", choices=ACTOR_KINDS)
    name = t.name("name")
    motion = read_motion(t, allow_traffic=False)
    material = read_material(t, "material", fc_hz, "metal")
    a = ActorConfig(name=name, kind=kind, motion=motion, material=material,
                    scattering_coefficient=t.float("scattering_coefficient", 0.3, min=0.0, max=1.0),
                    rcs_m2=t.float("rcs_m2", 0.5, positive=True, max=L.MAX_RCS_M2, unit="m^2"))
    t.done()
    return a


def read_camera(t: Table) -> CameraConfig:
    c = CameraConfig(position_m=read_position(t), rpy_rad=_rpy(t),
                     rate_hz=t.float("rate_hz", 10.0, positive=True, max=L.MAX_CAMERA_RATE_HZ, unit="Hz"),
                     width=t.int("width", 640, min=16, max=L.MAX_CAMERA_PIXELS),
                     height=t.int("height", 480, min=16, max=L.MAX_CAMERA_PIXELS),
                     hfov_deg=t.float("hfov_deg", 70.0, min=5.0, max=170.0, unit="deg"),
                     spp=t.int("spp", 4, min=1, max=L.MAX_SPP))
    t.done()
    return c


def read_imu(t: Table, base_dir: Path | None = None) -> ImuConfig:
    """The IMU mount and rate; its preset is loaded here so that a bad one fails at load time.

    A preset given as a ``.toml`` path is relative to the scene file (``base_dir``) and is
    stored resolved.
    """
    from simtest.imu.presets import load_preset

    c = ImuConfig(position_m=read_position(t), rpy_rad=_rpy(t),
                  rate_hz=t.float("rate_hz", 200.0, positive=True, max=L.MAX_IMU_RATE_HZ, unit="Hz"),
                  preset=t.str("preset", "consumer"))
    if c.preset.endswith(".toml") and base_dir is not None:
        c = replace(c, preset=str((base_dir / c.preset).resolve()))
    try:
        load_preset(c.preset)
    except ScenarioError as exc:
        t.fail(str(exc), "preset")
    t.done()
    return c


def read_lidar(t: Table, base_dir: Path | None = None) -> LidarConfig:
    """The LiDAR mount, preset and turn rate (the preset's when not given); the preset is loaded here so that a bad
    one fails at load time. A preset given as a ``.toml`` path is relative to the scene file (``base_dir``) and is
    stored resolved.
    """
    from simtest.lidar.presets import MAX_RATE_HZ, load_preset

    position, rpy = read_position(t), _rpy(t)
    name = t.str("preset", "vlp16")
    if name.endswith(".toml") and base_dir is not None:
        name = str((base_dir / name).resolve())
    try:
        preset = load_preset(name)
    except ScenarioError as exc:
        t.fail(str(exc), "preset")
    c = LidarConfig(position_m=position, rpy_rad=rpy, preset=name,
                    rate_hz=t.float("rate_hz", preset.rate_hz, positive=True, max=MAX_RATE_HZ, unit="Hz"))
    t.done()
    return c


# highway-env settings checked at load time: key -> (type, minimum or None, maximum or None)
_TRAFFIC_KEYS: dict[str, tuple[type, float | None, float | None]] = {
    "lanes_count": (int, 1, L.MAX_LANES),
    "vehicles_count": (int, 0, L.MAX_TRAFFIC_VEHICLES),
    "controlled_vehicles": (int, 1, 1),
    "initial_lane_id": (int, 0, L.MAX_LANES - 1),
    "simulation_frequency": (int, 1, 1000),
    "policy_frequency": (int, 1, 1000),
    "duration": (float, 0, L.MAX_DURATION_S),
    "ego_spacing": (float, None, 1000),       # > 0
    "vehicles_density": (float, None, 100),   # > 0
    "screen_width": (int, 1, 10000),
    "screen_height": (int, 1, 10000),
}

TRAFFIC_ENV_IDS = ("highway-v0", "highway-fast-v0", "merge-v0", "roundabout-v0", "two-way-v0", "exit-v0",
                   "intersection-v0", "u-turn-v0", "racetrack-v0")
"""highway-env environments the traffic recorder runs (single agent, a default ego action, other
vehicles); ``parking-v0`` has no traffic and ``lane-keeping-v0`` takes no render mode."""


def _highway_defaults(env_id: str) -> dict | None:
    """The default config of ``env_id`` (its known keys), or None when highway-env is not installed."""
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401  (registers the environments)
    except ImportError:
        return None
    if env_id not in gym.registry:
        return None  # an older highway-env: the recorder reports it when it runs
    entry = gym.registry[env_id].entry_point
    if isinstance(entry, str):
        module, _, attr = entry.partition(":")
        import importlib

        entry = getattr(importlib.import_module(module), attr)
    return dict(entry.default_config())


def _check_traffic_value(t: Table, key: str, value) -> None:
    """Every highway-env setting: a finite number, a bool, a string, or lists/tables of those."""
    if isinstance(value, float) and not math.isfinite(value):
        t.fail(f"must be a finite number, got {value}", key)
    if isinstance(value, list):
        for i, v in enumerate(value):
            _check_traffic_value(t, f"{key}[{i}]", v)
    elif isinstance(value, dict):
        for k, v in value.items():
            _check_traffic_value(t, f"{key}.{k}", v)


def read_traffic(t: Table) -> TrafficConfig:
    cfg_t = t.table("config")
    env_id = t.str("env_id", "highway-v0", choices=TRAFFIC_ENV_IDS)
    cfg: dict = {}
    for key, (typ, lo, hi) in _TRAFFIC_KEYS.items():
        if cfg_t.has(key):
            if typ is int:
                cfg[key] = cfg_t.int(key, min=lo, max=hi)
            else:
                cfg[key] = cfg_t.float(key, min=lo, max=hi, positive=lo is None)
    others = [key for key in cfg_t._data if key not in cfg]
    need = others or ("policy_frequency" in cfg and "simulation_frequency" not in cfg) or (
        "initial_lane_id" in cfg and "lanes_count" not in cfg)
    known = _highway_defaults(env_id) if need else None  # importing highway-env takes seconds
    merged = {**(known or {}), **cfg}
    if "initial_lane_id" in cfg and "lanes_count" in merged and cfg["initial_lane_id"] >= merged["lanes_count"]:
        cfg_t.fail(f"must be < lanes_count ({merged['lanes_count']}), got {cfg['initial_lane_id']}",
                   "initial_lane_id")
    sim_f = merged.get("simulation_frequency")
    if "policy_frequency" in cfg and sim_f is not None and cfg["policy_frequency"] != sim_f:
        cfg_t.fail(f"must equal simulation_frequency ({sim_f}) so that every sub-step is recorded; "
                   "leave it out", "policy_frequency")
    for key in others:
        if known is not None and key not in known:
            hint = difflib.get_close_matches(key, sorted(known), n=1)
            cfg_t.fail(f"unknown highway-env setting {show(key)} for {env_id}"
                       + (f" (did you mean '{hint[0]}'?)" if hint else ""))
        cfg[key] = cfg_t.raw(key)
        _check_traffic_value(cfg_t, key, cfg[key])
    c = TrafficConfig(env_id=env_id,
                      duration_s=t.float("duration_s", positive=True, max=L.MAX_DURATION_S, unit="s"),
                      config=cfg)
    cfg_t.done()
    t.done()
    return c
