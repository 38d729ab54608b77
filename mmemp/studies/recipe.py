"""A study's recipe: the TOML file in its report's folder, read into a frozen :class:`Recipe`.

``reports/<name>/study.toml`` names the study module (``study = "ablation"`` runs
:mod:`mmemp.studies.ablation`), its seeds and split, and study-specific keys that the study reads
with :meth:`Recipe.get` / :meth:`Recipe.require` (dotted paths: ``"train.epochs"``). Any mistake is
one :class:`RecipeError` line naming the recipe file, the key and the fix.

Common keys (every study):

``study``     the module name under ``mmemp/studies/`` (required)
``seeds``     training / run seeds, a list of non-negative integers (default ``[0]``)
``split``     the split file, relative to the project root (default ``scenes/splits/frozen.toml``)
``data_dir``  the data folder, relative to the project root (default: see below; never under ``reports/``);
              ``[data]`` is left to the studies (which sequences, how many frames)
``[protocol]`` free text for the README's protocol header: ``summary``, ``operating_points``, ``truth``
``[small]``   keys that replace the ones above them under ``mmemp study --small`` (deep merge); the
              small run writes its report to ``<report>/small/`` and keeps its data apart

Paths in a recipe are relative to the project root (the folder holding ``scenes/``), so the same
recipe means the same files from any working directory.

Data folder, in order: ``mmemp study --data DIR``, the recipe's ``data_dir`` key, ``$MMEMP_STUDY_DATA/<report
name>``, ``~/.cache/mmemp-studies/<report name>`` (``<report name>-small`` under ``--small``). A data
folder inside ``reports/`` is refused: reports hold results, not stores or checkpoints.

A study module may declare ``RECIPE_KEYS``, the dotted keys it reads (``"models.*"`` allows any key
under ``models``); :func:`load_recipe` then rejects any other key, with a did-you-mean.
"""

from __future__ import annotations

import difflib
import os
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mmemp.errors import MmempError

__all__ = ["COMMON_KEYS", "PROJECT_ROOT", "Recipe", "RecipeError", "default_data_dir", "load_recipe"]

#: the repository root: relative paths in a recipe start here
PROJECT_ROOT = Path(__file__).resolve().parents[2]
REPORTS_ROOT = PROJECT_ROOT / "reports"
DEFAULT_SPLIT = PROJECT_ROOT / "scenes" / "splits" / "frozen.toml"

#: keys every recipe may hold
COMMON_KEYS = frozenset({"study", "seeds", "split", "data_dir", "protocol.summary", "protocol.operating_points",
                         "protocol.truth", "protocol.notes"})

_MISSING = object()


class RecipeError(MmempError):
    """A recipe file is invalid; the message names the file, the key and the fix."""


def _kind_name(kind: Any) -> str:
    if isinstance(kind, tuple):
        return " or ".join(_kind_name(k) for k in kind)
    return {str: "a string", int: "an integer", float: "a number", bool: "true or false", list: "a list",
            dict: "a table", Path: "a path (string)", tuple: "a list"}.get(kind, getattr(kind, "__name__", str(kind)))


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


@dataclass(frozen=True)
class Recipe:
    """A parsed ``study.toml``.

    Attributes:
        study: the study module's name (``mmemp.studies.<study>``).
        report_dir: where the study writes its report: the recipe's folder (``<folder>/small`` under ``small``).
        data_dir: stores, checkpoints and other built data; never inside ``reports/``.
        seeds: run / training seeds.
        split: the split file (absolute).
        table: the whole parsed TOML (``[small]`` merged in under ``small``, the ``small`` table removed).
        path: the recipe file (absolute).
        small: whether this is the ``--small`` variant.
    """

    study: str
    report_dir: Path
    data_dir: Path
    seeds: tuple[int, ...]
    split: Path
    table: dict[str, Any] = field(repr=False)
    path: Path = field(default=Path("study.toml"))
    small: bool = False

    # -- typed access -------------------------------------------------------------------------

    def _lookup(self, key: str) -> Any:
        node: Any = self.table
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                return _MISSING
            node = node[part]
        return node

    def fail(self, key: str, message: str) -> RecipeError:
        """The error to raise for ``key``: ``FILE: [key] message``."""
        return RecipeError(f"{_shown(self.path)}: [{key}] {message}")

    def _check(self, key: str, value: Any, kind: Any) -> Any:
        if kind is None:
            return value
        kinds = kind if isinstance(kind, tuple) else (kind,)
        for k in kinds:
            if k is Path and isinstance(value, str):
                p = Path(value).expanduser()
                return p if p.is_absolute() else PROJECT_ROOT / p
            if k is float and isinstance(value, int) and not isinstance(value, bool):
                return float(value)
            if k is tuple and isinstance(value, list):
                return tuple(value)
            if k is int and isinstance(value, bool):
                continue
            if k not in (Path, tuple) and isinstance(value, k):
                return value
        raise self.fail(key, f"expected {_kind_name(kind)}, got {value!r}")

    def get(self, key: str, default: Any = None, kind: Any = None) -> Any:
        """The value at dotted ``key`` (``default`` when absent), checked to be of ``kind`` (a type or a
        tuple of types; ``float`` accepts integers, ``Path`` turns a string into a path from the project
        root, ``tuple`` turns a list into a tuple). Raises RecipeError naming the file and the key."""
        value = self._lookup(key)
        if value is _MISSING:
            return default
        return self._check(key, value, kind)

    def require(self, key: str, kind: Any = None) -> Any:
        """Like :meth:`get`, but a missing key is an error."""
        value = self._lookup(key)
        if value is _MISSING:
            raise self.fail(key, f"missing; add `{key.rsplit('.', 1)[-1]} = ...` ({_kind_name(kind)})"
                                 + (f" under [{key.rsplit('.', 1)[0]}]" if "." in key else ""))
        return self._check(key, value, kind)

    def has(self, key: str) -> bool:
        return self._lookup(key) is not _MISSING

    # -- paths --------------------------------------------------------------------------------

    @property
    def name(self) -> str:
        """The report's name: its folder's name (``ablation`` for ``reports/ablation/study.toml``)."""
        return self.path.parent.name

    def display(self, path: str | Path) -> str:
        """A path as a report may print it: ``DATA/...`` under the data folder, relative to the project
        root inside it, else only its name (a report never holds an absolute or temporary path)."""
        p = Path(path)
        if not p.is_absolute():
            return p.as_posix()
        p = Path(os.path.abspath(p))
        for base, label in ((Path(os.path.abspath(self.data_dir)), "DATA"), (PROJECT_ROOT, None)):
            try:
                rel = p.relative_to(base)
            except ValueError:
                continue
            return rel.as_posix() if label is None else (f"{label}/{rel.as_posix()}" if str(rel) != "." else label)
        return p.name


def _shown(path: Path) -> str:
    """A path for an error line: relative to the working directory where it lies below it."""
    try:
        return Path(path).relative_to(Path.cwd()).as_posix()
    except ValueError:
        return str(path)


def default_data_dir(report_name: str) -> Path:
    """``$MMEMP_STUDY_DATA/<report name>`` or ``~/.cache/mmemp-studies/<report name>``."""
    root = os.environ.get("MMEMP_STUDY_DATA")
    return (Path(root) if root else Path.home() / ".cache" / "mmemp-studies") / report_name


def _check_keys(path: Path, flat: Iterable[str], known: Iterable[str]) -> None:
    known = set(known) | COMMON_KEYS
    prefixes = {k[:-2] for k in known if k.endswith(".*")}
    for key in flat:
        if key in known or any(key == p or key.startswith(p + ".") for p in prefixes):
            continue
        near = difflib.get_close_matches(key, sorted(k for k in known if not k.endswith(".*")), n=1)
        hint = f" (did you mean '{near[0]}'?)" if near else ""
        raise RecipeError(f"{path}: [{key}] unknown key{hint}; the study reads: "
                          + ", ".join(sorted(known - COMMON_KEYS)))


def load_recipe(path: str | Path, *, data_dir: str | Path | None = None, small: bool = False,
                known_keys: Iterable[str] | None = None) -> Recipe:
    """Read ``study.toml`` into a :class:`Recipe`.

    Args:
        path: the recipe file.
        data_dir: the data folder (default: the recipe's ``data_dir``, then :func:`default_data_dir`).
        small: apply the recipe's ``[small]`` table and write to ``<folder>/small``.
        known_keys: the dotted keys the study reads (``"x.*"`` for any key under x); None: no check.

    Raises:
        RecipeError: the file is missing, not TOML, or a key is missing, unknown or of the wrong type.
    """
    path = Path(path)
    if not path.is_file():
        raise RecipeError(f"{path}: no recipe file here; a recipe is reports/NAME/study.toml "
                          "(see docs/studies.md)")
    try:
        table = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RecipeError(f"{path}: not a TOML file ({exc}); fix the syntax") from None
    path = path.resolve()
    over = table.pop("small", None)
    if over is not None and not isinstance(over, dict):
        raise RecipeError(f"{path}: [small] must be a table of keys that replace the recipe's under --small")
    if small:
        if over is None:
            raise RecipeError(f"{path}: [small] this recipe has no small variant; add a [small] table "
                              "or run it without --small")
        table = _merge(table, over)
    if known_keys is not None:
        _check_keys(path, _flatten(table), known_keys)
        if over is not None:
            _check_keys(path, (f"{k}" for k in _flatten(over)), known_keys)

    probe = Recipe(study="", report_dir=path.parent, data_dir=path.parent, seeds=(), split=DEFAULT_SPLIT,
                   table=table, path=path, small=small)
    study = probe.require("study", str)
    if not study.isidentifier():
        raise probe.fail("study", f"'{study}' is not a module name; use the file name of mmemp/studies/<name>.py")
    seeds = probe.get("seeds", [0], list)
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise probe.fail("seeds", f"expected a non-empty list of non-negative integers, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise probe.fail("seeds", f"a seed is listed twice: {seeds!r}")
    split = probe.get("split", DEFAULT_SPLIT, Path)
    if not split.is_file():
        raise probe.fail("split", f"no split file at {split}; the path is relative to the project root")
    name = path.parent.name + ("-small" if small else "")
    if data_dir is not None:
        data = Path(data_dir).expanduser()
    elif probe.has("data_dir"):
        data = probe.get("data_dir", None, Path)
    else:
        data = default_data_dir(name)
    data = Path(os.path.abspath(data))
    for inside in (path.parent, REPORTS_ROOT):
        try:
            data.relative_to(Path(os.path.abspath(inside)))
        except ValueError:
            continue
        raise RecipeError(f"{path}: [data_dir] the data folder {data} lies inside {inside}; reports hold results "
                          "only: give --data DIR outside reports/ (default ~/.cache/mmemp-studies/NAME)")
    report_dir = path.parent / "small" if small else path.parent
    return Recipe(study=study, report_dir=report_dir, data_dir=data, seeds=tuple(seeds), split=split.resolve(),
                  table=table, path=path, small=small)
