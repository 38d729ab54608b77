"""Run-to-run determinism: a fixed scene file and seed give a bit-identical store (the same truth
digest) with the default thread counts of Dr.Jit, FINUFFT and BLAS, each run in a fresh process.

The fast scene puts point targets between two metal walls: many rays of the RCS solver find the
same specular chains, which is where Sionna's default candidate generator raced (four runs, four
digests, before the point targets were solved with the deterministic one). The slow check is the
CI store of the project gate (``mmemp.regress.build_project_store``), whose frames 4 and 5 moved.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mmemp.regress import truth_digest
from simtest.store import open_sequence

ROOT = Path(__file__).resolve().parents[1]

WALLS = [
    {"name": "floor", "shape": "plane", "size_m": [60.0, 20.0], "position_m": [25.0, 0.0, 0.0],
     "material": "concrete", "scattering_coefficient": 0.2},
    {"name": "wall_left", "shape": "box", "size_m": [40.0, 0.5, 6.0], "position_m": [20.0, 4.0, 3.0],
     "material": "metal"},
    {"name": "wall_right", "shape": "box", "size_m": [40.0, 0.5, 6.0], "position_m": [20.0, -4.0, 3.0],
     "material": "metal"},
]
TARGETS = [{"name": f"target_{k}", "shape": "point", "rcs_m2": 1.0, "position_m": [6.0 + 3 * k, k % 3 - 0.5, 1.0],
            "velocity_mps": [-2.0, 0.0, 0.0]} for k in range(8)]


def _differences(a: Path, b: Path) -> list[str]:
    """'stream[frame]/array' of every array whose digest differs between the stores ``a`` and ``b``."""
    ra, rb = open_sequence(a), open_sequence(b)
    keys = [(i, "radar") for i in ra.complete_frames("radar")] + [(None, "truth")]
    out = []
    for i, stream in keys:
        da, db = ra.record(i, stream)["digests"], rb.record(i, stream)["digests"]
        out += [f"{stream}[{i}]/{p}" for p in sorted(set(da) | set(db)) if da.get(p) != db.get(p)]
    return out


def _run_twice(code: str, outs: list[Path], timeout_s: float) -> None:
    """Run ``code`` (formatted with ``out``) for each of ``outs`` in its own process, concurrently."""
    procs = [subprocess.Popen([sys.executable, "-c", code.format(out=str(o))], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for o in outs]
    for p in procs:
        _, err = p.communicate(timeout=timeout_s)
        assert p.returncode == 0, err[-2000:]


def _assert_same_store(a: Path, b: Path) -> None:
    assert open_sequence(a).complete_frames("radar") == open_sequence(b).complete_frames("radar")
    differ = _differences(a, b)
    assert not differ, f"arrays differ between two runs: {differ[:10]}"
    assert truth_digest(a) == truth_digest(b)


def test_point_targets_between_walls_give_one_digest(write_scene, tmp_path):
    scene = write_scene(WALLS + TARGETS, name="determinism", frames={"count": 2},
                        solver={"max_depth": 3, "samples_per_src": 20000, "rcs_samples": 100000})
    outs = [tmp_path / "run_a", tmp_path / "run_b"]
    code = ("from simtest.pipeline import generate; from simtest.scenario import load_scene; "
            f"generate(load_scene({str(scene)!r}), {{out!r}}, progress=False)")
    _run_twice(code, outs, timeout_s=300)
    # the scene exercises what raced: paths through every point target, bounced off the walls
    paths = open_sequence(outs[0]).paths(1)
    ids = list(range(len(WALLS), len(WALLS) + len(TARGETS)))  # object ids follow the scene's order
    via_target = np.isin(paths.objects, ids).any(axis=1)
    assert set(np.unique(paths.objects[via_target])) >= set(ids)
    assert (via_target & (paths.n_interactions >= 2)).any()
    _assert_same_store(*outs)


@pytest.mark.slow
def test_ci_store_gives_one_digest(tmp_path):
    outs = [tmp_path / "ci_a", tmp_path / "ci_b"]
    code = "from mmemp.regress import build_project_store; build_project_store({out!r})"
    _run_twice(code, outs, timeout_s=600)
    _assert_same_store(*outs)
