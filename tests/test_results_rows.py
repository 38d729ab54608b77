"""The results table's rows (mmemp.studies.tables): short, linked to their report, no verdict typed."""

import importlib.util
import re
from pathlib import Path

from mmemp.studies import tables

ROOT = Path(__file__).resolve().parents[1]


def _readme_checks():
    spec = importlib.util.spec_from_file_location("readme_results", ROOT / "tests" / "test_readme_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_row_module_types_no_verdict():
    """A verdict word in the row makers' own strings would be a verdict typed by hand, not copied from JSON."""
    checks = _readme_checks()
    bad = [(line, text) for line, text in checks._string_literals(Path(tables.__file__))
           for w in checks.VERDICT_WORDS if re.search(rf"(?<![\w-]){re.escape(w)}(?![\w-])", text, re.IGNORECASE)]
    bad = [(line, t) for line, t in bad if not t.rstrip().endswith("?")]  # a question asks; it does not answer
    assert not bad, f"verdict words typed in mmemp/studies/tables.py: {bad}"


def test_every_row_is_short_and_links_its_report():
    rows = tables.rows(ROOT)
    assert len(rows) >= 10
    for question, answer, link in rows:
        assert question.endswith("?"), question
        page = re.fullmatch(r"\[`reports/[\w/]+/`\]\((reports/[\w/]+/README\.md)\)", link)
        assert page and (ROOT / page.group(1)).exists(), link
        assert len(answer.split()) <= 75, f"{question}: {len(answer.split())} words (the long answer is the report's)"
        assert len(re.findall(r"[.!?](?:\s|$)", answer)) <= 1, f"{question}: more than two sentences"


def test_judged_copies_the_claim_and_its_verdict():
    c = {"claim": "a below b", "delta": -0.5, "ci": [-0.75, -0.25], "n_drives": 4, "verdict": "whatever the JSON says"}
    assert tables.judged(c, 100, ".1f", " cm") == ("a below b: -50.0 cm [-75.0, -25.0] over 4 drives, "
                                                   "whatever the JSON says")
    assert tables.judged(None) == "not judged"
    assert tables.pm({"x": {"mean": 0.5, "std": 0.01}}, "x") == "50.0 ± 1.0 %" and tables.pm({}, "x") == "-"


def test_a_report_without_json_has_no_row(tmp_path):
    assert [q for q, _, _ in tables.rows(tmp_path)] == ["Does the radar simulator get range, Doppler, power and "
                                                       "multipath right?"]
