"""Untrusted model files: every option that loads a model refuses a crafted file in one line, and
nothing in the file runs.

Each crafted file holds a pickle whose unpickling would create a marker file (``os.system``); it
is saved under the extension its option expects (.skops, .pt, .joblib), and, for the torch
options, also as a real ``torch.save`` checkpoint that contains such an object. A crafted skops
archive names ``os.system`` as a type. The commands run in process (``mmemp``'s ``main``): exit
status 2, exactly one ``error:`` line on stderr naming the file, and no marker.

Model-loading options (``grep -rn add_argument mmemp simtest | grep -i -E
"model|checkpoint|classifier|weights|flow|inertial"``): ``mmemp refine --classifier``, ``mmemp
enhance --model``, ``mmemp ablation --model NAME=CKPT``, and the run directory of ``mmemp train
generator --resume`` (its ``last.pt``). ``simtest`` loads no model. The scene-flow and inertial
networks have no option (their shipped weights load through
:func:`mmemp.odometry.weights_io.load_model`), so that loader is checked directly.
"""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from pathlib import Path

import pytest

RIG = """
[scene]
name = "security_rig"
seed = 2

[frames]
count = 2
period_s = 0.1

[ego]
waypoints_xy_m = [[0.0, 0.0], [10.0, 0.0]]
speeds_mps = 5.0

[sensors.radar]
position_m = [2.0, 0.0, 0.6]

[sensors.imu]
position_m = [0.0, 0.0, 0.5]

[solver]
max_depth = 1
samples_per_src = 5000
rcs_samples = 2000

[[objects]]
name = "wall"
shape = "box"
size_m = [20.0, 1.0, 3.0]
position_m = [12.0, 4.0, 1.5]
material = "metal"
"""


class _Payload:
    """Unpickling this runs ``touch MARKER``."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch '{self.marker}'",))


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    """Two radar frames with an IMU (the ablation needs one)."""
    from simtest.pipeline import generate
    from simtest.scenario import load_scene

    d = tmp_path_factory.mktemp("security")
    (d / "rig.toml").write_text(RIG)
    generate(load_scene(d / "rig.toml"), d / "store", progress=False)
    return d / "store"


def _plain_pickle(path: Path, marker: Path) -> Path:
    path.write_bytes(pickle.dumps(_Payload(marker)))
    return path


def _torch_checkpoint(path: Path, marker: Path) -> Path:
    """A real torch.save file of the generator format whose metadata is a pickled object."""
    import torch

    torch.save({"format": "mmemp-generator", "format_version": 1, "hyperparameters": {}, "state_dict": {},
                "meta_json": _Payload(marker), "training": {"config": _Payload(marker)}, "config": _Payload(marker),
                "state": {}}, path)
    return path


def _skops_naming_os_system(path: Path, marker: Path) -> Path:
    """A skops archive whose object is an ``os.system`` call (the schema edited by hand)."""
    import skops.io as sio

    sio.dump({"format": "mmemp-ghost-classifier", "format_version": 1, "meta_json": "{}",
              "model": _Marker(str(marker))}, path)
    with zipfile.ZipFile(path) as z:
        files = {n: z.read(n) for n in z.namelist()}
    schema = json.loads(files["schema.json"])
    text = json.dumps(schema).replace(f'"{_Marker.__module__}"', '"os"').replace('"_Marker"', '"system"')
    assert '"system"' in text
    files["schema.json"] = text.encode()
    with zipfile.ZipFile(path, "w") as z:
        for n, b in files.items():
            z.writestr(n, b)
    return path


class _Marker:
    def __init__(self, cmd: str):
        self.cmd = cmd


def test_the_payload_is_live(tmp_path):
    """The control: unpickling the crafted bytes does create the marker."""
    marker = tmp_path / "control"
    pickle.loads(_plain_pickle(tmp_path / "p.pkl", marker).read_bytes())  # noqa: S301 (the point of the test)
    assert marker.exists()


def _cases(tmp: Path, marker: Path):
    """(name, argv builder taking the crafted file, crafted files for that option)."""
    return [
        ("refine --classifier", lambda s, f: ["refine", str(s), "--classifier", str(f)],
         [_plain_pickle(tmp / "evil.skops", marker), _plain_pickle(tmp / "evil.joblib", marker),
          _plain_pickle(tmp / "evil_pt.pt", marker), _skops_naming_os_system(tmp / "os_system.skops", marker)]),
        ("enhance --model", lambda s, f: ["enhance", str(s), "--model", str(f), "-q"],
         [_plain_pickle(tmp / "evil_gen.pt", marker), _torch_checkpoint(tmp / "ckpt_gen.pt", marker),
          _plain_pickle(tmp / "evil_gen.skops", marker)]),
        ("ablation --model", lambda s, f: ["ablation", str(s), "--model", f"a={f}", "-o", str(tmp / "abl"), "-q"],
         [_plain_pickle(tmp / "evil_abl.pt", marker), _torch_checkpoint(tmp / "ckpt_abl.pt", marker)]),
    ]


def test_every_model_option_refuses_a_crafted_file_in_one_line(store, tmp_path, capsys):
    from mmemp.cli import main

    marker = tmp_path / "MARKER"
    n = 0
    for name, argv, files in _cases(tmp_path, marker):
        for f in files:
            capsys.readouterr()
            rc = main(argv(store, f))
            err = capsys.readouterr().err.strip().splitlines()
            assert not marker.exists(), f"{name} {f.name}: the file ran code"
            assert rc == 2, f"{name} {f.name}: exit {rc}"
            assert len(err) == 1 and err[0].startswith("error: ") and f.name in err[0], (name, f.name, err)
            n += 1
    assert n == 9


def test_train_resume_refuses_a_crafted_training_state(store, tmp_path, capsys):
    from mmemp.cli import main

    marker = tmp_path / "MARKER"
    for maker in (_plain_pickle, _torch_checkpoint):
        run = tmp_path / f"run_{maker.__name__}"
        run.mkdir()
        maker(run / "last.pt", marker)
        capsys.readouterr()
        rc = main(["train", "generator", str(store), "-o", str(run), "--resume", "--epochs", "1", "-q"])
        err = capsys.readouterr().err.strip().splitlines()
        assert not marker.exists() and rc == 2
        assert len(err) == 1 and err[0].startswith("error: ") and "last.pt" in err[0], err


def test_odometry_weights_loader_refuses_crafted_files(tmp_path):
    from mmemp.errors import MmempError
    from mmemp.odometry.inertial import InertialModel
    from mmemp.odometry.sceneflow import FlowModel

    marker = tmp_path / "MARKER"
    for cls in (FlowModel, InertialModel):
        for f in (_plain_pickle(tmp_path / "evil.pt", marker), _torch_checkpoint(tmp_path / "ckpt.pt", marker)):
            with pytest.raises(MmempError) as exc:
                cls.load(f)
            assert str(f) in str(exc.value) and "\n" not in str(exc.value)
            assert not marker.exists()


def test_torch_files_with_missing_or_malformed_metadata_give_one_line_errors(tmp_path):
    import torch

    from mmemp.errors import MmempError
    from mmemp.models.checkpoint import load_generator
    from mmemp.models.infer import DEFAULT_MODEL
    from mmemp.odometry.sceneflow import DEFAULT_WEIGHTS, FlowModel

    good = torch.load(DEFAULT_MODEL, map_location="cpu", weights_only=True)
    meta = json.loads(good["meta_json"])
    variants = {"no meta": {k: v for k, v in good.items() if k != "meta_json"},
                "meta not JSON": {**good, "meta_json": "{not json"},
                "meta a list": {**good, "meta_json": "[1, 2]"},
                "no grid": {**good, "meta_json": json.dumps({k: v for k, v in meta.items() if k != "grid"})},
                "bad threshold": {**good, "meta_json": json.dumps({**meta, "threshold": "high"})},
                "no hyperparameters": {k: v for k, v in good.items() if k != "hyperparameters"},
                "other hyperparameters": {**good, "hyperparameters": {"nonsense": 1}}}
    for what, doc in variants.items():
        path = tmp_path / f"{what.replace(' ', '_')}.pt"
        torch.save(doc, path)
        with pytest.raises(MmempError) as exc:
            load_generator(path)
        assert str(path) in str(exc.value) and "\n" not in str(exc.value), what
    blob = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    for what, doc in {"no config": {k: v for k, v in blob.items() if k != "config"},
                      "config unknown key": {**blob, "config": {**blob["config"], "bogus": 1}},
                      "state damaged": {**blob, "state": {"w": torch.zeros(2)}},
                      "not a table": [1, 2, 3]}.items():
        path = tmp_path / f"flow_{what.replace(' ', '_')}.pt"
        torch.save(doc, path)
        with pytest.raises(MmempError) as exc:
            FlowModel.load(path)
        assert str(path) in str(exc.value) and "\n" not in str(exc.value), what


def test_a_real_process_prints_exactly_one_line(store, tmp_path):
    """Out of process too (warnings and log output go to the real stderr there)."""
    import subprocess
    import sys

    marker = tmp_path / "MARKER"
    for argv in (["enhance", str(store), "--model", str(_torch_checkpoint(tmp_path / "c.pt", marker)), "-q"],
                 ["refine", str(store), "--classifier", str(_plain_pickle(tmp_path / "c.skops", marker))]):
        r = subprocess.run([sys.executable, "-m", "mmemp.cli", *argv], capture_output=True, text=True, timeout=300,
                           cwd=Path(__file__).parents[1])
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), r.stderr
        assert not marker.exists()
