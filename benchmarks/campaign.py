"""Campaign throughput on Ray: ``python benchmarks/campaign.py [--frames 10] [--sequences 6] [--repeats 3]``.

Runs one campaign of ``--sequences`` sequences (the corner reflector scene over a grid of seeds, ``--frames``
radar frames each) with 1 and with 2 local Ray workers, ``--repeats`` times each (alternating which goes
first), each run into a fresh temporary directory, and prints radar frames per second of each run and the
ratio of the medians.

What the clock covers: :func:`simtest.campaign.runner.run_campaign` on a Ray that is already started, with
one worker process per CPU already up and past its imports (Mitsuba, Dr.Jit, the simulator): writing and
checking the scenes, every task, every index write. Ray's start and the workers' imports are timed apart
and printed (``ray_start``), not counted: a campaign of thousands of sequences pays them once.

Threads: ``--threads N`` gives every task N Dr.Jit/BLAS threads; by default each run uses the campaign's
default, the cores shared among the workers (so on 2 cores the 1-worker run's Dr.Jit already uses both
cores, and the ratio measures what the second process adds over the second thread). ``--threads 1``
measures worker scaling at one core per worker. The stores of every run must have the same digests
(checked). Last line: ``fps_1=X fps_2=Y scaling=Z`` (goal: Z >= 0.8 x the number of workers on an otherwise
idle machine, here 1.6). On a shared machine the wall clock mostly measures the other jobs; the CPU seconds
per frame and the cores each run kept busy (from the tasks' own CPU time) say what the campaign itself
costs.
"""

from __future__ import annotations

import argparse
import os
import statistics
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


def _warm() -> tuple[int, str]:
    """A worker's imports (the task body's first seconds), done before the clock starts; (pid, the tree of simtest)."""
    import simtest.pipeline
    from simtest.llvm import import_mitsuba

    import_mitsuba()
    time.sleep(0.5)  # hold the CPU so that the next warm task starts another worker
    return os.getpid(), str(Path(simtest.pipeline.__file__).resolve().parents[1])


def run(workers: int, threads: int | None, campaign, out: Path) -> tuple[float, float, float, dict[str, str]]:
    """(seconds of the campaign, seconds of Ray's start and warm-up, CPU seconds of its tasks, {sequence: digest})."""
    import ray

    from simtest.campaign.runner import run_campaign
    from simtest.llvm import configure_llvm

    # the workers import the simulator from this tree (a copy of it stays fixed while others edit theirs)
    env = {"DRJIT_LIBLLVM_PATH": configure_llvm(dict(os.environ)),
           "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    t0 = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, runtime_env={"env_vars": env}, log_to_driver=False,
             logging_level="ERROR")
    try:
        warm = ray.remote(num_cpus=1)(_warm)
        got = ray.get([warm.remote() for _ in range(workers)])
        if len({pid for pid, _ in got}) != workers:
            print(f"note: warm-up reached {len({pid for pid, _ in got})} of {workers} workers", file=sys.stderr)
        if any(Path(src) != ROOT for _, src in got):
            raise SystemExit(f"error: the workers import simtest from {got[0][1]}, not from {ROOT}")
        start_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        rows = run_campaign(campaign, out, workers=workers, threads=threads, progress=False)
        wall = time.perf_counter() - t1
    finally:
        ray.shutdown()
    bad = [r["name"] for r in rows.values() if r["status"] != "done"]
    if bad:
        raise SystemExit(f"error: sequences failed: {', '.join(bad)}")
    cpu = sum(r["cpu_seconds"] for r in rows.values())
    return wall, start_s, cpu, {n: r["store_digest"] for n, r in rows.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--sequences", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=3, help="runs per worker count; medians are reported")
    ap.add_argument("--threads", type=int, help="threads per task (default: cores // workers, as simtest campaign)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from simtest.campaign import load_campaign

    n = args.frames * args.sequences
    walls: dict[int, list[float]] = {1: [], 2: []}
    starts: dict[int, list[float]] = {1: [], 2: []}
    cpus: dict[int, list[float]] = {1: [], 2: []}
    digests: list[dict[str, str]] = []
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        camp = tmp / "bench.toml"
        camp.write_text(CAMPAIGN.format(frames=args.frames, scene=ROOT / "scenes" / "corner_reflector.toml",
                                        seeds=list(range(1, args.sequences + 1))))
        campaign = load_campaign(camp)
        for rep in range(args.repeats):
            for w in ((1, 2) if rep % 2 == 0 else (2, 1)):
                wall, start_s, cpu, dig = run(w, args.threads, campaign, tmp / f"out{w}-{rep}")
                walls[w].append(wall)
                starts[w].append(start_s)
                cpus[w].append(cpu)
                digests.append(dig)
                print(f"run {rep + 1}, {w} worker{'s' if w > 1 else ''}: {wall:.1f} s, {n / wall:.2f} fps, tasks' CPU "
                      f"{cpu:.1f} s ({cpu / wall:.2f} cores busy; ray_start {start_s:.1f} s, not counted)", flush=True)
    load1 = os.getloadavg()
    differ = [k for k, dg in enumerate(digests) if dg != digests[0]]
    if differ:
        print(f"error: runs {[k + 1 for k in differ]} (in the order above) gave other stores than the first "
              "(was the simulator's code edited while this ran?)", file=sys.stderr)
        return 1
    fps1, fps2 = n / statistics.median(walls[1]), n / statistics.median(walls[2])
    threads = f"{args.threads} thread(s) per task" if args.threads else "threads per task = cores // workers"
    print(f"{args.sequences} sequences x {args.frames} frames, {args.repeats} runs each, medians; {threads} "
          f"({os.cpu_count()} cores); Ray started and workers warmed before the clock (median ray_start 1 worker "
          f"{statistics.median(starts[1]):.1f} s, 2 workers {statistics.median(starts[2]):.1f} s); load average "
          f"{load0[0]:.2f} before, {load1[0]:.2f} after; stores identical")
    c1, c2 = statistics.median(cpus[1]) / n, statistics.median(cpus[2]) / n
    print(f"CPU seconds per frame (tasks, all threads): 1 worker {c1:.3f}, 2 workers {c2:.3f}; cores busy: 1 worker "
          f"{n * c1 / statistics.median(walls[1]):.2f}, 2 workers {n * c2 / statistics.median(walls[2]):.2f} "
          "(below the cores when other jobs share them)")
    print(f"fps_1={fps1:.2f} fps_2={fps2:.2f} scaling={fps2 / fps1:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
