"""Figures of CFAR threshold sweeps, read from ``sweep.json`` files.

Matplotlib is used through ``matplotlib.figure.Figure`` alone (Agg canvas when saving to PNG),
so nothing here selects a global backend.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mmemp.pipeline import SweepResult

__all__ = ["FIGURES", "find_sweeps", "write_sweep_figures"]

#: file names of the figures written by :func:`write_sweep_figures`
FIGURES = ("rpcdl_vs_clutter.png", "chamfer_mhd_vs_threshold.png", "ghosts_vs_threshold.png")
_COLOURS = {"ca-cfar": "tab:blue", "os-cfar": "tab:orange"}


def find_sweeps(points_root: str | Path) -> list[SweepResult]:
    """Every ``<points_root>/*/sweep.json``, sorted by method."""
    root = Path(points_root)
    return sorted((SweepResult.load(p.parent) for p in root.glob("*/sweep.json")), key=lambda s: s.method)


def _colour(method: str, k: int) -> str:
    return _COLOURS.get(method, f"C{k + 2}")


def _subtitle(sweeps: Sequence[SweepResult]) -> str:
    s = sweeps[0]
    return f"delta = {s.delta_m:g} m, truth: single-bounce points with SNR >= {s.truth_snr_db:.1f} dB"


def _rpcdl_vs_clutter(sweeps: Sequence[SweepResult], path: Path) -> Path:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.subplots()
    positive = True
    for k, s in enumerate(sweeps):
        x, y, t = s.column("clutter_per_frame"), s.column("rpcdl_pct"), s.column("threshold_db")
        positive &= bool(np.all(x[np.isfinite(x)] > 0))
        ax.plot(x, y, "o-", color=_colour(s.method, k), label=s.method.upper())
        for xi, yi, ti in zip(x, y, t):
            if np.isfinite(xi) and np.isfinite(yi):
                ax.annotate(f"{ti:g}", (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize=7,
                            color=_colour(s.method, k))
    ax.set_xscale("log" if positive else "symlog")
    ax.set_xlabel("clutter points per frame (no truth point within delta)")
    ax.set_ylabel("RPCDL [%] (truth points with a radar point within delta)")
    ax.set_title("RPCDL against clutter; labels: CFAR threshold [dB]", fontsize=10)
    fig.suptitle(_subtitle(sweeps), fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.savefig(path, dpi=120)
    return path


def _distances_vs_threshold(sweeps: Sequence[SweepResult], path: Path) -> Path:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.6, 4.0), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, key, name in zip(axes, ("chamfer_m", "modified_hausdorff_m"), ("Chamfer distance", "modified Hausdorff")):
        for k, s in enumerate(sweeps):
            t, c = s.column("threshold_db"), _colour(s.method, k)
            ax.plot(t, s.column(key), "o-", color=c, label=s.method.upper())
            # a median over frames skips frames with no points: say how many, at every threshold that has any
            empty = [r.get("n_empty_pred_frames") or 0 for r in s.rows]
            for x, y, n in zip(t, s.column(key), empty):
                if n and np.isfinite(y):
                    ax.annotate(f"{n} empty", (x, y), textcoords="offset points", xytext=(3, 4), fontsize=6, color=c)
        ax.set_xlabel("CFAR threshold above the noise estimate [dB]")
        ax.set_ylabel(f"{name} [m] (median over frames with points)")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.suptitle(_subtitle(sweeps), fontsize=8)
    fig.savefig(path, dpi=120)
    return path


def _ghosts_vs_threshold(sweeps: Sequence[SweepResult], path: Path) -> Path:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.6, 4.0), layout="constrained")
    counts, share = fig.subplots(1, 2)
    for k, s in enumerate(sweeps):
        c, t = _colour(s.method, k), s.column("threshold_db")
        counts.plot(t, s.column("points_per_frame"), "o-", color=c, label=f"{s.method.upper()} all points")
        counts.plot(t, s.column("ghost_per_frame"), "s--", color=c, label=f"{s.method.upper()} multipath ghosts")
        share.plot(t, 100 * s.column("ghost_fraction"), "s--", color=c, label=f"{s.method.upper()} multipath ghosts")
        share.plot(t, 100 * s.column("noise_fraction"), "^:", color=c, label=f"{s.method.upper()} noise")
    counts.set_yscale("log")
    counts.set_ylabel("points per frame")
    share.set_ylabel("share of the detected points [%]")
    for ax in (counts, share):
        ax.set_xlabel("CFAR threshold above the noise estimate [dB]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("CFAR points that are multipath ghosts (cell multipath fraction >= 0.5, path energy above the "
                 "noise) or noise (path energy below the noise)", fontsize=9)
    fig.savefig(path, dpi=120)
    return path


def write_sweep_figures(sweeps: Sequence[SweepResult], out_dir: str | Path) -> list[Path]:
    """Write the sweep figures (:data:`FIGURES`) of one or more sweeps into ``out_dir``.

    ``rpcdl_vs_clutter.png`` is the paper's trade-off figure: mean clutter points per frame (x, log)
    against pooled RPCDL (y), one curve per CFAR kind, points labelled by threshold.
    ``chamfer_mhd_vs_threshold.png``: Chamfer and modified Hausdorff (medians over frames) against
    threshold. ``ghosts_vs_threshold.png``: points and multipath ghosts per frame, and the shares of
    ghosts and of noise detections, against threshold (definitions in :mod:`mmemp.pipeline`).
    """
    if not sweeps:
        raise ValueError("no sweeps to draw")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    a, b, c = (out / name for name in FIGURES)
    return [_rpcdl_vs_clutter(sweeps, a), _distances_vs_threshold(sweeps, b), _ghosts_vs_threshold(sweeps, c)]
