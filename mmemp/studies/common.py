"""What every study shares: building data under the recipe's data folder, statistics, the README's protocol.

Data (each step reuses what exists, so a second run is fast):

* :func:`split_stores` simulates sequences of the frozen split (``mmemp.split``) into
  ``DATA/stores/NAME`` (``simtest generate --resume``; a complete store is left alone);
* :func:`campaign_stores` runs a ``simtest campaign`` file into ``DATA/campaigns/NAME`` (its
  ``index.json`` rows are the stores; a second run resumes);
* :func:`index_stores` reads the stores of one split of a campaign index.

Statistics: :func:`mean_std` (learned rows: mean ± sample std over seeds) and :func:`paired_test`
(a claimed difference between two methods: two-sided Wilcoxon signed-rank test over the per-frame
values both have, :func:`scipy.stats.wilcoxon`).

Pages: :func:`protocol_header` opens every README a study writes (split, operating points and how
they were chosen, seeds, the command that rebuilds it), from the recipe alone.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mmemp.studies.recipe import PROJECT_ROOT, Recipe, RecipeError

__all__ = ["campaign_stores", "fmt_mean_std", "index_stores", "log", "mean_std", "paired_test", "protocol_header",
           "split_stores", "store_complete", "timed"]


def log(recipe: Recipe, message: str) -> None:
    """One progress line on stderr, prefixed with the study's name."""
    print(f"{recipe.study}: {message}", file=sys.stderr, flush=True)


def timed(recipe: Recipe, timings: dict[str, float], step: str, fn: Callable[[], Any]) -> Any:
    """Run ``fn()``, record its wall time in seconds under ``timings[step]`` (results keep them)."""
    t0 = time.perf_counter()
    out = fn()
    timings[step] = round(timings.get(step, 0.0) + time.perf_counter() - t0, 2)
    return out


# -- data ---------------------------------------------------------------------------------------------


def store_complete(store: Path) -> bool:
    """Whether ``store`` holds every radar frame its manifest declares and the closing truth record."""
    try:
        n = int(json.loads((store / "manifest.json").read_text())["n_frames"])
    except (OSError, ValueError, KeyError):
        return False
    return (store / "frames" / "truth.json").is_file() and len(list((store / "frames" / "radar").glob("*.json"))) >= n


def split_stores(recipe: Recipe, names: Sequence[str], *, frames: int | None = None) -> dict[str, Path]:
    """Simulate the split's sequences ``names`` into ``DATA/stores/NAME``; name -> store path.

    ``frames``: simulate only the first ``frames`` radar frames (a small recipe); the store then goes
    to ``DATA/stores/NAME-fFRAMES`` so it is never mistaken for the full sequence.
    """
    from mmemp.split import SplitError, load_split

    split = load_split(recipe.split)
    out: dict[str, Path] = {}
    for name in names:
        try:
            seq = split.get(name)
        except SplitError as exc:
            raise RecipeError(f"{recipe.display(recipe.path)}: {exc}; name a sequence of the split file") from None
        store = recipe.data_dir / "stores" / (name if frames is None else f"{name}-f{frames}")
        out[name] = store
        if store_complete(store):
            continue
        log(recipe, f"simulating {name} ({seq.split}) into {recipe.display(store)}")
        scene_dir = recipe.data_dir / "stores" / "scenes"
        scene_dir.mkdir(parents=True, exist_ok=True)
        args = seq.generate_args(scene_dir, store)
        if frames is not None:
            if seq.ego is not None:  # ego drives carry their frame count in the written scene
                args = ["generate", str(_with_frames(seq.write_scene(scene_dir), frames)), "-o", str(store)]
            else:
                args = [a for a in args]
                if "--frames" in args:
                    args[args.index("--frames") + 1] = str(frames)
                else:
                    args += ["--frames", str(frames)]
        _simtest(args + ["--resume", "-q"])
    return out


def _with_frames(scene: Path, frames: int) -> Path:
    import tomllib

    import tomli_w

    doc = tomllib.loads(scene.read_text())
    doc.setdefault("frames", {})["count"] = int(frames)
    out = scene.with_name(f"{scene.stem}-f{frames}.toml")
    text = tomli_w.dumps(doc)
    if not out.is_file() or out.read_text() != text:
        out.write_text(text)
    return out


def _simtest(args: list[str]) -> None:
    proc = subprocess.run([sys.executable, "-m", "simtest.cli", *args], stderr=subprocess.PIPE, text=True)
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        raise RecipeError(f"simtest {args[0]} failed: {lines[-1] if lines else f'exit {proc.returncode}'}")


def campaign_stores(recipe: Recipe, campaign_file: Path, *, workers: int = 1) -> Path:
    """Run the campaign ``campaign_file`` into ``DATA/campaigns/<its stem>`` (resuming), return its ``index.json``."""
    out = recipe.data_dir / "campaigns" / campaign_file.stem
    index = out / "index.json"
    if index.is_file():
        rows = json.loads(index.read_text()).get("sequences", [])
        if rows and all(r.get("status") == "done" for r in rows):
            return index
    log(recipe, f"campaign {campaign_file.name} into {recipe.display(out)}")
    _simtest(["campaign", str(campaign_file), "-o", str(out), "--workers", str(workers)]
             + (["--resume"] if index.is_file() else []))
    return index


def index_stores(index_path: Path, split: str | None = None) -> list[Path]:
    """The finished stores of a campaign index (one split, or all), in index order.

    Uses ``simtest.campaign.index.stores`` where it exists; else reads the rows (``name``, ``split``,
    ``store`` relative to the index's folder or, in older indexes, the sequence name, ``status``).
    """
    try:
        from simtest.campaign.index import stores as _stores  # type: ignore[import-not-found]
    except ImportError:
        _stores = None
    if _stores is not None:
        return [Path(p) for p in _stores(index_path, split)]
    doc = json.loads(Path(index_path).read_text())
    rows = doc.get("sequences", doc.get("rows", [])) if isinstance(doc, dict) else doc
    base = Path(index_path).parent
    return [base / r.get("store", r["name"]) for r in rows
            if r.get("status") == "done" and (split is None or r.get("split") == split)]


# -- statistics -----------------------------------------------------------------------------------------


def mean_std(values: Sequence[float | None]) -> dict[str, Any]:
    """``{"mean", "std", "n", "values"}`` of the defined values (std: sample std, ddof 1; None below 2)."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return {"mean": None, "std": None, "n": 0, "values": list(values)}
    m = sum(v) / len(v)
    s = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else None
    return {"mean": m, "std": s, "n": len(v), "values": list(values)}


def fmt_mean_std(ms: dict[str, Any] | None, spec: str = ".1f") -> str:
    """``"12.3 ± 0.4"`` (``"12.3"`` for one value, ``"-"`` for none)."""
    if not ms or ms.get("mean") is None:
        return "-"
    if ms.get("std") is None:
        return format(ms["mean"], spec)
    return f"{format(ms['mean'], spec)} ± {format(ms['std'], spec)}"


def paired_test(a: Sequence[float | None], b: Sequence[float | None]) -> dict[str, Any]:
    """Two-sided Wilcoxon signed-rank test of per-frame values ``a`` against ``b`` (same frames, same order).

    Frames where either value is undefined are left out. Returns ``n`` (frames used), ``median_diff``
    (median of a - b), ``a_better_frames`` / ``b_better_frames`` (counts of a > b and a < b) and ``p``
    (None with fewer than 6 differing frames, where the test cannot reach 5 %).
    """
    import numpy as np
    from scipy.stats import wilcoxon

    if len(a) != len(b):
        raise ValueError(f"paired_test: {len(a)} against {len(b)} values; the frames must match")
    pairs = [(float(x), float(y)) for x, y in zip(a, b)
             if x is not None and y is not None and math.isfinite(float(x)) and math.isfinite(float(y))]
    if not pairs:
        return {"n": 0, "median_diff": None, "a_better_frames": 0, "b_better_frames": 0, "p": None}
    d = np.array([x - y for x, y in pairs])
    out = {"n": len(pairs), "median_diff": float(np.median(d)), "a_better_frames": int((d > 0).sum()),
           "b_better_frames": int((d < 0).sum()), "p": None}
    if int((d != 0).sum()) >= 6:
        out["p"] = float(wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)
    return out


# -- pages ----------------------------------------------------------------------------------------------


def protocol_header(recipe: Recipe, title: str, *, sequences: dict[str, Sequence[str]] | None = None,
                    extra: Sequence[tuple[str, str]] = ()) -> list[str]:
    """The opening lines of a study's README: title, then its protocol from the recipe.

    Args:
        recipe: the study's recipe (``[protocol]`` holds ``summary``, ``operating_points``, ``truth``, ``notes``).
        title: the page's ``#`` title.
        sequences: role -> sequence or store names (e.g. ``{"train": [...], "test": [...]}``).
        extra: more ``(label, text)`` protocol lines from the study (e.g. the measured wall time).
    """
    from mmemp.split import load_split

    split = load_split(recipe.split)
    cmd = f"mmemp study {recipe.display(recipe.path)}" + (" --small" if recipe.small else "")
    L = [f"# {title}", "", "## Protocol", ""]
    summary = recipe.get("protocol.summary", None, str)
    if summary:
        L += [summary.strip(), ""]
    L.append(f"- **Split**: `{recipe.display(recipe.split)}` (`{split.name}`): weights fitted on train, every "
             "choice made on validation, test scored once.")
    for role, names in (sequences or {}).items():
        names = list(names)
        L.append(f"- **{role}** ({len(names)}): " + ", ".join(f"`{n}`" for n in names))
    op = recipe.get("protocol.operating_points", None, str)
    if op:
        L.append(f"- **Operating points**: {op.strip()}")
    truth = recipe.get("protocol.truth", None, str)
    if truth:
        L.append(f"- **Truth**: {truth.strip()}")
    L.append(f"- **Seeds**: {', '.join(str(s) for s in recipe.seeds)}")
    for label, text in extra:
        L.append(f"- **{label}**: {text}")
    notes = recipe.get("protocol.notes", None, str)
    if notes:
        L.append(f"- {notes.strip()}")
    link = recipe.path.name if not recipe.small else "../" + recipe.path.name
    L += [f"- **Rebuild**: `{cmd} [--data DIR]` (recipe [`{recipe.path.name}`]({link}); data and checkpoints "
          f"under DATA, default `~/.cache/mmemp-studies/{recipe.name}{'-small' if recipe.small else ''}`; a second "
          "run reuses them).", ""]
    return L


def project_path(path: str | Path) -> Path:
    """A path relative to the project root (as recipes write them) made absolute."""
    p = Path(path)
    return p if p.is_absolute() else PROJECT_ROOT / p
