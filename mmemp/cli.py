"""``mmemp``: the method's command line, a thin layer over :mod:`mmemp.pipeline`.

Heavy modules (numpy, scipy, zarr, matplotlib) load inside the commands, so ``mmemp --help`` is
instant. Bad input of any kind -- arguments, stores, points directories -- ends in one
``error: ...`` line on stderr and exit status 2; anything else is a bug and keeps its traceback.

The parser, that error handling and the printed table are :mod:`mmemp.command`'s: each stage in
:data:`COMMAND_MODULES` gets the sub-command parser through its ``add_commands`` and runs on its own
through :mod:`mmemp.command` too, so no stage imports this module.
"""

from __future__ import annotations

import argparse
import importlib
import shutil
import sys
from pathlib import Path

from mmemp.command import add_force, add_quiet, command_line, progress, refuse_existing, replace_output, run
from mmemp.command import print_table as _print_table
from mmemp.errors import MmempError

#: CFAR kinds by their CLI names (the values of ``mmemp.baselines.cfar.CfarKind``)
METHODS = ("ca-cfar", "os-cfar")


def _pair(text: str) -> tuple[int, int]:
    """'R,D' -> (R, D), two non-negative integers."""
    try:
        r, d = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two integers R,D (range, Doppler), got '{text}'") from None
    if r < 0 or d < 0:
        raise argparse.ArgumentTypeError(f"cells must be non-negative, got '{text}'")
    return r, d


def _fmt(x, spec: str = ".3f", none: str = "-") -> str:
    return none if x is None else format(x, spec)


def _pct(fraction: float | None) -> str:
    return _fmt(None if fraction is None else 100 * fraction, ".1f")


# -- baseline ---------------------------------------------------------------------------------------


def _cmd_baseline(args) -> int:
    if args.sweep is not None and args.array_cal is not None:
        raise MmempError("--array-cal goes with one threshold, not with --sweep")
    if args.sweep is None:
        for flag, value in (("--report", args.report), ("--delta-m", args.delta_m),
                            ("--truth-snr-db", args.truth_snr_db)):
            if value is not None:
                raise MmempError(f"{flag} goes with --sweep (for one threshold, run `mmemp evaluate`)")
        return _baseline_once(args)
    return _baseline_sweep(args)


def _baseline_once(args) -> int:
    from mmemp.pipeline import BaselineConfig, run_baseline

    kw = {"threshold_db": args.threshold_db}
    if args.pfa is not None:
        kw["pfa"] = args.pfa
    config = BaselineConfig(args.method, guard=args.guard, train=args.train, array_cal=args.array_cal, **kw)
    out = Path(args.output) if args.output else Path(args.data) / "points" / config.tag
    replace_output(out, args.force, "points.json")
    pdir = run_baseline(args.data, config, out, progress=progress(args))
    frames = pdir.doc["frames"]
    n = sum(f["n_points"] for f in frames)
    n_mp = sum(f["n_multipath"] for f in frames)
    p = pdir.doc["parameters"]
    print(f"wrote {pdir.directory}: {len(frames)} frames, {n / len(frames):.1f} points per frame, "
          f"{100 * n_mp / max(n, 1):.1f} % multipath (threshold {p['factor_db']:.2f} dB, Pfa {p['pfa']:.2g})")
    return 0


def _baseline_sweep(args) -> int:
    from mmemp.pipeline import parse_sweep, run_sweep
    from mmemp.report import find_sweeps, write_sweep_figures

    thresholds = parse_sweep(args.sweep)
    sweep_dir = Path(args.output) if args.output else Path(args.data) / "points" / f"{args.method}_sweep"
    replace_output(sweep_dir, args.force, "sweep.json")
    sweep = run_sweep(args.data, args.method, thresholds, sweep_dir, guard=args.guard, train=args.train,
                      delta_m=1.0 if args.delta_m is None else args.delta_m, truth_snr_db=args.truth_snr_db,
                      progress=progress(args))
    if not args.quiet:
        _sweep_table(sweep)
    figures = write_sweep_figures(find_sweeps(sweep_dir.parent), sweep_dir.parent)
    if args.report:
        report = Path(args.report)
        report.mkdir(parents=True, exist_ok=True)
        for f in figures:
            shutil.copy2(f, report / f.name)
        shutil.copy2(sweep_dir / "sweep.json", report / f"{sweep.method}_sweep.json")
    print(f"wrote {sweep_dir / 'sweep.json'} and {', '.join(str(f) for f in figures)}"
          + (f" (copied to {args.report})" if args.report else ""))
    return 0


def _sweep_table(sweep) -> None:
    _print_table(
        ["thr_dB", "Pfa", "pts/frame", "clutter/frame", "RPCDL_%", "CD_m", "MHD_m", "multipath/frame", "ghosts/frame",
         "ghost_%", "noise_%"],
        [[f"{r['threshold_db']:g}", f"{r['pfa']:.1e}", _fmt(r["points_per_frame"], ".1f"),
          _fmt(r["clutter_per_frame"], ".1f"), _fmt(r["rpcdl_pct"], ".1f"), _fmt(r["chamfer_m"]),
          _fmt(r["modified_hausdorff_m"]), _fmt(r["multipath_per_frame"], ".1f"), _fmt(r["ghost_per_frame"], ".1f"),
          _pct(r["ghost_fraction"]), _pct(r["noise_fraction"])] for r in sweep.rows])
    print("multipath: cell multipath fraction >= 0.5; ghost: multipath and not noise; noise: cell path energy "
          "below the noise")


# -- evaluate ---------------------------------------------------------------------------------------


def _cmd_evaluate(args) -> int:
    from mmemp.pipeline import evaluate_points
    from mmemp.pipeline.evaluate import format_evaluation

    m = evaluate_points(args.data, args.points, delta_m=args.delta_m, truth_snr_db=args.truth_snr_db,
                        truth=args.truth, progress=progress(args))
    if not args.quiet:
        print(format_evaluation(m))
    print(f"wrote {Path(args.points) / ('metrics.json' if args.truth == 'radar' else 'metrics_camera.json')}")
    return 0


def _cmd_report(args) -> int:
    from mmemp.report.summary import write_summary

    out = Path(args.output) if args.output else Path(args.data) / "report"
    print(f"wrote {write_summary(args.data, out, force=args.force)}")
    return 0


# -- entry point ------------------------------------------------------------------------------------

# Stages that register their own subcommands (each module: ``add_commands(subparsers)``, light imports only).
COMMAND_MODULES: tuple[str, ...] = ("mmemp.recon.cli", "mmemp.models.cli", "mmemp.refine.cli",
                                   "mmemp.studies.ablation", "mmemp.regress", "mmemp.datasets.cli",
                                   "mmemp.studies.cli", "mmemp.compare", "mmemp.baselines.array_cal")


def build_parser() -> argparse.ArgumentParser:
    ap, sub = command_line()
    p = sub.add_parser("baseline", help="CFAR + FFT-angle point clouds of every radar frame (or a threshold sweep)",
                       description="CFAR on the channel-integrated RDM, FFT beamforming, labels from the cell "
                                   "truth. Writes a points directory (NNNNNN.npz per frame + points.json).")
    p.add_argument("data", metavar="DATA", help="sequence store (made by `simtest radar` / `simtest generate`)")
    p.add_argument("--method", required=True, choices=METHODS, help="CFAR kind: ca-cfar or os-cfar")
    thr = p.add_mutually_exclusive_group()
    thr.add_argument("--threshold-db", type=float, help="threshold above the noise estimate [dB]")
    thr.add_argument("--pfa", type=float, help="false-alarm probability per cell (default 1e-4)")
    thr.add_argument("--sweep", metavar="A:B[:STEP]",
                     help="threshold sweep in dB, ends included (e.g. 1:8): points and metrics per threshold "
                          "and sweep.json in the sweep directory, figures of every sweep beside it in its parent")
    p.add_argument("--guard", type=_pair, default=(2, 2), metavar="R,D", help="guard cells per side (default 2,2)")
    p.add_argument("--train", type=_pair, default=(8, 4), metavar="R,D",
                   help="training cells per side (default 8,4)")
    p.add_argument("--array-cal", metavar="FILE", help="array calibration (`mmemp calibrate-array`) applied before "
                                                       "beamforming (default none)")
    p.add_argument("-o", "--output", metavar="OUT",
                   help="output directory, a points directory (default DATA/points/<method>[_<threshold>], "
                        "with --sweep DATA/points/<method>_sweep)")
    add_force(p)
    p.add_argument("--delta-m", type=float, help="with --sweep: clutter / coverage radius [m] (default 1)")
    p.add_argument("--truth-snr-db", type=float,
                   help="with --sweep: truth visibility, per-path SNR [dB] (default: the preset's ideal-detector "
                        "SNR at Pd 0.5, Pfa 1e-4)")
    p.add_argument("--report", metavar="DIR", help="with --sweep: also copy the figures and sweep.json here")
    add_quiet(p)
    p.set_defaults(func=_cmd_baseline)

    p = sub.add_parser("evaluate", help="score a points directory against the store's truth",
                       description="Chamfer, modified Hausdorff, median NN distances, clutter, RPCDL against the "
                                   "radar-visible truth cloud, and multipath ghost counts / scores. Writes "
                                   "POINTS/metrics.json and POINTS/metrics/.")
    p.add_argument("data", metavar="DATA", help="sequence store")
    p.add_argument("--truth", choices=("radar", "camera"), default="radar",
                   help="radar: the radar-visible truth cloud (default); camera: the paper-style camera feature "
                        "cloud (writes metrics_camera.json)")
    p.add_argument("--points", required=True, metavar="P", help="points directory")
    p.add_argument("--delta-m", type=float, default=1.0, help="clutter / coverage radius [m] (default 1)")
    p.add_argument("--truth-snr-db", type=float,
                   help="truth visibility, per-path SNR [dB] (default: the preset's ideal-detector SNR at "
                        "Pd 0.5, Pfa 1e-4)")
    add_quiet(p)
    p.set_defaults(func=_cmd_evaluate)
    p = sub.add_parser("report", help="one markdown page of every scored points directory of a store",
                       description="Writes OUT/README.md (the pipeline page) from the results on disk; "
                                   "`simtest report`'s truth.md and pictures may sit beside it.")
    p.add_argument("data", metavar="DATA", help="sequence store")
    p.add_argument("-o", "--output", metavar="OUT",
                   help="output directory of the page (default DATA/report); writes README.md and baselines/")
    add_force(p, "OUT/README.md")
    add_quiet(p)
    p.set_defaults(func=_cmd_report)
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_commands(sub)
    _ablation_grammar(sub.choices["ablation"])
    return ap


def _ablation_grammar(p: argparse.ArgumentParser) -> None:
    """``mmemp ablation`` in the shared grammar (docs/cli.md): its -q's help and the overwrite policy."""
    for a in p._actions:
        if a.dest == "quiet":
            a.help = "no progress bars, tables or notes: errors, warnings and the closing line only"
        if a.dest == "output":
            a.help = "output directory, the report (required, no default)"
        if a.dest in ("rule", "transforms") and a.choices:
            a.help = (f"refinement {'decision rule' if a.dest == 'rule' else 'frame alignment'}: "
                      f"{', '.join(a.choices)} (default {a.default}; as `mmemp refine`)")
    add_force(p)
    run_ablation = p.get_default("func")

    def guarded(args) -> int:
        refuse_existing(args.output, args.force)  # a report folder: written over with --force, never emptied
        return run_ablation(args)

    p.set_defaults(func=guarded)


def main(argv: list[str] | None = None) -> int:
    """Run ``mmemp`` on ``argv`` (default ``sys.argv[1:]``): :func:`mmemp.command.run` of :func:`build_parser`."""
    return run(build_parser, argv)


if __name__ == "__main__":
    sys.exit(main())
