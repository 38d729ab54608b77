"""README's results table, made from the reports' JSON: ``python scripts/results_table.py [--check]``.

Every figure in the table is read from a report's JSON file (never typed), with the split and the
operating point it was measured at. The table sits in README.md between the two marker lines below;
``--check`` exits 1 when README.md differs from what the reports give (a test runs it).

Reports not yet rerun under the frozen protocol (docs/protocol.md) say so in their row. A verdict is
copied from the report's JSON (computed there by ``mmemp.stats``); this script never states one of its own
(``tests/test_readme_results.py`` checks it holds no verdict word outside ``mmemp.stats``' vocabulary).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mmemp.stats import HOLDS, verdict_kind  # noqa: E402  (the vocabulary, not a verdict of this script)

BEGIN = "<!-- results table: made by `python scripts/results_table.py` from the reports' JSON; do not edit -->"
END = "<!-- end of results table -->"


def _load(rel: str) -> dict | None:
    p = ROOT / rel
    return json.loads(p.read_text()) if p.exists() else None


def _pm(d: dict | None, key: str) -> str:
    """'mean ± std' in percent of a seeds summary's key."""
    v = None if d is None else d.get(key)
    return "-" if v is None else f"{100 * v['mean']:.1f} ± {100 * v['std']:.1f} %"


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _claim(claims: list[dict], name: str) -> dict | None:
    return next((c for c in claims if c["claim"] == name), None)


def _judged(c: dict | None, scale: float = 1.0, spec: str = ".2f", unit: str = "") -> str:
    """A judged claim as the JSON holds it: its effect with the two-level CI, the drives and the verdict."""
    if c is None:
        return "not judged"
    lo, hi = (scale * x for x in c["ci"])
    return (f"{format(scale * c['delta'], '+' + spec)}{unit} [{format(lo, spec)}, {format(hi, spec)}] over "
            f"{c['n_drives']} drives: {c['verdict']}")


def refine_rows() -> list[tuple[str, str, str]]:
    s = _load("reports/refine/summary.json")
    if s is None or "protocol" not in s:
        return []
    pr = s["protocol"]
    pooled = s["pooled"]
    alpha_key = next(k for k in pooled["all"] if k.startswith("expected_alpha"))
    seen, unseen = pooled.get("seen", {}), pooled.get("unseen", {})
    lp = "learned_position-free"
    la = "learned_all"
    ans = (f"test split, {len(pr['test'])} drives, thresholds fixed on validation, {len(pr['seeds'])} classifier "
           f"seeds: the learned rule removes {_pm(seen.get(lp), 'recall')} of the ghosts at "
           f"{_pm(seen.get(lp), 'real_lost')} real points lost on new drives through training streets, "
           f"{_pm(unseen.get(lp), 'recall')} at {_pm(unseen.get(lp), 'real_lost')} in unseen geometry "
           f"({', '.join(pr['unseen'])}); with absolute-position features {_pm(seen.get(la), 'recall')} / "
           f"{_pm(unseen.get(la), 'recall')}. The paper's 5th-percentile rule removes "
           f"{_pct(pooled['all']['published_adaptive_p5']['recall'])} (at "
           f"{_pct(pooled['all']['published_adaptive_p5']['real_lost'])} lost), the expected-count rule "
           f"{_pct(pooled['all'][alpha_key]['recall'])} (at {_pct(pooled['all'][alpha_key]['real_lost'])} lost)")
    lost = {n: sec["ghosts_flow_transforms"]["fixed"][lp]["real_lost"]["mean"] for n, sec in s["sequences"].items()}
    worst = max(lost, key=lost.get)
    ans += (f"; the learned rule's worst drive at its validation threshold is {worst}, "
            f"{100 * lost[worst]:.1f} % real points lost")
    claims = s.get("claims", [])
    for c in claims:
        if c["metric"] in ("ghost_recall", "real_lost"):
            ans += f"; {c['claim']}: {_judged(c, 100, '.1f', ' points')}"
    rows = [("Does spatial stability remove multipath ghosts?", ans, "[`reports/refine/`](reports/refine/README.md)")]
    seqs = s["sequences"]
    flow = sorted(v["ego_motion"]["flow"]["trans_cm_median"] for v in seqs.values())
    ate_keys = list(next(iter(seqs.values()))["ate"])
    raw = next(k for k in ate_keys if k.startswith("raw"))

    def med(key):
        v = sorted(sec["ate"][key]["rmse_m"] for sec in seqs.values())
        return v[len(v) // 2] if len(v) % 2 else 0.5 * (v[len(v) // 2 - 1] + v[len(v) // 2])

    better = sum(sec["ate"]["refined"]["rmse_m"] < sec["ate"][raw]["rmse_m"] for sec in seqs.values())
    rows.append(("Does refinement help radar odometry (the paper: ATE 5.62 -> 2.19 m)?",
                 f"test split: Kabsch-chain ATE median {med(raw):.2f} m from raw {raw.split()[1]} points, "
                 f"{med('refined'):.2f} m from refined points (better on {better} of {len(seqs)} drives), "
                 f"{med('truth cloud'):.2f} m from the truth cloud; frame alignment by the flow network "
                 f"{flow[0]:.1f}-{flow[-1]:.1f} cm per frame (median)"
                 + "".join(f"; {c['claim']}: {_judged(c, 1, '.2f', ' m' if c['metric'] == 'ate_rmse_m' else ' cm')}"
                           for c in claims
                           if c["metric"] in ("ate_rmse_m", "trans_cm_median")),
                 "[`reports/refine/`](reports/refine/README.md)"))
    return rows


def generator_rows() -> list[tuple[str, str, str]]:
    c = _load("reports/generator/comparison.json")
    if c is None or "frozen" not in c:
        return []
    fz = c["frozen"]
    fo = fz["fixed_operating_point"]

    def ms(v, unit=" %"):  # a {"mean", "std"} already in its unit
        return f"{v['mean']:.1f}" + ("" if v.get("std") is None else f" ± {v['std']:.1f}") + unit

    cells = []
    for store, m in fo.items():
        g, o = m["generator"], m["os-cfar"]
        tag = " (unseen geometry)" if store in fz.get("unseen", []) else ""
        cells.append(f"{store.rsplit('_s', 1)[0]}{tag}: RPCDL {ms(g['rpcdl_pct'])} vs OS-CFAR {ms(o['rpcdl_pct'])} "
                     f"at {g['clutter_per_frame']['mean']:.0f} vs {o['clutter_per_frame']['mean']:.0f} clutter "
                     f"points/frame")
    runs = fz["groups"]["generator"]
    at50 = []
    for store, st in c["stores"].items():
        r = [st[k]["at"]["50"]["rpcdl_pct"] for k in runs if st.get(k, {}).get("at", {}).get("50")]
        mv = [st[k]["at"]["50"]["moving_rpcdl_pct"] for k in runs if st.get(k, {}).get("at", {}).get("50")]
        o = st["os-cfar"]["at"].get("50")
        if r and o:
            at50.append(f"{store.rsplit('_s', 1)[0]} {sum(r) / len(r):.0f} % vs {o['rpcdl_pct']:.0f} % (moving objects "
                        f"{sum(mv) / len(mv):.0f} % vs {o['moving_rpcdl_pct']:.0f} %)")
    ans = (f"test split, a generator trained on simulator *truth* labels (which a deployment never has), "
           f"{len(fz['seeds'])} seeds, each at its validation threshold, CFAR at Pfa 1e-4: " + "; ".join(cells)
           + ". At matched clutter (50 points/frame, thresholds set on the test sequences: a curve comparison, "
           "not an operating point): RPCDL " + "; ".join(at50))
    ans += "".join(f"; {c['claim'].replace('_pct', '').replace('_m', '')}: {_judged(c)}" for c in fz.get("claims", []))
    uc = fo.get("urban_crossing_s11", {})
    if "mw1-s0" in uc:
        ans += (". The moving-object weight 8 was chosen earlier on test scenes; re-chosen on validation by cell F1 it "
                f"is 1 (one seed), which covers {uc['mw1-s0']['moving_rpcdl_pct']['mean']:.0f} % of the urban "
                f"crossing's moving-object points at its threshold against "
                f"{uc['generator']['moving_rpcdl_pct']['mean']:.0f} %")
    return [("Does the generator beat CFAR?", ans, "[`reports/generator/`](reports/generator/README.md)")]


def _verdicts(a: dict, claim_prefix: str, metric: str) -> str:
    """The JSON's verdicts on ``metric`` for the claims starting with ``claim_prefix``: one phrase when they all
    agree, else one per claim and truth."""
    ts = [t for t in a["tests"] if t["claim"].startswith(claim_prefix) and t["metric"] == metric]
    if not ts:
        return "-"
    kinds = {t["verdict"] for t in ts}
    if len(kinds) == 1:
        return f"{kinds.pop()} in all {len(ts)} claims (Holm p >= {min(t['p_holm'] for t in ts):.2g})"
    return "; ".join(f"{t['claim'].removeprefix(claim_prefix).strip(' ,') or 'unrefined'}, {t['truth']}: "
                     f"{t['verdict']} (Holm p {t['p_holm']:.2g})" for t in ts)


def ablation_study_row(a: dict, recipe: dict | None = None) -> str:
    """The answer from a Table I made by ``mmemp study reports/ablation/study.toml`` (both truths, seeds, verdicts)."""
    stores = list(a["runs"])
    store = stores[0]

    def rpcdl(method, refined, truth) -> dict:
        return next(r for r in a["rows"] if (r["store"], r["method"], r["refinement"], r["truth"])
                    == (store, method, refined, truth))["stats"]["rpcdl_pct"]

    def rp(method, refined, truth):
        r = rpcdl(method, refined, truth)
        return "-" if r["mean"] is None else f"{r['mean']:.1f}" + ("" if r["std"] is None else f" ± {r['std']:.1f}")

    parts = []
    for truth, label in (("camera", "camera-feature truth (the paper's protocol)"), ("radar", "exact radar truth")):
        parts.append(f"{label}: RPCDL with DVIR labels {rp('dvir', False, truth)} % (refined "
                     f"{rp('dvir', True, truth)}), conventional {rp('conventional', False, truth)} % "
                     f"({rp('conventional', True, truth)}), truth labels {rp('truth', False, truth)} % "
                     f"({rp('truth', True, truth)}), OS-CFAR {rp('os-cfar', False, truth)} %")
    if a.get("small"):
        epochs = ((recipe or {}).get("small", {}).get("train", {}) or {}).get("epochs")
        full = _load("reports/ablation/ablation.json")
        ran = full is not None and full.get("study") == "ablation" and not full.get("small")
        head = (f"**small recipe** (the first {a['frames']} frames of each drive, {len(a['sequences']['train'])} "
                f"training drives" + ("" if epochs is None else f", {epochs} epochs") + "; "
                + ("a check that the pipeline runs, not a result" if ran else "the full recipe has not been run")
                + "), ")
    else:
        head = ""
    dvir = [t for t in a["tests"] if t["claim"].startswith("DVIR labels beat conventional labels")
            and t["metric"] == "rpcdl_pct"]
    cam = next((t for t in dvir if t["truth"] == "camera" and not t["a"]["refinement"]), None)
    rad = next((t for t in dvir if t["truth"] == "radar" and not t["a"]["refinement"]), None)
    diff = "" if not (cam and rad) else (
        f" (DVIR - conventional {cam['delta']:+.1f} [{cam['ci'][0]:+.1f}, {cam['ci'][1]:+.1f}] camera, "
        f"{rad['delta']:+.1f} [{rad['ci'][0]:+.1f}, {rad['ci'][1]:+.1f}] radar; the superseded per-frame Wilcoxon "
        f"gave p {cam['frame_level_p']:.2g} / {rad['frame_level_p']:.2g})" if cam.get("frame_level_p") is not None
        and rad.get("frame_level_p") is not None else
        f" (DVIR - conventional {cam['delta']:+.1f} [{cam['ci'][0]:+.1f}, {cam['ci'][1]:+.1f}] camera, "
        f"{rad['delta']:+.1f} [{rad['ci'][0]:+.1f}, {rad['ci'][1]:+.1f}] radar)")
    n_d = {t["n_drives"] for t in a["tests"]}
    return (head + f"test split ({', '.join(stores)}; {'/'.join(map(str, sorted(n_d)))} drives), {len(a['seeds'])} "
            "seeds per label source, thresholds fixed on validation: " + "; ".join(parts) + ". DVIR > conventional "
            f"on RPCDL at the drive level (unrefined and refined, both truths): "
            f"{_verdicts(a, 'DVIR labels beat conventional labels', 'rpcdl_pct')}{diff}; refinement raising "
            f"RPCDL: {_verdicts(a, 'refinement improves', 'rpcdl_pct')} (it only removes points), lowering Chamfer: "
            f"{_verdicts(a, 'refinement improves', 'chamfer_m')}. The paper reports 74.39 / 78.64 (DVIR) "
            "against 59.07 / 68.68 (conventional)")


def ablation_rows() -> list[tuple[str, str, str]]:
    import tomllib

    q = "Do VI labels (DVIR) help the generator, and does refinement help (Table I)?"
    rows = []
    full = _load("reports/ablation/ablation.json")
    if full is not None and full.get("study") == "ablation" and not full.get("small"):
        rows.append((q, ablation_study_row(full), "[`reports/ablation/`](reports/ablation/README.md)"))
    small = _load("reports/ablation/small/ablation.json")
    if small is not None and small.get("study") == "ablation":
        recipe_path = ROOT / "reports/ablation/study.toml"
        recipe = tomllib.loads(recipe_path.read_text()) if recipe_path.exists() else None
        rows.append((q, ablation_study_row(small, recipe),
                     "[`reports/ablation/small/`](reports/ablation/small/README.md)"))
    return rows


def label_density_rows() -> list[tuple[str, str, str]]:
    d = _load("reports/label_density/results.json")
    if d is None or d.get("study") != "label_density":
        return []
    levels = [lv["name"] for lv in d["levels"]]
    dens = {n: d["labels"][n]["fit"]["labelled_per_frame"] for n in levels}

    claims = d.get("claims", [])

    def shown(ref, truth):
        """Per level the JSON's verdict on RPCDL against ``ref``, and the sparsest level whose verdict holds."""
        cs = {c["labels"]: c for c in claims if (c["reference"], c["truth"], c["metric"]) == (ref, truth, "rpcdl_pct")}
        kinds = {cs[n]["verdict"] for n in levels if n in cs}
        first = next((n for n in levels if n in cs and verdict_kind(cs[n]["verdict"]) == HOLDS), None)
        text = (f"{kinds.pop()} at every density" if len(kinds) == 1 else
                ", ".join(f"{dens[n]:.0f}: {cs[n]['verdict']}" for n in levels if n in cs))
        return text + ("" if first is None else f", lowest density holding {dens[first]:.0f}")

    cells = []
    for store, t in d["test"].items():
        m = t["methods"]

        def v(method, truth, m=m):
            x = m[method][truth]["rpcdl_pct"]
            return f"{x['mean']:.1f}" if isinstance(x, dict) else f"{x:.1f}"

        per_truth = [f"{truth} truth: RPCDL {' / '.join(v(n, truth) for n in levels)} % (truth labels "
                     f"{v('truth', truth)}, CA-CFAR {v('ca-cfar', truth)}, OS-CFAR {v('os-cfar', truth)})"
                     for truth in ("camera", "radar")]
        tag = " (unseen geometry)" if t.get("unseen") else ""
        cells.append(f"{store.rsplit('-f', 1)[0]}{tag}: " + "; ".join(per_truth))
    verdicts = "; ".join(f"{truth} truth against {name}: {shown(ref, truth)}" for truth in ("camera", "radar")
                         for ref, name in (("ca-cfar", "CA-CFAR"), ("os-cfar", "OS-CFAR")))
    n_frames = {s["frames"] for s in d["stores"]["test"]}
    ans = (f"test split, {len(d['stores']['test'])} drives ({'/'.join(str(n) for n in sorted(n_frames))} frames each), "
           f"VI labels at {len(levels)} tracker densities ({' / '.join(f'{dens[n]:.0f}' for n in levels)} labelled "
           f"points/frame; the paper's clouds carry 100-230), {len(d['levels'][0]['seeds'])} seeds each, every "
           "generator at its validation threshold against its own labels, CFAR at Pfa 1e-4: " + ". ".join(cells)
           + f". Drive-level verdicts on RPCDL (Holm over the report's {len(claims)} claims): {verdicts}")
    return [("From what density of VI labels does camera supervision beat CFAR?", ans,
             "[`reports/label_density/`](reports/label_density/README.md)")]


def localisation_rows() -> list[tuple[str, str, str]]:
    s = _load("reports/localisation/summary.json")
    if s is None or "summary" not in s:
        return []
    tab, pr = s["summary"]["table"], s["protocol"]

    def ate(variant, est="flow"):
        x = tab.get(variant, {}).get(est)
        return "-" if x is None else f"{x['ate_median_m']:.2f}"

    claims = {c["key"]: c for c in s["summary"].get("claims", {}).get("flow", [])}

    def worse(variant, est="flow"):
        c = claims.get(f"{variant}_vs_raw")
        return "" if c is None else (f" (worse on {c['b_better_drives']} of {c['n_drives']} drives; {c['verdict']}, "
                                     f"Holm p {c['p_holm']:.2g})")

    ans = (f"test split, {len(pr['test'])} drives, {pr['points']} points, ATE median over drives, flow network / "
           f"Doppler-only chain: raw {ate('raw')} / {ate('raw', 'doppler')} m, refined {ate('refined')}"
           f"{worse('refined')} / {ate('refined', 'doppler')} m; removing only the true ghosts {ate('oracle_ghosts')}"
           f"{worse('oracle_ghosts')}, as many random points {ate('random_matched')}, as many real points "
           f"{ate('real_removed_matched')}; the truth cloud {ate('truth')} / {ate('truth', 'doppler')} m (outside "
           "the flow network's training distribution); ICP on these sparse clouds "
           f"{ate('raw', 'icp')} m")
    return [("Do refined clouds localise better (odometry controls)?", ans,
             "[`reports/localisation/`](reports/localisation/README.md)")]


def colmap_rows() -> list[tuple[str, str, str]]:
    c = _load("reports/colmap/summary.json")
    if c is None or "summary" not in c:
        return []

    def cm(pose, src, key="static_median_m"):
        x = c["summary"][pose]["sources"][src][key]["mean"]
        return "-" if x is None else f"{100 * x:.1f}"

    def moving(pose, src):
        return c["summary"][pose]["sources"][src]["moving_points_per_frame"]["mean"]

    t = _claim(c["summary"]["truth"].get("claims", []), "colmap static error below conventional's (truth poses)")
    ans = (f"{len(c['stores'])} camera test drives ({', '.join(c['stores'])}), {c['frames']} frames, poses given and "
           "fixed, nothing tuned: static points' median error with exact poses COLMAP (pycolmap) "
           f"{cm('truth', 'colmap')} cm against {cm('truth', 'conventional')} cm for the testbed's own conventional "
           f"triangulation ({cm('truth', 'conventional_noiseless')} cm without its added track noise; COLMAP - "
           f"conventional {_judged(t, 100, '.1f', ' cm')}); with the drifting VIO stand-in "
           f"{cm('drift', 'colmap')} against {cm('drift', 'conventional')} cm ({len(c['seeds'])} drift seeds). "
           f"Moving objects: COLMAP places {moving('truth', 'colmap'):.0f} points per frame on them, the testbed's "
           f"triangulation is {c['summary']['truth']['sources']['conventional']['dyn_median_m']['mean']:.1f} m off (it "
           f"takes them as static), DVIR (ground plane) "
           f"{cm('drift', 'dvir', 'dyn_median_m')} cm with drift")
    return [("Is the testbed's conventional reconstruction a fair baseline (COLMAP)?", ans,
             "[`reports/colmap/`](reports/colmap/README.md)")]


def calibration_rows() -> list[tuple[str, str, str]]:
    rows = []
    r = _load("reports/calibrate/recovery/calibration.json")
    if r is not None and "recovery" in r:
        rec = r["recovery"]
        sc = next(k for k in rec["hidden"] if k.endswith("scattering_coefficient"))
        cp = next(k for k in rec["hidden"] if k.endswith("coupling.level_dbm"))
        g = rec.get("gradient_check")
        ans = (f"street_canyon, a simulated target ({r['frames']} frame, {r['rays'] / 1e6:g}e6 rays) with hidden "
               f"facade S = {rec['hidden'][sc]} and coupling {rec['hidden'][cp]:g} dBm, fit from ({rec['start'][sc]}, "
               f"{rec['start'][cp]:g} dBm): {rec['fitted'][sc]:.3f} ({100 * rec['relative_error'][sc]:.0f} % off; one "
               f"run, no repeat) and {rec['fitted'][cp]:.2f} dBm in "
               f"{len(r['history'])} simulated steps, loss {r['loss_start']:.1f} -> {r['loss_fitted']:.2f} dB²; "
               f"{r['seconds_per_iteration']:.1f} s per step (goal 5 s)")
        if g:
            ans += (f"; Dr.Jit gradient against a central difference at the start point "
                    f"{100 * g['relative_error']:.1f} % apart (goal 5 %)")
        rows.append(("Does the differentiable calibration recover hidden material and hardware parameters?", ans,
                     "[`reports/calibrate/`](reports/calibrate/README.md)"))
    fits = [(n, _load(f"reports/calibrate/{n}/calibration.json")) for n in ("lab", "lab_with_energy")]
    fits = [(n, f) for n, f in fits if f is not None]
    if fits:
        cells = []
        for _n, f in fits:
            cells.append(f"statistics {', '.join(f['statistics'])}: loss {f['loss_start']:.2f} -> "
                         f"{f['loss_fitted']:.2f} dB² over {len(f['parameters'])} parameters in {len(f['history'])} "
                         f"steps")
        f0 = fits[0][1]
        ans = (f"the {f0['target_frames']} real mmEMP frames against scenes/lab_cascade.toml from the hand-fitted "
               f"awr2243_cascade preset ({f0['frames']} simulated frame of {f0['rays'] / 1e3:.0f} k rays a step): "
               + "; ".join(cells) + ". A fit of summary statistics of a lab scene of our own, not of the paper's room")
        rows.append(("Can the simulator be fitted to the paper's real frames?", ans,
                     "[`reports/calibrate/`](reports/calibrate/README.md)"))
    return rows


def dvir_rows() -> list[tuple[str, str, str]]:
    d = _load("reports/dvir/dvir.json")
    if d is None:
        return []
    src = d["tables"]["drift"]["sources"]
    ans = (f"urban_crossing (a test sequence; no learned part, nothing tuned on it), exact instance masks and a "
           f"drifting VIO stand-in (docs/stand-ins.md): the paper's two-frame formulation is degenerate (scale "
           f"free; median 3-D error {src['paper-literal']['dyn_cam_median_m']:.1f} m as printed), the ground-plane "
           f"variant reaches {src['ground-plane']['dyn_cam_median_m']:.2f} m, conventional triangulation "
           f"{src['conventional']['dyn_cam_median_m']:.1f} m on the moving features; ground plane - conventional "
           f"{_judged(_claim(d.get('claims', []), 'ground-plane below conventional (drift poses)'), 1, '.2f', ' m')}")
    return [("Can the paper's DVIR recover moving features?", ans, "[`reports/dvir/`](reports/dvir/README.md)")]


def real_rows() -> list[tuple[str, str, str]]:
    b, a = _load("reports/real/before/compare_real.json"), _load("reports/real/after/compare_real.json")
    e = _load("reports/real/enhance/real_frames.json")
    rows = []
    if a and b:
        cb, ca = b["comparison"], a["comparison"]
        rows.append(("Does the simulated cascade radar look like the paper's real frames?",
                     f"12 real frames against a lab scene of our own (4 frames): range-bin median profile within ±2 dB "
                     f"of the real one in {ca['range_profile_bins_within_2db']} of 256 bins with the hardware model "
                     f"({cb['range_profile_bins_within_2db']} without; worst {ca['range_profile_max_abs_diff_db']:.1f} "
                     f"dB at bin {ca['range_profile_worst_bin']}; goal: all within 2 dB); floor "
                     f"interquartile range {ca['floor_iqr_diff_db']:+.2f} dB from the real one "
                     f"({cb['floor_iqr_diff_db']:+.2f} dB without; goal ±0.5 dB)"
                     + (f"; floor-region Doppler profile within ±2 dB in {ca['doppler_profile_bins_within_2db']} of 64 "
                        f"bins, peak at bin {ca['doppler_peak_bin_sim']:+d} simulated against "
                        f"{ca['doppler_peak_bin_real']:+d} real (axis mirrored: {ca['doppler_axis_mirrored']}; with "
                        f"the simulated axis flipped {ca['doppler_mirrored_bins_within_2db']} bins within 2 dB and a "
                        f"{ca['doppler_mirrored_peak_offset_bins']:+d}-bin peak offset)"
                        if "doppler_peak_bin_real" in ca else ""),
                     "[`reports/real/`](reports/real/README.md)"))
    if e:
        fr = e["frames"]

        def mean(det, key):
            return sum(r[det][key] for r in fr) / len(fr)

        def f1(det):
            return sum(r[det]["against_labels"]["f1"] for r in fr) / len(fr)

        rows.append(("What does the sim-trained generator find on the real frames?",
                     f"{mean('generator', 'n_cells'):.0f} cells per frame (CA-CFAR {mean('ca_cfar', 'n_cells'):.0f}); "
                     f"F1 {f1('generator'):.2f} against the released labels (CA-CFAR {f1('ca_cfar'):.2f}), which are "
                     f"only a > 100 dB threshold of the map; {100 * mean('generator', 'near_range_share'):.0f} % of "
                     "its cells lie in the first 8 range bins, the coupling band a simulator without coupling never "
                     "showed it" + "".join(
                         f"; on frames {h['scored_frames'][0]}-{h['scored_frames'][-1]} the median + {h['k_db']:g} dB "
                         f"threshold (k chosen on the other half) scores F1 {h['f1_scored']:.2f}, the generator "
                         f"{h['generator_f1_scored']:.2f}, CA-CFAR {h['ca_cfar_f1_scored']:.2f}"
                         for h in e.get("threshold_baseline", {}).get("halves", [])),
                     "[`reports/real/enhance/`](reports/real/enhance/README.md)"))
    return rows


def table() -> str:
    rows = [("Does the radar simulator get range, Doppler, power and multipath right?",
             "checked by the test suite on every run: point targets come back within a range and Doppler bin and "
             "at the radar equation's power (`tests/test_radar_physics.py`, `tests/test_sim_edge_cases.py`), the "
             "cell truth equals the RDM of each path alone; a 30 m/s target migrates by the predicted range bins "
             "within a frame, a yawing car's Doppler spread is omega x extent / lambda and a walker's micro-Doppler "
             "reaches its feet's speed (`tests/test_intraframe_motion.py`). With the default ray-sampled diffuse "
             "model the coherent per-cell RDM depends on the ray count (speckle) while the per-cell energy "
             "converges; the opt-in fixed-scatterer model (`[solver] diffuse_model = \"scatterers\"`) makes the "
             "coherent RDM converge too (`benchmarks/solver_convergence.py`, `docs/truth.md`; motion: "
             "`docs/motion.md`)",
             "[`reports/example/`](reports/example/README.md)")]
    rows += (refine_rows() + localisation_rows() + generator_rows() + label_density_rows() + ablation_rows()
             + dvir_rows() + colmap_rows() + real_rows() + calibration_rows())
    lines = [BEGIN, "", "| question | answer, with its split and operating point | report |", "|---|---|---|"]
    lines += [f"| {q} | {a} | {r} |" for q, a, r in rows]
    return "\n".join(lines + ["", END])


def main(argv: list[str]) -> int:
    readme = ROOT / "README.md"
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        print(f"error: {readme}: no results-table markers; put the two marker lines where the table goes",
              file=sys.stderr)
        return 2
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = head + table() + tail
    if "--check" in argv:
        if new != text:
            print("README.md's results table differs from the reports; run `python scripts/results_table.py`",
                  file=sys.stderr)
            return 1
        return 0
    readme.write_text(new)
    print(f"wrote the results table of {readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
