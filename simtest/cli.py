"""``simtest``: the simulator's command line. Heavy modules load inside the commands."""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path


def _cmd_radar_info(args) -> int:
    from simtest.radar.presets import hardware_lines, load_preset

    p = load_preset(args.preset)
    print(f"{p.name}: {p.description}")
    units = {"carrier_ghz": "GHz", "wavelength_mm": "mm", "virtual_channels": "", "sampled_bandwidth_mhz": "MHz",
             "range_resolution_m": "m", "max_range_m": "m", "velocity_resolution_mps": "m/s",
             "max_velocity_mps": "m/s (unambiguous +/-)", "azimuth_resolution_deg": "deg",
             "elevation_resolution_deg": "deg", "frame_duration_ms": "ms", "noise_power_dbm": "dBm per sample"}
    for k, v in p.figures().items():
        name = k.rsplit("_", 1)[0] if units[k] else k
        print(f"  {name:<24} {v:10.4g} {units[k]}")
    for line in hardware_lines(p):
        print(line)
    return 0


def _cmd_check(args) -> int:
    from simtest.scenario import load_scene

    sc = load_scene(args.scene)
    parts = [f"scene '{sc.name}'", f"{sc.frames.count} frames every {sc.frames.period_s:g} s",
             f"radar '{sc.radar.preset.name}'", f"ego {sc.ego.kind.value}", f"{len(sc.objects)} objects",
             f"{len(sc.actors)} actors"]
    parts += [s for s, on in (("camera", sc.camera), ("imu", sc.imu)) if on is not None]
    if sc.traffic is not None:
        parts.append(f"traffic {sc.traffic.env_id} for {sc.traffic.duration_s:g} s")
    if any(o.shape.value == "point" for o in sc.objects) or any(a.kind == "pedestrian" for a in sc.actors):
        from simtest.world.model import build_world
        from simtest.world.radio_scene import warn_point_shadows

        warn_point_shadows(sc, build_world(sc))   # one line on stderr when a point target hides another
    print(f"{args.scene}: ok: {', '.join(parts)}")
    return 0


def _check_simulation_args(args) -> None:
    """One-line errors for option values the parser cannot judge on its own."""
    from simtest.errors import UsageError
    from simtest.scenario.limits import MAX_FRAMES, MAX_SEED

    if args.frames is not None and not 1 <= args.frames <= MAX_FRAMES:
        raise UsageError(f"--frames must be between 1 and {MAX_FRAMES}, got {args.frames}")
    if args.seed is not None and not 0 <= args.seed <= MAX_SEED:
        raise UsageError(f"--seed must be between 0 and {MAX_SEED}, got {args.seed}")
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o {args.output}: exists and is not a directory; give a directory for the store")
    if args.force and args.resume:
        raise UsageError("--force and --resume exclude each other: --force replaces the store, --resume continues it")


def _progress(args) -> bool:
    """Progress bars: on a terminal only, never with ``-q`` (a redirected log gets one line per stage)."""
    return not args.quiet and sys.stderr.isatty()


def _refuse(path: Path, force: bool, what: str = "output") -> None:
    """The overwrite policy (docs/cli.md): an existing non-empty ``path`` is refused unless ``--force``."""
    from simtest.errors import UsageError

    if force or not path.exists():
        return
    if path.is_dir() and not any(path.iterdir()):
        return
    raise UsageError(f"-o {path}: {what} exists; give a new -o, or --force to replace it")


def _replace(path: Path, marker: str) -> None:
    """``--force``: remove an earlier output directory (one holding ``marker``) before writing it anew; anything
    else is refused, so that a mistyped ``-o`` never removes a folder of other files."""
    import shutil

    from simtest.errors import UsageError

    if not path.exists():
        return
    if not path.is_dir() or path.is_symlink():
        raise UsageError(f"-o {path}: not a directory; give a directory")
    if any(path.iterdir()):
        if not (path / marker).is_file():
            raise UsageError(f"-o {path}: holds no {marker}, so it is no earlier output of this command; --force "
                             "replaces only those: give a new -o")
        shutil.rmtree(path)


def _with_frames(scenario, frames: int | None):
    """``scenario`` unchanged, after checking that ``--frames`` stays within its traffic."""
    from simtest.errors import UsageError

    fr = scenario.frames
    if frames is not None and scenario.traffic is not None:
        last = fr.start_s + (frames - 1) * fr.period_s
        if last > scenario.traffic.duration_s:
            raise UsageError(f"--frames {frames}: the last frame at {last:g} s is beyond the traffic's "
                             f"duration_s = {scenario.traffic.duration_s:g} s; use at most "
                             f"{int((scenario.traffic.duration_s - fr.start_s) / fr.period_s + 1e-9) + 1} frames")
    return scenario


def _cmd_radar(args) -> int:
    from simtest.pipeline import simulate_radar
    from simtest.report import write_radar_report
    from simtest.scenario import load_scene
    from simtest.store import open_sequence

    _check_simulation_args(args)
    scenario = _with_frames(load_scene(args.scene), args.frames)
    if args.force:  # only once the scene has loaded: a broken scene file leaves the old store in place
        _replace(Path(args.output), "manifest.json")
    out = simulate_radar(scenario, args.output, n_frames=args.frames, resume=args.resume, seed=args.seed,
                         progress=_progress(args))
    report_dir = Path(args.report) if args.report else out / "report"
    files = write_radar_report(open_sequence(out), report_dir)
    print(f"wrote {out} and {', '.join(str(f) for f in files)}")
    return 0


def _cmd_generate(args) -> int:
    from simtest.pipeline import generate
    from simtest.preview import write_preview
    from simtest.scenario import load_scene
    from simtest.store import open_sequence

    _check_simulation_args(args)
    scenario = _with_frames(load_scene(args.scene), args.frames)
    if args.force:  # only once the scene has loaded: a broken scene file leaves the old store in place
        _replace(Path(args.output), "manifest.json")
    out = generate(scenario, args.output, n_frames=args.frames, resume=args.resume, seed=args.seed,
                   progress=_progress(args))
    pic = write_preview(open_sequence(out), out / "preview.png")
    print(f"wrote {out} (preview: {pic})")
    return 0


def _cmd_preview(args) -> int:
    from simtest.preview import write_preview
    from simtest.store import open_sequence

    reader = open_sequence(args.data)
    if args.output:  # the store's own DATA/preview.png is its picture, redrawn; any other file is refused
        _refuse(Path(args.output), args.force, "file")
    out = Path(args.output) if args.output else reader.root / "preview.png"
    print(f"wrote {write_preview(reader, out, args.frame)}")
    return 0


def _cmd_report(args) -> int:
    from simtest.preview import write_preview
    from simtest.report import write_radar_report
    from simtest.store import open_sequence

    reader = open_sequence(args.data)
    out = Path(args.output) if args.output else reader.root / "report"
    _refuse(out / "truth.md", args.force, "the truth page truth.md")
    files = write_radar_report(reader, out, frame=args.frame)
    files.append(write_preview(reader, out / "preview.png", args.frame))
    print(f"wrote {', '.join(str(f) for f in files)}")
    return 0


def _cmd_export(args) -> int:
    from simtest.errors import UsageError
    from simtest.export.mcap_export import export_mcap
    from simtest.store import open_sequence

    reader = open_sequence(args.data)
    out = Path(args.output) if args.output else reader.root / f"{reader.manifest.get('scene', 'sequence')}.mcap"
    _refuse(out, args.force, "file")
    points = {}
    for d in args.points or []:
        d = Path(d)
        if not (d / "points.json").is_file():
            raise UsageError(f"--points {d}: not a points directory (no points.json); give a directory that "
                             "mmemp baseline / enhance / refine wrote")
        points[d.name if d.name != "refined" else f"{d.parent.name}_refined"] = d
    if not args.rdm_span_db > 0:
        raise UsageError(f"--rdm-span-db must be > 0, got {args.rdm_span_db}")
    counts = export_mcap(reader, out, min_snr_db=args.min_snr_db, points=points, rdm_span_db=args.rdm_span_db)
    print(f"wrote {out}: " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    return 0


def _cmd_verify(args) -> int:
    from simtest.store import verify_sequence

    problems = verify_sequence(args.data)
    for p in problems:
        print(f"error: {p}", file=sys.stderr)
    if problems:
        return 2
    if not args.quiet:
        print(f"{args.data}: ok")
    return 0


def _cmd_compare_real(args) -> int:
    from simtest.compare_real import compare_real

    _refuse(Path(args.output), args.force)
    js, png, cmp = compare_real(args.data, args.real_dir, args.output)
    print(f"wrote {js}, {png}: range profile max |diff| {cmp['range_profile_max_abs_diff_db']:.2f} dB "
          f"(bin {cmp['range_profile_worst_bin']}), {cmp['range_profile_bins_within_2db']} bins within 2 dB, "
          f"floor IQR diff {cmp['floor_iqr_diff_db']:+.2f} dB")
    return 0


def _cmd_view(args) -> int:
    from simtest.view import view_command

    if args.save:
        _refuse(Path(args.save), args.force, "file")
    return view_command(args)


def _cmd_calibrate(args) -> int:
    from simtest.calibrate import calibrate_command

    _refuse(Path(args.output), args.force)
    args.quiet = not _progress(args)
    return calibrate_command(args)


def _cmd_campaign(args) -> int:
    from simtest.campaign import load_campaign, run_campaign
    from simtest.errors import UsageError

    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    c = load_campaign(args.campaign)
    if args.force and args.resume:
        raise UsageError("--force and --resume exclude each other: --force replaces the campaign, --resume finishes it")
    if not args.resume:
        _refuse(Path(args.output), args.force, "campaign directory")
        if args.force:
            _replace(Path(args.output), "index.json")
    if args.dry_run:
        from simtest.campaign.runner import write_scenes
        from simtest.scenario import load_scene

        rows = list(write_scenes(c, Path(args.output)).values())
        for row in rows:
            load_scene(row["scene_file"])  # every sequence's scene passes the scene loader

        def value(v):
            return f"{v:.4g}" if isinstance(v, float) else str(v)

        width = max((len(r["name"]) for r in rows), default=8)
        print(f"{'sequence':<{width}}  {'split':<10}  {'frames':>6}  {'scene sha256':<16}  values")
        for row in rows:
            values = ", ".join(f"{k}={value(v)}" for k, v in row["spec"]["values"].items())
            print(f"{row['name']:<{width}}  {row['split']:<10}  {row['spec'].get('frames', ''):>6}  "
                  f"{row['scene_sha256'][:16]}  {values}")
        splits = {s: sum(r["split"] == s for r in rows) for s in dict.fromkeys(r["split"] for r in rows)}
        print(f"{len(rows)} sequences ({', '.join(f'{n} {s}' for s, n in splits.items())}); scene files in "
              f"{Path(args.output) / 'scenes'}")
        return 0
    if args.threads is not None and args.threads < 1:
        raise UsageError(f"--threads must be >= 1, got {args.threads}")
    rows = run_campaign(c, args.output, address=args.address, workers=args.workers, threads=args.threads,
                        resume=args.resume, progress=_progress(args), gpu=args.gpu)
    failed = [r for r in rows.values() if r["status"] != "done"]
    for r in failed:
        print(f"error: {args.campaign}: sequence {r['name']}: {r.get('error', r['status'])}", file=sys.stderr)
    print(f"wrote {Path(args.output) / 'index.json'}: {len(rows) - len(failed)} of {len(rows)} sequences done")
    return 1 if failed else 0


def _simulation_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", metavar="SCENE", help="scene file (scenes/*.toml)")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output directory: the sequence store (required, no default)")
    p.add_argument("--frames", type=int, help="number of radar frames (default: the scene's)")
    p.add_argument("--seed", type=int, help="override the scene's seed")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in OUT")
    p.add_argument("--force", action="store_true", help="replace an existing store OUT")
    _quiet(p)


def _quiet(p: argparse.ArgumentParser) -> None:
    """``-q/--quiet``, the same on every command (docs/cli.md)."""
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bars, tables or notes: errors, warnings and the closing line only")


def _data(p: argparse.ArgumentParser, dest: str = "data", help: str = "sequence store") -> None:
    """The positional input, ``DATA``, the same on every command that reads a store (docs/cli.md)."""
    p.add_argument(dest, metavar="DATA", help=help)


class _Parser(argparse.ArgumentParser):
    """argparse whose mistakes are one ``error:`` line (exit status 2), like every other error."""

    def error(self, message: str):
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")



def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="simtest", description="Ray-traced mmWave radar simulation with exact truth")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("check", help="load and validate a scene file; print a one-line summary")
    p.add_argument("scene", metavar="SCENE", help="scene file (scenes/*.toml)")
    _quiet(p)
    p.set_defaults(func=_cmd_check)
    p = sub.add_parser("radar-info", help="print a radar preset's derived figures")
    p.add_argument("preset", metavar="PRESET", help="preset name (default, cascade) or a preset .toml")
    _quiet(p)
    p.set_defaults(func=_cmd_radar_info)
    p = sub.add_parser("radar", help="simulate a scene's radar frames and truth into a store")
    _simulation_args(p)
    p.add_argument("--report", metavar="DIR",
                   help="directory for the RDM picture and truth summary (default OUT/report)")
    p.set_defaults(func=_cmd_radar)
    p = sub.add_parser("generate", help="simulate radar, camera, IMU and truth of a scene into a store")
    _simulation_args(p)
    p.set_defaults(func=_cmd_generate)
    p = sub.add_parser("preview", help="picture of a store: camera, RDM with truth, bird's-eye view")
    _data(p)
    p.add_argument("-o", "--output", metavar="FILE.png",
                   help="output file, a PNG (default DATA/preview.png, the store's own picture, redrawn)")
    p.add_argument("--frame", type=int, help="radar frame (default: the middle one)")
    p.add_argument("--force", action="store_true", help="replace an existing -o FILE.png")
    _quiet(p)
    p.set_defaults(func=_cmd_preview)
    p = sub.add_parser("report", help="RDM-with-truth picture, truth summary and preview of a store")
    _data(p)
    p.add_argument("-o", "--output", metavar="DIR",
                   help="output directory of the pages (default DATA/report); writes truth.md, rdm_truth.png, "
                        "truth_summary.json, preview.png, beside `mmemp report`'s README.md")
    p.add_argument("--frame", type=int, help="radar frame of the RDM picture and the preview (default: the middle one)")
    p.add_argument("--force", action="store_true", help="replace an existing truth.md in DIR")
    _quiet(p)
    p.set_defaults(func=_cmd_report)
    p = sub.add_parser("export-mcap", help="write a store as MCAP with ROS 2 messages (Foxglove, rviz)")
    _data(p)
    p.add_argument("-o", "--output", metavar="FILE.mcap", help="output file (default DATA/<scene>.mcap)")
    p.add_argument("--min-snr-db", type=float, default=0.0, help="truth paths below this SNR are left out")
    p.add_argument("--points", nargs="+", action="extend", metavar="DIR",
                   help="points directories whose frames become /detections/NAME point clouds")
    p.add_argument("--rdm-span-db", type=float, default=60.0,
                   help="grey scale of /radar/rdm: dB above each frame's median (default 60)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    _quiet(p)
    p.set_defaults(func=_cmd_export)
    p = sub.add_parser("compare-real", help="RDM statistics of a store beside real frames (PNG and JSON)")
    _data(p, help="simulated sequence store")
    p.add_argument("real_dir", metavar="REAL_DIR",
                   help="folder of real RDMs (*.mat with DopplerFFTOutinte, or its data/)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output directory (required, no default)")
    p.add_argument("--force", action="store_true", help="replace an existing OUT")
    _quiet(p)
    p.set_defaults(func=_cmd_compare_real)
    p = sub.add_parser("campaign", help="expand a campaign file and generate its stores on Ray (local or cluster)")
    p.add_argument("campaign", metavar="CAMPAIGN", help="campaign file (scenes/campaigns/*.toml)")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output directory: stores, scenes/, index.json (required, no default)")
    p.add_argument("--address", help="Ray cluster address HEAD:6379 (default: start a local Ray)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local Ray workers (default: cores)")
    p.add_argument("--threads", type=int, help="Dr.Jit threads per task (default: cores // workers; 1 with --address)")
    p.add_argument("--resume", action="store_true", help="finish an interrupted or partly failed campaign")
    p.add_argument("--gpu", action="store_true",
                   help="one GPU per task, Mitsuba's CUDA variants (needs a CUDA device; stores differ from CPU ones)")
    p.add_argument("--dry-run", action="store_true", help="write the scene files and list the sequences only")
    p.add_argument("--force", action="store_true", help="replace an existing OUT")
    _quiet(p)
    p.set_defaults(func=_cmd_campaign)
    p = sub.add_parser("view", help="time-synced 3-D recording of a store (Rerun): camera, RDM, meshes, points, IMU")
    _data(p, "store")
    p.add_argument("--points", nargs="+", action="extend", default=[], metavar="DIR",
                   help="points directories to add, coloured by their exact labels (one or more)")
    p.add_argument("--refine", nargs="+", action="extend", default=[], metavar="DIR",
                   help="`mmemp refine` outputs to add: kept and removed points by exact label (one or more)")
    p.add_argument("--recon", nargs="+", action="extend", default=[], metavar="DIR",
                   help="`mmemp reconstruct` outputs (OUT or OUT/recon) to add: dynamic features vs truth "
                        "(one or more)")
    p.add_argument("--save", metavar="FILE.rrd", help="write the recording to this file instead of spawning a viewer")
    p.add_argument("--force", action="store_true", help="replace an existing --save FILE.rrd")
    _quiet(p)
    p.set_defaults(func=_cmd_view)
    p = sub.add_parser("calibrate",
                       help="fit material and hardware parameters of a scene to a target store or real frames")
    p.add_argument("scene", metavar="SCENE", help="scene file")
    p.add_argument("--target", required=True, help="target: a sequence store or a directory of real frames")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output directory: fitted TOML fragment, figures, JSON (required, no default)")
    p.add_argument("--params", required=True,
                   help="comma-separated parameters, NAME or NAME=START (docs/calibration.md lists the names)")
    p.add_argument("--iterations", type=int, default=50, help="optimiser steps (default 50)")
    p.add_argument("--lr", type=float, default=1.0, help="multiplier of every parameter's step size (default 1)")
    p.add_argument("--frames", type=int,
                   help="radar frames simulated per step (default: the target's, at most the scene's)")
    p.add_argument("--rays", type=int, help="rays per frame (default: the scene's samples_per_src)")
    p.add_argument("--stats",
                   help="comma-separated loss statistics (default: range_median,range_energy,floor_quantiles)")
    p.add_argument("--reflector", nargs="+", action="extend", default=[], metavar="R0:R1",
                   help="range windows [m] whose power is a statistic (one or more)")
    p.add_argument("--force", action="store_true", help="replace an existing OUT")
    _quiet(p)
    p.set_defaults(func=_cmd_calibrate)
    p = sub.add_parser("verify", help="check a store's integrity")
    _data(p)
    _quiet(p)
    p.set_defaults(func=_cmd_verify)
    return ap


def main(argv: list[str] | None = None) -> int:
    from simtest.errors import SimtestError

    args = build_parser().parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        warnings.showwarning = _show_warning
        try:
            return args.func(args)
        except SimtestError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except BrokenPipeError:  # output piped into head & co.
            sys.stderr.close()
            return 0
        except KeyboardInterrupt:
            print("interrupted: completed frames are kept; rerun with --resume", file=sys.stderr)
            return 130


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
