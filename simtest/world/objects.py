"""The world's types: motions, radio models, objects and the :class:`World` itself.

:mod:`simtest.world.model` builds a :class:`World` from a scenario (its static objects here,
actors and the ego rig in :mod:`simtest.world.scenario_world`); both build on these types, so the
scenario's two halves import them from here and not from each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from simtest.scenario import Shape
from simtest.world.meshes import POINT_TARGET_SIZE_M

__all__ = ["ConstantVelocityMotion", "Motion", "NO_OCCLUDER_BOX_M", "RadioModel", "TrajectoryMotion", "World",
           "WorldObject", "point_cube", "point_occluder", "point_shadows"]

NO_OCCLUDER_BOX_M = 1e-3   # bounding box of a point target without an occluder (occluder_m = 0), see point_occluder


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


def point_cube(centre) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=[POINT_TARGET_SIZE_M] * 3)
    m.apply_translation(centre)
    return m


def point_occluder(centre, size_m: float) -> trimesh.Trimesh:
    """The ray tracer's mesh of a point target at ``centre`` [3] whose occluder is a cube of edge ``size_m``.

    Sionna places a sensing target at the centre of its mesh's bounding box and lets the mesh absorb every ray
    that meets it, so a cube of edge s hides what lies behind it from the radar. ``size_m = 0`` (no occluder):
    one triangle of zero area along the diagonal of a :data:`NO_OCCLUDER_BOX_M` cube, a bounding box with the
    target at its centre that no ray can hit (a degenerate triangle has no intersection).
    """
    if size_m > 0:
        m = trimesh.creation.box(extents=[size_m] * 3)
        m.apply_translation(centre)
        return m
    h = NO_OCCLUDER_BOX_M / 2
    v = np.asarray(centre, dtype=float) + np.array([[-h, -h, -h], [0.0, 0.0, 0.0], [h, h, h]])
    return trimesh.Trimesh(vertices=v, faces=[[0, 1, 2]], process=False)


def point_shadows(world: World, times_s: np.ndarray, occluders_m: dict[int, float]) -> list[tuple[int, int, list[int]]]:
    """Point targets hidden from the radar by another point target's occluder cube, frame by frame.

    ``occluders_m``: object id -> occluder edge [m] of every point target (0: none). At each time of
    ``times_s`` the segment from the radar to target i is tested against the cube of every other target j
    (centred on j, turned with j's pose; closed, so a target on a cube's face counts as hidden). Returns
    (hidden id, occluding id, [frame indices]) for every pair that meets at some frame, in id order.
    """
    ids = [o.object_id for o in world.objects if o.object_id in occluders_m]
    if len(ids) < 2:
        return []
    objs = {o.object_id: o for o in world.objects}
    centre = {i: objs[i].radio.mesh_local.bounds.mean(axis=0) for i in ids}
    hits: dict[tuple[int, int], list[int]] = {}
    for k, t in enumerate(np.asarray(times_s, dtype=float)):
        r = world.T_world_radar(float(t))[:3, 3]
        poses = {i: objs[i].motion.pose(float(t)) for i in ids}
        p = np.array([poses[i][:3, :3] @ centre[i] + poses[i][:3, 3] for i in ids])   # [n, 3] world
        for jj, j in enumerate(ids):
            half = occluders_m[j] / 2
            if half <= 0:
                continue
            R = poses[j][:3, :3]
            a = R.T @ (r - p[jj])                 # radar in j's frame
            d = (p - r) @ R                       # [n, 3] radar -> target i, in j's frame
            lo, hi = np.zeros(len(ids)), np.ones(len(ids))
            with np.errstate(divide="ignore", invalid="ignore"):
                for ax in range(3):
                    s0, s1 = (-half - a[ax]) / d[:, ax], (half - a[ax]) / d[:, ax]
                    flat = d[:, ax] == 0
                    s0 = np.where(flat, np.where(abs(a[ax]) <= half, -np.inf, np.inf), s0)
                    s1 = np.where(flat, np.where(abs(a[ax]) <= half, np.inf, -np.inf), s1)
                    lo, hi = np.maximum(lo, np.minimum(s0, s1)), np.minimum(hi, np.maximum(s0, s1))
            for ii in np.flatnonzero(lo <= hi):
                if ii != jj:
                    hits.setdefault((ids[ii], j), []).append(k)
    return [(i, j, frames) for (i, j), frames in sorted(hits.items())]
