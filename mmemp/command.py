"""What every ``mmemp`` command line shares: the parser, the run with its error handling, the printed table.

:mod:`mmemp.cli` builds the full ``mmemp`` parser from these and hands each stage's ``add_commands`` the
sub-command parser; a stage's own ``main`` (``python -m mmemp.recon.cli ...``) runs the same way with
only its commands registered, so no stage imports the top-level command line.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from mmemp.errors import MmempError

__all__ = ["DESCRIPTION", "Deprecated", "Parser", "add_force", "add_quiet", "command_line", "print_table",
           "progress", "refuse_existing", "replace_output", "run"]

DESCRIPTION = ("mmEMP on simulated sequences: baselines, metrics, reports. Every array read from a store is checked, "
               "on first access, against the SHA-256 its frame's record holds: a damaged frame ends in one error "
               "line naming the frame and the array.")


class Parser(argparse.ArgumentParser):
    """argparse whose usage errors become MmempError (one line, exit 2) instead of a usage dump."""

    def error(self, message: str):  # type: ignore[override]
        raise MmempError(f"{self.prog}: {message} (see {self.prog} --help)")


class Deprecated(argparse.Action):
    """An old spelling of an option (hidden from ``--help``): sets the new option's ``dest`` and prints one
    ``warning:`` line naming the new spelling."""

    def __init__(self, option_strings, dest, new: str = "", **kw):
        self.new = new
        super().__init__(option_strings, dest, help=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"warning: {option_string} is deprecated; use {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def add_quiet(p: argparse.ArgumentParser) -> None:
    """``-q/--quiet``, the same on every command (docs/cli.md)."""
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bars, tables or notes: errors, warnings and the closing line only")


def add_force(p: argparse.ArgumentParser, what: str = "OUT") -> None:
    """``--force``: replace an existing output (docs/cli.md: the overwrite policy)."""
    p.add_argument("--force", action="store_true", help=f"replace an existing non-empty {what}")


def progress(args: argparse.Namespace) -> bool:
    """Progress bars: on a terminal only, never with ``-q`` (a redirected log gets one line per stage)."""
    return not getattr(args, "quiet", False) and sys.stderr.isatty()


def refuse_existing(path: str | Path, force: bool, flag: str = "-o") -> None:
    """The overwrite policy: an existing non-empty output is refused unless ``--force`` (which replaces it)."""
    path = Path(path)
    if force or not path.exists() or (path.is_dir() and not any(path.iterdir())):
        return
    raise MmempError(f"{flag} {path}: exists and is not empty; give a new {flag}, or --force to replace it")


def replace_output(path: str | Path, force: bool, marker: str, flag: str = "-o") -> None:
    """:func:`refuse_existing`, then with ``--force`` remove the old output, so that nothing of it is left
    behind (a stale ``metrics.json`` would describe other points). Only an output of this command's kind,
    a directory holding ``marker`` (``points.json``, ...), is removed; anything else is refused even so."""
    import shutil

    refuse_existing(path, force, flag)
    path = Path(path)
    if not force or not path.exists():
        return
    if not path.is_dir() or path.is_symlink():
        if marker:  # a file where a directory goes
            raise MmempError(f"{flag} {path}: not a directory; --force replaces only an earlier output "
                             f"(a directory with {marker})")
        path.unlink()
        return
    if any(path.iterdir()):
        if not (path / marker).is_file():
            raise MmempError(f"{flag} {path}: holds no {marker}, so it is no earlier output of this command; "
                             "--force replaces only those: give a new -o")
        shutil.rmtree(path)


def command_line(*add_commands: Callable[[argparse._SubParsersAction], None]
                 ) -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    """The ``mmemp`` parser (``--no-verify`` and the sub-command parser) with each ``add_commands``
    applied to its sub-command parser; returns the parser and the sub-command parser."""
    ap = Parser(prog="mmemp", description=DESCRIPTION)
    ap.add_argument("--no-verify", action="store_true",
                    help="before the command (`mmemp --no-verify CMD ...`): skip the digest check of store "
                         "arrays, for speed; damage on disk then goes unnoticed (run `simtest verify DATA` first)")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=Parser)
    for add in add_commands:
        add(sub)
    return ap, sub


def run(build_parser: Callable[[], argparse.ArgumentParser], argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) with ``build_parser()`` and run the chosen command.

    Store arrays are digest-checked unless ``--no-verify``; bad input (MmempError, SimtestError) ends in
    one ``error: ...`` line on stderr and exit status 2, Ctrl-C in status 130.
    """
    from simtest.errors import SimtestError

    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
        args.argv = argv  # recorded by stages that log their own command (training)
        from simtest.store import verification

        with verification(not args.no_verify):
            return args.func(args)
    except (MmempError, SimtestError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def print_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
    """Print ``rows`` under ``header``, every column right-aligned to its widest cell."""
    widths = [max(len(h), *(len(r[k]) for r in rows)) for k, h in enumerate(header)]
    print("  ".join(h.rjust(w) for h, w in zip(header, widths)))
    for r in rows:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths)))
