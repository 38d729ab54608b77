"""LiDAR label matrices: the supervision of the LiDAR-trained generator (the paper's "Cheng et al." row).

The labels read nothing of the simulator's truth but the ego poses the VIO stand-in drifts
(``docs/stand-ins.md``, as DVIR's pose source does): the LiDAR's own returns
(``reader.lidar(i, truth=False)``: points in the LiDAR frame at their firing times, firing-time
offsets), the radar frames' times, the sensor mounts (the calibration stand-in) and the drifting
VI poses. Per sequence:

1. **Pose source.** :class:`~mmemp.recon.pose_source.DriftingPoseSource` over the exact poses of
   the VI body frame (the camera's mount, or the IMU's without a camera) at the radar and scan
   times, with the default drift and ``pose_seed``; the LiDAR's pose at any firing time is the
   source's pose there (interpolated; past the last sample, at the last samples' constant
   velocity) times the mount ``T_vio_lidar``, so each scan is de-skewed by the drifting
   estimate, not by the truth.
2. **Ground.** A point lower than ``ground_height_m`` above the road in the ego frame (the ego
   origin is on the road; only the mount is used) is ground. Ground points are labelled static
   (``include_ground``) or left out.
3. **Euclidean clustering** of the non-ground points of each scan in the estimated world frame,
   on the ground plane (bird's-eye view: a 16-beam LiDAR's rings lie 2 deg apart, 0.7 m at 20 m,
   so in 3-D one car falls apart into one cluster per ring): points closer than
   ``cluster_radius_m`` in x, y join one cluster (connected components of the radius graph,
   :class:`scipy.spatial.cKDTree` and :func:`scipy.sparse.csgraph.connected_components`).
   A cluster of at least ``min_cluster_points`` points whose horizontal extent is at most
   ``max_mover_extent_m`` and whose height is at most ``max_mover_height_m`` may be a mover;
   larger ones (facades, walls) are static.
4. **Association** of mover candidates between consecutive scans: one-to-one by nearest centroid
   (:func:`scipy.optimize.linear_sum_assignment` on centroid distances, gated at
   ``gate_speed_mps`` times the time between the clusters' mean firing times plus
   ``gate_margin_m``). A cluster's displacement between the two scans starts as the difference of
   the matched centroids and is refined by a translation-only ICP in the bird's-eye view
   (``icp_iterations`` steps of the median offset to the nearest neighbours, which the changing
   visible part of an approaching car biases less than the centroid); its velocity is that
   displacement over the difference of the clusters' mean firing times, horizontal (road users
   move on the road), from the previous scan or, for a cluster new in this scan, the next.
   Under ``min_speed_mps`` (or unmatched) a cluster is static.
5. **Label.** Radar frame ``i`` at time ``t`` takes the scan whose middle is nearest ``t`` (the
   earlier on a tie); static points keep their estimated world position, a mover's points move
   by its velocity to ``t``; all are carried into the radar frame by the pose source's radar
   pose at ``t`` and get their radial velocity against the pose source's radar velocity there
   (:func:`mmemp.recon.pipeline.to_radar`), are kept inside the radar's field of view
   (``fov_azimuth_deg``, ``fov_elevation_deg``) and mark their cells
   (:func:`mmemp.labels.matrix.label_from_points`).

Failure modes (none of them is measured yet beyond the two-object scene of ``tests/test_lidar.py``):
a centroid moves when the visible part of an object changes (occlusion, a car turning its side
to the sensor), which reads as velocity, and only ``min_speed_mps``' worth of it is suppressed;
two objects closer than ``cluster_radius_m`` merge (a pedestrian beside a parked car) and one
large merged cluster is taken as static, as is anything under an overhang that joins it in the
bird's-eye view; a mover entering or leaving the view has a half-seen cluster whose centroid
shifts; a cluster seen in one scan only is static; the parts of a mover lower than
``ground_height_m`` (wheels) are ground; the flat-road ground test fails on slopes and kerbs;
objects seen by the LiDAR but occluded for the radar (another mount) are labelled all the same.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mmemp.errors import MmempError
from mmemp.labels.matrix import LabelMatrix, label_from_points

__all__ = ["SOURCE", "LidarLabelConfig", "LidarLabelError", "ScanClusters", "cluster_scan", "lidar_labels",
           "write_lidar_labels"]

SOURCE = "lidar"


class LidarLabelError(MmempError):
    """The store cannot give LiDAR labels (no LiDAR stream, no truth poses for the VIO stand-in)."""


@dataclass(frozen=True)
class LidarLabelConfig:
    """Parameters of the LiDAR labels (module docstring)."""

    ground_height_m: float = 0.25
    include_ground: bool = False
    cluster_radius_m: float = 1.0
    min_cluster_points: int = 5
    max_mover_extent_m: float = 8.0
    max_mover_height_m: float = 3.5
    gate_speed_mps: float = 25.0
    gate_margin_m: float = 0.5
    min_speed_mps: float = 0.5
    icp_iterations: int = 10
    fov_azimuth_deg: float = 60.0
    fov_elevation_deg: float = 30.0
    pose_seed: int = 0


@dataclass
class ScanClusters:
    """One scan in the estimated world frame with its clusters.

    Attributes:
        time_s: [N] each point's firing time [s]; ``points_world_m`` [N, 3] estimated world positions.
        ground: [N] bool; ``cluster`` [N] int cluster index, -1 for ground.
        mover: [K] bool, cluster ``k`` may be a mover; ``centroid`` [K, 3]; ``centroid_time_s`` [K] the mean
            firing time of its points; ``velocity`` [K, 3] its estimated world velocity (0 for static).
    """

    time_s: np.ndarray
    points_world_m: np.ndarray
    ground: np.ndarray
    cluster: np.ndarray
    mover: np.ndarray
    centroid: np.ndarray
    centroid_time_s: np.ndarray
    velocity: np.ndarray


def cluster_scan(points_world_m: np.ndarray, time_s: np.ndarray, ground: np.ndarray,
                 config: LidarLabelConfig) -> ScanClusters:
    """Euclidean clustering of the non-ground points of one scan in the bird's-eye view (module docstring,
    step 3)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    p = np.asarray(points_world_m, dtype=np.float64)
    cluster = np.full(len(p), -1, np.int64)
    idx = np.flatnonzero(~ground)
    K = 0
    if len(idx):
        pairs = cKDTree(p[idx, :2]).query_pairs(config.cluster_radius_m, output_type="ndarray")
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(idx), len(idx)))
        K, comp = connected_components(graph, directed=False)
        cluster[idx] = comp
    centroid = np.zeros((K, 3))
    ctime = np.zeros(K)
    mover = np.zeros(K, bool)
    if K:
        c = cluster[idx]
        n = np.bincount(c, minlength=K)
        for k in range(3):
            centroid[:, k] = np.bincount(c, weights=p[idx, k], minlength=K) / n
        ctime = np.bincount(c, weights=np.asarray(time_s, np.float64)[idx], minlength=K) / n
        lo = np.full((K, 3), np.inf)
        hi = np.full((K, 3), -np.inf)
        np.minimum.at(lo, c, p[idx])
        np.maximum.at(hi, c, p[idx])
        ext = hi - lo
        mover = (n >= config.min_cluster_points) & (np.hypot(ext[:, 0], ext[:, 1]) <= config.max_mover_extent_m) & (
            ext[:, 2] <= config.max_mover_height_m)
    return ScanClusters(time_s=np.asarray(time_s, np.float64), points_world_m=p, ground=np.asarray(ground, bool),
                        cluster=cluster, mover=mover, centroid=centroid, centroid_time_s=ctime,
                        velocity=np.zeros((K, 3)))


def _associate(a: ScanClusters, b: ScanClusters, config: LidarLabelConfig) -> list[tuple[int, int]]:
    """One-to-one matches (cluster of ``a``, cluster of ``b``) among mover candidates, nearest centroids, gated."""
    from scipy.optimize import linear_sum_assignment

    ia, ib = np.flatnonzero(a.mover), np.flatnonzero(b.mover)
    if not len(ia) or not len(ib):
        return []
    d = np.linalg.norm(a.centroid[ia, None] - b.centroid[None, ib], axis=2)
    dt = np.abs(a.centroid_time_s[ia, None] - b.centroid_time_s[None, ib])
    gate = config.gate_speed_mps * dt + config.gate_margin_m
    cost = np.where(d <= gate, d, 1e9)
    r, c = linear_sum_assignment(cost)
    return [(int(ia[i]), int(ib[j])) for i, j in zip(r, c) if cost[i, j] < 1e9]


def _displacement(a: np.ndarray, b: np.ndarray, init: np.ndarray, iterations: int) -> np.ndarray:
    """Translation [3] taking cluster ``a`` [N, 3] onto cluster ``b`` [M, 3] in the bird's-eye view: ``init``
    refined by ``iterations`` steps of the median offset of ``b``'s points to their nearest shifted ``a`` point."""
    from scipy.spatial import cKDTree

    d = np.asarray(init, dtype=np.float64).copy()
    tree = cKDTree(a[:, :2])
    for _ in range(iterations):
        _, j = tree.query(b[:, :2] - d[:2])
        step = np.median(b[:, :2] - d[:2] - a[j, :2], axis=0)
        d[:2] += step
        if np.linalg.norm(step) < 1e-4:
            break
    return d


def _set_velocities(scans: list[ScanClusters], config: LidarLabelConfig) -> None:
    """Each mover candidate's velocity from its match in the previous scan, else in the next (step 4)."""
    for k, s in enumerate(scans):
        done = np.zeros(len(s.mover), bool)
        for other, mine_first in ((k - 1, False), (k + 1, True)):
            if not 0 <= other < len(scans):
                continue
            o = scans[other]
            pairs = _associate(s, o, config) if mine_first else [(j, i) for i, j in _associate(o, s, config)]
            for mine, theirs in pairs:
                if done[mine]:
                    continue
                dt = s.centroid_time_s[mine] - o.centroid_time_s[theirs]
                if abs(dt) < 1e-6:
                    continue
                d = _displacement(o.points_world_m[o.cluster == theirs], s.points_world_m[s.cluster == mine],
                                  s.centroid[mine] - o.centroid[theirs], config.icp_iterations)
                v = np.append(d[:2] / dt, 0.0)
                s.velocity[mine] = v if np.linalg.norm(v[:2]) >= config.min_speed_mps else 0.0
                done[mine] = True


def _vio_source(reader, config: LidarLabelConfig):
    """The drifting VI pose source over the radar and scan times, and ``T_vio_ego`` (module docstring, step 1)."""
    from mmemp.recon.pose_source import DriftingPoseSource

    man = reader.manifest
    vio = "camera" if "camera" in reader.streams else "imu"
    T_ego_vio = np.asarray(man[f"T_ego_{vio}"], dtype=np.float64)
    try:
        tr, tl = reader.truth("radar"), reader.truth("lidar")
    except Exception as exc:  # a store without the truth streams the stand-in drifts
        raise LidarLabelError(f"{reader.root}: no ego poses for the VIO stand-in ({exc})") from None
    t = np.concatenate([tr.time_s, tl.time_s])
    T = np.concatenate([tr.T_world_ego, tl.T_world_ego]) @ T_ego_vio
    t, first = np.unique(t, return_index=True)
    return DriftingPoseSource(T[first], t, seed=config.pose_seed), T_ego_vio


def _poses(source, times: np.ndarray) -> np.ndarray:
    """The source's poses at ``times``; beyond the ends of its span (the last scan's turn runs past the last
    sample) at constant velocity from its two outermost samples, orientation held, as an IMU-propagated VIO
    would continue."""
    span = source.times_s
    t = np.asarray(times, dtype=np.float64)
    T = source.poses(np.clip(t, span[0], span[-1]))
    if len(span) > 1:
        ends = source.poses(np.array([span[0], span[1], span[-2], span[-1]]))
        v0 = (ends[1, :3, 3] - ends[0, :3, 3]) / (span[1] - span[0])
        v1 = (ends[3, :3, 3] - ends[2, :3, 3]) / (span[-1] - span[-2])
        T[:, :3, 3] += np.minimum(t - span[0], 0.0)[:, None] * v0 + np.maximum(t - span[-1], 0.0)[:, None] * v1
    return T


def lidar_labels(store: str | Path, config: LidarLabelConfig | None = None,
                 frames: list[int] | None = None) -> list[LabelMatrix]:
    """The ``lidar`` label matrix of every complete radar frame (or of ``frames``) of ``store``."""
    from mmemp.recon.pipeline import to_radar
    from simtest.store import open_sequence

    config = config or LidarLabelConfig()
    reader = open_sequence(store)
    if "lidar" not in reader.streams or not reader.complete_frames("lidar"):
        raise LidarLabelError(f"{reader.root}: the store has no LiDAR scans; generate it from a scene with "
                              "[sensors.lidar]")
    source, T_ego_vio = _vio_source(reader, config)
    T_ego_lidar = np.asarray(reader.manifest["lidar"]["T_ego_lidar"], dtype=np.float64)
    T_vio_lidar = np.linalg.inv(T_ego_vio) @ T_ego_lidar
    T_vio_radar = np.linalg.inv(T_ego_vio) @ np.asarray(reader.manifest["T_ego_radar"], dtype=np.float64)
    scan_ids = reader.complete_frames("lidar")
    scans: list[ScanClusters] = []
    for j in scan_ids:
        sc = reader.lidar(j, truth=False)
        t = sc.time_s + sc.time_offset_s.astype(np.float64)
        ut, inv = np.unique(t, return_inverse=True)
        T = (_poses(source, ut) @ T_vio_lidar)[inv]
        p = np.asarray(sc.xyz_m, np.float64)
        pw = np.einsum("nij,nj->ni", T[:, :3, :3], p) + T[:, :3, 3]
        z_ego = p @ T_ego_lidar[2, :3] + T_ego_lidar[2, 3]
        scans.append(cluster_scan(pw, t, z_ego < config.ground_height_m, config))
    _set_velocities(scans, config)
    middles = np.array([float(s.time_s.mean()) if len(s.time_s) else np.inf for s in scans])
    out = []
    for i in frames if frames is not None else reader.complete_frames("radar"):
        t_r = reader.time_s(i)
        s = scans[int(np.argmin(np.abs(middles - t_r)))]
        keep = np.ones(len(s.time_s), bool) if config.include_ground else ~s.ground
        v = np.zeros((len(s.time_s), 3))
        moving = s.cluster >= 0
        v[moving] = s.velocity[s.cluster[moving]]
        p = s.points_world_m + v * (t_r - s.time_s)[:, None]
        h = 0.01
        Ts = _poses(source, np.array([t_r, t_r - h, t_r + h])) @ T_vio_radar
        v_radar = (Ts[2, :3, 3] - Ts[1, :3, 3]) / (2 * h)  # central, on the extrapolated ends too
        p_radar, vr = to_radar(p[keep], v[keep], Ts[0], v_radar)
        az = np.degrees(np.arctan2(p_radar[:, 1], p_radar[:, 0]))
        el = np.degrees(np.arctan2(p_radar[:, 2], np.hypot(p_radar[:, 0], p_radar[:, 1])))
        fov = (np.abs(az) <= config.fov_azimuth_deg) & (np.abs(el) <= config.fov_elevation_deg)
        out.append(label_from_points(p_radar[fov], vr[fov], reader.preset, source=SOURCE, index=i, time_s=t_r))
    return out


def write_lidar_labels(store: str | Path, config: LidarLabelConfig | None = None,
                       out: str | Path | None = None) -> Path:
    """Write the ``lidar`` label matrices of ``store`` to ``OUT/labels/lidar/`` (``out`` the store by default)."""
    from mmemp.labels.io import LabelWriter
    from simtest.store import open_sequence

    config = config or LidarLabelConfig()
    preset = open_sequence(store).preset
    writer = LabelWriter(out or store, SOURCE, (preset.samples_per_chirp, preset.chirps_per_tx), preset.name,
                         parameters=asdict(config))
    for m in lidar_labels(store, config):
        writer.write(m)
    return writer.dir


def main(argv: list[str] | None = None) -> int:
    """``python -m mmemp.labels.lidar STORE [-o OUT]``: write the store's LiDAR label matrices."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m mmemp.labels.lidar", description=main.__doc__)
    ap.add_argument("store")
    ap.add_argument("-o", "--out", default=None, help="output root (labels/lidar/ under it); default the store")
    ap.add_argument("--pose-seed", type=int, default=0, help="seed of the VIO stand-in's drift")
    args = ap.parse_args(argv)
    try:
        d = write_lidar_labels(args.store, LidarLabelConfig(pose_seed=args.pose_seed), args.out)
    except MmempError as exc:
        print(f"error: {exc}")
        return 2
    print(d)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
