"""Table I on the paper's campaign (reports/paper/table1/study.toml): the ablation study reads the drives of a
simulated campaign, and says in one line what is missing when the data step has not run."""

from __future__ import annotations

import json

import pytest

from mmemp.studies.ablation import RECIPE_KEYS, campaign_drives
from mmemp.studies.recipe import PROJECT_ROOT, RecipeError, load_recipe
from simtest.campaign import load_campaign
from simtest.campaign.index import FORMAT

RECIPE = PROJECT_ROOT / "reports" / "paper" / "table1" / "study.toml"


def _recipe(tmp_path, small=False):
    return load_recipe(RECIPE, data_dir=tmp_path, small=small, known_keys=RECIPE_KEYS)


def test_recipe_names_the_paper_campaign_and_its_unseen_bases():
    r = _recipe(PROJECT_ROOT / "out" / "unused")
    camp = load_campaign(r.get("data.campaign"))
    bases = {q.base for q in camp.sequences}
    assert set(r.get("data.unseen")) <= bases
    assert r.study == "ablation" and len(r.seeds) >= 3


def test_missing_data_step_is_one_line_naming_the_index_and_the_fix(tmp_path):
    with pytest.raises(RecipeError) as e:
        campaign_drives(_recipe(tmp_path))
    msg = str(e.value)
    assert "\n" not in msg and "index.json" in msg and "reports/paper/study.toml" in msg


def test_partly_simulated_campaign_is_refused(tmp_path):
    r = _recipe(tmp_path, small=True)
    camp = load_campaign(r.get("data.campaign"))
    out = tmp_path / "campaigns" / camp.name
    out.mkdir(parents=True)
    # one drive of the small subset done, the others never run
    doc = {"format": FORMAT, "sequences": [
        {"name": "lab_train-x", "store": "lab_train-x", "split": "train", "status": "done"}]}
    (out / "index.json").write_text(json.dumps(doc))
    with pytest.raises(RecipeError) as e:
        campaign_drives(r)
    msg = str(e.value)
    assert "\n" not in msg and "not simulated" in msg and "--data" in msg
