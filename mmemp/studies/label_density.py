"""Label-density study: at what density of visual-inertial labels does camera supervision beat CFAR?

Definition of the axis. A *labelled point* is a point of the VI reconstruction (the default DVIR
variant, :data:`mmemp.recon.dvir.BEST_VARIANT`, with the conventional static map under it) that falls
in a cell of the radar's range-Doppler map (:func:`mmemp.labels.points_to_cells`: in front of the
radar, inside its range span). The density of a label set is the mean number of labelled points per
radar frame over the training and validation frames. The mmEMP public VI clouds carry about 100-230
points per frame; a density level is a setting of the feature tracker
(:class:`mmemp.recon.features.TrackerConfig`: corners per frame in the background and per object,
their minimum distance and quality), from that level up to dense surface coverage. The camera
texture is the simulator's; it is not varied here.

What is measured, per density level (and for the simulator's truth labels as the bound):

* the labels themselves, against the cell truth (:func:`mmemp.labels.agreement`): labelled points
  and cells per frame, cell precision (labelled cells that are truth cells) and recall;
* the generator trained on them (``recipe.seeds``; the same recipe for every label set, moving
  weight 1 since VI labels know no truth motion), at its own validation threshold (cell F1 against
  the same label source on the validation drives, as training chooses it);
* on the test drives, against both truths of :func:`mmemp.pipeline.evaluate_points`: ``camera``
  (corner features lifted with the exact depth, the paper's protocol) and ``radar`` (the exact
  radar-visible cloud): RPCDL (pooled), Chamfer and modified Hausdorff (medians over frames);
* CA-CFAR and OS-CFAR at the default false-alarm probability as reference lines;
* a paired per-frame Wilcoxon signed-rank test of each learned label set (its per-frame figure, the
  mean over seeds) against CA-CFAR and OS-CFAR, per test drive and protocol.

Data (all under ``recipe.data_dir``, every step reused when present): ``stores/NAME_fN`` the split's
sequences simulated with camera for their first N radar frames; ``STORE/labels/ld-LEVEL`` the label
matrices of each density level (layout of :mod:`mmemp.labels.io`; rebuilt when the tracker settings
change); ``runs/LABELS_sSEED`` training runs; ``points/STORE/...`` point clouds with their
``metrics.json`` (radar truth) and ``metrics_camera.json`` (camera truth).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mmemp.errors import MmempError
from mmemp.studies.common import fmt, fmt_mean_std, metrics_path

if TYPE_CHECKING:
    from mmemp.studies.recipe import Recipe

__all__ = ["RECIPE_KEYS", "DensityLevel", "label_set", "run", "write"]

#: the keys this study reads from its recipe (``mmemp.studies.recipe.load_recipe`` rejects others)
RECIPE_KEYS = (
    "data.train", "data.validation", "data.test", "data.frames", "data.test_frames",
    "labels.pose_seed", "labels.noise_seed", "labels.window", "labels.truth_seeds",
    "density", "train.*", "evaluate.delta_m",
)

#: TrackerConfig fields a density level may set
TRACKER_KEYS = ("max_background", "max_per_object", "quality", "object_quality", "min_distance_px",
                "object_min_distance_px")
#: the reference detectors (BaselineConfig kinds, at the default Pfa)
CFAR_KINDS = ("ca-cfar", "os-cfar")
#: the two truths of the evaluation
PROTOCOLS = ("camera", "radar")
#: figures compared; lower is better for the distances
METRICS = {"rpcdl_pct": ("RPCDL %", True), "chamfer_m": ("Chamfer m", False),
           "modified_hausdorff_m": ("mod. Hausdorff m", False)}
TRUTH = "truth"
LABEL_PREFIX = "ld-"
#: points per frame of the mmEMP public VI point clouds (../shared/data/mmemp-real), for the figure
PUBLIC_VI_POINTS = (100.0, 230.0)


@dataclass(frozen=True)
class DensityLevel:
    """One density level: a name and the tracker settings that make it (others: TrackerConfig's defaults)."""

    name: str
    tracker: dict[str, Any]
    seeds: tuple[int, ...] | None = None

    def tracker_config(self, noise_seed: int = 0):
        from mmemp.recon.features import TrackerConfig

        return TrackerConfig(**self.tracker, seed=noise_seed)


# -- recipe ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Settings:
    """What the recipe asks for, checked."""

    train: tuple[str, ...]
    validation: tuple[str, ...]
    test: tuple[str, ...]
    frames: int | None
    test_frames: int | None
    levels: tuple[DensityLevel, ...]
    truth_seeds: tuple[int, ...]
    pose_seed: int
    noise_seed: int
    window: int
    train_config: dict[str, Any]
    delta_m: float


def _settings(recipe: Recipe) -> Settings:
    from mmemp.models.train import TrainConfig

    names = {}
    for part in ("train", "validation", "test"):
        v = recipe.require(f"data.{part}", list)
        if not v or not all(isinstance(s, str) for s in v):
            raise recipe.fail(f"data.{part}", "expected a non-empty list of sequence names of the split")
        names[part] = tuple(v)
    frames = recipe.get("data.frames", None, int)
    test_frames = recipe.get("data.test_frames", frames, int)
    for key, n in (("data.frames", frames), ("data.test_frames", test_frames)):
        if n is not None and n < 2:
            raise recipe.fail(key, f"expected at least 2 frames, got {n}")
    raw = recipe.require("density", list)
    levels = []
    for k, t in enumerate(raw):
        if not isinstance(t, dict) or not isinstance(t.get("name"), str):
            raise recipe.fail(f"density[{k}]", "each [[density]] needs a name and tracker settings")
        unknown = sorted(set(t) - {"name", "seeds", *TRACKER_KEYS})
        if unknown:
            raise recipe.fail(f"density[{k}].{unknown[0]}", f"unknown key; a level sets name, seeds and "
                                                           f"{', '.join(TRACKER_KEYS)}")
        seeds = t.get("seeds")
        if seeds is not None and (not isinstance(seeds, list) or not all(isinstance(s, int) for s in seeds)):
            raise recipe.fail(f"density[{k}].seeds", f"expected a list of integers, got {seeds!r}")
        if not t["name"].replace("_", "").replace("-", "").isalnum() or t["name"] == TRUTH:
            raise recipe.fail(f"density[{k}].name", f"'{t['name']}' cannot name a directory (letters, digits, _ -)")
        tracker = {key: t[key] for key in TRACKER_KEYS if key in t}
        try:
            DensityLevel(t["name"], tracker).tracker_config()
        except TypeError as exc:
            raise recipe.fail(f"density[{k}]", str(exc)) from None
        levels.append(DensityLevel(t["name"], tracker, None if seeds is None else tuple(seeds)))
    if len({lv.name for lv in levels}) != len(levels):
        raise recipe.fail("density", "two levels share a name")
    train_cfg = dict(recipe.get("train", {}, dict))
    known = {f.name for f in fields(TrainConfig)} - {"labels", "seed", "moving_weight", "multipath_weight"}
    bad = sorted(set(train_cfg) - known)
    if bad:
        raise recipe.fail(f"train.{bad[0]}", f"not a training setting here (known: {', '.join(sorted(known))})")
    try:
        TrainConfig(**train_cfg)
    except (TypeError, MmempError) as exc:
        raise recipe.fail("train", str(exc)) from None
    return Settings(train=names["train"], validation=names["validation"], test=names["test"], frames=frames,
                    test_frames=test_frames, levels=tuple(levels),
                    truth_seeds=tuple(recipe.get("labels.truth_seeds", list(recipe.seeds), list)),
                    pose_seed=recipe.get("labels.pose_seed", 0, int),
                    noise_seed=recipe.get("labels.noise_seed", 0, int),
                    window=recipe.get("labels.window", 9, int), train_config=train_cfg,
                    delta_m=recipe.get("evaluate.delta_m", 1.0, float))


def _seeds(level: DensityLevel | None, recipe: Recipe, s: Settings) -> tuple[int, ...]:
    if level is None:
        return s.truth_seeds
    return level.seeds if level.seeds is not None else tuple(recipe.seeds)


# -- data --------------------------------------------------------------------------------------


def check_sequences(recipe: Recipe, names: tuple[str, ...]) -> None:
    """Raise (before any simulation) when a name is not in the split or its scene has no camera."""
    from mmemp.split import SplitError, load_split

    split = load_split(recipe.split)
    for name in names:
        try:
            doc = split.get(name).document
        except SplitError as exc:
            raise recipe.fail("data", f"{exc}; name a sequence of the split file") from None
        if "camera" not in doc.get("sensors", {}):
            raise recipe.fail("data", f"sequence '{name}' has no camera (its scene configures no "
                                      "[sensors.camera]); VI labels need one: name sequences with a camera")


def build_stores(recipe: Recipe, names: tuple[str, ...], frames: int | None) -> list[Path]:
    """The split's sequences ``names`` simulated (radar, camera, IMU) under ``DATA/stores`` (reused when complete).

    Raises:
        MmempError: a store holds no camera frames (VI labels need them).
    """
    from mmemp.studies.common import split_stores
    from simtest.store import open_sequence

    out = list(split_stores(recipe, names, frames=frames).values())
    for store in out:
        if not open_sequence(store).complete_frames("camera"):
            raise recipe.fail("data", f"sequence store {recipe.display(store)} has no camera frames; VI labels "
                                      "need them: name sequences whose scene has a [sensors.camera] (or delete "
                                      "a store simulated without its camera)")
    return out


# -- labels ------------------------------------------------------------------------------------


def _label_parameters(level: DensityLevel, s: Settings) -> dict[str, Any]:
    from mmemp.recon.dvir import BEST_VARIANT

    return {"made_by": "mmemp.studies.label_density", "source": BEST_VARIANT.value, "level": level.name,
            "tracker": asdict(level.tracker_config(s.noise_seed)), "pose": {"kind": "drift", "seed": s.pose_seed},
            "window": s.window,
            "points": "DVIR (ground-plane) and static-map features seen in the camera frame nearest each radar frame"}


def label_set(store: Path, level: DensityLevel, s: Settings) -> tuple[str, list[dict[str, Any]]]:
    """Write (or reuse) the label matrices of ``level`` into ``STORE/labels/ld-LEVEL``.

    Returns:
        (the label source name, per-frame statistics: ``index``, ``n_points`` (reconstructed points),
        ``n_labelled`` (points that fall in a cell of the map), ``n_cells`` (labelled cells),
        ``n_truth_cells``, ``precision`` and ``recall`` against the cell truth (None when undefined)).
    """
    from mmemp.labels import LabelError, LabelWriter, agreement, read_meta, truth_label
    from mmemp.recon.dvir import BEST_VARIANT, DvirConfig
    from mmemp.recon.inputs import PoseConfig, ReconInputs
    from mmemp.recon.pipeline import ReconConfig, frame_label, reconstruct
    from simtest.store import open_sequence

    name = LABEL_PREFIX + level.name
    params = _label_parameters(level, s)
    reader = open_sequence(store)
    frames = [int(i) for i in reader.complete_frames()]
    stats_path = store / "labels" / name / "stats.json"
    try:
        meta = read_meta(store, name)
        if (json.loads(json.dumps(params)) == meta["parameters"] and meta["frames"] == frames
                and stats_path.exists()):
            return name, json.loads(stats_path.read_text())
    except LabelError:
        pass
    inputs = ReconInputs.from_store(reader, pose=PoseConfig(kind="drift", seed=s.pose_seed))
    config = ReconConfig(variants=(BEST_VARIANT,), dvir=DvirConfig(window=s.window),
                         tracker=level.tracker_config(s.noise_seed))
    rec = reconstruct(inputs, config)
    p = reader.preset
    writer = LabelWriter(store, name, (p.samples_per_chirp, p.chirps_per_tx), p.name, params)
    stats = []
    for fp in rec.frames[BEST_VARIANT.value]:
        lm = frame_label(inputs, fp)
        writer.write(lm)
        a = agreement(lm.label, truth_label(reader.cells(fp.index), p))
        stats.append({"index": fp.index, "n_points": int(len(fp.points_world)),
                      "n_labelled": int((lm.range_bin >= 0).sum()), "n_cells": int(a["n_label"]),
                      "n_truth_cells": int(a["n_truth"]),
                      **{k: None if math.isnan(a[k]) else float(a[k]) for k in ("precision", "recall")}})
    stats_path.write_text(json.dumps(stats, indent=1) + "\n")
    return name, stats


def truth_stats(store: Path) -> list[dict[str, Any]]:
    """Per-frame statistics of the ``truth`` labels (cells only: they are made of no points)."""
    from mmemp.labels import truth_label
    from simtest.store import open_sequence

    reader = open_sequence(store)
    out = []
    for i in reader.complete_frames():
        n = int(truth_label(reader.cells(i), reader.preset).sum())
        out.append({"index": int(i), "n_points": None, "n_labelled": None, "n_cells": n, "n_truth_cells": n,
                    "precision": 1.0 if n else None, "recall": 1.0 if n else None})
    return out


def _summarise_labels(stats: list[dict[str, Any]]) -> dict[str, Any]:
    def mean(key: str) -> float | None:
        v = [r[key] for r in stats if r[key] is not None]
        return float(np.mean(v)) if v else None

    cells = sum(r["n_cells"] for r in stats)
    hit = sum((r["precision"] or 0.0) * r["n_cells"] for r in stats)
    truth = sum(r["n_truth_cells"] for r in stats)
    return {"n_frames": len(stats), "points_per_frame": mean("n_points"), "labelled_per_frame": mean("n_labelled"),
            "cells_per_frame": mean("n_cells"), "truth_cells_per_frame": mean("n_truth_cells"),
            "precision": hit / cells if cells else None, "recall": hit / truth if truth else None}


# -- training ----------------------------------------------------------------------------------


def _digest(doc: Any) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:8]


class _Features:
    """Network inputs of whole stores, read once per run of the study."""

    def __init__(self, features: str) -> None:
        self.features = features
        self._x: dict[Path, np.ndarray] = {}

    def of(self, store: Path) -> np.ndarray:
        from mmemp.data import coherence_pairs, reader_features
        from simtest.store import open_sequence

        if store not in self._x:
            reader = open_sequence(store)
            pairs = coherence_pairs(reader.preset) if self.features == "cube" else None
            self._x[store] = np.stack([reader_features(reader, i, self.features, pairs)
                                       for i in reader.complete_frames()])
        return self._x[store]


def _labels_of(store: Path, source: str | None) -> np.ndarray:
    """[N, R, D] bool labels of every complete radar frame: ``source`` None is the cell truth."""
    from mmemp.labels import read_label, truth_label
    from simtest.store import open_sequence

    reader = open_sequence(store)
    if source is None:
        return np.stack([truth_label(reader.cells(i), reader.preset) for i in reader.complete_frames()])
    return np.stack([np.asarray(read_label(store, source, i).label, bool) for i in reader.complete_frames()])


def train_run(run_dir: Path, config, train: list[Path], val: list[Path], source: str | None,
              feats: _Features) -> Path:
    """Train (or reuse, or finish) one generator on ``source`` labels; returns its ``best.pt``."""
    from mmemp.data import RdmDataset
    from mmemp.models.train import train_generator

    best, hist = run_dir / "best.pt", run_dir / "history.json"
    if best.exists() and hist.exists() and len(json.loads(hist.read_text())["history"]) >= config.epochs:
        return best

    def dataset(stores: list[Path]) -> RdmDataset:
        ds = RdmDataset.from_arrays(np.concatenate([feats.of(p) for p in stores]),
                                    np.concatenate([_labels_of(p, source) for p in stores]),
                                    features=config.features, labels=config.labels)
        ds.stores = list(stores)
        return ds

    resume = (run_dir / "last.pt").exists()
    train_generator([], run_dir, config, resume=resume, progress=False,
                    command=f"mmemp.studies.label_density ({'truth' if source is None else source} labels)",
                    datasets=(dataset(train), dataset(val)))
    return best


# -- evaluation --------------------------------------------------------------------------------


def _metrics(points: Path, protocol: str) -> dict[str, Any]:
    return json.loads(metrics_path(points, protocol).read_text())


def _evaluated(points: Path) -> bool:
    return (points / "points.json").exists() and all(metrics_path(points, p).exists() for p in PROTOCOLS)


def score(store: Path, points: Path, delta_m: float) -> dict[str, dict[str, Any]]:
    """Both protocols' ``metrics`` documents of a points directory (evaluated when missing)."""
    from mmemp.pipeline import evaluate_points

    if not _evaluated(points):
        for p in PROTOCOLS:
            evaluate_points(store, points, delta_m=delta_m, progress=False, truth=p)
    return {p: _metrics(points, p) for p in PROTOCOLS}


def generator_points(store: Path, model: Path, out: Path) -> Path:
    """The generator's points of every frame of ``store`` at the checkpoint's threshold (reused when complete)."""
    from mmemp.models.infer import enhance_sequence

    doc = out / "points.json"
    if doc.exists() and json.loads(doc.read_text()).get("complete"):
        return out
    enhance_sequence(store, model, out, progress=False)
    return out


def cfar_points(store: Path, kind: str, out: Path) -> Path:
    from mmemp.pipeline import BaselineConfig, run_baseline

    doc = out / "points.json"
    if doc.exists() and json.loads(doc.read_text()).get("complete"):
        return out
    run_baseline(store, BaselineConfig(kind=kind), out, progress=False)
    return out


def _row(doc: dict[str, Any]) -> dict[str, Any]:
    o = doc["overall"]
    return {k: o.get(k) for k in ("rpcdl_pct", "chamfer_m", "modified_hausdorff_m", "points_per_frame",
                                  "clutter_per_frame", "truth_per_frame", "n_empty_pred_frames")}


def _per_frame(doc: dict[str, Any]) -> dict[str, dict[int, float | None]]:
    return {m: {int(r["index"]): r[m] for r in doc["frames"]} for m in METRICS}


def _mean_std(values: list[float | None]) -> dict[str, Any]:
    from mmemp.studies.common import mean_std

    out = mean_std(values)
    out.pop("values", None)
    return out


def paired_test(a: dict[int, float | None], b: dict[int, float | None], higher_better: bool) -> dict[str, Any]:
    """Paired per-frame test of figures ``a`` against ``b`` (frame index -> value; frames where both are defined).

    :func:`mmemp.studies.common.paired_test` (two-sided Wilcoxon signed-rank; ``median_diff`` = median of
    a - b; ``p`` None with fewer than 6 differing frames), plus ``frames_better`` / ``frames_worse`` (frames
    where a is better / worse, by the figure's direction) and ``better`` / ``worse``: p < 0.05 with the
    median difference on that side.
    """
    from mmemp.studies.common import paired_test as wilcoxon_test

    keys = sorted(a)
    out = wilcoxon_test([a[k] for k in keys], [b.get(k) for k in keys])
    up, down = out["a_better_frames"], out["b_better_frames"]
    out["frames_better"], out["frames_worse"] = (up, down) if higher_better else (down, up)
    sign = 0.0 if out["median_diff"] is None else (out["median_diff"] if higher_better else -out["median_diff"])
    significant = out["p"] is not None and out["p"] < 0.05
    out["better"] = bool(significant and sign > 0)
    out["worse"] = bool(significant and sign < 0)
    return out


# -- the study ---------------------------------------------------------------------------------


def run(recipe: Recipe) -> dict[str, Any]:
    """Simulate, label, train, enhance and score what ``recipe`` asks (reusing what exists); JSON-able results."""
    from mmemp.models.train import TrainConfig
    from mmemp.split import load_split

    s = _settings(recipe)
    root = Path(recipe.data_dir)
    from mmemp.studies.common import log as study_log

    def log(message: str) -> None:
        study_log(recipe, message)

    t0 = time.perf_counter()
    split = load_split(recipe.split)
    check_sequences(recipe, s.train + s.validation + s.test)
    stores = {part: build_stores(recipe, names, s.test_frames if part == "test" else s.frames)
              for part, names in (("train", s.train), ("validation", s.validation), ("test", s.test))}
    sequence_of = {st: n for part, names in (("train", s.train), ("validation", s.validation), ("test", s.test))
                   for n, st in zip(names, stores[part])}
    fit = stores["train"] + stores["validation"]
    log(f"stores ready ({time.perf_counter() - t0:.0f} s)")

    # labels: (level name | truth) -> per-store stats; the label source name per level
    label_docs: dict[str, dict[str, Any]] = {}
    sources: dict[str, str | None] = {TRUTH: None}
    for level in s.levels:
        per = {}
        for st in fit + stores["test"]:
            sources[level.name], per[st.name] = label_set(st, level, s)
        label_docs[level.name] = {"tracker": asdict(level.tracker_config(s.noise_seed)),
                                  "fit": _summarise_labels([r for st in fit for r in per[st.name]]),
                                  "test": _summarise_labels([r for st in stores["test"] for r in per[st.name]]),
                                  "stores": {k: _summarise_labels(v) for k, v in per.items()}}
    label_docs[TRUTH] = {"fit": _summarise_labels([r for st in fit for r in truth_stats(st)])}
    log(f"labels ready ({time.perf_counter() - t0:.0f} s)")

    base = dict(s.train_config)
    feats = _Features(TrainConfig(**base).features)
    runs: dict[str, dict[int, dict[str, Any]]] = {}
    order = [lv.name for lv in s.levels] + [TRUTH]
    for name in order:
        level = next((lv for lv in s.levels if lv.name == name), None)
        runs[name] = {}
        for seed in _seeds(level, recipe, s):
            cfg = TrainConfig(**base, labels="truth" if level is None else "dvir", seed=seed)
            key = _digest({"config": asdict(cfg), "labels": None if level is None else _label_parameters(level, s),
                           "train": [p.name for p in stores["train"]], "val": [p.name for p in stores["validation"]]})
            run_dir = root / "runs" / f"{name}_s{seed}_{key}"
            t1 = time.perf_counter()
            best = train_run(run_dir, cfg, stores["train"], stores["validation"], sources[name], feats)
            hist = json.loads((run_dir / "history.json").read_text())
            val = hist["history"][hist["best_epoch"]]["val"]
            runs[name][seed] = {"run": recipe_display(recipe, run_dir), "best_epoch": hist["best_epoch"],
                                "threshold": val["threshold"], "val_f1": val["f1"], "val_ap": val["ap"],
                                "train_s": sum(h["seconds"] for h in hist["history"]), "best": best}
            log(f"{name} seed {seed}: val F1 {val['f1']:.3f} at {val['threshold']:.2f} "
                f"({time.perf_counter() - t1:.0f} s)")

    test: dict[str, Any] = {}
    for st in stores["test"]:
        seq = split.get(sequence_of[st])
        doc: dict[str, Any] = {"unseen": bool(seq.unseen), "methods": {}, "tests": {}}
        frames: dict[str, dict[str, dict[str, dict[int, float | None]]]] = {}
        for kind in CFAR_KINDS:
            m = score(st, cfar_points(st, kind, root / "points" / st.name / kind), s.delta_m)
            doc["methods"][kind] = {p: _row(m[p]) for p in PROTOCOLS}
            doc.setdefault("frames", {})[kind] = {"-1": {p: {k: [r[k] for r in m[p]["frames"]] for k in METRICS}
                                                         for p in PROTOCOLS}}
            frames[kind] = {p: _per_frame(m[p]) for p in PROTOCOLS}
        for name in order:
            per_seed = {}
            for seed, r in runs[name].items():
                out = root / "points" / st.name / Path(r["run"]).name
                per_seed[seed] = score(st, generator_points(st, r["best"], out), s.delta_m)
            doc.setdefault("frames", {})[name] = {
                str(sd): {p: {m: [r[m] for r in per_seed[sd][p]["frames"]] for m in METRICS} for p in PROTOCOLS}
                for sd in per_seed}
            rows = {p: {k: _mean_std([_row(per_seed[sd][p])[k] for sd in per_seed])
                        for k in _row(next(iter(per_seed.values()))[p])} for p in PROTOCOLS}
            doc["methods"][name] = {p: {**rows[p], "seeds": {str(sd): _row(per_seed[sd][p]) for sd in per_seed}}
                                    for p in PROTOCOLS}
            # per-frame figure of a label set: the mean over its seeds (frames where every seed has one)
            frames[name] = {}
            for p in PROTOCOLS:
                pf = [_per_frame(per_seed[sd][p]) for sd in per_seed]
                frames[name][p] = {m: {i: (float(np.mean([f[m][i] for f in pf]))
                                           if all(f[m].get(i) is not None for f in pf) else None)
                                       for i in pf[0][m]} for m in METRICS}
        # each label set against the CFAR references; each VI level also against the truth labels
        for name in order:
            refs = CFAR_KINDS + (() if name == TRUTH else (TRUTH,))
            doc["tests"][name] = {ref: {p: {m: paired_test(frames[name][p][m], frames[ref][p][m], METRICS[m][1])
                                            for m in METRICS} for p in PROTOCOLS} for ref in refs}
        test[st.name] = doc
        log(f"scored {st.name} ({time.perf_counter() - t0:.0f} s)")

    for name in runs:
        for r in runs[name].values():
            r.pop("best")
    from mmemp.studies.common import code_version

    results = {"study": "label_density", "split": split.name, "small": bool(getattr(recipe, "small", False)),
            "stores": {part: [{"name": p.name, "sequence": sequence_of[p], "frames": _n_frames(p)} for p in v]
                       for part, v in stores.items()},
            "levels": [{"name": lv.name, "tracker": lv.tracker, "seeds": list(_seeds(lv, recipe, s))}
                       for lv in s.levels],
            "truth_seeds": list(s.truth_seeds), "train_config": {k: v for k, v in asdict(TrainConfig(**base)).items()
                                                                  if k not in ("labels", "seed")},
            "label_pose_seed": s.pose_seed, "delta_m": s.delta_m, "labels": label_docs,
            "runs": {n: {str(k): v for k, v in r.items()} for n, r in runs.items()}, "test": test,
            "code_version": code_version(), "wall_s": time.perf_counter() - t0}
    return rejudge(results, metric_table(results))


def _n_frames(store: Path) -> int:
    from simtest.store import open_sequence

    return len(open_sequence(store).complete_frames())


def recipe_display(recipe: Recipe, path: Path) -> str:
    return recipe.display(path) if hasattr(recipe, "display") else path.name


# -- report ------------------------------------------------------------------------------------


def _x_of(results: dict[str, Any], name: str) -> float | None:
    return results["labels"][name]["fit"]["labelled_per_frame"]


def _draw(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    levels = [lv["name"] for lv in results["levels"]]
    xs = [_x_of(results, n) for n in levels]
    fig, axes = plt.subplots(len(PROTOCOLS), len(METRICS), figsize=(4.2 * len(METRICS), 3.6 * len(PROTOCOLS)),
                             squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (store, doc) in enumerate(results["test"].items()):
        c = colours[k % len(colours)]
        tag = store + (" (unseen)" if doc["unseen"] else "")
        for r, p in enumerate(PROTOCOLS):
            for col, (m, (label, _)) in enumerate(METRICS.items()):
                ax = axes[r][col]
                mean = [doc["methods"][n][p][m]["mean"] for n in levels]
                std = [doc["methods"][n][p][m]["std"] or 0.0 for n in levels]
                ok = [i for i, (x, y) in enumerate(zip(xs, mean)) if x is not None and y is not None]
                ax.errorbar([xs[i] for i in ok], [mean[i] for i in ok], yerr=[std[i] for i in ok], fmt="o-",
                            color=c, capsize=3, label=f"VI labels, {tag}")
                for kind, ls in zip(CFAR_KINDS, ("-", "--")):
                    y = doc["methods"][kind][p][m]
                    if y is not None:
                        ax.axhline(y, color=c, ls=ls, lw=1, alpha=0.7, label=f"{kind.upper()}, {tag}")
                t = doc["methods"][TRUTH][p][m]
                if t["mean"] is not None:
                    ax.axhline(t["mean"], color=c, ls=":", lw=1.5, label=f"truth labels, {tag}")
                ax.set_xscale("log")
                ax.xaxis.set_minor_formatter(NullFormatter())
                if k == 0:
                    ax.axvspan(*PUBLIC_VI_POINTS, color="0.85", zorder=0,
                               label="public mmEMP VI clouds (points/frame)")
                ax.set_xlabel("labelled points per frame (train + validation)")
                ax.set_ylabel(label)
                ax.set_title(f"{label}, truth = {p}", fontsize=9)
                ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=6, loc="best")
    fig.suptitle("generator trained on VI labels of increasing density (mean ± std over seeds); "
                 "CFAR at Pfa 1e-4 and truth-label generator as lines", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


RESULTS_FILE = "results.json"


def _label(name: str) -> str:
    return name if name in CFAR_KINDS else f"generator:{name}"


def metric_table(results: dict[str, Any]):
    """The long table of the test figures: drive = test store, one drive-level row (frame -1) per method and seed
    (CFAR seed -1) from ``results["test"]``; columns ``TRUTH:metric``. Per-frame figures, where a run kept them
    (``frames``: method -> seed -> truth -> metric -> per-frame list), replace the drive-level row."""
    from mmemp.stats import long_table

    cols: dict[str, list] = {"drive": [], "frame": [], "seed": [], "method": [],
                             **{f"{p}:{m}": [] for p in PROTOCOLS for m in METRICS}}

    def add(store, frame, seed, method, figs):
        cols["drive"].append(store)
        cols["frame"].append(frame)
        cols["seed"].append(seed)
        cols["method"].append(method)
        for p in PROTOCOLS:
            for m in METRICS:
                cols[f"{p}:{m}"].append(figs[p][m])

    for store, doc in results["test"].items():
        per_frame = doc.get("frames") or {}
        for name, meth in doc["methods"].items():
            seeds = ({-1: {p: meth[p] for p in PROTOCOLS}} if name in CFAR_KINDS else
                     {int(sd): {p: meth[p]["seeds"][sd] for p in PROTOCOLS} for sd in meth[PROTOCOLS[0]]["seeds"]})
            for sd, figs in seeds.items():
                pf = (per_frame.get(name) or {}).get(str(sd))
                if pf:
                    n = len(pf[PROTOCOLS[0]][next(iter(METRICS))])
                    for i in range(n):
                        add(store, i, sd, _label(name), {p: {m: pf[p][m][i] for m in METRICS} for p in PROTOCOLS})
                else:
                    add(store, -1, sd, _label(name), figs)
    return long_table(**cols)


def rejudge(results: dict[str, Any], table) -> dict[str, Any]:
    """Every label set against CA- and OS-CFAR and every VI level against the truth labels, per truth and figure,
    judged at the drive level over the test drives (:func:`mmemp.studies.common.judge_claims`, Holm over the whole
    table); sets ``results["claims"]``."""
    from mmemp.stats import Claim
    from mmemp.studies.common import code_version, judge_claims

    levels = [lv["name"] for lv in results["levels"]]
    plan, claims = [], []
    for name in levels + [TRUTH]:
        for ref in CFAR_KINDS + (() if name == TRUTH else (TRUTH,)):
            for p in PROTOCOLS:
                for m, (_, higher) in METRICS.items():
                    plan.append({"labels": name, "reference": ref, "truth": p, "metric": m})
                    claims.append(Claim(_label(name), _label(ref), f"{p}:{m}", higher,
                                        name=f"{name} labels beat {ref}", spec=".2f"))
    results["claims"] = [{**r, **meta} for meta, r in zip(plan, judge_claims(table, claims))]
    results["stats"] = {"unit": "drive", "seeds": "replicates (mmemp.stats)", "code_version": code_version()}
    return results


def answer(results: dict[str, Any]) -> list[str]:
    """The study's answer from the drive-level verdicts: per truth and reference, the verdict of each density
    level on RPCDL (sparse to dense)."""
    from mmemp.stats import HOLDS, verdict_kind

    levels = [lv["name"] for lv in results["levels"]]
    lines = []
    for p in PROTOCOLS:
        for ref in CFAR_KINDS:
            cs = {c["labels"]: c for c in results["claims"]
                  if (c["reference"], c["truth"], c["metric"]) == (ref, p, "rpcdl_pct")}
            shown = [n for n in levels if n in cs and verdict_kind(cs[n]["verdict"]) == HOLDS]
            lines.append(f"- truth = {p}, against {ref.upper()} (RPCDL): " + "; ".join(
                f"{n} ({fmt(_x_of(results, n), '.0f')}/frame): {cs[n]['verdict']}, {cs[n]['delta']:+.1f} "
                f"[{cs[n]['ci'][0]:+.1f}, {cs[n]['ci'][1]:+.1f}]" for n in levels if n in cs)
                + (f". Lowest density shown to beat it: {fmt(_x_of(results, shown[0]), '.0f')} labelled points/frame."
                   if shown else ". No density is shown to beat it."))
    return lines


def _protocol(results: dict[str, Any], recipe: Recipe) -> list[str]:
    from mmemp.studies.common import protocol_header

    st = results["stores"]
    tc = results["train_config"]
    seqs = {part: [f"{x['sequence']} (first {x['frames']} frames)" for x in st[part]] for part in st}
    unseen = [k for k, d in results["test"].items() if d["unseen"]]
    seeds = "; ".join(f"{lv['name']}: {', '.join(map(str, lv['seeds']))}" for lv in results["levels"])
    extra = [
        ("Data", "each sequence simulated with radar, camera and IMU (`DATA/stores/`)"
                 + (f"; unseen geometry: {', '.join(unseen)}" if unseen else "")),
        ("Labels", "the VI reconstruction (`mmemp.recon`: KLT tracks, static map, ground-plane DVIR of the movable "
                   f"objects, VIO-like pose drift seed {results['label_pose_seed']}) of each sequence at each density "
                   "level below; the density is set by the feature tracker only (the camera texture is the "
                   "simulator's). `truth`: the simulator's cell-truth labels, the bound"),
        ("Operating points, chosen on validation only", "each generator at the threshold of its best validation "
         "cell F1 against its *own* label source (what a deployment without truth can do); CA-/OS-CFAR at the "
         "default false-alarm probability, Pfa 1e-4"),
        ("Training", f"one recipe for every label set: {tc['epochs']} epochs, batch {tc['batch_size']}, features "
                     f"`{tc['features']}`, {'GAN' if tc['adversarial'] else 'focal loss only'}, moving weight 1, "
                     f"{tc['threads'] or 'all'} thread(s); seeds per label set: {seeds}; truth labels: "
                     f"{', '.join(map(str, results['truth_seeds']))} (mean ± sample std over seeds)"),
        ("Truth (both protocols)", "`camera` = corner features lifted with the exact depth image (the paper's "
         f"protocol); `radar` = the exact radar-visible single-bounce cloud; δ = {results['delta_m']:g} m; RPCDL "
         "pooled over frames, Chamfer and modified Hausdorff medians over frames"),
        ("Verdicts", "at the drive level (`mmemp.stats`, docs/metrics.md): each test drive one unit, the seeds "
         "replicates whose spread enters the test; sign-flip over drive means and a t over drive and seed variance, "
         "two-level bootstrap CI, Holm over the table's claims; the per-frame Wilcoxon p of each drive below is the "
         "superseded test, printed for comparison and no evidence (frames of one drive are not independent)"),
        ("Wall clock", "in `timings.json` beside this page (no check compares it)"),
    ]
    return protocol_header(recipe, "Label density: at what density of VI labels does camera supervision beat CFAR?",
                           sequences=seqs, extra=extra)


def write(results: dict[str, Any], recipe: Recipe) -> None:
    """``results.json``, ``label_density.png`` and ``README.md`` into ``recipe.report_dir``."""
    from mmemp.studies.common import write_report_files

    out = Path(recipe.report_dir)
    timings = {k: results.pop(k) for k in ("wall_s",) if k in results}
    write_report_files(out, metric_table(results), timings)
    (out / "results.json").write_text(json.dumps(results, indent=1, allow_nan=False) + "\n")
    _draw(results, out / "label_density.png")
    levels = [lv["name"] for lv in results["levels"]]
    L = results["labels"]
    md = _protocol(results, recipe)
    md += ["## The labels", "",
           "Per density level: the tracker's settings (others at `TrackerConfig`'s defaults), and on the train + "
           "validation frames the reconstructed points, the *labelled* points (those that fall in a cell of the "
           "map), labelled cells, and the cells' precision / recall against the cell truth; then the test "
           "frames' labelled points (labels are not used on test).", "",
           "| level | tracker settings | seeds | points/frame | labelled points/frame | cells/frame | "
           "cell precision | cell recall | test labelled/frame |", "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for lv in results["levels"]:
        f, t = L[lv["name"]]["fit"], L[lv["name"]]["test"]
        knobs = ", ".join(f"{k} {v}" for k, v in lv["tracker"].items()) or "defaults"
        md.append(f"| {lv['name']} | {knobs} | {', '.join(map(str, lv['seeds']))} | "
                  f"{fmt(f['points_per_frame'], '.0f')} | {fmt(f['labelled_per_frame'], '.0f')} | "
                  f"{fmt(f['cells_per_frame'], '.0f')} | "
                  f"{fmt(f['precision'], '.2f')} | {fmt(f['recall'], '.2f')} | "
                  f"{fmt(t['labelled_per_frame'], '.0f')} |")
    f = L[TRUTH]["fit"]
    md += [f"| truth | cell truth | {', '.join(map(str, results['truth_seeds']))} | - | - | "
           f"{fmt(f['cells_per_frame'], '.0f')} | 1.00 | 1.00 | - |", ""]
    md += ["## Training (validation cells against each run's own labels)", "",
           "| labels | seed | best epoch | threshold | val F1 | val AP | train s |",
           "|---|---:|---:|---:|---:|---:|---:|"]
    for name, rs in results["runs"].items():
        for seed, r in rs.items():
            md.append(f"| {name} | {seed} | {r['best_epoch']} | {r['threshold']:.2f} | {r['val_f1']:.3f} | "
                      f"{r['val_ap']:.3f} | {r['train_s']:.0f} |")
    md += ["", "## Test: generator vs CFAR, both protocols", "",
           "![label density](label_density.png)", ""]
    for store, doc in results["test"].items():
        md += [f"### {store}{' (unseen geometry)' if doc['unseen'] else ''}", "",
               "| method | labelled pts/frame | points/frame | clutter/frame (radar) | RPCDL % (camera) | "
               "Chamfer m (camera) | MHD m (camera) | RPCDL % (radar) | Chamfer m (radar) | MHD m (radar) |",
               "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for kind in CFAR_KINDS:
            c, r = doc["methods"][kind]["camera"], doc["methods"][kind]["radar"]
            md.append(f"| {kind.upper()}, Pfa 1e-4 | - | {fmt(r['points_per_frame'], '.0f')} | "
                      f"{fmt(r['clutter_per_frame'], '.0f')} | "
                      + " | ".join(fmt(x[m], ".1f" if m == "rpcdl_pct" else ".2f") for x in (c, r) for m in METRICS)
                      + " |")
        for name in levels + [TRUTH]:
            c, r = doc["methods"][name]["camera"], doc["methods"][name]["radar"]
            x = _x_of(results, name) if name != TRUTH else None
            md.append(f"| generator, {name} labels ({c['rpcdl_pct']['n']} seeds) | {fmt(x, '.0f')} | "
                      f"{fmt_mean_std(r['points_per_frame'], '.0f')} | {fmt_mean_std(r['clutter_per_frame'], '.0f')} | "
                      + " | ".join(fmt_mean_std(y[m], ".1f" if m == "rpcdl_pct" else ".2f") for y in (c, r)
                                   for m in METRICS)
                      + " |")
        md += ["", "Superseded per-frame Wilcoxon against CA-CFAR on this drive alone (median difference generator − "
               "CFAR; frames better / worse; p): frames are not independent, so these p are no evidence; the "
               "verdicts are in the answer below.", "",
               "| labels | truth | " + " | ".join(lab for lab, _ in METRICS.values()) + " |",
               "|---|---|" + "---|" * len(METRICS)]
        for name in levels + [TRUTH]:
            for p in PROTOCOLS:
                cells = []
                for m in METRICS:
                    t = doc["tests"][name]["ca-cfar"][p][m]
                    mark = ""
                    cells.append(f"{fmt(t['median_diff'], '+.2f')} ({t['frames_better']}/{t['frames_worse']}; "
                                 f"p {fmt(t['p'], '.2g')}){mark}")
                md.append(f"| {name} | {p} | " + " | ".join(cells) + " |")
        md.append("")
    md += ["## VI labels against truth labels, and the trend with density", "",
           "Per test drive and protocol: each figure's seed mean at each density level (sparse to dense) and, "
           "in brackets, the paired per-frame test of that level against the generator trained on truth "
           "labels (median difference VI − truth; p).", ""]
    for store, doc in results["test"].items():
        md += [f"{store}:", "", "| truth | figure | " + " | ".join(f"{n} ({fmt(_x_of(results, n), '.0f')})"
                                                                for n in levels) + " | truth labels |",
               "|---|---|" + "---|" * (len(levels) + 1)]
        for p in PROTOCOLS:
            for m, (label, _) in METRICS.items():
                spec = ".1f" if m == "rpcdl_pct" else ".2f"
                cells = []
                for n in levels:
                    t = doc["tests"][n][TRUTH][p][m]
                    cells.append(f"{fmt(doc['methods'][n][p][m]['mean'], spec)} ({fmt(t['median_diff'], '+.2f')}; "
                                 f"p {fmt(t['p'], '.2g')})")
                md.append(f"| {p} | {label} | " + " | ".join(cells) + f" | "
                          f"{fmt_mean_std(doc['methods'][TRUTH][p][m], spec)} |")
        md.append("")
    n_drives = {c["n_drives"] for c in results["claims"]}
    md += ["## The answer (generated from the drive-level verdicts)", "",
           f"Per truth and reference, each density level's verdict on RPCDL, the difference generator − CFAR and "
           f"its two-level 95 % CI, over {'/'.join(map(str, sorted(n_drives)))} test drives, Holm over the "
           f"{len(results['claims'])} claims of `results.json` (`claims`). Read it with the tables: at these fixed "
           "operating points a generator may emit more points, and more clutter, than CFAR (so part of an RPCDL "
           "gain is bought with points; the distances charge for the clutter).", ""]
    md += answer(results)
    md += ["", "Every figure is in `results.json`; per-frame figures in `DATA/points/STORE/*/metrics*.json`.", ""]
    (out / "README.md").write_text("\n".join(md))
