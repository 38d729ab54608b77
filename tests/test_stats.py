"""mmemp.stats: the drive-level verdict, its vocabulary, and the tests of the tests (type-I error and power)."""

import math

import numpy as np
import pytest

from mmemp import stats
from mmemp.errors import MmempError


def _table(y: np.ndarray, methods=("A", "B")):
    """Long table of ``y[method, seed, drive, frame]``."""
    m, s, d, f = np.meshgrid(*(np.arange(k) for k in y.shape), indexing="ij")
    return stats.long_table([f"d{x}" for x in d.ravel()], f.ravel(), s.ravel(), [methods[x] for x in m.ravel()],
                            v=y.ravel())


def test_holm_matches_the_step_down_by_hand():
    adj = stats.holm([0.01, 0.04, None, 0.03, 0.5])
    # sorted 0.01, 0.03, 0.04, 0.5 of m = 4: 0.04, max(0.04, 0.09), max(0.09, 0.08), max(0.09, 0.5)
    assert adj[2] is None
    assert np.allclose([adj[0], adj[3], adj[1], adj[4]], [0.04, 0.09, 0.09, 0.5])


def test_signflip_is_exact_and_its_floor_is_two_over_two_to_the_n():
    d = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert stats.signflip_p(d) == pytest.approx(2 / 32)
    assert stats.min_p_signflip(5) == pytest.approx(2 / 32)
    # one negative drive of the smallest size: 4 of 64 sign vectors are as extreme
    assert stats.signflip_p(np.array([-1.0, 2, 3, 4, 5, 6])) == pytest.approx(4 / 64)
    assert stats.signflip_p(np.zeros(4)) == 1.0


def test_verdict_vocabulary():
    assert stats.verdict(0.001, [1, 2], n_drives=8) == "holds"
    assert stats.verdict(0.001, [-2, -1], n_drives=8) == "reversed"
    assert stats.verdict(0.001, [-2, -1], n_drives=8, higher_is_better=False) == "holds"
    assert stats.verdict(0.001, [-1, 2], n_drives=8, mde=1.234) == "no difference shown (MDE 1.23)"
    assert stats.verdict(0.2, [1, 2], n_drives=8, mde=0.5) == "no difference shown (MDE 0.5)"
    assert stats.verdict(1e-9, [1, 2], n_drives=5) == "underpowered (5 drives)"
    assert stats.verdict(1e-9, [1, 2], n_drives=1) == "underpowered (1 drives)"
    # 8 drives reach 2/256 alone, but not with 7 comparisons in the table (Holm's factor 7)
    assert stats.verdict(1e-9, [1, 2], n_drives=8, family=7) == "underpowered (8 drives)"
    for v in ("holds", "reversed", "no difference shown (MDE 1)", "underpowered (3 drives)"):
        assert stats.verdict_kind(v) in stats.VERDICTS
    with pytest.raises(ValueError):
        stats.verdict_kind("no significant difference")


def test_table_roundtrip_and_drive_means(tmp_path):
    y = np.arange(2 * 2 * 3 * 4, dtype=float).reshape(2, 2, 3, 4)
    y[0, 0, 0, 0] = np.nan  # an undefined frame is left out of its drive's mean
    t = _table(y)
    back = stats.read_table(stats.write_table(t, tmp_path / "m.parquet"))
    assert back.schema == t.schema and back.select(list(stats.COLUMNS)).equals(t.select(list(stats.COLUMNS)))
    assert np.array_equal(back["v"].to_numpy(), t["v"].to_numpy(), equal_nan=True)
    drives, seeds, m, n = stats.drive_matrix(back, "A", "v")
    assert drives == ["d0", "d1", "d2"] and seeds == [0, 1] and n == 23
    assert m[0, 0] == pytest.approx(np.nanmean(y[0, 0, 0])) and m[1, 2] == pytest.approx(y[0, 1, 2].mean())
    with pytest.raises(MmempError, match="no column 'x'"):
        stats.drive_matrix(t, "A", "x")
    with pytest.raises(MmempError, match="no metric table"):
        stats.read_table(tmp_path / "missing.parquet")


def test_estimate_and_compare_are_seeded_and_carry_the_design():
    rng = np.random.default_rng(0)
    y = stats.StudyShape(drives=8, frames=10, effect=5.0, sd_seed=0.5).frames_of(rng)
    t = _table(y)
    e1, e2 = stats.estimate(t, "A", "v", rng=3), stats.estimate(t, "A", "v", rng=3)
    assert e1 == e2 and e1["ci"][0] < e1["mean"] < e1["ci"][1]
    assert (e1["n_drives"], e1["n_seeds"], e1["n_frames"]) == (8, 3, 240)
    (r,) = stats.judge(t, [stats.Claim("A", "B", "v", name="A beats B")])
    assert r["claim"] == "A beats B" and r["n_drives"] == 8 and r["n_seeds"] == {"A": 3, "B": 3}
    assert r["p"] == max(r["p_signflip"], r["p_t"]) and r["p_holm"] == r["p"]
    assert r["delta"] == pytest.approx(np.mean(y[0]) - np.mean(y[1]))
    assert r["verdict"] == "holds"
    (rev,) = stats.judge(t, [stats.Claim("B", "A", "v")])
    assert rev["verdict"] == "reversed"
    with pytest.raises(MmempError, match="itself"):
        stats.compare(t, "A", "A", "v")


def test_a_deterministic_method_adds_no_seed_term():
    rng = np.random.default_rng(1)
    ya = rng.normal(3.0, 1.0, (3, 10))
    yb = rng.normal(0.0, 1.0, (1, 10))
    r = stats.compare_matrices(ya, yb)
    diffs = ya.mean(0) - yb[0]
    assert r["se"] ** 2 == pytest.approx(np.var(ya.mean(1), ddof=1) / 3 + np.var(diffs, ddof=1) / 10)


def test_one_drive_is_underpowered_however_many_frames_agree():
    y = np.zeros((2, 3, 1, 40))
    y[0] += 1.0 + np.arange(3)[:, None, None]  # every frame of every seed of A better
    (r,) = stats.judge(_table(y), [stats.Claim("A", "B", "v")])
    assert r["verdict"] == "underpowered (1 drives)"


# -- the tests of the tests: null data shaped like the studies ---------------------------------------------


def _bound(rate: float, n: int) -> float:
    """5 % plus three Monte-Carlo standard errors of a 5 % rate over n simulations."""
    return 0.05 + 3 * math.sqrt(0.05 * 0.95 / n)


def test_type1_error_of_the_verdict_is_at_most_five_percent_and_the_frame_test_is_far_above():
    n = 300
    r = stats.calibrate(stats.StudyShape(), n, seed=11, n_boot=300)
    assert r["drive"] <= _bound(0.05, n), r
    assert r["frame"] >= 0.5, r  # the old frame-level Wilcoxon on the same data: the simulation has the shape


def test_type1_error_holds_when_drives_not_seeds_dominate():
    n = 200
    r = stats.calibrate(stats.StudyShape(sd_seed=0.3, sd_interaction=4.0, drives=10), n, seed=12, n_boot=300)
    assert r["drive"] <= _bound(0.05, n), r


def test_power_at_a_known_effect():
    n = 200
    r = stats.calibrate(stats.StudyShape(effect=8.0), n, seed=13, n_boot=300)
    assert r["drive"] >= 0.75, r  # 0.87 ± 0.01 in benchmarks/stats_calibration.py (2000 studies)
