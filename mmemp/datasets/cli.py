"""CLI of the dataset layouts: ``export``, ``compare-real``, and the frame-folder branches of ``baseline``,
``enhance``, ``evaluate``.

``mmemp compare-real DATA REAL_DIR -o OUT`` puts a simulated store beside recorded frames of any reader
layout, a raw TI capture above all (:mod:`mmemp.datasets.compare_real`). ``mmemp enhance`` on a frame
folder whose grid is not its model's refuses in one line with the fix (it never resamples).

``mmemp export DATA --layout mmemp|ghost|cube -o OUT`` writes a store in a public layout.
``mmemp baseline FOLDER --method ca-cfar -o OUT`` (FOLDER a frame folder: a raw TI capture, a cube
folder, ...) runs the CFAR + FFT-beamforming detector on every frame and writes a cells directory
with each frame's point cloud (``OUT/points/NNNNNN.npz``, radar frame, unlabelled: recorded frames
carry no truth). ``--preset NAME`` on ``baseline`` and ``enhance`` reads a capture folder with that
preset as its chirp configuration. ``mmemp evaluate FOLDER --points CELLS`` (CELLS what ``mmemp
enhance FOLDER`` wrote) scores the marked cells against the folder's label matrices; on a store,
every command is unchanged. Heavy modules load inside the commands.
"""

from __future__ import annotations

from pathlib import Path

from mmemp.command import add_force, add_quiet, progress, refuse_existing, replace_output
from mmemp.errors import MmempError

__all__ = ["add_commands"]

LAYOUTS = ("mmemp", "ghost", "cube", "parquet", "ti-raw")
RAW_FORMATS = ("dca1000", "cascade", "npy")


def _cmd_export(args) -> int:
    from mmemp.datasets import Layout, detect_layout

    if detect_layout(args.data) is not Layout.STORE:
        raise MmempError(f"{args.data}: export reads a sequence store (manifest.json)")
    if args.layout not in ("ghost", "parquet") or Path(args.output).suffix in (".h5", ".hdf5", ".parquet"):
        refuse_existing(args.output, args.force)  # an export is written over with --force, never emptied
    if args.layout == "ghost":
        if args.points is None:
            raise MmempError("--layout ghost needs --points P (the detections to label: `mmemp baseline DATA`)")
        from mmemp.datasets.ghost_dataset import export_ghost

        out = Path(args.output)
        if out.suffix not in (".h5", ".hdf5"):
            out = out / (Path(args.points).name + ".h5")
        refuse_existing(out, args.force)
        path = export_ghost(args.data, args.points, out, main_object=args.main_object, progress=progress(args))
        import h5py
        import numpy as np

        with h5py.File(path, "r") as f:
            lab = f["radar"]["label_id"]
            main = f.attrs["main_object"]
        real = int(np.sum(np.abs(lab) % 100 == 11))
        mp = int(np.sum((lab > 0) & (lab % 100 != 11)))
        print(f"wrote {path}: {len(lab)} detections, {real} real road-user, {mp} road-user multipath, "
              f"{int(np.sum(lab == 0))} background, {int(np.sum(lab == -2))} noise (main object '{main}')")
        return 0
    if args.layout == "parquet":
        if args.points is None:
            raise MmempError("--layout parquet needs --points P (the points directory to write as a table)")
        from mmemp.datasets.parquet import export_parquet
        from mmemp.pipeline import PointsDirectory
        from simtest.store import open_sequence

        PointsDirectory.open(args.points).check_store(open_sequence(args.data))
        out = Path(args.output)
        if out.suffix != ".parquet":
            out = out / (Path(args.points).name + ".parquet")
        import pyarrow.parquet as pq

        refuse_existing(out, args.force)
        path = export_parquet(args.points, out)
        print(f"wrote {path}: {pq.read_metadata(path).num_rows} detections, one row each")
        return 0
    for flag, value in (("--points", args.points), ("--main-object", args.main_object)):
        if value is not None:
            raise MmempError(f"{flag} goes with --layout ghost or parquet")
    if (args.layout == "ti-raw") != (args.format is not None):
        raise MmempError("--layout ti-raw needs --format dca1000|cascade|npy" if args.layout == "ti-raw"
                         else "--format goes with --layout ti-raw")
    if args.layout == "ti-raw":
        from mmemp.datasets.ti_raw import export_ti_raw

        out, n = export_ti_raw(args.data, args.output, args.format)
        print(f"wrote {out}: {n} frames of int16 ADC codes ({args.format}) and capture.mmwave.json")
        return 0
    if args.layout == "mmemp":
        from mmemp.datasets.mmemp_layout import export_mmemp

        out = export_mmemp(args.data, args.output, args.labels, db_offset=args.db_offset,
                           doppler_flip=args.doppler_flip, progress=progress(args))
        n = len(list((out / "data").glob("*.mat")))
        print(f"wrote {out}: {n} frames (data/*.mat DopplerFFTOutinte, label/*.mat binary_matrix from "
              f"'{args.labels}' labels, poses.txt, vinspointcloudout/)")
        return 0
    from mmemp.datasets.cube_folder import write_cube_folder
    from simtest.store import open_sequence
    from simtest.store.zarr_store import preset_to_dict

    reader = open_sequence(args.data)
    out = Path(args.output)
    frames = reader.complete_frames()
    period = float(reader.time_s(frames[1]) - reader.time_s(frames[0])) if len(frames) > 1 else None
    write_cube_folder(out, {i: reader.rd_cube(i) for i in frames}, preset_to_dict(reader.preset),
                      frame_period_s=period if period and period > 0 else None)
    print(f"wrote {out}: {len(frames)} RD cubes (NNNNNN.npy [C, R, D] complex64) and radar.json")
    return 0


def _evaluate_folder(args) -> int:
    from mmemp.datasets import open_folder
    from mmemp.datasets.cells import score_cells

    for flag, value, default in (("--truth", args.truth, "radar"), ("--delta-m", args.delta_m, 1.0),
                                 ("--truth-snr-db", args.truth_snr_db, None)):
        if value != default:
            raise MmempError(f"{flag} needs a sequence store; {args.data} is a frame folder (cell-level score only)")
    res = score_cells(open_folder(args.data), args.points)

    def f(x):
        return "-" if x is None else f"{x:.3f}"

    rows = [[r["name"], str(r["marked"]), str(r["labelled"]), str(r["true_positive"]), f(r["precision"]),
             f(r["recall"]), f(r["f1"])] for r in res["frames"]]
    o = res["overall"]
    rows.append(["all", str(o["marked"]), str(o["labelled"]), str(o["true_positive"]), f(o["precision"]),
                 f(o["recall"]), f(o["f1"])])
    if not args.quiet:
        from mmemp.command import print_table

        print_table(["frame", "marked", "labelled", "both", "precision", "recall", "F1"], rows)
        print(f"note: {res['labels_note']}")
    print(f"wrote {Path(args.points) / 'metrics_cells.json'}")
    return 0


def _folder_aware(store_func):
    def run(args) -> int:
        from mmemp.datasets import Layout, detect_layout

        if Path(args.data).is_dir() and detect_layout(args.data) is not Layout.STORE:
            return _evaluate_folder(args)
        return store_func(args)

    return run


def _baseline_folder(args) -> int:
    """``mmemp baseline`` on a frame folder: CFAR marks and FFT-beamformed points per frame, no labels."""
    from mmemp.baselines.angle import detections_to_pointcloud, estimate_noise_power
    from mmemp.datasets import open_folder
    from mmemp.datasets.cells import CellsWriter
    from mmemp.pipeline import BaselineConfig
    from mmemp.pipeline.baseline import Detector
    from mmemp.pipeline.points import progress_bar

    for flag, value in (("--sweep", args.sweep), ("--report", args.report), ("--delta-m", args.delta_m),
                        ("--truth-snr-db", args.truth_snr_db)):
        if value is not None:
            raise MmempError(f"{flag} needs a sequence store's truth; {args.data} is a frame folder (one threshold)")
    if args.output is None:  # recorded data often sits on read-only or shared disks: never write beside it unasked
        raise MmempError(f"{args.data}: a frame folder; name the output directory (-o OUT)")
    replace_output(args.output, args.force, "cells.json")
    reader = open_folder(args.data)
    if reader.preset is None:
        raise MmempError(f"{args.data}: {reader.layout} maps come from a radar that is no testbed preset; the FFT "
                         "beamformer needs the array (put the cubes in a cube folder with their preset)")
    for name, why in getattr(reader, "skipped", {}).items():
        print(f"note: skipped {name}: {why}")
    frames = reader.frames()
    kw = {"threshold_db": args.threshold_db}
    if args.pfa is not None:
        kw["pfa"] = args.pfa
    config = BaselineConfig(args.method, guard=args.guard, train=args.train, **kw)
    p = reader.preset
    det = Detector(p, config)
    out = Path(args.output)
    writer, n_points, params = None, 0, {}
    for i in progress_bar(frames, len(frames), config.kind.value, progress(args)):
        fr = reader.frame(i)
        if tuple(fr.rdm_db.shape) != (p.samples_per_chirp, p.chirps_per_tx):
            raise MmempError(f"{args.data}: frame {fr.name} is {list(fr.rdm_db.shape)}, preset '{p.name}' makes "
                             f"[{p.samples_per_chirp}, {p.chirps_per_tx}] maps")
        power = 10.0 ** (fr.rdm_db / 10.0)
        noise_w = estimate_noise_power(power, p.n_virtual)
        result = det.cfar(power, config.threshold_db)
        if writer is None:
            params = {**det.parameters(result, config.threshold_db), "preset": p.name,
                      "labels": "none: a frame folder has no truth (points unlabelled)"}
            writer = CellsWriter(out, reader.layout, args.data, config.kind.value, params)
            (out / "points").mkdir(exist_ok=True)
            for old in (out / "points").glob("[0-9]" * 6 + ".npz"):
                old.unlink()
        writer.add(i, fr.name, result.mask)
        if fr.rd_cube is not None:
            cloud = detections_to_pointcloud(fr.rd_cube, result.mask, p, noise_power=noise_w,
                                             beamformer=det.beamformer)
            cloud.save(out / "points" / f"{i:06d}.npz")
            n_points += len(cloud)
    if writer is None:
        raise MmempError(f"{args.data}: no frames")
    doc = writer.close()
    cells = sum(f["n_cells"] for f in doc["frames"])
    print(f"wrote {out}: {len(frames)} frames ({reader.layout}, preset {p.name}), {cells / len(frames):.1f} cells and "
          f"{n_points / len(frames):.1f} points per frame (threshold {params['factor_db']:.2f} dB, Pfa "
          f"{params['pfa']:.2g}); points/NNNNNN.npz radar frame, unlabelled")
    return 0


#: the shipped generators ``mmemp enhance`` picks for frames with (True) or without the per-channel RD cube: the
#: files of mmemp.models.infer's DEFAULT_MODEL and RDM_MODEL (tests/test_compare_real_capture.py checks they agree)
SHIPPED_MODELS = {True: "generator_small.pt", False: "generator_rdm.pt"}


def shipped_model(has_cube: bool) -> Path:
    """The shipped generator ``mmemp enhance`` uses by default on frames with or without the RD cube."""
    import mmemp

    return Path(mmemp.__file__).resolve().parent / "models" / "weights" / SHIPPED_MODELS[has_cube]


def model_grid(path: Path) -> tuple[int, int] | None:
    """The [range, Doppler] grid a generator checkpoint was trained on (its ``meta_json.grid``), or None where the
    file does not say (the checkpoint loader of ``mmemp enhance`` then says what is wrong with it)."""
    import json

    from mmemp.safeload import torch_load

    try:
        r, d = json.loads(torch_load(Path(path))["meta_json"])["grid"]
        return int(r), int(d)
    except Exception:  # unreadable or not a checkpoint: reported by the loader that runs next
        return None


def _check_enhance_grid(args) -> None:
    """``mmemp enhance`` on a frame folder whose grid is not its model's: refuse in one line with the fix.

    A generator runs only on the grid it was trained on: its cells, range coordinate and receptive field are
    those of that radar's bins, so resampling another radar's map onto them (4.9 cm range bins shown as 20 cm
    ones) would hand it cells it never saw; enhance therefore never resamples."""
    from mmemp.datasets import open_folder

    reader = open_folder(args.data)
    if reader.preset is None or not reader.frames():
        return  # enhance says why
    first = reader.frame(reader.frames()[0])
    model = Path(args.model) if args.model else shipped_model(first.rd_cube is not None)
    grid, frames = model_grid(model), tuple(first.rdm_db.shape)
    if grid is None or grid == frames:
        return
    name = reader.preset.name
    raise MmempError(f"{args.data}: frames of {frames[0]} x {frames[1]} (preset {name}), but {model.name} was "
                     f"trained on {grid[0]} x {grid[1]} maps and enhance does not resample; train a generator on "
                     f"stores of this preset ([radar] preset = \"{name}\" in the scene, `simtest radar SCENE -o "
                     f"STORE`, `mmemp train generator STORE --val STORE2 -o RUN`) and give --model RUN/best.pt")


def _capture_aware(store_func, folder_func=None, check=None):
    """Run ``store_func`` on a store, ``folder_func`` (default ``store_func``) on a frame folder, within --preset."""
    def run(args) -> int:
        from mmemp.datasets import Layout, detect_layout
        from mmemp.datasets.base import DatasetError
        from mmemp.datasets.ti_raw import use_preset

        preset = getattr(args, "preset", None)
        with use_preset(preset):
            try:
                is_folder = Path(args.data).is_dir() and detect_layout(args.data) is not Layout.STORE
            except DatasetError:
                if preset is not None:
                    raise
                is_folder = False  # no known layout: the store reader says what a store lacks
            if preset is not None and not is_folder:
                raise MmempError(f"--preset goes with a capture folder; {args.data} is a store (its preset is its own)")
            if is_folder and check is not None:
                check(args)
            if is_folder and folder_func is not None:
                return folder_func(args)
            return store_func(args)

    return run


def _cmd_compare_real(args) -> int:
    """``mmemp compare-real DATA REAL_DIR -o OUT``: a store's RDM statistics beside any frame folder's."""
    from mmemp.datasets.compare_real import compare_capture

    refuse_existing(args.output, args.force)  # its two files are written over with --force; OUT is never emptied
    js, png, cmp = compare_capture(args.data, args.real_dir, args.output, preset=args.preset)
    rec = cmp["receiver"]

    def db(x):
        return "-" if x is None else f"{x:+.2f} dB"

    if not args.quiet:
        def bins(key):
            return ", ".join(f"{v:+.1f}" for v in rec[key])

        print(f"simulated - real: range bins 0-3 at zero Doppler (coupling) {bins('coupling_diff_db')} dB, over all "
              f"Doppler (IF high-pass) {bins('highpass_diff_db')} dB; IF roll-off {db(rec['if_rolloff_diff_db'])}; "
              f"image rejection {db(rec['image_rejection_diff_db'])}; noise IQR {db(rec['noise_iqr_diff_db'])}; "
              f"floor per sample {db(rec['floor_per_sample_diff_db'])} (compare_real.json: receiver)")
    print(f"wrote {js}, {png}: range profile max |diff| {cmp['range_profile_max_abs_diff_db']:.2f} dB "
          f"(bin {cmp['range_profile_worst_bin']}), {cmp['range_profile_bins_within_2db']} bins within 2 dB, "
          f"floor IQR diff {cmp['floor_iqr_diff_db']:+.2f} dB")
    return 0


def add_commands(subparsers) -> None:
    """Register ``export`` and ``compare-real``, and route ``baseline``, ``enhance``, ``evaluate`` on a frame
    folder."""
    p = subparsers.add_parser(
        "export", help="write a store in a public dataset layout (mmEMP, Radar Ghost Dataset, RD-cube folder)",
        description="mmemp: data/*.mat (DopplerFFTOutinte, dBW), label/*.mat (binary_matrix), poses.txt, "
                    "vinspointcloudout/ as mmEMP's public training code reads them. ghost: the detections of a "
                    "points directory with exact labels in the Radar Ghost Dataset's CMTO code, HDF5. cube: one "
                    ".npy RD cube per frame and radar.json. parquet: a points directory as one Arrow/Parquet "
                    "table (docs/datasets.md).")
    p.add_argument("data", metavar="DATA", help="sequence store")
    p.add_argument("--layout", required=True, choices=LAYOUTS,
                   help="output layout: mmemp, ghost, cube, parquet or ti-raw (the ADC codes of a store made with "
                        "[store] adc = true)")
    p.add_argument("--format", choices=RAW_FORMATS, default=None,
                   help="ti-raw: the capture's files: dca1000 (adc_data.bin), cascade (four chip files), npy")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output directory (required, no default; ghost / parquet: a .h5 / .parquet file, or a "
                        "directory to hold POINTS_NAME.h5 / .parquet)")
    add_force(p)
    p.add_argument("--labels", choices=("truth", "dvir", "conventional"), default="truth",
                   help="mmemp: source of label/*.mat: truth (default), dvir or conventional")
    p.add_argument("--db-offset", type=float, default=0.0,
                   help="mmemp: dB added to every map (default 0: dBW; the public code min-max normalises)")
    p.add_argument("--doppler-flip", action="store_true",
                   help="mmemp: approaching returns below the centre Doppler column, as the released frames appear "
                        "to have them (default: above it, the testbed's orientation)")
    p.add_argument("--points", metavar="P", help="ghost / parquet: the points directory to write")
    p.add_argument("--main-object", metavar="NAME",
                   help="ghost: the main object (default: the road user with the most real detections)")
    add_quiet(p)
    p.set_defaults(func=_cmd_export)
    p = subparsers.add_parser(
        "compare-real", help="RDM statistics of a store beside recorded frames: a raw TI capture or a frame folder",
        description="As `simtest compare-real`, for any frame folder mmemp.datasets reads: a raw TI capture (its "
                    "frames made into RDMs as the simulator makes them) or an mmEMP, cube or RADIal folder. Writes "
                    "OUT/compare_real.json (the statistics of simtest.compare_real and the receiver's coupling bins, "
                    "IF roll-off, IQ image rejection, floor per ADC sample) and OUT/compare_real.png.")
    p.add_argument("data", metavar="DATA", help="simulated sequence store (made with the real radar's preset)")
    p.add_argument("real_dir", metavar="REAL_DIR",
                   help="recorded frames: a capture folder (adc_data.bin, master/slave1-3_NNNN_data.bin or .npy "
                        "frames beside their chirp configuration) or a frame folder (mmEMP, cube, RADIal)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output directory (required, no default)")
    add_force(p)
    p.add_argument("--preset", metavar="NAME",
                   help="read the capture with this radar preset (name or .toml) as its chirp configuration "
                        "(default: the configuration file beside the frames)")
    add_quiet(p)
    p.set_defaults(func=_cmd_compare_real)
    preset_help = ("capture folder: read it with this radar preset (name or .toml) as its chirp configuration, "
                   "e.g. xwr1642_openradar (default: the configuration file beside the frames)")
    bl = subparsers.choices.get("baseline")
    if bl is not None:
        bl.add_argument("--preset", metavar="NAME", help=preset_help)
        bl.set_defaults(func=_capture_aware(bl.get_default("func"), _baseline_folder))
        bl.description = (bl.description or "") + (" On a frame folder (a raw TI capture, a cube folder) with -o OUT: "
                                                   "CFAR cells and unlabelled points per frame (OUT/cells.json, "
                                                   "OUT/points/).")
    en = subparsers.choices.get("enhance")
    if en is not None:
        en.add_argument("--preset", metavar="NAME", help=preset_help)
        en.set_defaults(func=_capture_aware(en.get_default("func"), check=_check_enhance_grid))
    ev = subparsers.choices.get("evaluate")
    if ev is not None:
        ev.set_defaults(func=_folder_aware(ev.get_default("func")))
        ev.description = (ev.description or "") + (" On a frame folder (mmEMP layout) with --points CELLS from "
                                                   "`mmemp enhance FOLDER`: cell-level precision / recall / F1 "
                                                   "against the folder's label matrices (metrics_cells.json).")
