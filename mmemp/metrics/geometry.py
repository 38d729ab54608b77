"""Geometric point-cloud metrics (docs/metrics.md) and ghost-removal scores.

All distances are Euclidean, in metres, between points given in one common frame (the radar
frame for radar clouds against radar-visible or camera truth clouds). Nearest-neighbour
distances come from scipy.spatial.cKDTree queries, never all-pairs matrices.

With ``d(a, B) = min_b ||a - b||``, prediction P (radar points) and truth T:

- Chamfer distance ``CD = 1/2 (mean_p d(p, T) + mean_t d(t, P))``.
- Modified Hausdorff (Dubuisson & Jain 1994) ``MHD = max(mean_p d(p, T), mean_t d(t, P))``.
- Median nearest-neighbour distances, each direction separately: ``median_p d(p, T)`` and
  ``median_t d(t, P)`` (the paper's text speaks of the median of nearest-neighbour distances).
- Clutter count: radar points with no truth point within delta, i.e. ``d(p, T) > delta``
  (delta = 1 m, the paper's value).
- RPCDL: the original definition (Cheng et al., T-RO 2022) is not public. This project's
  reconstruction is ``100 x`` the fraction of truth points with a radar point within delta,
  ``d(t, P) <= delta``; report it against the clutter count.

Empty clouds. The distance from a point to an empty set is infinite; per-point arrays hold
``inf`` there. Scalars that would be infinite or 0/0 are ``None`` (``null`` in JSON), never NaN:

============  =============================  ================  ===============
case          CD, MHD, means, medians        clutter_count     rpcdl_pct
============  =============================  ================  ===============
both empty    0.0 (two empty sets coincide)  0                 None
P empty       None                           0                 0.0
T empty       None                           len(P)            None
============  =============================  ================  ===============

Over a sequence (:mod:`mmemp.pipeline.evaluate`), CD, MHD and the medians are medians over frames
of these per-frame values, and a frame where they are None does not enter the median. That
would reward a method that outputs nothing on hard frames, so every such median is reported
with the frames it left out: ``n_empty_pred_frames`` (P empty, T not: the distance is undefined,
the frame is skipped), ``n_empty_truth_frames`` (T empty, P not: skipped) and
``n_empty_both_frames`` (both empty: the frame enters with 0.0). A regression gate fails when
``n_empty_pred_frames`` grows. Clutter and RPCDL need no such note: an empty prediction adds
0 clutter and 0 covered truth points to the pooled counts (it lowers RPCDL as it should).

Ghost removal: marks ("spurious") against the three point classes of
:mod:`mmemp.pipeline.truth` -- real, ghost (multipath-dominated, not noise), noise (below the
noise power). ``precision = ghosts marked / all marked`` (None when nothing is marked),
``recall = ghosts marked / ghosts`` (None when there are no ghosts), ``real_lost = real points
marked / real points`` (None without real points); noise points marked are counted apart
(``noise_marked``): removing them is neither a hit nor a loss, but they do dilute precision.

Results are objects with ``to_json()``, ``save(directory)`` (``<stem>.json`` plus the per-point
arrays in ``<stem>.npz`` beside it) and ``load(directory)``, so reports read saved results
instead of recomputing them.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from scipy.spatial import cKDTree

from mmemp.pointcloud import PointCloud

__all__ = [
    "RPCDL_DEFINITION",
    "GeometryResult",
    "GhostResult",
    "evaluate_clouds",
    "ghost_scores",
    "median_over_frames",
    "nearest_neighbour_distances",
]

RPCDL_DEFINITION = ("this project's reconstruction: 100 x fraction of truth points that have a radar point "
                    "within delta_m (the original definition, Cheng et al. T-RO 2022, is not public)")
_FORMAT_VERSION = 2


class _SavedResult:
    """Shared JSON + npz persistence: scalar fields go to JSON, ndarray fields to the npz."""

    METRIC: ClassVar[str]
    DEFAULT_STEM: ClassVar[str]

    def _split(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        scalars, arrays = {}, {}
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            (arrays if isinstance(value, np.ndarray) else scalars)[f.name] = value
        return scalars, arrays

    def to_dict(self) -> dict[str, Any]:
        """The scalar results, JSON-ready (None for undefined values)."""
        scalars, _ = self._split()
        return {"metric": self.METRIC, "format_version": _FORMAT_VERSION, **scalars}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False)

    def save(self, directory: str | Path, stem: str | None = None) -> Path:
        """Write ``<stem>.json`` and ``<stem>.npz`` into ``directory``; returns the JSON path."""
        stem = stem or self.DEFAULT_STEM
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        _, arrays = self._split()
        np.savez(directory / f"{stem}.npz", **arrays)
        doc = self.to_dict()
        doc["arrays"] = f"{stem}.npz"
        path = directory / f"{stem}.json"
        path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
        return path

    @classmethod
    def load(cls, directory: str | Path, stem: str | None = None):
        """Read a result written by :meth:`save`."""
        stem = stem or cls.DEFAULT_STEM
        directory = Path(directory)
        doc = json.loads((directory / f"{stem}.json").read_text())
        if doc.get("metric") != cls.METRIC or doc.get("format_version") != _FORMAT_VERSION:
            raise ValueError(f"{directory / stem}.json is not a {cls.METRIC} result "
                             f"(format {_FORMAT_VERSION})")
        names = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        values = {k: v for k, v in doc.items() if k in names}
        with np.load(directory / doc["arrays"]) as data:
            values.update({k: data[k] for k in data.files if k in names})
        return cls(**values)


@dataclass(frozen=True, eq=False)
class GeometryResult(_SavedResult):
    """Geometric comparison of a radar cloud P with a truth cloud T (see the module notes).

    Scalars are floats in metres (or counts), None where undefined. Arrays:
    ``nn_pred_to_truth_m`` [n_pred] is d(p, T) for every radar point, ``nn_truth_to_pred_m``
    [n_truth] is d(t, P) for every truth point (inf against an empty cloud).
    """

    METRIC: ClassVar[str] = "geometry"
    DEFAULT_STEM: ClassVar[str] = "metrics"

    delta_m: float
    n_pred: int
    n_truth: int
    chamfer_m: float | None
    modified_hausdorff_m: float | None
    mean_nn_pred_to_truth_m: float | None
    mean_nn_truth_to_pred_m: float | None
    median_nn_pred_to_truth_m: float | None
    median_nn_truth_to_pred_m: float | None
    clutter_count: int
    rpcdl_pct: float | None
    #: radar points with the raw multipath label, and those among the clutter; None without labels
    n_pred_multipath: int | None
    n_clutter_multipath: int | None
    nn_pred_to_truth_m: np.ndarray
    nn_truth_to_pred_m: np.ndarray
    rpcdl_definition: str = RPCDL_DEFINITION
    #: the clutter split by point class (real / ghost / noise); None without the noise label
    n_pred_ghost: int | None = None
    n_pred_noise: int | None = None
    n_clutter_real: int | None = None
    n_clutter_ghost: int | None = None
    n_clutter_noise: int | None = None

    @property
    def is_clutter(self) -> np.ndarray:
        """[n_pred] bool: radar point with no truth point within delta."""
        return self.nn_pred_to_truth_m > self.delta_m

    @property
    def truth_covered(self) -> np.ndarray:
        """[n_truth] bool: truth point with a radar point within delta."""
        return self.nn_truth_to_pred_m <= self.delta_m


@dataclass(frozen=True, eq=False)
class GhostResult(_SavedResult):
    """Ghost-removal scores: marks ("spurious") against the point classes real / ghost / noise.

    ``precision = ghost_marked / n_marked`` (None if nothing is marked), ``recall = ghost_marked /
    n_ghost`` (None without ghosts), ``real_lost = real_marked / n_real`` (None without real
    points), ``f1`` the harmonic mean of precision and recall (None if either is None);
    ``noise_marked`` of ``n_noise`` noise points were marked. Arrays: ``marks``, ``is_ghost``,
    ``is_noise``, all [N] bool.
    """

    METRIC: ClassVar[str] = "ghost"
    DEFAULT_STEM: ClassVar[str] = "ghost"

    n_points: int
    n_marked: int
    n_real: int
    n_ghost: int
    n_noise: int
    real_marked: int
    ghost_marked: int
    noise_marked: int
    precision: float | None
    recall: float | None
    real_lost: float | None
    f1: float | None
    marks: np.ndarray
    is_ghost: np.ndarray
    is_noise: np.ndarray


def _xyz(cloud: np.ndarray | PointCloud, name: str) -> np.ndarray:
    xyz = cloud.xyz_m if isinstance(cloud, PointCloud) else np.asarray(cloud, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        if xyz.size == 0:
            return np.zeros((0, 3))
        raise ValueError(f"{name} must be [N, 3] points, got shape {xyz.shape}")
    return xyz


def _tree(xyz: np.ndarray) -> cKDTree:
    # unbalanced, non-compact trees build twice as fast and query as fast for these sizes
    return cKDTree(xyz, balanced_tree=False, compact_nodes=False)


def _query(tree: cKDTree, q: np.ndarray, order: np.ndarray | None, workers: int) -> np.ndarray:
    """Distances of q to the tree's points; ``order`` (a spatially coherent permutation of q,
    e.g. another tree's leaf order) makes the queries cache-friendly, about 10 % faster."""
    if order is None:
        return np.asarray(tree.query(q, k=1, workers=workers)[0], dtype=np.float64)
    out = np.empty(len(q))
    out[order] = tree.query(q[order], k=1, workers=workers)[0]
    return out


def nearest_neighbour_distances(query_xyz: np.ndarray, ref_xyz: np.ndarray, workers: int = 1) -> np.ndarray:
    """[Q] distance from each query point [Q, 3] to its nearest reference point [R, 3] [m].

    ``inf`` for every query point when the reference set is empty.
    """
    q = _xyz(query_xyz, "query_xyz")
    r = _xyz(ref_xyz, "ref_xyz")
    if len(r) == 0:
        return np.full(len(q), np.inf)
    if len(q) == 0:
        return np.zeros(0)
    return _query(_tree(r), q, None, workers)


def _both_directions(p: np.ndarray, t: np.ndarray, workers: int) -> tuple[np.ndarray, np.ndarray]:
    """(d(p, T) [N_p], d(t, P) [N_t]) with one tree per cloud, each queried in the other's order."""
    if len(p) == 0 or len(t) == 0:
        return nearest_neighbour_distances(p, t, workers), nearest_neighbour_distances(t, p, workers)
    tree_p, tree_t = _tree(p), _tree(t)
    return (_query(tree_t, p, tree_p.indices, workers), _query(tree_p, t, tree_t.indices, workers))


def _median(a: np.ndarray) -> float | None:
    return float(np.median(a)) if len(a) else None


def evaluate_clouds(
    pred_xyz: np.ndarray | PointCloud,
    truth_xyz: np.ndarray | PointCloud,
    delta_m: float = 1.0,
    *,
    pred_is_multipath: np.ndarray | None = None,
    pred_is_noise: np.ndarray | None = None,
    workers: int = 1,
) -> GeometryResult:
    """Compare a radar cloud with a truth cloud: CD, MHD, medians, clutter, RPCDL.

    Args:
        pred_xyz: [N_p, 3] radar points, or a PointCloud [m], same frame as the truth.
        truth_xyz: [N_t, 3] truth points, or a PointCloud [m].
        delta_m: clutter / coverage radius delta [m].
        pred_is_multipath: [N_p] bool labels of the radar points; taken from ``pred_xyz`` when
            it is a labelled PointCloud. With labels, the result counts multipath points overall
            and among the clutter.
        pred_is_noise: [N_p] bool noise detections; taken from a PointCloud that carries them.
            With both, the clutter is split into real, ghost and noise points.
        workers: threads for the KD-tree queries (-1: all).

    Returns:
        GeometryResult (definitions and empty-cloud cases in the module notes).
    """
    if delta_m <= 0 or not math.isfinite(delta_m):
        raise ValueError(f"delta_m must be a positive distance, got {delta_m}")
    if pred_is_multipath is None and isinstance(pred_xyz, PointCloud) and pred_xyz.labelled:
        pred_is_multipath = pred_xyz.is_multipath
    if pred_is_noise is None and isinstance(pred_xyz, PointCloud):
        pred_is_noise = pred_xyz.is_noise
    p = _xyz(pred_xyz, "pred_xyz")
    t = _xyz(truth_xyz, "truth_xyz")
    d_pt, d_tp = _both_directions(p, t, workers)
    n_p, n_t = len(p), len(t)

    if n_p and n_t:
        m_pt, m_tp = float(d_pt.mean()), float(d_tp.mean())
        chamfer, mhd = 0.5 * (m_pt + m_tp), max(m_pt, m_tp)
        med_pt, med_tp = _median(d_pt), _median(d_tp)
    elif not n_p and not n_t:
        m_pt = m_tp = chamfer = mhd = med_pt = med_tp = 0.0
    else:
        m_pt = m_tp = chamfer = mhd = med_pt = med_tp = None
    clutter = d_pt > delta_m
    rpcdl = 100.0 * float(np.mean(d_tp <= delta_m)) if n_t else None

    n_mp = n_clutter_mp = None
    if pred_is_multipath is not None:
        labels = np.asarray(pred_is_multipath, dtype=bool)
        if labels.shape != (n_p,):
            raise ValueError(f"pred_is_multipath must have shape [{n_p}], got {labels.shape}")
        n_mp, n_clutter_mp = int(labels.sum()), int((labels & clutter).sum())
    split: dict[str, int] = {}
    if pred_is_multipath is not None and pred_is_noise is not None:
        noise = np.asarray(pred_is_noise, dtype=bool)
        if noise.shape != (n_p,):
            raise ValueError(f"pred_is_noise must have shape [{n_p}], got {noise.shape}")
        ghost = labels & ~noise
        real = ~labels & ~noise
        split = {"n_pred_ghost": int(ghost.sum()), "n_pred_noise": int(noise.sum()),
                 "n_clutter_real": int((real & clutter).sum()), "n_clutter_ghost": int((ghost & clutter).sum()),
                 "n_clutter_noise": int((noise & clutter).sum())}

    return GeometryResult(
        delta_m=float(delta_m), n_pred=n_p, n_truth=n_t, chamfer_m=chamfer, modified_hausdorff_m=mhd,
        mean_nn_pred_to_truth_m=m_pt, mean_nn_truth_to_pred_m=m_tp,
        median_nn_pred_to_truth_m=med_pt, median_nn_truth_to_pred_m=med_tp,
        clutter_count=int(clutter.sum()), rpcdl_pct=rpcdl, n_pred_multipath=n_mp,
        n_clutter_multipath=n_clutter_mp, nn_pred_to_truth_m=d_pt, nn_truth_to_pred_m=d_tp, **split)


def ghost_scores(marks: np.ndarray, is_ghost: np.ndarray, is_noise: np.ndarray | None = None) -> GhostResult:
    """Precision / recall / real points lost of spurious-point marks against the point classes.

    Args:
        marks: [N] bool, True where the method marks the point as spurious (to be removed).
        is_ghost: [N] bool truth ghosts (multipath-dominated, not noise).
        is_noise: [N] bool truth noise detections; None: no point is noise (every unmarked-ghost
            point is real). A point may not be both ghost and noise.
    """
    m = np.asarray(marks, dtype=bool)
    g = np.asarray(is_ghost, dtype=bool)
    z = np.zeros(g.shape, bool) if is_noise is None else np.asarray(is_noise, dtype=bool)
    if m.shape != g.shape or z.shape != g.shape or m.ndim != 1:
        raise ValueError(f"marks, is_ghost and is_noise must be equal [N] arrays, got {m.shape}, {g.shape}, {z.shape}")
    if np.any(g & z):
        raise ValueError("a point cannot be both ghost and noise (ghost = multipath and not noise)")
    real = ~g & ~z
    n_marked, n_ghost, n_real = int(m.sum()), int(g.sum()), int(real.sum())
    tp, real_marked, noise_marked = int((m & g).sum()), int((m & real).sum()), int((m & z).sum())
    precision = tp / n_marked if n_marked else None
    recall = tp / n_ghost if n_ghost else None
    if precision is None or recall is None:
        f1 = None
    else:
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return GhostResult(n_points=len(m), n_marked=n_marked, n_real=n_real, n_ghost=n_ghost, n_noise=int(z.sum()),
                       real_marked=real_marked, ghost_marked=tp, noise_marked=noise_marked, precision=precision,
                       recall=recall, real_lost=real_marked / n_real if n_real else None, f1=f1, marks=m,
                       is_ghost=g, is_noise=z)


def median_over_frames(per_frame: list[float | None], n_pred: list[int], n_truth: list[int]) -> dict[str, Any]:
    """Median of a per-frame distance with the frames it could not use (module notes, "Over a sequence").

    Args:
        per_frame: the frame values (None where undefined: one cloud empty, the other not).
        n_pred, n_truth: the frames' point counts.

    Returns:
        ``{"median": float | None, "n_frames_used": int, "n_empty_pred_frames": int,
        "n_empty_truth_frames": int, "n_empty_both_frames": int}``.
    """
    if not len(per_frame) == len(n_pred) == len(n_truth):
        raise ValueError("per_frame, n_pred and n_truth must have one entry per frame")
    used = [v for v in per_frame if v is not None]
    return {"median": float(np.median(used)) if used else None, "n_frames_used": len(used),
            "n_empty_pred_frames": sum(1 for p, t in zip(n_pred, n_truth) if p == 0 and t > 0),
            "n_empty_truth_frames": sum(1 for p, t in zip(n_pred, n_truth) if t == 0 and p > 0),
            "n_empty_both_frames": sum(1 for p, t in zip(n_pred, n_truth) if p == 0 and t == 0)}
