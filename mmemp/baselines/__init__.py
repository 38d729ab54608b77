"""Classical radar baselines: CFAR detection and FFT angle estimation."""

from mmemp.baselines.angle import (
    AngleEstimates,
    FftBeamformer,
    detections_to_pointcloud,
    estimate_noise_power,
)
from mmemp.baselines.cfar import (
    HANN_BIN_CORRELATION,
    CfarKind,
    CfarResult,
    CfarWindow,
    false_alarm_probability,
    run_cfar,
    threshold_factor,
    window_bin_correlation,
)
from mmemp.baselines.dealias import (
    choose_fold,
    doppler_fold,
    fold_candidates,
    unfold_velocity,
)

__all__ = [
    "HANN_BIN_CORRELATION",
    "AngleEstimates",
    "CfarKind",
    "CfarResult",
    "CfarWindow",
    "FftBeamformer",
    "choose_fold",
    "detections_to_pointcloud",
    "doppler_fold",
    "estimate_noise_power",
    "false_alarm_probability",
    "fold_candidates",
    "run_cfar",
    "threshold_factor",
    "unfold_velocity",
    "window_bin_correlation",
]
