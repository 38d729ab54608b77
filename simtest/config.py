"""Strict reading of TOML tables into typed values.

Every value is read through a :class:`Table`, which knows the file and the key path
it came from, so each mistake is reported as one line::

    scenes/x.toml: [radar] unknown key 'prest' (known: mount, preset, ...)

Unknown keys are errors, not warnings: a typo must never pass silently.
"""

from __future__ import annotations

import difflib
import tomllib
from pathlib import Path
from typing import Any

from simtest.errors import ScenarioError

_REQUIRED = object()


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning I/O and syntax problems into :class:`ScenarioError`."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ScenarioError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: invalid TOML: {exc}") from None


class Table:
    """A TOML table being consumed key by key; :meth:`done` rejects leftovers."""

    def __init__(self, data: Any, file: Path, path: str = ""):
        self.file = file
        self.path = path
        if not isinstance(data, dict):
            self.fail(f"must be a table, got {type(data).__name__}")
        self._data = data
        self._seen: set[str] = set()

    # -- errors ----------------------------------------------------------------
    def where(self, key: str | None = None) -> str:
        full = ".".join(p for p in (self.path, key) if p)
        return f"{self.file}: [{full}]" if full else f"{self.file}:"

    def fail(self, message: str, key: str | None = None) -> None:
        raise ScenarioError(f"{self.where(key)} {message}")

    # -- access ----------------------------------------------------------------
    def has(self, key: str) -> bool:
        return key in self._data

    def raw(self, key: str, default: Any = _REQUIRED) -> Any:
        self._seen.add(key)
        if key not in self._data:
            if default is _REQUIRED:
                self.fail(f"missing required key '{key}'")
            return default
        return self._data[key]

    def table(self, key: str, required: bool = False) -> Table:
        value = self.raw(key, _REQUIRED if required else {})
        return Table(value, self.file, ".".join(p for p in (self.path, key) if p))

    def tables(self, key: str) -> list[Table]:
        value = self.raw(key, [])
        if not isinstance(value, list):
            self.fail("must be an array of tables ([[...]])", key)
        base = ".".join(p for p in (self.path, key) if p)
        return [Table(v, self.file, f"{base}[{i}]") for i, v in enumerate(value)]

    def float(self, key: str, default: Any = _REQUIRED, *, min: float | None = None,
              max: float | None = None, positive: bool = False) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(f"must be a number, got {value!r}", key)
        value = float(value)
        if positive and not value > 0:
            self.fail(f"must be > 0, got {value}", key)
        if min is not None and value < min:
            self.fail(f"must be >= {min}, got {value}", key)
        if max is not None and value > max:
            self.fail(f"must be <= {max}, got {value}", key)
        return value

    def int(self, key: str, default: Any = _REQUIRED, *, min: int | None = None) -> int:
        value = self.raw(key, default)
        if isinstance(value, float) and value.is_integer() and abs(value) < 2**53:
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(f"must be an integer, got {value!r}", key)
        if min is not None and value < min:
            self.fail(f"must be >= {min}, got {value}", key)
        return value

    def bool(self, key: str, default: Any = _REQUIRED) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            self.fail(f"must be true or false, got {value!r}", key)
        return value

    def str(self, key: str, default: Any = _REQUIRED, *, choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            self.fail(f"must be a string, got {value!r}", key)
        if choices is not None and value not in choices:
            hint = difflib.get_close_matches(value, choices, n=1)
            extra = f"; did you mean '{hint[0]}'?" if hint else ""
            self.fail(f"'{value}' is not one of {', '.join(choices)}{extra}", key)
        return value

    def vec(self, key: str, n: int, default: Any = _REQUIRED) -> tuple[float, ...]:
        value = self.raw(key, default)
        if (not isinstance(value, (list, tuple)) or len(value) != n
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)):
            self.fail(f"must be a list of {n} numbers, got {value!r}", key)
        return tuple(float(v) for v in value)

    def done(self) -> None:
        unknown = sorted(set(self._data) - self._seen)
        if unknown:
            key = unknown[0]
            hint = difflib.get_close_matches(key, sorted(self._seen), n=1)
            fix = f"did you mean '{hint[0]}'?" if hint else f"known keys: {', '.join(sorted(self._seen))}"
            self.fail(f"unknown key '{key}' ({fix})")


def preset_names(directory: Path) -> list[str]:
    """Names of the preset files ``directory/*.toml``."""
    return sorted(p.stem for p in Path(directory).glob("*.toml"))


def preset_path(name_or_path: str | Path, directory: Path, kind: str) -> Path:
    """The TOML file of a preset given by name (``directory/NAME.toml``) or as a path to a ``.toml``.

    Raises:
        ScenarioError: an unknown name, listing the available ones.
    """
    path = Path(name_or_path)
    if path.suffix == ".toml":
        return path
    path = Path(directory) / f"{name_or_path}.toml"
    if not path.exists():
        raise ScenarioError(f"unknown {kind} preset '{name_or_path}' (available: "
                            f"{', '.join(preset_names(directory))}, or give a path to a preset .toml)")
    return path
