"""Shared helpers: scene files written on the fly for physics checks."""

from __future__ import annotations

from pathlib import Path

import pytest


def _fmt(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return repr(v)


def scene_toml(objects: list[dict], radar: dict | None = None, solver: dict | None = None,
               frames: dict | None = None, seed: int = 3, name: str = "test") -> str:
    radar = {"preset": "default", "position_m": [0.0, 0.0, 1.0], **(radar or {})}
    solver = {"max_depth": 2, "samples_per_src": 100000, "rcs_samples": 20000, **(solver or {})}
    frames = {"count": 1, "period_s": 0.1, **(frames or {})}
    out = [f'[scene]\nname = "{name}"\nseed = {seed}\n']
    for title, table in (("frames", frames), ("radar", radar), ("solver", solver)):
        out.append(f"[{title}]\n" + "".join(f"{k} = {_fmt(v)}\n" for k, v in table.items()))
    for obj in objects:
        out.append("[[objects]]\n" + "".join(f"{k} = {_fmt(v)}\n" for k, v in obj.items()))
    return "\n".join(out)


@pytest.fixture
def write_scene(tmp_path: Path):
    def make(objects, **kw) -> Path:
        path = tmp_path / f"{kw.get('name', 'test')}.toml"
        path.write_text(scene_toml(objects, **kw))
        return path

    return make


TINY_OBJECTS = [{"name": "target", "shape": "point", "rcs_m2": 5.0, "position_m": [12.0, 2.0, 1.0],
                 "velocity_mps": [-3.0, 0.0, 0.0]},
                {"name": "floor", "shape": "plane", "size_m": [30.0, 10.0], "position_m": [15.0, 0.0, 0.0],
                 "material": "concrete", "scattering_coefficient": 0.2}]


@pytest.fixture(scope="session")
def tiny_radar_store(tmp_path_factory) -> Path:
    """A radar-only store of two frames (point target over a floor), made once per session in a few
    seconds. Read it as is; copy it (``shutil.copytree``) before changing anything in it."""
    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene

    root = tmp_path_factory.mktemp("tiny_store")
    scene = root / "scene.toml"
    scene.write_text(scene_toml(TINY_OBJECTS, frames={"count": 2, "period_s": 0.1}))
    return simulate_radar(load_scene(scene), root / "store", progress=False)


def generated_store(tmp_path_factory, name: str, scene: str) -> Path:
    """A store that ``simtest generate`` makes from the scene text ``scene``, in a fresh folder ``name``."""
    from simtest.pipeline import generate
    from simtest.scenario import load_scene

    d = tmp_path_factory.mktemp(name)
    (d / "scene.toml").write_text(scene)
    return generate(load_scene(d / "scene.toml"), d / "store", progress=False)


@pytest.fixture(scope="session")
def gate_stores(tmp_path_factory) -> dict[str, Path]:
    """The project gate's stores (mmemp.regress.PROJECT_CASES), simulated once per session; read only."""
    from mmemp.regress import build_project_stores

    return build_project_stores(tmp_path_factory.mktemp("gate") / "stores")


@pytest.fixture(scope="session")
def gate_figures(gate_stores) -> dict[str, dict[str, dict]]:
    """Every shipped method's figures on each gate store, run once per session (points under STORE/points)."""
    from mmemp.regress import PROJECT_CASES, project_figures

    return {name: project_figures(PROJECT_CASES[name], store) for name, store in gate_stores.items()}
