"""CA/OS-CFAR: fast versions against plain-loop twins, false-alarm rate and detection probability."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, optimize, special, stats
from scipy.signal.windows import hann

from mmemp.baselines.cfar import (
    HANN_BIN_CORRELATION,
    CfarKind,
    false_alarm_probability,
    run_cfar,
    threshold_factor,
    window_bin_correlation,
)

# -- naive twin --------------------------------------------------------------------------------


def naive_cfar(power: np.ndarray, kind: CfarKind, guard, train, factor: float, rank: int | None = None):
    """Plain loops over cells and training offsets; range reflected (half-sample), Doppler wrapped."""
    n_r, n_d = power.shape
    (gr, gd), (tr, td) = guard, train
    hr, hd = gr + tr, gd + td
    noise = np.empty((n_r, n_d))
    for r in range(n_r):
        for d in range(n_d):
            cells = []
            for dr in range(-hr, hr + 1):
                for dd in range(-hd, hd + 1):
                    if abs(dr) <= gr and abs(dd) <= gd:
                        continue
                    rr = r + dr
                    if rr < 0:
                        rr = -rr - 1
                    elif rr >= n_r:
                        rr = 2 * n_r - rr - 1
                    cells.append(float(power[rr, (d + dd) % n_d]))
            if kind is CfarKind.CA:
                noise[r, d] = sum(cells) / len(cells)
            else:
                noise[r, d] = sorted(cells)[rank - 1]
    threshold = factor * noise
    return power > threshold, threshold


CASES = [((1, 1), (3, 2), (30, 16)), ((2, 0), (2, 3), (25, 20)), ((0, 2), (4, 0), (20, 12)),
         ((2, 2), (8, 4), (40, 26))]


@pytest.mark.parametrize("guard,train,shape", CASES)
@pytest.mark.parametrize("kind", list(CfarKind))
def test_fast_matches_naive(kind, guard, train, shape):
    rng = np.random.default_rng(7)
    for dtype in (np.float64, np.float32):
        power = rng.exponential(size=shape).astype(dtype)
        power[rng.integers(shape[0]), rng.integers(shape[1])] = 1e4  # a strong target
        res = run_cfar(power, kind, guard, train, threshold_db=4.0)
        want_mask, want_thr = naive_cfar(power, kind, guard, train, res.factor, res.rank)
        assert np.array_equal(res.mask, want_mask)
        if kind is CfarKind.OS:
            assert np.array_equal(res.threshold, want_thr)  # selection: bit-exact
        else:
            np.testing.assert_allclose(res.threshold, want_thr, rtol=1e-11)


def test_os_exact_with_ties():
    rng = np.random.default_rng(3)
    power = rng.integers(0, 4, size=(24, 16)).astype(float)  # many equal values
    res = run_cfar(power, CfarKind.OS, (1, 1), (3, 2), threshold_db=1.0, rank=9)
    want_mask, want_thr = naive_cfar(power, CfarKind.OS, (1, 1), (3, 2), res.factor, 9)
    assert np.array_equal(res.threshold, want_thr) and np.array_equal(res.mask, want_mask)


def sorted_rings(power: np.ndarray, guard, train) -> np.ndarray:
    """[n_r, n_d, N] every cell's training ring sorted: the footprint's cells of the padded map."""
    from numpy.lib.stride_tricks import sliding_window_view

    (gr, gd), (tr, td) = guard, train
    hr, hd = gr + tr, gd + td
    padded = np.pad(np.pad(power, ((hr, hr), (0, 0)), mode="symmetric"), ((0, 0), (hd, hd)), mode="wrap")
    footprint = np.ones((2 * hr + 1, 2 * hd + 1), bool)
    footprint[hr - gr : hr + gr + 1, hd - gd : hd + gd + 1] = False
    ring = sliding_window_view(padded, footprint.shape)[:, :, footprint]  # [n_r, n_d, N]
    return np.sort(ring, axis=-1)


@pytest.mark.parametrize("values", ["exponential", "ties"])
def test_os_noise_on_full_maps_equals_sorted_rings(values):
    """Maps of the radar's size (several blocks of range rows) with the default and another window."""
    rng = np.random.default_rng(17)
    cases = (((256, 64), (2, 2), (8, 4), np.float32), ((300, 32), (1, 3), (6, 2), np.float64))
    for shape, guard, train, dtype in cases:
        if values == "ties":
            power = rng.integers(0, 6, size=shape).astype(dtype)
        else:
            power = rng.gamma(12.0, size=shape).astype(dtype)
            power[rng.integers(0, shape[0], 30), rng.integers(0, shape[1], 30)] *= 1e3  # targets
        rings = sorted_rings(power, guard, train)
        for rank in (1, 17, int(round(0.75 * rings.shape[-1])), rings.shape[-1]):
            res = run_cfar(power, CfarKind.OS, guard, train, threshold_db=3.0, rank=rank)
            assert res.noise.dtype == np.float64
            assert np.array_equal(res.noise, rings[..., rank - 1].astype(np.float64)), rank


# -- threshold factors ---------------------------------------------------------------------------


def test_ca_factor_closed_form_exponential():
    n, pfa = 248, 1e-5
    factor = threshold_factor(CfarKind.CA, pfa, n)
    assert (1 + factor / n) ** -n == pytest.approx(pfa, rel=1e-9)


def test_os_gamma_pfa_against_order_statistic_monte_carlo():
    # Independent check of the numerical integral: draw the order statistic directly.
    rng = np.random.default_rng(11)
    n, k, shape, trials = 16, 12, 3, 400_000
    factor = threshold_factor(CfarKind.OS, 1e-2, n, rank=k, n_channels=shape)
    train = np.partition(rng.gamma(shape, size=(trials, n)), k - 1, axis=1)[:, k - 1]
    cut = rng.gamma(shape, size=trials)
    measured = np.mean(cut > factor * train)
    assert measured == pytest.approx(1e-2, rel=0.05)  # 4000 expected events: ~1.6 % sd


def test_os_exponential_product_formula_matches_integral_limit():
    n, k, factor = 248, 186, 7.0
    exact = false_alarm_probability(CfarKind.OS, factor, n, rank=k, n_channels=1)
    i = np.arange(k)
    assert exact == pytest.approx(np.prod((n - i) / (n - i + factor)), rel=1e-12)
    # The Gamma path, integrated numerically, is continuous in the shape at K = 1.
    near = false_alarm_probability(CfarKind.OS, factor, n, rank=k, n_channels=1 + 1e-9)
    assert near == pytest.approx(exact, rel=1e-6)


def test_hann_bin_correlation():
    assert window_bin_correlation(hann(64, sym=False)) == pytest.approx(HANN_BIN_CORRELATION, abs=1e-12)


# -- false-alarm rate in noise --------------------------------------------------------------------


@pytest.mark.parametrize("n_channels", [1, 12])
@pytest.mark.parametrize("kind", list(CfarKind))
def test_false_alarm_rate_independent_cells(kind, n_channels):
    """Single-channel |X|^2 is exponential, a 12-channel sum Gamma(12): the rate matches both."""
    rng = np.random.default_rng(100 + n_channels)
    pfa, n_maps = 1e-3, 30
    false_alarms = 0
    for _ in range(n_maps):
        power = rng.gamma(n_channels, size=(256, 64))
        false_alarms += run_cfar(power, kind, pfa=pfa, n_channels=n_channels).n_detections
    rate = false_alarms / (n_maps * 256 * 64)
    assert abs(rate / pfa - 1) < 0.3, rate


def _noise_rdm(rng: np.random.Generator, n_channels: int, n_samples=256, n_chirps=64) -> np.ndarray:
    """Thermal noise through the simulator's processing: Hann windows, range FFT, Doppler IFFT."""
    wr = hann(n_samples, sym=False)
    wd = hann(n_chirps, sym=False)
    shape = (n_channels, n_chirps, n_samples)
    adc = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)).astype(np.complex64)
    x = np.fft.fft(adc * (wr / wr.sum()), axis=2)
    x = np.fft.fftshift(np.fft.ifft(x * (wd / wd.sum())[:, None], axis=1) * n_chirps, axes=1)
    return (np.abs(x) ** 2).sum(axis=0).T  # [range, doppler]


@pytest.mark.parametrize("n_channels,pfa,n_maps", [(1, 1e-4, 200), (12, 1e-3, 30)])
def test_false_alarm_rate_windowed_rdm_ca(n_channels, pfa, n_maps):
    """On a real (Hann-windowed) noise RDM the bin-correlation correction keeps CA-CFAR's rate."""
    rng = np.random.default_rng(5)
    corr = (HANN_BIN_CORRELATION, HANN_BIN_CORRELATION)
    fa_plain = fa_corr = 0
    for _ in range(n_maps):
        power = _noise_rdm(rng, n_channels)
        fa_plain += run_cfar(power, CfarKind.CA, pfa=pfa, n_channels=n_channels).n_detections
        fa_corr += run_cfar(power, CfarKind.CA, pfa=pfa, n_channels=n_channels,
                            bin_correlation=corr).n_detections
    cells = n_maps * 256 * 64
    assert abs(fa_corr / cells / pfa - 1) < 0.3
    if n_channels == 1:  # the correction is needed there: correlated training cells
        assert fa_plain / cells / pfa > 1.3


# -- detection probability, non-fluctuating target -----------------------------------------------


def _noise_statistic_pdf(kind: CfarKind, n: int, k: int | None, shape: int):
    """Density of the noise estimate Y in units of the per-channel noise power."""
    if kind is CfarKind.CA:
        return stats.gamma(n * shape, scale=1.0 / n).pdf
    g = stats.gamma(shape)
    log_c = special.gammaln(n + 1) - special.gammaln(k) - special.gammaln(n - k + 1)
    return lambda y: np.exp(log_c + (k - 1) * g.logcdf(y) + (n - k) * g.logsf(y) + g.logpdf(y))


def cfar_pd_swerling0(kind, snr, factor, n, k, shape):
    """Exact Pd of the CFAR for a constant-amplitude target: Marcum Q averaged over Y.

    With unit-variance complex noise, 2 x (sum over K channels of |A + n|^2) is non-central
    chi-square with 2K degrees of freedom and non-centrality 2 K snr; the CFAR compares it
    with factor x Y, Y independent of the CUT.
    """
    pdf = _noise_statistic_pdf(kind, n, k, shape)
    y = np.linspace(0.0, 4.0 * shape + 10.0, 40001)[1:]  # Y is concentrated near its mean, ~shape
    integrand = stats.ncx2.sf(2 * factor * y, 2 * shape, 2 * shape * snr) * pdf(y)
    return float(integrate.trapezoid(integrand, y))


@pytest.mark.parametrize("kind,n_channels", [(CfarKind.CA, 1), (CfarKind.OS, 1), (CfarKind.CA, 12)])
def test_detection_probability_follows_marcum(kind, n_channels):
    """Measured Pd at the SNRs where the exact CFAR Pd is 0.5 and 0.9.

    Reference: Swerling 0 (Marcum Q, scipy.stats.ncx2) averaged over the distribution of the
    CFAR noise estimate, i.e. the exact Pd of this detector, which includes its CFAR loss. The
    loss itself is checked too: the CFAR needs more SNR than a detector that knows the noise
    power, but for N = 248 less than 1 dB more.
    """
    rng = np.random.default_rng(21 + n_channels)
    pfa = 1e-4
    res0 = run_cfar(np.ones((256, 64)), kind, pfa=pfa, n_channels=n_channels)
    factor, n, k = res0.factor, res0.n_train, res0.rank
    rows, cols = np.meshgrid(np.arange(11, 245, 22), np.arange(8, 64, 16), indexing="ij")
    n_maps = 40
    for pd_target in (0.5, 0.9):
        snr = optimize.brentq(lambda s, p: cfar_pd_swerling0(kind, s, factor, n, k, n_channels) - p,
                              1e-2, 1e3, args=(pd_target,))
        # ideal detector: known noise power, fixed threshold at the same Pfa
        t_ideal = stats.chi2.isf(pfa, 2 * n_channels)
        snr_ideal = optimize.brentq(
            lambda s, t, p: stats.ncx2.sf(t, 2 * n_channels, 2 * n_channels * s) - p, 1e-2, 1e3,
            args=(t_ideal, pd_target))
        loss_db = 10 * math.log10(snr / snr_ideal)
        assert 0 < loss_db < 1.0
        amp = math.sqrt(snr)
        hits = trials = 0
        for _ in range(n_maps):
            shape = (n_channels, 256, 64)
            x = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / math.sqrt(2)
            phase = rng.uniform(0, 2 * np.pi, size=(n_channels, rows.size))
            x[:, rows.ravel(), cols.ravel()] += amp * np.exp(1j * phase)
            mask = run_cfar((np.abs(x) ** 2).sum(axis=0), kind, pfa=pfa, n_channels=n_channels).mask
            hits += mask[rows, cols].sum()
            trials += rows.size
        assert abs(hits / trials - pd_target) < 0.1, (pd_target, hits / trials)


def test_threshold_db_and_pfa_consistent():
    rng = np.random.default_rng(0)
    power = rng.exponential(size=(64, 32))
    a = run_cfar(power, CfarKind.OS, (1, 1), (4, 3), pfa=1e-3)
    b = run_cfar(power, CfarKind.OS, (1, 1), (4, 3), threshold_db=10 * math.log10(a.factor))
    assert b.pfa == pytest.approx(1e-3, rel=1e-6)
    assert np.array_equal(a.mask, b.mask)


def test_rejects_window_larger_than_map():
    with pytest.raises(ValueError):
        run_cfar(np.ones((8, 64)), CfarKind.CA, (2, 2), (8, 4))
    with pytest.raises(ValueError):
        run_cfar(np.ones((64, 8)), CfarKind.CA, (2, 2), (8, 4))
