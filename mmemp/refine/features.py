"""The ghost classifier's per-point evidence: one frame's points -> a [N, F] feature matrix.

:func:`point_features` turns what the refinement computes for a frame (Algorithm 1's
velocity-adaptive counts, the fixed-radius counts, the counts a real static point would get, the
Doppler-consistency evidence of :func:`~mmemp.refine.stability.doppler_consistency`) into the
columns named in :data:`FEATURES`. It is used by the refinement (:mod:`mmemp.refine.evaluate`,
at test time) and by the classifier's training (:mod:`mmemp.refine.classifier`), so both compute
the evidence alike; it lives apart from both so neither imports the other to get it.
"""

from __future__ import annotations

import enum

import numpy as np

__all__ = ["FEATURES", "POSITION_FEATURES", "FeatureSet", "point_features"]

#: every feature :func:`point_features` computes, in its column order
FEATURES = ("doppler_z", "doppler_residual_mps", "doppler_support", "speed_mps", "adaptive_count", "naive_count",
            "expected_count", "count_over_expected", "radius_m", "range_m", "azimuth_rad", "elevation_rad", "snr_db",
            "same_frame_neighbours_1m")
#: the absolute-position features left out by default
POSITION_FEATURES = ("range_m", "azimuth_rad", "elevation_rad")


class FeatureSet(enum.Enum):
    """Which of :data:`FEATURES` a new classifier learns from."""

    POSITION_FREE = "position-free"  # no absolute range / azimuth / elevation (default)
    ALL = "all"

    @property
    def names(self) -> tuple[str, ...]:
        if self is FeatureSet.ALL:
            return FEATURES
        return tuple(f for f in FEATURES if f not in POSITION_FEATURES)


def point_features(xyz_m: np.ndarray, snr_db: np.ndarray, *, doppler, adaptive: np.ndarray, naive: np.ndarray,
                   expected: np.ndarray, radius_m: np.ndarray) -> np.ndarray:
    """[N, len(FEATURES)] float32 evidence of one frame's points (names in :data:`FEATURES`).

    Args:
        xyz_m: [N, 3] the frame's points (radar frame) [m].
        snr_db: [N] their SNR [dB].
        doppler: the frame's :class:`~mmemp.refine.stability.DopplerEvidence`.
        adaptive, naive, expected, radius_m: [N] Algorithm 1's counts, the fixed-radius counts, the
            expected counts and Algorithm 1's radii.
    """
    from scipy.spatial import cKDTree

    from mmemp.refine.stability import KDTREE_OPTIONS

    x = np.asarray(xyz_m, float).reshape(-1, 3)
    n = len(x)
    out = np.empty((n, len(FEATURES)), np.float32)
    if n == 0:
        return out
    rng_m = np.linalg.norm(x, axis=1)
    E = np.asarray(expected, float)
    out[:, 0] = doppler.z
    out[:, 1] = doppler.residual_mps
    out[:, 2] = doppler.support
    out[:, 3] = np.linalg.norm(doppler.v_radar_mps)
    out[:, 4] = adaptive
    out[:, 5] = naive
    out[:, 6] = E
    out[:, 7] = np.asarray(adaptive, float) / np.maximum(E, 1e-3)
    out[:, 8] = radius_m
    out[:, 9] = rng_m
    out[:, 10] = np.arctan2(x[:, 1], x[:, 0])
    out[:, 11] = np.arcsin(np.clip(x[:, 2] / np.maximum(rng_m, 1e-9), -1, 1))
    out[:, 12] = snr_db
    out[:, 13] = cKDTree(x, **KDTREE_OPTIONS).query_ball_point(x, 1.0, return_length=True) - 1
    return out
