"""A store's manifest: its digest sidecar and the check of its structure.

``manifest.json`` is written first, then ``manifest.sha256`` (one ``sha256sum``-style line,
``<hex>  manifest.json``, so ``sha256sum -c manifest.sha256`` checks it too). Any edit to the
manifest after it was written -- a frame or stream count, a preset field, a mount, the scene
hash -- therefore no longer matches the sidecar, and readers refuse the store.

A write is: sidecar digest to ``manifest.sha256.tmp``, manifest by atomic rename, sidecar by
atomic rename. A run killed between the two renames leaves a manifest whose digest is the one in
``manifest.sha256.tmp``; only a resuming writer accepts that (it then rewrites both), readers and
``verify`` report it.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import fields
from numbers import Integral, Real
from pathlib import Path
from typing import Any

from simtest.errors import StoreError

FORMAT = "simtest-sequence"
FORMAT_VERSION = 3
MANIFEST = "manifest.json"
MANIFEST_DIGEST = "manifest.sha256"
_REGENERATE = "regenerate the sequence (`simtest generate SCENE -o DIR`)"


def _fsync_write(path: Path, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``path`` by a temporary file and rename: readers see the old or the new bytes, never a mix."""
    tmp = path.with_name(path.name + ".tmp")
    _fsync_write(tmp, data)
    os.replace(tmp, path)


def manifest_bytes(manifest: dict) -> bytes:
    return json.dumps(manifest, indent=1, sort_keys=True).encode()


def write_manifest(root: Path, manifest: dict) -> None:
    """Write ``root/manifest.json`` and then its digest sidecar (see the module docstring)."""
    data = manifest_bytes(manifest)
    side = root / MANIFEST_DIGEST
    side_tmp = side.with_name(side.name + ".tmp")
    _fsync_write(side_tmp, f"{hashlib.sha256(data).hexdigest()}  {MANIFEST}\n".encode())
    atomic_write_bytes(root / MANIFEST, data)
    os.replace(side_tmp, side)


def _sidecar_digest(path: Path) -> str | None:
    """The hex digest in a sidecar file, None when there is none; StoreError when it is malformed."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        raise StoreError(f"{path}: unreadable ({exc}); {_REGENERATE}") from None
    parts = text.split()
    if len(parts) != 2 or parts[1] != MANIFEST or len(parts[0]) != 64 or any(c not in "0123456789abcdef"
                                                                               for c in parts[0]):
        raise StoreError(f"{path}: damaged (expected one line '<sha256 hex>  {MANIFEST}'); {_REGENERATE}")
    return parts[0]


def read_manifest(root: Path, interrupted_ok: bool = False) -> dict:
    """Read, digest-check and structure-check ``root/manifest.json``; StoreError on any problem.

    ``interrupted_ok``: also accept the digest of an interrupted manifest write (resuming writers).
    """
    man = root / MANIFEST
    if not man.is_file():
        raise StoreError(f"{root}: no {MANIFEST}, not a sequence store (make one with `simtest generate SCENE -o DIR`)")
    try:
        data = man.read_bytes()
    except OSError as exc:
        raise StoreError(f"{man}: unreadable ({exc})") from None
    side = root / MANIFEST_DIGEST
    recorded = _sidecar_digest(side)
    actual = hashlib.sha256(data).hexdigest()
    if recorded is None:
        raise StoreError(f"{side}: missing, so the manifest cannot be checked (store written before format "
                         f"{FORMAT_VERSION}, or damaged); {_REGENERATE}")
    if actual != recorded:
        pending = _sidecar_digest(side.with_name(side.name + ".tmp"))
        if pending == actual:
            if not interrupted_ok:
                raise StoreError(f"{man}: its write was interrupted before {MANIFEST_DIGEST}; rerun the command "
                                 "with --resume")
        else:
            raise StoreError(f"{man}: does not match its digest in {MANIFEST_DIGEST} (edited or damaged after it "
                             f"was written); {_REGENERATE}")
    try:
        doc = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise StoreError(f"{man}: damaged manifest, not JSON ({exc}); {_REGENERATE}") from None
    check_manifest(doc, man)
    return doc


# -- structure ------------------------------------------------------------------------------------------


def _kind(x: Any) -> str:
    return type(x).__name__ if x is not None else "null"


def _is_int(x: Any) -> bool:
    return isinstance(x, Integral) and not isinstance(x, bool)


def _is_num(x: Any) -> bool:
    return isinstance(x, Real) and not isinstance(x, bool)


def _is_matrix(x: Any, rows: int | None, cols: int) -> bool:
    return (isinstance(x, list) and (rows is None or len(x) == rows)
            and all(isinstance(r, list) and len(r) == cols and all(_is_num(v) for v in r) for r in x))


def check_manifest(doc: Any, path: Path) -> None:
    """Raise StoreError ``PATH: [key] ...`` for the first key of ``doc`` a reader could not use."""
    def bad(key: str, expected: str, got: Any) -> StoreError:
        shown = json.dumps(got)[:40] if not isinstance(got, str) else repr(got[:40])
        return StoreError(f"{path}: [{key}] expected {expected}, got {shown} ({_kind(got)}); {_REGENERATE}")

    if not isinstance(doc, dict):
        raise StoreError(f"{path}: the manifest is a JSON {_kind(doc)}, not an object; {_REGENERATE}")
    if doc.get("format") != FORMAT:
        raise StoreError(f"{path}: [format] not a {FORMAT} store (format {doc.get('format')!r})")
    if doc.get("format_version") != FORMAT_VERSION:
        raise StoreError(f"{path}: [format_version] store format {doc.get('format_version')!r}, this reader reads "
                         f"{FORMAT_VERSION}; {_REGENERATE}")

    def need(key: str, ok, expected: str, required: bool = True) -> Any:
        if key not in doc:
            if required:
                raise StoreError(f"{path}: [{key}] missing; {_REGENERATE}")
            return None
        if not ok(doc[key]):
            raise bad(key, expected, doc[key])
        return doc[key]

    n = need("n_frames", lambda v: _is_int(v) and v >= 0, "a frame count (integer >= 0)")
    need("seed", _is_int, "an integer seed")
    need("scene_sha256", lambda v: isinstance(v, str) and len(v) == 64, "a SHA-256 hex digest")
    objects = need("objects", lambda v: isinstance(v, list) and all(isinstance(s, str) for s in v),
                   "a list of object names")
    need("object_kinds", lambda v: isinstance(v, list) and len(v) == len(objects)
         and all(isinstance(s, str) for s in v), f"a list of {len(objects)} object kinds", required=False)
    need("frame_times_s", lambda v: isinstance(v, list) and len(v) == n and all(_is_num(t) for t in v),
         f"a list of {n} times [s]", required=False)
    streams = need("streams", lambda v: isinstance(v, dict) and all(
        isinstance(k, str) and (c is None or (_is_int(c) and c >= 0)) for k, c in v.items()),
        "an object of stream name -> frame count (or null for a stream written in one piece)")
    if streams.get("radar") != n:
        raise bad("streams.radar", f"the radar frame count {n} (n_frames)", streams.get("radar"))
    need("frames_complete", lambda v: isinstance(v, dict) and all(_is_int(c) for c in v.values()),
         "an object of stream name -> count", required=False)
    for key in ("T_ego_radar", "T_ego_camera", "T_ego_imu"):
        need(key, lambda v: _is_matrix(v, 4, 4), "a 4x4 matrix of numbers")
    if "camera" in streams:
        need("camera", lambda v: isinstance(v, dict) and _is_matrix(v.get("K"), 3, 3)
             and _is_int(v.get("width")) and _is_int(v.get("height")),
             "an object with width, height and K (3x3)")
    _check_preset(need("preset", lambda v: isinstance(v, dict), "an object of radar preset fields"), path, bad)


def _check_preset(d: dict, path: Path, bad) -> None:
    from simtest.radar.presets import RadarPreset

    names = {f.name: str(f.type) for f in fields(RadarPreset)}
    for name in sorted(set(names) - set(d) - {"hardware"}):  # hardware: optional (older stores lack it)
        raise StoreError(f"{path}: [preset.{name}] missing; {_REGENERATE}")
    for name in sorted(set(d) - set(names)):
        raise StoreError(f"{path}: [preset.{name}] unknown preset field; {_REGENERATE}")
    for name, typ in names.items():
        if name not in d:  # only the optional hardware table can be absent here
            continue
        v = d[name]
        if typ == "str" and not isinstance(v, str):
            raise bad(f"preset.{name}", "a string", v)
        if typ == "int" and not (_is_int(v) and v > 0):
            raise bad(f"preset.{name}", "a positive integer", v)
        if typ == "float" and not _is_num(v):
            raise bad(f"preset.{name}", "a number", v)
        if "ndarray" in typ and not (_is_matrix(v, None, 3) and len(v) > 0):
            raise bad(f"preset.{name}", "a list of antenna positions [x, y, z] (m)", v)
