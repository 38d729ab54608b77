"""Campaign files and their expansion into sequence specs.

A campaign names base scenes and what varies between sequences, as a grid (every
combination of the listed values) and as seeded random draws; see ``docs/campaigns.md``
and ``scenes/campaigns/corner_seeds.toml``. Expansion is a pure function of the file's
bytes and the base scenes' bytes: sequence ``k`` of base ``b``, grid point ``g``, draw ``d``
takes its random values from ``np.random.default_rng([campaign seed, b, g, d])`` (PCG64,
the same numbers on every machine), so the same file gives the same specs everywhere.

A sequence's name is ``<base>-<10 hex digits of its spec's SHA-256>``: changing one value
changes the name (and store) of exactly the sequences it enters, and nothing else.
"""

from __future__ import annotations

import enum
import fnmatch
import hashlib
import itertools
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from simtest.campaign.geometry import (
    GEOMETRY_STREAM,
    MAX_INSTANCES,
    MAX_OBJECT_SHIFT_M,
    Vary,
    draw_instance,
    static_objects,
)
from simtest.config import NAME_RE, Table, read_toml_bytes
from simtest.errors import ScenarioError
from simtest.scenario import limits as L
from simtest.scenario.rig import ACTOR_KINDS

#: campaign-only bounds (the scene loader checks the rest of every written scene)
MAX_EGO_SHIFT_M = 50.0       # sideways shift of the ego's path: a few lanes or a street's width
MAX_MOUNT_HEIGHT_M = 5.0     # radar mount above the ego origin (the ground): a truck's roof
MAX_SPEED_SCALE = 10.0


@dataclass(frozen=True)
class Key:
    """What a varied key takes: ``kind`` float, int, name (a preset) or choice (one of ``choices``).

    ``named``: the key is a table of NAME -> values (``scattering.NAME``, ``actor_kind.NAME``).
    """

    kind: str
    lo: float | None = None
    hi: float | None = None
    unit: str = ""
    positive: bool = False
    choices: tuple[str, ...] = ()
    named: bool = False


#: keys that may vary, with what each takes (``docs/campaigns.md``; effects in ``variant.py``). The order
#: is that of the grid axes and of the random draws: new keys go at the end, so that a campaign file keeps
#: its sequences.
KEYS: dict[str, Key] = {
    "ego_speed_mps": Key("float", 0.0, L.MAX_SPEED_MPS, "m/s"),
    "seed": Key("int", 0, L.MAX_SEED),
    "radar_preset": Key("name"),
    "imu_preset": Key("name"),
    "actor_speed_scale": Key("float", 0.0, MAX_SPEED_SCALE),
    "scattering": Key("float", 0.0, 1.0, named=True),
    "ego_heading_deg": Key("float", -180.0, 180.0, "deg"),
    "ego_lateral_m": Key("float", -MAX_EGO_SHIFT_M, MAX_EGO_SHIFT_M, "m"),
    "actors_count": Key("int", 0, L.MAX_OBJECTS),
    "actor_kind": Key("choice", choices=ACTOR_KINDS, named=True),
    "traffic_vehicles": Key("int", 0, L.MAX_TRAFFIC_VEHICLES),
    "traffic_density": Key("float", None, 100.0, positive=True),
    "radar_height_m": Key("float", 0.0, MAX_MOUNT_HEIGHT_M, "m"),
    "radar_yaw_deg": Key("float", -180.0, 180.0, "deg"),
    "radar_pitch_deg": Key("float", -90.0, 90.0, "deg"),
    "start_offset_s": Key("float", 0.0, L.MAX_DURATION_S, "s"),
}
VARIED = tuple(KEYS)

MAX_SEQUENCES = 100_000


class SplitRule(enum.StrEnum):
    NONE = "none"          # everything in train
    GEOMETRY = "geometry"  # by base scene
    SEED = "seed"          # by scene seed
    EXPLICIT = "explicit"  # by sequence name


SPLITS = ("train", "validation", "test")


@dataclass(frozen=True)
class Base:
    """A ``[[base]]``: its scene, and optionally its own frame count and draw count and its geometry instances."""

    name: str
    scene: Path  # absolute
    frames: int | None = None       # None: the campaign's
    draws: int | None = None        # None: the [random] draws
    instances: int = 0              # 0: the base scene's own geometry, no instance header
    vary: tuple[Vary, ...] = ()


@dataclass(frozen=True)
class SequenceSpec:
    """One sequence of a campaign: a base scene and the values that vary (None: the scene's own)."""

    name: str
    base: str
    scene: str                    # base scene path, as written in the campaign (relative to it)
    frames: int | None
    values: dict[str, Any] = field(default_factory=dict)
    split: str = "train"
    geometry: dict[str, Any] | None = None  # {"instance": k, "objects": edits} of a base with instances

    def to_dict(self) -> dict[str, Any]:
        out = {"name": self.name, "base": self.base, "scene": self.scene, "frames": self.frames,
               "values": self.values, "split": self.split}
        if self.geometry is not None:
            out["geometry"] = self.geometry
        return out


@dataclass(frozen=True)
class Campaign:
    name: str
    description: str
    seed: int
    source: Path
    sha256: str
    bases: tuple[Base, ...]
    sequences: tuple[SequenceSpec, ...]


def _values_list(t: Table, key: str, reader) -> list:
    raw = t.raw(key)
    if not isinstance(raw, list) or not raw:
        t.fail("must be a non-empty list of values (a grid axis)", key)
    return [reader(Table({"v": v}, t.file, f"{t.path}.{key}[{i}]"), "v") for i, v in enumerate(raw)]


def _read_value(t: Table, key: str, spec: Key):
    """One value of a varied key described by ``spec`` from ``t[key]``."""
    if spec.kind == "float":
        return t.float(key, min=spec.lo, max=spec.hi, positive=spec.positive, unit=spec.unit)
    if spec.kind == "int":
        return t.int(key, min=int(spec.lo), max=int(spec.hi), unit=spec.unit)
    if spec.kind == "choice":
        return t.str(key, choices=spec.choices)
    return t.name(key)


def _names(t: Table) -> list[str]:
    """The keys of table ``t`` (object, actor or material names), sorted; each must be a valid name."""
    for key in t._data:
        if not NAME_RE.fullmatch(key):
            t.fail(f"{key!r} is not an object, actor or material name")
    return sorted(t._data)


def _read_keys(t: Table, read) -> list:
    """``read(table, key, value key, spec)`` for every varied key of ``t`` in :data:`KEYS` order."""
    out = []
    for key, spec in KEYS.items():
        t.raw(key, None)  # known keys, for the hint of a misspelt one
        if not t.has(key):
            continue
        if spec.named:
            sub = t.table(key)
            for name in _names(sub):
                out.append(read(sub, name, f"{key}.{name}", spec))
            sub.done()
        else:
            out.append(read(t, key, key, spec))
    t.done()
    return out


def _read_grid(t: Table) -> list[tuple[str, list]]:
    """Grid axes in :data:`KEYS` order: [(value key, values)]; a named key gives one axis per name."""
    return _read_keys(t, lambda tt, k, vk, spec: (vk, _values_list(tt, k, lambda t2, k2: _read_value(t2, k2, spec))))


@dataclass(frozen=True)
class _Draw:
    key: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()
    integer: bool = False

    def sample(self, rng: np.random.Generator):
        if self.choices:
            return self.choices[int(rng.integers(len(self.choices)))]
        if self.integer:
            return int(rng.integers(int(self.lo), int(self.hi), endpoint=True))
        return float(rng.uniform(self.lo, self.hi))


def _read_draw(t: Table, key: str, value_key: str, spec: Key) -> _Draw:
    d = t.table(key, required=True)
    if spec.kind in ("name", "choice"):
        choices = tuple(_values_list(d, "choices", lambda tt, k: _read_value(tt, k, spec)))
        d.done()
        return _Draw(value_key, choices=choices)
    lo, hi = _read_value(d, "min", spec), _read_value(d, "max", spec)
    if hi < lo:
        d.fail(f"max ({hi:g}) must be >= min ({lo:g})", "max")
    d.done()
    return _Draw(value_key, lo, hi, integer=spec.kind == "int")


def _read_random(t: Table) -> tuple[int, list[_Draw]]:
    count = t.int("draws", 1, min=1, max=MAX_SEQUENCES)
    return count, _read_keys(t, _read_draw)


def _spec_name(base: str, frames: int | None, values: dict[str, Any], geometry: dict[str, Any] | None = None) -> str:
    spec: dict[str, Any] = {"base": base, "frames": frames, "values": values}
    if geometry is not None:
        spec["geometry"] = geometry
    text = json.dumps(spec, sort_keys=True)
    return f"{base[:48]}-{hashlib.sha256(text.encode()).hexdigest()[:10]}"


def _assign_splits(top: Table, seqs: list[SequenceSpec], bases: tuple[Base, ...]) -> list[SequenceSpec]:
    s = top.table("split")
    rule = SplitRule(s.str("by", "none", choices=tuple(r.value for r in SplitRule)))
    groups: dict[str, set] = {}
    if rule is SplitRule.NONE:
        s.done()
        return seqs
    names = {b.name for b in bases} if rule is SplitRule.GEOMETRY else {q.name for q in seqs}
    for split in ("validation", "test") + (("train",) if rule is SplitRule.EXPLICIT else ()):
        if rule is SplitRule.SEED:
            groups[split] = set(s.raw(split, []) and _values_list(s, split, lambda tt, k: tt.int(k, min=0)))
            seeds = {q.values["seed"] for q in seqs if "seed" in q.values}
            for n in sorted(groups[split] - seeds if seeds else ()):  # no varied seed: refused below
                s.fail(f"seed {n} is the seed of no sequence (seeds: {', '.join(map(str, sorted(seeds)[:8]))}"
                       f"{', ...' if len(seeds) > 8 else ''}; see simtest campaign --dry-run)", split)
        else:
            groups[split] = set(s.raw(split, []) and _values_list(s, split, lambda tt, k: tt.name(k)))
            for n in sorted(groups[split] - names):
                what = "base" if rule is SplitRule.GEOMETRY else "sequence"
                s.fail(f"unknown {what} {n!r} (known: {', '.join(sorted(names)[:8])}"
                       f"{', ...' if len(names) > 8 else ''}; see simtest campaign --dry-run)", split)
    s.done()
    for a, b in itertools.combinations(groups, 2):
        if both := groups[a] & groups[b]:
            s.fail(f"{sorted(both)[0]!r} is in both '{a}' and '{b}'; put it in one split")
    out = []
    for q in seqs:
        key = {SplitRule.GEOMETRY: q.base, SplitRule.SEED: q.values.get("seed"),
               SplitRule.EXPLICIT: q.name}[rule]
        if rule is SplitRule.SEED and key is None:
            s.fail(f"by = \"seed\" needs 'seed' among the varied keys ([grid] or [random]); sequence {q.name} "
                   "has the scene's own seed", "by")
        split = next((g for g in ("validation", "test", "train") if key in groups.get(g, ())), None)
        if split is None:
            if rule is SplitRule.EXPLICIT:
                s.fail(f"sequence {q.name!r} is in no split; list it under train, validation or test")
            split = "train"
        out.append(SequenceSpec(q.name, q.base, q.scene, q.frames, q.values, split, q.geometry))
    return out


def _check_base_scene(bt: Table, scene: Path, rel: str) -> None:
    """Refuse a ``[[base]] scene`` that is not a TOML scene file (the scene loader checks the rest of each variant)."""
    try:
        doc, _ = read_toml_bytes(scene)
    except ScenarioError as exc:
        bt.fail(f"{exc}; give a scene file (scenes/*.toml)", "scene")
    missing = [t for t in ("scene", "frames") if not isinstance(doc.get(t), dict)]
    if not isinstance(doc.get("radar"), dict) and not isinstance(doc.get("sensors"), dict):
        missing.append("radar")  # the loader wants [radar] or [ego] with [sensors.radar]
    if missing:
        tables = [f"[{t}]" for t in missing]
        listed = ", ".join(tables[:-1]) + " or " + tables[-1] if len(tables) > 1 else tables[0]
        bt.fail(f"{rel!r} is not a scene file: it has no {listed} table; "
                "give a scene file (scenes/*.toml)", "scene")


def _read_vary(vt: Table, statics: list[str], rel: str) -> Vary:
    """One ``[[base.vary]]`` table, its patterns checked against the base scene's static objects."""
    from simtest.scenario.materials import itu_ranges_ghz

    raw = vt.raw("objects")
    if not isinstance(raw, list) or not raw or not all(isinstance(p, str) and p for p in raw):
        vt.fail("must be a non-empty list of object names or patterns (e.g. [\"desk_*\"])", "objects")
    for p in raw:
        if not any(fnmatch.fnmatchcase(n, p) for n in statics):
            vt.fail(f"{p!r} matches no static object of {rel!r} (static objects: {', '.join(statics[:8])}"
                    f"{', ...' if len(statics) > 8 else ''})", "objects")
    offset = None
    if vt.has("offset_m"):
        offset = tuple(vt.vec("offset_m", 3))
        for i, d in enumerate(offset):
            if not 0.0 <= d <= MAX_OBJECT_SHIFT_M:
                vt.fail(f"component {i} is {d:g} m; each must lie in [0, {MAX_OBJECT_SHIFT_M:g}] m (a shift drawn "
                        "in +- it)", "offset_m")
    yaw = vt.float("yaw_deg", min=0.0, max=180.0, unit="deg") if vt.has("yaw_deg") else None
    materials: tuple[str, ...] = ()
    if vt.has("materials"):
        known = itu_ranges_ghz()
        materials = tuple(_values_list(vt, "materials", lambda tt, k: tt.str(k, choices=tuple(sorted(known)))
                                       if known else tt.str(k)))
    scattering = None
    if vt.has("scattering"):
        st = vt.table("scattering")
        lo, hi = st.float("min", min=0.0, max=1.0), st.float("max", min=0.0, max=1.0)
        if hi < lo:
            st.fail(f"max ({hi:g}) must be >= min ({lo:g})", "max")
        st.done()
        scattering = (lo, hi)
    keep = vt.float("keep", min=0.0, max=1.0) if vt.has("keep") else None
    vt.done()
    if offset is None and yaw is None and not materials and scattering is None and keep is None:
        vt.fail("varies nothing; give offset_m, yaw_deg, materials, scattering or keep")
    return Vary(tuple(raw), offset, yaw, materials, scattering, keep)


def _read_base_geometry(bt: Table, scene: Path, rel: str) -> tuple[int, tuple[Vary, ...]]:
    """``instances`` and the ``[[base.vary]]`` tables of a ``[[base]]``."""
    instances = bt.int("instances", 0, min=0, max=MAX_INSTANCES)
    varies: tuple[Vary, ...] = ()
    if bt.has("vary"):
        doc, _ = read_toml_bytes(scene)
        statics = static_objects(doc)
        varies = tuple(_read_vary(vt, statics, rel) for vt in bt.tables("vary", max_count=100))
        if not instances:
            bt.fail("[[base.vary]] needs instances = N (how many geometry instances to draw)", "instances")
    if instances > 1 and not varies:
        bt.fail(f"instances = {instances} without [[base.vary]] would repeat one geometry; add a [[base.vary]] table "
                "or set instances = 1", "instances")
    return instances, varies


def subset(campaign: Campaign, bases: list[str] | None = None, *, frames: int | None = None,
           per_base: int | None = None) -> Campaign:
    """A smaller campaign: the sequences of ``bases`` (None: every base), the first ``per_base`` of each (None:
    all), each with ``frames`` radar frames (None: its own). Sequences whose frame count changes are renamed as
    the expansion names them, so a shortened drive never shares a store with the full one."""
    known = [b.name for b in campaign.bases]
    for n in bases or ():
        if n not in known:
            raise ScenarioError(f"{campaign.source}: [[base]] no base named {n!r} (bases: {', '.join(known)})")
    keep = [b for b in campaign.bases if bases is None or b.name in bases]
    seqs: list[SequenceSpec] = []
    for b in keep:
        mine = [q for q in campaign.sequences if q.base == b.name][:per_base]
        for q in mine:
            f = frames or q.frames
            seqs.append(SequenceSpec(_spec_name(q.base, f, q.values, q.geometry), q.base, q.scene, f, q.values,
                                     q.split, q.geometry))
    return Campaign(campaign.name, campaign.description, campaign.seed, campaign.source, campaign.sha256,
                    tuple(keep), tuple(seqs))


def load_campaign(path: str | Path) -> Campaign:
    """Read, validate and expand a campaign file; every mistake is one :class:`ScenarioError` line."""
    path = Path(path)
    data, raw = read_toml_bytes(path)
    top = Table(data, path)
    c = top.table("campaign", required=True)
    name, description = c.name("name"), c.str("description", "")
    seed = c.int("seed", 0, min=0, max=L.MAX_SEED)
    frames = c.int("frames", 0, min=0, max=L.MAX_FRAMES) or None
    c.done()
    bases = []
    for bt in top.tables("base", max_count=1000):
        rel = bt.str("scene")
        scene = (path.parent / rel).resolve()
        if not scene.is_file():
            bt.fail(f"scene file {rel!r} not found (paths are relative to the campaign file)", "scene")
        _check_base_scene(bt, scene, rel)
        bname = bt.name("name", scene.stem)
        if any(b.name == bname for b, _ in bases):
            bt.fail(f"base name {bname!r} is used twice; give each [[base]] its own name", "name")
        bframes = bt.int("frames", None, min=1, max=L.MAX_FRAMES) if bt.has("frames") else None
        bdraws = bt.int("draws", None, min=1, max=MAX_SEQUENCES) if bt.has("draws") else None
        instances, varies = _read_base_geometry(bt, scene, rel)
        bt.done()
        bases.append((Base(bname, scene, bframes, bdraws, instances, varies), rel))
    if not bases:
        top.fail("needs at least one [[base]] with scene = \"...\"")
    axes = _read_grid(top.table("grid"))
    n_draws, draws = _read_random(top.table("random")) if top.has("random") else (1, [])
    grid = list(itertools.product(*[v for _, v in axes]))
    total = sum(len(grid) * (b.draws or n_draws) * max(1, b.instances) for b, _ in bases)
    if total > MAX_SEQUENCES:
        top.fail(f"expands to {total} sequences, more than the limit of {MAX_SEQUENCES}")
    seqs: list[SequenceSpec] = []
    seen: dict[str, int] = {}
    for bi, (base, rel) in enumerate(bases):
        bframes = base.frames or frames
        b_draws = base.draws or n_draws
        if base.instances:
            with open(base.scene, "rb") as fh:
                statics = static_objects(tomllib.load(fh))
        for ki in range(max(1, base.instances)):
            geometry = None
            if base.instances:
                edits = draw_instance(base.vary, statics, np.random.default_rng([seed, bi, GEOMETRY_STREAM, ki + 1]))
                geometry = {"instance": ki + 1, "objects": edits}
            for gi, point in enumerate(grid):
                for di in range(b_draws):
                    rng = np.random.default_rng([seed, bi, gi, ki * b_draws + di])
                    values = dict(zip([k for k, _ in axes], point))
                    for d in draws:
                        values[d.key] = d.sample(rng)
                    values = {k: values[k] for k in sorted(values)}
                    qname = _spec_name(base.name, bframes, values, geometry)
                    if qname in seen:
                        top.fail(f"sequences {seen[qname]} and {len(seqs)} of base {base.name!r} are identical "
                                 f"({json.dumps(values)}); remove the repeated grid value or draw")
                    seen[qname] = len(seqs)
                    seqs.append(SequenceSpec(qname, base.name, rel, bframes, values, geometry=geometry))
    top_keys_done = _assign_splits(top, seqs, tuple(b for b, _ in bases))
    top.done()
    return Campaign(name, description, seed, path, hashlib.sha256(raw).hexdigest(), tuple(b for b, _ in bases),
                    tuple(top_keys_done))
