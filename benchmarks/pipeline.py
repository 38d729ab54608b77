"""Timing of one radar frame through the whole default pipeline on the CPU, stage by stage.

Per frame, from the frame's arrays in memory (reading the store is not counted), every stage with
the defaults of the commands (default radar preset):

* ``generator``: features of the RD cube and map, the shipped U-Net (``mmemp enhance``'s default
  model, :class:`mmemp.models.infer.Enhancer`) and the cells over its threshold;
* ``angle``: FFT beamforming and SNR of those cells -> the frame's point cloud;
* ``flow``: the radar scene-flow network's input of the new cloud (subsampling and the RANSAC
  Doppler ego velocity, ``FlowModel.prepare``) and ``T_p^c`` from the previous cloud
  (``FlowModel.estimate``): ``mmemp refine``'s default ``--transforms flow``;
* ``learned``: the default rule of ``mmemp refine`` over the last F frames
  (:func:`mmemp.refine.evaluate.refine_frame`: Algorithm 1's counts, expected counts, Doppler
  evidence, features, the shipped ghost classifier) -> the refined cloud.

The refinement's settings are those ``mmemp refine`` takes by default: rule ``learned`` with the
shipped classifier, whose stored feature configuration gives F, d0, the neighbourhoods and the
alignment (:func:`mmemp.refine.run.refine_points`), so the benchmark follows the command.
Frames are processed as a stream (one new frame at a time, the window of earlier clouds and
transforms kept); only frames with F-1 predecessors are timed (the first F-1 of each pass have no
refinement), and the first pass is a warm-up. ``--check``
also runs ``mmemp enhance`` and ``mmemp refine`` (the library functions behind them) on the same
store and asserts that the streamed marks are theirs.

Frames: those of a store (``--data``; it needs an IMU, as ``mmemp refine``), or by default a
10-frame ego drive through ``scenes/street_canyon.toml`` at 6 m/s generated into a temporary
directory (about 20 s).

``--preset awr2243_cascade`` makes the drive with the 192-channel cascade (its frames, its shipped
model and beamformer follow the store's preset).

The last line is ``pipeline_ms=P generator_ms=.. angle_ms=.. flow_ms=.. learned_ms=..`` (medians
over frames; P is the median of the per-frame sums, so the stages need not add up to it exactly).
Goals: P <= 50 on ``default`` (a 20 Hz radar in real time without a GPU), P <= 100 on
``awr2243_cascade`` (its 10 Hz frame rate). Everything runs at one thread by default (torch, and
the BLAS and OpenMP pools through threadpoolctl). The figures go to
``benchmarks/results/pipeline_PRESET[.L].json``. Run:
``python benchmarks/pipeline.py [--preset P] [--data DIR] [--threads N] [--check] [--label L]``.
"""

from __future__ import annotations

import argparse
import inspect
import tempfile
import time
from pathlib import Path

import numpy as np

STAGES = ("generator", "angle", "flow", "learned")


def make_store(root: Path, frames: int = 10, speed_mps: float = 6.0, preset: str = "default") -> Path:
    """A radar + IMU ego drive through the street canyon (multipath between facades and cars) with ``preset``."""
    import tomllib

    import tomli_w

    from mmemp.refine.scenes import ego_variant
    from simtest.pipeline import generate
    from simtest.scenario import load_scene

    scene = Path(__file__).resolve().parents[1] / "scenes" / "street_canyon.toml"
    toml = ego_variant(scene, root / "street_canyon_ego.toml", speed_mps, frames=frames, samples_per_src=30000)
    if preset != "default":
        doc = tomllib.loads(toml.read_text())
        doc["sensors"]["radar"]["preset"] = preset   # an ego variant mounts its radar among its sensors
        toml.write_text(tomli_w.dumps(doc))
    generate(load_scene(toml), root / "store", progress=False)
    return root / "store"


def refine_defaults() -> dict:
    """The keyword defaults of ``refine_points`` (those of ``mmemp refine``)."""
    from mmemp.refine.run import refine_points

    return {k: p.default for k, p in inspect.signature(refine_points).parameters.items()
            if p.default is not inspect.Parameter.empty}


class Pipeline:
    """The default pipeline as a stream: :meth:`push` one frame, get its refined cloud.

    Args:
        preset: radar preset of the frames.
    """

    def __init__(self, preset) -> None:
        from mmemp.models.infer import Enhancer
        from mmemp.odometry.sceneflow import FlowModel
        from mmemp.refine.classifier import DEFAULT_WEIGHTS, GhostClassifier
        from mmemp.refine.evaluate import ObjectSource, TransformSource

        d = refine_defaults()
        if d["rule"] != "learned" or d["classifier"] is not None:
            raise SystemExit(f"mmemp refine's default rule is no longer the shipped learned one ({d})")
        self.enhancer = Enhancer(None, preset)
        self.classifier = clf = GhostClassifier.load(DEFAULT_WEIGHTS)
        # the learned rule computes its features (F, d0, objects, ...) as its classifier was trained,
        # and aligns frames as it was trained unless told otherwise
        self.config = clf.config.refine_config(threshold=clf.threshold)
        transforms = TransformSource(d["transforms"] or clf.config.transforms)
        if transforms is not TransformSource.FLOW or self.config.objects is not ObjectSource.NONE:
            raise SystemExit(f"the default refinement aligns by {transforms.value} with objects "
                             f"{self.config.objects.value}; this benchmark times flow alignment, no objects")
        self.flow = FlowModel.load()
        self.reset()

    def reset(self) -> None:
        self.clouds, self.prepared, self.T_rel, self.time_s = [], [], [], []

    def push(self, rd_cube: np.ndarray, rdm_db: np.ndarray, time_s: float):
        """(cloud, spurious marks or None, refined cloud or None, {stage: wall ms}, {stage: CPU ms}) of one
        new frame (CPU: the process's, all its threads; steadier than the wall clock on a shared machine)."""
        from types import SimpleNamespace

        from mmemp.refine.evaluate import refine_frame

        enh = self.enhancer
        ms, cpu = {}, {}
        clock = [(time.perf_counter(), time.process_time())]
        prob = enh.probability(enh.features_of(rdm_db, rd_cube))
        clock.append((time.perf_counter(), time.process_time()))
        cloud = enh.cloud(rd_cube, rdm_db, prob)
        clock.append((time.perf_counter(), time.process_time()))
        prep = self.flow.prepare(cloud.xyz_m, cloud.radial_velocity_mps, cloud.snr_db)
        if self.prepared:
            self.T_rel.append(self.flow.estimate(self.prepared[-1], prep, time_s - self.time_s[-1]).T_pc)
        clock.append((time.perf_counter(), time.process_time()))
        F = self.config.stability.frames
        # the window: the last F clouds, their times, the F-1 transforms between them
        self.clouds, self.time_s = self.clouds[-(F - 1):] + [cloud], self.time_s[-(F - 1):] + [time_s]
        self.prepared, self.T_rel = [prep], self.T_rel[-(F - 1):]
        k = len(self.clouds) - 1
        marks = refined = None
        if k == F - 1:
            # refine_frame reads only the clock of the sequence when objects are `none`
            seq = SimpleNamespace(time_s=np.asarray(self.time_s))
            marks = refine_frame(seq, self.clouds, np.asarray(self.T_rel), k, self.config, None,
                                 self.classifier)["spurious"]
            refined = cloud.select(~marks)
        clock.append((time.perf_counter(), time.process_time()))
        for name, a, b in zip(STAGES, clock[:-1], clock[1:]):
            ms[name], cpu[name] = 1e3 * (b[0] - a[0]), 1e3 * (b[1] - a[1])
        return cloud, marks, refined, ms, cpu


def check_against_commands(data: Path, pipe: Pipeline, frames: list, out: Path) -> None:
    """Assert that the streamed marks are those of ``enhance_sequence`` + ``refine_points``."""
    from mmemp.models.infer import enhance_sequence
    from mmemp.pipeline import PointsDirectory
    from mmemp.refine.run import refine_points

    pts = enhance_sequence(data, None, out / "generator", progress=False).directory
    ref, _ = refine_points(data, pts, out / "generator_refined")
    marked = PointsDirectory.open(ref)
    pipe.reset()
    agree = total = 0
    for i, (cube, rdm, t_s) in frames:
        cloud, marks, _, _, _ = pipe.push(cube, rdm, t_s)
        c_ref, m_ref = marked.load(i)
        assert len(c_ref) == len(cloud), (i, len(c_ref), len(cloud))
        if marks is not None:
            agree += int((marks == m_ref).sum())
            total += len(marks)
    # the points directory stores float32 coordinates: a point on a decision boundary may flip
    assert agree >= 0.995 * total, f"streamed marks agree with mmemp refine on {agree} of {total} points only"
    print(f"check: streamed marks agree with enhance + refine on {agree} of {total} points")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="sequence store with radar + IMU (default: a street_canyon drive made in a "
                                   "temporary directory)")
    ap.add_argument("--preset", default="default", help="radar preset of the drive made when --data is not "
                                                      "given (default, awr2243_cascade)")
    ap.add_argument("--label", help="write benchmarks/results/pipeline_PRESET.LABEL.json")
    ap.add_argument("--frames", type=int, default=10, help="frames of the store used (default 10)")
    ap.add_argument("--repeats", type=int, default=3, help="timed passes over the frames (default 3)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch CPU threads (default 1; 0 = torch's default)")
    ap.add_argument("--check", action="store_true",
                    help="also assert the streamed marks equal those of `mmemp enhance` + `mmemp refine`")
    args = ap.parse_args()
    import torch
    from _results import Run
    from threadpoolctl import threadpool_limits

    if args.threads:
        torch.set_num_threads(args.threads)
        # numpy's BLAS and any OpenMP pool at the same count (the torch setting covers torch's own)
        threadpool_limits(limits=args.threads)
    from simtest.store import open_sequence

    with tempfile.TemporaryDirectory(prefix="mmemp_pipeline_") as tmp:
        if args.data:
            data = Path(args.data)
        else:
            t0 = time.perf_counter()
            data = make_store(Path(tmp), frames=args.frames, preset=args.preset)
            print(f"made {data} in {time.perf_counter() - t0:.0f} s")
        reader = open_sequence(data)
        run = Run(f"pipeline_{reader.preset.name}", args.label)  # the load from here: the timed part
        idx = reader.complete_frames()[: args.frames]
        frames = [(i, (reader.rd_cube(i), reader.rdm_db(i), reader.time_s(i))) for i in idx]
        pipe = Pipeline(reader.preset)
        F = pipe.config.stability.frames
        if len(frames) < F:
            raise SystemExit(f"need at least {F} frames, the store has {len(frames)}")
        rows, cpu_rows, n_in, n_out = [], [], [], []
        for rep in range(1 + args.repeats):  # pass 0: warm-up (oneDNN kernels, FFT plans, caches)
            pipe.reset()
            for _, (cube, rdm, t_s) in frames:
                cloud, marks, refined, ms, cpu = pipe.push(cube, rdm, t_s)
                if rep and marks is not None:
                    rows.append(ms)
                    cpu_rows.append(cpu)
                    n_in.append(len(cloud))
                    n_out.append(len(refined))
        if args.check:
            check_against_commands(data, pipe, frames, Path(tmp) / "check")
    med = {s: float(np.median([r[s] for r in rows])) for s in STAGES}
    total = float(np.median([sum(r.values()) for r in rows]))
    print(f"store {data}: {len(frames)} frames, {len(rows)} timed ({args.repeats} passes, F = {F}); "
          f"torch threads {torch.get_num_threads()}")
    print(f"points per frame: {np.median(n_in):.0f} from the generator, {np.median(n_out):.0f} after refinement "
          f"(medians)")
    cpu_med = {s: float(np.median([r[s] for r in cpu_rows])) for s in STAGES}
    cpu_total = float(np.median([sum(r.values()) for r in cpu_rows]))
    print(f"{'stage':<10} {'wall ms':>8} {'min':>8} {'share':>6} {'CPU ms':>8}   (medians per frame)")
    for s in STAGES:
        v = [r[s] for r in rows]
        print(f"{s:<10} {med[s]:8.2f} {min(v):8.2f} {100 * med[s] / total:5.0f}% {cpu_med[s]:8.2f}")
    print(f"{'total':<10} {total:8.2f} {min(sum(r.values()) for r in rows):8.2f} {'':>6} {cpu_total:8.2f}")
    figures = {"pipeline_ms": total, **{f"{s}_ms": med[s] for s in STAGES}}
    path = run.write(figures, {f"cpu_{s}_ms": cpu_med[s] for s in STAGES} | {"cpu_pipeline_ms": cpu_total},
                     torch_threads=torch.get_num_threads(), frames=len(frames), points=float(np.median(n_in)))
    print(f"figures written to {path}")
    print(f"pipeline_ms={total:.1f} " + " ".join(f"{s}_ms={med[s]:.1f}" for s in STAGES))


if __name__ == "__main__":
    main()
