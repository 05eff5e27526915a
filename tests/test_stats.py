"""The seed model of stats.py against values computed by hand (and scipy where it is installed): Wilson,
Clopper-Pearson, Student-t and beta quantiles, the t over seeds with its binomial floor, rate intervals at
the effective number of episodes, and the pandas paths the findings and plots use."""
import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import t as scipy_t

from vlaos_core.evaluate.metrics import wilson_interval, z_for
from vlaos_core.report.stats import (
    binomial_variance,
    clopper_pearson,
    compare_units,
    differences_from,
    rate_interval,
    seed_interval,
    success_summary,
    unit_cells,
    unit_values,
)


@pytest.mark.parametrize("k,n,expected", [
    (8, 10, (0.4902, 0.9433)),   # the textbook example
    (5, 10, (0.2366, 0.7634)),
    (1, 20, (0.0089, 0.2361)),   # centre 0.12251, half-width 0.11363 by hand
    (0, 10, (0.0, 0.2775)),      # upper bound z^2 / (n + z^2)
    (10, 10, (0.7225, 1.0)),
])
def test_wilson_95_matches_hand_values(k, n, expected):
    low, high = wilson_interval(k, n)
    assert low == pytest.approx(expected[0], abs=1e-4) and high == pytest.approx(expected[1], abs=1e-4)


def test_wilson_other_levels_and_symmetry():
    # z = 1: centre (0.8 + 1/20) / 1.1, half-width sqrt(0.016 + 0.0025) / 1.1
    assert wilson_interval(8, 10, z=1.0) == pytest.approx((0.649077, 0.896377), abs=1e-6)
    assert z_for(0.95) == pytest.approx(1.959964, abs=1e-6) and z_for(0.99) == pytest.approx(2.575829, abs=1e-6)
    narrow, wide = wilson_interval(8, 10, 0.80), wilson_interval(8, 10, 0.99)
    assert wide[0] < narrow[0] < 0.8 < narrow[1] < wide[1]
    low, high = wilson_interval(3, 17)
    assert (1 - high, 1 - low) == pytest.approx(wilson_interval(14, 17))
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0


@pytest.mark.parametrize("bad", [(11, 10), (-1, 10), (0, 0), (2.5, 10)])
def test_wilson_rejects_impossible_counts(bad):
    with pytest.raises(ValueError, match="successes|episodes"):
        wilson_interval(*bad)


@pytest.mark.parametrize("k,n,expected", [
    (8, 10, (0.443905, 0.974789)),
    (0, 10, (0.0, 1 - 0.025 ** 0.1)),       # the upper bound solves (1 - p)^n = alpha / 2
    (10, 10, (0.025 ** 0.1, 1.0)),
    (5, 10, (0.187086, 0.812914)),
])
def test_clopper_pearson_matches_hand_values(k, n, expected):
    assert clopper_pearson(k, n) == pytest.approx(expected, abs=1e-6)


def test_clopper_pearson_takes_effective_counts():
    from scipy.stats import beta
    low, high = clopper_pearson(2.7, 9.4)   # effective, non-integer counts
    assert (low, high) == pytest.approx((beta.ppf(0.025, 2.7, 7.7), beta.ppf(0.975, 3.7, 6.7)), abs=1e-9)


def test_binomial_variance_is_jeffreys_and_never_zero():
    assert binomial_variance(0, 8) == pytest.approx((0.5 / 9) * (8.5 / 9) / 8)
    assert binomial_variance(8, 8) == pytest.approx(binomial_variance(0, 8)) and binomial_variance(0, 8) > 0
    assert binomial_variance([2, 4], [8, 8]) == pytest.approx([(2.5 / 9) * (6.5 / 9) / 8, 0.25 * 81 / 81 / 8])


def test_seed_interval_is_the_paired_t_over_seeds():
    # one cell per seed, no binomial noise: differences 0.1, 0.3, 0.3, 0.1, mean 0.2, sd 0.11547,
    # t(0.975, 3) = 3.18245, half-width 0.183739
    values = np.array([[0.1], [0.3], [0.3], [0.1]])
    mean, low, high = seed_interval(values, np.zeros_like(values))
    assert (mean, low, high) == pytest.approx((0.2, 0.016261, 0.383739), abs=1e-6)
    # cells are averaged within their seed first (a seed is one unit however many tasks it has)
    cells = np.array([[0.0, 0.2], [0.3, np.nan], [0.2, 0.4], [0.1, 0.1]])
    assert seed_interval(cells, np.zeros_like(cells)) == pytest.approx((mean, low, high))


def test_seed_interval_keeps_the_binomial_noise_when_seeds_agree():
    # three seeds at 2/8 against 1/8 on one task: identical seed values, so the t term is 0; the binomial
    # term is z * sqrt(3 * (v(2/8) + v(1/8))) / 3
    variance = binomial_variance(2, 8) + binomial_variance(1, 8)
    values, variances = np.full((3, 1), 0.125), np.full((3, 1), variance)
    mean, low, high = seed_interval(values, variances)
    half = 1.959964 * math.sqrt(3 * variance) / 3
    assert (mean, low, high) == pytest.approx((0.125, 0.125 - half, 0.125 + half), abs=1e-6)
    assert low < 0 < high
    # the wider of the two terms wins: spread seeds give the t interval
    spread = np.array([[0.1], [0.5], [-0.2]])
    t_half = scipy_t.ppf(0.975, 2) * spread.std(ddof=1) / math.sqrt(3)
    assert seed_interval(spread, variances)[2] == pytest.approx(spread.mean() + t_half)


def test_seed_interval_is_vectorised_and_one_seed_has_none():
    rng = np.random.default_rng(1)
    values, variances = rng.uniform(-0.3, 0.3, (5, 3, 2)), rng.uniform(0, 0.01, (5, 3, 2))
    batch = seed_interval(values, variances)
    for i in range(5):
        assert [x[i] for x in batch] == pytest.approx([float(x) for x in seed_interval(values[i], variances[i])])
    mean, low, high = seed_interval([[0.4, 0.2]], [[0.01, 0.01]])
    assert (float(mean), float(low), float(high)) == (pytest.approx(0.3), -math.inf, math.inf)


@pytest.mark.parametrize("values,variances,match", [
    ([0.1, 0.2], [0.0, 0.0], "shape"),
    ([[0.1], [0.2]], [[0.0]], "shape"),
    ([[0.1], [np.nan]], [[0.0], [0.0]], "at least one cell"),
])
def test_seed_interval_rejects_bad_input(values, variances, match):
    with pytest.raises(ValueError, match=match):
        seed_interval(values, variances)


def test_rate_interval_is_clopper_pearson_at_the_effective_episodes():
    assert rate_interval([0.3, 0.3, 0.3], 60) == pytest.approx((0.3, *clopper_pearson(18, 60)))  # seeds agree
    # seeds 0.2, 0.4, 0.6: V = 0.04 / 3, shrunk by (z / t(0.975, 2))^2: 0.24 / V * 0.207485 = 3.7347 episodes
    n_eff = 0.24 / (0.04 / 3) * (1.959964 / 4.302653) ** 2
    assert rate_interval([0.2, 0.4, 0.6], 60) == pytest.approx((0.4, *clopper_pearson(0.4 * n_eff, n_eff)))
    rate, low, high = rate_interval([0.25], 8)
    assert rate == 0.25 and math.isnan(low) and math.isnan(high)   # one seed: no interval
    assert rate_interval([0.0, 0.0], 16)[1:] == pytest.approx(clopper_pearson(0, 16))


def _table():
    # two variants x two seeds x two tasks; latency is a run-level value repeated on each task row
    rows = []
    for variant, rates, latency in (("A", (0.2, 0.4, 0.3, 0.5), 10.0), ("B", (0.6, 0.8, 0.5, 0.9), 30.0)):
        for i, (seed, task) in enumerate([(0, "t0"), (0, "t1"), (1, "t0"), (1, "t1")]):
            rows.append(dict(variant=variant, seed=seed, task=task, rate=rates[i], episodes=10,
                             successes=round(rates[i] * 10), latency_ms=latency + seed))
    return pd.DataFrame(rows)


def test_unit_cells_pool_episodes_and_count_run_level_values_once():
    table = _table()
    latency = unit_values(table[table.variant == "A"], "latency_ms", ("seed",))
    assert latency.tolist() == [10.0, 11.0]
    cells = unit_cells(table[table.variant == "A"], "rate", ("seed",))   # two tasks pooled per seed
    assert cells["value"].tolist() == pytest.approx([0.3, 0.4]) and cells["episodes"].tolist() == [20, 20]
    assert cells["variance"].tolist() == pytest.approx(binomial_variance([6, 8], [20, 20]))
    measured = unit_cells(table[table.variant == "A"], "latency_ms", ("seed",))
    assert measured["value"].tolist() == [10.0, 11.0] and (measured["variance"] == 0).all()
    with pytest.raises(KeyError, match="no column"):
        unit_values(table, "dcs", ("seed",))


def test_dcs_and_ifs_pool_their_counts_like_success():
    """A share of counted trials (stats.COUNTED) is binomial: DCS pools correct plans over subtask starts, IFS
    executed subtasks; a row whose score is NaN (I-I's IFS, "--") adds no trials though its counts read 0."""
    rows = pd.DataFrame([dict(seed=0, task=t, subtasks=8, plans_correct=c, dcs=c / 8, executed=e,
                              ifs=e / 8 if e is not None else math.nan) for t, c, e in
                         (("t0", 1, 2), ("t1", 3, 0), ("t2", 0, None))])
    rows["executed"] = rows["executed"].fillna(0)
    dcs = unit_cells(rows, "dcs", ("seed",))
    assert dcs["value"].tolist() == [4 / 24] and dcs["episodes"].tolist() == [24]
    assert dcs["variance"].tolist() == pytest.approx(binomial_variance([4], [24]))
    ifs = unit_cells(rows, "ifs", ("seed",))
    assert ifs["value"].tolist() == [2 / 16] and ifs["episodes"].tolist() == [16]
    assert (unit_cells(rows.drop(columns="plans_correct"), "dcs", ("seed",))["variance"] == 0).all()   # no counts
    summary = success_summary(rows, ["seed"], value="ifs")   # Table 4's intervals: the same trials
    assert summary[["subtasks", "executed"]].values.tolist() == [[16, 2]] and summary["rate"].tolist() == [1 / 8]


def test_compare_units_pairs_cells_and_replicates_seeds():
    table = _table()
    a, b = (unit_cells(table[table.variant == v], "rate", ("seed", "task")) for v in ("A", "B"))
    d = compare_units(b, a)
    # seed values (0.4 + 0.4) / 2 and (0.2 + 0.4) / 2: mean 0.35, sd 0.070711, t(0.975, 1) = 12.7062
    assert (d.mean, d.seeds, d.cells, d.means, d.binomial) == (pytest.approx(0.35), 2, 4,
                                                               pytest.approx((0.7, 0.35)), True)
    half = 12.7062 * 0.070711 / math.sqrt(2)
    assert (d.low, d.high) == pytest.approx((0.35 - half, 0.35 + half), abs=1e-4)
    assert d.design == "paired over 2 seeds x 2 tasks x 10 episodes, t over seeds"
    assert str(d).startswith("+0.350 [-0.285, +0.985] (paired over 2 seeds")
    lopsided = table.assign(successes=np.where(table.variant == "B", 10 * (table.seed == 0), 0))
    wide = compare_units(*(unit_cells(lopsided[lopsided.variant == v], "rate", ("seed", "task")) for v in "BA"))
    assert (wide.mean, wide.low, wide.high) == (0.5, -1.0, 1.0)   # 0.5 +- 6.35, clipped to what rates allow
    latency = [unit_cells(table[table.variant == v], "latency_ms", ("seed",)) for v in ("B", "A")]
    cost = compare_units(*latency)
    assert (cost.mean, cost.low, cost.high, cost.binomial) == (20.0, 20.0, 20.0, False)   # measured: no floor
    assert cost.design == "paired over 2 seeds, t over seeds"
    assert compare_units(latency[0].iloc[:1], latency[1].iloc[1:]) is None   # no shared seed
    one = compare_units(b.loc[[0]], a.loc[[0]])
    assert (one.seeds, one.low, one.high) == (1, -math.inf, math.inf) and "[no interval: one seed]" in str(one)
    with pytest.raises(KeyError, match="needs a 'seed' column"):
        compare_units(unit_cells(table[table.variant == "B"], "rate", ("task",)),
                      unit_cells(table[table.variant == "A"], "rate", ("task",)))


def test_success_summary_has_seeds_as_units():
    summary = success_summary(_table(), by=["variant"]).set_index("variant")
    assert summary.loc["A", "episodes"] == 40 and summary.loc["A", "successes"] == 14
    assert summary.loc["A", "rate"] == pytest.approx(0.35)
    assert (summary.loc["A", "ci_low"], summary.loc["A", "ci_high"]) == pytest.approx(rate_interval([0.3, 0.4], 40)[1:])
    assert (summary.loc["B", "ci_low"], summary.loc["B", "ci_high"]) == pytest.approx(clopper_pearson(28, 40))
    assert summary.loc["A", "n_seeds"] == 2
    assert summary.loc["A", "seed_std"] == pytest.approx(np.std([0.3, 0.4], ddof=1))
    with pytest.raises(KeyError, match="no column"):
        success_summary(_table(), by=["suite"])


def test_differences_from_a_baseline():
    table = _table()
    shifted = table[table.variant == "B"].assign(variant="C", successes=lambda t: t.successes - 1)
    table = pd.concat([table, shifted])
    diffs = differences_from(table, {"variant": "A"}, ["variant"]).set_index("variant")
    assert list(diffs.index) == ["B", "C"]
    assert diffs.loc["B", "diff"] == pytest.approx(0.35) and diffs.loc["C", "diff"] == pytest.approx(0.25)
    assert diffs.loc["B", "baseline_mean"] == pytest.approx(0.35) and diffs.loc["B", "mean"] == pytest.approx(0.7)
    assert (diffs.loc["B", "seeds"], diffs.loc["B", "cells"]) == (2, 4)
    a, b = (unit_cells(table[table.variant == v], "rate", ("seed", "task")) for v in ("A", "B"))
    expected = compare_units(b, a)
    assert (diffs.loc["B", "low"], diffs.loc["B", "high"]) == pytest.approx((expected.low, expected.high))
    assert diffs.loc["B", "design"] == expected.design
    with pytest.raises(ValueError, match="no baseline rows"):
        differences_from(table, {"variant": "Z"}, ["variant"])
