"""Strict reading of TOML tables into typed values.

Every value is read through a :class:`Table`, which knows the file and the key path
it came from, so each mistake is reported as one line::

    scenes/x.toml: [radar] unknown key 'prest' (known: mount, preset, ...)

Unknown keys are errors, not warnings: a typo must never pass silently. A missing required key
that an unknown key of the same table resembles is reported as that typo (``unknown key 'matrial'
(did you mean 'material'?)``), not as a missing key.

Inside :func:`collecting`, a file's problems are gathered rather than raised one by one: every unknown
key of a table read to its end, a bad value of a key with a default (the default stands in, so reading
goes on), and each unit a reader guards with :meth:`Problems.guard` (one object, one actor). They are
raised at the end as one :class:`ScenarioError`, one line per problem: unknown keys first, then
missing keys, then values.
"""

from __future__ import annotations

import contextlib
import contextvars
import difflib
import functools
import inspect
import math
import os
import re
import stat
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from simtest.errors import ScenarioError

_REQUIRED = object()
REQUIRED = _REQUIRED
"""The ``default`` of a required key (as a :class:`Read` reports it)."""

MAX_FILE_BYTES = 1 << 20
"""Scene and preset files larger than this (1 MiB) are refused unread."""

MAX_ABS = 1e9
"""No finite number in a scene may exceed this in magnitude unless its key says otherwise."""

NAME_RE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}")
"""Names that become file names or scene ids: letters, digits, ``_ - .``; no leading ``.``, <= 64."""


UNKNOWN, MISSING, VALUE = 0, 1, 2
"""Ranks of a problem: the order in which :class:`Problems` reports them."""


def _rank(exc: ScenarioError) -> int:
    return getattr(exc, "rank", VALUE)


class Problems:
    """The problems of one file, gathered by :func:`collecting`."""

    def __init__(self, file: Path):
        self.file = Path(file)
        self.items: list[tuple[int, str]] = []

    def add(self, exc: ScenarioError) -> None:
        for line in getattr(exc, "problems", None) or [(_rank(exc), str(exc))]:
            if line not in self.items:
                self.items.append(line)

    @contextlib.contextmanager
    def guard(self) -> Iterator[None]:
        """Record a ScenarioError raised in the block and go on after it (the block is one independent unit)."""
        try:
            yield
        except ScenarioError as exc:
            self.add(exc)

    def raise_if_any(self) -> None:
        """Raise every problem so far as one ScenarioError: one line each, unknown keys, missing keys, values."""
        if self.items:
            raise problems_error(sorted(self.items, key=lambda item: item[0]))


def problems_error(items: list[tuple[int, str]]) -> ScenarioError:
    """One ScenarioError of several problems; its text is their lines joined so that a caller printing
    ``error: {exc}`` prints ``error: `` before each (``exc.problems`` holds them as (rank, line))."""
    exc = ScenarioError("\nerror: ".join(line for _, line in items))
    exc.problems = list(items)  # type: ignore[attr-defined]
    exc.rank = items[0][0]  # type: ignore[attr-defined]
    return exc


_COLLECTOR: contextvars.ContextVar[Problems | None] = contextvars.ContextVar("simtest_config_problems", default=None)


@contextlib.contextmanager
def collecting(file: Path) -> Iterator[Problems]:
    """Gather the problems of ``file`` (see the module docstring) and raise them all when the block ends.

    A ScenarioError escaping the block (a problem the reader cannot go on after) joins those gathered.
    """
    problems = Problems(file)
    token = _COLLECTOR.set(problems)
    try:
        yield problems
    except ScenarioError as exc:
        problems.add(exc)
    finally:
        _COLLECTOR.reset(token)
    problems.raise_if_any()


_RECORDER: contextvars.ContextVar[Callable[[Read], None] | None] = contextvars.ContextVar(
    "simtest_config_reads", default=None)


@dataclass(frozen=True)
class Read:
    """One read of a key of a :class:`Table`, as :func:`recording` hands it over.

    ``reader``: the :class:`Table` method (``float``, ``int``, ``bool``, ``str``, ``name``, ``vec``; ``raw``,
    ``table``, ``tables`` for values a caller checks itself; ``has`` for a test of presence); ``arguments``:
    the reader's arguments with their defaults filled in (``default`` is :data:`REQUIRED` for a required
    key); ``value``: what it returned, None when it raised.
    """

    file: Path
    table: str
    key: str
    reader: str
    arguments: dict
    value: Any = None


@contextlib.contextmanager
def recording(receiver: Callable[[Read], None]) -> Iterator[None]:
    """Hand every read of a Table's key in the block to ``receiver`` (a :class:`Read` each); reading is
    otherwise unchanged (the scene reference, :mod:`simtest.scenario.reference`, is made this way)."""
    token = _RECORDER.set(receiver)
    try:
        yield
    finally:
        _RECORDER.reset(token)


def _record(table: Table, reader: str, key: str, arguments: dict, value: Any) -> None:
    receiver = _RECORDER.get()
    if receiver is not None:
        receiver(Read(Path(table.file), table.path, key, reader, arguments, value))


def _recovering(method):
    """A typed reader that, while its file's problems are collected, records a bad value of a key that has
    a default and returns the default, so that reading goes on to the next key. Inside :func:`recording`,
    each call is handed to the receiver."""
    signature = inspect.signature(method)

    @functools.wraps(method)
    def read(self: Table, *args, **kw):
        if _RECORDER.get() is not None:
            bound = signature.bind(self, *args, **kw)
            bound.apply_defaults()
            arguments = {k: v for k, v in bound.arguments.items() if k not in ("self", "key")}
            value = None
            try:
                value = read_value(self, *args, **kw)
                return value
            finally:
                _record(self, method.__name__, bound.arguments["key"], arguments, value)
        return read_value(self, *args, **kw)

    def read_value(self: Table, *args, **kw):
        try:
            return method(self, *args, **kw)
        except ScenarioError as exc:
            problems = self._problems()
            bound = signature.bind(self, *args, **kw)
            default = bound.arguments.get("default", _REQUIRED)
            if problems is None or default is _REQUIRED or _rank(exc) != VALUE:
                raise
            problems.add(exc)
            return default

    return read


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

    def fail(self, message: str, key: str | None = None, rank: int = VALUE) -> None:
        exc = ScenarioError(_printable(f"{self.where(key)} {message}"))
        exc.rank = rank  # type: ignore[attr-defined]
        raise exc

    def _problems(self) -> Problems | None:
        """The active collector when it gathers this table's file."""
        problems = _COLLECTOR.get()
        return problems if problems is not None and problems.file == Path(self.file) else None

    def _typo_of(self, key: str) -> str | None:
        """An unread key of this table that looks like a misspelling of ``key``."""
        unread = [k for k in self._data if k not in self._seen and isinstance(k, str)]
        hint = difflib.get_close_matches(key, unread, n=1, cutoff=0.75)
        return hint[0] if hint else None

    def record(self, exc: ScenarioError) -> None:
        """Record ``exc`` when this table's file's problems are being collected; else raise it."""
        problems = self._problems()
        if problems is None:
            raise exc
        problems.add(exc)

    def require(self, key: str, message: str | None = None) -> None:
        """Fail unless ``key`` is present: as an unknown key when another key is its misspelling, else with
        ``message`` (default ``missing required key 'KEY'``)."""
        if key in self._data:
            return
        typo = self._typo_of(key)
        if typo is not None:
            self._seen.add(typo)
            self.fail(f"unknown key {show(typo)} (did you mean '{key}'?)", rank=UNKNOWN)
        if message is None:
            self.fail(f"missing required key '{key}'", rank=MISSING)
        self.fail(message, key, rank=MISSING)

    # -- access ----------------------------------------------------------------
    def has(self, key: str) -> bool:
        if _RECORDER.get() is not None:
            _record(self, "has", key, {}, key in self._data)
        return key in self._data

    def raw(self, key: str, default: Any = _REQUIRED) -> Any:
        if _RECORDER.get() is not None:
            given = self._data.get(key, None if default is _REQUIRED else default)
            _record(self, "raw", key, {"default": default}, given)
        if key not in self._data:
            if default is _REQUIRED:
                self.require(key)
            self._seen.add(key)
            return default
        self._seen.add(key)
        return self._data[key]

    def table(self, key: str, required: bool = False) -> Table:
        if _RECORDER.get() is not None:
            _record(self, "table", key, {"default": _REQUIRED if required else {}}, self._data.get(key))
        value = self.raw(key, _REQUIRED if required else {})
        return Table(value, self.file, ".".join(p for p in (self.path, key) if p))

    def tables(self, key: str, max_count: int = 10_000) -> list[Table]:
        if _RECORDER.get() is not None:
            _record(self, "tables", key, {"default": [], "max_count": max_count}, self._data.get(key))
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

    @_recovering
    def float(self, key: str, default: Any = _REQUIRED, *, min: float | None = None,
              max: float | None = None, positive: bool = False, unit: str = "") -> float:
        """A finite number, ``-MAX_ABS <= x <= MAX_ABS`` unless ``min``/``max`` say otherwise."""
        value = self._number(self.raw(key, default), key)
        self._bounds(value, key, -MAX_ABS if min is None else min, MAX_ABS if max is None else max, positive, unit)
        return value

    @_recovering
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

    @_recovering
    def bool(self, key: str, default: Any = _REQUIRED) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            self.fail(f"must be true or false, got {show(value)}", key)
        return value

    @_recovering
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

    @_recovering
    def name(self, key: str, default: Any = _REQUIRED) -> str:
        """A name that may become a file name or scene id (see :data:`NAME_RE`)."""
        value = self.raw(key, default)
        if not isinstance(value, str):
            self.fail(f"must be a string, got {show(value)}", key)
        if not NAME_RE.fullmatch(value) or ".." in value:
            self.fail(f"{show(value)} is not a valid name: use 1 to 64 letters, digits, '_', '-' or '.' "
                      "(not first, no '..'), e.g. 'parked_car_1'", key)
        return value

    @_recovering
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
        """Reject the keys no reader took: the first raises, or (collecting) every one is recorded."""
        problems = self._problems()
        for key in sorted(set(self._data) - self._seen, key=str):
            hint = difflib.get_close_matches(key, sorted(self._seen), n=1)
            fix = f"did you mean '{hint[0]}'?" if hint else f"known keys: {', '.join(sorted(self._seen))}"
            if problems is None:
                self.fail(f"unknown key {show(key)} ({fix})", rank=UNKNOWN)
            with problems.guard():
                self.fail(f"unknown key {show(key)} ({fix})", rank=UNKNOWN)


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
