"""Running a benchmark leaves the repository as it was: figures go to a scratch folder unless
``BENCH_RECORD=1`` asks for ``benchmarks/results/`` (the source of docs/benchmarks.md)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _status() -> str:
    return subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=ROOT, capture_output=True,
                          text=True, check=True).stdout


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(), reason="needs a git checkout")
def test_a_quick_benchmark_run_changes_no_file_of_the_repository(tmp_path):
    before = _status()
    env = {k: v for k, v in os.environ.items() if k != "BENCH_RECORD"}
    env["TMPDIR"] = str(tmp_path)
    run = subprocess.run([sys.executable, "benchmarks/stats_calibration.py", "--sims", "20"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip().splitlines()[-1].startswith("type1_drive=")
    assert (tmp_path / "mmemp-benchmarks" / "stats_calibration.json").is_file()
    assert _status() == before


def test_record_writes_the_results_folder(monkeypatch):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import _results
    finally:
        sys.path.pop(0)
    monkeypatch.delenv("BENCH_RECORD", raising=False)
    assert _results.results_dir() != _results.RESULTS and ROOT not in _results.results_dir().parents
    monkeypatch.setenv("BENCH_RECORD", "1")
    assert _results.results_dir() == _results.RESULTS
