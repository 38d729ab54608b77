"""Store-level digests: one SHA-256 for a store's truth, one for all of it, from its records.

Every record of a store (``simtest.store.zarr_store``) holds the SHA-256 of each array it wrote
and one ``digest`` over them; a store-level digest is a SHA-256 over those, so it is computed
without re-reading any array (``simtest verify`` is what checks the arrays against the records).

Definitions (``docs/campaigns.md``):

* ``truth_digest``: over the ``digest`` of the truth stream's record (ego and object poses and
  velocities at every sensor timestamp), then, for every complete radar frame in frame order and
  every array path under ``truth/`` of its record in sorted order, the text
  ``"<frame>:<path>:<sha256>"`` (cell energies, multipath shares, dominant objects, path truth).
  The radar cube is left out: the scene seed draws the receiver noise only, so two sequences
  that differ only in their seed have the same truth digest.
* ``store_digest``: over the text ``"<record file>:<digest>"`` of every record: the streams
  written whole (``truth.json``, then the others by name, e.g. ``imu.json``), then every complete
  frame of the per-frame streams by stream name and frame (``camera/000000.json``, ...,
  ``radar/000000.json``, ...). Equal store digests mean equal stores, array for array.

``mmemp.regress.truth_digest`` is another figure (over the whole radar records, cube included,
and the truth stream); the CI baselines record that one.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from simtest.errors import StoreError
from simtest.store.zarr_store import SequenceReader, open_sequence

__all__ = ["digests", "store_digest", "truth_digest"]


def _reader(store: str | Path | SequenceReader) -> SequenceReader:
    # records are checked by the reader; the arrays are not read, so digest checks would be idle
    return store if isinstance(store, SequenceReader) else open_sequence(store, verify=False)


def _whole_streams(r: SequenceReader) -> list[str]:
    whole = sorted(s for s, count in r.streams.items() if count is None)
    return (["truth"] if "truth" in whole else []) + [s for s in whole if s != "truth"]


def truth_digest(store: str | Path | SequenceReader) -> str:
    """SHA-256 (hex) of a store's truth: its truth stream and every complete radar frame's ``truth/`` arrays."""
    r = _reader(store)
    h = hashlib.sha256(r.record(None, "truth")["digest"].encode() if "truth" in r.streams else b"")
    for i in r.complete_frames("radar"):
        rec = r.record(i, "radar")
        for path in sorted(rec["digests"]):
            if path.startswith("truth/"):
                h.update(f"{i}:{path}:{rec['digests'][path]}".encode())
    return h.hexdigest()


def store_digest(store: str | Path | SequenceReader) -> str:
    """SHA-256 (hex) over the digest of every record of a store (every array of every stream)."""
    r = _reader(store)
    h = hashlib.sha256()
    for s in _whole_streams(r):
        h.update(f"{s}.json:{r.record(None, s)['digest']}".encode())
    for s in sorted(s for s, count in r.streams.items() if count is not None):
        for i in r.complete_frames(s):
            h.update(f"{s}/{i:06d}.json:{r.record(i, s)['digest']}".encode())
    return h.hexdigest()


def digests(store: str | Path, complete: bool = True) -> dict[str, str | int]:
    """``{"truth_digest", "store_digest", "frames"}`` of a store (``frames``: complete radar frames).

    ``complete``: raise :class:`StoreError` unless every frame of every per-frame stream has its
    record (a store that a killed run left half written has no final digest).
    """
    r = _reader(store)
    if complete:
        for s, count in r.streams.items():
            done = len(r.complete_frames(s)) if count is not None else None
            if count is not None and done != count:
                raise StoreError(f"{r.root}: stream {s} has {done} of {count} frames (finish it with --resume)")
    return {"truth_digest": truth_digest(r), "store_digest": store_digest(r),
            "frames": len(r.complete_frames("radar"))}
