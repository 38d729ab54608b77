"""``simtest view``: a store as one time-synced Rerun recording (spawned viewer or ``.rrd`` file).

What is in it (entities, timelines and the definitions behind the marks) is listed in
:mod:`simtest.view.streams` (the store's own streams) and :mod:`simtest.view.results` (points
directories, refinement marks and reconstructions made by ``mmemp``). ``docs/viewer.md`` has the
design notes. Rerun and mmemp are imported inside the functions, so ``simtest --help`` stays fast
and simtest never needs mmemp unless results are asked for.
"""

from __future__ import annotations

import os
import uuid
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from simtest.errors import StoreError, UsageError

if TYPE_CHECKING:
    import rerun as rr

    from simtest.store import SequenceReader

__all__ = ["RecordingSummary", "load_world", "record_store", "view_command"]

APPLICATION_ID = "simtest"
NO_DISPLAY = "no display to spawn the viewer; use --save FILE.rrd and open it with `rerun FILE.rrd`"


@dataclass
class RecordingSummary:
    """What :func:`record_store` wrote: counts of frames and layers."""

    radar_frames: int
    camera_frames: int
    imu_samples: int
    objects: int
    trajectories: list[str]
    layers: list[str] = field(default_factory=list)  # entity roots of mmemp results
    lidar_scans: int = 0


def load_world(reader: SequenceReader):
    """The :class:`~simtest.world.model.World` of the store's scene (meshes, names, textures).

    The scene file named in the manifest must still hash to the manifest's ``scene_sha256``, so
    the meshes are those the store was simulated with; poses come from the store's truth.
    """
    import hashlib

    from simtest.pipeline import _scenario_with
    from simtest.scenario import load_scene
    from simtest.world.model import build_world

    man = reader.manifest
    scene = Path(str(man.get("scene_file", "")))
    try:
        data = scene.read_bytes()
    except OSError as exc:
        raise StoreError(f"{scene}: the store's scene file is unreadable ({exc.strerror}); the viewer needs it "
                         "for the meshes (restore it or regenerate the store)") from None
    if hashlib.sha256(data).hexdigest() != man.get("scene_sha256"):
        raise StoreError(f"{scene}: changed since the store {reader.root} was made (scene_sha256 differs); "
                         "restore the scene file or regenerate the store")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the scene's warnings were given when the store was made
        scenario = _scenario_with(load_scene(scene), int(man["n_frames"]), int(man["seed"]))
        world = build_world(scenario)
    if world.names() != reader.object_names:
        raise StoreError(f"{scene}: its objects {world.names()[:4]}... are not the store's "
                         f"{reader.object_names[:4]}...; regenerate the store")
    return world


def record_store(rec: rr.RecordingStream, reader: SequenceReader, *, points: list[str] | tuple = (),
                 refine: list[str] | tuple = (), recon: list[str] | tuple = ()) -> RecordingSummary:
    """Log everything of ``reader`` (and the given mmemp result directories) into ``rec``."""
    import rerun as rr

    from simtest.view import streams as S

    frames, times = S.radar_times(reader)
    world = load_world(reader)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    n_obj = S.log_scene(rec, reader, world, frames, times)
    traj = S.log_ego_and_trajectories(rec, reader, frames, times)
    S.log_radar(rec, reader, frames, times)
    n_cam = S.log_camera(rec, reader, times, frames)
    n_imu = S.log_imu(rec, reader)
    summary = RecordingSummary(len(frames), n_cam, n_imu, n_obj, traj, lidar_scans=S.log_lidar(rec, reader, times,
                                                                                                 frames))
    if points or refine or recon:
        from simtest.view.results import log_results

        summary.layers = log_results(rec, reader, world, points=list(points), refine=list(refine),
                                     recon=list(recon))
    return summary


def _check_save_path(path: Path) -> None:
    """One-line UsageError unless ``path`` is a writable ``.rrd`` file path."""
    if path.suffix != ".rrd":
        raise UsageError(f"--save {path}: give a file name ending in .rrd")
    if path.is_dir():
        raise UsageError(f"--save {path}: is a directory; give a file name ending in .rrd")
    try:
        existed = path.exists()
        with open(path, "ab"):
            pass
        if not existed:
            path.unlink()
    except OSError as exc:
        raise UsageError(f"--save {path}: cannot write there ({exc.strerror}); choose a writable path") from None


def _viewer_executable() -> str | None:
    """The ``rerun`` command beside this Python (a virtual environment that is not activated), else None:
    the SDK then searches PATH."""
    import shutil
    import sys

    beside = Path(sys.executable).parent / "rerun"
    return None if shutil.which("rerun") else (str(beside) if beside.is_file() else None)


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def blueprint(reader: SequenceReader | None = None, refine: bool = False, recon: bool = False):
    """Default layout: 3-D world (eye behind and above the radar's first pose), camera (if the store has
    one), RDM, IMU plots (if it has an IMU), and the plots of refinement and reconstruction results."""
    import numpy as np
    import rerun.blueprint as rrb

    eye = None
    frames = reader.complete_frames("radar") if reader is not None else []
    if frames:
        T = reader.T_world_radar(frames[0])
        fwd = np.array([T[0, 0], T[1, 0], 0.0])
        fwd = fwd / max(np.linalg.norm(fwd), 1e-9)
        p = T[:3, 3]
        eye = rrb.EyeControls3D(position=p - 14 * fwd + [0, 0, 9], look_target=p + 14 * fwd, eye_up=[0, 0, 1])
    right, shares = [], []
    if reader is None or reader.complete_frames("camera"):
        right.append(rrb.Tabs(rrb.Spatial2DView(origin="world/camera/image", name="camera",
                                                contents=["world/camera/image/rgb", "world/camera/image/instances"]),
                              rrb.Spatial2DView(origin="world/camera/image", name="depth",
                                                contents=["world/camera/image/depth"])))
        shares.append(3)
    right.append(rrb.Spatial2DView(origin="radar/rdm", name="RDM (red: multipath-dominated cells)"))
    shares.append(2)
    plots = []
    if reader is None or reader.has("imu/t_s"):
        plots += [rrb.TimeSeriesView(origin="imu/accel", name="accelerometer"),
                  rrb.TimeSeriesView(origin="imu/gyro", name="gyro")]
    if refine:
        plots.append(rrb.TimeSeriesView(origin="refine", name="removed points (real, ghost, noise)"))
    if recon:
        plots.append(rrb.TimeSeriesView(origin="recon", name="dynamic feature to truth [m]"))
    if plots:
        right.append(rrb.Horizontal(*plots))
        shares.append(2)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="world (scene, radar points, truth)", eye_controls=eye,
                              contents=["+ world/**", "- world/camera/image/depth", "- world/camera/image/instances"]),
            rrb.Vertical(*right, row_shares=shares),
            column_shares=[3, 2]),
        collapse_panels=True)


def view_command(args) -> int:
    """``simtest view STORE [--points DIR ...] [--refine DIR ...] [--recon DIR ...] [--save FILE.rrd]``."""
    from simtest.store import open_sequence

    save = Path(args.save) if getattr(args, "save", None) else None
    if save is not None:
        _check_save_path(save)
    elif not _has_display():
        raise UsageError(NO_DISPLAY)
    reader = open_sequence(args.store)
    import rerun as rr

    layout = blueprint(reader, refine=bool(getattr(args, "refine", None)), recon=bool(getattr(args, "recon", None)))
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    rec.set_log_time_enabled(False)  # the sequence clock is the only time that means anything here
    partial = save.with_name(save.name + ".part") if save is not None else None
    if partial is not None:
        rec.save(partial, default_blueprint=layout)
    else:
        try:
            rr.spawn(recording=rec, executable_path=_viewer_executable(), default_blueprint=layout)
        except Exception as exc:  # no viewer binary, or it could not start
            raise UsageError(f"cannot start the Rerun viewer ({' '.join(str(exc).split())[:100]}); use --save "
                             "FILE.rrd and open it with `rerun FILE.rrd`") from None
    done = False
    try:
        s = record_store(rec, reader, points=getattr(args, "points", None) or [],
                         refine=getattr(args, "refine", None) or [], recon=getattr(args, "recon", None) or [])
        done = True
    finally:
        rec.flush()
        rec.disconnect()
        if partial is not None:
            if done:
                os.replace(partial, save)  # a file at --save is always a whole recording
            else:
                partial.unlink(missing_ok=True)
    what = (f"{s.radar_frames} radar frames, {s.camera_frames} camera frames, {s.imu_samples} IMU samples, "
            + (f"{s.lidar_scans} LiDAR scans, " if s.lidar_scans else "")
            + f"{s.objects} objects" + (f", {', '.join(s.layers)}" if s.layers else ""))
    print(f"wrote {save}: {what}" if save is not None else f"sent to the viewer: {what}")
    return 0
