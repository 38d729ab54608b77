"""The paper's Table I: generators trained with different labels, with and without refinement, under two truths.

The study (``mmemp study reports/ablation/study.toml``, :func:`run` / :func:`write`):

1. **Data.** The recipe's ``[data]`` sequences of the frozen split (train, validation, test) are
   simulated with radar, camera and IMU into ``DATA/stores/`` (the camera feeds the VI
   reconstruction and the paper's camera truth); ``frames`` shortens every sequence (the small recipe).
2. **Labels.** ``mmemp reconstruct`` (:func:`mmemp.recon.pipeline.reconstruct`) on every train and
   validation store writes the ``conventional`` and DVIR (``[labels] variant``, default ground-plane)
   label matrices; ``truth`` labels come from the cell truth.
3. **Models.** One generator per label source and seed (:func:`mmemp.models.train.train_generator`,
   ``[train]`` overrides :class:`~mmemp.models.train.TrainConfig`), validated on the validation stores:
   its decision threshold is the best cell F1 there against its own label source (the operating point,
   fixed before any test frame is seen). ``DATA/models/<source>_s<seed>/best.pt``.
4. **Test.** On every test store: each generator (at its threshold) and CA-/OS-CFAR (default Pfa)
   as reference rows; each cloud refined (``[refine]`` rule, default the shipped learned classifier
   at its validation threshold); every cloud scored against both truths (``mmemp evaluate --truth
   radar`` and ``--truth camera``).
5. **Figures.** Per (labels, refinement, truth): mean ± sample std over the seeds of RPCDL, Chamfer,
   modified Hausdorff, points and clutter per frame, ghost share. Each claimed difference of the
   paper (DVIR beats conventional labels, with and without refinement; refinement helps, per label
   source) gets a paired per-frame test: the per-frame figure averaged over seeds, the two methods'
   frames paired, two-sided Wilcoxon signed-rank (:func:`mmemp.studies.common.paired_test`).

A second run reuses every store, label set, checkpoint, points directory and score whose inputs have
not changed (a file newer than what it was made from).

``mmemp ablation DATA --model conventional=CKPT dvir=CKPT [truth=CKPT] -o DIR`` (:func:`run_ablation`)
is the one-store form: for every given generator ``enhance`` (at the checkpoint's own threshold, or
``--threshold``), ``evaluate``, then ``refine`` of that cloud (``--rule``, default ``learned`` as in
``mmemp refine``) and ``evaluate`` of the refined cloud; it writes ``DIR/ablation.md``,
``ablation.json`` and ``ablation.png``. Points directories go to ``DATA/points/ablation/<name>`` (and
``<name>_refined``, with the refined cloud in ``<name>_refined/refined``), so ``mmemp report DATA``
lists them too. The paper's rows are listed beside ours; they come from real data with
stereo-camera truth and are not comparable in absolute terms.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from mmemp.errors import MmempError
from mmemp.studies.common import PAPER_TABLE_I, moving_coverage

__all__ = ["PAPER_TABLE_I", "RECIPE_KEYS", "add_commands", "run", "run_ablation", "write"]

COLUMNS = (("points_per_frame", "points/frame", ".0f"), ("clutter_per_frame", "clutter/frame", ".0f"),
           ("rpcdl_pct", "RPCDL %", ".1f"), ("moving_rpcdl_pct", "RPCDL moving %", ".1f"),
           ("chamfer_m", "Chamfer m", ".3f"), ("modified_hausdorff_m", "mod. Hausdorff m", ".3f"),
           ("ghost_pct", "ghosts %", ".1f"))


def _parse_models(items: list[str]) -> dict[str, Path]:
    out: dict[str, Path] = {}
    for it in items:
        name, sep, path = it.partition("=")
        if not sep or not name or not path:
            raise MmempError(f"--model {it!r}: expected NAME=CHECKPOINT, e.g. dvir=runs/labels_dvir/best.pt")
        if name in out:
            raise MmempError(f"--model: the name {name!r} is given twice")
        if not Path(path).is_file():
            raise MmempError(f"--model {name}: no checkpoint at {path}")
        out[name] = Path(path)
    return out


def _row(data: Path, points: Path, base: Path) -> dict[str, Any]:
    """Figures of a points directory (``moving_rpcdl_pct`` is filled in for all rows at once)."""
    from mmemp.pipeline import evaluate_points

    m = evaluate_points(data, points, progress=False)
    o = m.overall
    row = {k: o.get(k) for k in ("points_per_frame", "clutter_per_frame", "rpcdl_pct", "chamfer_m",
                                 "modified_hausdorff_m")}
    ghosts = o.get("ghost_fraction")  # multipath and not noise, as in `mmemp report`
    row["ghost_pct"] = None if ghosts is None else 100.0 * ghosts
    row["points_dir"] = str(points.relative_to(base))
    return row


def run_ablation(data: str | Path, models: dict[str, str | Path], out_dir: str | Path, *, rule: str = "learned",
                 rule_threshold: float | None = None, threshold: float | None = None, transforms: str = "flow",
                 progress: bool = True) -> dict[str, Any]:
    """Run every generator with and without refinement on one store; write the report.

    Args:
        data: sequence store with radar, IMU and truth.
        models: name -> generator checkpoint (names like ``conventional``, ``dvir``, ``truth``).
        out_dir: report directory.
        rule, rule_threshold: the refinement's decision rule and parameter (``mmemp refine``).
        threshold: generator probability threshold for every model (default: each checkpoint's).
        transforms: frame alignment of the refinement.
        progress: one line per step on stderr.

    Returns:
        the ``ablation.json`` document.
    """
    from mmemp.models.infer import enhance_sequence
    from mmemp.pipeline import visible_snr_db
    from mmemp.refine.run import refine_points
    from simtest.store import open_sequence

    data = Path(data)
    reader = open_sequence(data)
    if reader.manifest.get("T_ego_imu") is None:
        raise MmempError(f"{data}: the refinement needs an IMU stream; generate the store from a scene with "
                         "[sensors.imu] (e.g. scenes/urban_crossing.toml)")
    snr = visible_snr_db(int(reader.preset.n_virtual))
    base = data / "points" / "ablation"
    rows = []
    for name, ckpt in models.items():
        if progress:
            print(f"ablation: {name}: enhance, evaluate, refine ({rule}), evaluate", file=sys.stderr, flush=True)
        pts = enhance_sequence(data, ckpt, base / name, threshold=threshold, progress=False).directory
        rows.append({"model": name, "checkpoint": str(ckpt), "refinement": False, **_row(data, pts, base)})
        out, doc = refine_points(data, pts, base / f"{name}_refined", rule=rule, threshold=rule_threshold,
                                 transforms=transforms)
        rows.append({"model": name, "checkpoint": str(ckpt), "refinement": True, "rule": doc["parameters"]["rule"],
                     "rule_threshold": doc["parameters"]["threshold"], "marks": doc.get("scores_checked_frames"),
                     **_row(data, out / "refined", base)})
    # the moving-object truth of the store is read once for every row
    for r, moving in zip(rows, moving_coverage(data, base, rows, snr)):
        r["moving_rpcdl_pct"] = moving
    result = {"store": str(data), "rule": rule, "transforms": transforms, "generator_threshold": threshold,
              "truth_snr_db": snr, "delta_m": 1.0, "rows": rows, "paper_table_i": PAPER_TABLE_I}
    write_report(result, out_dir)
    return result


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def write_report(doc: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """``ablation.json``, ``ablation.md`` and ``ablation.png`` of a :func:`run_ablation` result."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")
    gthr = doc["generator_threshold"]
    gthr = "each checkpoint's own" if gthr is None else f"{gthr:g}"
    L = ["# Ablation: generator labels x point refinement (the paper's Table I)", "",
         f"Store `{Path(doc['store']).name}`; refinement rule `{doc['rule']}` with `{doc['transforms']}` alignment; "
         f"generator threshold {gthr}; "
         f"truth: radar-visible single-bounce points (SNR >= {doc['truth_snr_db']:.2f} dB), delta "
         f"{doc['delta_m']:g} m. RPCDL pooled over frames, Chamfer and modified Hausdorff medians over frames; "
         "'RPCDL moving': the same on truth points of objects moving faster than 0.2 m/s; ghosts: share of "
         "points whose RD cell is mostly multipath.", "",
         "| model | refinement | " + " | ".join(c[1] for c in COLUMNS) + " | marks: precision / recall / real lost |",
         "|---|---|" + "---:|" * len(COLUMNS) + "---|"]
    for r in doc["rows"]:
        marks = r.get("marks")
        lost = None if not marks or marks.get("real_lost") is None else 100 * marks["real_lost"]
        mk = "-" if not marks else (f"{_fmt(marks.get('precision'), '.2f')} / {_fmt(marks.get('recall'), '.2f')} / "
                                    f"{_fmt(lost, '.1f')} %")
        ref = f"{r['rule']} ({r['rule_threshold']:.3g})" if r["refinement"] else "none"
        L.append(f"| {r['model']} | {ref} | " + " | ".join(_fmt(r.get(k), f) for k, _, f in COLUMNS) + f" | {mk} |")
    L += ["", "The paper's Table I (real data, stereo-camera truth, its own RPCDL; not comparable in absolute "
          "terms):", "", "| labels | refinement | RPCDL % | Chamfer m | mod. Hausdorff m |", "|---|---|---:|---:|---:|"]
    for r in doc["paper_table_i"]:
        L.append(f"| {r['labels']} | {'yes' if r['refinement'] else 'no'} | {r['rpcdl_pct']:.2f} | "
                 f"{r['chamfer_m']:.3f} | {r['modified_hausdorff_m']:.3f} |")
    L += ["", "![ablation](ablation.png)", ""]
    (out / "ablation.md").write_text("\n".join(L))

    names = list(dict.fromkeys(r["model"] for r in doc["rows"]))
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for ax, (key, label) in zip(axes, (("rpcdl_pct", "RPCDL %"), ("chamfer_m", "Chamfer m"),
                                       ("modified_hausdorff_m", "mod. Hausdorff m"))):
        for j, refined in enumerate((False, True)):
            vals = [next((r.get(key) for r in doc["rows"] if r["model"] == n and r["refinement"] is refined), None)
                    for n in names]
            xs = [i + (j - 0.5) * 0.38 for i in range(len(names))]
            ax.bar(xs, [v or 0 for v in vals], width=0.36, label="refined" if refined else "no refinement")
        ax.set_xticks(range(len(names)), names)
        ax.set_title(label)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "ablation.png", dpi=110)
    plt.close(fig)
    return [out / "ablation.json", out / "ablation.md", out / "ablation.png"]


def _cmd_ablation(args) -> int:
    models = _parse_models(args.model)
    run_ablation(args.data, models, args.output, rule=args.rule, rule_threshold=args.rule_threshold,
                 threshold=args.threshold, transforms=args.transforms, progress=not args.quiet)
    print(f"wrote {Path(args.output) / 'ablation.md'}")
    return 0


def add_commands(subparsers) -> None:
    """Register ``ablation`` on the ``mmemp`` sub-command parser."""
    from mmemp.refine.cli import RULES

    p = subparsers.add_parser(
        "ablation", help="the paper's Table I: generators trained with different labels, with and without refinement",
        description="For every generator: enhance, evaluate, refine, evaluate; writes OUT/ablation.md, "
                    "ablation.json and ablation.png.")
    p.add_argument("data", metavar="DATA", help="sequence store with radar, IMU and truth")
    p.add_argument("--model", nargs="+", required=True, metavar="NAME=CKPT",
                   help="generators to compare, e.g. conventional=runs/conv/best.pt dvir=runs/dvir/best.pt")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="report directory")
    p.add_argument("--rule", choices=RULES, default="learned", help="refinement decision rule (default learned)")
    p.add_argument("--rule-threshold", type=float, help="the rule's parameter (default: mmemp refine's)")
    p.add_argument("--threshold", type=float, help="generator probability threshold (default: each checkpoint's)")
    p.add_argument("--transforms", choices=("flow", "pseudo-gt", "truth", "icp", "doppler"), default="flow",
                   help="refinement frame alignment (default flow)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_ablation)


# -- the study: recipe -> results -> report ---------------------------------------------------------------

#: recipe keys the study reads (docs/studies.md)
RECIPE_KEYS = ("data.train", "data.validation", "data.test", "data.frames", "labels.sources", "labels.variant",
               "labels.window", "labels.pose_seed", "labels.noise_seed", "train.*", "refine.rule",
               "refine.transforms", "refine.threshold", "cfar.methods", "evaluate.delta_m")
TRUTHS = ("camera", "radar")
#: (key, label, format, higher is better) of the figures the paired tests cover
TESTED = (("rpcdl_pct", "RPCDL %", ".1f", True), ("chamfer_m", "Chamfer m", ".3f", False),
          ("modified_hausdorff_m", "mod. Hausdorff m", ".3f", False))
SUMMARY = ("rpcdl_pct", "chamfer_m", "modified_hausdorff_m", "points_per_frame", "clutter_per_frame", "ghost_pct",
           "moving_rpcdl_pct", "n_empty_pred_frames")


def _newer(path: Path, *than: Path) -> bool:
    """``path`` exists and is at least as new as every file in ``than``."""
    return path.is_file() and all(path.stat().st_mtime >= t.stat().st_mtime for t in than if t.exists())


def _names(recipe, key: str, default: list[str]) -> list[str]:
    v = recipe.get(key, default, list)
    if not v or not all(isinstance(x, str) for x in v):
        raise recipe.fail(key, f"expected a non-empty list of sequence names of the split, got {v!r}")
    return list(v)


def _ensure_labels(recipe, store: Path, variant: str) -> None:
    """DVIR (``variant``) and conventional label matrices of ``store`` (``mmemp reconstruct``), unless present."""
    from mmemp.labels import label_sources
    from mmemp.recon.dvir import DvirConfig, Variant
    from mmemp.recon.features import TrackerConfig
    from mmemp.recon.inputs import PoseConfig, ReconInputs
    from mmemp.recon.masks import MaskDegradation
    from mmemp.recon.output import write_reconstruction
    from mmemp.recon.pipeline import CONVENTIONAL, ReconConfig, reconstruct
    from mmemp.studies.common import log
    from simtest.store import open_sequence

    if {CONVENTIONAL, variant} <= set(label_sources(store)):
        return
    log(recipe, f"reconstruct {store.name} ({variant} and conventional labels)")
    reader = open_sequence(store)
    inputs = ReconInputs.from_store(reader, pose=PoseConfig(kind="drift", seed=recipe.get("labels.pose_seed", 0, int)),
                                    masks=MaskDegradation())
    config = ReconConfig(variants=(Variant(variant),), dvir=DvirConfig(window=recipe.get("labels.window", 9, int)),
                         tracker=TrackerConfig(pixel_noise_px=0.5, seed=recipe.get("labels.noise_seed", 0, int)))
    write_reconstruction(reconstruct(inputs, config), store)


def _scores(store: Path, pdir: Path, delta_m: float) -> dict[str, dict[str, Any]]:
    """``mmemp evaluate`` of ``pdir`` against both truths, reused when newer than its points: truth ->
    {"overall", "frames"}."""
    from mmemp.pipeline import evaluate_points

    out = {}
    for truth in TRUTHS:
        saved = pdir / ("metrics.json" if truth == "radar" else f"metrics_{truth}.json")
        if _newer(saved, pdir / "points.json") and json.loads(saved.read_text()).get("delta_m") == delta_m:
            doc = json.loads(saved.read_text())
        else:
            doc = evaluate_points(store, pdir, delta_m=delta_m, truth=truth, progress=False).to_dict()
        out[truth] = {"overall": doc["overall"], "frames": doc["frames"]}
    return out


def _figures(score: dict[str, Any]) -> dict[str, Any]:
    o = score["overall"]
    row = {k: o.get(k) for k in ("rpcdl_pct", "chamfer_m", "modified_hausdorff_m", "points_per_frame",
                                 "clutter_per_frame", "n_empty_pred_frames")}
    row["ghost_pct"] = None if o.get("ghost_fraction") is None else 100.0 * o["ghost_fraction"]
    return row


def _test_store(recipe, store: Path, models: dict[str, dict[str, Any]], cfar: list[str], timings: dict) -> dict:
    """Every method on one test store, raw and refined, scored against both truths; per-run figures."""
    from mmemp.models.infer import enhance_sequence
    from mmemp.pipeline import BaselineConfig, run_baseline, visible_snr_db
    from mmemp.pipeline.baseline import CfarKind
    from mmemp.refine.run import refine_points
    from mmemp.studies.common import log, timed
    from simtest.store import open_sequence

    reader = open_sequence(store)
    snr = visible_snr_db(int(reader.preset.n_virtual))
    delta_m = recipe.get("evaluate.delta_m", 1.0, float)
    rule = recipe.get("refine.rule", "learned", str)
    transforms = recipe.get("refine.transforms", "flow", str)
    rule_thr = recipe.get("refine.threshold", None, float)
    base = recipe.data_dir / "points" / store.name
    runs: dict[str, Any] = {}
    plan = [(name, None) for name in cfar] + [(name, m["checkpoint"]) for name, m in models.items()]
    for name, ckpt in plan:
        pdir = base / name
        if not _newer(pdir / "points.json", *([Path(ckpt)] if ckpt else [store / "manifest.json"])):
            log(recipe, f"{store.name}: {name}")
            if ckpt is None:
                timed(timings, "cfar", run_baseline, store, BaselineConfig(CfarKind(name)), pdir, progress=False)
            else:
                timed(timings, "enhance", enhance_sequence, store, ckpt, pdir, progress=False)
        ref = base / f"{name}_refined"
        if not _newer(ref / "refine.json", pdir / "points.json"):
            timed(timings, "refine", refine_points, store, pdir, ref, rule=rule, threshold=rule_thr,
                  transforms=transforms)
        rdoc = json.loads((ref / "refine.json").read_text())
        entry = {}
        for refined, d in ((False, pdir), (True, ref / "refined")):
            sc = timed(timings, "evaluate", _scores, store, d, delta_m)
            moving = moving_coverage(store, d.parent, [{"points_dir": d.name}], snr)[0]
            entry["refined" if refined else "raw"] = {
                t: {**_figures(sc[t]), "moving_rpcdl_pct": moving if t == "radar" else None,
                    "frames": {int(f["index"]): {k: f.get(k) for k, *_ in TESTED} for f in sc[t]["frames"]}}
                for t in TRUTHS}
        entry["marks"] = rdoc.get("scores_checked_frames")
        entry["rule"] = {"rule": rdoc["parameters"]["rule"], "threshold": rdoc["parameters"]["threshold"],
                         "transforms": rdoc["parameters"].get("transforms")}
        runs[name] = entry
    return runs


def _per_frame_mean(runs: list[dict[int, dict[str, Any]]], key: str) -> dict[int, float | None]:
    """Frame index -> the mean over runs of a per-frame figure (None where no run defines it)."""
    out: dict[int, float | None] = {}
    for i in sorted(set().union(*[set(r) for r in runs])):
        v = [r[i][key] for r in runs if i in r and r[i].get(key) is not None]
        out[i] = sum(v) / len(v) if v else None
    return out


def _aggregate(recipe, tested: dict[str, dict], sources: list[str], cfar: list[str]) -> tuple[list, list]:
    """Rows (method x refinement x truth, mean ± std over seeds) and the paired tests of the paper's claims."""
    from mmemp.studies.common import mean_std, paired_test

    rows, frames = [], {}
    methods = [(s, [f"{s}_s{seed}" for seed in recipe.seeds], True) for s in sources] + [(c, [c], False) for c in cfar]
    for store, runs in tested.items():
        for method, members, learned in methods:
            for refined in (False, True):
                for truth in TRUTHS:
                    figs = [runs[m]["refined" if refined else "raw"][truth] for m in members]
                    row = {"store": store, "method": method, "learned": learned, "refinement": refined,
                           "truth": truth, "runs": members,
                           "stats": {k: mean_std([f.get(k) for f in figs]) for k in SUMMARY}}
                    rows.append(row)
                    frames[(store, method, refined, truth)] = {k: _per_frame_mean([f["frames"] for f in figs], k)
                                                               for k, *_ in TESTED}
    claims = []
    if "dvir" in sources and "conventional" in sources:
        claims += [("DVIR labels beat conventional labels", ("dvir", False), ("conventional", False)),
                   ("DVIR labels beat conventional labels, both refined", ("dvir", True), ("conventional", True))]
    claims += [(f"refinement improves the {s}-label generator", (s, True), (s, False)) for s in sources]
    tests = []
    for store in tested:
        for claim, (ma, ra), (mb, rb) in claims:
            for truth in TRUTHS:
                for key, _, _, higher in TESTED:
                    a, b = frames[(store, ma, ra, truth)][key], frames[(store, mb, rb, truth)][key]
                    idx = sorted(set(a) & set(b))
                    t = paired_test([a[i] for i in idx], [b[i] for i in idx])
                    better = None if t["median_diff"] is None else (t["median_diff"] > 0) == higher
                    if t["median_diff"] == 0:
                        better = None
                    tests.append({"store": store, "claim": claim, "truth": truth, "metric": key,
                                  "a": {"method": ma, "refinement": ra}, "b": {"method": mb, "refinement": rb},
                                  "higher_is_better": higher, "a_better": better, **t,
                                  "verdict": _verdict(better, t["p"])})
    return rows, tests


def _verdict(a_better: bool | None, p: float | None) -> str:
    if p is None:
        return "too few frames to test"
    if p >= 0.05:
        return "no significant difference"
    return "holds" if a_better else "reversed"


def run(recipe) -> dict[str, Any]:
    """Build the data, labels and generators the recipe names (reusing what exists) and score Table I."""
    import time

    from mmemp.models.checkpoint import load_generator
    from mmemp.models.labels import LabelSource
    from mmemp.recon.dvir import BEST_VARIANT, Variant
    from mmemp.split import load_split
    from mmemp.studies.common import generator_run, log, split_stores, timed

    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    build_file = recipe.data_dir / "build_times.json"  # the from-nothing run's times, kept for the page
    fresh = not (recipe.data_dir / "stores").exists()
    split = load_split(recipe.split)
    names = {part: _names(recipe, f"data.{part}", []) for part in ("train", "validation", "test")}
    for part, seqs in names.items():
        for n in seqs:
            if split.get(n).split != part:
                raise recipe.fail(f"data.{part}", f"'{n}' is a {split.get(n).split} sequence of the split "
                                                  f"'{split.name}'; list it under data.{split.get(n).split}")
    frames = recipe.get("data.frames", None, int)
    sources = recipe.get("labels.sources", ["conventional", "dvir", "truth"], list)
    for s in sources:
        try:
            LabelSource.parse(s)
        except MmempError:
            raise recipe.fail("labels.sources", f"'{s}' is not a label source (conventional, dvir, truth)") from None
    variant = recipe.get("labels.variant", BEST_VARIANT.value, str)
    try:
        Variant(variant)
    except ValueError:
        raise recipe.fail("labels.variant", f"unknown DVIR variant '{variant}'; one of "
                                            f"{', '.join(v.value for v in Variant)}") from None
    cfar = recipe.get("cfar.methods", ["ca-cfar", "os-cfar"], list)

    stores = timed(timings, "simulate", split_stores, recipe, [n for part in names.values() for n in part],
                   frames=frames)
    train = [stores[n] for n in names["train"]]
    val = [stores[n] for n in names["validation"]]
    if any(s in ("dvir", "conventional") for s in sources):
        for st in train + val:
            timed(timings, "reconstruct", _ensure_labels, recipe, st, variant)
    models: dict[str, dict[str, Any]] = {}
    for source in sources:
        for seed in recipe.seeds:
            ckpt = timed(timings, "train", generator_run, recipe, f"{source}_s{seed}",
                         {**recipe.get("train", {}, dict), "labels": source}, seed, train, val)
            gen = load_generator(ckpt, "cpu")
            v = gen.meta.get("validation") or {}
            models[f"{source}_s{seed}"] = {"labels": source, "seed": seed, "checkpoint": str(ckpt),
                                           "threshold": gen.threshold,
                                           "validation": {k: v.get(k) for k in ("f1", "precision", "recall", "ap")
                                                          if isinstance(v, dict)}}
    tested = {}
    for n in names["test"]:
        tested[n] = _test_store(recipe, stores[n], models, cfar, timings)
    rows, tests = _aggregate(recipe, tested, sources, cfar)
    wall = round(time.perf_counter() - t_start, 1)
    log(recipe, f"done in {wall:.0f} s")
    if fresh:
        build_file.write_text(json.dumps({"wall_s": wall, "timings_s": timings}, indent=1) + "\n")
    build = json.loads(build_file.read_text()) if build_file.is_file() else None
    first = next(iter(tested.values()))
    any_rule = next(iter(first.values()))["rule"]
    return {"study": "ablation", "small": recipe.small, "split": split.name, "seeds": list(recipe.seeds),
            "sequences": names, "frames": frames, "labels": {"sources": sources, "dvir_variant": variant},
            "models": {k: {**m, "checkpoint": recipe.display(m["checkpoint"])} for k, m in models.items()},
            "refine": any_rule, "cfar": cfar, "delta_m": recipe.get("evaluate.delta_m", 1.0, float),
            "runs": {s: {m: {k: v for k, v in e.items()} for m, e in r.items()} for s, r in tested.items()},
            "rows": rows, "tests": tests, "paper_table_i": PAPER_TABLE_I,
            "timings_s": timings, "wall_s": wall, "build": build}


def _table_row(results: dict, store: str, method: str, refined: bool, truth: str) -> dict | None:
    return next((r for r in results["rows"] if (r["store"], r["method"], r["refinement"], r["truth"])
                 == (store, method, refined, truth)), None)


def _p(p: float | None) -> str:
    return "-" if p is None else (f"{p:.1e}" if p < 1e-3 else f"{p:.3f}")


def write(results: dict[str, Any], recipe) -> None:
    """``ablation.json``, ``ablation.png`` and ``README.md`` (protocol first) into ``recipe.report_dir``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from mmemp.studies.common import fmt_mean_std, protocol_header

    out = recipe.report_dir
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation.json").write_text(json.dumps(results, indent=1, allow_nan=False) + "\n")
    seq = results["sequences"]
    frames = results["frames"]
    rule = results["refine"]
    thr = ", ".join(f"{k} {m['threshold']:.2f}" for k, m in results["models"].items())
    L = protocol_header(
        recipe, "Table I on the testbed: generator labels x point refinement, under two truths",
        sequences={"train": seq["train"], "validation": seq["validation"], "test": seq["test"]},
        extra=[("Frames", "every sequence's own" if frames is None else f"the first {frames} radar frames of "
                "each sequence"),
               ("Labels", f"{', '.join(results['labels']['sources'])}; DVIR = the `{results['labels']['dvir_variant']}`"
                " reconstruction, conventional = static triangulation (`mmemp reconstruct`, drifting VIO stand-in)"),
               ("Generator thresholds", f"chosen on validation (best cell F1 against the run's own labels): {thr}"),
               ("Refinement", f"rule `{rule['rule']}` at {_fmt(rule['threshold'], '.3g')} with `{rule['transforms']}` "
                "alignment (the shipped classifier's validation operating point); CFAR at its default Pfa"),
               ("Wall time", _wall(results))])
    L += ["Both truths score every cloud: **camera** = camera corner features lifted with the exact depth image "
          "(the paper's protocol, the kind of sparse points that supervise its generator), **radar** = the exact "
          "radar-visible single-bounce cloud (docs/truth.md). Learned rows: mean ± sample std over the seeds "
          f"{', '.join(map(str, results['seeds']))}. RPCDL pooled over frames, Chamfer and modified Hausdorff "
          f"medians over frames, delta {results['delta_m']:g} m.", ""]
    cols = [("rpcdl_pct", "RPCDL %", ".1f"), ("chamfer_m", "Chamfer m", ".3f"),
            ("modified_hausdorff_m", "MHD m", ".3f")]
    for store in results["runs"]:
        L += [f"## {store}", "", "| labels | refinement | " + " | ".join(
            f"{c[1]} camera | {c[1]} radar" for c in cols) + " | points/frame | ghosts % | RPCDL moving % (radar) |",
            "|---|---|" + "---:|" * (2 * len(cols) + 3)]
        methods = results["labels"]["sources"] + results["cfar"]
        for method in methods:
            for refined in (False, True):
                rc = _table_row(results, store, method, refined, "camera")
                rr = _table_row(results, store, method, refined, "radar")
                cells = []
                for k, _, spec in cols:
                    cells += [fmt_mean_std(rc["stats"][k], spec), fmt_mean_std(rr["stats"][k], spec)]
                name = method if method in results["labels"]["sources"] else f"{method} (reference)"
                L.append(f"| {name} | {'yes' if refined else 'no'} | " + " | ".join(cells) + " | "
                         f"{fmt_mean_std(rr['stats']['points_per_frame'], '.0f')} | "
                         f"{fmt_mean_std(rr['stats']['ghost_pct'], '.1f')} | "
                         f"{fmt_mean_std(rr['stats']['moving_rpcdl_pct'], '.1f')} |")
        L.append("")
    L += ["The paper's Table I (real data, stereo-camera features as truth, its own RPCDL):", "",
          "| labels | refinement | RPCDL % | Chamfer m | MHD m |", "|---|---|---:|---:|---:|"]
    for r in results["paper_table_i"]:
        L.append(f"| {r['labels']} | {'yes' if r['refinement'] else 'no'} | {r['rpcdl_pct']:.2f} | "
                 f"{r['chamfer_m']:.3f} | {r['modified_hausdorff_m']:.3f} |")
    L += ["", "## The paper's claims, tested per frame", "",
          "Per frame, the figure averaged over the seeds; the two methods' frames paired; two-sided Wilcoxon "
          "signed-rank test (p; '-' with fewer than 6 frames that differ). 'a better': frames where the claimed "
          "winner is better / worse. A claim *holds* at p < 0.05 in the paper's direction.", "",
          "| store | claim | truth | figure | median a - b | a better / worse frames | p | verdict |",
          "|---|---|---|---|---:|---:|---:|---|"]
    spec = {k: s for k, _, s, _ in TESTED}
    for t in results["tests"]:
        md = "-" if t["median_diff"] is None else format(t["median_diff"], "+" + spec[t["metric"]])
        better, worse = ((t["a_better_frames"], t["b_better_frames"]) if t["higher_is_better"]
                         else (t["b_better_frames"], t["a_better_frames"]))
        L.append(f"| {t['store']} | {t['claim']} | {t['truth']} | {t['metric']} | {md} | {better} / {worse} | "
                 f"{_p(t['p'])} | {t['verdict']} |")
    L += ["", "## Reading", ""] + _reading(results) + ["", "![Table I under both truths](ablation.png)", "",
          "## Models", "", "| model | labels | seed | threshold | validation F1 | validation AP |",
          "|---|---|---:|---:|---:|---:|"]
    for k, m in results["models"].items():
        v = m.get("validation") or {}
        L.append(f"| {k} | {m['labels']} | {m['seed']} | {m['threshold']:.2f} | "
                 f"{_fmt(v.get('f1'), '.3f')} | {_fmt(v.get('ap'), '.3f')} |")
    L.append("")
    (out / "README.md").write_text("\n".join(L))

    store = next(iter(results["runs"]))
    sources = results["labels"]["sources"]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.4), squeeze=False)
    for i, truth in enumerate(TRUTHS):
        for j, (key, label, _) in enumerate(cols):
            ax = axes[i, j]
            for k, refined in enumerate((False, True)):
                st = [_table_row(results, store, s, refined, truth)["stats"][key] for s in sources]
                xs = [n + (k - 0.5) * 0.38 for n in range(len(sources))]
                ax.bar(xs, [s["mean"] or 0 for s in st], width=0.36, yerr=[s["std"] or 0 for s in st], capsize=3,
                       label="refined" if refined else "no refinement")
            for c, ls in zip(results["cfar"], (":", "--")):
                ax.axhline(_table_row(results, store, c, False, truth)["stats"][key]["mean"] or 0, color="grey", ls=ls,
                           lw=1, label=c)
            ax.set_xticks(range(len(sources)), sources)
            ax.set_title(f"{label}, truth = {truth}", fontsize=9)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{store}: mean ± std over seeds", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "ablation.png", dpi=110)
    plt.close(fig)


def _wall(results: dict[str, Any]) -> str:
    def steps(t: dict[str, float]) -> str:
        return ", ".join(f"{k} {v:.0f} s" for k, v in t.items())

    b = results.get("build")
    first = "" if not b else f"built from nothing in {b['wall_s']:.0f} s ({steps(b['timings_s'])}); "
    return first + f"this run {results['wall_s']:.0f} s ({steps(results['timings_s'])}), reusing what existed"


def _reading(results: dict[str, Any]) -> list[str]:
    """Per store and claim: the verdicts under each truth (RPCDL and Chamfer), then whether the paper's ordering
    appears under its protocol, under exact truth, both or neither, and the label coverage behind it."""
    from mmemp.studies.common import mean_std

    out = []
    for store in results["runs"]:
        claims = list(dict.fromkeys(t["claim"] for t in results["tests"] if t["store"] == store))
        for claim in claims:
            parts, holds = [], {}
            for truth in TRUTHS:
                ts = {t["metric"]: t for t in results["tests"]
                      if (t["store"], t["claim"], t["truth"]) == (store, claim, truth)}
                holds[truth] = ts.get("rpcdl_pct", {}).get("verdict") == "holds"
                parts.append(f"{truth} truth: RPCDL {ts['rpcdl_pct']['verdict']} (p {_p(ts['rpcdl_pct']['p'])}), "
                             f"Chamfer {ts['chamfer_m']['verdict']} (p {_p(ts['chamfer_m']['p'])})")
            where = {(True, True): "under both truths", (True, False): "under the paper's protocol only (camera "
                     "truth) and vanishes under exact truth", (False, True): "under exact truth only",
                     (False, False): "under neither truth"}[(holds["camera"], holds["radar"])]
            why = (" Refinement only removes points, so RPCDL (the share of truth points with a radar point within "
                   "delta) cannot rise with it here, under either truth; what it can buy is distance (Chamfer, "
                   "modified Hausdorff) and fewer ghosts." if claim.startswith("refinement") else "")
            out.append(f"- {store}: *{claim}* -- {'; '.join(parts)}. In RPCDL the paper's ordering appears {where}."
                       + why)
    f1 = {}
    for m in results["models"].values():
        f1.setdefault(m["labels"], []).append((m.get("validation") or {}).get("f1"))
    cov = ", ".join(f"{k} {mean_std(v)['mean']:.2f}" for k, v in f1.items() if mean_std(v)["mean"] is not None)
    if cov:
        out.append(f"- Validation cell F1 of the generators against their own labels (mean over seeds): {cov}; "
                   "the truth-label row is the ceiling a perfect reconstruction's labels would approach.")
    return out
