"""A campaign's dataset index: ``DIR/index.json`` and its table copy ``DIR/index.parquet``.

``index.json`` (format ``simtest-campaign-index``) holds the campaign's name, file and SHA-256,
and one row per sequence in campaign order: ``name``, ``store`` (the store directory, relative to
the index's folder), ``spec`` (base, scene, frames, values, split), ``split`` (train /
validation / test), ``scene_file``, ``scene_sha256``, ``status`` (pending / done / failed), and
when done ``truth_digest``, ``store_digest`` (:mod:`simtest.store.digest`), ``frames``,
``seconds`` (wall clock), ``cpu_seconds`` (CPU time of the worker process, all its threads),
``pid``, ``threads``; a failed row has ``error``.

``index.parquet`` has the same rows as a flat table, one column per field (``spec`` becomes
``base``, ``spec_scene``, ``spec_frames`` and ``values_json``), plus one typed column
``value.KEY`` per varied key (null where a sequence keeps the scene's own value), for pandas,
polars or DuckDB. The campaign-level fields are in the file's schema metadata. It is written
after ``index.json``, from the same rows, both by atomic rename.

:func:`stores` is what training commands and study recipes call: the store directories of the
rows that are done, optionally of one split.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from simtest.errors import StoreError

__all__ = ["FORMAT", "INDEX", "PARQUET", "SPLITS", "index_table", "read_index", "stores", "write_index"]

INDEX = "index.json"
PARQUET = "index.parquet"
FORMAT = "simtest-campaign-index"
SPLITS = ("train", "validation", "test")

_HEADER = ("format", "campaign", "campaign_file", "campaign_sha256")
_STRING_COLUMNS = ("name", "store", "split", "status", "base", "spec_scene", "scene_file", "scene_sha256",
                   "truth_digest", "store_digest", "error", "values_json", "family", "static_world_hash")
_FIX = "rerun `simtest campaign CAMPAIGN.toml -o DIR --resume` to rewrite it"


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def index_table(doc: dict[str, Any]):
    """The index document ``doc`` as a :class:`pyarrow.Table` (columns as in the module doc)."""
    import pyarrow as pa

    rows = doc["sequences"]
    cols: dict[str, list] = {c: [] for c in _STRING_COLUMNS}
    cols.update(spec_frames=[], frames=[], seconds=[], cpu_seconds=[], pid=[], threads=[])
    keys = sorted({k for r in rows for k in r["spec"]["values"]})
    values: dict[str, list] = {k: [] for k in keys}
    for r in rows:
        spec = r["spec"]
        flat = {**r, "base": spec["base"], "spec_scene": spec["scene"], "spec_frames": spec["frames"],
                "values_json": json.dumps(spec["values"], sort_keys=True)}
        for c in cols:
            cols[c].append(flat.get(c))
        for k in keys:
            values[k].append(spec["values"].get(k))
    arrays = {c: pa.array(cols[c], pa.string()) for c in _STRING_COLUMNS}
    arrays.update(spec_frames=pa.array(cols["spec_frames"], pa.int64()), frames=pa.array(cols["frames"], pa.int64()),
                  seconds=pa.array(cols["seconds"], pa.float64()),
                  cpu_seconds=pa.array(cols["cpu_seconds"], pa.float64()), pid=pa.array(cols["pid"], pa.int64()),
                  threads=pa.array(cols["threads"], pa.int64()))
    for k in keys:
        present = [v for v in values[k] if v is not None]
        if all(isinstance(v, str) for v in present):
            typ = pa.string()
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in present):
            typ = pa.int64()
        else:
            typ = pa.float64()
        arrays[f"value.{k}"] = pa.array(values[k], typ)
    meta = {h: str(doc.get(h, "")) for h in _HEADER}
    return pa.table(arrays, metadata=meta)


def write_index(out: Path, doc: dict[str, Any]) -> None:
    """Write ``out/index.json`` and then ``out/index.parquet`` from the index document ``doc``."""
    import io

    import pyarrow.parquet as pq

    _atomic_write(out / INDEX, (json.dumps(doc, indent=1) + "\n").encode())
    buf = io.BytesIO()
    pq.write_table(index_table(doc), buf)
    _atomic_write(out / PARQUET, buf.getvalue())


def _index_file(index_path: str | Path) -> Path:
    p = Path(index_path)
    return p / INDEX if p.is_dir() else p


def read_index(index_path: str | Path) -> dict[str, Any]:
    """The checked index document of ``index_path`` (``index.json``, ``index.parquet`` or their folder).

    Raises :class:`StoreError`, one line naming the file, when it is missing, is not a campaign
    index, or has a row without name, store, split or status.
    """
    path = _index_file(index_path)
    if not path.is_file():
        raise StoreError(f"{path}: no campaign index here (`simtest campaign CAMPAIGN.toml -o DIR` writes "
                         "DIR/index.json)")
    if path.suffix == ".parquet":
        doc = _read_parquet(path)
    else:
        try:
            doc = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise StoreError(f"{path}: damaged campaign index ({str(exc).splitlines()[0]}); {_FIX}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or not isinstance(doc.get("sequences"), list):
        raise StoreError(f"{path}: not a campaign index (no format '{FORMAT}' with a list of sequences); {_FIX}")
    for i, row in enumerate(doc["sequences"]):
        if not isinstance(row, dict):
            raise StoreError(f"{path}: damaged campaign index: sequences[{i}] is not an object; {_FIX}")
        for key in ("name", "split", "status"):
            if not isinstance(row.get(key), str):
                raise StoreError(f"{path}: damaged campaign index: sequences[{i}] has no '{key}'; {_FIX}")
        if row["split"] not in SPLITS:
            raise StoreError(f"{path}: damaged campaign index: sequences[{i}] has split '{row['split']}' (not "
                             f"{', '.join(SPLITS)}); {_FIX}")
        store = row.get("store", row["name"])  # indexes written before the 'store' field: DIR/NAME
        if not isinstance(store, str) or Path(store).is_absolute() or ".." in Path(store).parts:
            raise StoreError(f"{path}: damaged campaign index: sequences[{i}] has store {store!r} (a folder "
                             f"inside {path.parent} is expected); {_FIX}")
        row["store"] = store
    return doc


def _read_parquet(path: Path) -> dict[str, Any]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as exc:
        raise StoreError(f"{path}: damaged campaign index ({str(exc).splitlines()[0]}); {_FIX}") from None
    meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
    doc: dict[str, Any] = {h: meta.get(h) for h in _HEADER}
    rows = []
    for r in table.to_pylist():
        row = {k: v for k, v in r.items() if v is not None and not k.startswith("value.")}
        try:
            row["spec"] = {"name": row.get("name"), "base": row.pop("base", None), "scene": row.pop("spec_scene", None),
                           "frames": row.pop("spec_frames", None),
                           "values": json.loads(row.pop("values_json", "{}")), "split": row.get("split")}
        except ValueError as exc:
            raise StoreError(f"{path}: damaged campaign index (values_json: {exc}); {_FIX}") from None
        rows.append(row)
    doc["sequences"] = rows
    return doc


def stores(index_path: str | Path, split: str | None = None) -> list[Path]:
    """Store directories of the done rows of a campaign index, in campaign order.

    Args:
        index_path: ``DIR/index.json``, ``DIR/index.parquet`` or ``DIR``.
        split: ``train``, ``validation`` or ``test``; None: every split.

    Raises :class:`StoreError` (one line naming the index file) when the index is missing or
    damaged, ``split`` is not a split name, or a done row's store directory is gone.
    """
    path = _index_file(index_path)
    if split is not None and split not in SPLITS:
        raise StoreError(f"{path}: split '{split}' is not one of {', '.join(SPLITS)}")
    doc = read_index(path)
    out = []
    for row in doc["sequences"]:
        if row["status"] != "done" or (split is not None and row["split"] != split):
            continue
        store = path.parent / row["store"]
        if not (store / "manifest.json").is_file():
            raise StoreError(f"{path}: sequence {row['name']} is done but its store {store} is missing; {_FIX}")
        out.append(store)
    return out
