"""One Sionna RT scene for a scenario, with one scene object per world object.

Objects are created once; between frames only their vertex buffers, velocities and the
radar's position change, so nothing is reloaded. Mesh objects are traced by Sionna's
``PathSolver`` (specular + diffuse reflection); point scatterers (``shape = "point"``) are
constant-RCS sensing targets traced by its ``RCSSolver``. Both results become one
:class:`~simtest.radar.paths.RadarPaths` whose object ids are the scenario's.

Point targets are solved in batches of at most :data:`RCS_BATCH` targets. Per scattering
point, Sionna's candidate generator allocates a leg buffer of ``buffer_size_per_sp`` paths
(default 1e6) and two specular-chain hash tables of at least 1e6 counters
(``SBCandidateGenerator.MIN_SPEC_COUNT_SIZE``): about 100 MB per target, so 100 targets in one
call need ~10 GB and abort inside Dr.Jit (``jit_free(): unknown address``) where an
allocation fails; 1 000 need ~100 GB. Here the leg buffer holds the legs a point can have
(two per ray and bounce, at most :data:`RCS_LEGS_PER_TARGET`), the hash tables have
:data:`RCS_HASH_SIZE` counters (a new chain is lost on a collision, with probability about
2 n / RCS_HASH_SIZE for n distinct chains of a point: 1e-3 for 100), and a batch solves the
scattering points of its own targets only while every target stays in the scene, so targets
of other batches still shadow and block legs exactly as in one call. All point targets
share one unit-RCS scattering model and each path's field is scaled by sqrt(sigma) of its
target afterwards (the field is linear in sqrt(sigma)): per-target models would make
Sionna dispatch over one callable per target, whose kernels grow with the batch.

A point target's mesh is its occluder: a cube of the scene file's ``occluder_m`` (0.1 m by default,
the mesh the world model builds), or for ``occluder_m = 0`` a zero-area triangle that no ray hits
(:func:`~simtest.world.objects.point_occluder`). A target behind another one's cube gives no direct
path; building the scene warns of it in one line (:func:`point_shadow_message`).
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
from scipy.constants import speed_of_light

from simtest.errors import ScenarioError
from simtest.frames import transform_points
from simtest.llvm import import_mitsuba
from simtest.motion.articulated import RCS_SHARE, WalkingModel
from simtest.radar.diffuse import (
    SPACING_PER_RANGE_RES,
    TooManyScatterers,
    anchored_diffuse,
    scatterer_paths,
    seed_scatterers,
)
from simtest.radar.paths import RadarPaths, vertex_path_rate
from simtest.radar.processing import noise_cell_power_w
from simtest.radar.scatterers import merge_diffuse
from simtest.scenario import Scenario, Shape
from simtest.scenario.loader import DiffuseModel, ScenarioWarning
from simtest.world.actors import ACTOR_SIZES, vehicle_wheels, wheel_velocity
from simtest.world.meshes import POINT_TARGET_SIZE_M
from simtest.world.model import World, build_world
from simtest.world.objects import point_occluder, point_shadows

_INVALID = 0xFFFFFFFF
_SENSING = 16
MIN_SCATTERER_SNR = 1e-2       # fixed diffuse scatterers weaker than this x one cell's noise are left out
MAX_SCATTERERS = 4_000_000      # fixed diffuse scatterers one scene may hold (about 2 GB with their frame geometry)
SCATTERER_REACH_MARGIN_M = 10.0  # seeded out to 2 R_max + this from the radar (see _seed_scatterers)
RAY_REACH_MARGIN_M = 2.0         # diffuse rays beyond 2 R_max + this carry no scatterer energy
RCS_BATCH = 128                 # point targets per RCSSolver call (memory per call, see module doc)
RCS_LEGS_PER_TARGET = 100_000   # cap of the per-scattering-point leg buffer (unique specular chains)
RCS_HASH_SIZE = 2**18           # specular-chain hash table per scattering point (Sionna: >= 1e6)
VEHICLE_KINDS = ("car", "truck")  # actor kinds whose meshes have spinning wheels (simtest.world.actors)


class _TargetSubset:
    """What ``RCSSolver._sensing_geometry`` reads of a scene, restricted to some targets."""

    def __init__(self, targets: dict):
        self.sensing_targets = targets


def _batched_rcs_solver():
    """An ``RCSSolver`` whose call solves only the targets in its ``batch`` (all when None)."""
    from sionna.rt.rcs import RCSSolver

    class BatchedRCSSolver(RCSSolver):
        batch: list[str] | None = None

        def _sensing_geometry(self, scene):
            if self.batch is None:
                return super()._sensing_geometry(scene)
            every = scene.sensing_targets
            return super()._sensing_geometry(_TargetSubset({n: every[n] for n in self.batch}))

    # Sionna's default candidate generator keeps, of the rays that find one specular chain, the
    # first to reach a shared hash table: with several Dr.Jit threads that is a race, and the
    # chain's path comes out an ulp apart from run to run. The deterministic one keeps the
    # lowest ray index (the mesh solver below is built deterministic for the same reason).
    return BatchedRCSSolver(deterministic=True)


def point_occluders(scenario: Scenario, world: World) -> dict[int, float]:
    """Object id -> occluder edge [m] of every point target: the scene file's ``occluder_m``, the default for actors."""
    declared = {o.object_id: o.occluder_m for o in scenario.objects if o.shape is Shape.POINT}
    return {o.object_id: declared.get(o.object_id, POINT_TARGET_SIZE_M) for o in world.objects
            if o.radio.shape is Shape.POINT}


def point_shadow_message(scenario: Scenario, world: World, occluders: dict[int, float] | None = None) -> str | None:
    """One line naming each point target hidden behind another point target's occluder at some radar frame."""
    occluders = point_occluders(scenario, world) if occluders is None else occluders
    found = point_shadows(world, scenario.frames.times_s(), occluders)
    if not found:
        return None
    names = {o.object_id: o.name for o in world.objects}
    n = scenario.frames.count
    by_hidden: dict[int, list[tuple[int, list[int]]]] = {}
    for hidden, front, frames in found:
        by_hidden.setdefault(hidden, []).append((front, frames))
    parts = []
    for hidden, fronts in by_hidden.items():
        frames = sorted({k for _, f in fronts for k in f})
        when = "every frame" if len(frames) == n else f"{len(frames)} of {n} frames from frame {frames[0]}"
        parts.append(f"'{names[hidden]}' behind " + ", ".join(
            f"'{names[f]}' ({occluders[f]:g} m)" for f, _ in fronts) + f" at {when}")
    return (f"{scenario.source}: point targets hidden from the radar by another point target's occluder cube, "
            f"so they give no direct path: {'; '.join(parts)}; set occluder_m = 0 on the target in front (no "
            "occluder) or move the targets off each other's line of sight")


def warn_point_shadows(scenario: Scenario, world: World, occluders: dict[int, float] | None = None) -> None:
    """Warn (:class:`ScenarioWarning`, one line) when a point target is shadowed by another's occluder."""
    msg = point_shadow_message(scenario, world, occluders)
    if msg is not None:
        warnings.warn(msg, ScenarioWarning, stacklevel=3)


class RadioScene:
    """Sionna scene of a :class:`~simtest.world.model.World`; call :meth:`paths_at` per radar frame."""

    def __init__(self, scenario: Scenario, world: World | None = None):
        mi = import_mitsuba()
        import drjit as dr
        import sionna.rt as rt
        from sionna.rt.rcs import ConstantRCSSensingTarget

        self._mi, self._dr = mi, dr
        self.scenario = scenario
        self.world = world if world is not None else build_world(scenario)
        self.scene = rt.load_scene()
        self.scene.frequency = scenario.radar.preset.fc_hz
        materials: dict[tuple, object] = {}
        add = []
        self._local: dict[int, np.ndarray] = {}
        self._sionna: dict[int, object] = {}
        self._targets: list[int] = []  # our ids of sensing targets, in sionna's order
        self._rcs_m2: dict[int, float] = {}
        occluders = point_occluders(scenario, self.world)
        warn_point_shadows(scenario, self.world, occluders)
        for obj in self.world.objects:
            radio = obj.radio
            local = radio.mesh_local
            if radio.shape is Shape.POINT and occluders[obj.object_id] != POINT_TARGET_SIZE_M:
                local = point_occluder(local.bounds.mean(axis=0), occluders[obj.object_id])
            self._local[obj.object_id] = np.asarray(local.vertices, dtype=np.float64)
            verts = transform_points(obj.motion.pose(0.0), self._local[obj.object_id])
            # Sionna and Mitsuba know an object by a safe id only: a user's name may hold '.',
            # which Mitsuba reads as a parameter path separator. The truth keeps the user's names.
            sid = f"obj{obj.object_id}"
            mesh = self._mi_mesh(sid, verts, np.asarray(local.faces))
            if radio.shape is Shape.POINT:
                so = ConstantRCSSensingTarget(name=sid, sigma=1.0, mi_mesh=mesh)
                if self._targets:  # one shared unit-RCS model: see _point_target_paths
                    first = self._sionna[self._targets[0]]
                    so._rcs, so._cpm, so._scattering_model = first._rcs, first._cpm, first._scattering_model
                self._targets.append(obj.object_id)
                self._rcs_m2[obj.object_id] = float(radio.rcs_m2)
            else:
                key = (radio.material, radio.scattering_coefficient, radio.thickness_m)
                if key not in materials:
                    materials[key] = rt.ITURadioMaterial(
                        f"itu-{radio.material}-{len(materials)}", radio.material, thickness=radio.thickness_m,
                        scattering_coefficient=radio.scattering_coefficient)
                so = rt.SceneObject(mi_mesh=mesh, name=sid, radio_material=materials[key])
            self._sionna[obj.object_id] = so
            add.append(so)
        self.scene.edit(add=add)
        self._by_sionna_id = {so.object_id: oid for oid, so in self._sionna.items()}
        # Sionna object id -> our id, as a table: a path's shapes are looked up in one gather
        self._lut = np.full(max(self._by_sionna_id, default=-1) + 1, -1, dtype=np.int32)
        for sid, oid in self._by_sionna_id.items():
            self._lut[sid] = oid
        arr = rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
        self.scene.tx_array = arr
        self.scene.rx_array = arr
        p0 = mi.Point3f(*map(float, self.world.T_world_radar(0.0)[:3, 3]))
        self.tx = rt.Transmitter("radar_tx", position=p0)
        self.rx = rt.Receiver("radar_rx", position=p0)
        self.scene.add(self.tx)
        self.scene.add(self.rx)
        self._path_solver = rt.PathSolver(deterministic=True)
        self._rcs_solver = _batched_rcs_solver() if self._targets else None
        self._moving = {o.object_id: o for o in self.world.objects if o.motion.moving}
        self._t: float | None = 0.0
        self._velocities_at: float | None = None
        self._fields = None  # fixed diffuse scatterers, seeded on first use (diffuse_model = "scatterers")

    def _mi_mesh(self, name: str, verts: np.ndarray, faces: np.ndarray):
        mi, dr = self._mi, self._dr
        m = mi.Mesh(name, vertex_count=len(verts), face_count=len(faces), has_vertex_normals=False,
                    has_vertex_texcoords=False)
        p = mi.traverse(m)
        v = verts.astype(np.float32)
        f = faces.astype(np.uint32)
        p["vertex_positions"] = dr.ravel(mi.Point3f(v[:, 0], v[:, 1], v[:, 2]))
        p["faces"] = dr.ravel(mi.Vector3u(f[:, 0], f[:, 1], f[:, 2]))
        p.update()
        return m

    def set_time(self, t_s: float) -> None:
        """Move every moving object and the radar to their poses (and velocities) at ``t_s``."""
        mi, dr = self._mi, self._dr
        if self._t != t_s and self._moving:
            params = self.scene.mi_scene_params
            for oid, obj in self._moving.items():
                so = self._sionna[oid]
                v = transform_points(obj.motion.pose(t_s), self._local[oid]).astype(np.float32)
                params[so.mi_mesh.id() + ".vertex_positions"] = dr.ravel(mi.Point3f(v[:, 0], v[:, 1], v[:, 2]))
            params.update()
        if self._velocities_at != t_s:
            for oid, obj in self._moving.items():
                centre = obj.radio.mesh_local.bounds.mean(axis=0)
                self._sionna[oid].velocity = mi.Vector3f(*map(float, obj.motion.point_velocity(t_s, centre)))
            T = self.world.T_world_radar(t_s)
            p = mi.Point3f(*map(float, T[:3, 3]))
            self.tx.position = p
            self.rx.position = p
            vel = self.world.radar_velocity(t_s)
            if np.any(vel != 0) or self._velocities_at is not None:
                self.tx.velocity = mi.Vector3f(*map(float, vel))
                self.rx.velocity = mi.Vector3f(*map(float, vel))
            self._velocities_at = t_s
        self._t = t_s

    @property
    def R_world_radar(self) -> np.ndarray:
        return self.world.T_world_radar(self._t or 0.0)[:3, :3]

    def object_poses(self, t_s: float) -> dict[int, np.ndarray]:
        """Object id -> T_world_object [4, 4] at ``t_s``."""
        return self.world.poses(t_s)

    def paths_at(self, t_s: float, samples_per_src: int | None = None, seed: int = 0) -> RadarPaths:
        """Trace all radar paths at time ``t_s``."""
        self.set_time(t_s)
        cfg = self.scenario.solver
        parts = []
        meshes = [o for o in self.world.objects if o.radio.shape is not Shape.POINT]
        if meshes:
            paths = self._path_solver(
                self.scene, max_depth=cfg.max_depth, samples_per_src=samples_per_src or cfg.samples_per_src,
                max_num_paths_per_src=max(1_000_000, samples_per_src or cfg.samples_per_src),
                synthetic_array=True, los=False, specular_reflection=cfg.specular,
                diffuse_reflection=cfg.diffuse, refraction=cfg.refraction, seed=seed)
            traced, poses = self._convert(paths), self.object_poses(t_s)
            if cfg.diffuse_model is DiffuseModel.SCATTERERS:
                one = anchored_diffuse(traced)
                parts.append(self._scatterer_paths(traced.select(one), poses, t_s))
                traced = traced.select(~one)
            parts.append(merge_diffuse(traced, poses, cfg.scatterer_cell_m, self.scenario.seed))
        if self._rcs_solver is not None:
            parts.extend(self._point_target_paths(seed))
        paths = RadarPaths.concat(parts)
        if cfg.micro_doppler:
            paths = self._kinematics(paths, t_s)
        if cfg.intra_frame_motion:  # each chirp's own delay, first order: d tau / dt = -lambda f_D / c
            lam = self.scenario.radar.preset.wavelength_m
            paths = replace(paths, delay_rate=-lam * paths.doppler_hz / speed_of_light)
        return paths

    def _kinematics(self, paths: RadarPaths, t_s: float) -> RadarPaths:
        """Doppler of every path from the motion of its interaction points (docs/motion.md).

        Each vertex moves with its object's rigid motion, v_o + omega_o x (x - p_o) (the ego's
        radar with its own velocity), a vehicle's wheels spin, and a walking person's return
        splits into the scatterers of :class:`WalkingModel`'s segments.
        """
        if not len(paths):
            return paths
        vel = np.zeros(paths.vertices_world_m.shape)
        for oid, obj in self._moving.items():
            m = paths.objects == oid
            if not m.any():
                continue
            T = obj.motion.pose(t_s)
            x = paths.vertices_world_m[m]
            v = obj.motion.velocity(t_s) + np.cross(obj.motion.angular_velocity(t_s), x - T[:3, 3])
            if obj.kind in VEHICLE_KINDS:
                body = (x - T[:3, 3]) @ T[:3, :3]
                v_fwd = float(obj.motion.velocity(t_s) @ T[:3, 0])
                v = v + wheel_velocity(body, v_fwd, vehicle_wheels(obj.radio.mesh_local.bounds)) @ T[:3, :3].T
            vel[m] = v
        T_r = self.world.T_world_radar(t_s)
        paths, vel = self._walkers(paths, vel, t_s, T_r)
        rate = vertex_path_rate(paths.vertices_world_m, paths.n_interactions, T_r[:3, 3],
                                np.asarray(self.world.radar_velocity(t_s), dtype=np.float64), vel)
        return replace(paths, doppler_hz=-rate / self.scenario.radar.preset.wavelength_m)

    def _walkers(self, paths: RadarPaths, vel: np.ndarray, t_s: float, T_world_radar: np.ndarray):
        """Paths through a moving person's point target, each split into its segments' scatterers."""
        walkers = [o for o in self._moving.values() if o.kind == "pedestrian" and o.radio.shape is Shape.POINT]
        if not walkers:
            return paths, vel
        r = T_world_radar[:3, 3]
        keep = np.ones(len(paths), bool)
        new_paths, new_vel = [], []
        n_int = paths.n_interactions
        for obj in walkers:
            hit = (paths.objects == obj.object_id) & (paths.interaction_types == _SENSING)
            rows = np.flatnonzero(hit.any(axis=1))
            if not len(rows):
                continue
            cols = hit[rows].argmax(axis=1)
            T = obj.motion.pose(t_s)
            v0 = obj.motion.velocity(t_s)
            speed = float(np.hypot(v0[0], v0[1]))
            model = WalkingModel(height_m=ACTOR_SIZES["pedestrian"][2])
            pts, vrel = model.scatterers(t_s, speed)
            # the walk frame: x along the horizontal velocity, z up, origin at the body origin
            ex = np.array([v0[0], v0[1], 0.0]) / speed if speed >= 1e-9 else T[:3, 0]
            R = np.stack([ex, np.cross([0.0, 0.0, 1.0], ex), [0.0, 0.0, 1.0]], axis=1)
            xw = pts @ R.T + T[:3, 3]
            vw = v0 + np.cross(obj.motion.angular_velocity(t_s), xw - T[:3, 3]) + vrel @ R.T
            n_s = len(xw)
            rep = np.repeat(rows, n_s)
            col = np.repeat(cols, n_s)
            seg = np.tile(np.arange(n_s), len(rows))
            sub = paths.select(rep)
            verts = sub.vertices_world_m.copy()
            last = n_int[rep] - 1
            idx = np.arange(len(rep))
            old = verts[idx, col]
            prev = np.where((col == 0)[:, None], r, verts[idx, np.maximum(col - 1, 0)])
            nxt = np.where((col == last)[:, None], r, verts[idx, np.minimum(col + 1, verts.shape[1] - 1)])
            new = xw[seg]
            d_len = (np.linalg.norm(new - prev, axis=1) + np.linalg.norm(nxt - new, axis=1)
                     - np.linalg.norm(old - prev, axis=1) - np.linalg.norm(nxt - old, axis=1))
            verts[idx, col] = new
            u_new = (new - r) / np.maximum(np.linalg.norm(new - r, axis=1), 1e-12)[:, None] @ T_world_radar[:3, :3]
            u_tx = np.where((col == 0)[:, None], u_new, sub.u_tx_radar)
            u_rx = np.where((col == last)[:, None], u_new, sub.u_rx_radar)
            new_paths.append(replace(sub, a=sub.a * np.sqrt(RCS_SHARE[seg]), tau_s=sub.tau_s + d_len / speed_of_light,
                                     u_tx_radar=u_tx, u_rx_radar=u_rx, vertices_world_m=verts))
            v = vel[rep].copy()
            v[idx, col] = vw[seg]
            new_vel.append(v)
            keep[rows] = False
        if not new_paths:
            return paths, vel
        return (RadarPaths.concat([paths.select(keep), *new_paths]),
                np.concatenate([vel[keep], *new_vel]))

    def _scatterer_paths(self, rays: RadarPaths, poses: dict[int, np.ndarray], t_s: float) -> RadarPaths:
        """The fixed surface scatterers that carry the energy of the single-bounce diffuse ``rays``."""
        if self._fields is None:
            self._fields = self._seed_scatterers()
        pre = self.scenario.radar.preset
        radar_m = self.world.T_world_radar(t_s)[:3, 3]
        # a diffuse ray whose hit lies beyond 2 R_max is out of band whatever its chain (its path is
        # longer than its last leg), so it carries no energy to the scatterers, which end there too
        last = np.maximum(rays.n_interactions - 1, 0)
        hit = rays.vertices_world_m[np.arange(len(rays)), last]
        rays = rays.select(np.linalg.norm(hit - radar_m, axis=1) <= 2 * pre.max_range_m + RAY_REACH_MARGIN_M)
        # a scatterer 20 dB below one cell's noise even on boresight is left out (module doc of diffuse)
        floor = MIN_SCATTERER_SNR * noise_cell_power_w(pre.noise_power_w, pre.samples_per_chirp, pre.chirps_per_tx) / (
            pre.tx_power_w * 10 ** ((pre.tx_gain_dbi + pre.rx_gain_dbi) / 10))
        v_obj = {oid: obj.motion.point_velocity(t_s, obj.radio.mesh_local.bounds.mean(axis=0))
                 for oid, obj in self._moving.items()}
        return scatterer_paths(rays, self._fields, poses, radar_m,
                               self.R_world_radar, np.asarray(self.world.radar_velocity(t_s), dtype=np.float64),
                               v_obj, self.scenario.radar.preset.wavelength_m, self._unoccluded,
                               seed=self.scenario.seed, min_energy=floor)

    def _seed_scatterers(self) -> dict:
        """Object id -> its fixed scatterers, seeded once for the sequence.

        A static object's scatterers are made only within 2 R_max + SCATTERER_REACH_MARGIN_M of
        the radar at some frame time or half-way between two (beyond that no path through them is
        in band, and every node a kept ray can reach keeps all its scatterers); a moving one keeps
        its whole surface. Which scatterers exist there does not depend on the cut (hashes of
        object, facet, index and seed). More than MAX_SCATTERERS stops with a one-line error.
        """
        from scipy.spatial import cKDTree

        pre, fr = self.scenario.radar.preset, self.scenario.frames
        spacing = SPACING_PER_RANGE_RES * pre.range_resolution_m
        reach = 2 * pre.max_range_m + SCATTERER_REACH_MARGIN_M
        times = fr.start_s + 0.5 * fr.period_s * np.arange(2 * fr.count - 1)
        tree = cKDTree(np.array([self.world.T_world_radar(t)[:3, 3] for t in times]))
        poses = self.object_poses(fr.start_s)
        fields, n = {}, 0
        for o in self.world.objects:
            if o.radio.shape is Shape.POINT:
                continue
            keep = None
            if o.object_id not in self._moving:
                T = poses[o.object_id]

                def keep(p, T=T):
                    return tree.query(p @ T[:3, :3].T + T[:3, 3], distance_upper_bound=reach)[0] <= reach
            try:
                fields[o.object_id] = seed_scatterers(o.object_id, self._local[o.object_id],
                                                      np.asarray(o.radio.mesh_local.faces), spacing,
                                                      self.scenario.seed, keep=keep, limit=MAX_SCATTERERS - n)
            except TooManyScatterers:
                raise ScenarioError(
                    f"{self.scenario.source}: [solver] diffuse_model = \"scatterers\" would seed more than "
                    f"{MAX_SCATTERERS} fixed scatterers ({spacing:.2f} m apart) within {reach:.0f} m of the radar "
                    f"(reached at object '{o.name}'); use diffuse_model = \"rays\" for this scene or cut its "
                    "surfaces to what the radar sees") from None
            n += len(fields[o.object_id])
        return fields

    def _unoccluded(self, origin_m: np.ndarray, points_m: np.ndarray) -> np.ndarray:
        """[N] True where the scene's first hit from ``origin_m`` [3] towards ``points_m`` [N, 3] is the point."""
        if not len(points_m):   # Dr.Jit cannot trace an empty batch
            return np.zeros(0, bool)
        mi = self._mi
        d = points_m - origin_m
        dist = np.linalg.norm(d, axis=1)
        u = (d / np.maximum(dist, 1e-12)[:, None]).astype(np.float32)
        o = np.broadcast_to(np.asarray(origin_m, dtype=np.float32), d.shape)
        ray = mi.Ray3f(mi.Point3f(mi.Float(o[:, 0].copy()), mi.Float(o[:, 1].copy()), mi.Float(o[:, 2].copy())),
                       mi.Vector3f(mi.Float(u[:, 0]), mi.Float(u[:, 1]), mi.Float(u[:, 2])))
        t = np.asarray(self.scene.mi_scene.ray_intersect(ray).t, dtype=np.float64)
        # float32 geometry: a hit within a few mm (1e-5 relative) before the point is the point's own facet
        return t >= dist * (1 - 1e-5) - 5e-3

    def _point_target_paths(self, seed: int) -> list[RadarPaths]:
        """Paths through the point targets, solved :data:`RCS_BATCH` targets at a time."""
        cfg = self.scenario.solver
        names = list(self.scene.sensing_targets)  # sionna's order, the order of self._targets
        legs = min(2 * cfg.rcs_samples * max(cfg.max_depth - 1, 1) + 2, RCS_LEGS_PER_TARGET)
        parts = []
        # Sionna reads the hash-table floor from the class at call time; it is restored after
        # the calls, so the mesh path solver keeps its own
        from sionna.rt.path_solvers.sb_candidate_generator import SBCandidateGenerator

        floor = SBCandidateGenerator.MIN_SPEC_COUNT_SIZE
        SBCandidateGenerator.MIN_SPEC_COUNT_SIZE = RCS_HASH_SIZE
        try:
            for start in range(0, len(names), RCS_BATCH):
                self._rcs_solver.batch = names[start:start + RCS_BATCH]
                paths = self._rcs_solver(self.scene, max_depth=cfg.max_depth, samples_per_sp=cfg.rcs_samples,
                                         buffer_size_per_sp=legs, synthetic_array=True, los=True,
                                         specular_reflection=cfg.specular, refraction=cfg.refraction, seed=seed)
                parts.append(self._convert(paths, self._targets[start:start + RCS_BATCH]))
        finally:
            SBCandidateGenerator.MIN_SPEC_COUNT_SIZE = floor
        return parts

    def _convert(self, paths, targets: list[int] | None = None) -> RadarPaths:
        """Sionna paths -> RadarPaths; ``targets``: our ids of the sensing targets the call solved, in order."""
        valid = np.asarray(paths.valid).reshape(-1)
        a = (np.asarray(paths.a[0], dtype=np.float64) + 1j * np.asarray(paths.a[1], dtype=np.float64)).reshape(-1)
        tau = np.asarray(paths.tau, dtype=np.float64).reshape(-1)
        dop = np.asarray(paths.doppler, dtype=np.float64).reshape(-1)

        R_world_radar = self.R_world_radar

        def unit(theta, phi):
            th = np.asarray(theta, dtype=np.float64).reshape(-1)
            ph = np.asarray(phi, dtype=np.float64).reshape(-1)
            u = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)
            return u @ R_world_radar  # world -> radar: R^T u, row-wise

        u_t = unit(paths.theta_t, paths.phi_t)
        u_r = unit(paths.theta_r, paths.phi_r)
        inter = np.asarray(paths.interactions)
        depth = inter.shape[0]
        inter = inter.reshape(depth, -1).T
        shapes = np.asarray(paths.objects).reshape(depth, -1).T.astype(np.int64)
        verts = np.asarray(paths.vertices, dtype=np.float64).reshape(depth, -1, 3).transpose(1, 0, 2)
        objects = np.full(shapes.shape, -1, dtype=np.int32)
        sensing = inter == _SENSING
        mesh = (inter > 0) & ~sensing & (shapes >= 0) & (shapes < len(self._lut))
        objects[mesh] = self._lut[shapes[mesh]]
        ours = np.asarray(self._targets if targets is None else targets, dtype=np.int32)
        hit = sensing & (shapes >= 0) & (shapes < len(ours))   # a sensing shape is the k-th target solved
        objects[hit] = ours[shapes[hit]]
        # every target is solved with a unit RCS; the field scales with sqrt(sigma)
        rows, cols = np.nonzero(sensing)
        if len(rows):
            scale = np.ones(len(a))
            scale[rows] = np.sqrt([self._rcs_m2[int(o)] for o in objects[rows, cols]])
            a = a * scale
        keep = np.flatnonzero(valid & (np.abs(a) > 0) & np.isfinite(tau))
        # The solver's path order depends on its history; a canonical order makes every later
        # floating-point sum, and so a resumed run, bit-identical to an uninterrupted one.
        v0 = verts[keep, 0, :]
        keep = keep[np.lexsort((v0[:, 2], v0[:, 1], v0[:, 0], a[keep].imag, a[keep].real, dop[keep], tau[keep]))]
        return RadarPaths(a=a[keep], tau_s=tau[keep], doppler_hz=dop[keep], u_tx_radar=u_t[keep],
                          u_rx_radar=u_r[keep], interaction_types=inter[keep].astype(np.uint8),
                          objects=objects[keep], vertices_world_m=verts[keep])
