"""``mmemp regress``'s comparison: directions, tolerances, the empty-frame count, retired figures."""

from __future__ import annotations

from pathlib import Path

import pytest

from mmemp.errors import MmempError
from mmemp.regress import FIGURES, _check_figure_names, compare_to_baseline


def _rows(current, baseline):
    return {r["figure"]: r for r in compare_to_baseline(current, baseline)}


def test_one_more_empty_frame_regresses_whatever_the_medians_do():
    base = {"n_empty_pred_frames": 0, "chamfer_m": 1.0}
    rows = _rows({"n_empty_pred_frames": 1, "chamfer_m": 0.8}, base)  # the median improved by dropping a frame
    assert rows["n_empty_pred_frames"]["regressed"] and not rows["chamfer_m"]["regressed"]
    assert not _rows({"n_empty_pred_frames": 0, "chamfer_m": 1.0}, base)["n_empty_pred_frames"]["regressed"]
    assert not _rows({"n_empty_pred_frames": 2}, {"n_empty_pred_frames": 3})["n_empty_pred_frames"]["regressed"]


def test_mark_scores_directions():
    base = {"ghost_recall_checked_frames": 0.5, "real_lost_checked_frames": 0.02, "ghost_fraction": 0.2}
    rows = _rows({"ghost_recall_checked_frames": 0.47, "real_lost_checked_frames": 0.035, "ghost_fraction": 0.23},
                 base)
    assert all(r["regressed"] for r in rows.values())
    rows = _rows({"ghost_recall_checked_frames": 0.6, "real_lost_checked_frames": 0.0, "ghost_fraction": 0.1}, base)
    assert not any(r["regressed"] for r in rows.values())
    # a figure that appears or disappears is a regression (a method lost its marks, or gained undefined ones)
    assert _rows({"ghost_recall_checked_frames": None}, {"ghost_recall_checked_frames": 0.5})[
        "ghost_recall_checked_frames"]["regressed"]


def test_baseline_with_retired_figures_is_refused():
    for retired in ("ghost_precision", "ghost_recall", "multipath_fraction"):
        assert retired not in FIGURES  # ambiguous: which frames, which ghost definition
        with pytest.raises(MmempError, match=retired):
            _check_figure_names(Path("ci/baseline.json"), {"figures": {retired: 0.5, "chamfer_m": 1.0}})
    _check_figure_names(Path("ci/baseline.json"), {"figures": {k: None for k in FIGURES}})
