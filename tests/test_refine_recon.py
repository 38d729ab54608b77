"""Refinement with moving objects from the dynamic reconstruction (no truth read)."""

from __future__ import annotations

import numpy as np
import pytest

from mmemp.cli import main as mmemp_main
from simtest.pipeline import generate
from simtest.scenario import load_scene
from tests.test_generate import RIG


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    d = tmp_path_factory.mktemp("rr")
    text = RIG.format(frames=8).replace("rate_hz = 20.0\nwidth = 160\nheight = 120",
                                        "rate_hz = 10.0\nwidth = 320\nheight = 240")
    (d / "rig.toml").write_text(text)
    out = generate(load_scene(d / "rig.toml"), d / "s", progress=False)
    assert mmemp_main(["baseline", str(out), "--method", "os-cfar", "-q"]) == 0
    assert mmemp_main(["reconstruct", str(out), "--variant", "ground-plane", "-q"]) == 0
    return out


def test_recon_objects_match_the_oracle(store):
    from mmemp.refine.sequence import load_sequence

    seq = load_sequence(store, store / "points" / "os-cfar")
    k = len(seq.frames) - 1
    ids, trans = seq.recon_objects(k, 5)
    _, truth_trans = seq.oracle_objects(k, 5)
    assert trans, "the reconstruction found no moving object"
    for j, t in trans.items():
        assert j in truth_trans
        # translation over the 0.4 s window within 15 cm of the truth
        assert np.linalg.norm(t[-1] - truth_trans[j][-1]) < 0.15
    assert sum(int((a >= 0).sum()) for a in ids) > 0


def test_refine_defaults_to_the_reconstruction(store, tmp_path):
    import json

    out = tmp_path / "ref"
    assert mmemp_main(["refine", str(store), "--points", str(store / "points" / "os-cfar"), "--rule", "expected",
                       "-o", str(out)]) == 0
    doc = json.loads((out / "refine.json").read_text())
    assert doc["parameters"]["objects"] == "recon"
    # the learned rule (the default) runs as its classifier was trained: no per-object radii
    assert mmemp_main(["refine", str(store), "--points", str(store / "points" / "os-cfar"), "-o", str(out),
                       "--force"]) == 0
    doc = json.loads((out / "refine.json").read_text())
    assert doc["parameters"]["rule"] == "learned" and doc["parameters"]["objects"] == "none"
