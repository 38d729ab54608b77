"""Spinning-LiDAR scans by Mitsuba ray casts on the meshes the camera renders.

``LidarSimulator(world, preset, T_ego_lidar, seed).scan(index, t_s)`` returns one turn of the head
starting at ``t_s``. Every beam is one ray along its axis, cast with ``Scene.ray_intersect`` into
the camera's :class:`~simtest.camera.renderer.VisualScene` (the same meshes, textures and actor
ids as the camera's instance image), so a point's object id is exact.

Timing: column ``c`` of the turn fires at ``t_s + c / (columns * rate_hz)`` and the LiDAR's own
pose is the ego's at that instant (the scan is not motion-compensated, as a real sensor's driver
outputs it: every point is in the LiDAR frame at its own firing time, ``time_offset_s`` after the
scan's start). Moving objects are placed ``pose_steps`` times a turn, at the middle of each step's
columns (the BVH is rebuilt per placement, so per column would cost 1800 rebuilds a scan): a point
on an object moving at ``v`` is off its firing-time position by at most ``v / (2 pose_steps
rate_hz)``, 2.5 cm at 10 m/s with the shipped presets (20 steps at 10 Hz), under the range noise.
Which beams return, their range noise and intensity: :mod:`simtest.lidar.model`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from simtest.frames import azimuth_elevation_to_direction
from simtest.lidar.model import detection_probability
from simtest.lidar.presets import LidarPreset

__all__ = ["POINT_FIELDS", "POINT_TRUTH_FIELDS", "LidarGrid", "LidarScan", "LidarSimulator", "scan_rng"]

LIDAR_STREAM = 1_000_033  # seed tag of the LiDAR's detection and range-noise generators

#: per-point measurement arrays of a scan (what the sensor outputs) and their per-point truth
POINT_FIELDS = ("xyz_m", "intensity", "beam", "time_offset_s")
POINT_TRUTH_FIELDS = ("object_id", "xyz_world_m", "incidence_deg", "reflectivity")


def scan_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of scan ``index``'s drop-outs and range noise (independent of every other stream)."""
    return np.random.default_rng([int(seed), LIDAR_STREAM, int(index)])


@dataclass(frozen=True)
class LidarGrid:
    """Every beam of one scan, ``[columns, beams]``, before and after the detection model (diagnostics).

    Attributes:
        hit: a surface within the ray's reach (2 x max range).
        detected: reported as a point.
        range_m: true range [m] (inf without a hit).
        incidence_deg: angle between the beam and the surface normal [deg] (nan without a hit).
        reflectivity: surface reflectivity at the hit (nan without a hit).
        p_detect: detection probability of the model.
        object_id: object hit, -1 none.
    """

    hit: np.ndarray
    detected: np.ndarray
    range_m: np.ndarray
    incidence_deg: np.ndarray
    reflectivity: np.ndarray
    p_detect: np.ndarray
    object_id: np.ndarray


@dataclass(frozen=True)
class LidarScan:
    """One turn of the head: N reported points, each in the LiDAR frame at its own firing time.

    Attributes:
        index: scan index; ``time_s`` the turn's start [s]; ``T_world_lidar`` [4, 4] the pose then.
        xyz_m: [N, 3] float32 measured point (noisy range along the beam) [m], LiDAR frame at firing.
        intensity: [N] float32 apparent reflectivity ``rho cos(theta)`` of the return, in [0, 1].
        beam: [N] int16 laser index, 0 the lowest (Velodyne's ``ring``).
        time_offset_s: [N] float32 firing time after ``time_s`` [s].
        object_id: [N] int32 exact id of the object hit (the camera's instance id). Truth.
        xyz_world_m: [N, 3] float64 exact hit point in world [m]. Truth.
        incidence_deg: [N] float32 exact incidence angle [deg]. Truth.
        reflectivity: [N] float32 the surface's reflectivity at the hit. Truth.
        grid: every beam (:class:`LidarGrid`), not stored.
        timings_s: wall time of the parts of the scan.
    """

    index: int
    time_s: float
    T_world_lidar: np.ndarray
    xyz_m: np.ndarray
    intensity: np.ndarray
    beam: np.ndarray
    time_offset_s: np.ndarray
    object_id: np.ndarray
    xyz_world_m: np.ndarray
    incidence_deg: np.ndarray
    reflectivity: np.ndarray
    grid: LidarGrid | None = None
    timings_s: dict | None = None

    @property
    def n_points(self) -> int:
        return int(len(self.xyz_m))


def _ego_poses(motion, times: np.ndarray) -> np.ndarray:
    """``T_world_ego`` [T, 4, 4] of an ego :class:`~simtest.world.model.Motion` at ``times`` (vectorised along a
    trajectory, held at its ends as :class:`~simtest.world.model.TrajectoryMotion` does)."""
    from simtest.world.model import TrajectoryMotion

    if isinstance(motion, TrajectoryMotion):
        traj = motion.trajectory()
        return np.asarray(traj.pose(np.clip(times, traj.t_start_s, traj.t_end_s)))
    return np.stack([motion.pose(float(t)) for t in times])


class LidarSimulator:
    """Scans of ``world`` by a LiDAR of ``preset`` mounted at ``T_ego_lidar`` on the ego.

    Args:
        world: the :class:`~simtest.world.model.World` (objects, motions, ego).
        preset: the sensor.
        T_ego_lidar: [4, 4] mount in the ego frame.
        seed: the scene seed (textures as the camera's; the scans' generators, :func:`scan_rng`).
        rate_hz: turns a second (the preset's when None).
    """

    def __init__(self, world, preset: LidarPreset, T_ego_lidar: np.ndarray, seed: int = 0,
                 rate_hz: float | None = None):
        from simtest.camera.render_world import world_render_objects
        from simtest.camera.renderer import VisualScene

        self.world = world
        self.preset = preset
        self.rate_hz = float(rate_hz or preset.rate_hz)
        self.T_ego_lidar = np.asarray(T_ego_lidar, dtype=np.float64)
        self.seed = int(seed)
        self.visual = VisualScene(world_render_objects(world, seed))
        self._moving = [o for o in world.objects if o.motion.moving]
        az, el = preset.azimuths_rad, preset.elevations_rad
        az, el = np.broadcast_arrays(az[:, None], el[None, :])
        self._dirs = azimuth_elevation_to_direction(az, el)  # [C, B, 3], LiDAR frame
        C = preset.columns
        self._col_dt = 1.0 / (C * self.rate_hz)
        K = preset.pose_steps if self._moving else 1
        self._steps = np.array_split(np.arange(C), K)
        self._placed = False

    def _cast(self, mi, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        """Cast rays [N] (world); range, cos incidence, reflectivity and actor id of each first hit."""
        import drjit as dr

        o32, d32 = origins.astype(np.float32), dirs.astype(np.float32)
        ray = mi.Ray3f(mi.Point3f(o32[:, 0], o32[:, 1], o32[:, 2]), mi.Vector3f(d32[:, 0], d32[:, 1], d32[:, 2]))
        ray.maxt = mi.Float(2.0 * self.preset.max_range_m)
        si = self.visual.scene.ray_intersect(ray)
        valid = si.is_valid()
        albedo = si.bsdf().eval_diffuse_reflectance(si, valid)
        rho = (albedo.x + albedo.y + albedo.z) / 3.0
        cos_i = dr.abs(dr.dot(si.n, ray.d))
        t = dr.select(valid, si.t, dr.inf)
        reg = dr.select(valid, dr.reinterpret_array(mi.UInt32, si.shape), 0)
        dr.eval(t, cos_i, rho, reg, valid)
        hit = np.asarray(valid, dtype=bool)
        return {"hit": hit, "range_m": np.asarray(t, dtype=np.float64),
                "cos": np.where(hit, np.asarray(cos_i, dtype=np.float64), np.nan),
                "reflectivity": np.where(hit, np.asarray(rho, dtype=np.float64), np.nan),
                "object_id": self.visual.actor_of(np.asarray(reg), hit)}

    def _place(self, t_s: float) -> None:
        if self._placed and not self._moving:
            return
        objects = self._moving if self._placed else self.world.objects
        self.visual.set_poses({o.object_id: o.motion.pose(t_s) for o in objects})
        self._placed = True

    def scan(self, index: int, t_s: float, keep_grid: bool = False) -> LidarScan:
        """The turn starting at ``t_s`` (module docstring); ``keep_grid`` keeps every beam's diagnostics.

        Activates the visual scene's Mitsuba variant for the scan (a switch of variants reloads Mitsuba's
        modules, about half a second: a caller scanning many times beside another variant's scene holds it
        around the loop with :func:`~simtest.camera.renderer.mitsuba_variant`).
        """
        from simtest.camera.renderer import mitsuba_variant

        with mitsuba_variant() as mi:
            return self._scan(mi, index, t_s, keep_grid)

    def _scan(self, mi, index: int, t_s: float, keep_grid: bool) -> LidarScan:
        p = self.preset
        C, B = self._dirs.shape[:2]
        t0 = time.perf_counter()
        t_col = t_s + np.arange(C) * self._col_dt
        T_world_lidar = _ego_poses(self.world.ego, t_col) @ self.T_ego_lidar  # [C, 4, 4]
        d_world = np.einsum("cij,cbj->cbi", T_world_lidar[:, :3, :3], self._dirs)
        origins = np.broadcast_to(T_world_lidar[:, None, :3, 3], (C, B, 3))
        out = {k: np.empty((C, B), dt) for k, dt in (("hit", bool), ("range_m", np.float64), ("cos", np.float64),
                                                       ("reflectivity", np.float64), ("object_id", np.int32))}
        t_cast = 0.0
        for cols in self._steps:
            self._place(float(t_s + (cols[0] + cols[-1] + 1) * 0.5 * self._col_dt))
            t1 = time.perf_counter()
            res = self._cast(mi, origins[cols].reshape(-1, 3), d_world[cols].reshape(-1, 3))
            t_cast += time.perf_counter() - t1
            for k, v in res.items():
                out[k][cols] = v.reshape(len(cols), B)
        rng = scan_rng(self.seed, index)
        u = rng.random((C, B))
        noise = rng.standard_normal((C, B)) * p.range_noise_m
        hit = out["hit"]
        p_det = np.where(hit, detection_probability(p, np.where(hit, out["range_m"], 1.0), np.nan_to_num(out["cos"]),
                                                    np.nan_to_num(out["reflectivity"])), 0.0)
        detected = hit & (u < p_det)
        c_idx, b_idx = np.nonzero(detected)
        r_true = out["range_m"][c_idx, b_idx]
        d_local = self._dirs[c_idx, b_idx]
        xyz = d_local * (r_true + noise[c_idx, b_idx])[:, None]
        xyz_world = origins[c_idx, b_idx] + d_world[c_idx, b_idx] * r_true[:, None]
        cos_i = out["cos"][c_idx, b_idx]
        rho = out["reflectivity"][c_idx, b_idx]
        grid = None
        if keep_grid:
            grid = LidarGrid(hit=hit, detected=detected, range_m=np.where(hit, out["range_m"], np.inf),
                             incidence_deg=np.degrees(np.arccos(np.clip(out["cos"], 0.0, 1.0))),
                             reflectivity=out["reflectivity"], p_detect=p_det, object_id=out["object_id"])
        return LidarScan(index=int(index), time_s=float(t_s), T_world_lidar=T_world_lidar[0],
                         xyz_m=xyz.astype(np.float32), intensity=np.clip(rho * cos_i, 0.0, 1.0).astype(np.float32),
                         beam=b_idx.astype(np.int16), time_offset_s=(c_idx * self._col_dt).astype(np.float32),
                         object_id=out["object_id"][c_idx, b_idx].astype(np.int32), xyz_world_m=xyz_world,
                         incidence_deg=np.degrees(np.arccos(np.clip(cos_i, 0.0, 1.0))).astype(np.float32),
                         reflectivity=rho.astype(np.float32), grid=grid,
                         timings_s={"total": time.perf_counter() - t0, "ray_cast": t_cast,
                                    "rays": int(C * B), "hits": int(hit.sum()), "dropped": int(hit.sum() - len(c_idx))})
