"""The study framework: recipes (typed keys, one-line errors, the small variant, the data folder), the
statistics every learned row and claimed difference uses, the protocol header, and ``mmemp study``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mmemp.studies.recipe import PROJECT_ROOT, RecipeError, load_recipe


def _recipe(tmp_path, text: str, name: str = "rep"):
    d = tmp_path / "reports" / name
    d.mkdir(parents=True)
    (d / "study.toml").write_text(text)
    return d / "study.toml"


def test_recipe_reads_typed_keys_and_merges_the_small_variant(tmp_path):
    path = _recipe(tmp_path, 'study = "ablation"\nseeds = [0, 1, 2]\n[train]\nepochs = 12\nlr = 1\n'
                             '[data]\ntest = ["a"]\n[small]\n[small.train]\nepochs = 2\n')
    r = load_recipe(path, data_dir=tmp_path / "data")
    assert (r.study, r.seeds, r.small, r.report_dir) == ("ablation", (0, 1, 2), False, path.parent)
    assert r.get("train.epochs", None, int) == 12 and r.get("train.lr", None, float) == 1.0
    assert r.get("train.missing", 7, int) == 7 and r.require("data.test", tuple) == ("a",)
    assert r.split == PROJECT_ROOT / "scenes" / "splits" / "frozen.toml"
    s = load_recipe(path, data_dir=tmp_path / "data", small=True)
    assert s.get("train.epochs", None, int) == 2 and s.get("train.lr", None, float) == 1.0  # deep merge
    assert s.report_dir == path.parent / "small" and "small" not in s.table
    assert s.display(s.data_dir / "stores" / "x") == "DATA/stores/x"
    assert s.display(PROJECT_ROOT / "scenes" / "a.toml") == "scenes/a.toml"
    assert s.display("/tmp/somewhere/else/store") == "store"  # never an absolute path in a report


@pytest.mark.parametrize(("text", "message"), [
    ('seeds = [0]\n', r"\[study\] missing"),
    ('study = "x"\nseeds = [0, 0]\n', r"\[seeds\] a seed is listed twice"),
    ('study = "x"\nseeds = [-1]\n', r"\[seeds\] expected a non-empty list"),
    ('study = "x"\nsplit = "nowhere.toml"\n', r"\[split\] no split file"),
    ('study = "x"\n[train]\nepochs = "12"\n', r"\[train.epochs\] expected an integer, got '12'"),
    ('study = "x"\n[train]\nepocs = 12\n', r"\[train.epocs\] unknown key \(did you mean 'train.epochs'\?\)"),
    ('study = "x"\n[small]\n[small.train]\nepocs = 2\n', r"\[train.epocs\] unknown key"),
    ('study = [\n', r"not a TOML file"),
])
def test_recipe_mistakes_are_one_line_naming_file_and_key(tmp_path, text, message):
    path = _recipe(tmp_path, text)
    with pytest.raises(RecipeError, match=message) as err:
        r = load_recipe(path, data_dir=tmp_path / "d", known_keys=("train.epochs",))
        r.get("train.epochs", 0, int)
    assert "\n" not in str(err.value) and "study.toml" in str(err.value)


def test_the_data_folder_never_lies_inside_reports(tmp_path, monkeypatch):
    path = _recipe(tmp_path, 'study = "x"\n')
    with pytest.raises(RecipeError, match=r"\[data_dir\] the data folder .* lies inside"):
        load_recipe(path, data_dir=path.parent / "data")
    with pytest.raises(RecipeError, match="lies inside"):
        load_recipe(PROJECT_ROOT / "reports" / "ablation" / "study.toml", data_dir=PROJECT_ROOT / "reports" / "x")
    monkeypatch.setenv("MMEMP_STUDY_DATA", str(tmp_path / "studies"))
    assert load_recipe(path).data_dir == tmp_path / "studies" / "rep"
    assert load_recipe(_recipe(tmp_path, 'study = "x"\n[small]\nseeds = [3]\n', "other"), small=True).data_dir \
        == tmp_path / "studies" / "other-small"


def test_mean_std_and_the_paired_test_against_naive_twins():
    from scipy.stats import wilcoxon

    from mmemp.studies.common import fmt_mean_std, mean_std, paired_test

    ms = mean_std([1.0, 2.0, None, 4.0])
    assert ms["n"] == 3 and ms["mean"] == pytest.approx(7 / 3) and ms["std"] == pytest.approx(np.std([1, 2, 4], ddof=1))
    assert mean_std([5.0])["std"] is None and fmt_mean_std(mean_std([5.0])) == "5.0"
    assert fmt_mean_std(mean_std([1.0, 3.0]), ".2f") == f"2.00 ± {math.sqrt(2):.2f}" and fmt_mean_std(None) == "-"
    rng = np.random.default_rng(3)
    a = rng.normal(1.0, 1.0, 30)
    b = a - 0.8 + rng.normal(0, 0.3, 30)
    a_l, b_l = list(a) + [None], list(b) + [2.0]  # an undefined frame is left out
    t = paired_test(a_l, b_l)
    assert t["n"] == 30 and t["median_diff"] == pytest.approx(np.median(a - b))
    assert t["a_better_frames"] == int((a > b).sum()) and t["b_better_frames"] == int((a < b).sum())
    assert t["p"] == pytest.approx(wilcoxon(a - b).pvalue) and t["p"] < 1e-3
    same = paired_test(list(a), list(a))
    assert same["p"] is None and same["median_diff"] == 0  # nothing differs: nothing to test
    assert paired_test([1.0, 2.0], [0.0, 1.0])["p"] is None  # below 6 differing frames
    with pytest.raises(ValueError):
        paired_test([1.0], [1.0, 2.0])


def test_protocol_header_comes_first_and_names_split_seeds_and_command(tmp_path):
    from mmemp.studies.common import protocol_header

    path = _recipe(tmp_path, 'study = "x"\nseeds = [0, 1, 2]\n[protocol]\noperating_points = "on validation"\n')
    r = load_recipe(path, data_dir=tmp_path / "d")
    lines = protocol_header(r, "Title", sequences={"test": ["urban_crossing_s11"]})
    text = "\n".join(lines)
    assert lines[:3] == ["# Title", "", "## Protocol"]
    assert "`frozen-1`" in text and "**Seeds**: 0, 1, 2" in text and "on validation" in text
    assert "`urban_crossing_s11`" in text and "mmemp study" in text and str(tmp_path) not in text


def test_mmemp_study_gives_one_error_line_and_status_2(tmp_path, capsys):
    from mmemp.cli import main

    path = _recipe(tmp_path, 'study = "no_such_study"\n')
    assert main(["study", str(path), "--data", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "[study] no study module" in err[0]
    assert main(["study", str(tmp_path / "missing.toml")]) == 2
    path = _recipe(tmp_path, 'study = "ablation"\n[data]\ntrian = ["a"]\n', "typo")
    assert main(["study", str(path), "--data", str(tmp_path / "d")]) == 2
    assert "unknown key (did you mean 'data.train'?)" in capsys.readouterr().err


def test_every_shipped_recipe_loads_with_its_study_keys(tmp_path):
    from mmemp.studies import load_study

    for name in ("ablation", "generator", "refine", "dvir"):
        path = PROJECT_ROOT / "reports" / name / "study.toml"
        first = load_recipe(path, data_dir=tmp_path / name)
        mod = load_study(first.study, path)
        r = load_recipe(path, data_dir=tmp_path / name, known_keys=mod.RECIPE_KEYS)
        assert len(r.seeds) >= (3 if name != "dvir" else 1)
    s = load_recipe(PROJECT_ROOT / "reports" / "ablation" / "study.toml", data_dir=tmp_path / "s", small=True)
    assert s.get("data.frames", None, int) == 12 and s.seeds == (0, 1, 2)


def test_table_i_aggregates_seeds_and_judges_the_papers_claims_per_drive(tmp_path):
    """Fabricated per-frame figures with a known ordering: DVIR better than conventional by 5 points on every drive
    under the camera truth, identical under the radar truth; refinement changes nothing. The drive-level verdicts
    must say exactly that with 12 drives, and ``underpowered (1 drives)`` with one (however many frames agree)."""
    from mmemp.studies.ablation import TRUTHS, _aggregate, metric_table, rejudge

    path = _recipe(tmp_path, 'study = "ablation"\nseeds = [0, 1, 2]\n')
    r = load_recipe(path, data_dir=tmp_path / "d")
    rng = np.random.default_rng(0)

    def run(base, shift_camera: float, seed: int) -> dict:
        out = {}
        for refined in ("raw", "refined"):
            out[refined] = {}
            for truth in TRUTHS:
                shift = shift_camera if truth == "camera" else 0.0
                frames = {str(i): {"rpcdl_pct": base[i] + shift + 0.01 * seed, "chamfer_m": 1.0 - shift / 100,
                                   "modified_hausdorff_m": 2.0 + 0.1 * base[i]} for i in range(len(base))}
                out[refined][truth] = {"rpcdl_pct": float(np.mean([f["rpcdl_pct"] for f in frames.values()])),
                                       "frames": frames}
        return out

    def study(n_drives: int) -> dict:
        runs = {}
        for d in range(n_drives):
            base = rng.uniform(20, 40, 12)
            runs[f"drive{d}"] = ({f"dvir_s{s}": run(base, 5.0, s) for s in range(3)}
                                 | {f"conventional_s{s}": run(base, 0.0, s) for s in range(3)})
        models = {f"{m}_s{s}": {"labels": m, "seed": s} for m in ("dvir", "conventional") for s in range(3)}
        res = {"runs": runs, "models": models, "labels": {"sources": ["conventional", "dvir"]}}
        return rejudge(res, metric_table(res))

    res = study(12)
    rows = _aggregate(r, {"store": res["runs"]["drive0"]}, ["conventional", "dvir"], [])
    dvir_cam = next(x for x in rows if (x["method"], x["refinement"], x["truth"]) == ("dvir", False, "camera"))
    assert dvir_cam["stats"]["rpcdl_pct"]["n"] == 3
    assert dvir_cam["stats"]["rpcdl_pct"]["std"] == pytest.approx(0.01)

    def verdict(res, claim, truth, metric):
        return next(t for t in res["tests"] if (t["claim"], t["truth"], t["metric"]) == (claim, truth, metric))

    t = verdict(res, "DVIR labels beat conventional labels", "camera", "rpcdl_pct")
    assert t["verdict"] == "holds" and t["a_better_drives"] == 12 and t["delta"] == pytest.approx(5.0)
    assert (t["n_drives"], t["n_seeds"], t["n_frames"], t["family"]) == (12, {"dvir": 3, "conventional": 3}, 864, 24)
    assert t["p_holm"] < 0.05 and t["ci"][0] > 0
    assert verdict(res, "DVIR labels beat conventional labels", "camera", "chamfer_m")["verdict"] == "holds"
    assert verdict(res, "DVIR labels beat conventional labels", "radar", "rpcdl_pct")["verdict"].startswith(
        "no difference shown (MDE ")
    assert verdict(res, "refinement improves the dvir-label generator", "camera", "rpcdl_pct")["delta"] == 0
    one = study(1)
    assert {t["verdict"] for t in one["tests"]} == {"underpowered (1 drives)"}
