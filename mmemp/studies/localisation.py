"""Localisation study: why refined and truth clouds give a worse radar-odometry chain than raw CFAR.

The refinement report (reports/refine) finds the Kabsch chain of the scene-flow network slightly
worse on refined clouds than on raw CA-CFAR clouds, and worst on the radar-visible truth cloud,
the reverse of the paper's ordering. Three explanations are put to the test:

(a) out of distribution: the network (:mod:`mmemp.odometry.sceneflow`, trained on raw CA-CFAR
    clouds) sees input whose density or statistics it never saw;
(b) real points removed: the refinement also removes real points (about 5 %), and those carry the
    alignment;
(c) the truth cloud differs in kind: its points sit on the exact scatterers, far more of them
    (thousands a frame, mostly weak and near), with exact radial velocities.

Definitions. For every test drive of the split that uses "refine" the study builds, per radar
frame k, these clouds (frames before the refinement's first checked frame F-1 are raw in every
variant except the truth ones, as in the refinement report):

* ``raw``: the CFAR points of the store;
* ``refined``: raw minus the points the shipped ghost classifier marks at its validation
  threshold (Algorithm 1 over the F-1 earlier frames aligned by the flow network on raw clouds);
* ``random_matched``: raw minus as many points as the refinement removes in that frame, drawn at
  random (one draw per recipe seed) - the same loss of density without the choice;
* ``oracle_ghosts``: raw minus exactly its ghost points (truth labels);
* ``real_removed_matched``: raw minus as many random *real* points as the frame has ghosts (per
  seed): against ``oracle_ghosts``, whether a ghost carries as much of the alignment as a real point
  (a mirror image of a static reflector is itself a static point of the world);
* ``ghosts_only``: the ghost points alone (whether they hold a chain on their own);
* ``refined_put_back``: the refinement with its false removals (marked points that are not ghosts)
  put back: raw minus the marked ghosts;
* ``truth``: the radar-visible truth cloud (:meth:`SequenceData.truth_cloud`);
* ``truth_matched``: the truth cloud subsampled at random to the raw cloud's point count (per seed);
* ``truth_matched_noisy``: the same with Gaussian radial-velocity noise of the raw cloud's own
  Doppler scatter added (the robust standard deviation, 1.4826 MAD, of the raw points' residuals
  against their Doppler ego velocity, pooled over the drive), so that only the exactness of the
  truth's velocities is taken away.

and estimates the consecutive-frame transforms ``T_p^c`` with four estimators:

* ``flow``: the shipped network + weighted Kabsch (the report's chain);
* ``doppler``: the translation the previous cloud's Doppler ego velocity gives (no network, no
  rotation: the prior the network starts from);
* ``icp``: point-to-point ICP from the identity (no learning; the report's "ICP raw");
* ``icp_prior``: the same ICP started from the Doppler prior (geometry alone, with the network's
  starting point).

Figures. ATE RMSE [m] of each chain with evo after SE(3) alignment
(:func:`mmemp.odometry.metrics.ate`, as the refinement report), per drive, with medians over drives;
per-frame translation error [cm] of ``T_p^c`` against the exact transform. Each variant is compared
to ``raw`` under the same estimator by a paired Wilcoxon signed-rank test over drives (ATE) and over
frames (per-frame error). Random variants are averaged over the seeds before the test; their
medians are reported as mean +- std over the seeds. The network's input statistics per variant
(points, range, SNR, Doppler residual of the points it keeps, and the two-sample
Kolmogorov-Smirnov distance of each against raw) measure how far a variant is from its training
distribution.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mmemp.studies.recipe import Recipe

__all__ = ["ESTIMATORS", "VARIANTS", "drive_results", "run", "summarise", "write"]

VARIANTS = ("raw", "refined", "random_matched", "oracle_ghosts", "real_removed_matched", "ghosts_only",
            "refined_put_back", "truth", "truth_matched", "truth_matched_noisy")
SEEDED = ("random_matched", "real_removed_matched", "truth_matched", "truth_matched_noisy")
ESTIMATORS = ("flow", "doppler", "icp", "icp_prior")
VERSION = 2  # bump when the per-drive computation changes (invalidates the cache)

_LABELS = {"raw": "raw CFAR", "refined": "refined", "random_matched": "raw - random (matched count)",
           "oracle_ghosts": "raw - truth ghosts", "real_removed_matched": "raw - real points (as many as ghosts)",
           "ghosts_only": "truth ghosts only", "refined_put_back": "refined, false removals put back",
           "truth": "truth cloud", "truth_matched": "truth at raw density",
           "truth_matched_noisy": "truth at raw density + raw Doppler noise"}

RECIPE_KEYS = ("stores", "points", "classifier", "flow_model", "drives")


def _r(x, n: int = 4):
    return None if x is None or not np.isfinite(x) else round(float(x), n)


# --- clouds -----------------------------------------------------------------------------------------


def refinement_marks(seq, T_flow: np.ndarray, classifier) -> list[np.ndarray]:
    """[K] bool arrays: the points of each raw cloud the classifier marks (all False before frame F-1)."""
    from mmemp.refine.evaluate import refine_frame

    cfg = classifier.config.refine_config()
    F = cfg.stability.frames
    marks = [np.zeros(len(c), bool) for c in seq.clouds]
    for k in range(F - 1, len(seq.clouds)):
        marks[k] = np.asarray(refine_frame(seq, seq.clouds, T_flow, k, cfg, classifier=classifier)["spurious"], bool)
    return marks


def _drop_random(cloud, n: int, rng: np.random.Generator):
    keep = np.ones(len(cloud), bool)
    if n > 0:
        keep[rng.choice(len(cloud), min(n, len(cloud)), replace=False)] = False
    return cloud.select(keep)


def _drop_real(cloud, rng: np.random.Generator):
    """The cloud minus as many random real points as it has ghosts."""
    real = np.nonzero(np.asarray(cloud.is_real, bool))[0]
    n = min(int(np.asarray(cloud.is_ghost, bool).sum()), len(real))
    keep = np.ones(len(cloud), bool)
    keep[rng.choice(real, n, replace=False)] = False
    return cloud.select(keep)


def _subsample(cloud, n: int, rng: np.random.Generator):
    if len(cloud) <= n:
        return cloud
    return cloud.select(np.sort(rng.choice(len(cloud), n, replace=False)))


def doppler_scatter_mps(clouds: list) -> float:
    """Robust standard deviation (1.4826 MAD) [m/s] of the points' radial-velocity residuals against each
    frame's Doppler ego velocity, pooled over the clouds."""
    from mmemp.odometry.sceneflow import doppler_ego_velocity

    res = np.concatenate([doppler_ego_velocity(c.xyz_m, c.radial_velocity_mps)[1] for c in clouds if len(c) >= 3])
    return float(1.4826 * np.median(np.abs(res - np.median(res))))


def _with_velocity_noise(cloud, sigma_mps: float, rng: np.random.Generator):
    from mmemp.pointcloud import PointCloud

    a = cloud.arrays()
    a["radial_velocity_mps"] = a["radial_velocity_mps"] + rng.normal(0.0, sigma_mps, len(cloud))
    return PointCloud(**a)


def variant_clouds(seq, marks: list[np.ndarray], truth: list, seeds: tuple[int, ...], first: int) -> dict[str, list]:
    """Every variant's K clouds: name -> clouds, the seeded variants as ``name@seed``.

    ``first``: the first frame position the refinement checks (F - 1); the oracle removal starts there too.
    """
    raw = seq.clouds
    out: dict[str, list] = {"raw": list(raw)}
    out["refined"] = [c.select(~m) for c, m in zip(raw, marks)]
    out["oracle_ghosts"] = [c.select(~np.asarray(c.is_ghost, bool)) if k >= first else c for k, c in enumerate(raw)]
    out["refined_put_back"] = [c.select(~(m & np.asarray(c.is_ghost, bool))) for c, m in zip(raw, marks)]
    out["ghosts_only"] = [c.select(np.asarray(c.is_ghost, bool)) if k >= first else c for k, c in enumerate(raw)]
    out["truth"] = list(truth)
    for s in seeds:
        rng = np.random.default_rng(s)
        out[f"random_matched@{s}"] = [_drop_random(c, int(m.sum()), rng) for c, m in zip(raw, marks)]
        rng = np.random.default_rng(3000 + s)
        out[f"real_removed_matched@{s}"] = [_drop_real(c, rng) if k >= first else c for k, c in enumerate(raw)]
        rng = np.random.default_rng(1000 + s)
        out[f"truth_matched@{s}"] = [_subsample(t, len(c), rng) for t, c in zip(truth, raw)]
    sigma = doppler_scatter_mps(raw)
    for s in seeds:
        rng = np.random.default_rng(2000 + s)
        out[f"truth_matched_noisy@{s}"] = [_with_velocity_noise(t, sigma, rng) for t in out[f"truth_matched@{s}"]]
    return out


# --- estimators --------------------------------------------------------------------------------------


def transforms(seq, clouds: list, estimator: str, flow) -> np.ndarray:
    """[K-1, 4, 4] ``T_p^c`` of consecutive clouds by one estimator (:data:`ESTIMATORS`)."""
    from mmemp.odometry.kabsch import icp
    from mmemp.refine.evaluate import frame_transforms

    if estimator == "flow":
        return frame_transforms(seq, "flow", flow_model=flow, clouds=clouds)
    if estimator == "doppler":
        return frame_transforms(seq, "doppler", clouds=clouds)
    if estimator == "icp":
        return frame_transforms(seq, "icp", clouds=clouds)
    if estimator == "icp_prior":
        T0 = frame_transforms(seq, "doppler", clouds=clouds)
        return np.stack([icp(clouds[k - 1].xyz_m, clouds[k].xyz_m, T0[k - 1]) for k in range(1, len(clouds))])
    raise ValueError(f"unknown estimator {estimator!r}; known: {', '.join(ESTIMATORS)}")


def input_stats(clouds: list, flow) -> dict:
    """What the network is fed: pooled per-point range [m], SNR [dB], |Doppler residual| [m/s] of the
    points :meth:`FlowModel.prepare` keeps, and the points per frame before and after its subsampling."""
    rng_m, snr, res, n_in, n_kept = [], [], [], [], []
    for c in clouds:
        p = flow.prepare(c.xyz_m, c.radial_velocity_mps, c.snr_db)
        n_in.append(len(c))
        n_kept.append(len(p["index"]))
        rng_m.append(np.linalg.norm(p["x"], axis=1))
        snr.append(np.asarray(c.snr_db)[p["index"]])
        res.append(np.abs(p["f"][:, 5]) * 2.0)
    return {"points": np.array(n_in), "kept": np.array(n_kept), "range_m": np.concatenate(rng_m),
            "snr_db": np.concatenate(snr), "doppler_residual_mps": np.concatenate(res)}


# --- one drive -----------------------------------------------------------------------------------------


def drive_results(store: Path, points: str, seeds: tuple[int, ...], flow, classifier) -> dict:
    """Every variant x estimator on one store: ATE, per-frame errors, point counts, network-input stats."""
    from scipy.stats import ks_2samp

    from mmemp.odometry.lie import se3_error
    from mmemp.odometry.metrics import ate, chain
    from mmemp.refine.evaluate import frame_transforms
    from mmemp.refine.sequence import load_sequence

    seq = load_sequence(store, cfar=points)
    first = classifier.config.refine_config().stability.frames - 1
    T_true = frame_transforms(seq, "truth")
    T_flow_raw = frame_transforms(seq, "flow", flow_model=flow)
    marks = refinement_marks(seq, T_flow_raw, classifier)
    truth = [seq.truth_cloud(k) for k in range(len(seq.frames))]
    clouds = variant_clouds(seq, marks, truth, seeds, first)
    T0 = seq.T_world_radar[0]
    out: dict = {"frames": len(seq.frames), "first_checked": first, "variants": {}}
    # how the refinement's removals split (checked frames)
    ghost = np.concatenate([np.asarray(c.is_ghost, bool) for c in seq.clouds[first:]])
    real = np.concatenate([np.asarray(c.is_real, bool) for c in seq.clouds[first:]])
    m = np.concatenate(marks[first:])
    out["refinement"] = {"points": int(len(m)), "marked": int(m.sum()), "marked_ghost": int((m & ghost).sum()),
                         "marked_real": int((m & real).sum()), "ghosts": int(ghost.sum()), "real": int(real.sum())}
    raw_stats = None
    for name, cl in clouds.items():
        rec: dict = {}
        for est in ESTIMATORS:
            if est == "icp" and name.split("@")[0] not in ("raw", "refined", "truth"):
                continue  # ICP from the identity fails on every cloud (metres); three rows show it
            T = transforms(seq, cl, est, flow)
            et, er = se3_error(T, T_true)
            a = ate(chain(T, T0), seq.T_world_radar, seq.time_s)
            rec[est] = {"ate_rmse_m": a["rmse_m"], "alignment": a["alignment"],
                        "frame_trans_cm": [round(100 * float(x), 3) for x in et],
                        "frame_rot_deg": [round(float(np.degrees(x)), 4) for x in er]}
        st = input_stats(cl, flow)
        if name == "raw":
            raw_stats = st
        stats = {"points_median": _r(np.median(st["points"]), 1), "kept_median": _r(np.median(st["kept"]), 1),
                 "range_m_median": _r(np.median(st["range_m"]), 2), "snr_db_median": _r(np.median(st["snr_db"]), 2),
                 "doppler_residual_mps_median": _r(np.median(st["doppler_residual_mps"]), 3)}
        for key in ("range_m", "snr_db", "doppler_residual_mps"):
            stats[f"ks_{key}"] = _r(ks_2samp(st[key], raw_stats[key]).statistic, 3)
        rec["input"] = stats
        out["variants"][name] = rec
    return out


# --- pooling ---------------------------------------------------------------------------------------------


def _per_drive(drives: dict, variant: str, est: str, seeds) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """(ATE [D] averaged over seeds, per-frame errors [sum frames] averaged over seeds, per-seed ATE [S][D])."""
    keys = [f"{variant}@{s}" for s in seeds] if variant in SEEDED else [variant]
    per_seed_ate, per_seed_frames = [], []
    for k in keys:
        recs = [d["variants"][k].get(est) for d in drives.values()]
        if any(r is None for r in recs):
            return np.zeros(0), np.zeros(0), []
        per_seed_ate.append(np.array([r["ate_rmse_m"] for r in recs]))
        per_seed_frames.append(np.concatenate([r["frame_trans_cm"] for r in recs]))
    return np.mean(per_seed_ate, 0), np.mean(per_seed_frames, 0), per_seed_ate


def _wilcoxon(a: np.ndarray, b: np.ndarray) -> dict:
    from scipy.stats import wilcoxon

    d = np.asarray(a) - np.asarray(b)
    if len(d) == 0 or not np.any(d != 0):
        return {"n": int(len(d)), "p": None, "median_diff": _r(np.median(d)) if len(d) else None}
    r = wilcoxon(a, b)
    return {"n": int(len(d)), "p": float(r.pvalue), "median_diff": _r(np.median(d)),
            "worse_in": int((d > 0).sum())}


def summarise(drives: dict, seeds: tuple[int, ...]) -> dict:
    """Medians over drives and paired tests against ``raw`` for each variant x estimator."""
    table: dict = {}
    for v in VARIANTS:
        table[v] = {}
        for est in ESTIMATORS:
            ate_d, frames, per_seed = _per_drive(drives, v, est, seeds)
            if len(ate_d) == 0:
                continue
            raw_d, raw_f, _ = _per_drive(drives, "raw", est, seeds)
            rot = np.concatenate([d["variants"][k][est]["frame_rot_deg"] for d in drives.values()
                                  for k in ([f"{v}@{s}" for s in seeds] if v in SEEDED else [v])])
            row = {"ate_median_m": _r(np.median(ate_d)), "frame_cm_median": _r(np.median(frames), 3),
                   "frame_rot_deg_median": _r(np.median(rot), 4),
                   "ate_per_drive_m": {n: _r(x) for n, x in zip(drives, ate_d)}}
            if len(per_seed) > 1:
                med = [np.median(x) for x in per_seed]
                row["ate_median_m_seeds"] = {"mean": _r(np.mean(med)), "std": _r(np.std(med, ddof=1))}
            if v != "raw":
                row["vs_raw_drives"] = _wilcoxon(ate_d, raw_d)
                row["vs_raw_frames"] = _wilcoxon(frames, raw_f)
            table[v][est] = row
    # the two direct questions: refined against matched random removal (is it the choice of points or
    # the count?), and truth against truth at raw density (is it the density?)
    pairs = {"refined_vs_random_matched": ("refined", "random_matched"),
             "ghosts_removed_vs_real_removed": ("oracle_ghosts", "real_removed_matched"),
             "refined_vs_put_back": ("refined", "refined_put_back"),
             "truth_vs_truth_matched": ("truth", "truth_matched"),
             "truth_matched_vs_raw": ("truth_matched", "raw")}
    tests: dict = {}
    for key, (a, b) in pairs.items():
        tests[key] = {}
        for est in ESTIMATORS:
            A, Af, _ = _per_drive(drives, a, est, seeds)
            B, Bf, _ = _per_drive(drives, b, est, seeds)
            if len(A) and len(B):
                tests[key][est] = {"drives": _wilcoxon(A, B), "frames": _wilcoxon(Af, Bf)}
    inputs = {v: {k: _r(np.median([d["variants"][kk]["input"][k] for d in drives.values()
                                    for kk in ([f"{v}@{s}" for s in seeds] if v in SEEDED else [v])]), 3)
                  for k in next(iter(drives.values()))["variants"]["raw"]["input"]} for v in VARIANTS}
    ref = [d["refinement"] for d in drives.values()]
    tot = {k: int(sum(r[k] for r in ref)) for k in ref[0]}
    return {"table": table, "tests": tests, "inputs": inputs, "refinement": tot}


# --- the study ------------------------------------------------------------------------------------------


def _digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def run(recipe: Recipe) -> dict:
    """Score every variant x estimator on the split's refinement test drives (cached per drive under
    DATA/localisation/)."""
    from mmemp.errors import MmempError
    from mmemp.odometry.sceneflow import DEFAULT_WEIGHTS as FLOW_WEIGHTS
    from mmemp.odometry.sceneflow import FlowModel
    from mmemp.refine.classifier import DEFAULT_WEIGHTS as CLF_WEIGHTS
    from mmemp.refine.classifier import GhostClassifier
    from mmemp.split import load_split

    stores = Path(recipe.get("stores", recipe.data_dir, Path))
    points = recipe.get("points", "ca-cfar", str)
    seeds = tuple(int(s) for s in recipe.seeds)
    clf_path = Path(recipe.get("classifier", CLF_WEIGHTS, Path))
    flow_path = Path(recipe.get("flow_model", FLOW_WEIGHTS, Path))
    only = recipe.get("drives", [], list)
    split = load_split(recipe.split)
    test = [s for s in split.sequences("test", uses="refine") if not only or s.name in only]
    if not test:
        raise MmempError(f"{recipe.report_dir / 'study.toml'}: [drives] no test drive of the split is selected")
    missing = [s.name for s in test if not (stores / s.name / "manifest.json").exists()]
    if missing:
        raise MmempError(f"{recipe.report_dir / 'study.toml'}: [stores] no store for {', '.join(missing)} under the "
                         "stores folder; make them with `mmemp study reports/refine/study.toml --data DIR` (its data "
                         "step) and point `stores` (or --data) at DIR")
    flow = FlowModel.load(flow_path)
    clf = GhostClassifier.load(clf_path)
    key = {"version": VERSION, "points": points, "seeds": list(seeds), "flow": _digest(Path(flow_path)),
           "classifier": _digest(Path(clf_path))}
    cache = Path(recipe.data_dir) / "localisation"
    cache.mkdir(parents=True, exist_ok=True)
    drives: dict = {}
    t0 = time.time()
    for s in test:
        f = cache / f"{s.name}.json"
        if f.exists():
            doc = json.loads(f.read_text())
            if doc.get("key") == key:
                drives[s.name] = doc["result"]
                continue
        res = drive_results(stores / s.name, points, seeds, flow, clf)
        res["unseen"] = bool(s.unseen)
        f.write_text(json.dumps({"key": key, "result": res}) + "\n")
        drives[s.name] = res
        print(f"localisation: {s.name} done ({time.time() - t0:.0f} s)", file=sys.stderr)
    first = next(iter(drives.values()))["first_checked"]
    protocol = {"split": split.name, "test": [s.name for s in test], "unseen": [s.name for s in test if s.unseen],
                "points": points, "seeds": list(seeds), "flow_model": flow.info.get("stores", None),
                "classifier": {k: clf.info.get(k) for k in ("seed", "feature_set") if k in clf.info},
                "classifier_threshold": _r(clf.threshold), "first_checked_frame": first}
    from mmemp.studies.common import code_version

    results = {"protocol": protocol, "drives": drives, "summary": summarise(drives, seeds),
               "code_version": code_version()}
    return rejudge(results, metric_table(results))


RESULTS_FILE = "summary.json"
#: the direct comparisons of the summary: key -> (a, b), the claim being that a localises better than b
PAIRS = {"refined_vs_random_matched": ("refined", "random_matched"),
         "ghosts_removed_vs_real_removed": ("oracle_ghosts", "real_removed_matched"),
         "refined_vs_put_back": ("refined", "refined_put_back"),
         "truth_vs_truth_matched": ("truth", "truth_matched"),
         "truth_matched_vs_raw": ("truth_matched", "raw")}


def metric_table(results: dict):
    """The long table: drive = test drive, method = cloud variant, seed = the control's draw (-1 for the unseeded
    variants); per estimator ``EST:ate_rmse_m`` (one drive-level row, frame -1) and ``EST:frame_trans_cm`` (one row
    per frame pair)."""
    from mmemp.stats import long_table

    cols: dict[str, list] = {"drive": [], "frame": [], "seed": [], "method": [],
                             **{f"{e}:{k}": [] for e in ESTIMATORS for k in ("ate_rmse_m", "frame_trans_cm")}}
    for drive, d in results["drives"].items():
        for key, rec in d["variants"].items():
            variant, _, seed = key.partition("@")
            seed = int(seed) if seed else -1
            n = max((len(rec[e]["frame_trans_cm"]) for e in ESTIMATORS if e in rec), default=0)
            for frame in range(-1, n):
                cols["drive"].append(drive)
                cols["frame"].append(frame)
                cols["seed"].append(seed)
                cols["method"].append(variant)
                for e in ESTIMATORS:
                    r = rec.get(e)
                    cols[f"{e}:ate_rmse_m"].append(r["ate_rmse_m"] if r is not None and frame < 0 else None)
                    cols[f"{e}:frame_trans_cm"].append(r["frame_trans_cm"][frame] if r is not None and frame >= 0
                                                       else None)
    return long_table(**cols)


def rejudge(results: dict, table) -> dict:
    """Per estimator, one table of claims on ATE (every variant against raw, and the direct comparisons), judged at
    the drive level (:func:`mmemp.studies.common.judge_claims`, Holm within the estimator's table); sets
    ``results["summary"]["claims"]`` (estimator -> list)."""
    from mmemp.stats import Claim
    from mmemp.studies.common import code_version, judge_claims

    methods = set(table["method"].to_pylist())
    out = {}
    for est in ESTIMATORS:
        col = f"{est}:ate_rmse_m"
        have = {m for m in methods if any(v is not None and v == v for v, mm in
                                          zip(table[col].to_pylist(), table["method"].to_pylist()) if mm == m)}
        pairs = [(f"{v}_vs_raw", v, "raw") for v in VARIANTS if v != "raw"] + [(k, a, b) for k, (a, b) in PAIRS.items()]
        pairs = [(k, a, b) for i, (k, a, b) in enumerate(pairs) if a in have and b in have
                 and (a, b) not in [(x, y) for _, x, y in pairs[:i]]]
        claims = [Claim(a, b, col, False, name=f"{_LABELS[a]} localises better than {_LABELS[b]}", spec=".2f")
                  for _, a, b in pairs]
        out[est] = [{**r, "key": k} for (k, _, _), r in zip(pairs, judge_claims(table, claims))]
    results["summary"]["claims"] = out
    results["stats"] = {"unit": "drive", "seeds": "replicates of the controls' random draws (mmemp.stats)",
                        "code_version": code_version()}
    return results


def _p(t: dict | None) -> str:
    if not t or t.get("p") is None:
        return "-"
    return f"{t['p']:.1e}" if t["p"] < 1e-3 else f"{t['p']:.3f}"


def _fig(results: dict, path: Path) -> None:
    """Per drive, each variant's ATE over raw's under the same estimator (log scale; 1 = as good as raw)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tab = results["summary"]["table"]
    ests = [e for e in ESTIMATORS if e != "icp"]
    drives = list(results["drives"])
    fig, axes = plt.subplots(1, len(ests), figsize=(4.4 * len(ests), 4.6), sharey=True)
    cmap = plt.get_cmap("tab10")
    for ax, est in zip(axes, ests):
        names = [v for v in VARIANTS if est in tab[v] and v != "ghosts_only"]  # ghosts alone: 10-100x, in the table
        raw = np.array([tab["raw"][est]["ate_per_drive_m"][d] for d in drives])
        for j, d in enumerate(drives):
            y = [tab[v][est]["ate_per_drive_m"][d] / raw[j] for v in names]
            ax.plot(range(len(names)), y, "-o", color=cmap(j % 10), ms=3, lw=0.7, alpha=0.7,
                    label=d if est == ests[0] else None)
        med = [np.median([tab[v][est]["ate_per_drive_m"][d] / raw[j] for j, d in enumerate(drives)]) for v in names]
        ax.plot(range(len(names)), med, "k_", ms=18, mew=2.5, label="median" if est == ests[0] else None)
        ax.axhline(1.0, color="0.5", lw=0.8)
        ax.set_xticks(range(len(names)), [_LABELS[n] for n in names], rotation=60, ha="right", fontsize=7)
        ax.set_yscale("log")
        ax.set_title({"flow": "scene-flow network", "doppler": "Doppler prior alone",
                      "icp_prior": "ICP from the Doppler prior"}[est])
    axes[0].set_ylabel("ATE / raw CFAR's ATE (same drive)")
    axes[0].legend(fontsize=6, ncol=2)
    fig.suptitle("Radar odometry on the test drives: each cloud variant against raw CFAR")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _protocol_lines(results: dict, recipe: Recipe) -> list[str]:
    from mmemp.studies.common import protocol_header

    p = results["protocol"]
    return protocol_header(
        recipe, "Localisation: which clouds make a good radar-odometry chain, and why",
        sequences={"test drives (refinement data)": p["test"], "of these, unseen geometry": p["unseen"]},
        extra=[("Models", "nothing is trained or tuned here: the shipped scene-flow network (trained on the "
                          "split's train drives) and the shipped ghost classifier (position-free, seed 0) at its "
                          f"validation threshold {p['classifier_threshold']}"),
               ("Points", f"{p['points'].upper()} of each store (DATA/NAME/points/{p['points']}); the refinement "
                          f"checks frames from position {p['first_checked_frame']} on (F - 1 earlier frames aligned "
                          "by the flow network on raw clouds); earlier frames are raw in every non-truth variant"),
               ("Seed use", "the random draws of the matched-removal, matched-density and Doppler-noise controls "
                            "(their medians: mean ± std over the seeds; the tests use the per-drive or per-frame "
                            "mean over the seeds)"),
               ("Figures", "ATE: RMSE of the chained `T_p^c` after SE(3) Umeyama alignment (evo, as the refinement "
                           "report); per-frame error: translation of `inv(T_true) T_est` of each consecutive pair; "
                           "paired Wilcoxon signed-rank tests against `raw` under the same estimator, over drives "
                           "(ATE) and over frames"),
               ("Data", "DATA is the folder of the refinement stores (the data step of `mmemp study "
                        "reports/refine/study.toml --data DATA`); per-drive results are cached under "
                        "DATA/localisation/")])


def write(results: dict, recipe: Recipe) -> None:
    """summary.json, ate_by_variant.png and README.md into recipe.report_dir."""
    from mmemp.studies.common import fmt_ci, fmt_p, write_report_files

    out = Path(recipe.report_dir)
    write_report_files(out, metric_table(results))
    (out / "summary.json").write_text(json.dumps(results, indent=1) + "\n")
    _fig(results, out / "ate_by_variant.png")
    S = results["summary"]
    tab, tests = S["table"], S["tests"]
    L = _protocol_lines(results, recipe)
    ref = S["refinement"]
    L += ["## The refinement's removals (checked frames, all drives)", "",
          f"{ref['marked']} of {ref['points']} points marked ({100 * ref['marked'] / max(ref['points'], 1):.1f} %): "
          f"{ref['marked_ghost']} ghosts ({100 * ref['marked_ghost'] / max(ref['ghosts'], 1):.1f} % of the ghosts), "
          f"{ref['marked_real']} real ({100 * ref['marked_real'] / max(ref['real'], 1):.1f} % of the real points).", ""]
    L += ["## ATE RMSE [m], median over the test drives (p: paired Wilcoxon against raw over drives / frames)", "",
          "| clouds | " + " | ".join(ESTIMATORS) + " |", "|---|" + "---|" * len(ESTIMATORS)]
    for v in VARIANTS:
        cells = []
        for est in ESTIMATORS:
            r = tab[v].get(est)
            if r is None:
                cells.append("-")
                continue
            s = f"{r['ate_median_m']:.2f}"
            if "ate_median_m_seeds" in r:
                s = f"{r['ate_median_m_seeds']['mean']:.2f} ± {r['ate_median_m_seeds']['std']:.2f}"
            if v != "raw":
                s += f" (p {_p(r['vs_raw_drives'])} / {_p(r['vs_raw_frames'])})"
            cells.append(s)
        L.append(f"| {_LABELS[v]} | " + " | ".join(cells) + " |")
    L += ["", "Per-frame translation error [cm], median over all test frames:", "",
          "| clouds | " + " | ".join(ESTIMATORS) + " |", "|---|" + "---|" * len(ESTIMATORS)]
    for v in VARIANTS:
        L.append(f"| {_LABELS[v]} | " + " | ".join(f"{tab[v][e]['frame_cm_median']:.1f}" if e in tab[v] else "-"
                                                      for e in ESTIMATORS) + " |")
    L += ["", "Per-frame rotation error [deg], median over all test frames (the Doppler prior has no rotation: its "
          "column is the true per-frame rotation of these drives):", "",
          "| clouds | " + " | ".join(ESTIMATORS) + " |", "|---|" + "---|" * len(ESTIMATORS)]
    for v in VARIANTS:
        L.append(f"| {_LABELS[v]} | " + " | ".join(f"{tab[v][e]['frame_rot_deg_median']:.3f}" if e in tab[v] else "-"
                                                      for e in ESTIMATORS) + " |")
    L += ["", "Per drive, flow network (ATE RMSE [m]; seeded variants: mean over seeds):", "",
          "| drive | " + " | ".join(_LABELS[v] for v in VARIANTS) + " |", "|---|" + "---|" * len(VARIANTS)]
    for n in results["drives"]:
        L.append(f"| {n} | " + " | ".join(f"{tab[v]['flow']['ate_per_drive_m'][n]:.2f}" for v in VARIANTS) + " |")
    L += ["", "## What the network is fed (median per frame or per kept point; KS: distance to raw's distribution)",
          "", "| clouds | points | kept (<= 256) | range m | SNR dB | abs Doppler residual m/s | KS range | KS SNR | "
          "KS residual |", "|---|---|---|---|---|---|---|---|---|"]
    for v in VARIANTS:
        s = S["inputs"][v]
        L.append(f"| {_LABELS[v]} | {s['points_median']:.0f} | {s['kept_median']:.0f} | {s['range_m_median']:.1f} | "
                 f"{s['snr_db_median']:.1f} | {s['doppler_residual_mps_median']:.3f} | {s['ks_range_m']:.2f} | "
                 f"{s['ks_snr_db']:.2f} | {s['ks_doppler_residual_mps']:.2f} |")
    L += ["", "## Direct comparisons (paired Wilcoxon p over drives / frames; median difference of ATE [m])", "",
          "| comparison | " + " | ".join(ESTIMATORS) + " |", "|---|" + "---|" * len(ESTIMATORS)]
    names = {"refined_vs_random_matched": "refined vs matched random removal",
             "ghosts_removed_vs_real_removed": "ghosts removed vs as many real points removed",
             "refined_vs_put_back": "refined vs refined with false removals put back",
             "truth_vs_truth_matched": "truth vs truth at raw density",
             "truth_matched_vs_raw": "truth at raw density vs raw"}
    for k, row in tests.items():
        cells = []
        for est in ESTIMATORS:
            t = row.get(est)
            cells.append("-" if t is None else f"{t['drives']['median_diff']:+.2f} m (p {_p(t['drives'])} / "
                         f"{_p(t['frames'])})")
        L.append(f"| {names[k]} | " + " | ".join(cells) + " |")
    L += ["", "## Verdicts at the drive level (ATE)", "",
          "Each test drive one unit; seeded controls' draws are replicates whose spread enters the test "
          "(`mmemp.stats`, docs/metrics.md): sign-flip over drive means and a t over drive and seed variance, "
          "two-level bootstrap CI (95 %), Holm within each estimator's table. The claim is that the first cloud "
          "localises better (lower ATE) than the second. The Wilcoxon p above are superseded, printed for "
          "comparison (the per-frame ones treat frames as independent).", "",
          "| estimator | claim | a - b ATE m [95 % CI] | drives | seeds a / b | p (Holm) | MDE m | verdict |",
          "|---|---|---:|---:|---:|---:|---:|---|"]
    for est, cs in S.get("claims", {}).items():
        for c in cs:
            L.append(f"| {est} | {c['claim']} | {c['delta']:+.2f} {fmt_ci(c['ci'])} | {c['n_drives']} | "
                     f"{' / '.join(str(v) for v in c['n_seeds'].values())} | {fmt_p(c['p_holm'])} | "
                     f"{'-' if c['mde'] is None else format(c['mde'], '.2f')} | {c['verdict']} |")
    L += ["", "## Reading", ""] + findings(results) + ["",
          "Figure: `ate_by_variant.png` (per drive, each variant's ATE over raw's under the same estimator). "
          "Numbers: `summary.json`. The design note: docs/localisation.md.", ""]
    (out / "README.md").write_text("\n".join(L))


def findings(results: dict) -> list[str]:
    """Sentences read off the results (every figure quoted is in the tables above)."""
    tab, tests = results["summary"]["table"], results["summary"]["tests"]

    def med(v, e):
        r = tab[v][e]
        return r["ate_median_m_seeds"]["mean"] if "ate_median_m_seeds" in r else r["ate_median_m"]

    out = []
    for est, what in (("flow", "the network"), ("doppler", "the Doppler prior alone"),
                      ("icp_prior", "ICP from the Doppler prior")):
        order = sorted(VARIANTS, key=lambda v: med(v, est))
        out.append(f"- Under {what} the ordering (best first) is: " + ", ".join(
            f"{_LABELS[v]} {med(v, est):.2f} m" for v in order) + ".")
    t = tests["refined_vs_random_matched"]["flow"]
    out.append(f"- Refined against the same number of random removals (network): median difference "
               f"{t['drives']['median_diff']:+.2f} m, p {_p(t['drives'])} over drives, {_p(t['frames'])} over frames.")
    for v in ("oracle_ghosts", "real_removed_matched", "ghosts_only", "refined_put_back", "truth", "truth_matched",
              "truth_matched_noisy"):
        out.append(f"- {_LABELS[v]}: network {med(v, 'flow'):.2f} m against raw {med('raw', 'flow'):.2f} m "
                   f"(p {_p(tab[v]['flow']['vs_raw_drives'])} over drives); Doppler prior alone "
                   f"{med(v, 'doppler'):.2f} m against {med('raw', 'doppler'):.2f} m "
                   f"(p {_p(tab[v]['doppler']['vs_raw_drives'])}).")
    inp = results["summary"]["inputs"]
    out.append(f"- The network's input: raw {inp['raw']['points_median']:.0f} points a frame (it keeps "
               f"{inp['raw']['kept_median']:.0f}, median range {inp['raw']['range_m_median']:.1f} m); refined "
               f"{inp['refined']['points_median']:.0f}; truth {inp['truth']['points_median']:.0f} (it keeps "
               f"{inp['truth']['kept_median']:.0f}, the strongest, median range "
               f"{inp['truth']['range_m_median']:.1f} m).")
    fr = {v: tab[v]["flow"]["frame_cm_median"] for v in ("raw", "truth")}
    dp = {v: tab[v]["doppler"]["frame_cm_median"] for v in ("raw", "truth")}
    out.append(f"- Per frame, the network against its own Doppler prior: raw {fr['raw']:.1f} against "
               f"{dp['raw']:.1f} cm, "
               f"truth {fr['truth']:.1f} against {dp['truth']:.1f} cm (the prior has no rotation; the test drives are "
               "straight).")
    t = tests["truth_vs_truth_matched"]["flow"]
    out.append(f"- Truth against truth at raw density (network): median difference "
               f"{t['drives']['median_diff']:+.2f} m, p {_p(t['drives'])} over drives, {_p(t['frames'])} over frames.")
    return out
