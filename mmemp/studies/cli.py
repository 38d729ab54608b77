"""``mmemp study RECIPE [--data DIR] [--small]``: rebuild what a report needs and rewrite it."""

from __future__ import annotations

import time

from mmemp.command import add_quiet

__all__ = ["add_commands"]


def _cmd_study(args) -> int:
    from mmemp.studies import rejudge_study, run_study

    t0 = time.perf_counter()
    if args.stats_only:
        if args.data:
            from mmemp.errors import MmempError

            raise MmempError("--stats-only reads the report's metrics.parquet only; it takes no --data")
        recipe, _ = rejudge_study(args.recipe, small=args.small)
        print(f"rejudged {recipe.display(recipe.report_dir)} from metrics.parquet "
              f"({time.perf_counter() - t0:.1f} s)")
        return 0
    recipe, _ = run_study(args.recipe, data_dir=args.data, small=args.small)
    print(f"wrote {recipe.display(recipe.report_dir)}/README.md ({time.perf_counter() - t0:.0f} s; "
          f"data in {recipe.data_dir})")
    return 0


def add_commands(subparsers) -> None:
    """Register ``study`` on the ``mmemp`` sub-command parser."""
    p = subparsers.add_parser(
        "study", help="run a report's recipe (reports/NAME/study.toml): build missing data and models, "
                      "rewrite the report",
        description="Reads the recipe, runs mmemp.studies.<study>: builds what is missing under the data folder "
                    "(stores, labels, checkpoints; a second run reuses them), then writes the report's JSON, "
                    "figures and README into the recipe's folder. See docs/studies.md.")
    p.add_argument("recipe", metavar="RECIPE", help="a study.toml, e.g. reports/ablation/study.toml")
    p.add_argument("--data", metavar="DIR",
                   help="data folder (default $MMEMP_STUDY_DATA/NAME or ~/.cache/mmemp-studies/NAME; "
                        "never inside reports/)")
    p.add_argument("--small", action="store_true",
                   help="the recipe's [small] variant (few frames and epochs), report in REPORT/small/")
    p.add_argument("--stats-only", action="store_true",
                   help="recompute the verdicts from the report's metrics.parquet alone (seconds; no data, no "
                        "training) and rewrite its JSON and README")
    add_quiet(p)
    p.set_defaults(func=_cmd_study)
