"""Type-I error and power of the drive-level verdict (``mmemp.stats``) against the old frame-level test.

Null and known-effect studies are simulated in the studies' shape (``mmemp.stats.StudyShape``: two methods,
8 drives x 40 AR(1)-correlated frames (coefficient 0.9) x 3 training seeds, a per-(method, seed) effect
shared by every drive, a drive effect common to both methods, method-by-drive and seed-by-drive terms).
For each simulated study three tests are run on the same data:

* ``drive``: the verdict of ``mmemp.stats`` (sign-flip over drive means and the t over drive and seed
  variance, the two-level bootstrap CI); a rejection is ``holds`` or ``reversed``;
* ``frame``: the old test, the seeds averaged per frame and a Wilcoxon signed-rank test over every frame;
* ``drive_seeds_averaged``: the sign-flip over drive means alone, the seeds averaged away (what the seed
  term of the test is there for).

Prints one line per simulation and, last, ``type1_drive=… type1_frame=… power_drive=…`` (power at the
stated effect). Writes the figures to ``benchmarks/results/stats_calibration.json``.
Run: ``python benchmarks/stats_calibration.py [--sims N] [--effect E] [--seed S]``.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from mmemp.stats import ALPHA, StudyShape, calibrate, signflip_p

OUT = Path(__file__).resolve().parent / "results" / "stats_calibration.json"


def seeds_averaged_rate(shape: StudyShape, n_sim: int, seed: int) -> float:
    """Rejection rate of the sign-flip over seed-averaged drive means alone (no seed term)."""
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(n_sim):
        d = shape.frames_of(rng).mean(-1).mean(1)  # [2, drives]: frames, then seeds averaged
        hits += signflip_p(d[0] - d[1]) < ALPHA
    return hits / n_sim


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sims", type=int, default=2000, help="simulated studies per case (default 2000)")
    ap.add_argument("--effect", type=float, default=8.0,
                    help="the known effect of the power case, in the figure's unit (default 8 = 4 seed sds)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    null = StudyShape()
    alt = replace(null, effect=args.effect)
    r0 = calibrate(null, args.sims, seed=args.seed)
    r1 = calibrate(alt, args.sims, seed=args.seed + 1)
    avg = seeds_averaged_rate(null, args.sims, args.seed + 2)
    doc = {"shape": asdict(null), "effect": args.effect, "alpha": ALPHA, "sims": args.sims, "seed": args.seed,
           "type1_drive": r0["drive"], "type1_drive_mc_se": r0["drive_mc_se"],
           "type1_frame": r0["frame"], "type1_frame_mc_se": r0["frame_mc_se"],
           "type1_drive_seeds_averaged": avg,
           "power_drive": r1["drive"], "power_drive_mc_se": r1["drive_mc_se"], "power_frame": r1["frame"]}
    from _results import results_dir

    out = results_dir() / OUT.name
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"null ({args.sims} studies): verdict rejects {r0['drive']:.3f} ± {r0['drive_mc_se']:.3f}, "
          f"frame-level Wilcoxon {r0['frame']:.3f}, drive sign-flip with the seeds averaged away {avg:.3f}")
    print(f"effect {args.effect:g} ({args.effect / null.sd_seed:g} seed sds): verdict holds or reversed "
          f"{r1['drive']:.3f} ± {r1['drive_mc_se']:.3f}, frame-level {r1['frame']:.3f}")
    print(f"wrote {out}")
    print(f"type1_drive={r0['drive']:.3f} type1_frame={r0['frame']:.3f} power_drive={r1['drive']:.3f}")
    return 0 if r0["drive"] <= ALPHA + 2 * math.sqrt(ALPHA * (1 - ALPHA) / args.sims) else 1


if __name__ == "__main__":
    raise SystemExit(main())
