"""What every dataset reader returns: frames of range-Doppler data with what is known about them.

A *frame folder* is a directory of recorded (or exported) radar frames in some public layout.
Its reader gives, per frame, a :class:`RealFrame`:

- ``rdm_db`` [R, D] float64: channel-integrated power in dB of the layout's own reference (dBW
  for the testbed, an arbitrary reference for recorded data). Zero Doppler at column ``D // 2``,
  as in the testbed; readers whose layout stores it elsewhere move it there.
- ``rd_cube`` [C, R, D] complex64 or None: the per-channel RD cube, where the layout has it.
- ``label`` [R, D] bool or None: a cell label matrix shipped with the layout.

Nothing downstream depends on the dB reference: the generator's input is the power over the
frame's median-based noise estimate (:func:`mmemp.data.frame_features`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from mmemp.errors import MmempError

if TYPE_CHECKING:
    from simtest.radar.presets import RadarPreset

__all__ = ["DatasetError", "FrameFolder", "RealFrame", "rdm_db_of_cube"]


class DatasetError(MmempError):
    """A file or folder is not in the layout it claims (one line: the file, the key, the fix)."""


@dataclass(frozen=True, eq=False)
class RealFrame:
    """One radar frame read from a dataset layout (see the module notes for units and axes)."""

    index: int
    name: str
    rdm_db: np.ndarray
    rd_cube: np.ndarray | None = None
    label: np.ndarray | None = None
    time_s: float | None = None


class FrameFolder(Protocol):
    """A reader of one layout: frame indices, frames, and the radar preset where it is known."""

    root: Path
    layout: str
    preset: RadarPreset | None

    def frames(self) -> list[int]: ...

    def frame(self, index: int) -> RealFrame: ...


def rdm_db_of_cube(rd_cube: np.ndarray) -> np.ndarray:
    """[R, D] channel-integrated power ``10 log10 sum_c |x_c|^2`` of a [C, R, D] cube [dB of |x|^2]."""
    power = np.sum(np.abs(np.asarray(rd_cube)) ** 2, axis=0, dtype=np.float64)
    return 10.0 * np.log10(np.maximum(power, np.finfo(np.float64).tiny))


#: the dB values a map may hold: from the floor :func:`rdm_db_of_cube` gives a cell without power (10 log10 of the
#: smallest normal float64, -3076.5 dB) to 10^100 times the reference; beyond, the powers ``10 ** (dB / 10)`` the
#: methods compute overflow (past 3082 dB) and a frame would silently mark nothing
RDM_DB_RANGE = (-3100.0, 1000.0)


def check_rdm(rdm: np.ndarray, path: Path, key: str, frame: int | str | None = None) -> np.ndarray:
    """A finite real 2-D map within :data:`RDM_DB_RANGE` as float64, or DatasetError naming the file, frame and key."""
    a = np.asarray(rdm)
    where = f"{path}: [{key}]" + (f" frame {frame}" if frame is not None else "")
    if a.ndim != 2 or not np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a):
        raise DatasetError(f"{where} is {a.dtype} {list(a.shape)}, expected a real [range, Doppler] map")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise DatasetError(f"{where} holds NaN or infinite values; re-export the frame")
    lo, hi = RDM_DB_RANGE
    if a.size and (a.min() < lo or a.max() > hi):
        raise DatasetError(f"{where} holds {a.min():.6g} to {a.max():.6g}, outside {lo:g} to {hi:g} dB: not a "
                           "power map in dB (linear power or a corrupt file?); re-export the frame in dB")
    return a
