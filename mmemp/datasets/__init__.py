"""Public radar dataset layouts: readers (recorded data in) and writers (testbed data out).

One module per layout:

- :mod:`~mmemp.datasets.mmemp_layout`: mmEMP's released frames (``data/*.mat`` integrated maps,
  ``label/*.mat`` label matrices, VI point-cloud text files); reader and store export.
- :mod:`~mmemp.datasets.radial`: RADIal's complex range-Doppler maps (``radar_FFT/fft_*.npy``).
- :mod:`~mmemp.datasets.cube_folder`: one ``.npy`` RD cube per frame with a ``radar.json``.
- :mod:`~mmemp.datasets.ti_raw`: raw TI ADC captures (DCA1000 ``adc_data.bin``, the cascade's chip
  files, ``.npy`` frames) with their chirp configuration (:mod:`~mmemp.datasets.ti_config`).
- :mod:`~mmemp.datasets.ghost_dataset`: detections with exact labels in the Radar Ghost Dataset's
  CMTO label code (HDF5).
- :mod:`~mmemp.datasets.parquet`: a points directory as one Arrow / Parquet table.
- :mod:`~mmemp.datasets.cells`: marked cells of a frame folder and their cell-level score.
- :mod:`~mmemp.datasets.compare_real`: a frame folder's RDM statistics beside a simulated store's
  (``mmemp compare-real``), with the receiver's scene-independent figures.

:func:`detect_layout` names the layout of a path; :func:`open_folder` opens a frame folder of any
reader layout (a :class:`~mmemp.datasets.base.FrameFolder`). Names load lazily, so importing the
package imports no numpy, scipy or h5py.
"""

from __future__ import annotations

import importlib
from enum import StrEnum
from pathlib import Path
from typing import Any

__all__ = ["Layout", "detect_layout", "open_folder"]


class Layout(StrEnum):
    """Layouts that :func:`detect_layout` recognises."""

    STORE = "store"
    MMEMP = "mmemp"
    RADIAL = "radial"
    CUBE = "cube"
    TI_RAW = "ti-raw"


def detect_layout(path: str | Path) -> Layout:
    """The layout of ``path``: a sequence store, an mmEMP, RADIal, cube or TI capture folder.

    Raises:
        DatasetError: none of them (the message lists what each layout needs).
    """
    from mmemp.datasets.base import DatasetError
    from mmemp.datasets.cube_folder import is_cube_folder
    from mmemp.datasets.mmemp_layout import is_mmemp_layout
    from mmemp.datasets.radial import is_radial_layout
    from mmemp.datasets.ti_raw import is_ti_capture

    p = Path(path)
    if not p.is_dir():
        raise DatasetError(f"{p}: no such directory")
    if (p / "manifest.json").is_file():
        return Layout.STORE
    if is_cube_folder(p):
        return Layout.CUBE
    if is_mmemp_layout(p):
        return Layout.MMEMP
    if is_radial_layout(p):
        return Layout.RADIAL
    if is_ti_capture(p):
        return Layout.TI_RAW
    raise DatasetError(f"{p}: not a known layout (store: manifest.json; mmEMP: data/NNNNN.mat; RADIal: "
                       "radar_FFT/fft_NNNNNN.npy; cube folder: radar.json + NNNNNN.npy; TI capture: adc_data.bin, "
                       "master/slave1-3_NNNN_data.bin or *.npy beside a .lua, .mmwave.json, .cfg or preset .toml)")


def open_folder(path: str | Path):
    """A reader of the frame folder at ``path`` (mmEMP, RADIal, cube or TI capture; stores: simtest.store)."""
    from mmemp.datasets.base import DatasetError

    layout = detect_layout(path)
    if layout is Layout.MMEMP:
        from mmemp.datasets.mmemp_layout import MmempFolder

        return MmempFolder(path)
    if layout is Layout.RADIAL:
        from mmemp.datasets.radial import RadialFolder

        return RadialFolder(path)
    if layout is Layout.CUBE:
        from mmemp.datasets.cube_folder import CubeFolder

        return CubeFolder(path)
    if layout is Layout.TI_RAW:
        from mmemp.datasets.ti_raw import TiCapture

        return TiCapture(path)
    raise DatasetError(f"{path}: a sequence store, not a frame folder; open it with simtest.store.open_sequence")


def __getattr__(name: str) -> Any:
    lazy = {"DatasetError": "base", "RealFrame": "base", "MmempFolder": "mmemp_layout",
            "export_mmemp": "mmemp_layout", "RadialFolder": "radial", "CubeFolder": "cube_folder",
            "export_ghost": "ghost_dataset", "ghost_labels": "ghost_dataset", "export_parquet": "parquet",
            "TiCapture": "ti_raw"}
    if name in lazy:
        return getattr(importlib.import_module(f"mmemp.datasets.{lazy[name]}"), name)
    raise AttributeError(f"module 'mmemp.datasets' has no attribute {name!r}")
