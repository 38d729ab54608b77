"""RADIal's complex range-Doppler maps (Rebut et al., CVPR 2022; valeoai/RADIal).

Layout: ``radar_FFT/fft_NNNNNN.npy`` (NNNNNN: the sample id, 6 digits). The public loader
(``FFTRadNet/dataset/dataset.py``) reads each file with ``np.load`` as a complex array
[range, Doppler, receive channel] and feeds the network ``concatenate([x.real, x.imag], axis=2)``,
i.e. real and imaginary parts concatenated on the channel axis. Files distributed already in that
float form, ``fft_NNNNNN.npz`` with key ``arr_0`` [R, D, 2C] (real parts first), are read too.

RADIal's radar multiplexes its 12 transmitters in Doppler (DDM), so one map's channel axis holds
the 16 receive channels and every Doppler column mixes the transmitters; the maps keep RADIal's
own Doppler order (no shift). The testbed's TDM generators do not apply to them (grid and
waveform differ); the reader gives the cube and its integrated map, e.g. for CFAR or statistics.

Files are read with ``allow_pickle=False``: an object array is refused, never unpickled.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from mmemp.datasets.base import DatasetError, RealFrame, rdm_db_of_cube

__all__ = ["RadialFolder", "is_radial_layout", "read_radial_file", "write_radial_file"]

FFT_DIR = "radar_FFT"
NPZ_KEY = "arr_0"
_NAME = re.compile(r"^fft_(\d{6})\.(npy|npz)$")


def is_radial_layout(path: str | Path) -> bool:
    d = Path(path) / FFT_DIR
    return d.is_dir() and any(_NAME.match(p.name) for p in d.iterdir())


def read_radial_file(path: str | Path) -> np.ndarray:
    """[C, R, D] complex64 RD cube of one RADIal file (.npy complex [R, D, C] or .npz ``arr_0`` [R, D, 2C])."""
    path = Path(path)
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                if NPZ_KEY not in z.files:
                    raise DatasetError(f"{path}: [{NPZ_KEY}] missing (keys: {', '.join(z.files) or 'none'})")
                a = z[NPZ_KEY]
        else:
            a = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise DatasetError(f"{path}: unreadable numpy file ({type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else ''}); object arrays are refused") from None
    if a.ndim != 3:
        raise DatasetError(f"{path}: array is {list(a.shape)}, expected [range, Doppler, channels]")
    if np.iscomplexobj(a):
        cube = a
    else:
        if a.shape[2] % 2:
            raise DatasetError(f"{path}: {a.shape[2]} real channels; expected real and imaginary parts "
                               "concatenated on the channel axis (an even count)")
        c = a.shape[2] // 2
        cube = a[..., :c] + 1j * a[..., c:]
    cube = np.moveaxis(cube, 2, 0).astype(np.complex64)
    if not np.all(np.isfinite(cube)):
        raise DatasetError(f"{path}: holds NaN or infinite values")
    return cube


def write_radial_file(path: str | Path, rd_cube: np.ndarray, *, as_npz: bool = False) -> Path:
    """Write a [C, R, D] cube as RADIal does: .npy complex [R, D, C], or .npz ``arr_0`` = [real | imag]."""
    path = Path(path)
    x = np.moveaxis(np.asarray(rd_cube, dtype=np.complex64), 0, 2)
    path.parent.mkdir(parents=True, exist_ok=True)
    if as_npz:
        np.savez(path, np.concatenate([x.real, x.imag], axis=2))
    else:
        np.save(path, x)
    return path


class RadialFolder:
    """Reader of a RADIal sample folder (holding ``radar_FFT/``); no preset (RADIal's radar is not one)."""

    layout = "radial"
    preset = None

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        if not is_radial_layout(self.root):
            raise DatasetError(f"{self.root}: no {FFT_DIR}/fft_NNNNNN.npy or .npz (RADIal layout)")
        files = {}
        for p in sorted((self.root / FFT_DIR).iterdir()):
            if m := _NAME.match(p.name):
                if int(m.group(1)) in files:
                    raise DatasetError(f"{p}: sample {m.group(1)} is there as both .npy and .npz; keep one")
                files[int(m.group(1))] = p
        self._files = files

    def frames(self) -> list[int]:
        return sorted(self._files)

    def frame(self, index: int) -> RealFrame:
        path = self._files.get(int(index))
        if path is None:
            raise DatasetError(f"{self.root}: no sample {index}")
        cube = read_radial_file(path)
        return RealFrame(index=int(index), name=path.stem, rdm_db=rdm_db_of_cube(cube), rd_cube=cube)
