"""The pipeline report: one markdown page from the results on disk (never recomputed).

Reads ``DATA/points/*/metrics.json`` (every scored points directory: baselines, generator,
refined clouds), the sweep figures, and the simulator's report, and writes ``REPORT/README.md``
with a table of methods side by side. ``simtest report`` writes its own page, ``truth.md``, so the two
share a folder without either overwriting the other.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path


def _f(x, spec=".2f") -> str:
    return "-" if x is None else format(x, spec)


def _names(v) -> list[str]:
    """Store names of a list of store paths (as the checkpoint metadata records them)."""
    return [Path(str(x)).name for x in (v or [])]


def provenance(points_dir: Path) -> str:
    """How a points directory's method was made: no training, or its label source and training stores
    (from points.json, which carries what the model file says)."""
    try:
        doc = json.loads((points_dir / "points.json").read_text())
    except (OSError, ValueError):
        return "-"
    p = doc.get("parameters") or {}
    method = doc.get("method", "?")
    if method in ("ca-cfar", "os-cfar"):
        return "CFAR, no training"
    if method == "generator":
        train = _names(p.get("train_stores"))
        return (f"learned; labels: **{p.get('labels', '?')}**; trained on {', '.join(train) or '?'}; threshold: "
                f"{p.get('threshold_source', '?')}")
    if method == "refine":
        clf = p.get("classifier")
        rule = f"rule {p.get('rule')}, alignment {p.get('transforms')}"
        if not clf:
            return f"{rule}; no training"
        return (f"{rule}; ghost classifier on exact multipath labels of {', '.join(clf.get('trained_on') or ['?'])}"
                f"; threshold: {clf.get('threshold_method', '?')}")
    return method


def collect_metrics(data: Path) -> list[tuple[str, dict]]:
    """(points directory name, metrics.json) of every scored points directory under DATA/points."""
    rows = []
    root = data / "points"
    for m in sorted(root.rglob("metrics*.json")):
        rel = m.parent.relative_to(root)
        if any(part.endswith("_sweep") for part in rel.parts) or m.parent.name.startswith("metrics"):
            continue  # sweep members are summarised by the sweep figures
        doc = json.loads(m.read_text())
        truth = doc.get("truth", "radar")
        doc = {**doc, "provenance": provenance(m.parent)}
        rows.append((str(rel) + ("" if truth == "radar" else f" ({truth} truth)"), doc))
    return rows


def _split_note(man: dict) -> list[str]:
    """Where the sequence sits in the frozen split (docs/protocol.md), found by its scene hash."""
    try:
        from mmemp.split import load_split

        split = load_split()
        hits = [q for q in split.all if q.scene_hash == man.get("scene_sha256")]
    except Exception:  # a report of a store must not fail on the split file
        return []
    if not hits:
        return ["Split: this sequence's scene is in no part of the frozen split (not a sequence of the project's "
                "studies).", ""]
    parts = sorted({q.split for q in hits})
    geom = [q for q in split.sequences("train") + split.sequences("validation")
            if q.geometry_hash == hits[0].geometry_hash]
    note = (f"Split: **{', '.join(parts)}** in the frozen split ({', '.join(q.name for q in hits)}). "
            + (f"Its static geometry is also in training/validation drives of other seeds and speeds "
               f"({', '.join(q.name for q in geom)}): a learned row below has seen these streets, not this drive."
               if geom else "Its static geometry is in no training or validation drive."))
    return [note, ""]


def write_summary(data: str | Path, report: str | Path, force: bool = False) -> Path:
    """Write ``report/README.md``; an existing one is refused unless ``force`` (the overwrite policy)."""
    from mmemp.errors import MmempError

    data, report = Path(data), Path(report)
    out = report / "README.md"
    if out.exists() and not force:
        raise MmempError(f"-o {report}: {out} exists; give a new -o, or --force to replace it")
    report.mkdir(parents=True, exist_ok=True)
    from simtest.store import open_sequence

    man = open_sequence(data).manifest  # the checked manifest (digest sidecar), not the raw file
    lines = [f"# {man.get('scene')}: pipeline report", "",
             f"Sequence `{data}`: {man.get('n_frames')} radar frames, seed {man.get('seed')}, "
             f"scene file sha256 `{man.get('scene_sha256', '')[:12]}`.", ""] + _split_note(man)
    if (report / "truth.md").exists() and (report / "rdm_truth.png").exists():
        lines += ["Simulator truth: [truth page](truth.md), [RDM with truth](rdm_truth.png), [preview](preview.png), "
                  "[truth summary](truth_summary.json).", "", "![preview](preview.png)", ""]
    rows = collect_metrics(data)
    if rows:
        first = rows[0][1]
        lines += ["## Point clouds against the radar-visible truth", "",
                  f"delta = {first.get('delta_m')} m; truth = single-bounce points with SNR >= "
                  f"{_f(first.get('truth_snr_db'))} dB (rows marked camera truth: image features lifted with "
                  "the exact depth, as in the paper). CD, MHD, median NN: median over frames, leaving out the "
                  "frames where they are undefined; 'empty frames' counts them (no points / no truth), so a "
                  "method that outputs nothing on hard frames shows it. Clutter, RPCDL, classes: pooled over "
                  "frames. Classes: ghost = RD cell mostly multipath and not noise, noise = cell path energy "
                  "below the noise power. Mark scores (ghost precision / recall, real points lost) are those of "
                  "the checked frames (refinement cannot check the first F-1 frames of a sequence); none for a "
                  "plain detector.", "",
                  "| points | pts/frame | clutter/frame | RPCDL % | Chamfer m | mod. Hausdorff m | median NN p->t m "
                  "| empty frames (no points / no truth) | ghosts % | noise % | checked frames | ghost precision "
                  "| ghost recall | real lost % | how it was made |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, m in rows:
            o = m["overall"]

            def pct(key: str, o: dict = o) -> str:
                return _f(100 * o[key] if o.get(key) is not None else None, ".1f")

            empty = (f"{o['n_empty_pred_frames']} / {o['n_empty_truth_frames']}" if "n_empty_pred_frames" in o
                     else "not counted (old metrics.json)")
            lines.append(f"| {name} | {_f(o.get('points_per_frame'), '.1f')} | {_f(o.get('clutter_per_frame'), '.1f')} "
                         f"| {_f(o.get('rpcdl_pct'), '.1f')} | {_f(o.get('chamfer_m'))} | "
                         f"{_f(o.get('modified_hausdorff_m'))} | {_f(o.get('median_nn_pred_to_truth_m'))} | {empty} | "
                         f"{pct('ghost_fraction')} | {pct('noise_fraction')} | {_f(o.get('n_checked_frames'), 'd')} | "
                         f"{_f(o.get('ghost_precision_checked_frames'))} | {_f(o.get('ghost_recall_checked_frames'))} "
                         f"| {pct('real_lost_checked_frames')} | {m.get('provenance', '-')} |")
        lines.append("")
    figs = sorted((data / "points").glob("*.png"))
    if figs:
        (report / "baselines").mkdir(exist_ok=True)
        lines += ["## Threshold sweeps", ""]
        for f in figs:
            shutil.copy2(f, report / "baselines" / f.name)
            lines += [f"![{f.stem}](baselines/{f.name})", ""]
    if (report / "truth.md").exists():
        lines += ["## Simulator truth summary", "", "See [truth.md](truth.md) (`simtest report`).", ""]
    out.write_text("\n".join(lines) + "\n")
    return out
