"""The pipeline report: one markdown page from the results on disk (never recomputed).

Reads ``DATA/points/*/metrics.json`` (every scored points directory: baselines, generator,
refined clouds), each directory's ``points.json`` (and a refinement's ``refine.json``) for what made it,
``DATA/recon/summary.json`` when ``mmemp reconstruct`` ran, the sweep figures, and the simulator's report,
and writes ``REPORT/README.md`` with a table of methods side by side: a row per method named by what it is
(``os-cfar``, ``os-cfar + refine (learned)``), a refinement's marks as columns of the row of the points it
marks, an arrow on each scored column (↑ higher is better, ↓ lower), and the size of the truth scored against.
``simtest report`` writes its own page, ``truth.md``, so the two
share a folder without either overwriting the other.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path


def _f(x, spec=".2f") -> str:
    return "-" if x is None else format(x, spec)


def _names(v) -> list[str]:
    """Store names of a list of store paths (as the checkpoint metadata records them)."""
    return [Path(str(x)).name for x in (v or [])]


def _points_doc(points_dir: Path) -> dict:
    try:
        doc = json.loads((points_dir / "points.json").read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _refine_doc(points_dir: Path) -> dict:
    """``refine.json`` of a refinement's marks directory, else {} (the refined cloud is ``<marks>/refined``)."""
    try:
        doc = json.loads((points_dir / "refine.json").read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _description(doc: dict) -> str:
    p = doc.get("parameters") if isinstance(doc.get("parameters"), dict) else {}
    text = doc.get("description") or p.get("description") or ""
    return " ".join(str(text).split()).replace("|", "/")


def method_name(points_dir: Path) -> str:
    """What made a points directory, from its ``points.json``: ``os-cfar``, ``generator``, ``os-cfar + refine
    (learned)`` for a refined cloud; a method of one's own keeps its own name, a directory without
    ``points.json`` its folder name."""
    doc = _points_doc(points_dir)
    method = str(doc.get("method") or points_dir.name)
    p = doc.get("parameters") if isinstance(doc.get("parameters"), dict) else {}
    if method == "refine":
        source = Path(str(p.get("source_points") or "?"))
        return f"{method_name(source) if source.is_dir() else source.name} + refine ({p.get('rule', '?')})"
    return method


def provenance(points_dir: Path) -> str:
    """How a points directory's method was made: no training, or its label source and training stores
    (from points.json, which carries what the model file says); a method of one's own: its description."""
    doc = _points_doc(points_dir)
    if not doc:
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
        removed = "; the marked points removed" if p.get("removed") else ""
        if not clf:
            return f"{rule}; no training{removed}"
        return (f"{rule}; ghost classifier on exact multipath labels of {', '.join(clf.get('trained_on') or ['?'])}"
                f"; threshold: {clf.get('threshold_method', '?')}{removed}")
    return _description(doc) or f"{method} (points.json gives no description)"


@dataclass
class Row:
    """One row of the page: a scored points directory, and the marks a refinement put on its points."""

    directory: Path
    rel: str
    truth: str
    metrics: dict
    name: str
    marks: dict | None = None      # metrics.json "overall" of a refinement's marks directory of these points
    marks_by: str = ""             # what made the marks: "refine (learned)"
    marks_rel: str = ""            # the marks directory under DATA/points

    @property
    def label(self) -> str:
        text = self.name if self.name == self.rel else f"{self.name} (`{self.rel}`)"
        return text + ("" if self.truth == "radar" else f" ({self.truth} truth)")


def _scored(data: Path) -> list[tuple[Path, str, dict]]:
    """(directory, path under DATA/points, metrics.json) of every scored points directory."""
    out = []
    root = data / "points"
    for m in sorted(root.rglob("metrics*.json")):
        rel = m.parent.relative_to(root)
        if any(part.endswith("_sweep") for part in rel.parts) or m.parent.name.startswith("metrics"):
            continue  # sweep members are summarised by the sweep figures
        try:
            doc = json.loads(m.read_text())
        except ValueError:
            continue
        out.append((m.parent, str(rel), doc))
    return out


def collect_rows(data: Path) -> list[Row]:
    """The page's rows: each scored points directory by what made it, a refinement's marks as columns of the
    row of the points they mark (a marks directory whose input is not scored keeps a row of its own)."""
    scored = _scored(data)
    rows: list[Row] = []
    marks: list[tuple[Path, str, dict]] = []
    for d, rel, doc in scored:
        if _refine_doc(d) and (d / "refined").is_dir():
            marks.append((d, rel, doc))
            continue
        rows.append(Row(d, rel, doc.get("truth", "radar"), doc, method_name(d)))
    for d, rel, doc in marks:
        p = _refine_doc(d).get("parameters") or {}
        by = f"refine ({p.get('rule', '?')})"
        source = Path(str(p.get("source_points") or ""))
        truth = doc.get("truth", "radar")
        target = next((r for r in rows if r.truth == truth and r.marks is None and source.is_dir()
                       and r.directory.resolve() == source.resolve()), None)
        if target is not None:
            target.marks, target.marks_by, target.marks_rel = doc.get("overall") or {}, by, rel
        else:
            rows.append(Row(d, rel, truth, {"overall": {}}, f"marks of {by} on {source.name or '?'}",
                            marks=doc.get("overall") or {}, marks_by=by, marks_rel=rel))
    return rows


def collect_metrics(data: Path) -> list[tuple[str, dict]]:
    """(row label, metrics.json with its "provenance") of every row of the page (see :func:`collect_rows`)."""
    return [(r.label, {**r.metrics, "provenance": provenance(r.directory)}) for r in collect_rows(data)]


COLUMNS = (("pts/frame", ""), ("clutter/frame", "↓"), ("RPCDL %", "↑"), ("Chamfer m", "↓"),
           ("mod. Hausdorff m", "↓"), ("median NN p->t m", "↓"), ("empty frames (no points / no truth)", "↓"),
           ("ghosts %", "↓"), ("noise %", "↓"), ("checked frames", ""), ("ghost precision", "↑"),
           ("ghost recall", "↑"), ("real lost %", "↓"))
"""The table's scored columns and which way is better (↑ higher, ↓ lower; none for a count)."""


def _header() -> list[str]:
    cells = ["points"] + [f"{name} {arrow}".strip() for name, arrow in COLUMNS] + ["how it was made"]
    return ["| " + " | ".join(cells) + " |", "|" + "---|" * len(cells)]


def _row(r: Row) -> str:
    o = r.metrics.get("overall") or {}
    k = r.marks or {}

    def pct(doc: dict, key: str) -> str:
        return _f(100 * doc[key] if doc.get(key) is not None else None, ".1f")

    if not o:
        empty = "-"
    elif "n_empty_pred_frames" in o:
        empty = f"{o['n_empty_pred_frames']} / {o['n_empty_truth_frames']}"
    else:
        empty = "not counted (old metrics.json)"
    made = provenance(r.directory)
    if r.marks is not None and r.marks_rel != r.rel:
        made += f"; marks: {r.marks_by} (`{r.marks_rel}`)"
    cells = [r.label, _f(o.get("points_per_frame"), ".1f"), _f(o.get("clutter_per_frame"), ".1f"),
             _f(o.get("rpcdl_pct"), ".1f"), _f(o.get("chamfer_m")), _f(o.get("modified_hausdorff_m")),
             _f(o.get("median_nn_pred_to_truth_m")), empty, pct(o, "ghost_fraction"), pct(o, "noise_fraction"),
             _f(k.get("n_checked_frames"), "d"), _f(k.get("ghost_precision_checked_frames")),
             _f(k.get("ghost_recall_checked_frames")), pct(k, "real_lost_checked_frames"), made]
    return "| " + " | ".join(cells) + " |"


def _truth_sizes(reader, metrics: dict) -> tuple[float | None, float | None]:
    """(visible truth points per frame after the SNR cut, as scored; truth-cloud points per frame before it)."""
    o = metrics.get("overall") or {}
    visible = o.get("truth_per_frame")
    frames = [int(f["index"]) for f in metrics.get("frames") or [] if "index" in f]
    try:
        total = sum(len(reader.truth_cloud(i, frame="world")["snr_db"]) for i in frames) / len(frames)
    except Exception:  # a report must not fail on a store without path truth
        total = None
    return visible, total


RECON_COLUMNS = (("dyn 3-D cam m", "↓", "dyn_cam_median_m"), ("dyn 3-D world m", "↓", "dyn_median_m"),
                 ("transl. m", "↓", "trans_median_m"), ("objects ok", "↑", None), ("label IoU", "↑", "label_iou_truth"),
                 ("label recall", "↑", "label_recall_truth"), ("moving-cell recall", "↑", "dyn_cell_recall"),
                 ("moving-cell precision", "↑", "dyn_cell_precision"))


def _recon_section(data: Path) -> list[str]:
    """The errors of ``mmemp reconstruct`` against the truth (``DATA/recon/summary.json``), when it ran."""
    path = data / "recon" / "summary.json"
    try:
        ev = json.loads(path.read_text())
        sources = ev["sources"]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    cells = ["source"] + [f"{name} {arrow}" for name, arrow, _ in RECON_COLUMNS]
    lines = ["## Reconstruction against the truth", "",
             f"From `{path.relative_to(data)}` (`mmemp reconstruct`): medians of the 3-D error of features on moving "
             "objects (camera frame, world), of the translation over one camera interval, and the label matrices' "
             "overlap with the cell truth.", "",
             "| " + " | ".join(cells) + " |", "|" + "---|" * len(cells)]
    for name, m in sources.items():
        row = [str(name)]
        for _, _, key in RECON_COLUMNS:
            if key is None:
                row.append(f"{m.get('objects_ok')}/{m.get('objects')}" if m.get("objects") else "-")
            else:
                row.append(_f(m.get(key), ".3f"))
        lines.append("| " + " | ".join(row) + " |")
    return lines + [""]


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
    rows = collect_rows(data)
    if rows:
        first = next((r.metrics for r in rows if r.truth == "radar" and r.metrics.get("overall")), rows[0].metrics)
        visible, total = _truth_sizes(open_sequence(data), first)
        lines += ["## Point clouds against the radar-visible truth", "",
                  f"Truth: the radar-visible cloud, single-bounce first-interaction points whose per-path SNR is at "
                  f"least {_f(first.get('truth_snr_db'))} dB: **{_f(visible, '.1f')} visible truth points per frame** "
                  f"(the figure `mmemp evaluate` scores against), of {_f(total, '.1f')} truth-cloud points per frame "
                  "before the SNR cut.", "",
                  f"delta = {first.get('delta_m')} m (rows marked camera truth: image features lifted with "
                  "the exact depth, as in the paper). ↑: higher is better, ↓: lower is better; pts/frame and checked "
                  "frames are counts with no better direction. CD, MHD, median NN: median over frames, leaving out "
                  "the frames where they are undefined; 'empty frames' counts them (no points / no truth), so a "
                  "method that outputs nothing on hard frames shows it. Clutter, RPCDL, classes: pooled over "
                  "frames. Classes: ghost = RD cell mostly multipath and not noise, noise = cell path energy "
                  "below the noise power. Mark columns (checked frames, ghost precision / recall, real points lost): "
                  "the marks a refinement puts on that row's points, scored on the checked frames (refinement cannot "
                  "check the first F-1 frames of a sequence); its refined cloud, the marked points removed, is a row "
                  "of its own. None for a plain detector.", ""]
        lines += _header()
        lines += [_row(r) for r in rows]
        lines.append("")
    lines += _recon_section(data)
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
