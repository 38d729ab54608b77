"""The numpy half of a calibration step: paths -> RDM, and its adjoint. Pure functions on arrays.

Forward, exactly as :class:`~simtest.radar.simulator.RadarSimulator` (the same functions in the
same order, so the same rng gives the same map)::

    a [P] -> synthesize_adc -> + thermal noise -> hardware -> range_doppler -> X [C, R, D]
          -> P[r, d] = sum_c |X[c, r, d]|^2 -> dB

Adjoint. For a real loss L and a complex variable z the gradient is carried as
``g_z = dL/dRe z + j dL/dIm z``; for a complex-linear map y = M z it is g_z = M^H g_y. The path
signal enters the cube linearly (synthesis, phase noise, IF filters, windows and FFTs), the IQ
image real-linearly, and the ADC is taken as the identity (straight-through: its step is far
below the signal, and clipping has no useful derivative), so

    g_X = 2 dL/dP X,   g_adc = W_S F_S^H W_K F_K (ifftshift g_X^T),
    g_a[p] = sum_c conj(w1[p, c]) NUFFT2(g_adc[c])(k a_p + s b_p)

where w1 is a path's per-channel weight for a = 1 and NUFFT2 the type-2 non-uniform FFT
(FINUFFT), the adjoint of the type-1 sum the synthesis uses (plus one term per Taylor order of
the range-migration cross term, as in the synthesis). ``tests/test_calibrate.py`` checks
every adjoint by the dot-product test <M x, y> = <x, M^H y>.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from simtest.radar.hardware import LinearStages, hardware_stages
from simtest.radar.paths import RadarPaths
from simtest.radar.presets import RadarPreset
from simtest.radar.processing import integrate, range_doppler, window
from simtest.radar.synthesis import _channel_weights, synthesize_adc, thermal_noise

NUFFT_EPS = 1e-9
CHANNEL_CHUNK = 16   # channels per type-2 NUFFT call (memory: chunk x paths complex128)


@dataclasses.dataclass
class FrameTail:
    """One frame's forward state, kept for the adjoint and for finite differences of the hardware."""

    paths: RadarPaths          # the frame's paths (after the diffuse merge), P rows
    adc_paths: np.ndarray      # [C, K, S] complex64 noise-free path signal
    rd: np.ndarray             # [C, R, D] complex64 RD cube
    power_w: np.ndarray        # [R, D] float32 integrated power
    stages: LinearStages


def noise_and_hardware(adc_paths: np.ndarray, preset: RadarPreset, rng: np.random.Generator):
    """Thermal noise then the hardware chain, as the simulator: -> (ADC cube [C, K, S], LinearStages)."""
    adc = adc_paths + thermal_noise(preset, rng)
    return hardware_stages(adc, preset, rng)


def forward(paths: RadarPaths, preset: RadarPreset, rng: np.random.Generator) -> FrameTail:
    """Paths -> RD cube and integrated power, the simulator's chain (noise and hardware from ``rng``)."""
    adc_paths = synthesize_adc(paths, preset)
    adc, stages = noise_and_hardware(adc_paths, preset, rng)
    rd = range_doppler(adc)
    return FrameTail(paths=paths, adc_paths=adc_paths, rd=rd, power_w=integrate(rd), stages=stages)


def power_from_cache(adc_paths: np.ndarray, preset: RadarPreset, rng: np.random.Generator) -> np.ndarray:
    """[R, D] integrated power for cached path signal [C, K, S] under another preset (hardware FD)."""
    adc, _ = noise_and_hardware(adc_paths, preset, rng)
    return integrate(range_doppler(adc))


def range_doppler_adjoint(g_rd: np.ndarray) -> np.ndarray:
    """Adjoint of :func:`~simtest.radar.processing.range_doppler`: g [C, R, D] -> g [C, K, S] (complex128)."""
    C, S, K = g_rd.shape
    g = np.fft.ifftshift(np.asarray(g_rd, dtype=np.complex128).transpose(0, 2, 1), axes=1)
    g = np.fft.fft(g, axis=1)                       # adjoint of K ifft over slow time
    g = g * window(K)[None, :, None]
    g = S * np.fft.ifft(g, axis=2)                  # adjoint of fft over fast time
    return g * window(S)[None, None, :]


def synthesis_adjoint(paths: RadarPaths, preset: RadarPreset, g_adc: np.ndarray, eps: float = NUFFT_EPS) -> np.ndarray:
    """Adjoint of :func:`~simtest.radar.synthesis.synthesize_adc` in ``paths.a``: g [C, K, S] -> g_a [P].

    Mirrors the synthesis term by term: the type-1 sum of the centred modes becomes a type-2
    NUFFT with the opposite sign, and each Taylor order n of the migration cross term
    (strength coef_n, grid factor zn real) adds conj(coef_n) NUFFT2(zn g).
    """
    import finufft

    from simtest.radar.synthesis import _tx_of_channel, migration_orders, path_amplitudes

    out = np.zeros(len(paths), complex)
    if not len(paths):
        return out
    ones = dataclasses.replace(paths, a=np.ones(len(paths), complex))
    parts = _channel_weights(ones, preset)
    if parts is None:
        return out
    w1, f_d, f_fast, g = parts
    C, K, S = preset.n_virtual, preset.chirps_per_tx, preset.samples_per_chirp
    kc, sc = (K - 1) / 2, (S - 1) / 2
    mu = _tx_of_channel(preset) / preset.n_tx
    a = 2 * np.pi * (np.mod(-f_d * preset.chirp_repetition_s + g * (sc / (2 * np.pi)) + 0.5, 1.0) - 0.5)
    b = 2 * np.pi * (np.mod(f_fast / preset.sample_rate_hz + g * (kc / (2 * np.pi)) + 0.5, 1.0) - 0.5)
    w1 = w1 * np.exp(1j * np.outer(g * sc, mu - kc)) * np.exp(1j * (K // 2 * a + S // 2 * b))[:, None]
    moving = np.flatnonzero(g != 0)
    n_ord, Z = 0, 1.0
    if len(moving):
        kappa_max = float(np.abs(np.arange(K)[None, :] + mu[:, None] - kc).max())
        Z = kappa_max * float(np.abs(np.arange(S) - sc).max())
        n_ord = migration_orders(float(np.abs(g[moving]).max() * Z), eps)
    acc = np.zeros(len(a), complex)
    for c0 in range(0, C, CHANNEL_CHUNK):
        f = np.ascontiguousarray(g_adc[c0:c0 + CHANNEL_CHUNK], dtype=np.complex128)
        n = len(f)
        gw = finufft.nufft2d2(a, b, f, eps=eps, isign=-1, nthreads=1).reshape(n, -1).T   # [L, n]
        if n_ord:
            kappa = np.arange(K)[None, :] + mu[c0:c0 + n, None] - kc
            z = kappa[:, :, None] * ((np.arange(S) - sc)[None, None, :] / Z)
            coef = np.ones(len(moving), complex)
            zn = np.ones_like(z)
            for k in range(1, n_ord + 1):
                coef = coef * (1j * g[moving] * Z) / k
                zn = zn * z
                vals = finufft.nufft2d2(a[moving].copy(), b[moving].copy(), np.ascontiguousarray(zn * f), eps=eps,
                                        isign=-1, nthreads=1).reshape(n, -1).T
                gw[moving] += np.conj(coef)[:, None] * vals
        acc += np.einsum("lc,lc->l", gw, np.conj(w1[:, c0:c0 + n]))
    out[path_amplitudes(ones, preset) != 0] = acc   # the live paths of _channel_weights
    return out


def path_gradient(tail: FrameTail, preset: RadarPreset, g_power: np.ndarray) -> np.ndarray:
    """dL/d a [P] (as dL/dRe + j dL/dIm) of the frame's paths, from dL/dP [R, D] of its power map."""
    g_rd = 2.0 * g_power[None].astype(np.float64) * tail.rd.astype(np.complex128)
    g_adc = tail.stages.adjoint(range_doppler_adjoint(g_rd))
    return synthesis_adjoint(tail.paths, preset, g_adc)
