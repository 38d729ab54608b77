"""Metrics of radar point clouds against exact truth; each returns a saveable result.

Definitions, empty clouds and empty frames (how a frame with no prediction or no truth enters a
median over frames, and the counts reported beside it): :mod:`mmemp.metrics.geometry`.
"""

from mmemp.metrics.geometry import (
    RPCDL_DEFINITION,
    GeometryResult,
    GhostResult,
    evaluate_clouds,
    ghost_scores,
    median_over_frames,
    nearest_neighbour_distances,
)

__all__ = [
    "RPCDL_DEFINITION",
    "GeometryResult",
    "GhostResult",
    "evaluate_clouds",
    "ghost_scores",
    "median_over_frames",
    "nearest_neighbour_distances",
]
