"""Object detection on radar clouds: DBSCAN clusters with an oriented box each, scored against the exact actor boxes.

**Detector** (:func:`detect`, :class:`DetectorConfig`). Per radar frame, the points below ``min_z_m`` (radar frame;
the road: a study sets it from the radar's mount height) are dropped as ground, then scikit-learn's DBSCAN groups
the points in the radar's bird's-eye view (x, y [m]; with ``doppler_weight_s > 0`` the radial velocity times that
weight is a third coordinate, so two objects side by side at different speeds split); noise points of DBSCAN are no
detection. Each cluster gets OpenCV's minimum-area rectangle of its x-y points (``cv2.minAreaRect``), each side at
least ``min_size_m`` (a cluster of collinear points has a zero-width rectangle, whose IoU with anything is 0), and a
score: its point count (``score = "points"``) or the sum of its points' SNR in dB (``"snr_sum"``). The cluster's
*ghost fraction* is the share of its points whose class is ghost (the points' exact multipath labels,
:attr:`mmemp.pointcloud.PointCloud.point_class`).

**Truth** (:func:`truth_boxes`). Every actor and traffic vehicle's footprint (the x-y bounds of the mesh the
simulator traced, :func:`mmemp.apps.scene.actor_boxes`) at its exact pose at the radar frame's time (the
store's truth stream), in the radar frame's x-y plane: centre and yaw of the body's x axis projected on it.
An actor with at least ``min_truth_points`` points in the frame's radar-visible truth cloud is a target; an
actor the radar cannot see is *don't care*: a detection on it is neither a hit nor a false alarm (as KITTI's
ignored boxes). Static scene objects (buildings, poles, parked cars of the scene file) have no box: the
detector's clusters on them are false alarms.

**Scores.** Rotated-box IoU in the BEV (:func:`rotated_iou`; OpenCV's ``rotatedRectangleIntersection``: the
project's dependencies have no polygon library, shapely is not one). Per frame, detections in descending score
take the unmatched target of highest IoU when it reaches the threshold (:func:`match_frame`). **AP** at IoU 0.3
and 0.5 (:func:`average_precision`): detections of all frames pooled, ranked by score; the area under the
precision-recall curve with precision made monotone (the all-point interpolation of VOC 2010 and later), 0 to 1,
higher is better; None without targets. **False alarms per frame**: detections matched to no target at IoU 0.3
and to no don't-care box, per frame (lower is better); of those, **ghost false alarms** are the ones whose
points are mostly ghosts (ghost fraction > 0.5).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from mmemp.errors import MmempError

__all__ = ["IOU_THRESHOLDS", "Box", "Detection", "DetectorConfig", "FrameResult", "average_precision", "detect",
           "evaluate_frames", "match_frame", "rotated_iou", "score_frame", "truth_boxes"]

#: the BEV IoU thresholds AP is reported at
IOU_THRESHOLDS = (0.3, 0.5)
#: a false alarm is a ghost false alarm when more than this share of its points are ghosts
GHOST_MAJORITY = 0.5


@dataclass(frozen=True)
class Box:
    """An oriented box in the BEV: centre [m], length along the yaw direction and width [m], yaw [rad]."""

    x_m: float
    y_m: float
    length_m: float
    width_m: float
    yaw_rad: float

    def corners(self) -> np.ndarray:
        """[4, 2] corners, counter-clockwise."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        hl, hw = self.length_m / 2, self.width_m / 2
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        return local @ np.array([[c, s], [-s, c]]) + [self.x_m, self.y_m]

    def area_m2(self) -> float:
        return self.length_m * self.width_m

    def _cv(self):
        return (float(self.x_m), float(self.y_m)), (float(self.length_m), float(self.width_m)), \
            float(np.degrees(self.yaw_rad))


def rotated_iou(a: Box, b: Box) -> float:
    """Intersection over union of two oriented boxes' areas (0 when either has no area)."""
    import cv2

    if a.area_m2() <= 0 or b.area_m2() <= 0:
        return 0.0
    kind, pts = cv2.rotatedRectangleIntersection(a._cv(), b._cv())
    if kind == cv2.INTERSECT_NONE or pts is None or len(pts) < 3:
        return 0.0
    inter = float(cv2.contourArea(cv2.convexHull(pts.astype(np.float32))))
    union = a.area_m2() + b.area_m2() - inter
    return float(np.clip(inter / union, 0.0, 1.0)) if union > 0 else 0.0


def iou_matrix(a: Sequence[Box], b: Sequence[Box]) -> np.ndarray:
    """[len(a), len(b)] rotated IoU."""
    out = np.zeros((len(a), len(b)))
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            out[i, j] = rotated_iou(x, y)
    return out


@dataclass(frozen=True)
class DetectorConfig:
    """The clustering detector (module notes): DBSCAN radius [m] and core size, the radial-velocity weight
    [s] (0: x-y only), the score, the smallest box side [m], the lowest radar-frame z kept [m] (None: all)."""

    eps_m: float = 1.0
    min_samples: int = 3
    doppler_weight_s: float = 0.0
    score: str = "points"
    min_size_m: float = 0.2
    min_z_m: float | None = None

    def __post_init__(self) -> None:
        if self.eps_m <= 0 or self.min_samples < 1 or self.doppler_weight_s < 0 or self.min_size_m < 0:
            raise MmempError(f"DetectorConfig: eps_m > 0, min_samples >= 1, doppler_weight_s >= 0 and min_size_m >= 0 "
                             f"are needed, got {self}")
        if self.score not in ("points", "snr_sum"):
            raise MmempError(f"DetectorConfig: score is 'points' or 'snr_sum', got {self.score!r}")


@dataclass(frozen=True)
class Detection:
    """A detected box with its score, its point count, its points' ghost fraction (None without labels) and the
    indices of its points in the frame's cloud."""

    box: Box
    score: float
    n_points: int
    ghost_fraction: float | None
    points: np.ndarray = field(repr=False)


def detect(cloud, config: DetectorConfig = DetectorConfig()) -> list[Detection]:
    """The detections of one radar cloud (a :class:`~mmemp.pointcloud.PointCloud`, radar frame)."""
    import cv2
    from sklearn.cluster import DBSCAN

    if config.min_z_m is not None:
        keep = np.nonzero(np.asarray(cloud.xyz_m)[:, 2] >= config.min_z_m)[0]
        return [Detection(d.box, d.score, d.n_points, d.ghost_fraction, keep[d.points])
                for d in detect(cloud.select(keep), replace(config, min_z_m=None))]
    xy = np.asarray(cloud.xyz_m, float)[:, :2]
    if len(xy) < config.min_samples:
        return []
    feats = xy if config.doppler_weight_s == 0 else np.column_stack(
        [xy, config.doppler_weight_s * np.asarray(cloud.radial_velocity_mps, float)])
    labels = DBSCAN(eps=config.eps_m, min_samples=config.min_samples).fit(feats).labels_
    cls = cloud.point_class
    snr = np.asarray(cloud.snr_db, float)
    out = []
    for lab in np.unique(labels[labels >= 0]):
        idx = np.nonzero(labels == lab)[0]
        (cx, cy), (w, h), ang = cv2.minAreaRect(xy[idx].astype(np.float32))
        box = Box(float(cx), float(cy), max(float(w), config.min_size_m), max(float(h), config.min_size_m),
                  float(np.radians(ang)))
        score = float(len(idx)) if config.score == "points" else float(snr[idx].sum())
        ghost = None if cls is None else float(np.mean(cls[idx] == 1))
        out.append(Detection(box, score, int(len(idx)), ghost, idx))
    return out


def truth_boxes(actors: Sequence, T_world_radar: np.ndarray, T_world_object: np.ndarray) -> list[Box]:
    """Each actor's footprint (:class:`mmemp.apps.scene.ActorBox`) at its pose ``T_world_object[actor.index]``
    ([objects, 4, 4], one time) as a BEV box of the radar frame ``T_world_radar`` [4, 4]."""
    T_rw = np.linalg.inv(np.asarray(T_world_radar, float))
    out = []
    for a in actors:
        T = T_rw @ np.asarray(T_world_object[a.index], float)
        c = T[:3, :3] @ np.array([a.centre_body_m[0], a.centre_body_m[1], 0.0]) + T[:3, 3]
        yaw = float(np.arctan2(T[1, 0], T[0, 0]))
        out.append(Box(float(c[0]), float(c[1]), a.length_m, a.width_m, yaw))
    return out


@dataclass(frozen=True)
class FrameResult:
    """One frame scored at one IoU threshold: per detection its score, whether it hits a target, whether it is
    ignored (on a don't-care box), whether it is a ghost false alarm; the frame's target count."""

    scores: np.ndarray
    hit: np.ndarray
    ignored: np.ndarray
    n_targets: int


def match_frame(dets: Sequence[Detection], targets: Sequence[Box], dont_care: Sequence[Box] = (),
                iou_threshold: float = 0.5) -> FrameResult:
    """Greedy matching of one frame (module notes): detections in descending score, each takes the unmatched
    target of highest IoU >= ``iou_threshold``; an unmatched detection on a don't-care box is ignored."""
    scores = np.array([d.score for d in dets], float)
    hit = np.zeros(len(dets), bool)
    ignored = np.zeros(len(dets), bool)
    iou = iou_matrix([d.box for d in dets], targets)
    taken = np.zeros(len(targets), bool)
    for i in np.argsort(-scores, kind="stable"):
        if len(targets):
            cand = np.where(taken, -1.0, iou[i])
            j = int(np.argmax(cand))
            if cand[j] >= iou_threshold:
                hit[i] = taken[j] = True
                continue
        if len(dont_care) and iou_matrix([dets[i].box], dont_care).max() >= iou_threshold:
            ignored[i] = True
    return FrameResult(scores, hit, ignored, len(targets))


def average_precision(frames: Sequence[FrameResult]) -> float | None:
    """AP of detections pooled over frames (module notes); None when there is no target."""
    n_targets = sum(f.n_targets for f in frames)
    if n_targets == 0:
        return None
    keep = [~f.ignored for f in frames]
    scores = np.concatenate([f.scores[k] for f, k in zip(frames, keep)]) if frames else np.zeros(0)
    hit = np.concatenate([f.hit[k] for f, k in zip(frames, keep)]) if frames else np.zeros(0, bool)
    if not len(scores):
        return 0.0
    order = np.argsort(-scores, kind="stable")
    tp = np.cumsum(hit[order])
    fp = np.cumsum(~hit[order])
    recall = np.concatenate([[0.0], tp / n_targets])
    precision = np.concatenate([[1.0], tp / np.maximum(tp + fp, 1)])
    precision = np.maximum.accumulate(precision[::-1])[::-1]  # monotone envelope
    return float(np.sum(np.diff(recall) * precision[1:]))


def score_frame(dets: Sequence[Detection], targets: Sequence[Box], dont_care: Sequence[Box] = (),
                iou_thresholds: Sequence[float] = IOU_THRESHOLDS) -> dict:
    """One frame: its :class:`FrameResult` per threshold and its false-alarm counts (at the lowest threshold)."""
    res = {float(t): match_frame(dets, targets, dont_care, t) for t in iou_thresholds}
    low = res[min(res)]
    fa = ~low.hit & ~low.ignored
    ghost = np.array([d.ghost_fraction is not None and d.ghost_fraction > GHOST_MAJORITY for d in dets], bool)
    return {"results": res, "n_detections": len(dets), "n_targets": len(targets),
            "false_alarms": int(fa.sum()), "ghost_false_alarms": int((fa & ghost).sum()),
            "hits": int(low.hit.sum())}


def evaluate_frames(frames: Sequence[dict]) -> dict:
    """Pooled figures of frames scored by :func:`score_frame`: ``ap_30``, ``ap_50`` (AP at IoU 0.3, 0.5),
    ``false_alarms_per_frame``, ``ghost_false_alarms_per_frame``, ``ghost_false_alarm_share`` (ghost false alarms
    over false alarms), the counts."""
    out: dict = {"n_frames": len(frames), "n_targets": int(sum(f["n_targets"] for f in frames)),
                 "n_detections": int(sum(f["n_detections"] for f in frames))}
    if not frames:
        return out
    for t in frames[0]["results"]:
        out[f"ap_{round(100 * t)}"] = average_precision([f["results"][t] for f in frames])
    fa = sum(f["false_alarms"] for f in frames)
    gfa = sum(f["ghost_false_alarms"] for f in frames)
    out.update({"false_alarms": int(fa), "ghost_false_alarms": int(gfa), "false_alarms_per_frame": fa / len(frames),
                "ghost_false_alarms_per_frame": gfa / len(frames), "ghost_false_alarm_share": gfa / fa if fa else None})
    return out
