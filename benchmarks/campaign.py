"""Campaign throughput on Ray: ``python benchmarks/campaign.py [--frames 10] [--sequences 6]``.

Runs one campaign of ``--sequences`` sequences (the corner reflector scene over a grid of seeds, ``--frames``
radar frames each) twice, with 1 and then 2 local Ray workers, each into a fresh temporary directory, and
prints radar frames per second of each run (wall clock, Ray start included) and their ratio. The stores of
both runs must have the same digests (checked). Last line: ``fps_1=X fps_2=Y scaling=Z`` (goal: Z >= 0.8 x
the number of workers on an otherwise idle machine, here 1.6).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CAMPAIGN = """[campaign]
name = "bench"
description = "throughput benchmark"
seed = 1
frames = {frames}

[[base]]
scene = "{scene}"
name = "corner"

[grid]
seed = {seeds}

[split]
by = "none"
"""


def run(workers: int, frames: int, sequences: int, tmp: Path) -> tuple[float, dict]:
    camp = tmp / f"c{workers}.toml"
    camp.write_text(CAMPAIGN.format(frames=frames, scene=ROOT / "scenes" / "corner_reflector.toml",
                                    seeds=list(range(1, sequences + 1))))
    out = tmp / f"out{workers}"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "simtest.cli", "campaign", str(camp), "-o", str(out), "--workers",
                    str(workers), "-q"], check=True)
    wall = time.perf_counter() - t0
    rows = json.loads((out / "index.json").read_text())["sequences"]
    return wall, {r["spec"]["seed"] if isinstance(r.get("spec"), dict) and "seed" in r["spec"] else r["name"]:
                  r["store_digest"] for r in rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--sequences", type=int, default=6)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        w1, dig1 = run(1, args.frames, args.sequences, tmp)
        w2, dig2 = run(2, args.frames, args.sequences, tmp)
    n = args.frames * args.sequences
    if sorted(dig1.values()) != sorted(dig2.values()):
        print("error: the 1- and 2-worker runs gave different stores", file=sys.stderr)
        return 1
    fps1, fps2 = n / w1, n / w2
    print(f"{args.sequences} sequences x {args.frames} frames: 1 worker {w1:.1f} s, 2 workers {w2:.1f} s "
          "(wall clock, local Ray start included); stores identical")
    print(f"fps_1={fps1:.2f} fps_2={fps2:.2f} scaling={fps2 / fps1:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
