"""Object detection, the third of the paper's applications (qualitative in the paper): a clustering detector on
each method's clouds, scored against the exact actor boxes.

Per test drive and method (points directories of the store: mmEMP's generator, OS-CFAR, a generator trained on
LiDAR labels where its points exist; the radar-visible truth cloud as a reference row), every radar frame's
cloud goes through :func:`mmemp.apps.detection.detect` (DBSCAN in x-y, optionally with the radial velocity, and a
minimum-area box per cluster) and is scored against the actors' boxes at that frame's time (targets: actors
with a radar-visible truth point; the others are don't care): AP at BEV IoU 0.3 and 0.5 over the drive's
frames, false alarms per frame and the false alarms whose points are mostly multipath ghosts.

The DBSCAN radius is chosen per method on ``[data] validation`` drives (the best mean AP at IoU 0.3 over
``[detector] eps_grid``) when the recipe names validation drives; otherwise it is the recipe's ``eps_m``, fixed
beforehand and said so. The test drives are scored once at that radius.

``metrics.parquet``: per (drive, frame, seed, method) the frame's ``false_alarms``, ``ghost_false_alarms``,
``hits``, ``targets``, ``detections``; per drive (frame -1) ``ap_30`` and ``ap_50``. Claims (mmEMP against
OS-CFAR and against the LiDAR-supervised generator) are judged by :mod:`mmemp.stats` at the drive level.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mmemp.studies.common import recipe_methods, simulate_stores

if TYPE_CHECKING:
    from mmemp.studies.recipe import Recipe

__all__ = ["RECIPE_KEYS", "RESULTS_FILE", "drive_results", "metric_table", "rejudge", "run", "write"]

RECIPE_KEYS = ("data.*", "methods.*", "detector.*")
RESULTS_FILE = "detection.json"
VERSION = 1
FRAME_FIGURES = ("false_alarms", "ghost_false_alarms", "hits", "targets", "detections")
DRIVE_FIGURES = ("ap_30", "ap_50")


# --- data (as the mapping study's data step) ----------------------------------------------------------------


def _stores(recipe: Recipe, key: str, default_part: str | None) -> dict[str, Path]:
    from mmemp.errors import MmempError
    from mmemp.split import load_split

    root = Path(recipe.get("data.stores", recipe.data_dir, Path))
    names = recipe.get(key, [], list)
    if not names and default_part:
        names = [s.name for s in load_split(recipe.split).sequences(default_part, uses="refine")]
    out = {n: root / n for n in names}
    missing = [n for n, p in out.items() if not (p / "manifest.json").is_file()]
    if missing:
        raise MmempError(f"{recipe.path}: [{key}] no store for {', '.join(missing)} under {recipe.display(root)}; "
                         "make them with `mmemp study reports/refine/study.toml --data DIR` (its data step) and "
                         "point `stores` (or --data) at DIR")
    return out


# --- one drive ----------------------------------------------------------------------------------------------


def drive_frames(store: Path, points: str, config, min_truth_points: int = 1,
                 min_height_m: float | None = 0.2) -> list[dict] | None:
    """Every radar frame of one method on one store scored by :func:`mmemp.apps.detection.score_frame`
    (None when the method's points are missing). Points lower than ``min_height_m`` over the ground (the radar's
    mount height, the ego on a flat road) are dropped unless ``config`` sets its own ``min_z_m``."""
    from mmemp.apps.detection import detect, score_frame, truth_boxes
    from mmemp.apps.drives import TRUTH, ensure_points, method_clouds
    from mmemp.apps.scene import actor_boxes, store_world

    ensure_points(store, "os-cfar")
    if points != TRUTH and ensure_points(store, points) is None:
        return None
    from dataclasses import replace

    seq, clouds = method_clouds(store, points)
    reader = seq.reader
    if config.min_z_m is None and min_height_m is not None:  # the road: below min_height_m over the ground
        config = replace(config, min_z_m=float(min_height_m) - float(seq.T_ego_radar[2, 3]))
    actors = actor_boxes(store_world(reader.manifest, store))
    T_obj = np.asarray(reader.truth("radar").T_world_object)
    frames = []
    for k, cloud in enumerate(clouds):
        boxes = truth_boxes(actors, seq.T_world_radar[k], T_obj[seq.frames[k]])
        ids = np.asarray(seq.truth_cloud(k).object_id)
        seen = [int((ids == a.object_id).sum()) >= min_truth_points for a in actors]
        targets = [b for b, s in zip(boxes, seen) if s]
        dont_care = [b for b, s in zip(boxes, seen) if not s]
        frames.append(score_frame(detect(cloud, config), targets, dont_care))
    return frames


def summarise_frames(frames: list[dict]) -> dict:
    """The drive's pooled figures (:func:`mmemp.apps.detection.evaluate_frames`) and its per-frame counts."""
    from mmemp.apps.detection import evaluate_frames

    ev = evaluate_frames(frames)
    return {**{k: (round(v, 5) if isinstance(v, float) else v) for k, v in ev.items()},
            "per_frame": {"false_alarms": [f["false_alarms"] for f in frames],
                          "ghost_false_alarms": [f["ghost_false_alarms"] for f in frames],
                          "hits": [f["hits"] for f in frames], "targets": [f["n_targets"] for f in frames],
                          "detections": [f["n_detections"] for f in frames]}}


def drive_results(store: Path, meths: dict, configs: dict, min_height_m: float | None = 0.2) -> dict:
    """Every method on one store at its radius: rows of drive figures; methods whose points are missing listed."""
    out: dict = {"rows": [], "missing": []}
    for method, entries in meths.items():
        for seed, pts in entries:
            frames = drive_frames(store, pts, configs[method], min_height_m=min_height_m)
            if frames is None:
                out["missing"].append(f"{method}:{pts}")
                continue
            out["rows"].append({"method": method, "seed": seed, "points": pts, **summarise_frames(frames)})
    return out


def choose_eps(val: dict[str, Path], meths: dict, base, grid: list[float], min_height_m: float | None = 0.2
               ) -> dict[str, dict]:
    """Per method, the radius of ``grid`` with the best mean AP at IoU 0.3 over the validation stores (the first
    on ties); each grid point's mean AP is kept."""
    from dataclasses import replace

    from mmemp.apps.detection import evaluate_frames

    out = {}
    for method, entries in meths.items():
        means = {}
        for eps in grid:
            cfg = replace(base, eps_m=float(eps))
            aps = []
            for store in val.values():
                for _, pts in entries:
                    fr = drive_frames(store, pts, cfg, min_height_m=min_height_m)
                    if fr is not None:
                        ap = evaluate_frames(fr).get("ap_30")
                        if ap is not None:
                            aps.append(ap)
            means[float(eps)] = float(np.mean(aps)) if aps else None
        valid = {e: a for e, a in means.items() if a is not None}
        out[method] = {"eps_m": max(valid, key=valid.get) if valid else float(base.eps_m),
                       "validation_ap_30": means}
    return out


# --- the study -----------------------------------------------------------------------------------------------


def run(recipe: Recipe) -> dict:
    """Choose each method's radius on validation (when named), score every method on every test drive."""
    from dataclasses import asdict, replace

    from mmemp.apps.detection import DetectorConfig
    from mmemp.studies.common import log, provenance

    t0 = time.perf_counter()
    sim = recipe.get("data.simulate", [], list)
    test = simulate_stores(recipe, sim) if sim else _stores(recipe, "data.drives", "test")
    val = _stores(recipe, "data.validation", None)
    meths = recipe_methods(recipe)
    base = DetectorConfig(eps_m=recipe.get("detector.eps_m", 1.0, float),
                          min_samples=recipe.get("detector.min_samples", 3, int),
                          doppler_weight_s=recipe.get("detector.doppler_weight_s", 0.0, float),
                          score=recipe.get("detector.score", "points", str),
                          min_size_m=recipe.get("detector.min_size_m", 0.2, float))
    grid = recipe.get("detector.eps_grid", [], list)
    min_h = recipe.get("detector.min_height_m", 0.2, float)
    if val and grid:
        log(recipe, f"choosing the DBSCAN radius on {len(val)} validation drives")
        chosen = choose_eps(val, meths, base, grid, min_h)
        how = f"chosen per method on the validation drives ({', '.join(val)}) by mean AP at IoU 0.3 over {grid}"
    else:
        chosen = {m: {"eps_m": base.eps_m, "validation_ap_30": None} for m in meths}
        how = f"fixed in the recipe at {base.eps_m:g} m (no validation drives named: nothing tuned)"
    configs = {m: replace(base, eps_m=c["eps_m"]) for m, c in chosen.items()}
    drives = {}
    for name, store in test.items():
        log(recipe, f"detection {name}")
        drives[name] = drive_results(store, meths, configs, min_h)
    results = {"n_test_drives": len(drives), "preset": _preset(test), "drives": drives,
               "detector": {**asdict(base), "min_height_m": min_h, "eps_choice": how, "chosen": chosen},
               "methods": {m: [p for _, p in v] for m, v in meths.items()}, "small": recipe.small,
               "validation": list(val), "provenance": provenance(recipe.seeds, test),
               "timings": {"run_s": round(time.perf_counter() - t0, 1)}, "paper": "qualitative only (figures)"}
    return rejudge(results, metric_table(results))


def _preset(stores: dict[str, Path]) -> str | list[str]:
    names = sorted({json.loads((p / "manifest.json").read_text())["preset"]["name"] for p in stores.values()})
    return names[0] if len(names) == 1 else names


def metric_table(results: dict):
    """Per (drive, seed, method): one row per frame with the frame's counts, one drive row (frame -1) with AP."""
    from mmemp.stats import long_table

    cols: dict[str, list] = {"drive": [], "frame": [], "seed": [], "method": [],
                             **{k: [] for k in FRAME_FIGURES + DRIVE_FIGURES}}
    for drive, d in results["drives"].items():
        for row in d["rows"]:
            n = len(row["per_frame"]["false_alarms"])
            for frame in range(-1, n):
                cols["drive"].append(drive)
                cols["frame"].append(frame)
                cols["seed"].append(row["seed"])
                cols["method"].append(row["method"])
                for k in FRAME_FIGURES:
                    cols[k].append(row["per_frame"][k][frame] if frame >= 0 else None)
                for k in DRIVE_FIGURES:
                    cols[k].append(row.get(k) if frame < 0 else None)
    return long_table(**cols)


def rejudge(results: dict, table) -> dict:
    """Claims on AP at 0.3 and 0.5 (higher is better) and false alarms per frame (lower), mmEMP against OS-CFAR
    and against the LiDAR-supervised generator, judged together (Holm); estimates per method."""
    from mmemp.stats import Claim
    from mmemp.studies.common import judge_claims, record_estimates

    here = set(table["method"].to_pylist())
    claims = []
    for a, b in (("mmemp", "os-cfar"), ("mmemp", "lidar")):
        if a in here and b in here:
            claims += [Claim(a, b, "ap_30", True, name=f"{a} above {b}: AP at BEV IoU 0.3", spec=".3f"),
                       Claim(a, b, "ap_50", True, name=f"{a} above {b}: AP at BEV IoU 0.5", spec=".3f"),
                       Claim(a, b, "false_alarms", False, name=f"{a} below {b}: false alarms per frame", spec=".2f")]
    results["claims"] = judge_claims(table, claims)
    return record_estimates(results, table, FRAME_FIGURES + DRIVE_FIGURES)


def _f(x, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def write(results: dict, recipe: Recipe) -> None:
    """detection.json, metrics.parquet and README.md into the report folder."""
    from mmemp.studies.common import claims_table, protocol_header, write_report_files

    out = Path(recipe.report_dir)
    write_report_files(out, metric_table(results), results.get("timings"))
    (out / RESULTS_FILE).write_text(json.dumps(results, indent=1) + "\n")
    det = results["detector"]
    extra = [("Methods", ", ".join(f"`{m}` = {', '.join(f'`{p}`' for p in ps)}" for m, ps in results["methods"].items())
              + " (points directories of each store; `truth`: the radar-visible truth cloud, a reference row)"),
             ("Detector", f"points below {det['min_height_m']:g} m over the road dropped, "
                          f"DBSCAN (min_samples {det['min_samples']}, radial-velocity weight "
                          f"{det['doppler_weight_s']:g} s) + minimum-area rectangle (sides >= {det['min_size_m']:g} "
                          f"m), score `{det['score']}`; radius {det['eps_choice']}: "
                          + ", ".join(f"{m} {c['eps_m']:g} m" for m, c in det["chosen"].items())),
             ("Targets", "actors' mesh footprints at their exact poses, radar-frame BEV; an actor without a "
                         "radar-visible truth point is don't care"),
             ("Preset", f"`{results['preset']}`"), ("Test drives", str(results["n_test_drives"]))]
    L = protocol_header(recipe, "Object detection on radar clouds: clusters and oriented boxes against the exact "
                        "actor boxes", sequences={"test drives": list(results["drives"]),
                                                  **({"validation drives": results["validation"]}
                                                     if results["validation"] else {})}, extra=extra)
    if results.get("small"):
        L += ["**Pipeline check.** This small run simulates a few short drives itself; it is underpowered by "
              "construction (its verdicts can only be `underpowered`) and its figures are not results.", ""]
    est = results["estimates"]
    L += ["## Mean over drives", "", "| method | AP@0.3 | AP@0.5 | false alarms / frame | ghost false alarms / "
          "frame | hits / frame | targets / frame |", "|---|---:|---:|---:|---:|---:|---:|"]
    for m, e in est.items():
        L.append(f"| {m} | " + " | ".join(_f((e.get(k) or {}).get("mean"), s) for k, s in
                                          (("ap_30", ".3f"), ("ap_50", ".3f"), ("false_alarms", ".1f"),
                                           ("ghost_false_alarms", ".1f"), ("hits", ".2f"), ("targets", ".2f")))
                 + " |")
    L += ["", "The paper shows detection qualitatively (figures); it prints no AP.", "", "## Per drive", "",
          "| drive | method | frames | targets | detections | AP@0.3 | AP@0.5 | false alarms | ghost false alarms "
          "| ghost share of false alarms |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for d, rec in results["drives"].items():
        for r in rec["rows"]:
            L.append(f"| {d} | {r['method']}{'' if r['seed'] < 0 else ' s' + str(r['seed'])} | {r['n_frames']} | "
                     f"{r['n_targets']} | {r['n_detections']} | {_f(r.get('ap_30'), '.3f')} | "
                     f"{_f(r.get('ap_50'), '.3f')} | {r.get('false_alarms', 0)} | {r.get('ghost_false_alarms', 0)} | "
                     f"{_f(r.get('ghost_false_alarm_share'))} |")
        if rec["missing"]:
            L.append(f"| {d} | missing points: {', '.join(rec['missing'])} | | | | | | | | |")
    L += ["", "## Verdicts at the drive level", "",
          "Each test drive one unit, seeds replicates (`mmemp.stats`, docs/metrics.md), Holm over the table.", ""]
    L += claims_table(results["claims"], spec=".3f") if results["claims"] else ["No claim: a method is missing."]
    L += ["", "Numbers: `detection.json`, `metrics.parquet`. Definitions: docs/metrics.md; the design: "
          "docs/applications.md.", ""]
    (out / "README.md").write_text("\n".join(L))
