"""The project's frozen split: every simulated sequence, once, in train, validation or test.

The split is data, ``scenes/splits/frozen.toml`` (its header documents the keys); this module
reads it strictly (unknown keys, a bad split name or study, a duplicate name, a missing scene
file: one :class:`SplitError` line naming the file and the key) and gives each sequence

* its scene document: the scene file as simulated, i.e. an ego-moving radar + IMU drive made by
  :func:`mmemp.scenes.ego_variant` where the entry has an ``ego`` table, else the scene
  file itself with the entry's seed and frame count applied;
* its **scene hash**: the sha256 that ``simtest generate`` records as ``scene_sha256`` in the
  store manifest (:attr:`simtest.scenario.loader.Scenario.sha256`, the hash of the scene file's
  bytes). A plain sequence's seed override is not part of it (the manifest records the seed
  apart), so two seeds of one file share a scene hash;
* its **static-world hash** (:attr:`Sequence.static_world_hash`, also ``geometry_hash``): sha256 over the
  static ``[[objects]]`` (zero velocity) and the shapes its ``[[include]]`` tables bring in, as the scene
  loader parsed them: shape, pose, size, material and scattering parameters, mesh bytes, the included
  shape's node and transform; the scene's name and seed, object names and order, moving objects,
  ``[[actors]]``, ``[traffic]``, the ego and the sensors are left out. Two sequences with one static-world
  hash drive through the same static world. Scene hashes of ego drives always differ (``ego_variant``
  writes the sequence name into the file), so the leak check never relies on them for geometry;
* its geometry **family** (:attr:`Sequence.family`): the base template its static world comes from. An
  entry may name it (``family = "..."``); otherwise a scene file written as a procedural variant of a
  template (its first line ``# Variant K of scenes/BASE.toml ...``, the generator study's variants) is
  of family ``BASE``, and any other scene file is its own family (its file stem). Procedural variants of
  one template are one family: they share streets, facades and materials, moved.

**Seen and unseen.** A test sequence is scored with the models of the studies in :data:`SCORED_WITH` (its
own study's and the shipped networks'); it is ``unseen`` (:meth:`Split.geometry_status`) when no train or
validation sequence of those studies shares its family or its static-world hash, ``seen`` otherwise. The
``unseen`` flag of an entry is a declaration; :meth:`Split.leaks` reports every test sequence declared
unseen that is seen.

Used by the studies' data steps (:func:`mmemp.studies.common.split_stores`), the reports' seen / unseen
category and ``tests/test_split.py`` (no test scene in train or validation; the sequences declared ``unseen``
share neither family nor static world with a train or validation sequence they are scored against).
"""

from __future__ import annotations

import enum
import math
import re
import tempfile
import tomllib
import warnings
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from mmemp.errors import MmempError
from simtest.scenario.identity import family_of, static_world_hash

__all__ = ["DEFAULT_SPLIT", "SCORED_WITH", "EgoDrive", "Sequence", "Split", "SplitError", "Subset", "Use", "family_of",
           "load_split"]

DEFAULT_SPLIT = Path(__file__).resolve().parents[1] / "scenes" / "splits" / "frozen.toml"


class SplitError(MmempError):
    """The split file is invalid; the message names the file, the key and the fix."""


class Subset(enum.Enum):
    """Which part of the split a sequence belongs to."""

    TRAIN = "train"
    VALIDATION = "validation"
    TEST = "test"


class Use(enum.Enum):
    """The study that simulates a sequence."""

    REFINE = "refine"          # scene flow, ghost classifier, refinement report
    PER_OBJECT = "per_object"  # Algorithm 1's per-object neighbourhoods (camera drives)
    GENERATOR = "generator"    # the RDM -> point-cloud network
    MAIN = "main"              # scripts/demo.sh


#: the studies whose train / validation drives fitted a model a test drive of this study is scored with: its own,
#: and the shipped networks' (the flow network, the ghost classifier and generator_rdm.pt were trained on the
#: refinement drives; the per-object and main drives are refined and enhanced with them)
SCORED_WITH: dict[Use, frozenset[Use]] = {
    Use.REFINE: frozenset({Use.REFINE}),
    Use.GENERATOR: frozenset({Use.GENERATOR, Use.REFINE}),
    Use.PER_OBJECT: frozenset({Use.PER_OBJECT, Use.REFINE, Use.GENERATOR}),
    Use.MAIN: frozenset({Use.REFINE, Use.GENERATOR}),
}

@dataclass(frozen=True)
class EgoDrive:
    """The :func:`~mmemp.scenes.ego_variant` keywords of an ego drive; SI units, world frame."""

    speed_mps: float
    start_xy_m: tuple[float, float] = (0.0, 0.0)
    heading_rad: float = 0.0
    curve_m: float = 0.0
    radar_mount_m: tuple[float, float, float] | None = None
    imu_preset: str = "consumer"
    samples_per_src: int | None = None
    keep_camera: bool = False


@dataclass(frozen=True)
class Sequence:
    """One sequence of the split. ``seed`` / ``frames`` None: the scene's own."""

    name: str
    subset: Subset
    uses: frozenset[Use]
    scene: Path            # the scene file the entry names (absolute)
    seed: int | None
    frames: int | None
    unseen: bool
    ego: EgoDrive | None
    family: str = ""

    @property
    def split(self) -> str:
        """``"train"``, ``"validation"`` or ``"test"``."""
        return self.subset.value

    def write_scene(self, directory: str | Path) -> Path:
        """The scene file to simulate: an ego drive is written to ``directory/NAME.toml``; a plain
        sequence is its scene file itself (its seed and frames go on the command line)."""
        if self.ego is None:
            return self.scene
        from mmemp.scenes import ego_variant

        e = self.ego
        return ego_variant(self.scene, Path(directory) / f"{self.name}.toml", e.speed_mps, frames=self.frames,
                           seed=self.seed, start_xy_m=e.start_xy_m, heading_rad=e.heading_rad, curve_m=e.curve_m,
                           radar_mount_m=e.radar_mount_m, imu_preset=e.imu_preset, name_suffix=f"_{self.name}",
                           samples_per_src=e.samples_per_src, keep_camera=e.keep_camera)

    def generate_args(self, scene_dir: str | Path, store: str | Path) -> list[str]:
        """Arguments of ``simtest generate`` that simulate this sequence into ``store`` (ego drives
        written under ``scene_dir``)."""
        args = ["generate", str(self.write_scene(scene_dir)), "-o", str(store)]
        if self.ego is None:
            args += [] if self.seed is None else ["--seed", str(self.seed)]
            args += [] if self.frames is None else ["--frames", str(self.frames)]
        return args

    @cached_property
    def _built(self) -> tuple[dict[str, Any], str, str]:
        from simtest.scenario.loader import ScenarioWarning, load_scene

        with tempfile.TemporaryDirectory() as tmp:
            path = self.write_scene(tmp)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ScenarioWarning)
                scenario = load_scene(path)
            doc = tomllib.loads(path.read_text())
        if self.ego is None:
            if self.seed is not None:
                doc["scene"]["seed"] = self.seed
            if self.frames is not None:
                doc["frames"]["count"] = self.frames
        return doc, scenario.sha256, static_world_hash(scenario.objects)

    @property
    def document(self) -> dict[str, Any]:
        """The scene TOML document as simulated (ego drive built, seed and frame count applied)."""
        return self._built[0]

    @property
    def scene_hash(self) -> str:
        """sha256 hex of the simulated scene file: the store manifest's ``scene_sha256``."""
        return self._built[1]

    @property
    def static_world_hash(self) -> str:
        """sha256 hex of the static objects and included shapes (see the module docstring)."""
        return self._built[2]

    @property
    def geometry_hash(self) -> str:
        """The static-world hash (its older name)."""
        return self._built[2]


@dataclass(frozen=True)
class Split:
    """The sequences of a split file, in file order."""

    name: str
    description: str
    source: Path
    all: tuple[Sequence, ...]

    def sequences(self, split: Subset | str | None = None, uses: Use | str | None = None) -> list[Sequence]:
        """The sequences of one part (``"train"``, ``"validation"``, ``"test"``; None: all), of one
        study (``"refine"``, ...; None: all)."""
        sub = None if split is None else _enum(Subset, split, "split", self.source)
        use = None if uses is None else _enum(Use, uses, "uses", self.source)
        return [s for s in self.all if (sub is None or s.subset is sub) and (use is None or use in s.uses)]

    def get(self, name: str) -> Sequence:
        for s in self.all:
            if s.name == name:
                return s
        raise SplitError(f"{self.source}: no sequence named '{name}'")

    def fitted_against(self, seq: Sequence) -> list[Sequence]:
        """The train and validation sequences of every study whose models ``seq`` is scored with
        (:data:`SCORED_WITH` of each of its studies)."""
        studies = frozenset().union(*(SCORED_WITH[u] for u in seq.uses))
        return [s for s in self.all if s.subset is not Subset.TEST and s.uses & studies]

    def geometry_status(self, seq: Sequence | str) -> dict[str, Any]:
        """A test sequence's geometry category: ``{"category": "seen" | "unseen", "declared": "seen" | "unseen",
        "family", "same_family": [...], "same_static_world": [...]}`` (the train / validation sequences it is scored
        against that share its family, or its static world)."""
        t = self.get(seq) if isinstance(seq, str) else seq
        fit = self.fitted_against(t)
        fam = [s.name for s in fit if s.family == t.family]
        world = [s.name for s in fit if s.static_world_hash == t.static_world_hash]
        return {"category": "seen" if fam or world else "unseen", "declared": "unseen" if t.unseen else "seen",
                "family": t.family, "same_family": fam, "same_static_world": world}

    def leaks(self) -> list[str]:
        """What breaks the split: a test sequence whose scene hash is in train or validation, or a test sequence
        declared ``unseen`` that shares its family or its static world with a train or validation sequence it is
        scored against (:meth:`geometry_status`). Empty when the split is sound."""
        fit = self.sequences("train") + self.sequences("validation")
        scenes = {s.scene_hash: s.name for s in fit}
        out = []
        for t in self.sequences("test"):
            if t.scene_hash in scenes:
                out.append(f"test sequence '{t.name}' has the scene of '{scenes[t.scene_hash]}'")
            if not t.unseen:
                continue
            st = self.geometry_status(t)
            if st["same_static_world"]:
                out.append(f"test sequence '{t.name}' is flagged unseen but "
                           f"{', '.join(repr(n) for n in st['same_static_world'])} has its static world")
            if st["same_family"]:
                out.append(f"test sequence '{t.name}' is flagged unseen but "
                           f"{', '.join(repr(n) for n in st['same_family'])} is of its geometry family '{t.family}'")
        return out


def _enum(cls, value, key: str, source: Path):
    if isinstance(value, cls):
        return value
    try:
        return cls(value)
    except ValueError:
        raise SplitError(f"{source}: [{key}] '{value}' is not one of {', '.join(m.value for m in cls)}") from None


def load_split(path: str | Path = DEFAULT_SPLIT) -> Split:
    """Read and validate a split file (see ``scenes/splits/frozen.toml``); raises SplitError."""
    from simtest.config import Table, read_toml
    from simtest.errors import ScenarioError

    path = Path(path)
    try:
        top = Table(read_toml(path), path)
        head = top.table("split", required=True)
        name, description = head.str("name"), head.str("description", "")
        head.done()
        seqs: list[Sequence] = []
        for t in top.tables("sequence"):
            seq = _read_sequence(t, path.parent)
            if any(s.name == seq.name for s in seqs):
                t.fail(f"duplicate sequence name '{seq.name}'; names must be unique", "name")
            seqs.append(seq)
        if not seqs:
            top.fail("no [[sequence]] entries")
        top.done()
    except ScenarioError as exc:
        raise SplitError(str(exc)) from None
    return Split(name=name, description=description, source=path.resolve(), all=tuple(seqs))


_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")


def _read_sequence(t, base: Path) -> Sequence:
    name = t.str("name")
    if not _NAME.fullmatch(name):
        t.fail(f"'{name}' cannot name a store directory; use 1 to 64 letters, digits, '_' or '-'", "name")
    subset = Subset(t.str("split", choices=tuple(s.value for s in Subset)))
    raw_uses = t.raw("uses")
    if not isinstance(raw_uses, list) or not raw_uses or not all(isinstance(u, str) for u in raw_uses):
        t.fail(f"must be a non-empty list of study names ({', '.join(u.value for u in Use)})", "uses")
    for u in raw_uses:
        if u not in {x.value for x in Use}:
            t.fail(f"'{u}' is not one of {', '.join(x.value for x in Use)}", "uses")
    rel = t.str("scene")
    scene = (base / rel).resolve()
    if not scene.is_file():
        t.fail(f"scene file '{rel}' not found (looked for {scene}); the path is relative to the split file",
               "scene")
    seed = t.int("seed", None, min=0) if t.has("seed") else None
    frames = t.int("frames", None, min=1) if t.has("frames") else None
    unseen = t.bool("unseen", False)
    family = t.str("family") if t.has("family") else family_of(scene)
    if not _NAME.fullmatch(family):
        t.fail(f"'{family}' is not a family name; use 1 to 64 letters, digits, '_' or '-'", "family")
    if unseen and subset is not Subset.TEST:
        t.fail("only a test sequence can be flagged unseen; remove the key or make it split = \"test\"", "unseen")
    ego = None
    if t.has("ego"):
        e = t.table("ego")
        mount = e.vec("radar_mount_m", 3) if e.has("radar_mount_m") else None
        ego = EgoDrive(speed_mps=e.float("speed_mps", positive=True),
                       start_xy_m=e.vec("start_xy_m", 2, [0.0, 0.0]),
                       heading_rad=math.radians(e.float("heading_deg", 0.0)),
                       curve_m=e.float("curve_m", 0.0), radar_mount_m=mount,
                       imu_preset=e.str("imu_preset", "consumer"),
                       samples_per_src=e.int("samples_per_src", None, min=1000) if e.has("samples_per_src") else None,
                       keep_camera=e.bool("keep_camera", False))
        e.done()
    t.done()
    return Sequence(name=name, subset=subset, uses=frozenset(Use(u) for u in raw_uses), scene=scene, seed=seed,
                    frames=frames, unseen=unseen, ego=ego, family=family)
