"""The simulator's fast paths against their obvious twins, bit for bit, at any thread count.

Threads and blocks change when the work is done, never the arithmetic of one element: the range-Doppler
cube, the truth's window kernels, a frame with its truth computed beside the synthesis, and the camera's
mean over samples must equal the straightforward formulation exactly (the store digests rest on it).
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from test_synthesis import random_paths

from simtest.radar import processing, threads
from simtest.radar.presets import load_preset
from simtest.radar.processing import hann_power_kernel, hann_power_response, range_doppler, window
from simtest.radar.simulator import RadarSimulator, frame_rng
from simtest.truth.radar import cell_truth, path_truth


def range_doppler_twin(adc: np.ndarray) -> np.ndarray:
    """Window, FFT over fast time, window, K x IFFT over slow time, fftshift, transpose: one array at a time."""
    C, K, S = adc.shape
    x = adc * window(S).astype(np.float32)[None, None, :]
    x = np.fft.fft(x, axis=2)
    x = x * window(K).astype(np.float32)[None, :, None]
    x = np.fft.ifft(x, axis=1) * K
    x = np.fft.fftshift(x, axes=1)
    return np.ascontiguousarray(x.transpose(0, 2, 1)).astype(np.complex64)


def hann_power_kernel_twin(beta: np.ndarray, n: int) -> np.ndarray:
    """The kernel's formula as whole-array expressions (no blocks, no buffers)."""
    beta = np.asarray(beta, dtype=np.float64).reshape(-1)
    r = np.arange(-1, n + 1)
    cr, sr = np.cos(np.pi * r / n)[None, :], np.sin(np.pi * r / n)[None, :]
    c, s = np.cos(np.pi / n), np.sin(np.pi / n)
    frac = np.abs(beta - np.round(beta))
    b = np.where(frac < 1e-7, beta + 1e-7, beta)
    cb, sb = np.cos(np.pi * b / n)[:, None], np.sin(np.pi * b / n)[:, None]
    inv = 1.0 / (sr * cb - cr * sb)
    i0, ip, im = inv[:, 1:-1], inv[:, 2:], inv[:, :-2]
    re = i0 - 0.5 * c * (ip + im)
    imag = 0.5 * s * (ip - im)
    return (np.sin(np.pi * b)[:, None] / n) ** 2 * (re * re + imag * imag)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("shape", [(12, 64, 256), (5, 15, 32), (1, 8, 16)])
@pytest.mark.parametrize("dtype", [np.complex64, np.complex128])
def test_range_doppler_equals_its_twin_at_any_thread_count(shape, dtype, monkeypatch):
    rng = np.random.default_rng(7)
    adc = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)).astype(dtype) * 1e-3
    ref = range_doppler_twin(adc)
    for n_threads in (1, 2, 3):
        assert same_bits(range_doppler(adc, threads=n_threads), ref)
    monkeypatch.setattr(processing, "RD_BLOCK_BYTES", 1)  # one channel a block
    assert same_bits(range_doppler(adc, threads=2), ref)


def test_range_doppler_puts_a_tone_in_its_cell():
    K, S = 16, 64
    k, s = np.arange(K)[:, None], np.arange(S)[None, :]
    adc = np.exp(2j * np.pi * (-3 * k / K + 10 * s / S))[None].astype(np.complex64)   # range bin 10, velocity +3
    p = np.abs(range_doppler(adc, threads=2)[0]) ** 2
    assert np.unravel_index(p.argmax(), p.shape) == (10, K // 2 + 3)
    assert p.max() == pytest.approx(1.0, rel=1e-5)   # unit-sum windows: a unit tone has unit peak power


@pytest.mark.parametrize("n", [256, 64, 7])
def test_hann_power_kernel_equals_its_twin_and_the_response(n, monkeypatch):
    rng = np.random.default_rng(n)
    beta = np.concatenate([rng.uniform(-3, n + 3, 3000), np.arange(-2, n + 2, dtype=float),
                           np.arange(n) + 1e-9, np.arange(n) - 1e-8, np.arange(n) + 0.5])
    ref = hann_power_kernel_twin(beta, n)
    for n_threads in (1, 2, 3):
        assert same_bits(hann_power_kernel(beta, n, threads=n_threads), ref)
    monkeypatch.setattr(processing, "KERNEL_ROWS", 37)  # blocks that do not divide the tones
    assert same_bits(hann_power_kernel(beta, n, threads=2), ref)
    # and it is the window's power response (the physics, not only the old arithmetic)
    exact = hann_power_response(np.arange(n)[None, :] - beta[:3000, None], n)
    np.testing.assert_allclose(ref[:3000], exact, rtol=1e-9, atol=1e-15)


def test_in_blocks_covers_each_index_once_and_raises_a_blocks_error():
    seen = np.zeros(1000, int)
    lock = threading.Lock()

    def fn(i, j):
        with lock:
            seen[i:j] += 1

    threads.in_blocks(fn, 1000, 33, threads=3)
    assert (seen == 1).all()

    def bad(i, j):
        if i == 99:
            raise ValueError("block 99")

    with pytest.raises(ValueError, match="block 99"):
        threads.in_blocks(bad, 200, 33, threads=2)


def test_blocks_from_a_task_beside_finish_while_this_thread_uses_the_pool():
    out = np.zeros(4000)

    def task():
        threads.in_blocks(lambda i, j: out.__setitem__(slice(i, j), np.arange(i, j)), 4000, 100, threads=2)
        return out.sum()

    wait = threads.beside(task, threads=2)
    mine = np.zeros(4000)
    threads.in_blocks(lambda i, j: mine.__setitem__(slice(i, j), 1.0), 4000, 100, threads=2)
    assert wait() == np.arange(4000).sum() and mine.sum() == 4000

    def fails():
        raise RuntimeError("truth failed")

    with pytest.raises(RuntimeError, match="truth failed"):
        threads.beside(fails, threads=2)()


@pytest.mark.parametrize("name", ["awr2243_cascade", "default"])
def test_frame_is_the_same_with_its_truth_beside_or_inline(name, monkeypatch):
    preset = load_preset(name)
    paths = random_paths(np.random.default_rng(3), 400, preset)
    T = np.eye(4)
    T[:3, 3] = (1.0, -2.0, 0.5)
    frames = []
    for n_threads in ("1", "2"):
        monkeypatch.setenv("SIMTEST_THREADS", n_threads)
        frames.append(RadarSimulator(preset).from_paths(paths, 0.0, T, frame_rng(5, 1), n_objects=4))
    a, b = frames
    assert same_bits(a.rd_cube, b.rd_cube) and same_bits(a.rdm_db, b.rdm_db)
    ref_cells, ref_paths = cell_truth(paths, preset, 4), path_truth(paths, preset, T)
    for f in frames:
        for k, v in vars(ref_cells).items():
            assert same_bits(getattr(f.cells, k), v), k
        for k, v in vars(ref_paths).items():
            assert same_bits(getattr(f.paths, k), v), k
    assert set(a.timings_s) == {"synthesis", "fft", "truth"}
    # the truth is not empty: the frame's energy sits where its paths are
    assert np.isfinite(a.cells.multipath_fraction).sum() > 0 and a.cells.energy_w.sum() > 0


@pytest.mark.parametrize("spp", range(1, 10))
def test_sample_mean_is_numpys_mean(spp):
    from simtest.camera.renderer import sample_mean

    rng = np.random.default_rng(spp)
    # magnitudes spread over 24 decades, so that any other order of the sum would change bits
    x = (rng.standard_normal((3, 20, 30, spp)) * 10.0 ** rng.integers(-12, 12, (3, 20, 30, spp))).astype(np.float32)
    assert same_bits(sample_mean(x), x.mean(axis=-1, dtype=np.float64))


def hardware_twin(adc: np.ndarray, preset, rng: np.random.Generator) -> np.ndarray:
    """The hardware chain stage after stage over the whole cube, each stage a new array."""
    import scipy.fft

    from simtest.radar import hardware as H

    hw = preset.hardware
    out = np.array(adc, copy=True)
    cdt = out.dtype
    C, K, S = adc.shape
    if hw.mismatch is not None:
        out = H.apply_mismatch(out, preset.n_tx, H.channel_gains(hw.mismatch, preset.n_tx, preset.n_rx),
                               H.rx_coupling_matrix(hw.mismatch, preset.n_tx, preset.rx_positions_m))
    if hw.coupling is not None:
        out = out + H.coupling_signal(adc.shape, preset.n_tx, preset.sample_rate_hz, preset.slope_hz_per_s,
                                      preset.fc_hz, hw.coupling, rng)
    if hw.interference is not None:
        out = out + H.common_mode_noise(adc.shape, preset.n_tx, preset.noise_power_w, hw.interference, rng)
    if hw.phase_noise is not None or hw.if_filter is not None:
        factor = np.ones((1, S))
        if hw.phase_noise is not None:
            factor = H.phase_noise_rotation(K, S, preset.sample_rate_hz, preset.slope_hz_per_s, hw.phase_noise, rng)
        if hw.if_filter is not None:
            factor = factor * H.if_response(H.beat_frequencies_hz(S, preset.sample_rate_hz), hw.if_filter)[None]
        out = scipy.fft.ifft(scipy.fft.fft(out, axis=2) * factor.astype(cdt)[None], axis=2).astype(cdt)
    if hw.iq is not None:
        gain, rot = H.iq_image(hw.iq, S, preset.sample_rate_hz)
        im = np.conj(out) if rot is None else np.conj(out) * rot.astype(cdt)[None, None, :]
        out = out + im * cdt.type(gain)
    if hw.adc is not None:
        out = H.quantise(out, hw.adc)
    return out


@pytest.mark.parametrize("name", ["awr2243_cascade", "awr2243_cascade_uncal"])
@pytest.mark.parametrize("dtype", [np.complex64, np.complex128])
def test_hardware_chain_in_blocks_equals_stage_after_stage(name, dtype, monkeypatch):
    from simtest.radar import hardware

    preset = load_preset(name)
    shape = (preset.n_virtual, 16, preset.samples_per_chirp)   # fewer chirps: the same chain, a smaller cube
    rng = np.random.default_rng(11)
    adc = ((rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) * 3e-5).astype(dtype)
    ref = hardware_twin(adc, preset, np.random.default_rng(2))
    assert not np.array_equal(ref, adc)
    for n_threads in ("1", "2", "3"):
        monkeypatch.setenv("SIMTEST_THREADS", n_threads)
        assert same_bits(hardware.apply_hardware(adc, preset, np.random.default_rng(2)), ref)
    monkeypatch.setattr(hardware, "HARDWARE_BLOCK_BYTES", 1)   # a channel a block
    assert same_bits(hardware.apply_hardware(adc, preset, np.random.default_rng(2)), ref)


def test_write_behind_keeps_order_and_raises_a_writes_error(monkeypatch):
    from simtest.pipeline import WriteBehind

    for n_threads in ("1", "2"):
        monkeypatch.setenv("SIMTEST_THREADS", n_threads)
        done = []
        with WriteBehind() as behind:
            for i in range(5):
                behind.put(done.append, i)
        assert done == list(range(5))

        def fails(i):
            raise OSError(f"disk full at {i}")

        with pytest.raises(OSError, match="disk full at 0"), WriteBehind() as behind:
            behind.put(fails, 0)
            behind.put(done.append, 99)   # the error of the write before is raised here, or on leaving
        assert 99 not in done


def test_store_records_are_the_same_at_any_thread_count(tmp_path, monkeypatch):
    import hashlib
    import json

    import zarr

    from simtest.store import SequenceWriter

    preset = load_preset("default")
    frame = RadarSimulator(preset).from_paths(random_paths(np.random.default_rng(1), 50, preset), 0.0, np.eye(4),
                                              frame_rng(0, 0), n_objects=4)
    records = []
    for n_threads in ("1", "2"):
        monkeypatch.setenv("SIMTEST_THREADS", n_threads)
        root = tmp_path / f"s{n_threads}"
        w = SequenceWriter(root, {"scene_sha256": "0" * 64, "seed": 0, "n_frames": 2}, preset)
        w.declare_radar(2)
        for i in range(2):
            w.write_radar_frame(i, frame)
        w.close()
        rec = [json.loads((root / "frames" / "radar" / f"{i:06d}.json").read_text()) for i in range(2)]
        for r in rec:
            r.pop("timings_s")
        records.append(rec)
        assert same_bits(zarr.open_group(root / "data.zarr", mode="r")["radar/rd_cube"][1], frame.rd_cube)
        # the record's digest is the SHA-256 of the array's bytes
        assert rec[1]["digests"]["radar/rd_cube"] == hashlib.sha256(frame.rd_cube.tobytes()).hexdigest()
    assert records[0] == records[1]


def test_srgb_encoding_in_blocks_is_the_whole_image_encoding(monkeypatch):
    from simtest.camera import renderer

    rng = np.random.default_rng(4)
    img = rng.uniform(-0.2, 1.3, (61, 47, 3))
    img[0, :4, 0] = (0.0031308, 0.0031309, 1.0, 0.0)
    ref = renderer._srgb_u8(img)
    assert ref[0, 3, 0] == 0 and ref[0, 2, 0] == 255 and ref.max() == 255 and ref.min() == 0
    for n_threads in ("1", "2", "3"):
        monkeypatch.setenv("SIMTEST_THREADS", n_threads)
        assert same_bits(renderer._linear_to_srgb_u8(img), ref)
        assert same_bits(renderer._linear_to_srgb_u8(img.transpose(1, 0, 2)), renderer._srgb_u8(img.transpose(1, 0, 2)))
    monkeypatch.setattr(renderer, "SRGB_BLOCK", 1)
    assert same_bits(renderer._linear_to_srgb_u8(img), ref)
