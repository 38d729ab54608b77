"""COLMAP as the conventional multi-view reconstruction: SIFT, matching, triangulation with known poses.

A conventional baseline from a real tool beside the testbed's own (:data:`mmemp.recon.pipeline.CONVENTIONAL`):
COLMAP (Schoenberger & Frahm 2016, through the ``pycolmap`` bindings) reconstructs the camera
sequence of a store as every SfM system does, treating the scene as rigid:

1. SIFT features of every camera frame (the gray images of :class:`~mmemp.recon.inputs.ReconInputs`),
   one PINHOLE camera with the store's intrinsics;
2. matching (exhaustive, or sequential within an overlap) with COLMAP's two-view geometric
   verification, which keeps the matches consistent with one epipolar geometry per image pair;
3. ``triangulate_points`` on a reconstruction whose frames carry the *given* camera poses (the
   pose source of the inputs: the VI stand-in, or the exact poses), fixed: COLMAP triangulates
   the verified tracks, merges and completes them, and filters by reprojection error and
   triangulation angle. No bundle adjustment of the poses.

What it sees and what it does not: the images, the intrinsics and the poses only; no instance masks
(movable objects are triangulated as if they were static, as in the testbed's conventional
source) and no depth. The instance masks are read afterwards only to tell which segment a point's
observations lie on (majority of its observations), as the testbed's tracker labels its tracks.

Pixel convention: the testbed's ``K`` puts pixel centres at integers (OpenCV,
:mod:`simtest.camera.intrinsics`); COLMAP puts them at ``+0.5``. The principal point is shifted by
half a pixel on the way in and every keypoint by half a pixel on the way out.

Output: a :class:`~mmemp.recon.pipeline.Reconstruction` with one source, ``colmap``, whose tracks
are COLMAP's 3-D points (uv: each point's observations, NaN elsewhere) and whose frames hold, per
radar frame, the points observed in the current camera view (velocity zero), exactly the form of the
conventional source, so :func:`mmemp.recon.evaluate.evaluate` scores it against the exact feature truth.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmemp.recon.features import Tracks
from mmemp.recon.geometry import optical_poses
from mmemp.recon.inputs import ReconInputs
from mmemp.recon.pipeline import FramePoints, ReconConfig, Reconstruction
from mmemp.recon.triangulate import Triangulation

__all__ = ["COLMAP", "ColmapConfig", "ColmapPoints", "colmap_points", "colmap_reconstruction"]

COLMAP = "colmap"


@dataclass(frozen=True)
class ColmapConfig:
    """COLMAP's settings (its own defaults unless named).

    Attributes:
        matcher: ``exhaustive`` (every image pair) or ``sequential`` (each image with the next ``overlap``).
        overlap: sequential matcher's neighbours.
        max_num_features: SIFT features per image.
        min_tri_angle_deg: smallest triangulation angle a 3-D point keeps (COLMAP default 1.5).
        max_reproj_error_px: largest reprojection error of an observation that is kept (COLMAP default 4).
        threads: CPU threads of extraction and matching.
        quiet: keep COLMAP's info and warning lines off stderr (its errors still show).
    """

    matcher: str = "exhaustive"
    overlap: int = 10
    max_num_features: int = 8192
    min_tri_angle_deg: float = 1.5
    max_reproj_error_px: float = 4.0
    threads: int = 2
    quiet: bool = True

    def __post_init__(self) -> None:
        if self.matcher not in ("exhaustive", "sequential"):
            raise ValueError(f"matcher must be 'exhaustive' or 'sequential', got {self.matcher!r}")


@dataclass(frozen=True)
class ColmapPoints:
    """COLMAP's 3-D points (P) and their observations over the F camera frames of the inputs.

    Attributes:
        X_world: [P, 3] points in the pose source's world [m].
        uv: [P, F, 2] observations (testbed pixel convention), NaN where the point is not observed.
        error_px: [P] COLMAP's mean reprojection error of each point [px].
        summary: counts of the run (images, features and those on movable segments, matches, points,
            observations, mean reprojection error).
    """

    X_world: np.ndarray
    uv: np.ndarray
    error_px: np.ndarray
    summary: dict


def colmap_points(inputs: ReconInputs, config: ColmapConfig = ColmapConfig(),
                  work_dir: str | Path | None = None) -> ColmapPoints:
    """Run COLMAP on the camera frames of ``inputs`` with the poses of its pose source held fixed.

    ``work_dir`` receives COLMAP's images, database and model (a temporary folder, removed, if None).
    """
    import cv2
    import pycolmap

    tmp = work_dir is None
    work = Path(tempfile.mkdtemp(prefix="colmap-")) if tmp else Path(work_dir)
    level = pycolmap.logging.minloglevel
    if config.quiet:
        pycolmap.logging.minloglevel = 2  # restored below: COLMAP's log level is process-wide
    try:
        if work.exists() and not tmp:
            shutil.rmtree(work)
        (work / "images").mkdir(parents=True)
        names = [f"{i:06d}.png" for i in range(len(inputs.gray))]
        for n, g in zip(names, inputs.gray):
            cv2.imwrite(str(work / "images" / n), g)
        db_path = work / "database.db"
        K = inputs.K
        params = (K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5)  # fx, fy, cx, cy in COLMAP's pixel convention
        reader = pycolmap.ImageReaderOptions(camera_model="PINHOLE",
                                             camera_params=",".join(repr(float(x)) for x in params))
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.num_threads = config.threads
        extraction.sift.max_num_features = config.max_num_features
        pycolmap.extract_features(db_path, work / "images", image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)
        matching = pycolmap.FeatureMatchingOptions()
        matching.num_threads = config.threads
        if config.matcher == "exhaustive":
            pycolmap.match_exhaustive(db_path, matching_options=matching, device=pycolmap.Device.cpu)
        else:
            pairing = pycolmap.SequentialPairingOptions()
            pairing.overlap = config.overlap
            pycolmap.match_sequential(db_path, matching_options=matching, pairing_options=pairing,
                                      device=pycolmap.Device.cpu)
        T_world_cv = optical_poses(inputs.pose_source.poses(inputs.camera_times_s))
        db = pycolmap.Database.open(db_path)
        try:
            cameras = db.read_all_cameras()
            images = db.read_all_images()
            n_features = int(sum(db.num_keypoints_for_image(im.image_id) for im in images))
            n_matches = int(db.num_matches())
            # diagnostic only (the masks never enter COLMAP): how many features lie on movable segments
            on_movable = 0
            for im in images:
                kp = np.asarray(db.read_keypoints(im.image_id))[:, :2] - 0.5
                seg = inputs.seg[names.index(im.name)]
                u = np.clip(np.rint(kp[:, 0]).astype(int), 0, seg.shape[1] - 1)
                v = np.clip(np.rint(kp[:, 1]).astype(int), 0, seg.shape[0] - 1)
                on_movable += int((seg[v, u] >= 0).sum())
        finally:
            db.close()
        if len(cameras) != 1:
            raise RuntimeError(f"COLMAP made {len(cameras)} cameras for one camera stream")
        rec = pycolmap.Reconstruction()
        rec.add_camera_with_trivial_rig(cameras[0])
        frame_of = {}
        for im in images:
            f = names.index(im.name)
            frame_of[im.image_id] = f
            cam_from_world = np.linalg.inv(T_world_cv[f])[:3, :4]
            rec.add_image_with_trivial_frame(pycolmap.Image(name=im.name, camera_id=im.camera_id, image_id=im.image_id),
                                             pycolmap.Rigid3d(cam_from_world))
        options = pycolmap.IncrementalPipelineOptions()
        options.triangulation.min_angle = config.min_tri_angle_deg
        options.mapper.filter_min_tri_angle = config.min_tri_angle_deg
        options.mapper.filter_max_reproj_error = config.max_reproj_error_px
        out = pycolmap.triangulate_points(rec, db_path, work / "images", work / "sparse", options=options)
        P = out.num_points3D()
        F = len(names)
        X = np.full((P, 3), np.nan)
        uv = np.full((P, F, 2), np.nan)
        err = np.full(P, np.nan)
        for i, (_, p) in enumerate(sorted(out.points3D.items())):
            X[i] = p.xyz
            err[i] = p.error
            for el in p.track.elements:
                image = out.images[el.image_id]
                uv[i, frame_of[el.image_id]] = np.asarray(image.points2D[el.point2D_idx].xy) - 0.5
        summary = {"images": len(images), "features": n_features, "features_on_movable_segments": on_movable,
                   "matches": n_matches, "points": int(P),
                   "observations": int(np.isfinite(uv[..., 0]).sum()),
                   "mean_reprojection_error_px": float(np.mean(err)) if P else None}
        return ColmapPoints(X, uv, err, summary)
    finally:
        pycolmap.logging.minloglevel = level
        if tmp:
            shutil.rmtree(work, ignore_errors=True)


def _labels(uv: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """[P] segment of each point: the majority of the instance labels under its observations (-1 background)."""
    F, H, W = seg.shape
    out = np.full(len(uv), -1, np.int32)
    for i in range(len(uv)):
        f = np.nonzero(np.isfinite(uv[i, :, 0]))[0]
        u = np.clip(np.rint(uv[i, f, 0]).astype(int), 0, W - 1)
        v = np.clip(np.rint(uv[i, f, 1]).astype(int), 0, H - 1)
        lab = seg[f, v, u]
        vals, counts = np.unique(lab, return_counts=True)
        out[i] = vals[np.argmax(counts)]
    return out


def colmap_reconstruction(inputs: ReconInputs, config: ColmapConfig = ColmapConfig(),
                          work_dir: str | Path | None = None, points: ColmapPoints | None = None) -> Reconstruction:
    """COLMAP's points per radar frame as a one-source :class:`Reconstruction` (source ``colmap``).

    Each radar frame's current view is the camera frame nearest its time (as in
    :func:`mmemp.recon.pipeline.reconstruct`); its points are the COLMAP points observed there.
    """
    pts = colmap_points(inputs, config, work_dir) if points is None else points
    label = _labels(pts.uv, inputs.seg)
    tracks = Tracks(uv=pts.uv, uv_tracked=pts.uv, label=label, times_s=np.asarray(inputs.camera_times_s))
    n = len(label)
    obs = np.isfinite(pts.uv[..., 0])
    static = Triangulation(X_world=pts.X_world, ok=np.ones(n, bool), reason=np.full(n, "", dtype=object),
                           n_obs=obs.sum(1), parallax_deg=np.full(n, np.nan), rms_px=pts.error_px)
    frames = []
    for ridx, t_r in zip(inputs.radar_indices, inputs.radar_times_s):
        k = int(np.argmin(np.abs(inputs.camera_times_s - t_r)))
        sel = np.nonzero(obs[:, k])[0]
        frames.append(FramePoints(source=COLMAP, index=int(ridx), time_s=float(t_r), camera_frame=k,
                                  points_world=pts.X_world[sel], velocity_world=np.zeros((len(sel), 3)),
                                  object_id=label[sel].astype(np.int32), track_id=sel.astype(np.int64),
                                  dynamic=np.zeros(len(sel), bool)))
    return Reconstruction(inputs=inputs, config=ReconConfig(variants=()), tracks=tracks, static=static,
                          static_tracks=np.arange(n), frames={COLMAP: frames})
