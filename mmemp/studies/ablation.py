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
from mmemp.studies.common import PAPER_TABLE_I, fmt, fmt_p, metrics_path, moving_coverage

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
        mk = "-" if not marks else (f"{fmt(marks.get('precision'), '.2f')} / {fmt(marks.get('recall'), '.2f')} / "
                                    f"{fmt(lost, '.1f')} %")
        ref = f"{r['rule']} ({r['rule_threshold']:.3g})" if r["refinement"] else "none"
        L.append(f"| {r['model']} | {ref} | " + " | ".join(fmt(r.get(k), f) for k, _, f in COLUMNS) + f" | {mk} |")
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
RECIPE_KEYS = ("data.train", "data.validation", "data.test", "data.frames", "data.campaign", "data.unseen",
               "data.test_per_base", "data.bases", "data.per_base", "labels.sources", "labels.variant",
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
        saved = metrics_path(pdir, truth)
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


def _aggregate(recipe, tested: dict[str, dict], sources: list[str], cfar: list[str]) -> list[dict]:
    """Rows (store x method x refinement x truth, mean ± std over seeds)."""
    from mmemp.studies.common import mean_std

    rows = []
    methods = [(s, [f"{s}_s{seed}" for seed in recipe.seeds], True) for s in sources] + [(c, [c], False) for c in cfar]
    for store, runs in tested.items():
        for method, members, learned in methods:
            for refined in (False, True):
                for truth in TRUTHS:
                    figs = [runs[m]["refined" if refined else "raw"][truth] for m in members]
                    rows.append({"store": store, "method": method, "learned": learned, "refinement": refined,
                                 "truth": truth, "runs": members,
                                 "stats": {k: mean_std([f.get(k) for f in figs]) for k in SUMMARY}})
    return rows


RESULTS_FILE = "ablation.json"


def open_sequence_preset(store: Path) -> str:
    """The radar preset name a store was simulated with."""
    from simtest.store import open_sequence

    return str(open_sequence(store).preset.name)


def campaign_drives(recipe) -> tuple[Any, dict[str, list[str]], dict[str, Path], dict[str, str]]:
    """The drives of a simulated campaign (recipe ``data.campaign``, ``data.unseen``): its split as a
    :class:`mmemp.split.Split`, the drive names per split, their stores, and each test drive's computed
    geometry category (``seen`` / ``unseen``). The campaign must have been simulated into
    ``DATA/campaigns/<name>/`` (its data step, e.g. ``mmemp study reports/paper/study.toml --data DATA``)."""
    from mmemp.studies.paper_data import _campaign, campaign_split
    from simtest.campaign.index import read_index
    from simtest.errors import SimtestError, StoreError

    try:
        camp = _campaign(recipe)  # data.bases / data.per_base / data.frames select a subset, as in the data step
    except (OSError, SimtestError) as exc:
        raise recipe.fail("data.campaign", f"cannot read the campaign: {exc}") from None
    index = recipe.data_dir / "campaigns" / camp.name / "index.json"
    try:
        doc = read_index(index)
    except StoreError:
        raise recipe.fail("data.campaign", f"no simulated campaign at {recipe.display(index)}; run its data step "
                                           "first with the same --data (mmemp study reports/paper/study.toml "
                                           "--data DATA)") from None
    rows = [r for r in doc["sequences"] if r.get("status") == "done"]
    wanted = {q.name for q in camp.sequences}
    missing = sorted(wanted - {r["name"] for r in rows})
    if missing:
        raise recipe.fail("data.campaign", f"{recipe.display(index)}: {len(missing)} drives are not simulated "
                                           f"({missing[0]}, ...); resume the data step with the same --data")
    rows = [r for r in rows if r["name"] in wanted]
    split = campaign_split(rows, set(recipe.get("data.unseen", [], list)), camp.name)
    leaks = split.leaks()
    if leaks:
        raise recipe.fail("data.campaign", f"the campaign's split leaks: {leaks[0]}")
    names = {part: [r["name"] for r in rows if r["split"] == part] for part in ("train", "validation", "test")}
    per_base = recipe.get("data.test_per_base", None, int)
    if per_base is not None:
        kept, count = [], {}
        for r in rows:
            if r["split"] == "test":
                b = r["spec"]["base"]
                count[b] = count.get(b, 0) + 1
                if count[b] <= per_base:
                    kept.append(r["name"])
        names["test"] = kept
    for part, seqs in names.items():
        if not seqs:
            raise recipe.fail("data.campaign", f"the campaign {camp.name} has no {part} drive")
    stores = {r["name"]: index.parent / r["store"] for r in rows}
    categories = {n: split.geometry_status(n)["category"] for n in names["test"]}
    return split, names, stores, categories


def _method(name: str, refined: bool) -> str:
    return f"{name} refined" if refined else name


def metric_table(results: dict[str, Any]):
    """The long table (drive = test store, frame, seed, method = label source or CFAR, `` refined`` appended)
    of the per-frame figures in ``results["runs"]``; columns ``TRUTH:metric`` for both truths."""
    from mmemp.stats import long_table

    seeds = {f"{m['labels']}_s{m['seed']}": (m["labels"], int(m["seed"])) for m in results["models"].values()}
    cols: dict[str, list] = {"drive": [], "frame": [], "seed": [], "method": [],
                             **{f"{t}:{k}": [] for t in TRUTHS for k, *_ in TESTED}}
    for store, runs in results["runs"].items():
        for member, entry in runs.items():
            name, seed = seeds.get(member, (member, -1))
            for refined in (False, True):
                per = entry["refined" if refined else "raw"]
                frames = sorted({int(i) for t in TRUTHS for i in per[t]["frames"]})
                for i in frames:
                    cols["drive"].append(store)
                    cols["frame"].append(i)
                    cols["seed"].append(seed)
                    cols["method"].append(_method(name, refined))
                    for t in TRUTHS:
                        f = per[t]["frames"].get(str(i), per[t]["frames"].get(i)) or {}
                        for k, *_ in TESTED:
                            cols[f"{t}:{k}"].append(f.get(k))
    return long_table(**cols)


def pa_strings(values: list[str]):
    import pyarrow as pa

    return pa.array(values, pa.string())


def overview(results: dict[str, Any], table) -> list[dict[str, Any]]:
    """Every method (label source or CFAR, raw and refined) over all test drives: per truth and tested figure the
    drive-level estimate (:func:`mmemp.stats.estimate`: mean over drives of the seed means, two-level bootstrap CI)."""
    from mmemp.stats import estimate

    rows = []
    methods = list(results["labels"]["sources"]) + list(results.get("cfar", []))
    for name in methods:
        for refined in (False, True):
            row = {"method": name, "refinement": refined, "learned": name in results["labels"]["sources"]}
            for t in TRUTHS:
                for key, *_ in TESTED:
                    try:
                        e = estimate(table, _method(name, refined), f"{t}:{key}", n_boot=1000)
                    except MmempError:
                        e = None
                    row[f"{t}:{key}"] = None if e is None else {k: e[k] for k in ("mean", "ci", "n_drives",
                                                                                  "n_seeds", "seed_sd")}
            rows.append(row)
    return rows


def _claims(sources: list[str], cfar: list[str] = ()) -> list[tuple[str, tuple[str, bool], tuple[str, bool]]]:
    claims = []
    if "dvir" in sources:  # the paper's method against the paper's baselines (its Fig. of RPCDL against clutter)
        claims += [(f"mmEMP (DVIR labels, refined) beats {c.upper()}", ("dvir", True), (c, False)) for c in cfar]
    if "truth" in sources:  # the generator study's question: the truth-label generator (the ceiling) against CFAR
        claims += [(f"the truth-label generator beats {c.upper()}", ("truth", False), (c, False)) for c in cfar]
    if "dvir" in sources and "conventional" in sources:
        claims += [("DVIR labels beat conventional labels", ("dvir", False), ("conventional", False)),
                   ("DVIR labels beat conventional labels, both refined", ("dvir", True), ("conventional", True))]
    return claims + [(f"refinement improves the {s}-label generator", (s, True), (s, False)) for s in sources]


def rejudge(results: dict[str, Any], table) -> dict[str, Any]:
    """The paper's claims judged from the metric table (:func:`mmemp.studies.common.judge_claims`: drives the unit,
    seeds replicates, Holm over the whole table); sets ``results["tests"]`` and returns ``results``.

    A superseded frame-level p already in ``results["tests"]`` is kept beside each claim as ``frame_level_p``."""
    from mmemp.stats import Claim
    from mmemp.studies.common import code_version, judge_claims

    old = {(t["claim"], t["truth"], t["metric"]): t.get("frame_level_p", t.get("p"))
           for t in results.get("tests", [])}
    plan, claims = [], []
    for claim, (ma, ra), (mb, rb) in _claims(results["labels"]["sources"], results.get("cfar", [])):
        for truth in TRUTHS:
            for key, _, spec, higher in TESTED:
                plan.append((claim, truth, key, ma, ra, mb, rb))
                claims.append(Claim(_method(ma, ra), _method(mb, rb), f"{truth}:{key}", higher, name=claim, spec=spec))
    def judged(sub):
        out = []
        for (claim, truth, key, ma, ra, mb, rb), r in zip(plan, judge_claims(sub, claims)):
            out.append({**r, "claim": claim, "truth": truth, "metric": key, "a": {"method": ma, "refinement": ra},
                        "b": {"method": mb, "refinement": rb}})
        return out

    tests = judged(table)
    for t in tests:
        t["frame_level_p"] = old.get((t["claim"], t["truth"], t["metric"]))
    results["tests"] = tests
    cats = results.get("categories") or {}
    if len(set(cats.values())) > 1:  # seen and unseen test drives: each category judged as a table of its own
        import pyarrow.compute as pc

        def drives_of(c):
            return pc.is_in(table["drive"], value_set=pa_strings([d for d, k in cats.items() if k == c]))

        results["tests_by_category"] = {c: judged(table.filter(drives_of(c))) for c in sorted(set(cats.values()))}
    results["overview"] = overview(results, table)
    results["stats"] = {"unit": "drive", "seeds": "replicates (mmemp.stats)", "code_version": code_version()}
    return results


def run(recipe) -> dict[str, Any]:
    """Build the data, labels and generators the recipe names (reusing what exists) and score Table I."""
    import time

    from mmemp.models.checkpoint import load_generator
    from mmemp.models.labels import LabelSource
    from mmemp.recon.dvir import BEST_VARIANT, Variant
    from mmemp.split import load_split
    from mmemp.studies.common import code_version, generator_run, log, split_stores, timed

    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    build_file = recipe.data_dir / "build_times.json"  # the from-nothing run's times, kept for the page
    campaign = recipe.has("data.campaign")
    if campaign:
        split, names, campaign_stores, categories = campaign_drives(recipe)
        fresh = not (recipe.data_dir / "models").exists()
    else:
        fresh = not (recipe.data_dir / "stores").exists()
        split = load_split(recipe.split)
        names = {part: _names(recipe, f"data.{part}", []) for part in ("train", "validation", "test")}
        for part, seqs in names.items():
            for n in seqs:
                if split.get(n).split != part:
                    raise recipe.fail(f"data.{part}", f"'{n}' is a {split.get(n).split} sequence of the split "
                                                      f"'{split.name}'; list it under data.{split.get(n).split}")
        categories = {n: split.geometry_status(n)["category"] for n in names["test"]}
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

    if campaign:
        stores = campaign_stores
    else:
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
    rows = _aggregate(recipe, tested, sources, cfar)
    wall = round(time.perf_counter() - t_start, 1)
    log(recipe, f"done in {wall:.0f} s")
    if fresh:
        build_file.write_text(json.dumps({"wall_s": wall, "timings_s": timings}, indent=1) + "\n")
    build = json.loads(build_file.read_text()) if build_file.is_file() else None
    first = next(iter(tested.values()))
    any_rule = next(iter(first.values()))["rule"]
    results = {"study": "ablation", "small": recipe.small, "split": split.name, "seeds": list(recipe.seeds),
               "sequences": names, "frames": frames, "categories": categories,
               "families": {n: split.get(n).family for n in names["test"]},
               "preset": open_sequence_preset(stores[names["test"][0]]),
               "n_test_drives": len(names["test"]), "labels": {"sources": sources, "dvir_variant": variant},
               "models": {k: {**m, "checkpoint": recipe.display(m["checkpoint"])} for k, m in models.items()},
               "refine": any_rule, "cfar": cfar, "delta_m": recipe.get("evaluate.delta_m", 1.0, float),
               "runs": {s: {m: {k: v for k, v in e.items()} for m, e in r.items()} for s, r in tested.items()},
               "rows": rows, "paper_table_i": PAPER_TABLE_I, "code_version": code_version(),
               "timings_s": timings, "wall_s": wall, "build": build}
    return rejudge(results, metric_table(results))


def _table_row(results: dict, store: str, method: str, refined: bool, truth: str) -> dict | None:
    return next((r for r in results["rows"] if (r["store"], r["method"], r["refinement"], r["truth"])
                 == (store, method, refined, truth)), None)


def write(results: dict[str, Any], recipe) -> None:
    """``ablation.json``, ``ablation.png`` and ``README.md`` (protocol first) into ``recipe.report_dir``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from mmemp.studies.common import fmt_ci, fmt_mean_std, protocol_header, write_report_files

    out = recipe.report_dir
    timings = {k: results.pop(k) for k in ("timings_s", "wall_s", "build") if k in results}
    write_report_files(out, metric_table(results), timings)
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
               ("Refinement", f"rule `{rule['rule']}` at {fmt(rule['threshold'], '.3g')} with `{rule['transforms']}` "
                "alignment (the shipped classifier's validation operating point); CFAR at its default Pfa"),
               ("Wall time", "in `timings.json` beside this page (no check compares it)"),
               ("Code version", _version(results))])
    L += ["Both truths score every cloud: **camera** = camera corner features lifted with the exact depth image "
          "(the paper's protocol, the kind of sparse points that supervise its generator), **radar** = the exact "
          "radar-visible single-bounce cloud (docs/truth.md). Learned rows: mean ± sample std over the seeds "
          f"{', '.join(map(str, results['seeds']))}. RPCDL pooled over frames, Chamfer and modified Hausdorff "
          f"medians over frames, delta {results['delta_m']:g} m.", ""]
    cols = [("rpcdl_pct", "RPCDL %", ".1f"), ("chamfer_m", "Chamfer m", ".3f"),
            ("modified_hausdorff_m", "MHD m", ".3f")]
    many = len(results["runs"]) > 2
    if results.get("overview"):
        cats = results.get("categories") or {}
        counts = ", ".join(f"{sum(1 for v in cats.values() if v == c)} {c}" for c in sorted(set(cats.values())))
        L += [f"## All {len(results['runs'])} test drives", "",
              f"Drive-level estimates: the mean over drives of each drive's mean over its frames and the seeds, "
              f"[95 % two-level (drive, seed) bootstrap CI]; test drives by geometry: {counts or 'one category'}.",
              "", "| labels | refinement | " + " | ".join(f"{c[1]} camera | {c[1]} radar" for c in cols) + " |",
              "|---|---|" + "---:|" * (2 * len(cols))]
        for r in results["overview"]:
            cells = []
            for k, _, spec in cols:
                for t in TRUTHS:
                    e = r.get(f"{t}:{k}")
                    cells.append("n/a" if e is None else f"{format(e['mean'], spec)} {fmt_ci(e['ci'], spec)}")
            name = r["method"] if r["learned"] else f"{r['method']} (reference)"
            if r["method"] == "dvir" and r["refinement"]:
                name = "**mmEMP** (dvir labels, refined)"
            L.append(f"| {name} | {'yes' if r['refinement'] else 'no'} | " + " | ".join(cells) + " |")
        L.append("")
        if many:
            L += ["Every drive's own table (mean ± std over seeds, points, ghosts, moving-object coverage): "
                  "[`drives.md`](drives.md).", ""]
    D = []
    for store in results["runs"]:
        D += [f"## {store}" + (f" ({results['categories'][store]} geometry)" if store in (results.get("categories")
                                                                                          or {}) else ""),
              "", "| labels | refinement | " + " | ".join(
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
                D.append(f"| {name} | {'yes' if refined else 'no'} | " + " | ".join(cells) + " | "
                         f"{fmt_mean_std(rr['stats']['points_per_frame'], '.0f')} | "
                         f"{fmt_mean_std(rr['stats']['ghost_pct'], '.1f')} | "
                         f"{fmt_mean_std(rr['stats']['moving_rpcdl_pct'], '.1f')} |")
        D.append("")
    if many:
        (out / "drives.md").write_text("\n".join(["# Table I per test drive", "", "Mean ± sample std over the "
                                                  "seeds; see README.md for the protocol.", ""] + D))
    else:
        L += D
    L += ["The paper's Table I (real data, stereo-camera features as truth, its own RPCDL):", "",
          "| labels | refinement | RPCDL % | Chamfer m | MHD m |", "|---|---|---:|---:|---:|"]
    for r in results["paper_table_i"]:
        L.append(f"| {r['labels']} | {'yes' if r['refinement'] else 'no'} | {r['rpcdl_pct']:.2f} | "
                 f"{r['chamfer_m']:.3f} | {r['modified_hausdorff_m']:.3f} |")
    L += ["", "## The paper's claims, tested at the drive level", "",
          "The unit is the drive (a test sequence); frames are averaged per drive and seeds are replicates whose "
          "spread enters the test (`mmemp.stats`, docs/metrics.md): a sign-flip test over drive means and a t test "
          "over the drive and seed variance, both must reject; CI: two-level (drive, seed) bootstrap, 95 %; Holm "
          f"over the {len(results['tests'])} claims of this table. A claim *holds* when the Holm-adjusted p < 0.05 "
          "and the CI excludes zero on the paper's side; one drive can never show that (*underpowered*). "
          "'frame-level p': the superseded Wilcoxon over the frames of one drive, kept for comparison only.", "",
          "| claim | truth | figure | a - b [95 % CI] | drives | seeds a / b | frames | p (Holm) | MDE | verdict "
          "| frame-level p |", "|---|---|---|---:|---:|---:|---:|---:|---:|---|---:|"]
    spec = {k: s for k, _, s, _ in TESTED}

    def row(t, full: bool) -> str:
        """One judged claim as a table row; ``full`` adds the seeds, frames and the superseded frame-level p."""
        sp = spec[t["metric"]]
        cells = [t["claim"], t["truth"], t["metric"], f"{format(t['delta'], '+' + sp)} {fmt_ci(t['ci'], sp)}",
                 str(t["n_drives"])]
        if full:
            cells += [" / ".join(str(v) for v in t["n_seeds"].values()), str(t["n_frames"])]
        cells += [fmt_p(t["p_holm"]), fmt(t["mde"], sp), t["verdict"]]
        if full:
            cells.append(fmt_p(t.get("frame_level_p")))
        return "| " + " | ".join(cells) + " |"

    L += [row(t, True) for t in results["tests"]]
    for cat, tests in (results.get("tests_by_category") or {}).items():
        n = sum(1 for v in results["categories"].values() if v == cat)
        L += ["", f"### The same claims on the {n} test drives of {cat} geometry (Holm within this table)", "",
              "| claim | truth | figure | a - b [95 % CI] | drives | p (Holm) | MDE | verdict |",
              "|---|---|---|---:|---:|---:|---:|---|"]
        L += [row(t, False) for t in tests]
    L += ["", "## Reading", ""] + _reading(results) + ["", "![Table I under both truths](ablation.png)", "",
          "## Models", "", "| model | labels | seed | threshold | validation F1 | validation AP |",
          "|---|---|---:|---:|---:|---:|"]
    for k, m in results["models"].items():
        v = m.get("validation") or {}
        L.append(f"| {k} | {m['labels']} | {m['seed']} | {m['threshold']:.2f} | "
                 f"{fmt(v.get('f1'), '.3f')} | {fmt(v.get('ap'), '.3f')} |")
    L.append("")
    (out / "README.md").write_text("\n".join(L))

    store = next(iter(results["runs"]))
    sources = results["labels"]["sources"]
    ov = {(r["method"], r["refinement"]): r for r in results.get("overview") or []} if many else {}

    def bar(method, refined, truth, key):
        """(value, error bar below, above): drive-level estimate and CI, or one drive's mean ± std over seeds."""
        if ov:
            e = ov[(method, refined)][f"{truth}:{key}"]
            return (0.0, 0.0, 0.0) if e is None else (e["mean"], e["mean"] - e["ci"][0], e["ci"][1] - e["mean"])
        st = _table_row(results, store, method, refined, truth)["stats"][key]
        return (st["mean"] or 0, st["std"] or 0, st["std"] or 0)

    fig, axes = plt.subplots(2, 3, figsize=(12, 6.4), squeeze=False)
    for i, truth in enumerate(TRUTHS):
        for j, (key, label, _) in enumerate(cols):
            ax = axes[i, j]
            for k, refined in enumerate((False, True)):
                st = [bar(s, refined, truth, key) for s in sources]
                xs = [n + (k - 0.5) * 0.38 for n in range(len(sources))]
                ax.bar(xs, [v for v, *_ in st], width=0.36, yerr=[[lo for _, lo, _ in st], [hi for *_, hi in st]],
                       capsize=3, label="refined" if refined else "no refinement")
            for c, ls in zip(results["cfar"], (":", "--")):
                ax.axhline(bar(c, False, truth, key)[0], color="grey", ls=ls, lw=1, label=c)
            ax.set_xticks(range(len(sources)), sources)
            ax.set_title(f"{label}, truth = {truth}", fontsize=9)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"all {len(results['runs'])} test drives: drive-level mean, 95 % two-level CI" if ov else
                 f"{store}: mean ± std over seeds", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "ablation.png", dpi=110)
    plt.close(fig)


def _version(results: dict[str, Any]) -> str:
    run = (results.get("code_version") or {}).get("commit")
    judged = ((results.get("stats") or {}).get("code_version") or {}).get("commit")
    return (f"run at `{run[:12]}`" if run else "run before the code version was recorded") + (
        f"; verdicts computed at `{judged[:12]}` from `metrics.parquet`" if judged else "")


def _reading(results: dict[str, Any]) -> list[str]:
    """Per store and claim: the verdicts under each truth (RPCDL and Chamfer), then whether the paper's ordering
    appears under its protocol, under exact truth, both or neither, and the label coverage behind it."""
    from mmemp.stats import HOLDS, verdict_kind
    from mmemp.studies.common import mean_std

    out = []
    drives = ", ".join(results["runs"]) if len(results["runs"]) <= 2 else f"all {len(results['runs'])} test drives"
    for claim in dict.fromkeys(t["claim"] for t in results["tests"]):
        parts, holds = [], {}
        for truth in TRUTHS:
            ts = {t["metric"]: t for t in results["tests"] if (t["claim"], t["truth"]) == (claim, truth)}
            v = ts.get("rpcdl_pct", {}).get("verdict")
            holds[truth] = v is not None and verdict_kind(v) == HOLDS
            parts.append(f"{truth} truth: RPCDL {ts['rpcdl_pct']['verdict']} "
                         f"(Holm p {fmt_p(ts['rpcdl_pct']['p_holm'])}), "
                         f"Chamfer {ts['chamfer_m']['verdict']} (Holm p {fmt_p(ts['chamfer_m']['p_holm'])})")
        where = {(True, True): "under both truths", (True, False): "under the paper's protocol only (camera "
                 "truth) and vanishes under exact truth", (False, True): "under exact truth only",
                 (False, False): "under neither truth"}[(holds["camera"], holds["radar"])]
        why = (" Refinement only removes points, so RPCDL (the share of truth points with a radar point within "
               "delta) cannot rise with it here, under either truth; what it can buy is distance (Chamfer, "
               "modified Hausdorff) and fewer ghosts." if claim.startswith("refinement") else "")
        out.append(f"- {drives}: *{claim}* -- {'; '.join(parts)}. In RPCDL the paper's ordering is shown {where}."
                   + why)
    f1 = {}
    for m in results["models"].values():
        f1.setdefault(m["labels"], []).append((m.get("validation") or {}).get("f1"))
    cov = ", ".join(f"{k} {mean_std(v)['mean']:.2f}" for k, v in f1.items() if mean_std(v)["mean"] is not None)
    if cov:
        out.append(f"- Validation cell F1 of the generators against their own labels (mean over seeds): {cov}; "
                   "the truth-label row is the ceiling a perfect reconstruction's labels would approach.")
    return out
