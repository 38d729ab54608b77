"""The DVIR report: variant table, the paper's preliminary study, label agreement, degenerate inputs.

    mmemp study reports/dvir/study.toml

simulates the recipe's sequence of the frozen split (``[data] sequence``, a drive with moving
objects and a camera: ``urban_crossing_s11``) into ``DATA/stores/`` unless it is there, and writes
``dvir.json`` (every number), ``README.md`` (the protocol from the recipe, then the tables) and
``preliminary_study.png``. The reconstruction itself reads no truth; this module is evaluation and
reads it.

Preliminary study (the paper's Fig. "preliminary study", here on the supervision rather than on a
trained generator, which this stage does not have): for every radar frame, N features on moving
objects seen in the current view (N = 0, 5, ..., 30; the same features for every source, drawn
with one seed) are added to the static features, as the source reconstructed them. Each source's
points are compared in the radar frame with the exact positions of the static features and of the N picked ones (the
paper-style camera truth cloud; a picked feature a source does not reconstruct counts as missing):
Chamfer distance, modified Hausdorff distance and RPCDL at delta = 1 m (:mod:`mmemp.metrics`), and
its label matrix with the truth label (IoU, recall of real cells, precision of the cells the
moving-object points mark).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mmemp.recon.dvir import DvirConfig, Variant, solve
from mmemp.recon.evaluate import FeatureTruth, evaluate
from mmemp.recon.inputs import PoseConfig, ReconInputs
from mmemp.recon.pipeline import CONVENTIONAL, ReconConfig, radar_pose_and_velocity, reconstruct, to_radar

STUDY_SOURCES = (CONVENTIONAL, Variant.PAPER_LITERAL.value, Variant.GROUND_PLANE.value)


def variant_table(reader, pose: str = "drift", seed: int = 0) -> dict:
    """Every variant and the conventional baseline on one sequence; failing objects solved anyway (``forced``)."""
    inputs = ReconInputs.from_store(reader, pose=PoseConfig(kind=pose, seed=seed))
    rec = reconstruct(inputs, ReconConfig(variants=tuple(Variant), dvir=DvirConfig(strict=False)))
    return {"evaluation": evaluate(reader, rec), "reconstruction": rec, "quality": quality_summary(rec)}


QUALITY_KEYS = ("depth_m", "depth_sigma_m", "sv_min", "sv_next", "null_scale_alignment", "init_spread_m", "rms_px",
                "contact_rms_px", "n_outliers", "ego_nonaffine_px", "solve_ms")


QUALITY_HEAD = ("depth [m]", "depth 1-sigma [m]", "sv min", "sv next", "null-vector alignment", "init spread [m]",
                "rms [px]", "contact rms [px]", "outliers", "ego non-affine [px]", "solve [ms]")
QUALITY_NOTE = ("Per-object quality (medians over object-frames): the solved median depth and its 1-sigma; for the "
                "two-frame variants the Jacobian's smallest and next singular values, the alignment of its null "
                "vector with the two-view scale direction, and the spread of the median depth over initial depths "
                "x0.5, x1, x2:")


def quality_summary(rec) -> dict:
    """Per variant: medians of the per-object quality numbers over all object-frames."""
    out = {}
    for s, frames in rec.frames.items():
        vals: dict[str, list] = {}
        for fp in frames:
            for o in fp.objects:
                for k in QUALITY_KEYS:
                    v = o["quality"].get(k)
                    if isinstance(v, (int, float)) and np.isfinite(v):
                        vals.setdefault(k, []).append(float(v))
        if vals:
            out[s] = {k: float(np.median(v)) for k, v in vals.items()}
    return out


def mask_robustness(reader, cases=None) -> list[dict]:
    """The best variant with degraded masks (drift pose source): errors and objects solved."""
    from mmemp.recon.dvir import BEST_VARIANT
    from mmemp.recon.masks import MaskDegradation

    cases = cases or {"exact": MaskDegradation(), "eroded 2 px": MaskDegradation(erode_px=2),
                      "dilated 2 px": MaskDegradation(dilate_px=2),
                      "each object missed in 30 % of frames": MaskDegradation(miss_prob=0.3, seed=1)}
    out = []
    for name, m in cases.items():
        rec = reconstruct(ReconInputs.from_store(reader, masks=m), ReconConfig(variants=(BEST_VARIANT,)))
        ev = evaluate(reader, rec)["sources"]
        g, c = ev[BEST_VARIANT.value], ev[CONVENTIONAL]
        out.append({"masks": name, "dyn_cam_median_m": g["dyn_cam_median_m"], "trans_median_m": g["trans_median_m"],
                    "objects_ok": g["objects_ok"], "objects": g["objects"], "n_dyn_points": g["n_dyn_points"],
                    "dyn_cell_precision": g["dyn_cell_precision"], "conventional_dyn_cam_median_m":
                    c["dyn_cam_median_m"]})
    return out


def preliminary_study(reader, rec, counts=(0, 5, 10, 15, 20, 25, 30), seeds: int = 10,
                      sources=STUDY_SOURCES, delta_m: float = 1.0) -> dict:
    """Label and cloud quality against the number of dynamic features (module docstring)."""
    from mmemp.labels.matrix import agreement, label_from_points
    from mmemp.labels.truth import truth_label_matrix
    from mmemp.metrics.geometry import evaluate_clouds

    truth = FeatureTruth.from_store(reader, rec)
    frames = []
    for fi in range(len(rec.frames[CONVENTIONAL])):
        fps = {s: rec.frames[s][fi] for s in sources}
        t = fps[CONVENTIONAL].time_s
        k = fps[CONVENTIONAL].camera_frame
        moving_ids = list(truth.moving_objects(t))
        # the pool: features on moving objects seen in the current view (whether a source keeps them or not)
        seen = np.nonzero(rec.tracks.observed[:, k] & (rec.tracks.label >= 0))[0]
        pool = seen[np.isin(truth.object_id[seen], moving_ids)]
        frames.append((fi, fps, sorted(pool.tolist())))
    usable = [f for f in frames if len(f[2]) >= max(counts)]
    out = {"counts": list(counts), "seeds": seeds, "sources": list(sources), "delta_m": delta_m,
           "frames_used": [int(f[1][CONVENTIONAL].index) for f in usable],
           "metrics": {s: {m: [] for m in ("chamfer_m", "mhd_m", "rpcdl_pct", "label_iou", "label_recall",
                                           "dyn_cell_precision")} for s in sources}}
    tl = {f[1][CONVENTIONAL].index: truth_label_matrix(reader, f[1][CONVENTIONAL].index).label for f in usable}
    for n in counts:
        per_seed = {s: {m: [] for m in out["metrics"][s]} for s in sources}
        for seed in range(seeds):
            rng = np.random.default_rng(1000 * n + seed)
            acc = {s: {m: [] for m in out["metrics"][s]} for s in sources}
            for _fi, fps, common in usable:
                pick = set(rng.choice(common, size=n, replace=False).tolist()) if n else set()
                base = fps[CONVENTIONAL]
                T_true = truth.T_world_radar_true[base.index]
                v_true = truth.radar_velocity(base.index, base.time_s, None)
                # the truth cloud: exact positions of the static features and of the picked moving ones
                static_t = base.track_id[base.object_id == -1]
                tt = np.concatenate([static_t, np.array(sorted(pick), dtype=np.int64)])
                Xa, Va = truth.state(tt, base.time_s)
                fin = np.all(np.isfinite(Xa), axis=1)
                p_true, _ = to_radar(Xa[fin], Va[fin], T_true, v_true)
                for s, fp in fps.items():
                    keep = (fp.object_id == -1) | np.isin(fp.track_id, list(pick))
                    Xt, _ = truth.state(fp.track_id[keep], fp.time_s)
                    good = np.all(np.isfinite(Xt), axis=1)
                    T_est, v_est = radar_pose_and_velocity(rec.inputs, fp.time_s)
                    p_est, vr_est = to_radar(fp.points_world[keep][good], fp.velocity_world[keep][good], T_est, v_est)
                    g = evaluate_clouds(p_est, p_true, delta_m)
                    lab = label_from_points(p_est, vr_est, rec.inputs.preset, source=s, index=fp.index,
                                            time_s=fp.time_s, object_id=fp.object_id[keep][good])
                    a = agreement(lab.label, tl[fp.index])
                    mk = (lab.object_id >= 0) & (lab.range_bin >= 0)
                    prec = float("nan")
                    if mk.any():
                        marked = np.zeros_like(lab.label)
                        marked[lab.range_bin[mk], lab.doppler_bin[mk]] = True
                        prec = float((marked & tl[fp.index]).sum() / marked.sum())
                    for m, val in (("chamfer_m", g.chamfer_m), ("mhd_m", g.modified_hausdorff_m),
                                   ("rpcdl_pct", g.rpcdl_pct), ("label_iou", a["iou"]),
                                   ("label_recall", a["recall"]), ("dyn_cell_precision", prec)):
                        acc[s][m].append(np.nan if val is None else val)
            for s in sources:
                for m, vals in acc[s].items():
                    per_seed[s][m].append(float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan"))
        for s in sources:
            for m, vals in per_seed[s].items():
                v = np.asarray(vals, float)
                fin = np.isfinite(v)
                out["metrics"][s][m].append({"mean": float(v[fin].mean()) if fin.any() else None,
                                             "std": float(v[fin].std()) if fin.any() else None})
    return out


def plot_study(study: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("rpcdl_pct", "RPCDL of the VI cloud [%] (higher is better)"),
              ("chamfer_m", "Chamfer distance [m]"), ("mhd_m", "modified Hausdorff [m]"),
              ("label_iou", "label IoU with the truth label"),
              ("dyn_cell_precision", "precision of moving-object cells"))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.0 * len(panels), 3.4))
    x = np.asarray(study["counts"])
    for ax, (m, title) in zip(axes, panels):
        for s in study["sources"]:
            mean = np.array([np.nan if d["mean"] is None else d["mean"] for d in study["metrics"][s][m]])
            std = np.array([np.nan if d["std"] is None else d["std"] for d in study["metrics"][s][m]])
            ax.errorbar(x, mean, yerr=std, marker="o", capsize=3, label=s)
        ax.set_xlabel("dynamic features per frame")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        if m in ("chamfer_m", "mhd_m"):
            ax.set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"preliminary study: {study['seeds']} seeds per count, {len(study['frames_used'])} radar frames, "
                 f"delta = {study['delta_m']:g} m", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def degenerate_cases() -> list[dict]:
    """Per-object failure reasons of every variant on degenerate synthetic inputs."""
    from dataclasses import replace

    from mmemp.recon.synthetic import synthetic_window, two_frame

    win, _ = synthetic_window(n_features=20, pixel_noise_px=0.5, seed=5)
    ref = (len(win.times_s) - 1) // 2
    nan = win.uv.copy()
    nan[1:] = np.nan
    cases = {
        "one feature": replace(win, uv=win.uv[:1], track_ids=win.track_ids[:1]),
        "NaN pixels (all but one feature)": replace(win, uv=nan),
        "zero baseline (camera still)": replace(win, T_world_cv=np.repeat(win.T_world_cv[ref][None],
                                                                          len(win.times_s), axis=0)),
        "constant ego velocity": win,
        "no ground contact (mask cut by the image border)": replace(win, contact_ok=np.zeros_like(win.contact_ok)),
        "object too far (contact at the horizon)": replace(win, contour=np.where(win.contour >= 0, 240, -1)),
    }
    out = []
    for name, w in cases.items():
        for v in Variant:
            res = solve(two_frame(w) if v.two_frame else w, v)
            out.append({"case": name, "variant": v.value, "ok": bool(res.ok), "reason": res.reason})
    return out


def _f(x, spec=".3f"):
    if x is None:
        return "-"
    return format(x, ".3g") if abs(x) >= 1000 else format(x, spec)


def write_markdown(doc: dict, path: Path, recipe) -> None:
    from mmemp.studies.common import protocol_header

    n = recipe.get("data.frames", None, int)
    lines = protocol_header(recipe, "Dynamic visual-inertial reconstruction on urban_crossing",
                            sequences={"scored": [recipe.get("data.sequence", "urban_crossing_s11", str)]},
                            extra=[("Frames", f"the first {n} radar frames" if n else "the sequence's own")])
    lines += [f"Store `{doc.get('data')}`, simulated from `{doc.get('scene')}`; "
             f"pose source: VIO-like drift (seed {doc['pose_seed']}) unless noted; "
             "pixel noise 0.5 px on KLT tracks; exact instance masks. Objects that fail a degeneracy check "
             "are solved anyway here (`forced`) so that every formulation has numbers; `ok` counts the "
             "object-frames that pass every check. Medians over radar frames and features of the moving "
             "objects (the crossing car and the pedestrian).", ""]
    for pose, ev in doc["tables"].items():
        lines += [f"## Variants, pose source `{pose}`", "",
                  "| source | 3-D error, camera frame [m] | 3-D error, world [m] | translation per 0.1 s [m] | "
                  "car 3-D (cam) [m] | car transl. [m] | moving points | objects ok | "
                  "conventional on the same features [m] |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for s, m in ev["sources"].items():
            car = m["per_object"].get("crossing_car", {})
            lines.append(f"| {s} | {_f(m['dyn_cam_median_m'])} | {_f(m['dyn_median_m'])} | "
                         f"{_f(m['trans_median_m'])} | {_f(car.get('dyn_cam_median_m'))} | "
                         f"{_f(car.get('trans_median_m'))} | {m['n_dyn_points']} | "
                         f"{m['objects_ok']}/{m['objects']} | {_f(m.get('conventional_same_features_median_m'))} |")
        qs = doc.get("quality", {}).get(pose, {})
        if qs:
            lines += ["", QUALITY_NOTE, "",
                      "| source | " + " | ".join(QUALITY_HEAD) + " |", "|---|" + "---|" * len(QUALITY_HEAD)]
            for s, q in qs.items():
                lines.append(f"| {s} | " + " | ".join(_f(q.get(k), ".3g") for k in QUALITY_KEYS) + " |")
        lines += ["", "Why objects fail (first failed check, counts over object-frames):", ""]
        for s, m in ev["sources"].items():
            if m["failures"]:
                lines.append(f"- {s}: " + "; ".join(f"{k} x{v}" for k, v in m["failures"].items()))
        lines += ["", "Label agreement (means over radar frames):", "",
                  "| source | IoU vs truth | recall of real cells | precision | moving-cell recall | "
                  "moving-cell precision | IoU vs oracle (same features, exact) |", "|---|---|---|---|---|---|---|"]
        for s, m in ev["sources"].items():
            lines.append(f"| {s} | {_f(m['label_iou_truth'])} | {_f(m['label_recall_truth'])} | "
                         f"{_f(m['label_precision_truth'])} | {_f(m['dyn_cell_recall'])} | "
                         f"{_f(m['dyn_cell_precision'])} | {_f(m['label_iou_oracle'])} |")
        o = ev.get("oracle")
        if o:
            lines.append(f"| oracle (exact positions of all tracked features) | {_f(o['label_iou_truth'])} | "
                         f"{_f(o['label_recall_truth'])} | {_f(o['label_precision_truth'])} | "
                         f"{_f(o['dyn_cell_recall'])} | - | - |")
        lines.append("")
    st = doc["study"]
    if doc.get("claims"):
        from mmemp.studies.common import claims_table

        lines += ["## Claims at the drive level", "",
                  f"`mmemp.stats` over the drives of this report ({doc['claims'][0]['n_drives']}: "
                  f"`{', '.join(doc['claims'][0]['drives'])}`), Holm over the table; the claim is that the first "
                  "source's median 3-D error of moving features (camera frame) is lower. One drive cannot reach "
                  "p < 0.05 by any test over drives: the tables above describe this drive, they do not generalise.",
                  "", *claims_table(doc["claims"], scale=1.0, unit="m", spec=".3f"), ""]
    lines += ["## Preliminary study", "", "![study](preliminary_study.png)", "",
              f"{st['seeds']} seeds per count, radar frames {st['frames_used']}; mean (std over seeds).", "",
              "| dynamic features | " + " | ".join(f"{s} CD [m] | {s} MHD [m] | {s} IoU" for s in st["sources"]) + " |",
              "|---|" + "---|" * (3 * len(st["sources"]))]
    for k, n in enumerate(st["counts"]):
        row = [str(n)]
        for s in st["sources"]:
            m = st["metrics"][s]
            row += [f"{_f(m['chamfer_m'][k]['mean'])} ({_f(m['chamfer_m'][k]['std'])})",
                    f"{_f(m['mhd_m'][k]['mean'])} ({_f(m['mhd_m'][k]['std'])})",
                    f"{_f(m['label_iou'][k]['mean'])}"]
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "## Degraded masks (ground-plane, drift pose source)", "",
              "| masks | 3-D error cam [m] | translation [m] | objects ok | moving points | moving-cell precision | "
              "conventional 3-D [m] |", "|---|---|---|---|---|---|---|"]
    for m in doc.get("masks", []):
        lines.append(f"| {m['masks']} | {_f(m['dyn_cam_median_m'])} | {_f(m['trans_median_m'])} | "
                     f"{m['objects_ok']}/{m['objects']} | {m['n_dyn_points']} | {_f(m['dyn_cell_precision'])} | "
                     f"{_f(m['conventional_dyn_cam_median_m'])} |")
    lines += ["", "## Degenerate inputs", "", "| case | variant | reason |", "|---|---|---|"]
    for c in doc["degenerate"]:
        lines.append(f"| {c['case']} | {c['variant']} | {c['reason'] or 'solved (ok)'} |")
    if "benchmark" in doc:
        lines += ["", "## Solve time", "", doc["benchmark"]]
    path.write_text("\n".join(lines) + "\n")


RESULTS_FILE = "dvir.json"
#: the claims: (a, b) per pose source, the claim being that a's moving-feature error (camera frame) is lower
CLAIMS = ((Variant.GROUND_PLANE.value, CONVENTIONAL), (Variant.PAPER_LITERAL.value, CONVENTIONAL),
          (Variant.GROUND_PLANE.value, Variant.PAPER_LITERAL.value))
_FIGS = ("dyn_cam_median_m", "dyn_median_m", "trans_median_m", "static_median_m")


def _drive(results: dict) -> str:
    return Path(str(results.get("data") or "drive")).name


def metric_table(results: dict):
    """The long table: one drive (the report's store), method = ``SOURCE|POSE``, seed = the pose drift's draw
    (-1 for exact poses), one drive-level row (frame -1) of the variant table's medians [m]."""
    from mmemp.stats import long_table

    cols: dict[str, list] = {"drive": [], "frame": [], "seed": [], "method": [], **{f: [] for f in _FIGS}}
    for pose, table in results["tables"].items():
        for src, figs in table["sources"].items():
            cols["drive"].append(_drive(results))
            cols["frame"].append(-1)
            cols["seed"].append(int(results.get("pose_seed", 0)) if pose == "drift" else -1)
            cols["method"].append(f"{src}|{pose}")
            for f in _FIGS:
                cols[f].append(figs.get(f))
    return long_table(**cols)


def rejudge(results: dict, table) -> dict:
    """The :data:`CLAIMS` under each pose source judged at the drive level (one table, Holm over it); sets
    ``results["claims"]`` and ``results["stats"]``."""
    from mmemp.stats import Claim
    from mmemp.studies.common import code_version, judge_claims, provenance

    plan = [(a, b, pose) for pose in results["tables"] for a, b in CLAIMS]
    claims = [Claim(f"{a}|{pose}", f"{b}|{pose}", "dyn_cam_median_m", False,
                    name=f"{a} below {b} ({pose} poses)", spec=".3f") for a, b, pose in plan]
    results["claims"] = [{**r, "pose": pose} for (_, _, pose), r in zip(plan, judge_claims(table, claims))]
    results["stats"] = {"unit": "drive", "seeds": "one pose-drift draw; the preliminary study's feature draws are "
                        "not replicates of a method (mmemp.stats)", "code_version": code_version()}
    from mmemp.studies.common import geometry_categories

    results["geometry"] = geometry_categories(["urban_crossing_s11" if _drive(results) == "uc" else _drive(results)])
    results.setdefault("provenance", provenance([results.get("pose_seed", 0)], None,
                                                seeds_are="the VI stand-in's pose drift draw"))
    return results


#: recipe keys the study reads (docs/studies.md)
RECIPE_KEYS = ("data.sequence", "data.frames", "dvir.draws", "dvir.pose_seed", "dvir.benchmark")


def run(recipe) -> dict:
    """The variant tables (drifting VIO and true poses), the preliminary study, mask robustness and the
    degenerate cases on the recipe's sequence."""
    from mmemp.recon.output import _jsonable
    from mmemp.studies.common import split_stores
    from simtest.store import open_sequence

    name = recipe.get("data.sequence", "urban_crossing_s11", str)
    store = split_stores(recipe, [name], frames=recipe.get("data.frames", None, int))[name]
    pose_seed = recipe.get("dvir.pose_seed", 0, int)
    reader = open_sequence(store)
    tables, quality, rec_drift = {}, {}, None
    for pose in ("drift", "truth"):
        t = variant_table(reader, pose=pose, seed=pose_seed)
        tables[pose] = t["evaluation"]
        quality[pose] = t["quality"]
        if pose == "drift":
            rec_drift = t["reconstruction"]
    study = preliminary_study(reader, rec_drift, seeds=recipe.get("dvir.draws", 10, int))
    doc = {"data": recipe.display(store), "scene": recipe.display(reader.manifest.get("scene_file") or "?"),
           "pose_seed": pose_seed, "tables": tables, "quality": quality, "study": study,
           "masks": mask_robustness(reader), "degenerate": degenerate_cases()}
    if recipe.has("dvir.benchmark"):
        doc["benchmark"] = recipe.get("dvir.benchmark", None, str)
    from mmemp.studies.common import provenance

    doc = _jsonable(doc)
    doc["provenance"] = provenance([pose_seed], {name: store}, seeds_are="the VI stand-in's pose drift draw")
    return rejudge(doc, metric_table(doc))


def write(results: dict, recipe) -> None:
    """``dvir.json``, ``preliminary_study.png`` and ``README.md`` (protocol first) into the report folder."""
    out = recipe.report_dir
    out.mkdir(parents=True, exist_ok=True)
    doc = dict(results)
    for key in ("data", "scene"):  # never an absolute or temporary path in a report
        if isinstance(doc.get(key), str):
            doc[key] = recipe.display(doc[key])
    (out / "dvir.json").write_text(json.dumps(doc, indent=1) + "\n")
    plot_study(doc["study"], out / "preliminary_study.png")
    write_markdown(doc, out / "README.md", recipe)
