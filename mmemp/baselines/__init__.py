"""Classical radar baselines: CFAR detection and FFT angle estimation.

The names below load their module on first use (PEP 562), so that registering a command of this
package (``mmemp --help``) imports no numpy or scipy.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "AngleEstimates": "angle", "FftBeamformer": "angle", "detections_to_pointcloud": "angle",
    "estimate_noise_power": "angle",
    "HANN_BIN_CORRELATION": "cfar", "CfarKind": "cfar", "CfarResult": "cfar", "CfarWindow": "cfar",
    "false_alarm_probability": "cfar", "run_cfar": "cfar", "threshold_factor": "cfar",
    "window_bin_correlation": "cfar",
    "choose_fold": "dealias", "doppler_fold": "dealias", "fold_candidates": "dealias", "unfold_velocity": "dealias",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mmemp.baselines' has no attribute {name!r}")
    return getattr(importlib.import_module(f"mmemp.baselines.{module}"), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
