"""Array calibration of the uncalibrated cascade board against a corner reflector, scored by the side lobes.

Simulates (``simtest.pipeline.simulate_radar``, point targets of 1000 m^2 at the radar's height, no floor)
a corner reflector on ``awr2243_cascade_uncal`` and calibrates it (``mmemp.baselines.array_cal``), then a
static point target at another angle on that board and on ``awr2243_cascade`` (the ideal array). Prints
the corrections' error against the board's drawn errors (``simtest.radar.hardware.channel_gains``) and the
peak side lobe of FFT beamforming over the horizontal row (``row_sidelobe_db``) at the target's cell before
and after calibration and on the ideal array. The last line is
``sidelobe_db_before=A sidelobe_db_after=B ideal_db=C``.
Run: ``python benchmarks/array_cal.py [--reflector-m 6] [--target-m 12] [--target-az-deg 20]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from mmemp.baselines.array_cal import calibrate_store, row_sidelobe_db
from simtest.pipeline import simulate_radar
from simtest.radar.hardware import channel_gains
from simtest.radar.presets import load_preset
from simtest.scenario import load_scene
from simtest.store import open_sequence

SCENE = """[scene]
name = "{name}"
seed = 3

[frames]
count = {frames}
period_s = 0.1

[radar]
preset = "{preset}"
position_m = [0.0, 0.0, 1.0]

[solver]
max_depth = 1
rcs_samples = 2000

[[objects]]
name = "target"
shape = "point"
rcs_m2 = 1000.0
position_m = [{x}, {y}, 1.0]
"""


def store(root: Path, name: str, preset: str, range_m: float, az_deg: float, frames: int = 1) -> Path:
    a = math.radians(az_deg)
    scene = root / f"{name}.toml"
    scene.write_text(SCENE.format(name=name, preset=preset, frames=frames, x=range_m * math.cos(a),
                                  y=range_m * math.sin(a)))
    return simulate_radar(load_scene(scene), root / name, progress=False)


def cell_vector(data: Path, range_m: float) -> np.ndarray:
    """The static target's channel vector (the zero-Doppler cell of largest power within 2 bins of its range)."""
    r = open_sequence(data)
    cube = r.rd_cube(0)
    d0 = cube.shape[2] // 2
    p = (np.abs(cube[:, :, d0]) ** 2).sum(axis=0)
    rb = int(round(range_m / r.preset.range_resolution_m))
    return cube[:, rb - 2 + int(np.argmax(p[rb - 2:rb + 3])), d0].astype(np.complex128)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reflector-m", type=float, default=6.0, help="corner reflector's range at boresight [m]")
    ap.add_argument("--target-m", type=float, default=12.0, help="second target's range [m]")
    ap.add_argument("--target-az-deg", type=float, default=20.0, help="second target's azimuth [deg]")
    args = ap.parse_args(argv)
    uncal, ideal = load_preset("awr2243_cascade_uncal"), load_preset("awr2243_cascade")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        cal = calibrate_store(store(root, "cal", uncal.name, args.reflector_m, 0.0, frames=2), args.reflector_m)
        g = channel_gains(uncal.hardware.mismatch, uncal.n_tx, uncal.n_rx)
        err = cal.corrections / (g[0] / g)
        res = "none" if cal.residual_db is None else f"{cal.residual_db:.1f} dB"
        print(f"corrections vs drawn errors: gain {np.max(np.abs(20 * np.log10(np.abs(err)))):.3f} dB max, "
              f"phase {np.max(np.abs(np.degrees(np.angle(err)))):.2f} deg max; residual {res}")
        x_uncal = cell_vector(store(root, "uncal", uncal.name, args.target_m, args.target_az_deg), args.target_m)
        x_ideal = cell_vector(store(root, "ideal", ideal.name, args.target_m, args.target_az_deg), args.target_m)
        before = row_sidelobe_db(x_uncal, uncal)
        after = row_sidelobe_db(cal.corrections * x_uncal, uncal)
        ideal_db = row_sidelobe_db(x_ideal, ideal)
    print(f"target {args.target_m:g} m, {args.target_az_deg:g} deg: row side lobe {before:.2f} dB uncalibrated, "
          f"{after:.2f} dB calibrated, {ideal_db:.2f} dB ideal")
    print(f"sidelobe_db_before={before:.2f} sidelobe_db_after={after:.2f} ideal_db={ideal_db:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
