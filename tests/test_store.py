"""The sequence store: round trip, resume after a kill, damage detection, CLI errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simtest.cli import main
from simtest.errors import StoreError
from simtest.pipeline import simulate_radar
from simtest.scenario import load_scene
from simtest.store import open_sequence, verify_sequence

OBJ = [{"name": "t", "shape": "point", "rcs_m2": 2.0, "position_m": [9.0, 1.0, 1.0], "velocity_mps": [-2.0, 0, 0]},
       {"name": "floor", "shape": "plane", "size_m": [20.0, 8.0], "position_m": [10.0, 0.0, 0.0],
        "material": "concrete"}]


@pytest.fixture
def scene(write_scene):
    return write_scene(OBJ, frames={"count": 3, "period_s": 0.1})


def test_round_trip_resume_and_verify(scene, tmp_path):
    sc = load_scene(scene)
    full = simulate_radar(sc, tmp_path / "full", progress=False)
    r = open_sequence(full)
    assert r.complete_frames() == [0, 1, 2] and verify_sequence(full) == []
    assert r.rd_cube(1).shape == (12, 256, 64) and r.object_names == ["t", "floor"]
    # the target moves 0.2 m closer between frames 0 and 2
    t0, t2 = r.paths(0), r.paths(2)
    assert t0.range_m[t0.objects[:, 0] == 0].min() - t2.range_m[t2.objects[:, 0] == 0].min() == pytest.approx(
        0.4 * 9 / np.hypot(9, 1), abs=0.01)
    cloud = r.truth_cloud(0)
    assert np.allclose(cloud["xyz_radar_m"][:, 2], cloud["xyz_world_m"][:, 2] - 1.0, atol=1e-5)

    # a run killed after frame 0: frames 1 and 2 have no record; resume completes them identically
    part = simulate_radar(sc, tmp_path / "part", n_frames=None, progress=False)
    for i in (1, 2):
        (part / "frames" / "radar" / f"{i:06d}.json").unlink()
    assert "2 of 3 frames incomplete" in verify_sequence(part)[0]
    with pytest.raises(StoreError, match="--resume"):
        simulate_radar(sc, part, progress=False)
    simulate_radar(sc, part, resume=True, progress=False)
    a, b = open_sequence(full), open_sequence(part)
    for i in range(3):
        assert np.array_equal(a.rd_cube(i), b.rd_cube(i))
        assert np.array_equal(a.cells(i).multipath_fraction, b.cells(i).multipath_fraction, equal_nan=True)
    assert verify_sequence(part) == []

    # damage on disk: flip bytes in a chunk of frame 1's RDM
    target = next(p for p in sorted((full / "data.zarr" / "radar" / "rdm_db" / "c" / "1").rglob("*")) if p.is_file())
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0xFF
    target.write_bytes(bytes(data))
    problems = verify_sequence(full)
    assert problems and "radar frame 1" in problems[0]
    assert main(["verify", str(full)]) == 2


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["radar", str(tmp_path / "missing.toml"), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "missing.toml" in err
    assert main(["verify", str(tmp_path)]) == 2
    assert main(["radar-info", "nope"]) == 2


def test_cli_radar_writes_store_and_picture(scene, tmp_path):
    out = tmp_path / "cli"
    proc = subprocess.run([sys.executable, "-m", "simtest.cli", "radar", str(scene), "-o", str(out), "--frames", "1",
                           "-q"], capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stderr
    assert (out / "report" / "rdm_truth.png").stat().st_size > 10_000
    assert open_sequence(out).n_frames == 1
