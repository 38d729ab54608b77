"""mmEMP's public layout (the paper's released frames and the training code that reads them).

Layout of one sequence folder, as in the public repository and ``shared/data/mmemp-real``::

    data/NNNNN.mat     MATLAB v5, key ``DopplerFFTOutinte``: float64 [256 range, 64 Doppler], the
                       channel-integrated range-Doppler map in dB of an arbitrary reference
                       (recorded floor about 92 dB); zero Doppler at column 32 (``D // 2``)
    label/NNNNN.mat    key ``binary_matrix``: int64 0/1 [256, 64], one per data file, same name
    vinspointcloudout/point_cloud_<ns>.txt   (or a zip of that folder) rows ``x y z``, VI world frame

The public training code lists ``data/`` and ``label/``, sorts both by file name, pairs them in
that order and min-max normalises each map, so the dB reference does not matter to it. The
released labels are ``DopplerFFTOutinte > 100`` (checked on all 12 public frames), a threshold of
the map itself, not a visual-inertial label.

The sign of the released maps' Doppler axis is not documented. In every released frame the
moving cart's static-clutter ridge peaks at column 6 or 7 and 85 % of the cells 6 dB over the
median (columns 30-34 left out) lie below column 32: approaching returns sit below the centre
(unless the cart drove backwards or the clutter aliases), the opposite of the testbed, whose
approaching returns lie above ``D // 2``.

Export (:func:`export_mmemp`) writes a store in that layout: ``data/`` holds ``rdm_db`` of each
complete radar frame (dBW, float64, zero Doppler at column ``D // 2``, approaching above it, the
testbed's orientation, or below it with ``doppler_flip``, as the released frames appear to have
it), ``radar/doppler_reshape_256_64_192`` is a link to it (the raw dataset's folder name for the
same maps), ``label/`` the label matrices of one source (truth, dvir,
conventional), ``poses.txt`` the radar pose per frame and ``vinspointcloudout/`` the points that
made each label matrix, in the world frame (for ``truth`` labels: the radar-visible truth points).
"""

from __future__ import annotations

import io
import json
import re
import struct
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mmemp.datasets.base import DatasetError, RealFrame, check_rdm

if TYPE_CHECKING:
    from simtest.radar.presets import RadarPreset

__all__ = ["DATA_KEY", "LABEL_KEY", "MmempFolder", "export_mmemp", "flip_doppler", "is_mmemp_layout",
           "read_vi_clouds"]

DATA_KEY = "DopplerFFTOutinte"
LABEL_KEY = "binary_matrix"
#: the raw dataset's name of the folder of integrated maps (256 range x 64 Doppler x 192 channels)
RAW_DIR = "radar/doppler_reshape_256_64_192"
#: the preset of the paper's radar (12 TX x 16 RX cascade, 256 x 64 grid)
PRESET = "cascade"
_NAME = re.compile(r"^(\d+)\.mat$")
_VI_NAME = re.compile(r"(?:^|/)point_cloud_(\d+)\.txt$")


def _data_dir(root: Path) -> Path | None:
    for d in (root / "data", root / RAW_DIR):
        if d.is_dir() and any(_NAME.match(p.name) for p in d.iterdir()):
            return d
    return None


def is_mmemp_layout(path: str | Path) -> bool:
    """True when ``path`` holds ``data/NNNNN.mat`` (or the raw ``radar/doppler_reshape_256_64_192``)."""
    p = Path(path)
    return p.is_dir() and _data_dir(p) is not None


def _loadmat(path: Path, key: str) -> np.ndarray:
    import scipy.io
    from scipy.io.matlab import MatReadError

    try:
        doc = scipy.io.loadmat(path)
    except (ValueError, TypeError, OSError, NotImplementedError, IndexError, KeyError, EOFError, struct.error,
            zlib.error, MatReadError) as exc:  # what scipy raises on empty, truncated, text or damaged files
        raise DatasetError(f"{path}: not a readable MATLAB v5 file ({type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else ''}); re-export it") from None
    if key not in doc:
        keys = ", ".join(k for k in doc if not k.startswith("__")) or "none"
        raise DatasetError(f"{path}: [{key}] missing (keys: {keys}); the mmEMP layout stores it under '{key}'")
    return doc[key]


class MmempFolder:
    """Reader of a folder in mmEMP's layout.

    Args:
        root: the sequence folder (holding ``data/`` and, optionally, ``label/``).
        preset: radar preset the maps come from (default ``cascade``, the paper's radar); only its
            channel count and grid are used for RDM-only work.
    """

    layout = "mmemp"

    def __init__(self, root: str | Path, preset: RadarPreset | str | None = PRESET) -> None:
        self.root = Path(root)
        data = _data_dir(self.root)
        if data is None:
            raise DatasetError(f"{self.root}: no data/NNNNN.mat (mmEMP layout); point at the sequence folder")
        self.data_dir = data
        self._names = {int(m.group(1)): p.name for p in sorted(data.iterdir()) if (m := _NAME.match(p.name))}
        label_dir = self.root / "label"
        self.label_dir = label_dir if label_dir.is_dir() else None
        if isinstance(preset, str):
            from simtest.radar.presets import load_preset

            preset = load_preset(preset)
        self.preset = preset

    def frames(self) -> list[int]:
        return sorted(self._names)

    def has_labels(self) -> bool:
        return self.label_dir is not None and all((self.label_dir / n).is_file() for n in self._names.values())

    def frame(self, index: int) -> RealFrame:
        name = self._names.get(int(index))
        if name is None:
            raise DatasetError(f"{self.root}: no frame {index} (have {self.frames()[0]}..{self.frames()[-1]})")
        path = self.data_dir / name
        rdm = check_rdm(_loadmat(path, DATA_KEY), path, DATA_KEY, int(index))
        label = None
        if self.label_dir is not None and (self.label_dir / name).is_file():
            lpath = self.label_dir / name
            raw = np.asarray(_loadmat(lpath, LABEL_KEY))
            if raw.shape != rdm.shape or not np.all(np.isin(raw, (0, 1))):
                raise DatasetError(f"{lpath}: [{LABEL_KEY}] is {raw.dtype} {list(raw.shape)}, expected 0/1 "
                                   f"{list(rdm.shape)} like its data file")
            label = raw.astype(bool)
        return RealFrame(index=int(index), name=Path(name).stem, rdm_db=rdm, label=label)

    def vi_clouds(self) -> list[tuple[int, np.ndarray]]:
        """The folder's VI point clouds, (time [ns], xyz [N, 3] world [m]) sorted by time; [] if none."""
        return read_vi_clouds(self.root)


def _parse_cloud(text: str, where: str) -> np.ndarray:
    try:
        xyz = np.loadtxt(io.StringIO(text), dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise DatasetError(f"{where}: not rows of 'x y z' ({exc})") from None
    if xyz.size == 0:
        return np.zeros((0, 3))
    if xyz.shape[1] != 3 or not np.all(np.isfinite(xyz)):
        raise DatasetError(f"{where}: rows must be three finite numbers 'x y z', got {xyz.shape[1]} columns")
    return xyz


def read_vi_clouds(root: str | Path) -> list[tuple[int, np.ndarray]]:
    """VI point clouds of a folder: ``vinspointcloudout/`` or any ``vinspointcloudout*.zip`` in it.

    Returns:
        (time stamp [ns] from the file name, xyz [N, 3] VI world frame [m]), sorted by time.
    """
    root = Path(root)
    out: list[tuple[int, np.ndarray]] = []
    folder = root / "vinspointcloudout"
    if folder.is_dir():
        for p in folder.iterdir():
            if m := _VI_NAME.search(p.name):
                out.append((int(m.group(1)), _parse_cloud(p.read_text(), str(p))))
    for zpath in sorted(root.glob("vinspointcloudout*.zip")):
        try:
            with zipfile.ZipFile(zpath) as zf:
                for info in zf.infolist():
                    if (m := _VI_NAME.search(info.filename)) and not info.is_dir():
                        if info.file_size > 64 * 2**20:
                            raise DatasetError(f"{zpath}: {info.filename} is {info.file_size} bytes, over 64 MiB")
                        text = zf.read(info).decode("ascii", errors="strict")
                        out.append((int(m.group(1)), _parse_cloud(text, f"{zpath}:{info.filename}")))
        except (zipfile.BadZipFile, UnicodeDecodeError) as exc:
            raise DatasetError(f"{zpath}: unreadable zip of VI point clouds ({type(exc).__name__})") from None
    return sorted(out, key=lambda t: t[0])


# -- export -----------------------------------------------------------------------------------------


def flip_doppler(a: np.ndarray) -> np.ndarray:
    """[R, D] map with the Doppler axis reversed about column ``D // 2`` (column k -> (D - k) mod D)."""
    a = np.asarray(a)
    return a[:, (-np.arange(a.shape[1])) % a.shape[1]]


def export_mmemp(data: str | Path, out: str | Path, labels: str = "truth", *, db_offset: float = 0.0,
                 doppler_flip: bool = False, progress: bool = False) -> Path:
    """Write a store's complete radar frames in mmEMP's layout (see the module notes).

    Args:
        data: sequence store.
        out: output sequence folder (created; must be empty or absent).
        labels: label source of ``label/*.mat`` (``truth``, ``dvir``, ``conventional``).
        db_offset: added to every map [dB] (0: dBW as stored). The public code min-max normalises
            each map, so this only matters to tools that threshold the dB values.
        doppler_flip: reverse the Doppler axis of maps and labels about column ``D // 2`` (approaching
            returns below the centre column instead of above it; see the module notes).
        progress: progress bar.

    Returns:
        The output folder.
    """
    import os

    import scipy.io

    from mmemp.labels import read_label
    from mmemp.pipeline.points import progress_bar
    from mmemp.recon.labels import LabelSource, label_matrix, stored_source
    from simtest.store import open_sequence

    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"{out}: exists and is not an empty directory; choose a new output folder")
    if not np.isfinite(db_offset):
        raise DatasetError(f"db_offset must be finite, got {db_offset}")
    reader = open_sequence(data)
    source = LabelSource.parse(labels)
    stored = None if source is LabelSource.TRUTH else stored_source(reader.root, source)
    frames = reader.complete_frames()
    if not frames:
        raise DatasetError(f"{data}: the store has no complete radar frame to export")
    for sub in ("data", "label", "vinspointcloudout"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    (out / "radar").mkdir(exist_ok=True)
    os.symlink("../data", out / RAW_DIR, target_is_directory=True)
    poses = []
    for i in progress_bar(frames, len(frames), "export mmemp", progress):
        name = f"{i:05d}.mat"
        rdm = np.asarray(reader.rdm_db(i), dtype=np.float64) + float(db_offset)
        mask = label_matrix(reader, i, source, stored)
        if doppler_flip:
            rdm, mask = flip_doppler(rdm), flip_doppler(mask)
        scipy.io.savemat(out / "data" / name, {DATA_KEY: rdm}, do_compression=True)
        scipy.io.savemat(out / "label" / name, {LABEL_KEY: mask.astype(np.int64)}, do_compression=True)
        T = np.asarray(reader.T_world_radar(i), dtype=np.float64)
        t_s = reader.time_s(i)
        poses.append([t_s, *T[:3, 3], *_quat_wxyz(T[:3, :3])])
        if stored is None:
            xyz_w = np.asarray(reader.truth_cloud(i, frame="world")["xyz_world_m"], dtype=np.float64)
        else:
            p_r = np.asarray(read_label(reader.root, stored, i).points_radar_m, dtype=np.float64)
            xyz_w = p_r @ T[:3, :3].T + T[:3, 3]
        np.savetxt(out / "vinspointcloudout" / f"point_cloud_{round(t_s * 1e9):d}.txt", xyz_w, fmt="%.6f")
    np.savetxt(out / "poses.txt", np.asarray(poses), fmt="%.9f",
               header="t_s x_m y_m z_m qw qx qy qz  (T_world_radar per radar frame, world frame of the store)")
    meta = {"format": "mmemp-layout-export", "store": str(Path(data).resolve()), "labels": source.value,
            "label_dir": stored, "frames": frames, "files": [f"{i:05d}.mat" for i in frames],
            "data": f"{DATA_KEY}: float64 [R, D] integrated power [dBW] + db_offset, zero Doppler at column D // 2, "
                    + ("approaching below it (doppler_flip)" if doppler_flip else "approaching above it"),
            "db_offset": float(db_offset), "doppler_flip": bool(doppler_flip),
            "preset": reader.preset.name, "grid": [int(reader.preset.samples_per_chirp),
                                                   int(reader.preset.chirps_per_tx)],
            "vi_points": "truth: radar-visible truth points; dvir / conventional: the points of the label "
                         "matrix; world frame, one file per radar frame named by its time [ns]"}
    (out / "export.json").write_text(json.dumps(meta, indent=1))
    return out


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])
