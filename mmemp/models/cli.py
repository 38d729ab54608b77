"""CLI of the generator: ``mmemp train generator ...`` and ``mmemp enhance ...``.

:func:`add_commands` registers both on the ``mmemp`` sub-command parser; :func:`main` runs them
on their own (``python -m mmemp.models.cli ...``). torch loads inside the commands, so ``--help``
stays instant.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from mmemp.command import add_force, add_quiet, print_table, progress, replace_output
from mmemp.errors import MmempError

__all__ = ["add_commands", "main", "training_stores"]


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got '{text}'") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got '{text}'")
    return v


def _fmt(x, spec: str = ".3f") -> str:
    return "-" if x is None else format(x, spec)


# -- train generator ----------------------------------------------------------------------------------


def training_stores(data: list[str], val: list[str] | None, index: str | None) -> tuple[list, list | None]:
    """(training stores, validation stores or None) from DATA, --val and --index.

    With ``index`` (a campaign's ``DIR/index.json``, :mod:`simtest.campaign.index`): the done
    sequences of its train split train, those of its validation split validate (unless ``val``
    names other stores; with neither, ``--val-fraction`` of the train split is held out).
    """
    if index is None:
        if not data:
            raise MmempError("train generator: give training stores (DATA ...) or a campaign index (--index "
                             "DIR/index.json)")
        return list(data), val
    if data:
        raise MmempError(f"train generator: --index {index} and the stores {' '.join(data)} exclude each other; "
                         "give one of them")
    from simtest.campaign.index import stores

    train = stores(index, "train")
    if not train:
        raise MmempError(f"{index}: no finished sequence in the train split (see its rows' status and split)")
    if val is None:
        val = [str(p) for p in stores(index, "validation")] or None
    return [str(p) for p in train], val


def _cmd_train_generator(args) -> int:
    from mmemp.models.train import TrainConfig, train_generator

    kw = {"labels": args.labels, "features": args.features, "adversarial": args.mode == "gan",
          "epochs": args.epochs, "batch_size": args.batch_size, "lr": args.lr, "critic_lr": args.critic_lr,
          "focal_alpha": args.alpha, "focal_gamma": args.gamma, "adv_weight": args.adv_weight,
          "moving_weight": args.moving_weight, "multipath_weight": args.multipath_weight,
          "base_channels": args.base_channels, "depth": args.depth, "seed": args.seed, "device": args.device,
          "threads": args.threads, "val_fraction": args.val_fraction}
    kw = {k: v for k, v in kw.items() if v is not None}
    if args.doppler_roll is not None:
        kw["doppler_roll"] = args.doppler_roll
    if args.crop_range is not None:
        kw["crop_range"] = None if args.crop_range == 0 else args.crop_range
    config = TrainConfig(**kw)
    argv = getattr(args, "argv", None) or sys.argv[1:]
    command = "mmemp " + " ".join(shlex.quote(a) for a in argv)
    data, val = training_stores(args.data, args.val, args.index)
    if args.force and args.resume:
        raise MmempError("--force and --resume exclude each other: --force replaces RUN_DIR, --resume continues it")
    if not args.resume:
        replace_output(args.output, args.force, "config.json")
    result = train_generator(data, args.output, config, val_stores=val, resume=args.resume,
                             progress=progress(args), command=command)
    last = result.history[-1] if result.history else None
    best = next((h for h in result.history if h["epoch"] == result.best_epoch), None)
    if last is not None:
        secs = sum(h["seconds"] for h in result.history)
        print(f"{len(result.history)} epochs, {secs / 60:.1f} min; last train focal {last['train_focal']:.3e}")
    if best is not None and best.get("val") is not None:
        v = best["val"]
        print(f"best epoch {best['epoch'] + 1}: validation F1 {v['f1']:.3f} at threshold {v['threshold']:.2f} "
              f"(precision {_fmt(v['precision'])}, recall {_fmt(v['recall'])}), AP {v['ap']:.3f}")
    print(f"wrote {result.best}, {result.run_dir / 'last.pt'}, {result.run_dir / 'loss_curve.png'}")
    return 0


# -- enhance --------------------------------------------------------------------------------------------


def _cmd_enhance(args) -> int:
    from mmemp.models.infer import enhance_sequence, parse_thresholds, sweep_sequence

    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    from mmemp.datasets import Layout, detect_layout

    if detect_layout(args.data) is not Layout.STORE:
        return _enhance_folder(args)
    if args.sweep is None:
        if args.delta_m is not None or args.truth_snr_db is not None:
            raise MmempError("--delta-m and --truth-snr-db go with --sweep (to score one run, `mmemp evaluate`)")
        out = Path(args.output) if args.output else Path(args.data) / "points" / "generator"
        replace_output(out, args.force, "points.json")
        pdir = enhance_sequence(args.data, args.model, out, threshold=args.threshold, device=args.device,
                                progress=progress(args))
        frames = pdir.doc["frames"]
        n = sum(f["n_points"] for f in frames)
        n_mp = sum(f["n_multipath"] or 0 for f in frames)
        print(f"wrote {pdir.directory}: {len(frames)} frames, {n / max(len(frames), 1):.1f} points per frame, "
              f"{100 * n_mp / max(n, 1):.1f} % multipath ghosts "
              f"(threshold {pdir.doc['parameters']['threshold']:.2f})")
        return 0
    if args.threshold is not None:
        raise MmempError("--threshold and --sweep exclude each other")
    out = Path(args.output) if args.output else Path(args.data) / "points" / "generator_sweep"
    replace_output(out, args.force, "sweep.json")
    sweep = sweep_sequence(args.data, args.model, parse_thresholds(args.sweep), out,
                           delta_m=1.0 if args.delta_m is None else args.delta_m, truth_snr_db=args.truth_snr_db,
                           device=args.device, progress=progress(args))
    header = ["p_thr", "pts/frame", "clutter/frame", "RPCDL_%", "CD_m", "MHD_m", "ghost_%"]
    rows = [[f"{r['threshold_db']:g}", _fmt(r["points_per_frame"], ".1f"), _fmt(r["clutter_per_frame"], ".1f"),
             _fmt(r["rpcdl_pct"], ".1f"), _fmt(r["chamfer_m"]), _fmt(r["modified_hausdorff_m"]),
             _fmt(None if r["multipath_fraction"] is None else 100 * r["multipath_fraction"], ".1f")]
            for r in sweep.rows]
    if not args.quiet:
        print_table(header, rows)
    print(f"wrote {out / 'sweep.json'}")
    return 0


def _enhance_folder(args) -> int:
    """``mmemp enhance FOLDER``: marked cells of a frame folder (mmEMP / cube layouts)."""
    from mmemp.models.infer import enhance_folder

    for flag, value in (("--sweep", args.sweep), ("--delta-m", args.delta_m), ("--truth-snr-db", args.truth_snr_db)):
        if value is not None:
            raise MmempError(f"{flag} needs a sequence store (its truth); {args.data} is a frame folder")
    if args.output is None:  # recorded data often sits on read-only or shared disks: never write beside it unasked
        raise MmempError(f"{args.data}: a frame folder; name the output directory (-o OUT)")
    replace_output(args.output, args.force, "cells.json")
    doc = enhance_folder(args.data, args.model, args.output, threshold=args.threshold, device=args.device,
                         progress=progress(args))
    frames = doc["frames"]
    n = [f["n_cells"] for f in frames]
    p = doc["parameters"]
    out = args.output
    print(f"wrote {out}: {len(frames)} {doc['layout']} frames, {sum(n) / max(len(n), 1):.1f} marked cells per frame "
          f"(min {min(n)}, max {max(n)}), model {Path(p['model']).name} ({p['features']} features, threshold "
          f"{p['threshold']:.2f}); score with `mmemp evaluate {args.data} --points {out}`")
    return 0


# -- registration ---------------------------------------------------------------------------------------


def add_commands(subparsers) -> None:
    """Register ``train generator`` and ``enhance`` on an argparse sub-command parser."""
    p = subparsers.add_parser("train", help="train a network (generator)",
                              description="Train one of mmEMP's networks.")
    sub = p.add_subparsers(dest="network", required=True, parser_class=type(p))
    g = sub.add_parser(
        "generator", help="the RDM -> point-cloud generator (U-Net + critic, focal loss)",
        description="Train the generator that marks which RD cells hold real targets, on the radar frames of "
                    "the given stores. Writes RUN_DIR/{best.pt, last.pt, history.json, loss_curve.png, config.json}. "
                    "Defaults train a useful model on ~500 frames in ~15 min on 2 CPU cores.")
    g.add_argument("data", nargs="*", metavar="DATA",
                   help="training sequence stores, or directories holding stores (or --index)")
    g.add_argument("--index", metavar="DIR/index.json",
                   help="a campaign's index (`simtest campaign`): its train split trains, its validation split "
                        "validates (instead of DATA and --val)")
    g.add_argument("-o", "--output", required=True, metavar="RUN_DIR",
                   help="output directory, the run (required, no default)")
    add_force(g, "RUN_DIR")
    g.add_argument("--labels", choices=("truth", "dvir", "conventional"), default="truth",
                   help="label matrices: truth, the exact cell truth (default), or dvir / conventional, the dynamic "
                        "/ conventional VI reconstruction")
    g.add_argument("--val", nargs="+", metavar="VAL",
                   help="validation stores (default: the --index validation split, else hold out --val-fraction "
                        "of the training stores, by sequence)")
    g.add_argument("--val-fraction", type=float, help="share of stores held out without --val (default 0.2)")
    g.add_argument("--mode", choices=("gan", "plain"), default="gan",
                   help="gan: focal loss + adversarial critic (the paper's); plain: focal loss only (default gan)")
    g.add_argument("--features", choices=("rdm", "cube"),
                   help="input: rdm, the integrated RDM, or cube, RDM + azimuth phase coherence from the RD cube "
                        "(default cube)")
    g.add_argument("--epochs", type=_positive_int, help="epochs (default 12)")
    g.add_argument("--batch-size", type=_positive_int, help="frames per step (default 8)")
    g.add_argument("--lr", type=float, help="generator learning rate (default 2e-3, cosine decay)")
    g.add_argument("--critic-lr", type=float, help="critic learning rate (default 1e-3)")
    g.add_argument("--alpha", type=float, help="focal-loss alpha, weight of target cells (default 0.75)")
    g.add_argument("--gamma", type=float, help="focal-loss gamma (default 2)")
    g.add_argument("--adv-weight", type=float, help="weight of the adversarial term (default 0.005)")
    g.add_argument("--moving-weight", type=float,
                   help="focal-loss weight of target cells on moving objects (truth labels only; default 1)")
    g.add_argument("--multipath-weight", type=float,
                   help="focal-loss weight of multipath-ghost cells, which are negatives (truth labels only; "
                        "default 1)")
    g.add_argument("--base-channels", type=_positive_int, help="U-Net width of the first level (default 16)")
    g.add_argument("--depth", type=_positive_int, help="U-Net poolings (default 3)")
    g.add_argument("--crop-range", type=int, metavar="BINS",
                   help="train on random range crops of BINS bins, 0 for whole maps (default 128)")
    g.add_argument("--doppler-roll", action=argparse.BooleanOptionalAction,
                   help="augment by rolling each batch along Doppler by a random shift; the generator then gets no "
                        "Doppler coordinate (default on)")
    g.add_argument("--seed", type=int, help="seed of weights, batches, crops and split (default 0)")
    g.add_argument("--device", help="torch device: cpu, cuda, cuda:1 (default cpu)")
    g.add_argument("--threads", type=_positive_int, help="CPU threads (default: all cores)")
    g.add_argument("--resume", action="store_true", help="continue the run in RUN_DIR from its last.pt")
    add_quiet(g)
    g.set_defaults(func=_cmd_train_generator)

    e = subparsers.add_parser(
        "enhance", help="generator point clouds of every radar frame (or a threshold sweep)",
        description="Run a trained generator on every radar frame's RDM, estimate the angles of the marked cells "
                    "and write a points directory (NNNNNN.npz + points.json, as `mmemp baseline`), which "
                    "`mmemp evaluate DATA --points P` scores. On a frame folder (recorded frames, "
                    "mmemp.datasets) it writes a cells directory instead (-o CELLS, required), "
                    "which `mmemp evaluate FOLDER --points CELLS` scores cell by cell against the folder's labels.")
    e.add_argument("data", metavar="DATA",
                   help="sequence store, or a frame folder in a public layout (mmEMP's data/*.mat, a cube folder "
                        "with radar.json): then the marked cells of every frame go to a cells directory")
    e.add_argument("--model", metavar="CKPT",
                   help="generator checkpoint (best.pt of a run; default: the shipped model that fits the input: "
                        "'cube' features for stores and cube folders, the RDM-only model for integrated maps)")
    e.add_argument("-o", "--output", metavar="OUT",
                   help="output directory, a points directory (default DATA/points/generator, with --sweep "
                        "DATA/points/generator_sweep; required for a frame folder: its cells directory)")
    add_force(e)
    e.add_argument("--threshold", type=float, help="probability threshold (default: the checkpoint's)")
    e.add_argument("--sweep", metavar="A:B:STEP|T1,T2,...",
                   help="probability thresholds to sweep; writes one points directory each, metrics and sweep.json")
    e.add_argument("--delta-m", type=float, help="with --sweep: clutter / coverage radius [m] (default 1)")
    e.add_argument("--truth-snr-db", type=float, help="with --sweep: truth visibility, per-path SNR [dB]")
    e.add_argument("--device", default="cpu", help="torch device (default cpu)")
    e.add_argument("--threads", type=_positive_int,
                   help="CPU threads of the network (default: all cores; 1 is faster on a busy machine)")
    add_quiet(e)
    e.set_defaults(func=_cmd_enhance)


def main(argv: list[str] | None = None) -> int:
    """``train generator`` and ``enhance`` on their own (``python -m mmemp.models.cli ...``): as under ``mmemp``,
    with only this stage's commands registered."""
    from mmemp.command import command_line, run

    return run(lambda: command_line(add_commands)[0], argv)


if __name__ == "__main__":
    sys.exit(main())
