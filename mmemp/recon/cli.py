"""``mmemp reconstruct``: dynamic visual-inertial reconstruction and VI label matrices of a sequence.

``add_commands(subparsers)`` registers the command with the ``mmemp`` parser; ``main(argv)`` runs it
alone (``python -m mmemp.recon.cli reconstruct DATA``). Heavy imports happen inside the command.
"""

from __future__ import annotations

import sys
from pathlib import Path

from mmemp.command import add_force, add_quiet, print_table, progress, refuse_existing
from mmemp.errors import MmempError

VARIANT_NAMES = ("paper-literal", "paper-rays", "const-velocity", "ground-plane")


def add_commands(subparsers) -> None:
    """Register ``reconstruct`` on an argparse subparsers object."""
    p = subparsers.add_parser(
        "reconstruct", help="VI reconstruction (static map, DVIR of moving objects) and label matrices",
        description="Tracks features on the camera images, triangulates the background, reconstructs every "
                    "movable object with the chosen DVIR variant(s) and the conventional baseline, and writes "
                    "points, velocities and RDM label matrices for every radar frame (OUT/recon/<source>/, "
                    "OUT/labels/<source>/), with a summary of errors against the truth.")
    p.add_argument("data", metavar="DATA", help="sequence store with camera frames (simtest generate)")
    p.add_argument("--variant", nargs="+", action="extend", choices=(*VARIANT_NAMES, "all"), metavar="V",
                   help=f"DVIR variants, one or more: {', '.join(VARIANT_NAMES)} or all (default ground-plane)")
    p.add_argument("-o", "--output", metavar="OUT",
                   help="output directory, into which recon/<source>/ and labels/<source>/ go (default DATA)")
    p.add_argument("--pose", choices=("drift", "truth"), default="drift",
                   help="pose source: drift, VIO-like drift over the recorded camera poses (default), or truth, "
                        "the recorded poses as they are")
    p.add_argument("--pose-seed", type=int, default=0, help="seed of the pose drift (default 0)")
    p.add_argument("--pixel-noise", type=float, default=0.5, help="pixel noise added to the tracks [px] (0.5)")
    p.add_argument("--noise-seed", type=int, default=0, help="seed of the pixel noise (default 0)")
    p.add_argument("--window", type=int, default=9, help="camera frames per multi-frame window (default 9)")
    p.add_argument("--erode", type=int, default=0, metavar="PX", help="erode every instance mask by PX")
    p.add_argument("--dilate", type=int, default=0, metavar="PX", help="dilate every instance mask by PX")
    p.add_argument("--miss-prob", type=float, default=0.0, metavar="P",
                   help="miss each object in each frame with probability P")
    p.add_argument("--solve-degenerate", action="store_true",
                   help="solve objects that fail a degeneracy check anyway (marked forced) instead of leaving them out")
    add_force(p, "OUT/recon/<variant>")
    p.add_argument("--no-eval", action="store_true", help="do not open the truth (no truth labels, no summary)")
    add_quiet(p)
    p.set_defaults(func=cmd_reconstruct)


def _fmt(x, spec: str = ".3f") -> str:
    return "-" if x is None else format(x, spec)


def summary_rows(ev: dict) -> tuple[list[str], list[list[str]]]:
    header = ["source", "dyn 3-D cam [m]", "dyn 3-D world [m]", "transl. [m]", "objects ok", "label IoU",
              "label recall", "moving-cell recall", "moving-cell precision"]
    rows = []
    for s, m in ev["sources"].items():
        rows.append([s, _fmt(m["dyn_cam_median_m"]), _fmt(m["dyn_median_m"]), _fmt(m["trans_median_m"]),
                     f"{m['objects_ok']}/{m['objects']}" if m["objects"] else "-", _fmt(m["label_iou_truth"]),
                     _fmt(m["label_recall_truth"]), _fmt(m["dyn_cell_recall"]), _fmt(m["dyn_cell_precision"])])
    return header, rows


def cmd_reconstruct(args) -> int:
    import json

    from mmemp.recon.dvir import DvirConfig, Variant
    from mmemp.recon.features import TrackerConfig
    from mmemp.recon.inputs import PoseConfig, ReconInputs
    from mmemp.recon.masks import MaskDegradation
    from mmemp.recon.output import write_reconstruction, write_truth_labels
    from mmemp.recon.pipeline import ReconConfig, reconstruct
    from simtest.store import open_sequence

    names = args.variant or ["ground-plane"]
    variants = tuple(Variant) if "all" in names else tuple(dict.fromkeys(Variant(n) for n in names))
    if args.window < 2:
        raise MmempError(f"--window must be >= 2, got {args.window}")
    if args.pixel_noise < 0:
        raise MmempError(f"--pixel-noise must be >= 0, got {args.pixel_noise}")
    try:
        masks = MaskDegradation(erode_px=args.erode, dilate_px=args.dilate, miss_prob=args.miss_prob)
    except ValueError as exc:
        raise MmempError(str(exc)) from None
    reader = open_sequence(args.data)
    out = Path(args.output) if args.output else Path(args.data)
    for v in variants:
        refuse_existing(out / "recon" / v.value, args.force)
    inputs = ReconInputs.from_store(reader, pose=PoseConfig(kind=args.pose, seed=args.pose_seed), masks=masks)
    config = ReconConfig(variants=variants, dvir=DvirConfig(window=args.window, strict=not args.solve_degenerate),
                         tracker=TrackerConfig(pixel_noise_px=args.pixel_noise, seed=args.noise_seed))
    bar = None
    if progress(args):
        from tqdm import tqdm

        def bar(it, desc="reconstruct"):
            return tqdm(it, desc=desc, unit="frame", leave=False)
    rec = reconstruct(inputs, config, progress=bar)
    root = write_reconstruction(rec, out, progress=bar)
    print(f"wrote {root} and {out / 'labels'}: {len(inputs.radar_indices)} radar frames, sources "
          f"{', '.join(rec.sources)}")
    for s in rec.sources:
        reasons: dict[str, int] = {}
        for fp in rec.frames[s]:
            for o in fp.objects:
                if not o["ok"]:
                    reasons[o["reason"].split(":")[0]] = reasons.get(o["reason"].split(":")[0], 0) + 1
        if reasons and not args.quiet:
            print(f"  {s}: objects left out or forced -- " + "; ".join(f"{k} x{v}" for k, v in reasons.items()))
    if args.no_eval:
        return 0
    from mmemp.recon.evaluate import evaluate
    from mmemp.recon.output import _jsonable

    write_truth_labels(reader, out, inputs.radar_indices)
    ev = evaluate(reader, rec)
    (root / "summary.json").write_text(json.dumps(_jsonable(ev), indent=1))
    if not args.quiet:
        print("errors against the truth (medians; 3-D error of features on moving objects, in the camera frame "
              "and in world; translation over one camera interval):")
        print_table(*summary_rows(ev))
    print(f"wrote {root / 'summary.json'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``reconstruct`` on its own (``python -m mmemp.recon.cli reconstruct DATA``): as under ``mmemp``, with
    only this stage's command registered."""
    from mmemp.command import command_line, run

    return run(lambda: command_line(add_commands)[0], argv)


if __name__ == "__main__":
    sys.exit(main())
