"""Every experiment of the project, one module a study; the method packages never import this package.

A study is ``mmemp/studies/<name>.py`` exposing

* ``run(recipe: Recipe) -> dict``: JSON-able results; builds missing data and models under
  ``recipe.data_dir`` and reuses what exists (a second run is fast);
* ``write(results: dict, recipe: Recipe) -> None``: JSON, PNG and README.md into ``recipe.report_dir``,
  the README opening with its protocol (:func:`mmemp.studies.common.protocol_header`);

and optionally ``RECIPE_KEYS`` (the dotted recipe keys it reads; others are rejected). Its recipe is
``reports/<name>/study.toml`` (:mod:`mmemp.studies.recipe`); ``mmemp study RECIPE [--data DIR]
[--small]`` runs it (:func:`run_study`). A study that states comparisons also exposes ``RESULTS_FILE`` (its
JSON in the report folder), ``metric_table(results)`` (the per-(drive, frame, seed, method) long table,
:mod:`mmemp.stats`) and ``rejudge(results, table)`` (the verdicts from that table); ``mmemp study RECIPE
--stats-only`` (:func:`rejudge_study`) recomputes them from ``metrics.parquet`` alone and rewrites the report.
A study calls the method packages' public functions only
and never another study's internals (shared pieces live in :mod:`mmemp.studies.common`).
docs/studies.md has the contract and how to rerun each report.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from mmemp.studies.recipe import Recipe, RecipeError, load_recipe

__all__ = ["Recipe", "RecipeError", "load_recipe", "load_study", "rejudge_study", "run_study"]


def load_study(name: str, recipe: str | Path = "study.toml"):
    """The study module ``mmemp.studies.<name>``; RecipeError (naming ``recipe``) if there is none or it lacks
    run / write."""
    try:
        mod = importlib.import_module(f"mmemp.studies.{name}")
    except ModuleNotFoundError as exc:
        if exc.name != f"mmemp.studies.{name}":
            raise
        here = Path(__file__).parent
        known = sorted(p.stem for p in here.glob("*.py") if p.stem not in {"__init__", "recipe", "common", "cli"})
        raise RecipeError(f"{recipe}: [study] no study module mmemp/studies/{name}.py; known: "
                          f"{', '.join(known)}") from None
    for fn in ("run", "write"):
        if not callable(getattr(mod, fn, None)):
            raise RecipeError(f"{recipe}: [study] mmemp/studies/{name}.py has no {fn}(); a study exposes "
                              "run(recipe) and write(results, recipe)")
    return mod


def run_study(path: str | Path, *, data_dir: str | Path | None = None, small: bool = False) -> tuple[Recipe, Any]:
    """Load the recipe, import its study, ``run`` then ``write``; returns (recipe, results)."""
    first = load_recipe(path, data_dir=data_dir, small=small)
    mod = load_study(first.study, path)
    keys = getattr(mod, "RECIPE_KEYS", None)
    recipe = first if keys is None else load_recipe(path, data_dir=data_dir, small=small, known_keys=keys)
    recipe.data_dir.mkdir(parents=True, exist_ok=True)
    results = mod.run(recipe)
    mod.write(results, recipe)
    return recipe, results


def rejudge_study(path: str | Path, *, small: bool = False) -> tuple[Recipe, Any]:
    """Recompute a report's verdicts from its committed metric table and rewrite its JSON and README (no data).

    Reads ``REPORT/metrics.parquet``; a report that has none yet (made before the tables existed) gets it built
    from the per-frame figures of its JSON first (``metric_table``), and it is written beside the JSON.
    """
    import json
    import sys

    from mmemp.stats import read_table, write_table

    recipe = load_recipe(path, small=small)
    mod = load_study(recipe.study, path)
    if not all(hasattr(mod, k) for k in ("RESULTS_FILE", "metric_table", "rejudge")):
        raise RecipeError(f"{path}: study '{recipe.study}' states no comparison to judge; --stats-only applies to "
                          "studies with RESULTS_FILE, metric_table and rejudge (docs/studies.md)")
    doc = recipe.report_dir / mod.RESULTS_FILE
    if not doc.is_file():
        raise RecipeError(f"{doc}: no results to judge; run `mmemp study {path}` first")
    results = json.loads(doc.read_text())
    parquet = recipe.report_dir / "metrics.parquet"
    if parquet.is_file():
        table = read_table(parquet)
    else:
        table = mod.metric_table(results)
        write_table(table, parquet)
        print(f"{recipe.study}: built {recipe.display(parquet)} from {recipe.display(doc)}", file=sys.stderr)
    results = mod.rejudge(results, table)
    mod.write(results, recipe)
    return recipe, results
