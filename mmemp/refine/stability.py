"""Spatial stability checking of radar points over a few aligned frames (the paper's Algorithm 1).

Frames and inputs
-----------------
Frame 0 is the *current* radar frame, frames 1 .. F-1 the F-1 frames before it (1 = the one just
before). ``T_i0[i]`` ([4, 4]) maps points of frame i into frame 0 (the paper's ``T_i^0``;
``T_i0[0]`` is the identity) and ``dt_s[i] = t_0 - t_i`` > 0 is frame i's age [s]. Points are in
their own radar frame (x forward, y left, z up, metres).

Velocity-adaptive check (Algorithm 1, lines 3-23)
-------------------------------------------------
* radar velocity from frame i: ``v_i^0 = -t_i^0 / dt_i`` (the radar's motion from frame i to 0,
  in frame-0 coordinates); background set ``V_b = {v_i^0}``;
* for an object j with points in frame i, the object's own velocity ``v_p^j = Delta d / dt_i``
  (its translation over the interval, frame-0 coordinates, from the dynamic reconstruction) and
  ``v_d^j = v_i^0 - v_p^j``; ``V_d^j = {v_d^j}``;
* ``v_b = mean V_b``, ``v_d^j = mean V_d^j``; the time span ``Delta t``; neighbourhoods
  ``d_b = max(d0, |v_b| Delta t / 2)`` for background points, ``d_j = max(d0, |v_d^j| Delta t / 2)``
  for points of object j;
* each current point counts the superimposed points (all F frames, itself excluded) within its
  neighbourhood: ``N_p``; published decision: spurious when ``N_p`` is below the 5th percentile.

The paper writes ``Delta t = sum_i Delta t_i`` and calls it "the time span of all frames". With
Delta t_i the interval between consecutive frames that sum *is* the span, ``t_0 - t_{F-1}``
(default, :attr:`TimeSpan.SPAN`); read as the sum of the ages ``t_0 - t_i`` it is larger (for
F = 5 at 10 Hz, 1.0 s instead of 0.4 s): :attr:`TimeSpan.SUM_OF_AGES` gives that reading.

Decision rules (:class:`Rule`)
------------------------------
* ``PERCENTILE`` (published): spurious when ``N_p < percentile(N, q)``, q = 5. It marks at most q %
  of the points whatever the scene, so its recall is at most q / (ghost fraction).
* ``ABSOLUTE``: spurious when ``N_p < n_min``: an absolute count, the same in every scene.
* ``EXPECTED``: spurious when ``N_p < alpha E_p``, with ``E_p`` the neighbours a real static point
  at p would have: each of the other F-1 frames re-detects it with probability ``p_detect``, and
  the re-detection falls inside p's neighbourhood with the probability that a 3-D Gaussian error
  of variance ``sigma_p^2 + sigma_align,i^2`` stays within the radius (chi-square, 3 dof). The
  point's own jitter ``sigma_p`` grows with range (angle resolution times range), the alignment
  error with the transform's uncertainty and the point's distance; so far points, whose
  re-detections scatter, are not held to the count of near ones.
* ``DOPPLER``: spurious when the point's radial velocity contradicts a static world,
  ``z_p = |v_r - u . v_radar| / sigma_p > k`` (``v_radar`` fitted to the frame's own radial
  velocities, :func:`doppler_consistency`), unless the point has ``min_support`` or more neighbours
  in its own frame that share its residual (a rigid moving object's points do; an isolated
  inconsistent point is a ghost). A multipath return's Doppler is half the rate of change of its
  whole path, which for a bounce off a second surface is not that of a static point at the
  direction it arrives from: ``(u_A + u_B) . v / 2`` against ``u_B . v``.
* ``COMBINED``: ``DOPPLER`` (its k fixed) or ``EXPECTED`` (threshold alpha).
* ``LEARNED``: a classifier over all of this evidence (:mod:`mmemp.refine.classifier`), threshold
  on its ghost probability.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Rule",
    "StabilityConfig",
    "StabilityResult",
    "TimeSpan",
    "DopplerEvidence",
    "decide",
    "doppler_consistency",
    "expected_counts",
    "naive_stability",
    "neighbour_tree",
    "superimpose",
    "velocity_adaptive_stability",
]


#: cKDTree settings of the counts: larger leaves and sliding-midpoint splits query a few thousand
#: radar points about a quarter faster than the defaults; the counts are exact either way
KDTREE_OPTIONS = {"leafsize": 64, "balanced_tree": False}


def one_thread(threads: int = 1):
    """Context: BLAS and OpenMP pools limited to ``threads`` (default one; threadpoolctl).

    A frame's arrays are small (a few thousand points, a 200 x 3 by 3 x N product in the Doppler
    RANSAC, 300 trees in the classifier): thread start-up and, on a shared machine, contention
    cost several times the work (the Doppler fit took 4x the CPU time with two BLAS threads). The
    results are the same. The pools are looked up again when a package that brings its own has
    been imported since (a look-up takes milliseconds once torch is loaded).
    """
    import sys

    from threadpoolctl import ThreadpoolController

    key = tuple(name in sys.modules for name in _POOL_PACKAGES)
    if _CONTROLLER.get("key") != key:
        _CONTROLLER.update(key=key, controller=ThreadpoolController())
    return _CONTROLLER["controller"].limit(limits=int(threads))


#: packages that load a BLAS or OpenMP runtime of their own
_POOL_PACKAGES = ("numpy", "scipy.spatial", "sklearn.ensemble", "torch")
_CONTROLLER: dict = {}


class TimeSpan(enum.Enum):
    """How Algorithm 1's ``Delta t = sum_i Delta t_i`` is read (see the module doc)."""

    SPAN = "span"
    SUM_OF_AGES = "sum-of-ages"


class Rule(enum.Enum):
    """Decision rules turning neighbour counts into spurious marks."""

    PERCENTILE = "percentile"
    ABSOLUTE = "absolute"
    EXPECTED = "expected"
    DOPPLER = "doppler"
    COMBINED = "combined"
    LEARNED = "learned"


@dataclass(frozen=True)
class StabilityConfig:
    """Parameters of the check.

    Attributes:
        frames: F, frames superimposed (the current one included).
        d0_m: minimum neighbourhood radius [m].
        time_span: reading of Algorithm 1's Delta t.
        include_current: count neighbours in the current frame too (the superimposed cloud is all
            F frames); False counts only the F-1 earlier frames.
    """

    frames: int = 5
    d0_m: float = 0.5
    time_span: TimeSpan = TimeSpan.SPAN
    include_current: bool = True

    def __post_init__(self) -> None:
        if self.frames < 2:
            raise ValueError(f"need at least 2 frames, got {self.frames}")
        if not self.d0_m > 0:
            raise ValueError(f"d0_m must be > 0, got {self.d0_m}")
        object.__setattr__(self, "time_span", TimeSpan(self.time_span))


@dataclass(frozen=True)
class StabilityResult:
    """Neighbour counts of the current frame's points.

    Attributes:
        counts: [N0] int, neighbours of each current point in the superimposed cloud.
        radius_m: [N0] neighbourhood radius used for each point [m].
        v_b_mps: [3] mean background (radar) velocity, frame-0 coordinates [m/s].
        d_b_m: background radius [m].
        d_j_m: object id -> its radius [m].
        span_s: the Delta t used [s].
    """

    counts: np.ndarray
    radius_m: np.ndarray
    v_b_mps: np.ndarray
    d_b_m: float
    d_j_m: dict[int, float] = field(default_factory=dict)
    span_s: float = 0.0


def superimpose(clouds_xyz: Sequence[np.ndarray], T_i0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All frames in frame-0 coordinates.

    Args:
        clouds_xyz: F arrays [N_i, 3], frame 0 first (own radar frames) [m].
        T_i0: [F, 4, 4] transforms into frame 0.

    Returns:
        (points [sum N_i, 3] in frame 0, [sum N_i] frame index of each).
    """
    T = np.asarray(T_i0, dtype=float)
    pts = [np.asarray(c, float) @ T[i, :3, :3].T + T[i, :3, 3] for i, c in enumerate(clouds_xyz)]
    which = np.concatenate([np.full(len(c), i) for i, c in enumerate(clouds_xyz)])
    return np.concatenate(pts) if pts else np.zeros((0, 3)), which


def _check(clouds_xyz: Sequence[np.ndarray], T_i0: np.ndarray, dt_s: np.ndarray | None) -> None:
    F = len(clouds_xyz)
    if np.asarray(T_i0).shape != (F, 4, 4):
        raise ValueError(f"T_i0 must be [{F}, 4, 4], got {np.asarray(T_i0).shape}")
    if dt_s is not None:
        dt = np.asarray(dt_s, float)
        if dt.shape != (F,) or np.any(dt[1:] <= 0):
            raise ValueError(f"dt_s must be [{F}] with positive ages for frames 1..F-1, got {dt}")


def neighbour_tree(clouds_xyz: Sequence[np.ndarray], T_i0: np.ndarray, include_current: bool):
    """cKDTree of the superimposed frames the counts look in (frame 0 too when ``include_current``).

    Built once, it serves every count of a frame (``tree=`` of :func:`velocity_adaptive_stability`
    and :func:`naive_stability`, which build it themselves otherwise).
    """
    from scipy.spatial import cKDTree

    start = 0 if include_current else 1
    pts, _ = superimpose(list(clouds_xyz[start:]), np.asarray(T_i0)[start:])
    return cKDTree(pts.reshape(-1, 3), **KDTREE_OPTIONS)


def _count(clouds_xyz: Sequence[np.ndarray], T_i0: np.ndarray, radius_m: np.ndarray, include_current: bool,
           tree=None) -> np.ndarray:
    q = np.asarray(clouds_xyz[0], float)
    if len(q) == 0:
        return np.zeros(0, np.int64)
    if tree is None:
        tree = neighbour_tree(clouds_xyz, T_i0, include_current)
    if tree.n == 0:
        return np.zeros(len(q), np.int64)
    n = tree.query_ball_point(q, radius_m, return_length=True)
    return np.asarray(n, np.int64) - (1 if include_current else 0)  # the point itself


def naive_stability(clouds_xyz: Sequence[np.ndarray], T_i0: np.ndarray, radius_m: float = 0.5, *,
                    include_current: bool = True, tree=None) -> StabilityResult:
    """The paper's first, fixed-radius check: neighbours within ``radius_m`` in the superimposed frames.

    Args:
        clouds_xyz: F arrays [N_i, 3], current frame first [m].
        T_i0: [F, 4, 4] transforms of each frame into the current one.
        radius_m: the fixed neighbourhood radius [m] (the paper's 0.5 m).
        include_current: count neighbours of the current frame too.
        tree: :func:`neighbour_tree` of these frames with the same ``include_current`` (built here when not given).
    """
    _check(clouds_xyz, T_i0, None)
    r = np.full(len(clouds_xyz[0]), float(radius_m))
    return StabilityResult(_count(clouds_xyz, T_i0, r, include_current, tree), r, np.zeros(3), float(radius_m))


def velocity_adaptive_stability(
    clouds_xyz: Sequence[np.ndarray],
    T_i0: np.ndarray,
    dt_s: np.ndarray,
    config: StabilityConfig | None = None,
    *,
    point_object: Sequence[np.ndarray] | None = None,
    object_translation_m: Mapping[int, np.ndarray] | None = None,
    tree=None,
) -> StabilityResult:
    """Algorithm 1: velocity-adaptive neighbourhoods, then neighbour counts of the current points.

    Args:
        clouds_xyz: F arrays [N_i, 3] (own radar frames), current frame first [m].
        T_i0: [F, 4, 4] transforms into the current frame (identity first).
        dt_s: [F] ages ``t_0 - t_i`` [s] (``dt_s[0] = 0``).
        config: F, d0 and the reading of Delta t.
        point_object: optional F arrays [N_i] int: the rigid moving object each point lies on
            (-1: background), from the dynamic reconstruction's segmentation (or truth, in an
            oracle run).
        object_translation_m: object id -> [F, 3]: the object's translation from frame i to the
            current frame (``Delta d`` of line 9), expressed in frame-0 coordinates [m]; row 0 unused.
        tree: :func:`neighbour_tree` of these frames with ``config.include_current`` (built here when not given).

    Returns:
        The counts, the radius of every current point and the neighbourhood figures.
    """
    config = config or StabilityConfig()
    _check(clouds_xyz, T_i0, dt_s)
    T = np.asarray(T_i0, float)
    dt = np.asarray(dt_s, float)
    F = len(clouds_xyz)
    v_b_set, v_d_sets = [], {}
    for i in range(1, F):
        v_i0 = -T[i, :3, 3] / dt[i]  # line 4
        v_b_set.append(v_i0)  # line 5
        if point_object is None or object_translation_m is None:
            continue
        for j in np.unique(point_object[i]):  # lines 6-15: objects present in frame i
            if j < 0 or int(j) not in object_translation_m:
                continue
            v_p = np.asarray(object_translation_m[int(j)], float)[i] / dt[i]  # line 9
            v_d_sets.setdefault(int(j), []).append(v_i0 - v_p)  # lines 10, 14
    span = float(dt[-1]) if config.time_span is TimeSpan.SPAN else float(dt[1:].sum())  # line 16
    v_b = np.mean(v_b_set, axis=0)  # line 17
    d_b = max(config.d0_m, 0.5 * float(np.linalg.norm(v_b)) * span)  # line 19
    d_j = {j: max(config.d0_m, 0.5 * float(np.linalg.norm(np.mean(v, axis=0))) * span) for j, v in v_d_sets.items()}
    radius = np.full(len(clouds_xyz[0]), d_b)
    if point_object is not None:
        for j, d in d_j.items():
            radius[np.asarray(point_object[0]) == j] = d
    counts = _count(clouds_xyz, T, radius, config.include_current, tree)  # lines 20-22
    return StabilityResult(counts, radius, v_b, d_b, d_j, span)


def expected_counts(clouds_xyz: Sequence[np.ndarray], T_i0: np.ndarray, radius_m: np.ndarray, *,
                    angle_sigma_rad: float, range_sigma_m: float, align_sigma_m: np.ndarray | None = None,
                    align_rot_sigma_rad: np.ndarray | None = None, p_detect: float = 1.0,
                    include_current: bool = True) -> np.ndarray:
    """E_p: neighbours a real static point at each current point would have (see the module doc).

    Args:
        clouds_xyz: F arrays [N_i, 3], current frame first [m] (only frame 0 is used).
        T_i0: [F, 4, 4] (used for the distance a point's frame-i image is carried).
        radius_m: [N0] neighbourhood radius of each point [m].
        angle_sigma_rad: per-point angular jitter of a detection [rad] (cross-range sigma / range).
        range_sigma_m: range jitter [m].
        align_sigma_m: [F] translation uncertainty of each T_i0 [m] (default 0).
        align_rot_sigma_rad: [F] rotation uncertainty of each T_i0 [rad] (default 0).
        p_detect: probability that a frame re-detects a real point.
        include_current: as in the count (the current frame then contributes nothing: a point's
            own detection is excluded, and a second detection of it in the same frame is not
            expected).

    Returns:
        [N0] expected counts.
    """
    from scipy.special import chdtr  # scipy.stats.chi2.cdf's own function, without its argument handling

    q = np.asarray(clouds_xyz[0], float)
    F = len(clouds_xyz)
    rng_m = np.linalg.norm(q, axis=1)
    a = np.zeros(F) if align_sigma_m is None else np.asarray(align_sigma_m, float)
    b = np.zeros(F) if align_rot_sigma_rad is None else np.asarray(align_rot_sigma_rad, float)
    # two detections (this one and frame i's) each jitter: cross-range on two axes, range on one;
    # the isotropic equivalent variance per axis is the mean of the three
    var_pt = 2.0 * (2.0 * (rng_m * angle_sigma_rad) ** 2 + range_sigma_m**2) / 3.0
    E = np.zeros(len(q))
    for i in range(1, F):
        var = var_pt + a[i] ** 2 + (rng_m * b[i]) ** 2
        E += p_detect * chdtr(3.0, np.asarray(radius_m) ** 2 / np.maximum(var, 1e-12))
    return E


@dataclass(frozen=True)
class DopplerEvidence:
    """Doppler consistency of one frame's points with a static world.

    Attributes:
        v_radar_mps: [3] radar velocity fitted to the frame's radial velocities (radar frame) [m/s].
        residual_mps: [N] ``v_r - u . v_radar`` [m/s] (positive approaching).
        z: [N] ``|residual| / sigma``: sigma combines the Doppler quantisation with the angle error
            times the velocity across the line of sight.
        support: [N] neighbours within ``cluster_radius_m`` in the same frame whose residual is within
            ``cluster_dv_mps`` of the point's own and which are themselves inconsistent (z > k).
    """

    v_radar_mps: np.ndarray
    residual_mps: np.ndarray
    z: np.ndarray
    support: np.ndarray


def doppler_consistency(xyz_m: np.ndarray, radial_velocity_mps: np.ndarray, *, angle_sigma_rad: float = 0.05,
                        doppler_sigma_mps: float = 0.2, k: float = 4.0, cluster_radius_m: float = 2.0,
                        cluster_dv_mps: float = 0.75, v_radar_mps: np.ndarray | None = None) -> DopplerEvidence:
    """Doppler evidence of one frame (see the module doc, rule ``DOPPLER``).

    Args:
        xyz_m: [N, 3] points in their radar frame [m].
        radial_velocity_mps: [N] radial velocities, positive approaching [m/s].
        angle_sigma_rad: angle error of a detection [rad].
        doppler_sigma_mps: radial-velocity error [m/s] (the default radar's bin is 0.56 m/s).
        k: z above which a point is inconsistent (for the support count).
        cluster_radius_m, cluster_dv_mps: neighbourhood of the support count.
        v_radar_mps: the radar velocity, when known from elsewhere; default: fitted to the frame's
            own radial velocities (:func:`mmemp.odometry.sceneflow.doppler_ego_velocity`).
    """
    from scipy.spatial import cKDTree

    from mmemp.odometry.sceneflow import doppler_ego_velocity

    x = np.asarray(xyz_m, float).reshape(-1, 3)
    vr = np.asarray(radial_velocity_mps, float)
    if v_radar_mps is None:
        with one_thread():
            v = doppler_ego_velocity(x, vr)[0]
    else:
        v = np.asarray(v_radar_mps, float)
    u = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-9)
    res = vr - u @ v
    v_perp = np.linalg.norm(v[None] - (u @ v)[:, None] * u, axis=1)
    z = np.abs(res) / np.sqrt(doppler_sigma_mps**2 + (v_perp * angle_sigma_rad) ** 2)
    support = np.zeros(len(x), np.int64)
    bad = np.flatnonzero(z > k)
    if len(bad) > 1:
        pairs = cKDTree(x[bad], **KDTREE_OPTIONS).query_pairs(cluster_radius_m, output_type="ndarray")  # [M, 2], i < j
        if len(pairs):
            i, j = bad[pairs[:, 0]], bad[pairs[:, 1]]
            same = np.abs(res[i] - res[j]) < cluster_dv_mps
            support += np.bincount(i[same], minlength=len(x)) + np.bincount(j[same], minlength=len(x))
    return DopplerEvidence(v, res, z, support)


def decide(counts: np.ndarray, rule: Rule | str, threshold: float, expected: np.ndarray | None = None, *,
           doppler: DopplerEvidence | None = None, doppler_k: float = 4.0, min_support: int = 2,
           ghost_probability: np.ndarray | None = None) -> np.ndarray:
    """Spurious marks [N] bool from neighbour counts [N] and, for some rules, more evidence.

    Args:
        counts: [N] neighbour counts.
        rule: the decision rule.
        threshold: the rule's parameter: the percentile q (PERCENTILE, published 5), the count
            n_min (ABSOLUTE), the fraction alpha of the expected count (EXPECTED, COMBINED), the
            Doppler z (DOPPLER), the ghost probability (LEARNED).
        expected: [N] expected counts E_p (EXPECTED, COMBINED).
        doppler: the frame's Doppler evidence (DOPPLER, COMBINED).
        doppler_k: the z threshold of COMBINED's Doppler part.
        min_support: same-residual neighbours that clear a Doppler-inconsistent point (DOPPLER, COMBINED).
        ghost_probability: [N] the classifier's output (LEARNED).
    """
    rule = Rule(rule)
    c = np.asarray(counts, float)
    if len(c) == 0:
        return np.zeros(0, bool)
    if rule is Rule.PERCENTILE:
        return c < np.percentile(c, threshold)
    if rule is Rule.ABSOLUTE:
        return c < threshold
    if rule is Rule.LEARNED:
        if ghost_probability is None:
            raise ValueError("the LEARNED rule needs the classifier's ghost probabilities")
        return np.asarray(ghost_probability, float) > threshold
    if rule in (Rule.DOPPLER, Rule.COMBINED) and doppler is None:
        raise ValueError(f"the {rule.value.upper()} rule needs the Doppler evidence")
    if rule is Rule.DOPPLER:
        return (doppler.z > threshold) & (doppler.support < min_support)
    if expected is None:
        raise ValueError(f"the {rule.value.upper()} rule needs the expected counts")
    low = c < threshold * np.asarray(expected, float)
    if rule is Rule.EXPECTED:
        return low
    return low | ((doppler.z > doppler_k) & (doppler.support < min_support))
