"""``[store] adc = true``: a store keeps each radar frame's int16 ADC codes, and ``mmemp export --layout ti-raw``
writes them as a TI capture that reads back to the same codes and the same range-Doppler map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_OBJECTS, scene_toml

from mmemp.cli import main as mmemp_main
from mmemp.datasets.ti_raw import TiCapture
from simtest.cli import main as simtest_main
from simtest.errors import ScenarioError
from simtest.pipeline import simulate_radar
from simtest.radar.processing import integrate, range_doppler, to_db
from simtest.scenario import load_scene
from simtest.store import open_sequence, verify_sequence

ADC_TABLE = "\n[hardware.adc]\nbits = 12\nfull_scale_dbm = -50.0\n"
FRAMES = {"count": 2, "period_s": 0.1}


def _scene(root: Path, name: str, store: str, preset: str = "tiny_adc.toml") -> Path:
    default = Path(__file__).resolve().parents[1] / "simtest/radar/presets/default.toml"
    (root / "tiny_adc.toml").write_text(default.read_text().replace('name = "default"', 'name = "tiny_adc"')
                                        + ADC_TABLE)
    path = root / f"{name}.toml"
    path.write_text(scene_toml(TINY_OBJECTS, radar={"preset": preset}, frames=FRAMES) + store)
    return path


@pytest.fixture(scope="module")
def adc_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("adc_store")
    plain = simulate_radar(load_scene(_scene(root, "plain", "")), root / "plain", progress=False)
    store = simulate_radar(load_scene(_scene(root, "adc", "\n[store]\nadc = true\n")), root / "adc", progress=False)
    return plain, store


def test_codes_are_the_adc_and_give_the_stored_cube(adc_store):
    plain, store = adc_store
    a, r = open_sequence(plain), open_sequence(store)
    assert not a.has("radar/adc_codes") and verify_sequence(store) == []
    adc = r.preset.hardware.adc
    for i in range(FRAMES["count"]):
        codes = r.adc_codes(i)
        C, R, D = a.rd_cube(i).shape
        assert codes.dtype == np.int16 and codes.shape == (C, D, R, 2)
        assert codes.min() >= -(1 << (adc.bits - 1)) and codes.max() <= (1 << (adc.bits - 1)) - 1
        assert len(np.unique(codes)) > 20  # the noise spans many codes at this full scale
        # the cube is the store's without the option, bit for bit, and the codes' FFT is that cube
        assert np.array_equal(a.rd_cube(i), r.rd_cube(i)) and np.array_equal(a.rdm_db(i), r.rdm_db(i))
        x = r.adc(i)
        assert np.array_equal(np.abs(x.real) // adc.step, np.abs(codes[..., 0] + 0.5) // 1)  # levels (k + 1/2) step
        rd = range_doppler(x)
        assert np.array_equal(rd, r.rd_cube(i))
        assert np.array_equal(to_db(integrate(rd)), r.rdm_db(i))
    assert a.record(None, "truth")["digest"] == r.record(None, "truth")["digest"]


@pytest.mark.parametrize("fmt", ["dca1000", "npy"])
def test_ti_raw_export_round_trip(adc_store, tmp_path, fmt):
    _, store = adc_store
    out = tmp_path / fmt
    assert mmemp_main(["export", str(store), "--layout", "ti-raw", "--format", fmt, "-o", str(out)]) == 0
    cap, r = TiCapture(out), open_sequence(store)
    assert cap.frames() == [0, 1] and cap.config.adc_bits == 12
    assert cap.frame_period_s == pytest.approx(FRAMES["period_s"])
    step = r.preset.hardware.adc.step
    for i in range(2):
        assert np.array_equal(cap.codes(i), r.adc_codes(i))  # bit-exact
        # the capture's cube is in codes: (code + 1/2) step is the stored ADC cube; its RDM is the store's
        # less 20 log10(step) dB, within float32 rounding of the FFT of unscaled codes (1e-3 dB)
        cube = range_doppler((cap.adc_cube(i) + np.complex64(0.5 + 0.5j)) * np.float32(step))
        assert np.allclose(to_db(integrate(cube)), r.rdm_db(i), atol=1e-3, rtol=0)


def test_adc_needs_an_adc_stage(tmp_path, capsys):
    path = _scene(tmp_path, "noadc", "\n[store]\nadc = true\n", preset="default")
    with pytest.raises(ScenarioError, match=r"noadc.toml: \[store.adc\] = true needs .*'default' has no "
                                            r"\[hardware.adc\].*add one"):
        load_scene(path)
    assert simtest_main(["check", str(path)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_ti_raw_export_refuses_a_store_without_codes(adc_store, tmp_path, capsys):
    plain, _ = adc_store
    assert mmemp_main(["export", str(plain), "--layout", "ti-raw", "--format", "npy", "-o", str(tmp_path / "o")]) == 2
    assert "holds no ADC codes" in capsys.readouterr().err
    assert mmemp_main(["export", str(plain), "--layout", "ti-raw", "-o", str(tmp_path / "p")]) == 2


def test_ti_raw_cascade_export_round_trip(tmp_path):
    """The four chip files of the AWR2243 cascade (16 RX, its own [hardware.adc]) read back to the stored codes."""
    path = tmp_path / "cascade.toml"
    path.write_text(scene_toml(TINY_OBJECTS, radar={"preset": "awr2243_cascade"}, frames={"count": 1, "period_s": 0.1},
                               solver={"samples_per_src": 20000, "rcs_samples": 5000}) + "\n[store]\nadc = true\n")
    store = simulate_radar(load_scene(path), tmp_path / "store", progress=False)
    out = tmp_path / "capture"
    assert mmemp_main(["export", str(store), "--layout", "ti-raw", "--format", "cascade", "-o", str(out)]) == 0
    cap, r = TiCapture(out), open_sequence(store)
    assert cap.format == "cascade" and cap.frames() == [0] and cap.config.adc_bits == r.preset.hardware.adc.bits
    assert np.array_equal(cap.codes(0), r.adc_codes(0))
    assert np.array_equal(range_doppler(r.adc(0)), r.rd_cube(0))
