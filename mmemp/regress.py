"""A CI regression gate on known ground truth: ``mmemp regress DATA --points P --baseline FILE``.

A pipeline's points directory is scored against the store's exact truth (``mmemp evaluate``) and
its figures are compared with a recorded baseline. The command exits 0 when no figure is worse
than the baseline by more than its tolerance, 1 when one is (listing each), 2 on a user error (no
baseline, a baseline recorded on another sequence). ``--update`` records the current figures as
the new baseline.

The baseline ties itself to the ground truth by two identities of the store
(:mod:`simtest.fingerprint`): the truth digest (SHA-256 over the per-frame digests; the same scene
file and seed give the same bytes on the same platform and build) and the numeric fingerprint
(per-frame path counts, energies and RDM quantiles within tolerances measured across Dr.Jit vector
widths), with the platform the baseline was recorded on. The digest is checked first; where it
differs (another CPU, another library build) the fingerprint decides, and the output says which
identity held. A store whose fingerprint differs is another sequence: refused (exit 2) instead of
passing or failing for the wrong reason.

Figures and their good direction: RPCDL, ghost precision and recall up; Chamfer, modified
Hausdorff, median nearest-neighbour distances, clutter per frame, the ghost share, real points lost
and the number of frames with no points down. Ghost figures use the point classes real / ghost /
noise (:mod:`mmemp.pipeline.truth`); mark scores are those of the checked frames and of all frames
(:mod:`mmemp.pipeline.evaluate`). Default tolerances (a user's baseline): 0.5 percentage points for
RPCDL, 0.02 for shares and ghost scores, 0.01 for real points lost, 2 % of the baseline (at least
1 cm) for distances, 2 % (at least 1 point) for clutter per frame, none for the empty-prediction
frames: a median over frames skips a frame with no points, so one more such frame fails the gate
whatever the medians do. The project's own baselines carry measured tolerances (below).

The project gates itself (``python -m mmemp.regress --check-project``, run by
``tests/test_ci_gate.py``) on two short fixed stores (:data:`PROJECT_CASES`): ``urban_crossing``
(``ci/scene.toml``: the default radar and diffuse model, radar + IMU) with CA-CFAR, OS-CFAR, the
generator and the main job's refinement (``mmemp refine``'s learned rule on the OS-CFAR points: its
marks and its refined cloud, scored apart), and ``lab_cascade`` (``ci/cascade.toml``: the paper's
AWR2243 cascade with its fitted receiver model) with CA-CFAR, OS-CFAR, the generator and the RDM-only
generator on the store exported in mmEMP's released layout (cells scored against the exported truth
labels). Every figure of every method is compared and every one that moved is listed, the store's
included. Method tolerances come from ``ci/baselines/tolerances.json``, measured by
``benchmarks/gate_tolerances.py`` (the figure's spread over scene seeds and its change under another
Dr.Jit vector width). ``--update-project-baselines`` re-records (ci/baselines/README.md) and needs a
CHANGELOG.md entry naming the new store digests.
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mmemp.errors import MmempError

__all__ = ["CELL_FIGURES", "FIGURES", "PROJECT_CASES", "add_commands", "check_identity", "check_project",
           "compare_to_baseline", "main", "project_figures", "record_project_baselines", "store_figures",
           "truth_digest"]

BASELINE_FORMAT = "mmemp-regression-baseline"
BASELINE_VERSION = 3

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
#: the scores of marks only (a refinement's marks directory holds its input's points: their
#: point figures are the input detector's, gated there)
MARK_FIGURES = tuple(k for k in FIGURES if k.startswith(("ghost_precision", "ghost_recall", "real_lost")))
POINT_FIGURES = tuple(k for k in FIGURES if k not in MARK_FIGURES)
#: cell-level scores of marked cells against a frame folder's label matrices (RDM-only generator)
CELL_FIGURES: dict[str, tuple[bool, float, float]] = {
    "cell_precision": (True, 0.01, 0.0),
    "cell_recall": (True, 0.01, 0.0),
    "cell_f1": (True, 0.01, 0.0),
    "cells_marked_per_frame": (False, 1.0, 0.02),
}
_ALL_FIGURES = {**FIGURES, **CELL_FIGURES}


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


def store_identities(data: str | Path, digest: str | None = None) -> dict[str, Any]:
    """Both identities of a store and the platform they were taken on (module docstring), for a baseline."""
    from simtest.fingerprint import fingerprint, platform_info

    return {"truth_digest": digest or truth_digest(data), "fingerprint": fingerprint(data),
            "platform": platform_info()}


def check_identity(doc: dict[str, Any], data: str | Path, digest: str | None = None
                   ) -> tuple[str, list[dict[str, Any]]]:
    """Which identity of ``data`` matches the baseline ``doc``: ``"digest"``, ``"fingerprint"`` or ``"none"``.

    The digest is checked first; the fingerprint (which reads every frame's arrays) only where it differs.

    Args:
        digest: the store's truth digest, where the caller has it already.

    Returns:
        (the identity that held, or "none"; the fingerprint figures that differ, empty unless "none").
    """
    from simtest.fingerprint import compare_fingerprints, fingerprint

    if doc.get("truth_digest") == (digest or truth_digest(data)):
        return "digest", []
    if "fingerprint" not in doc:
        return "none", [{"figure": "fingerprint", "baseline": None, "current": "present", "tolerance": None}]
    rows = compare_fingerprints(doc["fingerprint"], fingerprint(data))
    return ("fingerprint" if not rows else "none"), rows


def describe_identity(which: str, doc: dict[str, Any], digest: str) -> str:
    """One line saying which identity held (``digest``: the store's truth digest) and where the baseline was
    recorded."""
    where = (doc.get("platform") or {}).get("cpu") or "an unrecorded platform"
    if which == "digest":
        return f"identity: truth digest {digest[:12]} (bit-identical store)"
    return (f"identity: numeric fingerprint (truth digest {digest[:12]} differs from the "
            f"baseline's {str(doc.get('truth_digest'))[:12]}, recorded on {where}: another CPU or library build; "
            "every fingerprint figure within its tolerance)")


def _format_fingerprint_rows(rows: list[dict[str, Any]], most: int = 6) -> str:
    def f(x):
        return f"{x:.6g}" if isinstance(x, float) else str(x)

    text = "; ".join(f"{r['figure']} baseline {f(r['baseline'])}, current {f(r['current'])}" for r in rows[:most])
    return text + (f"; and {len(rows) - most} more" if len(rows) > most else "")


def _tolerance(name: str, base: float, overrides: dict[str, float]) -> float:
    if name in overrides:
        return overrides[name]
    _, absolute, relative = _ALL_FIGURES[name]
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
        if name not in _ALL_FIGURES:
            continue
        cur = current.get(name)
        higher_better = _ALL_FIGURES[name][0]
        if base is None or cur is None:
            rows.append({"figure": name, "baseline": base, "current": cur, "tolerance": None,
                         "regressed": (base is None) != (cur is None)})
            continue
        tol = _tolerance(name, float(base), tolerances)
        worse = (float(base) - float(cur)) if higher_better else (float(cur) - float(base))
        rows.append({"figure": name, "baseline": float(base), "current": float(cur), "tolerance": tol,
                     "change": float(cur) - float(base), "regressed": worse > tol,
                     "moved": abs(float(cur) - float(base)) > 1e-9 * max(1.0, abs(float(base)))})
    return rows


def _check_figure_names(path: Path, doc: dict[str, Any]) -> None:
    unknown = sorted(set(doc.get("figures", {})) - set(_ALL_FIGURES))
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


def _read_baseline(path: Path, hint: str) -> dict[str, Any]:
    if not path.exists():
        raise MmempError(f"{path}: no baseline; {hint}")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MmempError(f"{path}: damaged baseline ({type(exc).__name__}: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != BASELINE_FORMAT:
        raise MmempError(f"{path}: not a regression baseline (format "
                         f"{doc.get('format') if isinstance(doc, dict) else None!r})")
    return doc


def _cmd_regress(args) -> int:
    from mmemp.pipeline import evaluate_points

    tolerances = _parse_tolerances(args.tolerance)
    baseline_path = Path(args.baseline)
    digest = truth_digest(args.data)
    doc = None
    if not args.update:  # check the baseline before scoring anything
        doc = _read_baseline(baseline_path, f"record one with `mmemp regress {args.data} --points {args.points} "
                                            f"--baseline {baseline_path} --update`")
        which, rows = check_identity(doc, args.data, digest)
        if which == "none":
            detail = ("the baseline has no fingerprint (recorded before format 3)" if "fingerprint" not in doc
                      else _format_fingerprint_rows(rows))
            raise MmempError(f"{baseline_path}: recorded on another sequence (truth digest {doc['truth_digest'][:12]}, "
                             f"{args.data} has {digest[:12]}; {detail}); regenerate the store from "
                             "the same scene and seed or record a new baseline with --update")
        if not args.quiet:
            print(describe_identity(which, doc, digest))
    metrics = evaluate_points(args.data, args.points, progress=not args.quiet)
    current = {k: metrics.overall.get(k) for k in FIGURES}
    if args.update:
        _write_baseline(baseline_path, store_identities(args.data, digest), metrics.method, current,
                        {"delta_m": metrics.delta_m, "truth_snr_db": metrics.truth_snr_db}, tolerances)
        defined = len([v for v in current.values() if v is not None])
        print(f"wrote {baseline_path}: {len(current)} figures of {args.points}, {defined} of them defined for this "
              f"method (truth digest {digest[:12]}, with its numeric fingerprint)")
        return 0
    if (doc.get("delta_m"), doc.get("truth_snr_db")) != (metrics.delta_m, metrics.truth_snr_db):
        raise MmempError(f"{baseline_path}: recorded with delta {doc.get('delta_m')} m and truth SNR "
                         f"{doc.get('truth_snr_db')} dB, these points were scored with {metrics.delta_m} m and "
                         f"{metrics.truth_snr_db} dB")
    _check_figure_names(baseline_path, doc)
    rows = compare_to_baseline(current, doc["figures"], {**doc.get("tolerances", {}), **tolerances})
    if not args.quiet:
        print(format_rows(rows))
    bad = [r["figure"] for r in rows if r["regressed"]]
    if bad:
        print(f"regression against {baseline_path}: {', '.join(bad)}", file=sys.stderr)
        return 1
    print(f"no regression against {baseline_path} ({len(rows)} figures)")
    return 0


def _write_baseline(path: Path, identity: dict[str, Any], method: str, figures: dict[str, Any],
                    scoring: dict[str, Any], tolerances: dict[str, float], tolerance_source: str | None = None
                    ) -> dict[str, Any]:
    doc = {"format": BASELINE_FORMAT, "format_version": BASELINE_VERSION, "truth_digest": identity["truth_digest"],
           "points_method": method, **scoring, "figures": figures, "tolerances": tolerances}
    if tolerance_source:
        doc["tolerance_source"] = tolerance_source
    doc["fingerprint"] = identity["fingerprint"]
    doc["platform"] = identity["platform"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def format_rows(rows: list[dict[str, Any]], prefix: str = "") -> str:
    """The comparison table of :func:`compare_to_baseline` rows, one line per figure."""
    def f(x):
        return "-" if x is None else f"{x:.4g}"

    def state(r):
        return "REGRESSED" if r["regressed"] else ("moved, within tolerance" if r.get("moved") else "ok")

    width = max((len(r["figure"]) for r in rows), default=0)
    return "\n".join(f"{prefix}{r['figure']:<{width}}  baseline {f(r['baseline']):>8}  current {f(r['current']):>8}  "
                     f"tolerance {f(r['tolerance']):>7}  {state(r)}" for r in rows)


# -- the project's own gate ------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
PROJECT_BASELINES = ROOT / "ci" / "baselines"
STORE_BASELINE_FORMAT = "mmemp-project-store-baseline"
#: truth figures of a CI store; they say what moved when the identity does not hold
STORE_FIGURES = ("truth_per_frame", "paths_per_frame", "multipath_energy_fraction")


@dataclass(frozen=True)
class GateCase:
    """One store of the project gate: its scene file and the shipped methods scored on it."""

    name: str
    scene: Path
    methods: tuple[str, ...]

    def figures(self, method: str) -> tuple[str, ...]:
        if method == "refine-marks":
            return MARK_FIGURES
        if method == "rdm-folder":
            return tuple(CELL_FIGURES)
        return POINT_FIGURES if method == "refine" else tuple(FIGURES)


#: the project gate's stores and methods (module docstring)
PROJECT_CASES: dict[str, GateCase] = {
    "urban_crossing": GateCase("urban_crossing", ROOT / "ci" / "scene.toml",
                               ("ca-cfar", "os-cfar", "generator", "refine-marks", "refine")),
    "lab_cascade": GateCase("lab_cascade", ROOT / "ci" / "cascade.toml",
                            ("ca-cfar", "os-cfar", "generator", "rdm-folder")),
}
METHOD_NOTES = {
    "ca-cfar": "mmemp baseline --method ca-cfar (defaults)",
    "os-cfar": "mmemp baseline --method os-cfar (defaults)",
    "generator": "mmemp enhance (the shipped model for the store's cube)",
    "refine-marks": "mmemp refine on the OS-CFAR points (learned rule, defaults): its marks' scores",
    "refine": "mmemp refine on the OS-CFAR points (learned rule, defaults): the refined cloud",
    "rdm-folder": "mmemp enhance on the store exported in mmEMP's layout (RDM-only model), cells against the "
                  "exported truth labels",
}


def build_project_store(out: str | Path, scene: str | Path | None = None, progress: bool = False,
                        seed: int | None = None, n_frames: int | None = None) -> Path:
    """Simulate a gate scene (default the urban_crossing case's) into ``out``, radar and IMU; the store.

    With the default thread counts the simulator is bit-identical run to run on one machine
    (``tests/test_determinism.py``).
    """
    from simtest.pipeline import generate
    from simtest.scenario import load_scene

    scene = scene or PROJECT_CASES["urban_crossing"].scene
    return Path(generate(load_scene(scene), out, n_frames=n_frames, seed=seed, progress=progress,
                         sensors=("radar", "imu")))


def store_figures(data: str | Path) -> dict[str, Any]:
    """Truth figures of a store: visible truth points per frame (at the preset's ideal-detector SNR),
    paths per frame, and the multipath share of all cell energy."""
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
    return {"n_frames": len(frames),
            "truth_per_frame": n_truth / len(frames) if frames else None,
            "paths_per_frame": n_paths / len(frames) if frames else None,
            "multipath_energy_fraction": e_mp / (e_real + e_mp) if e_real + e_mp > 0 else None}


def _cell_figures(folder: Path, cells: Path) -> dict[str, Any]:
    from mmemp.datasets import open_folder
    from mmemp.datasets.cells import score_cells

    scores = score_cells(open_folder(folder), cells)
    o = scores["overall"]
    return {"cell_precision": o["precision"], "cell_recall": o["recall"], "cell_f1": o["f1"],
            "cells_marked_per_frame": o["marked"] / len(scores["frames"])}


def project_figures(case: GateCase, data: str | Path, work: str | Path | None = None, progress: bool = False,
                    perturb: dict[str, dict[str, Any]] | None = None,
                    scoring: dict[str, dict[str, Any]] | None = None) -> dict[str, dict[str, Any]]:
    """Run the case's shipped methods on its store with every default: method -> figures.

    Args:
        case: the gate case.
        data: its store.
        work: where points and cells are written (default ``DATA/points``; a fresh folder per call).
        perturb: method -> settings that replace a default (the planted regressions of the gate's
            tests: ``{"ca-cfar": {"threshold_db": 10.0}}``, ``{"refine": {"threshold": 0.9}}``,
            ``{"generator": {"model": PATH}}``).
        scoring: filled with method -> how its figures were scored (``delta_m``, ``truth_snr_db``), which its
            baseline records.
    """
    from mmemp.baselines.cfar import CfarKind
    from mmemp.datasets.mmemp_layout import export_mmemp
    from mmemp.models.infer import enhance_folder, enhance_sequence
    from mmemp.pipeline import BaselineConfig, evaluate_points, run_baseline
    from mmemp.refine.run import refine_points

    data = Path(data)
    work = Path(work) if work is not None else data / "points"
    perturb = perturb or {}
    out: dict[str, dict[str, Any]] = {}
    scoring = {} if scoring is None else scoring
    dirs: dict[str, Path] = {}

    def score(method: str, points: Path) -> None:
        metrics = evaluate_points(data, points, progress=progress)
        out[method] = {k: metrics.overall.get(k) for k in case.figures(method)}
        scoring[method] = {"delta_m": metrics.delta_m, "truth_snr_db": metrics.truth_snr_db}

    refines = {"refine", "refine-marks"} & set(case.methods)  # both run on the OS-CFAR points
    for method in ("ca-cfar", "os-cfar"):
        if method in case.methods or (method == "os-cfar" and refines):
            cfg = BaselineConfig(CfarKind(method), **perturb.get(method, {}))
            dirs[method] = run_baseline(data, cfg, work / method, progress=progress).directory
            if method in case.methods:
                score(method, dirs[method])
    if "generator" in case.methods:
        gen = perturb.get("generator", {})
        score("generator", enhance_sequence(data, gen.get("model"), work / "generator", threshold=gen.get("threshold"),
                                            progress=progress).directory)
    if refines:
        marks, _ = refine_points(data, dirs["os-cfar"], work / "os-cfar_learned", **perturb.get("refine", {}))
        if "refine-marks" in case.methods:
            score("refine-marks", marks)
        if "refine" in case.methods:
            score("refine", marks / "refined")
    if "rdm-folder" in case.methods:
        folder = export_mmemp(data, work / "mmemp_layout", labels="truth")
        rdm = perturb.get("rdm-folder", {})
        enhance_folder(folder, rdm.get("model"), work / "rdm_cells", threshold=rdm.get("threshold"),
                       progress=progress)
        out["rdm-folder"] = _cell_figures(folder, work / "rdm_cells")
        scoring["rdm-folder"] = {"delta_m": None, "truth_snr_db": None}
    return out


def _case_dir(baselines: Path, case: GateCase) -> Path:
    return baselines / case.name


def _measured_tolerances(baselines: Path) -> dict[str, Any]:
    path = baselines / "tolerances.json"
    if not path.exists():
        return {}
    return json.loads(path.read_text())


def record_project_baselines(stores: dict[str, Path], baselines: str | Path = PROJECT_BASELINES,
                             progress: bool = False) -> list[Path]:
    """Score the shipped methods on each case's store and write ``baselines/CASE/`` (store.json, METHOD.json).

    Tolerances: those of ``baselines/tolerances.json`` where measured (benchmarks/gate_tolerances.py),
    else the defaults of :data:`FIGURES`.
    """
    baselines = Path(baselines)
    measured = _measured_tolerances(baselines)
    written = []
    for name, data in stores.items():
        case = PROJECT_CASES[name]
        d = _case_dir(baselines, case)
        d.mkdir(parents=True, exist_ok=True)
        identity = store_identities(data)
        store = {"format": STORE_BASELINE_FORMAT, "format_version": 2, "case": name,
                 "scene": str(case.scene.relative_to(ROOT)), "scene_sha256": _sha256(case.scene),
                 "truth_digest": identity["truth_digest"], **store_figures(data),
                 "fingerprint": identity["fingerprint"], "platform": identity["platform"]}
        (d / "store.json").write_text(json.dumps(store, indent=1) + "\n")
        written.append(d / "store.json")
        scoring: dict[str, dict[str, Any]] = {}
        for method, figures in project_figures(case, data, progress=progress, scoring=scoring).items():
            tol = measured.get("cases", {}).get(name, {}).get(method, {})
            _write_baseline(d / f"{method}.json", identity, method, figures, scoring[method],
                            {k: v["tolerance"] for k, v in tol.items()},
                            measured.get("rule") if tol else "the defaults of mmemp.regress.FIGURES")
            written.append(d / f"{method}.json")
    return written


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _read_json(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise MmempError(f"{path}: no baseline; record the project's with `bash scripts/update_baselines.sh`")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MmempError(f"{path}: damaged baseline ({type(exc).__name__})") from None


def check_project(stores: dict[str, Path], baselines: str | Path = PROJECT_BASELINES, progress: bool = False,
                  figures: dict[str, dict[str, dict[str, Any]]] | None = None) -> tuple[list[str], str]:
    """Compare the gate's stores and the shipped methods' figures on them with ``baselines/``.

    Every figure is compared, the store's and every method's, whatever failed before it.

    Args:
        stores: case name -> its freshly simulated store.
        figures: case -> method -> figures already computed on that store (re-scored, not rerun).

    Returns:
        (failures, each "CASE/WHAT: FIGURE baseline B, current C"; the full comparison as text).
    """
    baselines = Path(baselines)
    failures, lines = [], []
    for name, data in stores.items():
        case = PROJECT_CASES[name]
        d = _case_dir(baselines, case)
        store_doc = _read_json(d / "store.json")
        if store_doc.get("format") != STORE_BASELINE_FORMAT or store_doc.get("format_version") != 2:
            raise MmempError(f"{d / 'store.json'}: not a project store baseline of format 2; re-record with "
                             "`bash scripts/update_baselines.sh`")
        if store_doc.get("scene_sha256") != _sha256(case.scene):
            failures.append(f"{name}/store: scene file {case.scene.relative_to(ROOT)} changed since the baseline")
        digest = truth_digest(data)
        which, rows = check_identity(store_doc, data, digest)
        if which == "none":
            lines.append(f"{name} store  identity: neither the truth digest nor the numeric fingerprint holds")
            for r in rows:
                lines.append(f"{name} store  {r['figure']}: baseline {r['baseline']}, current {r['current']}, "
                             f"tolerance {r['tolerance']}  CHANGED")
                failures.append(f"{name}/store: {r['figure']} baseline {r['baseline']}, current {r['current']}")
        else:
            lines.append(f"{name} store  {describe_identity(which, store_doc, digest)}")
        cur_store = store_figures(data)
        for key in ("n_frames", *STORE_FIGURES):
            base, cur = store_doc.get(key), cur_store[key]
            same = base == cur if which == "digest" or not isinstance(cur, float) else (
                base is not None and abs(cur - base) <= 0.01 * abs(base))  # tolerance: tolerances.json notes
            lines.append(f"{name} store  {key}: baseline {base}, current {cur}  {'ok' if same else 'CHANGED'}")
            if not same:
                failures.append(f"{name}/store: {key} baseline {base}, current {cur}")
        got = (figures or {}).get(name) or project_figures(case, data, progress=progress)
        for method in case.methods:
            path = d / f"{method}.json"
            doc = _read_json(path)
            _check_figure_names(path, doc)
            rows = compare_to_baseline(got.get(method, {}), doc["figures"], doc.get("tolerances", {}))
            lines.append(format_rows(rows, prefix=f"{name} {method:<12} "))
            failures += [f"{name}/{method}: {r['figure']} baseline {r['baseline']}, current {r['current']}, "
                         f"tolerance {r['tolerance']}" for r in rows if r["regressed"]]
    return failures, "\n".join(lines)


def build_project_stores(root: str | Path, progress: bool = False) -> dict[str, Path]:
    """Simulate every gate case's store under ``root/CASE``."""
    root = Path(root)
    return {name: build_project_store(root / name, case.scene, progress=progress)
            for name, case in PROJECT_CASES.items()}


def baselines_id(baselines: str | Path = PROJECT_BASELINES) -> str:
    """A short hash of every committed gate figure and store digest under ``baselines/``.

    It changes whenever a re-recording moves a digest or a figure, and ``CHANGELOG.md`` must name
    it (``tests/test_ci_gate.py``): a re-recording without an entry fails the suite. Only the files'
    values enter (never recomputed), so the id is the same on every machine.
    """
    baselines = Path(baselines)
    h = hashlib.sha256()
    for name, case in PROJECT_CASES.items():
        d = _case_dir(baselines, case)
        store = _read_json(d / "store.json")
        h.update(json.dumps([name, store.get("truth_digest"), {k: store.get(k) for k in STORE_FIGURES}],
                            sort_keys=True).encode())
        for method in case.methods:
            h.update(json.dumps([method, _read_json(d / f"{method}.json").get("figures")], sort_keys=True).encode())
    return h.hexdigest()[:12]


def changelog_entry(before: str | Path | None, after: str | Path = PROJECT_BASELINES) -> str:
    """A draft CHANGELOG.md entry: the store digests and every gate figure that moved, before -> after."""
    import datetime

    after = Path(after)
    lines = [f"## {datetime.date.today().isoformat()}: WHY THE FIGURES MOVED (one sentence)", "",
             f"baselines id: {baselines_id(after)}", ""]
    rows = []
    for name, case in PROJECT_CASES.items():
        new = _read_json(_case_dir(after, case) / "store.json")
        old_path = _case_dir(Path(before), case) / "store.json" if before else None
        old = json.loads(old_path.read_text()) if old_path and old_path.exists() else {}
        lines.append(f"- {name} store: truth digest {str(old.get('truth_digest'))[:12]} -> "
                     f"{new['truth_digest'][:12]}")
        for method in case.methods:
            fig_new = _read_json(_case_dir(after, case) / f"{method}.json")["figures"]
            p = _case_dir(Path(before), case) / f"{method}.json" if before else None
            fig_old = json.loads(p.read_text())["figures"] if p and p.exists() else {}
            for k, v in fig_new.items():
                o = fig_old.get(k)
                if o != v:
                    rows.append(f"| {name} | {method} | {k} | {'-' if o is None else f'{o:.4g}'} | "
                                f"{'-' if v is None else f'{v:.4g}'} |")
    if rows:
        lines += ["", "| case | method | figure | before | after |", "|---|---|---|---|---|", *rows]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """``python -m mmemp.regress --check-project | --update-project-baselines [--store DIR]``."""
    import argparse
    import tempfile

    ap = argparse.ArgumentParser(prog="python -m mmemp.regress",
                                 description="The project's own regression gate on its CI stores (ci/*.toml)")
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check-project", action="store_true", help="compare with ci/baselines (exit 1 on a regression)")
    mode.add_argument("--update-project-baselines", action="store_true",
                      help="re-record ci/baselines (add the CHANGELOG.md entry the tests ask for)")
    mode.add_argument("--changelog-entry", metavar="BEFORE_DIR", nargs="?", const="",
                      help="print a draft CHANGELOG.md entry: the figures of BEFORE_DIR (the baselines before a "
                           "re-recording) against --baselines")
    ap.add_argument("--store", help="where to generate the CI stores, one folder per case (default: a temporary "
                                    "directory)")
    ap.add_argument("--baselines", default=str(PROJECT_BASELINES), help="baselines directory (default ci/baselines)")
    args = ap.parse_args(argv)
    if args.changelog_entry is not None:
        try:
            print(changelog_entry(args.changelog_entry or None, args.baselines), end="")
        except MmempError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        return 0
    try:
        with tempfile.TemporaryDirectory(prefix="mmemp_ci_") as tmp:
            root = Path(args.store) if args.store else Path(tmp) / "stores"
            if root.exists():
                raise MmempError(f"{root}: exists; the gate generates fresh stores (give a new --store)")
            stores = build_project_stores(root)
            if args.update_project_baselines:
                for p in record_project_baselines(stores, args.baselines):
                    print(f"wrote {p}")
                return 0
            failures, text = check_project(stores, args.baselines)
    except MmempError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(text)
    if failures:
        print(f"project gate failed ({len(failures)} figures):\n  " + "\n  ".join(failures), file=sys.stderr)
        return 1
    print("project gate: no regression")
    return 0


def add_commands(subparsers) -> None:
    """Register ``regress`` on the ``mmemp`` sub-command parser."""
    p = subparsers.add_parser(
        "regress", help="CI gate: score a points directory and compare it with a recorded baseline",
        description="Scores P against DATA's truth (as mmemp evaluate) and compares the figures with BASELINE. "
                    "The baseline's store is recognised by its truth digest (same platform) or, on another CPU, "
                    "by its numeric fingerprint; the output says which. Exit 0: no figure worse than its "
                    "tolerance; 1: a regression; 2: a user error (including a store of another sequence). "
                    "--update records the current figures.")
    p.add_argument("data", metavar="DATA", help="sequence store (the known ground truth)")
    p.add_argument("--points", required=True, metavar="P", help="the pipeline's points directory")
    p.add_argument("--baseline", required=True, metavar="FILE", help="baseline JSON (written by --update)")
    p.add_argument("--update", action="store_true", help="record the current figures as the baseline")
    p.add_argument("--tolerance", nargs="+", action="extend", metavar="FIGURE=VALUE",
                   help=f"absolute tolerances overriding the defaults; figures: {', '.join(FIGURES)}")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bars, tables or notes: errors, warnings and the closing line only (the verdict, "
                        "and the regressed figures on stderr)")
    p.set_defaults(func=_cmd_regress)


if __name__ == "__main__":
    sys.exit(main())
