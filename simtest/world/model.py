"""The world of a scenario: every object with its meshes, radio model and motion, and the ego rig.

One :class:`World` feeds every sensor: the radar's Sionna scene, the camera's Mitsuba scene
and the IMU all sample the same :class:`Motion` of the same objects, so their truths agree.
Object ids are the scenario's: static objects first (scene-file order), then actors, then
traffic vehicles; the same ids appear in radar truth and in instance images.

The types (:class:`Motion` and its kinds, :class:`RadioModel`, :class:`WorldObject`, :class:`World`)
live in :mod:`simtest.world.objects` and are importable from here too; the actors, traffic and ego rig
come from :mod:`simtest.world.scenario_world`.
"""

from __future__ import annotations

import numpy as np

from simtest.frames import make_pose, rotation_from_rpy
from simtest.scenario import ObjectConfig, Scenario, Shape
from simtest.world.meshes import included_mesh, local_mesh
from simtest.world.objects import (
    ConstantVelocityMotion,
    Motion,
    RadioModel,
    TrajectoryMotion,
    World,
    WorldObject,
    point_cube,
)
from simtest.world.scenario_world import actors_and_ego

__all__ = ["GROUND_HEIGHT_M", "ConstantVelocityMotion", "Motion", "RadioModel", "TrajectoryMotion", "World",
           "WorldObject", "build_world", "included_object", "point_cube", "static_object"]

GROUND_HEIGHT_M = 0.5   # an included shape lower and flatter than this is ground (road texture)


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


def build_world(scenario: Scenario) -> World:
    """The :class:`World` of ``scenario``: static objects, actors, traffic and the ego rig."""
    objects = [static_object(o) for o in scenario.objects]
    extra, ego, mounts = actors_and_ego(scenario, first_id=len(objects))
    return World(objects + extra, ego, **mounts)
