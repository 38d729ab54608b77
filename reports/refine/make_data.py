"""Make the refinement experiment's sequence stores from the frozen split: ``python reports/refine/make_data.py DIR``.

The drives are declared once, in ``scenes/splits/frozen.toml`` (read by :mod:`mmemp.split`): this
script simulates every sequence of the studies it is given (default ``refine`` and
``per_object``: the ego-moving radar + IMU drives of :func:`mmemp.refine.scenes.ego_variant` and
the urban-crossing drives with their camera) into ``DIR/NAME``, the ego drives' scene files into
``DIR/scenes/NAME.toml``. Runs are resumable (``simtest generate --resume``): rerunning after an
interruption finishes what is missing and leaves complete stores alone.

``--list PART`` prints the store paths of one part of the split instead (``train``,
``validation``, ``test``), so the recipe below names no sequence by hand::

    python reports/refine/make_data.py DATA
    T=$(python reports/refine/make_data.py DATA --list train --uses refine)       # ten drives
    V=$(python reports/refine/make_data.py DATA --list validation --uses refine)  # every choice
    E=$(python reports/refine/make_data.py DATA --list test --uses refine)        # scored once
    C=$(python reports/refine/make_data.py DATA --list test --uses per_object)
    python -m mmemp.odometry.train flow $T --epochs 8          # mmemp/odometry/weights/sceneflow.pt
    python -m mmemp.refine.classifier $T --validation $V       # the shipped ghost classifier
    for d in $C; do mmemp reconstruct $d --variant ground-plane; done
    python -m mmemp.refine.report $E --per-object $C -o reports/refine

(The inertial network is trained on simulated drives of its own: ``python -m mmemp.odometry.train
inertial``.)
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from mmemp.errors import MmempError
from mmemp.split import DEFAULT_SPLIT, Subset, Use, load_split


def stores(split_path: Path, out: Path, uses: list[str], part: str | None) -> list:
    """(sequence, store path) of the chosen studies and part, in split-file order."""
    sp = load_split(split_path)
    seqs = [s for s in sp.sequences(part) if any(Use(u) in s.uses for u in uses)]
    return [(s, out / s.name) for s in seqs]


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="make_data.py", description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path, help="directory of the stores (DIR/NAME) and the ego drives' scene files")
    ap.add_argument("--uses", nargs="+", default=[Use.REFINE.value, Use.PER_OBJECT.value],
                    choices=[u.value for u in Use], help="studies whose sequences to make (default refine per_object)")
    ap.add_argument("--list", choices=[s.value for s in Subset], default=None, metavar="PART",
                    help="print the store paths of one part (train, validation, test) instead of simulating")
    ap.add_argument("--split", type=Path, default=DEFAULT_SPLIT, help="split file (default: the frozen split)")
    args = ap.parse_args(argv)
    try:
        chosen = stores(args.split, args.dir, args.uses, args.list)
        if args.list is not None:
            print(" ".join(str(p) for _, p in chosen))
            return 0
        args.dir.mkdir(parents=True, exist_ok=True)
        for seq, store in chosen:
            cmd = [sys.executable, "-m", "simtest.cli", *seq.generate_args(args.dir / "scenes", store),
                   "--resume", "-q"]
            subprocess.run(cmd, check=True)
            print(f"{seq.name} ({seq.split}): {store}", flush=True)
    except MmempError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except subprocess.CalledProcessError as exc:
        return exc.returncode
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
