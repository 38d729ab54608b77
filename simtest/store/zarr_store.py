"""Sequence store layout (one directory per sequence)::

    manifest.json                   scene hash, seeds, versions, sensor configs, counts (atomic rewrite)
    frames/<stream>/000012.json     record of frame 12 of a stream (radar, camera), written last
    frames/<stream>.json            record of a stream written in one piece (imu, truth)
    data.zarr/                      Zarr v3 group, one chunk per frame along the first axis
      radar/time_s [F], T_world_radar [F,4,4], rd_cube [F,C,R,D] complex64, rdm_db [F,R,D] (dBW)
      truth/cells/energy_real_w, energy_multipath_w, multipath_fraction [F,R,D] float32,
                  dominant_object [F,R,D] int16
      truth/paths/f000012/<field>   per-frame ragged path truth (P varies)
      camera/time_s [Fc], T_world_camera [Fc,4,4], rgb [Fc,H,W,3] uint8, depth_m [Fc,H,W] float32
             (optical z; inf where nothing is hit), instance_id [Fc,H,W] int32 (-1 none)
      imu/time_s [N], gyro_radps, accel_mps2 (+ _true and _bias twins) [N,3]   (IMU frame)
      truth/<stream>/time_s, T_world_ego, v_world_ego, w_world_ego, T_world_object [T,n,4,4],
                  v_world_object, w_world_object [T,n,3]   at every timestamp of each stream

A frame's arrays are written first, then its record by atomic rename, holding the list of
array paths it wrote and a SHA-256 digest of their bytes. A killed run therefore loses at most
the frame in flight, ``--resume`` redoes exactly the frames without a record, and ``verify``
detects any array changed on disk after its record was written.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from dataclasses import asdict, fields
from importlib import metadata
from pathlib import Path

import numpy as np

from simtest.errors import StoreError
from simtest.radar.presets import RadarPreset
from simtest.truth.radar import CellTruth, PathTruth

FORMAT = "simtest-sequence"
FORMAT_VERSION = 2
_CELL_FIELDS = ("energy_real_w", "energy_multipath_w", "multipath_fraction", "dominant_object")


def _atomic_write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=1, sort_keys=True)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def preset_to_dict(p: RadarPreset) -> dict:
    d = asdict(p)
    d["tx_positions_m"] = p.tx_positions_m.tolist()
    d["rx_positions_m"] = p.rx_positions_m.tolist()
    return d


def preset_from_dict(d: dict) -> RadarPreset:
    d = dict(d)
    d["tx_positions_m"] = np.asarray(d["tx_positions_m"], dtype=float)
    d["rx_positions_m"] = np.asarray(d["rx_positions_m"], dtype=float)
    return RadarPreset(**d)


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("mmemp-testbed", "sionna-rt", "mitsuba", "drjit", "numpy", "scipy", "zarr", "trimesh",
                 "highway-env", "finufft"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def _digest(arrays: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


class SequenceWriter:
    """Create or resume a sequence store at ``root``.

    ``manifest`` must hold ``scene_sha256``, ``seed`` and ``n_frames``: a resume with other
    values is refused, so a store never mixes frames of two configurations.
    """

    def __init__(self, root: str | Path, manifest: dict, preset: RadarPreset, resume: bool = False):
        import zarr

        self.root = Path(root)
        self.preset = preset
        man_path = self.root / "manifest.json"
        if man_path.exists():
            old = json.loads(man_path.read_text())
            if not resume:
                raise StoreError(f"{self.root}: a sequence already exists here; pass --resume to continue it "
                                 "or choose another output directory")
            for key in ("scene_sha256", "seed", "n_frames", "format_version"):
                new = FORMAT_VERSION if key == "format_version" else manifest.get(key)
                if old.get(key) != new:
                    raise StoreError(f"{man_path}: cannot resume, '{key}' was {old.get(key)!r} and is now "
                                     f"{new!r}; use a new output directory")
        elif self.root.exists() and any(self.root.iterdir()) and not resume:
            raise StoreError(f"{self.root}: directory is not empty and holds no sequence; choose another -o")
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / "frames").mkdir(exist_ok=True)
        self.manifest = dict(manifest, format=FORMAT, format_version=FORMAT_VERSION,
                             preset=preset_to_dict(preset), versions=package_versions())
        self.group = zarr.open_group(self.root / "data.zarr", mode="a")
        self._write_manifest()

    # -- declarations ------------------------------------------------------------------
    def declare(self, path: str, shape: tuple, dtype: str, fill=0, per_frame: bool = True) -> None:
        """Create array ``path`` (e.g. ``camera/rgb``) unless it exists with this shape."""
        group_path, name = path.rsplit("/", 1)
        group = self.group.require_group(group_path)
        if name in group:
            if tuple(group[name].shape) != tuple(shape):
                raise StoreError(f"{self.root}: array {path} has shape {group[name].shape}, expected {shape}")
            return
        chunks = (1,) + tuple(shape[1:]) if per_frame and len(shape) else tuple(shape)
        group.create_array(name, shape=shape, chunks=chunks, dtype=dtype, fill_value=fill)

    def declare_radar(self, n_frames: int) -> None:
        p = self.preset
        F, C, R, D = n_frames, p.n_virtual, p.samples_per_chirp, p.chirps_per_tx
        self.declare("radar/time_s", (F,), "float64", np.nan)
        self.declare("radar/T_world_radar", (F, 4, 4), "float64", np.nan)
        self.declare("radar/rd_cube", (F, C, R, D), "complex64", 0)
        self.declare("radar/rdm_db", (F, R, D), "float32", np.nan)
        for name in _CELL_FIELDS[:3]:
            self.declare(f"truth/cells/{name}", (F, R, D), "float32", np.nan)
        self.declare("truth/cells/dominant_object", (F, R, D), "int16", -1)
        self.group.require_group("truth").require_group("paths")

    # -- records -----------------------------------------------------------------------
    def _write_manifest(self) -> None:
        self.manifest["frames_complete"] = {s: len(self.done(s)) for s in ("radar", "camera")}
        _atomic_write_json(self.root / "manifest.json", self.manifest)

    def done(self, stream: str) -> set[int]:
        """Indices of the complete frames of ``stream``."""
        return {int(p.stem) for p in (self.root / "frames" / stream).glob("*.json")}

    def stream_done(self, stream: str) -> bool:
        return (self.root / "frames" / f"{stream}.json").exists()

    def write_frame(self, stream: str, index: int, arrays: dict[str, np.ndarray],
                    ragged: dict[str, np.ndarray] | None = None, extra: dict | None = None) -> None:
        """Write element ``index`` of each array path in ``arrays``, ragged arrays whole, record last."""
        g = self.group
        for path, value in arrays.items():
            g[path][index] = value
        for path, value in (ragged or {}).items():
            group_path, name = path.rsplit("/", 1)
            sub = g.require_group(group_path)
            if name in sub:
                del sub[name]
            a = np.asarray(value)
            # zarr refuses zero-length chunks: an empty array (a frame without paths) gets chunks of 1
            arr = sub.create_array(name, shape=a.shape, dtype=a.dtype, chunks=tuple(max(n, 1) for n in a.shape))
            if a.size:
                arr[...] = a
        paths = sorted(arrays)
        rpaths = sorted(ragged or {})
        record = {"stream": stream, "index": index, "arrays": paths, "ragged": rpaths,
                  "digest": _digest([np.asarray(arrays[p]) for p in paths] + [np.asarray(ragged[p]) for p in rpaths]),
                  **(extra or {})}
        (self.root / "frames" / stream).mkdir(exist_ok=True)
        _atomic_write_json(self.root / "frames" / stream / f"{index:06d}.json", record)

    def write_stream(self, stream: str, arrays: dict[str, np.ndarray], extra: dict | None = None) -> None:
        """Write whole arrays (created here) for a stream made in one piece, record last."""
        for path, value in arrays.items():
            a = np.asarray(value)
            group_path, name = path.rsplit("/", 1)
            sub = self.group.require_group(group_path)
            if name in sub:
                del sub[name]
            # zarr refuses zero-length chunks: an empty array (a frame without paths) gets chunks of 1
            arr = sub.create_array(name, shape=a.shape, dtype=a.dtype, chunks=tuple(max(n, 1) for n in a.shape))
            if a.size:
                arr[...] = a
        paths = sorted(arrays)
        record = {"stream": stream, "arrays": paths, "ragged": [],
                  "digest": _digest([np.asarray(arrays[p]) for p in paths]), **(extra or {})}
        _atomic_write_json(self.root / "frames" / f"{stream}.json", record)

    def write_radar_frame(self, index: int, frame) -> None:
        """Write one :class:`~simtest.radar.simulator.RadarFrame`."""
        arrays = {"radar/time_s": np.float64(frame.time_s),
                  "radar/T_world_radar": np.asarray(frame.T_world_radar, dtype=np.float64),
                  "radar/rd_cube": frame.rd_cube, "radar/rdm_db": frame.rdm_db}
        for name in _CELL_FIELDS:
            arrays[f"truth/cells/{name}"] = getattr(frame.cells, name)
        ragged = {f"truth/paths/f{index:06d}/{f.name}": getattr(frame.paths, f.name) for f in fields(PathTruth)}
        self.write_frame("radar", index, arrays, ragged,
                         {"time_s": frame.time_s, "n_paths": int(len(frame.paths.range_m)),
                          "timings_s": frame.timings_s})

    def close(self) -> None:
        self._write_manifest()


class SequenceReader:
    """Read a sequence store. Frame accessors take the frame index of their stream."""

    def __init__(self, root: str | Path):
        import zarr

        self.root = Path(root)
        man = self.root / "manifest.json"
        if not man.exists():
            raise StoreError(f"{self.root}: no manifest.json, not a sequence store "
                             "(make one with `simtest generate SCENE -o DIR`)")
        try:
            self.manifest = json.loads(man.read_text())
        except json.JSONDecodeError as exc:
            raise StoreError(f"{man}: damaged manifest ({exc})") from None
        if self.manifest.get("format") != FORMAT:
            raise StoreError(f"{man}: not a {FORMAT} store")
        if self.manifest.get("format_version") != FORMAT_VERSION:
            raise StoreError(f"{man}: store format {self.manifest.get('format_version')}, this reader reads "
                             f"{FORMAT_VERSION}; regenerate the sequence")
        self.preset = preset_from_dict(self.manifest["preset"])
        self.n_frames = int(self.manifest["n_frames"])
        self.object_names: list[str] = list(self.manifest.get("objects", []))
        try:
            self.group = zarr.open_group(self.root / "data.zarr", mode="r")
        except Exception as exc:
            raise StoreError(f"{self.root / 'data.zarr'}: cannot open ({exc})") from None

    # -- records -----------------------------------------------------------------------
    def complete_frames(self, stream: str = "radar") -> list[int]:
        return sorted(int(p.stem) for p in (self.root / "frames" / stream).glob("*.json"))

    def record(self, index: int, stream: str = "radar") -> dict:
        path = self.root / "frames" / stream / f"{index:06d}.json"
        if not path.exists():
            raise StoreError(f"{self.root}: {stream} frame {index} is not complete (rerun with --resume)")
        return json.loads(path.read_text())

    def has(self, path: str) -> bool:
        try:
            self.group[path]
            return True
        except KeyError:
            return False

    def array(self, path: str, index=...) -> np.ndarray:
        try:
            return np.asarray(self.group[path][index])
        except KeyError:
            raise StoreError(f"{self.root}: the store has no '{path}' (generate it with the sensor enabled)") from None

    # -- radar ---------------------------------------------------------------------------
    def time_s(self, index: int) -> float:
        return float(self.array("radar/time_s", index))

    def T_world_radar(self, index: int) -> np.ndarray:
        return self.array("radar/T_world_radar", index)

    def rd_cube(self, index: int) -> np.ndarray:
        """[C, R, D] complex64."""
        return self.array("radar/rd_cube", index)

    def rdm_db(self, index: int) -> np.ndarray:
        """[R, D] float32 integrated power [dBW]."""
        return self.array("radar/rdm_db", index)

    def cells(self, index: int) -> CellTruth:
        return CellTruth(**{n: self.array(f"truth/cells/{n}", index) for n in _CELL_FIELDS})

    def paths(self, index: int) -> PathTruth:
        g = self.group[f"truth/paths/f{index:06d}"]
        return PathTruth(**{f.name: np.asarray(g[f.name][...]) for f in fields(PathTruth)})

    def truth_cloud(self, index: int, frame: str = "radar") -> dict[str, np.ndarray]:
        """Radar-visible truth cloud of radar frame ``index``, in ``world`` and (if asked) ``radar``."""
        from simtest.truth.radar import radar_truth_cloud

        cloud = radar_truth_cloud(self.paths(index))
        if frame == "radar":
            T = self.T_world_radar(index)
            cloud["xyz_radar_m"] = ((cloud["xyz_world_m"] - T[:3, 3]) @ T[:3, :3]).astype(np.float32)
        return cloud

    # -- camera, imu, truth --------------------------------------------------------------
    def camera(self, index: int):
        """Camera frame ``index`` as a :class:`~simtest.store.frames.CameraFrameData`."""
        from simtest.store.frames import CameraFrameData

        return CameraFrameData(index=index, time_s=float(self.array("camera/time_s", index)),
                               T_world_camera=self.array("camera/T_world_camera", index),
                               rgb=self.array("camera/rgb", index), depth_m=self.array("camera/depth_m", index),
                               instance_id=self.array("camera/instance_id", index),
                               K=np.asarray(self.manifest["camera"]["K"]))

    def imu(self):
        """The whole IMU stream as :class:`~simtest.imu.sim.ImuData` (IMU frame)."""
        from simtest.imu.sim import ImuData

        names = [f.name for f in fields(ImuData)]
        return ImuData(**{n: self.array(f"imu/{n}") for n in names})

    def truth(self, stream: str):
        """Poses and velocities of the ego and every object at each timestamp of ``stream``."""
        from simtest.store.frames import TruthStream

        return TruthStream(**{f.name: self.array(f"truth/{stream}/{f.name}") for f in fields(TruthStream)})

    def radar_frames(self):
        """Yield every complete radar frame as :class:`~simtest.store.frames.RadarFrameData`."""
        from simtest.store.frames import RadarFrameData

        for i in self.complete_frames("radar"):
            yield RadarFrameData(index=i, time_s=self.time_s(i), T_world_radar=self.T_world_radar(i),
                                 rd_cube=self.rd_cube(i), rdm_db=self.rdm_db(i), cells=self.cells(i),
                                 paths=self.paths(i))

    def camera_frames(self):
        for i in self.complete_frames("camera"):
            yield self.camera(i)

    # -- integrity -----------------------------------------------------------------------
    def _check_record(self, rec: dict, index=None) -> bool:
        arrays = [np.asarray(self.group[p][index if index is not None else ...]) for p in rec["arrays"]]
        arrays += [np.asarray(self.group[p][...]) for p in rec["ragged"]]
        return _digest(arrays) == rec["digest"]


def open_sequence(root: str | Path) -> SequenceReader:
    return SequenceReader(root)


def verify_sequence(root: str | Path) -> list[str]:
    """Check a store; returns a list of problems (empty when the store is intact)."""
    problems: list[str] = []
    try:
        reader = SequenceReader(root)
    except StoreError as exc:
        return [str(exc)]
    expected = reader.manifest.get("streams", {"radar": reader.n_frames})
    for stream, count in expected.items():
        if count is None:  # made in one piece
            path = reader.root / "frames" / f"{stream}.json"
            if not path.exists():
                problems.append(f"{stream}: not written; rerun the command with --resume")
                continue
            try:
                if not reader._check_record(json.loads(path.read_text())):
                    problems.append(f"{stream}: data on disk does not match its record (damaged)")
            except Exception as exc:
                problems.append(f"{stream}: unreadable ({type(exc).__name__}: {exc})")
            continue
        done = reader.complete_frames(stream)
        missing = sorted(set(range(count)) - set(done))
        if missing:
            problems.append(f"{stream}: {len(missing)} of {count} frames incomplete (first: {missing[0]}); "
                            "rerun the command with --resume")
        for i in done:
            try:
                if not reader._check_record(reader.record(i, stream), i):
                    problems.append(f"{stream} frame {i}: data on disk does not match its record (damaged)")
            except Exception as exc:  # any decoding failure is damage
                problems.append(f"{stream} frame {i}: unreadable ({type(exc).__name__}: {exc})")
    return problems
