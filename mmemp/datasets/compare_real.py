"""Recorded frames of any reader layout beside a simulated store: ``mmemp compare-real DATA REAL_DIR -o OUT``.

``simtest compare-real`` reads processed real maps (mmEMP's ``data/*.mat``); ``simtest`` may not import
``mmemp``, so a raw capture comes in here. ``REAL_DIR`` is any frame folder :func:`mmemp.datasets.open_folder`
reads -- a raw TI capture (DCA1000 ``adc_data.bin``, the cascade's chip files, OpenRadar ``.npy`` frames, with
their chirp configuration or ``--preset``) above all, or an mmEMP, cube or RADIal folder. A capture's frames
become RDMs exactly as the simulator makes them (:func:`simtest.radar.processing.range_doppler` of the ADC
cube, the sum over channels of ``|x|^2``, in dB: of ADC codes squared, an arbitrary reference), and both sides
go through :mod:`simtest.compare_real`'s statistics, comparison and figure unchanged (floor-aligned maps; every
figure is defined at the top of that module).

Beside them, the figures of the receiver that do not depend on the scene (both sides, same definitions;
``R`` range bins, ``D`` Doppler bins, maps floor-aligned as above):

- ``coupling_db`` [4]: the zero-Doppler column (bin ``D // 2``) at range bins 0-3, median over frames, over
  the floor: DC offsets and the TX -> RX leakage, which is static and sits at a tiny delay.
- ``highpass_db`` [4]: the range profile at bins 0-3 (median over frames and Doppler bins, over the floor):
  where the IF high-pass filter lowers the floor (0 dB for a flat receiver).
- ``if_rolloff_db``: the mean of the range profile over the last ``R // 16`` bins: the IF low-pass filter's
  roll-off at the top of the beat band (0 dB for a flat receiver).
- ``image_rejection_db``: the IQ image rejection seen in the map. For each of the :data:`IMAGE_TONES`
  strongest cells at least :data:`IMAGE_MIN_DB` over the floor, off the coupling bins (range bins 4 to
  ``R - 4``) and off the static clutter (at least :data:`IMAGE_MIN_DOPPLER` bins from zero Doppler, where a
  scene's static returns fill the image cells), its power over that of its image cell (range bin
  ``(R - r) mod R``, Doppler ``-d``: the image of a complex tone at beat f lies at -f, and conjugation
  reverses the slow-time phase); the median over those cells, per frame, then over frames. Anything else in
  the image cell (noise, a scene return) adds to it, so it is a lower bound of the receiver's rejection:
  ``image_floor_limited`` says whether the image cells sit within 3 dB of the floor (then the figure is the
  tones' SNR, not a rejection).
- ``noise_iqr_db``: the interquartile range of the floor region's cells after each range bin's median is
  taken off (the IF filters' shape over range goes) and without the Doppler bins within ``D // 8`` of zero
  (the skirts of static returns go): the spread of the noise itself. ``noise_iqr_thermal_db`` is its
  prediction for thermal noise on C independent channels, the IQR of ``10 log10`` of a Gamma(C) variable.
- ``floor_per_sample_dbfs``: the thermal floor per complex ADC sample and channel, over a complex tone at
  full scale (``A_fs^2``, ``A_fs`` the clip level of a rail): the floor cell level (the median of the floor
  region, before alignment) over the median of a Gamma(C) variable (the sum over C channels of exponential
  cells) gives the mean cell noise ``C sigma^2 sum(w_r^2) sum(w_d^2)`` (the processing's unit-sum Hann
  windows), hence ``sigma^2``. A capture's full scale is ``2^(bits - 1)`` codes; a store's is its preset's
  ``[hardware.adc]`` (None without one: a store without an ADC has no full scale).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mmemp.datasets.base import DatasetError

__all__ = ["IMAGE_MIN_DB", "IMAGE_MIN_DOPPLER", "IMAGE_TONES", "compare_capture", "folder_rdms", "receiver_figures"]

IMAGE_TONES = 10
IMAGE_MIN_DB = 20.0
IMAGE_MIN_DOPPLER = 2
COUPLING_BINS = 4


def folder_rdms(real_dir: str | Path, preset: str | None = None):
    """(maps [F, R, D] dB, frame names, the reader) of every frame of a frame folder (``preset``: a capture's
    ``--preset``)."""
    from mmemp.datasets import Layout, detect_layout, open_folder
    from mmemp.datasets.ti_raw import use_preset

    with use_preset(preset):
        if detect_layout(real_dir) is Layout.STORE:
            raise DatasetError(f"{real_dir}: a sequence store; REAL_DIR is the recorded frames (a capture or frame "
                               "folder) and DATA the simulated store")
        reader = open_folder(real_dir)
        frames = reader.frames()
        if not frames:
            raise DatasetError(f"{real_dir}: no frames")
        read = [reader.frame(i) for i in frames]
    maps = [np.asarray(f.rdm_db, dtype=np.float64) for f in read]
    if any(m.shape != maps[0].shape for m in maps):
        raise DatasetError(f"{real_dir}: frames of several grids ({sorted({m.shape for m in maps})})")
    return np.stack(maps), [f.name for f in read], reader


def _gamma_median(c: int) -> float:
    from scipy.stats import gamma

    return float(gamma.median(c))


def _gamma_iqr_db(c: int) -> float:
    from scipy.stats import gamma

    return float(10 * np.log10(gamma.ppf(0.75, c) / gamma.ppf(0.25, c)))


def receiver_figures(rdm_db: np.ndarray, n_channels: int, full_scale: float | None) -> dict:
    """The module notes' scene-independent figures of maps [F, R, D] dB of ``n_channels`` channels.

    ``full_scale``: a rail's clip level in the maps' amplitude unit (ADC codes, sqrt(W)), or None.
    """
    from simtest.compare_real import floor_rows
    from simtest.radar.processing import window

    F, R, D = rdm_db.shape
    floor = float(np.median(rdm_db[:, floor_rows(R), :]))
    x = rdm_db - floor
    profile = np.median(x, axis=(0, 2))
    coupling = np.median(x[:, :COUPLING_BINS, D // 2], axis=0)
    rolloff = float(np.mean(profile[R - R // 16:]))
    per_frame, image_levels, counts = [], [], []
    rows = np.arange(COUPLING_BINS, R - COUPLING_BINS)
    for m in x:
        inner = m[rows].copy()
        inner[:, D // 2 - IMAGE_MIN_DOPPLER + 1:D // 2 + IMAGE_MIN_DOPPLER] = -np.inf   # static clutter
        order = np.argsort(inner, axis=None)[::-1][:IMAGE_TONES]
        r_i, d_i = np.unravel_index(order, inner.shape)
        keep = inner[r_i, d_i] >= IMAGE_MIN_DB
        r, d = rows[r_i[keep]], d_i[keep]
        counts.append(len(r))
        if len(r) == 0:
            continue
        img = m[(R - r) % R, (D - d) % D]
        per_frame.append(float(np.median(m[r, d] - img)))
        image_levels.append(float(np.median(img)))
    region = x[:, floor_rows(R), :]
    region = region - np.median(region, axis=(0, 2), keepdims=True)
    moving = np.r_[0:D // 2 - D // 8, D // 2 + D // 8:D]
    q25, q75 = np.percentile(region[:, :, moving], [25, 75])
    wr, wd = window(R), window(D)
    sigma2_db = floor - 10 * np.log10(_gamma_median(n_channels) * (wr**2).sum() * (wd**2).sum())
    return {
        "coupling_db": coupling.tolist(), "highpass_db": profile[:COUPLING_BINS].tolist(),
        "if_rolloff_db": rolloff,
        "image_rejection_db": float(np.median(per_frame)) if per_frame else None,
        "image_tones_per_frame": IMAGE_TONES, "image_min_db": IMAGE_MIN_DB, "image_min_doppler_bins": IMAGE_MIN_DOPPLER,
        "image_tones": int(sum(counts)),
        "image_cells_over_floor_db": float(np.median(image_levels)) if image_levels else None,
        "image_floor_limited": bool(np.median(image_levels) < 3.0) if image_levels else None,
        "noise_iqr_db": float(q75 - q25), "noise_iqr_thermal_db": _gamma_iqr_db(n_channels),
        "floor_per_sample_dbfs": None if full_scale is None else float(sigma2_db - 20 * np.log10(full_scale)),
    }


def _capture_full_scale(reader) -> float | None:
    cfg = getattr(reader, "config", None)
    return None if cfg is None else float(2 ** (cfg.adc_bits - 1))


def _store_full_scale(preset) -> float | None:
    hw = getattr(preset, "hardware", None)
    adc = getattr(hw, "adc", None) if hw is not None else None
    return None if adc is None else float(adc.full_scale)


def _receiver_comparison(sim: dict, real: dict) -> dict:
    def diff(a, b):
        return None if a is None or b is None else float(a - b)

    return {"coupling_diff_db": (np.asarray(sim["coupling_db"]) - np.asarray(real["coupling_db"])).tolist(),
            "highpass_diff_db": (np.asarray(sim["highpass_db"]) - np.asarray(real["highpass_db"])).tolist(),
            "noise_iqr_diff_db": diff(sim["noise_iqr_db"], real["noise_iqr_db"]),
            "if_rolloff_diff_db": diff(sim["if_rolloff_db"], real["if_rolloff_db"]),
            "image_rejection_diff_db": diff(sim["image_rejection_db"], real["image_rejection_db"]),
            "floor_per_sample_diff_db": diff(sim["floor_per_sample_dbfs"], real["floor_per_sample_dbfs"])}


def compare_capture(store: str | Path, real_dir: str | Path, out: str | Path,
                    preset: str | None = None) -> tuple[Path, Path, dict]:
    """Write ``OUT/compare_real.json`` and ``OUT/compare_real.png`` for a store beside a frame folder.

    The JSON holds what ``simtest compare-real`` writes (``comparison``, ``simulated``, ``real``: the
    statistics of :mod:`simtest.compare_real`) and ``receiver`` (the module notes' figures, both sides and
    their differences). Returns the two paths and the comparison (``receiver`` figures under that key).

    Raises:
        DatasetError: a folder no reader takes, a store whose grid is not the capture's (the line names both
            grids and the fix).
    """
    from simtest.compare_real import compare, load_store_rdms, plot, rdm_statistics
    from simtest.store import open_sequence

    real_maps, names, reader = folder_rdms(real_dir, preset)
    sim_maps = load_store_rdms(store)
    sim_preset = open_sequence(store).preset
    if sim_maps.shape[1:] != real_maps.shape[1:]:
        real_name = getattr(reader.preset, "name", None)
        fix = (f"simulate the scene with the capture's preset '{real_name}'" if real_name
               else "simulate with the preset of the real radar")
        raise DatasetError(f"{store}: preset '{sim_preset.name}' makes {sim_maps.shape[1]} x {sim_maps.shape[2]} "
                           f"maps, the frames of {real_dir} are {real_maps.shape[1]} x {real_maps.shape[2]}; {fix}")
    real, sim = rdm_statistics(real_maps), rdm_statistics(sim_maps)
    cmp = compare(sim, real)
    n_real = reader.preset.n_virtual if reader.preset is not None else 1
    rec_real = receiver_figures(real_maps, n_real, _capture_full_scale(reader))
    rec_sim = receiver_figures(sim_maps, sim_preset.n_virtual, _store_full_scale(sim_preset))
    cmp["receiver"] = _receiver_comparison(rec_sim, rec_real)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    js, png = out / "compare_real.json", out / "compare_real.png"
    doc = {"store": str(store), "real_dir": str(real_dir),
           "real_layout": reader.layout, "real_preset": getattr(reader.preset, "name", None),
           "real_format": getattr(reader, "format", None), "real_frames": names,
           "skipped": getattr(reader, "skipped", {}),
           "simulated_preset": sim_preset.name,
           "rdm": "range_doppler(ADC cube) as the simulator, sum over channels of |x|^2, dB (simtest.radar.processing)",
           "comparison": cmp, "simulated": sim, "real": real,
           "receiver": {"simulated": rec_sim, "real": rec_real}}
    js.write_text(json.dumps(doc, indent=1) + "\n")
    plot(sim, real, png, f"{Path(store).name} vs {Path(real_dir).name} ({real['frames']} real frames, "
                         f"{sim['frames']} simulated)")
    return js, png, cmp
