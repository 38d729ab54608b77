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
Hausdorff, median nearest-neighbour distances, clutter per frame, the ghost share, real points lost
and the number of frames with no points down. Ghost figures use the point classes real / ghost /
noise (:mod:`mmemp.pipeline.truth`); mark scores are those of the checked frames and of all frames
(:mod:`mmemp.pipeline.evaluate`). Default tolerances: 0.5 percentage points for RPCDL, 0.02 for
shares and ghost scores, 0.01 for real points lost, 2 % of the baseline (at least 1 cm) for
distances, 2 % (at least 1 point) for clutter per frame, none for the empty-prediction frames: a
median over frames skips a frame with no points, so one more such frame fails the gate whatever the
medians do.

The project gates itself (``python -m mmemp.regress --check-project``, run by
``tests/test_ci_gate.py``): a short fixed store (``ci/scene.toml``) is generated, the shipped
pipeline -- CA-CFAR, OS-CFAR, the generator (``mmemp enhance``'s default model) and the refinement
(``mmemp refine``'s default, on the CA-CFAR points) -- is run on it, and every figure is compared
with ``ci/baselines/``: the store's truth digest and truth figures (simulator determinism and the
truth it gives) and one regression baseline per method. ``--update-project-baselines`` re-records
them (ci/baselines/README.md).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

from mmemp.errors import MmempError

__all__ = ["FIGURES", "PROJECT_METHODS", "add_commands", "check_project", "compare_to_baseline", "main",
           "project_points", "record_project_baselines", "store_figures", "truth_digest"]

BASELINE_FORMAT = "mmemp-regression-baseline"

#: figure -> (higher is better, absolute tolerance, relative tolerance)
FIGURES: dict[str, tuple[bool, float, float]] = {
    "rpcdl_pct": (True, 0.5, 0.0),
    "chamfer_m": (False, 0.01, 0.02),
    "modified_hausdorff_m": (False, 0.01, 0.02),
    "median_nn_pred_to_truth_m": (False, 0.01, 0.02),
    "median_nn_truth_to_pred_m": (False, 0.01, 0.02),
    "n_empty_pred_frames": (False, 0.0, 0.0),
    "clutter_per_frame": (False, 1.0, 0.02),
    "ghost_fraction": (False, 0.02, 0.0),
    "ghost_precision_checked_frames": (True, 0.02, 0.0),
    "ghost_recall_checked_frames": (True, 0.02, 0.0),
    "real_lost_checked_frames": (False, 0.01, 0.0),
    "ghost_precision_all_frames": (True, 0.02, 0.0),
    "ghost_recall_all_frames": (True, 0.02, 0.0),
    "real_lost_all_frames": (False, 0.01, 0.0),
}


def truth_digest(data: str | Path) -> str:
    """SHA-256 over the digests of every complete radar frame and of the truth stream of a store."""
    from simtest.store import open_sequence

    reader = open_sequence(data)
    h = hashlib.sha256()
    for i in reader.complete_frames("radar"):
        h.update(reader.record(i, "radar")["digest"].encode())
    if "truth" in reader.streams:  # the truth stream is written in one piece
        h.update(reader.record(None, "truth")["digest"].encode())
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


def _check_figure_names(path: Path, doc: dict[str, Any]) -> None:
    unknown = sorted(set(doc.get("figures", {})) - set(FIGURES))
    if unknown:
        raise MmempError(f"{path}: figures {', '.join(unknown)} are no longer scored (renamed or redefined); record "
                         "the baseline again with --update")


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
        _write_baseline(baseline_path, digest, metrics, tolerances)
        print(f"wrote {baseline_path}: {len([v for v in current.values() if v is not None])} figures of "
              f"{args.points} (truth digest {digest[:12]})")
        return 0
    if (doc.get("delta_m"), doc.get("truth_snr_db")) != (metrics.delta_m, metrics.truth_snr_db):
        raise MmempError(f"{baseline_path}: recorded with delta {doc.get('delta_m')} m and truth SNR "
                         f"{doc.get('truth_snr_db')} dB, these points were scored with {metrics.delta_m} m and "
                         f"{metrics.truth_snr_db} dB")
    _check_figure_names(baseline_path, doc)
    rows = compare_to_baseline(current, doc["figures"], {**doc.get("tolerances", {}), **tolerances})
    print(format_rows(rows))
    bad = [r["figure"] for r in rows if r["regressed"]]
    if bad:
        print(f"regression against {baseline_path}: {', '.join(bad)}", file=sys.stderr)
        return 1
    print(f"no regression against {baseline_path} ({len(rows)} figures)")
    return 0


def _write_baseline(path: Path, digest: str, metrics, tolerances: dict[str, float]) -> dict[str, Any]:
    doc = {"format": BASELINE_FORMAT, "format_version": 2, "truth_digest": digest, "points_method": metrics.method,
           "delta_m": metrics.delta_m, "truth_snr_db": metrics.truth_snr_db,
           "figures": {k: metrics.overall.get(k) for k in FIGURES}, "tolerances": tolerances}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def format_rows(rows: list[dict[str, Any]], prefix: str = "") -> str:
    """The comparison table of :func:`compare_to_baseline` rows, one line per figure."""
    def f(x):
        return "-" if x is None else f"{x:.4g}"

    width = max((len(r["figure"]) for r in rows), default=0)
    return "\n".join(f"{prefix}{r['figure']:<{width}}  baseline {f(r['baseline']):>8}  current {f(r['current']):>8}  "
                     f"tolerance {f(r['tolerance']):>7}  {'REGRESSED' if r['regressed'] else 'ok'}" for r in rows)


# -- the project's own gate ------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
PROJECT_SCENE = ROOT / "ci" / "scene.toml"
PROJECT_BASELINES = ROOT / "ci" / "baselines"
#: the shipped pipeline's methods, each scored against the CI store
PROJECT_METHODS = ("ca-cfar", "os-cfar", "generator", "refine")
STORE_BASELINE_FORMAT = "mmemp-project-store-baseline"
#: truth figures of the CI store; with the digest they must not move at all (the simulator is
#: deterministic), and they say what moved when the digest does
STORE_FIGURES = ("truth_per_frame", "paths_per_frame", "multipath_energy_fraction")


def build_project_store(out: str | Path, scene: str | Path = PROJECT_SCENE, progress: bool = False) -> Path:
    """Simulate the CI scene into ``out`` (radar and IMU) and return the store directory.

    With the default thread counts: the simulator is bit-identical run to run
    (``tests/test_determinism.py``).
    """
    from simtest.pipeline import generate
    from simtest.scenario import load_scene

    return Path(generate(load_scene(scene), out, progress=progress, sensors=("radar", "imu")))


def store_figures(data: str | Path) -> dict[str, Any]:
    """Truth figures of a store: visible truth points per frame (at the preset's ideal-detector SNR),
    paths per frame, and the multipath share of all cell energy; with its truth digest."""
    import numpy as np

    from mmemp.pipeline.truth import visible_snr_db, visible_truth
    from simtest.store import open_sequence

    reader = open_sequence(data)
    frames = reader.complete_frames("radar")
    snr = visible_snr_db(reader.preset.n_virtual)
    n_truth = n_paths = 0
    e_real = e_mp = 0.0
    for i in frames:
        n_truth += len(visible_truth(reader, i, snr)["xyz_m"])
        n_paths += len(reader.paths(i).range_m)
        cells = reader.cells(i)
        e_real += float(np.sum(cells.energy_real_w, dtype=np.float64))
        e_mp += float(np.sum(cells.energy_multipath_w, dtype=np.float64))
    return {"truth_digest": truth_digest(data), "n_frames": len(frames),
            "truth_per_frame": n_truth / len(frames) if frames else None,
            "paths_per_frame": n_paths / len(frames) if frames else None,
            "multipath_energy_fraction": e_mp / (e_real + e_mp) if e_real + e_mp > 0 else None}


def project_points(data: str | Path, progress: bool = False) -> dict[str, Path]:
    """Run the shipped pipeline on a store with every default: method -> its points directory."""
    from mmemp.baselines.cfar import CfarKind
    from mmemp.models.infer import enhance_sequence
    from mmemp.pipeline import BaselineConfig, run_baseline
    from mmemp.refine.run import refine_points

    data = Path(data)
    out = {}
    for kind in ("ca-cfar", "os-cfar"):
        out[kind] = run_baseline(data, BaselineConfig(CfarKind(kind)), data / "points" / kind,
                                 progress=progress).directory
    out["generator"] = enhance_sequence(data, progress=progress).directory
    out["refine"], _ = refine_points(data, data / "points" / "ca-cfar")  # mmemp refine's defaults
    return out


def record_project_baselines(data: str | Path, baselines: str | Path = PROJECT_BASELINES,
                             progress: bool = False) -> list[Path]:
    """Score the shipped pipeline on the store ``data`` and write ``baselines/`` (store.json, METHOD.json)."""
    from mmemp.pipeline import evaluate_points

    baselines = Path(baselines)
    baselines.mkdir(parents=True, exist_ok=True)
    figures = store_figures(data)
    store = {"format": STORE_BASELINE_FORMAT, "format_version": 1,
             "scene": str(PROJECT_SCENE.relative_to(ROOT)), "scene_sha256": _sha256(PROJECT_SCENE), **figures}
    written = [baselines / "store.json"]
    written[0].write_text(json.dumps(store, indent=1) + "\n")
    for method, points in project_points(data, progress).items():
        metrics = evaluate_points(data, points, progress=progress)
        _write_baseline(baselines / f"{method}.json", figures["truth_digest"], metrics, {})
        written.append(baselines / f"{method}.json")
    return written


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _read_json(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise MmempError(f"{path}: no baseline; record the project's with `python -m mmemp.regress "
                         "--update-project-baselines`")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise MmempError(f"{path}: damaged baseline ({exc})") from None


def check_project(data: str | Path, baselines: str | Path = PROJECT_BASELINES, progress: bool = False
                  ) -> tuple[list[str], str]:
    """Compare a fresh CI store and the shipped pipeline's figures on it with ``baselines/``.

    Returns:
        (failures, each "WHAT: FIGURE baseline B, current C"; the full comparison as text).
    """
    from mmemp.pipeline import evaluate_points

    baselines = Path(baselines)
    store_doc = _read_json(baselines / "store.json")
    if store_doc.get("format") != STORE_BASELINE_FORMAT:
        raise MmempError(f"{baselines / 'store.json'}: not a project store baseline")
    failures, lines = [], []
    if store_doc.get("scene_sha256") != _sha256(PROJECT_SCENE):
        failures.append(f"store: scene file {PROJECT_SCENE.relative_to(ROOT)} changed since the baseline")
    figures = store_figures(data)
    for name in ("truth_digest", "n_frames", *STORE_FIGURES):
        base, cur = store_doc.get(name), figures[name]
        same = base == cur if not isinstance(cur, float) or base is None else abs(cur - base) <= 1e-9 * abs(base)
        lines.append(f"store  {name}: baseline {base}, current {cur}  {'ok' if same else 'CHANGED'}")
        if not same:
            failures.append(f"store: {name} baseline {base}, current {cur}")
    if failures:  # the methods' figures mean nothing on other truth
        return failures, "\n".join(lines)
    points = project_points(data, progress)
    for method in PROJECT_METHODS:
        path = baselines / f"{method}.json"
        doc = _read_json(path)
        _check_figure_names(path, doc)
        metrics = evaluate_points(data, points[method], progress=progress)
        rows = compare_to_baseline({k: metrics.overall.get(k) for k in FIGURES}, doc["figures"],
                                   doc.get("tolerances", {}))
        lines.append(format_rows(rows, prefix=f"{method:<10} "))
        failures += [f"{method}: {r['figure']} baseline {r['baseline']}, current {r['current']}"
                     for r in rows if r["regressed"]]
    return failures, "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m mmemp.regress --check-project | --update-project-baselines [--store DIR]``."""
    import argparse
    import tempfile

    ap = argparse.ArgumentParser(prog="python -m mmemp.regress",
                                 description="The project's own regression gate on the CI store (ci/scene.toml)")
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check-project", action="store_true", help="compare with ci/baselines (exit 1 on a regression)")
    mode.add_argument("--update-project-baselines", action="store_true",
                      help="re-record ci/baselines (commit them with the reason in the message)")
    ap.add_argument("--store", help="where to generate the CI store (default: a temporary directory)")
    ap.add_argument("--baselines", default=str(PROJECT_BASELINES), help="baselines directory (default ci/baselines)")
    args = ap.parse_args(argv)
    try:
        with tempfile.TemporaryDirectory(prefix="mmemp_ci_") as tmp:
            store = Path(args.store) if args.store else Path(tmp) / "store"
            if store.exists():
                raise MmempError(f"{store}: exists; the gate generates a fresh store (give a new --store)")
            build_project_store(store)
            if args.update_project_baselines:
                for p in record_project_baselines(store, args.baselines):
                    print(f"wrote {p}")
                return 0
            failures, text = check_project(store, args.baselines)
    except MmempError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(text)
    if failures:
        print("project gate failed:\n  " + "\n  ".join(failures), file=sys.stderr)
        return 1
    print("project gate: no regression")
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


if __name__ == "__main__":
    sys.exit(main())
