"""One noise definition for class labels: the generator's threshold sweep labels noise / ghost / real against the
truth floor (mmemp.pipeline.truth.truth_noise_power_w), as CFAR's sweep does, never against the map's estimate."""

from __future__ import annotations

import pytest


def _capture(monkeypatch):
    import mmemp.pipeline.evaluate as ev
    import mmemp.pipeline.sweep as sw

    seen: list[float] = []
    real = ev.evaluate_frame

    def spy(*args, **kwargs):
        seen.append(float(kwargs["noise_power_w"]))
        return real(*args, **kwargs)

    monkeypatch.setattr(ev, "evaluate_frame", spy)  # the generator's sweep imports it at call time
    monkeypatch.setattr(sw, "evaluate_frame", spy)  # CFAR's sweep at import
    return seen


def test_generator_and_cfar_sweeps_label_classes_with_the_truth_floor(tiny_radar_store, tmp_path, monkeypatch):
    from mmemp.models.infer import sweep_sequence
    from mmemp.pipeline.baseline import frame_power
    from mmemp.pipeline.sweep import run_sweep
    from mmemp.pipeline.truth import truth_noise_power_w
    from simtest.store import open_sequence

    reader = open_sequence(tiny_radar_store)
    floor = truth_noise_power_w(reader.preset)
    estimates = [frame_power(reader, i)[1] for i in reader.complete_frames()]
    # the map's estimate is not the truth floor on this store, so the test tells the two apart
    assert all(abs(e / floor - 1) > 1e-3 for e in estimates)

    seen = _capture(monkeypatch)
    sweep_sequence(tiny_radar_store, None, [0.3, 0.5], tmp_path / "gen", progress=False)
    n_gen = len(seen)
    run_sweep(tiny_radar_store, "ca-cfar", [10.0], tmp_path / "cfar", progress=False)
    assert n_gen == 2 * len(estimates) and len(seen) == n_gen + len(estimates)
    assert seen == pytest.approx([floor] * len(seen), rel=1e-12)
