"""Two-dimensional CFAR detectors on a range-Doppler power map.

Input is a *linear* power map ``P [n_range, n_doppler]``: either one channel's ``|X|^2`` or the
non-coherent sum (or mean) of ``|X|^2`` over ``n_channels`` virtual channels. In noise alone and
with independent cells, one channel's power is exponential and a sum over K channels is
Gamma(K); the threshold factor for a requested false-alarm probability is computed for exactly
that statistic.

Window. Around each cell under test (CUT) the window spans ``guard + train`` cells on each side
along each axis; the ``(2 g_r + 1) x (2 g_d + 1)`` guard box (which holds the CUT) is excluded,
so the training region is a rectangular ring of ``N = (2 h_r + 1)(2 h_d + 1) - (2 g_r + 1)(2 g_d + 1)``
cells with ``h = guard + train``.

Edges. The Doppler axis is circular (the FFT is), so the window wraps. The range axis is not:
the map is extended by half-sample symmetric reflection (``x[-1] = x[0]``, ``x[-2] = x[1]``;
scipy.ndimage's ``'reflect'``, numpy's ``'symmetric'``). Near the first and last ``h_r`` range
bins some training cells are therefore counted twice, which makes the false-alarm rate there
slightly higher than the nominal one; the interior is exact.

Detectors.

- CA-CFAR: noise estimate = mean of the N training cells; threshold = factor x mean.
  With Gamma(K) cells the CUT over the training mean is F(2K, 2NK) distributed, so the factor
  for a false-alarm probability is the F quantile; for K = 1 this is the classical
  ``Pfa = (1 + T/N)^-N`` with ``T = N x factor``.
- OS-CFAR (Rohling): noise estimate = k-th smallest of the N training cells. For exponential
  cells ``Pfa = prod_{i=0}^{k-1} (N - i) / (N - i + factor)`` exactly; for Gamma(K) cells
  ``Pfa = E[P(X > factor Y)]`` over the order-statistic density of Y, integrated numerically
  (scipy.integrate.quad on log y), and solved for the factor with brentq.

Correlated cells. A windowed FFT correlates neighbouring bins (Hann: amplitude correlation
-2/3 at one bin, 1/6 at two), so the training cells of a real RDM are not independent and the
exact factors above give too many false alarms. Measured with the default window on
Hann-windowed noise RDMs at Pfa = 1e-4: 1.46x (CA) and 1.53x (OS) the requested rate for one
channel, 1.05x for 12 channels summed (a Gamma(12) estimate is less sensitive to N). For
CA-CFAR, ``bin_correlation`` corrects this: the training sum is approximated by a Gamma
variable with the exact mean and variance of the correlated sum (Satterthwaite), which
replaces N by an effective number of cells (72 of 248 for the default window). The CUT must
be uncorrelated with the training cells (guard >= correlation length - 1: two bins for Hann).
Measured with the correction: 1.01x (one channel), 0.91x (12 channels). OS-CFAR has no such
correction: scaling N and k to effective values over-corrects (0.74x), so none is offered.

Both detectors are vectorised: CA by separable box sums on cumulative sums (float64), OS by an
exact selection (``partition`` on integer ranks in a contiguous copy of each window box). OS-CFAR's
mask needs the selection only on the cells that can exceed their threshold: box counts of the
training cells below a few rank quantiles bound every cell's order statistic from below, and the
cells under ``factor`` times that bound are no detections (``_os_detect``); the full noise map
is computed when ``CfarResult.noise`` or ``threshold`` is first read (256 x 64 map, default
window, one thread: 13.0 -> 3.5 ms CPU for the mask, the same mask and maps).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import integrate, optimize, special, stats

__all__ = [
    "HANN_BIN_CORRELATION",
    "CfarKind",
    "CfarResult",
    "CfarWindow",
    "false_alarm_probability",
    "run_cfar",
    "threshold_factor",
    "window_bin_correlation",
]


class CfarKind(enum.Enum):
    """Which noise estimate a CFAR detector uses."""

    CA = "ca-cfar"  #: cell averaging: mean of the training cells
    OS = "os-cfar"  #: ordered statistic: k-th smallest training cell


#: Amplitude correlation of white noise between FFT bins ``0, 1, 2`` apart after a periodic Hann
#: window (``scipy.signal.windows.hann(N, sym=False)``), the window of the simulator.
HANN_BIN_CORRELATION: tuple[float, ...] = (1.0, -2.0 / 3.0, 1.0 / 6.0)


def window_bin_correlation(window: np.ndarray, max_lag: int = 8, tol: float = 1e-9) -> tuple[float, ...]:
    """Amplitude correlation between DFT bins of windowed white noise, lags ``0..L``.

    ``rho(l) = sum_n w[n]^2 exp(-j 2 pi l n / N) / sum_n w[n]^2`` for an unpadded N-point DFT;
    returned as real numbers (the imaginary part vanishes for symmetric periodic windows, and
    only ``|rho|^2`` is used). Trailing lags with ``|rho| < tol`` are dropped.

    Args:
        window: [N] window samples.
        max_lag: largest lag returned.
        tol: lags whose magnitude is below this are treated as zero.
    """
    w2 = np.asarray(window, dtype=float) ** 2
    spec = np.fft.fft(w2) / w2.sum()
    rho = [float(np.abs(spec[lag]) * np.sign(spec[lag].real or 1.0)) for lag in range(max_lag + 1)]
    while len(rho) > 1 and abs(rho[-1]) < tol:
        rho.pop()
    return tuple(rho)


@dataclass(frozen=True)
class CfarWindow:
    """Guard and training cells per axis, (range, Doppler), each counted on one side of the CUT."""

    guard: tuple[int, int] = (2, 2)
    train: tuple[int, int] = (8, 4)

    def __post_init__(self) -> None:
        for name in ("guard", "train"):
            value = tuple(int(v) for v in getattr(self, name))
            if len(value) != 2 or min(value) < 0:
                raise ValueError(f"CFAR {name} must be two non-negative integers (range, doppler), "
                                 f"got {value}")
            object.__setattr__(self, name, value)
        if sum(self.train) == 0:
            raise ValueError("CFAR needs at least one training cell (train is (0, 0))")

    @property
    def half(self) -> tuple[int, int]:
        """Half window size per axis, guard + train."""
        return (self.guard[0] + self.train[0], self.guard[1] + self.train[1])

    @property
    def footprint(self) -> np.ndarray:
        """[2 h_r + 1, 2 h_d + 1] bool, True on training cells."""
        (hr, hd), (gr, gd) = self.half, self.guard
        fp = np.ones((2 * hr + 1, 2 * hd + 1), dtype=bool)
        fp[hr - gr : hr + gr + 1, hd - gd : hd + gd + 1] = False
        return fp

    @property
    def n_train(self) -> int:
        """Number of training cells N."""
        (hr, hd), (gr, gd) = self.half, self.guard
        return (2 * hr + 1) * (2 * hd + 1) - (2 * gr + 1) * (2 * gd + 1)

    def check_map(self, shape: tuple[int, ...]) -> None:
        """Raise ValueError if a map of this shape cannot hold the window."""
        if len(shape) != 2:
            raise ValueError(f"CFAR expects a 2-D [range, doppler] power map, got shape {shape}")
        (hr, hd), (n_r, n_d) = self.half, shape
        if hr >= n_r:
            raise ValueError(f"CFAR window half-size {hr} along range needs more than {n_r} range bins")
        if 2 * hd + 1 > n_d:
            raise ValueError(f"CFAR window width {2 * hd + 1} along Doppler exceeds {n_d} Doppler bins")


@dataclass(frozen=True)
class CfarResult:
    """Output of :func:`run_cfar`.

    Attributes:
        mask: [n_range, n_doppler] bool, True where the cell exceeds its threshold.
        factor: threshold / noise, linear.
        pfa: false-alarm probability of ``factor`` for independent cells of the declared
            statistic (the requested one, or the one implied by a dB threshold).
        kind: the detector.
        rank: order-statistic rank k (1-based) for OS-CFAR, None for CA.
        n_train: number of training cells N.
        noise: [n_range, n_doppler] float64 noise estimate (training mean or order statistic).
        threshold: [n_range, n_doppler] float64 threshold ``factor * noise``, linear power (same units
            as the map).

    OS-CFAR decides the mask from the order statistic of the cells that can exceed their threshold
    only (:func:`_os_detect`); its full ``noise`` and ``threshold`` maps are computed when first
    read, the same numbers as before.
    """

    mask: np.ndarray
    factor: float
    pfa: float
    kind: CfarKind
    rank: int | None
    n_train: int
    noise_map: Callable[[], np.ndarray] | np.ndarray = field(repr=False, compare=False)

    @property
    def noise(self) -> np.ndarray:
        if callable(self.noise_map):
            object.__setattr__(self, "noise_map", self.noise_map())
        return self.noise_map

    @property
    def threshold(self) -> np.ndarray:
        return self.factor * self.noise

    @property
    def n_detections(self) -> int:
        return int(self.mask.sum())


# -- threshold factors ---------------------------------------------------------------------------


def _os_pfa_gamma(factor: float, n: int, k: int, shape: float) -> float:
    """P(X > factor * Y): X ~ Gamma(shape), Y the k-th smallest of n iid Gamma(shape)."""
    if shape == 1.0:
        i = np.arange(k)
        return float(np.exp(np.sum(np.log(n - i) - np.log(n - i + factor))))
    log_norm = special.gammaln(n + 1) - special.gammaln(k) - special.gammaln(n - k + 1)
    log_gamma_shape = special.gammaln(shape)

    def integrand(z: float) -> float:  # over z = log y; scalar special functions keep quad fast
        y = math.exp(z)
        log_dens = (log_norm + (k - 1) * math.log(special.gammainc(shape, y))
                    + (n - k) * math.log(special.gammaincc(shape, y))
                    + shape * z - y - log_gamma_shape)
        return float(special.gammaincc(shape, factor * y) * math.exp(log_dens))

    quantile = stats.beta(k, n - k + 1).ppf([1e-14, 0.5, 1 - 1e-14])
    lo, mid, hi = np.log(special.gammaincinv(shape, quantile))
    value, _ = integrate.quad(integrand, lo, hi, points=[mid], limit=200, epsabs=0.0, epsrel=1e-10)
    return float(value)


def false_alarm_probability(
    kind: CfarKind, factor: float, n_train: int, *, rank: int | None = None, n_channels: int = 1,
    n_effective: float | None = None,
) -> float:
    """False-alarm probability of a CFAR threshold factor in noise alone.

    Args:
        kind: detector.
        factor: threshold / noise estimate, linear.
        n_train: number of training cells N.
        rank: k (1-based) for OS-CFAR.
        n_channels: K, channels summed non-coherently into each cell (cells Gamma(K)).
        n_effective: CA only: effective number of independent training cells (correlated
            cells); defaults to ``n_train``.
    """
    if kind is CfarKind.CA:
        n_eff = float(n_train if n_effective is None else n_effective)
        return float(stats.f.sf(factor, 2 * n_channels, 2 * n_channels * n_eff))
    if rank is None:
        raise ValueError("OS-CFAR needs a rank")
    return _os_pfa_gamma(float(factor), int(n_train), int(rank), float(n_channels))


@lru_cache(maxsize=256)
def threshold_factor(
    kind: CfarKind, pfa: float, n_train: int, *, rank: int | None = None, n_channels: int = 1,
    n_effective: float | None = None,
) -> float:
    """Threshold factor (threshold / noise estimate, linear) giving false-alarm probability ``pfa``.

    Exact for independent Gamma(n_channels) cells (see the module notes); CA with
    ``n_effective`` uses the Satterthwaite approximation for correlated training cells.
    """
    if not 0.0 < pfa < 1.0:
        raise ValueError(f"false-alarm probability must lie in (0, 1), got {pfa}")
    if kind is CfarKind.CA:
        n_eff = float(n_train if n_effective is None else n_effective)
        return float(stats.f.isf(pfa, 2 * n_channels, 2 * n_channels * n_eff))
    if rank is None:
        raise ValueError("OS-CFAR needs a rank")

    def log_ratio(log_factor: float) -> float:
        p = false_alarm_probability(kind, math.exp(log_factor), n_train, rank=rank, n_channels=n_channels)
        # many channels (the cascade's 192) make the tail underflow to 0 well inside the bracket
        return (math.log(p) if p > 0.0 else -800.0) - math.log(pfa)

    lo, hi = math.log(1e-3), math.log(10.0)
    while log_ratio(hi) > 0:
        hi += math.log(10.0)
    return float(math.exp(optimize.brentq(log_ratio, lo, hi, xtol=1e-12, rtol=1e-12)))


def _effective_cells(
    footprint: np.ndarray, corr_range: Sequence[float], corr_doppler: Sequence[float]
) -> float:
    """N_eff = N^2 / sum_{i,j in ring} |rho(i - j)|^2 for separable bin correlation."""
    from scipy.signal import correlate2d

    def kernel(rho: Sequence[float]) -> np.ndarray:
        r2 = np.abs(np.asarray(rho, dtype=float)) ** 2
        return np.concatenate([r2[:0:-1], r2])

    k2 = np.outer(kernel(corr_range), kernel(corr_doppler))
    ring = footprint.astype(float)
    pair_sum = float(np.sum(ring * correlate2d(ring, k2, mode="same")))
    return float(ring.sum() ** 2 / pair_sum)


# -- noise estimates -----------------------------------------------------------------------------


def _pad(power: np.ndarray, half: tuple[int, int]) -> np.ndarray:
    """Extend the map by the window half-size: symmetric reflection in range, wrap in Doppler."""
    hr, hd = half
    out = np.pad(power, ((hr, hr), (0, 0)), mode="symmetric")
    return np.pad(out, ((0, 0), (hd, hd)), mode="wrap")


def _box_sum(padded: np.ndarray, half: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
    """Sum over the (2 a + 1) x (2 b + 1) box centred on each cell of the unpadded map."""
    a, b = half
    pr, pd = (padded.shape[0] - shape[0]) // 2, (padded.shape[1] - shape[1]) // 2
    sub = padded[pr - a : padded.shape[0] - pr + a, pd - b : padded.shape[1] - pd + b]
    c = np.cumsum(sub, axis=0)
    c = np.concatenate([np.zeros((1, c.shape[1])), c], axis=0)
    rows = c[2 * a + 1 :] - c[: -2 * a - 1]
    c = np.cumsum(rows, axis=1)
    c = np.concatenate([np.zeros((c.shape[0], 1)), c], axis=1)
    return c[:, 2 * b + 1 :] - c[:, : -2 * b - 1]


def _ca_noise(power: np.ndarray, window: CfarWindow) -> np.ndarray:
    padded = _pad(power.astype(np.float64, copy=False), window.half)
    outer = _box_sum(padded, window.half, power.shape)
    inner = _box_sum(padded, window.guard, power.shape)
    return (outer - inner) / window.n_train


class _Ranks:
    """The padded map's values replaced by their ranks (ties get distinct ranks), and back.

    Attributes:
        ranks: [n_r + 2 h_r, n_d + 2 h_d] uint32 (uint64 for huge maps) rank of every padded cell.
        values: [M] the padded map's values in ascending order (NaN last): ``values[rank]`` is the cell's value.
    """

    def __init__(self, power: np.ndarray, window: CfarWindow) -> None:
        padded = _pad(power, window.half)
        flat = padded.ravel()
        order = np.argsort(flat)
        dtype = np.uint32 if flat.size < np.iinfo(np.uint32).max else np.uint64
        ranks = np.empty(flat.size, dtype=dtype)
        ranks[order] = np.arange(flat.size, dtype=dtype)
        self.ranks = ranks.reshape(padded.shape)
        self.values = flat[order]


def _os_noise(power: np.ndarray, window: CfarWindow, rank: int, ranked: _Ranks | None = None) -> np.ndarray:
    """k-th smallest training cell of every cell, exact.

    Values are replaced by their rank in the padded map (uint32); the whole window box of every
    cell is copied, in blocks of range rows, into a C-contiguous [rows, n_doppler, H W] array, the
    guard box's ranks set to the dtype's maximum (above every real rank, so with k <= N the k-th
    smallest of the box is the ring's), and ``partition`` along the last axis selects the k-th
    rank, which maps back to the value. Ties get distinct ranks, so the value is the k-th order
    statistic whatever the ties. Layout and dtype decide the speed: numpy's SIMD selection works
    on a contiguous last axis (a strided one is several times slower), and for 32-bit integers it
    has both AVX2 and AVX-512 paths (float32 is 1.4x slower; 16-bit ranks are faster only with
    AVX-512 and 8x slower without). One sliding-window copy of the box is cheaper than four of the
    ring's rectangles, and blocks of ~2 MB stay in cache between the copy and the selection:
    256 x 64 float32 map, default window, one thread, interleaved (load 6.0): 17.0 -> 12.6 ms CPU
    (the four-rectangle ring in one 16 MB block), same bits.
    """
    ranked = ranked or _Ranks(power, window)
    ranks, sorted_values = ranked.ranks, ranked.values
    rank_dtype = ranks.dtype

    (hr, hd), (gr, gd) = window.half, window.guard
    height, width = 2 * hr + 1, 2 * hd + 1
    n_r, n_d = power.shape
    rows_per_block = max(1, min(n_r, (1 << 19) // max(1, n_d * height * width)))
    out = np.empty(power.shape, dtype=power.dtype)
    box = np.empty((rows_per_block, n_d, height, width), dtype=rank_dtype)
    above = np.iinfo(rank_dtype).max
    for start in range(0, n_r, rows_per_block):
        rows = min(rows_per_block, n_r - start)
        block = box[:rows]
        block[...] = sliding_window_view(ranks[start : start + rows + height - 1], (height, width))
        block[:, :, hr - gr : hr + gr + 1, hd - gd : hd + gd + 1] = above
        cells = block.reshape(rows, n_d, height * width)
        cells.partition(rank - 1, axis=-1)  # in place: np.partition would copy the block first
        out[start : start + rows] = sorted_values[cells[..., rank - 1]]
    return out


def _os_cells(ranked: _Ranks, window: CfarWindow, rank: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """[P] the k-th smallest training cell of the cells (rows [P], cols [P]) only: the values of
    :func:`_os_noise` there (the same selection of the same ranks)."""
    hr, hd = window.half
    dr, dd = np.meshgrid(np.arange(2 * hr + 1), np.arange(2 * hd + 1), indexing="ij")
    ring = window.footprint.ravel()
    box = ranked.ranks[rows[:, None] + dr.ravel()[ring], cols[:, None] + dd.ravel()[ring]]  # [P, N]
    box.partition(rank - 1, axis=-1)
    return ranked.values[box[:, rank - 1]]


#: rank thresholds of the lower bound of :func:`_os_detect` (quantiles of the padded map)
_OS_BOUND_LEVELS = 16


def _os_detect(power: np.ndarray, window: CfarWindow, rank: int, factor: float
               ) -> tuple[np.ndarray, Callable[[], np.ndarray]]:
    """OS-CFAR's mask, with the order statistic selected only where a detection is possible.

    For rank thresholds ``t_1 < ... < t_L`` (quantiles of the padded map), the number of training
    cells ranked below ``t_j`` is a box count (an integral image of ``rank < t_j``: two box sums
    per level). When fewer than k lie below ``t_j``, the k-th smallest ranks at least ``t_j``, so
    its value is at least ``values[t_j]``: a lower bound ``L`` of every cell's noise. Since
    ``fl(factor x L) <= fl(factor x noise)``, a cell with ``power <= factor x L`` is no detection;
    the exact order statistic (:func:`_os_cells`) decides the others (about 1 % of a noise map's
    cells). The mask is therefore :func:`_os_noise`'s ``power > factor x noise``, bit for bit.

    Returns:
        (mask [n_r, n_d] bool, a function giving the full noise map [n_r, n_d] float64 on demand).
    """
    ranked = _Ranks(power, window)
    (hr, hd), (gr, gd) = window.half, window.guard
    n_r, n_d = power.shape
    m = ranked.values.size
    levels = (np.arange(1, _OS_BOUND_LEVELS) * m) // _OS_BOUND_LEVELS
    below = ranked.ranks[None] < levels[:, None, None].astype(ranked.ranks.dtype)  # [L, n_r + 2 h_r, n_d + 2 h_d]
    integral = np.zeros((len(levels), below.shape[1] + 1, below.shape[2] + 1), dtype=np.int32)
    np.cumsum(below, axis=1, dtype=np.int32, out=integral[:, 1:, 1:])
    np.cumsum(integral[:, 1:, 1:], axis=2, out=integral[:, 1:, 1:])

    def box(a: int, b: int) -> np.ndarray:  # [L, n_r, n_d] count over the (2a+1) x (2b+1) box of each cell
        r0, r1, c0, c1 = hr - a, hr + a + 1, hd - b, hd + b + 1
        return (integral[:, r1 : r1 + n_r, c1 : c1 + n_d] - integral[:, r0 : r0 + n_r, c1 : c1 + n_d]
                - integral[:, r1 : r1 + n_r, c0 : c0 + n_d] + integral[:, r0 : r0 + n_r, c0 : c0 + n_d])

    ring_below = box(hr, hd) - box(gr, gd)
    level = (ring_below < rank).sum(axis=0)  # thresholds the k-th smallest is known to reach
    bound_rank = np.concatenate([[0], levels])[level]  # rank 0: the map's minimum bounds any cell
    bound = ranked.values[bound_rank].astype(np.float64)
    with np.errstate(invalid="ignore"):
        possible = ~(power <= factor * bound)  # NaN: decided exactly below
    rows, cols = np.nonzero(possible)
    mask = np.zeros(power.shape, dtype=bool)
    if len(rows):
        noise = _os_cells(ranked, window, rank, rows, cols).astype(np.float64)
        mask[rows, cols] = power[rows, cols] > factor * noise
    return mask, lambda: _os_noise(power, window, rank, ranked).astype(np.float64)


# -- entry point ---------------------------------------------------------------------------------


def run_cfar(
    rdm_power: np.ndarray,
    kind: CfarKind = CfarKind.CA,
    guard: tuple[int, int] = (2, 2),
    train: tuple[int, int] = (8, 4),
    pfa: float = 1e-4,
    threshold_db: float | None = None,
    n_channels: int = 1,
    *,
    rank: int | None = None,
    rank_fraction: float = 0.75,
    bin_correlation: tuple[Sequence[float], Sequence[float]] | None = None,
) -> CfarResult:
    """Run a 2-D CFAR detector on a range-Doppler power map.

    Args:
        rdm_power: [n_range, n_doppler] linear power (not dB), >= 0. For OS-CFAR the selection
            runs in the map's own floating dtype (float32 maps stay float32).
        kind: CA or OS.
        guard: guard cells per side, (range, Doppler).
        train: training cells per side beyond the guard cells, (range, Doppler).
        pfa: requested false-alarm probability per cell; used unless ``threshold_db`` is given.
        threshold_db: fixed threshold above the noise estimate, dB; replaces ``pfa`` when given
            (the result's ``pfa`` is then the one this offset implies).
        n_channels: K, the number of channels whose ``|X|^2`` was summed (or averaged) into each
            cell; noise cells are then Gamma(K).
        rank: OS-CFAR order-statistic rank k, 1-based among the N training cells.
        rank_fraction: OS-CFAR rank as a fraction of N when ``rank`` is None (Rohling's 3/4).
        bin_correlation: CA only: amplitude correlation between bins at lags 0, 1, ... along
            (range, Doppler), e.g. ``(HANN_BIN_CORRELATION, HANN_BIN_CORRELATION)`` for an RDM
            made with Hann windows; corrects the factor for correlated training cells.

    Returns:
        CfarResult with the detection mask and threshold map, both [n_range, n_doppler].
    """
    power = np.asarray(rdm_power)
    if not np.issubdtype(power.dtype, np.floating):
        power = power.astype(np.float64)
    window = CfarWindow(guard, train)
    window.check_map(power.shape)
    if n_channels < 1:
        raise ValueError(f"n_channels must be >= 1, got {n_channels}")
    kind = CfarKind(kind)
    n = window.n_train
    n_eff = None
    k = None
    if kind is CfarKind.OS:
        k = int(rank) if rank is not None else int(round(rank_fraction * n))
        if not 1 <= k <= n:
            raise ValueError(f"OS-CFAR rank must lie in 1..{n}, got {k}")
        if bin_correlation is not None:
            raise ValueError("bin_correlation is supported for CA-CFAR only")
    elif bin_correlation is not None:
        n_eff = _effective_cells(window.footprint, *bin_correlation)

    if threshold_db is not None:
        factor = float(10.0 ** (threshold_db / 10.0))
        pfa_used = false_alarm_probability(kind, factor, n, rank=k, n_channels=n_channels, n_effective=n_eff)
    else:
        factor = threshold_factor(kind, float(pfa), n, rank=k, n_channels=n_channels, n_effective=n_eff)
        pfa_used = float(pfa)

    if kind is CfarKind.CA:
        noise = _ca_noise(power, window)
        mask, noise_map = power > factor * noise, noise
    else:
        mask, noise_map = _os_detect(power, window, k, factor)
    return CfarResult(mask=mask, factor=factor, pfa=pfa_used, kind=kind, rank=k, n_train=n, noise_map=noise_map)
