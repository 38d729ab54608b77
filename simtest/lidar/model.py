"""The LiDAR's return model: which beams come back and with what range (pure numpy, no Mitsuba).

A beam that hits a surface at true range ``R`` [m], at incidence angle ``theta`` (between the
beam and the surface normal) on a surface of reflectivity ``rho`` (the visual albedo's channel
mean at the hit: the textures the camera renders stand in for the near-infrared reflectivity),
returns a power relative to the preset's reference target (reflectivity ``rho_ref`` facing the
sensor at ``max_range_m``) of

    q = (rho / rho_ref) * cos(theta) * (max_range_m / R)^2 * L / (L + dR),  dR = R * delta * tan(theta)

a Lambertian target filling the beam (``cos theta / R^2``) whose return is smeared in range by the
footprint of a beam of full divergence ``delta`` across an inclined surface (``dR``), against the
pulse length ``L``: at grazing incidence the return both weakens and spreads. It is detected with
probability

    p = 1 / (1 + exp(-10 log10(q) / w))         (w = detection_width_db)

so the reference target is seen half the time at ``max_range_m``, a reflective wall a few metres
away and facing the sensor is seen on every beam, and the ground far away, dark surfaces and
grazing beams drop out. Returns outside ``[min_range_m, max_range_m]`` are never reported. A
detected beam's range is ``R + N(0, range_noise_m^2)`` along the beam. Each beam draws one uniform
(detection) and one normal (range noise) number from the scan's generator, whether it hits or not,
so the draws of one beam never depend on another's.

Not modelled: mixed returns at depth edges (one ray along each beam's axis), multiple echoes,
retro-reflector blooming, rain and fog, the lasers of one column firing a few microseconds apart.
"""

from __future__ import annotations

import numpy as np

from simtest.lidar.presets import LidarPreset

__all__ = ["detection_probability", "relative_power_db"]


def relative_power_db(preset: LidarPreset, range_m: np.ndarray, cos_incidence: np.ndarray,
                      reflectivity: np.ndarray) -> np.ndarray:
    """Return power over the reference target's at max range [dB] (``10 log10 q``, module docstring)."""
    r = np.maximum(np.asarray(range_m, dtype=np.float64), 1e-6)
    c = np.clip(np.asarray(cos_incidence, dtype=np.float64), 1e-6, 1.0)
    rho = np.maximum(np.asarray(reflectivity, dtype=np.float64), 1e-12)
    tan = np.sqrt(1.0 - c * c) / c
    spread = r * preset.beam_divergence_mrad * 1e-3 * tan
    q = (rho / preset.reference_reflectivity) * c * (preset.max_range_m / r) ** 2 * (
        preset.pulse_length_m / (preset.pulse_length_m + spread))
    return 10.0 * np.log10(q)


def detection_probability(preset: LidarPreset, range_m: np.ndarray, cos_incidence: np.ndarray,
                          reflectivity: np.ndarray) -> np.ndarray:
    """Probability [N] that a beam's return is reported (module docstring); 0 outside the range gate."""
    m = relative_power_db(preset, range_m, cos_incidence, reflectivity)
    with np.errstate(over="ignore"):
        p = 1.0 / (1.0 + np.exp(-m / preset.detection_width_db))
    r = np.asarray(range_m, dtype=np.float64)
    return np.where((r >= preset.min_range_m) & (r <= preset.max_range_m), p, 0.0)
