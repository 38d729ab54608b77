"""A store's two identities (simtest.fingerprint): the digest is exact to a platform, the numeric
fingerprint holds across CPUs. Another CPU is emulated by making Dr.Jit compile for another vector
width (``SIMTEST_LLVM_VECTOR_WIDTH``) in a fresh process: the digest moves, the fingerprint must
not, and a 1 % change of one figure must fail it. ``mmemp regress`` passes on the other build's
store by the fingerprint and says so; it refuses another sequence."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mmemp.cli import main as mmemp_main
from mmemp.regress import truth_digest
from simtest.fingerprint import compare_fingerprints, fingerprint
from tests.conftest import TINY_OBJECTS, scene_toml

ROOT = Path(__file__).resolve().parents[1]


def _other_width() -> str:
    """A vector width other than the host's (Dr.Jit's own choice on this CPU)."""
    code = ("from simtest.llvm import import_mitsuba, llvm_target; import_mitsuba(); "
            "print(llvm_target().get('vector_width', 8))")
    env = {k: v for k, v in os.environ.items() if k != "SIMTEST_LLVM_VECTOR_WIDTH"}
    host = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                          check=True).stdout.split()[-1]
    return "4" if host != "4" else "8"


@pytest.fixture(scope="module")
def other_build_store(tmp_path_factory, tiny_radar_store) -> Path:
    """The tiny store's scene and seed, simulated under another Dr.Jit vector width."""
    root = tmp_path_factory.mktemp("other_build")
    scene = root / "scene.toml"
    scene.write_text(scene_toml(TINY_OBJECTS, frames={"count": 2, "period_s": 0.1}))
    code = ("from simtest.pipeline import simulate_radar; from simtest.scenario import load_scene; "
            f"simulate_radar(load_scene({str(scene)!r}), {str(root / 'store')!r}, progress=False)")
    env = {**os.environ, "SIMTEST_LLVM_VECTOR_WIDTH": _other_width()}
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True, capture_output=True, timeout=600)
    return root / "store"


def test_another_vector_width_moves_the_digest_not_the_fingerprint(tiny_radar_store, other_build_store):
    assert truth_digest(tiny_radar_store) != truth_digest(other_build_store)
    a, b = fingerprint(tiny_radar_store), fingerprint(other_build_store)
    assert compare_fingerprints(a, b) == []
    assert a["per_frame"][0]["n_paths"] > 0 and a["per_frame"][0]["path_power_w"] > 0


@pytest.mark.parametrize("figure", ["path_power_w", "cell_energy_multipath_w", "n_paths"])
def test_a_one_percent_change_of_a_figure_fails_the_fingerprint(tiny_radar_store, figure):
    a = fingerprint(tiny_radar_store)
    b = copy.deepcopy(a)
    v = b["per_frame"][1][figure]
    b["per_frame"][1][figure] = round(v * 1.01) + 4 if isinstance(v, int) else v * 1.01
    rows = compare_fingerprints(a, b)
    assert [r["figure"] for r in rows] == [f"frame 1 {figure}"]


def test_a_changed_histogram_or_frame_list_fails(tiny_radar_store):
    a = fingerprint(tiny_radar_store)
    b = copy.deepcopy(a)
    b["per_frame"][0]["paths_per_depth"]["9"] = 10  # ten paths of a bounce count the store never had
    assert [r["figure"] for r in compare_fingerprints(a, b)] == ["frame 0 paths_per_depth"]
    c = copy.deepcopy(a)
    c["frames"] = [0]
    c["per_frame"] = c["per_frame"][:1]
    assert compare_fingerprints(a, c)[0]["figure"] == "frames"


def test_user_gate_passes_on_another_build_by_fingerprint_and_refuses_another_sequence(
        tiny_radar_store, other_build_store, tmp_path, capsys):
    baseline = tmp_path / "baseline.json"
    for store, out in ((tiny_radar_store, tmp_path / "p0"), (other_build_store, tmp_path / "p1")):
        assert mmemp_main(["baseline", str(store), "--method", "ca-cfar", "-o", str(out), "-q"]) == 0
    assert mmemp_main(["regress", str(tiny_radar_store), "--points", str(tmp_path / "p0"), "--baseline",
                       str(baseline), "--update", "-q"]) == 0
    capsys.readouterr()
    # the same build: the digest holds
    assert mmemp_main(["regress", str(tiny_radar_store), "--points", str(tmp_path / "p0"),
                       "--baseline", str(baseline)]) == 0
    assert "identity: truth digest" in capsys.readouterr().out
    # another build of the same scene and seed: the fingerprint holds, and the output says so
    assert mmemp_main(["regress", str(other_build_store), "--points", str(tmp_path / "p1"),
                       "--baseline", str(baseline)]) == 0
    out = capsys.readouterr().out
    assert "identity: numeric fingerprint" in out and "no regression" in out
    # a baseline whose fingerprint is 1 % off in one figure is another sequence: one line, exit 2
    doc = json.loads(baseline.read_text())
    doc["fingerprint"]["per_frame"][0]["path_power_w"] *= 1.01
    baseline.write_text(json.dumps(doc))
    assert mmemp_main(["regress", str(other_build_store), "--points", str(tmp_path / "p1"),
                       "--baseline", str(baseline), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "frame 0 path_power_w" in err
