"""Raw TI captures: the readers and writers of each format, the chirp configurations, the real OpenRadar frames."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from mmemp.cli import main as mmemp_main
from mmemp.datasets import Layout, detect_layout, open_folder
from mmemp.datasets.base import DatasetError
from mmemp.datasets.ti_config import (
    CASCADE_RX_ID,
    config_from_preset,
    read_cfg,
    read_lua,
    read_mmwave_json,
    same_preset,
    write_mmwave_json,
)
from mmemp.datasets.ti_raw import TiCapture, encode_dca1000, write_capture
from simtest.radar.presets import load_preset

OPENRADAR = Path(__file__).resolve().parents[2] / "shared" / "data" / "openradar-xwr1642"
SCRIPT = OPENRADAR / "1642_mmwavestudio_config.lua"
needs_openradar = pytest.mark.skipif(not SCRIPT.is_file(), reason=f"real OpenRadar frames not present ({OPENRADAR})")


def small(preset: str, **kw):
    """The configuration of a shipped preset with a small frame (fast round trips)."""
    cfg = config_from_preset(load_preset(preset))
    return dataclasses.replace(cfg, **{"loops": 4, "samples": 16, **kw})


def random_codes(cfg, n_frames: int, seed: int, bits: int = 16) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1))
    return rng.integers(lo, hi, (n_frames, cfg.n_virtual, cfg.loops, cfg.samples, 2), dtype=np.int64).astype(np.int16)


def read_all(folder: Path) -> np.ndarray:
    r = open_folder(folder)
    assert isinstance(r, TiCapture)
    return np.stack([r.codes(i) for i in r.frames()])


# -- round trips ------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["2lane", "2lane_iqswap", "4lane", "4lane_3rx_12bit", "npy"])
def test_single_chip_round_trip_is_bit_exact(tmp_path, case):
    kw = {"2lane": {}, "2lane_iqswap": {"iq_swap": True}, "4lane": {"lanes": 4},
          "4lane_3rx_12bit": {"lanes": 4, "rx": (0, 1, 3), "adc_bits": 12}, "npy": {}}[case]
    cfg = small("xwr1642_openradar" if "2lane" in case or case == "npy" else "default", **kw)
    codes = random_codes(cfg, 3, seed=len(case), bits=cfg.adc_bits)
    folder = write_capture(tmp_path / case, codes, cfg, "npy" if case == "npy" else "dca1000")
    assert detect_layout(folder) is Layout.TI_RAW
    back = read_all(folder)
    assert back.dtype == np.int16 and np.array_equal(back, codes)
    r = TiCapture(folder)
    assert r.config.tx_slots == cfg.tx_slots and r.config.rx == cfg.rx and r.config.lanes == cfg.lanes
    f = r.frame(1)
    assert f.rd_cube.shape == (cfg.n_virtual, cfg.samples, cfg.loops) and np.all(np.isfinite(f.rdm_db))


def test_cascade_round_trip_is_bit_exact_and_in_ti_order(tmp_path):
    cfg = small("awr2243_cascade", loops=2, samples=8)
    codes = random_codes(cfg, 2, seed=7)
    folder = write_capture(tmp_path / "cas", codes, cfg, "cascade")
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["capture.mmwave.json", "master_0000_data.bin", "slave1_0000_data.bin", "slave2_0000_data.bin",
                     "slave3_0000_data.bin"]
    r = open_folder(folder)
    assert r.format == "cascade" and r.preset.n_virtual == 192
    ref = load_preset("awr2243_cascade")
    for k in ("tx_positions_m", "rx_positions_m"):     # the awr2243_cascade array, in half wavelengths
        assert np.allclose(getattr(r.preset, k) / (r.preset.wavelength_m / 2), getattr(ref, k) / (ref.wavelength_m / 2))
    assert np.array_equal(read_all(folder), codes)
    # the chip file's own order: loop, chirp, sample, RX 0-3, I Q; master RX0 is TI channel CASCADE_RX_ID.index(0)
    master = np.fromfile(folder / "master_0000_data.bin", dtype="<i2")
    k = CASCADE_RX_ID.index(0)
    assert k == 4
    assert list(master[:2]) == list(codes[0, 0 * 16 + k, 0, 0])          # slot 0, loop 0, sample 0: I, Q
    assert list(master[2:4]) == list(codes[0, CASCADE_RX_ID.index(1), 0, 0])
    assert list(master[8:10]) == list(codes[0, k, 0, 1])                 # next sample
    slave3 = np.fromfile(folder / "slave3_0000_data.bin", dtype="<i2")
    assert list(slave3[:2]) == list(codes[0, CASCADE_RX_ID.index(12), 0, 0])  # slave3 RX0 = recorded 12 = TI channel 0
    assert CASCADE_RX_ID.index(12) == 0


def test_dca1000_orderings_are_the_documented_ones():
    """2 lanes: per chirp RX0's samples then RX1's..., pairs as I(n) I(n+1) Q(n) Q(n+1); 4 lanes: I x4 lanes, Q x4."""
    cfg = small("xwr1642_openradar")
    codes = random_codes(cfg, 1, seed=3)[0]
    flat = encode_dca1000(codes, cfg)
    S = cfg.samples
    assert list(flat[:4]) == [codes[0, 0, 0, 0], codes[0, 0, 1, 0], codes[0, 0, 0, 1], codes[0, 0, 1, 1]]
    assert list(flat[2 * S:2 * S + 2]) == [codes[1, 0, 0, 0], codes[1, 0, 1, 0]]          # RX1 of the same chirp
    per_chirp = 2 * S * cfg.n_rx
    assert list(flat[per_chirp:per_chirp + 2]) == [codes[cfg.n_rx, 0, 0, 0], codes[cfg.n_rx, 0, 1, 0]]  # TX1 chirp
    assert list(flat[2 * per_chirp:2 * per_chirp + 2]) == [codes[0, 1, 0, 0], codes[0, 1, 1, 0]]  # next loop, TX0
    cfg4 = small("default", lanes=4)
    codes4 = random_codes(cfg4, 1, seed=4)[0]
    flat4 = encode_dca1000(codes4, cfg4)
    assert list(flat4[:8]) == [*codes4[0:4, 0, 0, 0], *codes4[0:4, 0, 0, 1]]
    assert list(flat4[8:12]) == list(codes4[0:4, 0, 1, 0])


# -- bad captures -----------------------------------------------------------------------------------


def test_truncated_and_mismatched_captures_are_one_line(tmp_path, capsys):
    cfg = small("xwr1642_openradar")
    folder = write_capture(tmp_path / "t", random_codes(cfg, 2, seed=1), cfg, "dca1000")
    data = folder / "adc_data.bin"
    data.write_bytes(data.read_bytes()[:-6])
    with pytest.raises(DatasetError, match=r"adc_data\.bin: .* = 1 whole frames \+ .* bytes: truncated"):
        TiCapture(folder)
    assert mmemp_main(["baseline", str(folder), "--method", "ca-cfar", "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "adc_data.bin" in err[0] and "Traceback" not in err[0]
    # whole frames, but not as many as configured
    write_mmwave_json(folder / "capture.mmwave.json", dataclasses.replace(cfg, n_frames=5))
    data.write_bytes(encode_dca1000(random_codes(cfg, 1, seed=2)[0], cfg).tobytes() * 2)
    with pytest.raises(DatasetError, match=r"holds 2 frames, the configuration .* records 5"):
        TiCapture(folder)
    data.write_bytes(b"\0" * 10)
    with pytest.raises(DatasetError, match="less than one frame"):
        TiCapture(folder)
    # a cascade chip file shorter than the others
    cas = small("awr2243_cascade", loops=2, samples=8)
    cf = write_capture(tmp_path / "c", random_codes(cas, 2, seed=5), cas, "cascade")
    (cf / "slave2_0000_data.bin").write_bytes((cf / "slave2_0000_data.bin").read_bytes()[:-4])
    with pytest.raises(DatasetError, match=r"slave2_0000_data\.bin: .* a chip's capture is truncated"):
        TiCapture(cf)
    (cf / "slave1_0000_data.bin").unlink()
    with pytest.raises(DatasetError, match=r"lacks slave1_0000_data\.bin"):
        TiCapture(cf)


def test_npy_frame_of_the_wrong_shape_names_the_file(tmp_path):
    cfg = small("xwr1642_openradar")
    folder = write_capture(tmp_path / "n", random_codes(cfg, 1, seed=1), cfg, "npy")
    np.save(folder / "frame_000001.npy", np.zeros((cfg.loops, 5, cfg.samples), np.complex128))
    with pytest.raises(DatasetError, match=r"frame_000001\.npy: array \[4, 5, 16\]"):
        TiCapture(folder)
    np.save(folder / "frame_000001.npy", np.full((cfg.loops, 8, cfg.samples), 0.5 + 0j))
    with pytest.raises(DatasetError, match="not whole numbers"):
        TiCapture(folder).codes(1)
    np.save(folder / "frame_000001.npy", np.array([{"a": 1}], dtype=object))
    with pytest.raises(DatasetError, match="object arrays are refused"):
        TiCapture(folder)


LUA = """NUM_TX = 2
START_FREQ = 77 -- GHz
SAMPLES = {samples}
LOOPS = 16
ar1.ChanNAdcConfig(1, 1, 0, 1, 1, 1, 1, 2, 1, 0)
ar1.ProfileConfig(0, START_FREQ, 30, 7, 62, 0, 0, 0, 0, 0, 0, 60.012, 1, SAMPLES, 2500, 0, 0, 30)
ar1.ChirpConfig(0, 0, 0, 0, 0, 0, 0, 1, 0, 0)
ar1.ChirpConfig(1, 1, 0, 0, 0, 0, 0, {tx1})
-- ar1.ChirpConfig(2, 2, 0, 0, 0, 0, 0, 0, 0, 1)
ar1.FrameConfig(0, 1, 0, LOOPS, {period}, 0, 0, 1)
"""


def test_lua_contradictions_are_refused(tmp_path):
    p = tmp_path / "x.lua"
    p.write_text(LUA.format(samples=128, tx1="0, 1, 0", period=50))
    cfg = read_lua(p)
    assert cfg.tx_slots == (0, 1) and cfg.loops == 16 and cfg.samples == 128 and cfg.frame_period_s == 0.05
    p.write_text(LUA.format(samples=256, tx1="0, 1, 0", period=50))   # 7 us + 256 / 2.5 Msps = 109 us > 62 us
    with pytest.raises(DatasetError, match=r"x\.lua: sampling ends 109\.400 us into the chirp .* ramp's end at 62 us"):
        read_lua(p)
    p.write_text(LUA.format(samples=128, tx1="1, 1, 0", period=50))
    with pytest.raises(DatasetError, match="chirp 1 enables 2 transmitters"):
        read_lua(p)
    p.write_text(LUA.format(samples=128, tx1="0, 1, 0", period=1))     # 16 x 2 x 92 us = 2.9 ms > 1 ms
    with pytest.raises(DatasetError, match="longer than the frame period of 1 ms"):
        read_lua(p)
    p.write_text(LUA.format(samples=128, tx1="0, 1, 0", period=50).replace("SAMPLES, 2500", "SAMPLZ, 2500"))
    with pytest.raises(DatasetError, match="'SAMPLZ' is neither a number nor a NAME = number constant"):
        read_lua(p)


def test_sdk_cfg_and_studio_json_give_the_scripts_preset(tmp_path):
    cfg_file = tmp_path / "x.cfg"
    cfg_file.write_text("% xWR1642, the OpenRadar board's chirp\nsensorStop\nchannelCfg 15 3 0\nadcCfg 2 1\n"
                        "adcbufCfg -1 0 1 1 1\nprofileCfg 0 77 30 7 62 0 0 60.012 1 128 2500 0 0 30\n"
                        "chirpCfg 0 0 0 0 0 0 0 1\nchirpCfg 1 1 0 0 0 0 0 2\nframeCfg 0 1 128 0 50 1 0\n")
    c = read_cfg(cfg_file)
    assert c.iq_swap is False and c.rx == (0, 1, 2, 3) and c.family == "xwr16"
    p = c.preset()
    assert p.name == "xwr1642_openradar" and same_preset(p, load_preset("xwr1642_openradar"))
    j = write_mmwave_json(tmp_path / "x.mmwave.json", c)
    assert same_preset(read_mmwave_json(j).preset(), p)
    cfg_file.write_text(cfg_file.read_text().replace("chirpCfg 1 1 0 0 0 0 0 2", "chirpCfg 1 1 0 0 0 0 0 3"))
    with pytest.raises(DatasetError, match="chirp 1 enables 2 transmitters"):
        read_cfg(cfg_file)


# -- a simulated point target through the writer and the reader -------------------------------------


def test_simulated_point_target_comes_back_at_its_range_and_doppler(tmp_path):
    from simtest.radar.hardware import ADC, quantise
    from simtest.radar.paths import RadarPaths
    from simtest.radar.synthesis import synthesize_adc, thermal_noise

    p = load_preset("xwr1642_openradar")
    r, v = 3.37, 1.9                                  # m, m/s approaching (bins 69.1 and +23.6)
    u = np.array([[1.0, 0.0, 0.0]])
    paths = RadarPaths(a=np.array([1e-5 + 0j]), tau_s=np.array([2 * r / 299792458.0]),
                       doppler_hz=np.array([2 * v / p.wavelength_m]), u_tx_radar=u, u_rx_radar=u,
                       interaction_types=np.array([[2]], np.uint8), objects=np.array([[0]], np.int32),
                       vertices_world_m=np.zeros((1, 1, 3)))
    x = synthesize_adc(paths, p) + thermal_noise(p, np.random.default_rng(0))
    # the preset's 16-bit ADC (ChanNAdcConfig bits 2), full scale set so the target's amplitude is ~2000 codes
    amp = float(np.sqrt(np.mean(np.abs(synthesize_adc(paths, p)) ** 2)))
    step = amp / 2000
    adc = ADC(bits=16, full_scale_dbm=10 * math.log10((step * 2**15) ** 2 / 1e-3))
    assert adc.step == pytest.approx(step)
    q = quantise(x, adc)
    codes = np.stack([np.floor(q.real / step), np.floor(q.imag / step)], axis=-1).astype(np.int16)[None]
    assert np.allclose((codes[0, ..., 0] + 0.5) * step, q.real, rtol=0, atol=step * 1e-3)  # level (n + 1/2) step: n
    folder = write_capture(tmp_path / "sim", codes, config_from_preset(p), "dca1000")
    reader = open_folder(folder)
    assert reader.preset.name == "xwr1642_openradar"
    f = reader.frame(0)
    ri, di = np.unravel_index(np.argmax(f.rdm_db), f.rdm_db.shape)
    assert abs(p.range_axis_m()[ri] - r) <= p.range_resolution_m
    assert abs(p.velocity_axis_mps()[di] - v) <= p.velocity_resolution_mps
    assert np.array_equal(reader.codes(0), codes[0])


# -- the real OpenRadar frames ------------------------------------------------------------------------


@needs_openradar
def test_real_frames_iq_orientation_and_signed_codes():
    r = open_folder(OPENRADAR)
    assert isinstance(r, TiCapture) and r.format == "npy" and r.frames() == [0]
    assert "simple_frame_1.npy" in r.skipped                        # one channel: not a frame of 8 channels
    codes = r.codes(0)
    assert codes.shape == (8, 128, 128, 2)
    assert np.abs(codes.astype(np.int32)).max() < 30000               # no code near +-32768 after conversion
    raw = np.load(OPENRADAR / "doppler_example_1.npy", allow_pickle=False)
    assert raw.real.max() > 65000                                     # the file holds them unsigned
    x = r.adc_cube(0).astype(np.complex128)
    x -= x.mean(axis=2, keepdims=True)
    spec = np.mean(np.abs(np.fft.fft(x, axis=2)) ** 2, axis=(0, 1))
    n = len(spec)
    pos, neg = spec[1:n // 2].sum(), spec[n // 2 + 1:].sum()
    assert 10 * np.log10(pos / neg) > 2.0                             # measured 3.6 dB
    # the board's TX->RX leakage, a tiny positive delay, sits in the first bins, not in their mirrors
    assert 10 * np.log10(spec[1:4].sum() / spec[n - 3:].sum()) > 6.0  # measured 12.2 dB
    f = r.frame(0)
    assert f.rd_cube.shape == (8, 128, 128)


@needs_openradar
def test_real_script_parses_to_the_preset():
    cfg = read_lua(SCRIPT)
    assert (cfg.start_freq_hz, cfg.slope_hz_per_s, cfg.sample_rate_hz) == (77e9, 60.012e12, 2.5e6)
    assert (cfg.samples, cfg.loops, cfg.tx_slots, cfg.rx, cfg.lanes, cfg.family) == (128, 128, (0, 1), (0, 1, 2, 3),
                                                                                     2, "xwr16")
    assert cfg.n_frames is None and cfg.frame_period_s == pytest.approx(0.05)
    p, want = cfg.preset(), load_preset("xwr1642_openradar")
    assert p.name == want.name and same_preset(p, want, rel=1e-12)
    assert p.range_resolution_m == pytest.approx(0.0488, abs=1e-4) and p.max_range_m == pytest.approx(6.244, abs=1e-3)


@needs_openradar
def test_baseline_on_the_real_folder_writes_points(tmp_path, capsys):
    out = tmp_path / "ca"
    assert mmemp_main(["baseline", str(OPENRADAR), "--method", "ca-cfar", "-o", str(out), "-q"]) == 0
    text = capsys.readouterr().out
    assert "preset xwr1642_openradar" in text and "skipped simple_frame_1.npy" in text
    with np.load(out / "points" / "000000.npz", allow_pickle=False) as z:
        n = len(z["range_m"])
        assert n > 10 and np.all(z["range_m"] < load_preset("xwr1642_openradar").max_range_m)
    assert (out / "cells.json").is_file()
