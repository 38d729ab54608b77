"""The statistics every study and ``mmemp compare`` use: the drive is the unit, training seeds are replicates.

**Unit.** The unit of evidence is the *drive* (one sequence in its own geometry instance). Frames of one
drive are near copies of each other (neighbouring frames share the scene, the trajectory and most of the
clutter), so they are averaged into one figure per (method, seed, drive) and never counted as samples.

**Seeds.** A training seed's effect is shared by every drive its model is scored on: a model that happened
to train well is good everywhere. Averaging the seeds per frame or per drive and then testing over drives
would take that shared shift for a method effect (the failure of the old Table I test). So the seeds stay
apart: the per-(method, seed) figure averaged over drives is a replicate of the method, and their spread
enters both the test and the confidence interval.

**Input.** A long table (:func:`long_table`; a :class:`pyarrow.Table`, or a mapping of equal-length numpy
arrays) with columns ``drive`` (str), ``frame`` (int; -1 where only a drive-level figure exists),
``seed`` (int; -1 for a deterministic method), ``method`` (str) and one float column per metric (NaN where
undefined). :func:`write_table` / :func:`read_table` keep it as Parquet.

**Model.** For methods A and B scored on drives d = 1..D with seeds s (S_A and S_B of them), the drive-level
figure is ``Y_A[s, d] = mu_A + a_s + c_d + g_Ad + e_Asd`` (``a_s`` the seed's shared effect, ``c_d`` the drive,
common to both methods and cancelled by pairing, ``g_Ad`` the method-by-drive interaction). The effect is
``delta = mean_d(mean_s Y_A[s, d] - mean_t Y_B[t, d])``.

**Test** (:func:`compare`), two parts, both must reject (``p`` is the larger of the two):

1. *drive level*: a two-sided sign-flip permutation test over the D drive differences ``D_d`` (seeds
   averaged), exact over all 2^D sign vectors up to :data:`EXACT_MAX_DRIVES` drives (Monte-Carlo beyond).
   Distribution-free; its smallest p is ``2 / 2^D``, so 5 or fewer drives can never reach 5 %.
2. *drive and seed variance*: a t test of ``delta`` with the variance of both levels,
   ``V = var_s(r_A) / S_A + var_t(r_B) / S_B + var_d(D_d) / D`` (``r_A[s]`` the seed's figure averaged over
   drives; a method with one seed, e.g. CFAR, adds no seed term), with Welch-Satterthwaite degrees of
   freedom. Each term's expectation contains the residual variance, so ``V`` overestimates ``Var(delta)`` by
   ``sigma_e^2 (1/S_A + 1/S_B) / D``: conservative. This is where the seeds enter: a difference that the
   seeds' own spread could make is not significant however many drives or frames agree.

Taking the larger p of a valid test and any other test is again a valid test (it rejects less), and
``tests/test_stats.py`` / ``benchmarks/stats_calibration.py`` check the type-I error on null data shaped
like the studies (drives x AR(1) frames x seeds with a per-(method, seed) effect shared across drives).

**CI.** Two-level bootstrap (:func:`estimate`, :func:`compare`): each replicate resamples the drives with
replacement and, independently, the seeds within each method, and recomputes the figure; the 95 %
percentile interval. ``numpy.random.Generator`` seeded by the caller, so a rerun gives the same interval.

**Power.** :func:`compare` also gives the minimum detectable effect at 80 % power and 5 % two-sided,
``MDE = (t_{0.975, df} + t_{0.80, df}) * sqrt(V)`` from the same drive- and seed-level spread.

**Family.** :func:`holm` adjusts the p of one table's comparisons (Holm's step-down, family-wise 5 %).

**Verdict** (:func:`verdict`, one vocabulary, :data:`VERDICTS`): ``holds`` (Holm-adjusted p < 0.05 and the
two-level CI excludes zero on the claimed side), ``reversed`` (the same, on the other side), ``no difference
shown (MDE x)`` and ``underpowered (N drives)`` when the design cannot reach p < 0.05 at all: the smallest
p the sign-flip test can give over N drives, times the number of comparisons in the table (Holm's factor
for the smallest p), is not below 5 %.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmemp.errors import MmempError

__all__ = ["ALPHA", "COLUMNS", "EXACT_MAX_DRIVES", "HOLDS", "NO_DIFFERENCE", "REVERSED", "UNDERPOWERED",
           "VERDICTS", "Claim", "compare", "compare_matrices", "drive_matrix", "estimate", "holm", "judge",
           "long_table", "min_p_signflip", "read_table", "signflip_p", "verdict", "verdict_kind", "write_table"]

#: family-wise level of every verdict
ALPHA = 0.05
#: the verdict vocabulary: these four words (the last two with their figure in brackets) and no others
HOLDS = "holds"
REVERSED = "reversed"
NO_DIFFERENCE = "no difference shown"
UNDERPOWERED = "underpowered"
VERDICTS = (HOLDS, REVERSED, NO_DIFFERENCE, UNDERPOWERED)
#: the key columns of a long table (every other column is a metric)
COLUMNS = ("drive", "frame", "seed", "method")
#: up to this many drives the sign-flip test enumerates every sign vector (2^16 = 65536)
EXACT_MAX_DRIVES = 16
_MC_FLIPS = 1 << 16
_BOOT = 2000


# -- the long table ---------------------------------------------------------------------------------------


def long_table(drive: Sequence[str], frame: Sequence[int], seed: Sequence[int], method: Sequence[str],
               **metrics: Sequence[float | None]):
    """A :class:`pyarrow.Table` with the key columns and one float64 column per metric (None -> NaN)."""
    import pyarrow as pa

    n = len(drive)
    cols = {"drive": pa.array([str(x) for x in drive], pa.string()),
            "frame": pa.array(np.asarray(frame, dtype=np.int64)),
            "seed": pa.array(np.asarray(seed, dtype=np.int64)),
            "method": pa.array([str(x) for x in method], pa.string())}
    for k, v in metrics.items():
        if k in COLUMNS:
            raise MmempError(f"long_table: '{k}' is a key column, not a metric")
        cols[k] = pa.array(np.array([np.nan if x is None else float(x) for x in v], dtype=np.float64))
    for k, v in cols.items():
        if len(v) != n:
            raise MmempError(f"long_table: column '{k}' has {len(v)} values, 'drive' {n}")
    return pa.table(cols)


def write_table(table, path: str | Path) -> Path:
    """Write a long table as Parquet (zstd, deterministic: no timestamps in the file)."""
    import pyarrow.parquet as pq

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(_as_arrow(table), path, compression="zstd")
    return path


def read_table(path: str | Path):
    """Read a long table written by :func:`write_table`; MmempError when it is missing or lacks a key column."""
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        raise MmempError(f"{path}: no metric table; a study writes it as reports/NAME/metrics.parquet")
    try:
        t = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several kinds on a damaged file
        raise MmempError(f"{path}: not a readable Parquet table ({exc})") from None
    missing = [c for c in COLUMNS if c not in t.column_names]
    if missing:
        raise MmempError(f"{path}: the metric table lacks the column(s) {', '.join(missing)}")
    return t


def _as_arrow(table):
    import pyarrow as pa

    if isinstance(table, pa.Table):
        return table
    if isinstance(table, Mapping):
        return long_table(table["drive"], table["frame"], table["seed"], table["method"],
                          **{k: v for k, v in table.items() if k not in COLUMNS})
    raise MmempError(f"expected a pyarrow table or a mapping of columns, got {type(table).__name__}")


def _columns(table, metric: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t = _as_arrow(table)
    if metric not in t.column_names:
        raise MmempError(f"the metric table has no column '{metric}'; it has "
                         f"{', '.join(c for c in t.column_names if c not in COLUMNS) or 'no metric'}")
    return (t["drive"].to_numpy(zero_copy_only=False).astype(str), t["seed"].to_numpy().astype(np.int64),
            t["method"].to_numpy(zero_copy_only=False).astype(str),
            t[metric].to_numpy(zero_copy_only=False).astype(np.float64))


def drive_matrix(table, method: str, metric: str) -> tuple[list[str], list[int], np.ndarray, int]:
    """A method's drive-level figures: (drives, seeds, ``Y[seed, drive]`` (frames averaged, NaN where a seed has
    no defined frame on a drive), frames used).

    Each (seed, drive) figure is the mean of the metric over that drive's frames where it is defined.
    """
    drive, seed, meth, val = _columns(table, metric)
    sel = (meth == method) & np.isfinite(val)
    if not sel.any():
        raise MmempError(f"no defined '{metric}' value for method '{method}' in the metric table")
    drives, di = np.unique(drive[sel], return_inverse=True)
    seeds, si = np.unique(seed[sel], return_inverse=True)
    shape = (len(seeds), len(drives))
    total = np.bincount(si * len(drives) + di, weights=val[sel], minlength=shape[0] * shape[1]).reshape(shape)
    count = np.bincount(si * len(drives) + di, minlength=shape[0] * shape[1]).reshape(shape)
    y = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return [str(x) for x in drives], [int(x) for x in seeds], y, int(sel.sum())


# -- estimates ----------------------------------------------------------------------------------------------


def _boot_indices(rng: np.random.Generator, n_boot: int, n: int) -> np.ndarray:
    """[n_boot, n] counts of each index in a resample with replacement of n."""
    return rng.multinomial(n, np.full(n, 1.0 / n), size=n_boot).astype(np.float64)


def _boot_drive_means(y: np.ndarray, seed_counts: np.ndarray, drive_counts: np.ndarray) -> np.ndarray:
    """Per replicate, the mean over resampled drives of the mean over resampled seeds of ``y[seed, drive]``."""
    per_drive = seed_counts @ y / y.shape[0]                 # [B, D]: seeds resampled
    return (per_drive * drive_counts).sum(1) / y.shape[1]    # drives resampled


def _complete(y: np.ndarray, drives: list[str]) -> tuple[np.ndarray, list[str]]:
    keep = np.all(np.isfinite(y), axis=0)
    return y[:, keep], [d for d, k in zip(drives, keep) if k]


def estimate(table, method: str, metric: str, *, n_boot: int = _BOOT, rng: int | np.random.Generator = 0,
             level: float = 0.95) -> dict[str, Any]:
    """A method's figure with its two-level (drive, seed) bootstrap CI.

    Drives where some seed has no defined value are left out (every seed is scored on the same drives).

    Returns:
        ``{"mean", "ci": [lo, hi], "n_drives", "n_seeds", "n_frames", "seed_means", "drive_means", "seed_sd"}``:
        ``mean`` over drives of the mean over seeds; ``seed_means`` each seed's figure averaged over drives;
        ``seed_sd`` their sample standard deviation (None below 2 seeds).
    """
    drives, seeds, y, n_frames = drive_matrix(table, method, metric)
    y, drives = _complete(y, drives)
    if y.shape[1] == 0:
        raise MmempError(f"method '{method}': no drive where every seed has a defined '{metric}'")
    g = np.random.default_rng(rng)
    bs = _boot_drive_means(y, _boot_indices(g, n_boot, y.shape[0]), _boot_indices(g, n_boot, y.shape[1]))
    q = (1 - level) / 2
    r = y.mean(1)
    return {"mean": float(y.mean()), "ci": [float(np.quantile(bs, q)), float(np.quantile(bs, 1 - q))],
            "n_drives": len(drives), "n_seeds": len(seeds), "n_frames": n_frames,
            "seed_means": {str(s): float(v) for s, v in zip(seeds, r)},
            "drive_means": {d: float(v) for d, v in zip(drives, y.mean(0))},
            "seed_sd": float(np.std(r, ddof=1)) if len(r) > 1 else None}


# -- the paired comparison ----------------------------------------------------------------------------------


def min_p_signflip(n_drives: int) -> float:
    """The smallest two-sided p a sign-flip test over ``n_drives`` differences can give (1 with none)."""
    return 1.0 if n_drives < 1 else min(1.0, 2.0 / 2 ** n_drives)


def signflip_p(d: np.ndarray, *, rng: int | np.random.Generator = 0) -> float:
    """Two-sided sign-flip permutation p of the mean of ``d`` against zero (exact up to EXACT_MAX_DRIVES values).

    The observed sign vector is counted, so p >= 2 / 2^n; ties within 1e-12 relative count as extreme.
    """
    d = np.asarray(d, np.float64)
    n = len(d)
    if n == 0:
        return 1.0
    obs = abs(d.mean())
    tol = 1e-12 * max(1.0, float(np.abs(d).max()))
    if n <= EXACT_MAX_DRIVES:
        signs = 1 - 2 * ((np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1)
        return float(np.mean(np.abs(signs @ d) / n >= obs - tol))
    g = np.random.default_rng(rng)
    signs = g.choice((-1.0, 1.0), size=(_MC_FLIPS, n))
    hits = int(np.sum(np.abs(signs @ d) / n >= obs - tol))
    return (hits + 1) / (_MC_FLIPS + 1)


def compare(table, a: str, b: str, metric: str, *, higher_is_better: bool = True, n_boot: int = _BOOT,
            rng: int | np.random.Generator = 0, level: float = 0.95) -> dict[str, Any]:
    """Method ``a`` against ``b`` on ``metric`` of a long table, paired by drive (the module's docstring has the
    design; :func:`compare_matrices` does the work).

    Only drives where every seed of both methods has a defined value are used.

    Returns:
        :func:`compare_matrices`'s result with ``metric``, ``a``, ``b``, ``n_seeds`` ({a: S_A, b: S_B}),
        ``n_frames`` (frames of both methods used), ``drives`` (their names), ``drive_diffs`` (drive -> a - b)
        and ``seed_means`` (method -> seed -> figure averaged over the drives).
    """
    if a == b:
        raise MmempError(f"compare: method '{a}' against itself")
    da, sa, ya, fa = drive_matrix(table, a, metric)
    db, sb, yb, fb = drive_matrix(table, b, metric)
    common = sorted(set(da) & set(db))
    ya = ya[:, [da.index(x) for x in common]]
    yb = yb[:, [db.index(x) for x in common]]
    keep = np.all(np.isfinite(ya), 0) & np.all(np.isfinite(yb), 0)
    ya, yb = ya[:, keep], yb[:, keep]
    drives = [x for x, k in zip(common, keep) if k]
    if not drives:
        raise MmempError(f"compare: methods '{a}' and '{b}' share no drive with a defined '{metric}'")
    out = compare_matrices(ya, yb, higher_is_better=higher_is_better, n_boot=n_boot, rng=rng, level=level,
                           names=(a, b))
    diffs = ya.mean(0) - yb.mean(0)
    return {"metric": metric, "a": a, "b": b, "n_seeds": {a: len(sa), b: len(sb)}, "n_frames": fa + fb,
            "drives": drives, **out, "drive_diffs": {x: float(v) for x, v in zip(drives, diffs)},
            "seed_means": {a: {str(s): float(v) for s, v in zip(sa, ya.mean(1))},
                           b: {str(s): float(v) for s, v in zip(sb, yb.mean(1))}}}


def compare_matrices(ya: np.ndarray, yb: np.ndarray, *, higher_is_better: bool = True, n_boot: int = _BOOT,
                     rng: int | np.random.Generator = 0, level: float = 0.95,
                     names: tuple[str, str] = ("a", "b")) -> dict[str, Any]:
    """The paired comparison of drive-level figures ``ya[seed, drive]`` and ``yb[seed, drive]`` (same drives, all
    finite; a deterministic method has one row).

    Returns:
        ``delta`` (a - b, drives and seeds averaged), ``ci`` (two-level bootstrap, ``level``), ``p`` (the larger of
        ``p_signflip`` and ``p_t``), ``df`` (Satterthwaite), ``se``, ``mde`` (80 % power at 5 %), ``p_min`` (the
        smallest p the sign-flip part can give), ``n_drives``, ``a_better_drives`` / ``b_better_drives`` (by the
        figure's direction), ``higher_is_better`` and ``test`` (in words).
    """
    from scipy import stats

    ya, yb = np.asarray(ya, np.float64), np.asarray(yb, np.float64)
    n = ya.shape[1]
    if yb.shape[1] != n or n == 0:
        raise MmempError(f"compare: {ya.shape[1]} against {yb.shape[1]} drives; the drives must match")
    diffs = ya.mean(0) - yb.mean(0)
    delta = float(diffs.mean())
    ra, rb = ya.mean(1), yb.mean(1)
    parts = []  # (variance term, degrees of freedom)
    for r in (ra, rb):
        if len(r) > 1:
            parts.append((float(np.var(r, ddof=1)) / len(r), len(r) - 1))
    if n > 1:
        parts.append((float(np.var(diffs, ddof=1)) / n, n - 1))
    var = sum(v for v, _ in parts)
    if parts and var > 0:
        df = var ** 2 / sum(v ** 2 / k for v, k in parts if v > 0)
        se = math.sqrt(var)
        p_t = float(2 * stats.t.sf(abs(delta) / se, df))
        mde = float((stats.t.ppf(1 - ALPHA / 2, df) + stats.t.ppf(0.8, df)) * se)
    else:  # one drive and one seed each, or no spread at all: nothing to measure the difference against
        df, se, p_t, mde = None, None, (1.0 if delta == 0 or not parts else 0.0), None
    p_sf = signflip_p(diffs, rng=rng)
    g = np.random.default_rng(rng)
    ca, cb, cd = (_boot_indices(g, n_boot, k) for k in (ya.shape[0], yb.shape[0], n))
    bs = _boot_drive_means(ya, ca, cd) - _boot_drive_means(yb, cb, cd)
    q = (1 - level) / 2
    sign = 1 if higher_is_better else -1
    seeds_part = [f"{len(r)} seeds of {m}" for m, r in zip(names, (ra, rb)) if len(r) > 1]
    return {
        "higher_is_better": bool(higher_is_better), "n_drives": n, "p_min": min_p_signflip(n),
        "delta": delta, "ci": [float(np.quantile(bs, q)), float(np.quantile(bs, 1 - q))],
        "p": max(p_sf, p_t), "p_signflip": p_sf, "p_t": p_t, "df": df, "se": se, "mde": mde,
        "a_better_drives": int(np.sum(sign * diffs > 0)), "b_better_drives": int(np.sum(sign * diffs < 0)),
        "test": (f"sign-flip over {n} drive means ({'exact' if n <= EXACT_MAX_DRIVES else 'Monte-Carlo'}) and t over "
                 f"drive{' and seed' if seeds_part else ''} variance"
                 + (f" ({', '.join(seeds_part)})" if seeds_part else "")
                 + ("" if df is None else f", Satterthwaite df {df:.1f}") + "; p the larger"),
    }


def holm(ps: Sequence[float | None]) -> list[float | None]:
    """Holm's step-down adjusted p of one family (None entries are left out of the family and stay None)."""
    idx = [i for i, p in enumerate(ps) if p is not None]
    m = len(idx)
    out: list[float | None] = [None] * len(ps)
    running = 0.0
    for k, i in enumerate(sorted(idx, key=lambda j: ps[j])):
        running = max(running, min(1.0, (m - k) * float(ps[i])))
        out[i] = running
    return out


# -- the verdict --------------------------------------------------------------------------------------------


def verdict(p_holm: float | None, ci: Sequence[float] | None, *, higher_is_better: bool = True,
            mde: float | None = None, n_drives: int, family: int = 1, alpha: float = ALPHA,
            spec: str = ".3g") -> str:
    """The one verdict of a claim "a is better than b" from its statistics (module docstring).

    Args:
        p_holm: Holm-adjusted p of the drive-level test (None: not tested).
        ci: the two-level CI of a - b.
        higher_is_better: the figure's direction (the claim is that a is better).
        mde: minimum detectable effect, printed in ``no difference shown (MDE x)``.
        n_drives: drives in the test.
        family: comparisons in the table (Holm's factor for the smallest p).
        spec: format of the MDE.
    """
    if n_drives < 1 or min_p_signflip(n_drives) * max(1, family) >= alpha or p_holm is None:
        return f"{UNDERPOWERED} ({n_drives} drives)"
    if p_holm < alpha and ci is not None:
        lo, hi = (float(ci[0]), float(ci[1])) if higher_is_better else (-float(ci[1]), -float(ci[0]))
        if lo > 0:
            return HOLDS
        if hi < 0:
            return REVERSED
    return f"{NO_DIFFERENCE} (MDE {'-' if mde is None else format(mde, spec)})"


def verdict_kind(text: str) -> str:
    """The vocabulary word a verdict string starts with (ValueError for anything else)."""
    for word in VERDICTS:
        if text == word or text.startswith(word + " ("):
            return word
    raise ValueError(f"not a verdict of the vocabulary: {text!r}")


@dataclass(frozen=True)
class Claim:
    """One stated comparison of a table: ``a`` is better than ``b`` on ``metric``."""

    a: str
    b: str
    metric: str
    higher_is_better: bool = True
    name: str = ""
    spec: str = ".3g"


def judge(table, claims: Sequence[Claim], *, n_boot: int = _BOOT, seed: int = 0,
          alpha: float = ALPHA) -> list[dict[str, Any]]:
    """Every claim of one table compared (:func:`compare`), Holm-adjusted together, each with its verdict.

    The bootstrap of claim k uses ``numpy.random.default_rng([seed, k])``, so the result does not depend on the
    other claims. Each result carries ``claim``, ``p_holm``, ``family`` and ``verdict`` besides compare's keys.
    """
    res = [compare(table, c.a, c.b, c.metric, higher_is_better=c.higher_is_better, n_boot=n_boot,
                   rng=np.random.default_rng([seed, k])) for k, c in enumerate(claims)]
    adj = holm([r["p"] for r in res])
    for c, r, ph in zip(claims, res, adj):
        r["claim"] = c.name or f"{c.a} better than {c.b} on {c.metric}"
        r["p_holm"] = ph
        r["family"] = len(claims)
        r["alpha"] = alpha
        r["verdict"] = verdict(ph, r["ci"], higher_is_better=c.higher_is_better, mde=r["mde"],
                               n_drives=r["n_drives"], family=len(claims), alpha=alpha, spec=c.spec)
    return res



# -- calibration ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StudyShape:
    """Simulated data shaped like the studies: two methods on ``drives`` drives of ``frames`` frames, ``seeds``
    training seeds each.

    A frame's figure is ``mu_m + a_ms + c_d + g_md + h_msd + x_msdf``: ``a_ms`` ~ N(0, sd_seed) the seed's effect,
    shared by every drive (the effect averaging over frames hides); ``c_d`` ~ N(0, sd_drive) the drive, common to
    both methods; ``g_md`` ~ N(0, sd_interaction) method by drive; ``h_msd`` ~ N(0, sd_model_drive) seed by drive;
    ``x`` an AR(1) series over the frames of one (method, seed, drive), coefficient ``rho``, marginal sd
    ``sd_frame``. ``effect`` is mu_a - mu_b.
    """

    drives: int = 8
    frames: int = 40
    seeds: int = 3
    rho: float = 0.9
    sd_seed: float = 2.0
    sd_drive: float = 5.0
    sd_interaction: float = 1.0
    sd_model_drive: float = 0.5
    sd_frame: float = 3.0
    effect: float = 0.0

    def frames_of(self, rng: np.random.Generator) -> np.ndarray:
        """One simulated study: ``[2 methods, seeds, drives, frames]`` figures."""
        shape = (2, self.seeds, self.drives)
        base = (np.array([self.effect, 0.0])[:, None, None]
                + rng.normal(0, self.sd_seed, (2, self.seeds, 1))
                + rng.normal(0, self.sd_drive, (1, 1, self.drives))
                + rng.normal(0, self.sd_interaction, (2, 1, self.drives))
                + rng.normal(0, self.sd_model_drive, shape))
        x = np.empty((*shape, self.frames))
        innov = rng.normal(0, self.sd_frame * math.sqrt(1 - self.rho ** 2), (*shape, self.frames))
        x[..., 0] = rng.normal(0, self.sd_frame, shape)
        for f in range(1, self.frames):
            x[..., f] = self.rho * x[..., f - 1] + innov[..., f]
        return base[..., None] + x


def frame_level_p(y: np.ndarray) -> float:
    """The old test on ``[2, seeds, drives, frames]``: per frame the seeds averaged, two-sided Wilcoxon signed-rank
    over every frame as if they were independent (``mmemp.studies.common.paired_test`` before drive-level
    statistics)."""
    from scipy.stats import wilcoxon

    d = (y[0].mean(0) - y[1].mean(0)).ravel()
    return float(wilcoxon(d, zero_method="wilcox").pvalue)


def calibrate(shape: StudyShape, n_sim: int, *, seed: int = 0, n_boot: int = 500) -> dict[str, Any]:
    """Rejection rates over ``n_sim`` simulated studies of ``shape``: the verdict's (holds or reversed, one claim)
    and the old frame-level test's (p < 0.05), with their Monte-Carlo standard errors."""
    rng = np.random.default_rng(seed)
    new = old = 0
    for _ in range(n_sim):
        y = shape.frames_of(rng)
        drive = y.mean(-1)  # [2, seeds, drives]
        r = compare_matrices(drive[0], drive[1], n_boot=n_boot, rng=rng)
        v = verdict(r["p"], r["ci"], mde=r["mde"], n_drives=r["n_drives"])
        new += verdict_kind(v) in (HOLDS, REVERSED)
        old += frame_level_p(y) < ALPHA
    rd, rf = new / n_sim, old / n_sim
    return {"n_sim": n_sim, "drive": rd, "frame": rf, "drive_mc_se": math.sqrt(max(rd * (1 - rd), 1e-12) / n_sim),
            "frame_mc_se": math.sqrt(max(rf * (1 - rf), 1e-12) / n_sim)}
