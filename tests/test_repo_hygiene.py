"""The repository keeps what it reports: no result file under reports/ can be silently ignored by git."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(),
                                reason="needs a git checkout")


def _ignored(paths: list[str]) -> set[str]:
    out = subprocess.run(["git", "check-ignore", "--no-index", *paths], cwd=ROOT, capture_output=True, text=True)
    return set(out.stdout.split())


def test_new_files_of_a_report_are_not_ignored():
    # a new report, a new table of an old one, a new small recipe's page: all must be committable
    study_files = ["reports/ablation/metrics.parquet", "reports/new_study/README.md",
                   "reports/localisation/small/timings.json", "reports/real/enhance/x.png"]
    assert not _ignored(study_files)
    # only what the main job writes (scripts/demo.sh) and the data folders are ignored
    assert _ignored(["reports/urban_crossing/README.md", "runs/uc/manifest.json"]) == {
        "reports/urban_crossing/README.md", "runs/uc/manifest.json"}


def test_no_file_under_reports_is_ignored_except_the_main_jobs_output():
    out = subprocess.run(["git", "ls-files", "--others", "--ignored", "--exclude-standard", "--", "reports"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    stray = [p for p in out if not p.startswith("reports/urban_crossing/") and "__pycache__" not in p]
    assert not stray, f"ignored files under reports/ (they would never be committed): {stray[:10]}"
