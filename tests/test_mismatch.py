"""Channel mismatch ([hardware.mismatch], simtest.radar.hardware): a point target's channel vector carries the
board's drawn errors exactly, the same board in every frame and store, and the angle side lobes rise with it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from simtest.errors import ScenarioError
from simtest.radar import hardware
from simtest.radar.hardware import (
    Hardware,
    Mismatch,
    apply_mismatch,
    board_errors,
    channel_gains,
    hardware_from_dict,
    rx_coupling_matrix,
    rx_neighbours,
)
from simtest.radar.paths import RadarPaths
from simtest.radar.presets import load_preset
from simtest.radar.simulator import RadarSimulator
from simtest.store.zarr_store import preset_from_dict, preset_to_dict

IDEAL = load_preset("awr2243_cascade")
BARE = load_preset("cascade")        # the same array with no hardware model
UNCAL = load_preset("awr2243_cascade_uncal")
M = UNCAL.hardware.mismatch
RANGE_M, AZ_DEG = 20.0, 10.0


def point_path(range_m: float = RANGE_M, az_deg: float = AZ_DEG, amplitude: float = 1e-4) -> RadarPaths:
    """One line-of-sight path to a point target at ``range_m``, azimuth ``az_deg``, no Doppler."""
    az = math.radians(az_deg)
    u = np.array([[math.cos(az), math.sin(az), 0.0]])
    return RadarPaths(a=np.array([amplitude + 0j]), tau_s=np.array([2 * range_m / 299792458.0]),
                      doppler_hz=np.zeros(1), u_tx_radar=u, u_rx_radar=u,
                      interaction_types=np.array([[16, 0, 0]], np.uint8), objects=np.array([[0, -1, -1]], np.int32),
                      vertices_world_m=np.zeros((1, 3, 3)))


def cell_vector(preset, rng_seed: int = 5, noise: bool = False, paths: RadarPaths | None = None) -> np.ndarray:
    """[C] RD cube at the target's cell (the integrated power's peak) of one simulated frame."""
    f = RadarSimulator(preset, noise=noise).from_paths(paths or point_path(), 0.0, np.eye(4),
                                                      np.random.default_rng(rng_seed), 1)
    power = (np.abs(f.rd_cube) ** 2).sum(axis=0)
    r, d = np.unravel_index(np.argmax(power[:200]), power[:200].shape)   # the target, not the coupling's image
    assert abs(r * preset.range_resolution_m - RANGE_M) < preset.range_resolution_m
    return f.rd_cube[:, r, d].astype(np.complex128)


def only(preset, **mismatch):
    """``preset`` with no hardware but a channel mismatch of the uncal board (fields replaced by ``mismatch``)."""
    board = dataclasses.replace(M, **mismatch)
    return dataclasses.replace(preset, name="mismatch_only", hardware=Hardware(mismatch=board))


def common_spread(ratio: np.ndarray) -> float:
    """Median |r / r_common - 1| over channels of a per-channel ratio, r_common its median complex value."""
    common = np.median(ratio.real) + 1j * np.median(ratio.imag)
    return float(np.median(np.abs(ratio / common - 1)))


def sidelobe_db(v: np.ndarray, preset) -> float:
    """Peak side-lobe level [dB re the main lobe] of FFT beamforming (no taper) over the array's horizontal row.

    The row: the channels at elevation 0 with one channel per distinct azimuth position (lambda/2 grid; the first
    channel of each), zero-padded to 4096 points; the main lobe runs out to the first minimum on each side.
    """
    pos = preset.virtual_positions_m / (preset.wavelength_m / 2)
    row = np.flatnonzero(np.abs(pos[:, 2]) < 1e-6)
    y = np.round(pos[row, 1]).astype(int)
    _, first = np.unique(y, return_index=True)
    x = np.zeros(y.max() - y.min() + 1, complex)
    x[y[first] - y.min()] = v[row[first]]
    s = np.abs(np.fft.fft(x, 4096)) ** 2
    k = int(np.argmax(s))
    lo = hi = k
    while s[(lo - 1) % len(s)] < s[lo % len(s)]:
        lo -= 1
    while s[(hi + 1) % len(s)] < s[hi % len(s)]:
        hi += 1
    side = np.delete(s, np.arange(lo, hi + 1) % len(s))
    return float(10 * np.log10(side.max() / s[k]))


def test_board_errors_are_fixed_by_the_seed_and_scale_with_each_spread():
    a, b = board_errors(M, 12, 16), board_errors(M, 12, 16)
    assert all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    other = board_errors(dataclasses.replace(M, board_seed=M.board_seed + 1), 12, 16)
    assert not np.allclose(other.tx_phase_rad, a.tx_phase_rad)
    # one spread doubled doubles its errors and leaves every other error as it was
    twice = board_errors(dataclasses.replace(M, rx_phase_deg_sd=2 * M.rx_phase_deg_sd), 12, 16)
    np.testing.assert_allclose(twice.rx_phase_rad, 2 * a.rx_phase_rad, rtol=1e-12)
    np.testing.assert_array_equal(twice.tx_gain_db, a.tx_gain_db)
    np.testing.assert_array_equal(twice.chip_lo_rad, a.chip_lo_rad)
    # over many boards the per-channel gain spread is sqrt(sd_tx^2 + sd_rx^2), the phases the same sum
    g_db, ph = [], []
    for seed in range(400):
        m = dataclasses.replace(M, board_seed=seed, chip_lo_phase_deg_sd=0.0)
        g = channel_gains(m, 12, 16)
        g_db.append(20 * np.log10(np.abs(g)))
        e = board_errors(m, 12, 16)
        ph.append((e.tx_phase_rad[:, None] + e.rx_phase_rad[None, :]).ravel())
    want = math.hypot(M.tx_gain_db_sd, M.rx_gain_db_sd)
    assert np.std(g_db) == pytest.approx(want, rel=0.03)
    assert np.degrees(np.std(ph)) == pytest.approx(math.hypot(M.tx_phase_deg_sd, M.rx_phase_deg_sd), rel=0.03)


def test_chip_lo_offset_turns_each_channel_by_its_rx_chip_less_its_tx_chip():
    m = Mismatch(board_seed=9, chips=4, chip_lo_phase_deg_sd=30.0)
    lo = board_errors(m, 12, 16).chip_lo_rad
    g = channel_gains(m, 12, 16).reshape(12, 16)
    for tx in range(12):
        for rx in range(16):
            want = lo[rx // 4] - lo[tx // 3]
            assert np.angle(g[tx, rx] * np.exp(-1j * want)) == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(np.abs(g), 1.0)
    # a channel whose TX and RX share a chip keeps no LO error
    assert np.allclose(g[0, :4], 1.0) and np.allclose(g[11, 12:], 1.0)


def test_point_target_channel_vector_carries_the_drawn_errors_exactly():
    pre = only(BARE, rx_coupling_db=None)
    ratio = cell_vector(pre) / cell_vector(BARE)
    g = channel_gains(M, IDEAL.n_tx, IDEAL.n_rx)
    # phase and gain of every channel are the drawn ones (float32 cube: to 1e-5)
    assert np.max(np.abs(np.angle(ratio / g))) < 1e-5
    np.testing.assert_allclose(np.abs(ratio), np.abs(g), rtol=1e-5)
    # the per-channel amplitude spread over the 192 channels is the configured one within the sampling error
    # of the 12 TX and 16 RX draws that make it: var = s_tx^2 + s_rx^2, each s^2 with sd sigma^2 sqrt(2 / (n - 1))
    amp_db = 20 * np.log10(np.abs(ratio)).reshape(12, 16)
    tx_db = amp_db.mean(axis=1) - amp_db.mean()
    rx_db = amp_db.mean(axis=0) - amp_db.mean()
    np.testing.assert_allclose(amp_db - amp_db.mean(), tx_db[:, None] + rx_db[None, :], atol=1e-4)
    e = board_errors(M, 12, 16)
    np.testing.assert_allclose(tx_db, e.tx_gain_db - e.tx_gain_db.mean(), atol=1e-4)
    np.testing.assert_allclose(rx_db, e.rx_gain_db - e.rx_gain_db.mean(), atol=1e-4)
    var = np.var(amp_db)
    want = M.tx_gain_db_sd ** 2 + M.rx_gain_db_sd ** 2
    err = math.sqrt(2 * M.tx_gain_db_sd ** 4 / 11 + 2 * M.rx_gain_db_sd ** 4 / 15)
    assert abs(var - want) < 3 * err, (var, want, err)
    # and the whole uncal preset (coupling, IF, IQ, phase noise, ADC too) is the ideal vector through the board:
    # coupling of neighbouring RX then the channel gains
    v_ideal, v_uncal = cell_vector(IDEAL), cell_vector(UNCAL)
    coup = rx_coupling_matrix(M, IDEAL.n_tx, IDEAL.rx_positions_m)
    want_v = apply_mismatch(v_ideal[:, None, None], IDEAL.n_tx, g, coup)[:, 0, 0]
    rel = np.abs(v_uncal - want_v) / np.abs(want_v)
    assert rel.max() < 1e-3 < np.min(np.abs(v_uncal / v_ideal - 1)[np.abs(np.angle(g)) > 0.05])


def test_rx_coupling_joins_the_lambda_half_neighbours_only():
    a = rx_neighbours(IDEAL.rx_positions_m)
    # 16 RX in four runs of four at lambda/2 (11-14, 46-49 and 50-53 touching, 0-3): 3 + 7 + 3 = 13 pairs
    assert a.sum() == 2 * 13 and np.array_equal(a, a.T)
    c = rx_coupling_matrix(M, 12, IDEAL.rx_positions_m)
    assert 20 * np.log10(np.abs(c[0, 1])) == pytest.approx(M.rx_coupling_db) and c[0, 2] == 0 and c[0, 0] == 1


def test_same_board_in_every_frame_and_after_a_store_round_trip():
    noisy = [cell_vector(UNCAL, rng_seed=s, noise=True) for s in (1, 2)]
    ideal = cell_vector(IDEAL, rng_seed=1, noise=True)
    # two frames of one board: the same channel errors (the ratio is one complex number to the noise: the LO
    # phase noise of a frame turns and scales every channel of the cell alike)
    assert common_spread(noisy[1] / noisy[0]) < 0.01 < 0.3 < common_spread(noisy[0] / ideal)
    back = preset_from_dict(preset_to_dict(UNCAL))
    assert back.hardware == UNCAL.hardware and hardware_from_dict(dataclasses.asdict(UNCAL.hardware)) == UNCAL.hardware
    np.testing.assert_array_equal(cell_vector(back), cell_vector(UNCAL))
    other = dataclasses.replace(back, hardware=dataclasses.replace(back.hardware, mismatch=dataclasses.replace(
        M, board_seed=M.board_seed + 1)))
    assert np.max(np.abs(cell_vector(other) / cell_vector(UNCAL) - 1)) > 0.1


def test_store_of_the_same_board_has_the_same_errors_another_seed_other_errors(tmp_path):
    from conftest import scene_toml

    from simtest.pipeline import simulate_radar
    from simtest.scenario import load_scene
    from simtest.store import open_sequence

    text = (load_preset.__globals__["PRESET_DIR"] / "awr2243_cascade_uncal.toml").read_text()
    (tmp_path / "board_b.toml").write_text(text.replace("board_seed = 2243", "board_seed = 7").replace(
        'name = "awr2243_cascade_uncal"', 'name = "board_b"'))
    target = [{"name": "corner", "shape": "point", "rcs_m2": 1000.0, "position_m": [10.0, 1.0, 1.0]}]
    vec = {}
    for name, preset, seed in (("a1", "awr2243_cascade_uncal", 3), ("a2", "awr2243_cascade_uncal", 4),
                               ("b", "board_b.toml", 3), ("ideal", "awr2243_cascade", 3)):
        scene = tmp_path / f"{name}.toml"
        scene.write_text(scene_toml(target, radar={"preset": preset}, solver={"max_depth": 1, "rcs_samples": 2000},
                                    seed=seed, name=name))
        r = open_sequence(simulate_radar(load_scene(scene), tmp_path / name, progress=False))
        cube = r.rd_cube(0)
        p = (np.abs(cube) ** 2).sum(axis=0)
        cell = np.unravel_index(np.argmax(p[:200]), p[:200].shape)
        vec[name] = cube[:, cell[0], cell[1]].astype(np.complex128)
        if name == "a1":
            assert r.preset.hardware.mismatch == M
    board = channel_gains(M, 12, 16)
    assert common_spread(vec["a2"] / vec["a1"]) < 0.02          # another noise seed, the same board
    ratio_b = vec["b"] / vec["a1"]
    want_b = channel_gains(dataclasses.replace(M, board_seed=7), 12, 16) / board
    assert common_spread(ratio_b) > 0.3                          # another board
    # store b over store a is the ratio of the two boards' gains, store a over the ideal board a's gains (the
    # neighbour coupling turns a row's inner elements alike: (1 + 2 c cos(pi sin az)), a common factor)
    assert common_spread(ratio_b / want_b) < 0.01
    assert common_spread(vec["a1"] / vec["ideal"] / board) < 0.01


def test_awr2243_cascade_takes_no_mismatch_code_path(monkeypatch):
    before = cell_vector(IDEAL, noise=True)

    def refuse(*args, **kwargs):
        raise AssertionError("mismatch code ran for a preset without [hardware.mismatch]")

    for fn in ("apply_mismatch", "channel_gains", "rx_coupling_matrix", "board_errors"):
        monkeypatch.setattr(hardware, fn, refuse)
    assert IDEAL.hardware.mismatch is None
    np.testing.assert_array_equal(cell_vector(IDEAL, noise=True), before)
    monkeypatch.undo()
    # zero spreads and no coupling: the stage runs and changes no bit
    zero = dataclasses.replace(IDEAL, hardware=dataclasses.replace(IDEAL.hardware, mismatch=Mismatch(board_seed=1)))
    np.testing.assert_array_equal(cell_vector(zero, noise=True), before)


def test_mismatch_raises_the_azimuth_side_lobes():
    ideal = sidelobe_db(cell_vector(IDEAL), IDEAL)
    uncal = sidelobe_db(cell_vector(UNCAL), IDEAL)
    assert ideal == pytest.approx(-13.26, abs=0.3)     # the uniform 86-element row (no taper)
    # the board of awr2243_cascade_uncal, target at 10 deg: measured -13.3 -> -5.2 dB (docs/radar.md); boards
    # 0-4 of the same spreads give -7.6, -11.5, -6.5, -5.7, -9.7 dB
    assert uncal == pytest.approx(-5.2, abs=0.3) and uncal > ideal + 7.5, (ideal, uncal)


@pytest.mark.parametrize("table, message", [
    ("[hardware.mismatch]\ntx_gain_db_sd = 1.0", "[hardware.mismatch] missing required key 'board_seed'"),
    ("[hardware.mismatch]\nboard_seed = 1\nrx_gain_db_sd = -1.0", "[hardware.mismatch.rx_gain_db_sd] must be >= 0"),
    ("[hardware.mismatch]\nboard_seed = 1\nchips = 5", "[hardware.mismatch.chips] 5 chips do not divide"),
    ("[hardware.mismatch]\nboard_seed = 1\nrx_coupling_db = 3.0", "[hardware.mismatch.rx_coupling_db] must be <="),
    ("[hardware.mismatch]\nboard_seed = 1\ntx_gain_sd = 1.0", "unknown key 'tx_gain_sd'"),
])
def test_bad_mismatch_tables_give_one_line_errors(tmp_path, table, message):
    text = (load_preset.__globals__["PRESET_DIR"] / "cascade.toml").read_text() + "\n" + table + "\n"
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as e:
        load_preset(f)
    assert message in str(e.value) and "\n" not in str(e.value) and "bad.toml" in str(e.value)


def test_radar_info_prints_the_mismatch(capsys):
    from simtest.cli import main

    assert main(["radar-info", "awr2243_cascade_uncal"]) == 0
    out = capsys.readouterr().out
    assert "mismatch (board_seed 2243, 4 chips)" in out and "rx coupling -25 dB" in out
    assert main(["radar-info", "awr2243_cascade"]) == 0
    assert "mismatch" not in capsys.readouterr().out


def test_linear_stages_carry_the_mismatch_and_its_adjoint():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((UNCAL.n_virtual, 4, 8)) + 1j * rng.standard_normal((UNCAL.n_virtual, 4, 8))
    y = rng.standard_normal(x.shape) + 1j * rng.standard_normal(x.shape)
    out, stages = hardware.hardware_stages(x.astype(np.complex64), only(BARE), np.random.default_rng(0))
    np.testing.assert_allclose(stages.apply(x), out, rtol=1e-5, atol=1e-5)
    # dot-product test over the reals: Re<A x, y> = Re<x, A^H y>
    assert np.vdot(y, stages.apply(x)).real == pytest.approx(np.vdot(stages.adjoint(y), x).real, rel=1e-12)
