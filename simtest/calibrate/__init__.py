"""Calibration of a scene's materials and its radar's hardware to measured or simulated frames.

``simtest calibrate SCENE --target TARGET -o OUT`` (docs/calibration.md). Heavy modules (Dr.Jit,
Sionna, torch) load inside the functions, so importing this package is cheap.
"""

from __future__ import annotations


def calibrate_command(args) -> int:
    """The ``simtest calibrate`` command (argparse namespace from simtest/cli.py)."""
    from simtest.calibrate.command import run

    return run(args)
