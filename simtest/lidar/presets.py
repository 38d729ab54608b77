"""LiDAR presets, loaded from TOML (``simtest/lidar/presets/*.toml``).

A preset is a spinning multi-beam LiDAR: ``beams`` lasers at elevations spaced evenly from
``elevation_min_deg`` to ``elevation_max_deg``, fired together once per azimuth column, the head
turning ``rate_hz`` times a second in steps of ``azimuth_step_deg``. Range noise, the detection
(drop-out) model and its parameters: :mod:`simtest.lidar.model` and ``docs/lidar.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simtest.config import Table, preset_names, preset_path, read_toml

__all__ = ["MAX_RATE_HZ", "LidarPreset", "available_presets", "load_preset"]

PRESET_DIR = Path(__file__).with_name("presets")
MAX_RATE_HZ = 100.0
MAX_BEAMS = 256
MAX_RAYS_PER_SCAN = 10_000_000


@dataclass(frozen=True)
class LidarPreset:
    """A spinning LiDAR's geometry, noise and detection model; SI units, angles in degrees where named so."""

    name: str
    description: str
    rate_hz: float
    beams: int
    elevation_min_deg: float
    elevation_max_deg: float
    azimuth_step_deg: float
    min_range_m: float
    max_range_m: float
    range_noise_m: float
    beam_divergence_mrad: float
    pulse_length_m: float
    reference_reflectivity: float
    detection_width_db: float
    pose_steps: int

    @property
    def columns(self) -> int:
        """Azimuth columns of one turn."""
        return int(round(360.0 / self.azimuth_step_deg))

    @property
    def elevations_rad(self) -> np.ndarray:
        """[beams] beam elevations [rad], lowest first (the beam index, Velodyne's ``ring``)."""
        if self.beams == 1:
            return np.radians([0.5 * (self.elevation_min_deg + self.elevation_max_deg)])
        return np.radians(np.linspace(self.elevation_min_deg, self.elevation_max_deg, self.beams))

    @property
    def azimuths_rad(self) -> np.ndarray:
        """[columns] azimuth of each column [rad] in the LiDAR frame, in firing order: the turn starts behind
        (azimuth pi) and runs clockwise seen from above, as a Velodyne head spins."""
        a = math.pi - np.radians(self.azimuth_step_deg) * np.arange(self.columns)
        return np.arctan2(np.sin(a), np.cos(a))

    @property
    def scan_duration_s(self) -> float:
        return 1.0 / self.rate_hz

    def figures(self) -> dict[str, float]:
        """Derived figures for printing."""
        return {"rate_hz": self.rate_hz, "beams": self.beams, "columns": self.columns,
                "points_per_scan": self.beams * self.columns,
                "points_per_s": self.beams * self.columns * self.rate_hz,
                "vertical_step_deg": (self.elevation_max_deg - self.elevation_min_deg) / max(self.beams - 1, 1),
                "column_time_us": 1e6 / (self.columns * self.rate_hz)}


def available_presets() -> list[str]:
    return preset_names(PRESET_DIR)


def load_preset(name_or_path: str | Path) -> LidarPreset:
    """Load a LiDAR preset by name (``vlp16``, ``hdl32``) or from a TOML file path; ScenarioError on any mistake."""
    path = preset_path(name_or_path, PRESET_DIR, "LiDAR")
    top = Table(read_toml(path), path)
    lo = top.float("elevation_min_deg", min=-90.0, max=90.0, unit="deg")
    preset = LidarPreset(
        name=top.name("name"), description=top.str("description", ""),
        rate_hz=top.float("rate_hz", 10.0, positive=True, max=MAX_RATE_HZ, unit="Hz"),
        beams=top.int("beams", min=1, max=MAX_BEAMS),
        elevation_min_deg=lo,
        elevation_max_deg=top.float("elevation_max_deg", min=lo, max=90.0, unit="deg"),
        azimuth_step_deg=top.float("azimuth_step_deg", positive=True, max=90.0, unit="deg"),
        min_range_m=top.float("min_range_m", 0.0, min=0.0, max=1000.0, unit="m"),
        max_range_m=top.float("max_range_m", positive=True, max=10_000.0, unit="m"),
        range_noise_m=top.float("range_noise_m", min=0.0, max=10.0, unit="m"),
        beam_divergence_mrad=top.float("beam_divergence_mrad", 3.0, min=0.0, max=100.0, unit="mrad"),
        pulse_length_m=top.float("pulse_length_m", 1.5, positive=True, max=100.0, unit="m"),
        reference_reflectivity=top.float("reference_reflectivity", 0.8, positive=True, max=1.0),
        detection_width_db=top.float("detection_width_db", 1.0, positive=True, max=30.0, unit="dB"),
        pose_steps=top.int("pose_steps", 20, min=1, max=100_000),
    )
    if preset.min_range_m >= preset.max_range_m:
        top.fail(f"must be < max_range_m ({preset.max_range_m:g} m), got {preset.min_range_m:g} m", "min_range_m")
    if preset.beams * preset.columns > MAX_RAYS_PER_SCAN:
        top.fail(f"{preset.beams} beams x {preset.columns} columns are more than {MAX_RAYS_PER_SCAN} rays a scan; "
                 "raise azimuth_step_deg", "azimuth_step_deg")
    if preset.pose_steps > preset.columns:
        top.fail(f"must be <= the columns of a turn ({preset.columns})", "pose_steps")
    top.done()
    return preset
