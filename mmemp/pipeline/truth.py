"""Truth for evaluation: detection-level labels from the cell truth, and the radar-visible truth cloud.

Point classes (the one definition every figure uses: ghost fraction, ghost precision / recall,
real points lost, the clutter split, refinement scores). A detection takes the truth of its RD
cell (:class:`simtest.truth.radar.CellTruth`, noise-free energies) and is exactly one of

- *noise*: the cell's path energy (real + multipath) is below the noise power of one cell of the
  channel-integrated map, ``N0 = mmemp.labels.truth.noise_floor_w(preset)`` (the expected
  thermal noise, the scale of the cell energies). Most of the detection's power is thermal noise
  or a side-lobe skirt of a path in another cell; no path of its own put it there.
- *ghost*: not noise, and at least ``MULTIPATH_THRESHOLD`` of the cell's path energy arrived over
  paths with >= 2 interactions (multipath-dominated).
- *real*: not noise, and mostly single-bounce energy.

``is_multipath`` (the raw label, fraction >= threshold) stays on the cloud; it also counts noise
detections whose small energy is mostly multipath, so it is not "ghost". Labels need the noise
power for the three-way split; :func:`label_points` takes it, and without it a cloud carries
``is_noise = None`` and its ghost figures are not computed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mmemp.errors import MmempError
from mmemp.pointcloud import PointCloud, label_from_cells

if TYPE_CHECKING:
    from simtest.radar.presets import RadarPreset
    from simtest.store import SequenceReader
    from simtest.truth.radar import CellTruth

__all__ = ["MULTIPATH_THRESHOLD", "label_points", "noise_cells", "noise_detections", "truth_noise_power_w",
           "visible_snr_db", "visible_truth"]

#: a detection is multipath when at least this fraction of its cell's path energy is multipath
MULTIPATH_THRESHOLD = 0.5


def visible_snr_db(n_channels: int, pfa: float = 1e-4, pd: float = 0.5) -> float:
    """Per-channel SNR [dB] at which an ideal detector finds a lone non-fluctuating point.

    The detector thresholds the non-coherent sum of ``n_channels`` channel powers with the noise
    power known, at false-alarm probability ``pfa``; the returned SNR gives it detection
    probability ``pd``. Noise alone, the sum is Gamma(K); with a target of per-channel SNR s,
    twice the sum is noncentral chi-square with 2K degrees of freedom and noncentrality 2 K s.
    1.70 dB for the 12-channel default preset, -5.33 dB for the 192-channel cascade.

    This is the default visibility threshold of the truth cloud. The store's truth also holds
    paths 30 dB below the noise, which no detector can see and which would make RPCDL measure the
    ray count; a threshold from the array and the statistics, not from the detector under test,
    scores every method against the same cloud. The rule judges each scatterer alone: a patch of
    individually invisible scatterers sharing one cell can still be detected, and that
    detection then counts as clutter.
    """
    from scipy import optimize, special, stats

    k = int(n_channels)
    threshold = special.gammainccinv(k, pfa)

    def excess(snr_db: float) -> float:
        return float(stats.ncx2.sf(2 * threshold, 2 * k, 2 * k * 10 ** (snr_db / 10))) - pd

    return float(optimize.brentq(excess, -40.0, 40.0, xtol=1e-6))


def visible_truth(reader: SequenceReader, index: int, min_snr_db: float) -> dict[str, np.ndarray]:
    """Radar-visible truth cloud of one radar frame (radar frame), per-path SNR >= ``min_snr_db``.

    Returns:
        dict with ``xyz_m`` [T, 3] float64 (radar frame) [m], ``object_id`` [T] int64 and
        ``snr_db`` [T] float64 (the path's peak-cell SNR, per channel) [dB].
    """
    cloud = reader.truth_cloud(index, frame="radar")
    snr = np.asarray(cloud["snr_db"], dtype=np.float64)
    keep = snr >= min_snr_db
    return {"xyz_m": np.asarray(cloud["xyz_radar_m"], dtype=np.float64).reshape(-1, 3)[keep],
            "object_id": np.asarray(cloud["object_id"], dtype=np.int64)[keep], "snr_db": snr[keep]}


def truth_noise_power_w(preset: RadarPreset) -> float:
    """Noise power of one cell of the channel-integrated RDM [W]: the noise class's reference.

    The expected thermal noise from the preset (:func:`mmemp.labels.truth.noise_floor_w`), not an
    estimate from the map, so the classes depend on the truth alone and not on the detections.
    """
    from mmemp.labels.truth import noise_floor_w

    return noise_floor_w(preset)


def noise_cells(cells: CellTruth, noise_power_w: float) -> np.ndarray:
    """[R, D] bool: cells whose path energy (real + multipath) is below ``noise_power_w`` [W]."""
    energy = np.asarray(cells.energy_real_w, np.float64) + np.asarray(cells.energy_multipath_w, np.float64)
    return energy < noise_power_w


def label_points(cloud: PointCloud, cells: CellTruth, noise_power_w: float | None = None) -> PointCloud:
    """Detection-level truth from each point's RD cell (classes in the module notes).

    ``is_multipath = multipath_fraction >= MULTIPATH_THRESHOLD`` (False where the cell has no path
    energy, fraction NaN), ``multipath_fraction`` the cell's, ``object_id = dominant_object``, and,
    when ``noise_power_w`` [W] is given (:func:`truth_noise_power_w`), ``is_noise``; ghosts are then
    ``cloud.is_ghost`` and real points ``cloud.is_real``.
    """
    noise = None if noise_power_w is None else noise_cells(cells, noise_power_w)
    return label_from_cells(cloud, cells.multipath_fraction, cells.dominant_object, threshold=MULTIPATH_THRESHOLD,
                            is_noise=noise)


def noise_detections(cloud: PointCloud, cells: CellTruth, noise_power_w: float) -> np.ndarray:
    """[N] bool: the point's cell holds less path energy (real + multipath) than ``noise_power_w``.

    ``noise_power_w`` is the mean noise power of one cell of the channel-integrated map [W], the
    scale of the cell truth's energies (:func:`truth_noise_power_w`).
    """
    return noise_cells(cells, noise_power_w)[cloud.range_bin, cloud.doppler_bin]


def camera_truth(reader: SequenceReader, index: int, max_features: int = 1000, quality: float = 0.005,
                 time_tol_s: float = 1e-3) -> dict[str, np.ndarray]:
    """Paper-style camera truth cloud of radar frame ``index``, in the radar frame.

    As the paper does with its depth camera: corner features (Shi-Tomasi) of the camera image
    taken at the radar frame's time, lifted to 3-D with the exact depth image, then moved into
    the radar frame. Sky pixels and points beyond the radar's maximum range are dropped.

    Returns:
        dict with ``xyz_m`` [T, 3] (radar frame) [m] and ``object_id`` [T] (instance id at the feature).
    """
    import cv2

    from simtest.camera.intrinsics import T_camera_cv

    cams = reader.complete_frames("camera")
    if not cams:
        raise MmempError(f"{reader.root}: the store has no camera frames; generate it with a [sensors.camera]")
    t = reader.time_s(index)
    times = np.array([float(reader.array("camera/time_s", i)) for i in cams])
    k = int(np.argmin(np.abs(times - t)))
    if abs(times[k] - t) > time_tol_s:
        raise MmempError(f"{reader.root}: no camera frame within {time_tol_s * 1e3:.0f} ms of radar frame {index} "
                         f"(t = {t:.3f} s); the camera truth needs camera frames at the radar times")
    cam = reader.camera(cams[k])
    gray = cv2.cvtColor(cam.rgb, cv2.COLOR_RGB2GRAY)
    corners = cv2.goodFeaturesToTrack(gray, maxCorners=max_features, qualityLevel=quality, minDistance=5)
    if corners is None:
        return {"xyz_m": np.zeros((0, 3)), "object_id": np.zeros(0, np.int64)}
    uv = np.round(corners.reshape(-1, 2)).astype(int)
    z = cam.depth_m[uv[:, 1], uv[:, 0]].astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    uv, z = uv[ok], z[ok]
    rays = np.linalg.solve(cam.K, np.column_stack([uv, np.ones(len(uv))]).T).T
    p_cv = rays * z[:, None]
    T_world_cv = cam.T_world_camera @ T_camera_cv
    p_world = p_cv @ T_world_cv[:3, :3].T + T_world_cv[:3, 3]
    T = reader.T_world_radar(index)
    p_radar = (p_world - T[:3, 3]) @ T[:3, :3]
    keep = np.linalg.norm(p_radar, axis=1) <= reader.preset.max_range_m
    return {"xyz_m": p_radar[keep], "object_id": cam.instance_id[uv[keep, 1], uv[keep, 0]].astype(np.int64)}
