"""FMCW TDM-MIMO beat-signal synthesis from propagation paths.

Signal model (IF = TX x conj(RX), complex sampling), for path p, TX slot m, RX n,
chirp k and fast-time sample s::

    x = A_p exp(j2pi fc tau_p) exp(-j2pi (u_t.p_m + u_r.p_n)/lambda)
          exp(-j2pi f_D,p t_slow[k, m]) exp(j2pi (S tau_p - f_D,p) t_fast[s])

with t_slow = (k n_tx + m) T_chirp (each TX in its own slot), t_fast = s / fs, and
A_p = sqrt(P_t G_t(u_t) G_r(u_r)) a_p. A shrinking path (approaching target, f_D > 0)
makes the slow-time phase fall, which the Doppler processing maps to positive velocity.
Paths whose beat frequency falls outside [0, fs) are removed, as an IF filter would.

The sum over paths is a type-1 non-uniform FFT (FINUFFT); a dense matrix product and the
obvious loop over paths are its test twins (``tests/test_synthesis.py``).
"""

from __future__ import annotations

import numpy as np

from simtest.radar.paths import RadarPaths
from simtest.radar.presets import RadarPreset


def element_gain(u_radar: np.ndarray, preset: RadarPreset, peak_gain_dbi: float) -> np.ndarray:
    """Power gain [P] of one antenna element toward unit directions [P, 3] (radar frame).

    G(psi) = G0 cos(psi)^q in front of the array (psi from boresight), 0 behind it.
    """
    cos = np.clip(u_radar[:, 0], 0.0, 1.0)
    return 10 ** (peak_gain_dbi / 10) * cos ** preset.pattern_exponent


def in_band(paths: RadarPaths, preset: RadarPreset) -> np.ndarray:
    """[P] True for paths whose beat frequency lies in the IF band [0, fs)."""
    f_beat = preset.slope_hz_per_s * paths.tau_s - paths.doppler_hz
    return (f_beat >= 0) & (f_beat < preset.sample_rate_hz)


def path_amplitudes(paths: RadarPaths, preset: RadarPreset) -> np.ndarray:
    """[P] complex amplitude A_p exp(j2pi fc tau_p) at the ADC [sqrt(W)], zero out of band."""
    gain = element_gain(paths.u_tx_radar, preset, preset.tx_gain_dbi) * element_gain(
        paths.u_rx_radar, preset, preset.rx_gain_dbi)
    amp = np.sqrt(preset.tx_power_w * gain) * paths.a
    return np.where(in_band(paths, preset), amp * np.exp(1j * paths.carrier_phase(preset.fc_hz)), 0.0)


def spatial_phases(paths: RadarPaths, preset: RadarPreset) -> np.ndarray:
    """[P, C] virtual-channel phase factors; channel c = tx * n_rx + rx."""
    k = 2 * np.pi / preset.wavelength_m
    ph_tx = paths.u_tx_radar @ preset.tx_positions_m.T  # [P, n_tx]
    ph_rx = paths.u_rx_radar @ preset.rx_positions_m.T  # [P, n_rx]
    ph = (ph_tx[:, :, None] + ph_rx[:, None, :]).reshape(len(paths), -1)
    return np.exp(-1j * k * ph)


def slow_time_s(preset: RadarPreset) -> np.ndarray:
    """[n_tx, chirps_per_tx] start time of each chirp relative to the frame start."""
    k = np.arange(preset.chirps_per_tx)
    m = np.arange(preset.n_tx)
    return (k[None, :] * preset.n_tx + m[:, None]) * preset.chirp_period_s


def fast_time_s(preset: RadarPreset) -> np.ndarray:
    """[samples_per_chirp] sample times within a chirp."""
    return np.arange(preset.samples_per_chirp) / preset.sample_rate_hz


def _channel_weights(paths: RadarPaths, preset: RadarPreset):
    """Live paths' per-channel weights w [P, C] (amplitude, array and TDM-slot phases), f_D and f_fast [P].

    None when no path is in band.
    """
    amp = path_amplitudes(paths, preset) if len(paths) else np.zeros(0, complex)
    live = amp != 0
    if not live.any():
        return None
    sp = spatial_phases(paths.select(live), preset)
    f_d = paths.doppler_hz[live]
    f_fast = preset.slope_hz_per_s * paths.tau_s[live] - f_d
    # TX slot m of each repetition starts m T_chirp late: a per-path, per-TX phase
    slot = np.exp(-2j * np.pi * np.mod(np.outer(f_d, np.arange(preset.n_tx) * preset.chirp_period_s), 1.0))
    return amp[live][:, None] * sp * np.repeat(slot, preset.n_rx, axis=1), f_d, f_fast


def synthesize_adc(paths: RadarPaths, preset: RadarPreset, dtype=np.complex64, eps: float = 1e-9) -> np.ndarray:
    """Noise-free ADC cube [C, chirps_per_tx, samples_per_chirp] in sqrt(W).

    Per channel c the cube is a sum of 2-D complex tones over (chirp k, sample s),
    x[c, k, s] = sum_p w[p, c] exp(i (k a_p + s b_p)), with a_p = -2 pi f_D T_rep and
    b_p = 2 pi (S tau - f_D) / fs: exactly a type-1 non-uniform FFT. FINUFFT evaluates it
    to relative accuracy ``eps`` in O(P + K S log(K S)) per channel instead of the
    O(P K S) of the direct sum (60x faster at 2e4 paths), so synthesis stays a small part
    of a frame whatever the path count.
    """
    import finufft

    C, K, S = preset.n_virtual, preset.chirps_per_tx, preset.samples_per_chirp
    parts = _channel_weights(paths, preset)
    if parts is None:
        return np.zeros((C, K, S), dtype=dtype)
    w, f_d, f_fast = parts
    # phases per chirp and per sample, wrapped to [-pi, pi) in float64 (they are periodic in 2 pi)
    a = 2 * np.pi * (np.mod(-f_d * preset.chirp_repetition_s + 0.5, 1.0) - 0.5)
    b = 2 * np.pi * (np.mod(f_fast / preset.sample_rate_hz + 0.5, 1.0) - 0.5)
    # FINUFFT's modes run -N/2 .. N/2-1; shift them to 0 .. N-1
    w = w * np.exp(1j * (K // 2 * a + S // 2 * b))[:, None]
    # one thread: multithreaded type-1 spreading adds the threads' subgrids in the order they
    # finish, so the cube is not bit-reproducible (flatironinstitute/finufft#428) and would depend
    # on the core count; at a frame's path counts one thread costs at most ~10 ms (2e4 paths)
    adc = finufft.nufft2d1(a, b, np.ascontiguousarray(w.T), n_modes=(K, S), eps=eps, isign=1, nthreads=1)
    return adc.reshape(C, K, S).astype(dtype)


def synthesize_adc_direct(paths: RadarPaths, preset: RadarPreset, dtype=np.complex64) -> np.ndarray:
    """The same sum as one dense matrix product [(C K) x P] @ [P x S]; reference and benchmark."""
    C, K, S = preset.n_virtual, preset.chirps_per_tx, preset.samples_per_chirp
    parts = _channel_weights(paths, preset)
    if parts is None:
        return np.zeros((C, K, S), dtype=dtype)
    w, f_d, f_fast = parts
    e_chirp = np.exp(-2j * np.pi * np.mod(np.outer(f_d, np.arange(K) * preset.chirp_repetition_s), 1.0))
    e_fast = np.exp(2j * np.pi * np.mod(np.outer(f_fast, fast_time_s(preset)), 1.0))
    left = (w[:, :, None] * e_chirp[:, None, :]).reshape(len(w), C * K).astype(dtype)
    return (left.T @ e_fast.astype(dtype)).reshape(C, K, S)


def thermal_noise(preset: RadarPreset, rng: np.random.Generator, dtype=np.complex64) -> np.ndarray:
    """Complex white Gaussian noise [C, K, S] of power k T F fs per sample [sqrt(W)]."""
    shape = (preset.n_virtual, preset.chirps_per_tx, preset.samples_per_chirp)
    sigma = np.sqrt(preset.noise_power_w / 2)
    noise = rng.standard_normal(shape, dtype=np.float32) + 1j * rng.standard_normal(shape, dtype=np.float32)
    return (sigma * noise).astype(dtype)
