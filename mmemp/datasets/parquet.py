"""A points directory as one Arrow / Parquet table, for pandas, polars or DuckDB without this package.

One row per detection; columns (SI units, radar frame of :mod:`mmemp.pointcloud`):
``frame`` int64, ``time_s`` float64, ``x_m y_m z_m`` float64, ``range_m``, ``azimuth_rad``,
``elevation_rad``, ``radial_velocity_mps`` (positive approaching), ``snr_db`` float64,
``range_bin``, ``doppler_bin`` int64, and, where the cloud is labelled, ``is_multipath`` bool,
``multipath_fraction`` float64, ``object_id`` int64 and ``is_noise`` bool (null where the labeller
did not know the noise power). The file's metadata holds the points directory's method and
parameters (``mmemp.points`` key, JSON).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["export_parquet", "points_table"]

_FLOATS = ("range_m", "azimuth_rad", "elevation_rad", "radial_velocity_mps", "snr_db")


def points_table(points: str | Path):
    """The ``pyarrow.Table`` of a points directory (module notes)."""
    import pyarrow as pa

    from mmemp.pipeline import PointsDirectory

    pdir = PointsDirectory.open(points)
    times = {int(f["index"]): float(f["time_s"]) for f in pdir.doc["frames"]}
    cols: dict[str, list[np.ndarray]] = {}
    labelled = None
    for i in pdir.frames:
        cloud, _ = pdir.load(i)
        n = len(cloud)
        if labelled is None:
            labelled = cloud.labelled
        part = {"frame": np.full(n, i, np.int64), "time_s": np.full(n, times[i], np.float64)}
        xyz = np.asarray(cloud.xyz_m, np.float64).reshape(n, 3)
        part.update(x_m=xyz[:, 0], y_m=xyz[:, 1], z_m=xyz[:, 2])
        part.update({k: np.asarray(getattr(cloud, k), np.float64) for k in _FLOATS})
        part.update(range_bin=np.asarray(cloud.range_bin, np.int64),
                    doppler_bin=np.asarray(cloud.doppler_bin, np.int64))
        if labelled and cloud.labelled:
            part.update(is_multipath=np.asarray(cloud.is_multipath, bool),
                        multipath_fraction=np.asarray(cloud.multipath_fraction, np.float64),
                        object_id=np.asarray(cloud.object_id, np.int64))
            part["is_noise"] = (np.asarray(cloud.is_noise, object) if cloud.is_noise is not None
                                else np.full(n, None, object))
        for k, v in part.items():
            cols.setdefault(k, []).append(v)
    arrays = {}
    for k, parts in cols.items():
        v = np.concatenate(parts) if parts else np.zeros(0)
        arrays[k] = pa.array(list(v), type=pa.bool_()) if k == "is_noise" else pa.array(v)
    meta = {"method": pdir.method, "parameters": pdir.doc.get("parameters"), "store": pdir.doc.get("store"),
            "source": str(Path(points).resolve())}
    return pa.table(arrays, metadata={"mmemp.points": json.dumps(meta, default=str)})


def export_parquet(points: str | Path, out: str | Path) -> Path:
    """Write :func:`points_table` of a points directory to ``out`` (.parquet; written atomically)."""
    import pyarrow.parquet as pq

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    pq.write_table(points_table(points), tmp)
    tmp.replace(out)
    return out
