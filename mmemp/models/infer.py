"""Inference: RDM -> generator -> marked cells -> FFT angles -> point cloud, per radar frame.

The clouds are those of the CFAR baselines in every respect but the detector: the same
beamformer, one noise power per frame from the integrated map's median for the SNRs, the same
cell-truth labels, and the same points directory (``mmemp.pipeline``), so ``mmemp evaluate``
scores both alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from mmemp.data import FeatureSet, coherence_pairs, frame_features, require_full_cube
from mmemp.errors import MmempError
from mmemp.models.checkpoint import GeneratorCheckpoint, load_generator
from mmemp.pipeline.points import check_cube_cells

if TYPE_CHECKING:
    from mmemp.pipeline import PointsDirectory
    from mmemp.pointcloud import PointCloud
    from simtest.radar.presets import RadarPreset

__all__ = ["DEFAULT_MODEL", "RDM_MODEL", "Enhancer", "enhance_folder", "enhance_path", "enhance_sequence",
           "parse_thresholds", "sweep_sequence"]

#: the shipped model (``mmemp/models/weights/``; how it was made: the README there)
DEFAULT_MODEL = Path(__file__).resolve().parent / "weights" / "generator_small.pt"
#: the shipped RDM-only model (integrated map only), for frames without the per-channel cube
RDM_MODEL = Path(__file__).resolve().parent / "weights" / "generator_rdm.pt"


class Enhancer:
    """A trained generator bound to one radar preset.

    Args:
        model: checkpoint path (default: the shipped model) or a loaded checkpoint.
        preset: radar preset of the frames to enhance.
        threshold: decision threshold on the cell probability (default: the checkpoint's, chosen
            on its validation set).
        device: torch device.
    """

    def __init__(self, model: str | Path | GeneratorCheckpoint | None, preset: RadarPreset,
                 threshold: float | None = None, device: str = "cpu") -> None:
        from mmemp.baselines.angle import FftBeamformer

        ckpt = model if isinstance(model, GeneratorCheckpoint) else load_generator(model or DEFAULT_MODEL, device)
        grid = (int(preset.samples_per_chirp), int(preset.chirps_per_tx))
        if ckpt.grid != grid:
            raise MmempError(f"the model was trained on a {ckpt.grid[0]} x {ckpt.grid[1]} RD grid, these frames "
                             f"have {grid[0]} x {grid[1]}")
        self.checkpoint = ckpt
        self.features = FeatureSet.parse(ckpt.features)
        self.preset = preset
        self.device = torch.device(device)
        self.threshold = ckpt.threshold if threshold is None else float(threshold)
        if not 0.0 < self.threshold < 1.0:
            raise MmempError(f"threshold must lie in (0, 1), got {self.threshold}")
        # Measured per frame on one thread (CPU time, benchmarks/pipeline.py frames): the plain eval
        # network 26 ms; batch norm folded 25; + channels-last (oneDNN convolutions without layout
        # reorders) 17.7; + in-place activations 17.0. Not used: torch.jit.trace + freeze (15.1, but
        # deprecated in torch 2.13) and torch.compile (14.0 after 150 s of compilation per process).
        # What is left is the convolutions' arithmetic (~1.2 GFLOP a frame).
        self.net = ckpt.net.fused().to(self.device, memory_format=torch.channels_last)
        self.pairs = coherence_pairs(preset) if self.features.needs_cube else None
        self.beamformer = FftBeamformer(preset)

    def features_of(self, rdm_db: np.ndarray, rd_cube: np.ndarray | None) -> np.ndarray:
        """[F, R, D] network input of one frame (rdm_db [R, D] dBW, rd_cube [C, R, D])."""
        return frame_features(rdm_db, self.preset, self.features, rd_cube, self.pairs)

    @torch.inference_mode()
    def probability(self, features: np.ndarray) -> np.ndarray:
        """[R, D] float32 target probability of each cell from features [F, R, D] (or [B, F, R, D] -> [B, R, D])."""
        x = torch.from_numpy(np.ascontiguousarray(features, dtype=np.float32)).to(self.device)
        one = x.ndim == 3
        x = (x[None] if one else x).contiguous(memory_format=torch.channels_last)
        p = torch.sigmoid_(self.net(x)).cpu().numpy()
        return p[0] if one else p

    def cloud(self, rd_cube: np.ndarray, rdm_db: np.ndarray, probability: np.ndarray | None = None,
              threshold: float | None = None) -> PointCloud:
        """Unlabelled point cloud (radar frame) of one frame: cells with probability >= threshold.

        Args:
            rd_cube: [C, R, D] complex RD cube.
            rdm_db: [R, D] integrated power [dBW].
            probability: [R, D] precomputed probabilities (skips the network).
            threshold: decision threshold (default: the enhancer's).
        """
        from mmemp.baselines.angle import detections_to_pointcloud, estimate_noise_power

        if probability is None:
            probability = self.probability(self.features_of(rdm_db, rd_cube))
        mask = probability >= (self.threshold if threshold is None else threshold)
        power = 10.0 ** (np.asarray(rdm_db, dtype=np.float64) / 10.0)
        noise_w = estimate_noise_power(power, self.preset.n_virtual)
        return detections_to_pointcloud(rd_cube, mask, self.preset, noise_power=noise_w, beamformer=self.beamformer)

    def parameters(self, threshold: float | None = None) -> dict[str, Any]:
        """JSON-ready description (``points.json`` parameters)."""
        m = self.checkpoint.meta
        return {"model": m.get("source_path"), "mode": m.get("mode"), "labels": m.get("labels"),
                "train_stores": m.get("train_stores"), "val_stores": m.get("val_stores"),
                "features": self.features.value, "epoch": m.get("epoch"),
                "threshold": self.threshold if threshold is None else float(threshold),
                "threshold_source": "argument" if threshold is not None else "checkpoint (validation F1)",
                "angle": "FftBeamformer (zero-padded FFT, parabolic refinement, TDM Doppler compensation)",
                "snr_noise": "one noise power per frame, from the integrated map's median",
                "labels_of_points": "cell truth: is_multipath = multipath_fraction >= 0.5, "
                                    "object_id = dominant_object"}


def _open(data: str | Path, model: str | Path | None, threshold: float | None, device: str):
    from simtest.store import open_sequence

    reader = open_sequence(data)
    frames = reader.complete_frames()
    if not frames:
        raise MmempError(f"{data}: the store has no complete radar frame")
    path = Path(model) if model is not None else DEFAULT_MODEL
    ckpt = load_generator(path, device)
    ckpt.meta["source_path"] = str(path)
    return reader, frames, Enhancer(ckpt, reader.preset, threshold, device)


def enhance_sequence(data: str | Path, model: str | Path | None = None, out_dir: str | Path | None = None, *,
                     threshold: float | None = None, device: str = "cpu", progress: bool = True) -> PointsDirectory:
    """Point clouds of every complete radar frame of a store from a trained generator.

    Args:
        data: sequence store.
        model: generator checkpoint (default: the shipped model).
        out_dir: points directory (default ``DATA/points/generator``).
        threshold: decision threshold (default: the checkpoint's).
        device: torch device.
        progress: progress bar.

    Returns:
        The written points directory (points labelled from the cell truth, as the baselines').
    """
    from mmemp.pipeline.points import PointsWriter, progress_bar
    from mmemp.pipeline.truth import label_points, truth_noise_power_w

    reader, frames, enh = _open(data, model, threshold, device)
    noise_w = truth_noise_power_w(reader.preset)  # the noise class's reference (classes real / ghost / noise)
    out = Path(out_dir) if out_dir is not None else Path(data) / "points" / "generator"
    require_full_cube(reader, enh.features)
    writer = PointsWriter(out, "generator", enh.parameters(threshold), reader)
    partial = getattr(reader, "cube_mode", "full") != "full"  # a store that kept the cube at some cells only
    for i in progress_bar(frames, len(frames), "enhance", progress):
        cube, rdm = reader.rd_cube(i), reader.rdm_db(i)
        p = enh.probability(enh.features_of(rdm, cube))
        if partial:
            check_cube_cells(reader, i, p >= enh.threshold)
        cloud = enh.cloud(cube, rdm, probability=p)
        writer.add(i, label_points(cloud, reader.cells(i), noise_w), reader.time_s(i))
    return writer.close()


def parse_thresholds(spec: str) -> list[float]:
    """Probability thresholds from ``a:b:step`` (ends included) or ``t1,t2,...``; each in (0, 1)."""
    try:
        if ":" in spec:
            a, b, step = (float(v) for v in spec.split(":"))
            if step <= 0 or b < a:
                raise ValueError
            values = [round(a + k * step, 6) for k in range(int(np.floor((b - a) / step + 1e-9)) + 1)]
        else:
            values = [float(v) for v in spec.split(",")]
    except ValueError:
        raise MmempError(f"thresholds: expected A:B:STEP or T1,T2,... , got '{spec}'") from None
    if not values or len(values) > 200 or not all(0.0 < v < 1.0 for v in values):
        raise MmempError(f"thresholds must be 1 to 200 probabilities in (0, 1), got '{spec}'")
    return sorted(set(values))


def sweep_sequence(data: str | Path, model: str | Path | None, thresholds: Sequence[float],
                   out_dir: str | Path | None = None, *, delta_m: float = 1.0, truth_snr_db: float | None = None,
                   device: str = "cpu", progress: bool = True):
    """Decision-threshold sweep of a generator on a store, like ``mmemp baseline --sweep`` for CFAR.

    The network runs once per frame; each threshold gets a points directory ``generator_p<t>``
    under ``out_dir`` (default ``DATA/points/generator_sweep``) with its ``metrics.json``, and the
    sweep a ``sweep.json`` (``mmemp.pipeline.SweepResult``; its ``threshold_db`` field holds the
    probability threshold, and ``parameters`` say so).

    Returns:
        mmemp.pipeline.SweepResult.
    """
    from mmemp.pipeline import SequenceMetrics, SweepResult, save_evaluation
    from mmemp.pipeline.evaluate import check_delta, evaluate_frame, truth_threshold
    from mmemp.pipeline.points import PointsWriter, progress_bar
    from mmemp.pipeline.truth import label_points, truth_noise_power_w, visible_truth

    check_delta(delta_m)
    reader, frames, enh = _open(data, model, None, device)
    snr = truth_threshold(reader, truth_snr_db)
    # class labels (noise / ghost / real) from the truth floor, as CFAR's sweep labels them; the map's own
    # noise estimate stays inside the methods
    noise_w = truth_noise_power_w(reader.preset)
    out = Path(out_dir) if out_dir is not None else Path(data) / "points" / "generator_sweep"
    out.mkdir(parents=True, exist_ok=True)
    tags = [f"generator_p{t:g}" for t in thresholds]
    writers = [PointsWriter(out / tag, "generator", enh.parameters(t), reader) for t, tag in zip(thresholds, tags)]
    evals: list[list] = [[] for _ in thresholds]
    for i in progress_bar(frames, len(frames), "generator sweep", progress):
        cube, rdm, cells = reader.rd_cube(i), reader.rdm_db(i), reader.cells(i)
        prob = enh.probability(enh.features_of(rdm, cube))
        truth = visible_truth(reader, i, snr)["xyz_m"]
        t_s = reader.time_s(i)
        for k, t in enumerate(thresholds):
            cloud = label_points(enh.cloud(cube, rdm, prob, t), cells, noise_w)
            writers[k].add(i, cloud, t_s)
            evals[k].append(evaluate_frame(cloud, truth, index=i, time_s=t_s, delta_m=delta_m, cells=cells,
                                           noise_power_w=noise_w))
    rows = []
    for t, tag, w, ev in zip(thresholds, tags, writers, evals):
        pdir = w.close()
        m = SequenceMetrics.from_frames("generator", ev, delta_m, snr)
        save_evaluation(pdir.directory, m, ev)
        rows.append({"threshold_db": float(t), "probability_threshold": float(t), "pfa": None, "points_dir": tag,
                     **m.overall})
    params = {k: v for k, v in enh.parameters().items() if k != "threshold"}
    params["threshold_field"] = "threshold_db holds the probability threshold of the generator, not dB"
    sweep = SweepResult(method="generator", delta_m=float(delta_m), truth_snr_db=float(snr), rows=rows,
                        parameters=params)
    sweep.save(out)
    return sweep


# -- frame folders (recorded data in public layouts, mmemp.datasets) ------------------------------------


def enhance_path(data: str | Path, model: str | Path | None = None, out_dir: str | Path | None = None, *,
                 threshold: float | None = None, device: str = "cpu", progress: bool = True):
    """``mmemp enhance`` on any path: a store (:func:`enhance_sequence`) or a frame folder (:func:`enhance_folder`).

    Returns:
        (layout name, PointsDirectory for a store or the cells.json document for a folder).
    """
    from mmemp.datasets import Layout, detect_layout

    layout = detect_layout(data)
    if layout is Layout.STORE:
        return layout.value, enhance_sequence(data, model, out_dir, threshold=threshold, device=device,
                                              progress=progress)
    return layout.value, enhance_folder(data, model, out_dir, threshold=threshold, device=device, progress=progress)


def pick_model(model: str | Path | None, has_cube: bool) -> Path:
    """The checkpoint for frames with (``has_cube``) or without the per-channel RD cube."""
    if model is not None:
        return Path(model)
    return DEFAULT_MODEL if has_cube else RDM_MODEL


def enhance_folder(folder: str | Path, model: str | Path | None = None, out_dir: str | Path | None = None, *,
                   threshold: float | None = None, device: str = "cpu", progress: bool = True) -> dict[str, Any]:
    """Marked cells of every frame of a frame folder (mmEMP, cube-folder layouts; ``mmemp.datasets``).

    The model defaults to one that fits the folder: the shipped ``cube`` generator where the frames
    carry the per-channel cube, the RDM-only one where they hold the integrated map only (mmEMP's
    released frames). Its input is the map over the frame's median-based noise estimate, so the
    arbitrary dB reference of recorded maps drops out. Where the cube is there, the marked cells'
    angles are estimated too and each frame's point cloud (radar frame, unlabelled) is written to
    ``OUT/points/NNNNNN.npz``.

    Args:
        folder: frame folder.
        model: checkpoint (default: chosen as above).
        out_dir: cells directory (required: nothing is written beside recorded data unasked).
        threshold: decision threshold (default: the checkpoint's).

    Returns:
        The cells.json document (``mmemp.datasets.cells``).
    """
    from mmemp.datasets import open_folder
    from mmemp.datasets.cells import CellsWriter
    from mmemp.pipeline.points import progress_bar

    reader = open_folder(folder)
    frames = reader.frames()
    if not frames:
        raise MmempError(f"{folder}: no frames")
    if reader.preset is None:
        raise MmempError(f"{folder}: {reader.layout} maps come from a radar that is no testbed preset (grid, "
                         "waveform); the generators do not apply. Put the cubes in a cube folder with the preset "
                         "they fit (mmemp.datasets.cube_folder)")
    first = reader.frame(frames[0])
    has_cube = first.rd_cube is not None
    path = pick_model(model, has_cube)
    ckpt = load_generator(path, device)
    ckpt.meta["source_path"] = str(path)
    if FeatureSet.parse(ckpt.features).needs_cube and not has_cube:
        raise MmempError(f"{path}: the model needs the per-channel RD cube ('cube' features) and {folder} holds "
                         f"only integrated maps; use an RDM-only model (default: {RDM_MODEL.name})")
    grid = tuple(first.rdm_db.shape)
    if ckpt.grid != grid:
        raise MmempError(f"{path}: the model was trained on a {ckpt.grid[0]} x {ckpt.grid[1]} RD grid, the frames of "
                         f"{folder} are {grid[0]} x {grid[1]}")
    enh = Enhancer(ckpt, reader.preset, threshold, device)
    if out_dir is None:  # recorded data often sits on read-only or shared disks: never write beside it unasked
        raise MmempError(f"{folder}: a frame folder; name the cells directory to write (-o CELLS)")
    out = Path(out_dir)
    params = {**enh.parameters(threshold), "preset": reader.preset.name,
              "input": "integrated map over the frame's median-based noise estimate (mmemp.data.frame_features): "
                       "the map's dB reference drops out"}
    for k in ("labels_of_points",):
        params.pop(k, None)
    writer = CellsWriter(out, reader.layout, folder, "generator", params)
    for i in progress_bar(frames, len(frames), "enhance", progress):
        fr = first if i == frames[0] else reader.frame(i)
        if tuple(fr.rdm_db.shape) != grid:
            raise MmempError(f"{folder}: frame {fr.name} is {list(fr.rdm_db.shape)}, the first was {list(grid)}")
        prob = enh.probability(enh.features_of(fr.rdm_db, fr.rd_cube))
        mask = prob >= enh.threshold
        writer.add(i, fr.name, mask, prob)
        if fr.rd_cube is not None:
            cloud = enh.cloud(fr.rd_cube, fr.rdm_db, prob)
            (out / "points").mkdir(exist_ok=True)
            cloud.save(out / "points" / f"{i:06d}.npz")
    return writer.close()
