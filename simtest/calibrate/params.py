"""Calibration parameters by name: what each one is, its bounds and step, and how it is applied.

Material parameters (gradient from Dr.Jit through Sionna's path solver):

- ``materials.<itu>.<prop>``: every mesh object whose ``material`` is the ITU material ``<itu>``;
- ``objects.<glob>.<prop>``: the mesh objects whose name matches ``<glob>`` (fnmatch: ``facade_*``),
  one value shared by all of them;

with ``<prop>`` one of ``scattering_coefficient`` (S in [0.001, 0.999]), ``permittivity_scale`` and
``conductivity_scale`` (factors on the ITU-R P.2040 values at the carrier).

Hardware parameters of the preset (numpy; gradient by central finite differences of the loss,
the paths held fixed and every random draw repeated, so the difference is smooth):

- ``preset.noise_figure_db``;
- ``hardware.coupling.level_dbm``: the strongest coupling tap's level, the others keep their
  offsets to it; ``hardware.coupling.jitter_rad``;
- ``hardware.interference.level_db``, ``hardware.phase_noise.freq_jitter_hz``;
- ``hardware.if_filter.highpass_hz``, ``hardware.if_filter.lowpass_hz`` (fitted in log10);
- ``hardware.iq.image_rejection_db``.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
from dataclasses import dataclass
from enum import Enum

from simtest.errors import UsageError


class Kind(Enum):
    MATERIAL = "material"   # Dr.Jit gradient
    HARDWARE = "hardware"   # finite differences


MATERIAL_PROPS = {
    # prop: (lower, upper, scale at --lr 1, fitted in log10)
    "scattering_coefficient": (1e-3, 0.999, 0.03, False),   # S = 0 leaves no diffuse path to learn from
    "permittivity_scale": (0.2, 5.0, 0.03, True),
    "conductivity_scale": (0.01, 100.0, 0.05, True),
}


@dataclass(frozen=True)
class _Hw:
    lo: float
    hi: float
    step: float          # scale of the fitted coordinate at --lr 1 (log10 units for ``log``)
    fd_step: float       # central-difference half step, same unit
    log: bool = False


HARDWARE = {
    "preset.noise_figure_db": _Hw(0.0, 50.0, 0.5, 0.05),
    "hardware.coupling.level_dbm": _Hw(-200.0, 30.0, 1.5, 0.1),
    "hardware.coupling.jitter_rad": _Hw(0.0, math.pi, 0.03, 0.005),
    "hardware.interference.level_db": _Hw(-60.0, 30.0, 0.5, 0.05),
    "hardware.phase_noise.freq_jitter_hz": _Hw(0.0, 1e9, 2e4, 2e3),
    "hardware.if_filter.highpass_hz": _Hw(1e3, 1e10, 0.02, 0.002, log=True),
    "hardware.if_filter.lowpass_hz": _Hw(1e3, 1e11, 0.02, 0.002, log=True),
    "hardware.iq.image_rejection_db": _Hw(0.0, 200.0, 0.5, 0.05),
}


@dataclass(frozen=True)
class Param:
    """One fitted parameter. ``u`` is its fitted coordinate: the value, or log10 of it."""

    name: str
    kind: Kind
    lo: float
    hi: float
    step: float
    log: bool = False
    fd_step: float = 0.0
    group: str = ""      # material: "materials" or "objects"
    pattern: str = ""    # material: the ITU name or the object glob
    prop: str = ""       # material: the property

    def to_u(self, value: float) -> float:
        return math.log10(value) if self.log else value

    def from_u(self, u: float) -> float:
        return 10.0 ** u if self.log else u

    def clip(self, value: float) -> float:
        return min(max(value, self.lo), self.hi)

    def matches(self, obj) -> bool:
        """Material parameters: does it apply to the scenario object ``obj``?"""
        if self.group == "materials":
            return obj.material == self.pattern
        return fnmatch.fnmatchcase(obj.name, self.pattern)


def parse_param(name: str) -> Param:
    """A parameter from its name (module doc); UsageError naming the fix otherwise."""
    if name in HARDWARE:
        h = HARDWARE[name]
        return Param(name=name, kind=Kind.HARDWARE, lo=h.lo, hi=h.hi, step=h.step, log=h.log, fd_step=h.fd_step)
    parts = name.split(".")
    if len(parts) >= 3 and parts[0] in ("materials", "objects"):
        prop = parts[-1]
        pattern = ".".join(parts[1:-1])
        if prop in MATERIAL_PROPS:
            lo, hi, step, log = MATERIAL_PROPS[prop]
            return Param(name=name, kind=Kind.MATERIAL, lo=lo, hi=hi, step=step, log=log, group=parts[0],
                         pattern=pattern, prop=prop)
        raise UsageError(f"--params {name}: unknown material property '{prop}'; use one of "
                         f"{', '.join(MATERIAL_PROPS)}")
    raise UsageError(f"--params {name}: unknown parameter; use materials.<itu>.<prop>, objects.<glob>.<prop> "
                     f"or one of {', '.join(HARDWARE)} (docs/calibration.md)")


def parse_params(text: str) -> list[tuple[Param, float | None]]:
    """``NAME[=START],...`` -> [(Param, start or None)]."""
    out, seen = [], set()
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        name, _, start = item.partition("=")
        p = parse_param(name.strip())
        if p.name in seen:
            raise UsageError(f"--params: '{p.name}' given twice")
        seen.add(p.name)
        value = None
        if start:
            try:
                value = float(start)
            except ValueError:
                raise UsageError(f"--params {item}: the start value must be a number") from None
            if not p.lo <= value <= p.hi:
                raise UsageError(f"--params {item}: {value:g} lies outside [{p.lo:g}, {p.hi:g}]")
        out.append((p, value))
    if not out:
        raise UsageError("--params: give at least one parameter")
    return out


def material_objects(p: Param, scenario) -> list:
    """The scenario's mesh objects a material parameter applies to (UsageError when none)."""
    objs = [o for o in scenario.objects if getattr(o, "material", None) is not None and p.matches(o)]
    if not objs:
        raise UsageError(f"--params {p.name}: matches no mesh object of scene '{scenario.name}'; its objects: "
                         f"{', '.join(o.name for o in scenario.objects)}")
    return objs


def material_start(p: Param, scenario) -> float:
    """The scene's value of a material parameter (the mean over its objects for S; scales start at 1)."""
    if p.prop == "scattering_coefficient":
        objs = material_objects(p, scenario)
        return float(sum(o.scattering_coefficient for o in objs) / len(objs))
    return 1.0


def _coupling(preset, name):
    hw = preset.hardware
    if hw is None or hw.coupling is None:
        raise UsageError(f"--params {name}: preset '{preset.name}' has no [hardware.coupling] table")
    return hw.coupling


def _part(preset, name, attr):
    hw = preset.hardware
    part = None if hw is None else getattr(hw, attr)
    if part is None:
        raise UsageError(f"--params {name}: preset '{preset.name}' has no [hardware.{attr}] table")
    return part


def hardware_value(preset, name: str) -> float:
    """The preset's value of a hardware parameter."""
    if name == "preset.noise_figure_db":
        return preset.noise_figure_db
    if name == "hardware.coupling.level_dbm":
        return max(_coupling(preset, name).levels_dbm)
    if name == "hardware.coupling.jitter_rad":
        return _coupling(preset, name).jitter_rad
    _, attr, field = name.split(".")
    part = _part(preset, name, attr)
    value = getattr(part, field)
    if value is None:
        raise UsageError(f"--params {name}: preset '{preset.name}' does not set {field} in [hardware.{attr}]")
    return float(value)


def with_hardware(preset, values: dict[str, float]):
    """A copy of ``preset`` with the hardware parameters ``values`` (name -> value) set."""
    hw = preset.hardware
    for name, v in values.items():
        if name == "preset.noise_figure_db":
            preset = dataclasses.replace(preset, noise_figure_db=float(v))
            continue
        hw = preset.hardware
        if name == "hardware.coupling.level_dbm":
            c = _coupling(preset, name)
            shift = float(v) - max(c.levels_dbm)
            part = dataclasses.replace(c, levels_dbm=tuple(x + shift for x in c.levels_dbm))
            preset = dataclasses.replace(preset, hardware=dataclasses.replace(hw, coupling=part))
            continue
        _, attr, field = name.split(".")
        part = dataclasses.replace(_part(preset, name, attr), **{field: float(v)})
        preset = dataclasses.replace(preset, hardware=dataclasses.replace(hw, **{attr: part}))
    return preset
