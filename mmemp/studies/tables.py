"""README's results table, one short row per report, every figure and verdict read from the report's JSON.

A row is (question, answer, link): the answer is the headline figure with its split and operating point
and the JSON's verdict on it, in one or two sentences; the long answer lives in the report the row links.
``scripts/results_table.py`` renders :func:`rows` between README's two marker lines. The figures come with
the shared formatters below (:func:`judged` for a judged claim, :func:`pm` for a seeds summary); a verdict
is only ever copied from the JSON (computed there by :mod:`mmemp.stats`), never stated here.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

__all__ = ["REPORTS", "judged", "pm", "rows"]

Row = tuple[str, str, str]
Load = Callable[[str], "dict | None"]


def pm(d: dict | None, key: str, scale: float = 100.0, unit: str = " %") -> str:
    """'mean ± std' of a seeds summary's ``key`` ({"mean", "std"}), scaled (fractions to percent by default)."""
    v = None if d is None else d.get(key)
    if v is None or v.get("mean") is None:
        return "-"
    return f"{scale * v['mean']:.1f}" + ("" if v.get("std") is None else f" ± {scale * v['std']:.1f}") + unit


def judged(c: dict | None, scale: float = 1.0, spec: str = ".2f", unit: str = "") -> str:
    """A judged claim as the JSON holds it: its name, effect with the two-level CI, the drives and the verdict."""
    if c is None:
        return "not judged"
    lo, hi = (scale * x for x in c["ci"])
    return (f"{c['claim']}: {format(scale * c['delta'], '+' + spec)}{unit} [{format(lo, spec)}, {format(hi, spec)}] "
            f"over {c['n_drives']} drives, {c['verdict']}")


def _claim(claims: list[dict], **match) -> dict | None:
    return next((c for c in claims if all(c.get(k) == v for k, v in match.items())), None)


def _link(folder: str) -> str:
    return f"[`reports/{folder}/`](reports/{folder}/README.md)"


def simulator_rows(load: Load) -> list[Row]:
    return [("Does the radar simulator get range, Doppler, power and multipath right?",
             "checked by the test suite on every run (`tests/test_radar_physics.py`, "
             "`tests/test_intraframe_motion.py`): point targets within a range and Doppler bin and at the radar "
             "equation's power, the cell truth equal to each path's RDM, intra-frame range migration and "
             "micro-Doppler as predicted (`docs/truth.md`)",
             _link("example"))]


def _median(seqs: dict, key: str) -> float:
    """Median over drives of the ATE RMSE of trajectory ``key``."""
    v = sorted(sec["ate"][key]["rmse_m"] for sec in seqs.values())
    return v[len(v) // 2] if len(v) % 2 else 0.5 * (v[len(v) // 2 - 1] + v[len(v) // 2])


def refine_rows(load: Load) -> list[Row]:
    s = load("reports/refine/summary.json")
    if s is None or "protocol" not in s:
        return []
    pr, pooled, claims = s["protocol"], s["pooled"], s.get("claims", [])
    seen, unseen = pooled.get("seen", {}).get("learned_position-free"), pooled.get("unseen", {}).get(
        "learned_position-free")
    ghosts = (f"test split, {len(pr['test'])} drives, thresholds fixed on validation: the learned rule removes "
              f"{pm(seen, 'recall')} of the ghosts at {pm(seen, 'real_lost')} real points lost "
              f"({pm(unseen, 'recall')} in unseen geometry); "
              + judged(_claim(claims, metric="ghost_recall"), 100, ".1f", " points"))
    seqs = s["sequences"]
    raw = next(k for k in next(iter(seqs.values()))["ate"] if k.startswith("raw"))
    odometry = (f"test split, {len(seqs)} drives, Kabsch-chain ATE median {_median(seqs, raw):.2f} m from raw "
                f"{raw.split()[1]} points, {_median(seqs, 'refined'):.2f} m from refined points; "
                + judged(_claim(claims, metric="ate_rmse_m"), 1, ".2f", " m"))
    return [("Does spatial stability remove multipath ghosts?", ghosts, _link("refine")),
            ("Does refinement help radar odometry (the paper: ATE 5.62 -> 2.19 m)?", odometry, _link("refine"))]


def localisation_rows(load: Load) -> list[Row]:
    s = load("reports/localisation/summary.json")
    if s is None or "summary" not in s:
        return []
    tab, pr = s["summary"]["table"], s["protocol"]
    c = _claim(s["summary"].get("claims", {}).get("flow", []), key="refined_vs_raw")
    verdict = "" if c is None else (f" (worse on {c['b_better_drives']} of {c['n_drives']} drives: {c['verdict']}, "
                                    f"Holm p {c['p_holm']:.2g})")
    return [("Do refined clouds localise better (odometry controls)?",
             f"test split, {len(pr['test'])} drives, {pr['points']} points, flow network, ATE median over drives: "
             f"raw {tab['raw']['flow']['ate_median_m']:.2f} m, refined {tab['refined']['flow']['ate_median_m']:.2f} m"
             f"{verdict}", _link("localisation"))]


def generator_rows(load: Load) -> list[Row]:
    c = load("reports/generator/comparison.json")
    if c is None or "frozen" not in c:
        return []
    fz = c["frozen"]
    return [("Does the generator beat CFAR?",
             f"test split, {len(fz['fixed_operating_point'])} drives, a generator trained on simulator truth labels, "
             f"{len(fz['seeds'])} seeds, each at its validation threshold, CFAR at its default: "
             + "; ".join(judged(x) for x in fz.get("claims", []) if x["metric"] == "rpcdl_pct"), _link("generator"))]


def label_density_rows(load: Load) -> list[Row]:
    d = load("reports/label_density/results.json")
    if d is None or d.get("study") != "label_density":
        return []
    levels = [lv["name"] for lv in d["levels"]]
    dens = " / ".join(f"{d['labels'][n]['fit']['labelled_per_frame']:.0f}" for n in levels)
    claims = [c for c in d.get("claims", []) if c["metric"] == "rpcdl_pct" and c["labels"] in levels]
    kinds = sorted({c["verdict"] for c in claims})
    return [("From what density of VI labels does camera supervision beat CFAR?",
             f"test split, {len(d['stores']['test'])} drives, VI labels at {dens} labelled points/frame, "
             f"{len(d['levels'][0]['seeds'])} seeds each at its validation threshold: RPCDL against CA-CFAR and "
             f"OS-CFAR on both truths, {len(claims)} drive-level claims: {'; '.join(kinds)}", _link("label_density"))]


def _ablation_row(a: dict, small: bool) -> str:
    tests = [t for t in a["tests"] if t["claim"].startswith("DVIR labels beat conventional labels")
             and t["metric"] == "rpcdl_pct" and not t["a"]["refinement"]]
    head = (f"**small recipe** (the first {a['frames']} frames of each drive, "
            f"{len(a['sequences']['train'])} training drives), " if small else "")
    return (head + f"test split ({', '.join(a['runs'])}), {len(a['seeds'])} seeds per label source, thresholds "
            "fixed on validation, RPCDL DVIR - conventional labels: "
            + "; ".join(f"{t['truth']} truth {t['delta']:+.1f} [{t['ci'][0]:+.1f}, {t['ci'][1]:+.1f}] over "
                        f"{t['n_drives']} drives, {t['verdict']}" for t in tests))


def ablation_rows(load: Load) -> list[Row]:
    q = "Do VI labels (DVIR) help the generator, and does refinement help (Table I)?"
    out = []
    for rel, folder in (("reports/ablation/ablation.json", "ablation"),
                        ("reports/ablation/small/ablation.json", "ablation/small")):
        a = load(rel)
        small = folder.endswith("small")
        if a is not None and a.get("study") == "ablation" and bool(a.get("small")) == small:
            out.append((q, _ablation_row(a, small), _link(folder)))
    return out


def paper_table1_rows(load: Load) -> list[Row]:
    """Table I on the paper's radar (reports/paper/table1/): DVIR against conventional labels and mmEMP against
    OS-CFAR, RPCDL under both truths, over the campaign's test drives."""
    a = load("reports/paper/table1/ablation.json")
    if a is None or a.get("study") != "ablation" or a.get("small"):
        return []
    cats = a.get("categories") or {}
    counts = ", ".join(f"{sum(1 for v in cats.values() if v == c)} {c}" for c in sorted(set(cats.values())))
    wanted = {(("dvir", False), ("conventional", False)), (("dvir", True), ("os-cfar", False))}
    pick = [t for t in a["tests"] if t["metric"] == "rpcdl_pct" and (
        (t["a"]["method"], t["a"]["refinement"]), (t["b"]["method"], t["b"]["refinement"])) in wanted]
    return [("Table I on the paper's radar (AWR2243 cascade): do DVIR labels help, and does mmEMP beat OS-CFAR?",
             f"{a.get('preset')}, test split {a.get('n_test_drives')} drives ({counts} geometry), "
             f"{len(a['seeds'])} seeds, thresholds fixed on validation, RPCDL "
             + "; ".join(f"{t['truth']} truth, {'mmEMP' if t['a']['refinement'] else t['a']['method']} - "
                         f"{t['b']['method']}: {t['delta']:+.1f} [{t['ci'][0]:+.1f}, {t['ci'][1]:+.1f}], "
                         f"{t['verdict']}" for t in pick), _link("paper/table1"))]


def dvir_rows(load: Load) -> list[Row]:
    d = load("reports/dvir/dvir.json")
    if d is None:
        return []
    src = d["tables"]["drift"]["sources"]
    return [("Can the paper's DVIR recover moving features?",
             f"urban_crossing (test), drifting VIO stand-in, median 3-D error on moving features: ground-plane variant "
             f"{src['ground-plane']['dyn_cam_median_m']:.2f} m, conventional "
             f"{src['conventional']['dyn_cam_median_m']:.1f} m; "
             + judged(_claim(d.get("claims", []), claim="ground-plane below conventional (drift poses)"), 1, ".2f",
                      " m"), _link("dvir"))]


def colmap_rows(load: Load) -> list[Row]:
    c = load("reports/colmap/summary.json")
    if c is None or "summary" not in c:
        return []
    src = c["summary"]["truth"]["sources"]
    t = _claim(c["summary"]["truth"].get("claims", []), claim="colmap static error below conventional's (truth poses)")
    return [("Is the testbed's conventional reconstruction a fair baseline (COLMAP)?",
             f"{len(c['stores'])} camera test drives, exact poses, nothing tuned: static points' median error COLMAP "
             f"{100 * src['colmap']['static_median_m']['mean']:.1f} cm, conventional triangulation "
             f"{100 * src['conventional']['static_median_m']['mean']:.1f} cm; " + judged(t, 100, ".1f", " cm"),
             _link("colmap"))]


def real_rows(load: Load) -> list[Row]:
    b, a = load("reports/real/before/compare_real.json"), load("reports/real/after/compare_real.json")
    e = load("reports/real/enhance/real_frames.json")
    out = []
    if a and b:
        ca, cb = a["comparison"], b["comparison"]
        out.append(("Does the simulated cascade radar look like the paper's real frames?",
                    f"real frames against a lab scene of our own: range profile within ±2 dB of the real one in "
                    f"{ca['range_profile_bins_within_2db']} bins with the hardware model "
                    f"({cb['range_profile_bins_within_2db']} without), floor interquartile range "
                    f"{ca['floor_iqr_diff_db']:+.2f} dB off ({cb['floor_iqr_diff_db']:+.2f} dB without)",
                    _link("real")))
    o = load("reports/real/openradar/compare/compare_real.json")
    if o:
        rs, rr, c = o["receiver"]["simulated"], o["receiver"]["real"], o["comparison"]
        out.append(("Does the single-chip preset look like a real TI capture (OpenRadar xWR1642)?",
                    f"{o['real']['frames']} raw frame against a room of our own, plain {o['simulated_preset']} "
                    f"preset: noise spread {rr['noise_iqr_db']:.2f} dB real, {rs['noise_iqr_db']:.2f} dB simulated "
                    f"({rs['noise_iqr_thermal_db']:.2f} dB thermal); range profile within ±2 dB in "
                    f"{c['range_profile_bins_within_2db']} of {o['real']['range_bins']} bins; the real receiver's "
                    f"IF roll-off {rr['if_rolloff_db']:+.1f} dB and TX-RX leakage {max(rr['coupling_db']):.0f} dB "
                    "over the floor are not in the preset", _link("real/openradar")))
    if e:
        fr = e["frames"]
        halves = e.get("threshold_baseline", {}).get("halves", [])

        def f1(det):
            return sum(r[det]["against_labels"]["f1"] for r in fr) / len(fr)

        out.append(("What does the sim-trained generator find on the real frames?",
                    f"{len(fr)} real frames: F1 {f1('generator'):.2f} against the released labels (CA-CFAR "
                    f"{f1('ca_cfar'):.2f})" + "".join(
                        f"; the median + {h['k_db']:g} dB threshold, k chosen on the other half, F1 "
                        f"{h['f1_scored']:.2f} on frames {h['scored_frames'][0]}-{h['scored_frames'][-1]}"
                        for h in halves[:1]), _link("real/enhance")))
    return out


def calibration_rows(load: Load) -> list[Row]:
    out = []
    r = load("reports/calibrate/recovery/calibration.json")
    if r is not None and "recovery" in r:
        rec = r["recovery"]
        sc = next(k for k in rec["hidden"] if k.endswith("scattering_coefficient"))
        cp = next(k for k in rec["hidden"] if k.endswith("coupling.level_dbm"))
        out.append(("Does the differentiable calibration recover hidden material and hardware parameters?",
                    f"street_canyon, a simulated target: hidden facade S = {rec['hidden'][sc]} fitted to "
                    f"{rec['fitted'][sc]:.3f} ({100 * rec['relative_error'][sc]:.0f} % off, one run), coupling "
                    f"{rec['hidden'][cp]:g} dBm to {rec['fitted'][cp]:.2f} dBm in {len(r['history'])} steps",
                    _link("calibrate")))
    fits = [f for f in (load(f"reports/calibrate/{n}/calibration.json") for n in ("lab", "lab_with_energy")) if f]
    if fits:
        out.append(("Can the simulator be fitted to the paper's real frames?",
                    "the real mmEMP frames against scenes/lab_cascade.toml, a lab scene of our own: "
                    + "; ".join(f"{', '.join(f['statistics'])} loss {f['loss_start']:.2f} -> {f['loss_fitted']:.2f} "
                                f"dB²" for f in fits), _link("calibrate")))
    return out


#: the row makers in the table's order
REPORTS: tuple[Callable[[Load], list[Row]], ...] = (
    simulator_rows, refine_rows, localisation_rows, generator_rows, label_density_rows, ablation_rows,
    paper_table1_rows, dvir_rows,
    colmap_rows, real_rows, calibration_rows)


def rows(root: str | Path) -> list[Row]:
    """Every report's rows, reading its JSON under ``root`` (the repository); a report without JSON has none."""
    root = Path(root)

    def load(rel: str) -> dict | None:
        p = root / rel
        return json.loads(p.read_text()) if p.exists() else None

    return [row for make in REPORTS for row in make(load)]
