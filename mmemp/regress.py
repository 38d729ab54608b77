"""A CI regression gate on known ground truth: ``mmemp regress DATA --points P --baseline FILE``.

A pipeline's points directory is scored against the store's exact truth (``mmemp evaluate``) and
its figures are compared with a recorded baseline. The command exits 0 when no figure is worse
than the baseline by more than its tolerance, 1 when one is (listing each), 2 on a user error (no
baseline, a baseline recorded on another sequence). ``--update`` records the current figures as
the new baseline.

The baseline ties itself to the ground truth: it stores the truth digest of the sequence (SHA-256
over the per-frame digests of the radar frames and of the truth stream, which the simulator makes
identical for the same scene file and seed), so a comparison against a regenerated or different
sequence is refused instead of passing or failing for the wrong reason.

Figures and their good direction: RPCDL, ghost precision and recall up; Chamfer, modified
Hausdorff, median nearest-neighbour distances, clutter per frame and the multipath share down.
Default tolerances: 0.5 percentage points for RPCDL, 0.02 for shares and ghost scores, 2 % of the
baseline (at least 1 cm) for distances, 2 % (at least 1 point) for clutter per frame.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

from mmemp.errors import MmempError

__all__ = ["FIGURES", "compare_to_baseline", "add_commands", "truth_digest"]

BASELINE_FORMAT = "mmemp-regression-baseline"

#: figure -> (higher is better, absolute tolerance, relative tolerance)
FIGURES: dict[str, tuple[bool, float, float]] = {
    "rpcdl_pct": (True, 0.5, 0.0),
    "chamfer_m": (False, 0.01, 0.02),
    "modified_hausdorff_m": (False, 0.01, 0.02),
    "median_nn_pred_to_truth_m": (False, 0.01, 0.02),
    "median_nn_truth_to_pred_m": (False, 0.01, 0.02),
    "clutter_per_frame": (False, 1.0, 0.02),
    "multipath_fraction": (False, 0.02, 0.0),
    "ghost_precision": (True, 0.02, 0.0),
    "ghost_recall": (True, 0.02, 0.0),
}


def truth_digest(data: str | Path) -> str:
    """SHA-256 over the digests of every complete radar frame and of the truth stream of a store."""
    from simtest.store import open_sequence

    reader = open_sequence(data)
    h = hashlib.sha256()
    for i in reader.complete_frames("radar"):
        h.update(reader.record(i, "radar")["digest"].encode())
    truth = Path(data) / "frames" / "truth.json"
    if truth.exists():
        h.update(json.loads(truth.read_text())["digest"].encode())
    return h.hexdigest()


def _tolerance(name: str, base: float, overrides: dict[str, float]) -> float:
    if name in overrides:
        return overrides[name]
    _, absolute, relative = FIGURES[name]
    return max(absolute, relative * abs(base))


def compare_to_baseline(current: dict[str, Any], baseline: dict[str, Any], tolerances: dict[str, float] | None = None
                        ) -> list[dict[str, Any]]:
    """One row per figure of the baseline: values, allowed change, and whether it regressed.

    Args:
        current, baseline: figure name -> value (``None`` for a figure a method does not have).
        tolerances: figure -> absolute tolerance, overriding the defaults.
    """
    tolerances = tolerances or {}
    rows = []
    for name, base in baseline.items():
        if name not in FIGURES:
            continue
        cur = current.get(name)
        higher_better = FIGURES[name][0]
        if base is None or cur is None:
            rows.append({"figure": name, "baseline": base, "current": cur, "tolerance": None,
                         "regressed": (base is None) != (cur is None)})
            continue
        tol = _tolerance(name, float(base), tolerances)
        worse = (float(base) - float(cur)) if higher_better else (float(cur) - float(base))
        rows.append({"figure": name, "baseline": float(base), "current": float(cur), "tolerance": tol,
                     "change": float(cur) - float(base), "regressed": worse > tol})
    return rows


def _parse_tolerances(items: list[str] | None) -> dict[str, float]:
    out = {}
    for it in items or []:
        name, sep, value = it.partition("=")
        if not sep or name not in FIGURES:
            raise MmempError(f"--tolerance {it!r}: expected FIGURE=VALUE with FIGURE one of {', '.join(FIGURES)}")
        try:
            out[name] = float(value)
        except ValueError:
            raise MmempError(f"--tolerance {it!r}: {value!r} is not a number") from None
        if out[name] < 0:
            raise MmempError(f"--tolerance {it!r}: must be >= 0")
    return out


def _cmd_regress(args) -> int:
    from mmemp.pipeline import evaluate_points

    tolerances = _parse_tolerances(args.tolerance)
    baseline_path = Path(args.baseline)
    digest = truth_digest(args.data)
    doc = None
    if not args.update:  # check the baseline before scoring anything
        if not baseline_path.exists():
            raise MmempError(f"{baseline_path}: no baseline; record one with `mmemp regress {args.data} --points "
                             f"{args.points} --baseline {baseline_path} --update`")
        try:
            doc = json.loads(baseline_path.read_text())
        except json.JSONDecodeError as exc:
            raise MmempError(f"{baseline_path}: damaged baseline ({exc})") from None
        if doc.get("format") != BASELINE_FORMAT:
            raise MmempError(f"{baseline_path}: not a regression baseline (format {doc.get('format')!r})")
        if doc["truth_digest"] != digest:
            raise MmempError(f"{baseline_path}: recorded on another sequence (truth digest "
                             f"{doc['truth_digest'][:12]}, {args.data} has {digest[:12]}); regenerate the store from "
                             "the same scene and seed or record a new baseline with --update")
    metrics = evaluate_points(args.data, args.points, progress=not args.quiet)
    current = {k: metrics.overall.get(k) for k in FIGURES}
    if args.update:
        doc = {"format": BASELINE_FORMAT, "format_version": 1, "truth_digest": digest,
               "points_method": metrics.method, "delta_m": metrics.delta_m, "truth_snr_db": metrics.truth_snr_db,
               "figures": current, "tolerances": tolerances}
        baseline_path.parent.mkdir(parents=True, exist_ok=True)
        baseline_path.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {baseline_path}: {len([v for v in current.values() if v is not None])} figures of "
              f"{args.points} (truth digest {digest[:12]})")
        return 0
    if (doc.get("delta_m"), doc.get("truth_snr_db")) != (metrics.delta_m, metrics.truth_snr_db):
        raise MmempError(f"{baseline_path}: recorded with delta {doc.get('delta_m')} m and truth SNR "
                         f"{doc.get('truth_snr_db')} dB, these points were scored with {metrics.delta_m} m and "
                         f"{metrics.truth_snr_db} dB")
    rows = compare_to_baseline(current, doc["figures"], {**doc.get("tolerances", {}), **tolerances})
    width = max(len(r["figure"]) for r in rows)
    for r in rows:
        def f(x):
            return "-" if x is None else f"{x:.4g}"
        mark = "REGRESSED" if r["regressed"] else "ok"
        print(f"{r['figure']:<{width}}  baseline {f(r['baseline']):>8}  current {f(r['current']):>8}  "
              f"tolerance {f(r['tolerance']):>7}  {mark}")
    bad = [r["figure"] for r in rows if r["regressed"]]
    if bad:
        print(f"regression against {baseline_path}: {', '.join(bad)}", file=sys.stderr)
        return 1
    print(f"no regression against {baseline_path} ({len(rows)} figures)")
    return 0


def add_commands(subparsers) -> None:
    """Register ``regress`` on the ``mmemp`` sub-command parser."""
    p = subparsers.add_parser(
        "regress", help="CI gate: score a points directory and compare it with a recorded baseline",
        description="Scores P against DATA's truth (as mmemp evaluate) and compares the figures with BASELINE. "
                    "Exit 0: no figure worse than its tolerance; 1: a regression; 2: a user error. --update "
                    "records the current figures.")
    p.add_argument("data", metavar="DATA", help="sequence store (the known ground truth)")
    p.add_argument("--points", required=True, metavar="P", help="the pipeline's points directory")
    p.add_argument("--baseline", required=True, metavar="FILE", help="baseline JSON (written by --update)")
    p.add_argument("--update", action="store_true", help="record the current figures as the baseline")
    p.add_argument("--tolerance", nargs="+", metavar="FIGURE=VALUE",
                   help=f"absolute tolerances overriding the defaults; figures: {', '.join(FIGURES)}")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_regress)
