"""Generator against CFAR at matched clutter: threshold sweeps of each, read at equal clutter counts.

Every detector has a knob (CFAR: threshold over the noise estimate in dB; generator: decision
threshold on its cell probability). Sweeping it traces RPCDL, Chamfer and modified Hausdorff
against the mean clutter count per frame (points with no truth point within delta = 1 m); the
comparison reads each curve at the same clutter counts by linear interpolation between sweep
points (none outside a sweep's range). Metrics and aggregation are ``mmemp evaluate``'s:
Chamfer and modified Hausdorff are medians over frames, RPCDL is pooled.

``python -m mmemp.models.compare --store S... --model NAME=CKPT... --work DIR --report DIR``
writes ``comparison.json``, ``comparison.md`` and ``rpcdl_vs_clutter.png`` into the report
directory; the points directories stay under the work directory.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mmemp.ablation import PAPER_TABLE_I
from mmemp.data import MOVING_SPEED_MPS

__all__ = ["CFAR_THRESHOLDS_DB", "CLUTTER_LEVELS", "PAPER", "at_clutter", "compare", "write_report"]

#: mean clutter points per frame at which the detectors are compared (the paper's figure reads ~50)
CLUTTER_LEVELS = (25.0, 50.0, 100.0, 200.0)
CFAR_THRESHOLDS_DB = tuple(float(t) for t in range(1, 17))
#: focal loss leaves most target cells between 0.5 and 0.9, so the grid is finest there
PROBABILITY_THRESHOLDS = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.55, 0.6, 0.65, 0.7, 0.72, 0.74, 0.76, 0.78, 0.8, 0.82,
                          0.84, 0.86, 0.88, 0.9, 0.93, 0.96)
METRICS = ("rpcdl_pct", "moving_rpcdl_pct", "chamfer_m", "modified_hausdorff_m", "points_per_frame",
           "multipath_per_frame")

#: what the paper reports (real data; stereo-camera truth; its own RPCDL definition)
PAPER = {
    "figure_rpcdl": "at about 50 clutter points mmEMP's cloud is more than twice as dense as OS-/CA-CFAR's",
    "median_chamfer_m": {"mmEMP": 0.38, "Cheng et al.": 0.50},
    "median_modified_hausdorff_m": {"mmEMP": 0.30, "Cheng et al.": 0.34},
    "ablation": PAPER_TABLE_I,  # Table I: (labels, point refinement) -> RPCDL, Chamfer, mod. Hausdorff
}


def at_clutter(rows: Sequence[dict[str, Any]], level: float, keys: Sequence[str] = METRICS) -> dict[str, Any] | None:
    """Sweep figures interpolated linearly at ``level`` clutter points per frame (None outside the sweep).

    Args:
        rows: sweep rows with ``clutter_per_frame`` and the ``keys`` (e.g. ``SweepResult.rows``).
        level: mean clutter points per frame.
        keys: figures to interpolate.

    Returns:
        dict of the keys plus ``clutter_per_frame`` and the knob ``threshold`` (interpolated too).
    """
    pts = sorted((r for r in rows if r.get("clutter_per_frame") is not None), key=lambda r: r["clutter_per_frame"])
    c = np.array([r["clutter_per_frame"] for r in pts], dtype=float)
    if len(c) == 0 or level < c[0] or level > c[-1]:
        return None
    k = int(np.searchsorted(c, level, side="left"))
    if c[k] == level or k == 0:
        lo = hi = pts[k]
        w = 0.0
    else:
        lo, hi = pts[k - 1], pts[k]
        w = (level - c[k - 1]) / (c[k] - c[k - 1])
    out: dict[str, Any] = {"clutter_per_frame": float(level)}
    for key in (*keys, "threshold_db"):
        a, b = lo.get(key), hi.get(key)
        out["threshold" if key == "threshold_db" else key] = None if a is None or b is None else (1 - w) * a + w * b
    return out


def moving_coverage(store: str | Path, sweep_dir: str | Path, rows: Sequence[dict[str, Any]],
                    truth_snr_db: float) -> list[float | None]:
    """RPCDL restricted to truth points on moving objects, for each row of a sweep.

    Reads the per-frame ``metrics/NNNNNN.npz`` that evaluation left in each row's points directory
    (their ``nn_truth_to_pred_m`` is in the order of the visible truth cloud). An object moves in
    a frame when its truth speed exceeds :data:`MOVING_SPEED_MPS`. This is where the dynamic VI
    reconstruction should matter: the conventional one misplaces exactly these points.

    Returns:
        per row, 100 x covered / moving truth points pooled over frames (None when none moves).
    """
    from mmemp.metrics import GeometryResult
    from mmemp.pipeline import visible_truth
    from simtest.store import open_sequence

    reader = open_sequence(store)
    speed = np.linalg.norm(np.asarray(reader.truth("radar").v_world_object), axis=-1)  # [frames, objects]
    moving = {}
    for i in reader.complete_frames():
        oid = visible_truth(reader, i, truth_snr_db)["object_id"]
        ids = np.flatnonzero(speed[i] > MOVING_SPEED_MPS)
        moving[i] = np.isin(oid, ids)
    out: list[float | None] = []
    for r in rows:
        sub = Path(sweep_dir) / r["points_dir"] / "metrics"
        covered = total = 0
        for i, m in moving.items():
            if not m.any():
                continue
            g = GeometryResult.load(sub, stem=f"{i:06d}")
            covered += int((g.nn_truth_to_pred_m[m] <= g.delta_m).sum())
            total += int(m.sum())
        out.append(100.0 * covered / total if total else None)
    return out


def label_oracle(store: str | Path, out_dir: str | Path, progress: bool = True) -> dict[str, Any]:
    """Points of every ``truth``-labelled cell (what a perfect generator would mark), scored.

    Returns:
        the ``overall`` figures of ``mmemp evaluate`` for that points directory.
    """
    from mmemp.labels import truth_label
    from mmemp.pipeline import evaluate_points
    from mmemp.pipeline.baseline import BaselineConfig, Detector, frame_power
    from mmemp.pipeline.points import PointsWriter, progress_bar
    from simtest.store import open_sequence

    reader = open_sequence(store)
    det = Detector(reader.preset, BaselineConfig())
    writer = PointsWriter(out_dir, "truth-label-cells", {"cells": "mmemp.labels.truth_label of the cell truth"},
                          reader)
    frames = reader.complete_frames()
    for i in progress_bar(frames, len(frames), "label oracle", progress):
        cells = reader.cells(i)
        _, noise_w = frame_power(reader, i)
        writer.add(i, det.points(reader.rd_cube(i), truth_label(cells, reader.preset), noise_w, cells),
                   reader.time_s(i))
    writer.close()
    return evaluate_points(store, out_dir, progress=progress).overall


def compare(stores: Sequence[str | Path], models: dict[str, str | Path], work: str | Path, *,
            cfar_thresholds_db: Sequence[float] = CFAR_THRESHOLDS_DB,
            probability_thresholds: Sequence[float] = PROBABILITY_THRESHOLDS,
            levels: Sequence[float] = CLUTTER_LEVELS, reuse: bool = True,
            progress: bool = True) -> dict[str, Any]:
    """Sweep CA-CFAR, OS-CFAR and each generator on each store; read all at the clutter levels.

    Args:
        stores: held-out sequence stores.
        models: generator name -> checkpoint.
        work: directory for the sweeps' points directories (``work/<store name>/<method>_sweep``).
        cfar_thresholds_db, probability_thresholds: the knobs swept.
        levels: clutter points per frame to compare at.
        reuse: keep a finished sweep found in ``work`` (same thresholds; for a generator, the same
            checkpoint path, not modified since).
        progress: progress bars.

    Returns:
        JSON-ready dict: per store, per method, the sweep rows and the figures at each level.
    """
    from mmemp.models.infer import sweep_sequence
    from mmemp.pipeline import SweepResult, run_sweep

    def cached(directory: Path, thresholds: Sequence[float], ckpt: str | Path | None = None) -> SweepResult | None:
        """A finished sweep of the same thresholds (and the same, unchanged checkpoint) in ``directory``."""
        try:
            sweep = SweepResult.load(directory)
        except Exception:
            return None
        if sorted(float(r["threshold_db"]) for r in sweep.rows) != sorted(map(float, thresholds)):
            return None
        if ckpt is not None and (sweep.parameters.get("model") != str(ckpt)
                                 or Path(ckpt).stat().st_mtime > (directory / "sweep.json").stat().st_mtime):
            return None
        return sweep

    doc: dict[str, Any] = {"levels": list(levels), "stores": {}}
    for store in map(Path, stores):
        out = Path(work) / store.name
        sweeps = {}
        for kind in ("ca-cfar", "os-cfar"):
            sweeps[kind] = (cached(out / f"{kind}_sweep", cfar_thresholds_db) if reuse else None) or run_sweep(
                store, kind, cfar_thresholds_db, out / f"{kind}_sweep", progress=progress)
        for name, ckpt in models.items():
            sweeps[name] = (cached(out / f"{name}_sweep", probability_thresholds, ckpt) if reuse else None) or \
                sweep_sequence(store, ckpt, probability_thresholds, out / f"{name}_sweep", progress=progress)
        entry = {}
        for name, sweep in sweeps.items():
            moving = moving_coverage(store, out / f"{name}_sweep", sweep.rows, sweep.truth_snr_db)
            for r, mv in zip(sweep.rows, moving):
                r["moving_rpcdl_pct"] = mv
            rows = [{k: r.get(k) for k in ("threshold_db", "clutter_per_frame", *METRICS)} for r in sweep.rows]
            entry[name] = {"rows": rows, "at": {f"{lv:g}": at_clutter(sweep.rows, lv) for lv in levels},
                           "truth_per_frame": sweep.rows[0].get("truth_per_frame") if sweep.rows else None}
        doc["stores"][store.name] = entry
        doc.setdefault("label_oracle", {})[store.name] = {
            k: v for k, v in label_oracle(store, out / "truth-label-cells", progress).items()
            if k in ("clutter_per_frame", "points_per_frame", "truth_per_frame", *METRICS)}
    return doc


def _cell(x: float | None, spec: str) -> str:
    return "–" if x is None else format(x, spec)


def write_report(doc: dict[str, Any], report: str | Path, notes: str = "") -> list[Path]:
    """``comparison.json``, ``comparison.md`` and ``rpcdl_vs_clutter.png`` of a :func:`compare` result."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    report = Path(report)
    report.mkdir(parents=True, exist_ok=True)
    (report / "comparison.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    stores = list(doc["stores"])
    fig, axes = plt.subplots(2, len(stores), figsize=(5.2 * len(stores), 7.5), squeeze=False)
    for col, name in enumerate(stores):
        for method, entry in doc["stores"][name].items():
            rows = sorted(entry["rows"], key=lambda r: r["clutter_per_frame"])
            c = [r["clutter_per_frame"] for r in rows]
            style = "--" if "cfar" in method else "-"
            axes[0, col].plot(c, [r["rpcdl_pct"] for r in rows], style, marker=".", label=method)
            axes[1, col].plot(c, [r["chamfer_m"] for r in rows], style, marker=".", label=f"{method} CD")
        axes[0, col].set_title(name)
        axes[0, col].set_ylabel("RPCDL [%]")
        axes[1, col].set_ylabel("median Chamfer [m]")
        for ax in axes[:, col]:
            ax.set_xscale("log")
            ax.set_xlabel("clutter points per frame")
            ax.axvline(50, color="grey", lw=0.8, ls=":")
            ax.grid(alpha=0.3, which="both")
        axes[0, col].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(report / "rpcdl_vs_clutter.png", dpi=110)
    plt.close(fig)

    lines = ["# Generator vs CFAR at matched clutter", "", notes, "",
             "Each method's knob is swept (CFAR threshold 1-16 dB; generator probability 0.05-0.96) and its curve "
             "read at equal mean clutter points per frame (linear interpolation; '–' outside its sweep). "
             "RPCDL pooled over frames; Chamfer (CD) and modified Hausdorff (MHD) medians over frames; "
             "truth: radar-visible single-bounce points, delta 1 m. 'RPCDL moving': the same restricted to truth "
             "points on objects moving faster than 0.2 m/s in that frame (urban_crossing: the crossing car and the "
             "pedestrian; street_canyon: the approaching car).",
             ""]
    for name in stores:
        entry = doc["stores"][name]
        n_truth = next((e["truth_per_frame"] for e in entry.values() if e.get("truth_per_frame") is not None), None)
        lines += [f"## {name} ({_cell(n_truth, '.0f')} truth points per frame)", "",
                  "| clutter/frame | method | threshold | points/frame | RPCDL % | RPCDL moving % | CD m | MHD m "
                  "| multipath/frame |",
                  "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
        for lv in doc["levels"]:
            for method, e in entry.items():
                a = e["at"][f"{lv:g}"]
                if a is None:
                    lines.append(f"| {lv:g} | {method} | – | – | – | – | – | – | – |")
                    continue
                unit = " dB" if "cfar" in method else ""
                lines.append(f"| {lv:g} | {method} | {_cell(a['threshold'], '.2f')}{unit} | "
                             f"{_cell(a['points_per_frame'], '.0f')} | {_cell(a['rpcdl_pct'], '.1f')} | "
                             f"{_cell(a['moving_rpcdl_pct'], '.1f')} | "
                             f"{_cell(a['chamfer_m'], '.3f')} | {_cell(a['modified_hausdorff_m'], '.3f')} | "
                             f"{_cell(a['multipath_per_frame'], '.1f')} |")
        o = doc.get("label_oracle", {}).get(name)
        if o is not None:
            lines += ["", f"Reference, every `truth`-labelled cell beamformed (a perfect generator): "
                          f"{_cell(o['points_per_frame'], '.0f')} points and {_cell(o['clutter_per_frame'], '.0f')} "
                          f"clutter per frame, RPCDL {_cell(o['rpcdl_pct'], '.1f')} %, CD "
                          f"{_cell(o['chamfer_m'], '.3f')} m, MHD {_cell(o['modified_hausdorff_m'], '.3f')} m."]
        lines.append("")
    lines += ["## The paper's figures (real data, stereo-camera truth, the original RPCDL)", "",
              f"- {PAPER['figure_rpcdl']}",
              "- median Chamfer / modified Hausdorff: mmEMP 0.38 m / 0.30 m, Cheng et al. 0.50 m / 0.34 m",
              "- Table I (no refinement): conventional VI labels RPCDL 59.07, CD 0.342 m, MHD 0.387 m; "
              "DVIR labels 74.39, 0.233 m, 0.286 m", ""]
    (report / "comparison.md").write_text("\n".join(lines))
    return [report / "comparison.json", report / "comparison.md", report / "rpcdl_vs_clutter.png"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", nargs="+", required=True, help="held-out sequence stores")
    ap.add_argument("--model", nargs="+", required=True, metavar="NAME=CKPT", help="generators to compare")
    ap.add_argument("--work", required=True, help="directory for the sweeps' points directories")
    ap.add_argument("--report", required=True, help="report directory")
    ap.add_argument("--notes", default="", help="a paragraph placed at the top of comparison.md")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    models = dict(m.split("=", 1) for m in args.model)
    doc = compare(args.store, models, args.work, progress=not args.quiet)
    for path in write_report(doc, args.report, args.notes):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
