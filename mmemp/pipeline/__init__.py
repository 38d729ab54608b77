"""Library functions behind the ``mmemp`` CLI: CFAR baselines, evaluation and threshold sweeps.

Everything here reads a sequence store through ``simtest.store.open_sequence`` only.

Points directory
----------------
The unit of exchange between detectors and ``evaluate`` (the generator will write the same)::

    points.json                    format "mmemp-points": method, parameters, store identity,
                                   frames [{index, file, time_s, n_points, n_multipath}], complete
    000012.npz                     PointCloud of radar frame 12 (radar frame), mmemp.pointcloud format
    metrics.json                   written by evaluate: per-frame table and overall figures
    metrics/000012.json|npz        GeometryResult of frame 12 (NN-distance arrays in the npz)
    metrics/ghost_000012.json|npz  GhostResult of frame 12
    metrics/ghost_pooled_all_frames.json|npz      GhostResult of all frames together
    metrics/ghost_pooled_checked_frames.json|npz  ... of the frames that carry marks

An ``NNNNNN.npz`` may also hold an optional [N] bool array ``spurious``: the points a ghost-removal
method marks as multipath but keeps so they can be scored. Without it nothing is marked (a
baseline removes nothing: ghost recall 0, precision undefined).

A sweep directory (``DATA/points/<kind>_sweep``) holds ``sweep.json`` and one points directory
per threshold (``<kind>_<t>dB``); the sweep figures are drawn into its parent, ``DATA/points``.

Truth used by evaluate
----------------------
- Detection labels come from the store's cell truth at each point's (range_bin, doppler_bin):
  ``is_multipath = multipath_fraction >= 0.5`` (at least half the cell's path energy arrived over
  >= 2 interactions), ``object_id = dominant_object``. Points without bins keep the labels they
  carry. A point is a *noise* detection when its cell's path energy (real plus multipath) is
  below the expected noise power of a cell, a *ghost* when it is multipath and not noise, and
  *real* otherwise (:mod:`mmemp.pipeline.truth`; every ghost figure uses these classes).
- The radar-visible truth cloud is the store's single-bounce first-interaction points (radar
  frame) whose per-path SNR is at least ``truth_snr_db``; see :func:`visible_snr_db` for the
  default and why.

Aggregation over frames (metrics.json "overall"): Chamfer, modified Hausdorff and the median NN
distances are medians over frames of the per-frame values (each frame's figure is the defined
metric; pooling would weight frames by point count); frames where they are undefined (no points,
or no truth) are left out and counted beside them (``n_empty_pred_frames``, ``n_empty_truth_frames``).
Clutter is the total and the mean per frame.
RPCDL, ghost counts and ghost precision/recall are pooled over all points of all frames (they
are fractions of points, so pooling is the meaningful figure); the median of per-frame RPCDL is
given too.
"""

from mmemp.pipeline.baseline import BaselineConfig, run_baseline
from mmemp.pipeline.evaluate import FrameEvaluation, SequenceMetrics, evaluate_frame, evaluate_points, save_evaluation
from mmemp.pipeline.points import DEFAULT_PFA, PointsDirectory, PointsWriter
from mmemp.pipeline.sweep import SweepResult, parse_sweep, run_sweep
from mmemp.pipeline.truth import (
    MULTIPATH_THRESHOLD,
    label_points,
    noise_detections,
    truth_noise_power_w,
    visible_snr_db,
    visible_truth,
)

__all__ = [
    "DEFAULT_PFA",
    "MULTIPATH_THRESHOLD",
    "BaselineConfig",
    "FrameEvaluation",
    "PointsDirectory",
    "PointsWriter",
    "SequenceMetrics",
    "SweepResult",
    "evaluate_frame",
    "evaluate_points",
    "label_points",
    "noise_detections",
    "parse_sweep",
    "run_baseline",
    "run_sweep",
    "save_evaluation",
    "truth_noise_power_w",
    "visible_snr_db",
    "visible_truth",
]
