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


def test_every_dependency_is_pinned_in_the_lock_and_torch_is_not():
    import re
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    deps = project["dependencies"] + project["optional-dependencies"]["test"]
    lock = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.\-]+)==(\S+)", line)
        if m:
            lock[re.sub(r"[-_.]+", "-", m.group(1).lower())] = m.group(2)
    for dep in deps:
        name = re.sub(r"[-_.]+", "-", re.match(r"^[A-Za-z0-9_.\-]+", dep).group(0).lower())
        assert name in lock, f"{dep} is not pinned in requirements.lock (refresh it: docs/design.md, Installs)"
        pinned = re.search(r"==\s*([^,;\s]+)", dep)
        if pinned:
            assert lock[name] == pinned.group(1), f"{dep}: the lock pins {lock[name]}"
    assert "torch" not in lock and not any(k.startswith("nvidia-") for k in lock)


def test_readme_is_a_front_door_and_every_design_page_is_indexed():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 170, "README.md is the front door: move detail into docs/"
    for cmd in ("bash scripts/demo.sh", "bash scripts/test.sh", "mmemp regress", "mmemp study"):
        assert cmd in readme
    index = (ROOT / "docs" / "README.md").read_text()
    pages = sorted(p.name for p in (ROOT / "docs").glob("*.md") if p.name != "README.md")
    missing = [p for p in pages if f"]({p})" not in index]
    assert not missing, f"docs/README.md does not link {missing}"
