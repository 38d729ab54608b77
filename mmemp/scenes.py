"""Ego-moving variants of the shipped scene files, for refinement experiments and the frozen split's drives.

``street_canyon.toml`` has a static radar of its own (a ``[radar]`` table); the stability check
and radar odometry need a moving ego, so :func:`ego_variant` rewrites a scene as a sensor rig
(``[ego]`` waypoints + ``[sensors.radar]`` + ``[sensors.imu]``, no camera) driving along the
street at a chosen speed. Scenes that already have a rig keep their mounts; their ego path is
replaced by a straight (or gently curved) drive at the chosen speed.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

__all__ = ["dump_toml", "ego_variant"]


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(doc: dict[str, Any]) -> str:
    """TOML text of a scene document: tables, sub-tables, arrays of tables, inline tables for dicts
    nested deeper (the subset scene files use)."""
    out: list[str] = []

    def table(name: str, t: dict[str, Any]) -> None:
        scalars = {k: v for k, v in t.items() if not isinstance(v, dict) and not _is_aot(v)}
        subs = {k: v for k, v in t.items() if isinstance(v, dict) and name.count(".") == 0 and k != "config"}
        inline = {k: v for k, v in t.items() if isinstance(v, dict) and k not in subs}
        if scalars or inline or not subs:
            out.append(f"[{name}]")
            out.extend(f"{k} = {_value(v)}" for k, v in {**scalars, **inline}.items())
            out.append("")
        for k, v in subs.items():
            table(f"{name}.{k}", v)

    for key, val in doc.items():
        if isinstance(val, dict):
            table(key, val)
        elif _is_aot(val):
            for item in val:
                out.append(f"[[{key}]]")
                out.extend(f"{k} = {_value(v)}" for k, v in item.items())
                out.append("")
        else:
            raise ValueError(f"top-level key {key!r} must be a table")
    return "\n".join(out) + "\n"


def _is_aot(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def ego_variant(scene: str | Path, out: str | Path, speed_mps: float, *, frames: int | None = None,
                seed: int | None = None, start_xy_m: tuple[float, float] = (0.0, 0.0), heading_rad: float = 0.0,
                curve_m: float = 0.0, radar_mount_m: tuple[float, float, float] | None = None,
                imu_preset: str = "consumer", name_suffix: str | None = None,
                samples_per_src: int | None = None, keep_camera: bool = False) -> Path:
    """Write an ego-moving, radar + IMU variant of a scene file.

    Args:
        scene: a scene file (``scenes/*.toml``).
        out: the variant's path.
        speed_mps: ego speed [m/s], constant along the drive.
        frames: radar frame count (default: the scene's).
        seed: scene seed (default: the scene's).
        start_xy_m: where the ego's origin starts (world, m).
        heading_rad: drive direction, from world x towards y [rad].
        curve_m: lateral offset of the path's midpoint [m] (0: straight), so the ego turns gently.
        radar_mount_m: radar position in the ego frame [m]; default the scene's mount, or
            (0, 0, z of the scene's ``[radar]``) for a scene with a radar of its own.
        imu_preset: IMU noise preset.
        name_suffix: appended to the scene name (default ``_v<speed>``).
        samples_per_src: solver rays per source (default: the scene's).
        keep_camera: keep the scene's camera (for the dynamic reconstruction's per-object
            neighbourhoods); by default it is dropped (radar and IMU only, faster).

    Returns:
        ``out`` as a Path.
    """
    doc = tomllib.loads(Path(scene).read_text())
    n = int(frames if frames is not None else doc["frames"]["count"])
    period = float(doc["frames"]["period_s"])
    length = max(speed_mps * (n * period + 0.5), 1.0)
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    x0, y0 = start_xy_m
    mid = (x0 + 0.5 * length * c - curve_m * s, y0 + 0.5 * length * s + curve_m * c)
    end = (x0 + length * c, y0 + length * s)
    if "radar" in doc:
        radar = doc.pop("radar")
        z = float(radar.get("position_m", [0.0, 0.0, 0.8])[2])
        mount = list(radar_mount_m) if radar_mount_m is not None else [0.0, 0.0, z]
        sensors = {"radar": {"preset": radar.get("preset", "default"), "position_m": mount}}
    else:
        sensors = dict(doc.pop("sensors"))
        if not keep_camera:
            sensors.pop("camera", None)
        sensors["radar"] = dict(sensors["radar"])
        if radar_mount_m is not None:
            sensors["radar"]["position_m"] = list(radar_mount_m)
    sensors["imu"] = {**sensors.get("imu", {"position_m": [0.2, 0.0, 0.5]}), "preset": imu_preset}
    scene_t = dict(doc.pop("scene"))
    scene_t["name"] = scene_t["name"] + (name_suffix if name_suffix is not None else f"_v{speed_mps:g}")
    if seed is not None:
        scene_t["seed"] = int(seed)
    frames_t = {**doc.pop("frames"), "count": n}
    doc.pop("ego", None)
    doc.pop("traffic", None)
    ego = {"waypoints_xy_m": [[x0, y0], [mid[0], mid[1]], [end[0], end[1]]], "speeds_mps": float(speed_mps)}
    solver = dict(doc.pop("solver", {}))
    if samples_per_src is not None:
        solver["samples_per_src"] = int(samples_per_src)
    new = {"scene": scene_t, "frames": frames_t, "ego": ego, "sensors": sensors, "solver": solver, **doc}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(dump_toml(new))
    return out
