"""Export a sequence store to MCAP with ROS 2 messages, to open in Foxglove or rviz (via a bag).

Topics (frame ids in brackets)::

    /tf                      tf2_msgs/TFMessage          world -> ego, ego -> radar/camera/imu(/lidar), world -> objects
    /camera/image            sensor_msgs/Image  rgb8     [camera_optical]
    /camera/depth            sensor_msgs/Image  32FC1    [camera_optical], metres (z)
    /camera/instance_id      sensor_msgs/Image  32SC1    [camera_optical]
    /imu                     sensor_msgs/Imu             [imu]
    /radar/truth_cloud       sensor_msgs/PointCloud2     [radar] single-bounce truth points (x y z snr_db object_id)
    /radar/ghosts            sensor_msgs/PointCloud2     [radar] apparent positions of multipath paths
    /radar/rdm               sensor_msgs/Image  mono8    [radar] the range-Doppler map, range down the rows
                                                         (bin 0 at the top), Doppler across (zero at the centre
                                                         column); grey level 0..255 = frame median .. median +
                                                         ``rdm_span_db`` dB
    /detections/NAME         sensor_msgs/PointCloud2     [radar] the points of a points directory (``--points``):
                                                         x y z radial_velocity snr_db class (0 real, 1 ghost,
                                                         2 noise, -1 unlabelled)
    /lidar/points            sensor_msgs/PointCloud2     [lidar] one per scan: x y z intensity ring time object_id
                                                         (LiDAR frame at each point's firing time; ring the beam,
                                                         time the firing time after the scan's start [s])

Timestamps are the sequence clock (seconds from the scenario start) as ROS time.
Written with the ``mcap`` and ``mcap-ros2-support`` packages; ROS itself is not needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

_TIME = "int32 sec\nuint32 nanosec"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id"
_VEC3 = "float64 x\nfloat64 y\nfloat64 z"
_QUAT = "float64 x\nfloat64 y\nfloat64 z\nfloat64 w"
_SEP = "=" * 80


def _msgdef(main: str, deps: dict[str, str]) -> str:
    return main + "".join(f"\n{_SEP}\nMSG: {name}\n{text}" for name, text in deps.items())


IMAGE = _msgdef("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
                "uint32 step\nuint8[] data", {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME})
IMU = _msgdef("std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
              "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
              "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance",
              {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME, "geometry_msgs/Quaternion": _QUAT,
               "geometry_msgs/Vector3": _VEC3})
POINTFIELD = ("uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\n"
              "uint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count")
POINTCLOUD2 = _msgdef("std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n"
                      "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense",
                      {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME,
                       "sensor_msgs/PointField": POINTFIELD})
TFMESSAGE = _msgdef("geometry_msgs/TransformStamped[] transforms",
                    {"geometry_msgs/TransformStamped": "std_msgs/Header header\nstring child_frame_id\n"
                                                       "geometry_msgs/Transform transform",
                     "std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME,
                     "geometry_msgs/Transform": "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation",
                     "geometry_msgs/Vector3": _VEC3, "geometry_msgs/Quaternion": _QUAT})

# optical (x right, y down, z forward) -> camera body (x forward, y left, z up)
T_CAMERA_OPTICAL = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)


def _stamp(t_s: float) -> dict:
    ns = int(round(t_s * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _header(t_s: float, frame: str) -> dict:
    return {"stamp": _stamp(t_s), "frame_id": frame}


def _transform(T: np.ndarray, t_s: float, parent: str, child: str) -> dict:
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return {"header": _header(t_s, parent), "child_frame_id": child,
            "transform": {"translation": dict(zip("xyz", map(float, T[:3, 3]))),
                          "rotation": {"x": x, "y": y, "z": z, "w": w}}}


def _cloud(xyz: np.ndarray, extra: dict[str, np.ndarray], t_s: float, frame: str) -> dict:
    cols = [("x", xyz[:, 0]), ("y", xyz[:, 1]), ("z", xyz[:, 2])] + list(extra.items())
    data = np.stack([np.asarray(c, np.float32) for _, c in cols], axis=1) if len(xyz) else np.zeros((0, len(cols)),
                                                                                                   np.float32)
    fields = [{"name": n, "offset": 4 * i, "datatype": 7, "count": 1} for i, (n, _) in enumerate(cols)]
    return {"header": _header(t_s, frame), "height": 1, "width": len(data), "fields": fields, "is_bigendian": False,
            "point_step": 4 * len(cols), "row_step": 4 * len(cols) * len(data),
            "data": np.ascontiguousarray(data).tobytes(), "is_dense": True}


def _image(arr: np.ndarray, encoding: str, t_s: float) -> dict:
    arr = np.ascontiguousarray(arr)
    h, w = arr.shape[:2]
    return {"header": _header(t_s, "camera_optical"), "height": h, "width": w, "encoding": encoding,
            "is_bigendian": 0, "step": arr.strides[0], "data": arr.tobytes()}


def _rdm_image(rdm_db: np.ndarray, span_db: float) -> np.ndarray:
    """An RDM [R, D] as mono8: 0 at the frame's median (the noise floor), 255 at median + ``span_db``."""
    rdm = np.asarray(rdm_db, np.float64)
    floor = float(np.median(rdm))
    return np.clip(np.round((rdm - floor) * (255.0 / span_db)), 0, 255).astype(np.uint8)


def _points_frames(directory: Path) -> dict[int, Path]:
    """Frame index -> file of a points directory (``NNNNNN.npz``, the layout of ``mmemp.pipeline``)."""
    return {int(f.stem): f for f in sorted(Path(directory).glob("[0-9]" * 6 + ".npz"))}


def _detections(path: Path, t_s: float) -> dict:
    """One frame of a points directory as a PointCloud2 (read with numpy alone: no pickle)."""
    with np.load(path, allow_pickle=False) as z:
        xyz = np.asarray(z["xyz_m"], float).reshape(-1, 3)
        n = len(xyz)
        cls = np.full(n, -1.0)
        if "is_multipath" in z.files and z["is_multipath"].shape == (n,):
            cls = np.where(z["is_multipath"], 1.0, 0.0)
            if "is_noise" in z.files and z["is_noise"].shape == (n,):
                cls = np.where(z["is_noise"], 2.0, cls)
        extra = {"radial_velocity": z["radial_velocity_mps"] if "radial_velocity_mps" in z.files else np.zeros(n),
                 "snr_db": z["snr_db"] if "snr_db" in z.files else np.zeros(n), "class": cls}
    return _cloud(xyz, extra, t_s, "radar")


def export_mcap(reader, path: str | Path, min_snr_db: float = 0.0, points: dict[str, str | Path] | None = None,
                rdm_span_db: float = 60.0) -> dict[str, int]:
    """Write ``reader``'s sequence to ``path`` (.mcap); returns the message count per topic.

    Args:
        points: name -> points directory whose frames become ``/detections/NAME``.
        rdm_span_db: the dB span of ``/radar/rdm``'s grey scale above each frame's median.
    """
    from mcap_ros2.writer import Writer

    if not rdm_span_db > 0:
        raise ValueError(f"rdm_span_db must be > 0, got {rdm_span_db}")
    detections = {name: _points_frames(Path(d)) for name, d in (points or {}).items()}

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    man = reader.manifest
    mounts = {name: np.asarray(man[f"T_ego_{name}"]) for name in ("radar", "camera", "imu") if f"T_ego_{name}" in man}
    if "lidar" in man:
        mounts["lidar"] = np.asarray(man["lidar"]["T_ego_lidar"])
    with open(path, "wb") as fh:
        w = Writer(fh)
        schemas = {k: w.register_msgdef(n, d) for k, n, d in (
            ("img", "sensor_msgs/msg/Image", IMAGE), ("imu", "sensor_msgs/msg/Imu", IMU),
            ("pc", "sensor_msgs/msg/PointCloud2", POINTCLOUD2), ("tf", "tf2_msgs/msg/TFMessage", TFMESSAGE))}

        def put(topic: str, schema: str, msg: dict, t_s: float) -> None:
            ns = int(round(t_s * 1e9))
            w.write_message(topic, schemas[schema], msg, log_time=ns, publish_time=ns)
            counts[topic] = counts.get(topic, 0) + 1

        truth = reader.truth("radar") if reader.has("truth/radar/T_world_ego") else None
        for i in reader.complete_frames("radar"):
            t = reader.time_s(i)
            tfs = []
            if truth is not None:
                tfs.append(_transform(truth.T_world_ego[i], t, "world", "ego"))
                tfs += [_transform(T, t, "ego", name) for name, T in mounts.items()]
                tfs.append(_transform(T_CAMERA_OPTICAL, t, "camera", "camera_optical"))
                for j, name in enumerate(reader.object_names):
                    tfs.append(_transform(truth.T_world_object[i, j], t, "world", f"object/{name}"))
            else:
                tfs.append(_transform(reader.T_world_radar(i), t, "world", "radar"))
            put("/tf", "tf", {"transforms": tfs}, t)
            T = reader.T_world_radar(i)
            pt = reader.paths(i)
            keep = pt.snr_db >= min_snr_db
            real = keep & (pt.n_interactions == 1)
            ghost = keep & (pt.n_interactions >= 2)

            def to_radar(xyz, T=T):
                return (np.asarray(xyz, float) - T[:3, 3]) @ T[:3, :3]

            put("/radar/truth_cloud", "pc", _cloud(to_radar(pt.first_point_world_m[real]),
                                                   {"snr_db": pt.snr_db[real], "object_id": pt.objects[real, 0]},
                                                   t, "radar"), t)
            put("/radar/ghosts", "pc", _cloud(to_radar(pt.apparent_position_world_m[ghost]),
                                              {"snr_db": pt.snr_db[ghost], "object_id": pt.objects[ghost, 0]},
                                              t, "radar"), t)
            rdm = _image(_rdm_image(reader.rdm_db(i), rdm_span_db), "mono8", t)
            rdm["header"]["frame_id"] = "radar"
            put("/radar/rdm", "img", rdm, t)
            for name, frames in detections.items():
                if i in frames:
                    put(f"/detections/{name}", "pc", _detections(frames[i], t), t)
        for cam in reader.camera_frames():
            put("/camera/image", "img", _image(cam.rgb, "rgb8", cam.time_s), cam.time_s)
            put("/camera/depth", "img", _image(cam.depth_m.astype(np.float32), "32FC1", cam.time_s), cam.time_s)
            put("/camera/instance_id", "img", _image(cam.instance_id.astype(np.int32), "32SC1", cam.time_s),
                cam.time_s)
        for si in (reader.complete_frames("lidar") if "lidar" in reader.streams else []):
            scan = reader.lidar(si)
            put("/lidar/points", "pc", _cloud(np.asarray(scan.xyz_m, float), {
                "intensity": scan.intensity, "ring": scan.beam, "time": scan.time_offset_s,
                "object_id": scan.object_id}, scan.time_s, "lidar"), scan.time_s)
        if reader.has("imu/t_s"):
            imu = reader.imu()
            cov = [0.0] * 9
            for k, t in enumerate(imu.t_s):
                put("/imu", "imu", {"header": _header(float(t), "imu"),
                                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                                    "orientation_covariance": [-1.0] + [0.0] * 8,
                                    "angular_velocity": dict(zip("xyz", map(float, imu.gyro_radps[k]))),
                                    "angular_velocity_covariance": cov,
                                    "linear_acceleration": dict(zip("xyz", map(float, imu.accel_mps2[k]))),
                                    "linear_acceleration_covariance": cov}, float(t))
        w.finish()
    return counts
