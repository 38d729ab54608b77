"""How far another build moves a store's fingerprint figures, against their tolerances.

    python benchmarks/fingerprint_spread.py [--width 4] [--stores A B] [--out DIR]

Simulates each of the gate's stores (``ci/scene.toml``, ``ci/cascade.toml``) twice, in fresh
processes: with the host's Dr.Jit vector width and with ``SIMTEST_LLVM_VECTOR_WIDTH=--width`` (the
arithmetic of another CPU), or takes two given stores. Prints, per fingerprint figure (:mod:`simtest.fingerprint`), the
largest change over the frames, its tolerance and their ratio; the tolerances in
``simtest.fingerprint`` were set at about 10 times these changes. Last line:
``digest_differs=B worst_ratio=R worst_figure=NAME``; a ratio of 1 or more means the fingerprint
would call the two builds two sequences. Writes ``benchmarks/results/fingerprint_spread.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def spread(a: Path, b: Path) -> dict:
    from mmemp.regress import truth_digest
    from simtest.fingerprint import FIGURES, TOLERANCES, _close, fingerprint

    fa, fb = fingerprint(a), fingerprint(b)
    rows = {}
    for name, (kind, tol_name) in FIGURES.items():
        worst_change, worst_ratio = 0.0, 0.0
        for x, y in zip(fa["per_frame"], fb["per_frame"], strict=True):
            if kind == "counts":
                keys = set(x[name]) | set(y[name])
                change = max((abs(x[name].get(k, 0) - y[name].get(k, 0)) for k in keys), default=0)
            else:
                change = abs(float(y[name]) - float(x[name]))
            _, allowed = _close(kind, tol_name, x[name], y[name], TOLERANCES, scale=abs(x["path_mean_range_m"]))
            worst_change = max(worst_change, change)
            worst_ratio = max(worst_ratio, change / allowed if allowed else 0.0)
        rows[name] = {"max_change": worst_change, "max_ratio_to_tolerance": worst_ratio, "tolerance": tol_name}
    return {"digest_a": truth_digest(a), "digest_b": truth_digest(b), "figures": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--width", default="4", choices=("4", "8", "16"), help="the other build's vector width")
    ap.add_argument("--stores", nargs=2, metavar=("A", "B"), help="compare two stores instead of simulating")
    ap.add_argument("--out", help="work folder (default: a temporary one)")
    args = ap.parse_args()
    from gate_tolerances import _simulate as simulate  # the same fresh-process simulation

    from mmemp.regress import PROJECT_CASES

    docs = {}
    with tempfile.TemporaryDirectory(prefix="fp_spread_") as tmp:
        if args.stores:
            docs["given"] = spread(*(Path(s) for s in args.stores))
        else:
            work = Path(args.out) if args.out else Path(tmp)
            for case in PROJECT_CASES:
                a, b = work / case / "host", work / case / f"width{args.width}"
                simulate(case, a, None, None)
                simulate(case, b, None, args.width)
                docs[case] = spread(a, b)
    worst = ("", "", 0.0)
    for case, doc in docs.items():
        for name, r in doc["figures"].items():
            print(f"{case:<15} {name:<32} max change {r['max_change']:.3g}  "
                  f"ratio to tolerance {r['max_ratio_to_tolerance']:.3f}")
            if r["max_ratio_to_tolerance"] >= worst[2]:
                worst = (case, name, r["max_ratio_to_tolerance"])
    from _results import results_dir

    results_dir().mkdir(parents=True, exist_ok=True)
    (results_dir() / "fingerprint_spread.json").write_text(json.dumps(docs, indent=1) + "\n")
    differs = all(d["digest_a"] != d["digest_b"] for d in docs.values())
    print(f"digest_differs={differs} worst_ratio={worst[2]:.3f} worst_figure={worst[0]}/{worst[1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
