"""What every ``mmemp`` command line shares: the parser, the run with its error handling, the printed table.

:mod:`mmemp.cli` builds the full ``mmemp`` parser from these and hands each stage's ``add_commands`` the
sub-command parser; a stage's own ``main`` (``python -m mmemp.recon.cli ...``) runs the same way with
only its commands registered, so no stage imports the top-level command line.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from mmemp.errors import MmempError

__all__ = ["DESCRIPTION", "Parser", "command_line", "print_table", "run"]

DESCRIPTION = ("mmEMP on simulated sequences: baselines, metrics, reports. Every array read from a store is checked, "
               "on first access, against the SHA-256 its frame's record holds: a damaged frame ends in one error "
               "line naming the frame and the array.")


class Parser(argparse.ArgumentParser):
    """argparse whose usage errors become MmempError (one line, exit 2) instead of a usage dump."""

    def error(self, message: str):  # type: ignore[override]
        raise MmempError(f"{self.prog}: {message}")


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
