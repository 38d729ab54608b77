"""Generator against CFAR at matched clutter: threshold sweeps of each, read at equal clutter counts.

Every detector has a knob (CFAR: threshold over the noise estimate in dB; generator: decision
threshold on its cell probability). Sweeping it traces RPCDL, Chamfer and modified Hausdorff
against the mean clutter count per frame (points with no truth point within delta = 1 m); the
comparison reads each curve at the same clutter counts by linear interpolation between sweep
points (none outside a sweep's range). Metrics and aggregation are ``mmemp evaluate``'s:
Chamfer and modified Hausdorff are medians over frames, RPCDL is pooled.

``mmemp study reports/generator/study.toml`` writes the scene variants that are missing
(:func:`scene_variants`), simulates the split's generator sequences (radar + IMU), trains one
generator per ``[models.NAME]`` table and seed (reused when unchanged), and writes
``comparison.json``, ``comparison.md``, ``rpcdl_vs_clutter.png`` and ``README.md`` into the report
directory; the points directories stay under ``DATA/work``. Reading every curve at equal
clutter sets each threshold *on the scored sequence*: a comparison of curves, not an operating
point a deployment could use.

The fixed operating points (:func:`fixed_operating_point`): each generator at
its checkpoint's own threshold (chosen on validation by training), CA-/OS-CFAR at their default
false-alarm probability, nothing read off the scored sequence. A model table's ``group``
(training seeds of one recipe) pools its members into mean and standard deviation; test stores
of geometry unseen in training (the split's ``unseen``) are marked.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mmemp.studies.common import PAPER_TABLE_I, moving_coverage
from mmemp.studies.recipe import PROJECT_ROOT

__all__ = ["CFAR_THRESHOLDS_DB", "CLUTTER_LEVELS", "FIXED_METRICS", "PAPER", "at_clutter", "compare",
           "fixed_operating_point", "group_stats", "write_report"]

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
            checkpoint path, not modified since) and the label oracle's figures.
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
        saved = out / "truth-label-cells" / "oracle.json"
        if reuse and saved.is_file():
            oracle = json.loads(saved.read_text())
        else:
            oracle = {k: v for k, v in label_oracle(store, out / "truth-label-cells", progress).items()
                      if k in ("clutter_per_frame", "points_per_frame", "truth_per_frame", *METRICS)}
            saved.write_text(json.dumps(oracle, indent=1) + "\n")
        doc.setdefault("label_oracle", {})[store.name] = oracle
    return doc


#: figures of the fixed operating points (``mmemp evaluate``'s ``overall`` plus moving-object RPCDL)
FIXED_METRICS = ("rpcdl_pct", "chamfer_m", "modified_hausdorff_m", "moving_rpcdl_pct", "clutter_per_frame",
                 "points_per_frame", "ghost_fraction", "multipath_per_frame", "n_empty_pred_frames")


def fixed_operating_point(stores: Sequence[str | Path], models: dict[str, str | Path], work: str | Path, *,
                          reuse: bool = True, progress: bool = True) -> dict[str, Any]:
    """Every method at an operating point fixed before the scored sequence is seen.

    CA-/OS-CFAR at the default false-alarm probability (:class:`mmemp.pipeline.baseline.BaselineConfig`),
    each generator at its checkpoint's threshold (chosen on the validation sequences by training:
    best F1 of the validation cells). Points go to ``work/<store name>/<method>_fixed``, the
    figures to its ``fixed.json``; ``reuse`` keeps one found there (for a generator: the same
    checkpoint path, not modified since).

    Returns:
        JSON-ready ``{store: {method: {"threshold", **FIXED_METRICS}}}``; ``threshold`` is the
        probability for a generator, the CFAR threshold over the noise estimate [dB] for CFAR.
    """
    from mmemp.models.checkpoint import load_generator
    from mmemp.models.infer import sweep_sequence
    from mmemp.pipeline import evaluate_points, run_baseline
    from mmemp.pipeline.baseline import BaselineConfig, CfarKind

    out: dict[str, Any] = {}
    for store in map(Path, stores):
        base = Path(work) / store.name
        entry: dict[str, Any] = {}
        for name in ("ca-cfar", "os-cfar", *models):
            pdir = base / f"{name}_fixed"
            ckpt = models.get(name)
            saved = pdir / "fixed.json"
            if reuse and saved.is_file():
                doc = json.loads(saved.read_text())
                if ckpt is None or (doc.get("model") == str(ckpt)
                                    and Path(ckpt).stat().st_mtime <= saved.stat().st_mtime):
                    entry[name] = doc["figures"]
                    continue
            if ckpt is None:
                pts = run_baseline(store, BaselineConfig(CfarKind(name)), pdir, progress=progress)
                m = evaluate_points(store, pdir, progress=progress)
                row, snr = {"points_dir": pdir.name, **m.overall}, m.truth_snr_db
                thr = pts.doc.get("parameters", {}).get("factor_db")  # the threshold Pfa set [dB]
                row["moving_rpcdl_pct"] = moving_coverage(store, base, [row], snr)[0]
            else:
                thr = load_generator(ckpt, "cpu").threshold
                sweep = sweep_sequence(store, ckpt, [thr], pdir, progress=progress)
                row = sweep.rows[0]
                row["moving_rpcdl_pct"] = moving_coverage(store, pdir, [row], sweep.truth_snr_db)[0]
            entry[name] = {"threshold": thr, **{k: row.get(k) for k in FIXED_METRICS}}
            saved.write_text(json.dumps({"model": None if ckpt is None else str(ckpt), "figures": entry[name]},
                                        indent=1) + "\n")
        out[store.name] = entry
    return out


def group_stats(fixed: dict[str, Any], groups: dict[str, Sequence[str]]) -> dict[str, Any]:
    """Mean and sample standard deviation (ddof 1) over each group's members, per store and metric.

    A method in no group is its own group of one (``std`` None). Returns
    ``{store: {method: {metric: {"mean", "std", "n"}}}}``.
    """
    grouped = set(m for ms in groups.values() for m in ms)
    out: dict[str, Any] = {}
    for store, entry in fixed.items():
        rows: dict[str, Any] = {}
        first = {ms[0]: g for g, ms in groups.items()}  # a group takes its first member's place
        plan = [(m, [m]) if m not in grouped else (first[m], list(groups[first[m]])) for m in entry
                if m not in grouped or m in first]
        for name, members in plan:
            stats = {}
            for key in ("threshold", *FIXED_METRICS):
                vals = [entry[m][key] for m in members if entry[m].get(key) is not None]
                if not vals:
                    stats[key] = {"mean": None, "std": None, "n": 0}
                    continue
                a = np.asarray(vals, dtype=float)
                stats[key] = {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if len(a) > 1 else None,
                              "n": len(a)}
            rows[name] = stats
        out[store] = rows
    return out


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
             "points on objects moving faster than 0.2 m/s in that frame (the scene's cars, pedestrians and other "
             "movers).",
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
    lines = lines[:4] + _fixed_lines(doc) + ["## Matched clutter: thresholds set on the scored sequence (a curve "
                                             "comparison, oracle-like, not a deployable operating point)", ""] \
        + lines[4:]
    (report / "comparison.md").write_text("\n".join(lines))
    return [report / "comparison.json", report / "comparison.md", report / "rpcdl_vs_clutter.png"]


def _fixed_lines(doc: dict[str, Any]) -> list[str]:
    """comparison.md section of the fixed operating points (``doc["frozen"]``)."""
    fz = doc.get("frozen")
    if not fz:
        return []

    def ms(stat: dict[str, Any], spec: str) -> str:
        if stat["mean"] is None:
            return "–"
        return format(stat["mean"], spec) + ("" if stat["std"] is None else " ± " + format(stat["std"], spec))

    lines = ["## Fixed operating points (nothing set on the scored sequence)", "",
             f"Split `{fz.get('split')}`. CA-/OS-CFAR at their default false-alarm probability; each generator at "
             "its checkpoint's threshold (chosen on the validation sequences by training, best cell F1). "
             + "".join(f"`{g}`: mean ± sample std over {', '.join(ms_)}. " for g, ms_ in fz.get("groups", {}).items())
             + "One run: no ±. 'ghost %': share of the points that are multipath ghosts (not noise); 'empty "
             "frames': frames without a point.", ""]
    for store, entry in fz["fixed_operating_point"].items():
        geo = (fz.get("geometry") or {}).get(store)
        if geo:
            shared = geo["same_static_world"] or geo["same_family"]
            tag = (" — geometry unseen" if geo["category"] == "unseen" else
                   f" — seen geometry (family `{geo['family']}`; static world of {', '.join(shared[:4])}"
                   f"{' ...' if len(shared) > 4 else ''})")
        else:
            tag = " — geometry unseen in training" if store in fz.get("unseen", []) else ""
        lines += [f"### {store}{tag}", "",
                  "| method | threshold | points/frame | clutter/frame | RPCDL % | RPCDL moving % | CD m | MHD m "
                  "| ghost % | empty frames |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for method, st in entry.items():
            g = st["ghost_fraction"]
            ghost = {k: (None if v is None else 100.0 * v) if k != "n" else v for k, v in g.items()}
            unit = " dB" if "cfar" in method else ""
            lines.append(f"| {method} | {ms(st['threshold'], '.2f')}{unit} | {ms(st['points_per_frame'], '.0f')} | "
                         f"{ms(st['clutter_per_frame'], '.0f')} | {ms(st['rpcdl_pct'], '.1f')} | "
                         f"{ms(st['moving_rpcdl_pct'], '.1f')} | {ms(st['chamfer_m'], '.3f')} | "
                         f"{ms(st['modified_hausdorff_m'], '.3f')} | {ms(ghost, '.1f')} | "
                         f"{ms(st['n_empty_pred_frames'], '.1f')} |")
        lines.append("")
    return lines


# -- the study: scene variants, stores, training, comparison -------------------------------------------------

#: recipe keys the study reads (docs/studies.md)
RECIPE_KEYS = ("data.train", "data.validation", "data.test", "data.frames", "models.*", "compare.shipped",
               "compare.notes")
SCENES_DIR = PROJECT_ROOT / "reports" / "generator" / "scenes"
N_VARIANTS = 4
VARIANT_SEED = 20240601


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(round(v, 3))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def dumps(doc: dict, header: str) -> str:
    """A minimal TOML writer for scene files: tables, arrays of tables, inline tables."""
    lines = [f"# {line}" for line in header.splitlines()] + [""]

    def table(name: str, body: dict, array: bool = False) -> None:
        plain = {k: v for k, v in body.items() if not isinstance(v, dict) or k == "config"}
        lines.append(f"[[{name}]]" if array else f"[{name}]")
        lines.extend(f"{k} = {_value(v)}" for k, v in plain.items())
        lines.append("")
        for k, v in body.items():
            if isinstance(v, dict) and k != "config":
                table(f"{name}.{k}", v)

    for key, value in doc.items():
        if isinstance(value, dict):
            table(key, value)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            for item in value:
                table(key, item, array=True)
    return "\n".join(lines)


def _shift(obj: dict, rng: np.random.Generator, dx: float, dy: float) -> None:
    p = obj["position_m"]
    obj["position_m"] = [p[0] + float(rng.uniform(-dx, dx)), p[1] + float(rng.uniform(-dy, dy)), p[2]]


def street_canyon_variant(base: dict, rng: np.random.Generator) -> dict:
    doc = copy.deepcopy(base)
    half_width = float(rng.uniform(6.5, 8.5))
    for o in doc["objects"]:
        name = o["name"]
        if name == "facade_left":
            o["position_m"][1] = half_width + float(rng.uniform(-0.5, 0.5))
        elif name == "facade_right":
            o["position_m"][1] = -half_width + float(rng.uniform(-0.5, 0.5))
        elif name.startswith("parked_car"):
            _shift(o, rng, 5.0, 0.5)
        elif name.startswith("pole"):
            _shift(o, rng, 6.0, 0.5)
        elif name == "moving_car":
            _shift(o, rng, 8.0, 1.2)
            o["velocity_mps"] = [float(rng.uniform(-13.0, -4.0)), 0.0, 0.0]
    return doc


def urban_crossing_variant(base: dict, rng: np.random.Generator) -> dict:
    doc = copy.deepcopy(base)
    doc["ego"]["speeds_mps"] = [float(s * rng.uniform(0.7, 1.3)) for s in doc["ego"]["speeds_mps"]]
    for o in doc["objects"]:
        name = o["name"]
        if name.startswith("building"):
            _shift(o, rng, 6.0, 2.0)
        elif name == "parked_car":
            _shift(o, rng, 6.0, 1.0)
        elif name == "pole":
            _shift(o, rng, 6.0, 1.0)
    for a in doc.get("actors", []):
        dx = float(rng.uniform(-8.0, 8.0))
        a["waypoints_xy_m"] = [[x + dx, y] for x, y in a["waypoints_xy_m"]]
        a["speeds_mps"] = float(a["speeds_mps"] * rng.uniform(0.7, 1.3))
    return doc


def scene_variants() -> dict[str, str]:
    """The generator study's scene variants: file name -> TOML text (objects, actors and walls moved from the
    shipped ``street_canyon`` and ``urban_crossing``; one seeded draw, so the same text on every machine).

    Training and validation sequences of the split come from these variants; the held-out test sequences
    are the shipped scenes themselves, with seeds no training run uses, so the test geometry is never seen
    in training.
    """
    import tomllib

    rng = np.random.default_rng(VARIANT_SEED)
    makers = {"street_canyon": street_canyon_variant, "urban_crossing": urban_crossing_variant}
    out = {}
    for scene, make in makers.items():
        base = tomllib.loads((PROJECT_ROOT / "scenes" / f"{scene}.toml").read_text())
        for k in range(N_VARIANTS):
            doc = make(base, rng)
            doc["scene"]["name"] = f"{scene}_v{k}"
            doc["scene"]["description"] = f"{base['scene']['description']} (variant {k}: objects moved)"
            # the header keeps the name of the script that first wrote the files: their bytes are frozen (the
            # split's scene hashes are the hashes of these bytes)
            out[f"{scene}_v{k}.toml"] = dumps(doc, f"Variant {k} of scenes/{scene}.toml for the generator study; "
                                                   "written by reports/generator/make_scenes.py.")
    return out


def ensure_scenes(directory: Path = SCENES_DIR) -> list[Path]:
    """Write the scene variants that are missing from ``directory`` (the split names them; existing files are
    frozen and never rewritten). Returns the files written."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in scene_variants().items():
        if not (directory / name).is_file():
            (directory / name).write_text(text)
            written.append(directory / name)
    return written


def run(recipe) -> dict[str, Any]:
    """Scene variants, radar + IMU stores of the split's generator sequences, one generator per recipe model and
    seed, then the matched-clutter curves and the fixed operating points on the test stores."""
    from mmemp.split import load_split
    from mmemp.studies.common import generator_run, log, split_stores

    ensure_scenes()
    split = load_split(recipe.split)
    parts = {p: recipe.get(f"data.{p}", [s.name for s in split.sequences(p, "generator")], list)
             for p in ("train", "validation", "test")}
    stores = split_stores(recipe, [n for ns in parts.values() for n in ns], sensors=("radar", "imu"),
                          frames=recipe.get("data.frames", None, int))
    train, val = [stores[n] for n in parts["train"]], [stores[n] for n in parts["validation"]]
    models: dict[str, str] = {}
    groups: dict[str, list[str]] = {}
    seeds_used: list[int] = []
    for name, table in recipe.require("models", dict).items():
        if not isinstance(table, dict):
            raise recipe.fail(f"models.{name}", "expected a table of training settings")
        over = dict(table)
        seeds = over.pop("seeds", list(recipe.seeds))
        group = over.pop("group", None)
        for seed in seeds:
            key = f"{name}-s{seed}"
            models[key] = str(generator_run(recipe, key, over, seed, train, val, key=f"models.{name}"))
            if group:
                groups.setdefault(group, []).append(key)
                seeds_used.append(seed)
    shipped = recipe.get("compare.shipped", None, Path)
    if shipped is not None:
        models["shipped"] = str(shipped)
    test = [stores[n] for n in parts["test"]]
    work = recipe.data_dir / "work"
    log(recipe, f"sweeps and fixed operating points on {len(test)} test stores")
    doc = compare(test, models, work, progress=False)
    runs = fixed_operating_point(test, models, work, progress=False)
    doc["frozen"] = {"split": split.name, "seeds": sorted(set(seeds_used)), "groups": groups,
                     "unseen": [stores[n].name for n in parts["test"] if split.get(n).unseen], "runs": runs,
                     "fixed_operating_point": group_stats(runs, groups)}
    doc["models"] = {k: recipe.display(v) for k, v in models.items()}
    from mmemp.studies.common import provenance

    doc["provenance"] = provenance(sorted(set(seeds_used)), {s.name: s for s in test})
    return rejudge(doc, metric_table(doc))


RESULTS_FILE = "comparison.json"
#: the figures of a fixed operating point that go into the metric table, and whether higher is better
TABLE_FIGS = {"rpcdl_pct": True, "moving_rpcdl_pct": True, "chamfer_m": False, "modified_hausdorff_m": False,
              "clutter_per_frame": False, "ghost_fraction": False}
#: the claims: the group's generator against each CFAR, on these figures
CLAIM_FIGS = ("rpcdl_pct", "chamfer_m")


def _method_of(name: str, groups: dict[str, list[str]]) -> tuple[str, int]:
    """(method, seed) of a fixed-operating-point run: a group's member is the group at its seed (``NAME-sS``), a CFAR
    or a single checkpoint is its own method with seed -1."""
    for g, members in groups.items():
        if name in members:
            _, _, sd = name.rpartition("-s")
            return g, int(sd) if sd.isdigit() else members.index(name)
    return name, -1


def metric_table(results: dict[str, Any]):
    """The long table of the fixed operating points: drive = test store, method = CFAR kind, generator group
    (seeds its members) or single checkpoint, one drive-level row (frame -1) per (drive, method, seed); the frozen
    runs keep no per-frame figures."""
    from mmemp.stats import long_table

    fz = results["frozen"]
    cols: dict[str, list] = {"drive": [], "frame": [], "seed": [], "method": [], **{f: [] for f in TABLE_FIGS}}
    for store, entry in fz["runs"].items():
        for name, figs in entry.items():
            method, seed = _method_of(name, fz.get("groups", {}))
            cols["drive"].append(store)
            cols["frame"].append(-1)
            cols["seed"].append(seed)
            cols["method"].append(method)
            for f in TABLE_FIGS:
                cols[f].append(figs.get(f))
    return long_table(**cols)


def rejudge(results: dict[str, Any], table) -> dict[str, Any]:
    """Each generator group against CA- and OS-CFAR on :data:`CLAIM_FIGS` at the fixed operating points, judged at
    the drive level over the test drives (seen and unseen together; Holm over the table); sets
    ``results["frozen"]["claims"]`` and ``results["stats"]``."""
    from mmemp.stats import Claim
    from mmemp.studies.common import code_version, judge_claims, provenance

    fz = results["frozen"]
    methods = set(table["method"].to_pylist())
    plan = [(g, ref, f) for g in fz.get("groups", {}) for ref in ("ca-cfar", "os-cfar") for f in CLAIM_FIGS
            if g in methods and ref in methods]
    claims = [Claim(g, ref, f, TABLE_FIGS[f], name=f"{g} beats {ref.upper()} on {f}", spec=".2f")
              for g, ref, f in plan]
    fz["claims"] = [{**r, "reference": ref} for (_, ref, _), r in zip(plan, judge_claims(table, claims))]
    results["stats"] = {"unit": "drive (test store)", "seeds": "replicates: training seeds of a group (mmemp.stats)",
                        "code_version": code_version()}
    from mmemp.studies.common import geometry_categories

    fz["geometry"] = geometry_categories(list(fz["runs"]))
    results.setdefault("provenance", provenance(fz.get("seeds", []), None))
    return results


def write(results: dict[str, Any], recipe) -> None:
    """``comparison.json``, ``comparison.md``, ``rpcdl_vs_clutter.png`` and ``README.md``: the protocol from the
    recipe, the fixed operating points, then the reading kept in ``notes.md`` beside the recipe."""
    from mmemp.split import load_split
    from mmemp.studies.common import protocol_header

    out = recipe.report_dir
    write_report(results, out, recipe.get("compare.notes", "", str))
    split = load_split(recipe.split)
    parts = {p: recipe.get(f"data.{p}", [s.name for s in split.sequences(p, "generator")], list)
             for p in ("train", "validation", "test")}
    fz = results.get("frozen", {})
    L = protocol_header(recipe, "RDM → point cloud generator: what this testbed measures",
                        sequences={**parts, "test, unseen geometry": [n for n in parts["test"]
                                                                       if split.get(n).unseen]},
                        extra=[("Groups", "; ".join(f"`{g}` = {', '.join(m)}" for g, m in fz.get("groups", {}).items())
                                or "none")])
    L += _fixed_lines(results)
    if fz.get("claims"):
        from mmemp.studies.common import claims_table

        L += ["### Claims at the drive level", "",
              f"`mmemp.stats`: each test store one unit ({fz['claims'][0]['n_drives']} drives), a group's training "
              "seeds replicates whose spread enters the test (sign-flip over drive means and a t over drive and seed "
              "variance, two-level bootstrap CI), Holm over the table; the claim is that the first method is better "
              "(higher RPCDL, lower Chamfer).", "", *claims_table(fz["claims"]), ""]
    L += ["Matched-clutter curves (thresholds set on the test sequences: a curve comparison, not an operating "
          "point), every figure: [`comparison.md`](comparison.md), [`comparison.json`](comparison.json).", ""]
    notes = recipe.path.parent / "notes.md"
    if notes.is_file():
        L += [notes.read_text().rstrip(), ""]
    (out / "README.md").write_text("\n".join(L))
