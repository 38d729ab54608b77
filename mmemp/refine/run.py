"""Refine a points directory of a store: the work behind ``mmemp refine`` (and the ablation report)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mmemp.errors import MmempError

__all__ = ["DEFAULT_THRESHOLDS", "refine_points"]

#: each rule's default parameter (LEARNED: the classifier's own operating point)
DEFAULT_THRESHOLDS = {"percentile": 5.0, "absolute": 2.0, "expected": 0.75, "doppler": 4.0, "combined": 0.25}


def refine_points(data: str | Path, points: str | Path | None = None, output: str | Path | None = None, *,
                  frames: int = 5, d0_m: float = 0.5, time_span: str = "span", previous_only: bool = False,
                  rule: str = "learned", threshold: float | None = None, classifier: str | Path | None = None,
                  objects: str | None = None, transforms: str = "flow", seed: int = 0) -> tuple[Path, dict[str, Any]]:
    """Mark spurious points of every frame with F-1 predecessors; write marks and the refined cloud.

    Args:
        data: sequence store (radar + IMU).
        points: points directory (default ``DATA/points/ca-cfar``, made if absent).
        output: output points directory (default ``<points>_refined``); ``OUT/refined`` gets the
            clouds without the marked points, ``OUT/refine.json`` the parameters, per-frame counts and,
            for labelled points, the ghost scores.
        frames, d0_m, time_span, previous_only: Algorithm 1's F, d0, reading of Delta t, and whether
            the current frame's own points count as neighbours.
        rule, threshold: decision rule (default ``learned``: the best measured, ``reports/refine``) and its
            parameter (default :data:`DEFAULT_THRESHOLDS`, or the classifier's operating point).
        classifier: ghost classifier file (LEARNED; default the shipped one).
        objects: per-object neighbourhoods (``recon``, ``none``, ``oracle``). Default: ``none`` for
            the learned rule (its classifier was trained so), else recon when the store has a
            ground-plane reconstruction.
        transforms: frame alignment (``flow``, ``pseudo-gt``, ``truth``, ``icp``, ``doppler``).
        seed: seed of the VI drift draw (pseudo-gt).

    Returns:
        (the output directory, the ``refine.json`` document).

    Raises:
        MmempError: bad parameters, a store without IMU, or a missing classifier.
    """
    import numpy as np

    from mmemp.pipeline import PointsWriter
    from mmemp.refine.evaluate import ObjectSource, RefineConfig, TransformSource, frame_transforms, refine_frame
    from mmemp.refine.evaluate import score as ghost_score
    from mmemp.refine.sequence import load_sequence
    from mmemp.refine.stability import Rule, StabilityConfig, TimeSpan

    try:
        stab = StabilityConfig(frames=frames, d0_m=d0_m, time_span=TimeSpan(time_span),
                               include_current=not previous_only)
        rule_ = Rule(rule)
    except ValueError as exc:
        raise MmempError(str(exc)) from None
    clf = None
    if rule_ is Rule.LEARNED or classifier:
        from mmemp.refine.classifier import DEFAULT_WEIGHTS, GhostClassifier

        clf = GhostClassifier.load(classifier or DEFAULT_WEIGHTS)
    if threshold is None:
        threshold = clf.threshold if rule_ is Rule.LEARNED else DEFAULT_THRESHOLDS[rule_.value]
    if objects is None:
        has_recon = (Path(data) / "recon" / "ground-plane").is_dir()
        objects = "recon" if has_recon and rule_ is not Rule.LEARNED else "none"
    cfg = RefineConfig(stability=stab, rule=rule_, threshold=threshold, objects=ObjectSource(objects))
    seq = load_sequence(data, points)
    src = TransformSource(transforms)
    T_rel = frame_transforms(seq, src, seed=seed)
    cov = seq.fused(seed).T_rel_cov if src is TransformSource.PSEUDO_GT else None
    out = Path(output) if output else seq.points_dir.parent / f"{seq.points_dir.name}_refined"
    params = {"source_points": str(seq.points_dir), "transforms": src.value, "rule": rule_.value,
              "threshold": threshold, "frames": stab.frames, "d0_m": stab.d0_m, "time_span": stab.time_span.value,
              "include_current": stab.include_current, "objects": cfg.objects.value,
              "objects_note": {ObjectSource.ORACLE: "oracle: truth segmentation and translations (upper bound)",
                               ObjectSource.RECON: "moving objects and translations from mmemp reconstruct",
                               ObjectSource.NONE: "every point treated as background"}[cfg.objects]}
    marked = PointsWriter(out, "refine", params, seq.reader)
    kept = PointsWriter(out / "refined", "refine", {**params, "removed": "spurious points"}, seq.reader)
    rows, all_marks, all_ghost = [], [], []
    for k, (i, cloud) in enumerate(zip(seq.frames, seq.clouds)):
        if k < stab.frames - 1:
            marks = None
            rows.append({"index": i, "checked": False})
        else:
            r = refine_frame(seq, seq.clouds, T_rel, k, cfg, cov, clf)
            marks = r["spurious"]
            rows.append({"index": i, "checked": True, "n_points": len(cloud), "n_spurious": int(marks.sum()),
                         "d_b_m": r["adaptive"].d_b_m, "d_j_m": {str(j): d for j, d in r["adaptive"].d_j_m.items()}})
            if cloud.labelled:
                all_marks.append(marks)
                all_ghost.append(np.asarray(cloud.is_multipath))
        marked.add(i, cloud, seq.time_s[k], spurious=marks)
        kept.add(i, cloud if marks is None else cloud.select(~marks), seq.time_s[k])
    marked.close()
    kept.close()
    doc: dict[str, Any] = {"parameters": params, "frames": rows}
    if all_marks:
        doc["scores"] = ghost_score(np.concatenate(all_marks), np.concatenate(all_ghost))
    (out / "refine.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")
    return out, doc
