"""Receiver hardware effects on the ADC cube. Pure functions on arrays.

What a real FMCW front end adds to the ideal beat signal of :mod:`simtest.radar.synthesis`,
each effect with a physical parameter and each absent unless the preset names it (a preset
without ``[hardware]`` gives the ideal cube bit for bit). Order, as the signal flows:

0. **Channel mismatch** (``mismatch``): the board's fixed per-channel complex gain, what TI's
   cascade processing calibrates away against a corner reflector before beamforming. Channel
   c = (tx, rx) is multiplied by

       g_c = 10^((G_tx + G_rx) / 20) exp(j (phi_tx + phi_rx + L_chip(rx) - L_chip(tx)))

   with per-TX gain and phase errors G_tx ~ N(0, ``tx_gain_db_sd``^2) [dB], phi_tx ~
   N(0, ``tx_phase_deg_sd``^2), per-RX ones alike (``rx_gain_db_sd``, ``rx_phase_deg_sd``), and
   one LO phase offset L_k ~ N(0, ``chip_lo_phase_deg_sd``^2) per chip of a ``chips``-chip
   cascade: the LO of chip k reaches its transmitters and its mixers over its own routing, so the
   echo of its transmitters carries +L_k, which a mixer subtracts (IF = LO x conj(echo)), and
   its mixers' own LO adds +L_k (a channel whose TX and RX share a chip keeps no LO error). The
   TX and RX lists of the preset are in chip order, n_tx / chips transmitters
   and n_rx / chips receivers a chip (TI's MMWCAS order: master, slave 1-3, three TX and four RX
   each). Optional **mutual coupling** between neighbouring receive elements
   (``rx_coupling_db``): each RX element picks up c = 10^(rx_coupling_db/20) exp(j psi) of the
   field of each neighbour (the RX pairs at the array's smallest RX spacing), before its own
   chain's gain: x_rx <- x_rx + c sum_{neighbours j} x_j. Every error is drawn once per board
   from ``board_seed`` (:func:`board_errors`: the same board gives the same errors in every
   frame and every store; the draws are unit normals scaled by the spreads, so changing one
   spread leaves the others' errors as they were). The sources and their size: TI's cascade
   application note SPRACV2 (AWR1843, AWR2243; November 2020) names
   the PCB routing imbalance of the 80 GHz TX and RX lines and of the 20 GHz LO distribution,
   and the devices' manufacturing variability, as the cause of inter-channel imbalances across
   the devices of a cascade, which customers measure in a factory calibration and compensate in
   the field; TI's calibration note (SPRACF4C, section 3.8 "TX Power Calibration", 3.9 "RX Gain
   Calibration", 4 "Impact of Calibration on Gain and Phase") says that RX gain and TX power
   differ from device to device with process and temperature, and that some gain differences
   remain after the on-chip calibration, for the application to account for. Neither gives a
   distribution; the spreads of ``awr2243_cascade_uncal`` (1 dB per TX and per RX, 20 deg per TX
   and per RX, 30 deg per chip LO, -25 dB neighbour coupling) are chosen as an uncalibrated
   board of that kind, not measured on one. Applied to the cube as it reaches the hardware chain,
   so it multiplies the front-end noise too: right for the RX chain (its noise is referred to
   the LNA input and its gain error scales signal and noise alike), an approximation for the TX
   errors (a TX's gain moves the floor of its n_rx channels with its signal; SNR per channel is
   kept). The TX->RX coupling below is added after it (its per-pair phases are random already).
1. **TX->RX coupling** (``coupling``): leakage from the transmit to the receive antennas
   over the board and the radome, a tone at each coupling delay ``tau_i`` [s] with
   received power ``level_dbm`` per channel. Its slow-time phase jitters (rms
   ``jitter_rad``, held over ``jitter_hold_chirps`` chirps of one TX), which spreads it over
   Doppler with a sinc^2 envelope whose nulls sit ``chirps_per_tx / hold`` bins apart.
   **Common-mode interference** (``interference``): complex white noise shared by every RX
   channel of a TX slot, ``level_db`` over the thermal noise per sample; it integrates over
   n_tx draws, not C, so it widens the floor's spread (what real cascade floors show).
2. **LO phase noise** (``phase_noise``): the chirp-to-chirp frequency error ``df_k`` of the
   LO (rms ``freq_jitter_hz``) leaves a residual phase ``2 pi df_k tau`` after mixing with
   the echo delayed by ``tau``: range-correlated, zero at zero delay, growing with delay.
   Applied per range bin (bin r has delay tau_r = r fs / (N S)), one draw per chirp
   repetition shared by its TX slots (they are 14 us apart, short against the jitter's
   correlation time); a unit factor per bin leaves the white thermal noise white.
3. Thermal noise of the front end is added by the caller before this module runs, so it
   passes the IF filters (the LNA and mixer noise is filtered with the signal, which is what
   rolls the floor off); additive terms commute, so its place before the coupling is immaterial.
4. **IF filters** (``if_filter``): Butterworth high-pass (``highpass_hz``, order) and
   anti-alias low-pass (``lowpass_hz``, order) magnitude responses at the beat frequency of
   each range bin, f_r = r fs / N (complex sampling, beat frequencies in [0, fs)). Applied
   as a circular frequency response over fast time (the chirp is treated as one period).
5. **IQ imbalance** (``iq``): the image of every tone with power ``image_rejection_db`` below
   it (x + g conj(x) exp(j 4 pi f_m t), |g|^2 = 10^(-IRR/10)), mirrored about ``mirror_hz``
   = f_m: a tone at f has its image at 2 f_m - f. The image forms at the mixers, mirrored
   about the mixer's zero frequency; the cascade's frequency calibration (a per-channel shift
   of the beat signal, applied by the processing after the ADC so that every channel sees a
   reflector at the same range) moves tone and image together, so in the calibrated samples
   the mirror lies at that shift, f_m, not at 0 Hz. f_m = 0 is the plain image at -f.
6. **ADC** (``adc``): I and Q clipped to +-A_fs, where a full-scale complex tone has power
   ``full_scale_dbm`` (A_fs = sqrt(P_fs)), then rounded to a mid-rise grid of step
   Delta = 2 A_fs / 2^bits: quantisation noise Delta^2 / 12 per rail, white, after the filters.

The **antenna element pattern floor** (``antenna``, ``pattern_floor_db``) also lives here, as a
property of the front end: the element's power pattern cos(psi)^q (from the preset's beamwidth)
goes to zero at 90 deg off boresight, where a real patch element still has gain (its side lobes
and surface waves, typically 10-20 dB under the peak); with a floor the pattern is
max(cos(psi)^q, 10^(floor/10)) over the front half space. It acts on the paths
(:func:`simtest.radar.synthesis.element_gain`), not on the ADC cube.

Units: the cube is in sqrt(W) at the ADC as everywhere in :mod:`simtest.radar`; axis
order [channel C, chirp K, sample S], channel c = tx * n_rx + rx.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

COUPLING_PHASE_SEED = 2243   # the fixed per-pair coupling phases (see coupling_signal)


@dataclass(frozen=True)
class Coupling:
    delays_s: tuple[float, ...]     # coupling delays [s]
    levels_dbm: tuple[float, ...]   # received power of each tap per channel [dBm]
    jitter_rad: float = 0.0         # rms slow-time phase jitter [rad]
    jitter_hold_chirps: int = 1     # chirps of one TX over which the jitter is constant


@dataclass(frozen=True)
class Interference:
    level_db: float                 # common-mode noise power over the thermal noise per sample [dB]


@dataclass(frozen=True)
class PhaseNoise:
    freq_jitter_hz: float           # rms chirp-to-chirp LO frequency error [Hz]


@dataclass(frozen=True)
class IFFilter:
    highpass_hz: float | None = None
    highpass_order: int = 1
    lowpass_hz: float | None = None
    lowpass_order: int = 4


@dataclass(frozen=True)
class IQImbalance:
    image_rejection_db: float       # image power below the tone [dB]
    mirror_hz: float = 0.0          # frequency the image is mirrored about [Hz]


@dataclass(frozen=True)
class Antenna:
    pattern_floor_db: float         # lowest element power gain in front of the array, re its peak [dB]


@dataclass(frozen=True)
class ADC:
    bits: int                       # resolution of each of I and Q
    full_scale_dbm: float           # power of a full-scale complex tone [dBm]

    @property
    def full_scale(self) -> float:
        """Clip level of each rail [sqrt(W)]."""
        return math.sqrt(1e-3 * 10 ** (self.full_scale_dbm / 10))

    @property
    def step(self) -> float:
        """Quantisation step Delta [sqrt(W)]."""
        return 2 * self.full_scale / 2**self.bits


@dataclass(frozen=True)
class Mismatch:
    board_seed: int                 # draws the board's errors (module doc): one board, one seed
    tx_gain_db_sd: float = 0.0      # spread of the per-TX gain errors [dB]
    tx_phase_deg_sd: float = 0.0    # spread of the per-TX phase errors [deg]
    rx_gain_db_sd: float = 0.0      # spread of the per-RX gain errors [dB]
    rx_phase_deg_sd: float = 0.0    # spread of the per-RX phase errors [deg]
    chips: int = 1                  # chips of the cascade (TX and RX lists in chip order)
    chip_lo_phase_deg_sd: float = 0.0   # spread of the per-chip LO phase offsets [deg]
    rx_coupling_db: float | None = None  # power coupled in from each neighbouring RX element [dB]; None = none


@dataclass(frozen=True)
class BoardErrors:
    """One board's drawn errors (:func:`board_errors`)."""

    tx_gain_db: np.ndarray          # [n_tx]
    tx_phase_rad: np.ndarray        # [n_tx]
    rx_gain_db: np.ndarray          # [n_rx]
    rx_phase_rad: np.ndarray        # [n_rx]
    chip_lo_rad: np.ndarray         # [chips]
    rx_coupling: complex            # coupling coefficient c between neighbouring RX elements (0 for none)


@dataclass(frozen=True)
class Hardware:
    """The hardware model of a preset; every field None = that effect absent."""

    coupling: Coupling | None = None
    interference: Interference | None = None
    phase_noise: PhaseNoise | None = None
    if_filter: IFFilter | None = None
    iq: IQImbalance | None = None
    adc: ADC | None = None
    antenna: Antenna | None = None
    mismatch: Mismatch | None = None

    @property
    def empty(self) -> bool:
        """No effect on the ADC cube (the antenna floor acts on the paths, not here)."""
        return all(v is None for v in (self.coupling, self.interference, self.phase_noise, self.if_filter, self.iq,
                                       self.adc, self.mismatch))


def hardware_from_dict(d: dict | None) -> Hardware | None:
    """Inverse of ``dataclasses.asdict`` on a :class:`Hardware` (a store manifest's ``preset.hardware``)."""
    if d is None:
        return None
    kinds = {"coupling": Coupling, "interference": Interference, "phase_noise": PhaseNoise, "if_filter": IFFilter,
             "iq": IQImbalance, "adc": ADC, "antenna": Antenna, "mismatch": Mismatch}
    if not isinstance(d, dict) or set(d) - set(kinds):
        raise ValueError(f"hardware must be a table of {', '.join(kinds)}; got {d!r:.80}")
    parts = {}
    for key, value in d.items():
        if value is None:
            continue
        value = dict(value)
        for k in ("delays_s", "levels_dbm"):
            if k in value:
                value[k] = tuple(float(x) for x in value[k])
        parts[key] = kinds[key](**value)
    return Hardware(**parts)


def board_errors(m: Mismatch, n_tx: int, n_rx: int) -> BoardErrors:
    """The errors of board ``m.board_seed``: unit normals (and one uniform phase) scaled by the spreads.

    The draws come in a fixed order from ``default_rng(board_seed)``: n_tx TX gains, n_tx TX phases,
    n_rx RX gains, n_rx RX phases, ``chips`` LO phases, then the coupling phase psi ~ U[0, 2 pi).
    """
    if n_tx % m.chips or n_rx % m.chips:
        raise ValueError(f"mismatch: {m.chips} chips do not divide {n_tx} TX and {n_rx} RX")
    rng = np.random.default_rng(m.board_seed)
    z = rng.standard_normal(2 * n_tx + 2 * n_rx + m.chips)
    psi = rng.uniform(0.0, 2 * np.pi)
    tg, tp, rg, rp, lo = np.split(z, np.cumsum([n_tx, n_tx, n_rx, n_rx]))
    c = 0j if m.rx_coupling_db is None else 10 ** (m.rx_coupling_db / 20) * complex(np.exp(1j * psi))
    return BoardErrors(tx_gain_db=tg * m.tx_gain_db_sd, tx_phase_rad=np.radians(tp * m.tx_phase_deg_sd),
                       rx_gain_db=rg * m.rx_gain_db_sd, rx_phase_rad=np.radians(rp * m.rx_phase_deg_sd),
                       chip_lo_rad=np.radians(lo * m.chip_lo_phase_deg_sd), rx_coupling=c)


def channel_gains(m: Mismatch, n_tx: int, n_rx: int) -> np.ndarray:
    """[C] complex gain g_c of each virtual channel c = tx n_rx + rx (module doc), coupling left out."""
    e = board_errors(m, n_tx, n_rx)
    chip_tx = np.arange(n_tx) // (n_tx // m.chips)
    chip_rx = np.arange(n_rx) // (n_rx // m.chips)
    t = 10 ** (e.tx_gain_db / 20) * np.exp(1j * (e.tx_phase_rad - e.chip_lo_rad[chip_tx]))
    r = 10 ** (e.rx_gain_db / 20) * np.exp(1j * (e.rx_phase_rad + e.chip_lo_rad[chip_rx]))
    return (t[:, None] * r[None, :]).reshape(-1)


def rx_neighbours(rx_positions_m: np.ndarray) -> np.ndarray:
    """[n_rx, n_rx] 0/1: the RX pairs at the array's smallest RX spacing (to 1e-6 of it)."""
    d = np.linalg.norm(rx_positions_m[:, None, :] - rx_positions_m[None, :, :], axis=2)
    off = d[~np.eye(len(d), dtype=bool)]
    if not len(off):
        return np.zeros_like(d)
    return (np.abs(d - off.min()) <= 1e-6 * off.min()).astype(float) * (1 - np.eye(len(d)))


def rx_coupling_matrix(m: Mismatch, n_tx: int, rx_positions_m: np.ndarray) -> np.ndarray | None:
    """[n_rx, n_rx] I + c A (A: :func:`rx_neighbours`), what each RX element receives of its neighbours; None
    without ``rx_coupling_db``."""
    if m.rx_coupling_db is None:
        return None
    c = board_errors(m, n_tx, len(rx_positions_m)).rx_coupling
    return np.eye(len(rx_positions_m)) + c * rx_neighbours(rx_positions_m)


def apply_mismatch(x: np.ndarray, n_tx: int, gains: np.ndarray, coupling: np.ndarray | None,
                   adjoint: bool = False) -> np.ndarray:
    """The board's channel errors on a cube [C, K, S]: RX coupling (per TX slot), then the gains g_c.

    ``adjoint``: the conjugate transpose, gains first. Returns a new array of x's dtype.
    """
    C = x.shape[0]
    n_rx = C // n_tx
    g = (np.conj(gains) if adjoint else gains).astype(x.dtype)
    if adjoint:
        x = x * g[:, None, None]
    if coupling is not None:
        M = (np.conj(coupling).T if adjoint else coupling).astype(x.dtype)
        x = np.einsum("ij,tjks->tiks", M, x.reshape(n_tx, n_rx, *x.shape[1:])).reshape(x.shape)
    if not adjoint:
        x = x * g[:, None, None]
    return x


def beat_frequencies_hz(n_samples: int, sample_rate_hz: float) -> np.ndarray:
    """[S] beat frequency of each range bin, r fs / S [Hz] (complex sampling, [0, fs))."""
    return np.arange(n_samples) * sample_rate_hz / n_samples


def coupling_signal(shape: tuple[int, int, int], n_tx: int, sample_rate_hz: float, slope_hz_per_s: float,
                    fc_hz: float, c: Coupling, rng: np.random.Generator) -> np.ndarray:
    """Coupling leakage [C, K, S] complex64 [sqrt(W)] of ``c`` for an ADC cube of ``shape``.

    Tap i is a_i exp(j 2 pi (fc tau_i + S tau_i t_s)) with |a_i|^2 = level_i; the jitter
    phase phi[tx, k] is Gaussian (rms jitter_rad), one draw per block of
    ``jitter_hold_chirps`` chirps of each TX, shared by that TX's RX channels.
    """
    slow, fast = _coupling_factors(shape, n_tx, sample_rate_hz, slope_hz_per_s, fc_hz, c, rng)
    out = np.empty(shape, np.complex64)
    np.multiply(slow[:, :, None], fast[:, None, :], out=out)
    return out


def _coupling_factors(shape: tuple[int, int, int], n_tx: int, sample_rate_hz: float, slope_hz_per_s: float,
                      fc_hz: float, c: Coupling, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """:func:`coupling_signal` as slow [C, K] x fast [C, S] complex64 factors (the same draw from ``rng``)."""
    C, K, S = shape
    t = np.arange(S) / sample_rate_hz
    # each TX-RX pair couples over its own path: a fixed phase per pair and tap, the same in
    # every frame (a property of the board), so the taps add incoherently over channels
    board = np.random.default_rng(COUPLING_PHASE_SEED).uniform(0, 2 * np.pi, (C, len(c.delays_s)))
    fast = np.zeros((C, S), complex)
    for i, (tau, lvl) in enumerate(zip(c.delays_s, c.levels_dbm)):
        amp = math.sqrt(1e-3 * 10 ** (lvl / 10))
        tone = np.exp(2j * np.pi * (np.mod(fc_hz * tau, 1.0) + slope_hz_per_s * tau * t))
        fast += amp * np.exp(1j * board[:, i])[:, None] * tone[None, :]
    n_rx = C // n_tx
    if c.jitter_rad > 0:
        blocks = -(-K // c.jitter_hold_chirps)
        phi = rng.standard_normal((n_tx, blocks)) * c.jitter_rad
        phi = np.repeat(phi, c.jitter_hold_chirps, axis=1)[:, :K]
    else:
        phi = np.zeros((n_tx, K))
    slow = np.repeat(np.exp(1j * phi), n_rx, axis=0)          # [C, K]
    return slow.astype(np.complex64), fast.astype(np.complex64)


def common_mode_noise(shape: tuple[int, int, int], n_tx: int, noise_power_w: float, i: Interference,
                      rng: np.random.Generator) -> np.ndarray:
    """Complex white noise [C, K, S] common to all RX channels of one TX slot [sqrt(W)].

    Power 10^(level_db/10) x the thermal noise per sample. Every RX of the cascade sees the
    same sample (noise coupled in through the shared LO distribution and supply), each TX slot
    (its own chirps) a new one: integrated over the C channels it averages over n_tx draws
    only, not C, so it widens the floor's spread as thermal noise cannot.
    """
    C = shape[0]
    return np.repeat(_common_mode_draw(shape, n_tx, noise_power_w, i, rng), C // n_tx, axis=0)


def _common_mode_draw(shape: tuple[int, int, int], n_tx: int, noise_power_w: float, i: Interference,
                      rng: np.random.Generator) -> np.ndarray:
    """[n_tx, K, S] complex64: the draw of :func:`common_mode_noise` once per TX slot (same stream, same bits)."""
    _, K, S = shape
    sigma = math.sqrt(noise_power_w * 10 ** (i.level_db / 10) / 2)
    draws = rng.standard_normal((2, n_tx, K, S), dtype=np.float32)   # real parts, then imaginary: one stream
    n = np.empty((n_tx, K, S), np.complex64)
    for part, x in zip((n.real, n.imag), draws):
        np.multiply(x, sigma, out=part, dtype=np.float64, casting="same_kind")
    return n


def phase_noise_rotation(n_chirps: int, n_samples: int, sample_rate_hz: float, slope_hz_per_s: float,
                         p: PhaseNoise, rng: np.random.Generator) -> np.ndarray:
    """[K, S] factor exp(j 2 pi df_k tau_r) of chirp k, range bin r; df_k ~ N(0, freq_jitter_hz^2)."""
    tau = beat_frequencies_hz(n_samples, sample_rate_hz) / slope_hz_per_s   # [S]
    df = rng.standard_normal(n_chirps) * p.freq_jitter_hz                   # [K]
    return np.exp(2j * np.pi * np.outer(df, tau))


def apply_phase_noise(adc: np.ndarray, sample_rate_hz: float, slope_hz_per_s: float, p: PhaseNoise,
                      rng: np.random.Generator) -> np.ndarray:
    """Residual LO phase noise: range bin r of chirp k turned by 2 pi df_k tau_r. [C, K, S] -> same.

    df_k ~ N(0, freq_jitter_hz^2), one LO for all channels (the cascade shares its LO);
    tau_r = f_r / slope is the delay whose beat frequency is bin r's.
    """
    C, K, S = adc.shape
    rot = phase_noise_rotation(K, S, sample_rate_hz, slope_hz_per_s, p, rng)
    spec = np.fft.fft(adc, axis=2) * rot[None]
    return np.fft.ifft(spec, axis=2).astype(adc.dtype)


def if_response(f_hz: np.ndarray, f: IFFilter) -> np.ndarray:
    """Magnitude response |H(f)| of the IF chain (Butterworth high-pass x low-pass), [same as f_hz]."""
    f_hz = np.asarray(f_hz, dtype=float)
    h = np.ones_like(f_hz)
    if f.highpass_hz is not None:
        x = np.maximum(f_hz, 1e-30) / f.highpass_hz
        h = h * np.sqrt(x ** (2 * f.highpass_order) / (1 + x ** (2 * f.highpass_order)))
    if f.lowpass_hz is not None:
        h = h / np.sqrt(1 + (f_hz / f.lowpass_hz) ** (2 * f.lowpass_order))
    return h


def apply_if_filter(adc: np.ndarray, sample_rate_hz: float, f: IFFilter) -> np.ndarray:
    """Filter every chirp by |H(f_r)| over fast time (circular). [C, K, S] -> same."""
    h = if_response(beat_frequencies_hz(adc.shape[2], sample_rate_hz), f)
    return np.fft.ifft(np.fft.fft(adc, axis=2) * h[None, None, :], axis=2).astype(adc.dtype)


def image_rotation(n_samples: int, sample_rate_hz: float, q: IQImbalance) -> np.ndarray | None:
    """[S] exp(j 4 pi f_m t) that moves the image from -f to 2 f_m - f; None for f_m = 0."""
    if q.mirror_hz == 0.0:
        return None
    t = np.arange(n_samples) / sample_rate_hz
    return np.exp(4j * np.pi * q.mirror_hz * t)


def iq_image(q: IQImbalance, n_samples: int, sample_rate_hz: float | None) -> tuple[float, np.ndarray | None]:
    """(g, exp(j 4 pi f_m t) [S] or None) of ``q``: the image's gain and mirror rotation."""
    if q.mirror_hz != 0.0 and sample_rate_hz is None:
        raise ValueError("apply_iq_imbalance: a mirror_hz other than 0 needs sample_rate_hz")
    return 10 ** (-q.image_rejection_db / 20), image_rotation(n_samples, sample_rate_hz, q)


def add_image(x: np.ndarray, gain: float, rot: np.ndarray | None) -> np.ndarray:
    """x + g conj(x) (times ``rot`` over fast time when given). [C, K, S] -> same."""
    im = np.conj(x)
    if rot is not None:
        im = im * rot[None, None, :]
    return x + gain * im


def apply_iq_imbalance(adc: np.ndarray, q: IQImbalance, sample_rate_hz: float | None = None) -> np.ndarray:
    """x + g conj(x) exp(j 4 pi f_m t), |g|^2 = 10^(-IRR/10): the image of a tone at f lies at 2 f_m - f,
    IRR dB down. [C, K, S] -> same. ``sample_rate_hz`` is needed when ``q.mirror_hz`` is not 0."""
    return add_image(adc, *iq_image(q, adc.shape[2], sample_rate_hz)).astype(adc.dtype)


def quantise(adc: np.ndarray, a: ADC) -> np.ndarray:
    """Clip I and Q to +-A_fs and round to the mid-rise grid of step Delta. [C, K, S] -> same."""
    return _quantise_into(adc, np.empty_like(adc), a)


def _quantise_into(adc: np.ndarray, out: np.ndarray, a: ADC) -> np.ndarray:
    """:func:`quantise` of ``adc`` written into ``out`` (which may be ``adc``); returns ``out``."""
    fs, step = a.full_scale, a.step
    top = fs - step / 2                      # highest mid-rise level

    def rail(x, out):
        np.divide(x, step, out=out)
        np.floor(out, out=out)
        out += 0.5
        out *= step
        np.clip(out, -top, top, out=out)

    rail(adc.real, out.real)
    rail(adc.imag, out.imag)
    return out


@dataclass(frozen=True)
class LinearStages:
    """The part of one frame's hardware chain that acts on the path signal, with its random draws.

    ``fast_factor`` [K, S] (or None): the per-chirp, per-range-bin factor of the LO phase noise
    and the IF filters, applied over fast time; ``image_gain`` (or None): g of the IQ image and
    ``image_rot`` [S] (or None) its exp(j 4 pi f_m t).
    The additive terms (coupling, interference) do not depend on the paths, and the ADC is
    taken as the identity (its quantisation step is far below the signal; clipping is not
    differentiable). :mod:`simtest.calibrate` propagates path-signal derivatives through it.
    """

    fast_factor: np.ndarray | None = None
    image_gain: float | None = None
    image_rot: np.ndarray | None = None
    channel_gains: np.ndarray | None = None    # [C] g_c of the channel mismatch
    rx_coupling: np.ndarray | None = None      # [n_rx, n_rx] its neighbour coupling
    n_tx: int = 1

    def apply(self, x: np.ndarray) -> np.ndarray:
        """The stages on a cube x [C, K, S] (a derivative of the path signal): mismatch, phase noise, IF, IQ."""
        if self.channel_gains is not None:
            x = apply_mismatch(x, self.n_tx, self.channel_gains, self.rx_coupling)
        if self.fast_factor is not None:
            x = np.fft.ifft(np.fft.fft(x, axis=2) * self.fast_factor[None], axis=2)
        if self.image_gain is not None:
            x = add_image(x, self.image_gain, self.image_rot)
        return x

    def adjoint(self, g: np.ndarray) -> np.ndarray:
        """Adjoint of :meth:`apply` for real losses: g = dL/dRe y + j dL/dIm y [C, K, S] -> the same for x."""
        if self.image_gain is not None:
            # y = x + g D conj(x), g real, D diagonal unitary: Re<D conj(x), h> = Re<x, D conj(h)>,
            # so the map is self-adjoint over the reals
            g = add_image(g, self.image_gain, self.image_rot)
        if self.fast_factor is not None:
            g = np.fft.ifft(np.fft.fft(g, axis=2) * np.conj(self.fast_factor)[None], axis=2)
        if self.channel_gains is not None:
            g = apply_mismatch(g, self.n_tx, self.channel_gains, self.rx_coupling, adjoint=True)
        return g


HARDWARE_BLOCK_BYTES = 1 << 20  # channels per block of the hardware chain's pass: one block stays in cache


def hardware_stages(adc: np.ndarray, preset, rng: np.random.Generator) -> tuple[np.ndarray, LinearStages]:
    """:func:`apply_hardware` and the :class:`LinearStages` it applied (same draws, same order).

    Every random draw is made first, in the order of the stages (coupling jitter, interference, LO
    phase noise); then the mismatch acts on the whole cube, and the stages after it run channel block by
    channel block, in place, each block through all of them while it is in cache, the blocks shared
    over :func:`~simtest.radar.threads.synthesis_threads` threads. Every element sees the same
    operations in the same order as stage after stage over the whole cube (``tests/test_sim_speed.py``).
    """
    hw: Hardware | None = getattr(preset, "hardware", None)
    if hw is None or hw.empty:
        return adc, LinearStages()
    import scipy.fft

    from simtest.radar.threads import in_blocks

    # one new cube, then every stage in place in its precision (complex64 for a frame): no complex128
    # temporaries; the FFTs over fast time are per chirp (the same bits for any blocking)
    out = np.array(adc, copy=True)
    cdt = out.dtype
    C, K, S = adc.shape
    n_rx = C // preset.n_tx
    gains = coupling = None
    if hw.mismatch is not None:
        gains = channel_gains(hw.mismatch, preset.n_tx, preset.n_rx)
        coupling = rx_coupling_matrix(hw.mismatch, preset.n_tx, preset.rx_positions_m)
        out = apply_mismatch(out, preset.n_tx, gains, coupling)
    leak = None
    if hw.coupling is not None:
        leak = _coupling_factors(adc.shape, preset.n_tx, preset.sample_rate_hz, preset.slope_hz_per_s,
                                 preset.fc_hz, hw.coupling, rng)
    common = None
    if hw.interference is not None:
        common = _common_mode_draw(adc.shape, preset.n_tx, preset.noise_power_w, hw.interference, rng)
    factor = fast_factor = None
    if hw.phase_noise is not None or hw.if_filter is not None:
        # both are per-bin factors over fast time: one FFT pair for the two (the same as
        # apply_phase_noise then apply_if_filter, tests/test_hardware.py)
        factor = np.ones((1, S))
        if hw.phase_noise is not None:
            factor = phase_noise_rotation(K, S, preset.sample_rate_hz, preset.slope_hz_per_s, hw.phase_noise, rng)
        if hw.if_filter is not None:
            factor = factor * if_response(beat_frequencies_hz(S, preset.sample_rate_hz), hw.if_filter)[None]
        fast_factor = np.broadcast_to(factor, (K, S))
        factor = factor.astype(cdt)[None]
    gain = rot = image = None
    if hw.iq is not None:
        gain, rot = iq_image(hw.iq, S, preset.sample_rate_hz)
        image = (None if rot is None else rot.astype(cdt)[None, None, :], cdt.type(gain))
    tx_of = np.arange(C) // n_rx

    def channels(c0: int, c1: int) -> None:
        x = out[c0:c1]
        if leak is not None:
            x += np.multiply(leak[0][c0:c1, :, None], leak[1][c0:c1, None, :])
        if common is not None:
            x += common[tx_of[c0:c1]]
        if factor is not None:
            spec = scipy.fft.fft(x, axis=2, workers=1)
            spec *= factor
            x[...] = scipy.fft.ifft(spec, axis=2, overwrite_x=True, workers=1)
        if image is not None:
            im = np.conj(x)
            if image[0] is not None:
                im *= image[0]
            im *= image[1]
            x += im
        if hw.adc is not None:
            _quantise_into(x, x, hw.adc)

    in_blocks(channels, C, max(1, HARDWARE_BLOCK_BYTES // (K * S * cdt.itemsize)))
    return out, LinearStages(fast_factor=fast_factor, image_gain=gain, image_rot=rot, channel_gains=gains,
                             rx_coupling=coupling, n_tx=preset.n_tx)


def apply_hardware(adc: np.ndarray, preset, rng: np.random.Generator) -> np.ndarray:
    """All of ``preset.hardware`` on a cube that already holds paths and thermal noise.

    ``adc`` [C, K, S] sqrt(W); returns a new cube, the input is not modified. With no effect
    present the input itself is returned (bit-identical old path).
    """
    return hardware_stages(adc, preset, rng)[0]
