"""Make the generator study's sequence stores from the frozen split: ``python reports/generator/make_data.py DATA``.

The sequences are declared once, in ``scenes/splits/frozen.toml`` (read by :mod:`mmemp.split`),
as those with ``uses = ["generator"]``: variants 0-2 of ``street_canyon`` / ``urban_crossing``
(``reports/generator/scenes/``, written by ``make_scenes.py``) and the shipped ``highway`` and
``indoor_lab`` train the network, variant 3 chooses its threshold and any loss weight, and the
shipped street canyon (seed 7), urban crossing (seed 11) and the car park (unseen geometry) test it.
Each is simulated into ``DATA/NAME`` with radar, IMU and truth only (the simulator truth labels
need no camera, which is far slower): ``simtest.pipeline.generate(..., sensors=("radar", "imu"))``
with the sequence's seed and frame count. Runs are resumable: a finished store is left alone, an
interrupted one is continued.

``--jobs N`` runs N sequences at a time (each in its own process); ``--list PART`` prints the
store paths of one part (``train``, ``validation``, ``test``) instead, so the recipe names no
sequence by hand::

    python reports/generator/make_data.py DATA --jobs 2
    T=$(python reports/generator/make_data.py DATA --list train)
    V=$(python reports/generator/make_data.py DATA --list validation)
    E=$(python reports/generator/make_data.py DATA --list test)
    mmemp train generator $T --val $V -o RUN --threads 1 --moving-weight 8 --seed 0
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from mmemp.errors import MmempError
from mmemp.split import DEFAULT_SPLIT, Subset, Use, load_split

SENSORS = ("radar", "imu")


def stores(split_path: Path, out: Path, part: str | None) -> list:
    """(sequence, store path) of the generator study's sequences of one part (None: all), train first."""
    sp = load_split(split_path)
    order = [Subset.TRAIN, Subset.VALIDATION, Subset.TEST] if part is None else [Subset(part)]
    return [(s, out / s.name) for sub in order for s in sp.sequences(sub, Use.GENERATOR)]


def _done(store: Path) -> bool:
    """A store whose every stream the writer marked complete."""
    try:
        from simtest.store import open_sequence

        reader = open_sequence(store)
        return len(reader.complete_frames()) == reader.n_frames
    except Exception:
        return False


def simulate(split_path: str, name: str, store: str) -> tuple[str, float, bool]:
    """Simulate one sequence of the split into ``store``; returns (name, seconds, skipped)."""
    import warnings

    from simtest.pipeline import generate
    from simtest.scenario.loader import ScenarioWarning, load_scene

    seq = load_split(split_path).get(name)
    if seq.ego is not None:
        raise MmempError(f"{split_path}: sequence '{name}' is an ego drive; the generator study simulates "
                         "scene files as they are (reports/refine/make_data.py makes ego drives)")
    t0 = time.perf_counter()
    if (Path(store) / "manifest.json").exists() and _done(Path(store)):
        return name, 0.0, True
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        scenario = load_scene(seq.scene)
    generate(scenario, store, n_frames=seq.frames, seed=seq.seed, progress=False, sensors=SENSORS,
             resume=(Path(store) / "manifest.json").exists())
    return name, time.perf_counter() - t0, False


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="make_data.py", description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path, help="directory of the stores (DATA/NAME)")
    ap.add_argument("--list", choices=[s.value for s in Subset], default=None, metavar="PART",
                    help="print the store paths of one part (train, validation, test) instead of simulating")
    ap.add_argument("--jobs", type=int, default=1, help="sequences simulated at a time (default 1)")
    ap.add_argument("--split", type=Path, default=DEFAULT_SPLIT, help="split file (default: the frozen split)")
    args = ap.parse_args(argv)
    try:
        chosen = stores(args.split, args.dir, args.list)
        if args.list is not None:
            print(" ".join(str(p) for _, p in chosen))
            return 0
        args.dir.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        times = {}
        with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = [pool.submit(simulate, str(args.split), seq.name, str(store)) for seq, store in chosen]
            for (seq, store), fut in zip(chosen, futures):
                name, sec, skipped = fut.result()
                times[name] = sec
                note = "complete, kept" if skipped else f"{sec:.0f} s"
                print(f"{name} ({seq.split}, {seq.frames or 'scene'} frames): {store} [{note}]", flush=True)
        total = time.perf_counter() - t0
        (args.dir / "make_data_times.json").write_text(json.dumps(
            {"wall_s": total, "jobs": args.jobs, "sequence_s": times}, indent=1) + "\n")
        print(f"done in {total / 60:.1f} min with {args.jobs} job(s)")
    except MmempError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
