"""Marked cells of a frame folder (``mmemp enhance`` on recorded frames) and their cell-level score.

On a frame folder without the per-channel cube (mmEMP's released maps) there is no angle, hence
no point cloud: what a detector gives is the set of marked RD cells. A *cells directory*::

    cells.json     {"format": "mmemp-cells", "format_version": 1, "layout", "source": folder,
                    "method", "parameters", "frames": [{"index", "name", "file", "n_cells"}]}
    NNNNNN.npz     mask bool [R, D] (marked cells), probability float32 [R, D] (generator output)

Cell-level score against the folder's label matrices (:func:`score_cells`): per frame and pooled
over frames, precision = |marked and labelled| / |marked|, recall = |marked and labelled| /
|labelled|, F1 their harmonic mean. What the score means depends on the labels: mmEMP's released
``binary_matrix`` is ``DopplerFFTOutinte > 100`` (a threshold of the map itself, not a
visual-inertial label), so against it the score measures agreement with a fixed 100 dB
threshold, not detection of real objects.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mmemp.datasets.base import DatasetError

__all__ = ["CELLS_FORMAT", "CellsWriter", "cell_scores", "read_cells", "score_cells"]

CELLS_FORMAT = "mmemp-cells"
MMEMP_LABEL_NOTE = ("mmEMP's released labels are the cells with DopplerFFTOutinte > 100 dB, a threshold of the map "
                    "itself, not visual-inertial labels: this scores agreement with that threshold, not detection "
                    "of real objects")


class CellsWriter:
    """Write a cells directory frame by frame (``cells.json`` rewritten after each frame)."""

    def __init__(self, directory: str | Path, layout: str, source: str | Path, method: str,
                 parameters: dict[str, Any]) -> None:
        self.directory = Path(directory)
        index = self.directory / "cells.json"
        if self.directory.exists() and not index.exists() and any(self.directory.iterdir()):
            raise DatasetError(f"{self.directory}: not empty and holds no cells.json; choose another output")
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DatasetError(f"{self.directory}: cannot create it ({exc.strerror}); give an output with -o") from None
        for old in self.directory.glob("[0-9]" * 6 + ".npz"):
            old.unlink()
        (self.directory / "metrics_cells.json").unlink(missing_ok=True)
        self.doc: dict[str, Any] = {"format": CELLS_FORMAT, "format_version": 1, "layout": layout,
                                    "source": str(Path(source).resolve()), "method": method,
                                    "parameters": parameters, "complete": False, "frames": []}
        self._write()

    def _write(self) -> None:
        tmp = self.directory / "cells.json.tmp"
        tmp.write_text(json.dumps(self.doc, indent=1, allow_nan=False))
        tmp.replace(self.directory / "cells.json")

    def add(self, index: int, name: str, mask: np.ndarray, probability: np.ndarray | None = None) -> None:
        file = f"{int(index):06d}.npz"
        arrays = {"mask": np.asarray(mask, bool)}
        if probability is not None:
            arrays["probability"] = np.asarray(probability, np.float32)
        np.savez_compressed(self.directory / file, **arrays)
        n = int(arrays["mask"].sum())
        self.doc["frames"].append({"index": int(index), "name": name, "file": file, "n_cells": n})
        self._write()

    def close(self) -> dict[str, Any]:
        self.doc["complete"] = True
        self._write()
        return self.doc


def read_cells(directory: str | Path) -> tuple[dict[str, Any], dict[int, np.ndarray]]:
    """(cells.json, {frame index: mask [R, D] bool}) of a complete cells directory."""
    d = Path(directory)
    try:
        doc = json.loads((d / "cells.json").read_text())
    except FileNotFoundError:
        raise DatasetError(f"{d}: no cells.json; make it with `mmemp enhance FOLDER -o {d}`") from None
    except ValueError as exc:
        raise DatasetError(f"{d / 'cells.json'}: not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != CELLS_FORMAT or not doc.get("complete"):
        raise DatasetError(f"{d / 'cells.json'}: not a complete {CELLS_FORMAT} directory; rerun `mmemp enhance`")
    masks = {}
    for f in doc["frames"]:
        try:
            with np.load(d / f["file"], allow_pickle=False) as z:
                masks[int(f["index"])] = np.asarray(z["mask"], bool)
        except (OSError, KeyError, ValueError) as exc:
            raise DatasetError(f"{d / f['file']}: unreadable cells file ({type(exc).__name__})") from None
    return doc, masks


def cell_scores(marked: np.ndarray, label: np.ndarray) -> dict[str, Any]:
    """Cell counts and precision / recall / F1 of ``marked`` against ``label`` (both [R, D] bool)."""
    m, lab = np.asarray(marked, bool), np.asarray(label, bool)
    if m.shape != lab.shape:
        raise DatasetError(f"marked cells {list(m.shape)} and label matrix {list(lab.shape)} differ in shape")
    tp = int(np.sum(m & lab))
    n_m, n_l = int(m.sum()), int(lab.sum())
    p = tp / n_m if n_m else None
    r = tp / n_l if n_l else None
    f1 = 2 * p * r / (p + r) if p is not None and r is not None and p + r > 0 else (0.0 if n_m and n_l else None)
    return {"marked": n_m, "labelled": n_l, "true_positive": tp, "precision": p, "recall": r, "f1": f1}


def score_cells(folder, cells_dir: str | Path) -> dict[str, Any]:
    """Score a cells directory against a frame folder's label matrices; writes ``metrics_cells.json``.

    Args:
        folder: frame folder reader (its frames must carry ``label``).
        cells_dir: the cells directory made from that folder.

    Returns:
        {"frames": [per-frame scores with index, name], "overall": pooled scores, "labels_note": ...}.
    """
    doc, masks = read_cells(cells_dir)
    rows, tot_m, tot_l = [], [], []
    for i, mask in sorted(masks.items()):
        fr = folder.frame(i)
        if fr.label is None:
            raise DatasetError(f"{folder.root}: frame {fr.name} has no label matrix (label/{fr.name}.mat)")
        rows.append({"index": i, "name": fr.name, **cell_scores(mask, fr.label)})
        tot_m.append(mask)
        tot_l.append(fr.label)
    if not rows:
        raise DatasetError(f"{cells_dir}: no frames to score")
    overall = cell_scores(np.stack(tot_m), np.stack(tot_l))
    note = MMEMP_LABEL_NOTE if folder.layout == "mmemp" else "labels: the folder's label matrices"
    result = {"format": "mmemp-cell-metrics", "source": str(Path(folder.root).resolve()),
              "method": doc.get("method"), "frames": rows, "overall": overall, "labels_note": note}
    out = Path(cells_dir) / "metrics_cells.json"
    out.write_text(json.dumps(result, indent=1))
    return result
