"""Angle estimation for detected range-Doppler cells by FFT beamforming over the virtual array.

Conventions (those of the simulator, ``simtest.radar``):

- RD cube: complex [n_virtual, n_range, n_doppler]; channel ``c = tx * n_rx + rx``; range bin r
  is at ``r * range_resolution_m``; Doppler bin k at ``(k - n_doppler // 2) *
  velocity_resolution_mps``, positive approaching.
- A target in unit direction u (radar frame: x boresight, y left, z up) gives channel c the
  phase ``exp(-j 2 pi u.p_c / lambda)`` with ``p_c`` the virtual position (tx + rx). The
  beamformer is therefore ``B(u) = sum_c x_c exp(+j 2 pi u.p_c / lambda)``.
- TDM-MIMO: TX m transmits in slot m, so radial velocity v adds ``exp(-j 2 pi f_D m T_c)`` to
  TX m's channels (``f_D = 2 v / lambda``, ``T_c`` the chirp period). It is removed with the
  cell's Doppler velocity before beamforming.

Method. Virtual positions lie on a half-wavelength grid (presets give them in half
wavelengths), so ``B`` on the grid ``u_y = 2 k / M_y``, ``u_z = 2 l / M_z`` is a zero-padded 2-D
inverse FFT of the channels scattered onto that grid (coincident virtual elements add;
the FFT runs along azimuth on the occupied rows, the elevation DFT is a matrix product). The
peak is searched in the visible region ``u_y^2 + u_z^2 <= 1`` and refined per axis by a
parabola through the log power of the peak and its two neighbours. Then ``az = atan2(u_y,
u_x)``, ``el = asin(u_z)`` with ``u_x = sqrt(1 - u_y^2 - u_z^2)``. An array with a single row
has no elevation: el = 0 and only the azimuth FFT is done.

Doppler folds. A true velocity ``v + k 2 v_max`` (k integer) reads as v, and compensating
with v leaves a phase ``exp(-j 2 pi k m / n_tx)`` on TX m, which biases the angle. The
beamformer tests the distinguishable folds (``mmemp.baselines.dealias``): every hypothesis is
compensated and beamformed, the one whose peak within +-30 deg elevation is highest wins
(fold 0 unless another beats it by ``fold_margin_db``), the angle comes from its spectrum and
its unfolded velocity is reported. It is on by default where a wrong fold costs at least
3 dB at every azimuth (``FftBeamformer.fold_gap_db``: 3.6 dB ``default``, 3.2 dB ``cascade``).

Speed: all snapshots and hypotheses go through one batched azimuth FFT in single precision.
For one row, or two rows half a wavelength apart (``default``), the maximum over elevation
has a closed form per azimuth bin (``FftBeamformer._profile``), so no elevation grid is
formed; its arctangent and cosine are evaluated only on the bins where ``|F0|^2 + |F1|^2 + 2
|F0 conj(F1)|`` (the same power where the best elevation is inside the limit, a bound elsewhere)
reaches the profile at the bin of the largest bound (``_pair_peak``): 945 detections, three
folds 9.0 -> 4.2 ms, same folds and peaks, azimuth within 1.4e-4 deg (float rounding of the
transcendentals, whose vector and scalar paths differ in the last bit). Other
arrays (``cascade``) search the grid without forming it: rows fed by a single TX (the
cascade's three raised rows) take every hypothesis' compensation as one phase, so they are
transformed once per detection instead of once per hypothesis; ``(sum_r |F_r(u_y)|)^2`` bounds
the power at every elevation of an azimuth bin, and the exact power (the elevation sum, row by
row in single precision) is formed only on the bins whose bound reaches the power found at the
bin of the largest bound -- ~9 of 512 per detection and hypothesis on the street-canyon frames.
The result is the full grid's argmax and refinement; the sums' order differs from a matrix
product's by float rounding (ray-traced street-canyon cascade frames, 15689 detections: every
fold and grid peak the same, azimuth within 3e-5 deg, elevation 4e-5 deg, peak power 1e-6
relative), and the elevation sums no longer depend on the batch (a matrix product's blocking
did). 1614 detections x 192 channels x 5 folds: 598 -> 59 ms of CPU on one thread.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mmemp.baselines.dealias import (
    choose_fold,
    fold_candidates,
    fold_compensation,
    static_folds,
    tdm_compensation,
    unfold_velocity,
)
from mmemp.pointcloud import PointCloud

if TYPE_CHECKING:
    from simtest.radar.presets import RadarPreset

__all__ = ["AngleEstimates", "FftBeamformer", "detections_to_pointcloud", "estimate_noise_power",
           "static_scene_folds"]


def _next_pow2(n: int) -> int:
    return 1 << max(0, int(n - 1).bit_length())


@dataclass(frozen=True)
class AngleEstimates:
    """Per-detection output of :class:`FftBeamformer`, each array [D].

    Attributes:
        azimuth_rad: from x towards y [rad].
        elevation_rad: from the x-y plane towards z [rad]; 0 for single-row arrays.
        radial_velocity_mps: unfolded radial velocity, the cell's plus ``fold * 2 v_max``; the
            TDM compensation used it. Positive approaching [m/s].
        fold: integer Doppler fold k of the radial velocity (0 when de-aliasing is off); the
            angle was compensated with it except where :func:`static_scene_folds` relabelled a
            point the test had unfolded.
        beam_power: |B|^2 at the peak grid point of the chosen fold, in units of the input power.
    """

    azimuth_rad: np.ndarray
    elevation_rad: np.ndarray
    radial_velocity_mps: np.ndarray
    fold: np.ndarray
    beam_power: np.ndarray


class FftBeamformer:
    """Zero-padded 2-D FFT beamformer for one radar preset, with TDM Doppler de-aliasing.

    Args:
        preset: a ``simtest.radar.presets.RadarPreset`` (only its wavelength, virtual positions,
            n_tx, n_rx and chirp period are used).
        oversample: FFT bins per array element along each axis (before the power-of-two round-up);
            with the parabolic refinement 4 keeps the peak bias far below a resolution cell.
        min_bins: least FFT size along (azimuth, elevation).
        dealias: test the Doppler-fold hypotheses (:mod:`mmemp.baselines.dealias`). None (the
            default) turns it on where the array tells folds apart: where a wrong fold costs at
            least ``min_fold_gap_db`` of noise-free peak power at every azimuth in +-70 deg
            (:attr:`fold_gap_db`; 3.6 dB for the ``default`` preset).
        max_fold: folds ``-max_fold .. max_fold`` are tried (those equal modulo n_tx once).
        fold_margin_db: a non-zero fold must beat fold 0's peak by this much, else fold 0 stays.
        fold_elevation_limit_rad: the fold test scores each hypothesis by its peak within
            ``|elevation| <= limit`` (targets near the radar horizon); the angle itself comes
            from the whole visible spectrum of the chosen fold.
        min_fold_gap_db: the array's worst-case wrong-fold loss below which ``dealias=None`` is off.
        array_cal: per-channel corrections of the board (:mod:`mmemp.baselines.array_cal`: an
            ``ArrayCalibration``, its JSON file, or a [C] complex vector); every snapshot is multiplied by
            them before anything else. None (the default): the snapshots as given.
    """

    def __init__(self, preset: RadarPreset, oversample: int = 4, min_bins: tuple[int, int] = (64, 16),
                 dealias: bool | None = None, max_fold: int = 2, fold_margin_db: float = 2.0,
                 fold_elevation_limit_rad: float = math.radians(30.0), min_fold_gap_db: float = 3.0,
                 array_cal=None) -> None:
        lam = preset.wavelength_m
        half = preset.virtual_positions_m[:, 1:] / (lam / 2)  # [C, 2] (y, z) in half wavelengths
        grid = np.round(half)
        if np.max(np.abs(half - grid)) > 1e-6:
            raise ValueError("virtual positions are not on a half-wavelength grid, "
                             "which the FFT beamformer needs")
        grid = (grid - grid.min(axis=0)).astype(np.int64)
        self._channel_y = grid[:, 0].astype(np.float64)  # [C] half wavelengths
        self.wavelength_m = float(lam)
        self.n_virtual = int(len(grid))
        self.tx_index = np.repeat(np.arange(preset.n_tx), preset.n_rx)
        if len(self.tx_index) != self.n_virtual:
            raise ValueError("n_tx * n_rx does not match the number of virtual positions")
        self.n_tx = int(preset.n_tx)
        self.chirp_period_s = float(preset.chirp_period_s)
        # v_max = lambda / (4 n_tx T_c): one fold is 2 v_max
        self.max_velocity_mps = self.wavelength_m / (4 * self.n_tx * self.chirp_period_s)
        unique, inverse = np.unique(grid, axis=0, return_inverse=True)
        inverse = inverse.ravel()
        # coincident virtual elements add coherently (channel c goes to grid point inverse[c])
        if len(unique) == self.n_virtual:  # all distinct: the channels in their own order
            unique, inverse = grid, np.arange(self.n_virtual)
        self.grid_y, self.grid_z = unique[:, 0], unique[:, 1]
        n_y, n_z = int(grid[:, 0].max()) + 1, int(grid[:, 1].max()) + 1
        self.has_elevation = n_z > 1
        self.m_y = _next_pow2(max(min_bins[0], oversample * n_y))
        self.m_z = _next_pow2(max(min_bins[1], oversample * n_z)) if self.has_elevation else 1
        u_y = np.fft.fftfreq(self.m_y) * 2.0
        # elevation grid in ascending order (circular neighbours stay neighbours), so the fold
        # test's elevation window is one contiguous block of rows
        u_z = np.fft.fftshift(np.fft.fftfreq(self.m_z) * 2.0) if self.has_elevation else np.zeros(1)
        self._u_y, self._u_z = u_y, u_z
        self._rows, row_of_channel = np.unique(self.grid_z, return_inverse=True)
        self._row_of_z = row_of_channel.ravel()
        self._elev_dft = np.exp(1j * np.pi * u_z[:, None] * self._rows[None, :]).astype(np.complex64)  # [m_z, R]
        self._visible = ((u_z[:, None] ** 2 + u_y[None, :] ** 2) <= 1.0).astype(np.float32)  # [m_z, m_y]
        inside = np.flatnonzero(np.abs(u_z) <= math.sin(min(abs(fold_elevation_limit_rad), math.pi / 2)) + 1e-12)
        self._window = slice(int(inside.min()), int(inside.max()) + 1)
        # one row, or two rows half a wavelength apart: the elevation maximum has a closed form
        self._closed_form = self._rows.size == 1 or (self._rows.size == 2 and self._rows[1] - self._rows[0] == 1)
        self._visible_limit = np.sqrt(np.clip(1.0 - u_y**2, 0.0, None)).astype(np.float32)  # [m_y]
        limit = math.sin(min(abs(fold_elevation_limit_rad), math.pi / 2))
        self._window_limit = np.minimum(self._visible_limit, np.float32(limit))
        # channels -> (row, y) of the grid; coincident channels add in channel order, so a snapshot's
        # beams do not depend on the batch it comes in
        row_of_channel, y_of_channel = self._row_of_z[inverse], unique[inverse, 0]
        self._scatter = _scatter_plan(np.arange(self.n_virtual), row_of_channel, y_of_channel)
        # a row fed by one TX gets one phase from every hypothesis' TDM compensation: it is transformed
        # once per detection and phased where it is used; rows of several TXs are transformed per hypothesis
        tx_of_row = [np.unique(self.tx_index[row_of_channel == r]) for r in range(self._rows.size)]
        self._phased_rows = np.array([r for r, t in enumerate(tx_of_row) if t.size == 1], dtype=np.int64)
        self._coherent_rows = np.array([r for r, t in enumerate(tx_of_row) if t.size != 1], dtype=np.int64)
        self._phased_tx = np.array([int(tx_of_row[r][0]) for r in self._phased_rows], dtype=np.int64)
        # per group (coherent rows, phased rows): passes of (row in the group, grid y [k], channels [k])
        self._groups = []
        for rows in (self._coherent_rows, self._phased_rows):
            renum = np.full(self._rows.size, -1)
            renum[rows] = np.arange(rows.size)
            channels = np.flatnonzero(np.isin(row_of_channel, rows))
            passes = []
            for ch, row, y in _scatter_plan(channels, renum[row_of_channel[channels]], y_of_channel[channels]):
                for r in np.unique(row):
                    order = np.argsort(y[row == r])
                    yr, cr = y[row == r][order], ch[row == r][order]
                    run = yr.size and np.array_equal(yr, np.arange(yr[0], yr[0] + yr.size))
                    passes.append((int(r), slice(int(yr[0]), int(yr[0]) + yr.size) if run else yr, cr))
            self._groups.append(passes)
        self.max_fold = int(max_fold)
        self.fold_elevation_limit_rad = float(min(abs(fold_elevation_limit_rad), math.pi / 2))
        self.fold_margin_db = float(fold_margin_db)
        self.fold_hypotheses = fold_candidates(self.max_fold, self.n_tx)
        self.fold_gap_db = self._fold_gap_db()
        self.dealias = bool(self.fold_gap_db >= min_fold_gap_db) if dealias is None else bool(dealias)
        if not self.dealias:
            self.fold_hypotheses = np.zeros(1, dtype=np.int64)
        self.array_cal = None
        if array_cal is not None:
            from mmemp.baselines.array_cal import corrections_for

            self.array_cal = corrections_for(array_cal, preset)  # [C] complex64

    def _calibrated(self, x: np.ndarray) -> np.ndarray:
        """Snapshots [D, C] times the array calibration's corrections (unchanged without one)."""
        return x if self.array_cal is None else x * self.array_cal

    def _fold_gap_db(self) -> float:
        """Worst noise-free loss [dB] of a wrong fold's test score against the right one's.

        Over azimuth -70 .. 70 deg at elevation 0; infinite when only one fold is distinct.
        """
        folds = fold_candidates(self.max_fold, self.n_tx)
        if len(folds) < 2:
            return math.inf
        az = np.radians(np.arange(-70.0, 70.5, 1.0))
        steer = np.exp(-1j * np.pi * np.sin(az)[:, None] * self._channel_y[None, :])  # [A, C]
        comp = fold_compensation(folds, self.tx_index, self.n_tx)  # [H, C]
        score = self._fold_scores(self._row_beams((steer[:, None, :] * comp[None]).reshape(-1, self.n_virtual)))
        score = score.reshape(len(az), len(folds))  # fold 0 first: the right hypothesis
        return float(10 * np.log10(score[:, 0] / score[:, 1:].max(axis=1)).min())

    def _row_beams(self, x: np.ndarray) -> np.ndarray:
        """[B, C] compensated snapshots -> [R, B, m_y] complex64 azimuth beams of each array row.

        ``F_r(u_y) = sum_{c in row r} x_c exp(+j pi u_y y_c)``: an unscaled inverse FFT of the
        row's channels scattered onto the half-wavelength grid.
        """
        from scipy import fft

        return fft.ifft(_scatter(np.asarray(x, dtype=np.complex64), self._scatter, self._rows.size, self.m_y),
                        axis=2, norm="forward")

    def _beam_power(self, f: np.ndarray) -> np.ndarray:
        """[R, B, m_y] row beams -> [m_z, B, m_y] float32 beam power on the grid, invisible region 0.

        B(u) = sum_r F_r(u_y) exp(+j pi u_z z_r): the elevation DFT as one matrix product.
        """
        if self.has_elevation:
            b = (self._elev_dft @ f.reshape(self._rows.size, -1)).reshape(self.m_z, f.shape[1], self.m_y)
        else:
            b = f
        p = b.real**2
        p += b.imag**2
        p *= self._visible[:, None, :]
        return p

    def _profile(self, f: np.ndarray, limit_uz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row-pair arrays: max over ``|u_z| <= limit_uz(u_y)`` of the beam power, in closed form.

        With rows at z = 0 and 1 half wavelength, ``|B|^2 = |F0|^2 + |F1|^2 + 2 |c| cos(phi - pi u_z)``,
        ``c = F0 conj(F1)``, ``phi = arg c``: unimodal in u_z on the circle, so the best u_z is phi / pi
        clipped to the limit. A single row has ``|B|^2 = |F0|^2`` and u_z = 0.

        Args:
            f: [R, B, m_y] row beams (R = 1 or 2).
            limit_uz: [m_y] largest |u_z| allowed at each azimuth bin (<= sqrt(1 - u_y^2)).

        Returns:
            power [B, m_y] float32 and the u_z that attains it [B, m_y].
        """
        if f.shape[0] == 1:
            return (f[0].real**2 + f[0].imag**2), np.zeros(f.shape[1:], dtype=np.float32)
        f0, f1 = f[0], f[1]
        c = f0 * f1.conj()
        mag = np.abs(c)
        u_free = np.angle(c) / np.float32(np.pi)
        u_z = np.clip(u_free, -limit_uz, limit_uz)
        p = f0.real**2 + f0.imag**2 + f1.real**2 + f1.imag**2
        p += 2 * mag * np.cos(np.float32(np.pi) * (u_free - u_z))
        return p, u_z

    def _fold_scores(self, f: np.ndarray) -> np.ndarray:
        """[R, B, m_y] row beams -> [B] fold-test score: peak power within the elevation window."""
        if self._closed_form and f.shape[0] == 2:
            return self._pair_peak(f, self._pair_bound(f), np.arange(f.shape[1]), self._window_limit)[0]
        if self._closed_form:
            return self._profile(f, self._window_limit)[0].max(axis=1)
        return self._beam_power(f)[self._window].max(axis=(0, 2))

    @staticmethod
    def _pair_bound(f: np.ndarray) -> np.ndarray:
        """[B, m_y] ``|F0|^2 + |F1|^2 + 2 |F0 conj(F1)|``: :meth:`_profile`'s power where the best u_z is within
        the limit (the same float operations, the cosine being 1), an upper bound of it elsewhere."""
        f0, f1 = f[0], f[1]
        p = f0.real**2 + f0.imag**2 + f1.real**2 + f1.imag**2
        p += 2 * np.abs(f0 * f1.conj())
        return p

    @staticmethod
    def _pair_at(f: np.ndarray, beam: np.ndarray, ky: np.ndarray, limit_uz: np.ndarray) -> tuple[np.ndarray, ...]:
        """:meth:`_profile` (power and u_z, each [P]) of row pairs at the grid points (beam [P], ky [P])."""
        f0, f1 = f[0][beam, ky], f[1][beam, ky]
        c = f0 * f1.conj()
        mag = np.abs(c)
        u_free = np.angle(c) / np.float32(np.pi)
        limit = limit_uz[ky]
        u_z = np.clip(u_free, -limit, limit)
        p = f0.real**2 + f0.imag**2 + f1.real**2 + f1.imag**2
        p += 2 * mag * np.cos(np.float32(np.pi) * (u_free - u_z))
        return p, u_z

    def _pair_peak(self, f: np.ndarray, bound: np.ndarray, beam: np.ndarray, limit_uz: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """(max [P], first argmax [P]) over azimuth of :meth:`_profile`'s power of the beams ``beam`` [P].

        The profile (an arctangent and a cosine per bin) is evaluated only where ``bound`` (the
        beams' :meth:`_pair_bound`) reaches its value at the bin of the largest bound; elsewhere
        it is below that value, so maximum and argmax are those of the whole profile.
        """
        b = bound[beam]
        rows = np.arange(len(beam))
        top = b.argmax(axis=1)
        floor = self._pair_at(f, beam, top, limit_uz)[0]
        keep = ~(b < floor[:, None])  # NaN stays in
        keep[rows, top] = True
        det, ky = np.divmod(np.flatnonzero(keep), self.m_y)
        p = self._pair_at(f, beam[det], ky, limit_uz)[0]
        starts = np.flatnonzero(np.r_[True, det[1:] != det[:-1]])
        peak = np.maximum.reduceat(p, starts)
        at_peak = (p == peak[det]) | (np.isnan(p) & np.isnan(peak[det]))
        return peak, np.minimum.reduceat(np.where(at_peak, ky, np.iinfo(np.int64).max), starts)

    def _fixed(self) -> FftBeamformer:
        """A shallow copy that tests no folds (fold 0 only), for compensating given velocities."""
        import copy

        other = copy.copy(self)
        other.fold_hypotheses = np.zeros(1, dtype=np.int64)
        return other

    def fold_scores(self, snapshots: np.ndarray, velocity_mps: np.ndarray) -> np.ndarray:
        """[D, H] fold-test score of each hypothesis in :attr:`fold_hypotheses`.

        The peak beam power (input power units) within the elevation window after compensating
        the snapshot [D, n_virtual] with cell velocity [D] [m/s] plus the hypothesis' fold.
        """
        x = self._calibrated(np.asarray(snapshots))
        v = np.asarray(velocity_mps, dtype=np.float64)
        if self._closed_form:
            comp = tdm_compensation(v, self.fold_hypotheses, self.tx_index, wavelength_m=self.wavelength_m,
                                    chirp_period_s=self.chirp_period_s, n_tx=self.n_tx)
            f = self._row_beams((x[:, None, :] * comp).reshape(len(x) * len(self.fold_hypotheses), -1))
            return self._fold_scores(f).reshape(len(x), -1)
        beams = self._split_beams(x, v)
        bound = self._bound(beams)
        return self._window_search(beams, bound)[0]

    def _split_beams(self, x: np.ndarray, v: np.ndarray, work: dict | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Row beams of D snapshots [D, C] compensated with cell velocities v [D] and each hypothesis.

        Returns ``(coherent [Rc, D H, m_y], phased [Rp, D, m_y], phase [Rp, D, H])``, complex64: the
        beams of rows fed by several TXs per hypothesis (row ``r`` of ``_coherent_rows``), and those of
        the single-TX rows (``_phased_rows``) uncompensated, the hypothesis' beam being ``phase * phased``.
        The compensation depends on the TX slot only, so it is formed per slot, not per channel.
        ``work`` keeps the grids between calls (no fresh pages per batch); the beams are overwritten
        by the next call with the same ``work``.
        """
        from scipy import fft

        n, n_hyp = len(x), len(self.fold_hypotheses)
        comp = tdm_compensation(v, self.fold_hypotheses, np.arange(self.n_tx), wavelength_m=self.wavelength_m,
                                chirp_period_s=self.chirp_period_s, n_tx=self.n_tx).astype(np.complex64)
        x = np.asarray(x, dtype=np.complex64)
        # channel c = tx n_rx + rx: the slot phase broadcast over each TX's channels
        n_rx = self.n_virtual // self.n_tx
        compensated = (x.reshape(n, 1, self.n_tx, n_rx) * comp[:, :, :, None]).reshape(n * n_hyp, self.n_virtual)
        out = []
        for name, passes, n_rows, values in (("coherent", self._groups[0], self._coherent_rows.size, compensated),
                                             ("phased", self._groups[1], self._phased_rows.size, x)):
            g = _workspace(work, name, (n_rows, len(values), self.m_y))
            for j, (r, y, ch) in enumerate(passes):
                vals = values[:, ch]
                if isinstance(y, slice):
                    g[r][:, y] = vals  # the first pass of a row that fills a run of bins
                elif j < n_rows:  # the first pass of each row
                    g[r][:, y] = vals
                elif g[r].flags.c_contiguous:  # coincident channels: add by flat index (take + put of a view)
                    row = g[r].reshape(-1)
                    at = (np.arange(len(values))[:, None] * self.m_y + y[None, :]).ravel()
                    row.put(at, row.take(at) + vals.ravel())
                else:
                    g[r][:, y] += vals
            out.append(fft.ifft(g, axis=2, norm="forward") if n_rows else g)
        phase = comp[:, :, self._phased_tx].transpose(2, 0, 1)
        return out[0], out[1], phase

    def _bound(self, beams: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
        """[D, H, m_y] float32 upper bound ``(sum_r |F_r(u_y)|)^2`` of the beam power at every elevation."""
        coherent, phased, _ = beams
        n, n_hyp = phased.shape[1], len(self.fold_hypotheses)
        mag = np.abs(coherent[0]).reshape(n, n_hyp, self.m_y) if coherent.shape[0] else np.zeros(
            (n, n_hyp, self.m_y), dtype=np.float32)
        for r in range(1, coherent.shape[0]):
            mag += np.abs(coherent[r]).reshape(n, n_hyp, self.m_y)
        if phased.shape[0]:
            mag += np.abs(phased).sum(axis=0)[:, None, :]
        mag *= mag
        return mag

    def _columns(self, beams: tuple[np.ndarray, np.ndarray, np.ndarray], det: np.ndarray, hyp: np.ndarray,
                 ky: np.ndarray, elevation: slice = slice(None)) -> np.ndarray:
        """[Z, P] float32 beam power over the elevation bins ``elevation`` (invisible region 0) of P columns.

        Column p is azimuth bin ``ky[p]`` of detection ``det[p]`` under hypothesis ``hyp[p]``:
        ``B(u) = sum_r F_r(u_y) exp(+j pi u_z z_r)`` summed row by row, element-wise, so a grid point's
        value does not depend on which other columns are computed with it.
        """
        coherent, phased, phase = beams
        n_hyp = len(self.fold_hypotheses)
        f = np.empty((self._rows.size, len(det)), dtype=np.complex64)  # flat takes: cheaper than fancy indexing
        f[self._coherent_rows] = coherent.reshape(len(coherent), -1).take((det * n_hyp + hyp) * self.m_y + ky, axis=1)
        f[self._phased_rows] = (phased.reshape(len(phased), -1).take(det * self.m_y + ky, axis=1)
                                * phase.reshape(len(phase), -1).take(det * n_hyp + hyp, axis=1))
        dft = self._elev_dft[elevation]
        # row 0 lies at z = 0: its factor is exactly 1
        b = np.repeat(f[:1], len(dft), axis=0) if self._rows[0] == 0 else dft[:, 0, None] * f[0]
        for r in range(1, self._rows.size):
            b += dft[:, r, None] * f[r]
        p = b.real**2
        p += b.imag**2
        p *= self._visible[elevation][:, ky]
        return p

    def _window_search(self, beams, bound: np.ndarray) -> tuple[np.ndarray, ...]:
        """Fold-test scores [D, H] and the grid columns that can hold a peak.

        The exact power is formed only on the azimuth bins whose bound reaches a power attained
        within the elevation window (at the bin of the largest bound): the others cannot hold the
        window's maximum, nor the visible region's (which is at least as large). Returns
        ``(score [D, H], det [P], hyp [P], ky [P])``, the candidate columns in (det, hyp, ky) order
        with every (det, hyp) among them.
        """
        n, n_hyp = bound.shape[:2]
        det, hyp = np.divmod(np.arange(n * n_hyp), n_hyp)
        flat = bound.reshape(n * n_hyp, -1)
        top = flat.argmax(axis=1)
        floor = self._columns(beams, det, hyp, top, self._window).max(axis=0)
        keep = ~(flat * np.float32(1.0 + _BOUND_MARGIN) < floor[:, None])  # NaN stays in
        keep[det, top] = True
        pair, c_ky = np.divmod(np.flatnonzero(keep), self.m_y)
        c_det, c_hyp = np.divmod(pair, n_hyp)
        power = self._columns(beams, c_det, c_hyp, c_ky, self._window)
        starts = np.flatnonzero(np.r_[True, pair[1:] != pair[:-1]])
        score = np.maximum.reduceat(power.max(axis=0), starts).reshape(n, n_hyp)
        return score, c_det, c_hyp, c_ky

    def _sparse_estimate(self, x: np.ndarray, v: np.ndarray, work: dict | None = None) -> tuple[np.ndarray, ...]:
        """Chosen hypothesis index [n], u_y [n], u_z [n], peak power [n] of a batch (arrays without a closed form).

        The same as the full grid's ``argmax`` over (elevation, azimuth) (first of equal maxima in
        row-major order) and its parabolic refinement, from the columns :meth:`_window_search` keeps.
        """
        n, n_hyp = len(x), len(self.fold_hypotheses)
        beams = self._split_beams(x, v, work)
        score, c_det, c_hyp, c_ky = self._window_search(beams, self._bound(beams))
        h = (choose_fold(score, self.fold_hypotheses, self.fold_margin_db) if n_hyp > 1
             else np.zeros(n, dtype=np.int64))
        sel = c_hyp == h[c_det]
        s_det, s_ky = c_det[sel], c_ky[sel]
        p = self._columns(beams, s_det, h[s_det], s_ky)
        col_max, col_kz = p.max(axis=0), p.argmax(axis=0)
        starts = np.flatnonzero(np.r_[True, s_det[1:] != s_det[:-1]])
        peak = np.maximum.reduceat(col_max, starts)[s_det]
        at_peak = (col_max == peak) | (np.isnan(col_max) & np.isnan(peak))
        flat = np.where(at_peak, col_kz * self.m_y + s_ky, np.iinfo(np.int64).max)
        kz, ky = np.divmod(np.minimum.reduceat(flat, starts), self.m_y)
        rows = np.arange(n)
        # the columns either side of the peak's, for the refinement along both axes
        three = self._columns(beams, np.repeat(rows, 3), np.repeat(h, 3),
                              ((ky[:, None] + np.arange(-1, 2)) % self.m_y).ravel()).reshape(self.m_z, n, 3)
        along_y = three[kz, rows]  # [n, 3]
        u_y = self._u_y[ky] + _parabola(along_y, np.ones(n, dtype=np.int64)) * (2.0 / self.m_y)
        u_z = self._u_z[kz] + _parabola(three[:, :, 1].T, kz) * (2.0 / self.m_z)
        return h, u_y, u_z, along_y[:, 1]

    def __call__(
        self, snapshots: np.ndarray, velocity_mps: np.ndarray, chunk: int | None = None, *,
        folds: np.ndarray | None = None,
    ) -> AngleEstimates:
        """Estimate the direction (and Doppler fold) of D detections.

        Args:
            snapshots: [D, n_virtual] complex channel values of the detected cells.
            velocity_mps: [D] radial velocity of each cell (positive approaching) [m/s].
            chunk: detections beamformed at once (bounds memory); default keeps ~16 MB.
            folds: [D] integer folds to compensate with instead of testing (e.g. from a
                static-scene prior); None runs the test (or takes fold 0 when it is off).

        Returns:
            AngleEstimates, arrays [D].
        """
        x = np.asarray(snapshots)
        v = np.asarray(velocity_mps, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_virtual or v.shape != (len(x),):
            raise ValueError(f"snapshots must be [D, {self.n_virtual}] with velocity [D], "
                             f"got {x.shape} and {v.shape}")
        if folds is not None:
            given = np.asarray(folds, dtype=np.int64)
            if given.shape != v.shape:
                raise ValueError(f"folds must be [{len(v)}], got {given.shape}")
            est = self._fixed()(x, unfold_velocity(v, given, self.max_velocity_mps), chunk)
            return AngleEstimates(azimuth_rad=est.azimuth_rad, elevation_rad=est.elevation_rad,
                                  radial_velocity_mps=est.radial_velocity_mps, fold=given, beam_power=est.beam_power)
        x = self._calibrated(x)  # after the given-folds branch, whose call calibrates
        n_det, n_hyp = len(x), len(self.fold_hypotheses)
        chunk = chunk or max(1, (1 << 22) // (self.m_z * self.m_y * n_hyp if self._closed_form else
                                              16 * self.m_y * n_hyp))
        az = np.empty(n_det)
        el = np.empty(n_det)
        fold = np.zeros(n_det, dtype=np.int64)
        power = np.empty(n_det)
        work: dict = {}  # grids reused across batches
        for s in range(0, n_det, chunk):
            xs, vs = x[s : s + chunk], v[s : s + chunk]
            n = len(xs)
            rows = np.arange(n)
            if not self._closed_form:
                h, u_y, u_z, peak = self._sparse_estimate(xs, vs, work)
            else:
                comp = tdm_compensation(vs, self.fold_hypotheses, self.tx_index, wavelength_m=self.wavelength_m,
                                        chirp_period_s=self.chirp_period_s, n_tx=self.n_tx)  # [n, H, C]
                f = self._row_beams((xs[:, None, :] * comp).reshape(n * n_hyp, -1))  # [R, n H, m_y]
                if self._rows.size == 2:  # the profile's peak and its neighbours only
                    bound = self._pair_bound(f)
                    score = self._pair_peak(f, bound, np.arange(n * n_hyp), self._window_limit)[0]
                    h = (choose_fold(score.reshape(n, n_hyp), self.fold_hypotheses, self.fold_margin_db)
                         if n_hyp > 1 else np.zeros(n, dtype=np.int64))
                    beam = rows * n_hyp + h
                    ky = self._pair_peak(f, bound, beam, self._visible_limit)[1]
                    three = (ky[:, None] + np.arange(-1, 2)) % self.m_y
                    p, uz_at = (a.reshape(n, 3) for a in self._pair_at(f, np.repeat(beam, 3), three.ravel(),
                                                                        self._visible_limit))
                    at = np.ones(n, dtype=np.int64)  # the peak's column of the three
                else:
                    h = (choose_fold(self._fold_scores(f).reshape(n, n_hyp), self.fold_hypotheses,
                                     self.fold_margin_db) if n_hyp > 1 else np.zeros(n, dtype=np.int64))
                    f = f.reshape(self._rows.size, n, n_hyp, self.m_y)[:, rows, h, :]  # [R, n, m_y] chosen fold
                    p, uz_at = self._profile(f, self._visible_limit)  # [n, m_y]
                    ky = at = p.argmax(axis=1)
                delta = _parabola(p, at)
                u_y = self._u_y[ky] + delta * (2.0 / self.m_y)
                # u_z of the peak, interpolated towards the neighbour on the side of the offset
                side = np.where(delta >= 0, 1, -1)
                u0, u1 = uz_at[rows, at].astype(np.float64), uz_at[rows, (at + side) % p.shape[1]]
                du = np.mod(u1 - u0 + 1.0, 2.0) - 1.0  # phi / pi wraps with period 2
                u_z = u0 + np.abs(delta) * du if self.has_elevation else np.zeros(n)
                peak = p[rows, at]
            norm = np.hypot(u_y, u_z)
            over = norm > 1.0
            u_y[over] /= norm[over]
            u_z[over] /= norm[over]
            u_x = np.sqrt(np.clip(1.0 - u_y**2 - u_z**2, 0.0, None))
            az[s : s + n] = np.arctan2(u_y, u_x)
            el[s : s + n] = np.arcsin(np.clip(u_z, -1.0, 1.0))
            fold[s : s + n] = self.fold_hypotheses[h]
            power[s : s + n] = peak
        return AngleEstimates(azimuth_rad=az, elevation_rad=el,
                              radial_velocity_mps=unfold_velocity(v, fold, self.max_velocity_mps),
                              fold=fold, beam_power=power)


#: relative slack of the beam-power bound against float32 rounding of the power it bounds (~1e-6)
_BOUND_MARGIN = 1e-4


def _scatter_plan(channels: np.ndarray, row: np.ndarray, y: np.ndarray) -> list[tuple[np.ndarray, ...]]:
    """Passes ``(channels, row, y)`` that put channels on grid points, coincident ones added in channel order.

    Pass j holds the j-th channel of every grid point that has one, so no pass writes a point twice.
    """
    key = np.asarray(row, dtype=np.int64) * (int(np.max(y, initial=0)) + 1) + np.asarray(y, dtype=np.int64)
    order = np.argsort(key, kind="stable")
    k = key[order]
    first = np.r_[0, np.flatnonzero(np.diff(k)) + 1]
    rank = np.arange(len(k)) - np.repeat(first, np.diff(np.r_[first, len(k)]))
    passes = []
    for j in range(int(rank.max(initial=-1)) + 1):
        pick = np.sort(order[rank == j])
        passes.append((np.asarray(channels)[pick], np.asarray(row)[pick], np.asarray(y)[pick]))
    return passes


def _workspace(work: dict | None, name: str, shape: tuple[int, int, int]) -> np.ndarray:
    """A complex64 grid ``[rows, batch, m_y]``, zero but where the previous batch's elements were written.

    Carved from ``work[name]`` (zeroed once, grown to the largest batch) when ``work`` is given, so
    batches of one call reuse its pages; every batch writes the same grid points first, so the
    rest stays zero.
    """
    if work is None:
        return np.zeros(shape, dtype=np.complex64)
    buf = work.get(name)
    if buf is None or buf.shape[1] < shape[1] or buf.shape[::2] != shape[::2]:
        buf = work[name] = np.zeros(shape, dtype=np.complex64)
    return buf[:, : shape[1]]


def _scatter(x: np.ndarray, plan: list[tuple[np.ndarray, ...]], n_rows: int, m_y: int) -> np.ndarray:
    """[B, C] complex64 channel values -> [n_rows, B, m_y] grid (zeros between elements) by ``plan``."""
    g = np.zeros((n_rows, len(x), m_y), dtype=np.complex64)
    for j, (channels, row, y) in enumerate(plan):
        if j == 0:
            g[row, :, y] = x[:, channels].T
        else:
            g[row, :, y] += x[:, channels].T
    return g


def _parabola(p: np.ndarray, k: np.ndarray) -> np.ndarray:
    """[D] sub-bin offset in (-0.5, 0.5) of the peak ``k`` [D] of each profile p [D, M].

    A parabola through the log power of the peak and its circular neighbours; 0 where that is
    not a maximum or a neighbour lies in the invisible region (power 0).
    """
    n = p.shape[1]
    rows = np.arange(len(p))
    lo, mid, hi = p[rows, (k - 1) % n], p[rows, k], p[rows, (k + 1) % n]
    tiny = 1e-30
    left, centre, right = (np.log(np.maximum(a.astype(np.float64), tiny)) for a in (lo, mid, hi))
    denom = left - 2 * centre + right
    ok = (denom < 0) & (lo > 0) & (hi > 0)
    delta = np.where(ok, 0.5 * (left - right) / np.where(ok, denom, 1.0), 0.0)
    return np.clip(delta, -0.5, 0.5)


def static_scene_folds(bf: FftBeamformer, snapshots: np.ndarray, velocity_mps: np.ndarray,
                       est: AngleEstimates, *, margin_mps: float = 1.0, angle_sigma_rad: float = 0.1,
                       min_points: int = 8, min_inlier_fraction: float = 0.3) -> AngleEstimates:
    """Frame-level fold prior: points consistent with the static scene take its fold.

    The per-detection test assumes one target per cell. Cells holding several scatterers (an
    extended object, facades on both sides at one range) or a multipath ghost (leaving and
    returning along different directions) are not one plane wave under any fold, and the test
    then picks a fold close to at random (``mmemp.baselines.dealias`` notes). Most of them are
    static. So the radar velocity is fitted to the frame's tested velocities (RANSAC, then
    least squares: ``mmemp.baselines.ego_velocity.doppler_ego_velocity``); every point whose cell
    velocity matches the static prediction ``u . v_radar`` at some fold within ``margin_mps +
    angle_sigma_rad |u x v_radar|`` (what an angle error of ``angle_sigma_rad`` moves it by) gets
    that fold as its velocity fold. If the test had left it at fold 0 (ambiguous) it is also
    beamformed again with that fold; if the test had unfolded it, it keeps the angle of that
    compensation, the more coherent one. A point off the fit under its own angle is beamformed
    under every fold; if exactly one fold's angle and velocity fit, it takes that fold (a wrong
    compensation had moved its angle off the fit too). Others (movers) keep their own test. The prior is
    skipped when fewer than ``min_points`` points, or fewer than ``min_inlier_fraction`` of them,
    fit the static scene (no static majority to trust).

    Measured (``python benchmarks/dealias.py --store DIR --static-prior``): on the ray-traced
    highway frames (ego 25 m/s) the aliased single-bounce cells get the right fold 0.969 of the
    time (test alone 0.748), unaliased ones 0.994 (same); on the CI store (urban, 5 m/s, nothing
    aliased) 0.998 single-bounce and 0.990 multipath (test alone 0.993 and 0.917). It is off by
    default: the incoherent cells it relabels are mostly multipath ghosts, and the velocity the
    test gives them (off by 2 v_max) is what the refinement's Doppler-consistency rule catches
    them by -- with an earlier form of this prior on, the CI gate's ghost precision fell from
    0.85 to 0.82. It also doubles the angle stage's time (466 detections: 6.3 -> 12.8 ms).

    Args:
        bf: the beamformer that produced ``est``.
        snapshots: [D, C] cell snapshots; velocity_mps: [D] their cell velocities [m/s].
        est: the per-detection estimates of ``bf(snapshots, velocity_mps)``.

    Returns:
        AngleEstimates with the folds (and their angles) of the static points replaced.
    """
    from mmemp.baselines.ego_velocity import doppler_ego_velocity

    if len(est.fold) < min_points:
        return est
    # elevation is the weak axis (57 deg resolution for ``default``): held to the fold test's window
    az = est.azimuth_rad
    el = np.clip(est.elevation_rad, -bf.fold_elevation_limit_rad, bf.fold_elevation_limit_rad)
    u = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    v_radar, _ = doppler_ego_velocity(u, est.radial_velocity_mps)
    fold, off = static_folds(u, velocity_mps, v_radar, bf.max_velocity_mps)
    # an angle error of delta moves the static prediction by |u x v_radar| delta
    tangential = np.linalg.norm(np.cross(u, v_radar), axis=1)
    static = np.abs(off) < margin_mps + angle_sigma_rad * tangential
    if np.mean(static) < min_inlier_fraction:
        return est
    x = np.asarray(snapshots)
    v_cell = np.asarray(velocity_mps, dtype=np.float64)
    out = {name: getattr(est, name).copy() for name in
           ("azimuth_rad", "elevation_rad", "radial_velocity_mps", "fold", "beam_power")}
    relabel = static & (fold != est.fold)
    out["fold"][relabel] = fold[relabel]
    out["radial_velocity_mps"][relabel] = unfold_velocity(v_cell[relabel], fold[relabel], bf.max_velocity_mps)
    # a point the test left at fold 0 (ambiguous) is compensated again with the static fold; one the
    # test unfolded keeps the angle of its more coherent compensation (a mixture or a ghost)
    again = np.flatnonzero(relabel & (est.fold == 0))
    if again.size:
        re = bf(x[again], v_cell[again], folds=fold[again])
        for name in ("azimuth_rad", "elevation_rad", "beam_power"):
            out[name][again] = getattr(re, name)
    # a wrong compensation also moves the angle, so a point off the static fit may fit it under
    # another fold's angle: it takes the one fold (if exactly one) whose angle and velocity fit
    rest = np.flatnonzero(~static)
    fits = []
    for k in bf.fold_hypotheses:
        re = bf(x[rest], v_cell[rest], folds=np.full(rest.size, k))
        el_k = np.clip(re.elevation_rad, -bf.fold_elevation_limit_rad, bf.fold_elevation_limit_rad)
        u_k = np.stack([np.cos(el_k) * np.cos(re.azimuth_rad), np.cos(el_k) * np.sin(re.azimuth_rad),
                        np.sin(el_k)], axis=1)
        res_k = re.radial_velocity_mps - u_k @ v_radar
        tol = margin_mps + angle_sigma_rad * np.linalg.norm(np.cross(u_k, v_radar), axis=1)
        fits.append((np.abs(res_k) < tol, re))
    ok = np.stack([f for f, _ in fits], axis=1)  # [rest, H]
    one = ok.sum(axis=1) == 1
    for h, (_, re) in enumerate(fits):
        pick = one & ok[:, h]
        for name in out:
            out[name][rest[pick]] = getattr(re, name)[pick]
    return AngleEstimates(**out)


def estimate_noise_power(power_map: np.ndarray, n_channels: int) -> float:
    """Mean noise power of a channel-summed map, from its median (robust to targets).

    A sum of K unit-mean exponential cells is Gamma(K), whose median is known; the map's median
    over that gives the mean per cell.
    """
    return float(np.median(power_map) / _gamma_median(int(n_channels)) * n_channels)


@functools.lru_cache(maxsize=16)
def _gamma_median(n: int) -> float:
    from scipy import stats

    return float(stats.gamma(n).median())


def detections_to_pointcloud(
    rd_cube: np.ndarray,
    mask: np.ndarray,
    preset: RadarPreset,
    *,
    noise_power: float | np.ndarray | None = None,
    beamformer: FftBeamformer | None = None,
    static_prior: bool = False,
) -> PointCloud:
    """Turn detected RD cells into radar points with angle, velocity and SNR.

    Args:
        rd_cube: [n_virtual, n_range, n_doppler] complex RD cube of one frame.
        mask: [n_range, n_doppler] bool detections (e.g. ``run_cfar(...).mask``).
        preset: the radar preset the cube was made with.
        noise_power: mean noise power of one cell of the channel-summed power map, a scalar or
            an [n_range, n_doppler] map; estimated from the map's median when None. A CA-CFAR
            result's ``noise`` is such a map; an OS-CFAR result's is an order statistic (biased
            high), not a mean.
        beamformer: reuse a beamformer (e.g. one with ``dealias=False``); built from the
            preset when None.
        static_prior: with de-aliasing on, give points that fit the frame's static scene the
            fold of that fit (:func:`static_scene_folds`; off by default, see its notes).

    Returns:
        PointCloud in the radar frame, one point per detected cell, at the range-bin centre.
        ``radial_velocity_mps`` is the unfolded velocity (cell velocity + fold * 2 v_max, the
        fold from the beamformer's test); the fold is read back from it and ``doppler_bin`` by
        ``mmemp.baselines.dealias.doppler_fold``.
        ``snr_db`` is the cell's per-channel SNR estimate ``10 log10((P - N) / N)`` with P the
        channel-summed power and N its noise power (floored at -30 dB). Labels are not set.
    """
    cube = np.asarray(rd_cube)
    n_c, n_r, n_d = cube.shape
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (n_r, n_d):
        raise ValueError(f"mask shape {mask.shape} does not match the RD cube's {(n_r, n_d)}")
    bf = beamformer or FftBeamformer(preset)
    r_bin, d_bin = np.nonzero(mask)
    snap = cube[:, r_bin, d_bin].T  # [D, C]
    velocity = (d_bin - n_d // 2) * preset.velocity_resolution_mps
    est = bf(snap, velocity)
    if static_prior and bf.dealias:
        est = static_scene_folds(bf, snap, velocity, est)
    cell_power = np.sum(np.abs(snap) ** 2, axis=1)
    if noise_power is None:
        power_map = (cube.real**2 + cube.imag**2).sum(axis=0)
        noise = np.full(len(r_bin), estimate_noise_power(power_map, n_c))
    else:
        noise_arr = np.asarray(noise_power, dtype=np.float64)
        noise = noise_arr[r_bin, d_bin] if noise_arr.ndim == 2 else np.full(len(r_bin), float(noise_arr))
    snr = np.maximum(cell_power / noise - 1.0, 1e-3)
    return PointCloud.from_spherical(
        range_m=r_bin * preset.range_resolution_m, azimuth_rad=est.azimuth_rad,
        elevation_rad=est.elevation_rad, radial_velocity_mps=est.radial_velocity_mps,
        snr_db=10 * np.log10(snr), range_bin=r_bin, doppler_bin=d_bin)
