"""The CFAR + FFT-beamforming baseline over a sequence: one labelled point cloud per radar frame."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mmemp.baselines.cfar import CfarKind, CfarResult, CfarWindow
from mmemp.errors import MmempError
from mmemp.pipeline.points import DEFAULT_PFA, PointsDirectory, PointsWriter, check_cube_cells, progress_bar
from mmemp.pipeline.truth import MULTIPATH_THRESHOLD, label_points, truth_noise_power_w
from mmemp.pointcloud import PointCloud

if TYPE_CHECKING:
    from simtest.radar.presets import RadarPreset
    from simtest.store import SequenceReader
    from simtest.truth.radar import CellTruth

__all__ = ["BaselineConfig", "Detector", "frame_power", "run_baseline"]


@dataclass(frozen=True)
class BaselineConfig:
    """A CFAR + FFT-beamforming baseline.

    Attributes:
        kind: CA or OS CFAR.
        threshold_db: threshold above the noise estimate [dB]; when None, ``pfa`` sets it.
        pfa: requested false-alarm probability per cell (for the channel-integrated statistics).
        guard: guard cells per side (range, Doppler).
        train: training cells per side (range, Doppler).
        rank_fraction: OS-CFAR rank as a fraction of the training cells (Rohling's 3/4).
        array_cal: an array calibration file (``mmemp calibrate-array``) the beamformer applies; None: none.
    """

    kind: CfarKind = CfarKind.CA
    threshold_db: float | None = None
    pfa: float = DEFAULT_PFA
    guard: tuple[int, int] = (2, 2)
    train: tuple[int, int] = (8, 4)
    rank_fraction: float = 0.75
    array_cal: str | None = None

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "kind", CfarKind(self.kind))
        except ValueError:
            raise MmempError(f"unknown CFAR kind {self.kind!r} (known: "
                             f"{', '.join(k.value for k in CfarKind)})") from None
        try:
            window = CfarWindow(self.guard, self.train)
        except ValueError as exc:
            raise MmempError(str(exc)) from None
        if self.array_cal is not None:
            object.__setattr__(self, "array_cal", str(self.array_cal))
        object.__setattr__(self, "guard", window.guard)
        object.__setattr__(self, "train", window.train)
        if self.threshold_db is not None and not math.isfinite(self.threshold_db):
            raise MmempError(f"threshold must be a finite number of dB, got {self.threshold_db}")
        if not 0.0 < self.pfa < 1.0:
            raise MmempError(f"false-alarm probability must lie in (0, 1), got {self.pfa}")
        if not 0.0 < self.rank_fraction <= 1.0:
            raise MmempError(f"OS-CFAR rank fraction must lie in (0, 1], got {self.rank_fraction}")

    @property
    def tag(self) -> str:
        """Directory name: ``ca-cfar`` (default Pfa), ``ca-cfar_6dB``, ``ca-cfar_pfa1e-06``; ``_cal`` appended with
        an array calibration."""
        if self.threshold_db is not None:
            tag = f"{self.kind.value}_{self.threshold_db:g}dB"
        else:
            tag = self.kind.value if self.pfa == DEFAULT_PFA else f"{self.kind.value}_pfa{self.pfa:g}"
        return tag if self.array_cal is None else f"{tag}_cal"


def frame_power(reader: SequenceReader, index: int) -> tuple[np.ndarray, float]:
    """Integrated power map of a radar frame and its noise level.

    Returns:
        (power [R, D] float64, the store's ``rdm_db`` in linear units [W]; mean noise power of one
        cell of that map [W], from its median, which targets barely move).
    """
    from mmemp.baselines.angle import estimate_noise_power

    power = 10.0 ** (reader.rdm_db(index).astype(np.float64) / 10.0)
    return power, estimate_noise_power(power, reader.preset.n_virtual)


class Detector:
    """CFAR on the integrated power map, FFT beamforming and cell-truth labels, for one preset.

    The CFAR statistics are those of a sum of ``preset.n_virtual`` channel powers (Gamma(K) noise).
    No bin-correlation correction is applied: for 12 or more summed channels the exact factor is
    already within 5 % of the requested rate (mmemp.baselines.cfar notes), closer than with the
    correction. Point SNRs use one noise power per frame (:func:`frame_power`), so a cell gets
    the same SNR whichever detector found it. Points sit at range-bin centres, one per detected cell.
    """

    def __init__(self, preset: RadarPreset, config: BaselineConfig) -> None:
        from mmemp.baselines.angle import FftBeamformer

        self.preset = preset
        self.config = config
        self.n_channels = int(preset.n_virtual)
        self.beamformer = FftBeamformer(preset) if config.array_cal is None else FftBeamformer(
            preset, array_cal=config.array_cal)
        try:
            CfarWindow(config.guard, config.train).check_map((preset.samples_per_chirp, preset.chirps_per_tx))
        except ValueError as exc:
            raise MmempError(str(exc)) from None

    def cfar(self, power: np.ndarray, threshold_db: float | None) -> CfarResult:
        """CFAR on an integrated power map [R, D] [W]; ``threshold_db`` None uses the config's Pfa."""
        from mmemp.baselines.cfar import run_cfar

        c = self.config
        return run_cfar(power, c.kind, guard=c.guard, train=c.train, pfa=c.pfa, threshold_db=threshold_db,
                        n_channels=self.n_channels, rank_fraction=c.rank_fraction)

    def points(self, rd_cube: np.ndarray, mask: np.ndarray, noise_w: float, cells: CellTruth) -> PointCloud:
        """Labelled points (radar frame) of the detected cells ``mask`` [R, D] of an RD cube [C, R, D]."""
        from mmemp.baselines.angle import detections_to_pointcloud

        cloud = detections_to_pointcloud(rd_cube, mask, self.preset, noise_power=noise_w, beamformer=self.beamformer)
        return label_points(cloud, cells, truth_noise_power_w(self.preset))  # classes real / ghost / noise

    def parameters(self, cfar: CfarResult, threshold_db: float | None) -> dict[str, Any]:
        """JSON-ready description of the detector at one threshold (``points.json`` parameters)."""
        from mmemp.baselines.cfar import false_alarm_probability

        c = self.config
        factor = cfar.factor if threshold_db is None else 10 ** (threshold_db / 10)
        pfa = cfar.pfa if threshold_db is None else false_alarm_probability(
            c.kind, factor, cfar.n_train, rank=cfar.rank, n_channels=self.n_channels)
        doc = {"kind": c.kind.value, "threshold_db": threshold_db, "factor_db": 10 * math.log10(factor),
               "pfa": float(pfa), "pfa_requested": c.pfa if threshold_db is None else None,
               "guard": list(c.guard), "train": list(c.train), "n_train": cfar.n_train, "rank": cfar.rank,
               "n_channels": self.n_channels,
               "power_map": "rdm_db: non-coherent sum over the virtual channels",
               "angle": "FftBeamformer (zero-padded FFT, parabolic refinement, TDM Doppler compensation)",
               "doppler_folds": {"tested": self.beamformer.fold_hypotheses.tolist(),
                                 "margin_db": self.beamformer.fold_margin_db,
                                 "radial_velocity": "unfolded: cell velocity + fold * 2 v_max"},
               "snr_noise": "one noise power per frame, from the integrated map's median",
               "labels": f"cell truth: is_multipath = multipath_fraction >= {MULTIPATH_THRESHOLD}, "
                         "object_id = dominant_object"}
        if c.array_cal is not None:
            doc["array_cal"] = str(c.array_cal)
        return doc


def run_baseline(
    data: str | Path, config: BaselineConfig, out_dir: str | Path | None = None, *, progress: bool = True
) -> PointsDirectory:
    """CFAR + angle estimation + cell-truth labels for every complete radar frame of a store.

    Args:
        data: sequence store directory.
        config: the detector.
        out_dir: points directory; default ``DATA/points/<config.tag>``.
        progress: show a progress bar (on a terminal).

    Returns:
        The written points directory.
    """
    from simtest.store import open_sequence

    reader = open_sequence(data)
    frames = reader.complete_frames()
    if not frames:
        raise MmempError(f"{data}: the store has no complete radar frame")
    det = Detector(reader.preset, config)
    out = Path(out_dir) if out_dir is not None else Path(data) / "points" / config.tag
    writer: PointsWriter | None = None
    for i in progress_bar(frames, len(frames), config.kind.value, progress):
        power, noise_w = frame_power(reader, i)
        result = det.cfar(power, config.threshold_db)
        if writer is None:
            writer = PointsWriter(out, config.kind.value, det.parameters(result, config.threshold_db), reader)
        check_cube_cells(reader, i, result.mask)
        writer.add(i, det.points(reader.rd_cube(i), result.mask, noise_w, reader.cells(i)), reader.time_s(i))
    assert writer is not None  # frames is not empty
    return writer.close()
