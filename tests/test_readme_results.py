"""README's results table is the one the reports' JSON gives (scripts/results_table.py), not typed."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_results_table_is_made_from_the_reports():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "results_table.py"), "--check"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr


def test_every_report_with_json_has_its_row_and_figures():
    """A report whose JSON is in the tree gets its row, and the row carries figures read from that JSON."""
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location("results_table", ROOT / "scripts" / "results_table.py")
    rt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rt)
    table = rt.table()

    def colmap(d):
        return f"{100 * d['summary']['truth']['sources']['colmap']['static_median_m']['mean']:.1f} cm"

    def calibrate(d):
        return f"{d['recovery']['fitted']['objects.facade_*.scattering_coefficient']:.3f}"

    def localisation(d):
        return f"raw {d['summary']['table']['raw']['flow']['ate_median_m']:.2f}"

    def label_density(d):
        return f"{d['labels']['paper']['fit']['labelled_per_frame']:.0f} / "

    checks = {  # JSON -> (the report page the row links, a figure of that JSON as the row prints it)
        "reports/colmap/summary.json": ("reports/colmap/README.md", colmap),
        "reports/calibrate/recovery/calibration.json": ("reports/calibrate/README.md", calibrate),
        "reports/localisation/summary.json": ("reports/localisation/README.md", localisation),
        "reports/ablation/small/ablation.json": ("reports/ablation/small/README.md", lambda d: "**small recipe**"),
        "reports/label_density/results.json": ("reports/label_density/README.md", label_density),
        "reports/dvir/dvir.json": ("reports/dvir/README.md", lambda d: "DVIR"),
    }
    for rel, (page, figure) in checks.items():
        path = ROOT / rel
        if not path.exists():
            continue
        assert f"]({page})" in table, f"no row links {page}"
        assert (ROOT / page).exists(), f"the row links {page}, which does not exist"
        assert figure(json.loads(path.read_text())) in table, rel


#: words that state a verdict; results_table.py may only copy them from a report's JSON (mmemp.stats' vocabulary)
VERDICT_WORDS = ("holds", "hold", "reversed", "met", "not met", "no difference", "underpowered", "significant",
                 "beats", "costs the network more")


def _string_literals(path: Path) -> list[tuple[int, str]]:
    """Every string constant of a module (f-strings' literal parts included), with its line; docstrings left out."""
    import ast

    tree = ast.parse(path.read_text())
    docs = {id(n.body[0].value) for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef)) and n.body
            and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    return [(n.lineno, n.value) for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs]


def test_results_table_types_no_verdict():
    """A verdict word in results_table.py's own strings would be a verdict typed by hand (the issue's finding)."""
    import re

    bad = [(line, text) for line, text in _string_literals(ROOT / "scripts" / "results_table.py")
           for w in VERDICT_WORDS if re.search(rf"(?<![\w-]){re.escape(w)}(?![\w-])", text, re.IGNORECASE)]
    # the question column asks; it does not answer
    bad = [(line, t) for line, t in bad if not t.rstrip().endswith("?")]
    assert not bad, f"verdict words typed in scripts/results_table.py: {bad}"


def _json_numbers(x, out: set[float]) -> None:
    if isinstance(x, bool):
        return
    if isinstance(x, (int, float)):
        out.add(float(x))
    elif isinstance(x, dict):
        out.add(float(len(x)))
        for v in x.values():
            _json_numbers(v, out)
    elif isinstance(x, list):
        out.add(float(len(x)))
        for v in x:
            _json_numbers(v, out)
    elif isinstance(x, str):
        import re

        for tok in re.findall(r"-?\d+(?:\.\d+)?", x):  # names carry numbers too (sc_v12, urban_crossing_s11)
            out.add(float(tok))


def test_every_figure_of_the_results_table_is_in_a_reports_json():
    """Each number the README's results table prints is a report JSON's figure (at the printed precision, as a
    count, or x100 for a fraction) or a literal of results_table.py (goals, the paper's constants); nothing else."""
    import importlib.util
    import json
    import math
    import re

    spec = importlib.util.spec_from_file_location("results_table", ROOT / "scripts" / "results_table.py")
    rt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rt)
    table = rt.table()
    known: set[float] = set()
    for p in (ROOT / "reports").rglob("*.json"):
        _json_numbers(json.loads(p.read_text()), known)
    literals: set[str] = set()
    for _, text in _string_literals(ROOT / "scripts" / "results_table.py"):
        literals.update(re.findall(r"\d+(?:\.\d+)?(?:e-?\d+)?", text))
    missing = []
    for row in table.splitlines()[4:-2]:
        answer = row.split(" | ")[1] if row.count(" | ") >= 2 else ""
        for tok in re.findall(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e-?\d+)?", answer.replace("−", "-")):
            if tok.lstrip("-+") in literals:
                continue
            x = float(tok)
            dec = len(tok.split(".")[1].split("e")[0]) if "." in tok else 0
            tol = 0.5 * 10 ** -dec + 1e-9
            if "e" in tok.lower():
                tol = abs(x) * 0.05
            if not any(abs(v - x) <= tol or abs(100 * v - x) <= tol or abs(abs(v) - abs(x)) <= tol
                       or (v and abs(v / 1e6 - x) <= tol) or (v and abs(v / 1e3 - x) <= tol) for v in known
                       if math.isfinite(v)):
                missing.append(tok)
    assert not missing, f"figures in README's results table that no report JSON holds: {missing}"
