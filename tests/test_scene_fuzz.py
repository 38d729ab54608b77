"""Property test of the scene loader: for ANY file, a valid scenario or one clean error line.

Each example starts from a shipped ``scenes/*.toml`` and applies one mutation (delete,
rename or insert a key, set a value to NaN / inf / -1 / 0 / huge / a wrong type / a number
in quotes / a bool, duplicate an object, nest deeply, bad names, corrupt or truncate the
bytes, prepend a BOM, a directory, a device, an oversized file). Every mutation knows
whether its result must be refused (``fail``), must load (``accept``) or may do either
(``either``). The loader's answer is sorted into one of

    valid     loaded, and the scenario passes the sanity walk (finite numbers, positive
              sizes, bounded counts, safe names)
    clean     ScenarioError whose text is one line per problem, each naming the file
    traceback any other exception, or a ScenarioError of a line that is broken or without the file
    hang      no answer within the time limit
    nonsense  loaded although the mutation must fail, or a loaded scenario fails the walk

and the test demands ``valid`` or ``clean`` (and ``clean`` where the mutation must fail,
``valid`` where it must load). The CI run draws a fixed, derandomized 300 examples;
``SIMTEST_FUZZ_EXAMPLES=5000`` runs longer. ``python tests/test_scene_fuzz.py N`` prints
the class counts of N examples against whatever ``simtest`` is first on the path (used to
compare the loader of an older commit with ``PYTHONPATH=<worktree>``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import tomllib
import warnings
from collections import Counter
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from simtest.errors import ScenarioError
from simtest.scenario import load_scene

ROOT = Path(__file__).resolve().parents[1]
BASES = {p.name: p.read_bytes() for p in sorted((ROOT / "scenes").glob("*.toml"))}
N_EXAMPLES = int(os.environ.get("SIMTEST_FUZZ_EXAMPLES", "300"))
HANG_S = float(os.environ.get("SIMTEST_FUZZ_HANG_S", "10"))

# What a key's value must be, as far as the mutations need to know (absent: any finite number).
POSITIVE = {"count", "period_s", "size_m", "radius_m", "height_m", "rcs_m2", "thickness_m", "scale", "rate_hz",
            "duration_s", "samples_per_src", "rcs_samples", "max_depth", "width", "height", "spp", "hfov_deg",
            "lanes_count", "simulation_frequency", "policy_frequency", "ego_spacing"}
NON_NEGATIVE = {"seed", "scattering_coefficient", "speeds_mps", "vehicles_count", "initial_lane_id",
                "scatterer_cell_m"}
UNBOUNDED_ABOVE = {"seed"}  # a huge seed is still a seed
NAME_KEYS = {"name"}
NAME_PATTERN = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}")
RESERVED_NAMES = {"radar_tx", "radar_rx"}
BAD_NAMES = ["../evil", "a/b", "a\\b", "x" * 65, ".hidden", "a..b", "a\nb", "tab\there", "", " ", "radar_tx",
             "radar_rx", "naïve", "a b"]
GOOD_NAMES = ["car.1", "Car-2_b", "x" * 64]


class Expect(enum.Enum):
    FAIL = "fail"
    ACCEPT = "accept"
    EITHER = "either"


@dataclasses.dataclass
class Case:
    """One mutated input: ``data`` written to ``name`` (or a special file), and what must happen."""

    base: str
    mutation: str
    expect: Expect
    data: bytes = b""
    special: str = ""  # "", "directory", "device", "missing"
    kind: str = ""
    extra: dict = dataclasses.field(default_factory=dict)  # more files next to the scene: name -> bytes


# -- TOML writing (every top-level key on one line, tables inline) --------------------------
_BARE = re.compile(r"[A-Za-z0-9_-]+")
DEEP = "__deep_nesting__"


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else _string(k)


def _string(s: str) -> str:
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(doc: dict, deep: str = "") -> bytes:
    text = "".join(f"{_key(k)} = {_value(v)}\n" for k, v in doc.items())
    return text.replace(_string(DEEP), deep).encode()


# -- the mutations --------------------------------------------------------------------------
def _paths(node, prefix=()) -> list[tuple]:
    """Every key path (tuples of keys and list indices) below ``node``."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list) and node and all(isinstance(x, dict) for x in node):
        for i, v in enumerate(node):
            out += _paths(v, prefix + (i,))
    return out


def _get(doc, path):
    for p in path:
        doc = doc[p]
    return doc


def _leaf_key(path) -> str:
    return next(p for p in reversed(path) if isinstance(p, str))


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numbers(v) -> bool:
    return _is_number(v) or (isinstance(v, list) and bool(v) and all(_numbers(x) for x in v))


def _expect_number(path, old, new) -> Expect:
    """What setting the numeric leaf at ``path`` to the finite number ``new`` must do."""
    key = _leaf_key(path)
    if key == "policy_frequency":
        return Expect.FAIL  # must equal simulation_frequency: any change is refused
    if key in POSITIVE and new <= 0 or key in NON_NEGATIVE and new < 0:
        return Expect.FAIL
    if abs(new) >= 1e15 and key not in UNBOUNDED_ABOVE:
        return Expect.FAIL  # beyond every physical bound
    if isinstance(old, int) and not isinstance(new, int) and key != "speeds_mps":
        return Expect.FAIL if not float(new).is_integer() else Expect.EITHER
    return Expect.EITHER


def _set_scalar(value, new):
    """``value`` (a number or nested list of numbers) with its first number replaced by ``new``."""
    if isinstance(value, list):
        return [_set_scalar(value[0], new)] + value[1:]
    return new


KINDS = ["delete", "nan", "inf", "-inf", "minus_one", "zero", "huge", "string_number", "bool", "wrong_type",
         "rename", "insert_unknown", "duplicate_object", "duplicate_key", "deep", "bad_name", "good_name",
         "flip_bytes", "non_utf8", "binary", "bom", "truncate", "empty", "oversized", "special", "preset"]
PRESETS = {"radar": (ROOT / "simtest" / "radar" / "presets" / "default.toml").read_bytes(),
           "imu": (ROOT / "simtest" / "imu" / "presets" / "consumer.toml").read_bytes()}


@st.composite
def cases(draw) -> Case:
    base = draw(st.sampled_from(sorted(BASES)))
    kind = draw(st.sampled_from(KINDS))
    case = _mutate(draw, base, kind)
    case.kind = kind if kind != "special" else case.special
    return case


def _mutate(draw, base: str, kind: str) -> Case:
    raw = BASES[base]
    doc = tomllib.loads(raw.decode())
    paths = _paths(doc)
    numeric = [p for p in paths if _numbers(_get(doc, p))]
    names = [p for p in paths if p[-1] in NAME_KEYS and isinstance(_get(doc, p), str)]

    def mutated(path, new, expect, deep=""):
        d = tomllib.loads(raw.decode())
        _get(d, path[:-1])[path[-1]] = new
        return Case(base, f"{kind} {'.'.join(map(str, path))}", expect, dumps(d, deep))

    if kind == "delete":
        path = draw(st.sampled_from(paths))
        d = tomllib.loads(raw.decode())
        del _get(d, path[:-1])[path[-1]]
        return Case(base, f"delete {'.'.join(map(str, path))}", Expect.EITHER, dumps(d))
    if kind in ("nan", "inf", "-inf"):
        path = draw(st.sampled_from(numeric))
        return mutated(path, _set_scalar(_get(doc, path), float(kind)), Expect.FAIL)
    if kind in ("minus_one", "zero", "huge"):
        path = draw(st.sampled_from(numeric))
        old = _get(doc, path)
        first = old
        while isinstance(first, list):
            first = first[0]
        new = {"minus_one": -1, "zero": 0, "huge": draw(st.sampled_from([10**18, 1e300, -1e300]))}[kind]
        if isinstance(first, float) and isinstance(new, int):
            new = float(new)
        return mutated(path, _set_scalar(old, new), _expect_number(path, first, new))
    if kind == "string_number":
        path = draw(st.sampled_from(numeric))
        first = _get(doc, path)
        while isinstance(first, list):
            first = first[0]
        return mutated(path, _set_scalar(_get(doc, path), str(first)), Expect.FAIL)
    if kind == "bool":
        path = draw(st.sampled_from(paths))
        old = _get(doc, path)
        if isinstance(old, bool):
            return mutated(path, not old, Expect.EITHER)
        new = _set_scalar(old, True) if _numbers(old) else True
        return mutated(path, new, Expect.FAIL)
    if kind == "wrong_type":
        path = draw(st.sampled_from(paths))
        old = _get(doc, path)
        choices = [v for v in ([1, 2], {"a": 1}, "text", 1.5, [[1, 2]], [{"a": 1}]) if type(v) is not type(old)]
        if _numbers(old) or isinstance(old, bool):
            choices = [c for c in choices if not _numbers(c)]
        return mutated(path, draw(st.sampled_from(choices)), Expect.FAIL)
    if kind == "rename":
        path = draw(st.sampled_from([p for p in paths if isinstance(p[-1], str)]))
        d = tomllib.loads(raw.decode())
        parent = _get(d, path[:-1])
        new_key = draw(st.sampled_from([path[-1] + "x", path[-1][:-1], path[-1].upper() + "_", "x" + path[-1]]))
        parent[new_key] = parent.pop(path[-1])
        return Case(base, f"rename {'.'.join(map(str, path))} -> {new_key!r}", Expect.FAIL, dumps(d))
    if kind == "insert_unknown":
        tables = [()] + [p for p in paths if isinstance(_get(doc, p), dict)]
        path = draw(st.sampled_from(tables))
        key = draw(st.sampled_from(["zz_unknown", "sise_m", "a\nb", "bogus.key"]))
        d = tomllib.loads(raw.decode())
        _get(d, path)[key] = draw(st.sampled_from([1, "x", [1, 2], {"q": 1}]))
        return Case(base, f"insert {key!r} in {'.'.join(map(str, path)) or 'top'}", Expect.FAIL, dumps(d))
    if kind == "duplicate_object":
        arrays = [k for k in ("objects", "actors") if doc.get(k)]
        key = draw(st.sampled_from(arrays))
        d = tomllib.loads(raw.decode())
        i = draw(st.integers(0, len(d[key]) - 1))
        d[key].append(dict(d[key][i]))
        return Case(base, f"duplicate {key}[{i}]", Expect.FAIL, dumps(d))
    if kind == "duplicate_key":
        lines = raw.decode().splitlines(keepends=True)
        keyed = [i for i, line in enumerate(lines) if re.match(r"[a-z_]+ = ", line)]
        i = draw(st.sampled_from(keyed))
        data = "".join(lines[:i + 1] + [lines[i]] + lines[i + 1:]).encode()
        return Case(base, f"duplicate line {i + 1}", Expect.FAIL, data)
    if kind == "deep":
        path = draw(st.sampled_from(paths))
        n = draw(st.sampled_from([40, 400, 5000, 50000]))
        deep = draw(st.sampled_from(["[" * n + "1" + "]" * n, "{a = " * n + "1" + "}" * n]))
        return mutated(path, DEEP, Expect.FAIL, deep)
    if kind in ("bad_name", "good_name"):
        path = draw(st.sampled_from(names))
        new = draw(st.sampled_from(BAD_NAMES if kind == "bad_name" else GOOD_NAMES))
        reserved_ok = path[0] == "scene" and new in RESERVED_NAMES  # only objects and actors clash
        return mutated(path, new, Expect.FAIL if kind == "bad_name" and not reserved_ok else Expect.EITHER)
    if kind == "flip_bytes":
        data = bytearray(raw)
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
        return Case(base, "flip bytes", Expect.EITHER, bytes(data))
    if kind == "non_utf8":
        at = draw(st.integers(0, len(raw)))
        bad = draw(st.sampled_from([b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\x80"]))
        return Case(base, f"invalid UTF-8 at byte {at}", Expect.FAIL, raw[:at] + bad + raw[at:])
    if kind == "binary":
        return Case(base, "binary", Expect.FAIL, draw(st.binary(min_size=1, max_size=256)) + b"\x00\xff")
    if kind == "bom":
        return Case(base, "UTF-8 BOM", Expect.ACCEPT, b"\xef\xbb\xbf" + raw)
    if kind == "truncate":
        at = draw(st.integers(0, len(raw) - 1))
        return Case(base, f"truncated at byte {at}", Expect.EITHER, raw[:at])
    if kind == "empty":
        return Case(base, "empty", Expect.FAIL, b"")
    if kind == "oversized":
        pad = b"# " + b"x" * 1022 + b"\n"
        return Case(base, "2 MiB of comments", Expect.FAIL, raw + pad * 2048)
    if kind == "preset":  # a broken copy of a radar or IMU preset, referenced by path
        d = tomllib.loads(raw.decode())
        rig = "sensors" in d
        which = draw(st.sampled_from(["radar", "imu"] if rig and "imu" in d["sensors"] else ["radar"]))
        table = (d["sensors"] if rig else d)[which]
        table["preset"] = "p.toml"
        pdoc = tomllib.loads(PRESETS[which].decode())
        path = draw(st.sampled_from([p for p in _paths(pdoc) if _numbers(_get(pdoc, p))]))
        first = _get(pdoc, path)
        while isinstance(first, list):
            first = first[0]
        new = draw(st.sampled_from([math.nan, math.inf, -math.inf, str(first), True, 1e300, "delete"]))
        parent = _get(pdoc, path[:-1])
        if new == "delete":
            del parent[path[-1]]
        else:
            parent[path[-1]] = _set_scalar(parent[path[-1]], new)
        return Case(base, f"{which} preset: {'.'.join(map(str, path))} = {new!r}",
                    Expect.EITHER if new == "delete" else Expect.FAIL, dumps(d), extra={"p.toml": dumps(pdoc)})
    special = draw(st.sampled_from(["directory", "device", "missing"]))
    return Case(base, special, Expect.FAIL, special=special)


# -- running one case -----------------------------------------------------------------------
class _Hang(Exception):
    pass


@contextlib.contextmanager
def _time_limit(seconds: float):
    def alarm(signum, frame):
        raise _Hang()

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def materialize(case: Case, directory: Path) -> Path:
    path = directory / case.base
    if case.special == "directory":
        path = directory / "a_directory.toml"
        path.mkdir(exist_ok=True)
    elif case.special == "device":
        path = Path("/dev/zero")
    elif case.special == "missing":
        path = directory / "missing.toml"
    else:
        path.write_bytes(case.data)
    for name, data in case.extra.items():
        (directory / name).write_bytes(data)
    return path


def insane(sc) -> str:
    """Why a loaded scenario is nonsense ('' if it is not): walks every field."""
    def walk(v, where):
        if isinstance(v, float) and not math.isfinite(v):
            return f"{where} = {v}"
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            for f in dataclasses.fields(v):
                if (bad := walk(getattr(v, f.name), f"{where}.{f.name}")):
                    return bad
        if isinstance(v, (tuple, list)):
            for i, x in enumerate(v):
                if (bad := walk(x, f"{where}[{i}]")):
                    return bad
        if isinstance(v, dict):
            for k, x in v.items():
                if (bad := walk(x, f"{where}.{k}")):
                    return bad
        return ""

    if (bad := walk(sc, "scenario")):
        return bad
    if not 1 <= sc.frames.count <= 100_000 or not sc.frames.period_s > 0:
        return f"frames {sc.frames}"
    if not 1 <= sc.solver.max_depth <= 100 or not sc.solver.samples_per_src <= 10**9:
        return f"solver {sc.solver}"
    for o in sc.objects:
        dims = (*o.size_m, o.radius_m or 1.0, o.height_m or 1.0, o.rcs_m2 or 1.0, o.thickness_m, o.scale)
        if any(not x > 0 for x in dims) or not 0 <= o.scattering_coefficient <= 1:
            return f"object {o.name}: {dims}"
    named = [o.name for o in sc.objects] + [a.name for a in sc.actors]
    for n in [sc.name] + named:
        if not NAME_PATTERN.fullmatch(n) or ".." in n or n in RESERVED_NAMES and n != sc.name:
            return f"name {n!r}"
    return ""


def classify(case: Case, directory: Path) -> tuple[str, str]:
    """(class, detail) of loading ``case``; see the module docstring for the classes."""
    path = materialize(case, directory)
    try:
        with _time_limit(HANG_S), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sc = load_scene(path)
    except _Hang:
        return "hang", ""
    except ScenarioError as exc:
        text = str(exc)
        lines = text.split("\nerror: ")  # one line per problem of the file, each printed after 'error: '
        if any("\n" in line or str(path) not in line or not line.strip() for line in lines):
            return "traceback", f"unclean ScenarioError {text!r}"
        return "clean", text
    except (Exception, RecursionError, MemoryError) as exc:  # noqa: BLE001  (the point is to catch all)
        return "traceback", f"{type(exc).__name__}: {str(exc)[:200]}"
    if case.expect is Expect.FAIL:
        return "nonsense", "accepted although it must fail"
    if (why := insane(sc)):
        return "nonsense", why
    return "valid", ""


@settings(max_examples=N_EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
@given(cases())
def test_loader_is_total(case):
    with tempfile.TemporaryDirectory() as tmp:
        cls, detail = classify(case, Path(tmp))
    assert cls in ("valid", "clean"), f"{case.base}: {case.mutation}: {cls}: {detail}"
    if case.expect is Expect.ACCEPT:
        assert cls == "valid", f"{case.base}: {case.mutation} must load: {detail}"


def test_bom_and_good_names_load(tmp_path):
    for base, raw in BASES.items():
        p = tmp_path / base
        p.write_bytes(b"\xef\xbb\xbf" + raw)
        assert load_scene(p).name == tomllib.loads(raw.decode())["scene"]["name"]
    doc = tomllib.loads(BASES["street_canyon.toml"].decode())
    doc["objects"][3]["name"] = "car.1"
    p = tmp_path / "dotted.toml"
    p.write_bytes(dumps(doc))
    assert "car.1" in load_scene(p).object_names()


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "simtest.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


def test_cli_check_is_one_line_or_ok(tmp_path):
    doc = tomllib.loads(BASES["corner_reflector.toml"].decode())
    bad = dict(doc, frames={"count": 3, "period_s": float("nan")})
    cases_ = {"ok.toml": (dumps(doc), 0), "nan.toml": (dumps(bad), 2),
              "bom.toml": (b"\xef\xbb\xbf" + BASES["tunnel.toml"], 0), "bin.toml": (b"\x00\xff\xfe" * 10, 2)}
    for name, (data, code) in cases_.items():
        (tmp_path / name).write_bytes(data)
        r = _cli("check", str(tmp_path / name))
        assert r.returncode == code, (name, r.stdout, r.stderr)
        if code == 2:
            lines = r.stderr.splitlines()
            assert len(lines) == 1 and lines[0].startswith("error: ") and name in lines[0], r.stderr
        else:
            assert "traceback" not in r.stderr.lower() and r.stdout.count("\n") == 1, (r.stdout, r.stderr)
    r = _cli("check", str(tmp_path))
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
    r = _cli("check", "/dev/zero")
    assert r.returncode == 2 and "not a regular file" in r.stderr and len(r.stderr.splitlines()) == 1


@settings(max_examples=4, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
@given(cases())
def test_cli_check_on_generated_cases(case):
    """The real CLI in a subprocess: exit 0 with one summary line, or exit 2 with one error line."""
    with tempfile.TemporaryDirectory() as tmp:
        path = materialize(case, Path(tmp))
        r = _cli("check", str(path))
    errors = r.stderr.splitlines()
    if r.returncode == 0:
        assert r.stdout.count("\n") == 1 and all(e.startswith("warning: ") for e in errors), r.stderr
    else:
        assert r.returncode == 2 and len(errors) == 1 and errors[0].startswith("error: "), r.stderr
        assert str(path) in errors[0], errors[0]


def measure(n: int, seed: int = 0) -> Counter:
    """Class counts of ``n`` generated cases (same cases for the same n and seed)."""
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))  # /dev/zero must not eat the machine
    counts: Counter = Counter()
    by_kind: dict[str, Counter] = {}
    examples: dict[str, list[str]] = {}

    @settings(max_examples=n, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(cases())
    def run(case):
        with tempfile.TemporaryDirectory() as tmp:
            cls, detail = classify(case, Path(tmp))
        counts[cls] += 1
        by_kind.setdefault(case.kind, Counter())[cls] += 1
        examples.setdefault(cls, []).append(f"{case.base}: {case.mutation}: {detail[:160]}")

    run()
    classes = ("valid", "clean", "traceback", "hang", "nonsense")
    print(f"{'mutation':<16}" + "".join(f"{c:>10}" for c in classes))
    for kind, c in sorted(by_kind.items()):
        print(f"{kind:<16}" + "".join(f"{c.get(k, 0):>10}" for k in classes))
    for cls, items in sorted(examples.items()):
        if cls not in ("valid", "clean"):
            print(f"--- {cls} ({len(items)})")
            for line in items[:12]:
                print("   ", line)
    return counts


if __name__ == "__main__":
    total = measure(int(sys.argv[1]) if len(sys.argv) > 1 else 300)
    print(json.dumps({k: total.get(k, 0) for k in ("valid", "clean", "traceback", "hang", "nonsense")}))
