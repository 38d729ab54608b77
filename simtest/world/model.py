"""The world of a scenario: every object with its meshes, radio model and motion, and the ego rig.

One :class:`World` feeds every sensor: the radar's Sionna scene, the camera's Mitsuba scene
and the IMU all sample the same :class:`Motion` of the same objects, so their truths agree.
Object ids are the scenario's: static objects first (scene-file order), then actors, then
traffic vehicles; the same ids appear in radar truth and in instance images.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from simtest.frames import make_pose, rotation_from_rpy
from simtest.scenario import ObjectConfig, Scenario, Shape
from simtest.world.meshes import POINT_TARGET_SIZE_M, included_mesh, local_mesh

GROUND_HEIGHT_M = 0.5   # an included shape lower and flatter than this is ground (road texture)


class Motion:
    """Rigid motion of a body frame: T_world_body(t) and velocities. Base: fixed pose."""

    moving = False

    def __init__(self, T_world_body: np.ndarray):
        self._T = np.asarray(T_world_body, dtype=float)

    def pose(self, t_s: float) -> np.ndarray:
        return self._T.copy()

    def velocity(self, t_s: float) -> np.ndarray:
        """Velocity of the body origin in world [m/s]."""
        return np.zeros(3)

    def point_velocity(self, t_s: float, r_body_m: np.ndarray) -> np.ndarray:
        """Velocity in world of the body-fixed point ``r_body_m``."""
        return self.velocity(t_s)

    def angular_velocity(self, t_s: float) -> np.ndarray:
        """Angular velocity in world [rad/s]."""
        return np.zeros(3)

    def trajectory(self):
        """This motion as a :class:`~simtest.motion.Trajectory` (for inertial sensors)."""
        from simtest.errors import ScenarioError
        from simtest.motion import Trajectory

        R = self._T[:3, :3]
        if abs(R[2, 0]) > 1e-9 or abs(R[2, 1]) > 1e-9:
            raise ScenarioError("an IMU on a fixed or constant-velocity ego needs zero roll and pitch "
                                "(give the ego waypoints for other motions)")
        return Trajectory.constant_velocity(self._T[:3, 3], self.velocity(0.0), yaw_rad=float(np.arctan2(R[1, 0],
                                                                                                           R[0, 0])))


class ConstantVelocityMotion(Motion):
    """Fixed orientation, position p0 + v t."""

    def __init__(self, T0_world_body: np.ndarray, velocity_mps):
        super().__init__(T0_world_body)
        self._v = np.asarray(velocity_mps, dtype=float)
        self.moving = bool(np.any(self._v != 0))

    def pose(self, t_s: float) -> np.ndarray:
        T = self._T.copy()
        T[:3, 3] += self._v * t_s
        return T

    def velocity(self, t_s: float) -> np.ndarray:
        return self._v.copy()


class TrajectoryMotion(Motion):
    """Motion along a :class:`~simtest.motion.Trajectory` (held at its ends beyond its range)."""

    moving = True

    def __init__(self, trajectory):
        self._traj = trajectory

    def _clip(self, t_s: float) -> float:
        return float(np.clip(t_s, self._traj.t_start_s, self._traj.t_end_s))

    def pose(self, t_s: float) -> np.ndarray:
        return np.asarray(self._traj.pose(self._clip(t_s)))

    def velocity(self, t_s: float) -> np.ndarray:
        if not self._traj.t_start_s <= t_s <= self._traj.t_end_s:
            return np.zeros(3)
        return np.asarray(self._traj.velocity(t_s))

    def point_velocity(self, t_s: float, r_body_m: np.ndarray) -> np.ndarray:
        if not self._traj.t_start_s <= t_s <= self._traj.t_end_s:
            return np.zeros(3)
        _, v, _ = self._traj.point_kinematics(t_s, r_body_m)
        return np.asarray(v)

    def angular_velocity(self, t_s: float) -> np.ndarray:
        if not self._traj.t_start_s <= t_s <= self._traj.t_end_s:
            return np.zeros(3)
        return np.asarray(self._traj.angular_velocity_world(t_s))

    def trajectory(self):
        return self._traj


@dataclass(frozen=True)
class RadioModel:
    """How an object appears to the radar: a mesh with an ITU material, or a point RCS."""

    shape: Shape                      # Shape.POINT for a point scatterer, else a mesh
    mesh_local: trimesh.Trimesh       # body frame; for a point: a small cube around the point
    material: str = ""
    scattering_coefficient: float = 0.0
    thickness_m: float = 0.1
    rcs_m2: float = 0.0


@dataclass(frozen=True)
class WorldObject:
    object_id: int
    name: str
    kind: str                          # "static" or an actor kind (car, pedestrian, ...)
    radio: RadioModel
    visual_mesh_local: trimesh.Trimesh
    motion: Motion
    texture: str = "generic"           # procedural texture class for the camera
    color_rgb: tuple[float, float, float] | None = None  # own colour (linear RGB): tints the texture
    image: np.ndarray | None = None    # own texture uint8 [H, W, 3] on the mesh's UVs (replaces the procedural one)


@dataclass
class World:
    objects: list[WorldObject]
    ego: Motion
    T_ego_radar: np.ndarray = field(default_factory=lambda: np.eye(4))
    T_ego_camera: np.ndarray = field(default_factory=lambda: np.eye(4))
    T_ego_imu: np.ndarray = field(default_factory=lambda: np.eye(4))

    def T_world_radar(self, t_s: float) -> np.ndarray:
        return self.ego.pose(t_s) @ self.T_ego_radar

    def radar_velocity(self, t_s: float) -> np.ndarray:
        """World velocity of the radar's phase centre [m/s] (lever arm included)."""
        return self.ego.point_velocity(t_s, self.T_ego_radar[:3, 3])

    def T_world_camera(self, t_s: float) -> np.ndarray:
        return self.ego.pose(t_s) @ self.T_ego_camera

    def poses(self, t_s: float) -> dict[int, np.ndarray]:
        return {o.object_id: o.motion.pose(t_s) for o in self.objects}

    def names(self) -> list[str]:
        return [o.name for o in self.objects]


def static_object(obj: ObjectConfig) -> WorldObject:
    """A scene-file object: its mesh in its centred local frame, constant velocity."""
    if obj.included:
        return included_object(obj)
    mesh = local_mesh(obj)
    motion = ConstantVelocityMotion(make_pose(rotation_from_rpy(*obj.rpy_rad), obj.position_m), obj.velocity_mps)
    radio = RadioModel(shape=obj.shape, mesh_local=mesh, material=obj.material,
                       scattering_coefficient=obj.scattering_coefficient, thickness_m=obj.thickness_m,
                       rcs_m2=obj.rcs_m2)
    texture = {Shape.PLANE: "road" if abs(obj.rpy_rad[0]) < 0.1 else "facade", Shape.BOX: "facade"}.get(
        obj.shape, "generic")
    return WorldObject(obj.object_id, obj.name, "static", radio, mesh, motion, texture)


def included_object(obj: ObjectConfig) -> WorldObject:
    """An included shape: static, its own colour and texture; flat low shapes show a road texture."""
    mesh, image = included_mesh(obj)
    radio = RadioModel(shape=Shape.MESH, mesh_local=mesh, material=obj.material,
                       scattering_coefficient=obj.scattering_coefficient, thickness_m=obj.thickness_m)
    lo, hi = mesh.bounds + np.asarray(obj.position_m)[2] * np.array([0, 0, 1])
    ground = hi[2] - lo[2] < GROUND_HEIGHT_M and hi[2] < GROUND_HEIGHT_M
    return WorldObject(obj.object_id, obj.name, "static", radio, mesh, Motion(make_pose(np.eye(3), obj.position_m)),
                       "road" if ground else "facade", color_rgb=obj.color_rgb, image=image)


def point_cube(centre) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=[POINT_TARGET_SIZE_M] * 3)
    m.apply_translation(centre)
    return m


def build_world(scenario: Scenario) -> World:
    """The :class:`World` of ``scenario``: static objects, actors, traffic and the ego rig."""
    from simtest.world.scenario_world import actors_and_ego

    objects = [static_object(o) for o in scenario.objects]
    extra, ego, mounts = actors_and_ego(scenario, first_id=len(objects))
    return World(objects + extra, ego, **mounts)
