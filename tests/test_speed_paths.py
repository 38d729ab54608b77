"""Fast paths of the method against their reference paths: the same numbers, on random and on
simulated inputs."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

# -- the ghost classifier's tree tables against scikit-learn's own predictions --------------------


def _refine_scene(rng: np.random.Generator, F: int = 5, n: int = 600, v_mps: float = 8.0, dt_s: float = 0.1):
    """F frames of n static points seen from a radar moving along x, a fifth of them ghosts with random radial
    velocities: (clouds oldest first, T_rel [F-1, 4, 4], times [F])."""
    from mmemp.odometry.lie import make_T

    world = rng.uniform(-1, 1, (n, 3)) * [25, 20, 3] + [25, 0, 0]
    clouds = []
    for i in range(F):
        x = world + [v_mps * dt_s * i, 0, 0] + rng.normal(0, 0.05, world.shape)
        ghost = rng.random(n) < 0.2
        x[ghost] = rng.uniform(-1, 1, (int(ghost.sum()), 3)) * [25, 20, 3] + [25, 0, 0]
        vr = x / np.linalg.norm(x, axis=1, keepdims=True) @ [v_mps, 0.0, 0.0] + rng.normal(0, 0.1, n)
        vr[ghost] = rng.uniform(-10, 10, int(ghost.sum()))
        clouds.append(SimpleNamespace(xyz_m=x, radial_velocity_mps=vr, snr_db=rng.uniform(5, 30, n)))
    T_rel = np.stack([make_T(np.eye(3), [-v_mps * dt_s, 0, 0]) for _ in range(F - 1)])
    return clouds[::-1], T_rel, np.arange(F) * dt_s


def _sklearn_proba(model, X):
    from mmemp.refine.stability import one_thread

    with one_thread():
        return model.predict_proba(X)[:, 1]


def _hostile_rows(model, rng: np.random.Generator, n: int) -> np.ndarray:
    """[n, F] float64 values on the bin edges, just beside them, NaN and +-inf, feature by feature."""
    cols = []
    for thr in model._bin_mapper.bin_thresholds_:
        pool = np.concatenate([thr, np.nextafter(thr, np.inf), np.nextafter(thr, -np.inf), [np.nan, np.inf, -np.inf]])
        cols.append(rng.choice(pool, n))
    return np.stack(cols, axis=1)


def test_shipped_classifier_fast_path_equals_predict_proba_on_simulated_and_random_features():
    from mmemp.refine.classifier import FEATURES, BinnedForest, GhostClassifier, bin_features
    from mmemp.refine.evaluate import refine_frame

    clf = GhostClassifier.load()
    cfg = clf.config.refine_config(threshold=clf.threshold)
    rng = np.random.default_rng(3)
    clouds, T_rel, t_s = _refine_scene(rng, clf.config.frames)
    out = refine_frame(SimpleNamespace(time_s=t_s), clouds, T_rel, clf.config.frames - 1, cfg, None, clf)
    feats = out["features"]
    cols = [FEATURES.index(f) for f in clf.config.features]
    ref = _sklearn_proba(clf.model, np.asarray(feats, np.float32)[:, cols])
    assert np.array_equal(clf.predict(feats), ref)  # the same bits
    # the marks of the rule follow from these probabilities: some points of each kind
    assert 0 < int((ref > clf.threshold).sum()) < len(ref)

    # random rows over the features' spread, and rows on and beside every bin edge, NaN, infinities
    lo, hi = np.nanmin(feats, axis=0), np.nanmax(feats, axis=0)
    Xr = rng.uniform(lo - 1, hi + 1, (3000, len(FEATURES))).astype(np.float32)
    assert np.array_equal(clf.predict(Xr), _sklearn_proba(clf.model, Xr[:, cols]))
    Xh = _hostile_rows(clf.model, rng, 4000)
    binner = clf.model._bin_mapper
    assert np.array_equal(bin_features(binner, Xh), binner.transform(Xh))
    from mmemp.refine.classifier import ghost_probability

    assert np.array_equal(ghost_probability(clf.model, Xh), _sklearn_proba(clf.model, Xh))
    # the tables' exit leaves are those of scikit-learn's own walk, tree by tree
    forest = BinnedForest.of(clf.model)
    leaves = forest.leaves(bin_features(binner, Xh))
    trees = [p for it in clf.model._predictors for p in it]
    for t in (0, len(trees) // 2, len(trees) - 1):
        vals = trees[t].predict_binned(binner.transform(Xh), binner.missing_values_bin_idx_, 1)
        assert np.array_equal(forest.values[t][leaves[t]], vals)


@pytest.mark.parametrize("leaves, classes", [(31, 2), (50, 2), (8, 3)])
def test_tree_tables_equal_sklearn_with_missing_values_wide_trees_and_classes(leaves, classes):
    """Trees trained with missing values (both missing directions occur), 50-leaf trees (64-bit masks) and
    three classes (three trees an iteration)."""
    from sklearn.ensemble import HistGradientBoostingClassifier

    from mmemp.refine.classifier import BinnedForest, bin_features, ghost_probability
    from mmemp.refine.stability import one_thread

    rng = np.random.default_rng(leaves + classes)
    X = rng.normal(size=(3000, 6))
    y = (X[:, 0] + X[:, 1] * X[:, 2] > 0.3).astype(int) + (classes == 3) * (X[:, 3] > 0.8)
    X[rng.random(X.shape) < 0.1] = np.nan
    X[:, 4] = np.round(X[:, 4])  # a feature with few distinct values: fewer bins than the others
    with one_thread():
        model = HistGradientBoostingClassifier(max_iter=40, max_leaf_nodes=leaves, random_state=0).fit(X, y)
    trees = [p for it in model._predictors for p in it]
    goes_left = np.concatenate([p.nodes["missing_go_to_left"][~p.nodes["is_leaf"].astype(bool)] for p in trees])
    assert goes_left.any() and not goes_left.all()
    assert max(int(p.nodes["is_leaf"].sum()) for p in trees) == leaves
    forest = BinnedForest.of(model)
    assert forest is not None and forest.masks.dtype == (np.uint32 if leaves <= 32 else np.uint64)
    Xt = np.concatenate([rng.normal(size=(2000, 6)) * 2, _hostile_rows(model, rng, 2000)])
    with one_thread():
        raw_ref = model._raw_predict(Xt)
    raw = forest.raw(bin_features(model._bin_mapper, Xt))
    assert np.array_equal(raw, raw_ref)
    if classes == 2:
        assert np.array_equal(ghost_probability(model, Xt), _sklearn_proba(model, Xt))


# -- the generator's coherence feature: pair sums against einsum ----------------------------------


def _einsum_pair_sums(cube, i, j):
    return (np.einsum("prd,prd->rd", cube[i], cube[j].conj()),
            np.einsum("prd,prd->rd", np.abs(cube[i]), np.abs(cube[j])))


def _targets_cube(preset, rng: np.random.Generator, shape=(64, 32), n_targets=20, dtype=np.complex64):
    """[C, R, D] unit complex noise plus point targets in random directions (the preset's steering vectors)."""
    C = preset.n_virtual
    cube = (rng.standard_normal((C, *shape)) + 1j * rng.standard_normal((C, *shape))) / np.sqrt(2)
    for _ in range(n_targets):
        u = rng.normal(size=3) * [0.2, 1, 0.3] + [1, 0, 0]
        u /= np.linalg.norm(u)
        steer = np.exp(-2j * np.pi * preset.virtual_positions_m @ u / preset.wavelength_m)
        cube[:, rng.integers(shape[0]), rng.integers(shape[1])] += rng.uniform(3, 300) * steer
    return cube.astype(dtype)


@pytest.mark.parametrize("preset_name", ["default", "awr2243_cascade"])
def test_pair_sums_equal_einsum_bit_for_bit(preset_name):
    from mmemp.data import FeatureSet, coherence_pairs, frame_features, pair_sums
    from simtest.radar.presets import load_preset

    preset = load_preset(preset_name)
    i, j = coherence_pairs(preset)
    rng = np.random.default_rng(7)
    for dtype in (np.complex64, np.complex128):
        cube = _targets_cube(preset, rng, dtype=dtype)
        cube[:, 3] = 0  # a silent range bin: zero products, zero norms
        cross, norm = pair_sums(cube, i, j)
        ref_cross, ref_norm = _einsum_pair_sums(cube, i, j)
        assert cross.dtype == ref_cross.dtype and norm.dtype == ref_norm.dtype
        assert np.array_equal(cross, ref_cross) and np.array_equal(norm, ref_norm)
    # a subset of the channels in pairs (the others unread), repeated and unordered pairs
    sub_i, sub_j = np.array([5, 2, 2, 9]), np.array([6, 3, 7, 1])
    assert all(np.array_equal(a, b) for a, b in zip(pair_sums(cube, sub_i, sub_j),
                                                    _einsum_pair_sums(cube, sub_i, sub_j)))
    # the feature itself: a point target stays coherent, noise does not
    cube = _targets_cube(preset, rng, n_targets=0)
    u = np.array([0.9, 0.3, 0.1]) / np.linalg.norm([0.9, 0.3, 0.1])
    cube[:, 10, 5] += 30 * np.exp(-2j * np.pi * preset.virtual_positions_m @ u / preset.wavelength_m)
    rdm_db = 10 * np.log10(np.einsum("crd,crd->rd", cube, cube.conj()).real)
    x = frame_features(rdm_db, preset, FeatureSet.CUBE, cube)
    assert x[1, 10, 5] > 0.99 and np.median(x[1]) < 0.6


def test_pair_sums_equal_einsum_on_a_simulated_frame(tiny_radar_store):
    from mmemp.data import coherence_pairs, pair_sums
    from simtest.store import open_sequence

    reader = open_sequence(tiny_radar_store)
    cube = reader.rd_cube(reader.complete_frames()[0])
    i, j = coherence_pairs(reader.preset)
    cross, norm = pair_sums(cube, i, j)
    ref_cross, ref_norm = _einsum_pair_sums(cube, i, j)
    assert np.array_equal(cross, ref_cross) and np.array_equal(norm, ref_norm)
    assert np.abs(cross).max() > 0


# -- OS-CFAR: the mask decided on the cells that can be detections ---------------------------------


def _os_reference(power, guard, train, rank, factor):
    """The full-map order statistic (every cell's partition) and its mask."""
    from mmemp.baselines.cfar import CfarWindow, _os_noise

    noise = _os_noise(power, CfarWindow(guard, train), rank).astype(np.float64)
    return noise, power > factor * noise


def _os_maps(rng: np.random.Generator):
    """Maps that stress the lower bound: Gamma(12) noise with targets, a 40 dB range slope, ties,
    zeros, NaN and infinities, a float64 map."""
    n_r, n_d = 96, 32
    noise = rng.gamma(12.0, size=(n_r, n_d)).astype(np.float32)
    targets = noise.copy()
    targets[rng.integers(0, n_r, 30), rng.integers(0, n_d, 30)] *= rng.uniform(2, 1000, 30).astype(np.float32)
    slope = (noise * np.logspace(4, 0, n_r)[:, None]).astype(np.float32)
    ties = rng.integers(0, 4, (n_r, n_d)).astype(np.float32)
    hostile = targets.copy()
    hostile[rng.random(hostile.shape) < 0.01] = np.nan
    hostile[rng.random(hostile.shape) < 0.01] = np.inf
    hostile[:, 5] = 0.0
    return {"targets": targets, "slope": slope, "ties": ties, "hostile": hostile,
            "float64": rng.exponential(size=(n_r, n_d)) * (1 + 50 * (rng.random((n_r, n_d)) < 0.02))}


@pytest.mark.parametrize("guard, train", [((2, 2), (8, 4)), ((1, 1), (3, 2)), ((0, 1), (2, 0))])
def test_os_cfar_mask_equals_the_full_order_statistic(guard, train):
    from mmemp.baselines.cfar import CfarKind, CfarWindow, run_cfar

    rng = np.random.default_rng(sum(guard) * 10 + sum(train))
    n = CfarWindow(guard, train).n_train
    for name, power in _os_maps(rng).items():
        for rank in sorted({1, max(1, n // 2), int(round(0.75 * n)), n}):
            # (the Gamma(12) factor's integral is solved for the default rank only)
            pfa = [{"pfa": 1e-3, "n_channels": 12}] if rank == int(round(0.75 * n)) else []
            for kw in [*pfa, {"threshold_db": 1.5}]:
                res = run_cfar(power, CfarKind.OS, guard, train, rank=rank, **kw)
                noise, mask = _os_reference(power, guard, train, rank, res.factor)
                assert np.array_equal(res.mask, mask), (name, rank, kw)
                assert np.array_equal(res.noise, noise, equal_nan=True), (name, rank)
                assert np.array_equal(res.threshold, res.factor * noise, equal_nan=True)


def test_os_cfar_mask_equals_the_full_order_statistic_on_a_simulated_frame(tiny_radar_store):
    from mmemp.baselines.cfar import CfarKind, run_cfar
    from simtest.store import open_sequence

    reader = open_sequence(tiny_radar_store)
    for i in reader.complete_frames():
        power = 10.0 ** (reader.rdm_db(i).astype(np.float64) / 10.0)
        res = run_cfar(power, CfarKind.OS, pfa=1e-4, n_channels=reader.preset.n_virtual)
        noise, mask = _os_reference(power, (2, 2), (8, 4), res.rank, res.factor)
        assert mask.any() and np.array_equal(res.mask, mask)
        assert np.array_equal(res.noise, noise)
