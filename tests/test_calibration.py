"""Calibration of the verdicts: simulated tables with no true difference must give "reproduced" or "not
reproduced" at most 7% of the time, at the quick and full designs; the same tables with a true 20-point
difference measure the power (run pytest with -s to see both).

A simulated table holds one claim, "a - b > 0" (the form of Findings 2, 4, 7 ...), at a design of seeds x
tasks x episodes per task for both variants. Each (variant, seed) run has its own model quality, the base
rate plus a seed effect N(0, sd) drawn for that run alone (independent between the variants: the hardest
case for pairing, which removes any effect the variants share), plus task offsets from -0.1 to +0.1 that
both variants share; each task's successes are Binomial(episodes, rate). The interval is
stats.seed_interval's, vectorised over the tables, and the verdict is findings.judge's, guards included.
test_the_simulation_takes_the_findings_path checks on a few tables that findings.compare, reading real
records, gives the same intervals and verdicts.
"""
import numpy as np
import pytest

from vlaos_core.experiment.profiles import get_profile
from vlaos_core.experiment.results import ResultRecord, TaskResult, records_table
from vlaos_core.report.findings import Claim, Options, compare, judge
from vlaos_core.report.stats import Difference, binomial_variance, seed_interval
from vlaos_core.spec import RunSpec


def profile_design(name: str) -> tuple[int, int, int]:
    """(seeds, tasks per suite, episodes per task) of a profile, read from profiles.py (a 10-task suite where the
    profile takes every task)."""
    profile = get_profile(name)
    return len(profile.seeds), profile.tasks_per_suite or 10, profile.episodes_per_task


DESIGNS = {name: profile_design(name) for name in ("quick", "full")}   # seeds, tasks, episodes per task
SEED_SDS = (0.05, 0.10)
BASE_RATES = (0.2, 0.5, 0.8)
TABLES = 2000          # per setting
MOST_FALSE = 0.07      # the largest share of null tables allowed to give a verdict
EFFECT = 0.20          # the true difference whose power is reported


def simulate(rng, tables, seeds, tasks, episodes, base, effect, sd) -> np.ndarray:
    """Successes, shape (tables, 2, seeds, tasks), of variant a (base + effect / 2) and b (base - effect / 2)."""
    centre = base + np.array([effect / 2, -effect / 2])[:, None, None]
    rates = centre + rng.normal(0.0, sd, (tables, 2, seeds, 1)) + np.linspace(-0.1, 0.1, tasks)
    return rng.binomial(episodes, np.clip(rates, 0.0, 1.0))


def verdicts(successes, episodes, expected=">0", options=Options()) -> np.ndarray:
    """findings.judge's status for the claim "a - b `expected`" on each simulated table."""
    a, b = successes[:, 0] / episodes, successes[:, 1] / episodes
    variances = binomial_variance(successes[:, 0], episodes) + binomial_variance(successes[:, 1], episodes)
    mean, low, high = seed_interval(a - b, variances, options.confidence)
    seeds, tasks = a.shape[1:]
    return np.array([judge(4, [Claim("a - b", expected, Difference(
        mean[i], low[i], high[i], seeds=seeds, cells=seeds * tasks, means=(a[i].mean(), b[i].mean()),
        binomial=True))], options).status for i in range(len(a))])


def decided(statuses) -> float:
    return float(np.isin(statuses, ("reproduced", "not reproduced")).mean())


@pytest.fixture(scope="module")
def rates():
    """{(design, sd, base): (share of null tables decided, share of 20-point tables reproduced)}, printed."""
    rng = np.random.default_rng(20261212)
    out = {}
    for design, (seeds, tasks, episodes) in DESIGNS.items():
        for sd in SEED_SDS:
            for base in BASE_RATES:
                null = simulate(rng, TABLES, seeds, tasks, episodes, base, 0.0, sd)
                true = simulate(rng, TABLES, seeds, tasks, episodes, base, EFFECT, sd)
                out[design, sd, base] = decided(verdicts(null, episodes)), \
                    float((verdicts(true, episodes) == "reproduced").mean())
    print(f"\n{TABLES} tables per setting; claim a - b > 0; power at a true difference of {EFFECT:.2f}")
    print("design (seeds x tasks x episodes)  seed sd  base  false verdicts  power")
    for (design, sd, base), (false, power) in out.items():
        shape = " x ".join(map(str, DESIGNS[design]))
        print(f"{design:>5} ({shape:>11}) {sd:>22.2f} {base:>5.1f} {false:>15.1%} {power:>6.1%}")
    return out


def test_null_tables_rarely_give_a_verdict(rates):
    too_many = {setting: false for setting, (false, _) in rates.items() if false > MOST_FALSE}
    assert not too_many, f"null tables decided more than {MOST_FALSE:.0%} of the time: {too_many}"


def test_a_real_difference_is_found(rates):
    # the rule must not pass calibration by never deciding: 3 seeds x 10 tasks x 50 episodes with a small
    # seed effect find a 20-point difference most of the time
    assert all(rates["full", 0.05, base][1] > 0.5 for base in BASE_RATES)
    assert all(rates["full", sd, base][1] > rates["quick", sd, base][1] for sd in SEED_SDS for base in BASE_RATES)


def test_about_equal_is_rarely_claimed_at_a_margin_sized_difference():
    # "~0" agrees only when the interval lies inside +-margin: with a true difference of one margin that
    # should happen at most 2.5% of the time for a 95% interval
    rng = np.random.default_rng(7)
    for seeds, tasks, episodes in DESIGNS.values():
        for sd in SEED_SDS:
            edge = simulate(rng, TABLES, seeds, tasks, episodes, 0.5, Options().margin, sd)
            assert (verdicts(edge, episodes, expected="~0") == "reproduced").mean() <= 0.025


def test_the_simulation_takes_the_findings_path():
    seeds, tasks, episodes = DESIGNS["quick"]
    successes = simulate(np.random.default_rng(3), 5, seeds, tasks, episodes, 0.5, EFFECT, 0.10)
    expected = verdicts(successes, episodes)
    for i, table in enumerate(successes):
        records = [ResultRecord(RunSpec("long", paradigm, "L+V", seed=seed),
                                [TaskResult(f"long/task{k}", episodes, int(n)) for k, n in enumerate(table[v, seed])],
                                "test", {}, 100, 0.1, commit="test", machine={})
                   for v, paradigm in enumerate(("H", "I-I")) for seed in range(seeds)]
        claim = compare(records_table(records), "a - b", ">0", dict(paradigm="H"), dict(paradigm="I-I"), Options())
        a, b = table[0] / episodes, table[1] / episodes
        variances = binomial_variance(table[0], episodes) + binomial_variance(table[1], episodes)
        assert (claim.diff.mean, claim.diff.low, claim.diff.high) == pytest.approx(
            [float(x) for x in seed_interval(a - b, variances)])
        assert claim.diff.seeds == seeds and claim.diff.cells == seeds * tasks
        assert judge(4, [claim], Options()).status == expected[i]
