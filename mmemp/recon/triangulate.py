"""Triangulation of features as static points from known camera poses (multi-view).

Each track is first placed at the point nearest to all its rays (linear least squares), then
refined by Gauss-Newton on the reprojection error, all tracks at once (batched 3x3 systems).
This is the static reconstruction of the background, and -- applied to every feature, moving or
not -- the *conventional* reconstruction a plain VI SLAM makes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmemp.recon.geometry import project, rays_world


@dataclass(frozen=True)
class Triangulation:
    """Per track: world point, quality and a failure reason.

    Attributes:
        X_world: [T, 3] [m]; NaN where the track failed.
        ok: [T] bool.
        reason: [T] str, "" where ok, else why the track was dropped.
        n_obs: [T] observations used.
        parallax_deg: [T] largest angle between two of the track's rays [deg].
        rms_px: [T] reprojection error rms [px].
    """

    X_world: np.ndarray
    ok: np.ndarray
    reason: np.ndarray
    n_obs: np.ndarray
    parallax_deg: np.ndarray
    rms_px: np.ndarray


def triangulate(uv: np.ndarray, T_world_cv: np.ndarray, K: np.ndarray, *, min_parallax_deg: float = 0.5,
                max_rms_px: float | None = 3.0, iterations: int = 5) -> Triangulation:
    """Triangulate tracks uv [T, F, 2] (NaN unobserved) seen by cameras ``T_world_cv`` [F, 4, 4].

    A track fails with a reason when it has fewer than two finite observations, when its rays are
    nearly parallel (< ``min_parallax_deg``), when the point lands behind a camera that sees it, or
    when the reprojection rms exceeds ``max_rms_px`` (None: no rms check -- the conventional
    reconstruction keeps features that violate the epipolar constraint, as a VI SLAM without
    outlier rejection would).
    """
    uv = np.asarray(uv, dtype=np.float64)
    T, F = uv.shape[:2]
    obs = np.all(np.isfinite(uv), axis=-1)
    n_obs = obs.sum(axis=1)
    d = rays_world(np.where(obs[..., None], uv, 0.0), K, T_world_cv[None])       # [T, F, 3]
    c = np.broadcast_to(T_world_cv[:, :3, 3], (T, F, 3))
    A_f = np.eye(3) - d[..., :, None] * d[..., None, :]                            # [T, F, 3, 3]
    A_f = np.where(obs[..., None, None], A_f, 0.0)
    A = A_f.sum(axis=1) + 1e-12 * np.eye(3)
    b = np.einsum("tfij,tfj->ti", A_f, c)
    X = np.linalg.solve(A, b[..., None])[..., 0]

    # parallax: the largest angle between the track's rays
    dd = np.where(obs[..., None], d, np.nan)
    cosmin = np.nanmin(np.einsum("tfi,tgi->tfg", dd, dd).reshape(T, F * F), axis=1, initial=1.0)
    parallax = np.degrees(np.arccos(np.clip(cosmin, -1.0, 1.0)))

    R = T_world_cv[:, :3, :3]
    fx, fy = K[0, 0], K[1, 1]
    for _ in range(iterations):
        p, z = project(X[:, None, :], K, T_world_cv[None])
        xc = np.einsum("fji,tfj->tfi", R, X[:, None, :] - c)
        r = np.where(obs[..., None], p - uv, 0.0)
        zz = np.where(np.abs(xc[..., 2]) > 1e-9, xc[..., 2], 1e-9)
        J = np.zeros((T, F, 2, 3))
        J[..., 0, 0] = fx / zz
        J[..., 0, 2] = -fx * xc[..., 0] / zz ** 2
        J[..., 1, 1] = fy / zz
        J[..., 1, 2] = -fy * xc[..., 1] / zz ** 2
        J = np.einsum("tfak,fjk->tfaj", J, R)                                      # d/dX_world
        J = np.where(obs[..., None, None], J, 0.0)
        H = np.einsum("tfai,tfaj->tij", J, J) + 1e-9 * np.eye(3)
        g = np.einsum("tfai,tfa->ti", J, r)
        # a degenerate or non-finite track gets no step (and is marked below), never an exception
        finite = np.all(np.isfinite(H), axis=(1, 2)) & np.all(np.isfinite(g), axis=1)
        H = np.where(finite[:, None, None], H, np.eye(3))
        g = np.where(finite[:, None], g, 0.0)
        X = X - np.einsum("tij,tj->ti", np.linalg.pinv(H), g)
    p, z = project(X[:, None, :], K, T_world_cv[None])
    err2 = np.where(obs, np.sum((p - uv) ** 2, axis=-1), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(err2.sum(axis=1) / np.maximum(n_obs, 1))
    behind = np.any(obs & ~(z > 0), axis=1)
    reason = np.full(T, "", dtype=object)
    reason[np.isnan(rms) | ~np.all(np.isfinite(X), axis=1)] = "not finite"
    if max_rms_px is not None:
        reason[rms > max_rms_px] = "reprojection rms above the limit"
    reason[behind] = "behind a camera"
    reason[parallax < min_parallax_deg] = "rays nearly parallel"
    reason[n_obs < 2] = "fewer than two observations"
    ok = reason == ""
    X = np.where(ok[:, None], X, np.nan)
    return Triangulation(X, ok, reason.astype(str), n_obs, parallax, rms)
