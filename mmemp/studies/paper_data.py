"""The shared data step of the paper's experiment on the paper's radar (``docs/paper-experiment.md``).

One campaign, ``scenes/campaigns/paper_cascade.toml``, simulated once on Ray (:func:`simtest.campaign.run_campaign`
with the recipe's workers) into ``DATA/campaigns/<name>``; every study of the experiment reads its stores through
``DATA/campaigns/<name>/index.json`` (:func:`simtest.campaign.index.stores`). This study builds that data and writes
what it is: ``data.json`` (every drive with its base, geometry family, static-world hash, split, seen / unseen
category, frames, radar preset, speed bound, wall and CPU seconds, disk size and store fingerprint), the wall
time of the step to ``timings.json``, and ``README.md``.

Categories are computed, not declared: the campaign's drives are put into a :class:`mmemp.split.Split` (every
drive of every study, so that a test drive is scored against every train and validation drive), and a test
drive is ``unseen`` when no train or validation drive shares its geometry family or its static world
(:meth:`mmemp.split.Split.geometry_status`). The recipe's ``data.unseen`` names the bases declared unseen;
:meth:`mmemp.split.Split.leaks` must find nothing, and the family and static-world hash the campaign recorded for
each drive must be those ``mmemp.split`` computes from its scene file, or the study stops.

The design's counts (test >= 12 drives over >= 4 static worlds, >= 2 of them unseen, each >= 20 frames;
validation >= 6 drives in static worlds no other split has; training worlds disjoint from test and validation;
every drive inside the radar's unambiguous Doppler) are checked on the simulated drives and stored as
``requirements`` with ``met`` flags; the small recipe (a few drives of a few frames) does not meet them and says so.

Recipe keys: ``data.campaign`` (the campaign file), ``data.workers`` (Ray workers, default 2), ``data.bases``
(the bases to simulate, default all), ``data.per_base`` (the first N drives of each), ``data.frames`` (radar
frames per drive, default each base's), ``data.unseen`` (bases declared unseen), ``data.fingerprints`` (store
fingerprints in ``data.json``, default true).
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from pathlib import Path
from typing import Any

from mmemp.errors import MmempError
from mmemp.studies.common import code_version, log
from mmemp.studies.recipe import PROJECT_ROOT, Recipe

RECIPE_KEYS = ("data.campaign", "data.workers", "data.bases", "data.per_base", "data.frames", "data.unseen",
               "data.fingerprints")
RESULTS_FILE = "data.json"
DEFAULT_CAMPAIGN = PROJECT_ROOT / "scenes" / "campaigns" / "paper_cascade.toml"
TIMING_FILE = "paper_data_timing.json"  # beside the index: the wall time of the run that simulated

#: the design's counts (issue 24)
MIN_TEST_DRIVES, MIN_TEST_WORLDS, MIN_UNSEEN_WORLDS, MIN_TEST_FRAMES, MIN_VALIDATION_DRIVES = 12, 4, 2, 20, 6


class PaperDataError(MmempError):
    """The campaign's drives contradict the split rules (a leak, a hash that mmemp.split does not reproduce)."""


def _disk_bytes(path: Path) -> int:
    total = 0
    for root, _, files in os.walk(path):
        for f in files:
            try:
                total += os.stat(os.path.join(root, f)).st_size
            except OSError:
                pass
    return total


def _campaign(recipe: Recipe):
    from simtest.campaign import load_campaign
    from simtest.campaign.spec import subset

    path = recipe.get("data.campaign", DEFAULT_CAMPAIGN, Path)
    camp = load_campaign(path)
    bases = recipe.get("data.bases", None, list)
    return subset(camp, bases, frames=recipe.get("data.frames", None, int),
                  per_base=recipe.get("data.per_base", None, int))


def campaign_split(rows: list[dict[str, Any]], unseen_bases: set[str], name: str = "paper_cascade"):
    """The drives of a campaign index as a :class:`mmemp.split.Split` (every drive in every study's use), the
    bases of ``unseen_bases`` declared unseen."""
    from mmemp.split import Sequence, Split, Subset, Use

    seqs = tuple(Sequence(name=r["name"], subset=Subset(r["split"]), uses=frozenset(Use), scene=Path(r["scene_file"]),
                          seed=None, frames=None, unseen=r["spec"]["base"] in unseen_bases, ego=None,
                          family=r["family"]) for r in rows)
    return Split(name=name, description="campaign drives", source=Path(name), all=seqs)


def _speed_bound(scene_file: str) -> dict[str, Any] | None:
    import tomllib

    from simtest.campaign.doppler import speed_bound

    return speed_bound(tomllib.loads(Path(scene_file).read_text()))


def run(recipe: Recipe) -> dict[str, Any]:
    """Simulate the campaign (what is missing) and describe its drives."""
    from mmemp.split import family_of
    from simtest.campaign import run_campaign
    from simtest.radar.presets import load_preset
    from simtest.scenario import load_scene

    camp = _campaign(recipe)
    workers = recipe.get("data.workers", 2, int)
    out = recipe.data_dir / "campaigns" / camp.name
    index = out / "index.json"
    log(recipe, f"campaign {camp.name}: {len(camp.sequences)} drives into {recipe.display(out)}, {workers} workers")
    before = set()
    if index.is_file():
        before = {r["name"] for r in json.loads(index.read_text()).get("sequences", []) if r.get("status") == "done"}
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    rows = run_campaign(camp, out, workers=workers, resume=index.is_file(), progress=True)
    wall = time.perf_counter() - t0
    failed = [f"{n}: {r.get('error')}" for n, r in rows.items() if r.get("status") != "done"]
    if failed:
        raise PaperDataError(f"{recipe.display(index)}: {len(failed)} drives failed ({failed[0]}); rerun "
                             f"`mmemp study {recipe.display(recipe.path)}` to resume them")
    # every run that simulated something adds its wall time: the step's time is their sum
    timing_file = out / TIMING_FILE
    runs = json.loads(timing_file.read_text())["runs"] if timing_file.is_file() else []
    simulated = sorted(set(rows) - before)
    if simulated:
        runs.append({"wall_s": round(wall, 1), "drives": len(simulated), "workers": workers,
                     "load_average_start": [round(x, 2) for x in load0],
                     "load_average_end": [round(x, 2) for x in os.getloadavg()]})
        timing_file.write_text(json.dumps({"runs": runs}, indent=1) + "\n")

    unseen_bases = set(recipe.get("data.unseen", [], list))
    ordered = [rows[q.name] for q in camp.sequences]
    split = campaign_split(ordered, unseen_bases, camp.name)
    drives = []
    v_max: dict[str, float] = {}
    with_fp = recipe.get("data.fingerprints", True, bool)
    fingerprints: dict[str, Any] = {}
    for r, seq in zip(ordered, split.all, strict=True):
        if family_of(r["scene_file"]) != r["family"] or seq.static_world_hash != r["static_world_hash"]:
            raise PaperDataError(f"{recipe.display(index)}: drive {r['name']}: the campaign's family / static-world "
                                 "hash differ from mmemp.split's; rerun the campaign with --resume")
        sc = load_scene(r["scene_file"])
        preset = sc.radar.preset.name
        if preset not in v_max:
            v_max[preset] = float(load_preset(preset).max_velocity_mps)
        store = out / r["store"]
        bound = _speed_bound(r["scene_file"])
        drive = {"name": r["name"], "base": r["spec"]["base"], "family": r["family"], "split": r["split"],
                 "static_world_hash": r["static_world_hash"], "frames": int(r["frames"]), "preset": preset,
                 "camera": sc.camera is not None, "imu": sc.imu is not None,
                 "speed_bound": bound, "v_max_mps": round(v_max[preset], 4),
                 "within_doppler": bound is not None and bound["closing_mps"] <= v_max[preset],
                 "seconds": r.get("seconds"), "cpu_seconds": r.get("cpu_seconds"),
                 "disk_bytes": _disk_bytes(store), "radar_bytes": _disk_bytes(store / "data.zarr" / "radar"),
                 "truth_digest": r["truth_digest"], "store_digest": r["store_digest"]}
        if r["split"] == "test":
            st = split.geometry_status(seq)
            drive["category"], drive["declared"] = st["category"], st["declared"]
        drives.append(drive)
        if with_fp:
            from simtest.fingerprint import fingerprint

            fingerprints[r["name"]] = fingerprint(store)
    leaks = split.leaks()
    if leaks:
        raise PaperDataError(f"{camp.source}: {leaks[0]}; give the drive a geometry of its own or drop it from "
                             "data.unseen")
    return {"drives": drives, "fingerprints": fingerprints if with_fp else None,
            "campaign": {"name": camp.name, "file": str(camp.source), "sha256": camp.sha256, "seed": camp.seed,
                         "index": str(index), "bases": [b.name for b in camp.bases]},
            "workers": workers, "wall_s_this_run": round(wall, 1),
            "simulation_wall_s": round(sum(r["wall_s"] for r in runs), 1), "simulation_runs": runs,
            "simulated_this_run": len(simulated),
            "campaign_dir_bytes": _disk_bytes(out), "code_version": code_version()}


def _worlds(drives: list[dict], split: str) -> set[str]:
    return {d["static_world_hash"] for d in drives if d["split"] == split}


def summarise(results: dict[str, Any]) -> dict[str, Any]:
    """Counts per split, families, categories, cost per frame and the design's requirements with ``met`` flags."""
    drives = results["drives"]
    test = [d for d in drives if d["split"] == "test"]
    val = [d for d in drives if d["split"] == "validation"]
    train = [d for d in drives if d["split"] == "train"]
    tw, vw, trw = _worlds(drives, "test"), _worlds(drives, "validation"), _worlds(drives, "train")
    unseen_worlds = {d["static_world_hash"] for d in test if d.get("category") == "unseen"}
    frames = sum(d["frames"] for d in drives)
    disk = sum(d["disk_bytes"] for d in drives)
    req = {
        "test_drives": {"value": len(test), "goal": f">= {MIN_TEST_DRIVES}", "met": len(test) >= MIN_TEST_DRIVES},
        "test_static_worlds": {"value": len(tw), "goal": f">= {MIN_TEST_WORLDS}", "met": len(tw) >= MIN_TEST_WORLDS},
        "unseen_test_worlds": {"value": len(unseen_worlds), "goal": f">= {MIN_UNSEEN_WORLDS}",
                               "met": len(unseen_worlds) >= MIN_UNSEEN_WORLDS},
        "test_frames_min": {"value": min((d["frames"] for d in test), default=0), "goal": f">= {MIN_TEST_FRAMES}",
                            "met": bool(test) and min(d["frames"] for d in test) >= MIN_TEST_FRAMES},
        "validation_drives": {"value": len(val), "goal": f">= {MIN_VALIDATION_DRIVES}",
                              "met": len(val) >= MIN_VALIDATION_DRIVES},
        "validation_worlds_own": {"value": len(vw & (tw | trw)), "goal": "0 shared with train or test",
                                  "met": not vw & (tw | trw)},
        "train_worlds_disjoint": {"value": len(trw & (tw | vw)), "goal": "0 shared with test or validation",
                                  "met": not trw & (tw | vw)},
        "within_doppler": {"value": sum(not d["within_doppler"] for d in drives), "goal": "0 drives beyond v_max",
                           "met": all(d["within_doppler"] for d in drives)},
    }
    return {
        "n_drives": len(drives), "n_test_drives": len(test), "n_validation_drives": len(val),
        "n_train_drives": len(train),
        "splits": {s: {"drives": len(ds), "frames": sum(d["frames"] for d in ds),
                       "static_worlds": len(_worlds(drives, s)),
                       "families": dict(sorted(Counter(d["family"] for d in ds).items()))}
                   for s, ds in (("train", train), ("validation", val), ("test", test))},
        "categories": dict(sorted(Counter(d.get("category") for d in test).items())),
        "families": sorted({d["family"] for d in drives}),
        "presets": sorted({d["preset"] for d in drives}),
        "frames": frames, "disk_bytes": disk, "disk_bytes_per_frame": round(disk / max(frames, 1)),
        "radar_bytes_per_frame": round(sum(d["radar_bytes"] for d in drives) / max(frames, 1)),
        "cpu_seconds": round(sum(d["cpu_seconds"] or 0.0 for d in drives), 1),
        "task_seconds": round(sum(d["seconds"] or 0.0 for d in drives), 1),
        "task_seconds_per_frame": round(sum(d["seconds"] or 0.0 for d in drives) / max(frames, 1), 2),
        "cpu_seconds_per_frame": round(sum(d["cpu_seconds"] or 0.0 for d in drives) / max(frames, 1), 2),
        "requirements": req, "requirements_met": all(v["met"] for v in req.values()),
    }


def _mb(n: float) -> str:
    return f"{n / 1e6:.1f} MB" if n < 1e9 else f"{n / 1e9:.2f} GB"


def write(results: dict[str, Any], recipe: Recipe) -> None:
    """``data.json``, ``timings.json`` and ``README.md`` into the report folder (no absolute path in any)."""
    out = recipe.report_dir
    out.mkdir(parents=True, exist_ok=True)
    doc = dict(results)
    doc["campaign"] = {**doc["campaign"], "file": recipe.display(doc["campaign"]["file"]),
                       "index": recipe.display(doc["campaign"]["index"])}
    summary = summarise(doc)
    presets = summary["presets"]
    doc = {"preset": presets[0] if len(presets) == 1 else presets, "n_test_drives": summary["n_test_drives"],
           "small": recipe.small, **summary, **doc}
    (out / RESULTS_FILE).write_text(json.dumps(doc, indent=1) + "\n")
    (out / "timings.json").write_text(json.dumps({"simulation_wall_s": doc["simulation_wall_s"],
                                                  "simulation_runs": doc["simulation_runs"],
                                                  "task_seconds": summary["task_seconds"],
                                                  "cpu_seconds": summary["cpu_seconds"],
                                                  "cpu_seconds_per_frame": summary["cpu_seconds_per_frame"]},
                                                 indent=1) + "\n")
    cmd = f"mmemp study {recipe.display(recipe.path)}" + (" --small" if recipe.small else "")
    L = ["# The paper's experiment on the paper's radar: the shared data", "", "## Protocol", ""]
    text = recipe.get("protocol.summary", None, str)
    if text:
        L += [text.strip(), ""]
    L += [f"- **Split**: the campaign `{doc['campaign']['file']}` (`{doc['campaign']['name']}`, seed "
          f"{doc['campaign']['seed']}), split by base: training drives each in a geometry instance of their own, "
          "validation drives in instances of their own, test drives in one new instance of each seen family and "
          "in the unseen geometries.",
          f"- **Radar**: {', '.join(f'`{p}`' for p in presets)}; every drive with camera and IMU.",
          f"- **Rebuild**: `{cmd} [--data DIR]` (recipe [`{recipe.path.name}`]"
          f"({recipe.path.name if not recipe.small else '../' + recipe.path.name})); stores under "
          f"DATA/campaigns/{doc['campaign']['name']}, a second run reuses them.", ""]
    if recipe.small:
        L += ["**Small recipe**: a few drives of a few frames, a check that the data step runs end to end, not the "
              "experiment's data (the requirements below are not met by design).", ""]
    L += ["## Drives", "", "| split | drives | frames | static worlds | families |", "|---|---|---|---|---|"]
    for s, v in summary["splits"].items():
        fams = ", ".join(f"{k} x{n}" for k, n in v["families"].items())
        L.append(f"| {s} | {v['drives']} | {v['frames']} | {v['static_worlds']} | {fams} |")
    L += ["", "Test categories (computed by `mmemp.split`): "
          + ", ".join(f"{k} {n}" for k, n in summary["categories"].items()), "",
          "## Requirements", "", "| requirement | value | goal | met |", "|---|---|---|---|"]
    for k, v in summary["requirements"].items():
        L.append(f"| {k} | {v['value']} | {v['goal']} | {'yes' if v['met'] else 'no'} |")
    L += ["", "## Cost", "",
          f"- simulation wall time {doc['simulation_wall_s']:.0f} s with {doc['workers']} Ray workers over "
          f"{len(doc['simulation_runs'])} run(s) (load average "
          + "; ".join(f"{r['load_average_start'][0]} -> {r['load_average_end'][0]}" for r in doc["simulation_runs"])
          + f"); task seconds {summary['task_seconds']:.0f} ({summary['task_seconds_per_frame']:.1f} s a frame, "
          f"imports and first-frame compilation included), CPU seconds of the tasks {summary['cpu_seconds']:.0f} "
          f"({summary['cpu_seconds_per_frame']:.2f} s a frame)",
          f"- disk {_mb(summary['disk_bytes'])} for {summary['frames']} frames: {_mb(summary['disk_bytes_per_frame'])} "
          f"a frame, of which the radar group (RD cube + RDM) {_mb(summary['radar_bytes_per_frame'])}", "",
          "## Every drive", "",
          "| drive | split | family | category | frames | closing speed / v_max [m/s] | task s | disk |",
          "|---|---|---|---|---|---|---|---|"]
    for d in doc["drives"]:
        b = d["speed_bound"]
        L.append(f"| `{d['name']}` | {d['split']} | {d['family']} | {d.get('category', '')} | {d['frames']} | "
                 f"{b['closing_mps'] if b else '?'} / {d['v_max_mps']} | {d['seconds']:.0f} | "
                 f"{_mb(d['disk_bytes'])} |")
    (out / "README.md").write_text("\n".join(L) + "\n")
