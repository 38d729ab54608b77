"""What every study shares: building data under the recipe's data folder, statistics, the README's protocol.

Data (each step reuses what exists, so a second run is fast):

* :func:`split_stores` simulates sequences of the frozen split (``mmemp.split``) into
  ``DATA/stores/NAME`` (``simtest generate --resume``; a complete store is left alone);
* :func:`campaign_stores` runs a ``simtest campaign`` file into ``DATA/campaigns/NAME`` (its
  ``index.json`` rows are the stores; a second run resumes);
* :func:`index_stores` reads the stores of one split of a campaign index.

Statistics: :func:`mean_std` (learned rows: mean ± sample std over seeds) and :func:`judge_claims`
(the claimed differences of one table, judged by :mod:`mmemp.stats` at the drive level with the seeds as
replicates: n_drives, n_seeds, n_frames, the two-level CI, the test, the Holm-adjusted p and the verdict).
A study keeps its per-(drive, frame, seed, method) metric table beside its JSON
(:func:`write_report_files`: ``metrics.parquet``, ``timings.json``), so ``mmemp study RECIPE --stats-only``
recomputes the verdicts from that table alone.

Pages: :func:`protocol_header` opens every README a study writes (split, operating points and how
they were chosen, seeds, the command that rebuilds it), from the recipe alone.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mmemp.studies.recipe import Recipe, RecipeError

__all__ = ["PAPER_TABLE_I", "STATS_SEED", "campaign_stores", "claims_table", "code_version", "fmt_ci",
           "fmt_mean_std", "fmt_p", "generator_run", "geometry_categories", "index_stores", "judge_claims", "log",
           "mean_std", "moving_coverage", "paired_test", "protocol_header", "provenance", "split_stores",
           "store_complete", "timed", "write_report_files"]


#: Table I of the paper: (DVIR, point refinement) -> RPCDL %, Chamfer m, modified Hausdorff m
PAPER_TABLE_I = [
    {"labels": labels, "refinement": refined, "rpcdl_pct": r, "chamfer_m": cd, "modified_hausdorff_m": mhd}
    for labels, refined, r, cd, mhd in (("conventional", False, 59.07, 0.342, 0.387),
                                        ("dvir", False, 74.39, 0.233, 0.286),
                                        ("conventional", True, 68.68, 0.258, 0.312),
                                        ("dvir", True, 78.64, 0.192, 0.248))
]


def log(recipe: Recipe, message: str) -> None:
    """One progress line on stderr, prefixed with the study's name."""
    print(f"{recipe.study}: {message}", file=sys.stderr, flush=True)


def timed(timings: dict[str, float], step: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """Run ``fn(*args, **kwargs)``, add its wall time in seconds to ``timings[step]`` (results keep them)."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    timings[step] = round(timings.get(step, 0.0) + time.perf_counter() - t0, 2)
    return out


# -- data ---------------------------------------------------------------------------------------------


def store_complete(store: Path) -> bool:
    """Whether ``store`` holds every radar frame its manifest declares and the closing truth record."""
    try:
        n = int(json.loads((store / "manifest.json").read_text())["n_frames"])
    except (OSError, ValueError, KeyError):
        return False
    return (store / "frames" / "truth.json").is_file() and len(list((store / "frames" / "radar").glob("*.json"))) >= n


def split_stores(recipe: Recipe, names: Sequence[str], *, frames: int | None = None,
                 sensors: Sequence[str] | None = None, folder: str = "stores") -> dict[str, Path]:
    """Simulate the split's sequences ``names`` into ``DATA/<folder>/NAME``; name -> store path.

    A complete store is left alone, an interrupted one resumed (as ``simtest generate --resume``).
    Ego drives' scene files go to ``DATA/stores/scenes/``.

    Args:
        recipe: the study's recipe (its split and data folder).
        names: sequence names of the split.
        frames: simulate only the first ``frames`` radar frames (a small recipe); the store then goes to
            ``DATA/stores/NAME-fFRAMES`` so it is never mistaken for the full sequence.
        sensors: streams to simulate among those the scene has (default all; e.g. ``("radar", "imu")``
            when no camera is needed: the camera is the slowest sensor).
        folder: the stores' folder under DATA (``""``: DATA itself, the refinement drives' layout).
    """
    import warnings

    from mmemp.split import SplitError, load_split
    from simtest.pipeline import generate
    from simtest.scenario.loader import ScenarioWarning, load_scene

    split = load_split(recipe.split)
    out: dict[str, Path] = {}
    suffix = "" if frames is None else f"-f{frames}"
    root = recipe.data_dir / folder if folder else recipe.data_dir
    scene_dir = root / "scenes"
    for name in names:
        try:
            seq = split.get(name)
        except SplitError as exc:
            raise RecipeError(f"{recipe.path}: {exc}; name a sequence of the split file") from None
        store = root / f"{name}{suffix}"
        out[name] = store
        if store_complete(store):
            continue
        log(recipe, f"simulating {name} ({seq.split}) into {recipe.display(store)}")
        scene_dir.mkdir(parents=True, exist_ok=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ScenarioWarning)
            scenario = load_scene(seq.write_scene(scene_dir))
        kw = {} if sensors is None else {"sensors": tuple(sensors)}
        generate(scenario, store, n_frames=frames if frames is not None else seq.frames, seed=seq.seed,
                 progress=False, resume=(store / "manifest.json").is_file(), **kw)
    return out


def _simtest(args: list[str]) -> None:
    proc = subprocess.run([sys.executable, "-m", "simtest.cli", *args], stderr=subprocess.PIPE, text=True)
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        raise RecipeError(f"simtest {args[0]} failed: {lines[-1] if lines else f'exit {proc.returncode}'}")


def campaign_stores(recipe: Recipe, campaign_file: Path, *, workers: int = 1) -> Path:
    """Run the campaign ``campaign_file`` into ``DATA/campaigns/<its stem>`` (resuming), return its ``index.json``."""
    out = recipe.data_dir / "campaigns" / campaign_file.stem
    index = out / "index.json"
    if index.is_file():
        rows = json.loads(index.read_text()).get("sequences", [])
        if rows and all(r.get("status") == "done" for r in rows):
            return index
    log(recipe, f"campaign {campaign_file.name} into {recipe.display(out)}")
    _simtest(["campaign", str(campaign_file), "-o", str(out), "--workers", str(workers)]
             + (["--resume"] if index.is_file() else []))
    return index


def index_stores(index_path: Path, split: str | None = None) -> list[Path]:
    """The finished stores of a campaign index (one split, or all), in index order
    (:func:`simtest.campaign.index.stores`)."""
    from simtest.campaign.index import stores

    return stores(index_path, split)


def generator_run(recipe: Recipe, name: str, overrides: dict[str, Any], seed: int, train: Sequence[Path],
                  val: Sequence[Path], *, key: str = "train") -> Path:
    """A trained generator ``DATA/models/<name>/best.pt``, reused when its training config and stores are the
    ones asked for (recorded in ``study.json`` beside it), else trained again from scratch.

    Args:
        recipe: the study's recipe.
        name: the run's folder name.
        overrides: :class:`~mmemp.models.train.TrainConfig` fields (recipe key ``key``); ``seed`` set apart.
        seed: training seed.
        train, val: training and validation stores (the threshold is chosen on ``val``).
        key: the recipe key of ``overrides`` (named in errors).
    """
    import shutil
    from dataclasses import asdict

    from mmemp.errors import MmempError
    from mmemp.models.train import TrainConfig, train_generator

    try:
        config = TrainConfig.from_dict({**overrides, "seed": seed})
    except (MmempError, TypeError) as exc:
        raise recipe.fail(key, f"{exc}; the keys are those of mmemp.models.train.TrainConfig") from None
    run_dir = recipe.data_dir / "models" / name
    want = {"config": asdict(config), "train": [p.name for p in train], "validation": [p.name for p in val]}
    stamp = run_dir / "study.json"
    if (run_dir / "best.pt").is_file() and stamp.is_file() and json.loads(stamp.read_text()) == want:
        return run_dir / "best.pt"
    if run_dir.exists():
        shutil.rmtree(run_dir)
    log(recipe, f"train generator {name}: {config.labels} labels, seed {seed} ({len(train)} stores, "
                f"validation {len(val)})")
    train_generator(list(train), run_dir, config, val_stores=list(val), progress=False,
                    command=f"mmemp study {recipe.display(recipe.path)}")
    stamp.write_text(json.dumps(want, indent=1) + "\n")
    return run_dir / "best.pt"


# -- figures the method packages do not compute -------------------------------------------------------

def moving_coverage(store: str | Path, sweep_dir: str | Path, rows: Sequence[dict[str, Any]],
                    truth_snr_db: float) -> list[float | None]:
    """RPCDL restricted to truth points on moving objects, for each row of a sweep.

    Reads the per-frame ``metrics/NNNNNN.npz`` that evaluation left in each row's points directory
    (their ``nn_truth_to_pred_m`` is in the order of the visible truth cloud). An object moves in
    a frame when its truth speed exceeds :data:`MOVING_SPEED_MPS`. This is where the dynamic VI
    reconstruction should matter: the conventional one misplaces exactly these points.

    Returns:
        per row, 100 x covered / moving truth points pooled over frames (None when none moves).
    """
    import numpy as np

    from mmemp.data import MOVING_SPEED_MPS
    from mmemp.metrics import GeometryResult
    from mmemp.pipeline import visible_truth
    from simtest.store import open_sequence

    reader = open_sequence(store)
    speed = np.linalg.norm(np.asarray(reader.truth("radar").v_world_object), axis=-1)  # [frames, objects]
    moving = {}
    for i in reader.complete_frames():
        oid = visible_truth(reader, i, truth_snr_db)["object_id"]
        ids = np.flatnonzero(speed[i] > MOVING_SPEED_MPS)
        moving[i] = np.isin(oid, ids)
    out: list[float | None] = []
    for r in rows:
        sub = Path(sweep_dir) / r["points_dir"] / "metrics"
        covered = total = 0
        for i, m in moving.items():
            if not m.any():
                continue
            g = GeometryResult.load(sub, stem=f"{i:06d}")
            covered += int((g.nn_truth_to_pred_m[m] <= g.delta_m).sum())
            total += int(m.sum())
        out.append(100.0 * covered / total if total else None)
    return out



# -- statistics -----------------------------------------------------------------------------------------


def mean_std(values: Sequence[float | None]) -> dict[str, Any]:
    """``{"mean", "std", "n", "values"}`` of the defined values (std: sample std, ddof 1; None below 2)."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return {"mean": None, "std": None, "n": 0, "values": list(values)}
    m = sum(v) / len(v)
    s = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else None
    return {"mean": m, "std": s, "n": len(v), "values": list(values)}


def fmt(x: Any, spec: str = ".1f") -> str:
    """``x`` in ``spec``, ``"-"`` for None."""
    return "-" if x is None else format(x, spec)


def metrics_path(points: Path, truth: str) -> Path:
    """Where ``mmemp evaluate`` saves a points directory's figures against ``truth`` (``radar`` or ``camera``)."""
    return points / ("metrics.json" if truth == "radar" else f"metrics_{truth}.json")


def fmt_mean_std(ms: dict[str, Any] | None, spec: str = ".1f") -> str:
    """``"12.3 ± 0.4"`` (``"12.3"`` for one value, ``"-"`` for none)."""
    if not ms or ms.get("mean") is None:
        return "-"
    if ms.get("std") is None:
        return format(ms["mean"], spec)
    return f"{format(ms['mean'], spec)} ± {format(ms['std'], spec)}"


def paired_test(a: Sequence[float | None], b: Sequence[float | None]) -> dict[str, Any]:
    """The superseded frame-level test, kept only to state what a report said before drive-level statistics.

    Two-sided Wilcoxon signed-rank over per-frame values ``a`` against ``b`` (same frames, same order); frames of
    one drive are not independent, so its p is no evidence (benchmarks/stats_calibration.py: on null data shaped
    like the studies it rejects 85 % of the time). Returns ``n``, ``median_diff``, ``a_better_frames``,
    ``b_better_frames`` and ``p`` (None below 6 differing frames). Verdicts come from :func:`judge_claims`.
    """
    import numpy as np
    from scipy.stats import wilcoxon

    if len(a) != len(b):
        raise ValueError(f"paired_test: {len(a)} against {len(b)} values; the frames must match")
    pairs = [(float(x), float(y)) for x, y in zip(a, b)
             if x is not None and y is not None and math.isfinite(float(x)) and math.isfinite(float(y))]
    if not pairs:
        return {"n": 0, "median_diff": None, "a_better_frames": 0, "b_better_frames": 0, "p": None}
    d = np.array([x - y for x, y in pairs])
    out = {"n": len(pairs), "median_diff": float(np.median(d)), "a_better_frames": int((d > 0).sum()),
           "b_better_frames": int((d < 0).sum()), "p": None}
    if int((d != 0).sum()) >= 6:
        out["p"] = float(wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)
    return out


#: the bootstrap seed of every study's verdicts (numpy Generator; claim k uses [STATS_SEED, k])
STATS_SEED = 0
#: keys of a mmemp.stats.judge result a report keeps beside each claim
_CLAIM_KEYS = ("claim", "metric", "a", "b", "higher_is_better", "n_drives", "n_seeds", "n_frames", "drives", "delta",
               "ci", "test", "p", "p_signflip", "p_t", "df", "p_holm", "family", "mde", "a_better_drives",
               "b_better_drives", "drive_diffs", "seed_means", "verdict")


def judge_claims(table, claims, *, n_boot: int = 2000) -> list[dict[str, Any]]:
    """The claims (``mmemp.stats.Claim``) of one table judged together (:func:`mmemp.stats.judge`, Holm over
    them); per claim the figures a report keeps: ``n_drives``, ``n_seeds``, ``n_frames``, ``delta`` and its
    two-level ``ci``, ``test``, ``p``, ``p_holm``, ``mde`` and ``verdict``."""
    from mmemp.stats import judge

    if not claims:
        return []
    return [{k: r.get(k) for k in _CLAIM_KEYS} for r in judge(table, claims, n_boot=n_boot, seed=STATS_SEED)]


def code_version() -> dict[str, Any]:
    """``{"commit", "dirty"}`` of the project's git checkout (None where git or the repository is absent)."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "mmemp", "simtest"],
                               cwd=root, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    if commit.returncode != 0:
        return {"commit": None, "dirty": None}
    return {"commit": commit.stdout.strip(), "dirty": bool(dirty.stdout.strip()) if dirty.returncode == 0 else None}


def write_report_files(report_dir: Path, table, timings: dict[str, Any] | None = None) -> None:
    """``metrics.parquet`` (the per-(drive, frame, seed, method) table) and, when given, ``timings.json`` (wall
    times: no check compares them) into ``report_dir``."""
    from mmemp.stats import write_table

    report_dir.mkdir(parents=True, exist_ok=True)
    write_table(table, report_dir / "metrics.parquet")
    if timings:
        (report_dir / "timings.json").write_text(json.dumps(timings, indent=1) + "\n")


def provenance(seeds: Sequence[int], stores: dict[str, Path] | None = None, *,
               seeds_are: str = "training seeds") -> dict[str, Any]:
    """What a report's JSON records of its own making: the code version, the seeds and the store fingerprints.

    Args:
        seeds: the seeds the recipe ran.
        stores: drive -> store folder, where the study has the stores at hand (each is fingerprinted,
            :func:`simtest.fingerprint.fingerprint`); None for a report re-judged from its committed JSON alone
            (``fingerprints`` is then None: nothing says which stores made it).
        seeds_are: what the seeds are draws of (training seeds, the VI drift's draws, ...).
    """
    fps = None
    if stores is not None:
        from simtest.fingerprint import fingerprint

        fps = {name: fingerprint(path) for name, path in stores.items()}
    return {"code_version": code_version(), "seeds": [int(s) for s in seeds], "seeds_are": seeds_are,
            "fingerprints": fps}


def geometry_categories(names: Sequence[str], split_file: str | Path | None = None) -> dict[str, Any]:
    """Each test drive's declared geometry category (:meth:`mmemp.split.Split.geometry_status`: ``seen`` when a
    train or validation drive of a study whose model it is scored with, shipped networks included, shares its
    family or static world); a name the split does not hold is None, and so is every name when the split
    file is not in this checkout (a split outside the project, recorded by its name only)."""
    from mmemp.split import DEFAULT_SPLIT, SplitError, load_split

    path = Path(split_file) if split_file else DEFAULT_SPLIT
    path = path if path.is_absolute() else Path(__file__).resolve().parents[2] / path
    if not path.is_file():  # a split outside the project (a report keeps only its name): nothing to declare
        return dict.fromkeys(names)
    split = load_split(path)
    out: dict[str, Any] = {}
    for n in names:
        try:
            st = split.geometry_status(n)
        except SplitError:
            out[n] = None
            continue
        out[n] = {**st, "same_family": sorted(st["same_family"]), "same_static_world": sorted(st["same_static_world"])}
    return out


def claims_table(claims: Sequence[dict[str, Any]], *, label: str = "claim", scale: float = 1.0,
                 unit: str = "", spec: str = ".2f") -> list[str]:
    """Markdown rows of judged claims (:func:`judge_claims`): a - b with its two-level CI, drives, seeds, p (Holm),
    MDE and the verdict; figures multiplied by ``scale`` (e.g. 100 for m -> cm) and labelled ``unit``."""
    u = f" {unit}" if unit else ""
    L = [f"| {label} | a - b{u} [95 % CI] | drives | seeds a / b | p (Holm) | MDE{u} | verdict |",
         "|---|---:|---:|---:|---:|---:|---|"]
    for c in claims:
        ci = None if c.get("ci") is None else [scale * c["ci"][0], scale * c["ci"][1]]
        mde = "-" if c.get("mde") is None else format(scale * c["mde"], spec)
        L.append(f"| {c['claim']} | {format(scale * c['delta'], '+' + spec)} {fmt_ci(ci, spec)} | {c['n_drives']} | "
                 f"{' / '.join(str(v) for v in c['n_seeds'].values())} | {fmt_p(c['p_holm'])} | {mde} | "
                 f"{c['verdict']} |")
    return L


def fmt_p(p: float | None) -> str:
    """A p value as a report prints it."""
    return "-" if p is None else (f"{p:.1e}" if p < 1e-3 else f"{p:.3f}")


def fmt_ci(ci: Sequence[float] | None, spec: str = ".2f") -> str:
    """``[lo, hi]`` of a CI."""
    return "-" if not ci else f"[{format(ci[0], spec)}, {format(ci[1], spec)}]"


# -- pages ----------------------------------------------------------------------------------------------


def protocol_header(recipe: Recipe, title: str, *, sequences: dict[str, Sequence[str]] | None = None,
                    extra: Sequence[tuple[str, str]] = ()) -> list[str]:
    """The opening lines of a study's README: title, then its protocol from the recipe.

    Args:
        recipe: the study's recipe (``[protocol]`` holds ``summary``, ``operating_points``, ``truth``, ``notes``).
        title: the page's ``#`` title.
        sequences: role -> sequence or store names (e.g. ``{"train": [...], "test": [...]}``).
        extra: more ``(label, text)`` protocol lines from the study (e.g. the measured wall time).
    """
    from mmemp.split import load_split

    cmd = f"mmemp study {recipe.display(recipe.path)}" + (" --small" if recipe.small else "")
    L = [f"# {title}", "", "## Protocol", ""]
    summary = recipe.get("protocol.summary", None, str)
    if summary:
        L += [summary.strip(), ""]
    campaign = recipe.get("data.campaign", None, Path)
    if campaign is not None:  # the drives of a simulated campaign, split by its bases
        L.append(f"- **Split**: the campaign `{recipe.display(campaign)}`'s own train / validation / test drives "
                 "(geometry categories computed by `mmemp.split`): weights fitted on train, every choice made on "
                 "validation, test scored once.")
    else:
        split = load_split(recipe.split)
        L.append(f"- **Split**: `{recipe.display(recipe.split)}` (`{split.name}`): weights fitted on train, every "
                 "choice made on validation, test scored once.")
    for role, names in (sequences or {}).items():
        names = list(names)
        L.append(f"- **{role}** ({len(names)}): " + ", ".join(f"`{n}`" for n in names))
    op = recipe.get("protocol.operating_points", None, str)
    if op:
        L.append(f"- **Operating points**: {op.strip()}")
    truth = recipe.get("protocol.truth", None, str)
    if truth:
        L.append(f"- **Truth**: {truth.strip()}")
    L.append(f"- **Seeds**: {', '.join(str(s) for s in recipe.seeds)}")
    for label, text in extra:
        L.append(f"- **{label}**: {text}")
    notes = recipe.get("protocol.notes", None, str)
    if notes:
        L.append(f"- {notes.strip()}")
    link = recipe.path.name if not recipe.small else "../" + recipe.path.name
    L += [f"- **Rebuild**: `{cmd} [--data DIR]` (recipe [`{recipe.path.name}`]({link}); data and checkpoints "
          f"under DATA, default `~/.cache/mmemp-studies/{recipe.name}{'-small' if recipe.small else ''}`; a second "
          "run reuses them).", ""]
    return L


def simulate_stores(recipe: Recipe, rows: list) -> dict[str, Path]:
    """Simulate ``[[data.simulate]]`` rows (``scene``, ``frames``, optional ``name`` and ``seed``) into
    DATA/stores/NAME with radar and IMU (no camera); a complete store is reused."""
    import warnings

    from mmemp.studies.common import log, store_complete
    from simtest.pipeline import generate
    from simtest.scenario.loader import ScenarioWarning, load_scene

    out: dict[str, Path] = {}
    for row in rows:
        if not isinstance(row, dict) or "scene" not in row:
            raise recipe.fail("data.simulate", "each row is a table with `scene` (and `frames`, `name`, `seed`)")
        scene = Path(row["scene"])
        scene = scene if scene.is_absolute() else Path(__file__).resolve().parents[2] / scene
        frames = int(row.get("frames", 12))
        name = str(row.get("name", f"{scene.stem}-f{frames}"))
        store = recipe.data_dir / "stores" / name
        out[name] = store
        if store_complete(store):
            continue
        log(recipe, f"simulating {scene.name} ({frames} frames) into {recipe.display(store)}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ScenarioWarning)
            sc = load_scene(scene)
        generate(sc, store, n_frames=frames, seed=row.get("seed"), progress=False, sensors=("radar", "imu"),
                 resume=(store / "manifest.json").is_file())
    return out


def recipe_methods(recipe: Recipe) -> dict[str, list[tuple[int, str]]]:
    """Method -> [(seed, points directory name)]: ``[methods]`` (``name = "points-dir"``; a ``{seed}`` in it is
    expanded over the recipe's seeds) plus the truth reference row."""
    from mmemp.apps.drives import TRUTH

    table = recipe.get("methods", {"mmemp": "generator", "os-cfar": "os-cfar"}, dict)
    out: dict[str, list[tuple[int, str]]] = {}
    for m, pat in table.items():
        pat = str(pat)
        out[m] = [(int(s), pat.format(seed=s)) for s in recipe.seeds] if "{seed}" in pat else [(-1, pat)]
    out[TRUTH] = [(-1, TRUTH)]
    return out


def record_estimates(results: dict[str, Any], table, columns: Sequence[str]) -> dict[str, Any]:
    """Put each method's drive-level estimate of every column (:func:`mmemp.stats.estimate`; a column with no
    drive where every seed has it is left out), the claims' verdicts and the statistics' description into
    ``results`` (whose ``claims`` are judged already); returns ``results``."""
    from mmemp.errors import MmempError
    from mmemp.stats import estimate

    est: dict = {}
    for m in dict.fromkeys(table["method"].to_pylist()):
        est[m] = {}
        for col in columns:
            try:
                e = estimate(table, m, col)
            except MmempError:
                continue
            est[m][col] = {"mean": e["mean"], "ci": e["ci"], "n_drives": e["n_drives"]}
    results["estimates"] = est
    results["verdicts"] = {r["claim"]: r["verdict"] for r in results["claims"]}
    results["stats"] = {"unit": "drive", "seeds": "training seeds of the methods that have them (mmemp.stats)",
                        "code_version": code_version()}
    return results

