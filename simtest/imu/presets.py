"""IMU noise presets, loaded from TOML (``simtest/imu/presets/*.toml``).

Each sensor (gyro, accelerometer) has, per axis, independent:

* white noise of density N (gyro rad/s/sqrt(Hz), accel m/s^2/sqrt(Hz)); its integral is
  the angle / velocity random walk, std N sqrt(T) after T seconds;
* a bias that starts at N(0, sigma0^2) (gyro rad/s, accel m/s^2) and does a random
  walk of density K (gyro rad/s^2/sqrt(Hz), accel m/s^3/sqrt(Hz)), std K sqrt(T).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from simtest.config import Table, preset_names, preset_path, read_toml

__all__ = ["ImuPreset", "available_presets", "load_preset"]

PRESET_DIR = Path(__file__).with_name("presets")
MAX_RATE_HZ = 10_000.0


@dataclass(frozen=True)
class ImuPreset:
    """An IMU's noise model and default output rate; SI units, per axis."""

    name: str
    description: str
    rate_hz: float
    gyro_noise_density_rad_s_rthz: float
    gyro_bias_rw_rad_s2_rthz: float
    gyro_bias_sigma_rad_s: float
    accel_noise_density_m_s2_rthz: float
    accel_bias_rw_m_s3_rthz: float
    accel_bias_sigma_m_s2: float

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    def figures(self) -> dict[str, float]:
        """Datasheet-style figures (display units) for printing."""
        deg = 180.0 / math.pi
        g = 9.80665
        return {
            "rate_hz": self.rate_hz,
            "gyro_noise_mdps_rthz": self.gyro_noise_density_rad_s_rthz * deg * 1e3,
            "gyro_arw_deg_rt_h": self.gyro_noise_density_rad_s_rthz * deg * 60.0,
            "gyro_bias_sigma_dps": self.gyro_bias_sigma_rad_s * deg,
            "gyro_white_sigma_dps": self.gyro_noise_density_rad_s_rthz * deg * math.sqrt(self.rate_hz),
            "accel_noise_ug_rthz": self.accel_noise_density_m_s2_rthz / g * 1e6,
            "accel_vrw_m_s_rt_h": self.accel_noise_density_m_s2_rthz * 60.0,
            "accel_bias_sigma_mg": self.accel_bias_sigma_m_s2 / g * 1e3,
            "accel_white_sigma_mg": self.accel_noise_density_m_s2_rthz / g * 1e3 * math.sqrt(self.rate_hz),
        }


def available_presets() -> list[str]:
    return preset_names(PRESET_DIR)


def load_preset(name_or_path: str | Path) -> ImuPreset:
    """Load an IMU preset by name (``consumer``, ``industrial``) or from a TOML file path."""
    path = preset_path(name_or_path, PRESET_DIR, "IMU")
    top = Table(read_toml(path), path)
    gyro = top.table("gyro", required=True)
    accel = top.table("accel", required=True)
    preset = ImuPreset(
        name=top.name("name"), description=top.str("description", ""),
        rate_hz=top.float("rate_hz", 200.0, positive=True, max=MAX_RATE_HZ, unit="Hz"),
        # bounds far above any real IMU, low enough that the noise stays a noise model
        gyro_noise_density_rad_s_rthz=gyro.float("noise_density_rad_s_rthz", min=0.0, max=1.0),
        gyro_bias_rw_rad_s2_rthz=gyro.float("bias_rw_rad_s2_rthz", min=0.0, max=1.0),
        gyro_bias_sigma_rad_s=gyro.float("bias_sigma_rad_s", min=0.0, max=10.0),
        accel_noise_density_m_s2_rthz=accel.float("noise_density_m_s2_rthz", min=0.0, max=10.0),
        accel_bias_rw_m_s3_rthz=accel.float("bias_rw_m_s3_rthz", min=0.0, max=10.0),
        accel_bias_sigma_m_s2=accel.float("bias_sigma_m_s2", min=0.0, max=100.0),
    )
    for t in (top, gyro, accel):
        t.done()
    return preset
