"""Scoring points against the store's truth, per frame and over a sequence (``metrics.json``).

Point classes: real / ghost / noise, one definition (:mod:`mmemp.pipeline.truth`), used by every
figure here -- ghost and noise counts and fractions, the clutter split, and the scores of marks
(``ghost_precision = ghosts marked / all marked``, ``ghost_recall = ghosts marked / ghosts``,
``real_lost = real points marked / real points``, ``noise_marked`` apart).

Frames checked and all frames: a ghost-removal method may mark only some frames (refinement
cannot check the first F-1 frames of a sequence, which have no predecessors); a frame is
*checked* when its points file carries ``spurious`` marks. Scores of marks come twice, named
apart: ``*_checked_frames`` pooled over the checked frames only, ``*_all_frames`` pooled over every
frame, unchecked frames counting as nothing marked. A plain detector has no checked frame.

Empty frames: medians over frames (Chamfer, modified Hausdorff, median NN) skip frames where the
figure is undefined (one cloud empty); ``overall`` reports ``n_empty_pred_frames``,
``n_empty_truth_frames`` and ``n_empty_both_frames`` beside them (:mod:`mmemp.metrics.geometry`).
"""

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
    truth_noise_power_w,
    visible_snr_db,
    visible_truth,
)
from mmemp.pointcloud import PointCloud

if TYPE_CHECKING:
    from mmemp.metrics import GeometryResult, GhostResult
    from simtest.store import SequenceReader
    from simtest.truth.radar import CellTruth

__all__ = ["MEDIAN_FIGURES", "METRICS_FORMAT", "AngleErrors", "FrameEvaluation", "SequenceMetrics", "angle_errors",
           "evaluate_frame", "evaluate_points", "format_evaluation", "save_evaluation"]

#: per-frame distances aggregated as medians over frames (empty frames reported beside them)
MEDIAN_FIGURES = ("chamfer_m", "modified_hausdorff_m", "median_nn_pred_to_truth_m", "median_nn_truth_to_pred_m")

METRICS_FORMAT = "mmemp-sequence-metrics"


@dataclass(frozen=True, eq=False)
class AngleErrors:
    """Each point's angle against the single-bounce path that dominates its cell (:func:`angle_errors`), [N].

    Attributes:
        has_reference: a real point (class real) whose cell holds energy of a single-bounce path.
        azimuth_error_deg, elevation_error_deg: the point's angle less the path's apparent one [deg]; NaN
            without a reference; elevation NaN too for an array with one row (no elevation estimate).
        angular_ghost: a referenced point more than one resolution cell (in direction sines) off the path.
    """

    has_reference: np.ndarray
    azimuth_error_deg: np.ndarray
    elevation_error_deg: np.ndarray
    angular_ghost: np.ndarray


def angular_resolution(preset) -> tuple[float, float | None]:
    """Rayleigh resolution ``2 / N`` of direction sines (u_y, u_z) over the virtual aperture's lambda/2 extent
    ``N`` along y and z; u_z None for an array with one row."""
    half = preset.virtual_positions_m[:, 1:] / (preset.wavelength_m / 2)
    n_y, n_z = (np.ptp(np.round(half), axis=0) + 1).astype(int)
    return 2.0 / n_y, (2.0 / n_z if n_z > 1 else None)


def angle_errors(cloud: PointCloud, paths, preset, T_world_radar: np.ndarray, is_real: np.ndarray) -> AngleErrors:
    """Angle errors of the points of one frame against the path truth (``reader.paths(i)``).

    Each real point's reference is the single-bounce path with the most energy in its RD cell (the path's
    per-channel power times its window kernel at the cell, :func:`simtest.truth.radar.path_cell_kernel`);
    its direction is the path's apparent position seen from the radar. Errors wrap to +-180 deg. An angular
    ghost is off by more than :func:`angular_resolution` in u_y = cos(el) sin(az) (or, with elevation, in
    u_z = sin(el)).
    """
    from simtest.truth.radar import path_cell_kernel

    n = len(cloud)
    nan = np.full(n, np.nan)
    has = np.zeros(n, dtype=bool)
    single = np.flatnonzero(np.asarray(paths.n_interactions) == 1)
    want = np.flatnonzero(np.asarray(is_real, dtype=bool))
    if n == 0 or not len(single) or not len(want):
        return AngleErrors(has, nan, nan.copy(), has.copy())
    energy = np.asarray(paths.power_w, np.float64)[single, None] * path_cell_kernel(
        paths.range_m[single], paths.radial_velocity_mps[single], preset, cloud.range_bin[want],
        cloud.doppler_bin[want])  # [P, N_real]
    best = np.argmax(energy, axis=0)
    ok = energy[best, np.arange(len(want))] > 0
    want, best = want[ok], single[best[ok]]
    has[want] = True
    T = np.asarray(T_world_radar, np.float64)
    d = (np.asarray(paths.apparent_position_world_m, np.float64)[best] - T[:3, 3]) @ T[:3, :3]  # radar frame
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    path_az, path_el = np.arctan2(d[:, 1], d[:, 0]), np.arcsin(np.clip(d[:, 2], -1, 1))
    az, el = np.asarray(cloud.azimuth_rad, np.float64)[want], np.asarray(cloud.elevation_rad, np.float64)[want]
    res_y, res_z = angular_resolution(preset)
    az_err, el_err = nan.copy(), nan.copy()
    az_err[want] = np.degrees(np.angle(np.exp(1j * (az - path_az))))
    off = np.abs(np.cos(el) * np.sin(az) - d[:, 1]) > res_y
    if res_z is not None:
        el_err[want] = np.degrees(el - path_el)
        off |= np.abs(np.sin(el) - d[:, 2]) > res_z
    ghost = np.zeros(n, dtype=bool)
    ghost[want] = off
    return AngleErrors(has, az_err, el_err, ghost)


def _abs_median(values: np.ndarray) -> float | None:
    v = np.abs(values[np.isfinite(values)])
    return float(np.median(v)) if len(v) else None


@dataclass(frozen=True, eq=False)
class FrameEvaluation:
    """Scores of one frame's cloud.

    Attributes:
        index: radar frame index.
        time_s: frame time [s].
        geometry: cloud against the radar-visible truth (radar frame).
        ghost: marks against the point classes; None when the classes are unknown (no labels, or
            no noise label: points without RD bins or no cell truth given).
        checked: the method marked this frame (its points carry ``spurious`` marks).
        is_noise: [N] bool noise detections, or None (as ``ghost``).
        angle: the points' angle errors against the path truth (:func:`angle_errors`), or None.
    """

    index: int
    time_s: float
    geometry: GeometryResult
    ghost: GhostResult | None
    is_noise: np.ndarray | None
    checked: bool = False
    angle: AngleErrors | None = None

    def row(self) -> dict[str, Any]:
        """The frame's scalar figures (a ``metrics.json`` ``frames`` entry)."""
        g, gh = self.geometry, self.ghost
        row = {"index": self.index, "time_s": self.time_s, "n_points": g.n_pred, "n_truth": g.n_truth,
                "chamfer_m": g.chamfer_m, "modified_hausdorff_m": g.modified_hausdorff_m,
                "median_nn_pred_to_truth_m": g.median_nn_pred_to_truth_m,
                "median_nn_truth_to_pred_m": g.median_nn_truth_to_pred_m,
                "clutter_count": g.clutter_count, "rpcdl_pct": g.rpcdl_pct,
                "n_truth_covered": int(g.truth_covered.sum()),
                "n_multipath": g.n_pred_multipath, "n_clutter_multipath": g.n_clutter_multipath,
                "n_real": None if gh is None else gh.n_real, "n_ghost": None if gh is None else gh.n_ghost,
                "n_noise": None if gh is None else gh.n_noise,
                "n_clutter_real": g.n_clutter_real, "n_clutter_ghost": g.n_clutter_ghost,
                "n_clutter_noise": g.n_clutter_noise, "checked": self.checked,
                "n_marked": None if gh is None else gh.n_marked,
                "ghost_precision": None if gh is None else gh.precision,
                "ghost_recall": None if gh is None else gh.recall,
                "real_lost": None if gh is None else gh.real_lost,
                "noise_marked": None if gh is None else gh.noise_marked}
        if self.angle is not None:
            a = self.angle
            row.update({"n_angle_referenced": int(a.has_reference.sum()),
                        "median_azimuth_error_deg": _abs_median(a.azimuth_error_deg),
                        "median_elevation_error_deg": _abs_median(a.elevation_error_deg),
                        "n_angular_ghost": int(a.angular_ghost.sum())})
        return row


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
    paths=None,
    preset=None,
    T_world_radar: np.ndarray | None = None,
) -> FrameEvaluation:
    """Score one frame's cloud against its truth.

    Args:
        cloud: radar points (radar frame).
        truth_xyz_m: [T, 3] radar-visible truth points (radar frame) [m].
        index, time_s: frame identity, carried into the result.
        delta_m: clutter / coverage radius [m].
        cells: the frame's cell truth; when given and the points have RD bins, labels come from it
            (replacing any the cloud carries).
        noise_power_w: noise power of one integrated cell [W] (:func:`~mmemp.pipeline.truth.truth_noise_power_w`);
            with ``cells``, splits the points into real / ghost / noise. Without it the cloud's own
            ``is_noise`` label is used, if it carries one.
        spurious: [N] bool marks of a ghost-removal method; None: the frame is not checked (nothing marked).
        paths, preset, T_world_radar: the frame's path truth (``reader.paths(i)``), the radar preset and pose;
            with all three and the point classes, the angle errors of the real points (:func:`angle_errors`).
    """
    from mmemp.metrics import evaluate_clouds, ghost_scores

    has_bins = len(cloud) == 0 or (cloud.range_bin.min() >= 0 and cloud.doppler_bin.min() >= 0)
    if cells is not None and has_bins:
        cloud = label_points(cloud, cells, noise_power_w)
    geometry = evaluate_clouds(cloud, truth_xyz_m, delta_m)
    ghost = None
    if cloud.labelled and cloud.is_noise is not None:
        marks = np.zeros(len(cloud), dtype=bool) if spurious is None else np.asarray(spurious, dtype=bool)
        ghost = ghost_scores(marks, cloud.is_ghost, cloud.is_noise)
    angle = None
    if ghost is not None and paths is not None and preset is not None and T_world_radar is not None and has_bins:
        angle = angle_errors(cloud, paths, preset, T_world_radar, ~cloud.is_ghost & ~cloud.is_noise)
    return FrameEvaluation(index=int(index), time_s=float(time_s), geometry=geometry, ghost=ghost,
                           is_noise=cloud.is_noise if cloud.labelled else None, checked=spurious is not None,
                           angle=angle)


def _median_of(rows: Sequence[dict], key: str) -> float | None:
    values = [r[key] for r in rows if r[key] is not None]
    return float(np.median(values)) if values else None


def _sum_of(rows: Sequence[dict], key: str) -> int | None:
    values = [r[key] for r in rows]
    return None if not values or any(v is None for v in values) else int(sum(values))


def _share(count: int | None, total: int) -> float | None:
    return count / total if count is not None and total else None


def _pooled_ghost(evaluations: Sequence[FrameEvaluation], checked_only: bool = False) -> GhostResult | None:
    """Marks against the classes pooled over every frame (or the checked frames only); None when a
    frame has no classes or no frame is left."""
    from mmemp.metrics import ghost_scores

    if not evaluations or any(e.ghost is None for e in evaluations):
        return None
    use = [e for e in evaluations if e.checked or not checked_only]
    if not use:
        return None
    return ghost_scores(np.concatenate([e.ghost.marks for e in use]), np.concatenate([e.ghost.is_ghost for e in use]),
                        np.concatenate([e.ghost.is_noise for e in use]))


def _angle_figures(angles: Sequence[AngleErrors]) -> dict[str, Any]:
    """Pooled angle figures (docs/metrics.md, "Angle"): medians of |error| and the angular ghost share."""
    has = np.concatenate([a.has_reference for a in angles])
    n_ghost = int(sum(int(a.angular_ghost.sum()) for a in angles))
    n_ref = int(has.sum())
    return {"n_angle_referenced": n_ref,
            "median_azimuth_error_deg": _abs_median(np.concatenate([a.azimuth_error_deg for a in angles])),
            "median_elevation_error_deg": _abs_median(np.concatenate([a.elevation_error_deg for a in angles])),
            "n_angular_ghost": n_ghost, "angular_ghost_fraction": n_ghost / n_ref if n_ref else None}


def _mark_figures(ghost: GhostResult | None, suffix: str) -> dict[str, Any]:
    keys = ("ghost_precision", "ghost_recall", "real_lost", "noise_marked", "n_marked")
    if ghost is None:
        return {f"{k}_{suffix}": None for k in keys}
    return {f"ghost_precision_{suffix}": ghost.precision, f"ghost_recall_{suffix}": ghost.recall,
            f"real_lost_{suffix}": ghost.real_lost, f"noise_marked_{suffix}": ghost.noise_marked,
            f"n_marked_{suffix}": ghost.n_marked}


@dataclass(frozen=True, eq=False)
class SequenceMetrics:
    """Scores of a points directory over a sequence (``metrics.json``).

    Attributes:
        method: the points' method.
        delta_m: clutter / coverage radius [m].
        truth_snr_db: visibility threshold of the truth cloud, per-path SNR [dB].
        frames: per-frame rows (:meth:`FrameEvaluation.row`).
        overall: sequence figures; aggregation as in :mod:`mmemp.pipeline` (medians over frames for
            the distances with the empty frames counted, pooled counts and fractions for clutter,
            RPCDL, classes and mark scores; module notes).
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
        from mmemp.metrics import RPCDL_DEFINITION, median_over_frames

        rows = [e.row() for e in evaluations]
        n_frames = len(rows)
        n_points = sum(r["n_points"] for r in rows)
        n_truth = sum(r["n_truth"] for r in rows)
        covered = sum(r["n_truth_covered"] for r in rows)
        clutter = sum(r["clutter_count"] for r in rows)
        n_mp, n_noise, n_ghost = _sum_of(rows, "n_multipath"), _sum_of(rows, "n_noise"), _sum_of(rows, "n_ghost")
        n_real = _sum_of(rows, "n_real")
        n_checked = sum(1 for r in rows if r["checked"])

        def per_frame(x: int | None) -> float | None:
            return None if x is None or not n_frames else x / n_frames

        medians = {k: median_over_frames([r[k] for r in rows], [r["n_points"] for r in rows],
                                         [r["n_truth"] for r in rows]) for k in MEDIAN_FIGURES}
        empty = medians["chamfer_m"]  # the same frames are empty for every distance
        overall = {
            "n_frames": n_frames, "n_points": n_points, "n_truth": n_truth,
            "points_per_frame": per_frame(n_points), "truth_per_frame": per_frame(n_truth),
            **{k: medians[k]["median"] for k in MEDIAN_FIGURES},
            "n_frames_in_medians": empty["n_frames_used"], "n_empty_pred_frames": empty["n_empty_pred_frames"],
            "n_empty_truth_frames": empty["n_empty_truth_frames"], "n_empty_both_frames": empty["n_empty_both_frames"],
            "clutter_count": clutter, "clutter_per_frame": per_frame(clutter),
            "n_clutter_real": _sum_of(rows, "n_clutter_real"), "n_clutter_ghost": _sum_of(rows, "n_clutter_ghost"),
            "n_clutter_noise": _sum_of(rows, "n_clutter_noise"),
            "rpcdl_pct": 100.0 * covered / n_truth if n_truth else None,
            "rpcdl_pct_median_frames": _median_of(rows, "rpcdl_pct"),
            "n_multipath": n_mp, "multipath_fraction": _share(n_mp, n_points), "multipath_per_frame": per_frame(n_mp),
            "n_clutter_multipath": _sum_of(rows, "n_clutter_multipath"),
            "n_real": n_real, "real_fraction": _share(n_real, n_points),
            "n_ghost": n_ghost, "ghost_fraction": _share(n_ghost, n_points), "ghost_per_frame": per_frame(n_ghost),
            "n_noise": n_noise, "noise_fraction": _share(n_noise, n_points),
            "n_checked_frames": n_checked,
            **_mark_figures(_pooled_ghost(evaluations, checked_only=True), "checked_frames"),
            **_mark_figures(_pooled_ghost(evaluations), "all_frames"),
        }
        if evaluations and all(e.angle is not None for e in evaluations):
            overall.update(_angle_figures([e.angle for e in evaluations]))
        definitions = {
            "aggregation": "chamfer, modified Hausdorff and median NN: median over frames, frames where the figure "
                           "is undefined left out and counted (n_empty_pred_frames: no points but truth; "
                           "n_empty_truth_frames: points but no truth; both empty: 0.0, included); clutter: total "
                           "and mean per frame; rpcdl, class counts and mark scores: pooled over frames",
            "truth": (f"single-bounce first-interaction points, radar frame, per-path snr_db >= {truth_snr_db:.2f}"
                      if truth == "radar" else "camera features (Shi-Tomasi) lifted with the exact depth image, "
                      "radar frame, within the radar's maximum range"),
            "multipath": f"raw label: point's RD cell multipath_fraction >= {MULTIPATH_THRESHOLD} (includes noise)",
            "noise": "class noise: point's RD cell holds less path energy than the expected noise power of a cell",
            "ghost": "class ghost: multipath and not noise",
            "real": "class real: neither ghost nor noise",
            "marks": "ghost_precision = ghosts marked / all marked; ghost_recall = ghosts marked / ghosts; "
                     "real_lost = real points marked / real points; noise_marked: noise points marked",
            "checked_frames": "frames whose points carry spurious marks (refinement cannot check the first F-1 "
                              "frames of a sequence); *_checked_frames pool those, *_all_frames every frame "
                              "(an unchecked frame counts as nothing marked)",
            "rpcdl": RPCDL_DEFINITION,
        }
        if "angular_ghost_fraction" in overall:
            definitions["angle"] = ("median_azimuth_error_deg / median_elevation_error_deg: median |point angle - "
                                    "angle of the single-bounce path with most energy in its RD cell| over the real "
                                    "points whose cell holds one, pooled over frames; angular_ghost_fraction: share "
                                    "of those points more than one Rayleigh cell (2 / N in direction sine) off it")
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
    for stem, pooled in (("ghost_pooled_all_frames", _pooled_ghost(evaluations)),
                         ("ghost_pooled_checked_frames", _pooled_ghost(evaluations, checked_only=True))):
        if pooled is not None:
            pooled.save(sub, stem=stem)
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
    from simtest.store import open_sequence

    check_delta(delta_m)
    reader = open_sequence(data)
    pdir = PointsDirectory.open(points)
    pdir.check_store(reader)
    snr_min = truth_threshold(reader, truth_snr_db)
    noise_w = truth_noise_power_w(reader.preset)
    evaluations = []
    for i in progress_bar(pdir.frames, len(pdir.frames), "evaluate", progress):
        cloud, marks = pdir.load(i)
        truth_xyz = (visible_truth(reader, i, snr_min) if truth == "radar" else camera_truth(reader, i))["xyz_m"]
        evaluations.append(evaluate_frame(cloud, truth_xyz, index=i, time_s=reader.time_s(i), delta_m=delta_m,
                                          cells=reader.cells(i), noise_power_w=noise_w, spurious=marks,
                                          paths=reader.paths(i), preset=reader.preset,
                                          T_world_radar=reader.T_world_radar(i)))
    metrics = SequenceMetrics.from_frames(pdir.method, evaluations, delta_m, snr_min, truth)
    save_evaluation(pdir.directory, metrics, evaluations)
    return metrics


def _fmt(x: float | int | None, spec: str = ".3f") -> str:
    return "-" if x is None else format(x, spec)


def format_evaluation(metrics: SequenceMetrics) -> str:
    """The ``mmemp evaluate`` printout: a per-frame table, the sequence row and the accounting notes.

    The sequence row's distances are medians over frames; the note under it says how many frames
    had no points (or no truth) and were left out of those medians, and names the checked-frame and
    all-frame mark scores apart.
    """
    header = ["frame", "points", "truth", "CD_m", "MHD_m", "medNN_p>t", "medNN_t>p", "clutter", "RPCDL_%",
              "real", "ghosts", "noise"]

    def cells(r: dict, name: str) -> list[str]:
        return [name, str(r["n_points"]), str(r["n_truth"]), _fmt(r["chamfer_m"]), _fmt(r["modified_hausdorff_m"]),
                _fmt(r["median_nn_pred_to_truth_m"]), _fmt(r["median_nn_truth_to_pred_m"]), str(r["clutter_count"]),
                _fmt(r["rpcdl_pct"], ".1f"), _fmt(r["n_real"], "d"), _fmt(r["n_ghost"], "d"), _fmt(r["n_noise"], "d")]

    rows = [cells(r, str(r["index"])) for r in metrics.frames]
    rows.append(cells(metrics.overall, "all"))
    widths = [max(len(h), *(len(r[k]) for r in rows)) for k, h in enumerate(header)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(header, widths))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    o = metrics.overall
    lines.append(f"all: CD, MHD, medNN = median over {o['n_frames_in_medians']} of {o['n_frames']} frames "
                 f"(left out: {o['n_empty_pred_frames']} with no points, {o['n_empty_truth_frames']} with no truth; "
                 f"{o['n_empty_both_frames']} with neither count as 0); clutter, RPCDL and counts pooled over frames. "
                 f"delta {metrics.delta_m:g} m, truth SNR >= {metrics.truth_snr_db:.2f} dB")
    if o.get("n_ghost") is None:
        lines.append("classes: unknown (points without RD bins and labels with no noise class)")
    elif o["n_checked_frames"]:
        for suffix, what in (("checked_frames", f"{o['n_checked_frames']} checked frames"),
                             ("all_frames", f"all {o['n_frames']} frames")):
            lines.append(f"marks over {what}: ghost precision {_fmt(o[f'ghost_precision_{suffix}'])}, "
                         f"recall {_fmt(o[f'ghost_recall_{suffix}'])}, real lost {_fmt(o[f'real_lost_{suffix}'])}, "
                         f"noise marked {_fmt(o[f'noise_marked_{suffix}'], 'd')} of {o['n_marked_' + suffix]} marked")
    else:
        lines.append("marks: none (no frame carries spurious marks)")
    lines.append("classes: ghost = RD cell mostly multipath and not noise; noise = cell path energy below the noise; "
                 "real = the rest")
    return "\n".join(lines)
