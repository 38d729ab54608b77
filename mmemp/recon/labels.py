"""Training labels of the generator: which RD cells of a radar frame hold a real target.

A label matrix is a [n_range, n_doppler] bool array over the cells of the channel-integrated
RDM (zero Doppler at ``n_doppler // 2``), True where a real (single-bounce) return sits; the
definitions and the on-disk layout are :mod:`mmemp.labels`'.

Sources (:class:`LabelSource`):

- ``truth``: :func:`mmemp.labels.truth_label` of the store's exact cell truth (single-bounce
  energy 3 dB over the noise floor and dominant in the cell). The upper bound: what a perfect
  visual-inertial reconstruction could give.
- ``dvir``: the dynamic visual-inertial reconstruction (the paper's labels), read from
  ``DATA/labels/dvir/`` or, failing that, ``DATA/labels/<best DVIR variant>/``
  (:data:`mmemp.recon.dvir.BEST_VARIANT`).
- ``conventional``: the static-world VI reconstruction (moving features triangulated as if
  static), ``DATA/labels/conventional/``; the paper's ablation baseline.

``dvir`` and ``conventional`` must have been written into the store first (the reconstruction
stage, ``mmemp.recon``); otherwise :class:`LabelsUnavailable` says which sources the store has.

This module sits in the reconstruction's package, the source of the ``dvir`` and ``conventional`` labels, so
that the training data (:mod:`mmemp.data`) and the dataset exports (:mod:`mmemp.datasets`) read labels from
a floor below them; :mod:`mmemp.models.labels` keeps the names importable from there.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mmemp.errors import MmempError

if TYPE_CHECKING:
    from simtest.store import SequenceReader

__all__ = ["LabelSource", "LabelsUnavailable", "label_matrix", "stored_source"]


class LabelsUnavailable(MmempError):
    """A label source was asked for that the store cannot provide."""


class LabelSource(StrEnum):
    """Where the training label matrices come from."""

    TRUTH = "truth"
    DVIR = "dvir"
    CONVENTIONAL = "conventional"
    LIDAR = "lidar"  # a simulated LiDAR's own returns (mmemp.labels.lidar; `python -m mmemp.labels.lidar STORE`)

    @classmethod
    def parse(cls, value: str | LabelSource) -> LabelSource:
        try:
            return cls(value)
        except ValueError:
            raise MmempError(f"unknown label source {value!r} (known: "
                             f"{', '.join(s.value for s in cls)})") from None


def stored_source(store: str | Path, source: LabelSource | str) -> str:
    """Name of the on-disk label directory (``DATA/labels/<name>``) that provides ``source``.

    Raises:
        LabelsUnavailable: the store has no labels of that source.
    """
    from mmemp.labels import label_sources

    source = LabelSource.parse(source)
    have = label_sources(store)
    candidates = [source.value]
    if source is LabelSource.DVIR:
        from mmemp.recon.dvir import BEST_VARIANT

        candidates.append(BEST_VARIANT.value)
    for name in candidates:
        if name in have:
            return name
    raise LabelsUnavailable(f"{store}: no '{source.value}' label matrices under labels/ (the store has "
                            f"{', '.join(have) if have else 'none'}); make them with the reconstruction stage "
                            "(DVIR / conventional; `python -m mmemp.labels.lidar STORE` for lidar) or train with "
                            "--labels truth")


def label_matrix(reader: SequenceReader, index: int, source: LabelSource | str,
                 stored: str | None = None) -> np.ndarray:
    """The [R, D] bool label matrix of radar frame ``index`` from ``source``.

    Args:
        reader: the sequence store.
        index: radar frame index.
        source: label source.
        stored: on-disk source name (:func:`stored_source`; looked up when None).

    Raises:
        LabelsUnavailable: the source cannot be provided for this frame.
    """
    from mmemp.labels import LabelError, read_label, truth_label

    source = LabelSource.parse(source)
    if source is LabelSource.TRUTH:
        return truth_label(reader.cells(index), reader.preset)
    name = stored or stored_source(reader.root, source)
    try:
        mask = np.asarray(read_label(reader.root, name, index).label, dtype=bool)
    except LabelError as exc:
        raise LabelsUnavailable(str(exc)) from None
    shape = (reader.preset.samples_per_chirp, reader.preset.chirps_per_tx)
    if mask.shape != shape:
        raise LabelsUnavailable(f"{reader.root}: '{name}' label of frame {index} is {mask.shape}, expected {shape}")
    return mask
