"""The generator's dataset: network inputs and label matrices of radar frames of sequence stores.

Inputs are per-cell features over the range-Doppler grid, [F, R, D] float32 (R range bins, D
Doppler bins, zero Doppler at ``D // 2``), made by :func:`frame_features` from a frame's RDM and,
for the ``cube`` feature set, its per-channel RD cube:

- channel 0, ``rdm`` and ``cube``: the channel-integrated power over the frame's noise estimate,
  ``(rdm_db - noise_db) / 10`` (so 1.0 is 10 dB above noise), clipped to [-2, 8]. The noise is
  the median-based estimate of :func:`mmemp.baselines.estimate_noise_power`, so the input does
  not depend on the receiver's absolute gain.
- channel 1, ``cube`` only: the azimuth phase coherence of the cell,
  ``|sum x_i conj(x_j)| / sum |x_i| |x_j|`` over pairs of virtual channels of one transmitter that
  are neighbours on the half-wavelength grid (same row). A single scatterer gives 1 at any angle
  and any Doppler (same transmitter, no TDM phase); noise gives about ``1 / sqrt(pairs)``; a cell
  mixing returns from several directions gives less.

Labels are [R, D] bool matrices (:mod:`mmemp.recon.labels`), stored as float32 0/1.

Everything is loaded into memory once (500 default-preset frames with the ``cube`` set take
about 70 MB), so an epoch reads no files.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch.utils.data import Dataset

from mmemp.errors import MmempError
from mmemp.recon.labels import LabelSource, label_matrix, stored_source

if TYPE_CHECKING:
    from simtest.radar.presets import RadarPreset
    from simtest.store import SequenceReader

MOVING_SPEED_MPS = 0.2  # an object moves in a frame when its truth speed exceeds this [m/s]

__all__ = ["FeatureSet", "FrameRef", "RdmDataset", "coherence_pairs", "expand_stores", "frame_features",
           "pair_sums", "reader_features", "require_full_cube"]

#: clip range of the normalised power channel (in units of 10 dB over noise)
POWER_CLIP = (-2.0, 8.0)


class FeatureSet(StrEnum):
    """Which per-cell features the generator sees (see the module notes)."""

    RDM = "rdm"
    CUBE = "cube"

    @classmethod
    def parse(cls, value: str | FeatureSet) -> FeatureSet:
        try:
            return cls(value)
        except ValueError:
            raise MmempError(f"unknown feature set {value!r} (known: {', '.join(f.value for f in cls)})") from None

    @property
    def n_channels(self) -> int:
        return 1 if self is FeatureSet.RDM else 2

    @property
    def needs_cube(self) -> bool:
        return self is FeatureSet.CUBE


def coherence_pairs(preset: RadarPreset) -> tuple[np.ndarray, np.ndarray]:
    """Virtual-channel pairs (i [P], j [P]) of one transmitter, neighbours along azimuth in one row."""
    grid = np.round(preset.virtual_positions_m[:, 1:] / (preset.wavelength_m / 2)).astype(np.int64)  # [C, (y, z)]
    tx = np.repeat(np.arange(preset.n_tx), preset.n_rx)
    i, j = np.nonzero((tx[:, None] == tx[None, :]) & (grid[None, :, 1] == grid[:, None, 1])
                      & (grid[None, :, 0] - grid[:, None, 0] == 1))
    if len(i) == 0:
        raise MmempError("the preset's virtual array has no azimuth-neighbour pair within one transmitter; "
                         "use the 'rdm' feature set")
    return i, j


def frame_features(rdm_db: np.ndarray, preset: RadarPreset, features: FeatureSet | str = FeatureSet.RDM,
                   rd_cube: np.ndarray | None = None,
                   pairs: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Network input of one radar frame.

    Args:
        rdm_db: [R, D] channel-integrated power [dBW].
        preset: the frame's radar preset.
        features: feature set.
        rd_cube: [C, R, D] complex RD cube; needed by the ``cube`` set.
        pairs: precomputed :func:`coherence_pairs` (saves a little per frame).

    Returns:
        [F, R, D] float32 features.
    """
    from mmemp.baselines.angle import estimate_noise_power

    features = FeatureSet.parse(features)
    rdm = np.asarray(rdm_db, dtype=np.float64)
    noise_db = 10.0 * np.log10(estimate_noise_power(10.0 ** (rdm / 10.0), preset.n_virtual))
    power = np.clip((rdm - noise_db) / 10.0, *POWER_CLIP)
    if not features.needs_cube:
        return power[None].astype(np.float32)
    if rd_cube is None:
        raise MmempError("the 'cube' feature set needs the frame's RD cube")
    i, j = pairs if pairs is not None else coherence_pairs(preset)
    cross, norm = pair_sums(np.asarray(rd_cube), i, j)
    coherence = np.abs(cross) / np.maximum(norm, np.finfo(np.float32).tiny)
    return np.stack([power, coherence]).astype(np.float32)


def pair_sums(cube: np.ndarray, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(sum_p x_i conj(x_j), sum_p |x_i| |x_j|)`` over channel pairs p of an RD cube [C, R, D].

    The numbers of ``einsum("prd,prd->rd", cube[i], cube[j].conj())`` and of the same over
    ``abs``: einsum adds the pairs one after another into a zeroed output, each complex term as
    ``re_i re_j + im_i im_j`` and ``im_i re_j - re_i im_j`` in the cube's precision, and so does
    this, without the two [P, R, D] copies of the pairs' channels and with each channel's magnitude
    taken once (the cascade's 156 pairs over 192 channels: 27 -> 12 ms of CPU a frame;
    :mod:`tests.test_speed_paths` checks the equality). Returns ([R, D] complex, [R, D] real) in the
    cube's precision.
    """
    i, j = np.asarray(i), np.asarray(j)
    if cube.dtype not in (np.complex64, np.complex128):  # other dtypes: einsum itself
        return (np.einsum("prd,prd->rd", cube[i], cube[j].conj()),
                np.einsum("prd,prd->rd", np.abs(cube[i]), np.abs(cube[j])))
    used = np.unique(np.concatenate([i, j]))
    where = np.zeros(len(cube), dtype=np.intp)
    where[used] = np.arange(len(used))
    mag = np.abs(cube[used]) if len(used) < len(cube) else np.abs(cube)
    re, im = cube.real, cube.imag
    shape = cube.shape[1:]
    real = re.dtype
    norm = np.zeros(shape, dtype=real)
    cross_re, cross_im = np.zeros(shape, dtype=real), np.zeros(shape, dtype=real)
    a, b = np.empty(shape, dtype=real), np.empty(shape, dtype=real)
    for ci, cj in zip(i.tolist(), j.tolist()):
        np.multiply(mag[where[ci]], mag[where[cj]], out=a)
        norm += a
        np.multiply(re[ci], re[cj], out=a)
        np.multiply(im[ci], im[cj], out=b)
        a += b
        cross_re += a
        np.multiply(im[ci], re[cj], out=a)
        np.multiply(re[ci], im[cj], out=b)
        a -= b
        cross_im += a
    cross = np.empty(shape, dtype=cube.dtype)
    cross.real, cross.imag = cross_re, cross_im
    return cross, norm


def require_full_cube(reader: SequenceReader, features: FeatureSet | str) -> None:
    """Refuse, in one line, a feature set that needs the whole RD cube on a store that kept it only at some cells
    (``[store] rd_cube = "cells"``, ``docs/store.md``)."""
    features = FeatureSet.parse(features)
    if features.needs_cube and getattr(reader, "cube_mode", "full") != "full":
        raise MmempError(f"{reader.root}: the '{features.value}' features need the whole RD cube, and this store "
                         "keeps it only at some cells ([store] rd_cube = \"cells\"); use the 'rdm' features or "
                         "simulate it with rd_cube = \"full\"")


def reader_features(reader: SequenceReader, index: int, features: FeatureSet | str,
                    pairs: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """[F, R, D] float32 features of radar frame ``index`` of a store (the ``cube`` set needs a full store)."""
    features = FeatureSet.parse(features)
    require_full_cube(reader, features)
    cube = reader.rd_cube(index) if features.needs_cube else None
    return frame_features(reader.rdm_db(index), reader.preset, features, cube, pairs)


def expand_stores(paths: Iterable[str | Path]) -> list[Path]:
    """Sequence stores named by ``paths``: a store itself, or a directory whose children are stores.

    Raises:
        MmempError: a path is neither.
    """
    out: list[Path] = []
    for p in map(Path, paths):
        if (p / "manifest.json").exists():
            out.append(p)
            continue
        children = sorted(c for c in p.iterdir() if (c / "manifest.json").exists()) if p.is_dir() else []
        if not children:
            raise MmempError(f"{p}: neither a sequence store nor a directory of stores")
        out.extend(children)
    if len(set(map(Path.resolve, out))) != len(out):
        raise MmempError("a sequence store is named twice")
    return out


def _labelled_frames(reader: SequenceReader, source: LabelSource) -> tuple[list[int], str | None]:
    """(complete radar frames that have a label of ``source``, the on-disk source name or None for truth)."""
    frames = reader.complete_frames()
    if source is LabelSource.TRUTH:
        return frames, None
    from mmemp.labels import read_meta

    stored = stored_source(reader.root, source)
    have = set(read_meta(reader.root, stored)["frames"])
    return [i for i in frames if i in have], stored


@dataclass(frozen=True)
class FrameRef:
    """One radar frame of one store."""

    store: Path
    index: int


class RdmDataset(Dataset):
    """Features and label matrices of every complete radar frame of some stores, held in memory.

    Args:
        stores: sequence store directories.
        labels: label source.
        features: feature set.
        progress: progress bar while loading.

    Items are ``(x [F, R, D] float32, y [R, D] float32 in {0, 1})``. All stores must share one
    RD grid (R, D) and, for the ``cube`` set, one virtual array. ``moving`` [N, R, D] bool marks the
    labelled cells whose energy is dominated by an object moving faster than
    :data:`MOVING_SPEED_MPS`; ``ghost`` [N, R, D] bool the unlabelled cells where multipath energy
    clears the truth label's noise margin and exceeds the single-bounce energy (a multipath
    ghost a detector would see). Both come from the truth: training weights, never inputs.
    """

    def __init__(self, stores: Sequence[str | Path], labels: LabelSource | str = LabelSource.TRUTH,
                 features: FeatureSet | str = FeatureSet.RDM, progress: bool = False) -> None:
        from tqdm import tqdm

        from simtest.store import open_sequence

        self.labels = LabelSource.parse(labels)
        self.features = FeatureSet.parse(features)
        self.stores = [Path(s) for s in stores]
        if not self.stores:
            raise MmempError("no sequence store given")
        readers = [open_sequence(s) for s in self.stores]
        plan = [(store, reader, *_labelled_frames(reader, self.labels)) for store, reader in zip(self.stores, readers)]
        self.frames = [FrameRef(store, i) for store, _, frames, _ in plan for i in frames]
        if not self.frames:
            raise MmempError("the stores hold no complete radar frame with labels")
        p0 = readers[0].preset
        self.grid = (int(p0.samples_per_chirp), int(p0.chirps_per_tx))
        from mmemp.labels.truth import TRUTH_MARGIN_DB, noise_floor_w

        xs, ys, ms, gs = [], [], [], []
        bar = tqdm(total=len(self.frames), desc="load frames", unit="frame", disable=None if progress else True,
                   leave=False)
        for store, reader, frames, stored in plan:
            p = reader.preset
            if (p.samples_per_chirp, p.chirps_per_tx) != self.grid:
                raise MmempError(f"{store}: RD grid {(p.samples_per_chirp, p.chirps_per_tx)} differs from "
                                 f"{self.grid} of {self.stores[0]}")
            pairs = coherence_pairs(p) if self.features.needs_cube else None
            speed = np.linalg.norm(np.asarray(reader.truth("radar").v_world_object), axis=-1)  # [T, objects]
            floor = noise_floor_w(p) * 10.0 ** (TRUTH_MARGIN_DB / 10.0)
            for i in frames:
                xs.append(reader_features(reader, i, self.features, pairs))
                ys.append(label_matrix(reader, i, self.labels, stored))
                cells = reader.cells(i)
                ids = np.flatnonzero(speed[i] > MOVING_SPEED_MPS)
                ms.append(ys[-1].astype(bool) & np.isin(np.asarray(cells.dominant_object), ids))
                mp, real = np.asarray(cells.energy_multipath_w), np.asarray(cells.energy_real_w)
                gs.append(~ys[-1].astype(bool) & (mp >= floor) & (mp > real))
                bar.update()
        bar.close()
        self.x = torch.from_numpy(np.stack(xs))  # [N, F, R, D]
        self.y = torch.from_numpy(np.stack(ys).astype(np.float32))  # [N, R, D]
        self.moving = torch.from_numpy(np.stack(ms))  # [N, R, D] bool
        self.ghost = torch.from_numpy(np.stack(gs))  # [N, R, D] bool

    @classmethod
    def from_arrays(cls, x: np.ndarray | torch.Tensor, y: np.ndarray | torch.Tensor,
                    features: FeatureSet | str = FeatureSet.RDM,
                    labels: LabelSource | str = LabelSource.TRUTH) -> RdmDataset:
        """A dataset of given features x [N, F, R, D] and labels y [N, R, D] (no stores; e.g. for tests)."""
        self = cls.__new__(cls)
        self.labels, self.features = LabelSource.parse(labels), FeatureSet.parse(features)
        self.x = torch.as_tensor(np.asarray(x, dtype=np.float32))
        self.y = torch.as_tensor(np.asarray(y, dtype=np.float32))
        self.moving = torch.zeros(self.y.shape, dtype=torch.bool)
        self.ghost = torch.zeros(self.y.shape, dtype=torch.bool)
        if self.x.ndim != 4 or self.y.shape != (self.x.shape[0], *self.x.shape[2:]):
            raise ValueError(f"x must be [N, F, R, D] and y [N, R, D], got {tuple(self.x.shape)}, "
                             f"{tuple(self.y.shape)}")
        if self.x.shape[1] != self.features.n_channels:
            raise ValueError(f"feature set '{self.features.value}' has {self.features.n_channels} channels, "
                             f"x has {self.x.shape[1]}")
        self.stores = []
        self.frames = [FrameRef(Path("<arrays>"), i) for i in range(len(self.x))]
        self.grid = (int(self.x.shape[2]), int(self.x.shape[3]))
        return self

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.x[i], self.y[i]

    @property
    def positive_fraction(self) -> float:
        """Share of cells labelled as targets."""
        return float(self.y.mean())
