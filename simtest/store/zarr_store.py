"""Sequence store layout (one directory per sequence)::

    manifest.json                   scene hash, seeds, versions, sensor configs, counts (atomic rewrite)
    manifest.sha256                 SHA-256 of manifest.json, written after it (see simtest.store.manifest)
    frames/<stream>/000012.json     record of frame 12 of a stream (radar, camera), written last
    frames/<stream>.json            record of a stream written in one piece (imu, truth)
    data.zarr/                      Zarr v3 group, one chunk per frame along the first axis
      radar/time_s [F], T_world_radar [F,4,4], rd_cube [F,C,R,D] complex64, rdm_db [F,R,D] (dBW)
      radar/cube_cells/f000012/index [N] int32, values [N,C] complex64   instead of rd_cube where the scene's
                  [store] rd_cube = "cells": the cells of frame 12 whose RDM is above its median + cube_keep_db
      radar/adc_codes [F,C,K,S,2] int16   only with [store] adc = true: the ADC's codes, I then Q
      truth/cells/energy_real_w, energy_multipath_w, multipath_fraction [F,R,D] float32,
                  dominant_object [F,R,D] int16
      truth/paths/f000012/<field>   per-frame ragged path truth (P varies)
      camera/time_s [Fc], T_world_camera [Fc,4,4], rgb [Fc,H,W,3] uint8, depth_m [Fc,H,W] float32
             (optical z; inf where nothing is hit), instance_id [Fc,H,W] int32 (-1 none)
      imu/time_s [N], gyro_radps, accel_mps2 (+ _true and _bias twins) [N,3]   (IMU frame)
      lidar/time_s [S], T_world_lidar [S,4,4]    (only with [sensors.lidar]; a scan's start and the pose then)
      lidar/points/f000012/xyz_m [N,3] float32, intensity [N] float32, beam [N] int16, time_offset_s [N] float32
                  ragged measured points of scan 12, LiDAR frame at each point's firing time
      truth/lidar_points/f000012/object_id [N] int32, xyz_world_m [N,3] float64, incidence_deg, reflectivity [N]
      truth/<stream>/time_s, T_world_ego, v_world_ego, w_world_ego, T_world_object [T,n,4,4],
                  v_world_object, w_world_object [T,n,3]   at every timestamp of each stream

A frame's arrays are written first, then its record by atomic rename, holding the list of
array paths it wrote, a SHA-256 ``digests`` entry per array (of the bytes of the element it
wrote) and one ``digest`` over all of them in record order. A killed run therefore loses at most
the frame in flight, ``--resume`` redoes exactly the frames without a record, and any array
changed on disk after its record was written is caught:

* by :class:`SequenceReader`, on the first access of each (array, frame): a damaged or missing
  chunk, a broken ``zarr.json`` or an edited record ends in one :class:`StoreError` naming the
  stream, frame and array, so no caller computes on altered data (``verify=False`` skips the
  digests, for speed, and keeps the record checks);
* by :func:`verify_sequence`, which checks every array of every frame and lists each problem.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import itertools
import json
import platform
import re
import warnings
from collections.abc import Iterator
from dataclasses import asdict, fields
from importlib import metadata
from numbers import Integral
from pathlib import Path
from typing import Any

import numpy as np

from simtest.errors import StoreError
from simtest.radar.presets import RadarPreset
from simtest.store.manifest import (
    FORMAT,
    FORMAT_VERSION,
    MANIFEST,
    MANIFEST_DIGEST,
    atomic_write_bytes,
    read_manifest,
    write_manifest,
)
from simtest.truth.radar import CellTruth, PathTruth

__all__ = ["FORMAT", "FORMAT_VERSION", "SequenceReader", "SequenceWriter", "open_sequence", "verification",
           "verify_sequence"]

_CELL_FIELDS = ("energy_real_w", "energy_multipath_w", "multipath_fraction", "dominant_object")
_RECORD_NAME = re.compile(r"^(\d{6})\.json$")
_RAGGED = re.compile(r"^(truth/paths|lidar/points|truth/lidar_points|radar/cube_cells)/f(\d{6})/[^/]+$")
#: groups of ragged per-frame arrays (one subgroup fNNNNNN per frame) and the stream whose records cover them
_RAGGED_GROUPS = {"truth/paths": "radar", "lidar/points": "lidar", "truth/lidar_points": "lidar",
                  "radar/cube_cells": "radar"}
#: the ways a store keeps the RD cube (the scene's ``[store] rd_cube``; the manifest's ``store`` entry)
CUBE_MODES = ("full", "cells")


def cube_store(manifest: dict) -> tuple[str, float]:
    """(``rd_cube`` mode, ``cube_keep_db``) of a store's manifest: ("full", 3.0) where it has no ``store`` entry."""
    st = manifest.get("store") or {}
    return str(st.get("rd_cube", "full")), float(st.get("cube_keep_db", 3.0))


def adc_codes(adc: np.ndarray, adc_config) -> np.ndarray:
    """int16 codes [C, K, S, 2] (I, Q) of a quantised ADC cube ``adc`` [C, K, S] complex sqrt(W).

    The ADC (:func:`simtest.radar.hardware.quantise`) puts each rail on the mid-rise levels ``(k + 0.5) step``,
    ``k`` in ``-2^(bits-1) .. 2^(bits-1) - 1``; the code is that ``k`` (two's complement, as a TI ADC's), so
    :func:`adc_from_codes` gives the cube back bit for bit.
    """
    step = adc_config.step
    a = np.asarray(adc)
    codes = np.stack([np.rint(a.real.astype(np.float64) / step - 0.5), np.rint(a.imag.astype(np.float64) / step - 0.5)],
                     axis=-1)
    lo, hi = -(1 << (adc_config.bits - 1)), (1 << (adc_config.bits - 1)) - 1
    if codes.size and (codes.min() < lo or codes.max() > hi):
        raise StoreError(f"ADC codes span {codes.min():.0f} .. {codes.max():.0f}, outside a {adc_config.bits}-bit "
                         "ADC's: the cube is not the output of this ADC")
    return codes.astype(np.int16)


def adc_from_codes(codes: np.ndarray, adc_config) -> np.ndarray:
    """The ADC cube [C, K, S] complex64 sqrt(W) of int16 codes [C, K, S, 2]: each rail ``(code + 0.5) step``,
    computed in float32 and clipped to the top level as the ADC stage computes its levels (the same bits)."""
    step = adc_config.step
    top = adc_config.full_scale - step / 2
    c = np.asarray(codes).astype(np.float32)
    out = np.empty(c.shape[:-1], dtype=np.complex64)
    for rail, part in ((0, out.real), (1, out.imag)):
        np.add(c[..., rail], np.float32(0.5), out=part)
        part *= step
        np.clip(part, -top, top, out=part)
    return out


def kept_cells(rdm_db: np.ndarray, keep_db: float) -> np.ndarray:
    """[N] int32 flat range x Doppler indices (``r * D + d``, ascending) of the cells of ``rdm_db`` [R, D] whose
    value is above the map's median + ``keep_db`` [dB]; the comparison is made in float64."""
    rdm = np.asarray(rdm_db, dtype=np.float64)
    threshold = float(np.median(rdm)) + float(keep_db)
    return np.flatnonzero(rdm.ravel() > threshold).astype(np.int32)


def cube_from_cells(index: np.ndarray, values: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """The dense [C, R, D] complex64 cube of ``values`` [N, C] at flat cells ``index`` [N], zero elsewhere."""
    C, R, D = shape
    cube = np.zeros((C, R * D), dtype=np.complex64)
    cube[:, np.asarray(index, dtype=np.int64)] = np.asarray(values, dtype=np.complex64).T
    return cube.reshape(C, R, D)
#: groups of per-frame arrays (first axis = frame) and the stream whose records cover them
_FRAME_GROUPS = {"radar": "radar", "truth/cells": "radar", "camera": "camera", "lidar": "lidar"}
#: streams written frame by frame, as the manifest's ``frames_complete`` counts them (lidar only where present)
_FRAME_STREAMS = ("radar", "camera")
_VERIFY: contextvars.ContextVar[bool] = contextvars.ContextVar("simtest_store_verify", default=True)


@contextlib.contextmanager
def verification(enabled: bool) -> Iterator[None]:
    """Within the block, readers opened without ``verify=`` check digests iff ``enabled``."""
    token = _VERIFY.set(enabled)
    try:
        yield
    finally:
        _VERIFY.reset(token)


def _atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=1, sort_keys=True).encode())


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:200]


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


def _array_bytes(a) -> bytes:
    return np.ascontiguousarray(a).tobytes()


def _digests(paths: list[str], values: dict[str, np.ndarray]) -> tuple[str, dict[str, str]]:
    """(one digest over every array in ``paths`` order, {path: digest of that array})."""
    joint, each = hashlib.sha256(), {}
    for p in paths:
        b = _array_bytes(np.asarray(values[p]))
        joint.update(b)
        each[p] = hashlib.sha256(b).hexdigest()
    return joint.hexdigest(), each


class SequenceWriter:
    """Create or resume a sequence store at ``root``.

    ``manifest`` must hold ``scene_sha256``, ``seed`` and ``n_frames``: a resume with other
    values is refused, so a store never mixes frames of two configurations. A resume of a store
    whose manifest was edited after it was written is refused too.
    """

    def __init__(self, root: str | Path, manifest: dict, preset: RadarPreset, resume: bool = False):
        import zarr

        self.root = Path(root)
        self.preset = preset
        man_path = self.root / MANIFEST
        if man_path.exists():
            if not resume:
                raise StoreError(f"{self.root}: a sequence already exists here; pass --resume to continue it "
                                 "or choose another output directory")
            old = read_manifest(self.root, interrupted_ok=True)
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
        try:
            self.group = zarr.open_group(self.root / "data.zarr", mode="a")
        except Exception as exc:  # any failure to parse the group metadata is damage
            raise StoreError(f"{self.root / 'data.zarr'}: cannot open ({_one_line(exc)}); use a new output "
                             "directory") from None
        self._frame_arrays: dict[str, object] = {}  # per-frame arrays opened by write_frame
        self.cube_mode, self.cube_keep_db = cube_store(self.manifest)
        self.keep_adc = bool((self.manifest.get("store") or {}).get("adc", False))
        if self.keep_adc and (preset.hardware is None or preset.hardware.adc is None):
            raise StoreError(f"{self.root}: [store] adc = true needs a preset with [hardware.adc]")
        if self.cube_mode not in CUBE_MODES:
            raise StoreError(f"{self.root}: [store] rd_cube is {self.cube_mode!r}; expected one of {CUBE_MODES}")
        self._write_manifest()

    # -- declarations ------------------------------------------------------------------
    def declare(self, path: str, shape: tuple, dtype: str, fill=0, per_frame: bool = True) -> None:
        """Create array ``path`` (e.g. ``camera/rgb``) unless it exists with this shape."""
        group_path, name = path.rsplit("/", 1)
        try:
            group = self.group.require_group(group_path)
            exists = name in group
            old_shape = tuple(group[name].shape) if exists else None
        except Exception as exc:
            raise StoreError(f"{self.root}: array {path} is damaged ({_one_line(exc)}); use a new output "
                             "directory") from None
        if exists:
            if old_shape != tuple(shape):
                raise StoreError(f"{self.root}: array {path} has shape {old_shape}, expected {shape}")
            return
        chunks = (1,) + tuple(shape[1:]) if per_frame and len(shape) else tuple(shape)
        group.create_array(name, shape=shape, chunks=chunks, dtype=dtype, fill_value=fill)

    def declare_radar(self, n_frames: int) -> None:
        p = self.preset
        F, C, R, D = n_frames, p.n_virtual, p.samples_per_chirp, p.chirps_per_tx
        self.declare("radar/time_s", (F,), "float64", np.nan)
        self.declare("radar/T_world_radar", (F, 4, 4), "float64", np.nan)
        if self.cube_mode == "full":
            self.declare("radar/rd_cube", (F, C, R, D), "complex64", 0)
        else:
            self.group.require_group("radar").require_group("cube_cells")
        if self.keep_adc:
            self.declare("radar/adc_codes", (F, C, D, R, 2), "int16", 0)
        self.declare("radar/rdm_db", (F, R, D), "float32", np.nan)
        for name in _CELL_FIELDS[:3]:
            self.declare(f"truth/cells/{name}", (F, R, D), "float32", np.nan)
        self.declare("truth/cells/dominant_object", (F, R, D), "int16", -1)
        self.group.require_group("truth").require_group("paths")

    def declare_lidar(self, n_scans: int) -> None:
        """The per-scan arrays of the LiDAR stream (its points are ragged, written whole per scan)."""
        self.declare("lidar/time_s", (n_scans,), "float64", np.nan)
        self.declare("lidar/T_world_lidar", (n_scans, 4, 4), "float64", np.nan)
        self.group.require_group("lidar").require_group("points")
        self.group.require_group("truth").require_group("lidar_points")

    # -- records -----------------------------------------------------------------------
    def _write_manifest(self) -> None:
        streams = _FRAME_STREAMS + (("lidar",) if "lidar" in self.manifest.get("streams", {}) else ())
        self.manifest["frames_complete"] = {s: len(self.done(s)) for s in streams}
        write_manifest(self.root, self.manifest)

    def done(self, stream: str) -> set[int]:
        """Indices of the complete frames of ``stream``."""
        return {int(m.group(1)) for p in (self.root / "frames" / stream).glob("*.json")
                if (m := _RECORD_NAME.match(p.name))}

    def stream_done(self, stream: str) -> bool:
        return (self.root / "frames" / f"{stream}.json").exists()

    def _frame_array(self, path: str):
        """The per-frame array ``path``, opened once per writer (its metadata is read from the store once)."""
        if path not in self._frame_arrays:
            self._frame_arrays[path] = self.group[path]
        return self._frame_arrays[path]

    def _write_whole(self, path: str, value) -> None:
        group_path, name = path.rsplit("/", 1)
        sub = self.group.require_group(group_path)
        if name in sub:
            del sub[name]
        a = np.asarray(value)
        # one chunk; an empty array (a frame without paths) still needs chunk sides >= 1
        arr = sub.create_array(name, shape=a.shape, dtype=a.dtype, chunks=tuple(max(n, 1) for n in a.shape))
        if a.size:
            arr[...] = a

    def write_frame(self, stream: str, index: int, arrays: dict[str, np.ndarray],
                    ragged: dict[str, np.ndarray] | None = None, extra: dict | None = None) -> None:
        """Write element ``index`` of each array path in ``arrays``, ragged arrays whole, record last.

        The digests are hashed on a thread of their own while the arrays are encoded and written
        (:func:`~simtest.radar.threads.beside`; in this thread with one thread): the same bytes, the same record.
        """
        from simtest.radar.threads import beside

        paths, rpaths = sorted(arrays), sorted(ragged or {})
        values = {**arrays, **(ragged or {})}
        digests = beside(lambda: _digests(paths + rpaths, values))
        for path, value in arrays.items():
            self._frame_array(path)[index] = value
        for path, value in (ragged or {}).items():
            self._write_whole(path, value)
        digest, each = digests()
        record = {"stream": stream, "index": index, "arrays": paths, "ragged": rpaths, "digest": digest,
                  "digests": each, **(extra or {})}
        (self.root / "frames" / stream).mkdir(exist_ok=True)
        _atomic_write_json(self.root / "frames" / stream / f"{index:06d}.json", record)

    def write_stream(self, stream: str, arrays: dict[str, np.ndarray], extra: dict | None = None) -> None:
        """Write whole arrays (created here) for a stream made in one piece, record last."""
        for path, value in arrays.items():
            self._write_whole(path, value)
        paths = sorted(arrays)
        digest, each = _digests(paths, arrays)
        record = {"stream": stream, "arrays": paths, "ragged": [], "digest": digest, "digests": each,
                  **(extra or {})}
        _atomic_write_json(self.root / "frames" / f"{stream}.json", record)

    def write_radar_frame(self, index: int, frame) -> None:
        """Write one :class:`~simtest.radar.simulator.RadarFrame`."""
        arrays = {"radar/time_s": np.float64(frame.time_s),
                  "radar/T_world_radar": np.asarray(frame.T_world_radar, dtype=np.float64),
                  "radar/rdm_db": frame.rdm_db}
        for name in _CELL_FIELDS:
            arrays[f"truth/cells/{name}"] = getattr(frame.cells, name)
        ragged = {f"truth/paths/f{index:06d}/{f.name}": getattr(frame.paths, f.name) for f in fields(PathTruth)}
        if self.keep_adc:
            if frame.adc is None:
                raise StoreError(f"{self.root}: radar frame {index} carries no ADC cube ([store] adc = true: "
                                 "simulate with RadarSimulator(preset, keep_adc=True))")
            arrays["radar/adc_codes"] = adc_codes(frame.adc, self.preset.hardware.adc)
        if self.cube_mode == "full":
            arrays["radar/rd_cube"] = frame.rd_cube
        else:
            idx = kept_cells(frame.rdm_db, self.cube_keep_db)
            C = frame.rd_cube.shape[0]
            ragged[f"radar/cube_cells/f{index:06d}/index"] = idx
            ragged[f"radar/cube_cells/f{index:06d}/values"] = np.ascontiguousarray(
                np.asarray(frame.rd_cube, dtype=np.complex64).reshape(C, -1)[:, idx].T)
        self.write_frame("radar", index, arrays, ragged,
                         {"time_s": frame.time_s, "n_paths": int(len(frame.paths.range_m)),
                          "timings_s": frame.timings_s})

    def write_lidar_scan(self, scan) -> None:
        """Write one :class:`~simtest.lidar.simulator.LidarScan`: its points and their truth, record last."""
        from simtest.lidar.simulator import POINT_FIELDS, POINT_TRUTH_FIELDS

        i = scan.index
        arrays = {"lidar/time_s": np.float64(scan.time_s),
                  "lidar/T_world_lidar": np.asarray(scan.T_world_lidar, dtype=np.float64)}
        ragged = {f"lidar/points/f{i:06d}/{n}": getattr(scan, n) for n in POINT_FIELDS}
        ragged |= {f"truth/lidar_points/f{i:06d}/{n}": getattr(scan, n) for n in POINT_TRUTH_FIELDS}
        t = scan.timings_s or {}
        self.write_frame("lidar", i, arrays, ragged,
                         {"time_s": scan.time_s, "n_points": scan.n_points, "n_rays": int(t.get("rays", 0)),
                          "n_dropped": int(t.get("dropped", 0)),
                          "timings_s": {k: v for k, v in t.items() if k in ("total", "ray_cast")}})

    def close(self) -> None:
        self._write_manifest()


def _owner(path: str) -> tuple[str, int | None, bool]:
    """(stream, frame, per_frame) of array ``path``: per-frame arrays have frame None (any row);
    ragged path truth belongs to one radar frame; other arrays to a stream written whole (stream '')."""
    m = _RAGGED.match(path)
    if m:
        return _RAGGED_GROUPS[m.group(1)], int(m.group(2)), False
    group = path.rsplit("/", 1)[0]
    if group in _FRAME_GROUPS:
        return _FRAME_GROUPS[group], None, True
    return "", None, False


class SequenceReader:
    """Read a sequence store. Frame accessors take the frame index of their stream.

    Every array goes through :meth:`array`, which checks, on the first access of each (array,
    frame), the frame's record (present, well formed, listing the array) and, when ``verify``,
    the SHA-256 of the bytes read against the record's digest. ``verify`` defaults to the
    enclosing :func:`verification` block (on outside any).
    """

    def __init__(self, root: str | Path, verify: bool | None = None):
        import zarr

        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self.verify = _VERIFY.get() if verify is None else bool(verify)
        try:
            self.preset = preset_from_dict(self.manifest["preset"])
        except (TypeError, ValueError) as exc:
            raise StoreError(f"{self.root / MANIFEST}: [preset] not a usable radar preset ({_one_line(exc)})") from None
        self.n_frames = int(self.manifest["n_frames"])
        self.streams: dict[str, int | None] = dict(self.manifest["streams"])
        self.object_names: list[str] = list(self.manifest.get("objects", []))
        try:
            self.group = zarr.open_group(self.root / "data.zarr", mode="r")
        except Exception as exc:  # any failure to parse the group metadata is damage
            raise StoreError(f"{self.root / 'data.zarr'}: cannot open ({_one_line(exc)}); regenerate the "
                             "sequence") from None
        self._records: dict[tuple[str, int | None], dict] = {}
        self._checked: set[tuple[str, int | None]] = set()
        self._whole_owner: dict[str, str] | None = None
        #: how the store keeps the RD cube: "full" (radar/rd_cube) or "cells" (radar/cube_cells, docs/store.md)
        self.cube_mode, self.cube_keep_db = cube_store(self.manifest)

    # -- records -----------------------------------------------------------------------
    def complete_frames(self, stream: str = "radar") -> list[int]:
        """Indices with a record file, within the stream's frame count (stray files are ignored here)."""
        count = self.streams.get(stream)
        if not isinstance(count, int):
            return []
        out = []
        for p in (self.root / "frames" / stream).glob("*.json"):
            m = _RECORD_NAME.match(p.name)
            if m and int(m.group(1)) < count:
                out.append(int(m.group(1)))
        return sorted(out)

    def _record_path(self, stream: str, index: int | None) -> Path:
        frames = self.root / "frames"
        return frames / f"{stream}.json" if index is None else frames / stream / f"{index:06d}.json"

    def record(self, index: int | None, stream: str = "radar") -> dict:
        """The checked record of frame ``index`` of ``stream`` (``index`` None: a stream written whole)."""
        key = (stream, index)
        if key in self._records:
            return self._records[key]
        path = self._record_path(stream, index)
        what = f"{stream} frame {index}" if index is not None else f"stream {stream}"
        count = self.streams.get(stream, "absent")
        if index is not None and not (isinstance(count, int) and 0 <= index < count):
            raise StoreError(f"{self.root}: {what} does not exist (the manifest lists {stream}: {count})")
        if index is None and count is not None:
            raise StoreError(f"{self.root}: the manifest lists no stream '{stream}' written in one piece")
        try:
            rec = json.loads(path.read_text())
        except FileNotFoundError:
            raise StoreError(f"{self.root}: {what} is not complete (rerun the generating command with "
                             "--resume)") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise StoreError(f"{path}: damaged record of {what} ({_one_line(exc)}); delete it and rerun the "
                             "generating command with --resume") from None
        problem = _record_problem(rec, stream, index)
        if problem:
            raise StoreError(f"{path}: damaged record of {what}: {problem}; delete it and rerun the generating "
                             "command with --resume")
        self._records[key] = rec
        return rec

    def has(self, path: str) -> bool:
        try:
            self.group[path]
            return True
        except KeyError:
            return False

    def _node(self, path: str, what: str):
        try:
            return self.group[path]
        except KeyError:
            raise StoreError(f"{self.root}: the store has no '{path}' (generate it with the sensor enabled)") from None
        except Exception as exc:  # unparsable zarr.json
            raise StoreError(f"{self.root}: {what}: array {path} has damaged metadata ({_one_line(exc)}); "
                             "regenerate the sequence") from None

    def _fix(self, stream: str, index: int | None) -> str:
        if index is None and self.streams.get(stream) is not None:  # several frames of a per-frame array
            return f"regenerate the sequence (`simtest verify {self.root}` names the damaged frames)"
        record = self._record_path(stream, index).relative_to(self.root)
        return f"regenerate the sequence, or delete {record} and rerun the generating command with --resume"

    def _read(self, node, path: str, index, stream: str, frame: int | None) -> np.ndarray:
        try:
            return np.asarray(node[index])
        except Exception as exc:  # any decoding failure of a chunk (or a row its metadata lacks) is damage
            what = f"{stream} frame {frame}" if frame is not None else f"stream {stream}"
            raise StoreError(f"{self.root}: {what}: array {path} is unreadable ({_one_line(exc)}); "
                             f"{self._fix(stream, frame)}") from None

    def _check(self, path: str, value: np.ndarray, stream: str, index: int | None) -> None:
        """Refuse ``value`` of ``path`` unless the record of (stream, index) lists it with its digest."""
        rec = self.record(index, stream)
        what = f"{stream} frame {index}" if index is not None else f"stream {stream}"
        digest = rec["digests"].get(path)
        if digest is None:
            raise StoreError(f"{self._record_path(stream, index)}: {what}: array {path} is not in its record "
                             "(the record was edited or the array added later); regenerate the sequence")
        if self.verify and hashlib.sha256(_array_bytes(value)).hexdigest() != digest:
            raise StoreError(f"{self.root}: {what}: array {path} does not match its record's digest (changed "
                             f"on disk after it was written); {self._fix(stream, index)}")
        self._checked.add((path, index))

    def _whole_stream_of(self, path: str) -> str:
        if self._whole_owner is None:
            owner: dict[str, str] = {}
            for stream, count in self.streams.items():
                if count is None and self._record_path(stream, None).exists():
                    for p in self.record(None, stream)["arrays"]:
                        owner[p] = stream
            self._whole_owner = owner
        if path not in self._whole_owner:
            raise StoreError(f"{self.root}: array {path} is not in the record of any stream (incomplete or "
                             "edited store); rerun the generating command with --resume")
        return self._whole_owner[path]

    def array(self, path: str, index=...) -> np.ndarray:
        """Element ``index`` of array ``path`` (an int: that frame's row of a per-frame array), checked
        against its record on first access; StoreError naming the frame and array when damaged."""
        stream, frame, per_frame = _owner(path)
        if per_frame and isinstance(index, Integral):
            node = self._node(path, f"{stream} frame {index}")
            i = int(index) + (node.shape[0] if index < 0 else 0)
            if (path, i) in self._checked:
                return self._read(node, path, i, stream, i)
            self.record(i, stream)  # an incomplete frame is refused before any read
            value = self._read(node, path, i, stream, i)
            self._check(path, value, stream, i)
            return value
        if per_frame:  # several rows: check each complete one
            node = self._node(path, f"stream {stream}")
            whole = self._read(node, path, ..., stream, None)
            for i in self.complete_frames(stream):
                if (path, i) not in self._checked:
                    self._check(path, whole[i], stream, i)
            return whole if index is ... else whole[index]
        if frame is None:
            stream = self._whole_stream_of(path)
        what = f"{stream} frame {frame}" if frame is not None else f"stream {stream}"
        self.record(frame, stream)
        node = self._node(path, what)
        whole = self._read(node, path, ..., stream, frame)
        if (path, frame) not in self._checked:
            self._check(path, whole, stream, frame)
        return whole if index is ... else whole[index]

    # -- radar ---------------------------------------------------------------------------
    def time_s(self, index: int) -> float:
        return float(self.array("radar/time_s", index))

    def T_world_radar(self, index: int) -> np.ndarray:
        return self.array("radar/T_world_radar", index)

    def rd_cube(self, index: int) -> np.ndarray:
        """[C, R, D] complex64; of a ``cells`` store (:attr:`cube_mode`) the kept cells, zero elsewhere."""
        if self.cube_mode == "full":
            return self.array("radar/rd_cube", index)
        index_, values = self.cube_cells(index)
        p = self.preset
        return cube_from_cells(index_, values, (p.n_virtual, p.samples_per_chirp, p.chirps_per_tx))

    def cube_cells(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(flat range x Doppler indices [N] int32, channel vectors [N, C] complex64) of the cells radar frame
        ``index`` keeps; of a ``full`` store every cell. ``np.unravel_index(idx, (R, D))`` gives (r, d)."""
        if self.cube_mode == "full":
            cube = self.array("radar/rd_cube", index)
            return np.arange(cube.shape[1] * cube.shape[2], dtype=np.int32), cube.reshape(cube.shape[0], -1).T
        group = f"radar/cube_cells/f{int(index):06d}"
        return self.array(f"{group}/index"), self.array(f"{group}/values")

    def adc_codes(self, index: int) -> np.ndarray:
        """int16 ADC codes [C, K, S, 2] (I, Q) of radar frame ``index`` (a store made with ``[store] adc = true``);
        :meth:`adc` is the cube they stand for."""
        if not (self.manifest.get("store") or {}).get("adc"):
            raise StoreError(f"{self.root}: the store holds no ADC codes; generate it with [store] adc = true in the "
                             "scene (a preset with [hardware.adc])")
        return self.array("radar/adc_codes", index)

    def adc(self, index: int) -> np.ndarray:
        """[C, K, S] complex64 sqrt(W): the quantised ADC cube of radar frame ``index``, from its codes
        (``range_doppler`` of it is the stored ``rd_cube``)."""
        return adc_from_codes(self.adc_codes(index), self.preset.hardware.adc)

    def cube_cell(self, index: int, range_bin: int, doppler_bin: int) -> np.ndarray:
        """[C] complex64 channel vector of one cell; StoreError when a ``cells`` store did not keep it (never a
        silent zero vector, which would beamform to nothing)."""
        idx, values = self.cube_cells(index)
        D = self.preset.chirps_per_tx
        flat = int(range_bin) * D + int(doppler_bin)
        k = int(np.searchsorted(idx, flat))
        if k == len(idx) or idx[k] != flat:
            raise StoreError(f"{self.root}: radar frame {index}: cell (range {range_bin}, Doppler {doppler_bin}) "
                             f"is not kept (rd_cube = \"cells\": RDM <= median + {self.cube_keep_db:g} dB); "
                             "generate with rd_cube = \"full\" for angles there")
        return values[k]

    def rdm_db(self, index: int) -> np.ndarray:
        """[R, D] float32 integrated power [dBW]; StoreError when it holds values no power map in dB can hold."""
        rdm = self.array("radar/rdm_db", index)
        problem = _rdm_problem(rdm)
        if problem:
            raise StoreError(f"{self.root}: radar frame {index}: array radar/rdm_db {problem}; regenerate the "
                             "sequence")
        return rdm

    def cells(self, index: int) -> CellTruth:
        return CellTruth(**{n: self.array(f"truth/cells/{n}", index) for n in _CELL_FIELDS})

    def paths(self, index: int) -> PathTruth:
        return PathTruth(**{f.name: self.array(f"truth/paths/f{index:06d}/{f.name}") for f in fields(PathTruth)})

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

    # -- lidar ---------------------------------------------------------------------------
    def lidar(self, index: int, truth: bool = True):
        """LiDAR scan ``index`` as a :class:`~simtest.store.frames.LidarScanData`; with ``truth`` False its
        truth fields (object ids, exact points) stay None and no truth array is read."""
        from simtest.lidar.simulator import POINT_FIELDS, POINT_TRUTH_FIELDS
        from simtest.store.frames import LidarScanData

        kw = {n: self.array(f"lidar/points/f{index:06d}/{n}") for n in POINT_FIELDS}
        if truth:
            kw |= {n: self.array(f"truth/lidar_points/f{index:06d}/{n}") for n in POINT_TRUTH_FIELDS}
        return LidarScanData(index=index, time_s=float(self.array("lidar/time_s", index)),
                             T_world_lidar=self.array("lidar/T_world_lidar", index),
                             T_ego_lidar=np.asarray(self.manifest["lidar"]["T_ego_lidar"], dtype=np.float64), **kw)

    def lidar_scans(self, truth: bool = True):
        """Yield every complete LiDAR scan (:meth:`lidar`)."""
        for i in self.complete_frames("lidar"):
            yield self.lidar(i, truth=truth)


#: the dB values a stored map may hold (the writer's floor is -300 dBW); beyond, the powers ``10 ** (dB / 10)``
#: the methods compute overflow (past 3082 dB) and a frame would silently mark nothing
RDM_DB_RANGE = (-3100.0, 1000.0)


def _rdm_problem(rdm: np.ndarray) -> str | None:
    """What makes ``rdm`` no power map in dB (NaN, inf, or values outside :data:`RDM_DB_RANGE`), or None."""
    a = np.asarray(rdm, dtype=np.float64)
    if not a.size:
        return None
    if not np.all(np.isfinite(a)):
        return "holds NaN or infinite values"
    lo, hi = RDM_DB_RANGE
    if a.min() < lo or a.max() > hi:
        return f"holds {a.min():.6g} to {a.max():.6g}, outside {lo:g} to {hi:g} dB (not a power map in dB)"
    return None


def _record_problem(rec: Any, stream: str, index: int | None) -> str | None:
    """What makes ``rec`` unusable as the record of (stream, index), or None."""
    if not isinstance(rec, dict):
        return f"a JSON {type(rec).__name__}, not an object"
    if rec.get("stream") != stream:
        return f"[stream] is {rec.get('stream')!r}, expected {stream!r}"
    if index is not None and rec.get("index") != index:
        return f"[index] is {rec.get('index')!r}, expected {index}"
    for key in ("arrays", "ragged"):
        v = rec.get(key)
        if not (isinstance(v, list) and all(isinstance(p, str) for p in v)):
            return f"[{key}] is not a list of array paths"
    digests = rec.get("digests")
    if not (isinstance(digests, dict) and all(isinstance(d, str) for d in digests.values())):
        return "[digests] is not an object of array path -> SHA-256"
    if set(digests) != set(rec["arrays"]) | set(rec["ragged"]):
        return "[digests] does not list exactly the record's arrays"
    if not isinstance(rec.get("digest"), str):
        return "[digest] missing"
    return None


def open_sequence(root: str | Path, verify: bool | None = None) -> SequenceReader:
    return SequenceReader(root, verify=verify)


def _stray_files(reader: SequenceReader) -> list[str]:
    """Entries under frames/ that are no record of the manifest's streams."""
    frames = reader.root / "frames"
    if not frames.is_dir():
        return [f"{frames}: missing; rerun the generating command with --resume"]
    out = []
    for entry in sorted(frames.iterdir()):
        name = entry.name
        if entry.is_file() and name.endswith(".json") and reader.streams.get(name[:-5], 0) is None:
            continue
        count = reader.streams.get(name)
        if entry.is_dir() and isinstance(count, int):
            for f in sorted(entry.iterdir()):
                m = _RECORD_NAME.match(f.name)
                if not (f.is_file() and m and int(m.group(1)) < count):
                    out.append(f"{f}: stray file (not a record of one of the {count} {name} frames); remove it")
            continue
        out.append(f"{entry}: stray {'directory' if entry.is_dir() else 'file'} (no stream of the manifest); "
                   "remove it")
    return out


#: what the store root holds: the store's own entries, and what the simulator's and mmEMP's commands write there by
#: default (points directories, label matrices, reconstructions, odometry, reports, previews, MCAP and Rerun exports)
_ROOT_ENTRIES = frozenset({MANIFEST, MANIFEST_DIGEST, "frames", "data.zarr"})
_OUTPUT_DIRS = frozenset({"points", "labels", "recon", "odometry", "report"})
_OUTPUT_SUFFIXES = (".png", ".mcap", ".rrd")
#: index files of an output directory written with ``-o`` inside the store (points or cells directories, reports)
_OUTPUT_INDEXES = ("points.json", "cells.json", "README.md")


def _root_strays(root: Path) -> list[str]:
    """Entries of the store root that are neither the store's own nor an output the commands write into it."""
    out = []
    for entry in sorted(root.iterdir()):
        name = entry.name
        if name in _ROOT_ENTRIES:
            continue
        if name.endswith(".tmp"):
            out.append(f"{entry}: left by an interrupted write; rerun the generating command with --resume, or "
                       "remove it")
        elif entry.is_dir() and not entry.is_symlink():
            if name not in _OUTPUT_DIRS and not any((entry / f).is_file() for f in _OUTPUT_INDEXES):
                out.append(f"{entry}: stray directory (not part of the store, nor an output written into it); "
                           "remove it or move it out of the store")
        elif not (entry.is_file() and name.endswith(_OUTPUT_SUFFIXES)):
            out.append(f"{entry}: stray file (not part of the store, nor an output written into it); remove it or "
                       "move it out of the store")
    return out


def _chunk_files(meta: dict) -> set[str] | None:
    """Relative paths of every chunk file an array of Zarr v3 metadata ``meta`` may hold; None when unknown."""
    try:
        shape = [int(n) for n in meta["shape"]]
        chunks = [int(n) for n in meta["chunk_grid"]["configuration"]["chunk_shape"]]
        enc = meta.get("chunk_key_encoding", {"name": "default"})
        sep = (enc.get("configuration") or {}).get("separator", "/")
    except (KeyError, TypeError, ValueError, AttributeError):
        return None
    if enc.get("name") != "default" or sep not in ("/", ".") or len(chunks) != len(shape) or min(chunks, default=1) < 1:
        return None
    grid = [-(-n // c) for n, c in zip(shape, chunks)]
    if np.prod(grid, dtype=np.float64) > 10_000_000:
        return None
    return {sep.join(["c", *map(str, k)]) for k in itertools.product(*(range(g) for g in grid))}


def _zarr_strays(reader: SequenceReader, expected: set[str]) -> list[str]:
    """Folders and files under ``data.zarr/`` that no record or declared array accounts for.

    ``expected``: the array paths the store may hold. An expected array's damaged ``zarr.json`` is left to the
    readers of its frames, which name it; anything else with one is listed here, as is any chunk file outside its
    array's chunk grid and any file or folder that is neither a Zarr node nor a chunk.
    """
    base = reader.root / "data.zarr"
    groups = {""} | {"/".join(a.split("/")[:k]) for a in expected for k in range(1, a.count("/") + 1)}
    out: list[str] = []

    def walk(d: Path, rel: str) -> None:
        meta_path = d / "zarr.json"
        try:
            meta = json.loads(meta_path.read_text())
            kind = meta.get("node_type") if isinstance(meta, dict) else None
        except FileNotFoundError:
            out.append(f"{d}: stray directory in data.zarr (no zarr.json: not an array or group of the store); "
                       "remove it")
            return
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            kind = "damaged"
        if rel in expected:  # its readers name damaged metadata and chunks of frames
            if kind == "array" and (allowed := _chunk_files(meta)) is not None:
                for f in sorted(x for x in d.rglob("*") if not x.is_dir()):
                    key = f.relative_to(d).as_posix()
                    if key != "zarr.json" and key not in allowed:
                        out.append(f"{f}: stray file in array {rel} (not one of its chunks); remove it")
            return
        if kind != "group" or rel not in groups:
            what = {"array": "array (in no record of the store)", "group": "group (holding no array of the store)",
                    "damaged": "array or group, with a damaged zarr.json"}.get(str(kind), "folder, not a Zarr node")
            out.append(f"{d}: stray {what} in data.zarr; remove it")
            return
        for child in sorted(d.iterdir()):
            if child.is_dir() and not child.is_symlink():
                walk(child, f"{rel}/{child.name}" if rel else child.name)
            elif child.name != "zarr.json":
                out.append(f"{child}: stray file in data.zarr group {rel or '/'}; remove it")

    if base.is_dir():
        walk(base, "")
    return out


def _expected_arrays(reader: SequenceReader) -> set[str]:
    """Array paths a store may hold: those its records list, the per-frame arrays it declares, and the ragged
    arrays of a frame whose record is not written yet (an interrupted frame)."""
    expected = set()
    for stream, count in reader.streams.items():
        if count is None:
            if reader._record_path(stream, None).exists():
                with contextlib.suppress(StoreError):
                    expected |= set(reader.record(None, stream)["arrays"])
            continue
        for i in reader.complete_frames(stream):
            with contextlib.suppress(StoreError):
                rec = reader.record(i, stream)
                expected |= set(rec["arrays"]) | set(rec["ragged"])
        expected |= set(_frame_arrays(reader, stream))
    for group, stream in _RAGGED_GROUPS.items():
        paths = reader.root / "data.zarr" / group
        count = reader.streams.get(stream)
        if paths.is_dir() and isinstance(count, int):
            done = set(reader.complete_frames(stream))
            for d in paths.iterdir():
                m = re.fullmatch(r"f(\d{6})", d.name)
                if m and int(m.group(1)) < count and int(m.group(1)) not in done and d.is_dir():
                    expected |= {f"{group}/{d.name}/{a.name}" for a in d.iterdir() if a.is_dir()}
    return expected


def _frame_arrays(reader: SequenceReader, stream: str) -> list[str]:
    """Paths of the per-frame arrays of ``stream`` present in the Zarr group."""
    out = []
    for group, owner in _FRAME_GROUPS.items():
        if owner != stream:
            continue
        try:
            with warnings.catch_warnings():  # a folder that is no Zarr node: verify names it (_zarr_strays)
                warnings.simplefilter("ignore")
                out += [f"{group}/{name}" for name in reader.group[group].array_keys()]
        except Exception:  # absent group, or damaged metadata, which reading each array reports
            pass
    return sorted(out)


def verify_sequence(root: str | Path) -> list[str]:
    """Check a store; returns a list of problems, one line each (empty when the store is intact).

    Checked: the manifest (digest and structure), stray entries in the store root (anything but the
    store's own and the outputs the commands write there), under ``frames/`` and under ``data.zarr/``
    (arrays and groups in no record, broken ``zarr.json`` of such folders, chunk files outside their
    array's grid), every record, that every per-frame array is in its frames' records, the digest of
    every array of every complete frame and stream, each record's combined ``digest`` over its
    arrays, and that every radar map is one in dB (finite, within :data:`RDM_DB_RANGE`).
    """
    try:
        reader = SequenceReader(root, verify=True)
    except StoreError as exc:
        return [str(exc)]
    problems = _root_strays(reader.root) + _stray_files(reader)
    problems += _zarr_strays(reader, _expected_arrays(reader))
    for stream, count in reader.streams.items():
        if count is None:  # made in one piece
            if not reader._record_path(stream, None).exists():
                problems.append(f"{stream}: not written; rerun the command with --resume")
                continue
            try:
                rec = reader.record(None, stream)
            except StoreError as exc:
                problems.append(str(exc))
                continue
            problems += _check_arrays(reader, rec, stream, None)
            continue
        done = reader.complete_frames(stream)
        missing = sorted(set(range(count)) - set(done))
        if missing:
            problems.append(f"{stream}: {len(missing)} of {count} frames incomplete (first: {missing[0]}); "
                            "rerun the command with --resume")
        expected = _frame_arrays(reader, stream)
        for i in done:
            try:
                rec = reader.record(i, stream)
            except StoreError as exc:
                problems.append(str(exc))
                continue
            for path in sorted(set(expected) - set(rec["arrays"])):
                problems.append(f"{reader._record_path(stream, i)}: {stream} frame {i}: array {path} is not in "
                                "its record; regenerate the sequence")
            problems += _check_arrays(reader, rec, stream, i)
    return problems


def _check_arrays(reader: SequenceReader, rec: dict, stream: str, index: int | None) -> list[str]:
    """Problems of the arrays of one record: each against its digest, all of them against the record's combined
    ``digest`` (in record order, as the writer made it), and a radar map's values."""
    problems, joint = [], hashlib.sha256()
    for path in rec["arrays"] + rec["ragged"]:
        try:
            value = reader.array(path, index if index is not None and path in rec["arrays"] else ...)
        except StoreError as exc:
            problems.append(str(exc))
            continue
        joint.update(_array_bytes(value))
        if path == "radar/rdm_db" and (problem := _rdm_problem(value)):
            problems.append(f"{reader.root}: radar frame {index}: array radar/rdm_db {problem}; regenerate the "
                            "sequence")
    if not problems and joint.hexdigest() != rec["digest"]:
        what = f"{stream} frame {index}" if index is not None else f"stream {stream}"
        problems.append(f"{reader._record_path(stream, index)}: {what}: [digest] does not match its arrays (the "
                        f"record was edited); {reader._fix(stream, index)}")
    return problems
