"""``mmemp compare-real DATA REAL_DIR``: a raw capture's RDM is the simulator's, and the receiver figures recover
what was put into a synthetic capture (noise per sample, IQ image rejection, a coupling tone)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mmemp.cli import main as mmemp_main
from mmemp.datasets import open_folder
from mmemp.datasets.compare_real import receiver_figures
from mmemp.datasets.ti_config import config_from_preset
from mmemp.datasets.ti_raw import write_capture
from simtest.radar.paths import RadarPaths
from simtest.radar.presets import load_preset
from simtest.radar.processing import integrate, range_doppler, to_db
from simtest.radar.synthesis import synthesize_adc

C0 = 299792458.0
OPENRADAR = Path(__file__).resolve().parents[2] / "shared" / "data" / "openradar-xwr1642"
needs_openradar = pytest.mark.skipif(not (OPENRADAR / "1642_mmwavestudio_config.lua").is_file(),
                                     reason=f"real OpenRadar frames not present ({OPENRADAR})")


def point_paths(p, range_m: float, v_mps: float, amplitude: float) -> RadarPaths:
    """One point target on boresight at ``range_m``, approaching at ``v_mps``."""
    u = np.array([[1.0, 0.0, 0.0]])
    return RadarPaths(a=np.array([amplitude + 0j]), tau_s=np.array([2 * range_m / C0]),
                      doppler_hz=np.array([2 * v_mps / p.wavelength_m]), u_tx_radar=u, u_rx_radar=u,
                      interaction_types=np.array([[2]], np.uint8), objects=np.array([[0]], np.int32),
                      vertices_world_m=np.zeros((1, 1, 3)))


def to_codes(x: np.ndarray) -> np.ndarray:
    """[C, K, S] complex in codes -> int16 codes [1, C, K, S, 2] (rounded, I and Q)."""
    return np.stack([np.round(x.real), np.round(x.imag)], axis=-1).clip(-32768, 32767).astype(np.int16)[None]


def noise(shape, sigma: float, seed: int) -> np.ndarray:
    """Complex white Gaussian noise of variance sigma^2 per complex sample."""
    rng = np.random.default_rng(seed)
    return (rng.normal(size=shape) + 1j * rng.normal(size=shape)) * sigma / math.sqrt(2)


@pytest.mark.parametrize("fmt", ["dca1000", "npy"])
def test_a_simulated_point_target_written_as_a_capture_has_the_simulators_rdm_peak(tmp_path, fmt):
    p = load_preset("xwr1642_openradar")
    r, v = 2.93, -0.56                                 # the real frame's mover (bins 60.1 and -6.9)
    x = synthesize_adc(point_paths(p, r, v, 1.0), p).astype(np.complex128)
    x = x / np.abs(x).max() * 3000 + noise(x.shape, 8.0, 1)
    codes = to_codes(x)
    folder = write_capture(tmp_path / fmt, codes, config_from_preset(p), fmt)
    reader = open_folder(folder)
    f = reader.frame(0)
    # the simulator's RDM of the same samples: range_doppler, sum over channels, dB
    sim = to_db(integrate(range_doppler((codes[0, ..., 0] + 1j * codes[0, ..., 1]).astype(np.complex64))))
    np.testing.assert_allclose(f.rdm_db, sim, atol=1e-3)
    peak_cap = np.unravel_index(np.argmax(f.rdm_db), f.rdm_db.shape)
    peak_sim = np.unravel_index(np.argmax(to_db(integrate(range_doppler(x.astype(np.complex64))))), sim.shape)
    assert peak_cap == peak_sim                                   # quantisation moves no peak
    assert abs(p.range_axis_m()[peak_cap[0]] - r) <= p.range_resolution_m
    assert abs(p.velocity_axis_mps()[peak_cap[1]] - v) <= p.velocity_resolution_mps


def synthetic_capture(folder: Path, p, sigma: float, irr_db: float, seed: int = 3) -> Path:
    """A capture of ``p``: a mover 50 dB over the floor with its IQ image ``irr_db`` under it, a zero-Doppler
    coupling tone at range bin 1, noise sigma codes per complex sample."""
    x = synthesize_adc(point_paths(p, 0.4 * p.max_range_m, 0.3 * p.max_velocity_mps, 1.0), p).astype(np.complex128)
    S, K = p.samples_per_chirp, p.chirps_per_tx
    cell_noise = sigma**2 * np.sum(np.hanning(S + 1)[:-1] ** 2) / np.sum(np.hanning(S + 1)[:-1]) ** 2 \
        * np.sum(np.hanning(K + 1)[:-1] ** 2) / np.sum(np.hanning(K + 1)[:-1]) ** 2
    x *= math.sqrt(cell_noise * 10**5) / np.abs(x).max()        # 50 dB over one channel's cell noise
    g = 10 ** (-irr_db / 20)
    x = x + g * np.conj(x)                                        # the IQ image at -f, -f_D
    x += 30 * sigma * np.exp(2j * np.pi * np.arange(S) / S)[None, None, :]   # static leakage, range bin 1
    x += noise(x.shape, sigma, seed)
    return write_capture(folder, to_codes(x), config_from_preset(p), "dca1000")


def test_receiver_figures_recover_the_noise_per_sample_the_image_and_the_coupling(tmp_path):
    p = load_preset("default")
    sigma, irr = 20.0, 25.0
    reader = open_folder(synthetic_capture(tmp_path / "cap", p, sigma, irr))
    m = reader.frame(0).rdm_db[None].astype(np.float64)
    fig = receiver_figures(m, p.n_virtual, 2.0**15)
    assert fig["floor_per_sample_dbfs"] == pytest.approx(20 * math.log10(sigma / 2**15), abs=0.3)
    assert fig["image_rejection_db"] == pytest.approx(irr, abs=1.0)
    assert fig["image_floor_limited"] is False and fig["image_tones"] == 10
    assert int(np.argmax(fig["coupling_db"])) == 1 and fig["coupling_db"][1] > 30.0
    assert fig["noise_iqr_db"] == pytest.approx(fig["noise_iqr_thermal_db"], abs=0.1)   # white noise, 12 channels
    assert max(abs(v) for v in fig["highpass_db"]) < 1.0 and abs(fig["if_rolloff_db"]) < 0.5   # a flat receiver
    # no image at all: the figure is the mover's SNR over the floor and says so
    clean = receiver_figures(open_folder(synthetic_capture(tmp_path / "c2", p, sigma, 200.0)).frame(0).rdm_db[None],
                             p.n_virtual, 2.0**15)
    assert clean["image_floor_limited"] is True and clean["image_rejection_db"] > 30.0   # the tones, not an image


def test_compare_real_runs_on_a_capture_and_keeps_the_grammar(tiny_radar_store, tmp_path, capsys):
    p = load_preset("default")                                    # the tiny store's preset, so the grids agree
    cap = synthetic_capture(tmp_path / "cap", p, 20.0, 25.0)
    out = tmp_path / "cmp"
    assert mmemp_main(["compare-real", str(tiny_radar_store), str(cap), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "wrote" in text and "image rejection" in text
    doc = json.loads((out / "compare_real.json").read_text())
    assert doc["real_layout"] == "ti-raw" and doc["real_format"] == "dca1000" and doc["simulated_preset"] == "default"
    rec = doc["receiver"]
    assert rec["real"]["floor_per_sample_dbfs"] == pytest.approx(20 * math.log10(20.0 / 2**15), abs=0.3)
    assert rec["simulated"]["floor_per_sample_dbfs"] is None     # the default preset has no ADC: no full scale
    assert doc["comparison"]["range_profile_bins_within_2db"] > 200   # two flat floors
    assert (out / "compare_real.png").stat().st_size > 1000
    # the shared grammar: an existing output is refused in one line, --force writes over it, -q keeps one line
    assert mmemp_main(["compare-real", str(tiny_radar_store), str(cap), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: -o") and "--force" in err and "\n" not in err
    assert mmemp_main(["compare-real", str(tiny_radar_store), str(cap), "-o", str(out), "--force", "-q"]) == 0
    assert capsys.readouterr().out.strip().count("\n") == 0


def test_compare_real_errors_are_one_line(tiny_radar_store, tmp_path, capsys):
    cfg = config_from_preset(load_preset("xwr1642_openradar"))
    rng = np.random.default_rng(0)
    cap = write_capture(tmp_path / "small", rng.integers(-99, 99, (1, 8, 128, 128, 2)).astype(np.int16), cfg, "dca1000")
    with (cap / "adc_data.bin").open("ab") as f:
        f.write(b"\0\0")                                        # a size no whole frame count fits
    cases = [([str(cap), str(tiny_radar_store)], ["store"]),   # the two swapped
             ([str(tiny_radar_store), str(tmp_path / "none")], ["none"]),
             ([str(tiny_radar_store), str(cap)], ["adc_data.bin", "truncated"])]
    for i, (argv, words) in enumerate(cases):
        assert mmemp_main(["compare-real", *argv, "-o", str(tmp_path / f"o{i}")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and "\n" not in err and all(w in err for w in words), err


def test_compare_real_names_the_preset_when_the_grids_differ(tiny_radar_store, tmp_path, capsys):
    cfg = config_from_preset(load_preset("xwr1642_openradar"))
    rng = np.random.default_rng(0)
    cap = write_capture(tmp_path / "small", rng.integers(-99, 99, (1, 8, 128, 128, 2)).astype(np.int16), cfg, "dca1000")
    assert mmemp_main(["compare-real", str(tiny_radar_store), str(cap), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "256 x 64" in err and "128 x 128" in err and "'xwr1642_openradar'" in err
    assert not (tmp_path / "o").exists()                          # nothing written before the refusal


@needs_openradar
def test_receiver_figures_of_the_openradar_frame():
    reader = open_folder(OPENRADAR)
    fig = receiver_figures(reader.frame(0).rdm_db[None], reader.preset.n_virtual, 2.0**15)
    assert fig["floor_per_sample_dbfs"] == pytest.approx(-73.3, abs=0.5)     # about 7 codes rms per sample
    assert fig["if_rolloff_db"] < -5.0                                       # measured -7.0 dB: the IF low-pass
    assert max(fig["highpass_db"]) < -1.0                                    # measured -2.0 .. -3.2 dB
    assert min(fig["coupling_db"]) > 40.0                                    # the TX -> RX leakage, 47-54 dB
    assert fig["image_rejection_db"] > 30.0                                  # a lower bound, measured 38.3 dB
    assert fig["noise_iqr_db"] == pytest.approx(fig["noise_iqr_thermal_db"], abs=0.15)  # 2.09 against 2.11 dB


# -- mmemp enhance on a capture of another grid --------------------------------------------------------


def small_1642_capture(folder: Path) -> Path:
    cfg = config_from_preset(load_preset("xwr1642_openradar"))
    rng = np.random.default_rng(2)
    return write_capture(folder, rng.integers(-99, 99, (1, 8, 128, 128, 2)).astype(np.int16), cfg, "dca1000")


def test_enhance_refuses_another_grid_in_one_line_with_the_fix(tmp_path, capsys):
    cap = small_1642_capture(tmp_path / "cap")
    out = tmp_path / "cells"
    assert mmemp_main(["enhance", str(cap), "-o", str(out), "--threads", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {cap}: frames of 128 x 128 (preset xwr1642_openradar)") and "\n" not in err
    assert "generator_small.pt was trained on 256 x 64" in err and "does not resample" in err
    assert 'preset = "xwr1642_openradar"' in err and "--model RUN/best.pt" in err
    assert not out.exists()                                       # refused before anything is written


def test_the_shipped_models_named_here_are_the_ones_enhance_picks():
    from mmemp.datasets.cli import model_grid, shipped_model
    from mmemp.models.infer import DEFAULT_MODEL, RDM_MODEL

    assert shipped_model(True) == DEFAULT_MODEL.resolve() and shipped_model(False) == RDM_MODEL.resolve()
    assert model_grid(DEFAULT_MODEL) == (256, 64) and model_grid(RDM_MODEL) == (256, 64)


def test_enhance_runs_on_a_capture_with_a_model_of_its_grid(tmp_path, capsys):
    from mmemp.data import FeatureSet
    from mmemp.models.checkpoint import save_generator
    from mmemp.models.networks import UNetGenerator

    cap = small_1642_capture(tmp_path / "cap")
    net = UNetGenerator(FeatureSet.parse("rdm").n_channels, base_channels=4, depth=2, n_range=128)
    model = save_generator(tmp_path / "m.pt", net, {"features": "rdm", "grid": [128, 128], "threshold": 0.5})
    out = tmp_path / "cells"
    assert mmemp_main(["enhance", str(cap), "--model", str(model), "-o", str(out), "--threads", "1", "-q"]) == 0
    doc = json.loads((out / "cells.json").read_text())
    assert len(doc["frames"]) == 1
    with np.load(out / "000000.npz", allow_pickle=False) as z:
        assert z["mask"].shape == (128, 128) and z["probability"].shape == (128, 128)


@needs_openradar
def test_enhance_on_the_openradar_frames_says_what_it_does(tmp_path, capsys):
    assert mmemp_main(["enhance", str(OPENRADAR), "-o", str(tmp_path / "cells"), "--threads", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "128 x 128 (preset xwr1642_openradar)" in err and "256 x 64" in err and "\n" not in err


def test_on_processed_maps_it_gives_simtest_compare_reals_figures(tiny_radar_store, tmp_path, capsys):
    """On an mmEMP-layout folder (what `simtest compare-real` reads) both commands give the same statistics."""
    from mmemp.datasets.mmemp_layout import export_mmemp
    from simtest.cli import main as simtest_main

    folder = export_mmemp(tiny_radar_store, tmp_path / "mm", "truth", db_offset=37.0, progress=False)
    assert mmemp_main(["compare-real", str(tiny_radar_store), str(folder), "-o", str(tmp_path / "a"), "-q"]) == 0
    assert simtest_main(["compare-real", str(tiny_radar_store), str(folder), "-o", str(tmp_path / "b"), "-q"]) == 0
    a, b = (json.loads((tmp_path / d / "compare_real.json").read_text()) for d in ("a", "b"))
    assert a["real"] == b["real"] and a["simulated"] == b["simulated"]
    assert {k: v for k, v in a["comparison"].items() if k != "receiver"} == b["comparison"]
    assert a["comparison"]["range_profile_max_abs_diff_db"] < 1e-4   # the same maps, 37 dB apart
