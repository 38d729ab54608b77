"""The localisation study: its controls remove what they say, its non-learned estimators recover a known
drive, its paired tests see a known difference, and its page carries the protocol and no machine paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mmemp.pointcloud import PointCloud
from mmemp.refine.sequence import SequenceData
from mmemp.studies import localisation as L


def _yaw(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _drive(K: int = 12, dt: float = 0.1, speed: float = 6.0, yaw_rate: float = 0.05, seed: int = 0):
    """A radar driving through a field of static scatterers: exact poses, clouds of the scatterers in view
    with their exact radial velocities (positive approaching: u . v_radar for a static point)."""
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-5, 40, 400), rng.uniform(-15, 15, 400), rng.uniform(-0.5, 2.5, 400)])
    T = np.zeros((K, 4, 4))
    x = np.zeros(3)
    for k in range(K):
        T[k] = np.eye(4)
        T[k, :3, :3] = _yaw(yaw_rate * k * dt)
        T[k, :3, 3] = x
        x = x + T[k, :3, :3] @ np.array([speed * dt, 0.0, 0.0])
    v_radar = np.array([speed, 0.0, 0.0])  # radar frame
    clouds = []
    for k in range(K):
        p = (pts - T[k, :3, 3]) @ T[k, :3, :3]
        p = p[(p[:, 0] > 1.0) & (np.linalg.norm(p, axis=1) < 35.0)]
        r = np.linalg.norm(p, axis=1)
        u = p / r[:, None]
        c = PointCloud.from_spherical(r, np.arctan2(p[:, 1], p[:, 0]), np.arcsin(p[:, 2] / r), u @ v_radar,
                                      rng.uniform(5, 30, len(p)))
        n = len(c)
        ghost = rng.random(n) < 0.25
        noise = ~ghost & (rng.random(n) < 0.05)
        clouds.append(c.with_labels(ghost, ghost.astype(float), np.zeros(n, np.int64), noise))
    seq = SequenceData(root=Path("."), frames=list(range(K)), time_s=np.arange(K) * dt, clouds=clouds,
                       T_world_radar=T, T_ego_radar=np.eye(4), T_ego_imu=np.eye(4), T_ego_vio=np.eye(4),
                       points_dir=Path("."))
    return seq


def test_non_learned_estimators_recover_a_known_drive():
    from mmemp.odometry.lie import se3_error
    from mmemp.odometry.metrics import ate, chain
    from mmemp.refine.evaluate import frame_transforms

    seq = _drive()
    T_true = frame_transforms(seq, "truth")
    T_dop = L.transforms(seq, seq.clouds, "doppler", None)
    et, _ = se3_error(T_dop, T_true)
    # the Doppler prior has the translation but no rotation: 6 m/s x 0.1 s, off by the yaw only
    assert np.median(et) < 0.01
    T_icp = L.transforms(seq, seq.clouds, "icp_prior", None)
    et, er = se3_error(T_icp, T_true)
    assert np.max(et) < 0.01 and np.degrees(np.max(er)) < 0.05
    a = ate(chain(T_icp, seq.T_world_radar[0]), seq.T_world_radar, seq.time_s)
    assert a["rmse_m"] < 0.02
    with pytest.raises(ValueError, match="unknown estimator"):
        L.transforms(seq, seq.clouds, "kabsch-oracle", None)


def test_controls_remove_what_they_say():
    seq = _drive()
    rng = np.random.default_rng(3)
    first = 4
    marks = [np.zeros(len(c), bool) if k < first else rng.random(len(c)) < 0.2 for k, c in enumerate(seq.clouds)]
    truth = [PointCloud.concatenate([c, c]).select(np.arange(2 * len(c))) for c in seq.clouds]  # denser
    v = L.variant_clouds(seq, marks, truth, (0, 1), first)
    for k, (c, m) in enumerate(zip(seq.clouds, marks)):
        g, real = np.asarray(c.is_ghost), np.asarray(c.is_real)
        assert len(v["refined"][k]) == len(c) - m.sum()
        for s in (0, 1):  # matched removal: the same count, other points
            assert len(v[f"random_matched@{s}"][k]) == len(v["refined"][k])
            assert len(v[f"truth_matched@{s}"][k]) == len(c)
        # oracle: every ghost out from the first checked frame on, every real and noise point kept
        o = v["oracle_ghosts"][k]
        if k >= first:
            assert len(o) == len(c) - g.sum() and not np.asarray(o.is_ghost).any()
        else:
            assert len(o) == len(c)
        # ghosts alone, and as many real points removed as there are ghosts (every ghost kept)
        if k >= first:
            assert len(v["ghosts_only"][k]) == g.sum() and np.asarray(v["ghosts_only"][k].is_ghost).all()
            rr = v["real_removed_matched@0"][k]
            assert len(rr) == len(c) - min(g.sum(), real.sum()) and np.asarray(rr.is_ghost).sum() == g.sum()
        # put back: the marked ghosts removed, every real point there
        pb = v["refined_put_back"][k]
        assert len(pb) == len(c) - (m & g).sum() and np.asarray(pb.is_real).sum() == real.sum()
    a = v["random_matched@0"][first].xyz_m
    b = v["random_matched@1"][first].xyz_m
    assert not (a.shape == b.shape and np.allclose(a, b))  # seeds give other draws
    # Doppler noise: positions unchanged, velocities scattered by about the raw clouds' own scatter
    sigma = L.doppler_scatter_mps(seq.clouds)
    n0, n1 = v["truth_matched@0"], v["truth_matched_noisy@0"]
    assert np.allclose(n0[5].xyz_m, n1[5].xyz_m)
    d = np.concatenate([x.radial_velocity_mps - y.radial_velocity_mps for x, y in zip(n1, n0)])
    assert np.std(d) == pytest.approx(sigma, rel=0.2) if sigma > 0 else np.allclose(d, 0)


def _fake_drives(n: int = 8) -> dict:
    rng = np.random.default_rng(0)
    drives = {}
    for i in range(n):
        base = rng.uniform(0.2, 1.5)
        ate = {"raw": base, "refined": base + 0.1 + 0.01 * i, "oracle_ghosts": base + 0.05, "refined_put_back": base,
               "truth": base + 0.8}
        variants = {}
        for v in L.VARIANTS:
            keys = [f"{v}@{s}" for s in (0, 1, 2)] if v in L.SEEDED else [v]
            for k in keys:
                a = ate.get(v, base)
                rec = {e: {"ate_rmse_m": a, "alignment": "se3", "frame_trans_cm": list(100 * a / 10 + np.arange(5)),
                           "frame_rot_deg": [0.1] * 5} for e in L.ESTIMATORS}
                rec["input"] = {"points_median": 250.0, "kept_median": 250.0, "range_m_median": 15.0,
                                "snr_db_median": 15.0, "doppler_residual_mps_median": 0.3, "ks_range_m": 0.0,
                                "ks_snr_db": 0.0, "ks_doppler_residual_mps": 0.0}
                variants[k] = rec
        drives[f"d{i}"] = {"frames": 6, "first_checked": 4, "variants": variants, "unseen": i == 7,
                           "refinement": {"points": 100, "marked": 20, "marked_ghost": 15, "marked_real": 5,
                                          "ghosts": 25, "real": 70}}
    return drives


def test_paired_tests_see_a_known_difference():
    S = L.summarise(_fake_drives(), (0, 1, 2))
    r = S["table"]["refined"]["flow"]
    assert r["vs_raw_drives"]["p"] < 0.01 and r["vs_raw_drives"]["worse_in"] == 8
    assert r["vs_raw_drives"]["median_diff"] == pytest.approx(0.135, abs=0.01)
    assert S["table"]["refined_put_back"]["flow"]["vs_raw_drives"]["p"] is None  # identical: no test
    assert S["table"]["random_matched"]["flow"]["ate_median_m_seeds"]["std"] == 0.0
    assert S["tests"]["truth_vs_truth_matched"]["flow"]["drives"]["median_diff"] == pytest.approx(0.8)


def test_page_has_the_protocol_and_no_machine_paths(tmp_path):
    from mmemp.studies.recipe import PROJECT_ROOT, load_recipe

    drives = _fake_drives()
    report = tmp_path / "loc"
    report.mkdir()
    (report / "study.toml").write_text((PROJECT_ROOT / "reports/localisation/study.toml").read_text())
    recipe = load_recipe(report / "study.toml", data_dir=tmp_path / "data")
    results = {"protocol": {"split": "frozen-1", "test": list(drives), "unseen": ["d7"], "points": "ca-cfar",
                            "seeds": [0, 1, 2], "flow_model": None, "classifier": {}, "classifier_threshold": 0.55,
                            "first_checked_frame": 4},
               "drives": drives, "summary": L.summarise(drives, (0, 1, 2))}
    L.write(results, recipe)
    text = (report / "README.md").read_text()
    assert text.startswith("# Localisation") and "## Protocol" in text.split("## ATE")[0]
    assert str(tmp_path) not in text and "/tmp" not in text and "/work" not in text
    assert (report / "ate_by_variant.png").stat().st_size > 10_000 and (report / "summary.json").exists()


def test_missing_stores_are_one_error_naming_the_recipe(tmp_path):
    from mmemp.errors import MmempError
    from mmemp.studies.recipe import PROJECT_ROOT, load_recipe

    (tmp_path / "loc").mkdir()
    (tmp_path / "loc" / "study.toml").write_text((PROJECT_ROOT / "reports/localisation/study.toml").read_text())
    recipe = load_recipe(tmp_path / "loc" / "study.toml", data_dir=tmp_path / "empty")
    with pytest.raises(MmempError, match=r"study.toml: \[stores\] no store for"):
        L.run(recipe)
