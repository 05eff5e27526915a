"""Statistics for success rates: Wilson intervals, paired differences, per-group aggregation.

The paper reports success rates without error bars; the kit reports every rate with an interval and every
comparison between two variants as a paired difference with an interval.

Paired differences use a Student-t interval on the per-unit differences (a unit is a (seed, task) cell or a
seed, see `unit_values`). Why t and not a bootstrap by default: the kit often has few units (2-3 seeds, 10
tasks), and the percentile bootstrap is too narrow at small n (it ignores the t-correction), which would
call differences "reproduced" that are noise. The t interval is exact for normal differences, close for
bounded ones at n >= 10, needs no random numbers and is therefore deterministic. `method="bootstrap"`
(percentile, seeded) is there for many units with skewed differences, and gives the same interval for the
same `seed`.

Pure numpy / pandas / stdlib: no scipy. The Student-t quantile comes from the regularised incomplete beta
function (continued fraction), inverted by bisection.
"""
import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
import pandas as pd

METHODS = ("t", "bootstrap")


def z_for(confidence: float) -> float:
    """Two-sided normal quantile: z_for(0.95) = 1.959964."""
    _check_confidence(confidence)
    return NormalDist().inv_cdf(0.5 + confidence / 2)


def wilson_interval(successes: int, episodes: int, confidence: float = 0.95,
                    z: float | None = None) -> tuple[float, float]:
    """Wilson score interval for `successes` of `episodes` (z from `confidence` unless given).

    Unlike the normal (Wald) interval it stays inside [0, 1] and is not degenerate at 0/n or n/n,
    which is where small-scale success rates often sit.
    """
    if episodes < 1 or int(episodes) != episodes:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if not 0 <= successes <= episodes or int(successes) != successes:
        raise ValueError(f"successes must be an integer in [0, episodes={episodes}], got {successes!r}")
    z = z_for(confidence) if z is None else float(z)
    if z <= 0:
        raise ValueError(f"z must be > 0, got {z}")
    p, n = successes / episodes, episodes
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z / denominator * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # At 0/n and n/n the bound is exactly 0 (1); the formula leaves a rounding residue there.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == episodes else min(1.0, centre + half)
    return low, high


def t_quantile(q: float, df: float) -> float:
    """Quantile of Student's t with `df` degrees of freedom: t_quantile(0.975, 9) = 2.262157."""
    if not 0 < q < 1:
        raise ValueError(f"q must be in (0, 1), got {q}")
    if df <= 0:
        raise ValueError(f"df must be > 0, got {df}")
    if q < 0.5:
        return -t_quantile(1 - q, df)
    low, high = 0.0, 1.0
    while _t_cdf(high, df) < q:  # the t tails are heavy (df=1: q=0.9995 -> 636.6); grow the bracket
        high *= 2
    while high - low > 1e-12 * high:  # bisection to ~machine precision
        mid = (low + high) / 2
        low, high = (mid, high) if _t_cdf(mid, df) < q else (low, mid)
    return (low + high) / 2


def _t_cdf(t: float, df: float) -> float:
    # P(|T| < |t|), from whichever incomplete-beta argument is not close to 1 (1 - x would lose digits)
    t2 = t * t
    if t2 < df:
        central = _regularised_beta(t2 / (df + t2), 0.5, df / 2)
    else:
        central = 1 - _regularised_beta(df / (df + t2), df / 2, 0.5)
    return 0.5 + 0.5 * central if t >= 0 else 0.5 - 0.5 * central


def _regularised_beta(x: float, a: float, b: float) -> float:
    """I_x(a, b) by the continued fraction (modified Lentz), using the symmetry for fast convergence."""
    if x <= 0:
        return 0.0
    if x >= 1:
        return 1.0
    if x > (a + 1) / (a + b + 2):
        return 1 - _regularised_beta(1 - x, b, a)
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log(1 - x)
    tiny = 1e-300
    c, d = 1.0, 1 - (a + b) * x / (a + 1)
    d = 1 / (d if abs(d) > tiny else tiny)
    fraction = d
    for m in range(1, 10_000):
        for numerator in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                          -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1 + numerator * d
            d = 1 / (d if abs(d) > tiny else tiny)
            c = 1 + numerator / c
            c = c if abs(c) > tiny else tiny
            fraction *= c * d
        if abs(c * d - 1) < 1e-15:
            break
    return math.exp(log_front) * fraction / a


@dataclass(frozen=True)
class Difference:
    """Mean of the paired differences a - b over n units, with its interval."""
    mean: float
    low: float
    high: float
    n: int
    method: str
    confidence: float

    @property
    def sign(self) -> int:
        """+1 if the interval lies above 0, -1 if below, 0 if it contains 0."""
        return 1 if self.low > 0 else -1 if self.high < 0 else 0

    def __str__(self) -> str:
        return f"{self.mean:+.3f} [{self.low:+.3f}, {self.high:+.3f}] (n={self.n}, {self.method})"


def paired_difference(a, b, confidence: float = 0.95, method: str = "t", n_boot: int = 10_000,
                      seed: int = 0) -> Difference:
    """Mean of a[i] - b[i] with a `confidence` interval ("t": Student t; "bootstrap": seeded percentile).

    With fewer than two pairs there is no estimate of the spread and the interval is (-inf, inf).
    """
    _check_confidence(confidence)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired samples need two 1-D arrays of equal length, got shapes {a.shape} and {b.shape}")
    if a.size == 0:
        raise ValueError("paired_difference needs at least one pair")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("paired samples contain NaN or inf; drop the missing units before pairing")
    diff = a - b
    mean, n = float(diff.mean()), int(diff.size)
    if n < 2:
        return Difference(mean, -math.inf, math.inf, n, method, confidence)
    if method == "t":
        half = t_quantile(0.5 + confidence / 2, n - 1) * float(diff.std(ddof=1)) / math.sqrt(n)
        low, high = mean - half, mean + half
    else:
        if n_boot < 100:
            raise ValueError(f"n_boot must be >= 100 for a percentile interval, got {n_boot}")
        rng = np.random.default_rng(seed)
        means = diff[rng.integers(0, n, size=(n_boot, n))].mean(axis=1)
        low, high = (float(x) for x in np.quantile(means, [0.5 - confidence / 2, 0.5 + confidence / 2]))
    return Difference(mean, low, high, n, method, confidence)


def unit_values(table: pd.DataFrame, value: str, unit: tuple[str, ...]) -> pd.Series:
    """Mean of column `value` per unit (e.g. unit=("seed", "task")), NaN rows dropped; indexed by unit.

    Run-level columns repeat on every task row of a run; averaging per unit (not counting rows) keeps
    such a value from being counted once per task.
    """
    missing = [c for c in (value, *unit) if c not in table.columns]
    if missing:
        raise KeyError(f"results table has no column(s) {missing}; it has {sorted(table.columns)}")
    rows = table.dropna(subset=[value])
    return rows.groupby(list(unit), sort=True)[value].mean()


def compare_units(a: pd.Series, b: pd.Series, confidence: float = 0.95, method: str = "t",
                  seed: int = 0) -> Difference | None:
    """Paired difference a - b over the units both series have (None when they share none)."""
    common = a.index.intersection(b.index)
    if len(common) == 0:
        return None
    return paired_difference(a.loc[common].to_numpy(), b.loc[common].to_numpy(), confidence, method, seed=seed)


def differences_from(table: pd.DataFrame, baseline: dict, by: list[str], value: str = "rate",
                     unit: tuple[str, ...] = ("seed", "task"), confidence: float = 0.95,
                     method: str = "t") -> pd.DataFrame:
    """Every group of `by` (e.g. paradigm x plans) as a paired difference from the baseline rows.

    `baseline` selects the reference rows by column values (e.g. {"paradigm": "A"}); the baseline group
    itself is left out. Columns: *by, mean, baseline_mean, diff, low, high, n (units paired). Table 2 of
    the paper is differences_from(long_rows, {"paradigm": "A"}, ["paradigm", "plans"]).
    """
    missing = [c for c in (*baseline, *by) if c not in table.columns]
    if missing:
        raise KeyError(f"results table has no column(s) {missing}; it has {sorted(table.columns)}")
    is_baseline = pd.Series(True, index=table.index)
    for column, wanted in baseline.items():
        is_baseline &= table[column] == wanted
    if not is_baseline.any():
        raise ValueError(f"no baseline rows with {baseline} in the results table")
    reference = unit_values(table[is_baseline], value, unit)
    rows = []
    for key, group in table[~is_baseline].groupby(by, sort=True):
        values = unit_values(group, value, unit)
        diff = compare_units(values, reference, confidence, method)
        if diff is None:
            continue
        common = values.index.intersection(reference.index)
        rows.append({**dict(zip(by, key)), "mean": float(values.loc[common].mean()),
                     "baseline_mean": float(reference.loc[common].mean()), "diff": diff.mean,
                     "low": diff.low, "high": diff.high, "n": diff.n})
    return pd.DataFrame(rows, columns=[*by, "mean", "baseline_mean", "diff", "low", "high", "n"])


def success_summary(table: pd.DataFrame, by: list[str], confidence: float = 0.95) -> pd.DataFrame:
    """Per group: episodes, successes, rate, a Wilson interval over the pooled episodes, the number of
    seeds and the spread of the per-seed rates (the Wilson interval alone ignores seed-to-seed variance)."""
    missing = [c for c in (*by, "seed", "episodes", "successes") if c not in table.columns]
    if missing:
        raise KeyError(f"results table has no column(s) {missing}; it has {sorted(table.columns)}")
    if table.empty:
        raise ValueError("success_summary needs a non-empty results table")
    groups = table.groupby(by, sort=True, dropna=False)
    summary = groups[["episodes", "successes"]].sum().reset_index()
    summary["rate"] = summary["successes"] / summary["episodes"]
    intervals = [wilson_interval(int(k), int(n), confidence) for k, n in zip(summary["successes"], summary["episodes"])]
    summary["ci_low"] = [low for low, _ in intervals]
    summary["ci_high"] = [high for _, high in intervals]
    per_seed = table.groupby([*by, "seed"], sort=True, dropna=False)[["episodes", "successes"]].sum()
    per_seed_rate = (per_seed["successes"] / per_seed["episodes"]).groupby(level=list(range(len(by))), dropna=False)
    spread = pd.DataFrame({"n_seeds": per_seed_rate.size(), "seed_std": per_seed_rate.std(ddof=1)}).reset_index()
    return summary.merge(spread, on=by, how="left")


def _check_confidence(confidence: float):
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
