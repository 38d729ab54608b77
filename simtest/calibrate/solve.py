"""The differentiable path solve: a scenario's Sionna scene whose fitted materials are Dr.Jit variables.

The scene is the simulator's own :class:`~simtest.world.radio_scene.RadioScene` (same meshes,
motion, point targets, path conversion and diffuse merge); the mesh objects a material parameter
applies to get their own ``RadioMaterial`` whose scattering coefficient, permittivity and
conductivity are Dr.Jit floats with gradients enabled (the ITU-R values at the carrier times the
fitted scales). Sionna's ``PathSolver`` differentiates only with ``loop_mode = "evaluated"`` (its
default "symbolic" loops do not support AD), so the solver here is built that way.

How a gradient is made. Sionna samples each interaction as specular or diffuse and divides a
diffuse path's solid angle by the drawn probability; the fitted materials draw with fixed
probabilities (:func:`_calibration_material_class`), so the set of paths does not move with the
parameters and each coefficient is a smooth function of them: S x (geometry) for a diffuse bounce,
sqrt(1 - S^2) x Fresnel for a specular one. The path coefficients ``paths.a`` go through the numpy
half (:mod:`simtest.calibrate.tail`), which returns dL/da per Sionna path; one ``dr.backward``
of sum(Re(dL/da) Re a + Im(dL/da) Im a) then gives dL/dtheta for every material parameter.

The diffuse merge (:func:`~simtest.radar.scatterers.merge_diffuse`) makes a cell's coefficient
sqrt(sum |a|^2) of its rays; its adjoint here is exact for the energy and holds the cell's
energy-weighted delay, Doppler and direction fixed (exact when the parameter scales every ray of
a cell alike, as S does: a cell's rays share their objects and interaction types). Point targets
(``RCSSolver``) are traced without gradient: their constant RCS does not depend on materials.
"""

from __future__ import annotations

import numpy as np

from simtest.calibrate.params import Kind, Param, material_objects
from simtest.errors import UsageError
from simtest.radar.paths import RadarPaths
from simtest.radar.scatterers import merge_diffuse_cells
from simtest.scenario import Shape
from simtest.scenario.loader import DiffuseModel


class DiffScene:
    """``DiffScene(scenario, params)``; :meth:`trace` per frame, then :meth:`backward` with dL/da."""

    def __init__(self, scenario, params: list[Param], rays: int | None = None, ray_seed: int = 1):
        from simtest.llvm import import_mitsuba

        mi = import_mitsuba()
        import drjit as dr
        import sionna.rt as rt

        from simtest.world.radio_scene import RadioScene

        if scenario.solver.diffuse_model is not DiffuseModel.RAYS:
            raise UsageError(f"{scenario.source}: [solver] diffuse_model = \"{scenario.solver.diffuse_model.value}\" "
                             "is not differentiable here; calibrate with the default \"rays\" model")
        self._mi, self._dr = mi, dr
        self.scenario = scenario
        self.radio = RadioScene(scenario)
        self.rays = int(rays or scenario.solver.samples_per_src)
        self.ray_seed = ray_seed
        self.params = [p for p in params if p.kind is Kind.MATERIAL]
        self.vars = {p.name: None for p in self.params}
        # each mesh object: the parameter of each property that applies to it (at most one)
        assign: dict[int, dict[str, Param]] = {}
        for p in self.params:
            for o in material_objects(p, scenario):
                have = assign.setdefault(o.object_id, {})
                if p.prop in have:
                    raise UsageError(f"--params {p.name} and {have[p.prop].name} both set {p.prop} of object "
                                     f"'{o.name}'; make the patterns disjoint")
                have[p.prop] = p
        by_id = {o.object_id: o for o in scenario.objects}
        self._materials = []   # (RadioMaterial, eps0, sigma0, s0, {prop: Param})
        shared: dict[tuple, object] = {}
        for oid, props in sorted(assign.items()):
            so = self.radio._sionna[oid]
            old = so.radio_material
            key = (old.name, tuple(sorted((k, p.name) for k, p in props.items())))
            if key not in shared:
                eps0 = float(np.asarray(old.relative_permittivity)[0])
                sigma0 = float(np.asarray(old.conductivity)[0])
                s0 = float(by_id[oid].scattering_coefficient)
                m = _calibration_material_class()(
                    f"cal-{len(shared)}", thickness=float(np.asarray(old.thickness)[0]), relative_permittivity=eps0,
                    conductivity=sigma0, scattering_coefficient=s0)
                shared[key] = m
                self._materials.append((m, eps0, sigma0, s0, props))
            so.radio_material = shared[key]
        solver = rt.PathSolver(deterministic=True)
        solver.loop_mode = "evaluated"
        self._solver = solver
        self._meshes = any(o.radio.shape is not Shape.POINT for o in self.radio.world.objects)

    def set_values(self, values: dict[str, float]) -> None:
        """Give the material parameters ``values`` (name -> value) as fresh Dr.Jit variables with gradients."""
        mi, dr = self._mi, self._dr
        for p in self.params:
            # opaque: a literal would be baked into the kernels, and every new value recompile them
            v = dr.opaque(mi.Float, float(values[p.name]))
            dr.enable_grad(v)
            self.vars[p.name] = v
        for m, eps0, sigma0, s0, props in self._materials:
            m.scattering_coefficient = self.vars[props["scattering_coefficient"].name] \
                if "scattering_coefficient" in props else dr.opaque(mi.Float, s0)
            m.relative_permittivity = eps0 * self.vars[props["permittivity_scale"].name] \
                if "permittivity_scale" in props else dr.opaque(mi.Float, eps0)
            m.conductivity = sigma0 * self.vars[props["conductivity_scale"].name] \
                if "conductivity_scale" in props else dr.opaque(mi.Float, sigma0)

    def trace(self, t_s: float) -> tuple[RadarPaths, object]:
        """The frame's paths at ``t_s`` (as the simulator makes them) and a handle for :meth:`backward`."""
        rs, cfg = self.radio, self.scenario.solver
        rs.set_time(t_s)
        parts, handle = [], None
        if self._meshes:
            sp = self._solver(rs.scene, max_depth=cfg.max_depth, samples_per_src=self.rays,
                              max_num_paths_per_src=max(1_000_000, self.rays), synthetic_array=True, los=False,
                              specular_reflection=cfg.specular, diffuse_reflection=cfg.diffuse,
                              refraction=cfg.refraction, seed=self.ray_seed)
            traced = rs._convert(sp)
            src = _convert_index(sp, traced)
            merged, cell_of, n_direct = _merge_with_map(traced, rs.object_poses(t_s), cfg.scatterer_cell_m,
                                                        self.scenario.seed)
            handle = (sp, src, traced, cell_of, n_direct, len(merged))
            parts.append(merged)
        if rs._rcs_solver is not None:
            with self._dr.suspend_grad():
                parts.extend(rs._point_target_paths(self.ray_seed))
        return RadarPaths.concat(parts), handle

    def backward(self, handle, g_a: np.ndarray) -> None:
        """Accumulate dL/dtheta from dL/da [P] of the frame's paths (the mesh part comes first)."""
        if handle is None or not self.params:
            return
        mi, dr = self._mi, self._dr
        sp, src, traced, cell_of, n_direct, n_mesh = handle
        g = np.asarray(g_a[:n_mesh], dtype=np.complex128)
        g_traced = _merge_adjoint(traced, g, cell_of, n_direct)
        flat = np.zeros(np.asarray(sp.a[0]).size, complex)
        flat[src] = g_traced
        scale = float(np.abs(flat).max())
        if scale == 0:
            return
        flat /= scale   # float32 AD: keep the weights near one, undo after
        a_re, a_im = sp.a
        sur = dr.sum(a_re.array * mi.Float(flat.real.astype(np.float32))
                     + a_im.array * mi.Float(flat.imag.astype(np.float32)))
        # the loss is linear in the weights: scale the seed instead of the result
        dr.backward_from(sur * scale)

    def gradients(self) -> dict[str, float]:
        """dL/dtheta accumulated by :meth:`backward` since :meth:`set_values`."""
        dr = self._dr
        return {name: float(np.asarray(dr.grad(v))[0]) for name, v in self.vars.items()}


SAMPLED_DIFFUSE_FRACTION = 0.5   # of the reflections off a fitted material that are sampled diffuse


def _calibration_material_class():
    """A ``RadioMaterial`` that samples its interaction types with fixed probabilities.

    Sionna draws specular vs diffuse with probabilities 1 - S^2 and S^2 and divides by the
    drawn probability, an unbiased estimate of the same field for any proposal. With S in the
    proposal the set of paths jumps whenever S moves (a ray switches type), so the loss is a
    step function of S that a pathwise gradient does not see. Here the proposal is fixed
    (:data:`SAMPLED_DIFFUSE_FRACTION` of the reflections diffuse, probabilities outside the AD
    graph): the paths are the same at every S, their coefficients smooth functions of it (S for a
    diffuse bounce, sqrt(1 - S^2) for a specular one), and the gradient is that of the loss.
    """
    import drjit as dr
    import mitsuba as mi
    import sionna.rt as rt
    from sionna.rt.constants import InteractionType

    global _MATERIAL_CLASS
    if _MATERIAL_CLASS is not None:
        return _MATERIAL_CLASS

    class CalibrationMaterial(rt.RadioMaterial):
        def _event_probabilities(self, r_te, r_tm, t_te, t_tm, enabled_interactions):
            r = dr.detach(dr.square(dr.abs(r_te)) + dr.square(dr.abs(r_tm)))
            t = dr.detach(dr.square(dr.abs(t_te)) + dr.square(dr.abs(t_tm)))
            q = SAMPLED_DIFFUSE_FRACTION
            prs = dr.select(enabled_interactions & InteractionType.SPECULAR > 0, r * (1.0 - q), mi.Float(0.0))
            prd = dr.select(enabled_interactions & InteractionType.DIFFUSE > 0, r * q, mi.Float(0.0))
            pt = dr.select(enabled_interactions & InteractionType.REFRACTION > 0, t, mi.Float(0.0))
            total = prs + prd + pt
            none_int = total <= 0.0
            norm = dr.select(none_int, 1.0, dr.rcp(total))
            return prs * norm, prd * norm, pt * norm, none_int

    _MATERIAL_CLASS = CalibrationMaterial
    return CalibrationMaterial


_MATERIAL_CLASS = None


def _convert_index(sp, traced: RadarPaths) -> np.ndarray:
    """Index into Sionna's flat path arrays of each row of ``traced`` (RadioScene._convert's keep and order)."""
    valid = np.asarray(sp.valid).reshape(-1)
    a = (np.asarray(sp.a[0], dtype=np.float64) + 1j * np.asarray(sp.a[1], dtype=np.float64)).reshape(-1)
    tau = np.asarray(sp.tau, dtype=np.float64).reshape(-1)
    dop = np.asarray(sp.doppler, dtype=np.float64).reshape(-1)
    depth = np.asarray(sp.interactions).shape[0]
    v0 = np.asarray(sp.vertices, dtype=np.float64).reshape(depth, -1, 3)[0]
    keep = np.flatnonzero(valid & (np.abs(a) > 0) & np.isfinite(tau))
    v = v0[keep]
    keep = keep[np.lexsort((v[:, 2], v[:, 1], v[:, 0], a[keep].imag, a[keep].real, dop[keep], tau[keep]))]
    if len(keep) != len(traced) or not np.array_equal(tau[keep], traced.tau_s) or not np.array_equal(
            a[keep], traced.a):
        raise RuntimeError("path order differs from RadioScene._convert; update _convert_index")
    return keep


def _merge_with_map(paths: RadarPaths, poses: dict, cell_m: float, seed: int):
    """merge_diffuse(paths), per row of ``paths`` its merged cell (-1: kept as is), and the kept rows' count."""
    merged, cell_of = merge_diffuse_cells(paths, poses, cell_m, seed)
    return merged, cell_of, int((cell_of < 0).sum())


def _merge_adjoint(paths: RadarPaths, g_merged: np.ndarray, cell_of: np.ndarray, n_direct: int) -> np.ndarray:
    """dL/da of the rays from dL/da of the merged paths: a cell is sqrt(sum |a|^2), real and positive."""
    g = np.zeros(len(paths), complex)
    direct = cell_of < 0
    g[direct] = g_merged[:n_direct]
    if n_direct < len(g_merged):
        cells = g_merged[n_direct:]
        rays = np.flatnonzero(~direct)
        E = np.bincount(cell_of[rays], weights=np.abs(paths.a[rays]) ** 2, minlength=len(cells))
        amp = np.sqrt(E)
        # d sqrt(E) / d(Re a, Im a) = a / sqrt(E); only the real part of the cell's gradient acts
        g[rays] = cells.real[cell_of[rays]] * paths.a[rays] / np.maximum(amp[cell_of[rays]], 1e-300)
    return g
