"""Where the project gate's tolerances come from: each figure's spread over scene seeds and its change
on another CPU, measured on the gate's own stores.

    python benchmarks/gate_tolerances.py [--seeds 3] [--out DIR] [--write]

For each gate case (``mmemp.regress.PROJECT_CASES``) the store is simulated with its own seed, with
``--seeds`` other seeds (the scene's seed + 1, + 2, ...: other rays, other noise, the same scene), and
once more with its own seed under another Dr.Jit vector width (``SIMTEST_LLVM_VECTOR_WIDTH=4``, in a
fresh process: the arithmetic another CPU does). The shipped methods run on each store with every
default (``mmemp.regress.project_figures``).

Per case, method and figure: ``seed_sd`` (sample standard deviation over the seeds, its own included),
``platform_diff`` (|change| under the other vector width, same seed) and the tolerance

    tolerance = max(seed_sd, 3 * platform_diff)

A change of a figure smaller than its spread over draws of the same scene's randomness says nothing
about the method; the platform term keeps a store that only another CPU made inside the tolerance
with a factor 3 to spare. The store's truth figures (visible truth points, paths per frame, multipath
share) get their platform change too. ``--write`` stores the result in ``ci/baselines/tolerances.json``,
which ``--update-project-baselines`` copies into each method's baseline. The last line is
``worst_platform_over_tolerance=R n_figures=N``: the largest platform change as a fraction of its
tolerance (below 1/3 by construction where the seed spread is not the larger term).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RULE = ("tolerance = max(seed_sd, 3 * platform_diff): seed_sd the figure's standard deviation over scene seeds, "
        "platform_diff its change under another Dr.Jit vector width (benchmarks/gate_tolerances.py)")


def _simulate(case: str, out: Path, seed: int | None, width: str | None) -> None:
    env = dict(os.environ)
    env.pop("SIMTEST_LLVM_VECTOR_WIDTH", None)
    if width:
        env["SIMTEST_LLVM_VECTOR_WIDTH"] = width
    code = ("import sys; from mmemp.regress import PROJECT_CASES, build_project_store; "
            f"build_project_store({str(out)!r}, PROJECT_CASES[{case!r}].scene, seed={seed!r})")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True)


def measure(n_seeds: int, work: Path) -> dict:
    from mmemp.regress import PROJECT_CASES, project_figures, store_figures
    from simtest.scenario import load_scene

    doc = {"format": "mmemp-gate-tolerances", "rule": RULE, "n_seeds": n_seeds + 1, "cases": {}, "stores": {}}
    for name, case in PROJECT_CASES.items():
        seed0 = load_scene(case.scene).seed
        runs = {}
        for label, seed, width in ([("own", None, None), ("width4", None, "4")]
                                   + [(f"seed{seed0 + k}", seed0 + k, None) for k in range(1, n_seeds + 1)]):
            store = work / name / label
            print(f"{name}: simulating {label}", flush=True)
            _simulate(name, store, seed, width)
            runs[label] = (project_figures(case, store), store_figures(store))
        seeded = [runs["own"]] + [v for k, v in runs.items() if k.startswith("seed")]
        per_method = {}
        for method in case.methods:
            rows = {}
            for fig, base in runs["own"][0][method].items():
                vals = [r[0][method].get(fig) for r in seeded]
                other = runs["width4"][0][method].get(fig)
                if base is None or other is None or any(v is None for v in vals):
                    continue
                sd = float(np.std(vals, ddof=1))
                diff = abs(float(other) - float(base))
                rows[fig] = {"seed_sd": sd, "platform_diff": diff, "tolerance": max(sd, 3 * diff),
                             "values_over_seeds": [float(v) for v in vals]}
            per_method[method] = rows
        doc["cases"][name] = per_method
        own, w4 = runs["own"][1], runs["width4"][1]
        doc["stores"][name] = {k: {"own": own[k], "width4": w4[k],
                                   "relative_change": abs(w4[k] - own[k]) / abs(own[k]) if own[k] else 0.0}
                               for k in own if isinstance(own[k], float)}
    return doc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="other scene seeds per case (default 3)")
    ap.add_argument("--out", help="work folder (default: a temporary one)")
    ap.add_argument("--write", action="store_true", help="write ci/baselines/tolerances.json")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="gate_tol_") as tmp:
        work = Path(args.out) if args.out else Path(tmp)
        doc = measure(args.seeds, work)
    worst, n = 0.0, 0
    for name, methods in doc["cases"].items():
        for method, rows in methods.items():
            for fig, r in rows.items():
                n += 1
                ratio = r["platform_diff"] / r["tolerance"] if r["tolerance"] > 0 else 0.0
                worst = max(worst, ratio)
                print(f"{name:<15} {method:<13} {fig:<32} seed_sd {r['seed_sd']:.4g}  platform {r['platform_diff']:.3g}"
                      f"  tolerance {r['tolerance']:.4g}")
    for name, figs in doc["stores"].items():
        for k, v in figs.items():
            print(f"{name:<15} store         {k:<32} own {v['own']:.6g}  width4 {v['width4']:.6g}  "
                  f"rel {v['relative_change']:.3g}")
    out = ROOT / "ci" / "baselines" / "tolerances.json"
    if args.write:
        out.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {out}")
    from _results import results_dir

    results_dir().mkdir(parents=True, exist_ok=True)
    (results_dir() / "gate_tolerances.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(f"worst_platform_over_tolerance={worst:.3f} n_figures={n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
