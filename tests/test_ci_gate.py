"""The project gates itself on known ground truth: the CI store and the shipped pipeline's figures
against ``ci/baselines/`` (``python -m mmemp.regress --check-project``; ci/baselines/README.md).

A change that makes the simulator's truth move or a shipped method worse fails here with the figure
named. Re-record after a deliberate change with ``bash scripts/update_baselines.sh``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from mmemp.regress import (
    FIGURES,
    PROJECT_BASELINES,
    PROJECT_METHODS,
    build_project_store,
    check_project,
    compare_to_baseline,
    main,
)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ci_store(tmp_path_factory) -> Path:
    """The CI store, generated afresh from ci/scene.toml (8 radar frames with IMU, seconds)."""
    return build_project_store(tmp_path_factory.mktemp("ci_gate") / "store")


def test_baselines_are_committed_for_every_shipped_method():
    assert (PROJECT_BASELINES / "store.json").exists() and (PROJECT_BASELINES / "README.md").exists()
    for method in PROJECT_METHODS:
        doc = json.loads((PROJECT_BASELINES / f"{method}.json").read_text())
        assert set(doc["figures"]) == set(FIGURES), method  # re-record when the figure set changes
        assert doc["figures"]["rpcdl_pct"] is not None and doc["figures"]["n_empty_pred_frames"] is not None
    refine = json.loads((PROJECT_BASELINES / "refine.json").read_text())["figures"]
    # refinement marks: its checked-frame recall cannot be below its all-frame recall (unchecked frames mark nothing)
    assert refine["ghost_recall_checked_frames"] >= refine["ghost_recall_all_frames"] > 0


def test_project_gate_passes_on_the_shipped_pipeline(ci_store):
    failures, text = check_project(ci_store)
    assert not failures, "project gate: " + "; ".join(failures) + "\n" + text
    assert "truth_digest" in text and all(m in text for m in PROJECT_METHODS)


def test_gate_names_a_simulator_change(ci_store, tmp_path):
    # a store baseline whose truth differs (as after a change of the truth definition) fails, named
    base = tmp_path / "baselines"
    shutil.copytree(PROJECT_BASELINES, base)
    doc = json.loads((base / "store.json").read_text())
    doc["truth_per_frame"] += 1.0
    doc["truth_digest"] = "0" * 64
    (base / "store.json").write_text(json.dumps(doc))
    failures, _ = check_project(ci_store, base)
    assert any(f.startswith("store: truth_digest") for f in failures)
    assert any(f.startswith("store: truth_per_frame") for f in failures)


def test_gate_names_a_method_that_drops_frames(ci_store, tmp_path):
    """A method that outputs nothing on two frames: its medians over frames need not get worse, but the
    gate fails on the empty-frame count (and on RPCDL)."""
    from mmemp.baselines.cfar import CfarKind
    from mmemp.pipeline import BaselineConfig, PointsDirectory, PointsWriter, evaluate_points, run_baseline
    from mmemp.pointcloud import PointCloud
    from simtest.store import open_sequence

    reader = open_sequence(ci_store)
    full = run_baseline(ci_store, BaselineConfig(CfarKind("os-cfar")), tmp_path / "os", progress=False)
    writer = PointsWriter(tmp_path / "gaps", "os-cfar", {}, reader)
    for i in full.frames:
        cloud, _ = PointsDirectory.open(full.directory).load(i)
        writer.add(i, PointCloud.empty(labelled=True) if i in (2, 5) else cloud, reader.time_s(i))
    writer.close()
    o = evaluate_points(ci_store, tmp_path / "gaps", progress=False).overall
    assert o["n_empty_pred_frames"] == 2 and o["n_frames_in_medians"] == o["n_frames"] - 2
    baseline = json.loads((PROJECT_BASELINES / "os-cfar.json").read_text())
    rows = {r["figure"]: r for r in compare_to_baseline({k: o.get(k) for k in FIGURES}, baseline["figures"])}
    assert rows["n_empty_pred_frames"]["regressed"] and rows["rpcdl_pct"]["regressed"]


def test_gate_command_refuses_an_existing_store(tmp_path, capsys):
    (tmp_path / "store").mkdir()
    assert main(["--check-project", "--store", str(tmp_path / "store")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


def test_update_is_one_documented_command():
    script = ROOT / "scripts" / "update_baselines.sh"
    assert "--update-project-baselines" in script.read_text()
    readme = (PROJECT_BASELINES / "README.md").read_text()
    assert "scripts/update_baselines.sh" in readme and "why" in readme
