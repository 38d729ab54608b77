"""The scene file of one campaign sequence: its base scene with the spec's values applied.

What each varied key does to the base scene's TOML document:

* ``seed``: ``[scene] seed``; the frame count: ``[frames] count``.
* ``radar_preset``: ``[radar] preset`` or ``[sensors.radar] preset``.
* ``ego_speed_mps`` and ``imu_preset`` need a sensor rig. A scene with a radar of its own
  (``[radar]``) becomes one: the ego stands where the radar stood (x, y; z = 0, the radar's
  rpy) with the radar mounted at (0, 0, z). The ego then moves at the given speed: waypoint
  egos keep their path (``speeds_mps``), fixed or constant-velocity egos move in a straight
  line along their heading (yaw). A traffic-driven ego cannot take a speed.
* ``actor_speed_scale``: multiplies ``velocity_mps`` of every moving object and of
  constant-velocity actors, and ``speeds_mps`` of waypoint actors.
* ``scattering.NAME``: the ``scattering_coefficient`` in [0, 1] of the object or actor
  named NAME, or of every object and actor whose material is NAME.

The written file is then loaded by :func:`simtest.scenario.load_scene`, so every value is
checked by the scene loader itself; its SHA-256 is the store manifest's ``scene_sha256``.
Mesh paths are rewritten relative to the written file, so a mesh scene's hash depends on
where the output directory lies relative to the base scene (not on the machine).
"""

from __future__ import annotations

import copy
import math
import os
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from simtest.errors import ScenarioError


def _fail(where: str, message: str) -> None:
    raise ScenarioError(f"{where}: {message}")


def _rig(doc: dict[str, Any]) -> None:
    """Turn a ``[radar]`` scene into an ``[ego]`` + ``[sensors.radar]`` rig, in place."""
    if "radar" not in doc:
        return
    radar = doc.pop("radar")
    pos = list(radar.get("position_m", [0.0, 0.0, 0.0]))
    ego: dict[str, Any] = {"position_m": [pos[0], pos[1], 0.0]}
    if "rpy_deg" in radar:
        ego["rpy_deg"] = radar["rpy_deg"]
    if "velocity_mps" in radar:
        ego["velocity_mps"] = radar["velocity_mps"]
    doc["ego"] = ego
    doc["sensors"] = {"radar": {"preset": radar.get("preset", "default"), "position_m": [0.0, 0.0, pos[2]]}}


def _ego_speed(doc: dict[str, Any], speed: float, where: str) -> None:
    ego = doc["ego"]
    if "source" in ego:
        _fail(where, "[grid/random] ego_speed_mps: the base scene's ego follows the traffic; vary the traffic "
                     "instead or drop ego_speed_mps for this base")
    if "waypoints_xy_m" in ego:
        ego["speeds_mps"] = float(speed)
        return
    yaw = math.radians(float(ego.get("rpy_deg", [0.0, 0.0, 0.0])[2]))
    ego["velocity_mps"] = [speed * math.cos(yaw), speed * math.sin(yaw), 0.0]


def _scale_motion(t: dict[str, Any], scale: float) -> None:
    if "velocity_mps" in t:
        t["velocity_mps"] = [float(v) * scale for v in t["velocity_mps"]]
    if "speeds_mps" in t:
        sp = t["speeds_mps"]
        t["speeds_mps"] = [float(v) * scale for v in sp] if isinstance(sp, list) else float(sp) * scale


def _scattering(doc: dict[str, Any], name: str, value: float, where: str) -> None:
    hits = 0
    for t in list(doc.get("objects", [])) + list(doc.get("actors", [])):
        if t.get("name") == name or t.get("material") == name:
            if t.get("shape") == "point":
                if t.get("name") == name:
                    _fail(where, f"[grid/random] scattering.{name}: '{name}' is a point target (it has rcs_m2, "
                                 "no scattering coefficient)")
                continue
            t["scattering_coefficient"] = float(value)
            hits += 1
    if not hits:
        _fail(where, f"[grid/random] scattering.{name}: no object, actor or material of the base scene is "
                     f"named '{name}'; use an object name or a material (e.g. concrete)")


def variant_document(base_scene: Path, values: dict[str, Any], frames: int | None, name: str,
                     where: str) -> dict[str, Any]:
    """The TOML document of the base scene with ``values`` applied (see the module doc)."""
    with open(base_scene, "rb") as fh:
        doc = copy.deepcopy(tomllib.load(fh))
    doc["scene"]["name"] = name
    if "seed" in values:
        doc["scene"]["seed"] = int(values["seed"])
    if frames is not None:
        doc["frames"]["count"] = int(frames)
    if "ego_speed_mps" in values or "imu_preset" in values:
        _rig(doc)
    if "ego_speed_mps" in values:
        _ego_speed(doc, float(values["ego_speed_mps"]), where)
    if "imu_preset" in values:
        doc["sensors"]["imu"] = {**doc["sensors"].get("imu", {"position_m": [0.2, 0.0, 0.5]}),
                                 "preset": values["imu_preset"]}
    if "radar_preset" in values:
        (doc["radar"] if "radar" in doc else doc["sensors"]["radar"])["preset"] = values["radar_preset"]
    if "actor_speed_scale" in values:
        for t in doc.get("objects", []):
            _scale_motion(t, float(values["actor_speed_scale"]))
        for t in doc.get("actors", []):
            _scale_motion(t, float(values["actor_speed_scale"]))
    for key, v in values.items():
        if key.startswith("scattering."):
            _scattering(doc, key.split(".", 1)[1], v, where)
    return doc


def write_variant(base_scene: Path, values: dict[str, Any], frames: int | None, name: str, out: Path,
                  where: str) -> bytes:
    """Write the sequence's scene file ``out``; returns its bytes (their SHA-256 is the scene hash)."""
    doc = variant_document(base_scene, values, frames, name, where)
    out.parent.mkdir(parents=True, exist_ok=True)
    for t in doc.get("objects", []):
        if t.get("shape") == "mesh" and "file" in t:
            mesh = (base_scene.parent / t["file"]).resolve()
            t["file"] = os.path.relpath(mesh, out.parent.resolve())
    data = tomli_w.dumps(doc).encode()
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, out)
    return data
