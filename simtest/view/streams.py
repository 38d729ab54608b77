"""The store's own streams in a Rerun recording: scene, poses, camera, RDM, path truth, IMU, LiDAR.

Entities (world frame: x, y on the ground, z up; every pose is the store's)::

    world/objects/<name>          Mesh3D (static, body frame) + Transform3D T_world_object per radar frame
                                  (one static Transform3D when the object never moves)
    world/ego                     Transform3D T_world_ego per radar frame (truth) + axes
    world/trajectories/<name>     LineStrips3D (static): ego and every moving object over the whole sequence
    world/radar                   Transform3D T_world_radar per radar frame; children are in the radar frame
    world/radar/paths/real        Points3D per radar frame: first-interaction points of single-bounce paths
    world/radar/paths/multipath   Points3D per radar frame: apparent positions of paths with >= 2 interactions
    world/camera                  Transform3D T_world_camera per camera frame (body: x forward, y left, z up)
    world/camera/image            Pinhole (static, the store's K) and rgb / depth / instances per camera frame
    radar/rdm/image               Image per radar frame: channel-integrated RDM [dBW], range up, Doppler right
    radar/rdm/multipath           Points2D per radar frame: multipath-dominated cells
    imu/accel, imu/gyro           Scalars [N, 3] (measured), imu/accel_true, imu/gyro_true (without noise)
    world/lidar                   Transform3D T_world_lidar per LiDAR scan (at the scan's start)
    world/lidar/points            Points3D per scan: the measured points (LiDAR frame at each point's firing
                                  time), coloured and labelled by the exact object id of the surface hit

Timelines: ``time`` (the sequence clock, seconds, on every entry) and ``frame`` (the radar frame
index; a camera image carries the index of the last radar frame at or before it). IMU samples are
on ``time`` only.

Paths shown in ``world/radar/paths`` are those with per-path SNR > 0 dB, as in ``simtest preview``;
a *multipath-dominated* RDM cell is the preview's too: at least half of the cell's path energy
arrived over >= 2 interactions, and the cell holds more than 4x (6 dB over) the noise power of one
integrated cell.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from simtest.errors import StoreError

if TYPE_CHECKING:
    import rerun as rr

    from simtest.store import SequenceReader

#: point classes of every radar cloud in the recording (class id -> label, RGB)
CLASSES = {0: ("real", (40, 200, 80)), 1: ("multipath ghost", (235, 50, 40)), 2: ("noise", (150, 150, 150)),
           3: ("unlabelled", (240, 240, 240)), 4: ("radar-visible truth", (60, 140, 255)),
           5: ("multipath path (apparent position)", (255, 80, 220)),
           6: ("reconstructed feature", (255, 200, 0)), 7: ("feature truth", (0, 230, 230)),
           8: ("single-bounce path (first interaction)", (150, 190, 255))}
REAL, GHOST, NOISE, UNLABELLED, TRUTH, MULTIPATH_PATH, FEATURE, FEATURE_TRUTH, SINGLE_PATH = range(9)

#: colours of scene meshes by the camera's texture class (RGB)
_MESH_RGB = {"road": (90, 90, 95), "facade": (205, 190, 160), "vehicle": (200, 60, 60), "person": (240, 150, 60),
             "generic": (170, 170, 180)}
_KIND_RGB = {"car": (200, 60, 60), "truck": (170, 90, 40), "cyclist": (60, 160, 220), "pedestrian": (240, 150, 60)}
MULTIPATH_CELL_FRACTION = 0.5
MULTIPATH_CELL_SNR = 4.0


def rigid(T: np.ndarray):
    """Rerun Transform3D of a [4, 4] rigid transform (parent <- child)."""
    import rerun as rr

    T = np.asarray(T, dtype=float)
    return rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])


def stamp(rec: rr.RecordingStream, time_s: float, frame: int | None = None) -> None:
    """Set the recording's time to ``time_s`` (and the radar ``frame`` index, if given)."""
    rec.reset_time()
    rec.set_time("time", duration=float(time_s))
    if frame is not None:
        rec.set_time("frame", sequence=int(frame))


def radar_times(reader: SequenceReader) -> tuple[list[int], np.ndarray]:
    frames = reader.complete_frames("radar")
    if not frames:
        raise StoreError(f"{reader.root}: the store has no complete radar frame; rerun the generating command "
                         "with --resume")
    return frames, np.array([reader.time_s(i) for i in frames])


def object_colours(reader: SequenceReader, world=None) -> list[tuple[int, int, int]]:
    """One RGB per object of the store (by kind for actors, by texture class for the rest)."""
    kinds = list(reader.manifest.get("object_kinds", []))
    out = []
    for j, _ in enumerate(reader.object_names):
        kind = kinds[j] if j < len(kinds) else "static"
        tex = world.objects[j].texture if world is not None else "generic"
        out.append(_KIND_RGB.get(kind, _MESH_RGB.get(tex, _MESH_RGB["generic"])))
    return out


def log_classes(rec: rr.RecordingStream, entity: str) -> None:
    """The point-class annotation context (:data:`CLASSES`) for ``entity`` and its children."""
    import rerun as rr

    rec.log(entity, rr.AnnotationContext([rr.AnnotationInfo(id=k, label=name, color=rgb)
                                          for k, (name, rgb) in CLASSES.items()]), static=True)


def log_scene(rec: rr.RecordingStream, reader: SequenceReader, world, frames: list[int], times: np.ndarray) -> int:
    """Meshes of every object at its truth pose per radar frame; returns the number of meshes."""
    import rerun as rr

    if not reader.has("truth/radar/T_world_object"):
        raise StoreError(f"{reader.root}: the store has no truth/radar poses; regenerate it")
    truth = reader.truth("radar")
    colours = object_colours(reader, world)
    for j, obj in enumerate(world.objects):
        ent = f"world/objects/{rr.escape_entity_path_part(obj.name)}"
        m = obj.visual_mesh_local
        rec.log(ent, rr.Mesh3D(vertex_positions=np.asarray(m.vertices, np.float32),
                               triangle_indices=np.asarray(m.faces, np.uint32),
                               vertex_normals=np.asarray(m.vertex_normals, np.float32),
                               albedo_factor=(*colours[j], 255)), static=True)
        poses = truth.T_world_object[frames, j]
        if np.allclose(poses, poses[0], atol=1e-9):
            rec.log(ent, rigid(poses[0]), static=True)
            continue
        for k, i in enumerate(frames):
            stamp(rec, times[k], i)
            rec.log(ent, rigid(truth.T_world_object[i, j]))
    return len(world.objects)


def log_ego_and_trajectories(rec: rr.RecordingStream, reader: SequenceReader, frames: list[int],
                             times: np.ndarray) -> list[str]:
    """Ego pose per radar frame and the trajectories (densest truth stream); returns the trajectory names."""
    import rerun as rr

    truth = reader.truth("radar")
    rec.log("world/ego", rr.TransformAxes3D(1.0), static=True)
    for k, i in enumerate(frames):
        stamp(rec, times[k], i)
        rec.log("world/ego", rigid(truth.T_world_ego[i]))
    dense = max((s for s in ("imu", "camera", "radar") if reader.has(f"truth/{s}/time_s")),
                key=lambda s: len(reader.array(f"truth/{s}/time_s")))
    tr = reader.truth(dense)
    names = ["ego"]
    rec.log("world/trajectories/ego", rr.LineStrips3D([tr.T_world_ego[:, :3, 3]], colors=[(255, 255, 255)],
                                                      radii=rr.Radius.ui_points(2.0)), static=True)
    colours = object_colours(reader)
    kinds = list(reader.manifest.get("object_kinds", []))
    for j, name in enumerate(reader.object_names):
        xyz = tr.T_world_object[:, j, :3, 3]
        if np.ptp(xyz, axis=0).max() < 1e-6:
            continue
        rgb = _KIND_RGB.get(kinds[j] if j < len(kinds) else "", colours[j])
        rec.log(f"world/trajectories/{rr.escape_entity_path_part(name)}",
                rr.LineStrips3D([xyz], colors=[rgb], radii=rr.Radius.ui_points(2.0)), static=True)
        names.append(name)
    return names


def multipath_cells(reader: SequenceReader, cells) -> np.ndarray:
    """[R, D] bool: multipath-dominated cells (module notes; the criterion of ``simtest preview``)."""
    from simtest.radar.processing import noise_cell_power_w

    p = reader.preset
    noise_w = p.n_virtual * noise_cell_power_w(p.noise_power_w, p.samples_per_chirp, p.chirps_per_tx)
    frac = np.nan_to_num(np.asarray(cells.multipath_fraction, float))
    return (frac >= MULTIPATH_CELL_FRACTION) & (np.asarray(cells.energy_w, float) > MULTIPATH_CELL_SNR * noise_w)


def doppler_repeat(n_range: int, n_doppler: int) -> int:
    """Image columns per Doppler bin, so that the RDM image is about 2 : 3 (width : height)."""
    return max(1, round(n_range / n_doppler / 1.5))


def rdm_rgb(rdm_db: np.ndarray, vmin_db: float, vmax_db: float, repeat: int = 1) -> np.ndarray:
    """[R, D] dB -> [R, D * repeat, 3] uint8 viridis image, range increasing upwards (row 0 = last bin)."""
    from matplotlib import colormaps

    x = np.clip((np.asarray(rdm_db, float) - vmin_db) / max(vmax_db - vmin_db, 1e-9), 0.0, 1.0)
    return np.repeat((colormaps["viridis"](x[::-1])[..., :3] * 255).astype(np.uint8), repeat, axis=1)


def log_radar(rec: rr.RecordingStream, reader: SequenceReader, frames: list[int], times: np.ndarray) -> None:
    """Radar pose, RDM image with multipath-dominated cells, and the path truth of every radar frame."""
    import rerun as rr

    from simtest.radar.processing import noise_cell_power_w

    p = reader.preset
    noise_db = 10 * np.log10(p.n_virtual * noise_cell_power_w(p.noise_power_w, p.samples_per_chirp, p.chirps_per_tx))
    rdms = {i: reader.rdm_db(i) for i in frames}
    vmax = max(max(float(np.nanmax(r)) for r in rdms.values()), noise_db + 10)
    r_axis, v_axis = p.range_axis_m(), p.velocity_axis_mps()
    R = p.samples_per_chirp
    f = doppler_repeat(R, p.chirps_per_tx)
    rec.log("radar/rdm", rr.TextDocument(
        f"Channel-integrated range-Doppler map [dBW], colour from {noise_db - 3:.1f} to {vmax:.1f} dBW. "
        f"Rows: range bins, {r_axis[0]:.2f} m at the bottom to {r_axis[-1]:.2f} m at the top; columns: Doppler "
        f"bins ({f} image columns each), {v_axis[0]:.2f} m/s on the left to {v_axis[-1]:.2f} m/s on the right "
        "(positive approaching). "
        "Red squares: multipath-dominated cells (>= half the cell's path energy over >= 2 interactions, "
        "cell energy > 6 dB over the noise of one integrated cell)."), static=True)
    log_classes(rec, "world/radar")
    for k, i in enumerate(frames):
        stamp(rec, times[k], i)
        T = reader.T_world_radar(i)
        rec.log("world/radar", rigid(T))
        rec.log("radar/rdm/image", rr.Image(rdm_rgb(rdms[i], noise_db - 3, vmax, f)))
        rr_, dd = np.nonzero(multipath_cells(reader, reader.cells(i)))
        rec.log("radar/rdm/multipath", rr.Points2D(np.stack([(dd + 0.5) * f, R - 1 - rr_ + 0.5], axis=1).reshape(-1, 2),
                                                   colors=[(255, 0, 0)], radii=1.2))
        pt = reader.paths(i)
        visible = pt.snr_db > 0
        single = pt.n_interactions == 1

        def to_radar(xyz, T=T):
            return ((np.asarray(xyz, float).reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]).astype(np.float32)

        real_xyz = to_radar(pt.first_point_world_m[single & visible])
        mp_xyz = to_radar(pt.apparent_position_world_m[~single & visible])
        rec.log("world/radar/paths/real", rr.Points3D(
            real_xyz, class_ids=np.full(len(real_xyz), SINGLE_PATH, np.uint16), radii=rr.Radius.ui_points(1.5),
            show_labels=False))
        rec.log("world/radar/paths/multipath", rr.Points3D(
            mp_xyz, class_ids=np.full(len(mp_xyz), MULTIPATH_PATH, np.uint16), radii=rr.Radius.ui_points(1.5),
            show_labels=False))


def instance_colours(n: int) -> list[tuple[int, int, int]]:
    """``n`` distinct RGB colours (tab20, cycled) for instance masks: mesh colours follow the materials and
    would hide a facade's mask on a facade."""
    from matplotlib import colormaps

    tab = colormaps["tab20"].colors
    return [tuple(int(255 * c) for c in tab[j % len(tab)]) for j in range(n)]


def log_camera(rec: rr.RecordingStream, reader: SequenceReader, radar_t: np.ndarray, radar_frames: list[int]) -> int:
    """Camera pose, pinhole, RGB, depth [m] and instance masks of every camera frame; returns the count."""
    import rerun as rr

    cams = reader.complete_frames("camera")
    if not cams:
        return 0
    c = reader.manifest["camera"]
    rec.log("world/camera/image", rr.Pinhole(image_from_camera=np.asarray(c["K"], float),
                                             resolution=[int(c["width"]), int(c["height"])],
                                             camera_xyz=rr.ViewCoordinates.FLU, image_plane_distance=1.0),
            static=True)
    info = [rr.AnnotationInfo(id=0, label="none", color=(0, 0, 0))]
    colours = instance_colours(len(reader.object_names))
    info += [rr.AnnotationInfo(id=j + 1, label=name, color=colours[j]) for j, name in enumerate(reader.object_names)]
    rec.log("world/camera/image/instances", rr.AnnotationContext(info), static=True)
    for ci in cams:
        cam = reader.camera(ci)
        k = int(np.searchsorted(radar_t, cam.time_s + 1e-9, side="right")) - 1
        stamp(rec, cam.time_s, radar_frames[max(k, 0)])
        rec.log("world/camera", rigid(cam.T_world_camera))
        rec.log("world/camera/image/rgb", rr.Image(cam.rgb))
        depth = np.where(np.isfinite(cam.depth_m), cam.depth_m, 0.0).astype(np.float32)  # 0: nothing hit
        rec.log("world/camera/image/depth", rr.DepthImage(depth, meter=1.0))
        rec.log("world/camera/image/instances", rr.SegmentationImage((cam.instance_id + 1).astype(np.uint16),
                                                                     opacity=0.5))
    return len(cams)


def log_imu(rec: rr.RecordingStream, reader: SequenceReader) -> int:
    """Accelerometer [m/s^2] and gyro [rad/s] plots (IMU frame), measured and true; returns the sample count."""
    import rerun as rr

    if not reader.has("imu/t_s"):
        return 0
    imu = reader.imu()
    t = rr.TimeColumn("time", duration=np.asarray(imu.t_s, float))
    for ent, values, unit in (("imu/accel", imu.accel_mps2, "m/s^2"), ("imu/accel_true", imu.accel_true_mps2, "m/s^2"),
                              ("imu/gyro", imu.gyro_radps, "rad/s"), ("imu/gyro_true", imu.gyro_true_radps, "rad/s")):
        rec.log(ent, rr.SeriesLines(names=[f"{a} [{unit}]" for a in "xyz"],
                                    colors=[(230, 60, 60), (60, 200, 60), (70, 120, 255)]), static=True)
        rec.send_columns(ent, indexes=[t], columns=rr.Scalars.columns(scalars=np.asarray(values, float)))
    return len(imu.t_s)


def log_lidar(rec: rr.RecordingStream, reader: SequenceReader, radar_t: np.ndarray, radar_frames: list[int]) -> int:
    """The LiDAR pose and points of every scan, coloured by exact object id (the camera's instance colours);
    returns the scan count."""
    import rerun as rr

    scans = reader.complete_frames("lidar")
    if not scans:
        return 0
    colours = instance_colours(len(reader.object_names))
    info = [rr.AnnotationInfo(id=0, label="none", color=(120, 120, 120))]
    info += [rr.AnnotationInfo(id=j + 1, label=name, color=colours[j]) for j, name in enumerate(reader.object_names)]
    rec.log("world/lidar/points", rr.AnnotationContext(info), static=True)
    for si in scans:
        scan = reader.lidar(si)
        k = int(np.searchsorted(radar_t, scan.time_s + 1e-9, side="right")) - 1
        stamp(rec, scan.time_s, radar_frames[max(k, 0)])
        rec.log("world/lidar", rigid(scan.T_world_lidar))
        rec.log("world/lidar/points", rr.Points3D(np.asarray(scan.xyz_m, np.float32),
                                                  class_ids=(scan.object_id + 1).astype(np.uint16),
                                                  radii=rr.Radius.ui_points(1.5), show_labels=False))
    return len(scans)
