"""Tables and figures of the notebooks, as functions of the results table (`ResultStore.table()` rows).

    frame = table1_frame(table)               # Table 1: success per suite for A-S and DP, ours beside the paper's
    fig = table1_figure(table)                # the same as bars with 95% intervals (seeds as units)
    frame = table2_frame(table)               # Table 2: each paradigm x plan set as a paired difference from A
    fig = table2_heatmap(table)
    fig = representation_time_figure(table)   # training time per step, latency per chunk with its planning part
    fig = attention_mask_figure()             # the action head's block-wise causal mask
    save_figure(fig, "figures/quick/table1_success.png")

Every figure function returns a matplotlib Figure; `viz.save_figure` writes it atomically. Success is shown
in percent and differences in percentage points (pp). The paper's numbers (`paper_numbers.PAPER`) appear
only in columns and artists labelled "paper"; our numbers are computed from the table alone.

Every interval is the stats.py model's: the training seed is the unit of replication, episodes are binomial
within (seed, task); a rate's interval is Clopper-Pearson at the effective number of episodes, a
difference's the t over seeds with the episodes' binomial noise as its least width. One seed gives no
interval. Table 1's statements apply the findings' floor / ceiling guard (findings.guard).
"""
import math

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.colors import TwoSlopeNorm
from matplotlib.patches import Patch

from vlaos_core.experiment.bottleneck import table4_frame
from vlaos_core.model.blocks import block_causal_mask
from vlaos_core.model.vla import VLAConfig
from vlaos_core.report.findings import MAIN, WHY_GUARDED, guard, select
from vlaos_core.report.paper_numbers import PAPER
from vlaos_core.report.stats import differences_from, success_summary
from vlaos_core.spec import ALL_PLAN_SETS, PLANNING_PARADIGMS, TABLE1_SUITES

NAMES = {"A": "VLA-OS-A-S", "DP": "Diffusion Policy", "I-I": "VLA-OS-I-I", "I-E": "VLA-OS-I-E", "H": "VLA-OS-H",
         "blind": "blind reference", "oracle": "state oracle", "pixel": "pixel reference"}
COLORS = {"A": "#4c72b0", "DP": "#dd8452", "I-I": "#55a868", "I-E": "#c44e52", "H": "#8172b3",
          "blind": "#7f7f7f", "oracle": "#2ca02c", "pixel": "#17becf"}
TABLE1_PARADIGMS = ("A", "DP")                 # the paper's Table 1
TABLE1_REFERENCES = ("blind", "oracle")        # beside them: how much of a rate needs no perception, or perfect
TABLE1_UNIT = ("suite", "seed", "task")   # A - DP pairs over the same suite, seed and task


def variant_label(paradigm: str, plans: str) -> str:
    """"I-I L+V+IF"; a paradigm without plans by its name alone ("A")."""
    return paradigm if plans in ("", "none") else f"{paradigm} {plans}"


def whiskers(ax, x, rows: pd.DataFrame, **style) -> None:
    """95% whiskers of `rows`' success (rate, ci_low, ci_high as fractions) in percent at `x`; none where a
    rate has no interval (one seed)."""
    rate, low, high = (100 * rows[c].to_numpy(dtype=float) for c in ("rate", "ci_low", "ci_high"))
    ax.errorbar(x, rate, yerr=[np.nan_to_num(rate - low), np.nan_to_num(high - rate)], capsize=3, **style)


def _main_rows(table: pd.DataFrame, columns, who: str) -> pd.DataFrame:
    """The table's rows of the main condition (no perturbation, no planning pretraining, multitask, all the
    data: findings.MAIN), after checking it is a results table with `columns`."""
    if not isinstance(table, pd.DataFrame):
        raise TypeError(f"{who} needs the results table as a pandas DataFrame, got {type(table).__name__}")
    missing = [c for c in (*columns, *MAIN) if c not in table.columns]
    if missing:
        raise ValueError(f"{who}: the results table lacks column(s) {missing}; expected ResultStore.table() rows")
    if table.empty:
        raise ValueError(f"{who}: the results table is empty; run the experiment first")
    return select(table, **MAIN)


def runs(table: pd.DataFrame) -> pd.DataFrame:
    """One row per run (run-level columns repeat on each of a run's task rows)."""
    return table.drop_duplicates("config_hash")


def budget_text(table: pd.DataFrame) -> str:
    """What the numbers rest on, e.g. "profile quick, 2 seeds, 10 tasks per suite x 10 episodes"."""
    seeds = sorted(table["seed"].unique())
    tasks = sorted(table.groupby("suite")["task"].nunique().unique())
    episodes = sorted(table["episodes"].unique())
    profiles = ", ".join(sorted(table["profile"].unique())) if "profile" in table else "?"

    def span(values):
        return "/".join(str(int(v)) for v in values)

    return (f"profile {profiles}, {len(seeds)} seed{'s' * (len(seeds) != 1)} ({span(seeds)}), "
            f"{span(tasks)} tasks per suite x {span(episodes)} episode{'s' * (episodes != [1])} per task")


def difference_text(diff: float, low: float, high: float, sep: str = " ") -> str:
    """"+3.0 [-1.2, +7.1]" in points; a single seed has no interval: "+3.0 [no interval: one seed]"."""
    if not (math.isfinite(low) and math.isfinite(high)):
        return f"{diff:+.1f}{sep}[no interval: one seed]"
    return f"{diff:+.1f}{sep}[{low:+.1f}, {high:+.1f}]"


def difference_verdict(seeds: int, rates: tuple[float, ...], low: float, high: float) -> str:
    """What a difference's interval says: "ahead", "behind", "not separated", or the guard that keeps it from
    saying anything ("one seed", "at floor", "at ceiling"; `rates` as fractions)."""
    return guard(seeds, rates) or ("ahead" if low > 0 else "behind" if high < 0 else "not separated")


def explain_difference(label: str, diff: float, low: float, high: float, seeds: int, rates: tuple[float, ...],
                       design: str, paper: float | None = None) -> str:
    """One sentence a reader can check: the difference and its interval in points, what was paired (`design`),
    what the interval says or the guard that keeps it from saying anything (`rates` as fractions), the
    paper's."""
    word = difference_verdict(seeds, rates, low, high)
    verdict = {"ahead": "the interval lies above 0: ahead", "behind": "the interval lies below 0: behind",
               "not separated": "the interval contains 0: not separated at this budget"
               }.get(word) or f"{word} ({WHY_GUARDED[word]}): no conclusion"
    paper_text = "" if paper is None else f"; paper: {paper:+.1f} pp"
    return f"{label}: {difference_text(diff, low, high)} pp (95% interval, {design}); {verdict}{paper_text}"


# ----------------------------------------------------------------------------------------------- Table 1
def _suite_rank(suite: str) -> int:
    return TABLE1_SUITES.index(suite) if suite in TABLE1_SUITES else len(TABLE1_SUITES)


def table1_frame(table: pd.DataFrame, swapped: pd.DataFrame | None = None) -> pd.DataFrame:
    """Per suite (and "average") and paradigm A / DP, and the blind and oracle references where the table has
    them: success with its 95% interval (stats.success_summary: seeds as units; NaN with one seed), the number
    of episodes and seeds, the spread of the per-seed rates, and the paper's success (all in %; none for the
    references, which the paper does not have). `swapped` (the same models' records with every episode told
    another task's instruction: Profile.instruction_swaps) adds their success as swapped_success_pct."""
    rows = _main_rows(table, ("suite", "paradigm", "seed", "episodes", "successes"), "table1_frame")
    rows = rows[rows["paradigm"].isin(TABLE1_PARADIGMS + TABLE1_REFERENCES)]
    if rows.empty:
        raise ValueError("table1_frame: the table has no A or DP runs (profile.sanity_grid())")
    per_suite = success_summary(rows, ["suite", "paradigm"])
    pooled = success_summary(rows, ["paradigm"]).assign(suite="average")
    order = {p: k for k, p in enumerate(TABLE1_PARADIGMS + TABLE1_REFERENCES)}
    per_suite = per_suite.sort_values(["suite", "paradigm"],
                                      key=lambda s: s.map(_suite_rank) if s.name == "suite" else s.map(order))
    pooled = pooled.sort_values("paradigm", key=lambda s: s.map(order))
    frame = pd.concat([per_suite, pooled], ignore_index=True)
    out = pd.DataFrame({
        "suite": frame["suite"], "paradigm": frame["paradigm"], "episodes": frame["episodes"],
        "n_seeds": frame["n_seeds"], "ours_success_pct": 100 * frame["rate"],
        "ours_ci_low_pct": 100 * frame["ci_low"], "ours_ci_high_pct": 100 * frame["ci_high"],
        "ours_seed_std_pct": 100 * frame["seed_std"],
        "paper_success_pct": [PAPER["table1"].get(p, {}).get(s, math.nan)
                              for p, s in zip(frame["paradigm"], frame["suite"])]})
    if swapped is not None:
        out.insert(out.columns.get_loc("ours_seed_std_pct") + 1, "swapped_success_pct",
                   _pooled_rates(swapped, ["suite", "paradigm"]).reindex(zip(out["suite"], out["paradigm"])).values)
    return out


def _pooled_rates(table: pd.DataFrame, by: list[str], average: bool = True) -> pd.Series:
    """Success % of every episode pooled per group (by [suite, paradigm] or [paradigm, plans]), and with
    `average` per paradigm over every suite as suite "average"."""
    groups = [table.groupby(by)[["successes", "episodes"]].sum()]
    if average:
        pooled = table.groupby("paradigm")[["successes", "episodes"]].sum()
        pooled.index = pd.MultiIndex.from_tuples([("average", p) for p in pooled.index], names=by)
        groups.append(pooled)
    both = pd.concat(groups)
    return 100 * both["successes"] / both["episodes"]


def table1_display(frame: pd.DataFrame) -> pd.DataFrame:
    """Table 1 laid out as the paper's: one row per method (ours, then the paper's), one column per suite; the
    references' rows (ours only) after them."""
    cells = {}
    for paradigm in TABLE1_PARADIGMS + TABLE1_REFERENCES:
        rows = frame[frame["paradigm"] == paradigm].set_index("suite")
        if rows.empty:
            continue
        cells[f"{NAMES[paradigm]} (ours)"] = {
            s: f"{r.ours_success_pct:.1f} " + ("[one seed]" if pd.isna(r.ours_ci_low_pct) else
                                                f"[{r.ours_ci_low_pct:.1f}, {r.ours_ci_high_pct:.1f}]")
            for s, r in rows.iterrows()}
        if "swapped_success_pct" in rows and rows["swapped_success_pct"].notna().any():
            cells[f"{NAMES[paradigm]} (ours), told another task"] = {
                s: f"{r.swapped_success_pct:.1f}" for s, r in rows.iterrows()}
        if paradigm in TABLE1_PARADIGMS:
            cells[f"{NAMES[paradigm]} (paper)"] = {s: f"{r.paper_success_pct:.1f}" for s, r in rows.iterrows()}
    shown = pd.DataFrame(cells).T
    shown.columns.name = "success % [95% interval, seeds as units]"
    return shown


def table1_differences(table: pd.DataFrame, baseline: str = "DP") -> pd.DataFrame:
    """A-S - `baseline` (DP, the paper's comparison, or a reference: blind, oracle) per suite and over all
    suites, paired per (suite, seed, task) with the seeds as units, in points, with both sides' success (%), the
    seeds paired, what was paired in words, and the paper's (DP only)."""
    rows = _main_rows(table, ("suite", "paradigm", "seed", "task", "rate"), "table1_differences")
    rows = rows[rows["paradigm"].isin(("A", baseline))]
    per_suite = differences_from(rows, {"paradigm": baseline}, ["suite"], unit=TABLE1_UNIT)
    pooled = differences_from(rows, {"paradigm": baseline}, ["paradigm"], unit=TABLE1_UNIT)
    per_suite = per_suite.sort_values("suite", key=lambda s: s.map(_suite_rank))
    frame = pd.concat([per_suite, pooled.drop(columns="paradigm").assign(suite="average")], ignore_index=True)
    paper = ({s: round(PAPER["table1"]["A"][s] - PAPER["table1"]["DP"][s], 1) for s in PAPER["table1"]["A"]}
             if baseline == "DP" else {})
    return pd.DataFrame({"suite": frame["suite"], "ours_diff_pp": 100 * frame["diff"],
                         "ours_low_pp": 100 * frame["low"], "ours_high_pp": 100 * frame["high"],
                         "a_success_pct": 100 * frame["mean"], "baseline_success_pct": 100 * frame["baseline_mean"],
                         "seeds": frame["seeds"], "design": frame["design"],
                         "paper_diff_pp": [paper.get(s, math.nan) for s in frame["suite"]]})


def table1_verdicts(table: pd.DataFrame) -> list[str]:
    """The sanity check's statement per suite and on average: A-S - DP with its interval and the paper's, then
    A-S - the blind reference (what A-S gets beyond a policy that sees nothing) where the table has it."""
    baselines = ["DP"] + [p for p in TABLE1_REFERENCES[:1] if (table["paradigm"] == p).any()]
    return [explain_difference(f"A-S - {'DP' if baseline == 'DP' else NAMES[baseline]}, "
                               f"{'average over suites' if r.suite == 'average' else r.suite}",
                               r.ours_diff_pp, r.ours_low_pp, r.ours_high_pp, int(r.seeds),
                               (r.a_success_pct / 100, r.baseline_success_pct / 100), r.design,
                               paper=None if baseline != "DP" else r.paper_diff_pp)
            for baseline in baselines for r in table1_differences(table, baseline).itertuples()]


def table1_agreement(table: pd.DataFrame, replication: pd.DataFrame) -> pd.DataFrame:
    """Table 1's comparisons (A-S - DP and A-S - each reference the tables have, per suite and on average) in
    two runs of the notebook on other seeds: each one's difference, interval and verdict, and whether the
    verdicts agree. How stable a verdict of this profile is."""
    rows = []
    baselines = ["DP"] + [p for p in TABLE1_REFERENCES if (table["paradigm"] == p).any()
                          and (replication["paradigm"] == p).any()]
    for baseline in baselines:
        pair = [table1_differences(t, baseline).set_index("suite") for t in (table, replication)]
        for suite in pair[0].index.intersection(pair[1].index):
            row = {"comparison": f"A-S - {baseline}", "suite": suite}
            for name, frame in zip(("first", "replication"), pair):
                r = frame.loc[suite]
                row[f"{name}_diff_pp"], row[f"{name}_low_pp"], row[f"{name}_high_pp"] = \
                    r.ours_diff_pp, r.ours_low_pp, r.ours_high_pp
                row[f"{name}_verdict"] = difference_verdict(int(r.seeds), (r.a_success_pct / 100,
                                                            r.baseline_success_pct / 100), r.ours_low_pp,
                                                            r.ours_high_pp)
            row["same_verdict"] = row["first_verdict"] == row["replication_verdict"]
            rows.append(row)
    return pd.DataFrame(rows)


def table1_figure(table: pd.DataFrame) -> plt.Figure:
    """Bars of success per suite for A-S and DP (ours: solid, 95% whiskers with the seeds as units, none with
    one seed; paper: hatched, hollow); the blind and oracle references, where run, as a level across each
    suite's bars."""
    frame = table1_frame(table)
    suites = list(dict.fromkeys(frame["suite"]))
    paradigms = [p for p in TABLE1_PARADIGMS if p in set(frame["paradigm"])]
    fig, ax = plt.subplots(figsize=(9.5, 4.8))
    width = 0.8 / (2 * len(paradigms))
    x = np.arange(len(suites))
    for k, paradigm in enumerate(paradigms):
        rows = frame[frame["paradigm"] == paradigm].set_index("suite").reindex(suites)
        ours_x = x - 0.4 + width * (2 * k + 0.5)
        ax.bar(ours_x, rows["ours_success_pct"], width, color=COLORS[paradigm], label=f"{NAMES[paradigm]} (ours)")
        ax.errorbar(ours_x, rows["ours_success_pct"],
                    yerr=[rows["ours_success_pct"] - rows["ours_ci_low_pct"],
                          rows["ours_ci_high_pct"] - rows["ours_success_pct"]],
                    fmt="none", ecolor="black", capsize=3, lw=1)
        ax.bar(ours_x + width, rows["paper_success_pct"], width, fill=False, hatch="///",
               edgecolor=COLORS[paradigm], lw=1.2, label=f"{NAMES[paradigm]} (paper)")
    for paradigm, style in zip(TABLE1_REFERENCES, ("--", ":")):
        rows = frame[frame["paradigm"] == paradigm].set_index("suite").reindex(suites)
        if rows["ours_success_pct"].notna().any():
            ax.hlines(rows["ours_success_pct"], x - 0.45, x + 0.45, colors=COLORS[paradigm], linestyles=style,
                      lw=2, label=f"{NAMES[paradigm]} (ours)")
    ax.set_xticks(x, suites)
    ax.set_xlabel("suite (ours: the kit's tabletop suites; paper: LIBERO-Spatial/Object/Goal/Long)")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    handles, labels = ax.get_legend_handles_labels()
    references = [f"{NAMES[p]} (ours)" for p in TABLE1_REFERENCES]   # listed after the bars they are read against
    order = sorted(range(len(labels)), key=lambda i: labels[i] in references)
    ax.legend([handles[i] for i in order], [labels[i] for i in order], loc="upper left", bbox_to_anchor=(1.01, 1),
              fontsize=8, frameon=False)
    ax.grid(axis="y", alpha=0.3)
    fig.suptitle("Table 1, sanity check: success per suite, trained from scratch", fontsize=12)
    ax.set_title(f"{budget_text(table)}\nwhiskers: 95% interval with the seeds as units (Clopper-Pearson at "
                 "the effective episodes); paper: top-3 checkpoints x 20 rollouts on LIBERO", fontsize=8)
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------------------------- Table 2
def table2_frame(table: pd.DataFrame, suite: str = "long", swapped: pd.DataFrame | None = None) -> pd.DataFrame:
    """A and every planning paradigm x plan set on `suite`: our success, our paired difference from A with
    its 95% interval (paired per (seed, task), the seeds as units; `seeds` paired), and the paper's success
    and difference (all in % / pp). Plan sets the table has no runs of appear with NaN in the ours_* columns;
    the blind and oracle references, where run, are rows of their own after the cells (no paper values).
    `swapped` (the same models told another task's instruction: Profile.instruction_swaps) adds their success
    as swapped_success_pct."""
    rows = _main_rows(table, ("suite", "paradigm", "plans", "seed", "task", "rate"), "table2_frame")
    rows = rows[rows["suite"] == suite]
    if not (rows["paradigm"] == "A").any():
        raise ValueError(f"table2_frame: no A runs on {suite!r}; every cell is a difference from A")
    ours = differences_from(rows, {"paradigm": "A"}, ["paradigm", "plans"]).set_index(["paradigm", "plans"])
    a_rate = 100 * rows.loc[rows["paradigm"] == "A", "rate"].mean()
    records = [{"paradigm": "A", "plans": "none", "ours_success_pct": a_rate, "ours_diff_pp": math.nan,
                "ours_low_pp": math.nan, "ours_high_pp": math.nan, "seeds": math.nan,
                "paper_success_pct": PAPER["table2"]["A"], "paper_diff_pp": math.nan}]
    plan_sets = list(ALL_PLAN_SETS) + sorted(set(rows["plans"]) - set(ALL_PLAN_SETS) - {"none"})
    for paradigm in PLANNING_PARADIGMS:
        for plans in plan_sets:
            paper = PAPER["table2"][paradigm].get(plans, math.nan)
            record = {"paradigm": paradigm, "plans": plans, "paper_success_pct": paper,
                      "paper_diff_pp": round(paper - PAPER["table2"]["A"], 1)}
            if (paradigm, plans) in ours.index:
                r = ours.loc[(paradigm, plans)]
                record.update(ours_success_pct=100 * r["mean"], ours_diff_pp=100 * r["diff"],
                              ours_low_pp=100 * r["low"], ours_high_pp=100 * r["high"], seeds=r["seeds"])
            records.append(record)
    for reference in TABLE1_REFERENCES:   # beside the cells, what no perception and perfect perception give
        if (reference, "none") in ours.index:
            r = ours.loc[(reference, "none")]
            records.append({"paradigm": reference, "plans": "none", "ours_success_pct": 100 * r["mean"],
                            "ours_diff_pp": 100 * r["diff"], "ours_low_pp": 100 * r["low"],
                            "ours_high_pp": 100 * r["high"], "seeds": r["seeds"], "paper_success_pct": math.nan,
                            "paper_diff_pp": math.nan})
    frame = pd.DataFrame(records, columns=list(records[0]))
    if swapped is not None:
        told = _pooled_rates(swapped[swapped["suite"] == suite], ["paradigm", "plans"], average=False)
        frame.insert(frame.columns.get_loc("seeds") + 1, "swapped_success_pct",
                     told.reindex(zip(frame["paradigm"], frame["plans"])).values)
    return frame


def table2_display(frame: pd.DataFrame) -> pd.DataFrame:
    """Table 2 as the paper lays it out (paradigm rows, plan-set columns), each cell ours beside the paper's:
    difference from A in points with our 95% interval."""
    cells = frame[frame["paradigm"].isin(PLANNING_PARADIGMS)]
    shown = {}
    for _, r in cells.iterrows():
        ours = "not run" if pd.isna(r["ours_diff_pp"]) else \
            difference_text(r["ours_diff_pp"], r["ours_low_pp"], r["ours_high_pp"])
        shown.setdefault((r["plans"], "ours"), {})[r["paradigm"]] = ours
        shown.setdefault((r["plans"], "paper"), {})[r["paradigm"]] = f"{r['paper_diff_pp']:+.1f}"
    out = pd.DataFrame(shown).reindex(list(PLANNING_PARADIGMS))
    out.columns.names = ["plans", "difference from A (pp)"]
    return out


def table2_heatmap(table: pd.DataFrame, suite: str = "long") -> plt.Figure:
    """Rows I-I / I-E / H, columns plan sets; colour and main text: our difference from A with its interval
    (pp); small text: the paper's difference. Cells not run at this profile are grey."""
    frame = table2_frame(table, suite)
    cells = frame[frame["paradigm"].isin(PLANNING_PARADIGMS)]
    plan_sets = list(dict.fromkeys(cells["plans"]))
    grid = cells.pivot(index="paradigm", columns="plans", values="ours_diff_pp").reindex(
        index=list(PLANNING_PARADIGMS), columns=plan_sets)
    limit = max(5.0, float(np.nanmax(np.abs(grid.to_numpy()))) if grid.notna().any().any() else 5.0)
    fig, ax = plt.subplots(figsize=(1.45 * len(plan_sets) + 2.2, 4.6))
    cmap = plt.get_cmap("RdBu").with_extremes(bad="#e6e6e6")
    image = ax.imshow(np.ma.masked_invalid(grid.to_numpy(dtype=float)), cmap=cmap,
                      norm=TwoSlopeNorm(0.0, -limit, limit), aspect="auto")
    for (i, paradigm), (j, plans) in ((a, b) for a in enumerate(grid.index) for b in enumerate(plan_sets)):
        r = cells[(cells["paradigm"] == paradigm) & (cells["plans"] == plans)].iloc[0]
        if pd.isna(r["ours_diff_pp"]):
            text = "not run"
        else:
            text = difference_text(r["ours_diff_pp"], r["ours_low_pp"], r["ours_high_pp"], sep="\n")
        strong = not pd.isna(r["ours_diff_pp"]) and abs(r["ours_diff_pp"]) > 0.6 * limit
        ax.text(j, i - 0.08, text, ha="center", va="center", fontsize=8.5, gid="ours",
                color="white" if strong else "black")
        ax.text(j, i + 0.33, f"paper {r['paper_diff_pp']:+.1f}", ha="center", va="center", fontsize=6.5,
                gid="paper", color="white" if strong else "0.3")
    ax.set_xticks(range(len(plan_sets)), plan_sets)
    ax.set_yticks(range(len(grid.index)), [f"{p}" for p in grid.index])
    ax.set_xlabel("planning representations (L language, V visual, IF image foresight)")
    ax.set_ylabel("paradigm")
    bar = fig.colorbar(image, ax=ax, fraction=0.04, pad=0.02)
    bar.set_label("our success difference from A (pp)")
    a = frame[frame["paradigm"] == "A"].iloc[0]
    fig.suptitle(f"Table 2 on {suite}: success difference from VLA-OS-A (percentage points)", fontsize=12)
    ax.set_title(f"{budget_text(table[table['suite'] == suite])}\nmean paired difference with its 95% interval "
                 f"(seeds as units); A: {a['ours_success_pct']:.1f}% ours, "
                 f"{a['paper_success_pct']:.1f}% paper (LIBERO-Long)", fontsize=8)
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------- representation_time
def representation_time_frame(table: pd.DataFrame, suite: str = "long") -> pd.DataFrame:
    """Per paradigm (A and the planning ones) x plan set on `suite`, over its runs (seeds): training ms per
    step, training cost (s), latency per action chunk (ms) and the planning part of it (ms); mean and
    standard deviation across runs."""
    rows = _main_rows(table, ("config_hash", "suite", "paradigm", "plans", "seconds_per_step", "training_cost_s",
                              "latency_ms", "planning_ms"), "representation_time_frame")
    rows = rows[(rows["suite"] == suite) & rows["paradigm"].isin(("A", *PLANNING_PARADIGMS))]
    if rows.empty:
        raise ValueError(f"representation_time_frame: no A / I-I / I-E / H runs on {suite!r}")
    per_run = runs(rows).assign(
        train_ms_per_step=lambda d: 1000 * pd.to_numeric(d["seconds_per_step"], errors="coerce"),
        training_cost_s=lambda d: pd.to_numeric(d["training_cost_s"], errors="coerce"),
        latency_ms=lambda d: pd.to_numeric(d["latency_ms"], errors="coerce"),
        planning_ms=lambda d: pd.to_numeric(d["planning_ms"], errors="coerce").fillna(0.0))
    values = ["train_ms_per_step", "training_cost_s", "latency_ms", "planning_ms"]
    groups = per_run.groupby(["paradigm", "plans"], sort=False)[values]
    frame = groups.mean().join(groups.std(ddof=1).add_suffix("_std")).join(groups.size().rename("n_runs"))
    frame = frame.reset_index()
    order = {p: k for k, p in enumerate(("A", *PLANNING_PARADIGMS))}
    plan_order = {p: k for k, p in enumerate(("none", *ALL_PLAN_SETS))}
    frame = frame.sort_values(["plans", "paradigm"], key=lambda s: s.map(
        plan_order if s.name == "plans" else order).fillna(99)).reset_index(drop=True)
    return frame


def representation_time_figure(table: pd.DataFrame, suite: str = "long") -> plt.Figure:
    """The paper's representation_time figure from our records: training time per step (left) and inference
    latency per action chunk with its planning part stacked and hatched (right), per plan set and paradigm."""
    frame = representation_time_frame(table, suite)
    table = table[table["suite"] == suite]
    plan_sets = list(dict.fromkeys(frame["plans"]))
    paradigms = list(dict.fromkeys(frame["paradigm"]))
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.6))
    width = 0.8 / len(paradigms)
    for k, paradigm in enumerate(paradigms):
        rows = frame[frame["paradigm"] == paradigm].set_index("plans").reindex(plan_sets)
        x = np.arange(len(plan_sets)) - 0.4 + width * (k + 0.5)
        color = COLORS.get(paradigm, "0.5")
        left.bar(x, rows["train_ms_per_step"], width, yerr=rows["train_ms_per_step_std"], color=color,
                 capsize=2, label=paradigm)
        right.bar(x, rows["planning_ms"], width, color=color, hatch="xx", edgecolor="white", lw=0)
        right.bar(x, rows["latency_ms"] - rows["planning_ms"], width, bottom=rows["planning_ms"], color=color,
                  yerr=rows["latency_ms_std"], capsize=2, alpha=0.55)
    for ax in (left, right):
        ax.set_xticks(range(len(plan_sets)), [p if p != "none" else "none (A)" for p in plan_sets])
        ax.set_xlabel("planning representations")
        ax.grid(axis="y", alpha=0.3)
    left.set_ylabel("training time per step (ms)")
    left.set_title("training cost per step (cost = steps x time per step)", fontsize=9)
    right.set_ylabel("inference latency per action chunk (ms, batch 1)")
    right.set_title("inference latency: hatched = planning, light = backbone + action head", fontsize=9)
    handles = [Patch(color=COLORS.get(p, "0.5"), label=p) for p in paradigms]
    handles.append(Patch(facecolor="0.5", hatch="xx", edgecolor="white", label="planning part"))
    right.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8, frameon=False)
    steps = sorted(runs(table)["steps_trained"].unique()) if "steps_trained" in table else []
    fig.suptitle("Training cost and inference time per planning representation (paper: Fig. representation_time)",
                 fontsize=12)
    fig.text(0.5, 0.005, f"{budget_text(table)}; bars: mean over runs, whiskers: standard deviation across "
             f"seeds; every variant trains {'/'.join(map(str, steps))} steps.\nThe paper's figure gives no "
             "numbers to draw beside ours; Findings 3 and 10 compare its ordering.",
             ha="center", va="bottom", fontsize=7.5)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return fig


# --------------------------------------------------------------------------------- attention mask
def action_head_mask(chunk: int, n_hist: int, n_extra: int = 0) -> np.ndarray:
    """The action head's self-attention mask over [time][extra (n_extra)][proprio (n_hist)][actions (chunk)],
    True where attention is allowed: `blocks.block_causal_mask` on the blocks ActionHead uses."""
    return block_causal_mask([1, n_extra, n_hist, chunk]).numpy()


def attention_mask_figure(chunk: int | None = None, n_hist: int | None = None, n_context: int = 6) -> plt.Figure:
    """The action head's attention as a picture: rows are query tokens, columns the keys they may attend
    to; the VLM context (one layer's keys/values, shown as `n_context` representative tokens) is visible to
    every head token, and the head's own tokens follow the block-wise causal mask."""
    defaults = VLAConfig()
    chunk = defaults.chunk if chunk is None else chunk
    n_hist = defaults.n_hist if n_hist is None else n_hist
    own = action_head_mask(chunk, n_hist)
    allowed = np.concatenate([np.ones((own.shape[0], n_context), dtype=bool), own], axis=1)
    head_labels = ["t"] + [f"q{i + 1}" for i in range(n_hist)] + [f"a{i + 1}" for i in range(chunk)]
    fig, ax = plt.subplots(figsize=(0.42 * allowed.shape[1] + 2.5, 0.42 * allowed.shape[0] + 2.2))
    ax.imshow(allowed, cmap=plt.get_cmap("Blues"), vmin=-0.3, vmax=1.2, aspect="equal")
    ax.set_xticks(range(allowed.shape[1]), [f"kv{i + 1}" for i in range(n_context)] + head_labels, fontsize=8)
    ax.set_yticks(range(allowed.shape[0]), head_labels, fontsize=8)
    ax.tick_params(top=True, labeltop=True, bottom=False, labelbottom=False)
    ax.set_xticks(np.arange(allowed.shape[1] + 1) - 0.5, minor=True)
    ax.set_yticks(np.arange(allowed.shape[0] + 1) - 0.5, minor=True)
    ax.grid(which="minor", color="white", lw=0.6)
    ax.tick_params(which="minor", length=0)
    edges = np.cumsum([1, n_hist])   # block boundaries inside the head: time | proprio | actions
    for edge in edges:
        ax.axhline(edge - 0.5, color="black", lw=1)
        ax.axvline(n_context + edge - 0.5, color="black", lw=1)
    ax.axvline(n_context - 0.5, color="black", lw=2)
    ax.set_xlabel("key token: VLM keys/values of the same layer | head tokens "
                  "(t flow time, q proprio, a action chunk)", fontsize=8)
    ax.set_ylabel("query token (head)", fontsize=9)
    fig.suptitle("Action head: block-wise causal attention (dark = may attend)", fontsize=11)
    ax.set_title(f"chunk {chunk}, proprio history {n_hist}; a block sees itself and the blocks before it; "
                 "all action tokens are predicted in one pass", fontsize=8, pad=28)
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------------------------- Table 4
def table4(table: pd.DataFrame, confidence: float = 0.95) -> pd.DataFrame:
    """Table 4 from the results table: DCS / IFS per paradigm and planning set pooled over seeds and tasks
    (experiment.bottleneck.table4_frame), each with its interval (dcs_low / dcs_high, ifs_low / ifs_high:
    stats.success_summary's, over the seeds with the subtask starts as trials; NaN with one seed), and the paper's
    scores beside ours, labelled paper_*; the paper has rows for I-I and H on L, V and IF only."""
    frame = table4_frame(table)
    for metric in ("dcs", "ifs"):
        scored = metric in table.columns and table[metric].notna().any()
        bounds = success_summary(table, ["paradigm", "plans"], confidence, value=metric) if scored else \
            pd.DataFrame(columns=["paradigm", "plans", "ci_low", "ci_high"])
        bounds = bounds[["paradigm", "plans", "ci_low", "ci_high"]].rename(
            columns={"ci_low": f"{metric}_low", "ci_high": f"{metric}_high"})
        frame = frame.merge(bounds, on=["paradigm", "plans"], how="left")   # a row that scored nothing: NaN
    frame = frame[["paradigm", "plans", "subtasks", "plans_correct", "executed", "dcs", "dcs_low", "dcs_high", "ifs",
                   "ifs_low", "ifs_high"]]

    def paper(metric):
        return [PAPER["table4"].get(p, {}).get(plans, {}).get(metric)
                for p, plans in zip(frame["paradigm"], frame["plans"])]
    return frame.assign(paper_dcs=pd.to_numeric(paper("dcs")), paper_ifs=pd.to_numeric(paper("ifs")))


# ----------------------------------------------------------------------------------------------- the paradigms
PLAN_COLORS = {"L": "#dd8452", "V": "#55a868", "IF": "#8172b3"}
PLAN_TITLES = {"L": "language plan head", "V": "visual plan head", "IF": "image foresight head"}


def _box(ax, x, y, w, h, text, face, edge="black", hatch=None, dashed=False, size=8):
    from matplotlib.patches import FancyBboxPatch
    ax.add_patch(FancyBboxPatch((x - w / 2, y - h / 2), w, h, boxstyle="round,pad=0.01,rounding_size=0.02",
                                facecolor=face, edgecolor=edge, hatch=hatch, lw=1.2,
                                linestyle="--" if dashed else "-"))
    ax.text(x, y, text, ha="center", va="center", fontsize=size, wrap=True)


def _arrow(ax, start, end, text="", color="black", dashed=False):
    ax.annotate("", xy=end, xytext=start, arrowprops=dict(arrowstyle="-|>", color=color, lw=1.2,
                                                          linestyle="--" if dashed else "-"))
    if text:
        ax.text((start[0] + end[0]) / 2 + 0.01, (start[1] + end[1]) / 2, text, fontsize=6.5, color=color,
                ha="left", va="center")


def paradigms_figure(wirings: list[dict]) -> plt.Figure:
    """One panel per paradigm, drawn from model.family.wiring (the real models' parts, read by hooks): the
    VLM's token sequence, each planning head (solid: generated at inference; hatched: a training loss only),
    what the action head (or H's low-level policy) reads, and what flows from H's high level to its low level."""
    fig, axes = plt.subplots(1, len(wirings), figsize=(3.6 * len(wirings), 5.2))
    for ax, w in zip(np.atleast_1d(axes), wirings):
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.axis("off")
        ax.set_title(f"{w['paradigm']}: {PARADIGM_TITLES.get(w['paradigm'], '')}", fontsize=10)
        tokens = " | ".join(name for name, _ in w["sequence"])
        n = sum(count for _, count in w["sequence"])
        high = w["action_part"] == "low-level policy"
        _box(ax, 0.5, 0.86, 0.94, 0.13, f"VLM{' (high level)' if high else ''}\n[{tokens}]\n{n} tokens, causal",
             "#c6dbef")
        heads = w["heads"]
        centre = lambda k: 0.16 + (k + 0.5) * 0.82 / len(heads)   # noqa: E731  (the left margin: VLM -> action)
        for k, plan in enumerate(heads):
            generated = plan in w["generated"]
            _box(ax, centre(k), 0.55, 0.74 / len(heads), 0.16,
                 f"{plan}\n{PLAN_TITLES[plan].replace(' head', '').replace(' ', chr(10), 1)}\n"
                 f"{'generated' + chr(10) + 'at inference' if generated else 'training' + chr(10) + 'loss only'}",
                 PLAN_COLORS[plan] if generated else "white", edge=PLAN_COLORS[plan],
                 hatch=None if generated else "///", dashed=not generated, size=6.5)
            _arrow(ax, (centre(k), 0.79), (centre(k), 0.635), "K/V" if k == 0 else "")
        reads = "\n".join(w["action_reads"] + w["low_level_fed"])
        _box(ax, 0.5, 0.15, 0.94, 0.22, f"{w['action_part']}\nreads: {reads}", "#fdd0a2" if high else "#d9f0d3",
             size=6.5)
        x = 0.06 if heads else 0.5
        ax.annotate("", xy=(x, 0.265), xytext=(x, 0.79),
                    arrowprops=dict(arrowstyle="-|>", lw=1.2, linestyle="--" if high else "-"))
        ax.text(x + 0.015, 0.52, "VLM K/V, detached" if high else "VLM K/V\nper layer", fontsize=6.5,
                rotation=90 if heads else 0, ha="left", va="center")
        for k, plan in enumerate(heads):
            if f"{plan} head keys/values" in w["action_reads"]:
                _arrow(ax, (centre(k), 0.47), (centre(k), 0.265), "its K/V", color=PLAN_COLORS[plan])
            elif high:
                _arrow(ax, (centre(k), 0.47), (centre(k), 0.265), "the plan", color=PLAN_COLORS[plan])
    fig.suptitle("The four paradigms, read from the models build_vla makes (hooks on a training step and on "
                 "predict_chunk)", fontsize=10)
    fig.tight_layout()
    return fig


PARADIGM_TITLES = {"A": "ActionOnly", "I-I": "Integrated, implicit", "I-E": "Integrated, explicit",
                   "H": "Hierarchical"}
