"""A plain folder of recorded RD cubes: one ``.npy`` per frame and a small JSON of radar parameters.

Layout::

    radar.json     {"format": "mmemp-rd-cubes", "format_version": 1,
                    "preset": "cascade" | "default" | {a full preset table, as a store's manifest holds},
                    "doppler_zero": "center" | "first",        (optional, default "center")
                    "frame_period_s": 0.1}                      (optional)
    NNNNNN.npy     complex [C virtual channels, R range bins, D Doppler bins], channel c = tx * n_rx + rx

``doppler_zero`` says where zero Doppler sits in the files: ``center`` (column ``D // 2``, the
testbed's convention) or ``first`` (column 0, an unshifted FFT; the reader shifts it to the centre).
The preset must match the cube (channels, range bins, Doppler bins); with it the cube feeds the
shipped generator and the FFT beamformer like a store's frame. Files are read with
``allow_pickle=False``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from mmemp.datasets.base import DatasetError, RealFrame, rdm_db_of_cube

__all__ = ["CUBE_FORMAT", "CubeFolder", "is_cube_folder", "write_cube_folder"]

CUBE_FORMAT = "mmemp-rd-cubes"
PARAMS = "radar.json"
_NAME = re.compile(r"^(\d{6})\.npy$")
_KEYS = {"format", "format_version", "preset", "doppler_zero", "frame_period_s"}


def is_cube_folder(path: str | Path) -> bool:
    return (Path(path) / PARAMS).is_file()


def _preset_of(value: Any, path: Path):
    from simtest.errors import SimtestError
    from simtest.radar.presets import load_preset
    from simtest.store.zarr_store import preset_from_dict

    try:
        if isinstance(value, str):
            return load_preset(value)
        if isinstance(value, dict):
            return preset_from_dict(value)
    except (SimtestError, TypeError, KeyError, ValueError) as exc:
        raise DatasetError(f"{path}: [preset] {' '.join(str(exc).split())[:160]}") from None
    raise DatasetError(f"{path}: [preset] must be a preset name or a preset table")


class CubeFolder:
    """Reader of a cube folder (see the module notes)."""

    layout = "cube"

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        path = self.root / PARAMS
        try:
            doc = json.loads(path.read_text())
        except FileNotFoundError:
            raise DatasetError(f"{self.root}: no {PARAMS}; write one naming the radar preset") from None
        except (ValueError, UnicodeDecodeError) as exc:
            raise DatasetError(f"{path}: not JSON ({exc})") from None
        if not isinstance(doc, dict) or doc.get("format") != CUBE_FORMAT:
            raise DatasetError(f"{path}: [format] must be '{CUBE_FORMAT}'")
        if doc.get("format_version") != 1:
            raise DatasetError(f"{path}: [format_version] {doc.get('format_version')!r}, this code reads 1")
        unknown = sorted(set(doc) - _KEYS)
        if unknown:
            raise DatasetError(f"{path}: [{unknown[0]}] unknown key (known: {', '.join(sorted(_KEYS))})")
        if "preset" not in doc:
            raise DatasetError(f"{path}: [preset] missing; name the radar preset (e.g. \"cascade\")")
        self.preset = _preset_of(doc["preset"], path)
        self.doppler_zero = doc.get("doppler_zero", "center")
        if self.doppler_zero not in ("center", "first"):
            raise DatasetError(f"{path}: [doppler_zero] must be 'center' or 'first', got {self.doppler_zero!r}")
        period = doc.get("frame_period_s")
        if period is not None and (isinstance(period, bool) or not isinstance(period, (int, float)) or period <= 0):
            raise DatasetError(f"{path}: [frame_period_s] must be a positive number of seconds")
        self.frame_period_s = None if period is None else float(period)
        self._files = {int(m.group(1)): p for p in sorted(self.root.iterdir()) if (m := _NAME.match(p.name))}
        if not self._files:
            raise DatasetError(f"{self.root}: no NNNNNN.npy cube files beside {PARAMS}")

    def frames(self) -> list[int]:
        return sorted(self._files)

    def frame(self, index: int) -> RealFrame:
        path = self._files.get(int(index))
        if path is None:
            raise DatasetError(f"{self.root}: no frame {index}")
        try:
            cube = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise DatasetError(f"{path}: unreadable .npy ({type(exc).__name__}); object arrays are refused") from None
        p = self.preset
        want = (p.n_virtual, p.samples_per_chirp, p.chirps_per_tx)
        if cube.shape != want or not np.iscomplexobj(cube):
            raise DatasetError(f"{path}: cube is {cube.dtype} {list(cube.shape)}, preset '{p.name}' needs complex "
                               f"{list(want)} [channels, range, Doppler]")
        if self.doppler_zero == "first":
            cube = np.fft.fftshift(cube, axes=2)
        cube = cube.astype(np.complex64)
        if not np.all(np.isfinite(cube)):
            raise DatasetError(f"{path}: holds NaN or infinite values")
        t = None if self.frame_period_s is None else index * self.frame_period_s
        return RealFrame(index=int(index), name=path.stem, rdm_db=rdm_db_of_cube(cube), rd_cube=cube, time_s=t)


def write_cube_folder(out: str | Path, cubes: dict[int, np.ndarray], preset: str | dict,
                      doppler_zero: str = "center", frame_period_s: float | None = None) -> Path:
    """Write ``{index: [C, R, D] complex cube}`` as a cube folder (``doppler_zero`` as the files hold it)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = {"format": CUBE_FORMAT, "format_version": 1, "preset": preset, "doppler_zero": doppler_zero}
    if frame_period_s is not None:
        doc["frame_period_s"] = float(frame_period_s)
    for i, cube in cubes.items():
        np.save(out / f"{int(i):06d}.npy", np.asarray(cube, dtype=np.complex64))
    (out / PARAMS).write_text(json.dumps(doc, indent=1))
    return out
