"""Bounds on what a scene file may ask for, and the names it may not use.

A bound here is either physical (a scattering coefficient is a fraction of energy, so
<= 1) or the edge of what the simulator can do in a run on one machine (frames,
rays, depth); each is far above the shipped scenes and is named in the error message
that enforces it. Every number in a scene is also finite (NaN and inf are refused
everywhere, by :class:`simtest.config.Table`).
"""

from __future__ import annotations

import re

MAX_FRAMES = 100_000            # radar frames of one scene (about 3 h at 10 Hz)
MAX_PERIOD_S = 60.0             # time between two radar frames
MAX_DURATION_S = 3600.0         # simulated time of a scene or of its traffic
MAX_PATHS_S = 4 * 3600.0        # the waypoint paths of the ego and all actors together
MAX_COORD_M = 100_000.0         # |x|, |y|, |z| of a pose or waypoint (100 km around the origin)
MAX_SIZE_M = 10_000.0           # box/plane edge, cylinder radius or height
MAX_SPEED_MPS = 340.0           # the speed of sound: no road user, ego or object is faster
MAX_ANGLE_DEG = 360.0           # |roll|, |pitch|, |yaw| of a pose
MAX_RCS_M2 = 1e6                # a point target's radar cross-section
MAX_THICKNESS_M = 10.0          # a material slab
MAX_MESH_SCALE = 1e4
MAX_DEPTH = 20                  # solver bounces
MAX_SAMPLES = 100_000_000       # rays per frame (path solver) or per point target (RCS solver)
MIN_CELL_M = 1e-3               # diffuse scatterer cell (about a quarter wavelength at 77 GHz)
MAX_CELL_M = 100.0
MAX_OBJECTS = 10_000            # [[objects]] or [[actors]] entries
MAX_WAYPOINTS = 10_000
MAX_SEED = 2**63 - 1
MAX_CAMERA_PIXELS = 8192        # width or height
MAX_CAMERA_RATE_HZ = 1000.0
MAX_SPP = 4096
MAX_IMU_RATE_HZ = 10_000.0
MAX_IMU_SAMPLES = 10_000_000    # IMU samples of one scene (rate x duration)
MAX_TRAFFIC_VEHICLES = 200
MAX_LANES = 20
MAX_CUBE_KEEP_DB = 60.0        # [store] cube_keep_db: above, a frame keeps (almost) no cell of its cube

RESERVED_NAME_RE = re.compile(r"radar_(tx|rx)|obj\d+|vehicle_\d+")
"""Names the simulator gives its own devices and meshes (``simtest/world/radio_scene.py``:
transmitter ``radar_tx``, receiver ``radar_rx``, meshes ``obj<N>``; traffic vehicles are
``vehicle_<N>``); a scene object or actor of the same name would clash with them."""

POINT_OCCLUDER_M = 0.1
"""Edge of the cube that stands for a point target in the ray tracer (must equal
``simtest.world.meshes.POINT_TARGET_SIZE_M``; a test checks it)."""
