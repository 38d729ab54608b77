"""Refinement of a sequence and its scores: transforms, neighbour counts, decision rules, ghost PR.

Transform sources (:class:`TransformSource`) give the ``T_p^c`` between consecutive radar frames:
``truth`` (exact, store), ``pseudo-gt`` (the EKF of VI poses and learned inertial displacements),
``flow`` (the radar scene-flow network + weighted Kabsch: radar only, the paper's test-time
pipeline), ``icp`` (Kabsch on raw points with nearest-neighbour correspondences) and ``doppler``
(the translation the previous cloud's Doppler ego velocity gives over the time step, no rotation:
the prior the flow network refines, kept as a baseline).

Scores (:func:`score`) use the point classes of :mod:`mmemp.pipeline.truth` when the noise label is
given (real / ghost / noise): precision = marked ghosts / marked, recall = marked ghosts / ghosts,
real lost = marked real / real, noise marked apart. The counts' ``is_ghost`` (training and sweeps)
is still the raw ``is_multipath`` label.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from mmemp.odometry.lie import T_inv
from mmemp.refine.sequence import SequenceData
from mmemp.refine.stability import (
    DopplerEvidence,
    Rule,
    StabilityConfig,
    decide,
    doppler_consistency,
    expected_counts,
    naive_stability,
    neighbour_tree,
    velocity_adaptive_stability,
)

__all__ = ["Counts", "RefineConfig", "TransformSource", "collect_counts", "frame_transforms", "per_frame_marks",
           "sequence_alignment",
           "rule_scores", "score", "sweep"]


class TransformSource(enum.Enum):
    TRUTH = "truth"
    PSEUDO_GT = "pseudo-gt"
    FLOW = "flow"
    ICP = "icp"
    DOPPLER = "doppler"


class ObjectSource(enum.Enum):
    """Where Algorithm 1's per-object neighbourhoods come from."""

    NONE = "none"  # every point is background
    RECON = "recon"  # moving objects and their translations from the dynamic VI reconstruction
    ORACLE = "oracle"  # truth segmentation and translations (an upper bound, never the method)


@dataclass(frozen=True)
class RefineConfig:
    """The refinement run.

    Attributes:
        stability: F, d0, Delta t reading.
        rule: decision rule applied to the velocity-adaptive counts.
        threshold: its parameter (percentile q, count n_min, or alpha).
        objects: source of per-object neighbourhoods.
        naive_radius_m: radius of the fixed-radius check [m].
        angle_sigma_rad, range_sigma_m: point jitter for the EXPECTED rule (the angle error also
            enters the Doppler consistency).
        doppler_sigma_mps: radial-velocity error of the Doppler consistency.
        doppler_k: z threshold of the COMBINED rule's Doppler part.
        min_support: same-residual neighbours that clear a Doppler-inconsistent point.
    """

    stability: StabilityConfig = field(default_factory=StabilityConfig)
    rule: Rule = Rule.EXPECTED
    threshold: float = 0.5
    objects: ObjectSource = ObjectSource.NONE
    naive_radius_m: float = 0.5
    angle_sigma_rad: float = 0.05
    range_sigma_m: float = 0.1
    doppler_sigma_mps: float = 0.2
    doppler_k: float = 4.0
    min_support: int = 2


def frame_transforms(seq: SequenceData, source: TransformSource | str, *, flow_model=None, seed: int = 0,
                     clouds=None) -> np.ndarray:
    """[K-1, 4, 4] ``T_p^c`` between consecutive frames from the chosen source."""
    source = TransformSource(source)
    if source is TransformSource.TRUTH:
        return T_inv(seq.T_world_radar[1:]) @ seq.T_world_radar[:-1]
    if source is TransformSource.PSEUDO_GT:
        return seq.fused(seed).T_rel
    clouds = seq.clouds if clouds is None else clouds
    out = np.zeros((len(clouds) - 1, 4, 4))
    if source is TransformSource.DOPPLER:
        from mmemp.odometry.sceneflow import doppler_ego_velocity

        for k in range(1, len(clouds)):
            out[k - 1] = np.eye(4)
            v = doppler_ego_velocity(clouds[k - 1].xyz_m, clouds[k - 1].radial_velocity_mps)[0]
            out[k - 1, :3, 3] = -v * (seq.time_s[k] - seq.time_s[k - 1])
        return out
    if source is TransformSource.ICP:
        from mmemp.odometry.kabsch import icp

        for k in range(1, len(clouds)):
            out[k - 1] = icp(clouds[k - 1].xyz_m, clouds[k].xyz_m)
        return out
    from mmemp.odometry.sceneflow import FlowModel

    model = flow_model or FlowModel.load()
    prep = [model.prepare(c.xyz_m, c.radial_velocity_mps, c.snr_db) for c in clouds]
    for k in range(1, len(clouds)):
        out[k - 1] = model.estimate(prep[k - 1], prep[k], seq.time_s[k] - seq.time_s[k - 1]).T_pc
    return out


def window_transforms(T_rel: np.ndarray, k: int, F: int) -> np.ndarray:
    """[F, 4, 4] ``T_i^0`` of frames k, k-1, .., k-F+1 into frame k, from consecutive ``T_p^c`` [K-1]."""
    out = [np.eye(4)]
    for i in range(1, F):
        out.append(out[-1] @ T_rel[k - i])
    return np.stack(out)


@dataclass
class Counts:
    """Per-point results pooled over the evaluated frames (P points).

    Attributes:
        frame: [P] frame position of each point.
        naive: [P] fixed-radius neighbour counts.
        adaptive: [P] velocity-adaptive counts (Algorithm 1).
        expected: [P] expected counts E_p of a real static point (EXPECTED rule).
        radius_m: [P] Algorithm 1 radius.
        is_ghost: [P] exact ghost label: multipath-dominated and not noise (the raw multipath label when
            the points carry no noise class).
        is_noise: [P] noise detections (cells whose path energy is below the noise floor), None when unknown.
        d_b_m: per frame, the background radius.
        doppler_z, support: [P] Doppler inconsistency and same-residual support (DOPPLER rule).
        features: [P, F] the classifier's evidence (:mod:`mmemp.refine.classifier`).
        ghost_prob: [P] the classifier's output, when one was given (LEARNED rule).
    """

    frame: np.ndarray
    naive: np.ndarray
    adaptive: np.ndarray
    expected: np.ndarray
    radius_m: np.ndarray
    is_ghost: np.ndarray
    d_b_m: list[float]
    doppler_z: np.ndarray | None = None
    support: np.ndarray | None = None
    features: np.ndarray | None = None
    ghost_prob: np.ndarray | None = None
    is_noise: np.ndarray | None = None


def _align_sigmas(T_rel_cov: np.ndarray | None, k: int, F: int) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.zeros(F), np.zeros(F)
    if T_rel_cov is None:
        return a, b
    vr = vt = 0.0
    for i in range(1, F):
        C = T_rel_cov[k - i]
        vr += np.trace(C[:3, :3]) / 3
        vt += np.trace(C[3:, 3:]) / 3
        a[i], b[i] = np.sqrt(vt), np.sqrt(vr)
    return a, b


def refine_frame(seq: SequenceData, clouds, T_rel: np.ndarray, k: int, config: RefineConfig,
                 T_rel_cov: np.ndarray | None = None, classifier=None) -> dict:
    """Counts, Doppler evidence, classifier features and marks of frame position k (needs k >= F-1).

    ``classifier`` (a :class:`~mmemp.refine.classifier.GhostClassifier`) is needed by the LEARNED
    rule and otherwise only adds its probabilities to the result.
    """
    from mmemp.refine.features import point_features

    F = config.stability.frames
    xyz = [clouds[k - i].xyz_m for i in range(F)]
    T_i0 = window_transforms(T_rel, k, F)
    dt = np.array([seq.time_s[k] - seq.time_s[k - i] for i in range(F)])
    ids = trans = None
    if config.objects is ObjectSource.ORACLE:
        ids, trans = seq.oracle_objects(k, F)
    elif config.objects is ObjectSource.RECON:
        ids, trans = seq.recon_objects(k, F)
    tree = neighbour_tree(xyz, T_i0, config.stability.include_current)  # both counts look in the same points
    res = velocity_adaptive_stability(xyz, T_i0, dt, config.stability, point_object=ids, object_translation_m=trans,
                                      tree=tree)
    nv = naive_stability(xyz, T_i0, config.naive_radius_m, include_current=config.stability.include_current, tree=tree)
    a, b = _align_sigmas(T_rel_cov, k, F)
    E = expected_counts(xyz, T_i0, res.radius_m, angle_sigma_rad=config.angle_sigma_rad,
                        range_sigma_m=config.range_sigma_m, align_sigma_m=a, align_rot_sigma_rad=b)
    c = clouds[k]
    dop = doppler_consistency(c.xyz_m, c.radial_velocity_mps, angle_sigma_rad=config.angle_sigma_rad,
                              doppler_sigma_mps=config.doppler_sigma_mps, k=config.doppler_k)
    feats = point_features(c.xyz_m, c.snr_db, doppler=dop, adaptive=res.counts, naive=nv.counts, expected=E,
                           radius_m=res.radius_m)
    if config.rule is Rule.LEARNED and classifier is None:
        raise ValueError("the LEARNED rule needs a ghost classifier")
    prob = classifier.predict(feats, config) if classifier is not None else None  # refuses other features
    marks = decide(res.counts, config.rule, config.threshold, E, doppler=dop, doppler_k=config.doppler_k,
                   min_support=config.min_support, ghost_probability=prob)
    return {"adaptive": res, "naive": nv.counts, "expected": E, "doppler": dop, "features": feats,
            "ghost_prob": prob, "spurious": marks}


def collect_counts(seq: SequenceData, T_rel: np.ndarray, config: RefineConfig, clouds=None,
                   T_rel_cov: np.ndarray | None = None, classifier=None) -> Counts:
    """Run both checks on every frame with F-1 predecessors and pool the per-point results."""
    clouds = seq.clouds if clouds is None else clouds
    F = config.stability.frames
    cols: dict[str, list] = {k: [] for k in ("frame", "naive", "adaptive", "expected", "radius", "ghost", "noise",
                                             "z", "support", "features", "prob")}
    noise_known = all(c.is_noise is not None for c in clouds[F - 1:])
    d_b = []
    for k in range(F - 1, len(clouds)):
        r = refine_frame(seq, clouds, T_rel, k, config, T_rel_cov, classifier)
        c = clouds[k]
        cols["frame"].append(np.full(len(c), k))
        cols["naive"].append(r["naive"])
        cols["adaptive"].append(r["adaptive"].counts)
        cols["expected"].append(r["expected"])
        cols["radius"].append(r["adaptive"].radius_m)
        if not c.labelled:
            cols["ghost"].append(np.zeros(len(c), bool))
        else:
            cols["ghost"].append(np.asarray(c.is_ghost if noise_known else c.is_multipath, bool))
        cols["noise"].append(np.asarray(c.is_noise, bool) if noise_known else np.zeros(len(c), bool))
        cols["z"].append(r["doppler"].z)
        cols["support"].append(r["doppler"].support)
        cols["features"].append(r["features"])
        cols["prob"].append(r["ghost_prob"] if r["ghost_prob"] is not None else np.full(len(c), np.nan))
        d_b.append(r["adaptive"].d_b_m)
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}
    feats = np.concatenate(cols["features"]) if cols["features"] else np.zeros((0, 0), np.float32)
    return Counts(cat["frame"].astype(int), cat["naive"], cat["adaptive"], cat["expected"], cat["radius"],
                  cat["ghost"].astype(bool), d_b, cat["z"], cat["support"].astype(int), feats,
                  cat["prob"] if classifier is not None else None, cat["noise"].astype(bool) if noise_known else None)


def score(marks: np.ndarray, is_ghost: np.ndarray, is_noise: np.ndarray | None = None) -> dict:
    """Scores of spurious marks [P] against the point classes real / ghost / noise (:mod:`mmemp.pipeline.truth`).

    ``is_ghost`` [P]: ghost labels (the raw ``is_multipath`` label may be given: noise points are taken out of it);
    ``is_noise`` [P]: noise detections, None when unknown (then every non-ghost point is real). precision = ghosts
    marked / all marked, recall = ghosts marked / ghosts, real_lost = real points marked / real points;
    noise_marked is reported apart (:func:`mmemp.metrics.ghost_scores`).
    """
    from mmemp.metrics import ghost_scores

    z = None if is_noise is None else np.asarray(is_noise, bool)
    g = np.asarray(is_ghost, bool) if z is None else np.asarray(is_ghost, bool) & ~z
    r = ghost_scores(np.asarray(marks, bool), g, z)
    return {"precision": r.precision, "recall": r.recall, "real_lost": r.real_lost, "n_marked": r.n_marked,
            "n_ghost": r.n_ghost, "n_real": r.n_real, "n_noise": None if z is None else r.n_noise,
            "noise_marked": None if z is None else r.noise_marked}


def per_frame_marks(counts: Counts, values: np.ndarray, rule: Rule, thr: float, expected: np.ndarray | None = None,
                    config: RefineConfig | None = None) -> np.ndarray:
    """Spurious marks [P] of pooled counts, each frame decided on its own (the PERCENTILE rule is per frame)."""
    config = config or RefineConfig()
    out = np.zeros(len(values), bool)
    for k in np.unique(counts.frame):
        sel = counts.frame == k
        dop = (DopplerEvidence(np.zeros(3), np.zeros(int(sel.sum())), counts.doppler_z[sel], counts.support[sel])
               if counts.doppler_z is not None else None)
        out[sel] = decide(values[sel], rule, thr, None if expected is None else expected[sel], doppler=dop,
                          doppler_k=config.doppler_k, min_support=config.min_support,
                          ghost_probability=None if counts.ghost_prob is None else counts.ghost_prob[sel])
    return out


def rule_scores(counts: Counts, which: str, rule: Rule, thr: float, config: RefineConfig | None = None) -> dict:
    """Scores of one (count kind, rule, threshold); ``which`` is 'naive' or 'adaptive' (the count the
    count-based rules threshold; DOPPLER and LEARNED do not use it)."""
    vals = counts.naive if which == "naive" else counts.adaptive
    return score(per_frame_marks(counts, vals, rule, thr, counts.expected, config), counts.is_ghost, counts.is_noise)


SWEEPS = {
    Rule.PERCENTILE: np.concatenate([np.arange(0.0, 20.0, 1.0), np.arange(20.0, 101.0, 5.0)]),
    Rule.ABSOLUTE: np.arange(0.0, 41.0, 1.0),
    Rule.EXPECTED: np.concatenate([np.arange(0.0, 1.0, 0.05), np.arange(1.0, 4.01, 0.25)]),
    Rule.DOPPLER: np.concatenate([np.arange(0.0, 12.0, 0.5), np.arange(12.0, 41.0, 4.0)]),
    Rule.COMBINED: np.concatenate([np.arange(0.0, 1.0, 0.05), np.arange(1.0, 4.01, 0.25)]),
    Rule.LEARNED: np.concatenate([np.arange(0.0, 0.1, 0.005), np.arange(0.1, 1.0, 0.02), [1.0]]),
}
PUBLISHED = {Rule.PERCENTILE: 5.0}
COUNT_RULES = (Rule.PERCENTILE, Rule.ABSOLUTE, Rule.EXPECTED, Rule.COMBINED)


def sweep(counts: Counts, config: RefineConfig | None = None) -> dict:
    """PR curves: for each (check, rule), the scores over that rule's threshold sweep. The count
    rules run on both checks' counts; DOPPLER once, LEARNED when the counts carry probabilities."""
    keys = [(w, r) for w in ("naive", "adaptive") for r in COUNT_RULES] + [("adaptive", Rule.DOPPLER)]
    if counts.ghost_prob is not None:
        keys.append(("adaptive", Rule.LEARNED))
    out = {}
    for which, rule in keys:
        rows = [{"threshold": float(thr), **rule_scores(counts, which, rule, float(thr), config)}
                for thr in SWEEPS[rule]]
        out[f"{which}/{rule.value}" if rule in COUNT_RULES else rule.value] = rows
    return out


def sequence_alignment(seq, transforms: str, seed: int = 0):
    """(T_rel [K-1, 4, 4], its covariance [K-1, 6, 6] or None) of a sequence from a transform source.

    The one place both the refinement and the classifier's training align frames (the covariance
    widens the expected counts; only the EKF pseudo ground truth has one).
    """
    from mmemp.errors import MmempError

    try:
        src = TransformSource(transforms)
    except ValueError as exc:
        raise MmempError(str(exc)) from None
    T_rel = frame_transforms(seq, src, seed=seed)
    cov = seq.fused(seed).T_rel_cov if src is TransformSource.PSEUDO_GT else None
    return T_rel, cov
