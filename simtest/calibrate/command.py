"""``simtest calibrate``: target loading, the fit, and what it writes (JSON, TOML, PNG)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from simtest.calibrate.params import Kind, parse_params
from simtest.calibrate.stats import DEFAULT_STATISTICS, STATISTICS, StatSpec, as_lists, statistics
from simtest.errors import SimtestError, UsageError


def target_maps(target: str | Path) -> tuple[np.ndarray, str]:
    """[F, R, D] dB maps of a target: a sequence store (has manifest.json) or a folder of real frames."""
    from simtest.compare_real import load_real_rdms, load_store_rdms

    root = Path(target)
    if (root / "manifest.json").is_file():
        return load_store_rdms(root), "store"
    return load_real_rdms(root), "real"


def stat_spec(stats: str | None, reflectors: list[str], preset) -> StatSpec:
    names = tuple(s.strip() for s in stats.split(",") if s.strip()) if stats else DEFAULT_STATISTICS
    for n in names:
        if n not in STATISTICS:
            raise UsageError(f"--stats {n}: unknown statistic; use {', '.join(STATISTICS)}")
    bins = []
    for r in reflectors:
        try:
            r0, r1 = (float(x) for x in r.split(":"))
        except ValueError:
            raise UsageError(f"--reflector {r}: give a range window R0:R1 in metres, e.g. 8.5:9.5") from None
        res = preset.range_resolution_m
        b0, b1 = int(math.floor(r0 / res)), int(math.ceil(r1 / res))
        if not 0 <= b0 < b1 <= preset.samples_per_chirp:
            raise UsageError(f"--reflector {r}: must lie within 0 .. {preset.max_range_m:.1f} m with R0 < R1")
        bins.append((b0, b1))
    if bins and "reflectors" not in names:
        names = names + ("reflectors",)
    return StatSpec(names=names, reflector_bins=tuple(bins))


def target_statistics(maps_db: np.ndarray, spec: StatSpec) -> dict:
    return {k: np.asarray(v) for k, v in as_lists(statistics(maps_db, spec)).items()}


def run(args) -> int:
    from simtest.calibrate.fit import Calibrator, fit
    from simtest.scenario import load_scene

    scenario = load_scene(args.scene)
    pairs = parse_params(args.params)
    if args.iterations < 1:
        raise UsageError(f"--iterations must be >= 1, got {args.iterations}")
    if not args.lr > 0:
        raise UsageError(f"--lr must be > 0, got {args.lr}")
    if args.rays is not None and args.rays < 1000:
        raise UsageError(f"--rays must be >= 1000, got {args.rays}")
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o {out}: exists and is not a directory")
    maps, kind = target_maps(args.target)
    pre = scenario.radar.preset
    if maps.shape[1:] != (pre.samples_per_chirp, pre.chirps_per_tx):
        raise SimtestError(f"{args.target}: maps are {maps.shape[1]} x {maps.shape[2]} but preset '{pre.name}' makes "
                           f"{pre.samples_per_chirp} x {pre.chirps_per_tx}; calibrate with the target radar's preset")
    n = args.frames or min(len(maps), scenario.frames.count)
    if n < 1:
        raise UsageError(f"--frames must be >= 1, got {n}")
    spec = stat_spec(args.stats, args.reflector, pre)
    target = target_statistics(maps, spec)
    params = [p for p, _ in pairs]
    cal = Calibrator(scenario, params, target, spec, scenario.frames.times_s()[:n], rays=args.rays)
    start = cal.start_values(dict((p.name, v) for p, v in pairs))
    res = fit(cal, start, iterations=args.iterations, lr=args.lr, progress=not args.quiet)
    write_outputs(out, res, scenario, params, spec, {"scene": _rel(args.scene, out), "target": _rel(args.target, out),
                                                    "target_kind": kind, "target_frames": int(len(maps)),
                                                    "frames": n, "rays": cal.scene.rays})
    print(f"wrote {out / 'calibration.json'}, {out / 'fitted.toml'}, {out / 'calibration.png'}: "
          + ", ".join(f"{k}={v:.4g}" for k, v in res.fitted.items()) + f"  loss {res.history[0]['loss']:.4g} -> "
          f"{res.history[-1]['loss']:.4g}")
    return 0


def _rel(path, out: Path) -> str:
    """A path as written in the outputs: relative to the output folder (no machine-specific prefix)."""
    return os.path.relpath(Path(path).resolve(), out.resolve())


def write_outputs(out: Path, res, scenario, params, spec: StatSpec, meta: dict, extra: dict | None = None) -> None:
    """calibration.json, fitted.toml (the fragment), scene.toml + preset.toml (runnable), calibration.png."""
    out.mkdir(parents=True, exist_ok=True)
    doc = {**meta, "statistics": list(spec.names), "reflector_bins": [list(b) for b in spec.reflector_bins],
           "parameters": {p.name: {"kind": p.kind.value, "gradient": "dr.jit" if p.kind is Kind.MATERIAL else
                                   "central finite difference", "start": res.start[p.name],
                                   "fitted": res.fitted[p.name]} for p in params},
           "loss_start": res.history[0]["loss"], "loss_fitted": res.history[-1]["loss"],
           "seconds_per_iteration": res.seconds_per_iteration,
           "cpu_seconds_per_iteration": res.cpu_seconds_per_iteration, "history": res.history,
           "stats_target": {k: np.asarray(v).tolist() for k, v in res.target.items()},
           "stats_start": res.stats_start, "stats_fitted": res.stats_fitted, **(extra or {})}
    (out / "calibration.json").write_text(json.dumps(doc, indent=1) + "\n")
    write_toml(out, res.fitted, scenario, params)
    plot(out / "calibration.png", res, spec)


def write_toml(out: Path, fitted: dict, scenario, params) -> None:
    """``fitted.toml``: the fitted keys in the layout of the scene (``[[objects]]`` by name) and of the
    preset (under ``[preset]``); ``scene.toml`` and ``preset.toml``: the scene and preset with them merged."""
    import tomllib

    import tomli_w

    from simtest.calibrate.params import material_objects, with_hardware

    objects: dict[str, dict] = {}
    scales = {}
    for p in params:
        if p.kind is not Kind.MATERIAL:
            continue
        for o in material_objects(p, scenario):
            if p.prop == "scattering_coefficient":
                objects.setdefault(o.name, {"name": o.name})["scattering_coefficient"] = round(fitted[p.name], 6)
            else:   # no scene key holds these: recorded beside, for the JSON and the reader
                scales.setdefault(o.name, {})[p.prop] = round(fitted[p.name], 6)
    hw_names = {p.name: fitted[p.name] for p in params if p.kind is Kind.HARDWARE}
    frag: dict = {}
    if objects:
        frag["objects"] = list(objects.values())
    preset_doc = None
    if hw_names:
        pre = with_hardware(scenario.radar.preset, hw_names)
        from simtest.radar.presets import PRESET_DIR

        shipped = PRESET_DIR / f"{scenario.radar.preset.name}.toml"
        base = tomllib.loads(shipped.read_text()) if shipped.is_file() else None
        tables: dict = {}
        if "preset.noise_figure_db" in hw_names:
            tables.setdefault("power", {})["noise_figure_db"] = round(pre.noise_figure_db, 4)
        for name in hw_names:
            if name.startswith("hardware."):
                _, attr, _field = name.split(".")
                part = getattr(pre.hardware, attr)
                value = {k: (list(v) if isinstance(v, tuple) else v) for k, v in part.__dict__.items() if v is not None}
                if attr == "coupling":
                    value["levels_dbm"] = [round(x, 3) for x in value["levels_dbm"]]
                tables.setdefault("hardware", {})[attr] = value
        frag["preset"] = tables
        if base is not None:
            preset_doc = base
            preset_doc["name"] = f"{base['name']}_fitted"
            for k, v in tables.items():
                if k == "hardware":
                    preset_doc.setdefault("hardware", {}).update(v)
                else:
                    preset_doc.setdefault(k, {}).update(v)
    if scales:
        frag["calibration"] = {"material_scales": scales}
    head = ("# Fitted by `simtest calibrate`: [[objects]] entries merge into the scene's objects of the same\n"
            "# name, [preset] tables into the radar preset file; scene.toml and preset.toml here are merged.\n")
    (out / "fitted.toml").write_text(head + tomli_w.dumps(frag))
    scene_doc = tomllib.loads(Path(scenario.source).read_text())
    for o in scene_doc.get("objects", []):
        if o.get("name") in objects:
            o.update(objects[o["name"]])
        if "file" in o:
            o["file"] = os.path.relpath((Path(scenario.source).parent / o["file"]).resolve(), out.resolve())
    if preset_doc is not None:
        (out / "preset.toml").write_text(tomli_w.dumps(preset_doc))
        radar = scene_doc["sensors"]["radar"] if "radar" in scene_doc.get("sensors", {}) else scene_doc.setdefault(
            "radar", {})
        radar["preset"] = "preset.toml"
    (out / "scene.toml").write_text(tomli_w.dumps(scene_doc))


def plot(path: Path, res, spec: StatSpec) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [n for n in ("range_median", "range_energy", "floor_quantiles", "doppler_median", "reflectors")
              if n in spec.names]
    fig, ax = plt.subplots(1, 2 + len(panels), figsize=(4.2 * (2 + len(panels)), 3.8))
    it = [h["iteration"] for h in res.history]
    ax[0].semilogy(it, [max(h["loss"], 1e-12) for h in res.history], "k")
    ax[0].set(xlabel="iteration", ylabel="loss [dB^2]", title="loss")
    for name in res.names:
        v = np.array([h["values"][name] for h in res.history])
        ax[1].plot(it, v / max(abs(res.fitted[name]), 1e-30), label=f"{name} ({res.fitted[name]:.4g})")
    ax[1].set(xlabel="iteration", ylabel="value / |fitted value|", title="parameters")
    ax[1].legend(fontsize=6)
    for a, name in zip(ax[2:], panels):
        tgt, s0, s1 = (np.asarray(d[name]) for d in (res.target, res.stats_start, res.stats_fitted))
        x = np.arange(len(tgt))
        a.plot(x, tgt, "k", lw=1, label="target")
        a.plot(x, s0, "C0", lw=1, alpha=0.7, label="start")
        a.plot(x, s1, "C3", lw=1, label="fitted")
        a.set(title=name, xlabel={"range_median": "range bin", "range_energy": "range bin",
                                  "floor_quantiles": "5, 25, 75, 95 %, mean", "doppler_median": "Doppler bin",
                                  "reflectors": "window"}[name], ylabel="dB over floor")
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
