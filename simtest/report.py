"""Pictures and summaries of simulated radar frames (matplotlib, Agg backend)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from simtest.radar.processing import noise_cell_power_w


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_rdm_truth(reader, index: int, path: Path) -> Path:
    """PNG of frame ``index``: RDM, real energy, multipath energy, and cells by dominant kind."""
    plt = _plt()
    p = reader.preset
    rdm = reader.rdm_db(index)
    cells = reader.cells(index)
    noise = p.n_virtual * noise_cell_power_w(p.noise_power_w, p.samples_per_chirp, p.chirps_per_tx)
    noise_db = 10 * np.log10(noise)
    r, v = p.range_axis_m(), p.velocity_axis_mps()
    ext = [v[0] - p.velocity_resolution_mps / 2, v[-1] + p.velocity_resolution_mps / 2,
           r[0] - p.range_resolution_m / 2, r[-1] + p.range_resolution_m / 2]
    fig, ax = plt.subplots(1, 4, figsize=(18, 5.5), sharey=True, layout="constrained")
    lo = noise_db - 3
    hi = max(float(rdm.max()), lo + 10)
    kw = dict(aspect="auto", origin="lower", extent=ext, vmin=lo, vmax=hi, cmap="viridis")
    im = ax[0].imshow(rdm, **kw)
    ax[0].set_title("simulated RDM")
    for a, e, title in ((ax[1], cells.energy_real_w, "truth: single-bounce energy"),
                        (ax[2], cells.energy_multipath_w, "truth: multipath energy")):
        a.imshow(10 * np.log10(np.maximum(e, 1e-30)), **kw)
        a.set_title(title)
    fig.colorbar(im, ax=ax[2], label="power [dBW]")
    above = 10 * np.log10(np.maximum(cells.energy_w, 1e-30)) > noise_db + 6
    kind = np.full(rdm.shape + (3,), 1.0)
    frac = np.nan_to_num(cells.multipath_fraction)
    kind[above & (frac < 0.5)] = (0.1, 0.45, 0.9)
    kind[above & (frac >= 0.5)] = (0.9, 0.2, 0.1)
    ax[3].imshow(kind, aspect="auto", origin="lower", extent=ext)
    ax[3].set_title("> noise + 6 dB: blue real, red multipath")
    for a in ax:
        a.set_xlabel("radial velocity [m/s] (+ approaching)")
    ax[0].set_ylabel("range [m]")
    fig.suptitle(f"{reader.manifest.get('scene', '')} frame {index}, t = {reader.time_s(index):.2f} s, "
                 f"{p.name} preset (noise floor {noise_db:.1f} dBW)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def truth_summary(reader) -> dict:
    """Per-frame counts of paths, real/multipath energy and cells above the noise floor."""
    p = reader.preset
    noise = p.n_virtual * noise_cell_power_w(p.noise_power_w, p.samples_per_chirp, p.chirps_per_tx)
    frames = []
    for i in reader.complete_frames():
        c, pt = reader.cells(i), reader.paths(i)
        above = c.energy_w > 4 * noise
        mp_cells = above & (np.nan_to_num(c.multipath_fraction) >= 0.5)
        real = pt.n_interactions == 1
        frames.append({
            "frame": i, "time_s": reader.time_s(i), "paths": int(len(pt.range_m)),
            "paths_single_bounce": int(real.sum()), "paths_multipath": int((~real).sum()),
            "energy_multipath_fraction": float(c.energy_multipath_w.sum() / max(c.energy_w.sum(), 1e-300)),
            "cells_above_noise_6db": int(above.sum()), "cells_multipath_dominated": int(mp_cells.sum()),
            "truth_cloud_points": int(real.sum()),
        })
    return {"scene": reader.manifest.get("scene"), "preset": p.name, "figures": p.figures(), "frames": frames}


def write_radar_report(reader, out_dir: Path, frame: int | None = None) -> list[Path]:
    """The simulator's pages of a store in ``out_dir``: ``truth.md`` (its own name, so that `mmemp report`'s
    ``README.md`` beside it is never overwritten), ``rdm_truth.png`` of radar frame ``frame`` (default: the middle
    one, the frame of the preview) and ``truth_summary.json``."""
    from simtest.errors import UsageError

    out_dir.mkdir(parents=True, exist_ok=True)
    done = reader.complete_frames()
    if frame is None:
        frame = done[len(done) // 2]
    elif frame not in done:
        raise UsageError(f"--frame {frame}: not a complete radar frame of {reader.root} (frames {done[0]} to "
                         f"{done[-1]})")
    paths = [plot_rdm_truth(reader, frame, out_dir / "rdm_truth.png")]
    summary = truth_summary(reader)
    (out_dir / "truth_summary.json").write_text(json.dumps(summary, indent=1))
    lines = [f"# Radar truth summary: {summary['scene']}", "",
             f"Preset `{summary['preset']}`: " + ", ".join(f"{k} {v:.3g}" for k, v in summary["figures"].items()),
             "", f"![RDM and truth, radar frame {frame}](rdm_truth.png)", "",
             *(["![camera, RDM and bird's-eye view](preview.png)", ""] if reader.complete_frames("camera") else []),
             "| frame | t [s] | paths | single-bounce | multipath | multipath energy | cells > noise+6 dB "
             "| multipath-dominated cells |", "|---|---|---|---|---|---|---|---|"]
    for f in summary["frames"]:
        lines.append(f"| {f['frame']} | {f['time_s']:.2f} | {f['paths']} | {f['paths_single_bounce']} | "
                     f"{f['paths_multipath']} | {100 * f['energy_multipath_fraction']:.1f} % | "
                     f"{f['cells_above_noise_6db']} | {f['cells_multipath_dominated']} |")
    (out_dir / "truth.md").write_text("\n".join(lines) + "\n")
    return paths + [out_dir / "truth_summary.json", out_dir / "truth.md"]
