"""What the sim-trained generator finds on recorded frames: ``python -m mmemp.datasets.figures FOLDER CELLS -o OUT``.

FOLDER is a frame folder without ground truth (e.g. mmEMP's released maps); CELLS the cells directory
``mmemp enhance FOLDER -o CELLS`` wrote. For every frame: one figure with the recorded RDM, the cells a
CA-CFAR marks on the same map (Pfa 1e-4, guard 2,2, train 8,4, the baselines' defaults) and the cells the
generator marks, each with the folder's label matrix outlined when it has one; and ``real_frames.json``
with per frame the cell counts, where the cells lie (the share in the first 8 range bins, where antenna
coupling sits, and within +-2 Doppler bins of zero) and both detectors' cell scores against the labels.

What can be concluded is limited, and the README says so: mmEMP's released labels are a threshold of
the map itself (``> 100 dB``; :func:`label_is_threshold` checks it on every frame), so agreement with them is
agreement with a fixed threshold, not detection of real objects; the frames have no truth for objects or ghosts.
So the JSON puts the trivial baseline beside the generator and CA-CFAR (:func:`threshold_baselines`): mark the
cells above the frame's median + k dB, with k chosen on one half of the frames (best mean F1 against the labels)
and scored on the other half, and the reverse. Without CELLS, ``python -m mmemp.datasets.figures FOLDER -o OUT``
adds these to an existing ``OUT/real_frames.json`` (the generator is not run again).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

NEAR_RANGE_BINS = 8
ZERO_DOPPLER_BINS = 2
#: the offsets k [dB] over the frame's median the threshold baseline chooses from
K_GRID_DB = tuple(float(k) for k in np.arange(0.0, 20.01, 0.5))
#: mmEMP's released labels: cells of the map above this level [dB]
MMEMP_LABEL_DB = 100.0


def label_is_threshold(rdm_db: np.ndarray, label: np.ndarray, level_db: float = MMEMP_LABEL_DB) -> bool:
    """Whether a frame's label matrix is exactly ``rdm_db > level_db``."""
    return bool(np.array_equal(np.asarray(label, bool), np.asarray(rdm_db) > level_db))


def _mean_f1(frames: list, k: float) -> float:
    from mmemp.datasets.cells import cell_scores

    return float(np.mean([cell_scores(f.rdm_db > np.median(f.rdm_db) + k, np.asarray(f.label, bool))["f1"] or 0.0
                          for f in frames]))


def threshold_baselines(frames: list, per_frame: dict[str, dict] | None = None) -> dict:
    """The median + k dB threshold, k chosen on one half of the labelled frames (first half / second half, by name)
    and scored on the other, both ways; beside it the mean F1 of the other detectors (``per_frame``: method -> frame
    name -> F1) on the same scored half."""
    frames = [f for f in sorted(frames, key=lambda f: f.name) if f.label is not None]
    if len(frames) < 2:
        return {"halves": [], "note": "fewer than two labelled frames: no split into halves"}
    h = len(frames) // 2
    halves = []
    for fit, score in ((frames[:h], frames[h:]), (frames[h:], frames[:h])):
        f1_fit = [_mean_f1(fit, k) for k in K_GRID_DB]
        k = K_GRID_DB[int(np.argmax(f1_fit))]
        row = {"fit_frames": [f.name for f in fit], "scored_frames": [f.name for f in score], "k_db": k,
               "f1_fit": max(f1_fit), "f1_scored": _mean_f1(score, k)}
        for method, f1s in (per_frame or {}).items():
            vals = [f1s.get(f.name) for f in score]
            row[f"{method}_f1_scored"] = float(np.mean(vals)) if all(v is not None for v in vals) else None
        halves.append(row)
    return {"rule": "cells above the frame's median + k dB; k on a grid of 0-20 dB in 0.5 dB steps, chosen by the "
                    "mean F1 against the labels on the fit half, scored on the other half",
            "halves": halves, "labels_are_threshold_100db": [label_is_threshold(f.rdm_db, f.label) for f in frames]}


def cfar_cells(rdm_db: np.ndarray, n_channels: int = 1) -> np.ndarray:
    """[R, D] bool: CA-CFAR cells of a map integrated over ``n_channels`` channels, given in dB (any reference;
    the threshold factor for Pfa 1e-4 is that of the integrated statistic, as the baselines use it)."""
    from mmemp.baselines.cfar import CfarKind, run_cfar

    p = 10.0 ** ((rdm_db - np.median(rdm_db)) / 10.0)  # the reference cancels in the CFAR ratio
    return run_cfar(p, CfarKind.CA, guard=(2, 2), train=(8, 4), pfa=1e-4, n_channels=n_channels).mask


def where(mask: np.ndarray) -> dict:
    n = int(mask.sum())
    d0 = mask.shape[1] // 2
    return {"n_cells": n,
            "near_range_share": None if not n else round(float(mask[:NEAR_RANGE_BINS].sum() / n), 4),
            "zero_doppler_share": None if not n else round(float(
                mask[:, d0 - ZERO_DOPPLER_BINS:d0 + ZERO_DOPPLER_BINS + 1].sum() / n), 4)}


def plot_frame(rdm_db, cfar, gen, label, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(11, 4.2), sharey=True)
    ext = (-rdm_db.shape[1] // 2, rdm_db.shape[1] // 2, rdm_db.shape[0], 0)
    im = axes[0].imshow(rdm_db - np.median(rdm_db), aspect="auto", extent=ext, cmap="viridis")
    fig.colorbar(im, ax=axes[0], label="dB over the median")
    axes[0].set_title("recorded RDM")
    for ax, m, name in ((axes[1], cfar, "CA-CFAR cells"), (axes[2], gen, "generator cells")):
        ax.imshow(m, aspect="auto", extent=ext, cmap="Greys", vmin=0, vmax=1)
        ax.set_title(f"{name} ({int(m.sum())})")
    for ax in axes:
        if label is not None:
            ax.contour(np.arange(ext[0], ext[1]) + 0.5, np.arange(rdm_db.shape[0]) + 0.5, label, levels=[0.5],
                       colors="r", linewidths=0.4)
        ax.set_xlabel("Doppler bin (0 = zero Doppler)")
    axes[0].set_ylabel("range bin")
    fig.suptitle(title + ("; red: the folder's label matrix" if label is not None else ""), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def real_frames_report(folder: str | Path, cells: str | Path, out: str | Path) -> dict:
    from mmemp.datasets import open_folder
    from mmemp.datasets.cells import MMEMP_LABEL_NOTE, cell_scores, read_cells

    folder, out = Path(folder), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    reader = open_folder(folder)
    meta, masks = read_cells(cells)
    pre = getattr(reader, "preset", None)
    n_channels = int(pre.n_tx * pre.n_rx) if pre is not None else 1
    rows = []
    for i in reader.frames():
        fr = reader.frame(i)
        gen = np.asarray(masks[i], bool)
        cf = cfar_cells(fr.rdm_db, n_channels)
        row = {"index": i, "name": fr.name, "generator": where(gen), "ca_cfar": where(cf)}
        if fr.label is not None:
            lab = np.asarray(fr.label, bool)
            row["label_cells"] = int(lab.sum())
            row["generator"]["against_labels"] = cell_scores(gen, lab)
            row["ca_cfar"]["against_labels"] = cell_scores(cf, lab)
        png = out / f"frame_{fr.name}.png"
        plot_frame(fr.rdm_db, cf, gen, fr.label, f"{folder.name} {fr.name}", png)
        row["figure"] = png.name
        rows.append(row)
    doc = {"folder": folder.name, "layout": reader.layout, "cfar_channels": n_channels,
           "cells_method": meta.get("method"),
           "cells_parameters": meta.get("parameters"), "frames": rows,
           "labels_note": MMEMP_LABEL_NOTE if reader.layout == "mmemp" else None}
    doc["threshold_baseline"] = threshold_baselines([reader.frame(i) for i in reader.frames()], _f1s(rows))
    (out / "real_frames.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")
    return doc


def _f1s(rows: list[dict]) -> dict[str, dict]:
    return {m: {r["name"]: r[m].get("against_labels", {}).get("f1") for r in rows} for m in ("generator", "ca_cfar")}


def add_threshold_baselines(folder: str | Path, out: str | Path) -> dict:
    """Add :func:`threshold_baselines` to an existing ``OUT/real_frames.json`` (its generator and CA-CFAR rows kept)."""
    from mmemp.datasets import open_folder
    from mmemp.errors import MmempError

    path = Path(out) / "real_frames.json"
    if not path.is_file():
        raise MmempError(f"{path}: no real_frames.json to add the threshold baselines to; give the CELLS directory")
    doc = json.loads(path.read_text())
    reader = open_folder(folder)
    doc["threshold_baseline"] = threshold_baselines([reader.frame(i) for i in reader.frames()], _f1s(doc["frames"]))
    path.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    return doc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mmemp.datasets.figures", description=__doc__.splitlines()[0])
    ap.add_argument("folder", help="frame folder (e.g. ../shared/data/mmemp-real)")
    ap.add_argument("cells", nargs="?", help="cells directory of `mmemp enhance FOLDER -o CELLS` (omitted: add the "
                                             "threshold baselines to OUT/real_frames.json)")
    ap.add_argument("-o", "--output", required=True, help="report directory")
    args = ap.parse_args(argv)
    from mmemp.errors import MmempError

    try:
        if args.cells is None:
            doc = add_threshold_baselines(args.folder, args.output)
            print(f"added the threshold baselines to {args.output}/real_frames.json")
            return 0
        doc = real_frames_report(args.folder, args.cells, args.output)
    except MmempError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {len(doc['frames'])} frame figures and real_frames.json to {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
