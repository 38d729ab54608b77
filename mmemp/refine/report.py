"""The refinement report: ``python -m mmemp.refine.report STORE... -o reports/refine``.

Writes ``summary.json`` and PNG figures: ego-motion error of the flow network against ICP (Kabsch
on raw points), ghost-removal precision/recall curves of every rule with the published operating
point, radar-odometry ATE from raw CFAR points, refined points and the truth cloud, and the EKF's
NEES. Stores are the held-out sequences (not used in training).
"""

from __future__ import annotations

import argparse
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


def best_at(rows: list[dict], max_lost: float = 0.05) -> dict | None:
    ok = [r for r in rows if r["real_lost"] is not None and r["real_lost"] <= max_lost and r["recall"] is not None]
    return max(ok, key=lambda r: (r["recall"], -r["real_lost"])) if ok else None


def ghost_section(seq, T_rel, config, classifier=None) -> tuple[dict, dict]:
    from mmemp.refine.evaluate import collect_counts, rule_scores, sweep
    from mmemp.refine.stability import Rule

    counts = collect_counts(seq, T_rel, config, classifier=classifier)
    curves = sweep(counts, config)
    summ = {"ghost_fraction": _r(counts.is_ghost.mean()), "n_points": len(counts.is_ghost),
            "d_b_m_median": _r(np.median(counts.d_b_m), 3),
            "published_naive_p5": rule_scores(counts, "naive", Rule.PERCENTILE, 5.0),
            "published_adaptive_p5": rule_scores(counts, "adaptive", Rule.PERCENTILE, 5.0),
            "best_at_5pct_real_lost": {k: best_at(v) for k, v in curves.items()}}
    if classifier is not None:
        summ["learned_at_shipped_threshold"] = {"threshold": classifier.threshold,
                                                **rule_scores(counts, "adaptive", Rule.LEARNED, classifier.threshold)}
    return summ, curves


def per_object_section(seq, T_rel, config, alpha: float = 0.75) -> dict:
    """Algorithm 1's per-object neighbourhoods: the EXPECTED rule (alpha) with objects none / recon /
    oracle, scored on moving real points (truth speed > 0.2 m/s), static real points and ghosts."""
    from dataclasses import replace

    from mmemp.data import MOVING_SPEED_MPS
    from mmemp.refine.evaluate import ObjectSource, collect_counts, per_frame_marks, rule_scores
    from mmemp.refine.stability import Rule

    moving = np.concatenate([~np.asarray(seq.clouds[k].is_multipath, bool)
                             & (seq.moving_object_ids(k, MOVING_SPEED_MPS) >= 0)
                             for k in range(config.stability.frames - 1, len(seq.clouds))])
    out = {"rule": "expected", "alpha": alpha, "n_moving_real": int(moving.sum())}
    for src in ObjectSource:
        cfg = replace(config, objects=src)
        counts = collect_counts(seq, T_rel, cfg)
        marks = per_frame_marks(counts, counts.adaptive, Rule.EXPECTED, alpha, counts.expected, cfg)
        static = ~counts.is_ghost & ~moving
        out[src.value] = {"moving_real_lost": _r(marks[moving].mean()) if moving.any() else None,
                          "static_real_lost": _r(marks[static].mean()),
                          "ghost_recall": rule_scores(counts, "adaptive", Rule.EXPECTED, alpha, cfg)["recall"]}
    return out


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


def write_readme(summary: dict, path: Path) -> None:
    """``README.md`` of the report: the tables of ``summary.json`` (figures are the PNGs beside it)."""
    seqs = summary["sequences"]
    po_names = list(summary.get("per_object_neighbourhoods", {}))
    per_object_arg = (" --per-object " + " ".join(f"DATA/{n}" for n in po_names)) if po_names else ""
    L = ["# Refinement report", "",
         "Held-out ego-moving sequences (`python reports/refine/make_data.py`), "
         f"{summary.get('points', 'ca-cfar').upper()} points (Pfa 1e-4), F = 5, d0 = 0.5 m, neighbours counted in "
         "the 4 earlier frames. Made by `python -m mmemp.refine.report "
         + " ".join(f"DATA/{n}" for n in seqs) + per_object_arg
         + f" --points {summary.get('points', 'ca-cfar')} -o OUT`; "
         "the numbers below are copied from `summary.json` by that command.", "",
         "## Ego-motion per frame (median translation cm / rotation deg against the exact transforms)", "",
         "| sequence | " + " | ".join(next(iter(seqs.values()))["ego_motion"]) + " |",
         "|---" * (1 + len(next(iter(seqs.values()))["ego_motion"])) + "|"]
    for n, sec in seqs.items():
        L.append(f"| {n} | " + " | ".join(f"{v['trans_cm_median']:.1f} / {v['rot_deg_median']:.3f}"
                                          for v in sec["ego_motion"].values()) + " |")
    L += ["", "## Ghost removal against the exact multipath labels", "",
          "Best recall with at most 5 % of real points removed, over each rule's threshold sweep "
          "(precision in brackets), frame alignment from the scene-flow network; `published` is the paper's "
          "5th-percentile rule at q = 5. Curves: `ghost_pr_curves.png`.", ""]
    rules = list(next(iter(seqs.values()))["ghosts_flow_transforms"]["best_at_5pct_real_lost"])
    L += ["| sequence | ghosts | published | " + " | ".join(rules) + " | learned @ shipped threshold |",
          "|---" * (4 + len(rules)) + "|"]
    for n, sec in seqs.items():
        g = sec["ghosts_flow_transforms"]
        pub = g["published_adaptive_p5"]
        cells = []
        for r in rules:
            b = g["best_at_5pct_real_lost"][r]
            cells.append("-" if b is None else f"{_pct(b['recall'])} ({_pct(b['precision'])})")
        lt = g.get("learned_at_shipped_threshold")
        lcell = "-" if lt is None else f"{_pct(lt['recall'])} ({_pct(lt['precision'])}), lost {_pct(lt['real_lost'])}"
        L.append(f"| {n} | {_pct(g['ghost_fraction'])} | {_pct(pub['recall'])} | " + " | ".join(cells)
                 + f" | {lcell} |")
    L += ["", "Values are percentages: recall (precision).", "",
          "With the exact transforms instead (alignment error removed):", "",
          "| sequence | " + " | ".join(rules) + " |", "|---" * (1 + len(rules)) + "|"]
    for n, sec in seqs.items():
        g = sec["ghosts_truth_transforms"]["best_at_5pct_real_lost"]
        cells = ["-" if g.get(r) is None else f"{_pct(g[r]['recall'])} ({_pct(g[r]['precision'])})" for r in rules]
        L.append(f"| {n} | " + " | ".join(cells) + " |")
    po = summary.get("per_object_neighbourhoods", {})
    if po:
        L += ["", "## Algorithm 1's per-object neighbourhoods (sequences with a camera and `mmemp reconstruct`)", "",
              "The `expected` rule (alpha 0.75) with every point treated as background (`none`), with moving "
              "objects and their translations from the dynamic reconstruction (`recon`, the method), and from the "
              "truth (`oracle`, an upper bound). Share of moving real points, static real points and ghosts "
              "marked:", "",
              "| sequence | moving real points | objects | moving real marked | static real marked | ghost recall |",
              "|---|---:|---|---:|---:|---:|"]
        for n, d in po.items():
            for src in ("none", "recon", "oracle"):
                r = d[src]
                L.append(f"| {n} | {d['n_moving_real']} | {src} | {_pct(r['moving_real_lost'])} | "
                         f"{_pct(r['static_real_lost'])} | {_pct(r['ghost_recall'])} |")
    keys = list(next(iter(seqs.values()))["ate"])
    L += ["", "## Radar odometry: ATE RMSE [m] of Kabsch chains (evo)", "",
          "`refined` uses the rule in `summary.json` (`refined_rule`). The paper reports 5.62 / 2.19 / 1.38 m "
          "(OS-CFAR / mmEMP / ground truth) on its own data.", "",
          "| sequence | " + " | ".join(keys) + " |", "|---" * (1 + len(keys)) + "|"]
    for n, sec in seqs.items():
        L.append(f"| {n} | " + " | ".join(f"{sec['ate'][k]['rmse_m']:.2f}" for k in keys) + " |")
    if "nees" in summary:
        ne = summary["nees"]
        L += ["", "## EKF consistency", "",
              f"ANEES over {ne['runs']} runs of {ne['duration_s']:.0f} s: pose {ne['anees_pose_mean']:.2f}, relative "
              f"transform {ne['anees_rel_mean']:.2f}; 95 % band [{ne['band_95'][0]:.2f}, {ne['band_95'][1]:.2f}] "
              "(6 dof). `ekf_nees.png`."]
    path.write_text("\n".join(L) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mmemp.refine.report")
    ap.add_argument("data", nargs="+", help="held-out sequence stores (radar + IMU)")
    ap.add_argument("-o", "--output", default="reports/refine")
    ap.add_argument("--nees-runs", type=int, default=10)
    ap.add_argument("--threshold", type=float, default=0.75, help="alpha of the EXPECTED rule for the refined ATE")
    ap.add_argument("--classifier", default=None, help="ghost classifier (default: the shipped one, when present)")
    ap.add_argument("--per-object", nargs="+", default=[], metavar="STORE",
                    help="stores with a camera and `mmemp reconstruct` output, for the section on Algorithm 1's "
                         "per-object neighbourhoods")
    ap.add_argument("--points", default="ca-cfar", choices=("ca-cfar", "os-cfar"),
                    help="CFAR points of each store to refine (DATA/points/NAME, made when absent; default ca-cfar)")
    args = ap.parse_args(argv)

    from mmemp.odometry.inertial import DEFAULT_WEIGHTS, InertialModel
    from mmemp.odometry.metrics import ate, chain
    from mmemp.odometry.sceneflow import FlowModel
    from mmemp.refine.classifier import DEFAULT_WEIGHTS as CLF_WEIGHTS
    from mmemp.refine.classifier import GhostClassifier
    from mmemp.refine.evaluate import RefineConfig, frame_transforms, refine_frame
    from mmemp.refine.sequence import load_sequence
    from mmemp.refine.stability import Rule, StabilityConfig

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    flow = FlowModel.load()
    have_inertial = DEFAULT_WEIGHTS.exists()
    summary: dict = {"sequences": {}, "points": args.points, "flow_model": flow.info, "notes": []}
    if have_inertial:
        summary["inertial_model"] = InertialModel.load().info
    clf_path = Path(args.classifier) if args.classifier else CLF_WEIGHTS
    classifier = GhostClassifier.load(clf_path) if clf_path.exists() else None
    if classifier is not None:
        summary["ghost_classifier"] = classifier.info
    all_curves, trajs = {}, {}
    # with a classifier, every rule is scored on the evidence computed as the classifier was trained
    cfg = classifier.config.refine_config() if classifier is not None else RefineConfig(
        stability=StabilityConfig(include_current=False))
    for d in args.data:
        seq = load_sequence(d, cfar=args.points)
        name = Path(d).name
        sec: dict = {"frames": len(seq.frames)}
        fused = seq.fused(use_network=have_inertial)
        T_flow = frame_transforms(seq, "flow", flow_model=flow)
        T_icp = frame_transforms(seq, "icp")
        sec["ego_motion"] = ego_motion(seq, {"flow": T_flow, "doppler_prior": frame_transforms(seq, "doppler"),
                                             "icp_raw_points": T_icp, "pseudo_gt_ekf": fused.T_rel})
        sec["ghosts_flow_transforms"], curves = ghost_section(seq, T_flow, cfg, classifier)
        sec["ghosts_truth_transforms"], _ = ghost_section(seq, frame_transforms(seq, "truth"), cfg, classifier)
        all_curves[name] = curves
        # radar odometry from raw CFAR points, refined points (EXPECTED rule) and the truth cloud
        refined = list(seq.clouds)
        if classifier is not None:  # the best rule when there is one, else the best threshold-free rule
            rcfg = classifier.config.refine_config(Rule.LEARNED, classifier.threshold)
        else:
            rcfg = RefineConfig(stability=cfg.stability, rule=Rule.EXPECTED, threshold=args.threshold)
        sec["refined_rule"] = {"rule": rcfg.rule.value, "threshold": rcfg.threshold}
        for k in range(rcfg.stability.frames - 1, len(seq.clouds)):
            marks = refine_frame(seq, seq.clouds, T_flow, k, rcfg, classifier=classifier)["spurious"]
            refined[k] = seq.clouds[k].select(~marks)
        truth_clouds = [seq.truth_cloud(k) for k in range(len(seq.frames))]
        T_ref = frame_transforms(seq, "flow", flow_model=flow, clouds=refined)
        T_tru = frame_transforms(seq, "flow", flow_model=flow, clouds=truth_clouds)
        T0 = seq.T_world_radar[0]
        chains = {f"raw {args.points.upper()}": chain(T_flow, T0), "refined": chain(T_ref, T0),
                  "truth cloud": chain(T_tru, T0), "ICP raw": chain(T_icp, T0),
                  "Doppler translation raw": chain(frame_transforms(seq, "doppler"), T0),
                  "pseudo-GT (EKF)": chain(fused.T_rel, T0)}
        sec["ate"] = {k: ate(v, seq.T_world_radar, seq.time_s) for k, v in chains.items()}
        sec["ate_unaligned"] = {k: ate(v, seq.T_world_radar, seq.time_s, align=False) for k, v in chains.items()}
        trajs[name] = {**chains, "truth": seq.T_world_radar}
        summary["sequences"][name] = sec
        print(f"{name}: done ({time.time() - t0:.0f} s)", file=sys.stderr)
    for d in args.per_object:
        if not (Path(d) / "recon" / "ground-plane").is_dir():
            raise SystemExit(f"error: {d}: no reconstruction; run `mmemp reconstruct {d} --variant ground-plane`")
        seq = load_sequence(d, cfar=args.points)
        summary.setdefault("per_object_neighbourhoods", {})[Path(d).name] = per_object_section(
            seq, frame_transforms(seq, "flow", flow_model=flow), cfg)
        print(f"{Path(d).name}: per-object neighbourhoods done ({time.time() - t0:.0f} s)", file=sys.stderr)
    plot_pr(all_curves, out / "ghost_pr_curves.png")
    plot_traj(trajs, out / "odometry_trajectories.png")
    (out / "ghost_pr_curves.json").write_text(json.dumps(all_curves, default=float) + "\n")

    from mmemp.odometry.consistency import nees_monte_carlo

    net = InertialModel.load() if have_inertial else None
    nees = nees_monte_carlo(args.nees_runs, duration_s=10.0, seed=1, network=net)
    summary["nees"] = {**nees.summary(), "with_inertial_network": net is not None, "duration_s": 10.0}
    plot_nees(nees, out / "ekf_nees.png", f"EKF NEES, {'VI + IMU + learned displacement' if net else 'VI + IMU'}")
    summary["elapsed_s"] = round(time.time() - t0, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    write_readme(summary, out / "README.md")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
