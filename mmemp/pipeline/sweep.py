"""CFAR threshold sweeps: baseline and evaluation at each threshold, summarised in ``sweep.json``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mmemp.baselines.cfar import CfarKind
from mmemp.errors import MmempError
from mmemp.pipeline.baseline import BaselineConfig, Detector, frame_power
from mmemp.pipeline.evaluate import (
    FrameEvaluation,
    SequenceMetrics,
    check_delta,
    evaluate_frame,
    save_evaluation,
    truth_threshold,
)
from mmemp.pipeline.points import FORMAT_VERSION, PointsWriter, progress_bar, read_format_json, write_json
from mmemp.pipeline.truth import truth_noise_power_w, visible_truth

__all__ = ["SWEEP_FORMAT", "SweepResult", "parse_sweep", "run_sweep"]

SWEEP_FORMAT = "mmemp-sweep"
MAX_THRESHOLDS = 200
#: figures of SequenceMetrics.overall copied into each sweep row
_ROW_KEYS = ("points_per_frame", "clutter_per_frame", "clutter_count", "rpcdl_pct", "chamfer_m",
             "modified_hausdorff_m", "median_nn_pred_to_truth_m", "median_nn_truth_to_pred_m",
             "n_empty_pred_frames", "n_empty_truth_frames", "n_empty_both_frames", "n_points",
             "n_multipath", "multipath_fraction", "multipath_per_frame", "n_clutter_multipath", "n_ghost",
             "ghost_fraction", "ghost_per_frame", "n_noise", "noise_fraction", "n_real", "real_fraction",
             "n_clutter_real", "n_clutter_ghost", "n_clutter_noise")


def parse_sweep(spec: str) -> list[float]:
    """Thresholds [dB] from ``a:b`` (step 1) or ``a:b:step``, both ends included.

    Raises MmempError for anything else (non-numbers, b < a, step <= 0, more than 200 values).
    """
    parts = spec.split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(parts) not in (2, 3) or len(values) != len(parts) or not all(math.isfinite(v) for v in values):
        raise MmempError(f"--sweep wants START:STOP or START:STOP:STEP in dB (e.g. 1:8), got '{spec}'")
    start, stop = values[0], values[1]
    step = values[2] if len(values) == 3 else 1.0
    if step <= 0 or stop < start:
        raise MmempError(f"--sweep '{spec}': needs STOP >= START and STEP > 0")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    if n > MAX_THRESHOLDS:
        raise MmempError(f"--sweep '{spec}' gives {n} thresholds; at most {MAX_THRESHOLDS}")
    return [round(start + k * step, 10) for k in range(n)]


@dataclass(frozen=True)
class SweepResult:
    """A threshold sweep of one CFAR kind (``sweep.json``).

    Attributes:
        method: CFAR kind value (``ca-cfar``, ``os-cfar``).
        delta_m: clutter / coverage radius [m].
        truth_snr_db: truth visibility threshold [dB].
        rows: one dict per threshold, ascending: ``threshold_db``, ``pfa`` (implied for independent
            Gamma(K) cells), ``points_dir`` (relative to the sweep directory) and the sequence figures
            of :class:`~mmemp.pipeline.evaluate.SequenceMetrics` ``overall``: points_per_frame,
            clutter_per_frame, clutter_count, rpcdl_pct, chamfer_m, modified_hausdorff_m, median NN
            distances with the empty frames left out of them (n_empty_pred_frames, n_empty_truth_frames,
            n_empty_both_frames), n_points, n_multipath / multipath_fraction / multipath_per_frame (the
            raw label), the classes (:mod:`mmemp.pipeline.truth`): n_ghost / ghost_fraction /
            ghost_per_frame, n_noise / noise_fraction, n_real / real_fraction, and the clutter split
            n_clutter_real / n_clutter_ghost / n_clutter_noise.
        parameters: the detector's fixed parameters (guard, train, rank, n_channels, ...).
    """

    method: str
    delta_m: float
    truth_snr_db: float
    rows: list[dict[str, Any]]
    parameters: dict[str, Any] = field(default_factory=dict)

    def column(self, key: str) -> np.ndarray:
        """[n_thresholds] float array of one row field (NaN where None)."""
        return np.array([np.nan if r.get(key) is None else r[key] for r in self.rows], dtype=float)

    def save(self, directory: str | Path) -> Path:
        """Write ``directory/sweep.json``; returns its path."""
        path = Path(directory) / "sweep.json"
        write_json(path, {"format": SWEEP_FORMAT, "format_version": FORMAT_VERSION, "method": self.method,
                          "delta_m": self.delta_m, "truth_snr_db": self.truth_snr_db,
                          "parameters": self.parameters, "thresholds": self.rows})
        return path

    @classmethod
    def load(cls, directory: str | Path) -> SweepResult:
        """Read ``directory/sweep.json``."""
        doc = read_format_json(Path(directory) / "sweep.json", "sweep", SWEEP_FORMAT)
        return cls(method=doc["method"], delta_m=doc["delta_m"], truth_snr_db=doc["truth_snr_db"],
                   rows=doc["thresholds"], parameters=doc.get("parameters", {}))


def run_sweep(
    data: str | Path,
    kind: CfarKind | str,
    thresholds_db: Sequence[float],
    out_dir: str | Path | None = None,
    *,
    guard: tuple[int, int] = (2, 2),
    train: tuple[int, int] = (8, 4),
    delta_m: float = 1.0,
    truth_snr_db: float | None = None,
    progress: bool = True,
) -> SweepResult:
    """Baseline and evaluation at each threshold; a points directory per threshold, and ``sweep.json``.

    Each frame is read once. CFAR runs once per frame: its noise estimate does not depend on the
    threshold, so the mask at threshold t is ``power > 10^(t/10) x noise`` and the detections at a
    higher threshold are a subset of those at a lower one.

    Args:
        data: sequence store directory.
        kind: CFAR kind.
        thresholds_db: threshold offsets above the noise estimate [dB].
        out_dir: sweep directory; default ``DATA/points/<kind>_sweep``. Threshold t's points go to
            ``<out_dir>/<kind>_<t>dB``.
        guard, train: CFAR window, cells per side (range, Doppler).
        delta_m: clutter / coverage radius [m].
        truth_snr_db: truth visibility threshold [dB]; None: the preset's ideal-detector SNR.
        progress: show a progress bar (on a terminal).
    """
    from simtest.store import open_sequence

    thresholds = sorted({float(t) for t in thresholds_db})
    if not thresholds:
        raise MmempError("the sweep has no thresholds")
    check_delta(delta_m)
    configs = [BaselineConfig(kind, threshold_db=t, guard=guard, train=train) for t in thresholds]
    kind = configs[0].kind
    reader = open_sequence(data)
    frames = reader.complete_frames()
    if not frames:
        raise MmempError(f"{data}: the store has no complete radar frame")
    det = Detector(reader.preset, configs[0])
    out = Path(out_dir) if out_dir is not None else Path(data) / "points" / f"{kind.value}_sweep"
    out.mkdir(parents=True, exist_ok=True)
    snr_min = truth_threshold(reader, truth_snr_db)
    truth_noise_w = truth_noise_power_w(reader.preset)

    writers: list[PointsWriter] = []
    evaluations: list[list[FrameEvaluation]] = [[] for _ in thresholds]
    for i in progress_bar(frames, len(frames), f"{kind.value} sweep", progress):
        power, noise_w = frame_power(reader, i)
        cube, cells, time_s = reader.rd_cube(i), reader.cells(i), reader.time_s(i)
        truth = visible_truth(reader, i, snr_min)["xyz_m"]
        cfar = det.cfar(power, thresholds[0])
        if not writers:
            writers = [PointsWriter(out / cfg.tag, kind.value, det.parameters(cfar, cfg.threshold_db), reader)
                       for cfg in configs]
        for k, t in enumerate(thresholds):
            cloud = det.points(cube, power > (10.0 ** (t / 10.0)) * cfar.noise, noise_w, cells)
            writers[k].add(i, cloud, time_s)
            evaluations[k].append(evaluate_frame(cloud, truth, index=i, time_s=time_s, delta_m=delta_m,
                                                 cells=cells, noise_power_w=truth_noise_w))

    rows = []
    for t, writer, evals in zip(thresholds, writers, evaluations):
        pdir = writer.close()
        metrics = SequenceMetrics.from_frames(kind.value, evals, delta_m, snr_min)
        save_evaluation(pdir.directory, metrics, evals)
        rows.append({"threshold_db": t, "pfa": pdir.doc["parameters"]["pfa"], "points_dir": pdir.directory.name,
                     **{k: metrics.overall[k] for k in _ROW_KEYS}})
    fixed = {k: v for k, v in writers[0].doc["parameters"].items()
             if k not in ("threshold_db", "factor_db", "pfa", "pfa_requested")}
    sweep = SweepResult(method=kind.value, delta_m=float(delta_m), truth_snr_db=snr_min, rows=rows, parameters=fixed)
    sweep.save(out)
    return sweep
