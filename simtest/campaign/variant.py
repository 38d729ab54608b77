"""The scene file of one campaign sequence: its base scene with the spec's values applied.

What each varied key does to the base scene's TOML document:

* ``seed``: ``[scene] seed``; the frame count: ``[frames] count``.
* ``radar_preset``: ``[radar] preset`` or ``[sensors.radar] preset``.
* ``ego_speed_mps`` and ``imu_preset`` need a sensor rig. A scene with a radar of its own
  (``[radar]``) becomes one: the ego stands where the radar stood (x, y; z = 0, the radar's
  rpy) with the radar mounted at (0, 0, z). The ego then moves at the given speed: waypoint
  egos keep their path (``speeds_mps``), fixed or constant-velocity egos move in a straight
  line along their heading (yaw). A traffic-driven ego cannot take a speed.
* ``ego_heading_deg``: turns the ego's path about its start by this angle (counter-clockwise
  seen from above): waypoints about the first one, a fixed or constant-velocity ego's yaw and
  velocity. ``ego_lateral_m``: shifts the path sideways, to the left of its initial heading
  (waypoints perpendicular to the first segment, a fixed or constant ego perpendicular to its
  yaw). Both make a rig of a ``[radar]`` scene as ``ego_speed_mps`` does, and are applied before
  it (so a speed is along the turned heading). Turned coordinates are rounded to 1e-9 m so that
  the written bytes do not depend on the last bit of a machine's sine.
* ``radar_height_m``, ``radar_yaw_deg``, ``radar_pitch_deg``: the radar's mount in the ego frame
  (``[sensors.radar] position_m[2]`` and ``rpy_deg``); a ``[radar]`` scene becomes a rig first,
  so the mount is relative to the ego (which keeps the radar's own pose).
* ``actors_count``: keeps the first N ``[[actors]]`` of the base scene (N at most their number).
  ``actor_kind.NAME``: the ``kind`` of actor NAME (car, truck, cyclist, pedestrian: its mesh
  and radio model, ``simtest/world/scenario_world.py``).
* ``traffic_vehicles``, ``traffic_density``: highway-env's ``vehicles_count`` and
  ``vehicles_density`` in ``[traffic] config`` (a scene with traffic only).
* ``start_offset_s``: added to ``[frames] start_s`` (the frames start later along every path:
  another stretch of the same drive).
* ``actor_speed_scale``: multiplies ``velocity_mps`` of every moving object and of
  constant-velocity actors, and ``speeds_mps`` of waypoint actors.
* ``scattering.NAME``: the ``scattering_coefficient`` in [0, 1] of the object or actor
  named NAME, or of every object and actor whose material is NAME.
* a geometry instance (a base with ``instances``, :mod:`simtest.campaign.geometry`): its drawn
  offsets, turns, materials, scattering coefficients and removals of static objects, applied last;
  the written file then opens with ``# Variant K of scenes/FAMILY.toml``, which names its geometry
  family for ``mmemp/split.py``.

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

from simtest.campaign.geometry import apply_geometry, family_of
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


_RIG_KEYS = ("ego_speed_mps", "imu_preset", "ego_heading_deg", "ego_lateral_m", "radar_height_m", "radar_yaw_deg",
             "radar_pitch_deg")


def _r9(x: float) -> float:
    return round(float(x), 9) + 0.0  # + 0.0: no "-0.0" in the file


def _own_ego(doc: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    ego = doc["ego"]
    if "source" in ego:
        _fail(where, f"[grid/random] {key}: the base scene's ego follows the traffic; vary the traffic instead or "
                     f"drop {key} for this base")
    return ego


def _ego_heading(doc: dict[str, Any], deg: float, where: str) -> None:
    ego = _own_ego(doc, "ego_heading_deg", where)
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    if "waypoints_xy_m" in ego:
        (x0, y0), *_ = ego["waypoints_xy_m"]
        ego["waypoints_xy_m"] = [[_r9(x0 + c * (x - x0) - s * (y - y0)), _r9(y0 + s * (x - x0) + c * (y - y0))]
                                 for x, y in ego["waypoints_xy_m"]]
        return
    rpy = [float(a) for a in ego.get("rpy_deg", [0.0, 0.0, 0.0])]
    rpy[2] = _r9((rpy[2] + deg + 180.0) % 360.0 - 180.0)
    ego["rpy_deg"] = rpy
    if "velocity_mps" in ego:
        vx, vy, vz = (float(v) for v in ego["velocity_mps"])
        ego["velocity_mps"] = [_r9(c * vx - s * vy), _r9(s * vx + c * vy), vz]


def _ego_lateral(doc: dict[str, Any], shift_m: float, where: str) -> None:
    ego = _own_ego(doc, "ego_lateral_m", where)
    if "waypoints_xy_m" in ego:
        (x0, y0), (x1, y1), *_ = ego["waypoints_xy_m"]
        n = math.hypot(x1 - x0, y1 - y0)
        nx, ny = -(y1 - y0) / n, (x1 - x0) / n
        ego["waypoints_xy_m"] = [[_r9(x + shift_m * nx), _r9(y + shift_m * ny)] for x, y in ego["waypoints_xy_m"]]
        return
    yaw = math.radians(float(ego.get("rpy_deg", [0.0, 0.0, 0.0])[2]))
    x, y, z = (float(v) for v in ego["position_m"])
    ego["position_m"] = [_r9(x - shift_m * math.sin(yaw)), _r9(y + shift_m * math.cos(yaw)), z]


def _radar_mount(doc: dict[str, Any], values: dict[str, Any]) -> None:
    radar = doc["sensors"]["radar"]
    if "radar_height_m" in values:
        pos = [float(v) for v in radar.get("position_m", [0.0, 0.0, 0.0])]
        radar["position_m"] = [pos[0], pos[1], float(values["radar_height_m"])]
    if "radar_pitch_deg" in values or "radar_yaw_deg" in values:
        rpy = [float(a) for a in radar.get("rpy_deg", [0.0, 0.0, 0.0])]
        rpy[1] = float(values.get("radar_pitch_deg", rpy[1]))
        rpy[2] = float(values.get("radar_yaw_deg", rpy[2]))
        radar["rpy_deg"] = rpy


def _actors(doc: dict[str, Any], values: dict[str, Any], where: str) -> None:
    actors = doc.get("actors", [])
    if "actors_count" in values:
        n = int(values["actors_count"])
        if n > len(actors):
            _fail(where, f"[grid/random] actors_count: {n} asked for, but the base scene has {len(actors)} "
                         "[[actors]]; keep actors_count <= their number")
        actors = actors[:n]
        if actors:
            doc["actors"] = actors
        else:
            doc.pop("actors", None)
    for key, kind in values.items():
        if key.startswith("actor_kind."):
            name = key.split(".", 1)[1]
            hit = next((a for a in actors if a.get("name") == name), None)
            if hit is None:
                _fail(where, f"[grid/random] {key}: the scene has no actor named '{name}'"
                             + (" (after actors_count)" if "actors_count" in values else "")
                             + f"; actors: {', '.join(a.get('name', '?') for a in actors) or 'none'}")
            hit["kind"] = kind


def _traffic(doc: dict[str, Any], values: dict[str, Any], where: str) -> None:
    for key, setting in (("traffic_vehicles", "vehicles_count"), ("traffic_density", "vehicles_density")):
        if key not in values:
            continue
        if "traffic" not in doc:
            _fail(where, f"[grid/random] {key}: the base scene has no [traffic]; use it with a highway-env base")
        cfg = doc["traffic"].setdefault("config", {})
        cfg[setting] = int(values[key]) if key == "traffic_vehicles" else float(values[key])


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
                     where: str, geometry: dict[str, Any] | None = None) -> dict[str, Any]:
    """The TOML document of the base scene with ``values`` and a geometry instance's edits applied (module doc)."""
    with open(base_scene, "rb") as fh:
        doc = copy.deepcopy(tomllib.load(fh))
    doc["scene"]["name"] = name
    if "seed" in values:
        doc["scene"]["seed"] = int(values["seed"])
    if frames is not None:
        doc["frames"]["count"] = int(frames)
    if "start_offset_s" in values:
        start = float(doc["frames"].get("start_s", 0.0)) + float(values["start_offset_s"])
        doc["frames"]["start_s"] = round(start, 9) + 0.0
    if any(k in values for k in _RIG_KEYS):
        _rig(doc)
    if "ego_heading_deg" in values:
        _ego_heading(doc, float(values["ego_heading_deg"]), where)
    if "ego_lateral_m" in values:
        _ego_lateral(doc, float(values["ego_lateral_m"]), where)
    if "ego_speed_mps" in values:
        _ego_speed(doc, float(values["ego_speed_mps"]), where)
    if "imu_preset" in values:
        doc["sensors"]["imu"] = {**doc["sensors"].get("imu", {"position_m": [0.2, 0.0, 0.5]}),
                                 "preset": values["imu_preset"]}
    if "radar_preset" in values:
        (doc["radar"] if "radar" in doc else doc["sensors"]["radar"])["preset"] = values["radar_preset"]
    if any(k.startswith("radar_") and k != "radar_preset" for k in values):
        _radar_mount(doc, values)
    _actors(doc, values, where)
    _traffic(doc, values, where)
    if "actor_speed_scale" in values:
        for t in doc.get("objects", []):
            _scale_motion(t, float(values["actor_speed_scale"]))
        for t in doc.get("actors", []):
            _scale_motion(t, float(values["actor_speed_scale"]))
    for key, v in values.items():
        if key.startswith("scattering."):
            _scattering(doc, key.split(".", 1)[1], v, where)
    if geometry is not None:
        apply_geometry(doc, geometry["objects"])
    return doc


def write_variant(base_scene: Path, values: dict[str, Any], frames: int | None, name: str, out: Path,
                  where: str, geometry: dict[str, Any] | None = None) -> bytes:
    """Write the sequence's scene file ``out``; returns its bytes (their SHA-256 is the scene hash)."""
    doc = variant_document(base_scene, values, frames, name, where, geometry)
    out.parent.mkdir(parents=True, exist_ok=True)
    for t in doc.get("objects", []):
        if t.get("shape") == "mesh" and "file" in t:
            mesh = (base_scene.parent / t["file"]).resolve()
            t["file"] = os.path.relpath(mesh, out.parent.resolve())
    data = tomli_w.dumps(doc).encode()
    if geometry is not None:
        data = (f"# Variant {int(geometry['instance'])} of scenes/{family_of(base_scene)}.toml "
                f"(geometry instance of campaign sequence {name})\n").encode() + data
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, out)
    return data
