"""The project gates itself on known ground truth: two fixed stores and the shipped methods' figures
against ``ci/baselines/`` (``python -m mmemp.regress --check-project``; ci/baselines/README.md).

The stores are simulated once per session (``gate_stores`` in conftest) and every test here re-scores
them: the passing gate, a simulator change named, planted regressions of each shipped method caught
by ``mmemp regress`` (exit 1, the figure named), and the change log that every re-recording needs.
"""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mmemp.cli import main as mmemp_main
from mmemp.regress import (
    CELL_FIGURES,
    PROJECT_BASELINES,
    PROJECT_CASES,
    baselines_id,
    check_project,
    compare_to_baseline,
    main,
)
from simtest.store import open_sequence

ROOT = Path(__file__).resolve().parents[1]


def test_baselines_are_committed_for_every_case_and_method_with_measured_tolerances():
    assert (PROJECT_BASELINES / "README.md").exists() and (PROJECT_BASELINES / "tolerances.json").exists()
    measured = json.loads((PROJECT_BASELINES / "tolerances.json").read_text())
    for name, case in PROJECT_CASES.items():
        store = json.loads((PROJECT_BASELINES / name / "store.json").read_text())
        assert store["fingerprint"]["per_frame"] and store["platform"]["versions"]
        for method in case.methods:
            doc = json.loads((PROJECT_BASELINES / name / f"{method}.json").read_text())
            assert set(doc["figures"]) == set(case.figures(method)), (name, method)
            assert doc["tolerance_source"] == measured["rule"]
            for fig, tol in doc["tolerances"].items():  # each tolerance is the measured one
                assert tol == measured["cases"][name][method][fig]["tolerance"]
    refine = json.loads((PROJECT_BASELINES / "urban_crossing" / "refine-marks.json").read_text())["figures"]
    # refinement marks: its checked-frame recall cannot be below its all-frame recall (unchecked frames mark nothing)
    assert refine["ghost_recall_checked_frames"] >= refine["ghost_recall_all_frames"] > 0


def test_project_gate_passes_on_the_shipped_pipeline(gate_stores, gate_figures):
    failures, text = check_project(gate_stores, figures=gate_figures)
    assert not failures, "project gate: " + "; ".join(failures) + "\n" + text
    assert text.count("identity: ") == len(PROJECT_CASES)
    for name, case in PROJECT_CASES.items():
        assert all(f"{name} {m}" in text for m in case.methods)


def test_refinement_is_gated_on_its_own_cloud_not_its_input(gate_figures):
    f = gate_figures["urban_crossing"]
    assert f["refine"]["clutter_per_frame"] < f["os-cfar"]["clutter_per_frame"]  # it removed points
    assert f["refine-marks"]["ghost_precision_all_frames"] is not None and "rpcdl_pct" not in f["refine-marks"]
    assert set(f) == set(PROJECT_CASES["urban_crossing"].methods)
    assert set(gate_figures["lab_cascade"]["rdm-folder"]) == set(CELL_FIGURES)


def test_gate_names_every_change_of_store_and_method_and_goes_on(gate_stores, gate_figures, tmp_path):
    """A store whose truth moved (digest and fingerprint) and a method figure that moved: both are named,
    and the methods are still compared after the store failed."""
    base = tmp_path / "baselines"
    shutil.copytree(PROJECT_BASELINES, base)
    path = base / "urban_crossing" / "store.json"
    doc = json.loads(path.read_text())
    doc["truth_digest"] = "0" * 64
    doc["fingerprint"]["per_frame"][2]["path_power_w"] *= 1.01
    doc["truth_per_frame"] += 100.0
    path.write_text(json.dumps(doc))
    mpath = base / "lab_cascade" / "generator.json"
    mdoc = json.loads(mpath.read_text())
    mdoc["figures"]["rpcdl_pct"] += 5.0
    mpath.write_text(json.dumps(mdoc))
    failures, text = check_project(gate_stores, base, figures=gate_figures)
    assert any(f.startswith("urban_crossing/store: frame 2 path_power_w") for f in failures)
    assert any(f.startswith("urban_crossing/store: truth_per_frame") for f in failures)
    assert any(f.startswith("lab_cascade/generator: rpcdl_pct") for f in failures)
    assert "neither the truth digest nor the numeric fingerprint" in text
    assert "urban_crossing ca-cfar" in text  # compared after the store failed


def _regress(store: Path, points: Path, case: str, method: str, capsys) -> tuple[int, str]:
    capsys.readouterr()
    code = mmemp_main(["regress", str(store), "--points", str(points), "--baseline",
                       str(PROJECT_BASELINES / case / f"{method}.json"), "-q"])
    return code, capsys.readouterr().err


def test_the_unchanged_methods_pass_mmemp_regress(gate_stores, capsys):
    store = gate_stores["urban_crossing"]
    for method, points in (("ca-cfar", store / "points" / "ca-cfar"),
                           ("refine-marks", store / "points" / "os-cfar_learned")):
        code, err = _regress(store, points, "urban_crossing", method, capsys)
        assert code == 0, err


def test_planted_cfar_threshold_one_db_up_fails_naming_the_figure(gate_stores, gate_figures, tmp_path, capsys):
    from mmemp.baselines.cfar import CfarKind
    from mmemp.pipeline import BaselineConfig, run_baseline

    store = gate_stores["urban_crossing"]
    params = json.loads((store / "points" / "ca-cfar" / "points.json").read_text())["parameters"]
    cfg = BaselineConfig(CfarKind.CA, threshold_db=params["factor_db"] + 1.0)
    points = run_baseline(store, cfg, tmp_path / "ca_plus_1db", progress=False).directory
    code, err = _regress(store, points, "urban_crossing", "ca-cfar", capsys)
    assert code == 1 and "regression against" in err and "rpcdl_pct" in err


def test_planted_classifier_threshold_moved_fails_naming_the_figure(gate_stores, gate_figures, tmp_path, capsys):
    from mmemp.refine.run import refine_points

    store = gate_stores["urban_crossing"]
    used = json.loads((store / "points" / "os-cfar_learned" / "refine.json").read_text())["parameters"]["threshold"]
    marks, _ = refine_points(store, store / "points" / "os-cfar", tmp_path / "moved", threshold=min(0.99, used + 0.3))
    code, err = _regress(store, marks, "urban_crossing", "refine-marks", capsys)
    assert code == 1 and "ghost_recall" in err


def test_planted_generator_operating_point_moved_fails_naming_the_figure(gate_stores, gate_figures, tmp_path,
                                                                          capsys):
    from mmemp.models.infer import enhance_sequence

    store = gate_stores["urban_crossing"]
    points = enhance_sequence(store, None, tmp_path / "t06", threshold=0.6, progress=False).directory  # 0.35 shipped
    code, err = _regress(store, points, "urban_crossing", "generator", capsys)
    assert code == 1 and "rpcdl_pct" in err


def test_a_swapped_generator_checkpoint_is_listed_as_moved(gate_stores, gate_figures, tmp_path, capsys):
    """The RDM-only checkpoint in place of the shipped one: on this store it is no worse beyond the
    tolerances (fewer clutter points, RPCDL 0.6 points lower), so the gate passes, and lists every
    figure that moved."""
    from mmemp.models.infer import RDM_MODEL, enhance_sequence

    store = gate_stores["urban_crossing"]
    points = enhance_sequence(store, RDM_MODEL, tmp_path / "swapped", progress=False).directory
    capsys.readouterr()
    code = mmemp_main(["regress", str(store), "--points", str(points), "--baseline",
                       str(PROJECT_BASELINES / "urban_crossing" / "generator.json")])
    out = capsys.readouterr().out
    assert code in (0, 1)
    moved = [ln.split()[0] for ln in out.splitlines() if "moved" in ln or "REGRESSED" in ln]
    assert {"rpcdl_pct", "chamfer_m", "clutter_per_frame"} <= set(moved)


def test_same_machine_determinism_of_the_ci_store(gate_stores, tmp_path):
    """The gate's store is bit-identical run to run on one machine: its first three frames, simulated again
    in a fresh process, have the same per-frame digests (cross-machine agreement is the fingerprint's job)."""
    out = tmp_path / "again"
    code = ("from mmemp.regress import build_project_store; "
            f"build_project_store({str(out)!r}, n_frames=3)")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, capture_output=True, timeout=600)
    a, b = open_sequence(gate_stores["urban_crossing"]), open_sequence(out)
    assert b.complete_frames() == [0, 1, 2]
    for i in range(3):
        assert a.record(i)["digests"] == b.record(i)["digests"], f"frame {i} differs between two runs"


def test_changelog_names_the_committed_baselines():
    text = (ROOT / "CHANGELOG.md").read_text()
    assert f"baselines id: {baselines_id()}" in text, (
        "ci/baselines were re-recorded without a CHANGELOG.md entry: run `python -m mmemp.regress "
        "--changelog-entry OLD_DIR` (scripts/update_baselines.sh prints it) and add it with the reason")
    for name in PROJECT_CASES:
        digest = json.loads((PROJECT_BASELINES / name / "store.json").read_text())["truth_digest"]
        assert digest[:12] in text, f"CHANGELOG.md does not name the {name} store digest {digest[:12]}"


def test_a_rerecording_without_entry_changes_the_id(tmp_path):
    base = tmp_path / "b"
    shutil.copytree(PROJECT_BASELINES, base)
    before = baselines_id(base)
    p = base / "urban_crossing" / "os-cfar.json"
    doc = json.loads(p.read_text())
    doc["figures"]["clutter_per_frame"] += 1.0
    p.write_text(json.dumps(doc))
    assert baselines_id(base) != before


def test_gate_command_refuses_an_existing_store(tmp_path, capsys):
    (tmp_path / "store").mkdir()
    assert main(["--check-project", "--store", str(tmp_path / "store")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


def test_update_is_one_documented_command():
    script = ROOT / "scripts" / "update_baselines.sh"
    assert "--update-project-baselines" in script.read_text() and "--changelog-entry" in script.read_text()
    readme = (PROJECT_BASELINES / "README.md").read_text()
    assert "scripts/update_baselines.sh" in readme and "CHANGELOG.md" in readme


def test_a_drop_in_one_figure_regresses_and_a_move_within_tolerance_is_listed():
    doc = json.loads((PROJECT_BASELINES / "urban_crossing" / "os-cfar.json").read_text())
    cur = copy.deepcopy(doc["figures"])
    tol = doc["tolerances"]["rpcdl_pct"]
    cur["rpcdl_pct"] -= 0.5 * tol
    rows = {r["figure"]: r for r in compare_to_baseline(cur, doc["figures"], doc["tolerances"])}
    assert not rows["rpcdl_pct"]["regressed"] and rows["rpcdl_pct"]["moved"]
    cur["rpcdl_pct"] -= tol
    rows = {r["figure"]: r for r in compare_to_baseline(cur, doc["figures"], doc["tolerances"])}
    assert rows["rpcdl_pct"]["regressed"]


@pytest.mark.slow
def test_gate_passes_on_a_store_of_another_vector_width(tmp_path):
    """The whole gate on stores simulated under another Dr.Jit vector width: the digest differs, the
    fingerprint holds, no method figure leaves its tolerance."""
    import os

    env = {**os.environ, "SIMTEST_LLVM_VECTOR_WIDTH": "4"}
    run = subprocess.run([sys.executable, "-m", "mmemp.regress", "--check-project"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=1800)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert "identity: numeric fingerprint" in run.stdout
