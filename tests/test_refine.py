"""Refinement: Algorithm 1's neighbourhoods and counts on synthetic frames, the naive check, the
decision rules, and the ``refine`` / ``odometry`` commands on a small generated sequence."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mmemp.odometry.lie import make_T
from mmemp.refine.stability import (
    Rule,
    StabilityConfig,
    TimeSpan,
    decide,
    expected_counts,
    naive_stability,
    velocity_adaptive_stability,
)


def _frames(rng, v=(5.0, 0.0, 0.0), dt=0.1, F=5, n_static=80, n_ghost=20):
    """Static world points seen from a radar moving at v (radar frame = world axes), plus ghosts
    drawn afresh every frame. Returns (clouds, T_i0, ages, ghost mask of frame 0)."""
    v = np.asarray(v, float)
    world = rng.uniform(-1, 1, (n_static, 3)) * [20, 10, 2] + [25, 0, 0]
    clouds, T = [], []
    for i in range(F):
        c = -v * i * dt  # radar position of frame i (frame 0 at the origin)
        T.append(make_T(np.eye(3), c))  # frame i -> frame 0: p0 = p_i + c
        ghosts = rng.uniform(-1, 1, (n_ghost, 3)) * [20, 10, 2] + [25, 0, -3]
        clouds.append(np.concatenate([world - c + rng.normal(0, 0.02, world.shape), ghosts - c]))
    ghost0 = np.r_[np.zeros(n_static, bool), np.ones(n_ghost, bool)]
    return clouds, np.stack(T), np.arange(F) * dt, ghost0


def test_background_radius_follows_speed():
    rng = np.random.default_rng(0)
    for speed, expect in ((2.0, 0.5), (5.0, 1.0), (12.0, 2.4)):
        clouds, T, dt, _ = _frames(rng, v=np.array([speed, 0.0, 0.0]))
        r = velocity_adaptive_stability(clouds, T, dt)
        assert r.d_b_m == pytest.approx(expect)  # max(0.5, |v| 0.4 s / 2)
        assert np.allclose(r.v_b_mps, [speed, 0, 0])
        r2 = velocity_adaptive_stability(clouds, T, dt, StabilityConfig(time_span=TimeSpan.SUM_OF_AGES))
        assert r2.d_b_m == pytest.approx(max(0.5, 0.5 * speed * 1.0))


def test_object_neighbourhood_uses_relative_velocity():
    rng = np.random.default_rng(1)
    clouds, T, dt, _ = _frames(rng, v=np.array([5.0, 0.0, 0.0]))
    ids = [np.r_[np.zeros(10, int) + 3, -np.ones(len(c) - 10, int)] for c in clouds]
    # object 3 moves towards the radar at 8 m/s: its translation from frame i to 0 is -8 * age
    trans = {3: np.stack([[-8.0 * a, 0.0, 0.0] for a in dt])}
    r = velocity_adaptive_stability(clouds, T, dt, point_object=ids, object_translation_m=trans)
    assert r.d_j_m[3] == pytest.approx(0.5 * 13.0 * 0.4)  # |v_radar - v_object| = 13 m/s
    assert np.all(r.radius_m[:10] == pytest.approx(2.6)) and np.all(r.radius_m[10:] == pytest.approx(1.0))


def test_counts_against_brute_force_and_ghosts_have_fewer_neighbours():
    rng = np.random.default_rng(2)
    clouds, T, dt, ghost = _frames(rng)
    for include in (True, False):
        r = velocity_adaptive_stability(clouds, T, dt, StabilityConfig(include_current=include))
        pts = np.concatenate([c + T[i, :3, 3] for i, c in enumerate(clouds) if include or i > 0])
        brute = np.array([(np.linalg.norm(pts - p, axis=1) <= r.radius_m[k]).sum() - (1 if include else 0)
                          for k, p in enumerate(clouds[0])])
        assert np.array_equal(r.counts, brute)
    assert np.median(r.counts[~ghost]) >= 4 > np.median(r.counts[ghost])
    nv = naive_stability(clouds, T, 0.5)
    assert np.all(nv.radius_m == 0.5)


def test_decision_rules():
    counts = np.arange(100)
    assert decide(counts, Rule.PERCENTILE, 5.0).sum() == 5  # the published rule marks 5 %
    assert decide(counts, Rule.ABSOLUTE, 3).sum() == 3
    e = np.full(100, 10.0)
    assert decide(counts, Rule.EXPECTED, 0.5, e).sum() == 5
    with pytest.raises(ValueError):
        decide(counts, Rule.EXPECTED, 0.5)


def test_doppler_consistency_tells_bounces_and_movers_from_static_points():
    from mmemp.refine.stability import doppler_consistency

    rng = np.random.default_rng(3)
    v = np.array([10.0, 0.0, 0.0])  # radar velocity, radar frame
    static = rng.uniform(-1, 1, (300, 3)) * [20, 15, 1] + [25, 0, 0]
    unit = lambda x: x / np.linalg.norm(x, axis=-1, keepdims=True)  # noqa: E731
    vr_static = unit(static) @ v + rng.normal(0, 0.1, len(static))
    # double bounces: leave towards A (a car ahead), come back from B (a wall point to the side); the
    # radar sees the return from B's direction with the Doppler of the whole path, (u_A + u_B) . v / 2
    A = rng.uniform(-1, 1, (40, 3)) * [5, 2, 0.5] + [20, 0, 0]
    B = rng.uniform(-1, 1, (40, 3)) * [8, 0.5, 0.5] + [12, 7, 0]
    ghost = unit(B) * ((np.linalg.norm(A, axis=1) + np.linalg.norm(A - B, axis=1) + np.linalg.norm(B, axis=1))
                       / 2)[:, None]
    vr_ghost = (unit(A) @ v + unit(B) @ v) / 2
    # an oncoming car at 4 m/s: a rigid cluster whose points share one residual
    car = rng.uniform(-1, 1, (12, 3)) * [1.0, 0.8, 0.3] + [30, 0.0, 0]
    vr_car = unit(car) @ (v - np.array([-4.0, 0.0, 0.0]))  # approaching faster than the world: 4 m/s oncoming
    x = np.concatenate([static, ghost, car])
    vr = np.concatenate([vr_static, vr_ghost, vr_car])
    ev = doppler_consistency(x, vr)
    # the fit ignores ghosts and the car (the vertical component is weakly observed in a flat scene)
    assert np.allclose(ev.v_radar_mps[:2], v[:2], atol=0.1) and abs(ev.v_radar_mps[2]) < 0.5
    n_s, n_g = len(static), len(ghost)
    assert np.mean(ev.z[:n_s] < 3) > 0.95
    off = np.abs(vr_ghost - unit(ghost) @ v) > 2.0  # bounces whose Doppler differs by more than 2 m/s
    assert off.sum() >= 5 and np.median(ev.z[n_s:n_s + n_g][off]) > 4
    assert np.all(ev.support[n_s + n_g:] >= 2)  # the car's points support each other
    marks = decide(np.zeros(len(x)), Rule.DOPPLER, 4.0, doppler=ev)
    assert not marks[n_s + n_g:].any()  # a supported mover is kept
    assert marks[n_s:n_s + n_g][off].mean() > 0.7
    assert marks[:n_s].mean() < 0.05
    both = decide(np.zeros(len(x)), Rule.COMBINED, 0.5, np.ones(len(x)), doppler=ev)
    assert both.all()  # no neighbours where one was expected: everything marked
    with pytest.raises(ValueError, match="Doppler"):
        decide(np.zeros(3), Rule.DOPPLER, 4.0)


def _toy_evidence(rng, n):
    """[n, len(FEATURES)] evidence in which ghosts are Doppler-inconsistent and have fewer neighbours."""
    from mmemp.refine.classifier import FEATURES

    y = rng.random(n) < 0.2
    X = rng.normal(size=(n, len(FEATURES))).astype(np.float32)
    X[:, FEATURES.index("doppler_z")] += 3.0 * y
    X[:, FEATURES.index("adaptive_count")] -= 2.0 * y
    return X, y


def test_ghost_classifier_learns_threshold_out_of_fold_and_round_trips(tmp_path):
    from mmemp.errors import MmempError
    from mmemp.refine.classifier import POSITION_FEATURES, GhostClassifier, train_classifier

    rng = np.random.default_rng(0)
    X, y = _toy_evidence(rng, 1500)
    X[:, 9] += 5.0 * y  # range_m: a position feature that would give ghosts away, left out by default
    groups = np.arange(len(y)) % 3
    clf = train_classifier(X, y, groups)
    assert not set(POSITION_FEATURES) & set(clf.config.features)
    assert clf.info["threshold_method"] == "out-of-fold-median"
    oof = clf.info["out_of_fold"]
    # the median of the per-sequence 5 % thresholds: about 5 % of the pooled real points
    assert 0.03 <= oof["real_lost"] <= 0.07 and oof["recall"] > 0.8 and len(oof["per_sequence_thresholds"]) == 3
    Xt, yt = _toy_evidence(rng, 2000)
    p = clf.predict(Xt)
    m = p > clf.threshold
    assert (m & yt).sum() / yt.sum() > 0.8 and (m & ~yt).sum() / (~yt).sum() < 0.08
    Xt2 = Xt.copy()
    Xt2[:, 9] = 1e3  # the model does not read the position columns
    assert np.array_equal(clf.predict(Xt2), p)
    path = clf.save(tmp_path / "c.skops")
    again = GhostClassifier.load(path)
    assert np.array_equal(again.predict(Xt), p) and again.threshold == clf.threshold and again.config == clf.config
    assert again.info["threshold_method"] == "out-of-fold-median"
    with pytest.raises(MmempError, match="no ghost classifier"):
        GhostClassifier.load(tmp_path / "missing.skops")


def test_ghost_classifier_threshold_on_validation_stores_marks_5pct_of_their_real_points():
    from mmemp.refine.classifier import train_classifier

    rng = np.random.default_rng(3)
    X, y = _toy_evidence(rng, 1500)
    Xv, yv = _toy_evidence(rng, 3000)
    gv = np.arange(len(yv)) % 2
    clf = train_classifier(X, y, np.arange(len(y)) % 3, validation=(Xv, yv, gv))
    assert clf.info["threshold_method"] == "validation-pooled" and "out_of_fold" not in clf.info
    lost = ((clf.predict(Xv) > clf.threshold) & ~yv).sum() / (~yv).sum()
    # pooled: at most 5 % of the validation real points, and not far below (the quantile's granularity)
    assert 0.045 <= lost <= 0.05 and clf.info["validation"]["real_lost"] == pytest.approx(lost)
    assert set(clf.info["validation"]["per_sequence"]) == {"0", "1"}


def test_ghost_classifier_refuses_foreign_and_malformed_files(tmp_path):
    import skops.io as sio

    from mmemp.errors import MmempError
    from mmemp.refine.classifier import FORMAT, GhostClassifier

    shipped = GhostClassifier.load()
    bad = tmp_path / "not_a_zip.skops"
    bad.write_bytes(b"PK\x03\x04 but not really")
    with pytest.raises(MmempError, match="not a skops"):
        GhostClassifier.load(bad)
    # a valid archive whose metadata lacks the feature configuration
    meta = shipped.meta()
    del meta["feature_config"]
    sio.dump({"format": FORMAT, "format_version": 1, "model": shipped.model, "meta_json": json.dumps(meta)},
             tmp_path / "nometa.skops")
    with pytest.raises(MmempError, match=r"malformed metadata \(missing key 'feature_config'\)"):
        GhostClassifier.load(tmp_path / "nometa.skops")
    meta = shipped.meta()
    meta["feature_config"]["include_current"] = "no"
    sio.dump({"format": FORMAT, "format_version": 1, "model": shipped.model, "meta_json": json.dumps(meta)},
             tmp_path / "badtype.skops")
    with pytest.raises(MmempError, match=r"\[feature_config.include_current\] expected bool"):
        GhostClassifier.load(tmp_path / "badtype.skops")
    meta = shipped.meta()
    meta["feature_config"]["features"] = meta["feature_config"]["features"][:5]
    sio.dump({"format": FORMAT, "format_version": 1, "model": shipped.model, "meta_json": json.dumps(meta)},
             tmp_path / "fewer.skops")
    with pytest.raises(MmempError, match=f"reads {len(shipped.config.features)} features, its metadata lists 5"):
        GhostClassifier.load(tmp_path / "fewer.skops")


def test_shipped_classifier_carries_its_feature_configuration():
    from mmemp.refine.classifier import FEATURES, FeatureSet, GhostClassifier
    from mmemp.refine.evaluate import RefineConfig
    from mmemp.refine.stability import StabilityConfig

    clf = GhostClassifier.load()
    # trained on the frozen split's train drives with the position-free features, without the current
    # frame's own neighbours, its threshold chosen on the validation drives
    assert clf.config.features == FeatureSet.POSITION_FREE.names and clf.config.include_current is False
    assert clf.config.transforms == "flow" and clf.info["threshold_method"] == "validation-pooled"
    from mmemp.split import load_split

    split = load_split()
    assert set(clf.info["stores"]) == {q.name for q in split.sequences("train", uses="refine")}
    assert set(clf.info["validation_stores"]) == {q.name for q in split.sequences("validation", uses="refine")}
    X = np.zeros((3, len(FEATURES)), np.float32)
    clf.predict(X, clf.config.refine_config())
    # the fast prediction path gives scikit-learn's own probabilities, bit for bit
    rng = np.random.default_rng(5)
    Xr = (rng.normal(size=(3000, len(FEATURES))) * rng.choice([0.1, 1, 10, 100], len(FEATURES))).astype(np.float32)
    Xr[:10] = clf.model._bin_mapper.bin_thresholds_[0][:10, None]  # values on bin edges
    from mmemp.refine.stability import one_thread

    with one_thread():  # (only for speed: two OpenMP threads on a busy 2-core machine take seconds)
        reference = clf.model.predict_proba(Xr[:, [FEATURES.index(f) for f in clf.config.features]])[:, 1]
    assert np.array_equal(clf.predict(Xr), reference)
    from mmemp.errors import MmempError

    with pytest.raises(MmempError, match="include_current True"):
        clf.predict(X, RefineConfig(stability=StabilityConfig(include_current=True)))


def test_expected_counts_fall_with_range():
    q = np.array([[5.0, 0, 0], [40.0, 0, 0]])
    E = expected_counts([q] * 5, np.tile(np.eye(4), (5, 1, 1)), np.array([1.0, 1.0]), angle_sigma_rad=0.05,
                        range_sigma_m=0.1)
    assert 0 < E[1] < E[0] <= 4.0



def test_shared_tree_and_expected_counts_equal_their_plain_forms():
    """One tree for both counts gives the counts each builds alone; E_p equals scipy.stats' chi-square cdf sum."""
    from scipy.stats import chi2

    from mmemp.refine.stability import neighbour_tree

    rng = np.random.default_rng(21)
    clouds, T, ages, _ = _frames(rng)
    for include_current in (False, True):
        cfg = StabilityConfig(include_current=include_current)
        tree = neighbour_tree(clouds, T, include_current)
        shared = velocity_adaptive_stability(clouds, T, ages, cfg, tree=tree)
        alone = velocity_adaptive_stability(clouds, T, ages, cfg)
        assert np.array_equal(shared.counts, alone.counts) and alone.counts.max() > 0
        assert np.array_equal(naive_stability(clouds, T, 0.5, include_current=include_current, tree=tree).counts,
                              naive_stability(clouds, T, 0.5, include_current=include_current).counts)
    # brute force: neighbours within the radius in frames 1.., the point itself not among them
    pts = np.concatenate([c @ Ti[:3, :3].T + Ti[:3, 3] for c, Ti in zip(clouds[1:], T[1:])])
    d = np.linalg.norm(clouds[0][:, None] - pts[None], axis=2)
    assert np.array_equal(naive_stability(clouds, T, 0.5, include_current=False).counts, (d <= 0.5).sum(1))
    radius = rng.uniform(0.2, 2.0, len(clouds[0]))
    a, b = rng.uniform(0, 0.3, len(clouds)), rng.uniform(0, 0.01, len(clouds))
    E = expected_counts(clouds, T, radius, angle_sigma_rad=0.03, range_sigma_m=0.1, align_sigma_m=a,
                        align_rot_sigma_rad=b, p_detect=0.9)
    r = np.linalg.norm(clouds[0], axis=1)
    var_pt = 2.0 * (2.0 * (r * 0.03) ** 2 + 0.1**2) / 3.0
    ref = np.zeros(len(r))
    for i in range(1, len(clouds)):
        ref += 0.9 * chi2.cdf(radius**2 / np.maximum(var_pt + a[i] ** 2 + (r * b[i]) ** 2, 1e-12), df=3)
    assert np.array_equal(E, ref)


RIG = """
[scene]
name = "refine_rig"
seed = 4

[frames]
count = 7
period_s = 0.1

[ego]
waypoints_xy_m = [[0.0, 0.0], [10.0, 0.0]]
speeds_mps = 6.0

[sensors.radar]
position_m = [2.0, 0.0, 0.6]

[sensors.imu]
position_m = [0.0, 0.0, 0.5]

[solver]
max_depth = 2
samples_per_src = 30000
rcs_samples = 10000

[[objects]]
name = "floor"
shape = "plane"
size_m = [40.0, 16.0]
position_m = [15.0, 0.0, 0.0]
material = "concrete"

[[objects]]
name = "wall"
shape = "box"
size_m = [30.0, 1.0, 4.0]
position_m = [15.0, 6.0, 2.0]
material = "metal"

[[objects]]
name = "pole"
shape = "cylinder"
radius_m = 0.2
height_m = 3.0
position_m = [12.0, -3.0, 1.5]
material = "metal"
"""


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    from simtest.pipeline import generate
    from simtest.scenario import load_scene

    d = tmp_path_factory.mktemp("refine")
    (d / "rig.toml").write_text(RIG)
    generate(load_scene(d / "rig.toml"), d / "store", progress=False)
    return d / "store"


def test_refine_command(store, capsys):
    from mmemp.pipeline import PointsDirectory
    from mmemp.refine.cli import main

    assert main(["refine", str(store), "--transforms", "truth", "--rule", "absolute", "--threshold", "1"]) == 0
    out = store / "points" / "ca-cfar_refined"
    marked, kept = PointsDirectory.open(out), PointsDirectory.open(out / "refined")
    doc = json.loads((out / "refine.json").read_text())
    checked = [f for f in doc["frames"] if f["checked"]]
    assert len(checked) == 3  # 7 frames, F = 5
    for f in checked:
        cloud, marks = marked.load(f["index"])
        assert marks is not None and int(marks.sum()) == f["n_spurious"]
        assert len(kept.load(f["index"])[0]) == len(cloud) - f["n_spurious"]
        assert f["d_b_m"] == pytest.approx(max(0.5, 0.5 * 6.0 * 0.4), rel=0.02)
    assert "scores_checked_frames" in doc
    assert main(["refine", str(store), "--frames", "1"]) == 2
    assert "error:" in capsys.readouterr().err


def test_cli_offers_every_rule():
    from mmemp.refine.cli import RULES

    assert set(RULES) == {r.value for r in Rule}


def test_refine_command_doppler_and_learned_rules(store):
    from mmemp.pipeline import PointsDirectory
    from mmemp.refine.cli import main

    for rule in ("doppler", "combined", "learned"):
        out = store / "points" / f"refined_{rule}"
        assert main(["refine", str(store), "--transforms", "truth", "--rule", rule, "-o", str(out)]) == 0
        doc = json.loads((out / "refine.json").read_text())
        assert doc["parameters"]["rule"] == rule
        checked = [f for f in doc["frames"] if f["checked"]]
        for f in checked:
            assert len(PointsDirectory.open(out / "refined").load(f["index"])[0]) == \
                len(PointsDirectory.open(out).load(f["index"])[0]) - f["n_spurious"]
    from mmemp.refine.classifier import GhostClassifier

    assert doc["parameters"]["threshold"] == pytest.approx(GhostClassifier.load().threshold)


def test_training_and_refine_compute_identical_features(store, tmp_path, monkeypatch, capsys):
    """The evidence the classifier is trained on (``python -m mmemp.refine.classifier``) and the one
    ``mmemp refine`` feeds it are the same arrays: the model file carries the configuration."""
    import mmemp.refine.classifier as classifier_module
    from mmemp.refine.classifier import FeatureConfig, collect_training_set, train_classifier
    from mmemp.refine.classifier import main as train_main
    from mmemp.refine.cli import main

    # a configuration unlike the refine defaults: the refine run must take every setting from the model
    cfg = FeatureConfig(frames=4, d0_m=0.7, time_span="sum-of-ages", include_current=False, transforms="truth")
    X, y, g, presets = collect_training_set([store], cfg, ("ca-cfar",), progress=False, keep_noise=True)
    assert len(X) > 50 and y.any() and set(presets) == {store.name}
    path = train_classifier(X, y, g, config=cfg).save(tmp_path / "mine.skops")
    seen = []
    orig = classifier_module.ghost_probability

    def spy(model, Xin):  # what the trees are given
        seen.append(np.array(Xin))
        return orig(model, Xin)

    monkeypatch.setattr(classifier_module, "ghost_probability", spy)
    out = tmp_path / "refined"
    assert main(["refine", str(store), "--classifier", str(path), "-o", str(out)]) == 0
    params = json.loads((out / "refine.json").read_text())["parameters"]
    assert (params["frames"], params["d0_m"], params["time_span"], params["include_current"], params["transforms"]) \
        == (4, 0.7, "sum-of-ages", False, "truth")
    from mmemp.refine.classifier import FEATURES

    cols = [FEATURES.index(f) for f in cfg.features]
    assert len(seen) == 7 - 4 + 1  # one prediction per checked frame
    assert np.array_equal(np.concatenate(seen), X[:, cols])
    # the training command's own run gives a model with the same record
    capsys.readouterr()
    assert train_main([str(store), "--points", "ca-cfar", "--transforms", "truth", "--features", "all",
                       "-o", str(tmp_path / "all.skops")]) == 0
    from mmemp.refine.classifier import GhostClassifier

    full = GhostClassifier.load(tmp_path / "all.skops")
    assert full.config.features == FEATURES and full.info["feature_set"] == "all"
    assert full.info["threshold_method"] == "training-points" and full.info["stores"] == [store.name]


def test_refine_refuses_settings_that_contradict_the_classifier(store, tmp_path, capsys):
    from mmemp.refine.cli import main

    # the shipped classifier was trained without the current frame's own neighbours, on F = 5
    for k, (flags, word) in enumerate(((["--no-previous-only"], "--no-previous-only"), (["--window", "4"], "--window"),
                                       (["--objects", "oracle"], "--objects"))):
        capsys.readouterr()
        assert main(["refine", str(store), "--transforms", "truth", "-o", str(tmp_path / f"out{k}"), *flags]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and word in err[0] and "retrain" in err[0]
    assert main(["refine", str(store), "--rule", "absolute", "--classifier", "x.skops",
                 "-o", str(tmp_path / "abs")]) == 2
    assert "goes with --rule learned" in capsys.readouterr().err


def test_odometry_command(store):
    from mmemp.odometry.inertial import DEFAULT_WEIGHTS
    from mmemp.refine.cli import main

    if not DEFAULT_WEIGHTS.exists():
        pytest.skip("no shipped inertial weights")
    assert main(["odometry", str(store), "--transforms", "icp", "-o", str(store / "odo")]) == 0
    doc = json.loads((store / "odo" / "odometry.json").read_text())
    assert doc["ate_pseudo_gt"]["rmse_m"] < 0.02
    with np.load(store / "odo" / "trajectories.npz") as z:
        assert z["T_world_radar_radar_only"].shape == (7, 4, 4)


def test_ablation_command_runs_each_generator_with_and_without_refinement(store, tmp_path, capsys):
    from mmemp.cli import main as mmemp_main
    from mmemp.models.infer import DEFAULT_MODEL

    out = tmp_path / "ablation"
    assert mmemp_main(["ablation", str(store), "--model", f"a={DEFAULT_MODEL}", f"b={DEFAULT_MODEL}",
                       "--transforms", "truth", "-o", str(out), "-q"]) == 0
    doc = json.loads((out / "ablation.json").read_text())
    rows = doc["rows"]
    assert [(r["model"], r["refinement"]) for r in rows] == [("a", False), ("a", True), ("b", False), ("b", True)]
    for plain, refined in (rows[:2], rows[2:]):
        assert refined["points_per_frame"] <= plain["points_per_frame"]  # refinement only removes points
        assert refined["marks"]["n_marked"] >= 0
    assert rows[0]["rpcdl_pct"] == rows[2]["rpcdl_pct"]  # the same model twice gives the same figures
    text = (out / "ablation.md").read_text()
    assert "| a | none |" in text and "Table I" in text and (out / "ablation.png").exists()
    assert mmemp_main(["ablation", str(store), "--model", "nocheckpoint", "-o", str(tmp_path / "other")]) == 2
    assert "expected NAME=CHECKPOINT" in capsys.readouterr().err
    # the written report is not replaced unasked
    assert mmemp_main(["ablation", str(store), "--model", f"a={DEFAULT_MODEL}", "-o", str(out), "-q"]) == 2
    assert "--force" in capsys.readouterr().err


def test_regress_gate_passes_on_itself_fails_on_a_worse_cloud_and_refuses_other_truth(store, tmp_path, capsys):
    from mmemp.cli import main as mmemp_main
    from mmemp.regress import compare_to_baseline

    good, bad = tmp_path / "os", tmp_path / "os_1db"
    assert mmemp_main(["baseline", str(store), "--method", "os-cfar", "-o", str(good), "-q"]) == 0
    assert mmemp_main(["baseline", str(store), "--method", "os-cfar", "--threshold-db", "1", "-o", str(bad),
                       "-q"]) == 0
    base = tmp_path / "ci" / "baseline.json"
    assert mmemp_main(["regress", str(store), "--points", str(good), "--baseline", str(base), "--update", "-q"]) == 0
    capsys.readouterr()
    assert mmemp_main(["regress", str(store), "--points", str(good), "--baseline", str(base), "-q"]) == 0
    assert "no regression" in capsys.readouterr().out
    # a 1 dB threshold floods the cloud with noise: clutter and distances regress
    assert mmemp_main(["regress", str(store), "--points", str(bad), "--baseline", str(base), "-q"]) == 1
    captured = capsys.readouterr()
    assert "clutter_per_frame" in captured.err and captured.out == ""  # -q: the verdict on stderr, no table
    assert mmemp_main(["regress", str(store), "--points", str(bad), "--baseline", str(base)]) == 1
    assert "REGRESSED" in capsys.readouterr().out
    # another ground truth (digest and fingerprint both off) is refused, not compared
    doc = json.loads(base.read_text())
    doc["truth_digest"] = "0" * 64
    doc["fingerprint"]["per_frame"][0]["path_power_w"] *= 1.01
    base.write_text(json.dumps(doc))
    assert mmemp_main(["regress", str(store), "--points", str(good), "--baseline", str(base), "-q"]) == 2
    assert "recorded on another sequence" in capsys.readouterr().err
    # directions: higher RPCDL is better, larger Chamfer worse; tolerances are allowed slack
    rows = {r["figure"]: r for r in compare_to_baseline({"rpcdl_pct": 49.8, "chamfer_m": 1.5},
                                                        {"rpcdl_pct": 50.0, "chamfer_m": 1.0})}
    assert not rows["rpcdl_pct"]["regressed"] and rows["chamfer_m"]["regressed"]
    assert not compare_to_baseline({"chamfer_m": 0.5}, {"chamfer_m": 1.0})[0]["regressed"]


def test_refinement_report_runs_end_to_end(store, tmp_path):
    """The report trains its classifiers on the split's train drive, picks their thresholds on the validation
    drive and scores the test drive at those fixed operating points."""
    from mmemp.studies import run_study
    from simtest.pipeline import generate
    from simtest.scenario import load_scene

    data = tmp_path / "data"
    data.mkdir()
    (data / "test_drive").symlink_to(store)
    drives = [("train_drive", "train", 5), ("val_drive", "validation", 6)]
    for name, _, seed in drives:
        scene = tmp_path / f"{name}.toml"
        scene.write_text(RIG.replace("seed = 4", f"seed = {seed}").replace("count = 7", "count = 6"))
        generate(load_scene(scene), data / name, progress=False)
    (tmp_path / "test_drive.toml").write_text(RIG)
    split = tmp_path / "split.toml"
    rows = [("test_drive", "test", 4)] + drives
    split.write_text('[split]\nname = "t"\ndescription = "test"\n' + "".join(
        f'[[sequence]]\nname = "{n}"\nsplit = "{p}"\nuses = ["refine"]\nscene = "{n}.toml"\n' for n, p, _ in rows))
    out = tmp_path / "report"
    out.mkdir()
    (out / "study.toml").write_text(f'study = "refine"\nseeds = [0, 1]\nsplit = "{split}"\n[refine]\nnees_runs = 1\n')
    # the stores exist, so the data step keeps them; the classifiers go to DATA/models
    run_study(out / "study.toml", data_dir=data)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["protocol"]["train"] == ["train_drive"] and summary["protocol"]["test"] == ["test_drive"]
    sec = summary["sequences"]["test_drive"]
    # the EKF pseudo ground truth (VI poses + IMU) is within centimetres of the exact transforms
    assert sec["ego_motion"]["pseudo_gt_ekf"]["trans_cm_median"] < 5.0
    fixed = sec["ghosts_flow_transforms"]["fixed"]
    assert {"published_adaptive_p5", "learned_position-free", "learned_all"} <= set(fixed)
    learned = fixed["learned_position-free"]
    assert learned["n_seeds"] == 2 and [r["seed"] for r in learned["per_seed"]] == [0, 1]
    # each model's threshold is its validation threshold, recorded in the model
    val = summary["validation_thresholds"]["position-free"]
    assert [r["threshold"] for r in val] == pytest.approx([r["threshold"] for r in learned["per_seed"]], abs=1e-4)
    assert {"learned", "doppler", "adaptive/expected"} <= set(sec["ghosts_flow_transforms"]["oracle_at_5pct_real_lost"])
    assert (data / "models" / "ghost_position-free_s1.skops").exists()
    text = (out / "README.md").read_text()
    assert text.startswith("# ") and text.splitlines()[2] == "## Protocol" and "oracle" in text  # protocol first
    assert "test_drive" in text and str(tmp_path) not in text  # no absolute or temporary path in the page
    for png in ("ghost_pr_curves.png", "odometry_trajectories.png", "ekf_nees.png"):
        assert (out / png).stat().st_size > 1000


def test_classifier_training_takes_a_campaign_index(store, tmp_path, monkeypatch):
    """``python -m mmemp.refine.classifier --index DIR/index.json`` trains on the index's train stores and, without
    --validation, picks its threshold on the index's validation stores; a split with no store is one error."""
    import shutil

    import mmemp.refine.classifier as classifier_module
    from mmemp.errors import MmempError
    from mmemp.refine.classifier import main as train_main

    camp = tmp_path / "camp"
    camp.mkdir()
    for name in ("a", "b", "c"):  # copies: a training and a validation store must be different directories
        shutil.copytree(store, camp / name, symlinks=True)
    rows = [{"name": "a", "split": "train", "store": "a", "status": "done"},
            {"name": "b", "split": "validation", "store": "b", "status": "done"},
            {"name": "c", "split": "train", "store": "c", "status": "failed"}]
    (camp / "index.json").write_text(json.dumps({"format": "simtest-campaign-index", "sequences": rows}))
    seen = []
    real = classifier_module.collect_training_set

    def spy(stores, *args, **kwargs):
        seen.append([Path(s).name for s in stores])
        return real(stores, *args, **kwargs)

    monkeypatch.setattr(classifier_module, "collect_training_set", spy)
    out = tmp_path / "clf.skops"
    assert train_main(["--index", str(camp / "index.json"), "--transforms", "truth", "--points", "ca-cfar",
                       "-o", str(out)]) == 0
    assert seen == [["a"], ["b"]]  # the failed row is left out; validation from the index
    info = classifier_module.GhostClassifier.load(out).info
    assert info["stores"] == ["a"] and info["validation_stores"] == ["b"]
    assert info["threshold_method"] == "validation-pooled"
    with pytest.raises(MmempError, match="no finished store in split 'test'"):
        train_main(["--index", str(camp / "index.json"), "--split", "test", "-o", str(out)])
