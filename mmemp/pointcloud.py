"""The radar point cloud: one typed, variable-length container used everywhere in mmemp.

Frame: the radar frame of ``simtest.radar.presets`` -- x along boresight, y to the left, z up
(right-handed); azimuth is measured from x towards y, elevation from the x-y plane towards z,
so a point at range r is ``r (cos el cos az, cos el sin az, sin el)``. Radial velocity is
positive for approaching points (positive Doppler), as in the simulator.

A cloud is immutable: its arrays are read-only, and every operation returns a new cloud.
Label fields are optional as a group: a cloud either carries per-point truth labels
(``is_multipath``, ``multipath_fraction``, ``object_id``) or it does not (they are None).
``is_noise`` joins the group when the labeller knew the noise power (it is None otherwise, and in
files written before it existed).

Point classes (one definition, :mod:`mmemp.pipeline.truth`): every labelled detection is exactly
one of *real* (its cell's energy is mostly single-bounce), *ghost* (mostly multipath) or *noise*
(its cell holds less path energy than the noise power: thermal noise or a side-lobe skirt, no
path of its own). ``is_multipath`` is the raw cell label (multipath fraction >= threshold) and
counts noise detections whose little energy happens to be multipath; ``is_ghost`` excludes them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

__all__ = ["POINT_CLASSES", "PointCloud", "label_from_cells"]

_FLOAT_FIELDS = ("range_m", "azimuth_rad", "elevation_rad", "radial_velocity_mps", "snr_db")
_BIN_FIELDS = ("range_bin", "doppler_bin")
_LABEL_FIELDS = ("is_multipath", "multipath_fraction", "object_id")
#: optional member of the label group (None: the labeller did not know the noise power)
_NOISE_FIELD = "is_noise"
#: the values of :attr:`PointCloud.point_class`, in order
POINT_CLASSES = ("real", "ghost", "noise")
_FORMAT_VERSION = 1


def _frozen(a: np.ndarray, dtype: type) -> np.ndarray:
    """A read-only private copy (the caller's array is left writeable)."""
    out = np.array(a, dtype=dtype, copy=True, order="C")
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class PointCloud:
    """N radar points with per-point fields (all arrays of length N, SI units, radar frame).

    Attributes:
        xyz_m: [N, 3] float64 position in the radar frame [m].
        range_m: [N] float64 range [m].
        azimuth_rad: [N] float64 azimuth, from x towards y [rad].
        elevation_rad: [N] float64 elevation, from the x-y plane towards z [rad].
        radial_velocity_mps: [N] float64 radial velocity, positive approaching [m/s].
        snr_db: [N] float64 signal-to-noise ratio of the detection [dB].
        range_bin: [N] int64 range bin of the detected RD cell, -1 if not from an RDM.
        doppler_bin: [N] int64 Doppler bin (0 .. n_doppler - 1, zero velocity at n_doppler // 2),
            -1 if not from an RDM.
        is_multipath: [N] bool or None: the point's energy is mostly multipath (a ghost).
        multipath_fraction: [N] float64 or None: fraction of the cell's energy over paths with
            >= 2 interactions.
        object_id: [N] int64 or None: id of the object that dominates the cell, -1 for none.
        is_noise: [N] bool or None: the cell holds less path energy than the noise power (a noise
            detection); None when unknown (and always None without the other labels).
    """

    xyz_m: np.ndarray
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    elevation_rad: np.ndarray
    radial_velocity_mps: np.ndarray
    snr_db: np.ndarray
    range_bin: np.ndarray
    doppler_bin: np.ndarray
    is_multipath: np.ndarray | None = None
    multipath_fraction: np.ndarray | None = None
    object_id: np.ndarray | None = None
    is_noise: np.ndarray | None = None

    def __post_init__(self) -> None:
        xyz = _frozen(self.xyz_m, np.float64)
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise ValueError(f"xyz_m must have shape [N, 3], got {xyz.shape}")
        n = len(xyz)
        object.__setattr__(self, "xyz_m", xyz)

        def put(name: str, dtype: type) -> None:
            a = _frozen(getattr(self, name), dtype)
            if a.shape != (n,):
                raise ValueError(f"{name} must have shape [{n}], got {a.shape}")
            object.__setattr__(self, name, a)

        for name in _FLOAT_FIELDS:
            put(name, np.float64)
        for name in _BIN_FIELDS:
            put(name, np.int64)
        present = [getattr(self, name) is not None for name in _LABEL_FIELDS]
        if any(present) and not all(present):
            raise ValueError(f"label fields {', '.join(_LABEL_FIELDS)} must be given together or not at all")
        if all(present):
            put("is_multipath", np.bool_)
            put("multipath_fraction", np.float64)
            put("object_id", np.int64)
        if self.is_noise is not None:
            if not all(present):
                raise ValueError("is_noise is a label field: give it with is_multipath, multipath_fraction, object_id")
            put("is_noise", np.bool_)

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_spherical(
        cls,
        range_m: np.ndarray,
        azimuth_rad: np.ndarray,
        elevation_rad: np.ndarray,
        radial_velocity_mps: np.ndarray,
        snr_db: np.ndarray,
        range_bin: np.ndarray | None = None,
        doppler_bin: np.ndarray | None = None,
    ) -> PointCloud:
        """Points from range [m], azimuth and elevation [rad] (radar frame); xyz is derived."""
        r = np.asarray(range_m, dtype=np.float64)
        az = np.asarray(azimuth_rad, dtype=np.float64)
        el = np.asarray(elevation_rad, dtype=np.float64)
        xyz = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], axis=-1)
        minus = np.full(len(r), -1, dtype=np.int64)
        return cls(xyz_m=xyz.reshape(-1, 3), range_m=r, azimuth_rad=az, elevation_rad=el,
                   radial_velocity_mps=radial_velocity_mps, snr_db=snr_db,
                   range_bin=minus if range_bin is None else range_bin,
                   doppler_bin=minus if doppler_bin is None else doppler_bin)

    @classmethod
    def empty(cls, labelled: bool = False) -> PointCloud:
        """A cloud with no points (with empty label arrays if ``labelled``)."""
        z = np.zeros(0)
        i = np.zeros(0, dtype=np.int64)
        labels = dict(is_multipath=np.zeros(0, bool), multipath_fraction=z, object_id=i) if labelled else {}
        return cls(np.zeros((0, 3)), z, z, z, z, z, i, i, **labels)

    # -- queries --------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.xyz_m)

    @property
    def labelled(self) -> bool:
        """True when the cloud carries truth labels."""
        return self.is_multipath is not None

    @property
    def is_ghost(self) -> np.ndarray | None:
        """[N] bool ghosts: multipath-dominated and not noise (None without labels or without ``is_noise``)."""
        return None if self.is_noise is None else self.is_multipath & ~self.is_noise

    @property
    def is_real(self) -> np.ndarray | None:
        """[N] bool real detections: neither ghost nor noise (None without labels or without ``is_noise``)."""
        return None if self.is_noise is None else ~self.is_multipath & ~self.is_noise

    @property
    def point_class(self) -> np.ndarray | None:
        """[N] int8 index into :data:`POINT_CLASSES` (0 real, 1 ghost, 2 noise), None when unknown."""
        if self.is_noise is None:
            return None
        return np.where(self.is_noise, 2, np.where(self.is_multipath, 1, 0)).astype(np.int8)

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-point fields by name (label fields only if present)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    # -- operations -----------------------------------------------------------------------------
    def select(self, index: np.ndarray) -> PointCloud:
        """A new cloud of the points picked by a bool mask [N] or an integer index array."""
        index = np.asarray(index)
        if index.dtype == np.bool_ and index.shape != (len(self),):
            raise ValueError(f"mask must have shape [{len(self)}], got {index.shape}")
        return PointCloud(**{name: a[index] for name, a in self.arrays().items()})

    def with_labels(
        self, is_multipath: np.ndarray, multipath_fraction: np.ndarray, object_id: np.ndarray,
        is_noise: np.ndarray | None = None,
    ) -> PointCloud:
        """A copy of this cloud carrying the given truth labels (each [N]; ``is_noise`` may be None)."""
        base = {name: a for name, a in self.arrays().items() if name not in (*_LABEL_FIELDS, _NOISE_FIELD)}
        return PointCloud(**base, is_multipath=is_multipath, multipath_fraction=multipath_fraction,
                          object_id=object_id, is_noise=is_noise)

    @staticmethod
    def concatenate(clouds: Sequence[PointCloud]) -> PointCloud:
        """Stack clouds; labels are kept only if every cloud has them (else all dropped)."""
        if not clouds:
            return PointCloud.empty()
        keep = all(c.labelled for c in clouds)
        noise = keep and all(c.is_noise is not None for c in clouds)
        names = [f.name for f in fields(PointCloud)
                 if (keep or f.name not in _LABEL_FIELDS) and (noise or f.name != _NOISE_FIELD)]
        return PointCloud(**{n: np.concatenate([getattr(c, n) for c in clouds]) for n in names})

    # -- files ----------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the cloud to an ``.npz`` file (suffix added if missing); returns the path."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, format_version=np.int64(_FORMAT_VERSION), **self.arrays())
        return path

    @classmethod
    def load(cls, path: str | Path) -> PointCloud:
        """Read a cloud written by :meth:`save`."""
        with np.load(Path(path)) as data:
            version = int(data["format_version"]) if "format_version" in data else -1
            if version != _FORMAT_VERSION:
                raise ValueError(f"{path}: point-cloud format version {version}, expected {_FORMAT_VERSION}")
            names = [f.name for f in fields(cls)]
            return cls(**{n: data[n] for n in names if n in data})


def label_from_cells(
    cloud: PointCloud,
    multipath_fraction: np.ndarray,
    object_id: np.ndarray,
    threshold: float = 0.5,
    is_noise: np.ndarray | None = None,
) -> PointCloud:
    """Label each point from the RD-cell truth of its cell.

    Args:
        cloud: points with valid ``range_bin`` / ``doppler_bin``.
        multipath_fraction: [n_range, n_doppler] fraction of each cell's energy that arrived
            over multipath (>= 2 interactions).
        object_id: [n_range, n_doppler] int id of the object dominating each cell, -1 none.
        threshold: a point is multipath when its cell's fraction is at least this (NaN, a cell
            without path energy, is not multipath).
        is_noise: [n_range, n_doppler] bool noise cells (path energy below the noise power), or
            None when the noise power is unknown.

    Returns:
        The cloud with ``is_multipath``, ``multipath_fraction``, ``object_id`` (and ``is_noise``) set.
    """
    frac = np.asarray(multipath_fraction)
    oid = np.asarray(object_id)
    if frac.shape != oid.shape or frac.ndim != 2:
        raise ValueError("cell truth maps must be [range, doppler] arrays of one shape, "
                         f"got {frac.shape} and {oid.shape}")
    r, d = cloud.range_bin, cloud.doppler_bin
    if len(cloud) and (r.min() < 0 or d.min() < 0 or r.max() >= frac.shape[0] or d.max() >= frac.shape[1]):
        raise ValueError("points have range/doppler bins outside the cell truth maps")
    f = frac[r, d].astype(np.float64)
    noise = None
    if is_noise is not None:
        noise_map = np.asarray(is_noise, dtype=bool)
        if noise_map.shape != frac.shape:
            raise ValueError(f"is_noise must be a {frac.shape} cell map, got {noise_map.shape}")
        noise = noise_map[r, d]
    return cloud.with_labels(is_multipath=f >= threshold, multipath_fraction=f, object_id=oid[r, d], is_noise=noise)
