"""FMCW TDM-MIMO beat-signal synthesis from propagation paths.

Signal model (IF = TX x conj(RX), complex sampling), for path p, TX slot m, RX n,
chirp k and fast-time sample s::

    x = A_p exp(j2pi fc tau_p) exp(-j2pi (u_t.p_m + u_r.p_n)/lambda)
          exp(-j2pi f_D,p t_slow[k, m]) exp(j2pi (S tau_p - f_D,p) t_fast[s])

with t_slow = (k n_tx + m) T_chirp (each TX in its own slot), t_fast = s / fs, and
A_p = sqrt(P_t G_t(u_t) G_r(u_r)) a_p. A shrinking path (approaching target, f_D > 0)
makes the slow-time phase fall, which the Doppler processing maps to positive velocity.
Paths whose beat frequency falls outside [0, fs) are removed, as an IF filter would.

Motion inside the frame (paths with ``delay_rate``, d tau / dt): each chirp sees the delay at
its own time, tau_p(t) = tau_p + tau_dot_p t to first order, so the beat frequency drifts across
the frame (range migration) and the signal gains the cross term
exp(j2pi S tau_dot_p t_slow[k, m] t_fast[s]). (The carrier term fc tau_dot t is the Doppler
term already, fc tau_dot = -f_D. Left out: S tau_dot t_fast^2, at most 2 pi x the migration in
bins x T_chirp / T_frame, 0.016 rad for half a bin on ``default``.)

The sum over paths is a type-1 non-uniform FFT (FINUFFT); with migration the cross term is
expanded in Chebyshev polynomials (Jacobi-Anger) about the centre of the (chirp, sample) grid, each order one more
NUFFT over the same points, with as many orders as the bound on the remainder asks
(:func:`migration_orders`). A dense product per chirp and the obvious loop over paths are
its test twins (``tests/test_synthesis.py``); the dense twin evaluates the cross term exactly.
"""

from __future__ import annotations

import os

import numpy as np

from simtest.radar.paths import RadarPaths
from simtest.radar.presets import RadarPreset
from simtest.radar.threads import THREADS_ENV, in_blocks, synthesis_threads  # noqa: F401 - re-exported


def element_gain(u_radar: np.ndarray, preset: RadarPreset, peak_gain_dbi: float) -> np.ndarray:
    """Power gain [P] of one antenna element toward unit directions [P, 3] (radar frame).

    G(psi) = G0 cos(psi)^q in front of the array (psi from boresight), 0 behind it; with the
    preset's ``[hardware.antenna] pattern_floor_db`` F, G0 max(cos(psi)^q, 10^(F/10)) in front.
    """
    cos = np.clip(u_radar[:, 0], 0.0, 1.0)
    shape = cos ** preset.pattern_exponent
    hw = preset.hardware
    if hw is not None and hw.antenna is not None:
        shape = np.where(u_radar[:, 0] >= 0.0, np.maximum(shape, 10 ** (hw.antenna.pattern_floor_db / 10)), 0.0)
    return 10 ** (peak_gain_dbi / 10) * shape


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
    # the TX and RX factors apart: n_tx + n_rx exponentials per path instead of n_tx n_rx
    e_tx = np.exp(-1j * k * (paths.u_tx_radar @ preset.tx_positions_m.T))  # [P, n_tx]
    e_rx = np.exp(-1j * k * (paths.u_rx_radar @ preset.rx_positions_m.T))  # [P, n_rx]
    return (e_tx[:, :, None] * e_rx[:, None, :]).reshape(len(paths), -1)


def slow_time_s(preset: RadarPreset) -> np.ndarray:
    """[n_tx, chirps_per_tx] start time of each chirp relative to the frame start."""
    k = np.arange(preset.chirps_per_tx)
    m = np.arange(preset.n_tx)
    return (k[None, :] * preset.n_tx + m[:, None]) * preset.chirp_period_s


ORDER_EPS = 1e-6  # accuracy of the migration orders, relative to the moving paths' amplitudes (module doc)


def _channel_factors(paths: RadarPaths, preset: RadarPreset):
    """Live paths' weights as factors: amp [P] (live only), e_tx [n_tx, P] (array and TDM-slot phases of each
    TX), e_rx [n_rx, P], f_D, f_fast, g [P]; w[p, tx n_rx + rx] = amp e_tx[tx, p] e_rx[rx, p]. None when no
    path is in band."""
    amp = path_amplitudes(paths, preset) if len(paths) else np.zeros(0, complex)
    live = amp != 0
    if not live.any():
        return None
    k = 2 * np.pi / preset.wavelength_m
    f_d = paths.doppler_hz[live]
    f_fast = preset.slope_hz_per_s * paths.tau_s[live] - f_d
    # TX slot m of each repetition starts m T_chirp late: a per-path, per-TX phase
    slot = -2 * np.pi * np.mod(np.outer(np.arange(preset.n_tx) * preset.chirp_period_s, f_d), 1.0)
    e_tx = _exp_blocks(1j, slot - k * (preset.tx_positions_m @ paths.u_tx_radar[live].T))   # [n_tx, P]
    e_rx = _exp_blocks(-1j * k, preset.rx_positions_m @ paths.u_rx_radar[live].T)           # [n_rx, P]
    g = migration_rate(paths, preset)[live]
    return amp[live], e_tx, e_rx, f_d, f_fast, g


EXP_BLOCK = 1 << 14  # elements per block of _exp_blocks and _outer_channels


def _exp_blocks(c: complex, x: np.ndarray) -> np.ndarray:
    """``np.exp(c * x)`` for real ``x`` [n, P], in blocks over the threads (the same per element, so the same bits)."""
    out = np.empty(x.shape, complex)
    flat_x, flat = x.reshape(-1), out.reshape(-1)

    def block(i: int, j: int) -> None:
        np.exp(c * flat_x[i:j], out=flat[i:j])

    in_blocks(block, flat_x.size, EXP_BLOCK)
    return out


def _channel_weights(paths: RadarPaths, preset: RadarPreset):
    """Live paths' per-channel weights w [P, C] (amplitude, array and TDM-slot phases), f_D, f_fast and g [P].

    g is the migration cross-term rate [rad per chirp and sample]: the phase of path p at chirp
    k, sample s of TX m gains g (k + m / n_tx) s (module doc). None when no path is in band.
    (w is the transpose of a channel-major [C, P] array.)
    """
    parts = _channel_factors(paths, preset)
    if parts is None:
        return None
    amp, e_tx, e_rx, f_d, f_fast, g = parts
    return _outer_channels(amp[None, :] * e_tx, e_rx).T, f_d, f_fast, g


def _outer_channels(left: np.ndarray, e_rx: np.ndarray, dtype=np.complex128) -> np.ndarray:
    """[C, P] channel-major weights left[tx, p] e_rx[rx, p], channel c = tx n_rx + rx."""
    n_tx, P = left.shape
    out = np.empty((n_tx, len(e_rx), P), dtype)

    def tx(i: int, j: int) -> None:
        np.multiply(left[i:j, None, :], e_rx[None, :, :], out=out[i:j])

    in_blocks(tx, n_tx, max(1, EXP_BLOCK // max(1, len(e_rx) * P)))
    return out.reshape(n_tx * len(e_rx), P)


def migration_rate(paths: RadarPaths, preset: RadarPreset) -> np.ndarray:
    """[P] g = 2 pi S tau_dot T_rep / fs [rad per chirp and sample]; 0 where delays are frozen."""
    if paths.delay_rate is None:
        return np.zeros(len(paths))
    return 2 * np.pi * preset.slope_hz_per_s * paths.delay_rate * preset.chirp_repetition_s / preset.sample_rate_hz


def migration_bins(paths: RadarPaths, preset: RadarPreset) -> np.ndarray:
    """[P] range migration across the frame's K chirps [range bins]: S tau_dot K T_rep S_samples / fs."""
    return migration_rate(paths, preset) * preset.chirps_per_tx * preset.samples_per_chirp / (2 * np.pi)


def _tx_of_channel(preset: RadarPreset) -> np.ndarray:
    """[C] TX slot m of each virtual channel."""
    return np.repeat(np.arange(preset.n_tx), preset.n_rx)


def chebyshev_orders(x_max: float, eps: float) -> int:
    """Chebyshev orders N of exp(i x z), |z| <= 1, |x| <= x_max, so that the tail is below eps.

    |J_n(x)| <= (x/2)^n / n!, so the tail sum_{n > N} 2 |J_n(x)| is at most
    2 (x/2)^(N+1) e^(x/2) / (N+1)!: half the Taylor series' growth per order.
    """
    if x_max <= 0:
        return 0
    h = x_max / 2
    n, term = 0, 2 * h * np.exp(h)
    while term > eps and n < 60:
        n += 1
        term *= h / (n + 1)
    return n


def migration_orders(x_max: float, eps: float) -> int:
    """Taylor orders N so that the remainder of exp(i z), |z| <= x_max, is below eps: x^(N+1) e^x / (N+1)! <= eps."""
    if x_max <= 0:
        return 0
    n, term = 0, x_max * np.exp(x_max)
    while term > eps and n < 60:
        n += 1
        term *= x_max / (n + 1)
    return n


# NUFFT accuracy (relative l2) by output precision. A complex64 cube is a frame's ADC: 1e-6 puts the
# transform's error 126 dB under the strongest return and 68 dB under the thermal noise of one RD cell
# in the worst cell of a street_canyon cascade frame (strongest cell 58 dB over that noise), so a return
# up to ~100 dB over the noise still leaves it 20 dB under (1e-9 bought nothing there: the stored cube's
# complex64 rounding, 6e-8, lies between the two and both sit far under the noise); 1e-6 against 1e-9
# takes 0.31 s against 0.48 s of CPU on one thread for 2e4 paths x 192 channels. A complex128 cube
# (references, adjoint checks) keeps 1e-9.
NUFFT_EPS = {np.dtype(np.complex64): 1e-6, np.dtype(np.complex128): 1e-9}


def _finufft():
    """The finufft module, its OpenMP threads told to sleep, not spin, while they wait.

    FINUFFT ships its own libgomp, which reads ``OMP_WAIT_POLICY`` once, when it loads: with the
    default (spinning) policy two threads on a machine whose cores are busy with other work run
    3-6x slower than one; passive waiting costs nothing on an idle machine. Only that library's
    copy sees the setting: the variable is restored once it has loaded.
    """
    import sys

    if "finufft" in sys.modules:
        return sys.modules["finufft"]
    old = os.environ.get("OMP_WAIT_POLICY")
    os.environ["OMP_WAIT_POLICY"] = old or "PASSIVE"
    try:
        import finufft
    finally:
        if old is None:
            del os.environ["OMP_WAIT_POLICY"]
    return finufft


def synthesize_adc(paths: RadarPaths, preset: RadarPreset, dtype=np.complex64, eps: float | None = None,
                   threads: int | None = None) -> np.ndarray:
    """Noise-free ADC cube [C, chirps_per_tx, samples_per_chirp] in sqrt(W).

    Per channel c the cube is a sum of 2-D complex tones over (chirp k, sample s),
    x[c, k, s] = sum_p w[p, c] exp(i (k a_p + s b_p)), with a_p = -2 pi f_D T_rep and
    b_p = 2 pi (S tau - f_D) / fs: exactly a type-1 non-uniform FFT. FINUFFT evaluates it
    to relative accuracy ``eps`` in O(P + K S log(K S)) per channel instead of the
    O(P K S) of the direct sum (60x faster at 2e4 paths), so synthesis stays a small part
    of a frame whatever the path count.

    Migrating paths (g != 0, :func:`migration_rate`) carry exp(i g (k + mu_m) s), mu_m = m / n_tx.
    With kappa = k + mu_m - k_c and sigma = s - s_c about the grid centre (k_c, s_c), it is
    exp(i g s_c (mu_m - k_c)) exp(i k g s_c) exp(i s g k_c) exp(i g sigma kappa): the linear parts
    move the tone, and with z = sigma kappa / Z in [-1, 1] (Z = max |sigma kappa|) and x = g Z,
    exp(i x z) = sum_n i^n (2 - [n = 0]) J_n(x) T_n(z) (Jacobi-Anger, Chebyshev polynomials T_n):
    order n is one NUFFT of the migrating paths with strengths w i^n (2 - [n = 0]) J_n(x_p),
    multiplied by T_n(z). Orders stop where the tail bound (:func:`chebyshev_orders`) falls below
    ``max(eps, ORDER_EPS)`` of the moving paths' amplitudes, and those NUFFTs run at that accuracy
    (the cube is complex64: 6e-8), with FINUFFT's smaller upsampling factor 1.25: orders 0-4 at
    10 m/s on ``default`` (|x| = 0.27), none for a static scene. (The cell truth expands the same
    factor in its Taylor series, which separates in sigma and kappa.)

    ``eps`` defaults to :data:`NUFFT_EPS` of ``dtype`` (1e-6 for a frame's complex64 cube, chosen from
    its dynamic range; 1e-9 for complex128); ``threads`` to :func:`synthesis_threads`, which changes
    the time, never the cube.
    """
    C, K, S = preset.n_virtual, preset.chirps_per_tx, preset.samples_per_chirp
    parts = _channel_factors(paths, preset)
    if parts is None:
        return np.zeros((C, K, S), dtype=dtype)
    finufft = _finufft()
    eps = NUFFT_EPS.get(np.dtype(dtype), min(NUFFT_EPS.values())) if eps is None else eps
    nthreads = synthesis_threads() if threads is None else max(1, int(threads))
    # FINUFFT spreads each transform of a batch on one thread, the threads sharing out the batch:
    # the bits do not depend on nthreads
    opts = dict(isign=1, nthreads=nthreads)
    amp, e_tx, e_rx, f_d, f_fast, g = parts
    kc, sc = (K - 1) / 2, (S - 1) / 2
    n_tx = preset.n_tx
    mu = np.arange(n_tx) / n_tx                                  # TX slot offset of each TX [chirps]
    # phases per chirp and per sample in float64, wrapped (they are periodic in 2 pi); the
    # migration's linear parts shift the tones and add a per-channel constant phase
    a = 2 * np.pi * (np.mod(-f_d * preset.chirp_repetition_s + g * (sc / (2 * np.pi)) + 0.5, 1.0) - 0.5)
    b = 2 * np.pi * (np.mod(f_fast / preset.sample_rate_hz + g * (kc / (2 * np.pi)) + 0.5, 1.0) - 0.5)
    moving = np.flatnonzero(g != 0)
    # FINUFFT's modes run -N/2 .. N/2-1; shift them to 0 .. N-1 (a per-path phase)
    left = (amp * np.exp(1j * (K // 2 * a + S // 2 * b)))[None, :] * e_tx      # [n_tx, P]
    if len(moving):
        left[:, moving] *= np.exp(1j * np.outer(mu - kc, g[moving] * sc))
    w = _outer_channels(left, e_rx)                              # [C, P], channel-major as FINUFFT takes it
    if len(moving) == len(g):
        adc = np.zeros((C, K, S), complex)
    else:
        still = np.flatnonzero(g == 0) if len(moving) else slice(None)
        ws = np.ascontiguousarray(w[:, still]) if len(moving) else w
        adc = finufft.nufft2d1(a[still], b[still], ws, n_modes=(K, S), eps=eps, **opts).reshape(C, K, S)
    if len(moving):
        from scipy.special import jv

        mu_c = np.repeat(mu, preset.n_rx)                           # [C]
        kappa = np.arange(K)[None, :] + mu_c[:, None] - kc          # [C, K]
        sigma = np.arange(S) - sc                                   # [S]
        Z = float(np.abs(kappa).max() * np.abs(sigma).max())
        x = g[moving] * Z
        eps_ord = max(eps, ORDER_EPS)
        n_ord = chebyshev_orders(float(np.abs(x).max()), eps_ord)
        z = kappa[:, :, None] * (sigma[None, None, :] / Z)          # [C, K, S] in [-1, 1]
        plan = finufft.Plan(1, (K, S), n_trans=C, eps=eps_ord, upsampfac=1.25, **opts)
        plan.setpts(a[moving].copy(), b[moving].copy())
        wm = np.ascontiguousarray(w[:, moving])
        t_prev, t_n = np.ones_like(z), z
        for n in range(n_ord + 1):
            # Jacobi-Anger: exp(i x z) = sum_n i^n (2 - [n = 0]) J_n(x) T_n(z), J_n(-x) = (-1)^n J_n(x)
            coef = (1j**n) * (1.0 if n == 0 else 2.0) * jv(n, x)
            t = t_prev if n == 0 else t_n
            adc += t * plan.execute(wm * coef[None, :]).reshape(C, K, S)
            if n >= 1:
                t_prev, t_n = t_n, 2 * z * t_n - t_prev
    return adc.astype(dtype)


def synthesize_adc_direct(paths: RadarPaths, preset: RadarPreset, dtype=np.complex64) -> np.ndarray:
    """The same sum as dense products, chirp by chirp: [C_m x P] @ [P x S]; reference and benchmark.

    The migration cross term is evaluated exactly (no series): chirp k of TX m has the
    per-path beat phase rate b_p + g_p (k + m / n_tx).
    """
    C, K, S = preset.n_virtual, preset.chirps_per_tx, preset.samples_per_chirp
    parts = _channel_weights(paths, preset)
    if parts is None:
        return np.zeros((C, K, S), dtype=dtype)
    w, f_d, f_fast, g = parts
    e_chirp = np.exp(-2j * np.pi * np.mod(np.outer(f_d, np.arange(K) * preset.chirp_repetition_s), 1.0))
    b = 2 * np.pi * np.mod(f_fast / preset.sample_rate_hz, 1.0)
    s = np.arange(S)
    tx = _tx_of_channel(preset)
    if not np.any(g):
        e_fast = np.exp(1j * np.outer(b, s))
        left = (w[:, :, None] * e_chirp[:, None, :]).reshape(len(w), C * K).astype(dtype)
        return (left.T @ e_fast.astype(dtype)).reshape(C, K, S)
    out = np.zeros((C, K, S), dtype=dtype)
    for m in range(preset.n_tx):
        ch = tx == m
        for k in range(K):
            e_fast = np.exp(1j * np.outer(b + g * (k + m / preset.n_tx), s))
            out[ch, k] = ((w[:, ch] * e_chirp[:, k:k + 1]).T @ e_fast).astype(dtype)
    return out


def thermal_noise(preset: RadarPreset, rng: np.random.Generator, dtype=np.complex64) -> np.ndarray:
    """Complex white Gaussian noise [C, K, S] of power k T F fs per sample [sqrt(W)]."""
    shape = (preset.n_virtual, preset.chirps_per_tx, preset.samples_per_chirp)
    sigma = np.sqrt(preset.noise_power_w / 2)
    # the real parts, then the imaginary parts: one draw of both is the same stream as two
    draws = rng.standard_normal((2, *shape), dtype=np.float32)
    out = np.empty(shape, dtype)
    # scaled in float64 and rounded once to the cube's precision, without a complex128 temporary
    for part, x in zip((out.real, out.imag), draws):
        np.multiply(x, sigma, out=part, dtype=np.float64, casting="same_kind")
    return out
