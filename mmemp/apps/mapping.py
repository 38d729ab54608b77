"""Mapping: radar clouds accumulated in the world frame along a trajectory, against the true map.

**Radar map.** Each radar frame's cloud (radar frame) is carried into the world by that frame's pose along a
trajectory, ``x_w = T_world_radar[k] x_r``, and the frames are stacked (:func:`accumulate`). The trajectory
is the caller's: the exact radar poses (an oracle row), the EKF's pseudo ground truth, or a radar-only chain.

**True map** (:func:`true_map`). The store's static meshes (:func:`mmemp.apps.scene.static_mesh`: the scene's
objects that do not move, rebuilt from the store's scene file), cut into triangles of at most ``face_m``
edge (trimesh's ``subdivide_to_size``), keep the triangles whose centre is *seen* from at least one radar
position of the drive: within the preset's maximum range, in the radar's front half-space (``fov_deg``, the
full azimuth the FFT beamformer covers, default 180 deg) and with no static triangle in between (a Mitsuba
shadow-ray test, ``Scene.ray_test``, on the same meshes; moving actors do not occlude: they are not part of
the map). The kept triangles are sampled uniformly at a density of ``1 / spacing_m^2`` points per square
metre (seeded). Triangles seen only edge-on count as seen: the map is the surface the drive's radar positions
have a line of sight to, not what returns energy.

**Figures** (:func:`map_scores`, the nearest-neighbour distances of :func:`mmemp.metrics.evaluate_clouds`):
*accuracy*, the mean (and median) distance from each radar-map point to the true map; *completeness*, the
mean (and median) distance from each true-map point to the radar map; the Chamfer distance, their mean
``CD = (accuracy + completeness) / 2`` (docs/metrics.md). All in metres, lower is better.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mmemp.errors import MmempError

__all__ = ["TrueMap", "accumulate", "map_scores", "sample_faces", "true_map", "visible_faces"]


def accumulate(clouds: Sequence, T_world_radar: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """The radar map: every cloud's points [N_k, 3] (radar frame; PointClouds or arrays) carried into the
    world by its pose ``T_world_radar`` [K, 4, 4] and stacked, [sum N_k, 3]; and the points' classes
    (0 real, 1 ghost, 2 noise) when every cloud carries them, else None."""
    T = np.asarray(T_world_radar, float)
    if len(T) != len(clouds):
        raise MmempError(f"accumulate: {len(clouds)} clouds but {len(T)} poses")
    pts, cls = [], []
    for c, Tk in zip(clouds, T):
        xyz = np.asarray(getattr(c, "xyz_m", c), float).reshape(-1, 3)
        pts.append(xyz @ Tk[:3, :3].T + Tk[:3, 3])
        cls.append(getattr(c, "point_class", None))
    classes = np.concatenate(cls) if cls and all(x is not None for x in cls) else None
    return (np.concatenate(pts) if pts else np.zeros((0, 3))), classes


def visible_faces(vertices: np.ndarray, faces: np.ndarray, origins: np.ndarray, forward: np.ndarray,
                  max_range_m: float, fov_deg: float = 180.0, *, occluders=None) -> np.ndarray:
    """[F] bool: whether each triangle's centre is seen from at least one origin.

    Args:
        vertices, faces: the target triangles (world frame).
        origins: [P, 3] radar positions; forward: [P, 3] the radar's boresight (its x axis) at each.
        max_range_m: farthest distance seen.
        fov_deg: full angle of the cone about the boresight inside which a centre can be seen.
        occluders: (vertices, faces) that block the line of sight (default the targets themselves).
    """
    import drjit as dr

    from simtest.camera.renderer import mitsuba_variant

    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    centres = v[f].mean(axis=1)
    seen = np.zeros(len(f), bool)
    ov, of = (v, f) if occluders is None else (np.asarray(occluders[0], float), np.asarray(occluders[1], np.int64))
    cos_half = np.cos(np.radians(fov_deg) / 2)
    with mitsuba_variant() as mi:
        mesh = mi.Mesh("map", vertex_count=len(ov), face_count=len(of), has_vertex_normals=False,
                       has_vertex_texcoords=False)
        p = mi.traverse(mesh)
        v32, f32 = ov.astype(np.float32), of.astype(np.uint32)
        p["vertex_positions"] = dr.ravel(mi.Point3f(v32[:, 0], v32[:, 1], v32[:, 2]))
        p["faces"] = dr.ravel(mi.Vector3u(f32[:, 0], f32[:, 1], f32[:, 2]))
        p.update()
        scene = mi.load_dict({"type": "scene", "map": mesh})
        for o, fw in zip(np.asarray(origins, float), np.asarray(forward, float)):
            d = centres - o
            dist = np.linalg.norm(d, axis=1)
            fw = fw / np.linalg.norm(fw)
            cand = np.nonzero(~seen & (dist > 1e-3) & (dist <= max_range_m)
                              & (d @ fw >= cos_half * np.maximum(dist, 1e-12)))[0]
            if not len(cand):
                continue
            u = (d[cand] / dist[cand, None]).astype(np.float32)
            o32 = np.broadcast_to(o.astype(np.float32), u.shape)
            ray = mi.Ray3f(mi.Point3f(o32[:, 0], o32[:, 1], o32[:, 2]), mi.Vector3f(u[:, 0], u[:, 1], u[:, 2]))
            # stop short of the centre itself: a hit before it is an occluder
            ray.maxt = mi.Float((dist[cand] * (1 - 1e-5) - 1e-3).astype(np.float32))
            blocked = np.asarray(scene.ray_test(ray), bool)
            seen[cand[~blocked]] = True
    return seen


def sample_faces(vertices: np.ndarray, faces: np.ndarray, spacing_m: float,
                 rng: np.random.Generator | int = 0) -> np.ndarray:
    """Points [M, 3] uniform on the triangles at ``1 / spacing_m^2`` points per square metre (each triangle
    gets ``floor(area / spacing^2 + u)`` points, ``u`` uniform: the expected count is exact)."""
    if spacing_m <= 0:
        raise MmempError(f"spacing_m must be positive, got {spacing_m}")
    rng = np.random.default_rng(rng)
    tri = np.asarray(vertices, float)[np.asarray(faces, np.int64)]  # [F, 3, 3]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    n = np.floor(area / spacing_m ** 2 + rng.random(len(tri))).astype(np.int64)
    idx = np.repeat(np.arange(len(tri)), n)
    a, b = rng.random(len(idx)), rng.random(len(idx))
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = tri[idx]
    return t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])


@dataclass(frozen=True)
class TrueMap:
    """The true map of a drive: ``points`` [M, 3] (world), the visible area [m^2] and how it was made."""

    points: np.ndarray
    area_m2: float
    n_faces: int
    n_visible_faces: int
    spacing_m: float
    face_m: float
    max_range_m: float
    fov_deg: float

    def info(self) -> dict:
        return {"points": int(len(self.points)), "visible_area_m2": round(self.area_m2, 2),
                "faces": self.n_faces, "visible_faces": self.n_visible_faces, "spacing_m": self.spacing_m,
                "face_m": self.face_m, "max_range_m": round(self.max_range_m, 3), "fov_deg": self.fov_deg}


def true_map(mesh, T_world_radar: np.ndarray, max_range_m: float, *, spacing_m: float = 0.05, face_m: float = 0.5,
             fov_deg: float = 180.0, seed: int = 0) -> TrueMap:
    """The true map of a drive (module notes): ``mesh`` the static meshes (world frame, a trimesh), the drive's
    radar poses ``T_world_radar`` [K, 4, 4], the preset's maximum range [m]."""
    import trimesh

    v, f = trimesh.remesh.subdivide_to_size(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64),
                                            max_edge=face_m)
    T = np.asarray(T_world_radar, float)
    seen = visible_faces(v, f, T[:, :3, 3], T[:, :3, 0], max_range_m, fov_deg,
                         occluders=(np.asarray(mesh.vertices), np.asarray(mesh.faces)))
    tri = v[f[seen]]
    area = float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    pts = sample_faces(v, f[seen], spacing_m, seed)
    return TrueMap(pts, area, int(len(f)), int(seen.sum()), float(spacing_m), float(face_m), float(max_range_m),
                   float(fov_deg))


def map_scores(radar_map: np.ndarray, truth: np.ndarray, classes: np.ndarray | None = None,
               workers: int = 1) -> dict:
    """Accuracy, completeness and Chamfer [m] of a radar map [N, 3] against a true map [M, 3] (module notes);
    None where a direction is undefined (an empty map). ``classes`` (0 real, 1 ghost, 2 noise per radar-map
    point) adds the accuracy of each class apart and the ghost share of the map."""
    from mmemp.metrics import evaluate_clouds

    g = evaluate_clouds(np.asarray(radar_map, float).reshape(-1, 3), np.asarray(truth, float).reshape(-1, 3),
                        workers=workers)
    acc, comp = g.mean_nn_pred_to_truth_m, g.mean_nn_truth_to_pred_m
    out = {"n_map_points": g.n_pred, "n_truth_points": g.n_truth, "accuracy_mean_m": acc,
           "accuracy_median_m": g.median_nn_pred_to_truth_m, "completeness_mean_m": comp,
           "completeness_median_m": g.median_nn_truth_to_pred_m,
           "chamfer_m": None if acc is None or comp is None else 0.5 * (acc + comp)}
    if classes is not None and g.n_pred:
        cls = np.asarray(classes)
        for k, name in enumerate(("real", "ghost", "noise")):
            sel = cls == k
            out[f"accuracy_{name}_mean_m"] = float(g.nn_pred_to_truth_m[sel].mean()) if sel.any() else None
        out["ghost_share"] = float((cls == 1).mean())
    return out
