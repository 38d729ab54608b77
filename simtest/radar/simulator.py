"""``RadarSimulator(preset)(world, t) -> RadarFrame``: one radar frame with its truth."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from simtest.radar.hardware import apply_hardware
from simtest.radar.paths import RadarPaths
from simtest.radar.presets import RadarPreset
from simtest.radar.processing import integrate, range_doppler, to_db
from simtest.radar.synthesis import synthesize_adc, thermal_noise
from simtest.radar.threads import beside
from simtest.truth.radar import CellTruth, PathTruth, frame_truth


@dataclass(frozen=True)
class RadarFrame:
    """One simulated frame. Arrays follow :mod:`simtest.radar.processing` axis order."""

    time_s: float
    T_world_radar: np.ndarray   # [4, 4]
    rd_cube: np.ndarray         # [C, R, D] complex64
    rdm_db: np.ndarray          # [R, D] float32, integrated power [dBW]
    cells: CellTruth
    paths: PathTruth
    adc: np.ndarray | None = None  # [C, K, S] complex64, kept on request
    timings_s: dict[str, float] = field(default_factory=dict)


class RadarSimulator:
    """Turns traced paths into ADC samples, RD cubes, RDMs and truth for one preset."""

    def __init__(self, preset: RadarPreset, noise: bool = True, keep_adc: bool = False):
        self.preset = preset
        self.noise = noise
        self.keep_adc = keep_adc

    def from_paths(self, paths: RadarPaths, t_s: float, T_world_radar: np.ndarray,
                   rng: np.random.Generator, n_objects: int, timings: dict | None = None) -> RadarFrame:
        """The frame of traced ``paths``. The truth needs the paths only and the thermal noise only the
        generator, so with more than one thread (:func:`~simtest.radar.threads.synthesis_threads`) each is
        computed on a pool thread while this one synthesises and processes the cube (the noise is drawn
        before the hardware chain draws from ``rng``, as without threads); ``timings_s["truth"]`` is then
        the truth's own run time, which overlaps ``synthesis`` and ``fft``. The arrays are the same either way."""
        timings = dict(timings or {})

        def truth():
            t = time.perf_counter()
            out = frame_truth(paths, self.preset, n_objects, T_world_radar)
            return out, time.perf_counter() - t

        truth_result = beside(truth)
        t0 = time.perf_counter()
        # the thermal noise is the stream's first draw and needs no path: drawn beside the NUFFT
        noise = beside(lambda: thermal_noise(self.preset, rng)) if self.noise else None
        adc = synthesize_adc(paths, self.preset)
        if noise is not None:
            adc += noise()
        # coupling, LO phase noise, IF filters (which shape the front-end noise too), IQ, ADC
        adc = apply_hardware(adc, self.preset, rng)
        t1 = time.perf_counter()
        rd = range_doppler(adc)
        rdm = to_db(integrate(rd))
        t2 = time.perf_counter()
        (cells, ptruth), t_truth = truth_result()
        timings.update(synthesis=t1 - t0, fft=t2 - t1, truth=t_truth)
        return RadarFrame(time_s=t_s, T_world_radar=T_world_radar, rd_cube=rd, rdm_db=rdm, cells=cells,
                          paths=ptruth, adc=adc if self.keep_adc else None, timings_s=timings)

    def __call__(self, world, t_s: float, rng: np.random.Generator) -> RadarFrame:
        """Simulate the frame at ``t_s`` of ``world`` (a :class:`~simtest.world.radio_scene.RadioScene`)."""
        t0 = time.perf_counter()
        paths = world.paths_at(t_s)
        t_paths = time.perf_counter() - t0
        T = world.world.T_world_radar(t_s)
        return self.from_paths(paths, t_s, T, rng, len(world.world.objects), {"paths": t_paths})


def frame_rng(seed: int, frame_index: int) -> np.random.Generator:
    """The noise generator of one frame: independent of the order frames are made in."""
    return np.random.default_rng([seed, frame_index])
