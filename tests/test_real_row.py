"""The real-frame row: compare-real scores the Doppler profile (a mirrored axis and a peak offset are caught), and
the trivial median + k dB threshold with k chosen on one half of the frames, scored on the other."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mmemp.datasets.figures import label_is_threshold, threshold_baselines
from simtest.compare_real import doppler_comparison, mirror_doppler


def _profile(peak: int, D: int = 64) -> np.ndarray:
    k = np.arange(D) - D // 2
    return 7.0 * np.exp(-0.5 * ((k - peak) / 3.0) ** 2)


def test_mirrored_doppler_axis_is_caught():
    real, sim = _profile(-25), _profile(28)
    c = doppler_comparison(sim, real)
    assert (c["doppler_peak_bin_sim"], c["doppler_peak_bin_real"]) == (28, -25)
    assert c["doppler_axis_mirrored"] and c["doppler_mirrored_peak_offset_bins"] == -3
    assert c["doppler_mirrored_bins_within_2db"] > c["doppler_profile_bins_within_2db"]
    same = doppler_comparison(_profile(-25), real)
    assert not same["doppler_axis_mirrored"] and same["doppler_profile_bins_within_2db"] == 64
    assert same["goal_doppler_profile_2db"] and same["doppler_peak_offset_bins"] == 0
    assert np.array_equal(mirror_doppler(mirror_doppler(real)), real)
    assert int(np.argmax(mirror_doppler(real))) - 32 == 25


def test_threshold_baseline_chosen_on_one_half_scored_on_the_other():
    rng = np.random.default_rng(0)
    frames = []
    for i in range(6):
        rdm = 92.0 + rng.normal(0, 1.0, (32, 16))
        rdm[5 + i, 3:6] += 12.0  # a target
        frames.append(SimpleNamespace(name=f"{i:05d}", rdm_db=rdm, label=rdm > 100.0))
    doc = threshold_baselines(frames, {"other": {f.name: 0.5 for f in frames}})
    assert all(doc["labels_are_threshold_100db"])
    assert [h["fit_frames"] for h in doc["halves"]] == [["00000", "00001", "00002"], ["00003", "00004", "00005"]]
    for h in doc["halves"]:
        assert set(h["fit_frames"]).isdisjoint(h["scored_frames"])
        assert 0.0 <= h["k_db"] <= 20.0 and 0.0 <= h["f1_scored"] <= 1.0 and h["other_f1_scored"] == 0.5
    f = frames[0]
    assert label_is_threshold(f.rdm_db, f.label) and not label_is_threshold(f.rdm_db, f.rdm_db > 95.0)
