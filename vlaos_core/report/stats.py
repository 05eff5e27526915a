"""Statistics for success rates and costs: one model behind every interval and verdict the kit prints.

The model. The training seed is the unit of replication: the paper's claims are about variants, and two
runs of one variant differ by their seed (initialisation, data order, evaluation episodes), often by more
than episode noise. Within a (seed, cell) - a cell is a task, or a task x planning set, ... - episodes are
binomial draws. So

- a comparison is a contrast between groups of runs (a - b, or a gain minus a gain), paired cell by cell:
  the same seed, suite, task, ... on every side (`unit_cells`, `contrast`). A seed's value is the mean of
  its cells' contrasts and the estimate is the mean over seeds: the tasks of one trained model share its
  quality, so they are never counted as independent units.
- its interval (`seed_interval`) is  mean +- max(t_{S-1} * sd_seeds / sqrt(S), z * se_episodes).  The
  first term is the paired t over the S seeds' values, which carries seed-to-seed variation and episode
  noise alike and is exact for normal seed effects; the second is the episode noise alone (each cell
  binomial, its variance at the Jeffreys estimate (k + 1/2) / (n + 1)), the least the uncertainty can be
  whatever the seeds happen to show. The wider interval contains the t interval, so it keeps its coverage,
  and it never has zero width: seeds that all read 1/8 against 2/8 do not make a point. A contrast of
  success rates is clipped to what rates allow ([-1, 1] for a - b).
- one seed has no seed-to-seed spread to measure: the interval is (-inf, inf), and the findings say "one
  seed" rather than invent one.
- a share of counted trials is binomial like success (`COUNTED`): DCS (correct plans of the subtask starts)
  and IFS (subtasks executed of the starts), so seeds that all read 1/8 plans against 2/8 make no point
  either. Measured quantities (latency, training cost, FWT, ...) have no such noise: the same t over seeds,
  with the binomial term 0.
- a single success rate (Table 1, `success_summary`) gets the exact Clopper-Pearson interval at the
  effective number of episodes (Korn & Graubard 1998): all N of them, or fewer when the seeds vary more
  than binomial draws would, n_eff = min(N, p (1 - p) / V_seeds * (z / t_{S-1})^2), V_seeds the variance
  of the mean over seeds. The same two sources set its width as a difference's, and it stays in [0, 1].

Why not a cluster bootstrap (resample seeds, then episodes within each cell): with 3 seeds it has 10
distinct resamples of the seeds and no small-sample correction. Simulated as in tests/test_calibration.py
(3 seeds x 10 tasks x 50 episodes, seed sd 0.10, no true difference), its 95% percentile interval excluded
0 in about 25% of the tables (15-21% at seed sd 0.05), the interval above in about 5%;
tests/test_calibration.py holds every design it simulates to at most 7%. The rule needs no random
numbers: every interval is deterministic.

The Student-t and beta quantiles are scipy's.
"""
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats as scipy_stats

from vlaos_core.evaluate.metrics import check_confidence, z_for

CLUSTER = "seed"    # the unit of replication
# Shares of counted trials: value -> (its successes column, its trials column, what a trial is), pooled per
# unit as binomial draws. An IFS trial is one episode from a subtask start; a DCS trial is the plan at one.
COUNTED = {"rate": ("successes", "episodes", "episodes"), "dcs": ("plans_correct", "subtasks", "subtask starts"),
           "ifs": ("executed", "subtasks", "episodes")}
NOUNS = {"task": "tasks", "plans": "planning sets", "paradigm": "paradigms", "suite": "suites", "size": "sizes"}


def clopper_pearson(successes: float, episodes: float, confidence: float = 0.95) -> tuple[float, float]:
    """Exact binomial interval for `successes` of `episodes`; both may be effective (non-integer) counts.

    Bounds: Beta(a/2; k, n - k + 1) and Beta(1 - a/2; k + 1, n - k) quantiles, 0 at k = 0 and 1 at k = n.
    """
    check_confidence(confidence)
    if not episodes > 0:
        raise ValueError(f"episodes must be > 0, got {episodes!r}")
    if not 0 <= successes <= episodes:
        raise ValueError(f"successes must lie in [0, episodes={episodes}], got {successes!r}")
    tail = (1 - confidence) / 2
    low = 0.0 if successes == 0 else float(scipy_stats.beta.ppf(tail, successes, episodes - successes + 1))
    high = 1.0 if successes == episodes else float(scipy_stats.beta.ppf(1 - tail, successes + 1, episodes - successes))
    return low, high


def binomial_variance(successes, episodes):
    """Variance of the rate k / n of n binomial episodes, at the Jeffreys estimate p = (k + 1/2) / (n + 1):
    never 0, also at 0/n and n/n (0 successes in 8 episodes do not show a rate of exactly 0). Broadcasts."""
    successes, episodes = np.asarray(successes, dtype=np.float64), np.asarray(episodes, dtype=np.float64)
    p = (successes + 0.5) / (episodes + 1)
    return p * (1 - p) / episodes


def seed_interval(values, variances, confidence: float = 0.95):
    """(mean, low, high) of a contrast from its cells, vectorised over any leading axes.

    `values` and `variances` have shape (..., seeds, cells): each cell's contrast and its binomial variance
    (0 for a measured quantity), NaN where a seed lacks the cell. A seed's value is the mean of its cells,
    the mean is over seeds, and the half-width is max(t_{S-1} * sd / sqrt(S), z * se_episodes) (module
    docstring). With one seed the interval is (-inf, inf).
    """
    check_confidence(confidence)
    values, variances = np.asarray(values, dtype=np.float64), np.asarray(variances, dtype=np.float64)
    if values.shape != variances.shape or values.ndim < 2:
        raise ValueError(f"values and variances need one shape (..., seeds, cells), got {values.shape} and "
                         f"{variances.shape}")
    per_seed = np.sum(~np.isnan(values), axis=-1)
    if (per_seed == 0).any():
        raise ValueError("every seed needs at least one cell")
    seed_values = np.nanmean(values, axis=-1)
    seed_variances = np.nansum(variances, axis=-1) / per_seed ** 2
    seeds = values.shape[-2]
    mean = seed_values.mean(axis=-1)
    if seeds < 2:
        return mean, np.full_like(mean, -np.inf), np.full_like(mean, np.inf)
    spread = scipy_stats.t.ppf(0.5 + confidence / 2, seeds - 1) * seed_values.std(axis=-1, ddof=1) / math.sqrt(seeds)
    episodes = z_for(confidence) * np.sqrt(seed_variances.sum(axis=-1)) / seeds
    half = np.maximum(spread, episodes)
    return mean, mean - half, mean + half


def rate_interval(seed_rates, episodes: int, confidence: float = 0.95) -> tuple[float, float, float]:
    """(rate, low, high) of a success rate from its seeds' rates and its `episodes` in all: Clopper-Pearson
    at the effective number of episodes (module docstring). One seed gives no interval (NaN, NaN)."""
    rates = np.asarray(seed_rates, dtype=np.float64)
    if rates.ndim != 1 or rates.size == 0 or episodes < 1:
        raise ValueError(f"rate_interval needs the seeds' rates and episodes >= 1, got {rates!r}, {episodes!r}")
    rate, seeds = float(rates.mean()), rates.size
    if seeds < 2:
        return rate, math.nan, math.nan
    seed_variance = float(rates.var(ddof=1)) / seeds
    shrink = (z_for(confidence) / scipy_stats.t.ppf(0.5 + confidence / 2, seeds - 1)) ** 2
    n_eff = episodes if seed_variance == 0 else min(episodes, rate * (1 - rate) / seed_variance * shrink)
    return (rate, *clopper_pearson(rate * n_eff, n_eff, confidence))


@dataclass(frozen=True)
class Difference:
    """A contrast between groups of runs (a - b, or a gain minus a gain) with its interval.

    seeds: how many seeds were paired (the unit of replication); cells: paired cells in all; means: each
    group's mean over those cells, in the contrast's order; binomial: the values are shares of counted trials (so a
    rate's floor and ceiling matter); design: what was paired, in words.
    """
    mean: float
    low: float
    high: float
    seeds: int
    cells: int
    means: tuple[float, ...] = ()
    binomial: bool = False
    design: str = ""
    confidence: float = 0.95

    @property
    def sign(self) -> int:
        """+1 if the interval lies above 0, -1 if below, 0 if it contains 0."""
        return 1 if self.low > 0 else -1 if self.high < 0 else 0

    def __str__(self) -> str:
        interval = f"[{self.low:+.3f}, {self.high:+.3f}]" if self.seeds > 1 else "[no interval: one seed]"
        return f"{self.mean:+.3f} {interval}" + (f" ({self.design})" if self.design else "")


def unit_values(table: pd.DataFrame, value: str, unit: tuple[str, ...]) -> pd.Series:
    """Mean of column `value` per unit (e.g. unit=("seed", "task")), NaN rows dropped; indexed by unit.

    Run-level columns repeat on every task row of a run; averaging per unit (not counting rows) keeps
    such a value from being counted once per task.
    """
    _check_columns(table, (value, *unit))
    rows = table.dropna(subset=[value])
    return rows.groupby(list(unit), sort=True)[value].mean()


def unit_cells(table: pd.DataFrame, value: str, unit: tuple[str, ...]) -> pd.DataFrame:
    """Per unit: `value`, its binomial `variance` and its `episodes` (columns), indexed by unit.

    A share of counted trials (`COUNTED`: success "rate", "dcs", "ifs", in a table with its two count
    columns) pools the unit's trials: value k / n, variance binomial_variance(k, n), `episodes` n (the
    trials: episodes, or subtask starts). Any other column is a measured quantity: its mean per unit
    (`unit_values`), variance 0, episodes NaN.
    """
    if value in COUNTED and set(COUNTED[value][:2]) <= set(table.columns):
        _check_columns(table, (value, *unit))
        hits, trials, noun = COUNTED[value]
        scored = table.dropna(subset=[value])   # e.g. I-I's IFS: NaN ("--"), though its counts read 0
        counts = scored.groupby(list(unit), sort=True)[[hits, trials]].sum()
        cells = pd.DataFrame({"value": counts[hits] / counts[trials],
                              "variance": binomial_variance(counts[hits], counts[trials]),
                              "episodes": counts[trials]})
        cells.attrs["trials"] = noun
        return cells
    values = unit_values(table, value, unit)
    return pd.DataFrame({"value": values, "variance": 0.0, "episodes": math.nan}, index=values.index)


def contrast(parts: list[tuple[float, pd.DataFrame]], confidence: float = 0.95) -> Difference | None:
    """sum(weight * group) over the cells every part has (None when they share none), as a Difference.

    `parts` are (weight, unit_cells frame) pairs: [(1, a), (-1, b)] is a - b. Cells pair by their unit,
    which must include the seed; the interval is `seed_interval`'s.
    """
    common = parts[0][1].index
    for _, cells in parts[1:]:
        common = common.intersection(cells.index)
    if len(common) == 0:
        return None
    if isinstance(common, pd.MultiIndex):
        common = common.remove_unused_levels()
    aligned = [(weight, cells.loc[common]) for weight, cells in parts]
    values = _by_seed(sum(weight * cells["value"] for weight, cells in aligned))
    variances = _by_seed(sum(weight * weight * cells["variance"] for weight, cells in aligned))
    mean, low, high = (float(x) for x in seed_interval(values, variances, confidence))
    binomial = all(cells["episodes"].notna().all() for _, cells in aligned)
    if binomial and values.shape[0] > 1:   # rates lie in [0, 1]: the contrast in [sum of w < 0, sum of w > 0]
        low = max(low, sum(weight for weight, _ in parts if weight < 0))
        high = min(high, sum(weight for weight, _ in parts if weight > 0))
    means = tuple(float(np.nanmean(_by_seed(cells["value"]), axis=1).mean()) for _, cells in aligned)
    episodes = np.concatenate([cells["episodes"].to_numpy() for _, cells in aligned]) if binomial else None
    noun = parts[0][1].attrs.get("trials", "episodes")
    return Difference(mean, low, high, seeds=values.shape[0], cells=len(common), means=means, binomial=binomial,
                      design=_design(common, values, episodes, noun), confidence=confidence)


def compare_units(a: pd.DataFrame, b: pd.DataFrame, confidence: float = 0.95) -> Difference | None:
    """Paired difference a - b of two unit_cells frames over the cells both have (None when they share none)."""
    return contrast([(1, a), (-1, b)], confidence)


def _by_seed(series: pd.Series) -> np.ndarray:
    """A unit-indexed series as a (seeds, cells) array, NaN where a seed lacks a cell."""
    if CLUSTER not in series.index.names:
        raise KeyError(f"cells keyed by {list(series.index.names)} cannot be paired by {CLUSTER}: the unit "
                       f"needs a {CLUSTER!r} column")
    others = [name for name in series.index.names if name != CLUSTER]
    if not others:
        return series.to_numpy(dtype=np.float64)[:, None]
    return series.unstack(others).to_numpy(dtype=np.float64)


def _design(cells: pd.Index, values: np.ndarray, episodes: np.ndarray | None, trials: str = "episodes") -> str:
    """What a contrast paired, e.g. "paired over 3 seeds x 2 tasks x 8 episodes, t over seeds"."""
    varying = [name for name in cells.names if name != CLUSTER and cells.get_level_values(name).nunique() > 1]
    seeds = values.shape[0]
    words = [f"{seeds} seed{'s' * (seeds != 1)}"]
    if varying:
        noun = NOUNS.get(varying[0], f"cells ({varying[0]})") if len(varying) == 1 else \
            f"cells ({' x '.join(varying)})"
        words.append(f"{_span(np.sum(~np.isnan(values), axis=1))} {noun}")
    if episodes is not None:
        words.append(f"{_span(episodes)} {trials}")
    return f"paired over {' x '.join(words)}, t over seeds"


def _span(counts) -> str:
    low, high = int(np.min(counts)), int(np.max(counts))
    return str(low) if low == high else f"{low}-{high}"


def differences_from(table: pd.DataFrame, baseline: dict, by: list[str], value: str = "rate",
                     unit: tuple[str, ...] = ("seed", "task"), confidence: float = 0.95) -> pd.DataFrame:
    """Every group of `by` (e.g. paradigm x plans) as a paired difference from the baseline rows.

    `baseline` selects the reference rows by column values (e.g. {"paradigm": "A"}); the baseline group
    itself is left out. Columns: *by, mean, baseline_mean, diff, low, high, seeds (paired), cells (paired),
    design (in words). Table 2 of the paper is differences_from(long_rows, {"paradigm": "A"},
    ["paradigm", "plans"]).
    """
    _check_columns(table, (*baseline, *by))
    is_baseline = pd.Series(True, index=table.index)
    for column, wanted in baseline.items():
        is_baseline &= table[column] == wanted
    if not is_baseline.any():
        raise ValueError(f"no baseline rows with {baseline} in the results table")
    reference = unit_cells(table[is_baseline], value, unit)
    rows = []
    for key, group in table[~is_baseline].groupby(by, sort=True):
        diff = compare_units(unit_cells(group, value, unit), reference, confidence)
        if diff is not None:
            rows.append({**dict(zip(by, key)), "mean": diff.means[0], "baseline_mean": diff.means[1],
                         "diff": diff.mean, "low": diff.low, "high": diff.high, "seeds": diff.seeds,
                         "cells": diff.cells, "design": diff.design})
    return pd.DataFrame(rows, columns=[*by, "mean", "baseline_mean", "diff", "low", "high", "seeds", "cells",
                                       "design"])


def success_summary(table: pd.DataFrame, by: list[str], confidence: float = 0.95, value: str = "rate") -> pd.DataFrame:
    """Per group of `by`: the trials and hits (for success, episodes and successes; `value` another share of
    counted trials in COUNTED: DCS, IFS, over its rows where it is not NaN), the rate (mean over seeds of each
    seed's mean over its rows, a row being one run x task) with its `rate_interval` (ci_low, ci_high), the
    number of seeds and the spread of the per-seed rates (seed_std)."""
    hits, trials, _ = COUNTED[value]
    _check_columns(table, (*by, "seed", trials, hits))
    rows = table if value == "rate" else table.dropna(subset=[value])
    if rows.empty:
        raise ValueError(f"success_summary needs a non-empty results table (with {value} scored)")
    rows = rows.assign(cell_rate=rows[hits] / rows[trials])
    records = []
    for key, group in rows.groupby(by, sort=True, dropna=False):
        seed_rates = group.groupby("seed", sort=True)["cell_rate"].mean()
        n = int(group[trials].sum())
        rate, low, high = rate_interval(seed_rates.to_numpy(), n, confidence)
        records.append({**dict(zip(by, key)), trials: n, hits: int(group[hits].sum()),
                        "rate": rate, "ci_low": low, "ci_high": high, "n_seeds": len(seed_rates),
                        "seed_std": float(seed_rates.std(ddof=1))})
    return pd.DataFrame(records)


def _check_columns(table: pd.DataFrame, columns):
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise KeyError(f"results table has no column(s) {missing}; it has {sorted(table.columns)}")
