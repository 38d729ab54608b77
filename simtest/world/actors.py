"""Meshes of the things that move: vehicles and people (trimesh), in their body frames.

Body frame: x forward, y left, z up, origin on the ground under the footprint centre, so a
pose from a trajectory on the road plane puts the wheels on z = 0.
"""

from __future__ import annotations

import numpy as np
import trimesh

# Footprint and height [m] of each kind; radio model per kind is in simtest.world.model.
ACTOR_SIZES = {
    "car": (4.5, 1.8, 1.5),
    "truck": (8.0, 2.5, 3.2),
    "cyclist": (1.8, 0.6, 1.7),
    "pedestrian": (0.5, 0.5, 1.75),
}


def _box(extents, centre) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def vehicle_mesh(length_m: float, width_m: float, height_m: float) -> trimesh.Trimesh:
    """A body and a cabin: faces at several heights and angles, like a car's."""
    body_h = 0.55 * height_m
    clearance = 0.2 * height_m
    body = _box((length_m, width_m, body_h - clearance), (0, 0, clearance + (body_h - clearance) / 2))
    cabin = _box((0.5 * length_m, 0.9 * width_m, height_m - body_h), (-0.05 * length_m, 0, (body_h + height_m) / 2))
    centres, radius, half = wheel_boxes(length_m, width_m, height_m)
    wheels = [_box(2 * half, c) for c in centres]
    return trimesh.util.concatenate([body, cabin, *wheels])


WHEEL_LENGTH_M, WHEEL_WIDTH_M = 0.6, 0.25


def wheel_boxes(length_m: float, width_m: float, height_m: float) -> tuple[np.ndarray, float, np.ndarray]:
    """A vehicle's wheels in its body frame: centres [4, 3], rolling radius [m] and box half-sizes [3].

    Each wheel is a box resting on the ground whose centre is the hub: it rolls about the
    body's y axis at omega = v_x / radius, so its contact point is at rest.
    """
    wheel_h = 0.2 * height_m + 0.15
    centres = np.array([(sx * 0.33 * length_m, sy * (width_m / 2 - 0.1), wheel_h / 2)
                        for sx in (-1, 1) for sy in (-1, 1)])
    return centres, wheel_h / 2, np.array([WHEEL_LENGTH_M / 2, WHEEL_WIDTH_M / 2, wheel_h / 2])


def vehicle_wheels(bounds_local_m: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """:func:`wheel_boxes` of a :func:`vehicle_mesh` from its bounds [2, 3] (wheels stick out 0.025 m a side)."""
    ext = bounds_local_m[1] - bounds_local_m[0]
    return wheel_boxes(float(ext[0]), float(ext[1]) - 2 * (WHEEL_WIDTH_M / 2 - 0.1), float(ext[2]))


def wheel_velocity(points_body_m: np.ndarray, v_forward_mps: float, wheels) -> np.ndarray:
    """[N, 3] body-frame velocity of ``points_body_m`` [N, 3] relative to the body from the wheels' spin.

    Points inside a wheel box turn about its hub at omega = v_forward / radius about +y
    (rolling forward); other points get zero.
    """
    centres, radius, half = wheels
    p = np.asarray(points_body_m, dtype=np.float64)
    out = np.zeros_like(p)
    omega = np.array([0.0, v_forward_mps / radius, 0.0])
    for c in centres:
        inside = np.all(np.abs(p - c) <= half + 1e-6, axis=1)
        if inside.any():
            out[inside] = np.cross(omega, p[inside] - c)
    return out


def pedestrian_mesh(height_m: float = 1.75) -> trimesh.Trimesh:
    """Legs, torso and head of a standing person."""
    legs = trimesh.creation.cylinder(radius=0.15, height=0.48 * height_m, sections=16)
    legs.apply_translation((0, 0, 0.24 * height_m))
    torso = trimesh.creation.cylinder(radius=0.2, height=0.38 * height_m, sections=16)
    torso.apply_translation((0, 0, 0.67 * height_m))
    head = trimesh.creation.icosphere(subdivisions=2, radius=0.12)
    head.apply_translation((0, 0, height_m - 0.12))
    return trimesh.util.concatenate([legs, torso, head])


def actor_mesh(kind: str, length_m: float | None = None, width_m: float | None = None) -> trimesh.Trimesh:
    L, W, H = ACTOR_SIZES[kind]
    L, W = length_m or L, width_m or W
    if kind == "pedestrian":
        return pedestrian_mesh(H)
    if kind == "cyclist":
        rider = pedestrian_mesh(H)
        bike = _box((L, 0.1, 0.9), (0, 0, 0.45))
        return trimesh.util.concatenate([rider, bike])
    return vehicle_mesh(L, W, H)


def torso_point(kind: str) -> np.ndarray:
    """Body-frame point [3] where a person's radar return is concentrated."""
    return np.array([0.0, 0.0, 0.6 * ACTOR_SIZES[kind][2]])
