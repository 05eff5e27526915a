"""Notebooks 02, 04 and 05's tables on hand-made records whose answers are known: which variants are chosen,
what a family without runs reads, the continual tables' means and paper columns, the size ordering."""
import numpy as np
import pandas as pd
import pytest

from vlaos_core.experiment.results import ResultRecord, TaskResult, records_table
from vlaos_core.report import continual, paradigms, scalability
from vlaos_core.spec import RunSpec


def record(paradigm, plans=(), rate=0.5, seed=0, suite="long", metrics=None, resolved=None, **fields):
    spec = RunSpec(suite, paradigm, plans, seed=seed, **fields)
    tasks = [TaskResult(f"{suite}/task{i}", 20, round(rate * 20)) for i in range(2)]
    return ResultRecord(spec, tasks, "test", {"train": 1.0, "total": 60.0}, 100, 0.1, metrics=metrics or {},
                        resolved_config=resolved or {}, commit="test", machine={})


def test_the_best_integrated_and_hierarchical_variants_are_chosen_with_ties_to_l_v_if_then_i_i_and_the_bias_named():
    table = records_table([record("A", rate=0.3), record("I-I", "L", 0.6), record("I-E", "V", 0.7),
                           record("I-I", "L+V+IF", 0.55), record("H", "V", 0.5), record("H", "L+V+IF", 0.5)])
    chosen, why = paradigms.choose_variants(table)
    assert chosen == {"I": ("I-E", "V"), "H": ("H", "L+V+IF")}
    assert "VLA-OS-I: I-E V (70.0% mean success over 1 seed(s); next: I-I L 60.0%" in why
    assert "best of several noisy means" in why     # chosen from runs: the comparisons with A favour it
    tie = records_table([record("I-E", "L+V+IF", 0.5), record("I-I", "L+V+IF", 0.5)])
    assert paradigms.choose_variants(tie)[0]["I"] == ("I-I", "L+V+IF")
    chosen, why = paradigms.choose_variants(records_table([]))
    assert chosen == paradigms.DEFAULT and "no Table 2 runs" in why
    assert "noisy means" not in why                  # the default was not chosen, so no selection bias
    only = records_table([record("I-I", "L+V+IF", 0.5), record("H", "L+V+IF", 0.5)])
    chosen, why = paradigms.choose_variants(only)
    assert "the only candidate" in why and "noisy means" not in why    # nothing to choose among: no bias


def test_families_that_are_not_built_are_listed_beside_the_papers_number():
    chosen = {"I": ("I-I", "L"), "H": ("H", "V")}
    table = records_table([record("A", rate=0.25), record("I-I", "L", 0.5), record("H", "V", 0.75)])
    frame = paradigms.families_frame(table, chosen).set_index(["family", "role"])
    assert frame.loc[("long", "I"), "success_pct"] == 50.0 and frame.loc[("long", "H"), "variant"] == "H V"
    assert frame.loc[("3d", "A"), "status"] == "not run" and frame.loc[("3d", "A"), "paper_success_pct"] == 34.4
    assert set(frame.xs("dual_arm", level="family").status) == {"not run"}     # listed beside the paper's number


def test_family_differences_pair_each_family_alone_and_say_what_each_interval_reads():
    chosen = {"I": ("I-I", "L"), "H": ("H", "V")}
    rates = {"A": (0.5, 0.6, 0.55), "I-I": (0.7, 0.8, 0.75), "H": (0.1, 0.2, 0.15)}
    records = [record(p, plans, rates[p][s], seed=s, suite="articulated")
               for p, plans in (("A", ()), ("I-I", "L"), ("H", "V")) for s in range(3)]
    records += [record("A", seed=s, rate=0.0) for s in range(3)]      # long: A only, so its pairs are missing
    frame = paradigms.family_differences_frame(records_table(records), chosen).set_index(["family", "comparison"])
    assert frame.loc[("articulated", "I-I - A"), "diff_pct"] == pytest.approx(20.0)
    assert frame.loc[("articulated", "I-I - A"), "reading"] == "agrees"
    assert frame.loc[("articulated", "H - A"), "reading"] == "contradicts"       # H well below A here
    assert frame.loc[("articulated", "H - I-I"), "seeds"] == 3
    assert frame.loc[("long", "H - A"), "reading"] == "missing" and np.isnan(frame.loc[("long", "H - A"), "diff_pct"])
    assert "3d" not in frame.index.get_level_values("family")                   # a family without runs: no rows


def test_generalization_rows_keep_none_first_and_all_last_with_the_papers_all_row():
    chosen = paradigms.DEFAULT
    records = [record(p, plans, rate, perturbations=factors, eval_perturbations=label)
               for p, plans in (("A", ()), ("I-I", "L+V+IF"), ("H", "L+V+IF"))
               for label, factors, rate in (("none", {}, 0.5), ("all", {"lighting": 1.0, "camera_pose": 1.0}, 0.1),
                                           ("lighting", {"lighting": 1.0}, 0.3))]
    frame = paradigms.generalization_frame(records_table(records), chosen)
    assert list(dict.fromkeys(frame.eval_perturbations)) == ["none", "lighting", "all"]
    paper = frame[frame.eval_perturbations == "all"].set_index("role").paper_colosseum_all_pct
    assert paper.to_dict() == {"A": 6.1, "H": 7.4, "I": 6.2} \
        and frame[frame.eval_perturbations != "all"].paper_colosseum_all_pct.isna().all()


def test_pretraining_losses_average_seeds_per_role_and_leave_a_missing_plan_type_empty():
    chosen = {"I": ("I-I", "L"), "H": ("H", "L+V+IF")}
    losses = lambda lang, visual=None: {"train_lang": lang, "train_action": 0.2,
                                        **({} if visual is None else {"train_visual": visual})}
    records = [record("I-I", "L", seed=s, metrics=losses(lang), planning_pretrain=pre)
               for s in (0, 1) for pre, lang in ((False, 1.0 + s), (True, 0.5 + s))]
    records += [record("H", "L+V+IF", metrics=losses(0.7, 0.9), planning_pretrain=True),
                record("I-I", "L", seed=5, metrics=losses(9.0), suite="3d")]        # another suite: left out
    frame = paradigms.pretraining_losses_frame(records_table(records), chosen).set_index(["role", "planning_pretrain"])
    assert frame.loc[("I", False), "language_loss"] == 1.5 and frame.loc[("I", True), "language_loss"] == 1.0
    assert frame.loc[("I", True), "n_seeds"] == 2
    assert frame.loc[("I", True), "language_loss_std"] == pytest.approx(0.5 ** 0.5)
    assert np.isnan(frame.loc[("I", True), "visual_loss"])            # an L-only variant has no visual loss
    assert frame.loc[("H", True), "visual_loss"] == 0.9 and ("H", False) not in frame.index


def continual_record(paradigm, plans, seed, fwt, nbt, replay=0.0):
    c = np.full((2, 2, 2), np.nan)
    c[0, 0], c[1, 0], c[1, 1] = [0.0, fwt], [fwt - nbt, fwt - nbt], [0.0, 1.0]
    extra = {"continual": {"points": 2, **({"replay": int(replay)} if replay else {})}}
    return record(paradigm, plans, seed=seed, protocol="continual", tasks_per_suite=2, extra=extra,
                  metrics={"fwt": fwt, "nbt": nbt, "nbt_libero": nbt / 2, "auc": 0.2, "replay": replay},
                  resolved={"continual": {"order": ["long/task0", "long/task1"], "stops": [0, 2],
                                          "matrix": np.where(np.isnan(c), None, c).tolist()}})


def test_continual_tables_average_seeds_label_er_and_carry_the_papers_rows():
    records = [continual_record("A", (), s, fwt, 0.1) for s, fwt in ((0, 0.4), (1, 0.6))]
    records += [continual_record("I-I", "V", s, 0.7, 0.2) for s in (0, 1)]
    records += [continual_record("A", (), s, 0.5, 0.0, replay=1000.0) for s in (0, 1)]
    frame = continual.continual_table(records_table(records)).set_index(["paradigm", "plans", "method"])
    a = frame.loc[("A", "none", "Sequential")]
    assert a.seeds == 2 and a.fwt == pytest.approx(0.5) and a.fwt_low < 0.5 < a.fwt_high
    assert a.paper_fwt == 0.71 and frame.loc[("I-I", "V", "Sequential")].paper_nbt == 0.40
    er = frame.loc[("A", "none", "ER")]
    assert er.nbt == 0.0 and pd.isna(er.paper_fwt)
    fig = continual.matrices_figure(records)
    assert len([ax for ax in fig.axes if ax.get_title()]) == 3   # A, I-I V, A ER
    assert continual.forgetting_figure(records, task=0).axes[0].get_lines()
    with pytest.raises(ValueError, match="no continual runs"):
        continual.continual_table(records_table([record("A")]))


def test_model_scaling_orders_sizes_and_carries_parameter_counts():
    records = [record("A", size=size, suite="pretrain", rate=rate, resolved={"parameters": n})
               for size, rate, n in (("B", 0.4, 8_000_000), ("S", 0.6, 2_000_000))]
    frame = scalability.model_scaling_frame(records_table(records), records)
    assert frame["size"].tolist() == ["S", "B"] and frame.parameters.tolist() == [2_000_000, 8_000_000]
    assert frame.rate.tolist() == [0.6, 0.4]
    assert scalability.scaling_figure(frame, "parameters", "t").axes[0].get_xscale() == "log"


def test_model_scaling_size_labels_of_coinciding_points_do_not_overlap():
    records = [record(p, plans, size="B", suite="pretrain", rate=0.0, resolved={"parameters": 7_100_000})
               for p, plans in (("I-E", "L+V+IF"), ("H", "L+V+IF"))]
    frame = scalability.model_scaling_frame(records_table(records), records)
    labels = scalability.scaling_figure(frame, "parameters", "t").axes[0].texts
    assert [t.get_text() for t in labels] == ["B", "B"]
    assert labels[0].xy == labels[1].xy and labels[0].xyann != labels[1].xyann   # same point, labels apart
    assert labels[0].get_color() != labels[1].get_color()                        # each in its line's colour
