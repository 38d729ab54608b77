"""Typed frames read from a sequence store."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simtest.truth.radar import CellTruth, PathTruth


@dataclass(frozen=True)
class RadarFrameData:
    index: int
    time_s: float
    T_world_radar: np.ndarray   # [4, 4]
    rd_cube: np.ndarray         # [C, R, D] complex64
    rdm_db: np.ndarray          # [R, D] dBW
    cells: CellTruth
    paths: PathTruth


@dataclass(frozen=True)
class CameraFrameData:
    index: int
    time_s: float
    T_world_camera: np.ndarray  # [4, 4], body frame of the camera (x forward, y left, z up)
    rgb: np.ndarray             # [H, W, 3] uint8
    depth_m: np.ndarray         # [H, W] float32, z in the optical frame; inf where nothing is hit
    instance_id: np.ndarray     # [H, W] int32 object id, -1 none
    K: np.ndarray               # [3, 3] intrinsics of the optical frame (x right, y down, z forward)


@dataclass(frozen=True)
class TruthStream:
    """Exact state at each timestamp of one sensor stream; n objects in store order."""

    time_s: np.ndarray          # [T]
    T_world_ego: np.ndarray     # [T, 4, 4]
    v_world_ego: np.ndarray     # [T, 3] m/s
    w_world_ego: np.ndarray     # [T, 3] rad/s
    T_world_object: np.ndarray  # [T, n, 4, 4]
    v_world_object: np.ndarray  # [T, n, 3]
    w_world_object: np.ndarray  # [T, n, 3]


@dataclass(frozen=True)
class LidarScanData:
    """One LiDAR scan (a turn of the head) read from a store; N points.

    Measurements: ``xyz_m`` [N, 3] float32 in the LiDAR frame at each point's firing time (not
    motion-compensated), ``intensity`` [N], ``beam`` [N] int16 (0 the lowest laser), ``time_offset_s``
    [N] after ``time_s``. Truth (None when read with ``truth=False``): ``object_id`` [N] int32 (the
    camera's instance ids, exact), ``xyz_world_m`` [N, 3] the exact hit points, ``incidence_deg``
    and ``reflectivity`` [N].
    """

    index: int
    time_s: float
    T_world_lidar: np.ndarray   # [4, 4] at time_s (exact)
    T_ego_lidar: np.ndarray     # [4, 4] mount
    xyz_m: np.ndarray
    intensity: np.ndarray
    beam: np.ndarray
    time_offset_s: np.ndarray
    object_id: np.ndarray | None = None
    xyz_world_m: np.ndarray | None = None
    incidence_deg: np.ndarray | None = None
    reflectivity: np.ndarray | None = None
