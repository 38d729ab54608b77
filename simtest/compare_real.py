"""Sim-to-real comparison of range-Doppler map statistics.

Definitions (every figure of ``simtest compare-real``). An RDM is an integrated map
[range R, Doppler D] in dB; real maps have an arbitrary dB reference, so every statistic
is taken on maps *aligned by their floor*: the floor level is the median over frames of
the cells of the **floor region**, range bins [R/16, 7R/8) and every Doppler bin (clear of
the TX->RX coupling at the first bins and of the IF low-pass roll-off at the last), and it
is subtracted from every cell.

- ``range_profile_db`` [R]: per range bin, the median over frames and Doppler bins.
- ``doppler_profile_db`` [D]: per Doppler bin, the median over frames and the floor region's
  range bins (zero Doppler at bin D // 2).
- ``histogram``: density of the floor region's cell values, 0.25 dB bins over [-6, 40) dB.
- ``floor_iqr_db``: interquartile range of the floor region's cell values [dB].
- ``range_energy_db`` [R]: per range bin, 10 log10 of the mean linear power over frames and
  Doppler bins (the energy profile: it sees returns that fill few Doppler bins).
- ``floor_quantiles_db``: the 5, 25, 75 and 95 % quantiles of the floor region's cells and
  10 log10 of their mean linear power.
- ``fraction_above``: fraction of all cells above floor + X dB, X in :data:`ABOVE_DB`.

The comparison adds, per statistic, the simulated minus the real value: the range profile's
largest |difference| over all R bins (and the bin), the IQR difference.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from simtest.errors import SimtestError

ABOVE_DB = (3.0, 6.0, 10.0, 20.0, 30.0)
HIST_EDGES_DB = np.arange(-6.0, 40.0 + 1e-9, 0.25)
REAL_KEY = "DopplerFFTOutinte"


def load_real_rdms(real_dir: str | Path) -> np.ndarray:
    """[F, R, D] dB maps from the ``*.mat`` files of ``real_dir`` (or of ``real_dir/data``)."""
    from scipy.io import loadmat

    root = Path(real_dir)
    if not root.is_dir():
        raise SimtestError(f"{root}: not a directory; give the folder of the real frames (its data/*.mat)")
    files = sorted((root / "data").glob("*.mat")) or sorted(root.glob("*.mat"))
    if not files:
        raise SimtestError(f"{root}: no .mat files in it or in its data/ folder")
    maps = []
    for f in files:
        try:
            m = loadmat(f)
        except Exception as exc:  # a damaged or non-MATLAB file
            raise SimtestError(f"{f}: not a readable MATLAB file ({type(exc).__name__})") from None
        if REAL_KEY not in m:
            raise SimtestError(f"{f}: no '{REAL_KEY}' array; expected the mmEMP RDM layout")
        a = np.asarray(m[REAL_KEY], dtype=float)
        if a.ndim != 2 or (maps and a.shape != maps[0].shape) or not np.isfinite(a).all():
            raise SimtestError(f"{f}: '{REAL_KEY}' must be a finite 2-D map like the others, got shape {a.shape}")
        maps.append(a)
    return np.stack(maps)


def load_store_rdms(store: str | Path) -> np.ndarray:
    """[F, R, D] dB maps of every complete radar frame of a sequence store."""
    from simtest.store import open_sequence

    reader = open_sequence(store)
    idx = reader.complete_frames("radar")
    if not idx:
        raise SimtestError(f"{store}: the store holds no complete radar frame")
    return np.stack([np.asarray(reader.rdm_db(i), dtype=float) for i in idx])


def floor_rows(n_range: int) -> slice:
    return slice(n_range // 16, 7 * n_range // 8)


def rdm_statistics(rdm_db: np.ndarray) -> dict:
    """The statistics of the module docstring for maps [F, R, D] dB; arrays as lists."""
    F, R, D = rdm_db.shape
    rows = floor_rows(R)
    floor = float(np.median(rdm_db[:, rows, :]))
    x = rdm_db - floor
    region = x[:, rows, :].ravel()
    hist, _ = np.histogram(region, bins=HIST_EDGES_DB, density=True)
    q25, q75 = np.percentile(region, [25, 75])
    return {
        "frames": F, "range_bins": R, "doppler_bins": D,
        "floor_db": floor,
        "floor_iqr_db": float(q75 - q25),
        "range_profile_db": np.median(x, axis=(0, 2)).tolist(),
        "doppler_profile_db": np.median(x[:, rows, :], axis=(0, 1)).tolist(),
        "histogram_density": hist.tolist(),
        "range_energy_db": (10 * np.log10(np.mean(10 ** (x / 10), axis=(0, 2)))).tolist(),
        "floor_quantiles_db": [*np.percentile(region, [5, 25, 75, 95]).tolist(),
                               float(10 * np.log10(np.mean(10 ** (region / 10))))],
        "fraction_above": {f"{a:g}": float((x > a).mean()) for a in ABOVE_DB},
    }


def compare(sim: dict, real: dict) -> dict:
    """Simulated minus real for the statistics of :func:`rdm_statistics`."""
    if (sim["range_bins"], sim["doppler_bins"]) != (real["range_bins"], real["doppler_bins"]):
        raise SimtestError(f"the simulated maps are {sim['range_bins']} x {sim['doppler_bins']} but the real ones "
                           f"{real['range_bins']} x {real['doppler_bins']}; simulate with the real radar's preset")
    d = np.asarray(sim["range_profile_db"]) - np.asarray(real["range_profile_db"])
    worst = int(np.argmax(np.abs(d)))
    return {
        "range_profile_max_abs_diff_db": float(abs(d[worst])), "range_profile_worst_bin": worst,
        "range_profile_bins_within_2db": int((np.abs(d) <= 2.0).sum()),
        **doppler_comparison(np.asarray(sim["doppler_profile_db"]), np.asarray(real["doppler_profile_db"])),
        "floor_iqr_diff_db": sim["floor_iqr_db"] - real["floor_iqr_db"],
        "fraction_above_diff": {k: sim["fraction_above"][k] - real["fraction_above"][k]
                                for k in real["fraction_above"]},
        "goal_range_profile_2db": bool(np.all(np.abs(d) <= 2.0)),
        "goal_floor_iqr_0p5db": bool(abs(sim["floor_iqr_db"] - real["floor_iqr_db"]) <= 0.5),
    }


def mirror_doppler(profile: np.ndarray) -> np.ndarray:
    """A Doppler profile with its axis reversed about zero Doppler (bin D // 2): signed bin k -> -k (the bin -D/2
    maps to itself)."""
    p = np.asarray(profile)
    D = p.shape[-1]
    return p[..., (D - np.arange(D)) % D]


def doppler_comparison(sim: np.ndarray, real: np.ndarray) -> dict:
    """The Doppler profile scored as the range profile is (bins within 2 dB, the worst bin), and what no such count
    sees: where each profile peaks (signed bins from zero Doppler), the offset between the peaks, and whether the
    simulated axis reversed about zero fits the real one better (``doppler_axis_mirrored``: the peaks lie on
    opposite sides of zero and the reversed profile has more bins within 2 dB)."""
    D = len(real)
    d = sim - real
    worst = int(np.argmax(np.abs(d)))
    dm = mirror_doppler(sim) - real
    peak_s, peak_r = int(np.argmax(sim)) - D // 2, int(np.argmax(real)) - D // 2
    within, within_m = int((np.abs(d) <= 2.0).sum()), int((np.abs(dm) <= 2.0).sum())
    return {"doppler_profile_max_abs_diff_db": float(abs(d[worst])), "doppler_profile_worst_bin": worst - D // 2,
            "doppler_profile_bins_within_2db": within, "doppler_peak_bin_sim": peak_s, "doppler_peak_bin_real": peak_r,
            "doppler_peak_offset_bins": peak_s - peak_r,
            "doppler_mirrored_bins_within_2db": within_m,
            "doppler_mirrored_peak_offset_bins": -peak_s - peak_r,
            "doppler_axis_mirrored": bool(peak_s * peak_r < 0 and within_m > within),
            "goal_doppler_profile_2db": bool(np.all(np.abs(d) <= 2.0))}


def plot(sim: dict, real: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(12, 8.5))
    r = np.arange(real["range_bins"])
    rp_r, rp_s = np.asarray(real["range_profile_db"]), np.asarray(sim["range_profile_db"])
    ax[0, 0].fill_between(r, rp_r - 2, rp_r + 2, color="0.85", label="real +-2 dB")
    ax[0, 0].plot(r, rp_r, "k", lw=1, label="real")
    ax[0, 0].plot(r, rp_s, "C3", lw=1, label="simulated")
    ax[0, 0].set(xlabel="range bin", ylabel="median - floor [dB]", title="per-range-bin median")
    ax[0, 0].legend()
    d = np.arange(real["doppler_bins"]) - real["doppler_bins"] // 2
    ax[0, 1].plot(d, real["doppler_profile_db"], "k", lw=1, label="real")
    ax[0, 1].plot(d, sim["doppler_profile_db"], "C3", lw=1, label="simulated")
    ax[0, 1].set(xlabel="Doppler bin (0 = zero Doppler)", ylabel="median - floor [dB]",
                 title="per-Doppler-bin median (floor region)")
    ax[0, 1].legend()
    centres = (HIST_EDGES_DB[:-1] + HIST_EDGES_DB[1:]) / 2
    ax[1, 0].semilogy(centres, real["histogram_density"], "k", lw=1,
                      label=f"real, IQR {real['floor_iqr_db']:.2f} dB")
    ax[1, 0].semilogy(centres, sim["histogram_density"], "C3", lw=1,
                      label=f"simulated, IQR {sim['floor_iqr_db']:.2f} dB")
    ax[1, 0].set(xlabel="cell - floor [dB]", ylabel="density", title="floor-region cell values")
    ax[1, 0].legend()
    xs = np.asarray(ABOVE_DB)
    ax[1, 1].semilogy(xs, [real["fraction_above"][f"{a:g}"] for a in xs], "ko-", label="real")
    ax[1, 1].semilogy(xs, [sim["fraction_above"][f"{a:g}"] for a in xs], "C3o-", label="simulated")
    ax[1, 1].set(xlabel="X [dB]", ylabel="fraction of cells > floor + X", title="cells above floor")
    ax[1, 1].legend()
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def compare_real(store: str | Path, real_dir: str | Path, out: str | Path) -> tuple[Path, Path, dict]:
    """Write ``OUT/compare_real.json`` and ``OUT/compare_real.png``; returns both paths and the comparison."""
    real = rdm_statistics(load_real_rdms(real_dir))
    sim_maps = load_store_rdms(store)
    sim = rdm_statistics(sim_maps)
    cmp = compare(sim, real)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SimtestError(f"-o {out}: exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    js, png = out / "compare_real.json", out / "compare_real.png"
    doc = {"store": str(store), "real_dir": str(real_dir), "comparison": cmp, "simulated": sim, "real": real}
    js.write_text(json.dumps(doc, indent=1) + "\n")
    plot(sim, real, png, f"{Path(store).name} vs real ({real['frames']} frames)")
    return js, png, cmp
