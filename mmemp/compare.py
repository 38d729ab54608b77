"""``mmemp compare DIR[=METHOD[:SEED]] ... [--truth radar|camera]``: methods compared at the drive level.

Each argument is a scored points directory (``mmemp evaluate`` wrote its ``metrics.json``, or
``metrics_camera.json`` under ``--truth camera``). Its **drive** is the store it was made from (the store
identity recorded in ``points.json``: scene hash and simulation seed; named by the store folder), its
**method** the one its points name (``ca-cfar``, ``generator``, ...) unless ``=METHOD`` renames it, its
**seed** ``-1`` (one run) unless ``:SEED`` names the training seed. So three seeds of a generator on two
drives are six arguments ``runs/s0/d1=gen:0 runs/s1/d1=gen:1 ... runs/s2/d2=gen:2``, and CFAR on the same
drives two more.

The per-frame figures of every directory go into one long table (drive, frame, seed, method, metrics);
:mod:`mmemp.stats` gives each method's estimate with its two-level (drive, seed) bootstrap CI and, for
every method against the baseline (``--baseline``, default the last method named) and every metric, the
paired drive-level comparison, Holm-adjusted over the printed table, and its verdict.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from mmemp.errors import MmempError

__all__ = ["METRICS", "add_commands", "compare_dirs", "parse_entry", "points_table"]

#: per-frame figures of metrics.json the command compares -> (higher is better, format)
METRICS = {"rpcdl_pct": (True, ".2f"), "chamfer_m": (False, ".3f"), "modified_hausdorff_m": (False, ".3f"),
           "median_nn_pred_to_truth_m": (False, ".3f"), "median_nn_truth_to_pred_m": (False, ".3f"),
           "clutter_count": (False, ".1f"), "n_points": (True, ".1f")}
DEFAULT_METRICS = ("rpcdl_pct", "chamfer_m", "modified_hausdorff_m")


def parse_entry(text: str) -> tuple[Path, str | None, int]:
    """``DIR``, ``DIR=METHOD`` or ``DIR=METHOD:SEED`` -> (directory, method or None, seed; -1 when not named)."""
    path, sep, label = text.rpartition("=")
    if not sep:
        return Path(text), None, -1
    method, colon, seed = label.partition(":")
    if not path or not method:
        raise MmempError(f"'{text}': expected DIR, DIR=METHOD or DIR=METHOD:SEED")
    if not colon:
        return Path(path), method, -1
    try:
        return Path(path), method, int(seed)
    except ValueError:
        raise MmempError(f"'{text}': the seed after ':' must be an integer, got '{seed}'") from None


def _read(directory: Path, truth: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(points.json, the metrics document against ``truth``) of a scored points directory."""
    from mmemp.pipeline.evaluate import METRICS_FORMAT
    from mmemp.pipeline.points import PointsDirectory, read_format_json

    pdir = PointsDirectory.open(directory)
    name = "metrics.json" if truth == "radar" else f"metrics_{truth}.json"
    path = Path(directory) / name
    if not path.is_file():
        hint = "" if truth == "radar" else f" --truth {truth}"
        raise MmempError(f"{directory}: no {name}: score it first (`mmemp evaluate DATA {directory}{hint}`)")
    doc = read_format_json(path, "metrics", METRICS_FORMAT)
    return pdir.doc, doc


def points_table(entries: list[str], truth: str = "radar") -> tuple[Any, list[dict[str, Any]]]:
    """The long table (:func:`mmemp.stats.long_table`) of the given points directories, and one record per input.

    Raises:
        MmempError: a directory is not a scored points directory, two inputs are the same (method, seed, drive),
            or the directories were scored with different coverage radii.
    """
    from mmemp.stats import long_table

    cols: dict[str, list] = {"drive": [], "frame": [], "seed": [], "method": [], **{m: [] for m in METRICS}}
    records: list[dict[str, Any]] = []
    drive_of: dict[tuple[Any, Any], str] = {}
    names: dict[str, tuple[Any, Any]] = {}
    seen: dict[tuple[str, int, str], str] = {}
    deltas = set()
    for text in entries:
        directory, method, seed = parse_entry(text)
        points, doc = _read(directory, truth)
        store = points.get("store") or {}
        ident = (store.get("scene_sha256"), store.get("seed"))
        if ident not in drive_of:
            base = Path(str(store.get("path", directory))).name or "store"
            name = base if base not in names else f"{base}-{str(ident[0])[:8]}-s{ident[1]}"
            drive_of[ident], names[name] = name, ident
        drive = drive_of[ident]
        method = method or str(doc.get("method") or points.get("method") or "unknown")
        key = (method, seed, drive)
        if key in seen:
            raise MmempError(f"{text}: method '{method}' seed {seed} on drive '{drive}' is also given by {seen[key]}; "
                             "name seeds apart with DIR=METHOD:SEED")
        seen[key] = text
        deltas.add(doc.get("delta_m"))
        frames = doc.get("frames") or []
        if not frames:
            raise MmempError(f"{directory}: its metrics hold no frame")
        for f in frames:
            cols["drive"].append(drive)
            cols["frame"].append(int(f["index"]))
            cols["seed"].append(seed)
            cols["method"].append(method)
            for m in METRICS:
                cols[m].append(f.get(m))
        records.append({"input": text, "directory": str(directory), "method": method, "seed": seed, "drive": drive,
                        "frames": len(frames), "delta_m": doc.get("delta_m")})
    if len(deltas) > 1:
        raise MmempError(f"the directories were scored with different coverage radii ({', '.join(map(str, deltas))} "
                         "m); score them alike (`mmemp evaluate --delta-m`)")
    return long_table(**cols), records


def compare_dirs(entries: list[str], *, truth: str = "radar", metrics: tuple[str, ...] = DEFAULT_METRICS,
                 baseline: str | None = None, n_boot: int = 2000, seed: int = 0) -> dict[str, Any]:
    """Estimates and verdicts of the given points directories (the ``--json`` document)."""
    from mmemp.stats import Claim, estimate, judge

    for m in metrics:
        if m not in METRICS:
            raise MmempError(f"--metric {m}: not a per-frame figure compared here; one of {', '.join(METRICS)}")
    table, records = points_table(entries, truth)
    methods = list(dict.fromkeys(r["method"] for r in records))
    if len(methods) < 2:
        raise MmempError(f"one method only ({methods[0]}); compare needs two (rename with DIR=METHOD)")
    base = baseline or methods[-1]
    if base not in methods:
        raise MmempError(f"--baseline {base}: no input has that method; the methods are {', '.join(methods)}")
    estimates: dict[str, dict[str, Any]] = {}
    for m in methods:
        estimates[m] = {}
        for k in metrics:
            try:
                estimates[m][k] = estimate(table, m, k, n_boot=n_boot, rng=seed)
            except MmempError:  # the figure is undefined on every frame of this method (e.g. empty clouds)
                estimates[m][k] = None
    claims = [Claim(m, base, k, METRICS[k][0], name=f"{m} better than {base} on {k}", spec=METRICS[k][1])
              for m in methods if m != base for k in metrics]
    results = judge(table, claims, n_boot=n_boot, seed=seed)
    return {"truth": truth, "baseline": base, "methods": methods, "metrics": list(metrics), "inputs": records,
            "bootstrap": {"replicates": n_boot, "seed": seed}, "estimates": estimates, "comparisons": results}


def _print(doc: dict[str, Any]) -> None:
    from mmemp.cli import _print_table

    print(f"truth: {doc['truth']}; drives: {', '.join(sorted({r['drive'] for r in doc['inputs']}))}")
    rows = []
    for m, per in doc["estimates"].items():
        for k, e in per.items():
            if e is None:
                rows.append([m, k, "-", "-", "0", "-", "0"])
                continue
            spec = METRICS[k][1]
            rows.append([m, k, format(e["mean"], spec), f"[{format(e['ci'][0], spec)}, {format(e['ci'][1], spec)}]",
                         str(e["n_drives"]), str(e["n_seeds"]), str(e["n_frames"])])
    _print_table(["method", "metric", "mean", "95% CI (drives, seeds)", "drives", "seeds", "frames"], rows)
    print()
    rows = []
    for r in doc["comparisons"]:
        spec = METRICS[r["metric"]][1]
        rows.append([f"{r['a']} vs {r['b']}", r["metric"], format(r["delta"], "+" + spec),
                     f"[{format(r['ci'][0], spec)}, {format(r['ci'][1], spec)}]",
                     f"{r['a_better_drives']}/{r['b_better_drives']}", f"{r['p']:.3g}", f"{r['p_holm']:.3g}",
                     "-" if r["mde"] is None else format(r["mde"], spec), r["verdict"]])
    _print_table(["comparison", "metric", "a - b", "95% CI", "a better/worse drives", "p", "p Holm", "MDE",
                  "verdict"], rows)
    if doc["comparisons"]:
        print(f"\ntest: {doc['comparisons'][0]['test']}; Holm over the {len(doc['comparisons'])} comparisons above")


def _cmd_compare(args) -> int:
    metrics = tuple(args.metric) if args.metric else DEFAULT_METRICS
    if args.boot < 100:
        raise MmempError(f"--boot {args.boot}: use at least 100 bootstrap replicates")
    doc = compare_dirs(args.points, truth=args.truth, metrics=metrics, baseline=args.baseline, n_boot=args.boot,
                       seed=args.seed)
    _print(doc)
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
        print(f"wrote {out}", file=sys.stderr)
    return 0


def add_commands(subparsers) -> None:
    """Register ``compare`` on the ``mmemp`` sub-command parser."""
    p = subparsers.add_parser(
        "compare", help="compare methods over scored points directories at the drive level (estimates, CIs, "
                        "verdicts)",
        description="Compare methods on several drives and seeds: each DIR is a points directory scored by "
                    "`mmemp evaluate`. Its drive is the store it was made from (scene hash and seed), its method "
                    "the points' own unless DIR=METHOD renames it, its seed -1 (one run) unless DIR=METHOD:SEED "
                    "names the training seed (e.g. runs/s0/points=gen:0 runs/s1/points=gen:1). Frames are averaged "
                    "per drive; drives are the unit, seeds replicates (docs/metrics.md). Verdicts: holds, "
                    "reversed, no difference shown (MDE x), underpowered (N drives).")
    p.add_argument("points", nargs="+", metavar="DIR[=METHOD[:SEED]]", help="scored points directories")
    p.add_argument("--truth", choices=("radar", "camera"), default="radar",
                   help="which scores to read: metrics.json (radar, default) or metrics_camera.json")
    p.add_argument("--metric", nargs="+", action="extend", metavar="NAME",
                   help=f"per-frame figures to compare (one or more; default {', '.join(DEFAULT_METRICS)}; "
                        f"each one of {', '.join(METRICS)})")
    p.add_argument("--baseline", metavar="METHOD",
                   help="the method every other is compared against (default: the last method named)")
    p.add_argument("--boot", type=int, default=2000, help="bootstrap replicates (default 2000)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    p.add_argument("--json", metavar="FILE", help="write the estimates and comparisons as JSON")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bars, tables or notes: errors, warnings and the closing line only (one verdict "
                        "line per comparison)")
    p.set_defaults(func=_cmd_compare_quiet)


def _cmd_compare_quiet(args) -> int:
    """``compare``; with ``-q`` one verdict line per comparison in place of the two tables."""
    global _print
    if not args.quiet:
        return _cmd_compare(args)
    tables = _print

    def verdicts(doc: dict) -> None:
        for r in doc["comparisons"]:
            print(f"{r['a']} vs {r['b']}: {r['metric']}: {r['verdict']}")

    _print = verdicts
    try:
        return _cmd_compare(args)
    finally:
        _print = tables
