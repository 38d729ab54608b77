"""The page `mmemp report DATA` writes (mmemp/report/summary.py): rows named by what made them, a refinement's
marks as columns of its input's row, arrows on the columns, the truth's size, reconstruction results."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mmemp.cli import main
from mmemp.pipeline import PointsDirectory, PointsWriter
from simtest.store import open_sequence


def _table(page: str) -> list[list[str]]:
    """The cells of the points table's rows (header first)."""
    lines = [ln for ln in page.split("## Point clouds against the radar-visible truth")[1].split("\n## ")[0]
             .splitlines() if ln.startswith("| ")]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]


def _refinement(data: Path, source: Path, rule: str) -> Path:
    """A refinement's output as `mmemp refine` lays it out (marks directory with refine.json, the refined cloud in
    its `refined/`), marking every other point of ``source``; the store has no IMU, so refine itself cannot run."""
    reader = open_sequence(data)
    src = PointsDirectory.open(source)
    out = source.parent / f"{source.name}_refined"
    params = {"source_points": str(source), "transforms": "flow", "rule": rule, "threshold": 0.5, "frames": 2}
    marked = PointsWriter(out, "refine", params, reader)
    kept = PointsWriter(out / "refined", "refine", {**params, "removed": "spurious points"}, reader)
    for i in src.frames:
        cloud, _ = src.load(i)
        marks = np.arange(len(cloud)) % 2 == 1
        marked.add(i, cloud, 0.1 * i, spurious=marks)
        kept.add(i, cloud.select(~marks), 0.1 * i)
    marked.close()
    kept.close()
    (out / "refine.json").write_text(json.dumps({"parameters": params, "frames": []}))
    return out


@pytest.fixture()
def store(tiny_radar_store, tmp_path) -> Path:
    data = tmp_path / "store"
    shutil.copytree(tiny_radar_store, data)
    assert main(["baseline", str(data), "--method", "os-cfar", "-q"]) == 0
    assert main(["evaluate", str(data), "--points", str(data / "points" / "os-cfar"), "-q"]) == 0
    return data


def _page(data: Path, tmp_path: Path, name: str = "report") -> str:
    assert main(["report", str(data), "-o", str(tmp_path / name), "-q"]) == 0
    return (tmp_path / name / "README.md").read_text()


def test_rows_arrows_and_truth_size(store, tmp_path):
    page = _page(store, tmp_path)
    header, *rows = _table(page)
    assert header[0] == "points" and header[-1] == "how it was made"
    arrows = dict(h.rsplit(" ", 1) for h in header[1:-1] if h[-1] in "↑↓")
    assert arrows["RPCDL %"] == "↑" and arrows["Chamfer m"] == "↓" and arrows["clutter/frame"] == "↓"
    assert arrows["ghost precision"] == "↑" and arrows["ghost recall"] == "↑" and arrows["real lost %"] == "↓"
    assert {h for h in header[1:-1] if h[-1] not in "↑↓"} == {"pts/frame", "checked frames"}
    assert [r[0] for r in rows] == ["os-cfar"]
    assert rows[0][-1] == "CFAR, no training" and rows[0][header.index("ghost precision ↑")] == "-"
    # the truth's definition and size: the scored figure beside the whole cloud's, both counted here
    metrics = json.loads((store / "points" / "os-cfar" / "metrics.json").read_text())
    reader = open_sequence(store)
    visible = [int(np.sum(reader.truth_cloud(i)["snr_db"] >= metrics["truth_snr_db"])) for i in range(2)]
    total = [len(reader.truth_cloud(i)["snr_db"]) for i in range(2)]
    assert f"**{np.mean(visible):.1f} visible truth points per frame**" in page
    assert f"of {np.mean(total):.1f} truth-cloud points per frame before the SNR cut" in page
    assert np.mean(total) > np.mean(visible) > 0


def test_refinement_marks_are_columns_of_its_inputs_row(store, tmp_path):
    out = _refinement(store, store / "points" / "os-cfar", "learned")
    for d in (out, out / "refined"):
        assert main(["evaluate", str(store), "--points", str(d), "-q"]) == 0
    page = _page(store, tmp_path)
    header, *rows = _table(page)
    names = [r[0] for r in rows]
    assert names == ["os-cfar", "os-cfar + refine (learned) (`os-cfar_refined/refined`)"]  # no row of the marks
    col = {h: i for i, h in enumerate(header)}
    base, refined = rows
    marks = json.loads((out / "metrics.json").read_text())["overall"]
    assert marks["ghost_precision_checked_frames"] is not None or marks["ghost_recall_checked_frames"] is not None
    assert base[col["ghost recall ↑"]] == format(marks["ghost_recall_checked_frames"], ".2f")
    assert base[col["real lost % ↓"]] == format(100 * marks["real_lost_checked_frames"], ".1f")
    assert base[col["checked frames"]] == str(marks["n_checked_frames"])
    assert base[col["pts/frame"]] != refined[col["pts/frame"]]      # the refined cloud's own figures
    assert refined[col["ghost recall ↑"]] == "-"                     # it carries no marks
    assert "marks: refine (learned) (`os-cfar_refined`)" in base[-1] and "the marked points removed" in refined[-1]


def test_own_points_directory_shows_its_description(store, tmp_path):
    own = store / "points" / "mine"
    shutil.copytree(store / "points" / "os-cfar", own)
    doc = json.loads((own / "points.json").read_text())
    doc.update(method="hand-picked", description="os-cfar points with the floor cut away by hand")
    (own / "points.json").write_text(json.dumps(doc))
    page = _page(store, tmp_path)
    rows = {r[0]: r for r in _table(page)[1:]}
    assert rows["hand-picked (`mine`)"][-1] == "os-cfar points with the floor cut away by hand"
    doc.pop("description")
    (own / "points.json").write_text(json.dumps(doc))
    rows = {r[0]: r for r in _table(_page(store, tmp_path, "again"))[1:]}
    assert rows["hand-picked (`mine`)"][-1] == "hand-picked (points.json gives no description)"


def test_reconstruction_results_on_the_page(store, tmp_path):
    assert "## Reconstruction" not in _page(store, tmp_path)
    (store / "recon").mkdir()
    ev = {"camera_interval_s": 0.1, "sources": {"ground-plane": {
        "dyn_cam_median_m": 0.123, "dyn_median_m": 0.2, "trans_median_m": 0.05, "objects_ok": 3, "objects": 4,
        "label_iou_truth": 0.5, "label_recall_truth": 0.6, "dyn_cell_recall": 0.7, "dyn_cell_precision": 0.8}}}
    (store / "recon" / "summary.json").write_text(json.dumps(ev))
    page = _page(store, tmp_path, "with-recon")
    section = page.split("## Reconstruction against the truth")[1].split("\n## ")[0]
    assert "| source | dyn 3-D cam m ↓ | dyn 3-D world m ↓ | transl. m ↓ | objects ok ↑ |" in section
    assert "| ground-plane | 0.123 | 0.200 | 0.050 | 3/4 | 0.500 | 0.600 | 0.700 | 0.800 |" in section
