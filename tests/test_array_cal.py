"""Array calibration against a corner reflector (mmemp.baselines.array_cal) and the angle figures of
`mmemp evaluate`: the corrections are the board's drawn errors, calibration brings the azimuth side lobes of
another target back to the ideal array's, and the angle errors / angular ghosts follow the board."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from simtest.radar.hardware import channel_gains
from simtest.radar.presets import load_preset

UNCAL = load_preset("awr2243_cascade_uncal")
IDEAL = load_preset("awr2243_cascade")
M = UNCAL.hardware.mismatch
REFLECTOR_M = 6.0
STATIC = ((12.0, 20.0), (18.0, -15.0))     # (range m, azimuth deg) of the two static point targets
MOVING = ((9.0, 30.0), (15.0, -25.0))      # two targets approaching at 8 m/s (beyond v_max 5.8 m/s: a TDM fold)


def _point(name: str, range_m: float, az_deg: float, rcs: float = 1000.0, speed: float = 0.0) -> dict:
    a = math.radians(az_deg)
    return {"name": name, "shape": "point", "rcs_m2": rcs, "position_m": [range_m * math.cos(a), range_m * math.sin(a),
                                                                         1.0], "velocity_mps": [-speed, 0.0, 0.0]}


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """The uncal board's corner-reflector store (2 frames) and one frame of four point targets on each board."""
    from conftest import scene_toml

    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene

    root = tmp_path_factory.mktemp("array_cal")
    targets = [_point(f"s{k}", r, az) for k, (r, az) in enumerate(STATIC)]
    targets += [_point(f"m{k}", r, az, speed=8.0) for k, (r, az) in enumerate(MOVING)]
    out = {}
    for name, preset, objects, n in (("cal", "awr2243_cascade_uncal", [_point("corner", REFLECTOR_M, 0.0)], 2),
                                     ("ideal", "awr2243_cascade", targets, 1),
                                     ("uncal", "awr2243_cascade_uncal", targets, 1)):
        (root / f"{name}.toml").write_text(scene_toml(objects, radar={"preset": preset}, seed=3, name=name,
                                                      solver={"max_depth": 1, "rcs_samples": 2000},
                                                      frames={"count": n}))
        with pytest.warns(Warning) if name != "cal" else _nothing():
            out[name] = simulate_radar(load_scene(root / f"{name}.toml"), root / name, progress=False)
    from mmemp.baselines.array_cal import calibrate_store

    out["cal_file"] = calibrate_store(out["cal"], REFLECTOR_M, 0.0).save(root / "board.json")
    return out


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_corrections_are_the_boards_drawn_errors(stores):
    from mmemp.baselines.array_cal import load_array_cal

    cal = load_array_cal(stores["cal_file"])
    assert cal.preset == "awr2243_cascade_uncal" and cal.reflector["range_bin"] == round(
        REFLECTOR_M / UNCAL.range_resolution_m) and cal.frames == [0, 1]
    g = channel_gains(M, UNCAL.n_tx, UNCAL.n_rx)
    want = g[0] / g                                    # k_c = g_ref / g_c, reference channel 0
    err = cal.corrections / want
    # what a single reflector leaves: the RX neighbour coupling c (|c| = -25 dB) turns and scales each RX by
    # 1 + c (e^{j psi} + e^{-j psi}) at the reflector's angle, at most 2 |c| = 0.112 relative to another RX
    c2 = 2 * 10 ** (M.rx_coupling_db / 20)
    gain_tol_db, phase_tol_deg = 20 * math.log10(1 + c2), math.degrees(math.asin(c2))
    assert np.max(np.abs(20 * np.log10(np.abs(err)))) < gain_tol_db          # measured 0.02 dB
    assert np.max(np.abs(np.degrees(np.angle(err)))) < phase_tol_deg         # measured 3.3 deg
    # and the errors themselves are far larger: the recovery is no accident
    assert np.std(20 * np.log10(np.abs(want))) > 1.0 and np.std(np.degrees(np.angle(want))) > 30.0
    # per-TX x per-RX: the coupling is one factor per RX at one angle, so what is left is noise
    assert cal.residual_db is not None and cal.residual_db < -50.0


def _cell_vector(store, range_m: float) -> np.ndarray:
    from simtest.store import open_sequence

    r = open_sequence(store)
    cube = r.rd_cube(0)
    p = (np.abs(cube) ** 2).sum(axis=0)
    d0 = cube.shape[2] // 2                                   # static: the zero-Doppler column
    rb = int(round(range_m / r.preset.range_resolution_m))
    k = rb - 2 + int(np.argmax(p[rb - 2:rb + 3, d0]))
    return cube[:, k, d0].astype(np.complex128)


@pytest.mark.parametrize("target", STATIC)
def test_calibration_brings_the_side_lobes_back_to_the_ideal_arrays(stores, target):
    from mmemp.baselines.array_cal import load_array_cal, row_sidelobe_db

    k = load_array_cal(stores["cal_file"]).corrections
    ideal = row_sidelobe_db(_cell_vector(stores["ideal"], target[0]), IDEAL)
    before = row_sidelobe_db(_cell_vector(stores["uncal"], target[0]), UNCAL)
    after = row_sidelobe_db(k * _cell_vector(stores["uncal"], target[0]), UNCAL)
    assert ideal == pytest.approx(-13.26, abs=0.3)                 # the uniform 86-element row
    assert before > ideal + 6.0, (before, ideal)                   # measured -5.2 dB
    assert abs(after - ideal) < 1.0, (after, ideal)                # measured within 0.1 dB


def test_beamformer_applies_the_corrections_and_nothing_without_them(stores):
    from mmemp.baselines.angle import FftBeamformer
    from mmemp.baselines.array_cal import load_array_cal
    from mmemp.errors import MmempError

    x = np.stack([_cell_vector(stores["uncal"], r) for r, _ in STATIC])
    v = np.zeros(len(x))
    plain, ones = FftBeamformer(UNCAL)(x, v), FftBeamformer(UNCAL, array_cal=np.ones(UNCAL.n_virtual))(x, v)
    np.testing.assert_array_equal(plain.azimuth_rad, ones.azimuth_rad)
    np.testing.assert_array_equal(plain.beam_power, ones.beam_power)
    cal = load_array_cal(stores["cal_file"])
    est = FftBeamformer(UNCAL, array_cal=stores["cal_file"])(x, v)
    np.testing.assert_allclose(est.azimuth_rad, FftBeamformer(UNCAL)(x * cal.corrections.astype(np.complex64),
                                                                     v).azimuth_rad, atol=1e-9)
    np.testing.assert_allclose(np.degrees(est.azimuth_rad), [az for _, az in STATIC], atol=0.1)
    with pytest.raises(MmempError, match="made for 'awr2243_cascade_uncal'"):
        FftBeamformer(IDEAL, array_cal=cal)


def _scored(data, out, array_cal=None):
    from mmemp.pipeline import BaselineConfig, run_baseline
    from mmemp.pipeline.evaluate import evaluate_points

    run_baseline(data, BaselineConfig("ca-cfar", array_cal=array_cal), out, progress=False)
    return evaluate_points(data, out, progress=False).overall


def test_angle_figures_small_on_the_ideal_array_angular_ghosts_on_the_uncal_board(stores, tmp_path):
    ideal = _scored(stores["ideal"], tmp_path / "ideal")
    uncal = _scored(stores["uncal"], tmp_path / "uncal")
    fixed = _scored(stores["uncal"], tmp_path / "fixed", stores["cal_file"])
    for o in (ideal, uncal, fixed):
        assert o["n_angle_referenced"] == o["n_real"] > 20
    # the ideal array: every real point within a small fraction of a resolution cell (2 / 86 in sine: 1.3 deg)
    assert ideal["median_azimuth_error_deg"] < 0.05 and ideal["angular_ghost_fraction"] == 0.0
    # the uncal board: the TX phase errors defeat the TDM fold test of the moving pair, whose points land far
    # off (measured: about half of the real points, the moving targets' all)
    assert uncal["angular_ghost_fraction"] > 0.3 and uncal["n_angular_ghost"] > 10
    # calibrated: back to the ideal array's
    assert fixed["angular_ghost_fraction"] == 0.0 and fixed["median_azimuth_error_deg"] < 0.05
    # the existing figures are those of the same points without the angle figures
    assert ideal["n_points"] > 0 and "real_fraction" in ideal


def test_calibrate_array_command(stores, tmp_path, capsys):
    from mmemp.cli import main

    f = tmp_path / "b.json"
    assert main(["calibrate-array", str(stores["cal"]), "--reflector", "6", "-o", str(f), "-q"]) == 0
    doc = json.loads(f.read_text())
    assert doc["preset"] == "awr2243_cascade_uncal" and len(doc["gain_db"]) == len(doc["phase_deg"]) == 192
    assert doc["gain_db"][0] == 0.0 and doc["phase_deg"][0] == 0.0 and doc["reflector"]["azimuth_deg"] == 0.0
    assert "wrote" in capsys.readouterr().out
    for argv, message in (
            (["--reflector", "6", "-o", str(f)], "exists and is not empty"),
            (["--reflector", "6,a", "-o", str(tmp_path / "c.json")], "expected RANGE_M[,AZ_DEG]"),
            (["--reflector", "900", "-o", str(tmp_path / "c.json")], "outside the radar's range")):
        assert main(["calibrate-array", str(stores["cal"]), *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
    out = tmp_path / "pts"
    assert main(["baseline", str(stores["uncal"]), "--method", "ca-cfar", "--array-cal", str(f), "-o", str(out),
                 "-q"]) == 0
    assert json.loads((out / "points.json").read_text())["parameters"]["array_cal"] == str(f)
    capsys.readouterr()
    # another preset's data, a file that is no calibration, --sweep: one line each
    bad = tmp_path / "bad.json"
    bad.write_bytes(b"\x80\x04K\x01.")                       # a pickle: never loaded as one
    for argv, message in ((["baseline", str(stores["ideal"]), "--array-cal", str(f)], "made for"),
                          (["baseline", str(stores["uncal"]), "--array-cal", str(bad)], "not a calibration file"),
                          (["baseline", str(stores["uncal"]), "--array-cal", str(f), "--sweep", "1:2"], "--sweep")):
        assert main([*argv, "--method", "ca-cfar", "-o", str(tmp_path / "x"), "-q"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
