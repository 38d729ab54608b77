"""README's results table is the one the reports' JSON gives (scripts/results_table.py), not typed."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_results_table_is_made_from_the_reports():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "results_table.py"), "--check"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
