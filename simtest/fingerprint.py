"""A store's numeric fingerprint: its identity across machines.

A store has two identities. The exact one is its truth digest (SHA-256 over the per-frame digests of
every array): the same scene file and seed give the same bytes on the same platform and build, so the
digest is the strong check there. On another CPU the bytes move: Dr.Jit compiles the path solver for
the host's vector width (4, 8 or 16 float32 lanes), so reductions and fused multiply-adds run in
another order, and numpy's FFT and BLAS pick other kernels. The same scene then gives the same paths
and the same truth up to float32 rounding, and a different digest.

The fingerprint is what stays put, per radar frame: path counts (all, per bounce count, per object
touched), cells per dominant object, path power and its power-weighted range and radial velocity,
cell energies (real, multipath), the RD cube's energy, RDM quantiles, and the truth-stream poses.
Each is compared within a tolerance set from what another build measurably does to it
(``python benchmarks/fingerprint_spread.py``: the CI store of ``ci/scene.toml`` under Dr.Jit vector
width 4 against the host's, the largest change over its frames in brackets; the cascade store of
``ci/cascade.toml`` likewise). The worst figure uses 0.35 of its tolerance (paths per bounce count: 13
paths in one bin), the others 0.18 or less:

* counts, ``rel_count`` 1 % (at least 3): a ray that grazes an edge hits or misses by float32
  rounding, and a diffuse ray sampled near a shadow boundary finds a path or not (up to 16 paths of
  ~9000, 0.2 %; cells per dominant object 1 cell);
* path power and cell energies, ``rel_energy`` 1e-5: float32 products of a few tens of factors per
  path, summed in float64 (2.2e-7);
* power-weighted mean range and radial velocity, ``rel_moment`` 1e-5 (2.1e-8);
* RD-cube energy, ``rel_cube`` 1e-2: coherent sums whose phases carry the path delay's float32
  rounding (~1e-7 of ~1e-7 s, at 77 GHz a few mrad), so the cross terms of strong returns move
  (1.0e-3);
* RDM median, ``abs_db_floor`` 0.05 dB (noise-dominated cells: 1e-3 dB, 4e-3 dB on the cascade
  store); 90th and 99th percentiles and the maximum, ``abs_db_peak`` 1 dB (cells where strong paths
  add or cancel: p99 0.11 dB; on the cascade store of ``ci/cascade.toml``, whose TX->RX coupling and
  static returns fill a tenth of the map, p90 0.074 dB);
* truth-stream poses (float64 numpy on both sides), ``rel_pose`` 1e-9.

An exact integer figure would make the fingerprint another digest: the measurement above shows the
path set itself moves by a few paths in ten thousand.

``SIMTEST_LLVM_VECTOR_WIDTH=4`` (or 16) makes Dr.Jit compile for another vector width
(:func:`simtest.llvm.apply_llvm_target`): the digest changes and the fingerprint must hold
(``tests/test_fingerprint.py``), while a 1 % change of one figure must not.
"""

from __future__ import annotations

import platform
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FINGERPRINT_FORMAT", "TOLERANCES", "compare_fingerprints", "fingerprint", "platform_info"]

FINGERPRINT_FORMAT = "simtest-store-fingerprint"
FINGERPRINT_VERSION = 2

#: tolerance name -> value; see the module docstring for where each comes from
TOLERANCES: dict[str, float] = {"rel_count": 1e-2, "abs_count": 3, "rel_energy": 1e-5, "rel_moment": 1e-5,
                                 "rel_cube": 1e-2, "abs_db_floor": 0.05, "abs_db_peak": 1.0, "rel_pose": 1e-9}

#: figure -> (kind, tolerance name or None for exact)
FIGURES: dict[str, tuple[str, str | None]] = {
    "n_paths": ("count", "rel_count"),
    "paths_per_depth": ("counts", "rel_count"),
    "paths_per_object": ("counts", "rel_count"),
    "cells_per_dominant_object": ("counts", "rel_count"),
    "path_power_w": ("rel", "rel_energy"),
    "path_mean_range_m": ("rel", "rel_moment"),
    "path_mean_radial_velocity_mps": ("abs_scaled", "rel_moment"),
    "cell_energy_real_w": ("rel", "rel_energy"),
    "cell_energy_multipath_w": ("rel", "rel_energy"),
    "rd_cube_energy": ("rel", "rel_cube"),
    "rdm_db_p50": ("abs", "abs_db_floor"),
    "rdm_db_p90": ("abs", "abs_db_peak"),
    "rdm_db_p99": ("abs", "abs_db_peak"),
    "rdm_db_max": ("abs", "abs_db_peak"),
}


def _counts(values: np.ndarray) -> dict[str, int]:
    return {str(int(k)): int(v) for k, v in sorted(Counter(values.tolist()).items())}


def frame_fingerprint(reader, index: int) -> dict[str, Any]:
    """The fingerprint figures of one radar frame of a store (module docstring)."""
    paths = reader.paths(index)
    cells = reader.cells(index)
    power = np.asarray(paths.power_w, dtype=np.float64)
    total = float(power.sum())
    objects = np.asarray(paths.objects)
    touched = np.concatenate([np.unique(row[row >= 0]) for row in objects]) if len(objects) else np.zeros(0)
    cube = reader.rd_cube(index)
    rdm = np.asarray(reader.rdm_db(index), dtype=np.float64)
    q = np.quantile(rdm, [0.5, 0.9, 0.99])
    dom = np.asarray(cells.dominant_object)
    return {
        "n_paths": int(len(power)),
        "paths_per_depth": _counts(np.asarray(paths.n_interactions)),
        "paths_per_object": _counts(touched.astype(np.int64)),
        "cells_per_dominant_object": _counts(dom[dom >= 0].astype(np.int64)),
        "path_power_w": total,
        "path_mean_range_m": float(np.dot(power, paths.range_m) / total) if total > 0 else 0.0,
        "path_mean_radial_velocity_mps": float(np.dot(power, paths.radial_velocity_mps) / total) if total > 0 else 0.0,
        "cell_energy_real_w": float(np.sum(cells.energy_real_w, dtype=np.float64)),
        "cell_energy_multipath_w": float(np.sum(cells.energy_multipath_w, dtype=np.float64)),
        "rd_cube_energy": float(np.sum(np.abs(cube.astype(np.complex128)) ** 2)),
        "rdm_db_p50": float(q[0]), "rdm_db_p90": float(q[1]), "rdm_db_p99": float(q[2]),
        "rdm_db_max": float(rdm.max()),
    }


def _truth_stream_figures(reader) -> dict[str, float]:
    out = {}
    for stream in ("radar", "imu", "camera"):
        if stream not in reader.streams:
            continue
        t = reader.truth(stream)
        for key in ("T_world_ego", "v_world_ego", "T_world_object", "v_world_object"):
            value = np.asarray(getattr(t, key), dtype=np.float64)
            if value.size:
                out[f"{stream}.{key}"] = float(np.sum(np.abs(value)))
    return out


def fingerprint(data: str | Path) -> dict[str, Any]:
    """The numeric fingerprint of a store: per-frame figures, truth-stream pose sums, the tolerances."""
    from simtest.store import open_sequence

    reader = open_sequence(data)
    frames = reader.complete_frames("radar")
    return {"format": FINGERPRINT_FORMAT, "format_version": FINGERPRINT_VERSION,
            "frames": [int(i) for i in frames],
            "per_frame": [frame_fingerprint(reader, i) for i in frames],
            "truth_streams": _truth_stream_figures(reader), "tolerances": dict(TOLERANCES)}


def _count_ok(base: int, cur: int, tolerances: dict[str, float]) -> tuple[bool, float]:
    allowed = max(tolerances["abs_count"], tolerances["rel_count"] * max(abs(base), abs(cur)))
    return abs(int(cur) - int(base)) <= allowed, allowed


def _close(kind: str, tol_name: str, base, cur, tolerances: dict[str, float], scale: float = 0.0
           ) -> tuple[bool, float]:
    if kind == "count":
        return _count_ok(base, cur, tolerances)
    if kind == "counts":  # every key of either histogram, a missing key counting 0
        allowed = 0.0
        for key in set(base) | set(cur):
            ok, a = _count_ok(base.get(key, 0), cur.get(key, 0), tolerances)
            allowed = max(allowed, a)
            if not ok:
                return False, a
        return True, allowed
    tol = tolerances[tol_name]
    if kind == "rel":
        allowed = tol * max(abs(base), abs(cur))
    elif kind == "abs_scaled":  # a signed mean: relative to the scale of its magnitude (the mean range's)
        allowed = tol * max(scale, 1.0)
    else:
        allowed = tol
    return abs(cur - base) <= allowed, allowed


def compare_fingerprints(base: dict[str, Any], cur: dict[str, Any]) -> list[dict[str, Any]]:
    """Every fingerprint figure that differs beyond its tolerance, one row each (empty: the same store).

    Rows: ``{"figure": "frame 3 path_power_w", "baseline": b, "current": c, "tolerance": t}``.
    """
    tolerances = {**TOLERANCES, **base.get("tolerances", {})}
    rows: list[dict[str, Any]] = []
    if base.get("frames") != cur.get("frames"):
        return [{"figure": "frames", "baseline": base.get("frames"), "current": cur.get("frames"), "tolerance": None}]
    for i, fb, fc in zip(base["frames"], base["per_frame"], cur["per_frame"], strict=True):
        for name, (kind, tol_name) in FIGURES.items():
            b, c = fb.get(name), fc.get(name)
            if b is None or c is None:
                if b != c:
                    rows.append({"figure": f"frame {i} {name}", "baseline": b, "current": c, "tolerance": None})
                continue
            ok, allowed = _close(kind, tol_name, b, c, tolerances, scale=abs(fb.get("path_mean_range_m", 0.0)))
            if not ok:
                rows.append({"figure": f"frame {i} {name}", "baseline": b, "current": c, "tolerance": allowed})
    tb, tc = base.get("truth_streams", {}), cur.get("truth_streams", {})
    for key in sorted(set(tb) | set(tc)):
        b, c = tb.get(key), tc.get(key)
        ok, allowed = (False, None) if b is None or c is None else _close("rel", "rel_pose", b, c, tolerances)
        if not ok:
            rows.append({"figure": f"truth {key}", "baseline": b, "current": c, "tolerance": allowed})
    return rows


def platform_info() -> dict[str, Any]:
    """Where a baseline was recorded: CPU model and SIMD flags, Dr.Jit's LLVM target, library versions."""
    from simtest.store.zarr_store import package_versions

    info: dict[str, Any] = {"machine": platform.machine(), "system": platform.system(),
                            "versions": package_versions()}
    try:
        text = Path("/proc/cpuinfo").read_text()
        model = next((ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.startswith("model name")), None)
        flags = next((ln.split(":", 1)[1].split() for ln in text.splitlines() if ln.startswith("flags")), [])
        info["cpu"] = model
        info["simd_flags"] = sorted(f for f in flags if f.startswith(("sse", "avx", "fma", "amx")))
    except OSError:
        info["cpu"] = platform.processor() or None
    from simtest.llvm import llvm_target

    info["llvm_target"] = llvm_target()
    return info
