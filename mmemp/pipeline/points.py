"""Points directories (layout in :mod:`mmemp.pipeline`): writing them frame by frame and reading them back."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mmemp.errors import MmempError, PointsError
from mmemp.pointcloud import PointCloud

if TYPE_CHECKING:
    from simtest.store import SequenceReader

__all__ = ["DEFAULT_PFA", "FORMAT_VERSION", "POINTS_FORMAT", "PointsDirectory", "PointsWriter", "check_cube_cells"]

POINTS_FORMAT = "mmemp-points"
FORMAT_VERSION = 1
DEFAULT_PFA = 1e-4
_FRAME_GLOB = "[0-9][0-9][0-9][0-9][0-9][0-9].npz"


def progress_bar(iterable: Iterable, total: int, desc: str, progress: bool):
    """tqdm over frames: shown on a terminal when ``progress``, silent when stderr is a pipe or file."""
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit="frame", disable=None if progress else True, leave=False)


def write_json(path: Path, doc: dict) -> None:
    """Write JSON atomically (temporary file, then rename); NaN is refused."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)


def read_json(path: Path, what: str) -> dict:
    """Read a JSON file, turning absence and damage into PointsError."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise PointsError(f"{path}: not found ({what})") from None
    except json.JSONDecodeError as exc:
        raise PointsError(f"{path}: damaged {what} ({exc})") from None


def read_format_json(path: Path, what: str, fmt: str) -> dict:
    """Read a JSON file of this project's ``fmt`` (and :data:`FORMAT_VERSION`), or raise PointsError."""
    doc = read_json(path, what)
    if doc.get("format") != fmt or doc.get("format_version") != FORMAT_VERSION:
        raise PointsError(f"{path}: not a {fmt} file of format {FORMAT_VERSION}")
    return doc


#: the entries of a store identity that name its sequence, compared by :meth:`PointsDirectory.check_store` (the
#: path is where the store was, which a copy or move changes; no float digest is among them, since the store's
#: array digests may differ between machines for one scene and seed)
IDENTITY_KEYS = ("scene_sha256", "seed", "n_frames", "scene", "preset")


def store_identity(reader: SequenceReader) -> dict[str, Any]:
    """What ties a points directory to its sequence: path, scene hash, seed, frame count, scene and preset names."""
    m = reader.manifest
    return {"path": str(Path(reader.root).resolve()), "scene_sha256": m.get("scene_sha256"), "seed": m.get("seed"),
            "n_frames": reader.n_frames, "scene": m.get("scene"), "preset": reader.preset.name}


class PointsWriter:
    """Write a points directory frame by frame; ``points.json`` says ``complete`` only after :meth:`close`.

    Rewriting a points directory replaces its clouds and drops its stale ``metrics.json``; a
    non-empty directory that is not a points directory is refused.

    Args:
        directory: the points directory.
        method: name of the method that made the points (``ca-cfar``, ...).
        parameters: the method's parameters, JSON-ready.
        reader: the store the points come from.
    """

    def __init__(self, directory: str | Path, method: str, parameters: dict[str, Any],
                 reader: SequenceReader) -> None:
        self.directory = Path(directory)
        index = self.directory / "points.json"
        if self.directory.exists():
            if not self.directory.is_dir():
                raise PointsError(f"{self.directory}: exists and is not a directory")
            if index.exists():
                for old in self.directory.glob(_FRAME_GLOB):
                    old.unlink()
                (self.directory / "metrics.json").unlink(missing_ok=True)
            elif any(self.directory.iterdir()):
                raise PointsError(f"{self.directory}: directory is not empty and holds no points.json; "
                                  "choose another output directory")
        self.directory.mkdir(parents=True, exist_ok=True)
        self.doc: dict[str, Any] = {"format": POINTS_FORMAT, "format_version": FORMAT_VERSION, "method": method,
                                    "parameters": parameters, "store": store_identity(reader),
                                    "complete": False, "frames": []}
        write_json(index, self.doc)

    def add(self, index: int, cloud: PointCloud, time_s: float, spurious: np.ndarray | None = None) -> Path:
        """Save the cloud of radar frame ``index`` (radar frame); ``spurious``: optional [N] bool marks."""
        name = f"{index:06d}.npz"
        path = cloud.save(self.directory / name)
        if spurious is not None:
            marks = np.asarray(spurious, dtype=bool)
            if marks.shape != (len(cloud),):
                raise ValueError(f"spurious marks must have shape [{len(cloud)}], got {marks.shape}")
            with np.load(path) as data:
                arrays = {k: data[k] for k in data.files}
            np.savez(path, **arrays, spurious=marks)
        n_mp = int(cloud.is_multipath.sum()) if cloud.labelled else None
        self.doc["frames"].append({"index": int(index), "file": name, "time_s": float(time_s),
                                   "n_points": len(cloud), "n_multipath": n_mp})
        return path

    def close(self) -> PointsDirectory:
        """Mark the directory complete and return it opened."""
        self.doc["complete"] = True
        write_json(self.directory / "points.json", self.doc)
        return PointsDirectory.open(self.directory)


_REMAKE = "remake the directory (`mmemp baseline DATA`, `mmemp enhance`, `mmemp refine`)"


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _check_index(doc: dict[str, Any], path: Path) -> None:
    """Raise PointsError ``PATH: [key] ...`` for the first entry of a points index a reader could not use."""
    def bad(key: str, expected: str, got: Any) -> PointsError:
        return PointsError(f"{path}: [{key}] expected {expected}, got {json.dumps(got)[:40]}; {_REMAKE}")

    store = doc.get("store")
    if not isinstance(store, dict):
        raise PointsError(f"{path}: [store] missing: no identity of the sequence the points were made from, "
                          f"so they cannot be matched to a store; {_REMAKE}")
    if not (isinstance(store.get("scene_sha256"), str) and len(store["scene_sha256"]) == 64):
        raise bad("store.scene_sha256", "the SHA-256 of the scene file", store.get("scene_sha256"))
    if not _is_int(store.get("seed")):
        raise bad("store.seed", "the store's integer seed", store.get("seed"))
    if "n_frames" in store and not (_is_int(store["n_frames"]) and store["n_frames"] >= 0):
        raise bad("store.n_frames", "the store's radar frame count (integer >= 0)", store["n_frames"])
    for key in ("scene", "preset"):  # absent from directories written before they were recorded
        if key in store and not isinstance(store[key], str):
            raise bad(f"store.{key}", f"the store's {key} name", store[key])
    if not isinstance(doc.get("method"), str):
        raise bad("method", "the name of the method that made the points", doc.get("method"))
    if not isinstance(doc.get("parameters", {}), dict):
        raise bad("parameters", "an object of method parameters", doc.get("parameters"))
    frames = doc.get("frames")
    if not isinstance(frames, list):
        raise bad("frames", "a list of frame entries {index, file, time_s, n_points, n_multipath}", frames)
    seen: set[int] = set()
    for k, f in enumerate(frames):
        key = f"frames[{k}]"
        if not isinstance(f, dict):
            raise bad(key, "an object {index, file, time_s, n_points, n_multipath}", f)
        i = f.get("index")
        if not (_is_int(i) and i >= 0) or i in seen:
            raise bad(f"{key}.index", "a radar frame index (integer >= 0, each once)", i)
        seen.add(i)
        if f.get("file") != f"{i:06d}.npz":
            raise bad(f"{key}.file", f"the file name {i:06d}.npz", f.get("file"))
        if not (isinstance(f.get("time_s"), (int, float)) and not isinstance(f["time_s"], bool)):
            raise bad(f"{key}.time_s", "the frame time [s]", f.get("time_s"))
        if not (_is_int(f.get("n_points")) and f["n_points"] >= 0):
            raise bad(f"{key}.n_points", "a point count (integer >= 0)", f.get("n_points"))
        if not (f.get("n_multipath") is None or (_is_int(f["n_multipath"]) and 0 <= f["n_multipath"] <= f["n_points"])):
            raise bad(f"{key}.n_multipath", "null or a count of multipath points <= n_points", f.get("n_multipath"))


@dataclass(frozen=True)
class PointsDirectory:
    """A complete points directory: its ``points.json`` document and per-frame clouds."""

    directory: Path
    doc: dict[str, Any]

    @classmethod
    def open(cls, directory: str | Path) -> PointsDirectory:
        """Open and check a points directory (index present, complete, every listed file there)."""
        d = Path(directory)
        if not d.is_dir():
            raise PointsError(f"{d}: no such points directory (make one with `mmemp baseline DATA`)")
        index = d / "points.json"
        doc = read_format_json(index, "points index", POINTS_FORMAT)
        if doc.get("complete") is not True:
            raise PointsError(f"{d}: points directory is incomplete (its writer was interrupted); rerun it")
        _check_index(doc, index)
        for f in doc["frames"]:
            if not (d / f["file"]).is_file():
                raise PointsError(f"{d / f['file']}: listed in points.json but missing")
        return cls(d, doc)

    @property
    def method(self) -> str:
        return str(self.doc.get("method", "unknown"))

    @property
    def frames(self) -> list[int]:
        """Radar frame indices with a cloud, in file order."""
        return [int(f["index"]) for f in self.doc["frames"]]

    def load(self, index: int) -> tuple[PointCloud, np.ndarray | None]:
        """(cloud of radar frame ``index``, its [N] bool ``spurious`` marks or None)."""
        entry = next((f for f in self.doc["frames"] if int(f["index"]) == index), None)
        if entry is None:
            raise PointsError(f"{self.directory}: no points for frame {index}")
        path = self.directory / entry["file"]
        try:
            cloud = PointCloud.load(path)
            with np.load(path) as data:
                marks = np.asarray(data["spurious"], dtype=bool) if "spurious" in data.files else None
        except (OSError, ValueError, KeyError) as exc:
            raise PointsError(f"{path}: unreadable point cloud ({exc})") from None
        if marks is not None and marks.shape != (len(cloud),):
            raise PointsError(f"{path}: 'spurious' has shape {marks.shape}, expected [{len(cloud)}]")
        return cloud, marks

    def check_store(self, reader: SequenceReader) -> None:
        """Refuse a store other than the one these points were made from (every entry of :data:`IDENTITY_KEYS`
        the points recorded: scene hash, seed, frame count, scene and preset names)."""
        mine, theirs = self.doc["store"], store_identity(reader)
        for key in IDENTITY_KEYS:
            if key in mine and mine[key] != theirs[key]:
                raise PointsError(f"{self.directory / 'points.json'}: [store.{key}] points were made from another "
                                  f"sequence ({key} {str(mine[key])[:16]}, {reader.root} has "
                                  f"{str(theirs[key])[:16]}); score them against their own store, or {_REMAKE}")
        missing = sorted(set(self.frames) - set(reader.complete_frames()))
        if missing:
            raise PointsError(f"{self.directory}: frames {missing[:5]} are not complete radar frames of "
                              f"{reader.root}")


def check_cube_cells(reader: SequenceReader, index: int, mask: np.ndarray) -> None:
    """Refuse, in one line, angles asked for at cells whose channel vectors a store did not keep.

    A store simulated with ``[store] rd_cube = "cells"`` keeps the cube only at the cells above the frame's
    median + ``cube_keep_db`` (``docs/store.md``); its dense cube is zero elsewhere, and a beamformer would turn
    those zeros into points without a word. Nothing to check on a full store."""
    if getattr(reader, "cube_mode", "full") == "full":
        return
    idx, _ = reader.cube_cells(index)
    missing = np.setdiff1d(np.flatnonzero(np.asarray(mask)), idx)
    if missing.size:
        raise MmempError(f"{reader.root}: frame {index}: {missing.size} of the {int(np.count_nonzero(mask))} "
                         f"detected cells lie outside the cube cells the store kept ([store] rd_cube = \"cells\", "
                         f"median + {reader.cube_keep_db:g} dB); simulate it with rd_cube = \"full\" or a lower "
                         "cube_keep_db")
