"""README's results table, made from the reports' JSON: ``python scripts/results_table.py [--check]``.

The rows are :func:`mmemp.studies.tables.rows`: per report the question, the headline figure with its split
and operating point and the JSON's verdict, and a link to the report where the long answer lives. This
script only renders them between README.md's two marker lines below; ``--check`` exits 1 when README.md
differs from what the reports give (a test runs it). It states no figure or verdict of its own
(``tests/test_readme_results.py`` checks it holds no verdict word).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mmemp.studies.tables import rows  # noqa: E402  (the repository's package, not an installed one)

BEGIN = "<!-- results table: made by `python scripts/results_table.py` from the reports' JSON; do not edit -->"
END = "<!-- end of results table -->"
HEADER = ("question", "answer, with its split and operating point", "report")


def cell(text: str) -> str:
    """A markdown table cell: one line, pipes escaped."""
    return " ".join(text.split()).replace("|", "\\|")


def table() -> str:
    """The table between the markers, markers included."""
    lines = [BEGIN, "", "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in rows(ROOT)]
    return "\n".join(lines + ["", END])


def main(argv: list[str]) -> int:
    readme = ROOT / "README.md"
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        print(f"error: {readme}: no results-table markers; put the two marker lines where the table goes",
              file=sys.stderr)
        return 2
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = head + table() + tail
    if "--check" in argv:
        if new != text:
            print("README.md's results table differs from the reports; run `python scripts/results_table.py`",
                  file=sys.stderr)
            return 1
        return 0
    readme.write_text(new)
    print(f"wrote the results table of {readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
