"""One sequence store read for refinement and odometry: clouds, clocks, poses, IMU, pseudo ground truth.

Everything comes through ``simtest.store.open_sequence`` and a points directory
(:mod:`mmemp.pipeline`): ``--points P`` or, by default, ``DATA/points/ca-cfar`` (made with the
CA-CFAR baseline when absent).

Truth is used for evaluation and, only where named *oracle*, as a stand-in for modules not built
yet: :meth:`SequenceData.oracle_objects` gives the moving-object segmentation and translations
that the dynamic reconstruction will provide.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mmemp.errors import MmempError
from mmemp.odometry.lie import T_inv
from mmemp.pointcloud import PointCloud

__all__ = ["SequenceData", "load_sequence"]


@dataclass
class SequenceData:
    """A sequence's radar frames (K) with what refinement and odometry need.

    Attributes:
        root: the store.
        frames: [K] radar frame indices.
        time_s: [K] frame times [s].
        clouds: K point clouds (radar frame), labelled when the points directory carries labels.
        T_world_radar: [K, 4, 4] exact radar poses.
        T_ego_radar, T_ego_imu: [4, 4] mounts; T_ego_vio: mount of the VI body frame (the camera,
            or the IMU for a store without a camera).
        points_dir: the points directory the clouds came from.
    """

    root: Path
    frames: list[int]
    time_s: np.ndarray
    clouds: list[PointCloud]
    T_world_radar: np.ndarray
    T_ego_radar: np.ndarray
    T_ego_imu: np.ndarray
    T_ego_vio: np.ndarray
    points_dir: Path
    _reader: object = None
    _cache: dict = field(default_factory=dict)

    @property
    def reader(self):
        return self._reader

    @property
    def T_imu_radar(self) -> np.ndarray:
        return T_inv(self.T_ego_imu) @ self.T_ego_radar

    @property
    def T_imu_vio(self) -> np.ndarray:
        return T_inv(self.T_ego_imu) @ self.T_ego_vio

    def truth_T_world_imu(self) -> np.ndarray:
        """[K, 4, 4] exact IMU poses at the radar frames."""
        return self.T_world_radar @ T_inv(self.T_imu_radar)[None]

    def vio_poses(self, seed: int = 0) -> np.ndarray:
        """[K, 4, 4] drifting VI poses (of the VI body frame) at the radar frames
        (:class:`mmemp.recon.pose_source.DriftingPoseSource`, default drift, ``seed``)."""
        from mmemp.recon.pose_source import DriftingPoseSource

        key = ("vio", seed)
        if key not in self._cache:
            truth = self.T_world_radar @ T_inv(self.T_ego_radar)[None] @ self.T_ego_vio[None]
            self._cache[key] = DriftingPoseSource(truth, self.time_s, seed=seed).poses(self.time_s)
        return self._cache[key]

    def fused(self, seed: int = 0, network: object | None = "default", use_network: bool = True):
        """The EKF's :class:`~mmemp.odometry.ekf.FusedTrajectory` from VI poses, IMU and the learned
        inertial network (``network="default"`` loads the shipped weights)."""
        from mmemp.odometry.ekf import EkfConfig, fuse
        from mmemp.odometry.inertial import InertialModel

        key = ("fused", seed, use_network)
        if key not in self._cache:
            imu = self._reader.imu()
            preset = self._reader.manifest.get("imu", {}).get("preset", "consumer")
            net = InertialModel.load() if (use_network and network == "default") else (network if use_network
                                                                                          else None)
            cfg = EkfConfig.for_imu_preset(preset, use_network=use_network)
            self._cache[key] = fuse(imu.t_s, imu.gyro_radps, imu.accel_mps2, self.time_s, self.vio_poses(seed),
                                    self.T_imu_vio, self.T_imu_radar, config=cfg, network=net)
        return self._cache[key]

    def pseudo_gt_T_world_radar(self, seed: int = 0, use_network: bool = True) -> np.ndarray:
        """[K, 4, 4] radar poses chained from the EKF's relative transforms (the pseudo ground truth),
        anchored at the first VI pose."""
        f = self.fused(seed, use_network=use_network)
        T = np.zeros((len(self.frames), 4, 4))
        T[0] = f.T_world_radar[0]
        for k in range(1, len(T)):
            T[k] = T[k - 1] @ T_inv(f.T_rel[k - 1])
        return T

    def truth_cloud(self, k: int, min_snr_db: float | None = None) -> PointCloud:
        """Radar-visible truth points of frame position k (radar frame) as an unlabelled-bins cloud."""
        from mmemp.pipeline import visible_snr_db

        r = self._reader
        snr_min = visible_snr_db(int(r.preset.n_virtual)) if min_snr_db is None else min_snr_db
        c = r.truth_cloud(self.frames[k], frame="radar")
        keep = np.asarray(c["snr_db"]) >= snr_min
        xyz = np.asarray(c["xyz_radar_m"], float)[keep]
        rng_m = np.linalg.norm(xyz, axis=1)
        az = np.arctan2(xyz[:, 1], xyz[:, 0])
        el = np.arcsin(np.clip(xyz[:, 2] / np.maximum(rng_m, 1e-9), -1, 1))
        cloud = PointCloud.from_spherical(rng_m, az, el, np.asarray(c["radial_velocity_mps"], float)[keep],
                                          np.asarray(c["snr_db"], float)[keep])
        n = len(cloud)
        return cloud.with_labels(np.zeros(n, bool), np.zeros(n), np.asarray(c["object_id"], np.int64)[keep])

    def oracle_objects(self, k: int, F: int, min_speed_mps: float = 0.2
                       ) -> tuple[list[np.ndarray], dict[int, np.ndarray]]:
        """ORACLE: truth segmentation and translations of moving objects for Algorithm 1 at frame k.

        Returns:
            (F arrays [N_i] of object ids for frames k, k-1, .., k-F+1 (-1: background or static
            object), and id -> [F, 3] translation of the object from frame k-i to frame k in
            frame-k radar coordinates [m]).
        """
        tr = self._truth()
        ids = [self.moving_object_ids(k - i, min_speed_mps) for i in range(F)]
        R0 = self.T_world_radar[k][:3, :3]
        moving = {int(j) for a in ids for j in np.unique(a) if j >= 0}
        trans = {}
        for j in moving:
            p = tr.T_world_object[:, j, :3, 3]
            fi = [self.frames[k - i] for i in range(F)]
            trans[j] = np.stack([R0.T @ (p[fi[0]] - p[f]) for f in fi])
        return ids, trans

    def recon_objects(self, k: int, F: int, source: str = "ground-plane", assign_radius_m: float = 1.5
                      ) -> tuple[list[np.ndarray], dict[int, np.ndarray]]:
        """RECON: moving objects of Algorithm 1 from the dynamic VI reconstruction (``mmemp reconstruct``).

        A radar point belongs to a moving object when its nearest reconstructed dynamic feature of
        the same frame (radar frame) is within ``assign_radius_m`` and lies on that object (objects are
        the segmentation of the reconstruction, not the truth). The object's translation from frame
        k-i to k is its reconstructed world velocity times the time between them, rotated into frame k
        with the rotation the reconstruction itself used (Kabsch of its world points onto its radar
        points). Nothing here reads the truth.

        Returns: as :meth:`oracle_objects`.
        """
        from scipy.spatial import cKDTree

        from mmemp.errors import MmempError
        from mmemp.odometry.kabsch import kabsch

        d = self.root / "recon" / source
        if not d.is_dir():
            raise MmempError(f"{d}: no reconstruction; run `mmemp reconstruct {self.root} --variant {source}` first "
                             "or pass --objects none")

        def load(pos: int):
            path = d / f"{self.frames[pos]:06d}.npz"
            return np.load(path) if path.exists() else None

        rec = [load(k - i) for i in range(F)]
        ids = [np.full(len(self.clouds[k - i]), -1) for i in range(F)]
        trans: dict[int, np.ndarray] = {}
        if rec[0] is None or len(rec[0]["points_world_m"]) < 3:
            return ids, trans
        R_rw = kabsch(rec[0]["points_world_m"], rec[0]["points_radar_m"])[:3, :3]
        dyn0 = rec[0]["dynamic"].astype(bool)
        for j in np.unique(rec[0]["object_id"][dyn0]):
            v = np.median(rec[0]["velocity_world_mps"][dyn0 & (rec[0]["object_id"] == j)], axis=0)
            trans[int(j)] = np.stack([R_rw @ v * (self.time_s[k] - self.time_s[k - i]) for i in range(F)])
        for i, r in enumerate(rec):
            if r is None or not len(self.clouds[k - i]):
                continue
            dyn = r["dynamic"].astype(bool) & np.isin(r["object_id"], list(trans))
            if not dyn.any():
                continue
            dist, nn = cKDTree(r["points_radar_m"][dyn]).query(self.clouds[k - i].xyz_m)
            near = dist <= assign_radius_m
            ids[i][near] = r["object_id"][dyn][nn[near]]
        return ids, trans

    def _truth(self):
        if "truth" not in self._cache:
            self._cache["truth"] = self._reader.truth("radar")
        return self._cache["truth"]

    def moving_object_ids(self, k: int, min_speed_mps: float = 0.2) -> np.ndarray:
        """TRUTH: [N] per point of frame position k, the id of the object its cell is dominated by
        when that object moves faster than ``min_speed_mps``, else -1 (evaluation and the oracle only)."""
        tr = self._truth()
        c = self.clouds[k]
        if c.object_id is None:
            return np.full(len(c), -1)
        speed = np.linalg.norm(tr.v_world_object[self.frames[k]], axis=1)
        oid = np.asarray(c.object_id)
        ok = (oid >= 0) & (oid < len(speed))
        out = np.full(len(c), -1)
        out[ok] = np.where(speed[oid[ok]] > min_speed_mps, oid[ok], -1)
        return out


def load_sequence(data: str | Path, points: str | Path | None = None, *, cfar: str = "ca-cfar",
                  progress: bool = False) -> SequenceData:
    """Open a store and its points directory: ``points``, or else ``DATA/points/<cfar>`` (the CA- or
    OS-CFAR baseline, made with its defaults if absent).

    Raises:
        MmempError: a store without radar frames, a points directory of another sequence, or a
            store without the poses and IMU the refinement needs.
    """
    from mmemp.baselines.cfar import CfarKind
    from mmemp.pipeline import BaselineConfig, PointsDirectory, run_baseline
    from simtest.store import open_sequence

    root = Path(data)
    reader = open_sequence(root)
    if points is None:
        pdir_path = root / "points" / cfar
        pdir = (PointsDirectory.open(pdir_path) if (pdir_path / "points.json").exists()
                else run_baseline(root, BaselineConfig(CfarKind(cfar)), pdir_path, progress=progress))
    else:
        pdir = PointsDirectory.open(points)
    pdir.check_store(reader)
    frames = sorted(pdir.frames)
    if len(frames) < 2:
        raise MmempError(f"{pdir.directory}: need at least two frames, found {len(frames)}")
    if np.any(np.diff(frames) != 1):
        raise MmempError(f"{pdir.directory}: frames are not consecutive ({frames[:8]}...)")
    clouds = [pdir.load(i)[0] for i in frames]
    m = reader.manifest

    def mount(name: str) -> np.ndarray | None:
        v = m.get(name)
        return None if v is None else np.asarray(v, float)

    T_er = mount("T_ego_radar")
    T_ei = mount("T_ego_imu")
    if T_er is None:
        T_er = np.eye(4)
    if T_ei is None:
        raise MmempError(f"{root}: the store has no IMU (T_ego_imu); generate it from a scene with [sensors.imu]")
    T_ev = mount("T_ego_camera")
    return SequenceData(root=root, frames=frames, time_s=np.array([reader.time_s(i) for i in frames]),
                        clouds=clouds, T_world_radar=np.stack([reader.T_world_radar(i) for i in frames]),
                        T_ego_radar=T_er, T_ego_imu=T_ei, T_ego_vio=T_ei if T_ev is None else T_ev,
                        points_dir=pdir.directory, _reader=reader)
