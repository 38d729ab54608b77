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
import hashlib
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from simtest.config import NAME_RE, Table, read_toml_bytes
from simtest.scenario import limits as L

#: keys that may vary, with what each takes (``docs/campaigns.md``)
VARIED = ("ego_speed_mps", "seed", "radar_preset", "imu_preset", "actor_speed_scale", "scattering")

MAX_SEQUENCES = 100_000


class SplitRule(enum.StrEnum):
    NONE = "none"          # everything in train
    GEOMETRY = "geometry"  # by base scene
    SEED = "seed"          # by scene seed
    EXPLICIT = "explicit"  # by sequence name


SPLITS = ("train", "validation", "test")


@dataclass(frozen=True)
class Base:
    name: str
    scene: Path  # absolute


@dataclass(frozen=True)
class SequenceSpec:
    """One sequence of a campaign: a base scene and the values that vary (None: the scene's own)."""

    name: str
    base: str
    scene: str                    # base scene path, as written in the campaign (relative to it)
    frames: int | None
    values: dict[str, Any] = field(default_factory=dict)
    split: str = "train"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "base": self.base, "scene": self.scene, "frames": self.frames,
                "values": self.values, "split": self.split}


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


def _read_value(t: Table, key: str, kind: str):
    """One value of varied key ``kind`` from ``t[key]``."""
    if kind == "ego_speed_mps":
        return t.float(key, min=0.0, max=L.MAX_SPEED_MPS, unit="m/s")
    if kind == "seed":
        return t.int(key, min=0, max=L.MAX_SEED)
    if kind in ("radar_preset", "imu_preset"):
        return t.name(key)
    if kind == "actor_speed_scale":
        return t.float(key, min=0.0, max=10.0)
    if kind == "scattering_one":
        return t.float(key, min=0.0, max=1.0)
    raise AssertionError(kind)


def _names(t: Table) -> list[str]:
    """The keys of table ``t`` (object, actor or material names), sorted; each must be a valid name."""
    for key in t._data:
        if not NAME_RE.fullmatch(key):
            t.fail(f"{key!r} is not an object, actor or material name")
    return sorted(t._data)


def _read_grid(t: Table) -> list[tuple[str, list]]:
    """Grid axes in file order: [(key, values)]; ``scattering`` gives one axis per name."""
    axes: list[tuple[str, list]] = []
    for key in VARIED:
        t.raw(key, None)  # known keys, for the hint of a misspelt one
        if not t.has(key):
            continue
        if key == "scattering":
            sc = t.table(key)
            for name in _names(sc):
                axes.append((f"scattering.{name}", _values_list(sc, name, lambda tt, k: _read_value(tt, k,
                                                                                               "scattering_one"))))
            sc.done()
        else:
            axes.append((key, _values_list(t, key, lambda tt, k, kind=key: _read_value(tt, k, kind))))
    t.done()
    return axes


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


def _read_draw(t: Table, key: str, kind: str) -> _Draw:
    d = t.table(key, required=True)
    if kind in ("radar_preset", "imu_preset"):
        choices = tuple(_values_list(d, "choices", lambda tt, k: _read_value(tt, k, kind)))
        d.done()
        return _Draw(key, choices=choices)
    lo, hi = _read_value(d, "min", kind), _read_value(d, "max", kind)
    if hi < lo:
        d.fail(f"max ({hi:g}) must be >= min ({lo:g})", "max")
    d.done()
    return _Draw(key, lo, hi, integer=kind == "seed")


def _read_random(t: Table) -> tuple[int, list[_Draw]]:
    count = t.int("draws", 1, min=1, max=MAX_SEQUENCES)
    draws: list[_Draw] = []
    for key in VARIED:
        t.raw(key, None)
        if not t.has(key):
            continue
        if key == "scattering":
            sc = t.table(key)
            for name in _names(sc):
                dd = _read_draw(sc, name, "scattering_one")
                draws.append(_Draw(f"scattering.{name}", dd.lo, dd.hi))
            sc.done()
        else:
            draws.append(_read_draw(t, key, key))
    t.done()
    return count, draws


def _spec_name(base: str, frames: int | None, values: dict[str, Any]) -> str:
    text = json.dumps({"base": base, "frames": frames, "values": values}, sort_keys=True)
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
        out.append(SequenceSpec(q.name, q.base, q.scene, q.frames, q.values, split))
    return out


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
        bname = bt.name("name", scene.stem)
        if any(b.name == bname for b in bases):
            bt.fail(f"base name {bname!r} is used twice; give each [[base]] its own name", "name")
        bt.done()
        bases.append((Base(bname, scene), rel))
    if not bases:
        top.fail("needs at least one [[base]] with scene = \"...\"")
    axes = _read_grid(top.table("grid"))
    n_draws, draws = _read_random(top.table("random")) if top.has("random") else (1, [])
    grid = list(itertools.product(*[v for _, v in axes]))
    total = len(bases) * len(grid) * n_draws
    if total > MAX_SEQUENCES:
        top.fail(f"expands to {total} sequences, more than the limit of {MAX_SEQUENCES}")
    seqs: list[SequenceSpec] = []
    seen: dict[str, int] = {}
    for bi, (base, rel) in enumerate(bases):
        for gi, point in enumerate(grid):
            for di in range(n_draws):
                rng = np.random.default_rng([seed, bi, gi, di])
                values = dict(zip([k for k, _ in axes], point))
                for d in draws:
                    values[d.key] = d.sample(rng)
                values = {k: values[k] for k in sorted(values)}
                qname = _spec_name(base.name, frames, values)
                if qname in seen:
                    top.fail(f"sequences {seen[qname]} and {len(seqs)} of base {base.name!r} are identical "
                             f"({json.dumps(values)}); remove the repeated grid value or draw")
                seen[qname] = len(seqs)
                seqs.append(SequenceSpec(qname, base.name, rel, frames, values))
    top_keys_done = _assign_splits(top, seqs, tuple(b for b, _ in bases))
    top.done()
    return Campaign(name, description, seed, path, hashlib.sha256(raw).hexdigest(), tuple(b for b, _ in bases),
                    tuple(top_keys_done))
