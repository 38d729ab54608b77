"""The generator: losses against their formulas, network symmetries, training (overfit, seeds,
resume), checkpoints, and the CLI end to end on a tiny simulated store."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import scene_toml

from mmemp.data import FeatureSet, RdmDataset, coherence_pairs, frame_features
from mmemp.errors import MmempError
from mmemp.models import train as train_mod
from mmemp.models.checkpoint import CheckpointError, load_generator
from mmemp.models.cli import main
from mmemp.models.infer import DEFAULT_MODEL, Enhancer, parse_thresholds
from mmemp.models.labels import LabelSource, LabelsUnavailable, label_matrix
from mmemp.models.losses import focal_loss, scaled_labels
from mmemp.models.networks import Discriminator, UNetGenerator
from mmemp.models.train import TrainConfig, split_by_sequence, train_generator
from simtest.radar.presets import load_preset

# -- losses -------------------------------------------------------------------------------------------


def test_focal_loss_matches_its_formula():
    g = torch.Generator().manual_seed(0)
    z = torch.randn(200, generator=g) * 3
    y = (torch.rand(200, generator=g) < 0.2).float()
    alpha, gamma = 0.8, 1.5
    naive = 0.0
    for zi, yi in zip(z.tolist(), y.tolist()):
        p = 1 / (1 + math.exp(-zi))
        naive += -alpha * (1 - p) ** gamma * math.log(p) if yi else -(1 - alpha) * p**gamma * math.log(1 - p)
    assert float(focal_loss(z, y, alpha, gamma)) == pytest.approx(naive / 200, rel=1e-5)
    # gamma 0, alpha 1/2: half the binary cross-entropy
    bce = torch.nn.functional.binary_cross_entropy_with_logits(z, y)
    assert float(focal_loss(z, y, 0.5, 0.0)) == pytest.approx(0.5 * float(bce), rel=1e-6)


def test_scaled_labels_keep_confident_predictions():
    y = torch.tensor([1.0, 1.0, 0.0, 0.0])
    p = torch.tensor([0.95, 0.3, 0.02, 0.6])
    assert torch.allclose(scaled_labels(y, p, 0.9), torch.tensor([0.95, 0.9, 0.02, 0.1]))


# -- networks -----------------------------------------------------------------------------------------


def test_generator_is_doppler_circular_and_fuses_exactly():
    torch.manual_seed(0)
    net = UNetGenerator(2, base_channels=4, depth=2, coords=False, n_range=32).eval()
    x = torch.randn(2, 2, 32, 16)
    with torch.no_grad():
        out = net(x)
        assert out.shape == (2, 32, 16)
        # Doppler wraps: a roll by a multiple of the pooling stride rolls the output alike
        assert torch.allclose(net(torch.roll(x, 4, dims=3)), torch.roll(out, 4, dims=2), atol=1e-5)
        assert torch.allclose(net.fused()(x), out, atol=1e-5)
    with_coords = UNetGenerator(2, 4, 2, coords=True, n_range=64)
    assert with_coords(x, range_start=32).shape == (2, 32, 16)
    with pytest.raises(ValueError, match="multiples of 4"):
        net(torch.randn(1, 2, 30, 16))
    critic = Discriminator(2, base_channels=4, n_layers=2, n_range=32)
    assert critic(x, torch.rand(2, 32, 16)).shape == (2, 8, 4)


# -- features and labels ------------------------------------------------------------------------------


def test_coherence_feature_separates_a_point_target_from_noise():
    preset = load_preset("default")
    rng = np.random.default_rng(1)
    C, R, D = preset.n_virtual, 32, 16
    cube = ((rng.standard_normal((C, R, D)) + 1j * rng.standard_normal((C, R, D))) / np.sqrt(2)).astype(np.complex64)
    u = np.array([0.9, 0.3, 0.1]) / np.linalg.norm([0.9, 0.3, 0.1])
    steer = np.exp(-2j * np.pi * preset.virtual_positions_m @ u / preset.wavelength_m)
    cube[:, 10, 5] += 30 * steer
    rdm_db = 10 * np.log10(np.einsum("crd,crd->rd", cube, cube.conj()).real)
    x = frame_features(rdm_db, preset, FeatureSet.CUBE, cube)
    assert x.shape == (2, R, D) and x.dtype == np.float32
    assert x[1, 10, 5] > 0.99  # one scatterer: coherent at any angle
    assert np.median(x[1]) < 0.6
    assert x[0, 10, 5] == pytest.approx(np.clip((rdm_db[10, 5] - np.median(rdm_db) - 0.1) / 10, -2, 8), abs=0.1)
    i, j = coherence_pairs(preset)
    assert len(i) == 9  # 3 transmitters x 3 neighbouring receiver pairs
    assert frame_features(rdm_db, preset, "rdm").shape == (1, R, D)
    with pytest.raises(MmempError, match="RD cube"):
        frame_features(rdm_db, preset, "cube")


def test_split_by_sequence_is_seeded_and_disjoint():
    stores = [Path(f"s{k}") for k in range(10)]
    tr, va = split_by_sequence(stores, 0.2, seed=3)
    assert len(va) == 2 and not set(tr) & set(va) and sorted(tr + va) == sorted(stores)
    assert split_by_sequence(stores, 0.2, seed=3) == (tr, va)
    assert split_by_sequence(stores[:1], 0.2, seed=3) == (stores[:1], [])


# -- training on synthetic maps -----------------------------------------------------------------------


def _synthetic(n: int, seed: int, R: int = 32, D: int = 16) -> RdmDataset:
    """Exponential noise maps with a few 15 dB cells; the label marks them."""
    rng = np.random.default_rng(seed)
    power = rng.exponential(size=(n, R, D))
    y = np.zeros((n, R, D), np.float32)
    for k in range(n):
        cells = rng.choice(R * D, 6, replace=False)
        y[k].flat[cells] = 1
        power[k].flat[cells] *= 10 ** 1.5
    x = (10 * np.log10(power) / 10)[:, None]
    return RdmDataset.from_arrays(x, y, features="rdm")


TINY = dict(features="rdm", base_channels=4, depth=2, critic_channels=4, batch_size=4, crop_range=None,
            threads=1)


def test_overfits_a_tiny_set(tmp_path):
    data = _synthetic(4, seed=0)
    cfg = TrainConfig(adversarial=False, epochs=40, lr=1e-2, **{**TINY, "batch_size": 1})
    res = train_generator([], tmp_path / "run", cfg, datasets=(data, None), progress=False)
    losses = [h["train_focal"] for h in res.history]
    assert losses[-1] < losses[0] / 10, losses
    assert (tmp_path / "run" / "loss_curve.png").stat().st_size > 1000
    ckpt = load_generator(res.best)
    with torch.no_grad():
        p = torch.sigmoid(ckpt.net(data.x))
    n_pos = int(data.y.sum())
    top = torch.topk(p.flatten(), n_pos).indices
    assert data.y.flatten()[top].mean() > 0.9  # the most probable cells are the targets


def test_doppler_roll_trains_a_generator_without_doppler_coordinate(tmp_path):
    data = _synthetic(4, seed=3)
    cfg = TrainConfig(adversarial=False, epochs=2, doppler_roll=True, **TINY)
    res = train_generator([], tmp_path / "run", cfg, datasets=(data, None), progress=False)
    net = load_generator(res.best).net
    assert not net.doppler_coord and net.n_coords == 1 and net.down[0][0].conv.in_channels == 2
    assert load_generator(res.best).meta["config"]["doppler_roll"] is True


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return load_generator(path).net.state_dict()


def test_seeded_runs_repeat_and_a_resumed_run_matches(tmp_path, monkeypatch):
    data, val = _synthetic(8, seed=1), _synthetic(2, seed=2)
    cfg = TrainConfig(adversarial=True, epochs=3, seed=5, **TINY)
    a = train_generator([], tmp_path / "a", cfg, datasets=(data, val), progress=False)
    b = train_generator([], tmp_path / "b", cfg, datasets=(data, val), progress=False)
    for k, v in _weights(a.run_dir / "last.pt").items():
        assert torch.equal(v, _weights(b.run_dir / "last.pt")[k]), k
    assert [h["train_focal"] for h in a.history] == [h["train_focal"] for h in b.history]
    other = train_generator([], tmp_path / "c", TrainConfig(adversarial=True, epochs=1, seed=6, **TINY),
                            datasets=(data, val), progress=False)
    assert other.history[0]["train_focal"] != a.history[0]["train_focal"]

    # a run killed after its first epoch (last.pt written), then resumed, ends where the uninterrupted one did
    write = train_mod._write_json

    def killed(path, doc):
        write(path, doc)
        if path.name == "history.json" and len(doc["history"]) == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(train_mod, "_write_json", killed)
    with pytest.raises(KeyboardInterrupt):
        train_generator([], tmp_path / "d", cfg, datasets=(data, val), progress=False)
    monkeypatch.setattr(train_mod, "_write_json", write)
    with pytest.raises(MmempError, match="holds a run already"):
        train_generator([], tmp_path / "d", cfg, datasets=(data, val), progress=False)
    with pytest.raises(MmempError, match="other settings"):
        train_generator([], tmp_path / "d", TrainConfig(adversarial=True, epochs=3, seed=6, **TINY),
                        datasets=(data, val), progress=False, resume=True)
    d = train_generator([], tmp_path / "d", cfg, datasets=(data, val), progress=False, resume=True)
    assert len(d.history) == 3
    wa, wd = _weights(a.run_dir / "last.pt"), _weights(d.run_dir / "last.pt")
    assert all(torch.equal(wa[k], wd[k]) for k in wa)
    assert json.loads((d.run_dir / "history.json").read_text())["best_epoch"] == a.best_epoch


def test_focal_loss_weights_cells():
    g = torch.Generator().manual_seed(1)
    z = torch.randn(50, generator=g)
    y = (torch.rand(50, generator=g) < 0.3).float()
    assert float(focal_loss(z, y, weight=torch.full((50,), 2.0))) == pytest.approx(2 * float(focal_loss(z, y)))
    w = torch.ones(50)
    w[:10] = 0.0  # cells without weight do not count
    assert float(focal_loss(z, y, weight=w)) == pytest.approx(float(focal_loss(z[10:], y[10:])) * 40 / 50, rel=1e-6)


def test_config_rejects_bad_values():
    with pytest.raises(MmempError, match="tau"):
        TrainConfig(tau=0.4)
    with pytest.raises(MmempError, match="crop_range"):
        TrainConfig(crop_range=100, depth=3)
    with pytest.raises(MmempError, match="unknown label source"):
        TrainConfig(labels="radar-truth")
    with pytest.raises(MmempError, match="unknown key"):
        TrainConfig.from_dict({"epochs": 2, "epoch": 3})
    with pytest.raises(MmempError, match="need truth labels"):
        TrainConfig(labels="dvir", moving_weight=4.0)


def test_parse_thresholds():
    assert parse_thresholds("0.1:0.3:0.1") == [0.1, 0.2, 0.3]
    assert parse_thresholds("0.5,0.2") == [0.2, 0.5]
    for bad in ("0:1:0.5", "a,b", "0.3:0.1:0.1"):
        with pytest.raises(MmempError):
            parse_thresholds(bad)


# -- a tiny store end to end --------------------------------------------------------------------------

OBJ = [{"name": "target", "shape": "point", "rcs_m2": 5.0, "position_m": [12.0, 2.0, 1.0],
        "velocity_mps": [-3.0, 0.0, 0.0]},
       {"name": "floor", "shape": "plane", "size_m": [30.0, 10.0], "position_m": [15.0, 0.0, 0.0],
        "material": "concrete", "scattering_coefficient": 0.2}]


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene

    root = tmp_path_factory.mktemp("models_store")
    scene = root / "scene.toml"
    scene.write_text(scene_toml(OBJ, frames={"count": 2, "period_s": 0.1}))
    return simulate_radar(load_scene(scene), root / "store", progress=False)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


def test_truth_labels_are_mmemp_labels(store):
    from mmemp.labels import truth_label
    from simtest.store import open_sequence

    r = open_sequence(store)
    lab = label_matrix(r, 0, LabelSource.TRUTH)
    assert lab.dtype == bool and lab.shape == (256, 64) and lab.any()
    assert np.array_equal(lab, truth_label(r.cells(0), r.preset))
    with pytest.raises(LabelsUnavailable, match="no 'dvir' label matrices"):
        label_matrix(r, 0, "dvir")


def test_dataset_marks_the_moving_target_cells(store):
    ds = RdmDataset([store], features="rdm")
    m, y = ds.moving.numpy(), ds.y.numpy().astype(bool)
    assert m.any() and not (m & ~y).any()  # moving cells are labelled target cells
    # the radar stands still: the floor sits at zero Doppler (bin 32), the 3 m/s target does not
    _, _, dop = np.nonzero(m)
    assert np.all(np.abs(dop - 32) >= 3)
    assert y[:, :, 32].any() and not m[:, :, 32].any()
    # ghost cells: unlabelled, and there the multipath energy exceeds the single-bounce energy
    from simtest.store import open_sequence

    g = ds.ghost.numpy()
    assert not (g & y).any()
    cells = open_sequence(store).cells(ds.frames[0].index)
    mp, real = np.asarray(cells.energy_multipath_w), np.asarray(cells.energy_real_w)
    assert np.all(mp[g[0]] > real[g[0]])


def test_train_enhance_evaluate_on_a_store(store, tmp_path, capsys):
    from mmemp.pipeline import PointsDirectory, evaluate_points

    run = tmp_path / "run"
    args = ["train", "generator", str(store), "-o", str(run), "--epochs", "1", "--base-channels", "4",
            "--depth", "2", "--crop-range", "64", "--threads", "1", "--val-fraction", "0", "-q"]
    assert main(args) == 0
    meta = load_generator(run / "best.pt").meta
    assert meta["command"].startswith("mmemp train generator") and meta["grid"] == [256, 64]
    assert main(args) == 2 and "exists and is not empty" in _one_error_line(capsys)
    out = tmp_path / "points"
    assert main(["enhance", str(store), "--model", str(run / "best.pt"), "-o", str(out), "--threshold", "0.3",
                 "-q"]) == 0
    pdir = PointsDirectory.open(out)
    assert pdir.method == "generator" and pdir.frames == [0, 1]
    assert pdir.doc["parameters"]["threshold"] == 0.3
    cloud, marks = pdir.load(0)
    assert cloud.labelled and marks is None and (cloud.range_bin >= 0).all()
    m = evaluate_points(store, out, progress=False)
    assert m.overall["n_frames"] == 2 and (out / "metrics.json").exists()


def test_cli_refuses_bad_input(store, tmp_path, capsys):
    assert main(["enhance", str(store), "--model", str(tmp_path / "none.pt")]) == 2
    assert "no such checkpoint" in _one_error_line(capsys)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert main(["enhance", str(store), "--model", str(tmp_path / "junk.pt")]) == 2
    assert "unreadable checkpoint" in _one_error_line(capsys)
    assert main(["train", "generator", str(store), "-o", str(tmp_path / "r"), "--labels", "dvir", "-q"]) == 2
    assert "no 'dvir' label matrices" in _one_error_line(capsys)
    assert main(["train", "generator", str(tmp_path), "-o", str(tmp_path / "r"), "-q"]) == 2
    assert "neither a sequence store" in _one_error_line(capsys)
    assert main(["train", "generator", str(store), "-o", str(tmp_path / "r"), "--device", "nosuch", "-q"]) == 2
    assert "device" in _one_error_line(capsys)
    with pytest.raises(CheckpointError):
        load_generator(tmp_path / "junk.pt")


def test_shipped_model_runs(store):
    from simtest.store import open_sequence

    ckpt = load_generator(DEFAULT_MODEL)
    assert DEFAULT_MODEL.stat().st_size < 4e6
    # made by the generator study's recipe (mmemp/models/weights/README.md), its validation choice: moving weight 1
    assert ckpt.meta["command"] == "mmemp study reports/generator/study.toml"
    assert ckpt.meta["config"]["moving_weight"] == 1.0 and ckpt.meta["validation"]["f1"] > 0.85
    assert 0 < ckpt.threshold < 1 and ckpt.meta["labels"] == "truth"
    r = open_sequence(store)
    enh = Enhancer(None, r.preset)
    cloud = enh.cloud(r.rd_cube(0), r.rdm_db(0))
    assert len(cloud) >= 1  # the 5 m^2 target at 12 m is found
    assert np.min(np.abs(cloud.range_m - np.hypot(12.0, 2.0))) < 0.5


def test_inference_path_gives_the_plain_networks_detections(store):
    """Naive twin: the Enhancer's network (batch norm folded into the convolutions, channels-last,
    in-place activations, inference mode) against the checkpoint's plain eval-mode network."""
    from mmemp.baselines.angle import detections_to_pointcloud, estimate_noise_power
    from simtest.store import open_sequence

    r = open_sequence(store)
    enh = Enhancer(None, r.preset)
    plain = load_generator(DEFAULT_MODEL).net  # eval mode, batch norm apart, contiguous layout
    assert plain.down[0][0].norm.__class__.__name__ == "BatchNorm2d"
    for i in r.complete_frames():
        cube, rdm = r.rd_cube(i), r.rdm_db(i)
        x = enh.features_of(rdm, cube)
        with torch.no_grad():
            p_ref = torch.sigmoid(plain(torch.from_numpy(x)[None]))[0].numpy()
        p = enh.probability(x)
        assert p.shape == p_ref.shape == (256, 64)
        assert np.abs(p - p_ref).max() < 1e-5
        mask_ref = p_ref >= enh.threshold
        assert mask_ref.sum() >= 5  # the floor and the target
        # the same detections wherever float rounding cannot flip a cell (no cell is that close here)
        boundary = np.abs(p_ref - enh.threshold) < 1e-5
        assert boundary.sum() == 0
        cloud = enh.cloud(cube, rdm)
        noise_w = estimate_noise_power(10.0 ** (rdm.astype(np.float64) / 10.0), r.preset.n_virtual)
        ref = detections_to_pointcloud(cube, mask_ref, r.preset, noise_power=noise_w)
        assert np.array_equal(cloud.range_bin, ref.range_bin) and np.array_equal(cloud.doppler_bin, ref.doppler_bin)
        assert np.allclose(cloud.xyz_m, ref.xyz_m) and np.allclose(cloud.snr_db, ref.snr_db)
    # a batch gives each frame's probabilities
    both = enh.probability(np.stack([x, x]))
    assert both.shape == (2, 256, 64) and np.allclose(both[1], p, atol=1e-6)
    # and training is untouched: with a graph recorded the activations are not in place
    net = UNetGenerator(2, base_channels=4, depth=2, coords=False, n_range=32).train()
    net(torch.randn(2, 2, 32, 16, requires_grad=True)).sum().backward()
    assert all(q.grad is not None for q in net.parameters())


def test_matched_clutter_interpolates_between_sweep_points():
    from mmemp.studies.generator import at_clutter

    rows = [{"threshold_db": t, "clutter_per_frame": c, "rpcdl_pct": r, "chamfer_m": 1.0, "modified_hausdorff_m": 2.0,
             "points_per_frame": 3.0 * c, "multipath_per_frame": None}
            for t, c, r in ((3.0, 40.0, 60.0), (1.0, 10.0, 20.0), (2.0, 20.0, 40.0))]
    a = at_clutter(rows, 30.0)
    assert a["rpcdl_pct"] == pytest.approx(50.0) and a["threshold"] == pytest.approx(2.5)
    assert a["points_per_frame"] == pytest.approx(90.0) and a["multipath_per_frame"] is None
    assert at_clutter(rows, 10.0)["rpcdl_pct"] == pytest.approx(20.0)
    assert at_clutter(rows, 5.0) is None and at_clutter(rows, 41.0) is None


def test_generator_scene_variants_are_the_committed_scene_files():
    """The study's data step rebuilds the split's generator scenes byte for byte (their hashes are frozen)."""
    from mmemp.studies.generator import SCENES_DIR, ensure_scenes, scene_variants

    variants = scene_variants()
    assert len(variants) == 8
    for name, text in variants.items():
        assert (SCENES_DIR / name).read_text() == text, name
    assert ensure_scenes() == []  # nothing missing, nothing rewritten
