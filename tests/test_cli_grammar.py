"""The one grammar of ``simtest`` and ``mmemp`` (docs/cli.md), checked on every subcommand's argparse parser.

Each rule is a function over one leaf parser that returns its breaches; :func:`test_grammar` runs them all on
both command lines, and the ``test_rule_*`` tests show that each rule fails on a parser that breaks it.
"""

from __future__ import annotations

import argparse

import pytest

from mmemp.cli import build_parser as mmemp_parser
from mmemp.cli import main as mmemp_main
from mmemp.command import Deprecated
from simtest.cli import build_parser as simtest_parser
from simtest.cli import main as simtest_main

#: the positional inputs' names (docs/cli.md, "Inputs")
POSITIONALS = {"DATA", "SCENE", "PRESET", "CAMPAIGN", "RECIPE", "REAL_DIR", "DIR[=METHOD[:SEED]]"}
#: what a value of -o/--output may be called
OUTPUT_METAVARS = {"OUT", "RUN_DIR", "DIR", "FILE.png", "FILE.mcap"}
QUIET_HELP = "no progress bars, tables or notes: errors, warnings and the closing line only"


def leaves(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(command path, parser) of every leaf subcommand."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, p in subs[0].choices.items():
        yield from leaves(p, (*path, name))


def _options(p: argparse.ArgumentParser):
    return [a for a in p._actions if a.option_strings and not isinstance(a, argparse._HelpAction)]


def rule_positional(p) -> list[str]:
    """The positional input has one of the shared names (DATA for a store or frame folder)."""
    bad = []
    for a in p._actions:
        if a.option_strings or isinstance(a, argparse._SubParsersAction):
            continue
        if a.metavar not in POSITIONALS:
            bad.append(f"positional '{a.dest}' is called {a.metavar!r}, not one of {sorted(POSITIONALS)}")
        if a.dest in ("data", "store", "directory") and a.metavar != "DATA":
            bad.append(f"positional '{a.dest}' (a store) must be called DATA")
    return bad


def rule_output(p) -> list[str]:
    """-o is always -o/--output, the output this command writes, with its default (or 'required') in its help."""
    bad = []
    for a in _options(p):
        if "-o" in a.option_strings or "--output" in a.option_strings or a.dest == "output":
            if sorted(a.option_strings) != ["--output", "-o"]:
                bad.append(f"output option spelt {a.option_strings}, not -o/--output")
            if a.metavar not in OUTPUT_METAVARS:
                bad.append(f"-o's value is called {a.metavar!r}, not one of {sorted(OUTPUT_METAVARS)}")
            h = a.help or ""
            if not h.startswith("output "):
                bad.append(f"-o's help does not say what is written ('output directory ...'): {h!r}")
            if "(default " not in h and "required, no default" not in h:
                bad.append(f"-o's help names no default (nor 'required, no default'): {h!r}")
            if a.required != ("required, no default" in h):
                bad.append("-o's help and its required flag disagree")
    return bad


def rule_overwrite(p) -> list[str]:
    """A command with an output has --force (replace); --force only replaces; --resume continues."""
    opts = {s: a for a in _options(p) for s in a.option_strings}
    bad = []
    if "-o" in opts and "--force" not in opts:
        bad.append("writes -o but has no --force (the overwrite policy: refuse, --force to replace)")
    if "--force" in opts and "replace" not in (opts["--force"].help or ""):
        bad.append(f"--force does something other than replacing the output: {opts['--force'].help!r}")
    if "--resume" in opts and "continue" not in (opts["--resume"].help or "") \
            and "finish" not in (opts["--resume"].help or ""):
        bad.append(f"--resume does something other than continuing: {opts['--resume'].help!r}")
    return bad


def rule_frames(p) -> list[str]:
    """--frames is always a number of a sequence's radar frames; old spellings are hidden deprecated aliases."""
    bad = []
    for a in _options(p):
        if "--frames" in a.option_strings and not isinstance(a, Deprecated):
            if "radar frames" not in (a.help or ""):
                bad.append(f"--frames is not a number of radar frames: {a.help!r}")
        if isinstance(a, Deprecated) and a.help is not argparse.SUPPRESS:
            bad.append(f"deprecated {a.option_strings} is listed in --help")
    return bad


def rule_repeated(p) -> list[str]:
    """Flags taking several values take them after one flag (nargs '+'), never by repeating the flag."""
    return [f"{a.option_strings} must take nargs='+' (action 'extend'), not be repeated"
            for a in _options(p) if isinstance(a, argparse._AppendAction)
            and not (isinstance(a, argparse._ExtendAction) and a.nargs in ("+", "*"))]


def rule_quiet(p) -> list[str]:
    """-q/--quiet on every command, with the one help text."""
    q = [a for a in _options(p) if a.dest == "quiet"]
    if not q or sorted(q[0].option_strings) != ["--quiet", "-q"]:
        return ["no -q/--quiet"]
    return [] if (q[0].help or "").startswith(QUIET_HELP) else [f"-q's help is not the shared one: {q[0].help!r}"]


def rule_choices(p) -> list[str]:
    """An option with choices names each of them in its help (and so calls none by another name)."""
    bad = []
    for a in _options(p):
        if a.choices and a.help is not argparse.SUPPRESS:
            missing = [c for c in a.choices if str(c) not in (a.help or "")]
            if missing:
                bad.append(f"{a.option_strings[-1]}'s help does not name the choices {missing}: {a.help!r}")
    return bad


RULES = (rule_positional, rule_output, rule_overwrite, rule_frames, rule_repeated, rule_quiet, rule_choices)


def _all():
    for prog, build in (("simtest", simtest_parser), ("mmemp", mmemp_parser)):
        for path, p in leaves(build()):
            yield prog, path, p


def test_grammar():
    breaches = [f"{prog} {' '.join(path)}: {b}" for prog, path, p in _all() for rule in RULES for b in rule(p)]
    assert not breaches, "\n".join(breaches)


def test_every_command_is_walked():
    names = {f"{prog} {' '.join(path)}" for prog, path, _ in _all()}
    for cmd in ("simtest generate", "simtest view", "simtest report", "mmemp baseline", "mmemp enhance",
                "mmemp refine", "mmemp reconstruct", "mmemp train generator", "mmemp ablation", "mmemp compare"):
        assert cmd in names
    assert len(names) >= 25


def _bad_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    p.add_argument("directory")
    p.add_argument("-o", "--out", help="where")
    p.add_argument("--frames", type=int, help="frames superimposed")
    p.add_argument("--points", action="append")
    p.add_argument("--pose", choices=("drift", "truth"), help="drift (default) or none")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


@pytest.mark.parametrize("rule", RULES, ids=lambda r: r.__name__)
def test_rule_fails_on_a_parser_that_breaks_it(rule):
    assert rule(_bad_parser())


@pytest.mark.parametrize("prog,main", [("simtest", simtest_main), ("mmemp", mmemp_main)])
def test_argument_errors_say_where_help_is(prog, main, capsys):
    for p, path, _ in _all():
        if p != prog:
            continue
        with pytest.raises(SystemExit) if prog == "simtest" else _no_raise() as exc:
            rc = main([*path, "--no-such-flag"])
        rc = exc.value.code if prog == "simtest" else rc
        err = capsys.readouterr().err.strip()
        assert rc == 2
        assert err.count("\n") == 0 and err.startswith("error: ")
        assert err.endswith(f"(see {prog} {' '.join(path)} --help)"), err


class _no_raise:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_refine_frames_is_a_deprecated_alias_of_window(capsys):
    p = dict(leaves(mmemp_parser()))[("refine",)]
    args = p.parse_args(["DATA", "--frames", "4"])
    assert args.window == 4
    assert capsys.readouterr().err.strip() == "warning: --frames is deprecated; use --window"
    assert p.parse_args(["DATA", "--window", "6"]).window == 6


def test_view_points_take_several_directories():
    p = dict(leaves(simtest_parser()))[("view",)]
    args = p.parse_args(["runs/uc", "--points", "A", "B", "--points", "C", "--refine", "R"])
    assert (args.store, args.points, args.refine, args.recon) == ("runs/uc", ["A", "B", "C"], ["R"], [])
