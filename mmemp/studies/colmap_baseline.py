"""COLMAP beside the testbed's own conventional triangulation and DVIR, on the split's camera sequences.

Question: is the testbed's "conventional" reconstruction (every feature triangulated as static,
:data:`mmemp.recon.pipeline.CONVENTIONAL`) a straw man? COLMAP (:mod:`mmemp.recon.colmap`: SIFT,
verified matching, triangulation with the given poses fixed) is the conventional multi-view
reconstruction a practitioner would run. Two controls say where a difference comes from: COLMAP at the
testbed triangulation's parallax floor (0.5 deg instead of its 1.5 deg filter), and the testbed's
triangulation of tracks without the 0.5 px measurement noise its tracker adds. All sources get the
same inputs: the store's images
and intrinsics and the same pose source (the VI stand-in with its drift, one draw per recipe seed;
and the exact poses, which isolate each method's own error).

Figures (the definitions of :func:`mmemp.recon.evaluate.evaluate`, against the exact feature truth:
each feature's surface point from the exact depth through the true pose, carried by its object):

* static error [cm]: median 3-D error of background points (world, so the pose drift is in it);
* moving error [cm]: the same for points on objects moving faster than 0.1 m/s, and in the camera
  frame (the reconstruction's own error, what reaches the radar labels);
* coverage: points per radar frame (static, moving), the share of (frame, moving object in view)
  pairs with at least one point, and the label recall against the radar-visible truth cells.

The claims (COLMAP's static points better than each other source's, DVIR's moving points better than the
conventional ones) are judged at the drive level (:mod:`mmemp.stats`: each camera sequence one unit, the drift
draws replicates, Holm within each pose source's table) from the per-(drive, frame, seed, source) table
(:func:`metric_table`, ``metrics.parquet``); ``mmemp study reports/colmap/study.toml --stats-only`` recomputes
them. The per-frame Wilcoxon over radar frames (:func:`mmemp.studies.common.paired_test`) is kept only as the
superseded figure: frames of one sequence are not independent. No source learns anything: the seeds are the
draws of the VI drift, and every row carries mean ± std over them.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mmemp.studies.common import (
    claims_table,
    fmt_mean_std,
    log,
    mean_std,
    paired_test,
    protocol_header,
    provenance,
    split_stores,
)

if TYPE_CHECKING:
    from mmemp.studies.recipe import Recipe

__all__ = ["CLAIMS", "RECIPE_KEYS", "RESULTS_FILE", "metric_table", "rejudge", "run", "score_sources", "write"]

RECIPE_KEYS = ("stores", "frames", "poses", "colmap.matcher", "colmap.max_num_features", "colmap.min_tri_angle_deg",
               "colmap.parity_angle_deg",
               "colmap.max_reproj_error_px")
VERSION = 5
SOURCES = ("colmap", "colmap_parity", "conventional", "conventional_noiseless", "dvir")
MOVING_MPS = 0.1


def _med(x) -> float | None:
    return float(np.median(x)) if len(x) else None


def score_sources(reader, recs: dict, *, dvir_source: str) -> dict:
    """Per source: evaluate()'s summary, per-frame static / moving medians [m] and coverage counts.

    ``recs``: source name -> :class:`~mmemp.recon.pipeline.Reconstruction` holding it (COLMAP has its own
    tracks, so its own Reconstruction and its own feature truth).
    """
    from mmemp.recon.evaluate import FeatureTruth, evaluate

    out = {}
    for name, (rec, src) in recs.items():
        truth = FeatureTruth.from_store(reader, rec)
        ev = evaluate(reader, rec, truth)["sources"][src]
        stat_f, dyn_f, dyncam_f, n_stat, n_dyn, n_mov, cov = [], [], [], [], [], [], []
        for fp in rec.frames[src]:
            X, _ = truth.state(fp.track_id, fp.time_s)
            err = np.linalg.norm(fp.points_world - X, axis=1)
            tid = fp.track_id
            oid = truth.object_id[tid]
            moving_obj = set(int(o) for o in truth.moving_objects(fp.time_s))
            moving = truth.movable[tid] & np.isin(oid, list(moving_obj)) if len(tid) else np.zeros(0, bool)
            static = ~truth.movable[tid] & (fp.object_id == -1) & np.isfinite(err)
            Te = np.linalg.inv(rec.inputs.pose_source.poses([fp.time_s])[0])
            Tt = np.linalg.inv(truth.T_world_camera(fp.time_s))
            x_est, x_true = fp.points_world @ Te[:3, :3].T + Te[:3, 3], X @ Tt[:3, :3].T + Tt[:3, 3]
            e_cam = np.linalg.norm(x_est - x_true, axis=1)
            good = moving & np.isfinite(err)
            stat_f.append(_med(err[static]))
            dyn_f.append(_med(err[good]))
            dyncam_f.append(_med(e_cam[good]))
            n_stat.append(int(static.sum()))
            n_dyn.append(int(good.sum()))
            n_mov.append(int((fp.object_id >= 0).sum()))
            # moving objects in the current view (the instance image of its camera frame), and which got a point
            inst = reader.array("camera/instance_id", int(rec.inputs.camera_indices[fp.camera_frame]))
            in_view = sorted(o for o in np.unique(inst) if o in moving_obj)
            covered = set(int(o) for o in oid[good])
            cov.extend(int(o in covered) for o in in_view)
        out[name] = {
            "static_median_m": ev["static_median_m"], "dyn_median_m": ev["dyn_median_m"],
            "dyn_cam_median_m": ev["dyn_cam_median_m"], "n_static_points": ev["n_static_points"],
            "n_dyn_points": ev["n_dyn_points"], "label_recall_truth": ev["label_recall_truth"],
            "label_iou_truth": ev["label_iou_truth"], "dyn_cell_recall": ev["dyn_cell_recall"],
            "static_points_per_frame": float(np.mean(n_stat)), "moving_points_per_frame": float(np.mean(n_dyn)),
            "movable_segment_points_per_frame": float(np.mean(n_mov)),
            "moving_objects_covered": float(np.mean(cov)) if cov else None, "moving_object_views": len(cov),
            "frame_static_median_m": stat_f, "frame_dyn_median_m": dyn_f, "frame_dyn_cam_median_m": dyncam_f,
        }
        if name == "dvir":
            out[name]["variant"] = dvir_source
    return out


def _one(recipe: Recipe, store: Path, pose: str, seed: int, cfg, parity_deg: float) -> dict:
    from dataclasses import replace

    from mmemp.recon.colmap import COLMAP, colmap_points, colmap_reconstruction
    from mmemp.recon.dvir import BEST_VARIANT
    from mmemp.recon.features import TrackerConfig
    from mmemp.recon.inputs import PoseConfig, ReconInputs
    from mmemp.recon.pipeline import CONVENTIONAL, ReconConfig, reconstruct
    from simtest.store import open_sequence

    reader = open_sequence(store)
    inputs = ReconInputs.from_store(reader, pose=PoseConfig(kind=pose, seed=seed))
    t0 = time.perf_counter()
    rec = reconstruct(inputs, ReconConfig(variants=(BEST_VARIANT,)))
    t_rec = time.perf_counter() - t0
    # the testbed's tracks carry an added 0.5 px measurement noise; COLMAP's keypoints only their own error
    noiseless = reconstruct(inputs, ReconConfig(variants=(), tracker=replace(TrackerConfig(), pixel_noise_px=0.0)))
    t0 = time.perf_counter()
    pts = colmap_points(inputs, cfg)
    crec = colmap_reconstruction(inputs, cfg, points=pts)
    t_col = time.perf_counter() - t0
    # COLMAP at the testbed's own parallax floor: how much of its accuracy is its stricter angle filter
    par = replace(cfg, min_tri_angle_deg=parity_deg)
    prec = colmap_reconstruction(inputs, par, points=colmap_points(inputs, par))
    sources = {"colmap": (crec, COLMAP), "colmap_parity": (prec, COLMAP), "conventional": (rec, CONVENTIONAL),
               "conventional_noiseless": (noiseless, CONVENTIONAL), "dvir": (rec, BEST_VARIANT.value)}
    res = score_sources(reader, sources, dvir_source=BEST_VARIANT.value)
    res["_timing_s"] = {"testbed_reconstruct": round(t_rec, 1), "colmap": round(t_col, 1)}
    res["colmap_run"] = pts.summary
    return res


def run(recipe: Recipe) -> dict:
    """Simulate the recipe's camera sequences (DATA/stores), reconstruct each with every source and pose
    source, score against the exact feature truth (cached under DATA/colmap_baseline/)."""
    from dataclasses import asdict

    from mmemp.recon.colmap import ColmapConfig

    names = recipe.require("stores", list)
    frames = recipe.get("frames", None, int)
    poses = recipe.get("poses", ["drift", "truth"], list)
    for p in poses:
        if p not in ("drift", "truth"):
            raise recipe.fail("poses", f"unknown pose source {p!r}; use drift (the VI stand-in) or truth")
    cfg = ColmapConfig(matcher=recipe.get("colmap.matcher", "exhaustive", str),
                       max_num_features=recipe.get("colmap.max_num_features", 8192, int),
                       min_tri_angle_deg=recipe.get("colmap.min_tri_angle_deg", 1.5, float),
                       max_reproj_error_px=recipe.get("colmap.max_reproj_error_px", 4.0, float))
    parity = recipe.get("colmap.parity_angle_deg", 0.5, float)
    settings = {k: v for k, v in asdict(cfg).items() if k != "quiet"}  # what changes the result
    settings["parity_angle_deg"] = parity
    stores = split_stores(recipe, names, frames=frames)
    cache = recipe.data_dir / "colmap_baseline"
    cache.mkdir(parents=True, exist_ok=True)
    runs: dict = {}
    for name, store in stores.items():
        for pose in poses:
            for seed in (recipe.seeds if pose == "drift" else recipe.seeds[:1]):
                key = {"version": VERSION, "store": store.name, "pose": pose, "seed": seed, "colmap": settings}
                f = cache / f"{store.name}_{pose}_s{seed}.json"
                doc = json.loads(f.read_text()) if f.exists() else {}
                if doc.get("key") != key:
                    log(recipe, f"{name}: {pose} poses, seed {seed}")
                    doc = {"key": key, "result": _one(recipe, store, pose, seed, cfg, parity)}
                    f.write_text(json.dumps(doc) + "\n")
                runs[f"{name}|{pose}|{seed}"] = {"store": name, "pose": pose, "seed": seed, **doc["result"]}
    results = {"stores": list(stores), "frames": frames, "poses": poses, "seeds": list(recipe.seeds),
               "colmap": settings, "runs": runs, "summary": summarise(runs, poses)}
    results = rejudge(results, metric_table(results))
    results["provenance"] = provenance(recipe.seeds, stores, seeds_are="draws of the VI stand-in's pose drift")
    return results


RESULTS_FILE = "summary.json"
#: the per-frame figures of a run that go into the metric table
_FRAME_FIGS = ("frame_static_median_m", "frame_dyn_median_m", "frame_dyn_cam_median_m")
#: the claims of each pose source's table: (a, b, per-frame figure, what), the claim being that a has the lower error
CLAIMS = (("colmap", "conventional", "frame_static_median_m", "static"),
          ("colmap", "conventional_noiseless", "frame_static_median_m", "static"),
          ("colmap", "colmap_parity", "frame_static_median_m", "static"),
          ("dvir", "conventional", "frame_dyn_cam_median_m", "moving (camera)"))


def metric_table(results: dict):
    """The long table: drive = camera sequence, method = ``SOURCE|POSE``, seed = the drift draw (the exact poses'
    run keeps its seed), one row per radar frame with the per-frame medians [m] (NaN where a source has none)."""
    from mmemp.stats import long_table

    cols: dict[str, list] = {"drive": [], "frame": [], "seed": [], "method": [], **{f: [] for f in _FRAME_FIGS}}
    for r in results["runs"].values():
        for src in SOURCES:
            n = len(r[src]["frame_static_median_m"])
            for i in range(n):
                cols["drive"].append(r["store"])
                cols["frame"].append(i)
                cols["seed"].append(int(r["seed"]))
                cols["method"].append(f"{src}|{r['pose']}")
                for f in _FRAME_FIGS:
                    cols[f].append(r[src][f][i])
    return long_table(**cols)


def rejudge(results: dict, table) -> dict:
    """Per pose source, the :data:`CLAIMS` with a defined figure on both sides judged at the drive level
    (:func:`mmemp.studies.common.judge_claims`, Holm within the pose source's table); sets
    ``results["summary"][POSE]["claims"]`` and ``results["stats"]``."""
    from mmemp.stats import Claim
    from mmemp.studies.common import code_version, judge_claims

    method = table["method"].to_pylist()
    for pose in results["poses"]:
        defined = {f: {m for m, v in zip(method, table[f].to_pylist()) if v is not None and v == v}
                   for f in _FRAME_FIGS}
        keep = [(a, b, f, what) for a, b, f, what in CLAIMS
                if f"{a}|{pose}" in defined[f] and f"{b}|{pose}" in defined[f]]
        claims = [Claim(f"{a}|{pose}", f"{b}|{pose}", f, False, name=f"{a} {what} error below {b}'s ({pose} poses)",
                        spec=".3f") for a, b, f, what in keep]
        results["summary"][pose]["claims"] = [{**r, "figure": what} for (_, _, _, what), r
                                              in zip(keep, judge_claims(table, claims))]
        results["summary"][pose]["claims_not_judged"] = [
            f"{a} against {b}, {what}: no defined figure for one of them" for a, b, f, what in CLAIMS
            if (a, b, f, what) not in keep]
    results["stats"] = {"unit": "drive (camera sequence)", "seeds": "replicates: draws of the VI drift (mmemp.stats)",
                        "code_version": code_version(),
                        "superseded": "summary[POSE].tests: per-frame Wilcoxon over radar frames, frames not "
                                      "independent"}
    from mmemp.studies.common import geometry_categories

    results["geometry"] = geometry_categories(results["stores"])
    results.setdefault("provenance", provenance(results["seeds"], None,
                                                seeds_are="draws of the VI stand-in's pose drift"))
    return results


_ROWS = ("static_median_m", "dyn_median_m", "dyn_cam_median_m", "static_points_per_frame",
         "moving_points_per_frame", "movable_segment_points_per_frame", "moving_objects_covered",
         "label_recall_truth", "dyn_cell_recall")


def summarise(runs: dict, poses) -> dict:
    """Per pose source and source: mean ± std over the seeds of every figure (stores pooled by averaging),
    and paired per-frame tests of COLMAP against the two others."""
    out: dict = {}
    for pose in poses:
        rs = [r for r in runs.values() if r["pose"] == pose]
        seeds = sorted({r["seed"] for r in rs})
        block: dict = {"sources": {}, "tests": {}}
        for s in SOURCES:
            row = {}
            for k in _ROWS:
                per_seed = []
                for seed in seeds:
                    v = [r[s][k] for r in rs if r["seed"] == seed and r[s][k] is not None]
                    per_seed.append(float(np.mean(v)) if v else None)
                row[k] = mean_std(per_seed)
            block["sources"][s] = row
        for other in ("conventional", "conventional_noiseless", "colmap_parity"):
            for fig in ("frame_static_median_m", "frame_dyn_cam_median_m"):
                a = [x for r in rs for x in r["colmap"][fig]]
                b = [x for r in rs for x in r[other][fig]]
                block["tests"][f"colmap_vs_{other}:{fig}"] = paired_test(a, b)
        out[pose] = block
    return out


def _fig(results: dict, path: Path) -> None:
    """Per-frame static error [cm] of each source under each pose source (box per source)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    poses = results["poses"]
    fig, axes = plt.subplots(1, len(poses), figsize=(4.5 * len(poses), 3.8), sharey=True, squeeze=False)
    for ax, pose in zip(axes[0], poses):
        rs = [r for r in results["runs"].values() if r["pose"] == pose]
        data = [[100 * x for r in rs for x in r[s]["frame_static_median_m"] if x is not None] for s in SOURCES]
        ax.boxplot(data)
        ax.set_xticks(range(1, len(SOURCES) + 1), ["COLMAP", "COLMAP\n(parity angle)", "testbed\nconventional",
                                                   "testbed, no\npixel noise", "DVIR"], fontsize=7)
        ax.set_title(f"{pose} poses: static points")
        ax.set_yscale("log")
    axes[0][0].set_ylabel("per-frame median 3-D error [cm]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _cm(ms: dict) -> str:
    if not ms or ms.get("mean") is None:
        return "-"
    return fmt_mean_std({**ms, "mean": 100 * ms["mean"], "std": None if ms["std"] is None else 100 * ms["std"]})


def write(results: dict, recipe: Recipe) -> None:
    """summary.json, static_error.png and README.md into recipe.report_dir."""
    out = Path(recipe.report_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(results, indent=1) + "\n")
    _fig(results, out / "static_error.png")
    S = results["summary"]
    timing = [r["_timing_s"] for r in results["runs"].values()]
    L = protocol_header(recipe, "COLMAP as the conventional baseline, beside the testbed's triangulation and DVIR",
                        sequences={"camera sequences (test)": results["stores"]},
                        extra=[("Frames", f"{results['frames'] or 'all'} radar frames per sequence (camera at the "
                                          "same rate)"),
                               ("Pose sources", ", ".join(results["poses"]) + " (drift: the VI stand-in, one draw per "
                                "seed; truth: exact poses)"),
                               ("COLMAP", ", ".join(f"{k} {v}" for k, v in results["colmap"].items())),
                               ("Wall time", f"COLMAP {np.mean([t['colmap'] for t in timing]):.0f} s, testbed "
                                             f"reconstruction {np.mean([t['testbed_reconstruct'] for t in timing]):.0f}"
                                             " s per sequence (mean)")])
    names = {"colmap": "COLMAP (SIFT + verified matches, poses fixed)",
             "colmap_parity": f"COLMAP at the testbed's parallax floor ({results['colmap']['parity_angle_deg']} deg)",
             "conventional": "testbed conventional",
             "conventional_noiseless": "testbed conventional, tracks without the added 0.5 px noise",
             "dvir": "DVIR (" + next(iter(results["runs"].values()))["dvir"].get("variant", "dvir") + ")"}
    for pose in results["poses"]:
        B = S[pose]
        L += ["", f"## {pose} poses", "",
              "Errors in cm against the exact feature truth (mean ± std over the seeds); coverage per radar frame.",
              "", "| source | static cm | moving cm (world) | moving cm (camera) | static pts/frame | moving pts/frame "
                  "| pts/frame on movable segments | moving objects with a point | label recall (truth cells) "
                  "| moving-cell recall |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        for s in SOURCES:
            r = B["sources"][s]
            L.append(f"| {names[s]} | {_cm(r['static_median_m'])} | {_cm(r['dyn_median_m'])} | "
                     f"{_cm(r['dyn_cam_median_m'])} | {fmt_mean_std(r['static_points_per_frame'], '.0f')} | "
                     f"{fmt_mean_std(r['moving_points_per_frame'], '.0f')} | "
                     f"{fmt_mean_std(r['movable_segment_points_per_frame'], '.0f')} | "
                     f"{_pct(r['moving_objects_covered'])} | {_pct(r['label_recall_truth'])} | "
                     f"{_pct(r['dyn_cell_recall'])} |")
        L += ["", "Claims at the drive level (`mmemp.stats`: each camera sequence one unit, the drift draws "
              "replicates; sign-flip over drive means and a t over drive and seed variance, two-level bootstrap CI, "
              "Holm within this table). The claim is that the first source's per-frame median error is lower:", "",
              *claims_table(B.get("claims", []), scale=100, unit="cm", spec=".1f"),
              *[f"- not judged: {x}" for x in B.get("claims_not_judged", [])],
              "", "Superseded: the per-frame Wilcoxon over radar frames (frames of one sequence are not independent; "
              "kept for comparison only; median difference COLMAP - other, cm):", "",
              "| comparison | frames | median diff cm | COLMAP worse / better frames | p (superseded) |",
              "|---|---|---|---|---|"]
        for k, t in B["tests"].items():
            other, fig = k.split(":")
            what = "static" if "static" in fig else "moving (camera)"
            md = "-" if t["median_diff"] is None else f"{100 * t['median_diff']:+.1f}"
            p = "-" if t["p"] is None else f"{t['p']:.3g}"
            L.append(f"| {other.replace('_', ' ')}, {what} | {t['n']} | {md} | {t['a_better_frames']} / "
                     f"{t['b_better_frames']} | {p} |")
    L += ["", "## Reading", "", *findings(results), "",
          "Figure: `static_error.png` (per-frame static error by source). Numbers: `summary.json` (per run, per "
          "frame). Design: docs/localisation.md (section 2).", ""]
    (out / "README.md").write_text("\n".join(L))


def _pct(ms: dict) -> str:
    if not ms or ms.get("mean") is None:
        return "-"
    return fmt_mean_std({**ms, "mean": 100 * ms["mean"], "std": None if ms["std"] is None else 100 * ms["std"]},
                        ".1f") + " %"


def findings(results: dict) -> list[str]:
    """Sentences read off the tables."""
    out = []
    for pose in results["poses"]:
        src = results["summary"][pose]["sources"]

        def m(s, k, src=src):
            return src[s][k]["mean"]

        c, cp, v, v0, d = (m(s, "static_median_m") for s in SOURCES)
        if c is not None and v is not None:
            out.append(f"- {pose} poses: COLMAP's static points are {100 * c:.1f} cm off the truth (median), the "
                       f"testbed's triangulation {100 * v:.1f} cm, with {m('colmap', 'static_points_per_frame'):.0f} "
                       f"against {m('conventional', 'static_points_per_frame'):.0f} points per frame; at the testbed's "
                       f"parallax floor ({results['colmap']['parity_angle_deg']} deg) COLMAP gives {100 * cp:.1f} cm "
                       f"with {m('colmap_parity', 'static_points_per_frame'):.0f}; the testbed's triangulation without "
                       f"its added pixel noise {100 * v0:.1f} cm.")
        mc = m("colmap", "moving_objects_covered")
        out.append(f"- {pose} poses: moving objects in view with at least one point: COLMAP "
                   f"{'-' if mc is None else f'{100 * mc:.0f} %'}, testbed conventional "
                   f"{100 * (m('conventional', 'moving_objects_covered') or 0):.0f} %, DVIR "
                   f"{100 * (m('dvir', 'moving_objects_covered') or 0):.0f} %; moving-point error (camera frame): "
                   f"COLMAP {_cm(src['colmap']['dyn_cam_median_m'])} cm, conventional "
                   f"{_cm(src['conventional']['dyn_cam_median_m'])} cm, "
                   f"DVIR {_cm(src['dvir']['dyn_cam_median_m'])} cm.")
    for pose in results["poses"]:
        for c in results["summary"][pose].get("claims", []):
            out.append(f"- {pose} poses, drive level: {c['claim']}: {100 * c['delta']:+.1f} cm "
                       f"[{100 * c['ci'][0]:+.1f}, {100 * c['ci'][1]:+.1f}] over {c['n_drives']} sequences, "
                       f"{c['verdict']}.")
    runs = list(results["runs"].values())
    if runs and "colmap_run" in runs[0]:
        f = sum(r["colmap_run"]["features"] for r in runs)
        fm = sum(r["colmap_run"]["features_on_movable_segments"] for r in runs)
        out.append(f"- COLMAP's SIFT features on movable segments: {fm} of {f} ({100 * fm / max(f, 1):.1f} %, "
                   "all runs); "
                   "those it matches it cannot triangulate consistently with the fixed poses (a moving point's "
                   "rays do not meet), so its filters drop them.")
    return out
