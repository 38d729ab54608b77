"""Range-Doppler processing. Pure functions on arrays.

Windows are periodic Hann, each normalised by its sum, so a tone of amplitude A gives a
peak of magnitude A (power |A|^2) in its cell and cell powers read as received power.
Axis order follows the public mmEMP RDMs: range x Doppler, zero Doppler at the centre
bin ``n_doppler // 2``; bin k is radial velocity (k - n_doppler // 2) dv, positive approaching.
"""

from __future__ import annotations

import numpy as np
from scipy.signal.windows import hann

from simtest.radar.threads import in_blocks


def window(n: int) -> np.ndarray:
    """[n] periodic Hann window normalised to unit sum."""
    w = hann(n, sym=False)
    return w / w.sum()


RD_BLOCK_BYTES = 1 << 20  # channels per block of range_doppler: one block's buffer stays in cache


def range_doppler(adc: np.ndarray, threads: int | None = None) -> np.ndarray:
    """ADC cube [C, chirp, sample] -> complex RD cube [C, range, doppler] complex64.

    Channels are processed in blocks of about :data:`RD_BLOCK_BYTES` on ``threads`` threads (default
    :func:`~simtest.radar.threads.synthesis_threads`), each in place in its own buffer: every channel's
    transforms and products are the same whatever the blocking, so the cube does not depend on it.
    """
    C, K, S = adc.shape
    ws = window(S).astype(np.float32)[None, None, :]
    wk = window(K).astype(np.float32)[None, :, None]
    dtype = np.result_type(adc.dtype, np.float32)
    out = np.empty((C, S, K), np.complex64)
    h = K // 2  # fftshift over Doppler: slow-time bin i goes to (i + K // 2) mod K

    def channels(c0: int, c1: int) -> None:
        x = np.multiply(adc[c0:c1], ws, dtype=dtype)
        x = np.fft.fft(x, axis=2, out=x)
        x *= wk
        # ifft (times K) over slow time: a falling slow-time phase (approach) lands on a positive bin.
        x = np.fft.ifft(x, axis=1, out=x)
        x *= K
        xt = x.transpose(0, 2, 1)
        out[c0:c1, :, h:] = xt[:, :, :K - h]
        out[c0:c1, :, :h] = xt[:, :, K - h:]

    in_blocks(channels, C, max(1, RD_BLOCK_BYTES // (K * S * 8)), threads)
    return out


def integrate(rd_cube: np.ndarray) -> np.ndarray:
    """Non-coherent integration: RD cube [C, R, D] -> power map [R, D] (sum over channels) [W]."""
    return np.einsum("crd,crd->rd", rd_cube, rd_cube.conj()).real.astype(np.float32)


def to_db(power: np.ndarray, floor_w: float = 1e-30) -> np.ndarray:
    return (10 * np.log10(np.maximum(power, floor_w))).astype(np.float32)


def noise_cell_power_w(noise_power_w: float, n_samples: int, n_chirps: int) -> float:
    """Expected noise power of one RD cell of one channel for white noise per sample [W]."""
    wr, wd = window(n_samples), window(n_chirps)
    return float(noise_power_w * (wr**2).sum() * (wd**2).sum())


def hann_response(delta: np.ndarray, n: int) -> np.ndarray:
    """Complex response of the unit-sum periodic Hann DFT to a tone ``delta`` bins away.

    Exact for any real offset: sum_k w_k exp(j 2 pi k delta / n), using the Hann window as a
    sum of three complex exponentials and the geometric series of each.
    """
    def dirichlet(d):
        num = 1 - np.exp(2j * np.pi * d)
        den = 1 - np.exp(2j * np.pi * d / n)
        small = np.abs(den) < 1e-9
        return np.where(small, n * np.exp(1j * np.pi * d * (n - 1) / n), num / np.where(small, 1, den))

    return (0.5 * dirichlet(delta) - 0.25 * dirichlet(delta + 1) - 0.25 * dirichlet(delta - 1)) / (n / 2)


def hann_power_response(delta: np.ndarray, n: int) -> np.ndarray:
    """|hann_response(delta, n)|^2 from real sines only (the fast form used by the truth).

    With s_k = sin(pi (delta + k) / n):  W = sin(pi delta)/n * [1/s_0 - e^{-j pi/n}/(2 s_1)
    - e^{j pi/n}/(2 s_-1)] up to a unit phase. Offsets within 1e-9 of a pole are moved by
    1e-7 bins, where the response is continuous; the error there is below 1e-6.
    """
    d = np.asarray(delta, dtype=np.float64)
    c, s = np.cos(np.pi / n), np.sin(np.pi / n)
    s0, sp, sm = (np.sin(np.pi * (d + k) / n) for k in (0, 1, -1))
    near = (np.abs(s0) < 1e-9) | (np.abs(sp) < 1e-9) | (np.abs(sm) < 1e-9)
    if near.any():
        d = np.where(near, d + 1e-7, d)
        s0, sp, sm = (np.sin(np.pi * (d + k) / n) for k in (0, 1, -1))
    re = 1 / s0 - 0.5 * c * (1 / sp + 1 / sm)
    im = 0.5 * s * (1 / sp - 1 / sm)
    return (np.sin(np.pi * d) / n) ** 2 * (re**2 + im**2)


KERNEL_ROWS = 512  # tones per block of hann_power_kernel: its temporaries stay in cache and are reused


def hann_power_kernel(beta: np.ndarray, n: int, threads: int | None = None) -> np.ndarray:
    """[P, n] |W(r - beta_p)|^2 for every bin r = 0..n-1 of a tone at fractional bin beta_p.

    Same values as ``hann_power_response(arange(n) - beta[:, None], n)``, but the sines of
    the offsets come from angle-addition outer products, so no transcendental function is
    evaluated per cell. Tones within 1e-7 of a bin centre are moved by 1e-7 bins, where the
    response is continuous. Computed :data:`KERNEL_ROWS` tones at a time into one output, each
    block in two reused buffers (every product and sum written in place, in the order of the
    formula: ``1 / (s_r c_b - c_r s_b)``, then ``i0 - (c / 2) (ip + im)`` and ``(s / 2) (ip - im)``),
    the blocks shared out over ``threads`` threads (default
    :func:`~simtest.radar.threads.synthesis_threads`): the values depend on neither.
    """
    beta = np.asarray(beta, dtype=np.float64).reshape(-1)
    out = np.empty((len(beta), n))
    r = np.arange(-1, n + 1)
    cr, sr = np.cos(np.pi * r / n)[None, :], np.sin(np.pi * r / n)[None, :]
    c, s = np.cos(np.pi / n), np.sin(np.pi / n)
    hc, hs = 0.5 * c, 0.5 * s

    def rows(i: int, j: int) -> None:
        b = beta[i:j]
        frac = np.abs(b - np.round(b))
        b = np.where(frac < 1e-7, b + 1e-7, b)
        cb, sb = np.cos(np.pi * b / n)[:, None], np.sin(np.pi * b / n)[:, None]
        inv = np.multiply(sr, cb)
        tmp = np.multiply(cr, sb)
        np.subtract(inv, tmp, out=inv)
        np.divide(1.0, inv, out=inv)             # 1 / sin(pi (r - beta) / n), r = -1 .. n
        i0, ip, im = inv[:, 1:-1], inv[:, 2:], inv[:, :-2]
        re, imag = tmp[:, :n], out[i:j]          # the imaginary part is built in the output rows
        np.add(ip, im, out=re)
        np.multiply(hc, re, out=re)
        np.subtract(i0, re, out=re)
        np.subtract(ip, im, out=imag)
        np.multiply(hs, imag, out=imag)
        np.multiply(re, re, out=re)
        np.multiply(imag, imag, out=imag)
        np.add(re, imag, out=imag)
        np.multiply((np.sin(np.pi * b)[:, None] / n) ** 2, imag, out=imag)

    in_blocks(rows, len(beta), KERNEL_ROWS, threads)
    return out
