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
