"""docs/store.md's RD-cube conventions hold: its steering example, run on a simulated static point
target, gives the target's azimuth within a quarter of the array's resolution, its range within a bin
and zero Doppler."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from tests.conftest import scene_toml

ROOT = Path(__file__).resolve().parents[1]


def _example() -> str:
    text = (ROOT / "docs" / "store.md").read_text()
    m = re.search(r"<!-- steering example -->\n```python\n(.*?)```", text, flags=re.S)
    assert m, "docs/store.md lost its steering example"
    return m.group(1)


def test_the_documented_steering_example_finds_a_point_target(tmp_path):
    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene

    az_deg, rng = 21.0, 14.0
    pos = [rng * math.cos(math.radians(az_deg)), rng * math.sin(math.radians(az_deg)), 1.0]
    scene = tmp_path / "s.toml"
    scene.write_text(scene_toml([{"name": "t", "shape": "point", "rcs_m2": 10.0, "position_m": pos}],
                                solver={"max_depth": 1}))
    store = simulate_radar(load_scene(scene), tmp_path / "store", progress=False)
    ns: dict = {"STORE": str(store)}
    exec(_example(), ns)  # noqa: S102 - the documented example, as a user would run it
    p = ns["p"]
    assert abs(ns["azimuth_deg"] - az_deg) <= 0.25 * math.degrees(p.azimuth_resolution_rad)
    assert abs(ns["range_m"] - rng) <= p.range_resolution_m
    assert ns["velocity_mps"] == 0.0
    assert np.isfinite(ns["cube"]).all()
