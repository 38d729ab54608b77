"""The dataset store: one Zarr store per sequence, with a manifest and per-frame records."""

from simtest.store.zarr_store import (
    SequenceReader,
    SequenceWriter,
    open_sequence,
    verification,
    verify_sequence,
)

__all__ = ["SequenceReader", "SequenceWriter", "open_sequence", "verification", "verify_sequence"]
