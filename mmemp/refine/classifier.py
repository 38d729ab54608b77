"""A learned ghost classifier over the refinement's per-point evidence (the ``LEARNED`` rule).

Not in the paper: the testbed's exact multipath labels make it possible to *learn* how the
evidence of Algorithm 1 (neighbour counts in the aligned frames, the count a real static point
would have) and of Doppler consistency (:func:`~mmemp.refine.stability.doppler_consistency`)
combine, instead of thresholding one of them. Gradient-boosted trees (scikit-learn's
``HistGradientBoostingClassifier``: the standard tool for a few dozen tabular features, fast on a
CPU) are fitted on training sequences with the exact labels, and scored on held-out sequences.

Feature configuration
---------------------
The evidence is computed the way the refinement computes it at test time, with the same frame
transforms (by default the radar scene-flow network's), so the classifier learns the errors of
that alignment too (a retrained flow network calls for a retrained classifier). Everything that
changes the features (:class:`FeatureConfig`: the feature list, F, d0, the reading of Delta t,
whether the current frame counts, the object source, the jitter and Doppler figures, the
transform source) is stored in the model file, and the refinement computes the features *from
it*: ``mmemp refine`` takes these settings from the model, refuses an explicit setting that
contradicts it, and :meth:`GhostClassifier.predict` refuses features computed otherwise.

The default feature set for new training is :attr:`FeatureSet.POSITION_FREE`: without the
absolute range, azimuth and elevation, so that the classifier cannot learn *where* ghosts fall in
the training streets. ``--features all`` keeps them (the shipped model was trained so).

Operating point
---------------
:attr:`GhostClassifier.threshold` marks at most ``max_real_lost`` (5 %) of the real points:

* with validation stores (``--validation``, sequences not trained on): the probability above
  which 5 % of the validation real points, *pooled* over the validation sequences, score
  (method ``validation-pooled``); the per-sequence real-point losses at that threshold are
  recorded next to it;
* otherwise (fallback) on out-of-fold predictions (sequences held out in turn): for each training
  sequence the probability above which 5 % of its real points score, and the median of those
  (method ``out-of-fold-median``; pooled, it was dominated by the sequences whose real points
  score high);
* with one training sequence and no validation: on the training points themselves
  (``training-points``, a last resort the model file says it is).

Model file
----------
A skops archive (no pickle): ``{"format", "format_version", "model", "meta_json"}`` with the
fitted estimator and JSON metadata (feature configuration, threshold and its method, training
stores, their radar presets, scikit-learn version). Loading accepts only the types of
:data:`TRUSTED_TYPES`; anything else is refused before an object is built.

Train: ``python -m mmemp.refine.classifier STORE... [--validation STORE...] [--features
position-free|all] [-o PATH]``, or from a campaign's dataset index: ``python -m
mmemp.refine.classifier --index DIR/index.json [--split train]`` (validation: the index's
``validation`` stores unless ``--validation`` names others).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import weakref
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from mmemp.errors import MmempError
from mmemp.refine.features import FEATURES, POSITION_FEATURES, FeatureSet, point_features

__all__ = ["DEFAULT_WEIGHTS", "FEATURES", "FORMAT", "POSITION_FEATURES", "BinnedForest", "FeatureConfig", "FeatureSet",
           "GhostClassifier", "TRUSTED_TYPES", "bin_features", "collect_training_set", "point_features",
           "threshold_at_real_loss", "train_classifier"]

DEFAULT_WEIGHTS = Path(__file__).parent / "weights" / "ghost_classifier.skops"
FORMAT = "mmemp-ghost-classifier"
FORMAT_VERSION = 1

#: the only types a model file may hold beyond skops' own safe defaults (builtins, numpy arrays and
#: dtypes); the list of ``skops.io.get_untrusted_types`` on a saved model: the estimator is already
#: on skops' default list, its fitted trees are not
TRUSTED_TYPES = (
    "sklearn.ensemble._hist_gradient_boosting.gradient_boosting.HistGradientBoostingClassifier",
    "sklearn.ensemble._hist_gradient_boosting.predictor.TreePredictor",
)

RETRAIN = "retrain it with `python -m mmemp.refine.classifier STORE...`"


@dataclass(frozen=True)
class FeatureConfig:
    """Everything that changes a classifier's features; stored in the model file.

    Attributes:
        features: names (a subset of :data:`FEATURES`, in that order) the model reads.
        frames, d0_m, time_span, include_current: Algorithm 1's F, d0 [m], reading of Delta t and
            whether the current frame's points count as neighbours (:class:`StabilityConfig`).
        objects: per-object neighbourhoods (``none``, ``recon``, ``oracle``).
        naive_radius_m: fixed-radius count radius [m].
        angle_sigma_rad, range_sigma_m: point jitter of the expected counts and the Doppler sigma.
        doppler_sigma_mps: radial-velocity error [m/s]; doppler_k: z above which a point is
            inconsistent (its support count).
        transforms: frame alignment the evidence was computed with (flow, pseudo-gt, truth, icp, doppler).
    """

    features: tuple[str, ...] = FeatureSet.POSITION_FREE.names
    frames: int = 5
    d0_m: float = 0.5
    time_span: str = "span"
    include_current: bool = False
    objects: str = "none"
    naive_radius_m: float = 0.5
    angle_sigma_rad: float = 0.05
    range_sigma_m: float = 0.1
    doppler_sigma_mps: float = 0.2
    doppler_k: float = 4.0
    transforms: str = "flow"

    def __post_init__(self) -> None:
        from mmemp.refine.evaluate import ObjectSource, TransformSource
        from mmemp.refine.stability import StabilityConfig

        object.__setattr__(self, "features", tuple(self.features))
        unknown = [f for f in self.features if f not in FEATURES]
        if unknown or not self.features or len(set(self.features)) != len(self.features):
            raise ValueError(f"features must be distinct names of {FEATURES}, got {list(self.features)}")
        StabilityConfig(frames=self.frames, d0_m=self.d0_m, time_span=self.time_span,
                        include_current=self.include_current)  # its own checks
        ObjectSource(self.objects)
        TransformSource(self.transforms)

    def stability(self):
        """The :class:`~mmemp.refine.stability.StabilityConfig` of the features."""
        from mmemp.refine.stability import StabilityConfig, TimeSpan

        return StabilityConfig(frames=self.frames, d0_m=self.d0_m, time_span=TimeSpan(self.time_span),
                               include_current=self.include_current)

    def refine_config(self, rule=None, threshold: float = 0.5):
        """A :class:`~mmemp.refine.evaluate.RefineConfig` computing exactly these features (rule default LEARNED)."""
        from mmemp.refine.evaluate import ObjectSource, RefineConfig
        from mmemp.refine.stability import Rule

        return RefineConfig(stability=self.stability(), rule=Rule.LEARNED if rule is None else Rule(rule),
                            threshold=float(threshold), objects=ObjectSource(self.objects),
                            naive_radius_m=self.naive_radius_m, angle_sigma_rad=self.angle_sigma_rad,
                            range_sigma_m=self.range_sigma_m, doppler_sigma_mps=self.doppler_sigma_mps,
                            doppler_k=self.doppler_k)

    def conflicts(self, config) -> list[str]:
        """``name: given vs model`` of every feature setting in which a RefineConfig differs from this."""
        s = config.stability
        given = {"frames": s.frames, "d0_m": s.d0_m, "time_span": s.time_span.value,
                 "include_current": s.include_current, "objects": config.objects.value,
                 "naive_radius_m": config.naive_radius_m, "angle_sigma_rad": config.angle_sigma_rad,
                 "range_sigma_m": config.range_sigma_m, "doppler_sigma_mps": config.doppler_sigma_mps,
                 "doppler_k": config.doppler_k}
        return [f"{k} {v!r} (model: {getattr(self, k)!r})" for k, v in given.items() if v != getattr(self, k)]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["features"] = list(self.features)
        return d

    @classmethod
    def from_dict(cls, d: Any) -> FeatureConfig:
        """Strict: every field present, of its type, nothing else (ValueError naming the key)."""
        if not isinstance(d, dict):
            raise ValueError("feature_config is not a table")
        names = {f.name: f for f in fields(cls)}
        extra, missing = sorted(set(d) - set(names)), sorted(set(names) - set(d))
        if extra or missing:
            raise ValueError(f"feature_config: unknown keys {extra}, missing keys {missing}")
        kinds = {"features": list, "frames": int, "time_span": str, "include_current": bool, "objects": str,
                 "transforms": str}
        for k, v in d.items():
            want = kinds.get(k, float)
            ok = isinstance(v, want) and not (want is int and isinstance(v, bool)) if want is not float else (
                isinstance(v, (int, float)) and not isinstance(v, bool))
            if not ok:
                raise ValueError(f"[feature_config.{k}] expected {want.__name__}, got {v!r}")
        if not all(isinstance(f, str) for f in d["features"]):
            raise ValueError(f"[feature_config.features] expected names, got {d['features']!r}")
        return cls(**d)


def ghost_probability(model, X: np.ndarray) -> np.ndarray:
    """[N] ``model.predict_proba(X)[:, 1]``, the same numbers, faster on a frame's points.

    The trees are walked on the binned features, the path scikit-learn itself takes on its training
    data (its ``_in_fit`` branch): a tree's raw threshold is the upper edge of its bin, so
    ``x <= threshold`` exactly when ``bin(x) <= bin threshold``. The binning is scikit-learn's
    binary search as one ``searchsorted`` per feature, and the walk is :class:`BinnedForest`'s
    table look-up over all trees at once (scikit-learn's own walk, one call per tree, cost 11 ms
    of CPU time on 2 000 points through 100 trees); the raw score adds the trees' leaf values in
    scikit-learn's order, so the probabilities are the same bits. :mod:`tests.test_speed_paths`
    and :mod:`tests.test_refine` check the equality against ``predict_proba``; the private
    scikit-learn names used are those of the pinned release, which :meth:`GhostClassifier.load`
    requires. Categorical features, or trees of more than 64 leaves, take scikit-learn's path.
    """
    if getattr(model, "_preprocessor", None) is not None or getattr(model, "is_categorical_", None) is not None:
        from mmemp.refine.stability import one_thread

        with one_thread():
            return model.predict_proba(X)[:, 1]  # categorical features: scikit-learn's own path
    forest = BinnedForest.of(model)
    Xp = model._preprocess_X(X, reset=False)
    if forest is None:
        from mmemp.refine.stability import one_thread

        with one_thread():
            return model.predict_proba(X)[:, 1]
    return model._loss.predict_proba(forest.raw(bin_features(model._bin_mapper, Xp)))[:, 1]


def bin_features(binner, X: np.ndarray) -> np.ndarray:
    """[N, F] uint8 bins of [N, F] float64 ``X``: ``binner.transform(X)`` of a numeric-only
    ``_BinMapper``, as numpy.

    scikit-learn's bin of ``x`` is the smallest ``i`` with ``x <= thresholds[i]`` (its binary
    search, ``len(thresholds)`` above them all), i.e. ``searchsorted(thresholds, x, 'left')``;
    NaN goes to the missing-values bin.
    """
    out = np.empty(X.shape, dtype=np.uint8, order="F")
    for f, thr in enumerate(binner.bin_thresholds_):
        col = X[:, f]
        b = np.searchsorted(thr, col, side="left")
        b[np.isnan(col)] = binner.missing_values_bin_idx_
        out[:, f] = b
    return out


def _number_leaves(nodes) -> tuple[list[float], dict[int, int]]:
    """Leaves of one tree's node array numbered from the left: (their values in that order,
    {split node: bit mask of the leaves of its left subtree})."""
    values: list[float] = []
    left_of: dict[int, int] = {}

    def under(i: int) -> int:  # mask of the leaves under node i, numbering them as they are met
        if nodes["is_leaf"][i]:
            values.append(float(nodes["value"][i]))
            return 1 << (len(values) - 1)
        left_of[i] = under(int(nodes["left"][i]))
        return left_of[i] | under(int(nodes["right"][i]))

    under(0)
    return values, left_of


class BinnedForest:
    """All trees of a fitted ``HistGradientBoostingClassifier`` as look-up tables on binned features.

    The evaluation is QuickScorer's (Lucchese et al., SIGIR 2015): number each tree's leaves from
    left to right and give every split node the bit mask of the leaves in its left subtree. A point
    that fails a node's test (goes right) cannot reach those leaves, and its exit leaf is the
    leftmost leaf that no failed node of the tree rules out (every leaf left of it is in the left
    subtree of a node on its path that went right; no failed node has it on its left). Since a
    feature takes at most 256 bin values, the AND over the nodes of feature ``f`` that a bin ``b``
    fails is a table ``masks[f, b, tree]`` made once; a point's exit leaves are the AND over its
    features of one row each, for all trees at once. The tests are scikit-learn's on binned data:
    the missing-values bin goes left where the node says so, any other bin ``b`` goes left when
    ``b <= bin_threshold``.

    Attributes:
        masks: [n_features, 256, n_trees] uint32 or uint64 leaf masks (features no tree splits on left out).
        features: [n_used] the feature of each table row of ``masks``.
        values: [n_trees, max_leaves] float64 leaf values in left-to-right order.
        n_classes: trees per iteration K; tree ``t`` adds to raw score ``t % K``.
        baseline: [K] the model's baseline raw score.
    """

    #: model -> (its predictors when the tables were made, the tables or None)
    _cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    def __init__(self, model) -> None:
        predictors = [p for iteration in model._predictors for p in iteration]
        self.n_classes = int(model.n_trees_per_iteration_)
        self.baseline = np.asarray(model._baseline_prediction, dtype=np.float64).reshape(-1)
        missing = int(model._bin_mapper.missing_values_bin_idx_)
        n_leaves = max(int(p.nodes["is_leaf"].sum()) for p in predictors)
        dtype = np.uint32 if n_leaves <= 32 else np.uint64
        n_features = int(model.n_features_in_)
        masks = np.full((n_features, 256, len(predictors)), np.iinfo(dtype).max, dtype=dtype)
        values = np.zeros((len(predictors), n_leaves))
        used = np.zeros(n_features, dtype=bool)
        for t, pred in enumerate(predictors):
            nodes = pred.nodes
            leaf_values, left_of = _number_leaves(nodes)
            values[t, : len(leaf_values)] = leaf_values
            for i, left in left_of.items():
                node = nodes[i]
                f = int(node["feature_idx"])
                fails = np.arange(256) > int(node["bin_threshold"])
                fails[missing] = not node["missing_go_to_left"]
                masks[f, fails, t] &= dtype(~left & int(np.iinfo(dtype).max))
                used[f] = True
        self.features = np.flatnonzero(used)
        self.masks = np.ascontiguousarray(masks[self.features])
        self.values = values

    @classmethod
    def of(cls, model) -> BinnedForest | None:
        """The tables of ``model`` (made once per fitted model), None when its trees do not fit them
        (more than 64 leaves, categorical splits, more than 256 bins)."""
        cached = cls._cache.get(model)
        if cached is not None and cached[0] is model._predictors:
            return cached[1]
        nodes = [p for iteration in model._predictors for p in iteration]
        ok = (max(int(p.nodes["is_leaf"].sum()) for p in nodes) <= 64
              and not any(p.nodes["is_categorical"].any() for p in nodes)
              and int(model._bin_mapper.missing_values_bin_idx_) < 256)
        forest = cls(model) if ok else None
        cls._cache[model] = (model._predictors, forest)
        return forest

    def leaves(self, binned: np.ndarray) -> np.ndarray:
        """[n_trees, N] exit leaf of every point in every tree (left-to-right numbering), from
        [N, n_features] uint8 bins."""
        binned = np.asarray(binned)
        n_trees = self.values.shape[0]
        if len(self.features) == 0:  # stumps only
            return np.zeros((n_trees, len(binned)), dtype=np.intp)
        alive = self.masks[0][binned[:, self.features[0]]]
        for row, f in enumerate(self.features[1:], start=1):
            alive &= self.masks[row][binned[:, f]]
        lowest = alive & (~alive + alive.dtype.type(1))  # the leftmost leaf left: the lowest set bit
        # a power of two converts exactly; its float exponent is the bit's index
        if alive.dtype == np.uint32:
            index = (lowest.T.astype(np.float32).view(np.int32) >> 23) - 127
        else:
            index = (lowest.T.astype(np.float64).view(np.int64) >> 52) - 1023
        return index.astype(np.intp)

    def raw(self, binned: np.ndarray) -> np.ndarray:
        """[N, K] raw scores: the baseline plus every tree's leaf value, added in scikit-learn's order
        (iteration by iteration), so the sums are its bits."""
        n_trees, width = self.values.shape
        leaf = self.leaves(binned)
        v = self.values.ravel()[leaf + width * np.arange(n_trees)[:, None]]  # [n_trees, N]
        out = np.empty((len(binned), self.n_classes))
        for k in range(self.n_classes):
            acc = np.full(len(binned), self.baseline[k])
            for row in v[k :: self.n_classes]:
                acc += row  # one tree at a time, as scikit-learn's `raw += predict(X)`
            out[:, k] = acc
        return out


class GhostClassifier:
    """Ghost probability of each point from :func:`point_features`, with its feature configuration.

    Attributes:
        model: the fitted scikit-learn estimator.
        threshold: operating point on the ghost probability.
        config: the :class:`FeatureConfig` the model was trained with.
        info: training record (stores, threshold method and figures, versions).
    """

    def __init__(self, model, threshold: float, config: FeatureConfig, info: dict | None = None):
        self.model = model
        self.threshold = float(threshold)
        self.config = config
        self.info = info or {}
        self._columns = np.array([FEATURES.index(f) for f in config.features])

    def check_config(self, config) -> None:
        """Raise MmempError when a RefineConfig computes other features than the model's."""
        bad = self.config.conflicts(config)
        if bad:
            raise MmempError(f"ghost classifier: features computed with {', '.join(bad)}; use the model's "
                             f"settings (leave them out) or {RETRAIN}")

    def predict(self, X: np.ndarray, config=None) -> np.ndarray:
        """[N] ghost probability from the full [N, len(FEATURES)] evidence of :func:`point_features`.

        ``config``: the RefineConfig the evidence was computed with; refused when it differs from the
        model's feature configuration.
        """
        if config is not None:
            self.check_config(config)
        X = np.asarray(X, np.float32)
        if X.ndim != 2 or X.shape[1] != len(FEATURES):
            raise ValueError(f"expected [N, {len(FEATURES)}] features, got {X.shape}")
        if len(X) == 0:
            return np.zeros(0)
        return ghost_probability(self.model, X[:, self._columns])

    def meta(self) -> dict[str, Any]:
        import sklearn

        return {"feature_config": self.config.to_dict(), "threshold": self.threshold, "sklearn": sklearn.__version__,
                "info": self.info}

    def save(self, path: str | Path) -> Path:
        """Write a skops archive (atomically)."""
        import zipfile

        import skops.io as sio

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = {"format": FORMAT, "format_version": FORMAT_VERSION, "model": self.model,
               "meta_json": json.dumps(self.meta(), allow_nan=False)}
        tmp = path.with_name(path.name + ".tmp")
        sio.dump(doc, tmp, compression=zipfile.ZIP_DEFLATED, compresslevel=9)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path = DEFAULT_WEIGHTS) -> GhostClassifier:
        """Load a saved classifier without running code from the file.

        Raises:
            MmempError: no file, not a skops archive, types outside :data:`TRUSTED_TYPES`, missing or
                malformed metadata, another scikit-learn release.
        """
        import sklearn
        import skops.io as sio

        path = Path(path)
        if not path.is_file():
            raise MmempError(f"{path}: no ghost classifier; {RETRAIN}")
        try:
            untrusted = sio.get_untrusted_types(file=path)
        except Exception as exc:  # zipfile, json and skops raise many types for a foreign file
            raise MmempError(f"{path}: not a skops ghost-classifier archive ({type(exc).__name__}); "
                             f"{RETRAIN}") from None
        refused = sorted(set(untrusted) - set(TRUSTED_TYPES))
        if refused:
            raise MmempError(f"{path}: holds types that are not trusted ({', '.join(refused)}); use a classifier "
                             f"made by this code or {RETRAIN}")
        try:
            doc = sio.load(path, trusted=list(TRUSTED_TYPES))
        except Exception as exc:
            raise MmempError(f"{path}: unreadable ghost-classifier archive ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0] if str(exc) else ''}); {RETRAIN}") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise MmempError(f"{path}: not a {FORMAT} file; {RETRAIN}")
        if doc.get("format_version") != FORMAT_VERSION:
            raise MmempError(f"{path}: format version {doc.get('format_version')!r}, this code reads "
                             f"{FORMAT_VERSION}; {RETRAIN}")
        from sklearn.ensemble import HistGradientBoostingClassifier

        model = doc.get("model")
        if not isinstance(model, HistGradientBoostingClassifier):
            raise MmempError(f"{path}: [model] missing or not a HistGradientBoostingClassifier; {RETRAIN}")
        try:
            meta = json.loads(doc["meta_json"])
            if not isinstance(meta, dict):
                raise ValueError("meta_json is not a table")
            config = FeatureConfig.from_dict(meta["feature_config"])
            threshold = meta["threshold"]
            if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not 0 <= threshold <= 1:
                raise ValueError(f"[threshold] expected a probability, got {threshold!r}")
            info = meta.get("info", {})
            if not isinstance(info, dict):
                raise ValueError("[info] is not a table")
            version = str(meta["sklearn"])
        except (KeyError, TypeError, ValueError) as exc:
            what = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc).splitlines()[0]
            raise MmempError(f"{path}: malformed metadata ({what}); {RETRAIN}") from None
        if version.split(".")[:2] != sklearn.__version__.split(".")[:2]:
            raise MmempError(f"{path}: saved with scikit-learn {version}, this is {sklearn.__version__}; "
                             f"install the pinned version (pip install -e .) or {RETRAIN}")
        n_in = getattr(model, "n_features_in_", None)
        if n_in != len(config.features):
            raise MmempError(f"{path}: the model reads {n_in} features, its metadata lists "
                             f"{len(config.features)}; {RETRAIN}")
        return cls(model, threshold, config, info)


def _estimator(seed: int, trees: int = 300):
    from sklearn.ensemble import HistGradientBoostingClassifier

    return HistGradientBoostingClassifier(max_iter=trees, learning_rate=0.05, max_leaf_nodes=31, l2_regularization=1.0,
                                          random_state=seed)


def threshold_at_real_loss(prob: np.ndarray, is_ghost: np.ndarray, max_real_lost: float = 0.05) -> float:
    """The smallest probability threshold that marks (``prob > threshold``) at most ``max_real_lost`` of the real
    points."""
    real = np.sort(np.asarray(prob, float)[~np.asarray(is_ghost, bool)])
    if len(real) == 0:
        return 0.5
    return float(np.quantile(real, 1.0 - max_real_lost, method="higher"))


def _rates(prob: np.ndarray, y: np.ndarray, thr: float) -> dict[str, float]:
    m = prob > thr
    return {"recall": float((m & y).sum() / max(y.sum(), 1)), "real_lost": float((m & ~y).sum() / max((~y).sum(), 1))}


def train_classifier(X: np.ndarray, y: np.ndarray, groups: np.ndarray, *, config: FeatureConfig | None = None,
                     seed: int = 0, max_real_lost: float = 0.05,
                     validation: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                     threads: int | None = 1, trees: int = 300) -> GhostClassifier:
    """Fit on all training points; the threshold on validation points, else out of fold (module doc).

    Args:
        X: [P, len(FEATURES)] evidence of :func:`point_features`; y: [P] bool ghost labels; groups: [P]
            sequence of each point.
        config: the feature configuration X was computed with (default :class:`FeatureConfig`); the
            model learns from ``config.features``.
        validation: (X, y, groups) of validation sequences, not trained on, for the threshold.
        threads: OpenMP threads of the fits (None: all cores). One by default: on a shared 2-core
            machine two threads spinning against other work made a small fit 25x slower.
        trees: boosting iterations at most (prediction time grows with them).
    """
    import contextlib

    import sklearn.ensemble  # noqa: F401 (its OpenMP runtime loaded before the limit looks for it)

    from mmemp.refine.stability import one_thread

    with one_thread(threads) if threads else contextlib.nullcontext():
        return _train(X, y, groups, config, seed, max_real_lost, validation, trees)


def _train(X, y, groups, config, seed, max_real_lost, validation, trees=300) -> GhostClassifier:
    config = config or FeatureConfig()
    cols = [FEATURES.index(f) for f in config.features]
    X, y, groups = np.asarray(X, np.float32), np.asarray(y, bool), np.asarray(groups)
    if X.ndim != 2 or X.shape[1] != len(FEATURES):
        raise ValueError(f"expected [P, {len(FEATURES)}] features, got {X.shape}")
    Xs = X[:, cols]
    n_groups = len(np.unique(groups))
    info: dict[str, Any] = {"n_points": int(len(y)), "ghost_fraction": float(y.mean()) if len(y) else 0.0,
                            "sequences": int(n_groups), "seed": seed, "max_real_lost": max_real_lost,
                            "max_trees": trees}
    model = _estimator(seed, trees).fit(Xs, y)
    if validation is not None:
        Xv, yv, gv = np.asarray(validation[0], np.float32), np.asarray(validation[1], bool), np.asarray(validation[2])
        pv = model.predict_proba(Xv[:, cols])[:, 1]
        thr = threshold_at_real_loss(pv, yv, max_real_lost)
        info["threshold_method"] = "validation-pooled"
        info["validation"] = {"threshold": thr, "n_points": int(len(yv)), **_rates(pv, yv, thr),
                              "per_sequence": {str(g): _rates(pv[gv == g], yv[gv == g], thr) for g in np.unique(gv)}}
    elif n_groups >= 2:
        from sklearn.model_selection import GroupKFold, cross_val_predict

        oof = cross_val_predict(_estimator(seed, trees), Xs, y, groups=groups, cv=GroupKFold(min(n_groups, 5)),
                                method="predict_proba")[:, 1]
        per_group = {str(g): threshold_at_real_loss(oof[groups == g], y[groups == g], max_real_lost)
                     for g in np.unique(groups)}
        thr = float(np.median(list(per_group.values())))
        info["threshold_method"] = "out-of-fold-median"
        info["out_of_fold"] = {"threshold": thr, "per_sequence_thresholds": per_group, **_rates(oof, y, thr)}
    else:
        thr = threshold_at_real_loss(model.predict_proba(Xs)[:, 1], y, max_real_lost)
        info["threshold_method"] = "training-points"
        info["threshold_note"] = "one sequence, no validation: threshold chosen on the training points themselves"
    return GhostClassifier(model, thr, config, info)


def collect_training_set(stores, config: FeatureConfig, points=("ca-cfar", "os-cfar"), *, seed: int = 0,
                         progress: bool = True, keep_noise: bool = False
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, str]]:
    """The evidence of every checked frame of ``stores``, computed as ``mmemp refine`` computes it.

    Args:
        stores: sequence stores with exact labels.
        config: the feature configuration (its transform source aligns the frames).
        points: points directories DATA/points/NAME (ca-cfar / os-cfar are made when absent).
        seed: seed of the VI drift draw (pseudo-gt transforms).
        keep_noise: keep the noise detections (labelled not-ghost) instead of leaving them out.

    Returns:
        (X [P, len(FEATURES)], y [P] ghost, groups [P] store position, {store: radar preset}) over the real and
        ghost points (noise detections, neither, are left out).
    """
    from mmemp.refine.evaluate import collect_counts, sequence_alignment
    from mmemp.refine.sequence import load_sequence

    rcfg = config.refine_config("expected")  # the rule only decides marks, which training does not use
    Xs, ys, gs, presets = [], [], [], {}
    for g, d in enumerate(stores):
        for name in points:
            seq = (load_sequence(d, cfar=name) if name in ("ca-cfar", "os-cfar")
                   else load_sequence(d, Path(d) / "points" / name))
            if not seq.clouds[0].labelled:
                raise MmempError(f"{seq.points_dir}: points without multipath labels cannot train the classifier")
            presets[Path(d).name] = str(getattr(getattr(seq.reader, "preset", None), "name", "unknown"))
            T_rel, cov = sequence_alignment(seq, config.transforms, seed)
            c = collect_counts(seq, T_rel, rcfg, T_rel_cov=cov)
            # ghost (multipath, not noise) against real; noise detections are neither and are left out
            keep = np.ones(len(c.is_ghost), bool) if c.is_noise is None or keep_noise else ~c.is_noise
            Xs.append(c.features.reshape(-1, len(FEATURES))[keep])
            ys.append(c.is_ghost[keep])
            gs.append(np.full(int(keep.sum()), g))  # one group per sequence: its clouds are held out together
            if progress:
                print(f"{Path(d).name}/{name}: {len(c.is_ghost)} points, {c.is_ghost.mean():.1%} ghosts",
                      file=sys.stderr)
    return np.concatenate(Xs), np.concatenate(ys), np.concatenate(gs), presets


def index_stores(index: str | Path, split: str, *, required: bool = True) -> list[Path]:
    """The finished stores of one split of a campaign's dataset index (:func:`simtest.campaign.index.stores`),
    in index order; with ``required``, MmempError when the split has none."""
    from simtest.campaign.index import stores

    out = stores(index, split)
    if required and not out:
        raise MmempError(f"{index}: [split] no finished store in split '{split}'; run the campaign "
                         "(`simtest campaign ... --resume`) or choose another --split")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mmemp.refine.classifier",
                                 description="Train the ghost classifier on sequence stores with exact labels.")
    ap.add_argument("data", nargs="*", help="training sequence stores (radar + IMU)")
    ap.add_argument("--index", metavar="DIR/index.json",
                    help="a campaign's dataset index: train on its --split stores (beside any given as DATA) and, "
                         "without --validation, validate on its 'validation' stores")
    ap.add_argument("--split", default="train", metavar="NAME", help="with --index: the split trained on (train)")
    ap.add_argument("--validation", nargs="+", default=[], metavar="STORE",
                    help="validation stores (not trained on): the threshold marks at most 5 %% of their real "
                         "points, pooled (default: out of fold over the training stores)")
    ap.add_argument("--features", choices=[f.value for f in FeatureSet], default=FeatureSet.POSITION_FREE.value,
                    help="position-free (default: no absolute range / azimuth / elevation) or all")
    ap.add_argument("--transforms", choices=("flow", "pseudo-gt", "truth", "icp", "doppler"), default="flow",
                    help="frame alignment used for the evidence (default flow, as at test time)")
    ap.add_argument("--points", nargs="+", default=["ca-cfar", "os-cfar"], metavar="NAME",
                    help="points directories DATA/points/NAME to learn from (ca-cfar / os-cfar baselines are made "
                         "when absent; default both)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1,
                    help="OpenMP threads of the fits (default 1; 0: all cores, for an otherwise idle machine)")
    ap.add_argument("-o", "--output", default=str(DEFAULT_WEIGHTS))
    args = ap.parse_args(argv)
    if args.index is not None:
        args.data = list(args.data) + [str(p) for p in index_stores(args.index, args.split)]
        if not args.validation and args.split != "validation":
            args.validation = [str(p) for p in index_stores(args.index, "validation", required=False)]
    elif args.split != "train":
        raise MmempError("--split goes with --index (the index's split to train on)")
    if not args.data:
        raise MmempError("no training stores: give STORE... or --index DIR/index.json")

    overlap = sorted({Path(d).resolve() for d in args.data} & {Path(d).resolve() for d in args.validation})
    if overlap:
        raise MmempError(f"{overlap[0]}: both a training and a validation store; validate on other sequences")
    t0 = time.time()
    cfg = FeatureConfig(features=FeatureSet(args.features).names, transforms=args.transforms)
    X, y, g, presets = collect_training_set(args.data, cfg, args.points, seed=args.seed)
    val = None
    if args.validation:
        Xv, yv, gv, vpresets = collect_training_set(args.validation, cfg, args.points, seed=args.seed)
        val = (Xv, yv, gv)
    clf = train_classifier(X, y, g, config=cfg, seed=args.seed, validation=val, threads=args.threads or None)
    clf.info.update({"stores": [Path(d).name for d in args.data], "validation_stores": [Path(d).name for d in
                                                                                        args.validation],
                     "radar_presets": presets if not val else {**presets, **vpresets},
                     "points": list(args.points), "feature_set": args.features, "transforms": args.transforms})
    path = clf.save(args.output)
    print(json.dumps(clf.info, indent=1))
    print(f"wrote {path} (threshold {clf.threshold:.3f}, {clf.info['threshold_method']}) in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except MmempError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
