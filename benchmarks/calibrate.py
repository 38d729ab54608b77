"""Recovery of hidden parameters by `simtest calibrate`'s fit, on street_canyon.

A target store is simulated with hidden parameters -- scattering coefficient 0.35 on both
facades (`objects.facade_*.scattering_coefficient`) and a TX->RX coupling tap of -20 dBm
(`hardware.coupling.level_dbm`, one tap at 1.2 ns with 0.2 rad of slow-time jitter, added to the
`default` preset) -- and the fit starts from (0.1, -40 dBm) with its own noise seed and its own
ray seed. It writes the fit's JSON, TOML and figure, checks the facade gradient against a central
difference of the loss (rays traced again) at the start point, and ends with
    iter_s=X max_rel_err=Y
(X: wall seconds per iteration -- on a shared machine it grows with the load, so the JSON has
the CPU seconds too; Y: the largest |fitted - hidden| / |hidden| over the parameters, the
coupling in dBm). Goals X <= 5, Y <= 0.10 (coupling within 1 dB).
Usage:
    python benchmarks/calibrate.py [--frames N] [--iterations N] [--rays N] [-o OUT | --write-report]
(defaults: 1 frame, 50 iterations, the scene's rays, OUT a scratch folder under /tmp; --write-report
writes the committed report's folder, reports/calibrate/recovery, and nothing else touches tracked files).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import replace
from pathlib import Path

from simtest.calibrate.command import target_maps, target_statistics, write_outputs
from simtest.calibrate.fit import Calibrator, fit, gradient_check
from simtest.calibrate.params import parse_params
from simtest.calibrate.stats import StatSpec
from simtest.pipeline import simulate_radar
from simtest.radar.hardware import Coupling, Hardware
from simtest.scenario import load_scene

FACADES = "objects.facade_*.scattering_coefficient"
COUPLING = "hardware.coupling.level_dbm"
HIDDEN = {FACADES: 0.35, COUPLING: -20.0}
START = {FACADES: 0.1, COUPLING: -40.0}


def scenario_with(base, s_facade: float, coupling_dbm: float):
    """street_canyon with both facades' S and a one-tap coupling on the default preset."""
    objs = tuple(replace(o, scattering_coefficient=s_facade) if o.name.startswith("facade_") else o
                 for o in base.objects)
    hw = Hardware(coupling=Coupling(delays_s=(1.2e-9,), levels_dbm=(coupling_dbm,), jitter_rad=0.2))
    radar = replace(base.radar, preset=replace(base.radar.preset, hardware=hw))
    return replace(base, objects=objs, radar=radar)


def recovery(frames: int = 1, iterations: int = 50, rays: int | None = None, out: Path | None = None,
             check: bool = True, progress: bool = True, scene: Path | None = None) -> dict:
    """Simulate the target with the hidden parameters, fit from the start ones; ``scene``: a scene with
    objects named ``facade_*`` (default street_canyon)."""
    base = load_scene(scene or Path(__file__).resolve().parents[1] / "scenes" / "street_canyon.toml")
    hidden = scenario_with(base, HIDDEN[FACADES], HIDDEN[COUPLING])
    with tempfile.TemporaryDirectory() as tmp:
        simulate_radar(hidden, Path(tmp) / "target", n_frames=frames, progress=progress)
        maps, _ = target_maps(Path(tmp) / "target")
    spec = StatSpec()
    target = target_statistics(maps, spec)
    params = [p for p, _ in parse_params(f"{FACADES},{COUPLING}")]
    start_scene = scenario_with(base, START[FACADES], START[COUPLING])
    cal = Calibrator(start_scene, params, target, spec, base.frames.times_s()[:frames], rays=rays)
    grad_check = gradient_check(cal, dict(START), FACADES, 0.002) if check else None
    res = fit(cal, dict(START), iterations=iterations, progress=progress)
    err = {k: abs(res.fitted[k] - v) / abs(v) for k, v in HIDDEN.items()}
    summary = {"hidden": HIDDEN, "start": START, "fitted": res.fitted, "relative_error": err,
               "coupling_error_db": abs(res.fitted[COUPLING] - HIDDEN[COUPLING]),
               "max_rel_err": max(err.values()), "iter_s": res.seconds_per_iteration,
               "iter_cpu_s": res.cpu_seconds_per_iteration,
               "iterations": iterations, "frames": frames, "rays": cal.scene.rays, "gradient_check": grad_check}
    if out is not None:
        write_outputs(Path(out), res, start_scene, params, spec,
                      {"scene": "scenes/street_canyon.toml (hidden parameters: benchmarks/calibrate.py)",
                       "target": "simulated store", "target_kind": "store", "target_frames": frames,
                       "frames": frames, "rays": cal.scene.rays}, extra={"recovery": summary})
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1)
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--rays", type=int)
    out = ap.add_mutually_exclusive_group()
    out.add_argument("-o", "--output", help="output folder (default: a new scratch folder under /tmp)")
    out.add_argument("--write-report", action="store_true",
                     help="write reports/calibrate/recovery (the committed report's figures)")
    a = ap.parse_args()
    if a.write_report:
        target = Path(__file__).resolve().parents[1] / "reports" / "calibrate" / "recovery"
    else:
        import tempfile

        target = Path(a.output) if a.output else Path(tempfile.mkdtemp(prefix="calibrate_recovery_"))
    print(f"writing {target}")
    s = recovery(a.frames, a.iterations, a.rays, target)
    print(json.dumps({k: s[k] for k in ("hidden", "fitted", "relative_error", "coupling_error_db", "iter_cpu_s",
                                        "gradient_check")}, indent=1))
    print(f"iter_s={s['iter_s']:.2f} max_rel_err={s['max_rel_err']:.4f}")


if __name__ == "__main__":
    main()
