"""Scenario -> sequence store: truth and IMU in one piece, radar, LiDAR and camera frame by frame.

Every stream is resumable on its own: a rerun with ``resume=True`` makes exactly what has no
record yet. Randomness: the IMU noise, each radar frame's thermal noise and each LiDAR scan's
drop-outs and range noise come from generators seeded by (scene seed, stream, index), so a
resumed run equals an uninterrupted one and no stream's numbers depend on another's presence.
"""

from __future__ import annotations

import json
import multiprocessing
from dataclasses import replace
from pathlib import Path

import numpy as np

from simtest.scenario import Scenario

_IMU_STREAM = 1_000_003  # seed tag of the IMU noise generator


class WriteBehind:
    """A stream's frame writes on a thread of their own, one at a time, while the next frame is made.

    ``put(fn, *args)`` waits for the write before it (raising its error), then starts ``fn(*args)``;
    leaving the block waits for the last one. With one thread (:func:`~simtest.radar.threads.synthesis_threads`;
    1 in a campaign's Ray task) every write runs at once, in this thread. A frame's record is the last
    step of its write, so an interrupted run loses at most the frame being made and the one being
    written, and ``resume`` makes both again. The writes are the same calls in the same order.
    """

    def __init__(self) -> None:
        self._pool = None
        self._pending = None

    def __enter__(self) -> WriteBehind:
        from concurrent.futures import ThreadPoolExecutor

        from simtest.radar.threads import synthesis_threads

        if synthesis_threads() > 1:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="simtest-store")
        return self

    def put(self, fn, *args) -> None:
        self._wait()
        if self._pool is None:
            fn(*args)
        else:
            self._pending = self._pool.submit(fn, *args)

    def _wait(self) -> None:
        if self._pending is not None:
            pending, self._pending = self._pending, None
            pending.result()

    def __exit__(self, *exc) -> None:
        try:
            self._wait()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)


def check_finite_frame(frame, index: int, where: str) -> None:
    """Raise :class:`SimtestError` if the RD cube or RDM of radar ``frame`` holds a NaN or inf.

    A store never keeps such a frame: its record is not written, so the store stays
    resumable once the cause (a non-finite preset or scene value) is fixed.
    """
    from simtest.errors import SimtestError

    for name, a in (("radar/rd_cube", frame.rd_cube), ("radar/rdm_db", frame.rdm_db)):
        bad = ~np.isfinite(a)
        if bad.any():
            raise SimtestError(f"{where}: radar frame {index}: {int(bad.sum())} of {a.size} values of {name} are "
                               "NaN or inf, frame not written; check the radar preset and the scene for non-finite "
                               "numbers")


def _scenario_with(scenario: Scenario, n_frames: int | None, seed: int | None) -> Scenario:
    if seed is not None:
        scenario = replace(scenario, seed=seed)
    if n_frames is not None:
        scenario = replace(scenario, frames=replace(scenario.frames, count=n_frames))
    return scenario


def _rate_times(scenario: Scenario, rate_hz: float, closed: bool) -> np.ndarray:
    """Sample times at ``rate_hz`` from the first radar frame over the frames' span (its end too if ``closed``)."""
    fr = scenario.frames
    n = int(np.floor(fr.count * fr.period_s * rate_hz + 1e-9)) + int(closed)
    return fr.start_s + np.arange(n) / rate_hz


def camera_times(scenario: Scenario) -> np.ndarray:
    return np.zeros(0) if scenario.camera is None else _rate_times(scenario, scenario.camera.rate_hz, False)


def imu_times(scenario: Scenario) -> np.ndarray:
    return np.zeros(0) if scenario.imu is None else _rate_times(scenario, scenario.imu.rate_hz, True)


def lidar_times(scenario: Scenario) -> np.ndarray:
    """Start times of the LiDAR's scans (turns of the head) within the radar frames' span."""
    return np.zeros(0) if scenario.lidar is None else _rate_times(scenario, scenario.lidar.rate_hz, False)


def lidar_mount(scenario: Scenario) -> np.ndarray:
    """``T_ego_lidar`` [4, 4] of the scene's ``[sensors.lidar]``."""
    from simtest.frames import make_pose, rotation_from_rpy

    return make_pose(rotation_from_rpy(*scenario.lidar.rpy_rad), scenario.lidar.position_m)


def truth_stream(world, times: np.ndarray) -> dict[str, np.ndarray]:
    """Exact poses and velocities of the ego and every object at ``times``."""
    n = len(world.objects)
    T = len(times)
    out = {"time_s": np.asarray(times, float), "T_world_ego": np.zeros((T, 4, 4)), "v_world_ego": np.zeros((T, 3)),
           "w_world_ego": np.zeros((T, 3)), "T_world_object": np.zeros((T, n, 4, 4)),
           "v_world_object": np.zeros((T, n, 3)), "w_world_object": np.zeros((T, n, 3))}
    for k, t in enumerate(times):
        out["T_world_ego"][k] = world.ego.pose(t)
        out["v_world_ego"][k] = world.ego.velocity(t)
        out["w_world_ego"][k] = world.ego.angular_velocity(t)
        for j, o in enumerate(world.objects):
            out["T_world_object"][k, j] = o.motion.pose(t)
            out["v_world_object"][k, j] = o.motion.velocity(t)
            out["w_world_object"][k, j] = o.motion.angular_velocity(t)
    return out


def _manifest(scenario: Scenario, world, streams: dict) -> dict:
    m = {"scene": scenario.name, "scene_file": str(scenario.source), "scene_sha256": scenario.sha256,
         "seed": scenario.seed, "n_frames": scenario.frames.count, "objects": world.names(),
         "object_kinds": [o.kind for o in world.objects], "frame_times_s": scenario.frames.times_s().tolist(),
         "solver": scenario.solver.__dict__, "streams": streams,
         "T_ego_radar": world.T_ego_radar.tolist(), "T_ego_camera": world.T_ego_camera.tolist(),
         "T_ego_imu": world.T_ego_imu.tolist()}
    if not scenario.store.default:  # only an opt-in [store] table adds the entry: a default store is as before
        m["store"] = {"rd_cube": str(scenario.store.rd_cube), "cube_keep_db": scenario.store.cube_keep_db,
                      "adc": scenario.store.adc}
    if scenario.camera is not None:
        from simtest.camera.intrinsics import CameraIntrinsics

        c = scenario.camera
        K = CameraIntrinsics.from_fov(c.width, c.height, c.hfov_deg)
        m["camera"] = {"width": c.width, "height": c.height, "hfov_deg": c.hfov_deg, "rate_hz": c.rate_hz,
                       "spp": c.spp, "K": K.K.tolist()}
    if scenario.imu is not None:
        m["imu"] = {"rate_hz": scenario.imu.rate_hz, "preset": scenario.imu.preset}
    if "lidar" in streams:
        from dataclasses import asdict

        from simtest.lidar.presets import load_preset as load_lidar_preset

        lc = scenario.lidar
        m["lidar"] = {"rate_hz": lc.rate_hz, "preset": lc.preset, "T_ego_lidar": lidar_mount(scenario).tolist(),
                      "config": asdict(load_lidar_preset(lc.preset))}
    return m


def generate(scenario: Scenario, out: str | Path, n_frames: int | None = None, resume: bool = False,
             seed: int | None = None, progress: bool = True,
             sensors: tuple[str, ...] = ("radar", "camera", "imu", "lidar"),
             camera_in_subprocess: bool = False) -> Path:
    """Simulate ``scenario`` into the store ``out``; returns ``out``.

    ``sensors`` selects streams among those the scene configures (radar always exists).
    """
    from tqdm import tqdm

    from simtest.radar.simulator import RadarSimulator, frame_rng
    from simtest.store import SequenceWriter
    from simtest.world.model import build_world

    scenario = _scenario_with(scenario, n_frames, seed)
    world = build_world(scenario)
    t_radar = scenario.frames.times_s()
    t_cam = camera_times(scenario) if "camera" in sensors else np.zeros(0)
    t_imu = imu_times(scenario) if "imu" in sensors else np.zeros(0)
    t_lidar = lidar_times(scenario) if "lidar" in sensors else np.zeros(0)
    streams: dict = {"radar": len(t_radar), "truth": None}
    if len(t_cam):
        streams["camera"] = len(t_cam)
    if len(t_imu):
        streams["imu"] = None
    if len(t_lidar):
        streams["lidar"] = len(t_lidar)
    writer = SequenceWriter(out, _manifest(scenario, world, streams), scenario.radar.preset, resume=resume)

    if not writer.stream_done("truth"):
        arrays = {}
        for name, times in (("radar", t_radar), ("camera", t_cam), ("imu", t_imu), ("lidar", t_lidar)):
            if len(times):
                arrays.update({f"truth/{name}/{k}": v for k, v in truth_stream(world, times).items()})
        writer.write_stream("truth", arrays)
    if len(t_imu) and not writer.stream_done("imu"):
        from dataclasses import fields

        from simtest.imu import load_preset as load_imu_preset
        from simtest.imu import simulate_imu

        rng = np.random.default_rng([scenario.seed, _IMU_STREAM])
        data = simulate_imu(world.ego.trajectory(), world.T_ego_imu, t_imu, load_imu_preset(scenario.imu.preset), rng)
        writer.write_stream("imu", {f"imu/{f.name}": getattr(data, f.name) for f in fields(data)})

    writer.declare_radar(len(t_radar))
    todo = [i for i in range(len(t_radar)) if i not in writer.done("radar")]
    if todo:
        from simtest.world.radio_scene import RadioScene

        radio = RadioScene(scenario, world)
        sim = RadarSimulator(scenario.radar.preset, keep_adc=scenario.store.adc)
        with WriteBehind() as behind:
            for i in tqdm(todo, desc=f"radar  {scenario.name}", unit="frame", disable=not progress):
                frame = sim(radio, float(t_radar[i]), frame_rng(scenario.seed, i))
                check_finite_frame(frame, i, str(scenario.source))
                behind.put(writer.write_radar_frame, i, frame)
    if len(t_lidar):
        _lidar_pass(scenario, world, writer, t_lidar, progress)
    writer.close()

    if len(t_cam) and len(writer.done("camera")) < len(t_cam):
        if camera_in_subprocess:
            # isolation from the radar's Mitsuba state, at the cost of rebuilding the world
            ctx = multiprocessing.get_context("spawn")
            proc = ctx.Process(target=_camera_pass_from_file,
                               args=(str(scenario.source), str(out), scenario.frames.count, scenario.seed, progress))
            proc.start()
            proc.join()
            if proc.exitcode != 0:
                from simtest.errors import SimtestError

                raise SimtestError(f"camera pass failed (exit {proc.exitcode}); completed frames are kept, "
                                   "rerun with --resume")
        else:
            _camera_pass(scenario, world, out, progress)
        writer = SequenceWriter(out, json.loads((Path(out) / "manifest.json").read_text()), scenario.radar.preset,
                                resume=True)
        writer.close()
    return Path(out)


def _lidar_pass(scenario: Scenario, world, writer, t_lidar: np.ndarray, progress: bool) -> None:
    """The LiDAR scans without a record yet, one record per scan (:mod:`simtest.lidar`)."""
    from tqdm import tqdm

    from simtest.camera.renderer import mitsuba_variant
    from simtest.lidar import LidarSimulator
    from simtest.lidar import load_preset as load_lidar_preset

    writer.declare_lidar(len(t_lidar))
    todo = [i for i in range(len(t_lidar)) if i not in writer.done("lidar")]
    if not todo:
        return
    with mitsuba_variant():  # held for the pass: every switch of variants reloads Mitsuba's modules
        sim = LidarSimulator(world, load_lidar_preset(scenario.lidar.preset), lidar_mount(scenario),
                             seed=scenario.seed, rate_hz=scenario.lidar.rate_hz)
        for i in tqdm(todo, desc=f"lidar  {scenario.name}", unit="scan", disable=not progress):
            writer.write_lidar_scan(sim.scan(i, float(t_lidar[i])))


def _camera_pass_from_file(scene_file: str, out: str, n_frames: int, seed: int, progress: bool) -> None:
    from simtest.scenario import load_scene
    from simtest.world.model import build_world

    scenario = _scenario_with(load_scene(scene_file), n_frames, seed)
    _camera_pass(scenario, build_world(scenario), out, progress)


def _camera_pass(scenario: Scenario, world, out: str | Path, progress: bool) -> None:
    from tqdm import tqdm

    from simtest.camera.render_world import WorldCamera
    from simtest.store import SequenceWriter

    t_cam = camera_times(scenario)
    writer = SequenceWriter(out, json.loads((Path(out) / "manifest.json").read_text()), scenario.radar.preset,
                            resume=True)
    c = scenario.camera
    F = len(t_cam)
    writer.declare("camera/time_s", (F,), "float64", np.nan)
    writer.declare("camera/T_world_camera", (F, 4, 4), "float64", np.nan)
    writer.declare("camera/rgb", (F, c.height, c.width, 3), "uint8", 0)
    writer.declare("camera/depth_m", (F, c.height, c.width), "float32", np.nan)
    writer.declare("camera/instance_id", (F, c.height, c.width), "int32", -1)
    todo = [i for i in range(F) if i not in writer.done("camera")]
    if not todo:
        return
    cam = WorldCamera(world, c, seed=scenario.seed)
    with WriteBehind() as behind:
        for i in tqdm(todo, desc=f"camera {scenario.name}", unit="frame", disable=not progress):
            t = float(t_cam[i])
            T = world.T_world_camera(t)
            frame = cam.render(t, frame_index=i)
            behind.put(writer.write_frame, "camera", i, {
                "camera/time_s": np.float64(t), "camera/T_world_camera": T, "camera/rgb": frame.rgb,
                "camera/depth_m": frame.depth_m, "camera/instance_id": frame.instance_id}, None, {"time_s": t})


def simulate_radar(scenario: Scenario, out: str | Path, n_frames: int | None = None, resume: bool = False,
                   seed: int | None = None, progress: bool = True) -> Path:
    """Radar frames and truth only (no camera, no IMU)."""
    return generate(scenario, out, n_frames=n_frames, resume=resume, seed=seed, progress=progress,
                    sensors=("radar",))
