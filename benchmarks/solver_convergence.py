"""How many rays per frame does the path solver need? Doubling test on a scene, per diffuse model.

For samples_per_src N, 2N, 4N, ... it simulates one frame without thermal noise, once per
``[solver] diffuse_model`` ("rays": merged ray hits, "scatterers": fixed surface scatterers,
``simtest/radar/diffuse.py``), and compares consecutive sample counts over the cells whose
energy is above the noise floor + 6 dB:
  * `coherent`: the simulated integrated RDM (coherent sum of all paths per channel),
  * `energy`:   the truth cell energy (each path's energy, summed incoherently).
It prints the median and 90th percentile |delta dB| of each, and the median |delta dB| of
each model's energy from the "rays" energy at the largest N (`vs_rays`). The last two lines
are the summary of the last doubling, "rays" first:
    diffuse_model=rays coherent_median_db=A coherent_p90_db=B energy_median_db=C
    coherent_median_db=A coherent_p90_db=B energy_median_db=C   (scatterers)
Usage:
    python benchmarks/solver_convergence.py [scene.toml] [N0] [steps] [scatterer_cell_m]
(defaults: street_canyon, N0 = 1e6, 2 steps: 1e6 -> 2e6).
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np

from simtest.radar.processing import integrate, noise_cell_power_w, range_doppler
from simtest.radar.synthesis import synthesize_adc
from simtest.scenario import load_scene
from simtest.scenario.loader import DiffuseModel
from simtest.truth.radar import cell_energy
from simtest.world.radio_scene import RadioScene


def _db(x: np.ndarray, noise: float) -> np.ndarray:
    return 10 * np.log10(x + noise)


def main() -> None:
    scene = sys.argv[1] if len(sys.argv) > 1 else "scenes/street_canyon.toml"
    n0 = int(float(sys.argv[2])) if len(sys.argv) > 2 else 1_000_000
    steps = int(sys.argv[3]) if len(sys.argv) > 3 else 2
    sc = load_scene(scene)
    if len(sys.argv) > 4:
        sc = replace(sc, solver=replace(sc.solver, scatterer_cell_m=float(sys.argv[4])))
    p = sc.radar.preset
    world = RadioScene(sc)
    noise = p.n_virtual * noise_cell_power_w(p.noise_power_w, p.samples_per_chirp, p.chirps_per_tx)
    runs: dict[DiffuseModel, list] = {m: [] for m in DiffuseModel}
    print(f"{'model':>10} {'samples':>9} {'paths':>7} {'solve_s':>7} {'cells':>6} {'coh_med_dB':>10} "
          f"{'coh_p90_dB':>10} {'en_med_dB':>9} {'en_p90_dB':>9}")
    summary = {}
    for k in range(steps):
        n = n0 * 2**k
        for model in DiffuseModel:
            world.scenario = replace(sc, solver=replace(sc.solver, diffuse_model=model))
            t0 = time.perf_counter()
            paths = world.paths_at(0.0, samples_per_src=n)
            dt = time.perf_counter() - t0
            coh = integrate(range_doppler(synthesize_adc(paths, p)))
            en = cell_energy(paths, p)
            row = f"{model.value:>10} {n:>9} {len(paths):>7} {dt:>7.2f}"
            if runs[model]:
                prev_coh, prev_en = runs[model][-1]
                mask = (en > 4 * noise) & (prev_en > 4 * noise)
                dc = np.abs(_db(coh[mask], noise) - _db(prev_coh[mask], noise))
                de = np.abs(_db(en[mask], noise) - _db(prev_en[mask], noise))
                summary[model] = (np.median(dc), np.percentile(dc, 90), np.median(de))
                row += (f" {int(mask.sum()):>6} {np.median(dc):>10.2f} {np.percentile(dc, 90):>10.2f} "
                        f"{np.median(de):>9.2f} {np.percentile(de, 90):>9.2f}")
            print(row, flush=True)
            runs[model].append((coh, en))
    ref = runs[DiffuseModel.RAYS][-1][1]
    for model in DiffuseModel:
        en = runs[model][-1][1]
        mask = (en > 4 * noise) & (ref > 4 * noise)
        dv = np.abs(_db(en[mask], noise) - _db(ref[mask], noise))
        print(f"{model.value}: energy at {n0 * 2**(steps - 1)} rays vs rays model: median {np.median(dv):.2f} dB, "
              f"p90 {np.percentile(dv, 90):.2f} dB over {int(mask.sum())} cells")
    for model in (DiffuseModel.RAYS, DiffuseModel.SCATTERERS):
        if model in summary:
            a, b, c = summary[model]
            tag = "" if model is DiffuseModel.SCATTERERS else f"diffuse_model={model.value} "
            print(f"{tag}coherent_median_db={a:.2f} coherent_p90_db={b:.2f} energy_median_db={c:.2f}")


if __name__ == "__main__":
    main()
