"""Strict reading of TOML tables into typed values.

Every value is read through a :class:`Table`, which knows the file and the key path
it came from, so each mistake is reported as one line::

    scenes/x.toml: [radar] unknown key 'prest' (known: mount, preset, ...)

Unknown keys are errors, not warnings: a typo must never pass silently.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import stat
import tomllib
from pathlib import Path
from typing import Any

from simtest.errors import ScenarioError

_REQUIRED = object()

MAX_FILE_BYTES = 1 << 20
"""Scene and preset files larger than this (1 MiB) are refused unread."""

MAX_ABS = 1e9
"""No finite number in a scene may exceed this in magnitude unless its key says otherwise."""

NAME_RE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}")
"""Names that become file names or scene ids: letters, digits, ``_ - .``; no leading ``.``, <= 64."""


def show(value: Any, limit: int = 60) -> str:
    """``repr(value)`` on one line, cut to ``limit`` characters, for error messages."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def read_toml_bytes(path: Path) -> tuple[dict[str, Any], bytes]:
    """Parse a TOML file; returns (table, raw bytes). Every failure is one :class:`ScenarioError` line.

    Refused: anything but a regular file (directories, devices, FIFOs: ``/dev/zero`` must
    not hang), files over :data:`MAX_FILE_BYTES`, bytes that are not UTF-8, and nesting
    too deep for the parser. A UTF-8 byte-order mark is accepted (editors on Windows
    write one).
    """
    where = _printable(str(path))
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a device, pipe or socket"
            raise ScenarioError(f"{where}: not a regular file ({kind}); give the path of a .toml file")
        if st.st_size > MAX_FILE_BYTES:
            raise ScenarioError(f"{where}: file is {st.st_size} bytes, above the limit of {MAX_FILE_BYTES} "
                                "bytes (1 MiB); is this the right file?")
        with open(path, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ScenarioError(f"{where}: file not found") from None
    except PermissionError:
        raise ScenarioError(f"{where}: permission denied; make the file readable") from None
    except OSError as exc:
        raise ScenarioError(f"{where}: cannot read ({_printable(exc.strerror or type(exc).__name__)})") from None
    if len(raw) > MAX_FILE_BYTES:  # grew while being read
        raise ScenarioError(f"{where}: file is above the limit of {MAX_FILE_BYTES} bytes (1 MiB)")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise ScenarioError(f"{where}: not UTF-8 text (byte {exc.start}, line {line}); "
                            "save the file as UTF-8") from None
    try:
        return tomllib.loads(text), raw
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: invalid TOML: {_printable(str(exc))}") from None
    except RecursionError:
        raise ScenarioError(f"{where}: invalid TOML: arrays or inline tables nested too deeply") from None


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning I/O and syntax problems into :class:`ScenarioError`."""
    return read_toml_bytes(path)[0]


def _printable(text: str) -> str:
    """``text`` with control characters escaped, so that a message stays one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class Table:
    """A TOML table being consumed key by key; :meth:`done` rejects leftovers."""

    def __init__(self, data: Any, file: Path, path: str = ""):
        self.file = file
        self.path = path
        if not isinstance(data, dict):
            self.fail(f"must be a table, got {show(data)}")
        self._data = data
        self._seen: set[str] = set()

    # -- errors ----------------------------------------------------------------
    def where(self, key: str | None = None) -> str:
        full = ".".join(p for p in (self.path, key) if p)
        file = _printable(str(self.file))
        return f"{file}: [{full}]" if full else f"{file}:"

    def fail(self, message: str, key: str | None = None) -> None:
        raise ScenarioError(_printable(f"{self.where(key)} {message}"))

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

    def tables(self, key: str, max_count: int = 10_000) -> list[Table]:
        value = self.raw(key, [])
        if not isinstance(value, list):
            self.fail("must be an array of tables ([[...]])", key)
        if len(value) > max_count:
            self.fail(f"has {len(value)} entries, more than the limit of {max_count}", key)
        base = ".".join(p for p in (self.path, key) if p)
        return [Table(v, self.file, f"{base}[{i}]") for i, v in enumerate(value)]

    def _number(self, value: Any, key: str, what: str = "a number") -> float:
        """``value`` as a finite float; bools, strings and NaN/inf are refused."""
        if isinstance(value, str):
            try:
                float(value)
            except ValueError:
                pass
            else:
                self.fail(f"must be {what}, got the string {show(value)}; write it without quotes", key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(f"must be {what}, got {show(value)}", key)
        value = float(value)
        if not math.isfinite(value):
            self.fail(f"must be a finite number, got {value}", key)
        return float(value)

    def _bounds(self, value: float, key: str, min: float | None, max: float | None, positive: bool,
                unit: str = "") -> None:
        u = f" {unit}" if unit else ""
        if positive and not value > 0:
            self.fail(f"must be > 0, got {value:g}", key)
        if min is not None and value < min:
            self.fail(f"must be >= {min:g}{u}, got {value:g}", key)
        if max is not None and value > max:
            self.fail(f"must be <= {max:g}{u}, got {value:g}", key)

    def float(self, key: str, default: Any = _REQUIRED, *, min: float | None = None,
              max: float | None = None, positive: bool = False, unit: str = "") -> float:
        """A finite number, ``-MAX_ABS <= x <= MAX_ABS`` unless ``min``/``max`` say otherwise."""
        value = self._number(self.raw(key, default), key)
        self._bounds(value, key, -MAX_ABS if min is None else min, MAX_ABS if max is None else max, positive, unit)
        return value

    def int(self, key: str, default: Any = _REQUIRED, *, min: int | None = None,
            max: int | None = None, unit: str = "") -> int:
        value = self.raw(key, default)
        if isinstance(value, float) and value.is_integer() and abs(value) < 2**53:
            value = int(value)
        if isinstance(value, str):
            self._number(value, key, "an integer")
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(f"must be an integer, got {show(value)}", key)
        u = f" {unit}" if unit else ""
        if min is not None and value < min:
            self.fail(f"must be >= {min}{u}, got {value}", key)
        if max is not None and value > max:
            self.fail(f"must be <= {max}{u}, got {value}", key)
        return value

    def bool(self, key: str, default: Any = _REQUIRED) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            self.fail(f"must be true or false, got {show(value)}", key)
        return value

    def str(self, key: str, default: Any = _REQUIRED, *, choices: tuple[str, ...] | None = None,
            max_len: int = 1000) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            self.fail(f"must be a string, got {show(value)}", key)
        if choices is not None and value not in choices:
            hint = difflib.get_close_matches(value, choices, n=1)
            extra = f"; did you mean '{hint[0]}'?" if hint else ""
            self.fail(f"{show(value)} is not one of {', '.join(choices)}{extra}", key)
        if len(value) > max_len:
            self.fail(f"is {len(value)} characters long, more than {max_len}", key)
        if any(not c.isprintable() for c in value):
            self.fail(f"must not contain control characters, got {show(value)}", key)
        return value

    def name(self, key: str, default: Any = _REQUIRED) -> str:
        """A name that may become a file name or scene id (see :data:`NAME_RE`)."""
        value = self.raw(key, default)
        if not isinstance(value, str):
            self.fail(f"must be a string, got {show(value)}", key)
        if not NAME_RE.fullmatch(value) or ".." in value:
            self.fail(f"{show(value)} is not a valid name: use 1 to 64 letters, digits, '_', '-' or '.' "
                      "(not first, no '..'), e.g. 'parked_car_1'", key)
        return value

    def vec(self, key: str, n: int, default: Any = _REQUIRED, *, min: float | None = None,
            max: float | None = None, positive: bool = False, unit: str = "") -> tuple[float, ...]:
        """``n`` finite numbers, each within the bounds of :meth:`float`."""
        value = self.raw(key, default)
        if not isinstance(value, (list, tuple)) or len(value) != n:
            self.fail(f"must be a list of {n} numbers, got {show(value)}", key)
        out = []
        for i, v in enumerate(value):
            x = self._number(v, f"{key}[{i}]", f"a list of {n} numbers")
            self._bounds(x, f"{key}[{i}]", -MAX_ABS if min is None else min, MAX_ABS if max is None else max,
                         positive, unit)
            out.append(x)
        return tuple(out)

    def done(self) -> None:
        unknown = sorted(set(self._data) - self._seen)
        if unknown:
            key = unknown[0]
            hint = difflib.get_close_matches(key, sorted(self._seen), n=1)
            fix = f"did you mean '{hint[0]}'?" if hint else f"known keys: {', '.join(sorted(self._seen))}"
            self.fail(f"unknown key {show(key)} ({fix})")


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
    if not NAME_RE.fullmatch(str(name_or_path)) or ".." in str(name_or_path) or not path.is_file():
        raise ScenarioError(f"unknown {kind} preset {show(str(name_or_path))} (available: "
                            f"{', '.join(preset_names(directory))}, or give a path to a preset .toml)")
    return path
