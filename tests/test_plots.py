"""The notebooks' tables and figures on hand-made results tables with known answers: our numbers come from
the table alone, with stats.py's intervals (seeds as units), the paper's are labelled "paper" and equal the
tex, the heatmap prints the table's differences, and the attention-mask picture is the mask the action head
really uses."""
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from vlaos_core.experiment.results import ResultRecord, TaskResult, records_table
from vlaos_core.model.action_head import ActionHead, ActionHeadConfig
from vlaos_core.model.blocks import HeadBlock
from vlaos_core.model.family import head_shares, inference_table, parameter_table
from vlaos_core.report import plots
from vlaos_core.report.notebook import REPO_ROOT, Notebook
from vlaos_core.report.paper_numbers import PAPER
from vlaos_core.report.stats import binomial_variance, clopper_pearson
from vlaos_core.report.viz import save_figure
from vlaos_core.spec import RunSpec

# The rows of the paper's Tables 1 and 2, verbatim from its LaTeX source: the transcription is checked against them.
TEX = Path(__file__).parent / "data" / "vla-os-table-rows.tex"


def record(suite, paradigm, plans=(), seed=0, successes=(5, 5), latency_ms=20.0, planning_ms=None,
           seconds_per_step=0.1):
    spec = RunSpec(suite=suite, paradigm=paradigm, plans=plans, seed=seed, train_steps=100, episodes_per_task=10)
    tasks = [TaskResult(f"{suite}/task{k}", 10, n) for k, n in enumerate(successes)]
    return ResultRecord(spec, tasks, "test", {"train": 1.0}, 100, seconds_per_step, latency_ms, planning_ms,
                        commit="test", machine={})


def sanity_table(seeds=(0, 1, 2), a=(7, 9), dp=(5, 6)):
    """A: 7/10 and 9/10 on each suite's two tasks; DP: 5/10 and 6/10; the same in every seed."""
    return records_table([record(s, p, seed=seed, successes=a if p == "A" else dp) for seed in seeds
                          for s in ("spatial", "object", "goal", "long") for p in ("A", "DP")])


def representation_table():
    """Two seeds x two tasks on long. I-I L is A + 0.2, 0.2, 0.3, 0.1 on the four (seed, task) units."""
    a = {0: (5, 6), 1: (4, 5)}
    ii = {0: (7, 8), 1: (7, 6)}
    records = []
    for seed in (0, 1):
        records.append(record("long", "A", seed=seed, successes=a[seed], latency_ms=10.0))
        records.append(record("long", "I-I", "L", seed=seed, successes=ii[seed], latency_ms=11.0,
                              seconds_per_step=0.2))
        records.append(record("long", "H", "IF", seed=seed, successes=(5, 5), latency_ms=30.0 + seed,
                              planning_ms=12.0 + 2 * seed, seconds_per_step=0.3))
    return records_table(records)


def test_table1_frame_is_ours_beside_the_papers():
    frame = plots.table1_frame(sanity_table())
    long_a = frame[(frame.suite == "long") & (frame.paradigm == "A")].iloc[0]
    assert long_a.ours_success_pct == pytest.approx(80.0) and long_a.episodes == 60 and long_a.n_seeds == 3
    # the seeds agree, so all 60 episodes count: Clopper-Pearson 48/60
    assert (long_a.ours_ci_low_pct, long_a.ours_ci_high_pct) == pytest.approx((67.67, 89.22), abs=0.01)
    assert long_a.paper_success_pct == 66.0
    assert list(frame.suite.unique()) == ["spatial", "object", "goal", "long", "average"]
    average_dp = frame[(frame.suite == "average") & (frame.paradigm == "DP")].iloc[0]
    assert average_dp.ours_success_pct == pytest.approx(55.0) and average_dp.paper_success_pct == 72.4
    shown = plots.table1_display(frame)
    assert list(shown.index) == ["VLA-OS-A-S (ours)", "VLA-OS-A-S (paper)", "Diffusion Policy (ours)",
                                 "Diffusion Policy (paper)"]
    assert shown.loc["VLA-OS-A-S (ours)", "long"] == "80.0 [67.7, 89.2]"
    assert shown.loc["Diffusion Policy (paper)", "goal"] == "68.3"
    one_seed = plots.table1_frame(sanity_table(seeds=(0,)))
    assert one_seed.ours_ci_low_pct.isna().all()   # no seed-to-seed spread to measure: no interval
    assert plots.table1_display(one_seed).loc["VLA-OS-A-S (ours)", "long"] == "80.0 [one seed]"
    spread = plots.table1_frame(pd.concat([sanity_table(seeds=(0, 1)), sanity_table(seeds=(2,), a=(3, 5))]))
    wide = spread[(spread.suite == "long") & (spread.paradigm == "A")].iloc[0]
    assert wide.ours_ci_low_pct < 100 * clopper_pearson(40, 60)[0]   # seeds that disagree widen it


def test_table1_shows_the_references_beside_a_and_dp():
    refs = records_table([record(s, p, seed=seed, successes=(4, 4) if p == "blind" else (10, 10))
                          for seed in (0, 1, 2) for s in ("spatial", "object", "goal", "long")
                          for p in ("blind", "oracle")])
    table = pd.concat([sanity_table(), refs], ignore_index=True)
    frame = plots.table1_frame(table)
    assert list(frame[frame.suite == "goal"].paradigm) == ["A", "DP", "blind", "oracle"]
    blind = frame[(frame.suite == "average") & (frame.paradigm == "blind")].iloc[0]
    assert blind.ours_success_pct == pytest.approx(40.0) and math.isnan(blind.paper_success_pct)
    shown = plots.table1_display(frame)
    assert list(shown.index)[-2:] == ["blind reference (ours)", "state oracle (ours)"]   # no paper rows for them
    diffs = plots.table1_differences(table, "blind").set_index("suite")
    assert diffs.loc["goal", "ours_diff_pp"] == pytest.approx(40.0) and diffs["paper_diff_pp"].isna().all()
    lines = plots.table1_verdicts(table)
    assert len(lines) == 10 and lines[5].startswith("A-S - blind reference, spatial: +40.0")
    assert "paper" not in lines[-1] and lines[4].endswith("paper: +13.2 pp")
    ax = plots.table1_figure(table).axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[-2:] == ["blind reference (ours)", "state oracle (ours)"]
    levels = [c for c in ax.collections if c.get_label() == "blind reference (ours)"][0]
    assert [round(seg[0][1], 6) for seg in levels.get_segments()] == [40.0] * 5


def test_table1_puts_the_swapped_instruction_rate_beside_each_learned_model():
    # the same models told another task's instruction: A falls to 1/10 and 2/10, DP keeps 5/10 and 6/10
    swapped = records_table([record(s, p, seed=seed, successes=(1, 2) if p == "A" else (5, 6)) for seed in (0, 1, 2)
                             for s in ("spatial", "object", "goal", "long") for p in ("A", "DP")])
    frame = plots.table1_frame(sanity_table(), swapped=swapped).set_index(["suite", "paradigm"])
    assert frame.loc[("goal", "A"), "swapped_success_pct"] == pytest.approx(15.0)
    assert frame.loc[("average", "A"), "swapped_success_pct"] == pytest.approx(15.0)
    assert frame.loc[("long", "DP"), "swapped_success_pct"] == pytest.approx(55.0)
    shown = plots.table1_display(frame.reset_index())
    assert shown.loc["VLA-OS-A-S (ours), told another task", "goal"] == "15.0"
    assert "swapped_success_pct" not in plots.table1_frame(sanity_table())   # without the swapped records


def test_table1_agreement_compares_each_verdict_between_two_seed_sets():
    first = sanity_table()                                # A 7/10, 9/10 against DP 5/10, 6/10 in every seed
    replication = sanity_table(seeds=(3, 4, 5), a=(5, 6))   # A now level with DP
    agreement = plots.table1_agreement(first, replication).set_index(["comparison", "suite"])
    assert list(agreement.index.get_level_values("suite"))[-1] == "average" and len(agreement) == 5
    goal = agreement.loc[("A-S - DP", "goal")]
    assert goal.first_diff_pp == pytest.approx(25.0) and goal.first_verdict == "ahead"
    assert goal.replication_diff_pp == pytest.approx(0.0) and goal.replication_verdict == "not separated"
    assert not agreement.same_verdict.any()
    assert plots.table1_agreement(first, sanity_table(seeds=(3, 4, 5))).same_verdict.all()


def test_the_replication_script_writes_the_agreement_of_two_figures_folders(tmp_path, capsys):
    import runpy
    for name, table in (("quick", sanity_table()), ("quick-seeds345", sanity_table(seeds=(3, 4, 5), a=(5, 6)))):
        (tmp_path / name).mkdir()
        table.to_csv(tmp_path / name / "table1_runs.csv", index=False)
    script = runpy.run_path(str(Path(__file__).resolve().parents[1] / "scripts" / "replication.py"))
    assert script["main"]([str(tmp_path / "quick"), str(tmp_path / "quick-seeds345")]) == 0
    assert "0 of 5 verdicts agree" in capsys.readouterr().out
    written = pd.read_csv(tmp_path / "quick-seeds345" / "replication.csv")
    assert len(written) == 5 and not written.same_verdict.any()
    assert script["main"]([str(tmp_path / "quick"), str(tmp_path / "absent")]) == 2


def test_table2_puts_the_swapped_instruction_rate_beside_each_run_cell():
    table = representation_table()
    swapped = table.assign(successes=0, rate=0.0)   # the same models, told another task's instruction: 0 of 10
    frame = plots.table2_frame(table, swapped=swapped).set_index(["paradigm", "plans"])
    assert frame.loc[("I-I", "L"), "ours_success_pct"] == pytest.approx(70.0)
    assert frame.loc[("I-I", "L"), "swapped_success_pct"] == 0.0
    assert frame.loc[("A", "none"), "swapped_success_pct"] == 0.0
    assert math.isnan(frame.loc[("I-E", "V"), "swapped_success_pct"])   # a cell that did not run


def test_table1_differences_and_figure_label_the_paper(tmp_path):
    table = sanity_table()
    diffs = plots.table1_differences(table).set_index("suite")
    # A - DP per (suite, task): +0.2, +0.3 on every suite, in each of three seeds
    assert diffs.loc["long", "ours_diff_pp"] == pytest.approx(25.0) and diffs.loc["long", "seeds"] == 3
    assert diffs.loc["average", "paper_diff_pp"] == pytest.approx(13.2)
    assert diffs.loc["spatial", "paper_diff_pp"] == pytest.approx(8.7)
    assert (diffs.loc["long", "a_success_pct"],
            diffs.loc["long", "baseline_success_pct"]) == pytest.approx((80.0, 55.0))
    # identical seeds: the t term is 0 and the binomial term sets the width, z * sqrt(seeds * v_seed) / seeds,
    # v_seed = the cells' variances over cells^2 (2 cells per suite, 8 over the suites)
    cells = sum(binomial_variance(a, 10) + binomial_variance(dp, 10) for a, dp in ((7, 5), (9, 6)))
    for suite, v_seed in (("long", cells / 4), ("average", 4 * cells / 64)):
        half = 100 * 1.959964 * math.sqrt(3 * v_seed) / 3
        assert (diffs.loc[suite, "ours_low_pp"], diffs.loc[suite, "ours_high_pp"]) == pytest.approx(
            (25.0 - half, 25.0 + half))
    lines = plots.table1_verdicts(table)
    assert lines[-1].startswith("A-S - DP, average over suites: +25.0 [+16.9, +33.1] pp (95% interval, paired "
                                "over 3 seeds x 8 cells (suite x task) x 10 episodes, t over seeds); the "
                                "interval lies above 0: ahead")
    assert lines[-1].endswith("paper: +13.2 pp")
    assert "long: +25.0 [+8.7, +41.3] pp (95% interval, paired over 3 seeds x 2 tasks x 10 episodes" in lines[3]
    floor = plots.table1_verdicts(sanity_table(a=(0, 0), dp=(0, 0)))
    assert all("at floor (a side's rate is within 5 points of 0): no conclusion" in line for line in floor)
    assert "one seed" in plots.table1_verdicts(sanity_table(seeds=(0,)))[0]
    fig = plots.table1_figure(table)
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["VLA-OS-A-S (ours)", "VLA-OS-A-S (paper)", "Diffusion Policy (ours)", "Diffusion Policy (paper)"]
    paper_bars = [b.get_height() for c in ax.containers if c.get_label().endswith("(paper)") for b in c]
    ours_bars = [b.get_height() for c in ax.containers if c.get_label().endswith("(ours)") for b in c]
    assert paper_bars[:5] == [87.0, 96.5, 92.7, 66.0, 85.6]
    assert ours_bars == pytest.approx([80.0] * 5 + [55.0] * 5)
    assert "3 seeds" in ax.get_title() and "2 tasks per suite x 10 episodes" in ax.get_title()
    assert save_figure(fig, tmp_path / "table1.png").stat().st_size > 10_000


def test_table2_heatmap_prints_the_tables_differences():
    table = representation_table()
    frame = plots.table2_frame(table).set_index(["paradigm", "plans"])
    cell = frame.loc[("I-I", "L")]
    # differences +0.2, +0.2 in seed 0 and +0.3, +0.1 in seed 1: both seeds at +0.2, so the t term is 0 and
    # the episodes' binomial noise sets the width: z * sqrt(v_0 + v_1) / 2, v_s = the cells' variances / 4
    v = [sum(binomial_variance(ii, 10) + binomial_variance(a, 10) for ii, a in cells) / 4
         for cells in (((7, 5), (8, 6)), ((7, 4), (6, 5)))]
    half = 100 * 1.959964 * math.sqrt(sum(v)) / 2
    assert (cell.ours_diff_pp, cell.ours_low_pp, cell.ours_high_pp, cell.seeds) == pytest.approx(
        (20.0, 20.0 - half, 20.0 + half, 2))
    assert round(20.0 - half, 1) == -1.0 and round(20.0 + half, 1) == 41.0
    assert cell.paper_success_pct == 68.0 and cell.paper_diff_pp == pytest.approx(2.0)
    assert np.isnan(frame.loc[("I-E", "V"), "ours_diff_pp"]) and frame.loc[("I-E", "V"), "paper_diff_pp"] == -13.5
    assert frame.loc[("A", "none"), "ours_success_pct"] == pytest.approx(50.0)
    perturbed = records_table([ResultRecord(RunSpec("long", "I-I", ("L",), seed=s, eval_perturbations="all"),
                                            [TaskResult(f"long/task{k}", 10, 0) for k in range(2)], "test",
                                            {}, 100, 0.1, commit="test", machine={}) for s in (0, 1)])
    references = records_table([record("long", "blind", seed=seed, successes=(2, 3)) for seed in (0, 1)])
    with_references = plots.table2_frame(pd.concat([table, references], ignore_index=True)).set_index("paradigm")
    assert with_references.loc["blind", "ours_success_pct"] == pytest.approx(25.0)
    assert with_references.loc["blind", "ours_diff_pp"] == pytest.approx(25.0 - 50.0)   # paired with A
    assert math.isnan(with_references.loc["blind", "paper_success_pct"])
    with_perturbed = plots.table2_frame(pd.concat([table, perturbed], ignore_index=True))
    assert with_perturbed.equals(plots.table2_frame(table))   # only the main condition enters Table 2

    fig = plots.table2_heatmap(table)
    ax = fig.axes[0]
    ours = {(round(t.get_position()[1] + 0.08), round(t.get_position()[0])): t.get_text()
            for t in ax.texts if t.get_gid() == "ours"}
    paper = [t.get_text() for t in ax.texts if t.get_gid() == "paper"]
    rows, cols = ["I-I", "I-E", "H"], [t.get_text() for t in ax.get_xticklabels()]
    assert cols == ["L", "V", "IF", "L+V", "L+IF", "V+IF", "L+V+IF"]
    assert ours[(0, 0)] == "+20.0\n[-1.0, +41.0]"
    h_if = frame.loc[("H", "IF")]
    assert ours[(rows.index("H"), cols.index("IF"))] == plots.difference_text(h_if.ours_diff_pp, h_if.ours_low_pp,
                                                                              h_if.ours_high_pp, sep="\n")
    assert ours[(rows.index("I-E"), 0)] == "not run"
    assert len(paper) == 21 and all(p.startswith("paper ") for p in paper) and "paper -23.3" in paper
    shown = plots.table2_display(plots.table2_frame(table))
    assert shown.loc["I-I", ("L", "ours")] == "+20.0 [-1.0, +41.0]" and shown.loc["I-I", ("L", "paper")] == "+2.0"


def test_one_seed_has_no_interval_and_guards_name_themselves():
    assert plots.difference_text(5.0, -np.inf, np.inf) == "+5.0 [no interval: one seed]"
    assert "one seed (a single seed has no seed-to-seed spread, so no interval): no conclusion" in \
        plots.explain_difference("x", 5.0, -np.inf, np.inf, 1, (0.5, 0.45), "paired over 1 seed")
    line = plots.explain_difference("x", 5.0, 1.0, 9.0, 3, (0.5, 0.45), "paired over 3 seeds", paper=2.0)
    assert line == "x: +5.0 [+1.0, +9.0] pp (95% interval, paired over 3 seeds); the interval lies above 0: ahead; " \
                   "paper: +2.0 pp"
    assert "at ceiling" in plots.explain_difference("x", 2.0, 1.0, 3.0, 3, (0.98, 0.96), "paired over 3 seeds")


def test_representation_time_counts_each_run_once_and_stacks_planning():
    table = representation_table()
    frame = plots.representation_time_frame(table).set_index(["paradigm", "plans"])
    h = frame.loc[("H", "IF")]
    assert (h.latency_ms, h.planning_ms, h.train_ms_per_step, h.n_runs) == pytest.approx((30.5, 13.0, 300.0, 2))
    assert h.training_cost_s == pytest.approx(30.0)
    assert frame.loc[("A", "none"), "planning_ms"] == 0.0   # no planning: an empty planning part, not NaN
    assert list(frame.index.get_level_values("plans")) == ["none", "L", "IF"]
    fig = plots.representation_time_figure(table)
    right = fig.axes[1]
    heights = sorted(round(p.get_height(), 3) for p in right.patches if p.get_height() > 0)
    assert 13.0 in heights and 17.5 in heights   # H/IF: planning 13 ms stacked under the rest, 30.5 - 13
    assert "planning part" in [t.get_text() for t in right.get_legend().get_texts()]


def test_attention_mask_figure_draws_the_mask_the_action_head_uses():
    cfg = ActionHeadConfig(n_layers=1, dim=16, n_heads=2, chunk=4, n_hist=2)
    head = ActionHead(cfg, [8]).eval()
    seen = []
    head.blocks[0].register_forward_pre_hook(lambda module, args: seen.append(args[2]))
    assert isinstance(head.blocks[0], HeadBlock)
    context = [[(torch.zeros(1, 2, 3, 4), torch.zeros(1, 2, 3, 4), torch.ones(1, 3, dtype=torch.bool))]]
    head.sample(context, torch.zeros(1, cfg.n_hist, cfg.proprio_dim))
    assert np.array_equal(plots.action_head_mask(cfg.chunk, cfg.n_hist), seen[0].numpy())
    fig = plots.attention_mask_figure(chunk=cfg.chunk, n_hist=cfg.n_hist, n_context=3)
    drawn = fig.axes[0].images[0].get_array()
    assert drawn.shape == (7, 10) and drawn[:, :3].all()   # every head token sees every context token
    assert np.array_equal(np.asarray(drawn[:, 3:], dtype=bool), seen[0].numpy())
    assert not drawn[0, 4] and drawn[3, 4]                  # time cannot see proprio; actions can


def test_paper_numbers_are_the_papers():
    lines = TEX.read_text().splitlines()

    def cells(prefix, table="% Rows"):   # the cells after the row's label (under `table`), up to its end (\\)
        after = lines[next(i for i, l in enumerate(lines) if l.startswith(table)):]
        return next(l for l in after if l.strip().startswith(prefix)).split("\\\\")[0].split("&")[1:]

    def number(cell):
        return float(re.search(r"\d+\.\d", cell).group())

    suites = ["spatial", "object", "goal", "long", "average"]
    assert [number(c) for c in cells(r"\name-A-S (scratch, ours)")] == [PAPER["table1"]["A"][s] for s in suites]
    assert [number(c) for c in cells(r"Diffusion Policy~\cite{dp} (scratch)")] == \
        [PAPER["table1"]["DP"][s] for s in suites]
    plan_sets = ["L", "V", "IF", "L+V", "L+IF", "V+IF", "L+V+IF"]
    for paradigm, prefix in (("I-I", r"\name-I-I "), ("I-E", r"\name-I-E "), ("H", r"\name-H ")):
        row = cells(prefix)
        assert [number(c) for c in row] == [PAPER["table2"][paradigm][p] for p in plan_sets]
        for plans, cell in zip(plan_sets, row):   # the printed change from A: success minus A's 66.0
            arrow, change = re.search(r"\\(up|down)arrow\$(\d+\.\d)", cell).groups()
            assert round(PAPER["table2"][paradigm][plans] - PAPER["table2"]["A"], 1) == \
                (1 if arrow == "up" else -1) * float(change)
    rows = {"long": "LIBERO-LONG", "3d": "The COLOSSEUM", "deformable": "Deformable", "assembly": "FurnitureBench",
            "articulated": "DexArt", "dual_arm": "PerAct2", "generalization": "Generalization"}
    for family, prefix in rows.items():
        assert [number(c) for c in cells(prefix, "% Table 3")] == [PAPER["table3"][family][p] for p in "AIH"]
    assert [number(c) for c in cells("Planning Head", "% Table 3")[1:]] == \
        [PAPER["table3"]["planning_pretrain"][p] for p in "IH"]

    def scores(cell_list):
        return [float(c) if c.strip() != "--" else None for c in (re.sub(r"\\textbf\{(.*)\}", r"\1", c)
                                                                  for c in cell_list)]
    for paradigm in ("I-I", "H"):
        row = scores(cells(rf"\name-{paradigm} ", "% Table 4"))
        assert row == [PAPER["table4"][paradigm][p].get(m) for p in ("L", "V", "IF") for m in ("dcs", "ifs")]
    for table, names in (("table5", {"A": r"\name-A", "I": r"\name-I", "H": r"\name-H"}),
                         ("table6", {"L": "L &", "V": "V &", "IF": "IF &"})):
        for key, prefix in names.items():
            heading = "% Table 5" if table == "table5" else "% Table 6"
            got = scores(cells(prefix.replace(" &", " "), heading))
            assert got == [PAPER[table][key][m] for m in ("fwt", "nbt", "auc")], (table, key)


def test_bad_tables_are_named():
    with pytest.raises(TypeError, match="DataFrame"):
        plots.table1_frame([{"suite": "long"}])
    with pytest.raises(ValueError, match=r"lacks column\(s\) \['paradigm'"):
        plots.table2_frame(sanity_table().drop(columns="paradigm"))
    with pytest.raises(ValueError, match="no A runs on 'long'"):
        plots.table2_frame(representation_table().query("paradigm != 'A'"))
    with pytest.raises(ValueError, match="empty"):
        plots.representation_time_frame(sanity_table().iloc[:0])


def test_notebook_setup_resolves_parameters(tmp_path):
    nb = Notebook.setup("smoke", seeds=[3, 4], runs_dir="runs", figures_dir=None)
    assert nb.profile.seeds == (3, 4) and nb.profile.name == "smoke"
    assert nb.runs_dir == REPO_ROOT / "runs" and nb.figures_dir == REPO_ROOT / "figures" / "smoke"
    assert {s.seed for s in nb.profile.sanity_grid()} == {3, 4}
    nb = Notebook.setup("quick", runs_dir=tmp_path / "r", figures_dir=tmp_path / "f")
    assert nb.profile.seeds == (0, 1, 2) and nb.runs_dir == tmp_path / "r" \
        and nb.path("x.csv") == tmp_path / "f" / "x.csv"
    with pytest.raises(ValueError, match="seeds must be a list of integers"):
        Notebook.setup("smoke", seeds=3)


def test_parameter_table_matches_the_models_parts():
    from vlaos_core.model.samples import sample_tokenizer
    from vlaos_core.model.vla import VLAConfig, build_vla, param_counts

    params = parameter_table(sizes=("S",))
    a = param_counts(build_vla(VLAConfig(paradigm="A"), sample_tokenizer()))
    assert params.loc["VLM", "S"] == a["vlm"] and params.loc["action head (A, I-I)", "S"] == a["action_head"]
    assert params.loc["action head (I-E)", "S"] > a["action_head"]   # it also projects the planning heads' kv
    shares = head_shares(params)
    assert "VLM" not in shares.index
    assert shares.loc["L head", "S"] == round(100 * params.loc["L head", "S"] / a["vlm"], 1)


def test_inference_table_counts_what_each_paradigm_runs():
    from vlaos_core.model.samples import SAMPLE_LANGUAGE, sample_tokenizer

    table = inference_table(variants=(("A", ()), ("I-I", ("L",)), ("I-E", ("L",)), ("DP", ()))).set_index("paradigm")
    plan_tokens = len(sample_tokenizer().encode(SAMPLE_LANGUAGE)) - 1   # generated after BOS, to full length
    runs = table["runs at inference (sequential passes)"]
    assert runs["A"] == runs["I-I"] == "VLM x1 -> action head x1"
    assert table.loc["I-I", "trained but not run"] == "L head" and table.loc["A", "trained but not run"] == "-"
    # one pass per generated token, one more for the finished plan's keys/values the action head reads
    assert runs["I-E"] == f"VLM x1 -> L head x{plan_tokens + 1} -> action head x1"
    assert runs["DP"] == "image encoders x1 -> denoiser x10"   # DDIM inference steps
    assert table.loc["I-E", "planning ms"] > 0 and table.loc["A", "planning ms"] == 0


def test_table4_pools_the_counts_gives_intervals_and_the_papers_scores_where_the_paper_has_the_row():
    rows = []
    for paradigm, plans in (("I-I", "V"), ("H", "IF"), ("I-E", "L"), ("H", "L+V+IF")):
        for seed, (correct, executed) in enumerate(((4, 2), (6, 4))):
            rows.append({"paradigm": paradigm, "plans": plans, "seed": seed, "subtasks": 8, "plans_correct": correct,
                         "dcs": correct / 8, "executed": 0 if paradigm == "I-I" else executed,
                         "ifs": math.nan if paradigm == "I-I" else executed / 8})
    out = plots.table4(pd.DataFrame(rows))
    assert out.dcs.tolist() == [10 / 16] * 4 and pd.isna(out.ifs.iloc[0]) and out.ifs.iloc[1] == 6 / 16
    assert (out.dcs_low < out.dcs).all() and (out.dcs < out.dcs_high).all()   # two seeds: an interval
    assert out[["ifs_low", "ifs_high"]].iloc[0].isna().all() and out.ifs_low.iloc[1] < 6 / 16 < out.ifs_high.iloc[1]
    assert out.paper_dcs.tolist()[:2] == [0.83, 0.94] and out.paper_dcs.iloc[2:].isna().all()
    assert pd.isna(out.paper_ifs.iloc[0]) and out.paper_ifs.iloc[1] == 0.90 and out.paper_ifs.iloc[2:].isna().all()


def test_the_paradigm_picture_is_read_from_the_real_models(tmp_path):
    from vlaos_core.model.family import wiring
    wirings = {p: wiring(p) for p in ("A", "I-I", "I-E", "H")}
    assert wirings["A"]["heads"] == [] and wirings["A"]["run_at_inference"] == ["VLM", "action head"]
    assert wirings["I-I"]["loss_only"] == ["L", "V", "IF"] and wirings["I-I"]["generated"] == []
    assert wirings["I-E"]["generated"] == ["L", "V", "IF"]
    assert wirings["I-E"]["action_reads"][1:] == ["L head keys/values", "V head keys/values", "IF head keys/values"]
    assert wirings["H"]["action_part"] == "low-level policy" and len(wirings["H"]["low_level_fed"]) == 3
    assert wiring("I-E", vlm={"keypoints": 4})["sequence"][1] == ("2 images x 17 tokens", 34)   # the keypoint token
    fig = plots.paradigms_figure(list(wirings.values()))
    texts = [[t.get_text() for t in ax.texts] for ax in fig.axes]
    assert [ax.get_title() for ax in fig.axes] == ["A: ActionOnly", "I-I: Integrated, implicit",
                                                   "I-E: Integrated, explicit", "H: Hierarchical"]
    assert sum("loss only" in t for t in texts[1]) == 3 and not any("loss only" in t for t in texts[2])
    assert texts[2].count("its K/V") == 3 and texts[3].count("the plan") == 3 and "its K/V" not in texts[1]
    save_figure(fig, tmp_path / "paradigms.png")
    assert (tmp_path / "paradigms.png").stat().st_size > 20_000
