"""Mapping and localisation, two of the paper's applications: each method's clouds as a map and as an odometry chain.

Per test drive and method (a points directory of the store: mmEMP's generator, OS-CFAR, a generator trained on
LiDAR labels where its points exist; and the radar-visible truth cloud as a reference row):

* **mapping** (:mod:`mmemp.apps.mapping`): the clouds accumulated in the world frame along each trajectory of
  ``[mapping] trajectories`` -- ``pseudo-gt`` (the EKF of the drifting VI poses, IMU and the learned inertial
  network: the paper's pseudo ground truth, drift draw 0) and ``truth`` (the exact radar poses: an oracle row
  that shows the clouds alone) -- against the true map of the drive (the static meshes' surfaces its radar
  positions see, sampled every ``spacing_m``): accuracy, completeness and the Chamfer distance, their mean;
* **localisation** (:mod:`mmemp.apps.drift`): the radar-only chain of the shipped scene-flow network on the
  method's own clouds (weighted Kabsch, ``mmemp.refine.evaluate.frame_transforms(seq, "flow")``): ATE (evo,
  SE(3)-aligned) and drift per ``segment_m`` of true path (evo's RPE over segments in metres).

Every figure is one drive-level row (frame -1) of ``metrics.parquet``; seed is the training seed of a method
whose points directory names one (``NAME{seed}`` in the recipe), else -1. Claims (mmEMP better than OS-CFAR,
mmEMP better than the LiDAR-supervised generator) are judged by :mod:`mmemp.stats` at the drive level, Holm over
the study's table. Nothing is tuned: no choice is made.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mmemp.studies.common import recipe_methods as methods
from mmemp.studies.common import simulate_stores

if TYPE_CHECKING:
    from mmemp.studies.recipe import Recipe

__all__ = ["RECIPE_KEYS", "RESULTS_FILE", "drive_results", "metric_table", "rejudge", "run", "write"]

RECIPE_KEYS = ("data.*", "methods.*", "mapping.*", "reference", "lidar")
RESULTS_FILE = "mapping.json"
VERSION = 1
MAP_FIGURES = ("chamfer_m", "accuracy_mean_m", "accuracy_median_m", "completeness_mean_m", "completeness_median_m")
LOC_FIGURES = ("ate_rmse_m", "drift_m", "drift_pct", "drift_deg")
#: the paper's figures (two trajectories for localisation)
PAPER = {"localisation_ate_m": {"truth": [1.38, 1.43], "mmemp": [2.19, 2.04], "os-cfar": [5.62, 5.66]},
         "mapping_chamfer_m": {"mmemp": 2.51, "os-cfar": 3.06}}


def _r(x, n: int = 4):
    return None if x is None or not np.isfinite(x) else round(float(x), n)


# --- data -----------------------------------------------------------------------------------------------


def drive_stores(recipe: Recipe) -> dict[str, Path]:
    """Test drives: ``[data] simulate`` (scene files simulated here into DATA/stores/), else ``[data] drives``
    under ``[data] stores`` (default the data folder), else the split's refinement test drives there."""
    from mmemp.errors import MmempError
    from mmemp.split import load_split

    sim = recipe.get("data.simulate", [], list)
    if sim:
        return simulate_stores(recipe, sim)
    root = Path(recipe.get("data.stores", recipe.data_dir, Path))
    names = recipe.get("data.drives", [], list) or [s.name for s in load_split(recipe.split).sequences(
        "test", uses="refine")]
    out = {n: root / n for n in names}
    missing = [n for n, p in out.items() if not (p / "manifest.json").is_file()]
    if missing:
        raise MmempError(f"{recipe.path}: [data] no store for {', '.join(missing)} under {recipe.display(root)}; make "
                         "them with `mmemp study reports/refine/study.toml --data DIR` (its data step) and point "
                         "`stores` (or --data) at DIR")
    return out


# --- one drive ----------------------------------------------------------------------------------------------


def drive_results(store: Path, meths: dict[str, list[tuple[int, str]]], *, trajectories: tuple[str, ...],
                  spacing_m: float, face_m: float, fov_deg: float, segment_m: float, flow) -> dict:
    """Every method x trajectory on one store: map figures, the flow chain's ATE and drift; the true map's
    description; methods whose points are missing are listed under ``missing``."""
    from mmemp.apps.drift import trajectory_errors
    from mmemp.apps.drives import TRUTH, ensure_points, method_clouds
    from mmemp.apps.mapping import accumulate, map_scores, true_map
    from mmemp.apps.scene import static_mesh, store_world
    from mmemp.odometry.metrics import chain
    from mmemp.refine.evaluate import frame_transforms

    ensure_points(store, "os-cfar")
    base, _ = method_clouds(store, "os-cfar")
    reader = base.reader
    tm = true_map(static_mesh(store_world(reader.manifest, store)), base.T_world_radar, reader.preset.max_range_m,
                  spacing_m=spacing_m, face_m=face_m, fov_deg=fov_deg)
    poses = {"truth": base.T_world_radar}
    if "pseudo-gt" in trajectories:
        poses["pseudo-gt"] = base.pseudo_gt_T_world_radar(0)
    out: dict = {"frames": len(base.frames), "true_map": tm.info(), "rows": [], "missing": [],
                 "trajectories": {k: trajectory_errors(v, base.T_world_radar, base.time_s, segment_m)
                                  for k, v in poses.items() if k != "truth"}}
    for method, entries in meths.items():
        for seed, pts in entries:
            if pts != TRUTH and ensure_points(store, pts) is None:
                out["missing"].append(f"{method}:{pts}")
                continue
            seq, clouds = method_clouds(store, pts)
            row: dict = {"method": method, "seed": seed, "points": pts,
                         "points_per_frame": float(np.mean([len(c) for c in clouds]))}
            for traj in trajectories:
                rmap, cls = accumulate(clouds, poses[traj])
                row[traj] = {k: _r(v) for k, v in map_scores(rmap, tm.points, cls, workers=1).items()}
            T = frame_transforms(seq, "flow", flow_model=flow, clouds=clouds)
            row["flow"] = {k: (_r(v) if isinstance(v, float) else v)
                           for k, v in trajectory_errors(chain(T, seq.T_world_radar[0]), seq.T_world_radar,
                                                         seq.time_s, segment_m).items()}
            out["rows"].append(row)
    return out


# --- the study -----------------------------------------------------------------------------------------------


def _settings(recipe: Recipe) -> dict:
    return {"trajectories": tuple(recipe.get("mapping.trajectories", ["pseudo-gt", "truth"], list)),
            "spacing_m": recipe.get("mapping.spacing_m", 0.05, float),
            "face_m": recipe.get("mapping.face_m", 0.5, float),
            "fov_deg": recipe.get("mapping.fov_deg", 180.0, float),
            "segment_m": recipe.get("mapping.segment_m", 10.0, float)}


def run(recipe: Recipe) -> dict:
    """Score every method on every test drive (cached per drive under DATA/mapping/)."""
    from mmemp.odometry.sceneflow import DEFAULT_WEIGHTS, FlowModel
    from mmemp.studies.common import log, provenance

    t0 = time.perf_counter()
    stores = drive_stores(recipe)
    meths = methods(recipe)
    st = _settings(recipe)
    flow = FlowModel.load(DEFAULT_WEIGHTS)
    cache = recipe.data_dir / "mapping"
    cache.mkdir(parents=True, exist_ok=True)
    key = {"version": VERSION, "methods": {m: [list(e) for e in v] for m, v in meths.items()},
           **{k: list(v) if isinstance(v, tuple) else v for k, v in st.items()}}
    drives = {}
    for name, store in stores.items():
        f = cache / f"{name}.json"
        if f.is_file():
            doc = json.loads(f.read_text())
            if doc.get("key") == key:
                drives[name] = doc["result"]
                continue
        log(recipe, f"mapping {name}")
        drives[name] = drive_results(store, meths, flow=flow, **st)
        f.write_text(json.dumps({"key": key, "result": drives[name]}) + "\n")
    results = {"n_test_drives": len(drives), "preset": _preset(stores), "drives": drives,
               "settings": {k: list(v) if isinstance(v, tuple) else v for k, v in st.items()},
               "methods": {m: [p for _, p in v] for m, v in meths.items()}, "paper": PAPER,
               "small": recipe.small, "provenance": provenance(recipe.seeds, stores),
               "timings": {"run_s": round(time.perf_counter() - t0, 1)}}
    return rejudge(results, metric_table(results))


def _preset(stores: dict[str, Path]) -> str | list[str]:
    names = sorted({json.loads((p / "manifest.json").read_text())["preset"]["name"] for p in stores.values()})
    return names[0] if len(names) == 1 else names


def metric_table(results: dict):
    """The long table: one drive-level row (frame -1) per (drive, seed, method), columns ``TRAJ:FIGURE`` for the
    map figures along each trajectory and ``flow:FIGURE`` for the radar chain's ATE and drift."""
    from mmemp.stats import long_table

    trajs = results["settings"]["trajectories"]
    names = [f"{t}:{k}" for t in trajs for k in MAP_FIGURES] + [f"flow:{k}" for k in LOC_FIGURES]
    cols: dict[str, list] = {"drive": [], "frame": [], "seed": [], "method": [], **{n: [] for n in names}}
    for drive, d in results["drives"].items():
        for row in d["rows"]:
            cols["drive"].append(drive)
            cols["frame"].append(-1)
            cols["seed"].append(row["seed"])
            cols["method"].append(row["method"])
            for n in names:
                part, k = n.split(":")
                cols[n].append(row[part].get(k))
    return long_table(**cols)


def _claims(table, results: dict) -> list:
    from mmemp.stats import Claim

    methods_here = set(table["method"].to_pylist())
    pairs = [(a, b) for a, b in (("mmemp", "os-cfar"), ("mmemp", "lidar")) if a in methods_here and b in methods_here]
    figs = [(f"{t}:chamfer_m", f"map Chamfer along the {t} trajectory") for t in results["settings"]["trajectories"]]
    seg = results["settings"]["segment_m"]
    figs += [("flow:ate_rmse_m", "flow-chain ATE"), ("flow:drift_m", f"drift per {seg:g} m")]
    out = []
    for a, b in pairs:
        for col, what in figs:
            vals = [v for v, m in zip(table[col].to_pylist(), table["method"].to_pylist()) if m in (a, b)]
            if any(v is not None and v == v for v in vals):
                out.append((col, Claim(a, b, col, False, name=f"{a} below {b}: {what}", spec=".2f")))
    return out


def rejudge(results: dict, table) -> dict:
    """The claims (mmEMP vs OS-CFAR and vs the LiDAR-supervised generator, on each trajectory's Chamfer, the
    chain's ATE and drift) judged at the drive level, Holm over them; estimates per method."""
    from mmemp.studies.common import judge_claims, record_estimates

    claims = _claims(table, results)
    judged = judge_claims(table, [c for _, c in claims])
    results["claims"] = [{**r, "column": col} for (col, _), r in zip(claims, judged)]
    return record_estimates(results, table, table.column_names[4:])


# --- the page ------------------------------------------------------------------------------------------------


def _f(x, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def write(results: dict, recipe: Recipe) -> None:
    """mapping.json, metrics.parquet and README.md into the report folder."""
    from mmemp.studies.common import claims_table, protocol_header, write_report_files

    out = Path(recipe.report_dir)
    write_report_files(out, metric_table(results), results.get("timings"))
    (out / RESULTS_FILE).write_text(json.dumps(results, indent=1) + "\n")
    st = results["settings"]
    drives = list(results["drives"])
    extra = [("Methods", ", ".join(f"`{m}` = {', '.join(f'`{p}`' for p in ps)}" for m, ps in results["methods"].items())
              + " (points directories of each store; `truth`: the radar-visible truth cloud, a reference row)"),
             ("True map", f"static meshes' surfaces seen from the drive's radar positions (max range, "
                          f"{st['fov_deg']:g} deg about the boresight, Mitsuba shadow rays on {st['face_m']:g} m "
                          f"triangles), sampled every {st['spacing_m']:g} m"),
             ("Trajectories", ", ".join(f"`{t}`" for t in st["trajectories"]) + "; localisation: the shipped "
              f"scene-flow network's Kabsch chain on each method's clouds, drift per {st['segment_m']:g} m of true "
              "path (evo RPE)"),
             ("Preset", f"`{results['preset']}`"), ("Test drives", str(results["n_test_drives"]))]
    L = protocol_header(recipe, "Mapping and localisation: each method's clouds as a map and as an odometry chain",
                        sequences={"test drives": drives}, extra=extra)
    if results.get("small"):
        L += ["**Pipeline check.** This small run simulates a few short drives itself; it is underpowered by "
              "construction (its verdicts can only be `underpowered`) and its figures are not results.", ""]
    trajs = st["trajectories"]
    est = results["estimates"]
    L += ["## Mapping [m], mean over drives (lower is better)", "",
          "| method | " + " | ".join(f"{t}: accuracy | {t}: completeness | {t}: Chamfer" for t in trajs) + " |",
          "|---|" + "---:|" * (3 * len(trajs))]
    for m, e in est.items():
        cells = []
        for t in trajs:
            for k in ("accuracy_mean_m", "completeness_mean_m", "chamfer_m"):
                cells.append(_f((e.get(f"{t}:{k}") or {}).get("mean")))
        L.append(f"| {m} | " + " | ".join(cells) + " |")
    L += ["", "Paper (Chamfer, one figure per method, its trajectory): mmEMP 2.51 m, OS-CFAR 3.06 m.", "",
          "## Localisation: flow-network chain on each method's clouds (mean over drives)", "",
          f"| method | ATE RMSE m | drift m per {st['segment_m']:g} m | drift % | "
          f"drift deg per {st['segment_m']:g} m |",
          "|---|---:|---:|---:|---:|"]
    for m, e in est.items():
        L.append(f"| {m} | " + " | ".join(_f((e.get(f"flow:{k}") or {}).get("mean")) for k in LOC_FIGURES) + " |")
    L += ["", "Paper (ATE, two trajectories of kilometres): truth cloud 1.38 / 1.43 m, mmEMP 2.19 / 2.04 m, "
          "OS-CFAR 5.62 / 5.66 m. The testbed's drives are tens of metres: compare drift rates, not ATE.", ""]
    L += ["## Per drive", "", "| drive | true-map points | visible area m² | method | points/frame | "
          + " | ".join(f"{t} Chamfer" for t in trajs) + " | ATE m | drift m |", "|---|---:|---:|---|---:|"
          + "---:|" * len(trajs) + "---:|---:|"]
    for d, rec in results["drives"].items():
        for row in rec["rows"]:
            L.append(f"| {d} | {rec['true_map']['points']} | {rec['true_map']['visible_area_m2']:.0f} | {row['method']}"
                     f"{'' if row['seed'] < 0 else ' s' + str(row['seed'])} | {row['points_per_frame']:.0f} | "
                     + " | ".join(_f(row[t]["chamfer_m"]) for t in trajs)
                     + f" | {_f(row['flow']['ate_rmse_m'])} | {_f(row['flow']['drift_m'])} |")
        for t, e in rec["trajectories"].items():
            L.append(f"| {d} | | | ({t} trajectory itself) | | " + " | ".join("" for _ in trajs)
                     + f" | {_f(e['ate_rmse_m'])} | {_f(e['drift_m'])} |")
        if rec["missing"]:
            L.append(f"| {d} | | | missing points: {', '.join(rec['missing'])} | | " + " | ".join("" for _ in trajs)
                     + " | | |")
    L += ["", "## Verdicts at the drive level", "",
          "Each test drive one unit, seeds replicates (`mmemp.stats`, docs/metrics.md), Holm over the table; "
          "a claim is that the first method's figure is lower.", ""]
    L += claims_table(results["claims"], unit="m") if results["claims"] else ["No claim: a method is missing."]
    L += ["", "Numbers: `mapping.json`, `metrics.parquet`. Definitions: docs/metrics.md; the design: "
          "docs/applications.md.", ""]
    (out / "README.md").write_text("\n".join(L))
