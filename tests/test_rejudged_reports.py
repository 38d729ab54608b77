"""The re-judged reports (COLMAP, generator, refinement, DVIR): their committed metric tables give the verdicts their
JSON holds, at the drive level (mmemp.stats), and a design of one or two drives is called underpowered."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from mmemp.stats import UNDERPOWERED, read_table, verdict_kind
from mmemp.studies import load_study

ROOT = Path(__file__).resolve().parents[1]

#: report folder -> (study module, where its claims sit in the JSON)
REPORTS = {"colmap": ("colmap_baseline", lambda d: [c for p in d["poses"] for c in d["summary"][p]["claims"]]),
           "generator": ("generator", lambda d: d["frozen"]["claims"]),
           "refine": ("refine", lambda d: d["claims"]),
           "dvir": ("dvir", lambda d: d["claims"])}


@pytest.mark.parametrize("name", sorted(REPORTS))
def test_committed_table_gives_the_committed_verdicts(name):
    study, claims_of = REPORTS[name]
    mod = load_study(study)
    doc = json.loads((ROOT / "reports" / name / mod.RESULTS_FILE).read_text())
    table = read_table(ROOT / "reports" / name / "metrics.parquet")
    again = mod.rejudge(copy.deepcopy(doc), table)
    old, new = claims_of(doc), claims_of(again)
    assert old and [c["verdict"] for c in new] == [c["verdict"] for c in old]
    for c in new:
        verdict_kind(c["verdict"])
        assert c["n_drives"] >= 1 and c["n_frames"] >= 1
        if c["n_drives"] <= 3:  # 2 / 2^3 = 0.25: no test over so few drives reaches 5 %
            assert c["verdict"] == f"{UNDERPOWERED} ({c['n_drives']} drives)"
    assert again["stats"]["unit"].startswith("drive") and again["stats"]["code_version"]
    assert "seeds" in again["provenance"] and "fingerprints" in again["provenance"]


def test_table_rebuilt_from_json_matches_the_committed_one():
    """metric_table of the committed JSON is the committed Parquet (the table is a function of the report)."""
    for name, (study, _) in REPORTS.items():
        mod = load_study(study)
        doc = json.loads((ROOT / "reports" / name / mod.RESULTS_FILE).read_text())
        a, b = mod.metric_table(doc), read_table(ROOT / "reports" / name / "metrics.parquet")
        assert a.schema == b.schema and a.num_rows == b.num_rows, name
        for col in a.column_names:
            x, y = (t[col].to_numpy(zero_copy_only=False) for t in (a, b))
            assert (list(x) == list(y)) if x.dtype == object else np.array_equal(x, y, equal_nan=True), (name, col)


def test_colmap_frame_level_p_is_not_a_verdict():
    """COLMAP better on every frame (frame-level Wilcoxon p < 1e-5) is two drives at the drive level."""
    doc = json.loads((ROOT / "reports" / "colmap" / "summary.json").read_text())
    old = doc["summary"]["truth"]["tests"]["colmap_vs_conventional:frame_static_median_m"]
    new = next(c for c in doc["summary"]["truth"]["claims"] if c["b"] == "conventional|truth"
               and c["metric"] == "frame_static_median_m")
    assert old["p"] < 1e-5 and old["b_better_frames"] == old["n"]
    assert new["n_drives"] == 2 and new["verdict"] == "underpowered (2 drives)" and new["ci"][1] < 0
