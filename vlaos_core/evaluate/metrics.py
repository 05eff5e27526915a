"""Metrics of one evaluation: a success rate's interval (and, as the studies come, DCS / IFS, FWT / NBT / AUC).

The verdict statistics over seeds, which compare variants, are report/stats.py's.
"""
import math
from statistics import NormalDist


def z_for(confidence: float) -> float:
    """Two-sided normal quantile: z_for(0.95) = 1.959964."""
    check_confidence(confidence)
    return NormalDist().inv_cdf(0.5 + confidence / 2)


def wilson_interval(successes: int, episodes: int, confidence: float = 0.95,
                    z: float | None = None) -> tuple[float, float]:
    """Wilson score interval for `successes` of `episodes` (z from `confidence` unless given): the interval
    of one run's rate on one task (experiment/results.TaskResult); comparisons and Table 1 use the seed
    model of report/stats.py.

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


def check_confidence(confidence: float):
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
