"""Benchmark figures as JSON: ``NAME.json``, read by ``benchmarks/make_docs.py`` from ``benchmarks/results/``.

Running a benchmark touches no tracked file: its JSON goes to a scratch folder (``$TMPDIR/mmemp-benchmarks``,
printed) unless ``BENCH_RECORD=1`` is set, which writes ``benchmarks/results/`` (the figures
``docs/benchmarks.md`` is generated from: commit them with the page).

Each file holds the figures of the benchmark's last line, its medians, the machine's load average
at the start and the end of the run, the CPU model and core count, the date, the commit of the
code measured and the command line. ``--label L`` on a benchmark writes ``NAME.L.json`` instead
(e.g. ``before``: the same benchmark run on an earlier tree, ``PYTHONPATH=OLD_TREE``, whose commit
``BENCH_CODE_COMMIT`` names).
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
RECORD_ENV = "BENCH_RECORD"


def results_dir() -> Path:
    """``benchmarks/results`` when ``$BENCH_RECORD`` is 1, else a scratch folder outside the repository."""
    import tempfile

    if os.environ.get(RECORD_ENV, "") == "1":
        return RESULTS
    return Path(tempfile.gettempdir()) / "mmemp-benchmarks"


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def code_commit() -> str:
    """Commit of the code measured: ``$BENCH_CODE_COMMIT``, else this checkout's HEAD (``+dirty`` if modified)."""
    if os.environ.get("BENCH_CODE_COMMIT"):
        return os.environ["BENCH_CODE_COMMIT"]
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=10", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--",
                                "simtest", "mmemp", "benchmarks"], capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def pop_label(args: list[str]) -> str | None:
    """Remove ``--label L`` from ``args`` (in place) and return L (None when absent)."""
    if "--label" not in args:
        return None
    i = args.index("--label")
    label = args[i + 1]
    del args[i:i + 2]
    return label


def _script() -> str:
    """The benchmark's path relative to the repository (as typed from its root)."""
    path = Path(sys.argv[0]).resolve()
    try:
        return path.relative_to(Path(__file__).resolve().parents[1]).as_posix()
    except ValueError:
        return path.as_posix()


class Run:
    """One benchmark run: note the load at the start, :meth:`write` the figures at the end."""

    def __init__(self, name: str, label: str | None = None) -> None:
        self.name, self.label = name, label
        self.load_start = os.getloadavg()

    def write(self, figures: dict, medians: dict | None = None, **extra) -> Path:
        """Write ``NAME[.LABEL].json`` into :func:`results_dir` and return its path."""
        import simtest

        out = results_dir()
        out.mkdir(parents=True, exist_ok=True)
        record = {
            "benchmark": self.name, "label": self.label or "current",
            "figures": {k: round(float(v), 4) for k, v in figures.items()},
            "medians": {k: round(float(v), 4) for k, v in (medians or {}).items()},
            "load_average": {"start": [round(x, 2) for x in self.load_start],
                             "end": [round(x, 2) for x in os.getloadavg()]},
            "cpu": cpu_model(), "cores": os.cpu_count(),
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "commit": code_commit(), "code": str(Path(simtest.__file__).resolve().parents[1]),
            "command": "python " + " ".join([_script(), *sys.argv[1:]]),
            **extra,
        }
        path = out / (f"{self.name}.{self.label}.json" if self.label else f"{self.name}.json")
        path.write_text(json.dumps(record, indent=1) + "\n")
        if out != RESULTS:
            print(f"figures written to {path} (BENCH_RECORD=1 writes benchmarks/results/)", file=sys.stderr)
        return path


def timed(fn, clock: dict, key: str):
    """``fn`` that adds its wall time to ``clock[key]`` (the stage clocks of the frame benchmarks)."""
    def wrapper(*a, **kw):
        t0 = time.perf_counter()
        try:
            return fn(*a, **kw)
        finally:
            clock[key] = clock.get(key, 0.0) + time.perf_counter() - t0
    return wrapper
