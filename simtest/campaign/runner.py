"""Run a campaign on Ray: one task per sequence, an index row per finished sequence.

Each task runs :func:`simtest.pipeline.generate` in a Ray worker process (Ray starts its
workers as fresh processes, never by forking the driver, so each owns its Dr.Jit state). A
task always resumes a store it finds, so a retried task (a worker killed mid-sequence)
continues where the killed one stopped and ends with the same store. ``DIR/index.json`` is
rewritten atomically after each finished sequence.

A row's digests are those of :mod:`simtest.store.digest` (``truth_digest``, ``store_digest``,
from the store's records). Next to ``index.json`` the same rows are written as a table,
``index.parquet`` (:mod:`simtest.campaign.index` reads either).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any

from simtest.campaign.index import FORMAT, INDEX, write_index
from simtest.campaign.spec import Campaign
from simtest.campaign.variant import write_variant
from simtest.errors import ScenarioError, SimtestError, UsageError

__all__ = ["FORMAT", "INDEX", "check_scenes", "default_threads", "run_campaign", "run_sequence", "write_scenes"]


def default_threads(workers: int, cores: int | None = None) -> int:
    """Threads of each of ``workers`` local workers: the cores shared out, at least one."""
    return max(1, (cores or os.cpu_count() or 1) // max(1, workers))


def run_sequence(scene_file: str, out: str, threads: int = 1, backend: str = "llvm") -> dict[str, Any]:
    """Generate one store (resuming whatever is there); the Ray task body. Errors become a row, not a raise.

    ``threads``: Dr.Jit (LLVM backend) threads of this process, so that N tasks on C cores use
    about C threads in all instead of N x C. BLAS and OpenMP pools are held at one thread whatever
    ``threads`` is: their reductions round differently with another thread count, and a store
    must not depend on how many workers made it. The synthesis NUFFTs take ``threads`` too
    (``SIMTEST_THREADS``): their bits do not depend on the thread count (``simtest/radar/synthesis.py``,
    ``tests/test_synthesis.py``), so a worker uses its share of the cores and no more. ``backend``: Dr.Jit's
    ``llvm`` (CPU) or ``cuda`` (the task's GPU); stores made on another backend round differently, so their digests
    are not comparable.
    """
    from threadpoolctl import threadpool_limits

    from simtest.store.digest import digests

    t0, c0 = time.perf_counter(), time.process_time()
    try:
        from simtest.llvm import BACKEND_ENV, configure_llvm
        from simtest.pipeline import generate

        os.environ[BACKEND_ENV] = backend
        from simtest.scenario import load_scene

        configure_llvm()
        import drjit

        drjit.set_thread_count(max(1, int(threads)))
        os.environ["SIMTEST_THREADS"] = str(max(1, int(threads)))
        with threadpool_limits(limits=1):
            scenario = load_scene(scene_file)
            generate(scenario, out, resume=Path(out).exists(), progress=False)
        row: dict[str, Any] = {**digests(out), "status": "done"}
    except SimtestError as exc:
        row = {"status": "failed", "error": str(exc).splitlines()[0] if str(exc) else type(exc).__name__}
    except Exception as exc:  # noqa: BLE001 - a sequence's failure is recorded, the others go on
        msg = str(exc).splitlines()[0] if str(exc) else ""
        row = {"status": "failed", "error": f"{type(exc).__name__}: {msg}"}
    row["seconds"] = round(time.perf_counter() - t0, 3)
    row["cpu_seconds"] = round(time.process_time() - c0, 3)  # every thread of the worker process
    row["pid"] = os.getpid()
    row["threads"] = int(threads)
    row["backend"] = backend
    return row


def _write_index(out: Path, campaign: Campaign, rows: dict[str, dict]) -> None:
    write_index(out, {"format": FORMAT, "campaign": campaign.name, "campaign_file": str(campaign.source),
                      "campaign_sha256": campaign.sha256, "sequences": [rows[q.name] for q in campaign.sequences]})


def write_scenes(campaign: Campaign, out: Path) -> dict[str, dict]:
    """Write every sequence's scene under ``out/scenes``; returns the pending index rows by name."""
    bases = {b.name: b.scene for b in campaign.bases}
    rows = {}
    for q in campaign.sequences:
        scene = out / "scenes" / f"{q.name}.toml"
        data = write_variant(bases[q.base], q.values, q.frames, q.name, scene,
                             f"{campaign.source}: sequence {q.name}", q.geometry)
        rows[q.name] = {"name": q.name, "store": q.name, "spec": q.to_dict(), "split": q.split,
                        "scene_file": str(scene), "scene_sha256": hashlib.sha256(data).hexdigest(),
                        "status": "pending"}
    return rows


def check_scenes(campaign: Campaign, rows: dict[str, dict], warn: bool = True) -> None:
    """Load every written scene with the scene loader; its first error names the campaign and sequence.

    Each row gets the scene's geometry ``family`` and ``static_world_hash`` (:mod:`simtest.campaign.geometry`,
    what ``mmemp/split.py`` computes for the written file), and its ``scene_sha256`` becomes the loader's
    :attr:`~simtest.scenario.loader.Scenario.sha256`, the hash the store's manifest records: the file's bytes, and
    for a scene with ``[[include]]`` also the digests of the files it includes (without includes, the bytes' hash
    that :func:`write_scenes` gave it).
    """
    import warnings

    from simtest.campaign.geometry import family_of, static_world_hash
    from simtest.scenario import ScenarioWarning, load_scene

    with warnings.catch_warnings():
        if not warn:
            warnings.simplefilter("ignore", ScenarioWarning)
        for name, row in rows.items():
            try:
                scenario = load_scene(row["scene_file"])
            except ScenarioError as exc:
                raise ScenarioError(f"{campaign.source}: sequence {name}: {exc}") from None
            row["scene_sha256"] = scenario.sha256
            row["family"] = family_of(row["scene_file"])
            row["static_world_hash"] = static_world_hash(scenario.objects)


def _finished(out: Path, row: dict | None) -> bool:
    """True when an earlier index row says done and the store's records still give its digests."""
    from simtest.store.digest import digests

    if not row or row.get("status") != "done":
        return False
    try:
        d = digests(out / row.get("store", row["name"]))
    except (SimtestError, OSError, ValueError, KeyError):
        return False
    return d["truth_digest"] == row.get("truth_digest") and d["store_digest"] == row.get("store_digest")
def run_campaign(campaign: Campaign, out: str | Path, *, address: str | None = None, workers: int = 1,
                 threads: int | None = None, resume: bool = False, progress: bool = True,
                 max_retries: int = 2, gpu: bool = False) -> dict[str, dict]:
    """Generate every sequence of ``campaign`` under ``out``; returns the index rows by name.

    Every sequence's scene is written and loaded before Ray starts, so a variant the scene loader
    refuses is one :class:`ScenarioError` before anything runs. ``threads``: threads of each task
    (default: the cores shared among ``workers`` locally, one on a cluster, where a task holds one
    CPU). With Ray already initialised (a caller's cluster or benchmark), that Ray is used and left
    running. ``gpu``: each task asks Ray for one GPU and runs Mitsuba's CUDA variants there; locally
    this needs a CUDA device (checked first), on a cluster only the GPU workers take tasks.
    """
    import ray
    from tqdm import tqdm

    from simtest.llvm import configure_llvm

    if gpu and not address:
        from simtest.llvm import cuda_available

        if not cuda_available():
            raise UsageError("--gpu: Dr.Jit finds no CUDA device on this machine; run without --gpu, or join a "
                             "cluster whose workers have GPUs with --address")
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o {out}: exists and is not a directory")
    old: dict[str, dict] = {}
    if (out / INDEX).exists():
        if not resume:
            raise UsageError(f"{out / INDEX}: a campaign ran here already; add --resume to finish it, or give "
                             "another -o")
        try:
            old = {r["name"]: r for r in json.loads((out / INDEX).read_text())["sequences"]}
        except (ValueError, KeyError, TypeError) as exc:
            raise UsageError(f"{out / INDEX}: not a campaign index ({exc}); remove it or give another -o") from None
    out.mkdir(parents=True, exist_ok=True)
    rows = write_scenes(campaign, out)
    check_scenes(campaign, rows, warn=False)
    todo = []
    for name, row in rows.items():
        prev = old.get(name)
        if _finished(out, prev) and prev.get("scene_sha256") == row["scene_sha256"]:
            rows[name] = {**prev, "family": row["family"], "static_world_hash": row["static_world_hash"]}
        else:
            todo.append(name)
    _write_index(out, campaign, rows)
    if not todo:
        return rows

    env = {"DRJIT_LIBLLVM_PATH": configure_llvm(dict(os.environ))}
    started = False
    if not ray.is_initialized():
        kw: dict[str, Any] = {"runtime_env": {"env_vars": env}, "log_to_driver": False, "logging_level": "ERROR"}
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, **kw)
        started = True
    try:
        task = ray.remote(num_cpus=1, num_gpus=1 if gpu else 0, max_retries=max_retries,
                          retry_exceptions=False)(run_sequence)
        if threads is None:
            threads = default_threads(workers) if not address else 1
        backend = "cuda" if gpu else "llvm"
        pending = {task.remote(rows[n]["scene_file"], str(out / n), threads, backend): n for n in todo}
        failures = 0
        with tqdm(total=len(rows), initial=len(rows) - len(todo), desc=f"campaign {campaign.name}",
                  unit="seq", disable=not progress) as bar:
            bar.set_postfix(failed=0)
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    name = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as exc:  # noqa: BLE001 - a worker lost beyond its retries
                        result = {"status": "failed", "error": f"{type(exc).__name__}: "
                                  f"{(str(exc).splitlines() or [''])[0]}"}
                    rows[name] = {**rows[name], **result}
                    failures += result["status"] != "done"
                    _write_index(out, campaign, rows)
                    bar.set_postfix(failed=failures)
                    bar.update(1)
    finally:
        if started:
            ray.shutdown()
    return rows
