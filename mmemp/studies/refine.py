"""The refinement report under the frozen protocol: ``mmemp study reports/refine/study.toml``.

The recipe's data step simulates every ``uses = ["refine"]`` sequence of the frozen split
(``scenes/splits/frozen.toml``) into ``DATA/NAME`` (ego-moving radar + IMU drives; their scene files
into ``DATA/scenes/``); a second run keeps complete stores. The protocol (docs/protocol.md):

* the ghost classifiers are trained on the split's *train* drives, with each of the recipe's seeds and
  both feature sets (position-free, the default, and all features), and their operating threshold
  is chosen on the *validation* drives (the probability at which 5 % of the pooled validation real
  points are marked); the models are kept under DATA/models and reused by a second run;
* every headline figure is at an operating point fixed before the test: the published
  5th-percentile rule, the expected-count rule at its default alpha, the learned rule at its
  validation threshold (mean +- std over the seeds);
* the *test* drives are scored once; a threshold sweep's best point on test labels is reported
  only as an "oracle" (an upper bound no deployment can pick);
* test drives through geometry no train/validation drive contains (``unseen`` in the split) are
  reported apart from new drives through the training streets.

:func:`run` returns the ``summary.json`` document; :func:`write` writes it, ``README.md`` (the
protocol from the recipe first) and, when the run's arrays are at hand, the PNG figures: ego-motion
error of the flow network against ICP and the Doppler prior, ghost-removal curves with the fixed
operating points marked, radar-odometry ATE from raw CFAR points, refined points and the truth
cloud, and the EKF's NEES. ``write`` of a saved ``summary.json`` rewrites the page alone.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def _r(x, n=4):
    return None if x is None else round(float(x), n)


def ego_motion(seq, sources: dict) -> dict:
    from mmemp.odometry.lie import se3_error
    from mmemp.refine.evaluate import frame_transforms

    truth = frame_transforms(seq, "truth")
    out = {}
    for name, T in sources.items():
        et, er = se3_error(T, truth)
        out[name] = {"trans_cm_median": _r(100 * np.median(et), 2), "trans_cm_mean": _r(100 * np.mean(et), 2),
                     "rot_deg_median": _r(np.degrees(np.median(er)), 3), "rot_deg_mean": _r(np.degrees(np.mean(er)), 3)}
    return out


def oracle_at(rows: list[dict], max_lost: float = 0.05) -> dict | None:
    """The best recall of a threshold sweep with at most ``max_lost`` real points removed, picked WITH the
    test labels: an oracle (upper bound), never a headline figure."""
    ok = [r for r in rows if r["real_lost"] is not None and r["real_lost"] <= max_lost and r["recall"] is not None]
    return max(ok, key=lambda r: (r["recall"], -r["real_lost"])) if ok else None


def _mean_std(rows: list[dict], keys=("recall", "precision", "real_lost", "noise_marked")) -> dict:
    out: dict = {"n_seeds": len(rows)}
    for k in keys:
        v = [r[k] for r in rows if r.get(k) is not None]
        out[k] = {"mean": _r(np.mean(v)), "std": _r(np.std(v, ddof=1) if len(v) > 1 else 0.0)} if v else None
    return out


def learned_scores(counts, classifiers: list, config) -> dict:
    """Scores of each classifier at its own (validation) threshold on the same evidence, and their mean +- std."""
    from dataclasses import replace

    from mmemp.refine.evaluate import rule_scores
    from mmemp.refine.stability import Rule

    per_seed = []
    for clf in classifiers:
        prob = clf.predict(counts.features, config) if len(counts.features) else np.zeros(0)
        c = replace(counts, ghost_prob=prob)
        per_seed.append({"seed": clf.info.get("seed"), "threshold": _r(clf.threshold),
                         **rule_scores(c, "adaptive", Rule.LEARNED, clf.threshold, config)})
    return {"per_seed": per_seed, **_mean_std(per_seed)}


def ghost_section(seq, T_rel, config, classifiers: dict[str, list], alpha: float) -> tuple[dict, dict]:
    """Ghost scores of one sequence at the fixed operating points, and the oracle sweeps.

    ``classifiers``: feature set -> classifiers (one per seed) whose feature configuration ``config`` is.
    """
    from dataclasses import replace

    from mmemp.refine.evaluate import collect_counts, rule_scores, sweep
    from mmemp.refine.stability import Rule

    counts = collect_counts(seq, T_rel, replace(config, rule=Rule.EXPECTED))  # the evidence; rules decide below
    shipped = next(iter(classifiers.values()))[0]
    curves = sweep(replace(counts, ghost_prob=shipped.predict(counts.features, config)), config)
    n = len(counts.is_ghost)
    summ = {"n_points": n, "ghost_fraction": _r(counts.is_ghost.mean()) if n else None,
            "noise_fraction": _r(counts.is_noise.mean()) if counts.is_noise is not None and n else None,
            "d_b_m_median": _r(np.median(counts.d_b_m), 3),
            "fixed": {"published_adaptive_p5": rule_scores(counts, "adaptive", Rule.PERCENTILE, 5.0, config),
                      "published_naive_p5": rule_scores(counts, "naive", Rule.PERCENTILE, 5.0, config),
                      f"expected_alpha_{alpha:g}": rule_scores(counts, "adaptive", Rule.EXPECTED, alpha, config),
                      **{f"learned_{fs}": learned_scores(counts, clfs, config) for fs, clfs in classifiers.items()}},
            "oracle_at_5pct_real_lost": {k: oracle_at(v) for k, v in curves.items()}}
    return summ, curves


def pooled_scores(seqs: dict, names: list[str], key: str) -> dict | None:
    """Point-weighted pooling of one fixed operating point's counts over sequences (checked frames)."""
    rows = [seqs[n]["ghosts_flow_transforms"]["fixed"][key] for n in names]
    if not rows:
        return None
    if "per_seed" in rows[0]:
        per_seed = [_pool([r["per_seed"][i] for r in rows]) for i in range(len(rows[0]["per_seed"]))]
        return {"per_seed": per_seed, **_mean_std(per_seed)}
    return _pool(rows)


def _pool(rows: list[dict]) -> dict:
    g = sum(r["n_ghost"] for r in rows)
    real = sum(r["n_real"] for r in rows)
    m = sum(r["n_marked"] for r in rows)
    gm = sum((r["recall"] or 0) * r["n_ghost"] for r in rows)
    rm = sum((r["real_lost"] or 0) * r["n_real"] for r in rows)
    noise = [r for r in rows if r.get("n_noise") is not None]
    nz = sum(r["n_noise"] for r in noise)
    nzm = sum(r["noise_marked"] or 0 for r in noise)
    return {"recall": _r(gm / g) if g else None, "precision": _r(gm / m) if m else None,
            "real_lost": _r(rm / real) if real else None, "noise_marked": int(nzm),
            "n_noise": int(nz) if noise else None, "n_ghost": int(g), "n_real": int(real), "n_marked": int(m)}


def plot_pr(all_curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(all_curves)
    cols = min(len(names), 4)  # a pair of rows (PR curve; recall against real loss) per 4 sequences
    blocks = -(-len(names) // cols)
    fig, grid = plt.subplots(2 * blocks, cols, figsize=(4.2 * cols, 7.5 * blocks), squeeze=False)
    styles = {"naive/percentile": ("C0", "--"), "naive/absolute": ("C0", "-"), "naive/expected": ("C0", ":"),
              "naive/combined": ("C0", "-."), "adaptive/percentile": ("C3", "--"), "adaptive/absolute": ("C3", "-"),
              "adaptive/expected": ("C2", "-"), "adaptive/combined": ("C1", "-"), "doppler": ("C4", "-"),
              "learned": ("k", "-")}
    for j in range(blocks * cols):
        block, col = divmod(j, cols)
        top, bottom = grid[2 * block, col], grid[2 * block + 1, col]
        if j >= len(names):
            top.set_visible(False)
            bottom.set_visible(False)
            continue
        name = names[j]
        for key, rows in all_curves[name].items():
            color, ls = styles.get(key, ("C7", "-"))
            rec = [r["recall"] or 0 for r in rows]
            prec = [r["precision"] if r["precision"] is not None else np.nan for r in rows]
            lost = [r["real_lost"] or 0 for r in rows]
            top.plot(rec, prec, color=color, ls=ls, label=key)
            bottom.plot(lost, rec, color=color, ls=ls, label=key)
            if key.endswith("percentile"):
                p5 = next(r for r in rows if r["threshold"] == 5.0)
                top.plot(p5["recall"] or 0, p5["precision"] or 0, "o", color=color, ms=7, mfc="none")
                bottom.plot(p5["real_lost"] or 0, p5["recall"] or 0, "o", color=color, ms=7, mfc="none")
        top.set_title(name)
        top.set_xlabel("ghost recall")
        top.set_ylabel("precision")
        bottom.axvline(0.05, color="k", lw=0.6)
        bottom.axhline(0.8, color="k", lw=0.6)
        bottom.set_xlabel("fraction of real points removed")
        bottom.set_ylabel("ghost recall")
        bottom.set_xlim(0, 0.5)
    grid[0, 0].legend(fontsize=7)
    fig.suptitle("Ghost removal: threshold sweeps; circles = the published 5th-percentile operating point; "
                 "lines = goal (recall 0.8, 5 % real lost)", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.985))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_traj(trajs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(trajs), figsize=(4.5 * len(trajs), 3.6), squeeze=False)
    for ax, (name, d) in zip(axes[0], trajs.items()):
        for label, T in d.items():
            ax.plot(T[:, 0, 3], T[:, 1, 3], label=label, lw=1.5 if label == "truth" else 1)
        ax.set_title(name)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_nees(res, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(res.anees_pose, label="pose (6 dof)")
    ax.plot(np.arange(1, len(res.anees_rel) + 1), res.anees_rel, label="relative transform (6 dof)")
    for b in res.band:
        ax.axhline(b, color="k", lw=0.6, ls="--")
    ax.set_xlabel("radar frame")
    ax.set_ylabel(f"ANEES over {res.runs} runs")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _ms(d, key: str) -> str:
    """'mean +- std' of a seeds summary's key, in percent."""
    v = d.get(key) if d else None
    return "-" if v is None else f"{100 * v['mean']:.1f} ± {100 * v['std']:.1f}"


def _cell(r) -> str:
    if r is None:
        return "-"
    if "per_seed" in r:
        return f"{_ms(r, 'recall')} ({_ms(r, 'precision')}), lost {_ms(r, 'real_lost')}"
    return f"{_pct(r['recall'])} ({_pct(r['precision'])}), lost {_pct(r['real_lost'])}"


def write_readme(summary: dict, path: Path, recipe) -> None:
    """``README.md`` of the report: the protocol (from the recipe, then the run's details), then the tables of
    ``summary.json`` (figures are the PNGs)."""
    from mmemp.studies.common import protocol_header

    seqs = summary["sequences"]
    proto = summary["protocol"]
    first = next(iter(seqs.values()))
    fixed_keys = list(first["ghosts_flow_transforms"]["fixed"])
    L = protocol_header(recipe, "Refinement report (frozen protocol)",
                        sequences={"train": proto["train"], "validation": proto["validation"], "test": proto["test"],
                                   "test, unseen geometry (in no train/validation drive)": proto["unseen"]})
    L = L[:-1] + [
         "- Every number below is copied from `summary.json` by that command.",
         f"- Points: {summary['points'].upper()} (Pfa 1e-4) of each store; Algorithm 1 with F = "
         f"{proto['frames']}, d0 = {proto['d0_m']} m, neighbours in the F-1 earlier frames; frames aligned by the "
         "shipped radar scene-flow network (trained on the train drives). Only checked frames (those with F-1 "
         "predecessors) are scored.",
         "- Classes: ghost = a detection whose cell energy is mostly multipath; noise = a detection whose cell "
         "holds less path energy than the noise floor (reported apart, neither hit nor loss); real = the rest "
         "(docs/truth.md). Recall = ghosts marked / ghosts, precision = ghosts marked / marked, lost = real "
         "points marked / real points.",
         f"- Operating points, fixed before the test: the paper's 5th-percentile rule (q = 5); the expected-count "
         f"rule at alpha = {proto['alpha']} (its default); the learned rule at each model's validation threshold "
         f"(5 % of the pooled validation real points marked). Learned rows: mean ± std over seeds "
         f"{proto['seeds']} ({len(proto['seeds'])} models per feature set, each with its own threshold). "
         "`position-free` (the default) leaves out absolute range/azimuth/elevation; `all` keeps them.",
         f"- Trees of the classifier: {summary['trees_choice']['chosen']}, chosen on validation among "
         f"{summary['trees_choice']['choices']} ({summary['trees_choice']['rule']}; validation recall "
         + ", ".join(f"{k}: {100 * v:.1f} %" for k, v in summary["trees_choice"]["validation_recall"].items())
         + ").",
         "- `oracle`: a rule's best recall with at most 5 % real points lost over its threshold sweep, picked "
         "with the test labels — an upper bound, not a result a deployment can reach.", ""]
    L += ["## Ghost removal at the fixed operating points (test, flow alignment)", "",
          "Recall (precision), real points lost; percent.", "",
          "| sequence | geometry | ghosts % | " + " | ".join(fixed_keys) + " |",
          "|---" * (3 + len(fixed_keys)) + "|"]
    for n, sec in seqs.items():
        g = sec["ghosts_flow_transforms"]
        geo = "unseen" if n in proto["unseen"] else "seen"
        L.append(f"| {n} | {geo} | {_pct(g['ghost_fraction'])} | "
                 + " | ".join(_cell(g["fixed"][k]) for k in fixed_keys) + " |")
    for label, key in (("all test drives", "all"), ("seen geometry", "seen"), ("unseen geometry", "unseen")):
        pooled = summary["pooled"].get(key)
        if pooled:
            L.append(f"| **pooled: {label}** | | | " + " | ".join(_cell(pooled.get(k)) for k in fixed_keys) + " |")
    val = summary.get("validation_thresholds", {})
    if val:
        L += ["", "Validation thresholds (per seed) and the validation figures they give:", "",
              "| feature set | seed | threshold | validation recall % | validation real lost % |",
              "|---|---|---|---|---|"]
        for fs, rows in val.items():
            for r in rows:
                L.append(f"| {fs} | {r['seed']} | {r['threshold']:.3f} | {_pct(r['recall'])} | "
                         f"{_pct(r['real_lost'])} |")
    rules = list(first["ghosts_flow_transforms"]["oracle_at_5pct_real_lost"])
    L += ["", "## Oracle: best recall at ≤ 5 % real lost over each rule's sweep, picked on the test labels", "",
          "An upper bound (recall (precision), percent); the learned curve is the first position-free model's. "
          "Curves: `ghost_pr_curves.png`.", "",
          "| sequence | " + " | ".join(rules) + " |", "|---" * (1 + len(rules)) + "|"]
    for n, sec in seqs.items():
        o = sec["ghosts_flow_transforms"]["oracle_at_5pct_real_lost"]
        L.append(f"| {n} | " + " | ".join("-" if o.get(r) is None else f"{_pct(o[r]['recall'])} "
                                           f"({_pct(o[r]['precision'])})" for r in rules) + " |")
    L += ["", "With the exact frame transforms instead (alignment error removed), fixed operating points:", "",
          "| sequence | " + " | ".join(fixed_keys) + " |", "|---" * (1 + len(fixed_keys)) + "|"]
    for n, sec in seqs.items():
        g = sec["ghosts_truth_transforms"]["fixed"]
        L.append(f"| {n} | " + " | ".join(_cell(g[k]) for k in fixed_keys) + " |")
    L += ["", "## Ego-motion per frame (median translation cm / rotation deg against the exact transforms)", "",
          "| sequence | " + " | ".join(first["ego_motion"]) + " |", "|---" * (1 + len(first["ego_motion"])) + "|"]
    for n, sec in seqs.items():
        L.append(f"| {n} | " + " | ".join(f"{v['trans_cm_median']:.1f} / {v['rot_deg_median']:.3f}"
                                          for v in sec["ego_motion"].values()) + " |")
    dp = summary.get("doppler_prior_validation")
    if dp:
        L += ["", "## The Doppler ego velocity's vertical-velocity prior, re-checked on validation", "",
              f"Per-frame translation error of the Doppler velocity x dt on the validation drives ({dp['rule']}); "
              f"the shipped prior sigma is {dp['shipped']} m/s (chosen earlier on drives that are now test "
              f"drives); validation picks **{dp['validation_choice']}**.", "",
              "| vertical sigma [m/s] | median cm | p90 cm |", "|---|---|---|"]
        for k, v in dp["per_sigma"].items():
            L.append(f"| {'none' if k == 'None' else k} | {v['median_cm']:.2f} | {v['p90_cm']:.2f} |")
    keys = list(first["ate"])
    L += ["", "## Radar odometry: ATE RMSE [m] of Kabsch chains (evo)", "",
          f"`refined`: the points the shipped classifier (position-free, seed {proto['seeds'][0]}) keeps at its "
          "validation threshold. The paper reports 5.62 / 2.19 / 1.38 m (OS-CFAR / mmEMP / ground truth) on its "
          "own data.", "",
          "| sequence | " + " | ".join(keys) + " |", "|---" * (1 + len(keys)) + "|"]
    for n, sec in seqs.items():
        L.append(f"| {n} | " + " | ".join(f"{sec['ate'][k]['rmse_m']:.2f}" for k in keys) + " |")
    if summary.get("claims"):
        from mmemp.studies.common import claims_table

        L += ["", "## Claims at the drive level", "",
              f"`mmemp.stats` over the {summary['claims'][0]['n_drives']} test drives (seen and unseen together), the "
              "classifier seeds replicates (sign-flip over drive means and a t over drive and seed variance, "
              "two-level bootstrap CI), Holm over the table. ATE in m, frame alignment in cm per frame, ghost "
              "figures as fractions.", "", *claims_table(summary["claims"], spec=".3f")]
    if "nees" in summary:
        ne = summary["nees"]
        L += ["", "## EKF consistency", "",
              f"ANEES over {ne['runs']} runs of {ne['duration_s']:.0f} s: pose {ne['anees_pose_mean']:.2f}, relative "
              f"transform {ne['anees_rel_mean']:.2f}; 95 % band [{ne['band_95'][0]:.2f}, {ne['band_95'][1]:.2f}] "
              "(6 dof). `ekf_nees.png`."]
    path.write_text("\n".join(L) + "\n")


PRIOR_SIGMAS = (None, 0.1, 0.3, 1.0)


def doppler_prior_check(seqs: dict, sigmas=PRIOR_SIGMAS) -> dict:
    """The Doppler ego velocity's vertical-velocity prior (``vertical_sigma_mps`` of
    :func:`~mmemp.odometry.sceneflow.doppler_ego_velocity`, shipped 0.3 m/s) re-checked on VALIDATION drives:
    per candidate sigma, the per-frame translation error of ``v dt`` against the exact transforms (median and
    90th percentile, cm, pooled over the drives); the choice rule is the lowest pooled 90th percentile."""
    from mmemp.odometry.sceneflow import doppler_ego_velocity
    from mmemp.refine.evaluate import frame_transforms

    errs: dict = {str(s): [] for s in sigmas}
    for seq in seqs.values():
        T_true = frame_transforms(seq, "truth")
        for k in range(1, len(seq.clouds)):
            c, dt = seq.clouds[k - 1], seq.time_s[k] - seq.time_s[k - 1]
            for sg in sigmas:
                v = doppler_ego_velocity(c.xyz_m, c.radial_velocity_mps, vertical_sigma_mps=sg)[0]
                errs[str(sg)].append(100 * np.linalg.norm(-v * dt - T_true[k - 1, :3, 3]))
    out = {k: {"median_cm": _r(np.median(v), 2), "p90_cm": _r(np.percentile(v, 90), 2)} for k, v in errs.items()}
    best = min(out, key=lambda k: out[k]["p90_cm"])
    return {"per_sigma": out, "validation_choice": best, "shipped": "0.3",
            "rule": "lowest 90th-percentile translation error pooled over the validation frames"}


TREE_CHOICES = (100, 300)


def train_models(data: Path, train: list[Path], validation: list[Path], seeds: list[int], points: tuple[str, ...],
                 refit: bool = False) -> tuple[dict[str, list], dict]:
    """Ghost classifiers per feature set and seed, trained on ``train`` with the threshold on ``validation``;
    kept as DATA/models/ghost_<set>_s<seed>.skops and reused when present (``refit``: train again).

    The number of trees is chosen on validation too (prediction time grows with it): the first seed's
    position-free model is fitted with each of :data:`TREE_CHOICES`, and the smallest count whose
    validation recall (at its own validation threshold) is within 1 point of the best is used for all.
    Returns (feature set -> classifiers, the choice's record).
    """
    from mmemp.refine.classifier import (
        FeatureConfig,
        FeatureSet,
        GhostClassifier,
        collect_training_set,
        train_classifier,
    )

    sets = (FeatureSet.POSITION_FREE, FeatureSet.ALL)
    paths = {(fs, s): data / "models" / f"ghost_{fs.value}_s{s}.skops" for fs in sets for s in seeds}
    choice_path = data / "models" / "trees.json"
    if refit or not choice_path.exists() or not all(p.exists() for p in paths.values()):
        cfg = FeatureConfig()  # the evidence of every feature set is the same array (the sets pick columns)
        X, y, g, _ = collect_training_set(train, cfg, points)
        Xv, yv, gv, _ = collect_training_set(validation, cfg, points)

        def fit(fs, seed, trees):
            t0 = time.time()
            clf = train_classifier(X, y, g, config=FeatureConfig(features=fs.names), seed=seed,
                                   validation=(Xv, yv, gv), trees=trees)
            clf.info.update({"stores": [p.name for p in train], "validation_stores": [p.name for p in validation],
                             "points": list(points), "transforms": cfg.transforms, "feature_set": fs.value,
                             "fit_s": round(time.time() - t0, 1)})
            return clf

        trial = {t: fit(FeatureSet.POSITION_FREE, seeds[0], t) for t in TREE_CHOICES}
        recall = {t: c.info["validation"]["recall"] for t, c in trial.items()}
        best = max(recall.values())
        trees = min(t for t in TREE_CHOICES if recall[t] >= best - 0.01)
        choice = {"choices": list(TREE_CHOICES), "validation_recall": {str(t): r for t, r in recall.items()},
                  "chosen": trees, "rule": "smallest count within 1 point of the best validation recall"}
        for fs in sets:
            for s in seeds:
                clf = trial[trees] if (fs, s) == (FeatureSet.POSITION_FREE, seeds[0]) else fit(fs, s, trees)
                clf.save(paths[fs, s])
                print(f"trained {paths[fs, s].name}: {trees} trees, threshold {clf.threshold:.3f}", file=sys.stderr)
        choice_path.write_text(json.dumps(choice, indent=1) + "\n")
    out = {fs.value: [GhostClassifier.load(paths[fs, s]) for s in seeds] for fs in sets}
    return out, json.loads(choice_path.read_text())


#: recipe keys the study reads (docs/studies.md)
RECIPE_KEYS = ("refine.points", "refine.alpha", "refine.nees_runs", "refine.refit", "refine.ship", "data.only")


def run(recipe) -> dict:
    """Build the stores and classifiers the report needs (reusing what exists) and score the test drives."""
    from types import SimpleNamespace

    from mmemp.studies.common import split_stores

    args = SimpleNamespace(seeds=list(recipe.seeds), refit=recipe.get("refine.refit", False, bool),
                           ship=recipe.get("refine.ship", False, bool),
                           nees_runs=recipe.get("refine.nees_runs", 10, int),
                           alpha=recipe.get("refine.alpha", 0.75, float),
                           points=recipe.get("refine.points", "ca-cfar", str), only=recipe.get("data.only", None, list))
    if args.points not in ("ca-cfar", "os-cfar"):
        raise recipe.fail("refine.points", f"'{args.points}' is not ca-cfar or os-cfar")
    import shutil

    from mmemp.errors import MmempError
    from mmemp.odometry.inertial import DEFAULT_WEIGHTS, InertialModel
    from mmemp.odometry.metrics import ate, chain
    from mmemp.odometry.sceneflow import FlowModel
    from mmemp.refine.classifier import DEFAULT_WEIGHTS as CLF_WEIGHTS
    from mmemp.refine.evaluate import frame_transforms, refine_frame
    from mmemp.refine.sequence import load_sequence
    from mmemp.split import load_split

    split = load_split(recipe.split)
    if split.leaks():
        raise MmempError(f"{split.source}: the split leaks test data into training: {'; '.join(split.leaks())}")
    parts = {p: split.sequences(p, uses="refine") for p in ("train", "validation", "test")}
    if args.only:
        parts["test"] = [s for s in parts["test"] if s.name in args.only]
    t0 = time.time()
    # DATA/NAME and DATA/models: the layout the refinement drives always had (other studies read it)
    split_stores(recipe, [s.name for ss in parts.values() for s in ss], folder="")
    data = recipe.data_dir
    flow = FlowModel.load()
    have_inertial = DEFAULT_WEIGHTS.exists()
    points = ("ca-cfar", "os-cfar")
    classifiers, trees = train_models(recipe.data_dir, [data / s.name for s in parts["train"]],
                                      [data / s.name for s in parts["validation"]], args.seeds, points, args.refit)
    shipped = classifiers["position-free"][0]
    if args.ship:
        shutil.copyfile(recipe.data_dir / "models" / f"ghost_position-free_s{args.seeds[0]}.skops", CLF_WEIGHTS)
    cfg = shipped.config.refine_config()
    unseen = [s.name for s in parts["test"] if s.unseen]
    summary: dict = {
        "protocol": {"split": split.name, "split_file": recipe.display(split.source),
                     "train": [s.name for s in parts["train"]], "validation": [s.name for s in parts["validation"]],
                     "test": [s.name for s in parts["test"]], "unseen": unseen, "seeds": args.seeds,
                     "alpha": args.alpha, "frames": cfg.stability.frames, "d0_m": cfg.stability.d0_m,
                     "classifier_points": list(points)},
        "sequences": {}, "points": args.points, "flow_model": flow.info, "notes": []}
    summary["validation_thresholds"] = {
        fs: [{"seed": c.info.get("seed"), "threshold": c.threshold, **{k: c.info.get("validation", {}).get(k)
                                                                      for k in ("recall", "real_lost")}}
             for c in clfs] for fs, clfs in classifiers.items()}
    summary["ghost_classifier"] = shipped.info
    summary["trees_choice"] = trees
    if have_inertial:
        summary["inertial_model"] = InertialModel.load().info
    summary["doppler_prior_validation"] = doppler_prior_check(
        {s.name: load_sequence(data / s.name, cfar=args.points) for s in parts["validation"]})
    all_curves, trajs = {}, {}
    for s in parts["test"]:
        d = data / s.name
        seq = load_sequence(d, cfar=args.points)
        sec: dict = {"frames": len(seq.frames), "unseen": s.unseen}
        fused = seq.fused(use_network=have_inertial)
        T_flow = frame_transforms(seq, "flow", flow_model=flow)
        T_icp = frame_transforms(seq, "icp")
        T_dop = frame_transforms(seq, "doppler")
        sec["ego_motion"] = ego_motion(seq, {"flow": T_flow, "doppler_prior": T_dop, "icp_raw_points": T_icp,
                                             "pseudo_gt_ekf": fused.T_rel})
        sec["ghosts_flow_transforms"], curves = ghost_section(seq, T_flow, cfg, classifiers, args.alpha)
        sec["ghosts_truth_transforms"], _ = ghost_section(seq, frame_transforms(seq, "truth"), cfg, classifiers,
                                                          args.alpha)
        all_curves[s.name] = curves
        refined = list(seq.clouds)
        for k in range(cfg.stability.frames - 1, len(seq.clouds)):
            marks = refine_frame(seq, seq.clouds, T_flow, k, cfg, classifier=shipped)["spurious"]
            refined[k] = seq.clouds[k].select(~marks)
        truth_clouds = [seq.truth_cloud(k) for k in range(len(seq.frames))]
        T_ref = frame_transforms(seq, "flow", flow_model=flow, clouds=refined)
        T_tru = frame_transforms(seq, "flow", flow_model=flow, clouds=truth_clouds)
        T0 = seq.T_world_radar[0]
        chains = {f"raw {args.points.upper()}": chain(T_flow, T0), "refined": chain(T_ref, T0),
                  "truth cloud": chain(T_tru, T0), "ICP raw": chain(T_icp, T0),
                  "Doppler translation raw": chain(T_dop, T0), "pseudo-GT (EKF)": chain(fused.T_rel, T0)}
        sec["ate"] = {k: ate(v, seq.T_world_radar, seq.time_s) for k, v in chains.items()}
        sec["ate_unaligned"] = {k: ate(v, seq.T_world_radar, seq.time_s, align=False) for k, v in chains.items()}
        trajs[s.name] = {**chains, "truth": seq.T_world_radar}
        summary["sequences"][s.name] = sec
        print(f"{s.name}: done ({time.time() - t0:.0f} s)", file=sys.stderr)
    names = list(summary["sequences"])
    fixed_keys = list(next(iter(summary["sequences"].values()))["ghosts_flow_transforms"]["fixed"])
    groups = {"all": names, "seen": [n for n in names if n not in unseen], "unseen": [n for n in names if n in unseen]}
    summary["pooled"] = {g: {k: pooled_scores(summary["sequences"], ns, k) for k in fixed_keys}
                         for g, ns in groups.items() if ns}

    from mmemp.odometry.consistency import nees_monte_carlo

    net = InertialModel.load() if have_inertial else None
    nees = nees_monte_carlo(args.nees_runs, duration_s=10.0, seed=1, network=net)
    summary["nees"] = {**nees.summary(), "with_inertial_network": net is not None, "duration_s": 10.0}
    summary["elapsed_s"] = round(time.time() - t0, 1)
    from mmemp.studies.common import provenance

    summary["provenance"] = provenance(args.seeds, {s.name: data / s.name for s in parts["test"]})
    summary = rejudge(summary, metric_table(summary))
    # arrays for the figures, not part of summary.json (write() draws them)
    summary["_figures"] = {"curves": all_curves, "trajectories": trajs, "nees": nees,
                           "nees_title": f"EKF NEES, {'VI + IMU + learned displacement' if net else 'VI + IMU'}"}
    return summary


def write(results: dict, recipe) -> None:
    """``summary.json``, ``README.md`` (protocol from the recipe first) and, after :func:`run`, the figures."""
    out = recipe.report_dir
    out.mkdir(parents=True, exist_ok=True)
    figures = results.get("_figures")
    summary = {k: v for k, v in results.items() if not k.startswith("_")}
    if figures is not None:
        plot_pr(figures["curves"], out / "ghost_pr_curves.png")
        plot_traj(figures["trajectories"], out / "odometry_trajectories.png")
        (out / "ghost_pr_curves.json").write_text(json.dumps(figures["curves"], default=float) + "\n")
        plot_nees(figures["nees"], out / "ekf_nees.png", figures["nees_title"])
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    write_readme(summary, out / "README.md", recipe)


RESULTS_FILE = "summary.json"
#: the ghost rules in the table: summary key -> method name
_GHOST_RULES = {"learned_position-free": "learned position-free", "learned_all": "learned all features",
                "published_adaptive_p5": "published 5th percentile"}
#: the claims of the report's one table: (a, b, metric, higher is better, claim)
CLAIMS = (("refined", "raw CA-CFAR", "ate_rmse_m", False, "refined points localise better than raw CA-CFAR points"),
          ("flow", "icp_raw_points", "trans_cm_median", False, "the flow network aligns frames better than ICP"),
          ("flow", "doppler_prior", "trans_cm_median", False,
           "the flow network aligns frames better than its Doppler prior"),
          ("learned position-free", "expected count", "ghost_recall", True,
           "the learned rule removes more ghosts than the expected-count rule"),
          ("learned position-free", "expected count", "real_lost", False,
           "the learned rule loses fewer real points than the expected-count rule"),
          ("learned position-free", "published 5th percentile", "ghost_recall", True,
           "the learned rule removes more ghosts than the published 5th-percentile rule"))


def metric_table(summary: dict):
    """The long table of the test drives (one drive-level row each, frame -1): ``ate_rmse_m`` per odometry input
    (method = the ATE row's name), ``trans_cm_median`` per ego-motion source, and ``ghost_recall`` / ``real_lost`` per
    ghost rule at its fixed operating point under the flow network's transforms (the learned rules one row per
    classifier seed, the others seed -1)."""
    from mmemp.stats import long_table

    cols: dict[str, list] = {"drive": [], "frame": [], "seed": [], "method": [], "ate_rmse_m": [],
                             "trans_cm_median": [], "ghost_recall": [], "real_lost": []}

    def add(drive, seed, method, **figs):
        cols["drive"].append(drive)
        cols["frame"].append(-1)
        cols["seed"].append(seed)
        cols["method"].append(method)
        for k in ("ate_rmse_m", "trans_cm_median", "ghost_recall", "real_lost"):
            cols[k].append(figs.get(k))

    for drive, sec in summary["sequences"].items():
        for name, a in sec["ate"].items():
            add(drive, -1, name, ate_rmse_m=a["rmse_m"])
        for name, e in sec["ego_motion"].items():
            add(drive, -1, name, trans_cm_median=e["trans_cm_median"])
        for key, rule in sec["ghosts_flow_transforms"]["fixed"].items():
            name = _GHOST_RULES.get(key, "expected count" if key.startswith("expected_alpha") else key)
            for r in rule.get("per_seed", [rule]):
                add(drive, int(r.get("seed", -1)) if "per_seed" in rule else -1, name, ghost_recall=r["recall"],
                    real_lost=r["real_lost"])
    return long_table(**cols)


def rejudge(summary: dict, table) -> dict:
    """The :data:`CLAIMS` judged at the drive level over the test drives (seen and unseen together, Holm over the
    table); sets ``summary["claims"]`` and ``summary["stats"]``."""
    from mmemp.stats import Claim
    from mmemp.studies.common import code_version, judge_claims, provenance

    methods = set(table["method"].to_pylist())
    keep = [c for c in CLAIMS if c[0] in methods and c[1] in methods]
    claims = [Claim(a, b, m, hib, name=name, spec=".3g") for a, b, m, hib, name in keep]
    summary["claims"] = judge_claims(table, claims)
    summary["stats"] = {"unit": "drive (test sequence)", "seeds": "replicates: the ghost classifier's training seeds "
                        "(mmemp.stats)", "code_version": code_version()}
    from mmemp.studies.common import geometry_categories

    summary["geometry"] = geometry_categories(list(summary["sequences"]), summary["protocol"].get("split_file"))
    summary.setdefault("provenance", provenance(summary["protocol"]["seeds"], None))
    return summary
