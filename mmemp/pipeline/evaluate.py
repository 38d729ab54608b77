"""Scoring points against the store's truth, per frame and over a sequence (``metrics.json``)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mmemp.errors import MmempError
from mmemp.pipeline.points import FORMAT_VERSION, PointsDirectory, progress_bar, read_format_json, write_json
from mmemp.pipeline.truth import (
    MULTIPATH_THRESHOLD,
    camera_truth,
    label_points,
    noise_detections,
    visible_snr_db,
    visible_truth,
)
from mmemp.pointcloud import PointCloud

if TYPE_CHECKING:
    from mmemp.metrics import GeometryResult, GhostResult
    from simtest.store import SequenceReader
    from simtest.truth.radar import CellTruth

__all__ = ["METRICS_FORMAT", "FrameEvaluation", "SequenceMetrics", "evaluate_frame", "evaluate_points",
           "save_evaluation"]

METRICS_FORMAT = "mmemp-sequence-metrics"


@dataclass(frozen=True, eq=False)
class FrameEvaluation:
    """Scores of one frame's cloud.

    Attributes:
        index: radar frame index.
        time_s: frame time [s].
        geometry: cloud against the radar-visible truth (radar frame).
        ghost: spurious marks against the multipath labels; None when the cloud has no labels.
        is_noise: [N] bool noise detections (:func:`~mmemp.pipeline.truth.noise_detections`);
            None when the points have no RD bins or no cell truth was given.
    """

    index: int
    time_s: float
    geometry: GeometryResult
    ghost: GhostResult | None
    is_noise: np.ndarray | None

    def row(self) -> dict[str, Any]:
        """The frame's scalar figures (a ``metrics.json`` ``frames`` entry)."""
        g = self.geometry
        n_ghost = n_noise = None
        if self.is_noise is not None:
            n_noise = int(self.is_noise.sum())
            if self.ghost is not None:
                n_ghost = int((self.ghost.is_multipath & ~self.is_noise).sum())
        return {"index": self.index, "time_s": self.time_s, "n_points": g.n_pred, "n_truth": g.n_truth,
                "chamfer_m": g.chamfer_m, "modified_hausdorff_m": g.modified_hausdorff_m,
                "median_nn_pred_to_truth_m": g.median_nn_pred_to_truth_m,
                "median_nn_truth_to_pred_m": g.median_nn_truth_to_pred_m,
                "clutter_count": g.clutter_count, "rpcdl_pct": g.rpcdl_pct,
                "n_truth_covered": int(g.truth_covered.sum()),
                "n_multipath": g.n_pred_multipath, "n_clutter_multipath": g.n_clutter_multipath,
                "n_noise": n_noise, "n_ghost": n_ghost,
                "ghost_precision": None if self.ghost is None else self.ghost.precision,
                "ghost_recall": None if self.ghost is None else self.ghost.recall}


def evaluate_frame(
    cloud: PointCloud,
    truth_xyz_m: np.ndarray,
    *,
    index: int = 0,
    time_s: float = 0.0,
    delta_m: float = 1.0,
    cells: CellTruth | None = None,
    noise_power_w: float | None = None,
    spurious: np.ndarray | None = None,
) -> FrameEvaluation:
    """Score one frame's cloud against its truth.

    Args:
        cloud: radar points (radar frame).
        truth_xyz_m: [T, 3] radar-visible truth points (radar frame) [m].
        index, time_s: frame identity, carried into the result.
        delta_m: clutter / coverage radius [m].
        cells: the frame's cell truth; when given and the points have RD bins, labels come from it
            (replacing any the cloud carries).
        noise_power_w: mean noise power of one integrated cell [W]; with ``cells``, flags noise detections.
        spurious: [N] bool marks of a ghost-removal method; None marks nothing.
    """
    from mmemp.metrics import evaluate_clouds, ghost_scores

    has_bins = len(cloud) == 0 or (cloud.range_bin.min() >= 0 and cloud.doppler_bin.min() >= 0)
    is_noise = None
    if cells is not None and has_bins:
        cloud = label_points(cloud, cells)
        if noise_power_w is not None:
            is_noise = noise_detections(cloud, cells, noise_power_w)
    geometry = evaluate_clouds(cloud, truth_xyz_m, delta_m)
    ghost = None
    if cloud.labelled:
        marks = np.zeros(len(cloud), dtype=bool) if spurious is None else np.asarray(spurious, dtype=bool)
        ghost = ghost_scores(marks, cloud.is_multipath)
    return FrameEvaluation(index=int(index), time_s=float(time_s), geometry=geometry, ghost=ghost, is_noise=is_noise)


def _median_of(rows: Sequence[dict], key: str) -> float | None:
    values = [r[key] for r in rows if r[key] is not None]
    return float(np.median(values)) if values else None


def _sum_of(rows: Sequence[dict], key: str) -> int | None:
    values = [r[key] for r in rows]
    return None if not values or any(v is None for v in values) else int(sum(values))


def _share(count: int | None, total: int) -> float | None:
    return count / total if count is not None and total else None


def _pooled_ghost(evaluations: Sequence[FrameEvaluation]) -> GhostResult | None:
    from mmemp.metrics import ghost_scores

    if not evaluations or any(e.ghost is None for e in evaluations):
        return None
    return ghost_scores(np.concatenate([e.ghost.marks for e in evaluations]),
                        np.concatenate([e.ghost.is_multipath for e in evaluations]))


@dataclass(frozen=True, eq=False)
class SequenceMetrics:
    """Scores of a points directory over a sequence (``metrics.json``).

    Attributes:
        method: the points' method.
        delta_m: clutter / coverage radius [m].
        truth_snr_db: visibility threshold of the truth cloud, per-path SNR [dB].
        frames: per-frame rows (:meth:`FrameEvaluation.row`).
        overall: sequence figures; aggregation as in :mod:`mmemp.pipeline` (medians over frames for
            the distances, pooled counts and fractions for clutter, RPCDL and ghosts).
        definitions: the rules behind the figures, in words.
    """

    method: str
    delta_m: float
    truth_snr_db: float
    frames: list[dict[str, Any]]
    overall: dict[str, Any]
    definitions: dict[str, str] = field(default_factory=dict)
    truth: str = "radar"

    @classmethod
    def from_frames(cls, method: str, evaluations: Sequence[FrameEvaluation], delta_m: float,
                    truth_snr_db: float, truth: str = "radar") -> SequenceMetrics:
        """Aggregate per-frame evaluations."""
        from mmemp.metrics import RPCDL_DEFINITION

        rows = [e.row() for e in evaluations]
        n_frames = len(rows)
        n_points = sum(r["n_points"] for r in rows)
        n_truth = sum(r["n_truth"] for r in rows)
        covered = sum(r["n_truth_covered"] for r in rows)
        clutter = sum(r["clutter_count"] for r in rows)
        n_mp, n_noise, n_ghost = _sum_of(rows, "n_multipath"), _sum_of(rows, "n_noise"), _sum_of(rows, "n_ghost")
        ghost = _pooled_ghost(evaluations)

        def per_frame(x: int | None) -> float | None:
            return None if x is None or not n_frames else x / n_frames

        overall = {
            "n_frames": n_frames, "n_points": n_points, "n_truth": n_truth,
            "points_per_frame": per_frame(n_points), "truth_per_frame": per_frame(n_truth),
            "chamfer_m": _median_of(rows, "chamfer_m"),
            "modified_hausdorff_m": _median_of(rows, "modified_hausdorff_m"),
            "median_nn_pred_to_truth_m": _median_of(rows, "median_nn_pred_to_truth_m"),
            "median_nn_truth_to_pred_m": _median_of(rows, "median_nn_truth_to_pred_m"),
            "clutter_count": clutter, "clutter_per_frame": per_frame(clutter),
            "rpcdl_pct": 100.0 * covered / n_truth if n_truth else None,
            "rpcdl_pct_median_frames": _median_of(rows, "rpcdl_pct"),
            "n_multipath": n_mp, "multipath_fraction": _share(n_mp, n_points), "multipath_per_frame": per_frame(n_mp),
            "n_clutter_multipath": _sum_of(rows, "n_clutter_multipath"),
            "n_ghost": n_ghost, "ghost_fraction": _share(n_ghost, n_points), "ghost_per_frame": per_frame(n_ghost),
            "n_noise": n_noise, "noise_fraction": _share(n_noise, n_points),
            "ghost_precision": None if ghost is None else ghost.precision,
            "ghost_recall": None if ghost is None else ghost.recall,
        }
        definitions = {
            "aggregation": "chamfer, modified Hausdorff and median NN: median over frames; clutter: total and "
                           "mean per frame; rpcdl, multipath, ghost, noise and ghost scores: pooled over all frames",
            "truth": (f"single-bounce first-interaction points, radar frame, per-path snr_db >= {truth_snr_db:.2f}"
                      if truth == "radar" else "camera features (Shi-Tomasi) lifted with the exact depth image, "
                      "radar frame, within the radar's maximum range"),
            "multipath": f"point's RD cell multipath_fraction >= {MULTIPATH_THRESHOLD} (the label)",
            "noise": "point's RD cell holds less path energy than its mean noise power",
            "ghost": "multipath and not noise",
            "ghost_precision_recall": "spurious marks (none for a baseline) against the multipath labels",
            "rpcdl": RPCDL_DEFINITION,
        }
        return cls(method=method, delta_m=float(delta_m), truth_snr_db=float(truth_snr_db), frames=rows,
                   overall=overall, definitions=definitions, truth=truth)

    def to_dict(self) -> dict[str, Any]:
        return {"format": METRICS_FORMAT, "format_version": FORMAT_VERSION, "method": self.method,
                "truth": self.truth, "delta_m": self.delta_m, "truth_snr_db": self.truth_snr_db,
                "definitions": self.definitions, "overall": self.overall, "frames": self.frames}

    def save(self, directory: str | Path) -> Path:
        """Write ``directory/metrics.json`` (``metrics_camera.json`` against the camera truth); returns its path."""
        path = Path(directory) / ("metrics.json" if self.truth == "radar" else f"metrics_{self.truth}.json")
        write_json(path, self.to_dict())
        return path

    @classmethod
    def load(cls, directory: str | Path) -> SequenceMetrics:
        """Read ``directory/metrics.json``."""
        doc = read_format_json(Path(directory) / "metrics.json", "metrics", METRICS_FORMAT)
        return cls(method=doc["method"], delta_m=doc["delta_m"], truth_snr_db=doc["truth_snr_db"],
                   frames=doc["frames"], overall=doc["overall"], definitions=doc.get("definitions", {}),
                   truth=doc.get("truth", "radar"))


def save_evaluation(directory: str | Path, metrics: SequenceMetrics, evaluations: Sequence[FrameEvaluation]) -> Path:
    """Write ``metrics.json`` and the per-frame result objects under ``directory/metrics/``."""
    directory = Path(directory)
    sub = directory / ("metrics" if metrics.truth == "radar" else f"metrics_{metrics.truth}")
    for e in evaluations:
        e.geometry.save(sub, stem=f"{e.index:06d}")
        if e.ghost is not None:
            e.ghost.save(sub, stem=f"ghost_{e.index:06d}")
    pooled = _pooled_ghost(evaluations)
    if pooled is not None:
        pooled.save(sub, stem="ghost_pooled")
    return metrics.save(directory)


def truth_threshold(reader: SequenceReader, truth_snr_db: float | None) -> float:
    """The truth visibility threshold [dB]: the given one, or the preset's :func:`visible_snr_db`."""
    return visible_snr_db(reader.preset.n_virtual) if truth_snr_db is None else float(truth_snr_db)


def check_delta(delta_m: float) -> None:
    if not delta_m > 0 or not math.isfinite(delta_m):
        raise MmempError(f"delta must be a positive distance in metres, got {delta_m}")


def evaluate_points(
    data: str | Path, points: str | Path, *, delta_m: float = 1.0, truth_snr_db: float | None = None,
    progress: bool = True, truth: str = "radar",
) -> SequenceMetrics:
    """Score a points directory against the store's truth; writes ``metrics.json`` and ``metrics/`` into it.

    Args:
        data: sequence store directory.
        points: points directory (layout in :mod:`mmemp.pipeline`).
        delta_m: clutter / coverage radius [m].
        truth_snr_db: truth visibility threshold, per-path SNR [dB]; None: :func:`visible_snr_db`.
        progress: show a progress bar (on a terminal).
        truth: ``radar`` (radar-visible truth cloud) or ``camera`` (paper-style camera feature cloud).
    """
    from mmemp.pipeline.baseline import frame_power
    from simtest.store import open_sequence

    check_delta(delta_m)
    reader = open_sequence(data)
    pdir = PointsDirectory.open(points)
    pdir.check_store(reader)
    snr_min = truth_threshold(reader, truth_snr_db)
    evaluations = []
    for i in progress_bar(pdir.frames, len(pdir.frames), "evaluate", progress):
        cloud, marks = pdir.load(i)
        _, noise_w = frame_power(reader, i)
        truth_xyz = (visible_truth(reader, i, snr_min) if truth == "radar" else camera_truth(reader, i))["xyz_m"]
        evaluations.append(evaluate_frame(cloud, truth_xyz, index=i, time_s=reader.time_s(i), delta_m=delta_m,
                                          cells=reader.cells(i), noise_power_w=noise_w, spurious=marks))
    metrics = SequenceMetrics.from_frames(pdir.method, evaluations, delta_m, snr_min, truth)
    save_evaluation(pdir.directory, metrics, evaluations)
    return metrics
