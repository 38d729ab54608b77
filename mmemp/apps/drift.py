"""Localisation: a trajectory's absolute error and its drift per distance travelled, computed with evo.

**ATE** (:func:`mmemp.odometry.metrics.ate`): RMSE of the position errors [m] after SE(3) Umeyama alignment
(``evo_ape --align``; the first poses matched where the positions are collinear), or of the raw chain from
the first truth pose (``align=False``).

**Drift per segment** (:func:`drift`): evo's relative pose error over segments of ``segment_m`` metres of the
*true* path (``RPE(delta=segment_m, delta_unit=meters, all_pairs=True, pairs_from_reference=True)``: every
start frame paired with the frame whose true path length from it is closest to ``segment_m``, kept within
``rel_tol`` of it). Each pair's error is scaled to one segment by its own true path length ``L_i``
(``e_i * segment_m / L_i``: a pair may span ``segment_m`` +- ``rel_tol``); ``drift_m`` is the mean scaled
translation error [m per segment], ``drift_pct`` the same as a percentage of the segment length,
``drift_deg`` the mean scaled rotation error [deg per segment]. No alignment is needed: a relative pose does
not see where the chain starts. A drive shorter than one segment has no drift (None). Lower is better.

A chain whose heading is off by a constant angle ``theta`` while it travels straight drifts by
``2 L sin(theta / 2)`` over a segment of length ``L`` (``tests/test_apps.py``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["SEGMENT_M", "drift", "trajectory_errors"]

#: the segment of the drift rate [m] (the paper's trajectories are kilometres, the testbed's drives tens of metres)
SEGMENT_M = 10.0


def _se3(T: np.ndarray) -> np.ndarray:
    """Poses [K, 4, 4] with each rotation replaced by its nearest rotation matrix (SVD): a chain of float32
    transforms leaves SO(3) by rounding, and evo refuses such matrices."""
    T = np.array(T, dtype=float)
    U, _, Vt = np.linalg.svd(T[:, :3, :3])
    D = np.ones((len(T), 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    T[:, :3, :3] = (U * D[:, None, :]) @ Vt
    return T


def drift(T_est: np.ndarray, T_true: np.ndarray, time_s: np.ndarray, segment_m: float = SEGMENT_M,
          rel_tol: float = 0.1) -> dict:
    """Drift over segments of ``segment_m`` of true path (module notes): ``drift_m``, ``drift_pct``,
    ``drift_deg``, ``n_segments`` (None figures when the drive is shorter than one segment)."""
    from evo.core import metrics
    from evo.core.trajectory import PoseTrajectory3D

    T_est, T_true = _se3(T_est), _se3(T_true)
    path = float(np.linalg.norm(np.diff(T_true[:, :3, 3], axis=0), axis=1).sum())
    out = {"segment_m": float(segment_m), "path_m": path, "n_segments": 0, "drift_m": None, "drift_pct": None,
           "drift_deg": None}
    if path < segment_m * (1 - rel_tol):
        return out
    ref = PoseTrajectory3D(poses_se3=list(T_true), timestamps=np.asarray(time_s, float))
    est = PoseTrajectory3D(poses_se3=list(T_est), timestamps=np.asarray(time_s, float))
    try:  # the pairs evo's RPE forms, to scale each error by its own true path length
        pairs = metrics.id_pairs_from_delta(list(T_true), segment_m, metrics.Unit.meters, rel_tol, all_pairs=True)
    except metrics.MetricsException:
        return out
    if not pairs:
        return out
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(T_true[:, :3, 3], axis=0), axis=1))])
    scale = segment_m / np.array([along[j] - along[i] for i, j in pairs])
    for key, rel in (("drift_m", metrics.PoseRelation.translation_part),
                     ("drift_deg", metrics.PoseRelation.rotation_angle_deg)):
        m = metrics.RPE(rel, delta=segment_m, delta_unit=metrics.Unit.meters, rel_delta_tol=rel_tol, all_pairs=True,
                        pairs_from_reference=True)
        try:
            m.process_data((ref, est))
        except metrics.MetricsException:  # no pair of frames within the tolerance of one segment
            return out
        if len(m.error) != len(scale):
            raise RuntimeError(f"evo formed {len(m.error)} segment pairs, expected {len(scale)}")
        out[key] = float(np.mean(np.asarray(m.error) * scale))
        out["n_segments"] = int(len(m.error))
    out["drift_pct"] = 100.0 * out["drift_m"] / segment_m
    return out


def trajectory_errors(T_est: np.ndarray, T_true: np.ndarray, time_s: np.ndarray, segment_m: float = SEGMENT_M,
                      *, align: bool = True) -> dict:
    """ATE (``ate_rmse_m``, ``ate_alignment``) and :func:`drift` of poses [K, 4, 4] against truth [K, 4, 4]."""
    from mmemp.odometry.metrics import ate

    a = ate(_se3(T_est), _se3(T_true), time_s, align=align)
    return {"ate_rmse_m": a["rmse_m"], "ate_alignment": a["alignment"], **drift(T_est, T_true, time_s, segment_m)}
