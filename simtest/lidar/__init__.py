"""Simulated spinning LiDAR: presets (TOML), the return model, Mitsuba ray-cast scans.

``LidarSimulator(world, load_preset("vlp16"), T_ego_lidar, seed).scan(index, t_s)`` gives a
:class:`LidarScan` with exact per-point object ids. Importing this package does not load Mitsuba
or Dr.Jit; the simulator loads them when it is constructed. Design and figures: ``docs/lidar.md``.
"""

from simtest.lidar.model import detection_probability, relative_power_db
from simtest.lidar.presets import LidarPreset, available_presets, load_preset
from simtest.lidar.simulator import POINT_FIELDS, POINT_TRUTH_FIELDS, LidarGrid, LidarScan, LidarSimulator, scan_rng

__all__ = ["POINT_FIELDS", "POINT_TRUTH_FIELDS", "LidarGrid", "LidarPreset", "LidarScan", "LidarSimulator",
           "available_presets", "detection_probability", "load_preset", "relative_power_db", "scan_rng"]
