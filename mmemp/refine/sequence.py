"""One sequence store read for refinement and odometry: :class:`SequenceData` and :func:`load_sequence`.

They live in :mod:`mmemp.odometry.sequence`, below both the refinement and the odometry's own flow
training that read drives with them; this module keeps the names importable from here.
"""

from __future__ import annotations

from mmemp.odometry.sequence import SequenceData, load_sequence

__all__ = ["SequenceData", "load_sequence"]
