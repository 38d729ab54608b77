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
    out = simulate_radar(scenario, args.output, n_frames=args.frames, resume=args.resume, seed=args.seed,
                         progress=not args.quiet)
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
    out = generate(scenario, args.output, n_frames=args.frames, resume=args.resume, seed=args.seed,
                   progress=not args.quiet)
    pic = write_preview(open_sequence(out), out / "preview.png")
    print(f"wrote {out} (preview: {pic})")
    return 0


def _cmd_preview(args) -> int:
    from simtest.preview import write_preview
    from simtest.store import open_sequence

    reader = open_sequence(args.directory)
    out = Path(args.output) if args.output else reader.root / "preview.png"
    print(f"wrote {write_preview(reader, out, args.frame)}")
    return 0


def _cmd_report(args) -> int:
    from simtest.preview import write_preview
    from simtest.report import write_radar_report
    from simtest.store import open_sequence

    reader = open_sequence(args.directory)
    out = Path(args.output) if args.output else reader.root / "report"
    files = write_radar_report(reader, out) + [write_preview(reader, out / "preview.png")]
    print(f"wrote {', '.join(str(f) for f in files)}")
    return 0


def _cmd_export(args) -> int:
    from simtest.export.mcap_export import export_mcap
    from simtest.store import open_sequence

    reader = open_sequence(args.directory)
    out = Path(args.output) if args.output else reader.root / f"{reader.manifest.get('scene', 'sequence')}.mcap"
    counts = export_mcap(reader, out, min_snr_db=args.min_snr_db)
    print(f"wrote {out}: " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    return 0


def _cmd_verify(args) -> int:
    from simtest.store import verify_sequence

    problems = verify_sequence(args.directory)
    for p in problems:
        print(f"error: {p}", file=sys.stderr)
    if problems:
        return 2
    print(f"{args.directory}: ok")
    return 0


def _cmd_compare_real(args) -> int:
    from simtest.compare_real import compare_real

    js, png, cmp = compare_real(args.store, args.real_dir, args.output)
    print(f"wrote {js}, {png}: range profile max |diff| {cmp['range_profile_max_abs_diff_db']:.2f} dB "
          f"(bin {cmp['range_profile_worst_bin']}), {cmp['range_profile_bins_within_2db']} bins within 2 dB, "
          f"floor IQR diff {cmp['floor_iqr_diff_db']:+.2f} dB")
    return 0


def _cmd_view(args) -> int:
    from simtest.view import view_command

    return view_command(args)


def _cmd_calibrate(args) -> int:
    from simtest.calibrate import calibrate_command

    return calibrate_command(args)


def _cmd_campaign(args) -> int:
    from simtest.campaign import load_campaign, run_campaign
    from simtest.errors import UsageError

    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    c = load_campaign(args.campaign)
    if args.dry_run:
        from simtest.campaign.runner import write_scenes
        from simtest.scenario import load_scene

        for row in write_scenes(c, Path(args.output)).values():
            load_scene(row["scene_file"])  # every sequence's scene passes the scene loader
            print(f"{row['name']}  {row['split']:<10}  {row['scene_sha256'][:16]}  {row['spec']['values']}")
        return 0
    if args.threads is not None and args.threads < 1:
        raise UsageError(f"--threads must be >= 1, got {args.threads}")
    rows = run_campaign(c, args.output, address=args.address, workers=args.workers, threads=args.threads,
                        resume=args.resume, progress=not args.quiet, gpu=args.gpu)
    failed = [r for r in rows.values() if r["status"] != "done"]
    for r in failed:
        print(f"error: {args.campaign}: sequence {r['name']}: {r.get('error', r['status'])}", file=sys.stderr)
    print(f"wrote {Path(args.output) / 'index.json'}: {len(rows) - len(failed)} of {len(rows)} sequences done")
    return 1 if failed else 0


def _simulation_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="scene file (scenes/*.toml)")
    p.add_argument("-o", "--output", required=True, help="output store directory")
    p.add_argument("--frames", type=int, help="number of radar frames (default: the scene's)")
    p.add_argument("--seed", type=int, help="override the scene's seed")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


class _Parser(argparse.ArgumentParser):
    """argparse whose mistakes are one ``error:`` line (exit status 2), like every other error."""

    def error(self, message: str):
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="simtest", description="Ray-traced mmWave radar simulation with exact truth")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("check", help="load and validate a scene file; print a one-line summary")
    p.add_argument("scene", help="scene file (scenes/*.toml)")
    p.set_defaults(func=_cmd_check)
    p = sub.add_parser("radar-info", help="print a radar preset's derived figures")
    p.add_argument("preset", help="preset name (default, cascade) or a preset .toml")
    p.set_defaults(func=_cmd_radar_info)
    p = sub.add_parser("radar", help="simulate a scene's radar frames and truth into a store")
    _simulation_args(p)
    p.add_argument("--report", help="directory for the RDM picture and truth summary (default OUT/report)")
    p.set_defaults(func=_cmd_radar)
    p = sub.add_parser("generate", help="simulate radar, camera, IMU and truth of a scene into a store")
    _simulation_args(p)
    p.set_defaults(func=_cmd_generate)
    p = sub.add_parser("preview", help="picture of a store: camera, RDM with truth, bird's-eye view")
    p.add_argument("directory")
    p.add_argument("-o", "--output", help="PNG path (default DIR/preview.png)")
    p.add_argument("--frame", type=int, help="radar frame (default: the middle one)")
    p.set_defaults(func=_cmd_preview)
    p = sub.add_parser("report", help="RDM-with-truth picture, truth summary and preview of a store")
    p.add_argument("directory")
    p.add_argument("-o", "--output", help="report directory (default DIR/report)")
    p.set_defaults(func=_cmd_report)
    p = sub.add_parser("export-mcap", help="write a store as MCAP with ROS 2 messages (Foxglove, rviz)")
    p.add_argument("directory")
    p.add_argument("-o", "--output", help="output .mcap (default DIR/<scene>.mcap)")
    p.add_argument("--min-snr-db", type=float, default=0.0, help="truth paths below this SNR are left out")
    p.set_defaults(func=_cmd_export)
    p = sub.add_parser("compare-real", help="RDM statistics of a store beside real frames (PNG and JSON)")
    p.add_argument("store", help="simulated sequence store")
    p.add_argument("real_dir", help="folder of real RDMs (*.mat with DopplerFFTOutinte, or its data/)")
    p.add_argument("-o", "--output", required=True, help="output directory")
    p.set_defaults(func=_cmd_compare_real)
    p = sub.add_parser("campaign", help="expand a campaign file and generate its stores on Ray (local or cluster)")
    p.add_argument("campaign", help="campaign file (scenes/campaigns/*.toml)")
    p.add_argument("-o", "--output", required=True, help="output directory (stores, scenes/, index.json)")
    p.add_argument("--address", help="Ray cluster address HEAD:6379 (default: start a local Ray)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local Ray workers (default: cores)")
    p.add_argument("--threads", type=int, help="Dr.Jit threads per task (default: cores // workers; 1 with --address)")
    p.add_argument("--resume", action="store_true", help="finish an interrupted or partly failed campaign")
    p.add_argument("--gpu", action="store_true",
                   help="one GPU per task, Mitsuba's CUDA variants (needs a CUDA device; stores differ from CPU ones)")
    p.add_argument("--dry-run", action="store_true", help="write the scene files and list the sequences only")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_campaign)
    p = sub.add_parser("view", help="time-synced 3-D recording of a store (Rerun): camera, RDM, meshes, points, IMU")
    p.add_argument("store", help="sequence store")
    p.add_argument("--points", action="append", default=[], metavar="DIR",
                   help="points directory to add, coloured by its exact labels (repeatable)")
    p.add_argument("--refine", action="append", default=[], metavar="DIR",
                   help="`mmemp refine` output to add: kept and removed points by exact label (repeatable)")
    p.add_argument("--recon", action="append", default=[], metavar="DIR",
                   help="`mmemp reconstruct` output (OUT or OUT/recon) to add: dynamic features vs truth (repeatable)")
    p.add_argument("--save", metavar="FILE.rrd", help="write the recording to this file instead of spawning a viewer")
    p.set_defaults(func=_cmd_view)
    p = sub.add_parser("calibrate",
                       help="fit material and hardware parameters of a scene to a target store or real frames")
    p.add_argument("scene", help="scene file")
    p.add_argument("--target", required=True, help="target: a sequence store or a directory of real frames")
    p.add_argument("-o", "--output", required=True, help="output directory (fitted TOML fragment, figures, JSON)")
    p.add_argument("--params", required=True,
                   help="comma-separated parameters, NAME or NAME=START (docs/calibration.md lists the names)")
    p.add_argument("--iterations", type=int, default=50, help="optimiser steps (default 50)")
    p.add_argument("--lr", type=float, default=1.0, help="multiplier of every parameter's step size (default 1)")
    p.add_argument("--frames", type=int, help="frames simulated per step (default: the target's, at most the scene's)")
    p.add_argument("--rays", type=int, help="rays per frame (default: the scene's samples_per_src)")
    p.add_argument("--stats",
                   help="comma-separated loss statistics (default: range_median,range_energy,floor_quantiles)")
    p.add_argument("--reflector", action="append", default=[], metavar="R0:R1",
                   help="range window [m] whose power is a statistic (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_calibrate)
    p = sub.add_parser("verify", help="check a store's integrity")
    p.add_argument("directory")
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
