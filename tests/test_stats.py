"""Wilson intervals, Student-t quantiles and paired differences against values computed by hand."""
import math

import numpy as np
import pandas as pd
import pytest

from vlaos_core.stats import (compare_units, differences_from, paired_difference, success_summary, t_quantile, unit_values,
                              wilson_interval, z_for)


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


@pytest.mark.parametrize("q,df,expected", [
    (0.975, 1, 12.706), (0.975, 2, 4.303), (0.975, 4, 2.776), (0.975, 9, 2.262), (0.975, 29, 2.045),
    (0.995, 9, 3.250), (0.95, 10, 1.812), (0.025, 9, -2.262), (0.975, 1e6, 1.960),
])
def test_t_quantile_matches_the_table(q, df, expected):
    assert t_quantile(q, df) == pytest.approx(expected, abs=5e-4)


def test_paired_t_difference_by_hand():
    # differences 0.1, 0.3, 0.3, 0.1: mean 0.2, sd 0.11547, se 0.057735, t(0.975, 3) = 3.18245
    d = paired_difference([0.5, 0.7, 0.9, 0.6], [0.4, 0.4, 0.6, 0.5])
    assert (d.mean, d.n, d.method) == (pytest.approx(0.2), 4, "t")
    assert (d.low, d.high) == pytest.approx((0.016261, 0.383739), abs=1e-6)
    assert d.sign == 1 and "+0.200 [+0.016, +0.384]" in str(d)
    assert paired_difference([0.4, 0.4, 0.6, 0.5], [0.5, 0.7, 0.9, 0.6]).sign == -1
    assert paired_difference([0.5, 0.6], [0.6, 0.5]).sign == 0


def test_bootstrap_is_deterministic_for_a_seed_and_close_to_t_for_many_pairs():
    rng = np.random.default_rng(7)
    a, b = rng.uniform(0.3, 0.9, 200), rng.uniform(0.2, 0.8, 200)
    first = paired_difference(a, b, method="bootstrap", seed=3)
    assert first == paired_difference(a, b, method="bootstrap", seed=3)
    assert first != paired_difference(a, b, method="bootstrap", seed=4)
    t = paired_difference(a, b)
    assert first.mean == pytest.approx(t.mean)
    assert first.low == pytest.approx(t.low, abs=0.01) and first.high == pytest.approx(t.high, abs=0.01)


def test_one_pair_has_no_interval_and_equal_pairs_a_point():
    one = paired_difference([0.9], [0.1])
    assert (one.low, one.high, one.sign) == (-math.inf, math.inf, 0)
    constant = paired_difference([0.6, 0.7, 0.8], [0.5, 0.6, 0.7])
    assert constant.low == pytest.approx(0.1) and constant.high == pytest.approx(0.1) and constant.sign == 1


@pytest.mark.parametrize("kwargs,match", [
    (dict(a=[1, 2], b=[1]), "equal length"),
    (dict(a=[], b=[]), "at least one pair"),
    (dict(a=[1, float("nan")], b=[1, 2]), "NaN"),
    (dict(a=[1, 2], b=[1, 2], method="wald"), "method must be one of"),
    (dict(a=[1, 2], b=[1, 2], confidence=95), "confidence"),
    (dict(a=[1, 2], b=[1, 2], method="bootstrap", n_boot=10), "n_boot"),
])
def test_paired_difference_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        paired_difference(**kwargs)


def _table():
    # two variants x two seeds x two tasks; latency is a run-level value repeated on each task row
    rows = []
    for variant, rates, latency in (("A", (0.2, 0.4, 0.3, 0.5), 10.0), ("B", (0.6, 0.8, 0.5, 0.9), 30.0)):
        for i, (seed, task) in enumerate([(0, "t0"), (0, "t1"), (1, "t0"), (1, "t1")]):
            rows.append(dict(variant=variant, seed=seed, task=task, rate=rates[i], episodes=10,
                             successes=round(rates[i] * 10), latency_ms=latency + seed))
    return pd.DataFrame(rows)


def test_unit_values_count_run_level_values_once_and_pair_by_unit():
    table = _table()
    latency = unit_values(table[table.variant == "A"], "latency_ms", ("seed",))
    assert latency.tolist() == [10.0, 11.0]
    d = compare_units(unit_values(table[table.variant == "B"], "rate", ("seed", "task")),
                      unit_values(table[table.variant == "A"], "rate", ("seed", "task")))
    assert d.n == 4 and d.mean == pytest.approx(0.35)
    assert compare_units(latency.iloc[:1], latency.iloc[1:].rename({1: 5})) is None  # no shared unit
    with pytest.raises(KeyError, match="no column"):
        unit_values(table, "dcs", ("seed",))


def test_success_summary_pools_episodes_and_reports_seed_spread():
    summary = success_summary(_table(), by=["variant"]).set_index("variant")
    assert summary.loc["A", "episodes"] == 40 and summary.loc["A", "successes"] == 14
    assert summary.loc["A", "rate"] == pytest.approx(0.35)
    assert (summary.loc["A", "ci_low"], summary.loc["A", "ci_high"]) == pytest.approx(wilson_interval(14, 40))
    assert summary.loc["A", "n_seeds"] == 2
    assert summary.loc["A", "seed_std"] == pytest.approx(np.std([0.3, 0.4], ddof=1))
    with pytest.raises(KeyError, match="no column"):
        success_summary(_table(), by=["suite"])


def test_differences_from_a_baseline():
    table = _table()
    table = pd.concat([table, table[table.variant == "B"].assign(variant="C", rate=lambda t: t.rate - 0.1)])
    diffs = differences_from(table, {"variant": "A"}, ["variant"]).set_index("variant")
    assert list(diffs.index) == ["B", "C"]
    assert diffs.loc["B", "diff"] == pytest.approx(0.35) and diffs.loc["C", "diff"] == pytest.approx(0.25)
    assert diffs.loc["B", "baseline_mean"] == pytest.approx(0.35) and diffs.loc["B", "n"] == 4
    expected = paired_difference([0.6, 0.8, 0.5, 0.9], [0.2, 0.4, 0.3, 0.5])
    assert (diffs.loc["B", "low"], diffs.loc["B", "high"]) == pytest.approx((expected.low, expected.high))
    with pytest.raises(ValueError, match="no baseline rows"):
        differences_from(table, {"variant": "Z"}, ["variant"])
