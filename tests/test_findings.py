"""Each finding on hand-made results tables that should give each verdict it can give.

Tables are built from real ResultRecords (records_table), over 3 seeds x 4 tasks. `wobble` alternates in
sign over the (seed, task) cells (over seeds for run-level values), so it leaves a variant's mean where it
is but widens the paired interval: that is how the "inconclusive" tables are made.
"""
import pandas as pd
import pytest

from vlaos_core.findings import (CLAIMS, FINDINGS, STATUSES, Claim, Options, Verdict, evaluate_findings,
                                 write_findings_md)
from vlaos_core.results import ResultRecord, RunSpec, TaskResult, records_table
from vlaos_core.stats import Difference

SEEDS = (0, 1, 2)
N_TASKS = 4


def runs(paradigm, plans=(), rate=0.5, wobble=0.0, suite="long", latency=None, planning=None,
         seconds_per_step=0.1, run_metrics=None, task_metrics=None, **spec_fields):
    records = []
    for seed in SEEDS:
        scale = 1 + wobble * (-1) ** seed
        tasks = []
        for i in range(N_TASKS):
            sign = (-1) ** (i + seed)
            tasks.append(TaskResult(f"{suite}/task{i}", 20, round((rate + wobble * sign) * 20),
                                    {k: v + wobble * sign for k, v in (task_metrics or {}).items()}))
        records.append(ResultRecord(
            RunSpec(suite, paradigm, plans, seed=seed, **spec_fields), tasks, "test", {"train": 1.0}, 100,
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
    return table(*[v for s in suites for v in (runs("A", suite=s), runs("I-I", "L+V+IF", ii, ii_wobble, suite=s),
                                               runs("H", "L+V+IF", h, suite=s))])


def f6(ii_pre=0.6, h_pre=0.6, wobble=0.0, pretrained=True):
    parts = [runs("I-I", "L+V+IF"), runs("H", "L+V+IF")]
    if pretrained:
        parts += [runs("I-I", "L+V+IF", ii_pre, wobble, planning_pretrain=True),
                  runs("H", "L+V+IF", h_pre, wobble, planning_pretrain=True)]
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
        return Claim("x", expected, Difference((low + high) / 2, low, high, 10, "t", 0.95))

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
    assert text.index("## Notebook 00") < text.index("- A-S - DP: +25.0 pp") < text.index("### Finding 1") \
        < text.index("## Notebook 01") < text.index("### Finding 2: reproduced")   # sorted by section name
    rerun = evaluate_findings(f2().assign(rate=0.5), numbers=[2])
    write_findings_md(rerun, path, title="Notebook 01 again", section="01_representations")
    text = path.read_text()
    assert "Notebook 01 again" in text and "## Notebook 01\n" not in text and "### Finding 2: reproduced" not in text
    assert "## Notebook 00" in text and "- A-S - DP: +25.0 pp" in text and text.count("<!-- section:") == 2
    assert write_findings_md(rerun, path, title="Notebook 01 again", section="01_representations").read_text() == text
    assert [p.name for p in tmp_path.iterdir()] == ["findings.md"]   # no lock or temp file left behind
    with pytest.raises(ValueError, match="section must be a name"):
        write_findings_md(rerun, path, section="01 -->")


def test_verdict_explain_lists_each_statistic():
    verdict = evaluate_findings(f2(), numbers=[2])[0]
    lines = verdict.explain(width=200).splitlines()
    assert lines[0] == "Finding 2: REPRODUCED" and lines[1] == f"  claim: {CLAIMS[2]}"
    assert lines[2].startswith("  I-I - A = +0.200") and lines[3].startswith("  I-E - A = -0.200")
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
    with pytest.raises(ValueError, match="non-empty list of Verdict"):
        write_findings_md([], "unused.md")


def test_findings_read_a_table_back_from_csv(tmp_path):
    path = tmp_path / "table.csv"
    f3().to_csv(path, index=False)
    assert FINDINGS[3](pd.read_csv(path)).status == "reproduced"


def test_options_are_checked():
    with pytest.raises(ValueError, match="margin > 0"):
        Options(margin=0)
    with pytest.raises(ValueError, match="method must be one of"):
        FINDINGS[2](f2(), Options(method="wald"))
    assert FINDINGS[2](f2(), Options(method="bootstrap", seed=1)).status == "reproduced"
