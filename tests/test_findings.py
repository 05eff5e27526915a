"""Each finding on hand-made results tables that should give each verdict it can give, and the guards.

Tables are built from real ResultRecords (records_table), over 3 seeds x 4 tasks x 20 episodes. `wobble`
moves each seed's values by +wobble, -wobble and 0 (SPREAD), so it leaves a variant's mean over seeds where
it is but widens the interval, whose unit is the seed: that is how the "inconclusive" tables are made.
"""
import pandas as pd
import pytest

from vlaos_core.experiment.results import ResultRecord, TaskResult, records_table
from vlaos_core.report.findings import (
    CLAIMS,
    FINDINGS,
    STATUSES,
    SUMMARIES,
    UNIT,
    Claim,
    Options,
    Verdict,
    evaluate_findings,
    write_findings_md,
)
from vlaos_core.report.stats import Difference, compare_units, unit_cells
from vlaos_core.spec import RunSpec

SEEDS = (0, 1, 2)
SPREAD = (1, -1, 0)   # wobble's sign per seed
N_TASKS = 4


def runs(paradigm, plans=(), rate=0.5, wobble=0.0, suite="long", latency=None, planning=None,
         seconds_per_step=0.1, run_metrics=None, task_metrics=None, episodes=20, seeds=SEEDS, tasks=N_TASKS,
         **spec_fields):
    records = []
    for seed in seeds:
        shift = wobble * SPREAD[seed]
        scale = 1 + shift
        results = [TaskResult(f"{suite}/task{i}", episodes, round((rate + shift) * episodes),
                              {k: v + shift for k, v in (task_metrics or {}).items()}) for i in range(tasks)]
        records.append(ResultRecord(
            RunSpec(suite, paradigm, plans, seed=seed, **spec_fields), results, "test", {"train": 1.0}, 100,
            seconds_per_step * scale, None if latency is None else latency * scale,
            None if planning is None else planning * scale,
            {k: v * scale for k, v in (run_metrics or {}).items()}, commit="test", machine={"test": True}))
    return records


def table(*variants) -> pd.DataFrame:
    return records_table([record for variant in variants for record in variant])


# ---- one builder per finding; arguments choose the verdict -------------------------------------------

def f2(ii=0.7, ie=0.3, wobble=0.0, with_ie=True):
    parts = [runs("A"), runs("I-I", "L", ii, wobble), runs("I-I", "V", ii, wobble)]
    return table(*parts, *([runs("I-E", "L", ie)] if with_ie else []))


def f3(visual=0.7, wobble=0.0, latency=True):
    parts = []
    for paradigm in ("I-I", "I-E", "H"):
        parts.append(runs(paradigm, "L", 0.5, latency=100 if latency else None, planning=60 if latency else None,
                          seconds_per_step=0.2))
        for plans in ("V", "IF"):
            parts.append(runs(paradigm, plans, visual, wobble, latency=50 if latency else None,
                              planning=25 if latency else None, seconds_per_step=0.1))
    return table(*parts)


def f4(h=0.7, wobble=0.0, plan_sets=("L+V", "L+V+IF")):
    return table(*[runs(p, plans, rate, w) for plans in plan_sets
                   for p, rate, w in (("H", h, wobble), ("I-I", 0.5, 0.0), ("I-E", 0.4 if h != 0.5 else 0.5, 0.0))])


def f5(ii=0.7, h=0.7, ii_wobble=0.0, suites=("long", "spatial")):
    # 50 episodes: "comparable" (+-10 points) needs an interval narrower than the 20-episode tables give
    return table(*[v for s in suites for v in (runs("A", suite=s, episodes=50),
                                               runs("I-I", "L+V+IF", ii, ii_wobble, suite=s, episodes=50),
                                               runs("H", "L+V+IF", h, suite=s, episodes=50))])


def f6(ii_pre=0.6, h_pre=0.6, wobble=0.0, pretrained=True):
    # 50 episodes: a difference of two gains adds the noise of four groups of runs
    parts = [runs("I-I", "L+V+IF", episodes=50), runs("H", "L+V+IF", episodes=50)]
    if pretrained:
        parts += [runs("I-I", "L+V+IF", ii_pre, wobble, planning_pretrain=True, episodes=50),
                  runs("H", "L+V+IF", h_pre, wobble, planning_pretrain=True, episodes=50)]
    return table(*parts)


def f7(h=0.4, wobble=0.0, perturbations="all"):
    return table(runs("A", rate=0.2, eval_perturbations=perturbations),
                 runs("I-I", "L+V+IF", 0.2, eval_perturbations=perturbations),
                 runs("H", "L+V+IF", h, wobble, eval_perturbations=perturbations))


def f8(h=0.8, wobble=0.0, metric="dcs"):
    return table(*[runs(p, plans, task_metrics={metric: value}, wobble=w) for plans in ("L", "V")
                   for p, value, w in (("H", h, wobble), ("I-I", 0.6, 0.0))])


def f9(visual=0.8, wobble=0.0, metric="ifs"):
    return table(runs("H", "L", task_metrics={metric: 0.6}),
                 *[runs("H", plans, task_metrics={metric: visual}, wobble=wobble) for plans in ("V", "IF")])


def test_dcs_counts_make_one_plan_in_eight_against_none_no_evidence():
    """1 correct plan of 8 subtask starts in every seed and cell against 0 of 8: with its counts in the table
    the DCS claim is at the floor; the same shares without counts, a measured quantity that does not vary
    over seeds, would have read reproduced."""
    def dcs(paradigm, correct, counts=True):
        metrics = {"dcs": correct / 8, **({"plans_correct": correct, "subtasks": 8} if counts else {})}
        return [record for plans in ("L", "V") for record in runs(paradigm, plans, task_metrics=metrics)]

    counted = FINDINGS[8](table(dcs("H", 1), dcs("I-I", 0)))
    assert counted.label == "inconclusive (at floor)" and "x 8 subtask starts" in counted.statistic
    assert FINDINGS[8](table(dcs("H", 1, False), dcs("I-I", 0, False))).status == "reproduced"


def f10(l_planning=70, with_if=True):
    parts = []
    for paradigm in ("I-I", "I-E", "H"):
        parts.append(runs(paradigm, "L", latency=100, planning=l_planning, seconds_per_step=0.2))
        if with_if:
            parts.append(runs(paradigm, "IF", latency=40, planning=10, seconds_per_step=0.1))
    return table(*parts)


def f11(low=0.3, high=0.6, wobble=0.0, fractions=(0.1, 1.0)):
    return table(*[runs(p, plans, rate, wobble if fraction == fractions[0] else 0.0, data_fraction=fraction)
                   for p, plans in (("A", ()), ("H", "L+V+IF"))
                   for fraction, rate in zip(fractions, (low, high))])


def f12(small=0.6, big=0.5, wobble=0.0, sizes=("S", "B")):
    return table(*[runs("A", (), rate, wobble if size == "S" else 0.0, suite="pretrain", size=size)
                   for size, rate in zip(sizes, (small, big))])


def f13(fwt=0.7, nbt=0.5, wobble=0.0, protocol="continual"):
    return table(runs("A", run_metrics={"fwt": 0.5, "nbt": 0.3}, protocol=protocol),
                 *[runs(p, "L+V+IF", run_metrics={"fwt": fwt, "nbt": nbt}, wobble=wobble, protocol=protocol)
                   for p in ("I-I", "H")])


def f14(fwt=0.7, nbt=0.3, wobble=0.0, with_language=True):
    parts = [runs("I-I", "L", run_metrics={"fwt": 0.5, "nbt": 0.5}, protocol="continual")] if with_language else []
    return table(*parts, *[runs("I-I", plans, run_metrics={"fwt": fwt, "nbt": nbt}, wobble=wobble,
                                protocol="continual") for plans in ("V", "IF")])


CASES = {
    2: {"reproduced": f2(), "not reproduced": f2(ii=0.3), "inconclusive": f2(ii=0.5, wobble=0.1),
        "not testable": f2(with_ie=False)},
    3: {"reproduced": f3(), "not reproduced": f3(visual=0.3), "inconclusive": f3(visual=0.5, wobble=0.1),
        "not testable": f3(latency=False)},
    4: {"reproduced": f4(), "not reproduced": f4(h=0.3), "inconclusive": f4(h=0.5, wobble=0.1),
        "not testable": f4(plan_sets=("L", "V"))},
    5: {"reproduced": f5(), "not reproduced": f5(ii=0.6, h=0.9), "inconclusive": f5(ii=0.5, h=0.55, ii_wobble=0.1),
        "not testable": f5(suites=("long",))},
    6: {"reproduced": f6(), "not reproduced": f6(ii_pre=0.4), "inconclusive": f6(ii_pre=0.5, h_pre=0.5, wobble=0.1),
        "not testable": f6(pretrained=False)},
    7: {"reproduced": f7(), "not reproduced": f7(h=0.1), "inconclusive": f7(h=0.2, wobble=0.1),
        "not testable": f7(perturbations="none")},
    8: {"reproduced": f8(), "not reproduced": f8(h=0.4), "inconclusive": f8(h=0.6, wobble=0.1),
        "not testable": f8(metric="other")},
    9: {"reproduced": f9(), "not reproduced": f9(visual=0.4), "inconclusive": f9(visual=0.6, wobble=0.1),
        "not testable": f9(metric="other")},
    10: {"reproduced": f10(), "not reproduced": f10(l_planning=20), "inconclusive": f10(l_planning=50),
         "not testable": f10(with_if=False)},
    11: {"reproduced": f11(), "not reproduced": f11(low=0.6, high=0.3), "inconclusive": f11(0.5, 0.5, 0.1),
         "not testable": f11(fractions=(1.0,))},
    12: {"reproduced": f12(), "not reproduced": f12(small=0.3, big=0.6),
         "inconclusive": f12(small=0.5, big=0.55, wobble=0.1), "not testable": f12(sizes=("S",))},
    13: {"reproduced": f13(), "not reproduced": f13(fwt=0.3), "inconclusive": f13(fwt=0.5, nbt=0.3, wobble=0.5),
         "not testable": f13(protocol="multitask")},
    14: {"reproduced": f14(), "not reproduced": f14(nbt=0.7), "inconclusive": f14(0.5, 0.5, wobble=0.5),
         "not testable": f14(with_language=False)},
}


@pytest.mark.parametrize("finding,status", [(n, s) for n, cases in CASES.items() for s in cases])
def test_each_finding_gives_each_verdict(finding, status):
    verdict = FINDINGS[finding](CASES[finding][status])
    assert verdict.finding == finding
    assert verdict.status == status, f"{verdict}\n{verdict.detail}"
    if status != "not testable":
        assert "[" in verdict.statistic  # the interval behind the verdict is shown


def test_finding_1_is_not_testable_with_its_reason():
    verdict = FINDINGS[1](f2())
    assert verdict.status == "not testable" and "from scratch" in verdict.detail


def test_not_testable_names_what_is_missing():
    assert "paradigm=I-E" in FINDINGS[2](f2(with_ie=False)).detail
    assert "latency_ms" in FINDINGS[3](f3(latency=False)).detail


def test_multi_representation_finding_pairs_per_planning_set():
    # H and I-I/I-E ran different planning sets: nothing to pair, so no verdict on H vs I is possible.
    unpaired = table(runs("H", "L+V", 0.9), runs("I-I", "L+V+IF", 0.5), runs("I-E", "L+V+IF", 0.5))
    verdict = FINDINGS[4](unpaired)
    assert verdict.status == "not testable" and "share no" in verdict.detail


def test_claim_outcomes_follow_the_documented_rules():
    def claim(expected, low, high):
        return Claim("x", expected, Difference((low + high) / 2, low, high, seeds=3, cells=6, means=(0.5, 0.5),
                                               binomial=True))

    margin = 0.1
    assert claim(">0", 0.01, 0.2).outcome(margin) == "agrees"
    assert claim(">0", -0.2, -0.01).outcome(margin) == "contradicts"
    assert claim("<0", -0.2, -0.01).outcome(margin) == "agrees"
    assert claim(">0", -0.01, 0.2).outcome(margin) == "unclear"
    assert claim("~0", -0.05, 0.09).outcome(margin) == "agrees"
    assert claim("~0", 0.11, 0.3).outcome(margin) == "contradicts"
    assert claim("~0", 0.05, 0.15).outcome(margin) == "unclear"
    assert claim(">=0", -0.09, 0.3).outcome(margin) == "agrees"
    assert claim(">=0", -0.3, -0.01).outcome(margin) == "contradicts"
    assert claim(">=0", -0.2, 0.01).outcome(margin) == "unclear"
    assert Claim("x", ">0", None, "no data").outcome(margin) == "missing"


@pytest.mark.parametrize("seeds,means,binomial,expected", [
    (1, (0.5, 0.2), True, "one seed"),
    (3, (0.05, 0.5), True, "at floor"),       # within 5 points of 0, on either side
    (3, (0.5, 0.96), True, "at ceiling"),
    (3, (0.06, 0.94), True, "agrees"),
    (3, (0.0, 0.01), False, "agrees"),        # measured quantities (latency, DCS) have no floor
    (1, (10.0, 5.0), False, "one seed"),
])
def test_guards_come_before_the_interval(seeds, means, binomial, expected):
    diff = Difference(0.35, 0.2, 0.5, seeds=seeds, cells=2 * seeds, means=means, binomial=binomial)
    assert Claim("x", ">0", diff).outcome(0.1) == expected
    assert Claim("x", "~0", diff).outcome(0.1) == ("contradicts" if expected == "agrees" else expected)


# ---- the three tables of the issue that the pooled (seed, task) t called "reproduced" -------------------

def test_a_win_in_one_seed_of_two_is_not_a_finding():
    # H beats I-I by 3/8 on all ten tasks of seed 0 and ties in seed 1: the 20 (seed, task) units gave
    # +0.188 [+0.097, +0.278]; the two seeds give +0.188 +- 12.7 * 0.1875, clipped to what rates allow.
    def variant(paradigm, by_seed):
        return [ResultRecord(RunSpec("long", paradigm, "L+V", seed=seed), [TaskResult(f"long/task{i}", 8, k)
                for i in range(10)], "test", {"train": 1.0}, 100, 0.1, commit="test", machine={})
                for seed, k in by_seed.items()]

    two_seeds = table(variant("H", {0: 5, 1: 2}), variant("I-I", {0: 2, 1: 2}), variant("I-E", {0: 2, 1: 2}))
    verdict = FINDINGS[4](two_seeds)
    assert verdict.label == "inconclusive", verdict.explain()
    assert "H - I-I (multi-plan) = +0.188 [-1.000, +1.000] (paired over 2 seeds x 10 tasks x 8 episodes, " \
           "t over seeds)" in verdict.statistic
    assert "H - I-I (multi-plan) (expected >0): unclear (the interval contains 0)" in verdict.detail
    one_seed = FINDINGS[4](two_seeds[two_seeds.seed == 0])
    assert one_seed.label == "inconclusive (one seed)" and "+0.375 [no interval: one seed]" in one_seed.statistic


def test_identical_seeds_do_not_make_a_zero_width_interval():
    # A at 1/8 in both seeds, I-I at 2/8, I-E at 0/8 (one task): the units' differences are identical,
    # which gave +0.125 [+0.125, +0.125]; the episodes' binomial noise keeps the interval open.
    tie = table(*[runs(paradigm, plans, k / 8, episodes=8, seeds=(0, 1), tasks=1)
                  for paradigm, plans, k in (("A", (), 1), ("I-I", "L", 2), ("I-E", "L", 0))])
    verdict = FINDINGS[2](tie)
    assert verdict.label == "inconclusive (at floor)", verdict.explain()
    ii = Claim("I-I - A", ">0", compare_units(unit_cells(tie[tie.paradigm == "I-I"], "rate", UNIT),
                                              unit_cells(tie[tie.paradigm == "A"], "rate", UNIT)))
    assert ii.diff.mean == pytest.approx(0.125) and ii.diff.low < 0 < ii.diff.high and ii.outcome(0.1) == "unclear"
    assert "I-I - A (expected >0): unclear (the interval contains 0)" in verdict.detail
    assert "I-E - A (expected <0): at floor (a side's rate is within 5 points of 0)" in verdict.detail


def test_all_zeros_is_at_the_floor_not_equal():
    # every rate 0: S - B = 0 [0, 0] read "no better", so Finding 12 came out reproduced
    verdict = FINDINGS[12](f12(small=0.0, big=0.0))
    assert verdict.label == "inconclusive (at floor)", verdict.explain()
    diff = compare_units(*(unit_cells(f12(0.0, 0.0).query(f"size == '{size}'"), "rate", ("seed", "task"))
                           for size in ("S", "B")))
    assert diff.mean == 0 and diff.high - diff.low > 0.05   # 0/20 does not show a rate of exactly 0
    assert FINDINGS[12](f12(small=1.0, big=0.97)).label == "inconclusive (at ceiling)"


def test_margin_option_changes_comparable_verdicts():
    close = f5(ii=0.65, h=0.7)  # H - I-I = +0.05 exactly
    assert FINDINGS[5](close, Options(margin=0.10)).status == "reproduced"
    assert FINDINGS[5](close, Options(margin=0.02)).status == "not reproduced"


def test_evaluate_findings_and_markdown(tmp_path):
    verdicts = evaluate_findings(f2(), numbers=[1, 2, 3])
    assert [v.finding for v in verdicts] == [1, 2, 3]
    assert [v.status for v in verdicts] == ["not testable", "reproduced", "not testable"]
    every = evaluate_findings(f2())
    assert [v.finding for v in every] == list(range(1, 15)) and all(v.status in STATUSES for v in every)
    path = write_findings_md(verdicts, tmp_path / "figs" / "findings.md", title="Findings (test)")
    text = path.read_text()
    assert text.startswith("# Findings (test)")
    assert "| 2 | reproduced | I-I - A = +0.200" in text
    assert CLAIMS[3] in text and "## Finding 1: not testable" in text
    assert [p.name for p in path.parent.iterdir()] == ["findings.md"]  # no temp file left behind


def test_findings_md_sections_of_several_notebooks_share_one_file(tmp_path):
    path = tmp_path / "findings.md"
    first = evaluate_findings(f2(), numbers=[1])
    second = evaluate_findings(f2(), numbers=[2])
    write_findings_md(second, path, title="Notebook 01", section="01_representations")
    write_findings_md(first, path, title="Notebook 00", section="00_tour", notes="- A-S - DP: +25.0 pp")
    text = path.read_text()
    assert text.index("## At a glance") < text.index("## Notebook 00") < text.index("- A-S - DP: +25.0 pp") \
        < text.index("### Finding 1") < text.index("## Notebook 01") < text.index("### Finding 2: reproduced")
    glance = text[text.index("## At a glance"):text.index("<!-- section:")]   # every section's findings, in order
    assert [line.split(" | ")[0] for line in glance.splitlines() if line[:3] in ("| 1", "| 2")] == ["| 1", "| 2"]
    assert f"| 2 | {SUMMARIES[2]} | reproduced | {second[0].statistic} | 01_representations |" in glance
    rerun = evaluate_findings(f2().assign(successes=lambda t: t.episodes // 2, rate=0.5), numbers=[2])
    write_findings_md(rerun, path, title="Notebook 01 again", section="01_representations")
    text = path.read_text()
    assert "Notebook 01 again" in text and "## Notebook 01\n" not in text and "### Finding 2: reproduced" not in text
    assert f"| 2 | {SUMMARIES[2]} | {rerun[0].label} |" in text   # the table follows the rerun
    assert "## Notebook 00" in text and "- A-S - DP: +25.0 pp" in text and text.count("<!-- section:") == 2
    assert write_findings_md(rerun, path, title="Notebook 01 again", section="01_representations").read_text() == text
    assert [p.name for p in tmp_path.iterdir()] == ["findings.md"]   # no lock or temp file left behind
    with pytest.raises(ValueError, match="section must be a name"):
        write_findings_md(rerun, path, section="01 -->")


def test_every_claim_has_its_one_line_summary():
    assert set(SUMMARIES) == set(CLAIMS) == set(FINDINGS)
    assert all(len(line) <= 80 and "|" not in line for line in SUMMARIES.values())


def test_verdict_explain_lists_each_statistic():
    verdict = evaluate_findings(f2(), numbers=[2])[0]
    lines = verdict.explain(width=200).splitlines()
    assert lines[0] == "Finding 2: REPRODUCED" and lines[1] == f"  claim: {CLAIMS[2]}"
    assert lines[2].startswith("  I-I - A = +0.200") and lines[3].startswith("  I-E - A = -0.200")
    assert "(paired over 3 seeds x 4 tasks x 20-40 episodes, t over seeds)" in lines[2]   # I-I pools L and V
    assert lines[4].startswith("  I-I - A (expected >0): agrees")


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="finding number"):
        evaluate_findings(f2(), numbers=[15])
    with pytest.raises(TypeError, match="DataFrame"):
        FINDINGS[2]([{"rate": 1.0}])
    with pytest.raises(ValueError, match=r"lacks column\(s\) \['suite'"):
        FINDINGS[2](pd.DataFrame({"rate": [0.5]}))
    with pytest.raises(ValueError, match="status must be one of"):
        Verdict(2, "probably", "", "")
    with pytest.raises(ValueError, match="guards must be among"):
        Verdict(2, "inconclusive", "", "", guards=("too few",))
    with pytest.raises(ValueError, match="non-empty list of Verdict"):
        write_findings_md([], "unused.md")


def test_findings_read_a_table_back_from_csv(tmp_path):
    path = tmp_path / "table.csv"
    f3().to_csv(path, index=False)
    assert FINDINGS[3](pd.read_csv(path)).status == "reproduced"


def test_options_are_checked():
    with pytest.raises(ValueError, match="margin > 0"):
        Options(margin=0)
    with pytest.raises(ValueError, match="confidence"):
        Options(confidence=95)
    assert FINDINGS[2](f2(), Options(confidence=0.9)).status == "reproduced"


def test_continual_findings_read_sequential_runs_only_not_experience_replay():
    sequential = f13()   # reproduced: I and H have higher FWT and NBT than A
    replayed = table(runs("A", run_metrics={"fwt": 0.9, "nbt": 0.0, "replay": 1000.0}, protocol="continual"))
    assert FINDINGS[13](sequential).status == "reproduced"
    assert FINDINGS[13](pd.concat([sequential, replayed], ignore_index=True)).status == "reproduced"
    only_replay = table(*[runs(p, plans, run_metrics={"fwt": 0.7, "nbt": 0.5, "replay": 1000.0}, protocol="continual")
                          for p, plans in (("A", ()), ("I-I", "L+V+IF"), ("H", "L+V+IF"))])
    assert FINDINGS[13](only_replay).status == "not testable"
