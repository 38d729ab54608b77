"""Paths on the streets: no ego or actor path may pass through an included building.

A 2-D footprint test, made at load time on the included shapes (``[[include]]``) only:

* A shape's footprint is the x-y projection of its triangles that reach more than
  :data:`CLEARANCE_M` above the path: walls project to segments, roofs to triangles; the
  ground under the path (no higher than the clearance) never counts. Anything overhead
  counts, so an arch or a bridge blocks like a wall.
* A vehicle's path is three lines: its centre line and the two side lines half its width
  (:data:`HALF_WIDTH_M`) to the left and right of its heading, sampled every half
  :data:`STEP_M` of travel. The path is blocked at the first sample whose step to the next sample crosses a
  projected edge of a footprint triangle, or which lies inside a projected triangle (a path
  that starts inside a building). Touching a vertex or running along an edge is not a crossing.

Waypoint paths are checked over their whole length (actors stand at their ends before and
after), constant-velocity and fixed egos over the radar frames. Traffic from highway-env is
not checked: its roads are highway-env's, known only once it has run.
"""

from __future__ import annotations

import numpy as np

CLEARANCE_M = 0.3    # a triangle lower than this above the path is ground or kerb, not a building
STEP_M = 0.25        # path sampling along the travel: two samples per STEP_M
MAX_SAMPLES = 400_000  # per path; a longer path is sampled more coarsely
HALF_WIDTH_M = {"ego": 0.9, "car": 0.9, "truck": 1.25, "cyclist": 0.3, "pedestrian": 0.25}


class Footprints:
    """The projected triangles of the included shapes.

    Args:
        meshes: (object index, world vertices [V, 3] m, faces [F, 3]) per included shape.
    """

    def __init__(self, meshes: list[tuple[int, np.ndarray, np.ndarray]]):
        tris = [v[f] for _, v, f in meshes]
        self.tri = np.concatenate(tris) if tris else np.zeros((0, 3, 3))          # [T, 3, 3]
        self.obj = np.concatenate([np.full(len(f), i) for i, _, f in meshes]) if tris else np.zeros(0, int)
        self.z_max = self.tri[:, :, 2].max(axis=1) if len(self.tri) else np.zeros(0)
        xy = self.tri[:, :, :2]
        self.centre = xy.mean(axis=1)
        self.radius = np.linalg.norm(xy - self.centre[:, None], axis=2).max(axis=1) if len(xy) else np.zeros(0)

    def first_blocked(self, centre_xy: np.ndarray, left_xy: np.ndarray, z_m: float,
                      half_width_m: float) -> tuple[int, int] | None:
        """(sample index, object index) of the first blocked sample of a path, or None.

        centre_xy: [n, 2] path samples (m, world); left_xy: [n, 2] unit vectors to the
        vehicle's left; z_m: height of the path (m); half_width_m: half the vehicle's width.
        """
        from scipy.spatial import cKDTree

        tall = np.flatnonzero(self.z_max > z_m + CLEARANCE_M)
        if len(tall) == 0 or len(centre_xy) == 0:
            return None
        n = len(centre_xy)
        lines = np.stack([centre_xy + s * half_width_m * left_xy for s in (0.0, 1.0, -1.0)])  # [3, n, 2]
        pts = lines.reshape(-1, 2)
        step = float(np.max(np.linalg.norm(np.diff(lines, axis=1), axis=2), initial=0.0))
        near = cKDTree(pts).query_ball_point(self.centre[tall], self.radius[tall] + step + 1e-6)
        counts = np.fromiter((len(c) for c in near), int, len(near))
        if counts.sum() == 0:
            return None
        ti = np.repeat(tall, counts)
        pj = np.fromiter((j for c in near for j in c), int, int(counts.sum()))
        blocked = self._inside(ti, pts[pj])
        has_next = (pj % n) < n - 1
        nxt = np.where(has_next, pj + 1, pj)
        for e in range(3):
            a, b = self.tri[ti, e, :2], self.tri[ti, (e + 1) % 3, :2]
            blocked |= has_next & _crosses(pts[pj], pts[nxt], a, b)
        if not blocked.any():
            return None
        k = pj[blocked] % n
        first = int(np.argmin(k))
        return int(k[first]), int(self.obj[ti[blocked][first]])

    def _inside(self, ti: np.ndarray, p: np.ndarray) -> np.ndarray:
        """[m] True where point p[i] lies strictly inside the projection of triangle ti[i]."""
        a, b, c = (self.tri[ti, k, :2] for k in range(3))
        area = _orient(a, b, c)
        ok = np.abs(area) > 1e-9
        s = np.sign(area)
        return ok & (s * _orient(a, b, p) > 1e-9) & (s * _orient(b, c, p) > 1e-9) & (s * _orient(c, a, p) > 1e-9)


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Twice the signed area of (a, b, c), rows of [m, 2]."""
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def _crosses(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[m] True where segment p-q properly crosses segment a-b (rows of [m, 2]; touching is not)."""
    d1, d2 = _orient(a, b, p), _orient(a, b, q)
    d3, d4 = _orient(p, q, a), _orient(p, q, b)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def sample_trajectory(traj, t0_s: float | None = None, t1_s: float | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(times [n], positions [n, 2], left unit vectors [n, 2], z) of a trajectory, every STEP_M / 2 of travel."""
    t0 = traj.t_start_s if t0_s is None else max(t0_s, traj.t_start_s)
    t1 = traj.t_end_s if t1_s is None else min(t1_s, traj.t_end_s)
    coarse = np.linspace(t0, t1, 257)
    length = float(np.sum(np.linalg.norm(np.diff(traj.position(coarse), axis=0), axis=1)))
    n = int(min(max(np.ceil(length / STEP_M) * 2 + 1, 2), MAX_SAMPLES))
    t = np.linspace(t0, t1, n)
    R = traj.rotation(t)
    p = traj.position(t)
    return t, p[:, :2], R[:, :2, 1], float(p[0, 2])
