"""Diffuse returns as fixed surface scatterers, so that RDMs converge with the ray count.

Sionna's diffuse reflection represents a rough surface by the points where its rays hit
it. Summed coherently, those points form a speckle pattern that changes with every ray
count: doubling the rays moves cells by 2-3 dB (median) however many rays are shot,
while the energy per cell converges (``benchmarks/solver_convergence.py``). A real
surface's speckle is fixed by its roughness, not by how it is sampled.

So every path with a diffuse interaction is assigned to a scatterer cell: the cube of
side ``cell_m`` around each diffuse interaction point, in the local frame of the object
it hit (cells move with their object). Paths sharing objects, interaction types and
cells merge into one path whose energy is the sum of theirs (energy is what the ray
tracer estimates), whose delay, Doppler and directions are energy-weighted means, and
whose carrier phase is a fixed pseudo-random phase of the cell (a hash of the cell and
the scene seed) -- the phase of the roughness inside it. Specular paths are exact image
solutions and are left untouched.
"""

from __future__ import annotations

import numpy as np

from simtest.radar.paths import RadarPaths

DIFFUSE = 2
_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser, vectorised on uint64."""
    with np.errstate(over="ignore"):
        x = x ^ (x >> np.uint64(30))
        x = x * _M1
        x = x ^ (x >> np.uint64(27))
        x = x * _M2
        return x ^ (x >> np.uint64(31))


def hash_rows(keys: np.ndarray, seed: int) -> np.ndarray:
    """[N, K] int64 -> [N] uint64 hash, deterministic across runs and machines."""
    h = _mix(np.full(len(keys), np.uint64(seed), dtype=np.uint64))
    with np.errstate(over="ignore"):
        for col in keys.T.astype(np.uint64):
            h = _mix(h ^ (col + np.uint64(0x9E3779B97F4A7C15)))
    return h


def unique_rows(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(keys, axis=0, return_inverse=True)`` for [N, K] int64 keys, the same result, faster.

    ``np.unique`` with ``axis=0`` sorts the N rows as structured records (about 1 s for the 1e6
    diffuse rays of a frame). Here the rows are grouped by a 64-bit hash (a 1-D sort), every row is
    checked against its group's first row (a collision falls back to ``np.unique``), and only the
    unique rows are put in lexicographic order, the order ``np.unique`` gives, so the merged paths
    and every store stay bit-identical.
    """
    keys = np.ascontiguousarray(keys, dtype=np.int64)
    if len(keys) == 0:
        return np.unique(keys, axis=0, return_inverse=True)
    _, first, group = np.unique(hash_rows(keys, 0), return_index=True, return_inverse=True)
    group = group.reshape(-1)
    if not np.array_equal(keys, keys[first][group]):
        uniq, inv = np.unique(keys, axis=0, return_inverse=True)
        return uniq, inv.reshape(-1)
    reps = keys[first]
    order = np.lexsort(reps.T[::-1])          # lexicographic, first column most significant
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    return reps[order], rank[group]


def merge_diffuse(paths: RadarPaths, object_poses: dict[int, np.ndarray], cell_m: float, seed: int) -> RadarPaths:
    """Merge the diffuse paths of ``paths`` into fixed scatterer cells (see module doc).

    ``object_poses``: scenario object id -> T_world_object [4, 4] at this frame's time.
    """
    return merge_diffuse_cells(paths, object_poses, cell_m, seed)[0]


def merge_diffuse_cells(paths: RadarPaths, object_poses: dict[int, np.ndarray], cell_m: float,
                        seed: int) -> tuple[RadarPaths, np.ndarray]:
    """:func:`merge_diffuse`, and per row of ``paths`` the merged cell it feeds ([P] int64, -1: kept as is).

    The merged paths hold the kept (non-diffuse) rows first, in their order, then one path per cell,
    so cell c is merged path ``n_kept + c`` (what an adjoint through the merge needs).
    """
    cell_of = np.full(len(paths), -1, dtype=np.int64)
    diffuse = (paths.interaction_types == DIFFUSE).any(axis=1)
    if not diffuse.any() or cell_m <= 0:
        return paths, cell_of
    d = paths.select(diffuse)
    P, D = d.interaction_types.shape
    local = np.zeros((P, D, 3))
    for oid, T in object_poses.items():
        m = d.objects == oid
        if m.any():
            local[m] = (d.vertices_world_m[m] - T[:3, 3]) @ T[:3, :3]
    q = np.floor(local / cell_m).astype(np.int64)
    q[d.interaction_types != DIFFUSE] = 0  # specular points follow from the diffuse ones
    keys = np.concatenate([d.objects.astype(np.int64), d.interaction_types.astype(np.int64),
                           q.reshape(P, -1)], axis=1)
    uniq, inv = unique_rows(keys)
    n = len(uniq)
    e = np.abs(d.a) ** 2
    E = np.bincount(inv, weights=e, minlength=n)
    w = e / np.maximum(E[inv], 1e-300)

    def wmean(x: np.ndarray) -> np.ndarray:
        if x.ndim == 1:
            return np.bincount(inv, weights=w * x, minlength=n)
        return np.stack([wmean(x[:, k]) for k in range(x.shape[1])], axis=1)

    def unit(u: np.ndarray) -> np.ndarray:
        return u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)

    strongest = np.zeros(n, dtype=np.int64)
    order = np.argsort(e)  # last write wins: index of each cell's strongest path
    strongest[inv[order]] = order
    phase = hash_rows(uniq, seed).astype(np.float64) / 2.0**64 * 2 * np.pi
    merged = RadarPaths(
        a=np.sqrt(E).astype(np.complex128), tau_s=wmean(d.tau_s), doppler_hz=wmean(d.doppler_hz),
        u_tx_radar=unit(wmean(d.u_tx_radar)), u_rx_radar=unit(wmean(d.u_rx_radar)),
        interaction_types=d.interaction_types[strongest], objects=d.objects[strongest],
        vertices_world_m=np.stack([wmean(d.vertices_world_m[:, k]) for k in range(D)], axis=1),
        carrier_phase_rad=phase)
    cell_of[np.flatnonzero(diffuse)] = inv
    return RadarPaths.concat([paths.select(~diffuse), merged]), cell_of
