"""A report's verdicts do not flip with the training seeds: Table I's small recipe, run twice with two
disjoint seed sets, states the same verdict for every claim (the drive-level statistics make a small
design say `underpowered` or `no difference shown` instead of `holds` / `reversed` by chance).

Two small-recipe runs take several minutes each on 2 cores: marked slow (`pytest -m slow`).
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from mmemp.cli import main as mmemp_main

ROOT = Path(__file__).resolve().parents[1]


def _verdicts(doc) -> dict[str, str]:
    out = {}
    for i, test in enumerate(doc["tests"]):
        key = test.get("claim") or test.get("name") or str(i)
        out[f"{key}|{test.get('truth', '')}|{test.get('metric', '')}"] = test["verdict"]
    return out


@pytest.mark.slow
def test_table_i_small_recipe_verdicts_agree_across_seed_sets(tmp_path):
    recipe_text = (ROOT / "reports" / "ablation" / "study.toml").read_text()
    data = tmp_path / "data"
    verdicts = []
    for name, seeds in (("a", "[0, 1, 2]"), ("b", "[3, 4, 5]")):
        report = tmp_path / name / "ablation"
        report.mkdir(parents=True)
        (report / "study.toml").write_text(re.sub(r"^seeds = .*$", f"seeds = {seeds}", recipe_text, flags=re.M))
        shutil.copytree(ROOT / "reports" / "ablation" / "small", report / "small", dirs_exist_ok=True)
        assert mmemp_main(["study", str(report / "study.toml"), "--small", "--data", str(data)]) == 0
        verdicts.append(_verdicts(json.loads((report / "small" / "ablation.json").read_text())))
    assert verdicts[0].keys() == verdicts[1].keys()
    flipped = {k: (verdicts[0][k], verdicts[1][k]) for k in verdicts[0] if verdicts[0][k] != verdicts[1][k]}
    assert not flipped, f"verdicts that flip with the seeds: {flipped}"
