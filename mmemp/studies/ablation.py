"""The paper's Table I on a sequence: generators trained with different labels, with and without refinement.

``mmemp ablation DATA --model conventional=CKPT dvir=CKPT [truth=CKPT] -o DIR`` runs, for every
generator, ``enhance`` (at the checkpoint's own threshold, or ``--threshold``), ``evaluate``, then
``refine`` of that cloud (``--rule``, default ``learned`` as in ``mmemp refine``) and ``evaluate`` of the refined cloud,
and writes ``DIR/ablation.md``, ``ablation.json`` and ``ablation.png``. The paper's rows are listed
beside ours; they come from real data with stereo-camera truth and are not comparable in absolute
terms.

Points directories go to ``DATA/points/ablation/<name>`` (and ``<name>_refined``, with the refined
cloud in ``<name>_refined/refined``), so ``mmemp report DATA`` lists them too.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from mmemp.errors import MmempError

__all__ = ["PAPER_TABLE_I", "add_commands", "run_ablation"]

#: Table I of the paper: (DVIR, point refinement) -> RPCDL %, Chamfer m, modified Hausdorff m
PAPER_TABLE_I = [
    {"labels": labels, "refinement": refined, "rpcdl_pct": r, "chamfer_m": cd, "modified_hausdorff_m": mhd}
    for labels, refined, r, cd, mhd in (("conventional", False, 59.07, 0.342, 0.387),
                                        ("dvir", False, 74.39, 0.233, 0.286),
                                        ("conventional", True, 68.68, 0.258, 0.312),
                                        ("dvir", True, 78.64, 0.192, 0.248))
]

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
    from mmemp.models.compare import moving_coverage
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
