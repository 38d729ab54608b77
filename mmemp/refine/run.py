"""Refine a points directory of a store: the work behind ``mmemp refine`` (and the ablation report)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from mmemp.errors import MmempError

__all__ = ["DEFAULT_THRESHOLDS", "refine_points", "sequence_alignment"]

def sequence_alignment(seq, transforms: str, seed: int = 0):
    """:func:`mmemp.refine.evaluate.sequence_alignment` (kept here for its callers; imported lazily)."""
    from mmemp.refine.evaluate import sequence_alignment as align

    return align(seq, transforms, seed)


#: each rule's default parameter (LEARNED: the classifier's own operating point)
DEFAULT_THRESHOLDS = {"percentile": 5.0, "absolute": 2.0, "expected": 0.75, "doppler": 4.0, "combined": 0.25}


def refine_points(data: str | Path, points: str | Path | None = None, output: str | Path | None = None, *,
                  frames: int | None = None, d0_m: float | None = None, time_span: str | None = None,
                  previous_only: bool | None = None, rule: str = "learned", threshold: float | None = None,
                  classifier: str | Path | None = None, objects: str | None = None, transforms: str | None = None,
                  seed: int = 0) -> tuple[Path, dict[str, Any]]:
    """Mark spurious points of every frame with F-1 predecessors; write marks and the refined cloud.

    Settings left at None are not requested: the LEARNED rule takes them from its classifier's
    feature configuration (the features are computed as it was trained), the other rules use
    F = 5, d0 = 0.5 m, ``span``, the current frame counted, flow transforms. A requested setting
    that contradicts the classifier's is refused.

    Args:
        data: sequence store (radar + IMU).
        points: points directory (default ``DATA/points/ca-cfar``, made if absent).
        output: output points directory (default ``<points>_refined``); ``OUT/refined`` gets the
            clouds without the marked points, ``OUT/refine.json`` the parameters, per-frame counts and,
            for labelled points, the ghost scores.
        frames, d0_m, time_span, previous_only: Algorithm 1's F, d0, reading of Delta t, and whether
            the current frame's own points are left out of the neighbours.
        rule, threshold: decision rule (default ``learned``: the best measured, ``reports/refine``) and its
            parameter (default :data:`DEFAULT_THRESHOLDS`, or the classifier's operating point).
        classifier: ghost classifier file (LEARNED; default the shipped one).
        objects: per-object neighbourhoods (``recon``, ``none``, ``oracle``). Default: the classifier's
            for the learned rule, else recon when the store has a ground-plane reconstruction.
        transforms: frame alignment (``flow``, ``pseudo-gt``, ``truth``, ``icp``, ``doppler``; default
            the classifier's for the learned rule, else flow). Another alignment than the classifier's
            is allowed (it changes the inputs, not how the features are computed) and noted in
            ``refine.json``.
        seed: seed of the VI drift draw (pseudo-gt).

    Returns:
        (the output directory, the ``refine.json`` document).

    Raises:
        MmempError: bad parameters, a store without IMU, a missing or unsafe classifier, or a setting
            that contradicts the classifier's.
    """
    import numpy as np

    from mmemp.pipeline import PointsWriter
    from mmemp.pipeline.truth import label_points, truth_noise_power_w
    from mmemp.refine.evaluate import ObjectSource, RefineConfig, TransformSource, refine_frame
    from mmemp.refine.evaluate import score as ghost_score
    from mmemp.refine.sequence import load_sequence
    from mmemp.refine.stability import Rule, StabilityConfig, TimeSpan

    try:
        rule_ = Rule(rule)
        src = TransformSource(transforms) if transforms is not None else None
        obj = ObjectSource(objects) if objects is not None else None
        span = TimeSpan(time_span) if time_span is not None else None
    except ValueError as exc:
        raise MmempError(str(exc)) from None
    clf = None
    if classifier is not None and rule_ is not Rule.LEARNED:
        raise MmempError(f"{classifier}: a ghost classifier goes with --rule learned, not {rule_.value}")
    if rule_ is Rule.LEARNED:
        from mmemp.refine.classifier import DEFAULT_WEIGHTS, GhostClassifier

        clf_path = Path(classifier or DEFAULT_WEIGHTS)
        clf = GhostClassifier.load(clf_path)
    notes = []
    if rule_ is Rule.LEARNED:
        fc = clf.config
        asked = {"frames": (frames, fc.frames, "--frames"), "d0_m": (d0_m, fc.d0_m, "--d0"),
                 "time_span": (None if span is None else span.value, fc.time_span, "--time-span"),
                 "include_current": (None if previous_only is None else not previous_only, fc.include_current,
                                     "--previous-only" if fc.include_current else "--no-previous-only"),
                 "objects": (None if obj is None else obj.value, fc.objects, "--objects")}
        bad = [f"{flag.split()[0]} gives {k}={v!r}, the classifier was trained with {m!r}"
               for k, (v, m, flag) in asked.items() if v is not None and v != m]
        if bad:
            raise MmempError(f"{clf_path}: {'; '.join(bad)}: leave the option out (the learned rule computes its "
                             "features as its classifier was trained) or retrain the classifier with it")
        base = fc.refine_config()
        stab = base.stability
        src = src or TransformSource(fc.transforms)
        if src.value != fc.transforms:
            notes.append(f"transforms {src.value}: the classifier was trained on {fc.transforms} alignment")
    else:
        try:
            stab = StabilityConfig(frames=5 if frames is None else frames, d0_m=0.5 if d0_m is None else d0_m,
                                   time_span=span or TimeSpan.SPAN, include_current=not previous_only)
        except ValueError as exc:
            raise MmempError(str(exc)) from None
        base = RefineConfig(stability=stab)
        src = src or TransformSource.FLOW
    if threshold is None:
        threshold = clf.threshold if rule_ is Rule.LEARNED else DEFAULT_THRESHOLDS[rule_.value]
    if obj is None:
        has_recon = (Path(data) / "recon" / "ground-plane").is_dir()
        obj = base.objects if rule_ is Rule.LEARNED else ObjectSource("recon" if has_recon else "none")
    cfg = replace(base, stability=stab, rule=rule_, threshold=float(threshold), objects=obj)
    seq = load_sequence(data, points)
    T_rel, cov = sequence_alignment(seq, src.value, seed)
    out = Path(output) if output else seq.points_dir.parent / f"{seq.points_dir.name}_refined"
    params = {"source_points": str(seq.points_dir), "transforms": src.value, "rule": rule_.value,
              "threshold": threshold, "frames": stab.frames, "d0_m": stab.d0_m, "time_span": stab.time_span.value,
              "include_current": stab.include_current, "objects": cfg.objects.value,
              "objects_note": {ObjectSource.ORACLE: "oracle: truth segmentation and translations (upper bound)",
                               ObjectSource.RECON: "moving objects and translations from mmemp reconstruct",
                               ObjectSource.NONE: "every point treated as background"}[cfg.objects]}
    if clf is not None:
        params["classifier"] = {"path": str(clf_path), "features": list(clf.config.features),
                                "threshold_method": clf.info.get("threshold_method", "unknown"),
                                "trained_on": clf.info.get("stores", [])}
    if notes:
        params["notes"] = notes
    marked = PointsWriter(out, "refine", params, seq.reader)
    kept = PointsWriter(out / "refined", "refine", {**params, "removed": "spurious points"}, seq.reader)
    rows, all_marks, all_ghost, all_noise = [], [], [], []
    for k, (i, cloud) in enumerate(zip(seq.frames, seq.clouds)):
        if k < stab.frames - 1:
            marks = None
            rows.append({"index": i, "checked": False})
        else:
            r = refine_frame(seq, seq.clouds, T_rel, k, cfg, cov, clf)
            marks = r["spurious"]
            rows.append({"index": i, "checked": True, "n_points": len(cloud), "n_spurious": int(marks.sum()),
                         "d_b_m": r["adaptive"].d_b_m, "d_j_m": {str(j): d for j, d in r["adaptive"].d_j_m.items()}})
            if cloud.labelled:  # classes real / ghost / noise from the cell truth, as mmemp evaluate
                cls = label_points(cloud, seq.reader.cells(i), truth_noise_power_w(seq.reader.preset))
                all_marks.append(marks)
                all_ghost.append(cls.is_ghost)
                all_noise.append(cls.is_noise)
        marked.add(i, cloud, seq.time_s[k], spurious=marks)
        kept.add(i, cloud if marks is None else cloud.select(~marks), seq.time_s[k])
    marked.close()
    kept.close()
    doc: dict[str, Any] = {"parameters": params, "frames": rows}
    if all_marks:
        # only frames with F-1 predecessors are checked: the name says so (mmemp evaluate also pools all frames)
        doc["scores_checked_frames"] = ghost_score(np.concatenate(all_marks), np.concatenate(all_ghost),
                                                 np.concatenate(all_noise))
    (out / "refine.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")
    return out, doc
