"""Actors, traffic and the ego rig of a scenario as world objects and motions."""

from __future__ import annotations

import numpy as np

from simtest.errors import ScenarioError
from simtest.frames import make_pose, rotation_from_rpy
from simtest.scenario import ActorConfig, MotionConfig, MotionKind, Scenario, Shape
from simtest.world.actors import actor_mesh, torso_point
from simtest.world.objects import (
    ConstantVelocityMotion,
    Motion,
    RadioModel,
    TrajectoryMotion,
    WorldObject,
    point_cube,
)


def motion_from_config(mc: MotionConfig, where: str) -> Motion:
    if mc.kind is MotionKind.FIXED:
        return Motion(mc.pose_at(0.0))
    if mc.kind is MotionKind.CONSTANT:
        return ConstantVelocityMotion(mc.pose_at(0.0), mc.velocity_mps)
    if mc.kind is MotionKind.WAYPOINTS:
        from simtest.motion import Trajectory, TrajectoryError

        try:
            traj = Trajectory.from_waypoints(np.asarray(mc.waypoints_xy_m), np.asarray(mc.speeds_mps), z_m=mc.z_m,
                                             t0_s=mc.start_s)
        except TrajectoryError as exc:
            raise ScenarioError(f"{where}: {exc}") from None
        return TrajectoryMotion(traj)
    raise ScenarioError(f"{where}: motion '{mc.kind.value}' is not allowed here")


def _actor_object(object_id: int, name: str, kind: str, motion: Motion, material: str, scattering: float,
                  rcs_m2: float, length_m: float | None = None, width_m: float | None = None) -> WorldObject:
    visual = actor_mesh(kind, length_m, width_m)
    if kind == "pedestrian":
        # a person's return: a point scatterer at the torso (no ITU material models skin at 77 GHz)
        radio = RadioModel(Shape.POINT, point_cube(torso_point(kind)), rcs_m2=rcs_m2)
        texture = "person"
    else:
        radio = RadioModel(Shape.MESH, visual, material=material, scattering_coefficient=scattering, thickness_m=0.01)
        texture = "vehicle"
    return WorldObject(object_id, name, kind, radio, visual, motion, texture)


def actors_and_ego(scenario: Scenario, first_id: int) -> tuple[list[WorldObject], Motion, dict]:
    src = scenario.source.name
    objects: list[WorldObject] = []
    oid = first_id
    a: ActorConfig
    for i, a in enumerate(scenario.actors):
        motion = motion_from_config(a.motion, f"{src}: [actors[{i}]]")
        objects.append(_actor_object(oid, a.name, a.kind, motion, a.material, a.scattering_coefficient, a.rcs_m2))
        oid += 1
    ego: Motion | None = None
    if scenario.traffic is not None:
        from simtest.motion import simulate_highway

        tr = scenario.traffic
        tracks = simulate_highway(tr.env_id, tr.config, tr.duration_s, scenario.seed)
        for track in tracks.values():
            motion = TrajectoryMotion(track.trajectory)
            if track.is_ego and scenario.ego.kind is MotionKind.TRAFFIC:
                ego = motion
                continue
            kind = "truck" if track.length_m > 6 else "car"
            objects.append(_actor_object(oid, f"vehicle_{track.actor_id}", kind, motion, "metal", 0.3, 1.0,
                                         track.length_m, track.width_m))
            oid += 1
    if ego is None:
        ego = motion_from_config(scenario.ego, f"{src}: [ego]")
    mounts = {"T_ego_radar": make_pose(rotation_from_rpy(*scenario.radar.rpy_rad), scenario.radar.position_m)}
    if scenario.camera is not None:
        mounts["T_ego_camera"] = make_pose(rotation_from_rpy(*scenario.camera.rpy_rad), scenario.camera.position_m)
    if scenario.imu is not None:
        mounts["T_ego_imu"] = make_pose(rotation_from_rpy(*scenario.imu.rpy_rad), scenario.imu.position_m)
    return objects, ego, mounts
