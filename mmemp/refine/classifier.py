"""A learned ghost classifier over the refinement's per-point evidence (the ``LEARNED`` rule).

Not in the paper: the testbed's exact multipath labels make it possible to *learn* how the
evidence of Algorithm 1 (neighbour counts in the aligned frames, the count a real static point
would have) and of Doppler consistency (:func:`~mmemp.refine.stability.doppler_consistency`)
combine, instead of thresholding one of them. Gradient-boosted trees (scikit-learn's
``HistGradientBoostingClassifier``: the standard tool for a few dozen tabular features, fast on a
CPU) are fitted on training sequences with the exact labels, and scored on held-out sequences.

The evidence is computed the way the refinement computes it at test time, with the same frame
transforms (by default the radar scene-flow network's), so the classifier learns the errors of
that alignment too. A retrained flow network calls for a retrained classifier.

Operating point: :attr:`GhostClassifier.threshold` is chosen on out-of-fold predictions
(sequences held out in turn), so the shipped threshold is not tuned on the data it is scored on:
for each training sequence, the probability above which 5 % of its real points are marked; the
threshold is the median of those. (One threshold for all sequences pooled was dominated by the
sequences whose real points score high, and marked far fewer ghosts in the others.)

Train: ``python -m mmemp.refine.classifier STORE... [-o PATH]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from mmemp.errors import MmempError

__all__ = ["DEFAULT_WEIGHTS", "FEATURES", "GhostClassifier", "point_features", "train_classifier"]

DEFAULT_WEIGHTS = Path(__file__).parent / "weights" / "ghost_classifier.joblib"

FEATURES = ("doppler_z", "doppler_residual_mps", "doppler_support", "speed_mps", "adaptive_count", "naive_count",
            "expected_count", "count_over_expected", "radius_m", "range_m", "azimuth_rad", "elevation_rad", "snr_db",
            "same_frame_neighbours_1m")


def point_features(xyz_m: np.ndarray, snr_db: np.ndarray, *, doppler, adaptive: np.ndarray, naive: np.ndarray,
                   expected: np.ndarray, radius_m: np.ndarray) -> np.ndarray:
    """[N, len(FEATURES)] float32 evidence of one frame's points (names in :data:`FEATURES`).

    Args:
        xyz_m: [N, 3] the frame's points (radar frame) [m].
        snr_db: [N] their SNR [dB].
        doppler: the frame's :class:`~mmemp.refine.stability.DopplerEvidence`.
        adaptive, naive, expected, radius_m: [N] Algorithm 1's counts, the fixed-radius counts, the
            expected counts and Algorithm 1's radii.
    """
    from scipy.spatial import cKDTree

    x = np.asarray(xyz_m, float).reshape(-1, 3)
    n = len(x)
    rng_m = np.linalg.norm(x, axis=1)
    same = (cKDTree(x).query_ball_point(x, 1.0, return_length=True) - 1) if n else np.zeros(0)
    E = np.asarray(expected, float)
    cols = [doppler.z, doppler.residual_mps, doppler.support, np.full(n, np.linalg.norm(doppler.v_radar_mps)),
            adaptive, naive, E, np.asarray(adaptive, float) / np.maximum(E, 1e-3), radius_m, rng_m,
            np.arctan2(x[:, 1], x[:, 0]), np.arcsin(np.clip(x[:, 2] / np.maximum(rng_m, 1e-9), -1, 1)), snr_db, same]
    return np.column_stack([np.asarray(c, float).reshape(n) for c in cols]).astype(np.float32)


class GhostClassifier:
    """Ghost probability of each point from :func:`point_features`."""

    def __init__(self, model=None, threshold: float = 0.5, info: dict | None = None):
        self.model = model
        self.threshold = float(threshold)
        self.info = info or {}

    def predict(self, X: np.ndarray) -> np.ndarray:
        """[N] ghost probability."""
        X = np.asarray(X, np.float32)
        if len(X) == 0:
            return np.zeros(0)
        if X.shape[1] != len(FEATURES):
            raise ValueError(f"expected {len(FEATURES)} features, got {X.shape[1]}")
        return self.model.predict_proba(X)[:, 1]

    def save(self, path: str | Path) -> Path:
        import joblib
        import sklearn

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        joblib.dump({"model": self.model, "threshold": self.threshold, "features": FEATURES,
                     "sklearn": sklearn.__version__, "info": self.info}, tmp, compress=3)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path = DEFAULT_WEIGHTS) -> GhostClassifier:
        """Load a saved classifier.

        Raises:
            MmempError: no file, another scikit-learn release, or other features than this code's.
        """
        import joblib
        import sklearn

        path = Path(path)
        retrain = "retrain it with `python -m mmemp.refine.classifier STORE...`"
        if not path.exists():
            raise MmempError(f"{path}: no ghost classifier; {retrain}")
        doc = joblib.load(path)
        if doc.get("sklearn", "").split(".")[:2] != sklearn.__version__.split(".")[:2]:
            raise MmempError(f"{path}: saved with scikit-learn {doc.get('sklearn')}, this is "
                             f"{sklearn.__version__}; install the pinned version (pip install -e .) or {retrain}")
        if tuple(doc.get("features", ())) != FEATURES:
            raise MmempError(f"{path}: made for other features {doc.get('features')}; {retrain}")
        return cls(doc["model"], doc["threshold"], doc.get("info"))


def _estimator(seed: int):
    from sklearn.ensemble import HistGradientBoostingClassifier

    return HistGradientBoostingClassifier(max_iter=300, learning_rate=0.05, max_leaf_nodes=31, l2_regularization=1.0,
                                          random_state=seed)


def threshold_at_real_loss(prob: np.ndarray, is_ghost: np.ndarray, max_real_lost: float = 0.05) -> float:
    """The smallest probability threshold that marks at most ``max_real_lost`` of the real points."""
    real = np.sort(np.asarray(prob, float)[~np.asarray(is_ghost, bool)])
    if len(real) == 0:
        return 0.5
    return float(np.quantile(real, 1.0 - max_real_lost, method="higher"))


def train_classifier(X: np.ndarray, y: np.ndarray, groups: np.ndarray, *, seed: int = 0,
                     max_real_lost: float = 0.05) -> GhostClassifier:
    """Fit on all points; the threshold from out-of-fold predictions, one sequence (group) out at a time.

    Args:
        X: [P, F] features; y: [P] bool ghost labels; groups: [P] sequence of each point.
    """
    from sklearn.model_selection import GroupKFold, cross_val_predict

    X, y, groups = np.asarray(X, np.float32), np.asarray(y, bool), np.asarray(groups)
    n_groups = len(np.unique(groups))
    info = {"points": int(len(y)), "ghost_fraction": float(y.mean()), "sequences": int(n_groups), "seed": seed,
            "max_real_lost": max_real_lost}
    if n_groups >= 2:
        oof = cross_val_predict(_estimator(seed), X, y, groups=groups, cv=GroupKFold(min(n_groups, 5)),
                                method="predict_proba")[:, 1]
        per_group = {str(g): threshold_at_real_loss(oof[groups == g], y[groups == g], max_real_lost)
                     for g in np.unique(groups)}
        thr = float(np.median(list(per_group.values())))
        m = oof > thr
        info["out_of_fold"] = {"threshold": thr, "per_sequence_thresholds": per_group,
                               "recall": float((m & y).sum() / max(y.sum(), 1)),
                               "real_lost": float((m & ~y).sum() / max((~y).sum(), 1))}
    model = _estimator(seed).fit(X, y)
    if n_groups < 2:
        thr = threshold_at_real_loss(model.predict_proba(X)[:, 1], y, max_real_lost)
        info["threshold_note"] = "one sequence only: threshold chosen on the training points themselves"
    return GhostClassifier(model, thr, info)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mmemp.refine.classifier",
                                 description="Train the ghost classifier on sequence stores with exact labels.")
    ap.add_argument("data", nargs="+", help="training sequence stores (radar + IMU)")
    ap.add_argument("--transforms", choices=("flow", "pseudo-gt", "truth", "icp", "doppler"), default="flow",
                    help="frame alignment used for the evidence (default flow, as at test time)")
    ap.add_argument("--points", nargs="+", default=["ca-cfar", "os-cfar"], metavar="NAME",
                    help="points directories DATA/points/NAME to learn from (ca-cfar / os-cfar baselines are made "
                         "when absent; default both)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-o", "--output", default=str(DEFAULT_WEIGHTS))
    args = ap.parse_args(argv)

    from mmemp.refine.evaluate import RefineConfig, collect_counts, frame_transforms
    from mmemp.refine.sequence import load_sequence
    from mmemp.refine.stability import StabilityConfig

    t0 = time.time()
    cfg = RefineConfig(stability=StabilityConfig(include_current=False))
    Xs, ys, gs = [], [], []
    for g, d in enumerate(args.data):
        for name in args.points:
            if name in ("ca-cfar", "os-cfar"):
                seq = load_sequence(d, cfar=name)  # the baseline is made when absent
            else:
                seq = load_sequence(d, Path(d) / "points" / name)
            if not seq.clouds[0].labelled:
                raise MmempError(f"{seq.points_dir}: points without multipath labels cannot train the classifier")
            c = collect_counts(seq, frame_transforms(seq, args.transforms), cfg)
            Xs.append(c.features)
            ys.append(c.is_ghost)
            gs.append(np.full(len(c.is_ghost), g))  # one group per sequence: its clouds are held out together
            print(f"{Path(d).name}/{name}: {len(c.is_ghost)} points, {c.is_ghost.mean():.1%} ghosts", file=sys.stderr)
    clf = train_classifier(np.concatenate(Xs), np.concatenate(ys), np.concatenate(gs), seed=args.seed)
    clf.info.update({"stores": [Path(d).name for d in args.data], "points": args.points, "transforms": args.transforms})
    path = clf.save(args.output)
    print(json.dumps(clf.info, indent=1))
    print(f"wrote {path} (threshold {clf.threshold:.3f}) in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
