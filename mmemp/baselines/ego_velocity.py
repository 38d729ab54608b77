"""The radar's own velocity from the radial velocities of one point cloud (no learning, no IMU).

Used by the beamformer's static fold prior (:mod:`mmemp.baselines.angle`), the scene-flow network's
prior (:mod:`mmemp.odometry.sceneflow`, which re-exports it) and the refinement's Doppler rule.
"""

from __future__ import annotations

import numpy as np

__all__ = ["doppler_ego_velocity"]


def doppler_ego_velocity(xyz_m: np.ndarray, radial_velocity_mps: np.ndarray, iterations: int = 3,
                         inlier_mps: float = 0.5, *, ransac_trials: int = 200, ransac_threshold_mps: float = 0.3,
                         vertical_sigma_mps: float | None = 0.3, fold_step_mps: float | None = None,
                         seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Radar velocity from radial velocities: RANSAC over three-point fits, then least squares on the inliers.

    A static point at unit direction u has radial velocity (positive approaching) ``u . v_radar``.
    Ghosts and movers break that relation, so a consensus set is found first (``ransac_trials``
    random triples, seeded: the same cloud gives the same answer), then refined by
    ``iterations`` rounds of least squares over the points within ``inlier_mps``. The vertical
    component is weakly observed (a flat scene, little elevation aperture): a prior
    ``v_z ~ N(0, vertical_sigma_mps^2)`` (radar frame; a level radar on a ground vehicle) keeps
    it from swinging by metres per second (None: no prior). Against a plain reweighted fit this
    cut the 90th percentile of the velocity error on the refinement's seven held-out sequences
    from 0.39-3.6 m/s to 0.26-0.57 m/s (the lab at 1 m/s alone got slightly worse: median
    0.25 -> 0.29 m/s).

    Velocities beyond the Doppler span. The radial velocities must be unfolded: a TDM radar
    reads ``v + k 2 v_max`` as v, and a static point seen with the wrong fold is off by
    ``2 v_max`` (36 m/s for the ``default`` preset, below highway speeds). Point clouds from
    ``mmemp.baselines.detections_to_pointcloud`` carry the velocities unfolded by the
    beamformer's fold test (``mmemp.baselines.dealias``), which keeps fold 0 where its test is
    ambiguous (low SNR). With ``fold_step_mps = 2 v_max`` those leftovers count too: residuals
    are compared modulo the step, and each inlier enters the least squares at the fold nearest
    the model's prediction (the returned residuals are then wrapped into +-step / 2).

    Args:
        xyz_m: [N, 3] points (radar frame) [m].
        radial_velocity_mps: [N] radial velocities [m/s].
        iterations: least-squares rounds after the consensus.
        inlier_mps: residual bound of those rounds [m/s].
        ransac_trials, ransac_threshold_mps: consensus trials and their inlier bound.
        vertical_sigma_mps: prior sigma of the vertical velocity.
        fold_step_mps: Doppler fold step ``2 v_max`` [m/s] to compare residuals modulo; None
            takes the velocities as they are.
        seed: seed of the trials.

    Returns:
        (v_radar [3] in the radar frame [m/s], residuals [N] = v_r - u . v_radar [m/s]).
    """
    x = np.asarray(xyz_m, float).reshape(-1, 3)
    vr = np.asarray(radial_velocity_mps, float)
    if len(x) < 3:
        return np.zeros(3), vr.copy()
    u = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-6)
    # the prior in units of the measurements (radial-velocity sigma ~ one Doppler bin / 2)
    prior = np.diag([1e-6, 1e-6, 1e-6 if vertical_sigma_mps is None else (0.25 / vertical_sigma_mps) ** 2])
    rng = np.random.default_rng(seed)
    idx = np.stack([rng.choice(len(x), 3, replace=False) for _ in range(ransac_trials)])  # [T, 3]
    A = u[idx]  # [T, 3, 3]
    H = np.einsum("tki,tkj->tij", A, A) + prior
    v_t = np.linalg.solve(H, np.einsum("tki,tk->ti", A, vr[idx])[..., None])[..., 0]  # [T, 3]

    def residual(r: np.ndarray) -> np.ndarray:  # wrapped into +-step / 2 when folds are uncertain
        return r if fold_step_mps is None else r - fold_step_mps * np.rint(r / fold_step_mps)

    support = (np.abs(residual(vr[None] - v_t @ u.T)) < ransac_threshold_mps).sum(1)
    v = v_t[int(np.argmax(support))]
    res = residual(vr - u @ v)
    keep = np.abs(res) < ransac_threshold_mps
    for _ in range(iterations):
        if keep.sum() < 3:
            break
        B = u[keep]
        target = vr[keep] if fold_step_mps is None else (u @ v + res)[keep]  # inliers at their nearest fold
        v = np.linalg.solve(B.T @ B + prior, B.T @ target)
        res = residual(vr - u @ v)
        keep = np.abs(res) < inlier_mps
    return v, res
