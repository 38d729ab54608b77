"""The fit: L-BFGS-B on the named parameters, one simulated step per evaluation.

A step simulates the chosen frames of the scene with the current parameters (rays traced
again, with the same samples: the fitted materials' proposal is fixed), computes the statistics
of :mod:`simtest.calibrate.stats` and the loss against the target's, and its gradient: material parameters from Dr.Jit
(:mod:`simtest.calibrate.solve`), hardware parameters by central differences of the loss with
the step's paths and random draws held fixed. The noise of the fit is drawn from its own seed
(``noise_seed``), not the target's: a simulated target's noise is as unknown to the fit as a
real one's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from simtest.calibrate import stats as st
from simtest.calibrate.params import Kind, Param, hardware_value, material_start, with_hardware
from simtest.calibrate.tail import forward, path_gradient, power_from_cache
from simtest.radar.processing import to_db


@dataclass
class Step:
    loss: float
    terms: dict[str, float]
    grad: dict[str, float]
    stats: dict
    seconds: float
    cpu_seconds: float   # CPU time of this process, all threads (the wall time depends on the machine's load)


@dataclass
class FitResult:
    names: list[str]
    start: dict[str, float]
    fitted: dict[str, float]
    history: list[dict] = field(default_factory=list)   # per iteration: values, loss, terms, grad, seconds
    stats_start: dict = field(default_factory=dict)
    stats_fitted: dict = field(default_factory=dict)
    target: dict = field(default_factory=dict)

    @property
    def seconds_per_iteration(self) -> float:
        """Mean wall time of a step (simulation, loss and gradient)."""
        return float(np.mean([h["seconds"] for h in self.history])) if self.history else math.nan

    @property
    def cpu_seconds_per_iteration(self) -> float:
        return float(np.mean([h["cpu_seconds"] for h in self.history])) if self.history else math.nan


def frame_rng(seed: int, i: int) -> np.random.Generator:
    from simtest.radar.simulator import frame_rng as f

    return f(seed, i)


class Calibrator:
    """Loss and gradient of one scene's simulated frames against target statistics."""

    def __init__(self, scenario, params: list[Param], target: dict, spec: st.StatSpec, times_s: np.ndarray,
                 rays: int | None = None, ray_seed: int = 1, noise_seed: int | None = None):
        from simtest.calibrate.solve import DiffScene

        self.scenario = scenario
        self.params = params
        self.target = target
        self.spec = spec
        self.times_s = np.asarray(times_s, dtype=float)
        self.noise_seed = scenario.seed + 1000 if noise_seed is None else noise_seed
        self.scene = DiffScene(scenario, params, rays=rays, ray_seed=ray_seed)

    def start_values(self, given: dict[str, float | None]) -> dict[str, float]:
        out = {}
        for p in self.params:
            v = given.get(p.name)
            if v is None:
                v = material_start(p, self.scenario) if p.kind is Kind.MATERIAL else hardware_value(
                    self.scenario.radar.preset, p.name)
            out[p.name] = float(v)
        return out

    def _preset(self, values: dict[str, float]):
        hw = {p.name: values[p.name] for p in self.params if p.kind is Kind.HARDWARE}
        return with_hardware(self.scenario.radar.preset, hw) if hw else self.scenario.radar.preset

    def _loss_of_power(self, powers: list[np.ndarray], grad: bool):
        import torch

        db = torch.tensor(np.stack([to_db(p) for p in powers]).astype(np.float64), requires_grad=grad)
        s = st.statistics(db, self.spec)
        total, terms = st.loss(s, self.target, self.spec)
        return db, s, total, terms

    def step(self, values: dict[str, float], gradient: bool = True) -> Step:
        """Loss, terms, gradient (name -> dL/dvalue) and statistics at ``values``."""
        t0, c0 = time.perf_counter(), time.process_time()
        preset = self._preset(values)
        self.scene.set_values(values)
        tails, handles = [], []
        for i, t in enumerate(self.times_s):
            paths, handle = self.scene.trace(float(t))
            tails.append(forward(paths, preset, frame_rng(self.noise_seed, i)))
            handles.append(handle)
        db, s, total, terms = self._loss_of_power([tl.power_w for tl in tails], grad=gradient)
        grad = {}
        if gradient:
            total.backward()
            g_db = db.grad.numpy()
            for i, tl in enumerate(tails):
                # d dB / d P = 10 / (ln 10 P)
                g_p = g_db[i] * 10.0 / (math.log(10.0) * np.maximum(tl.power_w.astype(np.float64), 1e-30))
                self.scene.backward(handles[i], path_gradient(tl, preset, g_p))
            grad.update(self.scene.gradients())
            for p in self.params:
                if p.kind is Kind.HARDWARE:
                    grad[p.name] = self._hardware_fd(p, values, tails)
        return Step(loss=float(total.detach()), terms={k: float(v.detach()) for k, v in terms.items()}, grad=grad,
                    stats=st.as_lists(s), seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - c0)

    def _hardware_fd(self, p: Param, values: dict[str, float], tails) -> float:
        """dL/dvalue by a central difference in the fitted coordinate, paths and draws fixed."""
        u = p.to_u(values[p.name])
        out = []
        for sign in (1, -1):
            v = dict(values)
            v[p.name] = p.from_u(u + sign * p.fd_step)
            preset = self._preset(v)
            powers = [power_from_cache(tl.adc_paths, preset, frame_rng(self.noise_seed, i)) for i, tl in
                      enumerate(tails)]
            out.append(float(self._loss_of_power(powers, grad=False)[2]))
        du = (out[0] - out[1]) / (2 * p.fd_step)
        # chain rule to the value itself (the optimiser works in u)
        return du / (values[p.name] * math.log(10.0)) if p.log else du

    def loss_at(self, values: dict[str, float]) -> float:
        return self.step(values, gradient=False).loss


def fit(cal: Calibrator, start: dict[str, float], iterations: int = 50, lr: float = 1.0, progress: bool = True,
        on_step=None) -> FitResult:
    """L-BFGS-B (scipy) on the parameters, each in its fitted coordinate divided by its scale
    (``lr x param.step``), within its bounds; at most ``iterations`` simulated steps.

    The loss is a deterministic, smooth function of the parameters (fixed ray samples, fixed
    draws: :mod:`simtest.calibrate.solve`), so a quasi-Newton method converges where a
    stochastic-gradient method would crawl; each evaluation is one simulated step with its gradient.
    """
    from scipy.optimize import minimize
    from tqdm import tqdm

    params = cal.params
    scale = np.array([p.step for p in params]) * lr
    res = FitResult(names=[p.name for p in params], start=dict(start), fitted=dict(start), target=cal.target)
    bar = tqdm(total=iterations, desc="calibrate", unit="step", disable=not progress)
    best: dict = {"loss": math.inf}

    def values_of(z: np.ndarray) -> dict[str, float]:
        return {p.name: p.clip(p.from_u(x)) for p, x in zip(params, z * scale)}

    def fun(z: np.ndarray):
        if len(res.history) >= iterations:   # L-BFGS-B checks maxfun between iterations only
            raise _Budget
        values = values_of(z)
        s = cal.step(values, gradient=True)
        it = len(res.history)
        res.history.append({"iteration": it, "values": dict(values), "loss": s.loss, "terms": s.terms,
                            "grad": s.grad, "seconds": s.seconds, "cpu_seconds": s.cpu_seconds})
        if it == 0:
            res.stats_start = s.stats
        if s.loss < best["loss"]:
            best.update(loss=s.loss, values=dict(values), stats=s.stats)
        bar.update(1)
        bar.set_postfix(loss=f"{s.loss:.4g}", **{_label(p): f"{values[p.name]:.4g}" for p in params})
        if on_step is not None:
            on_step(it, values, s)
        # chain rule to z: dL/dz = dL/dvalue dvalue/du du/dz
        g = np.array([s.grad[p.name] * (values[p.name] * math.log(10.0) if p.log else 1.0) for p in params]) * scale
        return s.loss, g

    z0 = np.array([p.to_u(start[p.name]) for p in params]) / scale
    bounds = [(p.to_u(max(p.lo, 1e-300) if p.log else p.lo) / k, p.to_u(p.hi) / k) for p, k in zip(params, scale)]
    try:
        minimize(fun, z0, jac=True, method="L-BFGS-B", bounds=bounds,
                 # stop once a step gains less than 1e-6 of the loss: the medians make it piecewise smooth,
                 # and line searches at a kink would otherwise spend the remaining steps
                 options={"maxfun": iterations, "maxiter": iterations, "ftol": 1e-6, "gtol": 1e-7, "maxls": 6})
    except _Budget:
        pass
    bar.close()
    res.fitted = best["values"]
    res.stats_fitted = best["stats"]
    return res


class _Budget(Exception):
    """The step budget is spent."""


def _label(p: Param) -> str:
    """A short progress-bar label: ``facade_*.S``, ``coupling.level_dbm``."""
    short = {"scattering_coefficient": "S", "permittivity_scale": "eps", "conductivity_scale": "sigma"}
    if p.kind is Kind.MATERIAL:
        return f"{p.pattern}.{short[p.prop]}"
    return ".".join(p.name.split(".")[-2:])


def gradient_check(cal: Calibrator, values: dict[str, float], name: str, h: float) -> dict:
    """The step's gradient of ``name`` against a central difference of the full loss (paths traced again)."""
    s = cal.step(values, gradient=True)
    up, dn = dict(values), dict(values)
    up[name] += h
    dn[name] -= h
    fd = (cal.loss_at(up) - cal.loss_at(dn)) / (2 * h)
    g = s.grad[name]
    return {"name": name, "at": dict(values), "h": h, "gradient": g, "finite_difference": fd,
            "relative_error": abs(g - fd) / max(abs(fd), 1e-300)}

