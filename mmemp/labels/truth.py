"""The ``truth`` label matrix: RDM cells that hold a real (single-bounce) return.

Definition
----------
A cell ``(r, d)`` of the integrated range-Doppler map is a *real-object cell* when

    energy_real_w[r, d] >= TRUTH_MARGIN_DB above the noise floor, and
    energy_real_w[r, d] >  energy_multipath_w[r, d]

with the energies of :class:`simtest.truth.radar.CellTruth` (noise-free, each path's window
response summed incoherently) and the noise floor the expected thermal-noise power of one cell of
the channel-integrated map, ``n_virtual * noise_cell_power_w(noise_power_w, R, D)`` (the scale of
the cell energies; on the default preset -146.8 dBW, which the simulated maps reproduce to 0.1 dB).
The same noise floor is the reference of the evaluation's *noise* class
(:func:`mmemp.pipeline.truth.truth_noise_power_w`: a detection whose cell holds less path energy).

``TRUTH_MARGIN_DB = 3`` dB: a cell whose single-bounce energy is at least twice the noise power.
For the 12-channel default preset an ideal detector at Pfa 1e-4 finds a lone point at 1.7 dB
per-channel SNR with probability 0.5 (:func:`mmemp.pipeline.truth.visible_snr_db`); 3 dB puts
the label just above that point, so labelled cells are ones a radar can see, and the window's
side-lobe skirts far below the noise are not labelled. The dominance test keeps cells whose
energy is mostly multipath (ghosts) out of the label, whatever their power.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from simtest.radar.presets import RadarPreset
    from simtest.truth.radar import CellTruth

#: single-bounce energy above the noise floor for a cell to be labelled real [dB]
TRUTH_MARGIN_DB = 3.0


def noise_floor_w(preset: RadarPreset) -> float:
    """Expected noise power of one cell of the channel-integrated RDM [W] (scale of the cell truth)."""
    from simtest.radar.processing import noise_cell_power_w

    return float(preset.n_virtual * noise_cell_power_w(preset.noise_power_w, preset.samples_per_chirp,
                                                       preset.chirps_per_tx))


def truth_label(cells: CellTruth, preset: RadarPreset, margin_db: float = TRUTH_MARGIN_DB) -> np.ndarray:
    """[R, D] bool: cells whose single-bounce energy exceeds the noise floor by ``margin_db`` and dominates.

    Args:
        cells: the cell truth of one radar frame, maps [R, D] (range x Doppler).
        preset: the radar preset of the sequence (noise floor).
        margin_db: margin above the noise floor [dB]; default :data:`TRUTH_MARGIN_DB`.
    """
    real = np.asarray(cells.energy_real_w, dtype=np.float64)
    mp = np.asarray(cells.energy_multipath_w, dtype=np.float64)
    return (real >= noise_floor_w(preset) * 10.0 ** (margin_db / 10.0)) & (real > mp)


def truth_label_matrix(reader, index: int, margin_db: float = TRUTH_MARGIN_DB):
    """:class:`~mmemp.labels.matrix.LabelMatrix` of source ``truth`` for radar frame ``index`` of a store.

    ``label`` is :func:`truth_label` of the frame's cell truth; the points are the radar-visible
    truth cloud (first-interaction points of single-bounce paths, radar frame) whose cell is
    labelled, with their radial velocities and object ids.
    """
    from mmemp.labels.matrix import LabelMatrix, points_to_cells

    label = truth_label(reader.cells(index), reader.preset, margin_db)
    cloud = reader.truth_cloud(index, frame="radar")
    p = np.asarray(cloud["xyz_radar_m"], np.float32).reshape(-1, 3)
    v = np.asarray(cloud["radial_velocity_mps"], np.float32)
    rb, db = points_to_cells(p, v, reader.preset)
    keep = rb >= 0
    keep[keep] = label[rb[keep], db[keep]]
    return LabelMatrix(source="truth", index=int(index), time_s=float(reader.time_s(index)), label=label,
                       points_radar_m=p[keep], radial_velocity_mps=v[keep],
                       object_id=np.asarray(cloud["object_id"], np.int32)[keep], range_bin=rb[keep],
                       doppler_bin=db[keep])
