"""Training labels of the generator: :class:`LabelSource`, :func:`label_matrix`, :func:`stored_source`.

They live in :mod:`mmemp.recon.labels` (the reconstruction writes the ``dvir`` and ``conventional``
label matrices; the training data and the dataset exports below the models read them from there);
this module keeps the names importable from here.
"""

from __future__ import annotations

from mmemp.recon.labels import LabelSource, LabelsUnavailable, label_matrix, stored_source

__all__ = ["LabelSource", "LabelsUnavailable", "label_matrix", "stored_source"]
