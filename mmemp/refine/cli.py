"""``mmemp refine`` and ``mmemp odometry``: thin commands over :mod:`mmemp.refine` and :mod:`mmemp.odometry`.

Wire into the main CLI with :func:`add_commands`; :func:`main` runs them on their own.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mmemp.command import Deprecated, add_force, add_quiet, refuse_existing, replace_output
from mmemp.errors import MmempError

__all__ = ["add_commands", "main"]

# the values of mmemp.refine.stability.Rule, spelled out so that `--help` imports no numpy
RULES = ("percentile", "absolute", "expected", "doppler", "combined", "learned")


def _cmd_refine(args) -> int:
    from mmemp.refine.run import refine_points

    points = Path(args.points) if args.points else Path(args.data) / "points" / "ca-cfar"
    output = Path(args.output) if args.output else points.parent / f"{points.name}_refined"
    replace_output(output, args.force, "points.json")
    try:
        out, doc = refine_points(args.data, args.points, output, frames=args.window, d0_m=args.d0,
                                 time_span=args.time_span, previous_only=args.previous_only, rule=args.rule,
                                 threshold=args.threshold, classifier=args.classifier, objects=args.objects,
                                 transforms=args.transforms, seed=args.seed)
    except MmempError as exc:  # the window's flag by its name on this command line
        raise MmempError(str(exc).replace("--frames gives frames=", "--window gives frames=")) from None
    s = doc.get("scores_checked_frames")
    msg = (f"; ghosts: precision {s['precision'] if s['precision'] is None else round(s['precision'], 3)}, "
           f"recall {round(s['recall'] or 0, 3)}, real points lost {round(100 * (s['real_lost'] or 0), 1)} %"
           if s else "")
    print(f"wrote {out} (marks) and {out / 'refined'} (spurious points removed){msg}")
    return 0


def _cmd_odometry(args) -> int:
    import numpy as np

    from mmemp.odometry.metrics import ate, chain
    from mmemp.refine.evaluate import TransformSource, frame_transforms
    from mmemp.refine.sequence import load_sequence

    out = Path(args.output) if args.output else Path(args.data) / "odometry"
    refuse_existing(out, args.force)  # before the work; the old output goes once the new one is ready
    seq = load_sequence(args.data, args.points)
    src = TransformSource(args.transforms)
    if src in (TransformSource.TRUTH, TransformSource.PSEUDO_GT):
        raise MmempError("--transforms must be a radar method (flow or icp)")
    T_rel = frame_transforms(seq, src, seed=args.seed)
    fused = seq.fused(args.seed)
    radar = chain(T_rel, seq.T_world_radar[0])
    pseudo = chain(fused.T_rel, seq.T_world_radar[0])
    out = Path(args.output) if args.output else Path(args.data) / "odometry"
    replace_output(out, args.force, "odometry.json")
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "trajectories.npz", time_s=seq.time_s, frames=np.asarray(seq.frames),
             T_world_radar_radar_only=radar, T_world_radar_pseudo_gt=pseudo, T_world_radar_truth=seq.T_world_radar,
             T_rel_radar_only=T_rel, T_rel_pseudo_gt=fused.T_rel, T_rel_pseudo_gt_cov=fused.T_rel_cov)
    doc = {"points": str(seq.points_dir), "transforms": src.value, "seed": args.seed,
           "note": "chains start at the first true radar pose; ATE after SE(3) alignment (evo)",
           "ate_radar_only": ate(radar, seq.T_world_radar, seq.time_s),
           "ate_pseudo_gt": ate(pseudo, seq.T_world_radar, seq.time_s),
           "ate_radar_only_unaligned": ate(radar, seq.T_world_radar, seq.time_s, align=False),
           "network_updates": fused.n_network_updates}
    (out / "odometry.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {out}: radar-only ({src.value}) ATE {doc['ate_radar_only']['rmse_m']:.3f} m, "
          f"pseudo ground truth ATE {doc['ate_pseudo_gt']['rmse_m']:.4f} m over {len(seq.frames)} frames")
    return 0


def add_commands(subparsers) -> None:
    """Register ``refine`` and ``odometry`` on an argparse sub-parser collection."""

    p = subparsers.add_parser(
        "refine", help="mark and remove spurious (multipath) points by spatial stability (Algorithm 1)",
        description="Velocity-adaptive spatial stability check over F aligned frames. Writes OUT (the clouds "
                    "with 'spurious' marks, scorable by `mmemp evaluate`), OUT/refined (marked points removed) "
                    "and OUT/refine.json.")
    p.add_argument("data", metavar="DATA", help="sequence store")
    p.add_argument("--points", metavar="P", help="points directory (default DATA/points/ca-cfar, made if absent)")
    p.add_argument("-o", "--output", metavar="OUT", help="output directory, a points directory (default <P>_refined)")
    add_force(p)
    p.add_argument("--window", type=int, metavar="F",
                   help="F, the refinement window: frames superimposed (default 5; learned rule: its classifier's, "
                        "which it must match)")
    p.add_argument("--frames", type=int, dest="window", action=Deprecated, new="--window")
    p.add_argument("--d0", type=float,
                   help="minimum neighbourhood radius d0 [m] (default 0.5; learned rule: its classifier's)")
    p.add_argument("--rule", choices=RULES, default="learned",
                   help="decision rule (default learned: the ghost classifier over the stability and Doppler "
                        "evidence, the best measured; percentile: the paper's, fewest neighbours; absolute: fewer "
                        "than n_min neighbours; expected: fewer neighbours than a static point would get; doppler: "
                        "radial velocity inconsistent with a static world; combined: expected or doppler)")
    p.add_argument("--threshold", type=float,
                   help="rule parameter: percentile q (default 5), count n_min (default 2), alpha (expected 0.75, "
                        "combined 0.25), Doppler z (default 4), ghost probability (default: the classifier's own)")
    p.add_argument("--classifier", metavar="PATH",
                   help="ghost classifier (.skops) for --rule learned (default: the shipped one); the features "
                        "are computed with the settings stored in it")
    p.add_argument("--transforms", choices=("flow", "pseudo-gt", "truth", "icp", "doppler"),
                   help="frame alignment: flow, the radar scene-flow network (default; learned rule: its "
                        "classifier's); pseudo-gt, the EKF pseudo ground truth; truth, exact; icp; doppler, "
                        "translation from the radial velocities")
    p.add_argument("--objects", choices=("recon", "none", "oracle"),
                   help="per-object neighbourhoods: from the dynamic reconstruction (recon; the default when "
                        "DATA/recon/ground-plane exists and the rule is not learned, else none), none, or from the "
                        "truth (oracle: an upper bound for comparison, not the method)")
    p.add_argument("--time-span", choices=("span", "sum-of-ages"),
                   help="reading of Algorithm 1's time span: span, t0 - t_{F-1} (default; learned rule: its "
                        "classifier's), or sum-of-ages")
    p.add_argument("--previous-only", action=argparse.BooleanOptionalAction,
                   help="count neighbours in the F-1 earlier frames only (default: no, the current frame counts "
                        "too; learned rule: as its classifier was trained)")
    p.add_argument("--seed", type=int, default=0, help="seed of the VI drift draw (pseudo-gt)")
    add_quiet(p)
    p.set_defaults(func=_cmd_refine)

    p = subparsers.add_parser(
        "odometry", help="radar-only trajectory (Kabsch chain) and the fused pseudo ground truth",
        description="Writes DIR/odometry.json (ATE via evo) and DIR/trajectories.npz.")
    p.add_argument("data", metavar="DATA", help="sequence store with radar and IMU")
    p.add_argument("--points", metavar="P", help="points directory (default DATA/points/ca-cfar)")
    p.add_argument("-o", "--output", metavar="OUT", help="output directory (default DATA/odometry)")
    add_force(p)
    p.add_argument("--transforms", choices=("flow", "icp", "doppler"), default="flow",
                   help="radar ego-motion method: flow (scene-flow network, default), icp, doppler (translation "
                        "from the radial velocities, no rotation)")
    p.add_argument("--seed", type=int, default=0, help="seed of the VI drift draw")
    add_quiet(p)
    p.set_defaults(func=_cmd_odometry)


def main(argv: list[str] | None = None) -> int:
    """``refine`` and ``odometry`` on their own: as under ``mmemp``, with only this stage's commands registered."""
    from mmemp.command import command_line, run

    return run(lambda: command_line(add_commands)[0], argv)


if __name__ == "__main__":
    sys.exit(main())
