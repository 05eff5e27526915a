"""Notebook 04's figures: success against the share of the data (Fig. 6a) and against model size (Fig. 6b).

    frame = data_scaling_frame(table)             # per variant x data fraction: success [95% CI]
    fig = scaling_figure(frame, "data_fraction")  # one line per variant, whiskers: the seeds' 95% interval
    frame = model_scaling_frame(table, records)   # per variant x size: success [95% CI] and parameter count
    fig = demos_kept_figure(path, fractions)      # which demonstrations a fraction keeps, per task

Rates use stats.success_summary (the seed is the unit; Clopper-Pearson at the effective episodes). The
paper gives these as figures without numbers, so no paper column: its claims are in findings 11 and 12.
"""
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from vlaos_core.data.dataset import DatasetConfig, select_demos
from vlaos_core.report.findings import main_but, select
from vlaos_core.report.plots import COLORS, variant_label, whiskers
from vlaos_core.report.stats import success_summary
from vlaos_core.spec import SIZES

VARIANT = ["paradigm", "plans"]


def _rows(table: pd.DataFrame, free: str, suite: str) -> pd.DataFrame:
    rows = select(table, suite=suite, **main_but(free))
    if rows.empty:
        raise ValueError(f"no multitask runs on {suite!r} in the table; run the notebook's specs first")
    return rows


def data_scaling_frame(table: pd.DataFrame, suite: str = "long") -> pd.DataFrame:
    """Success per paradigm x planning set x data fraction on `suite` (demos_kept says how many demos that is)."""
    frame = success_summary(_rows(table, "data_fraction", suite), VARIANT + ["data_fraction"])
    return frame.sort_values(VARIANT + ["data_fraction"]).reset_index(drop=True)


def model_scaling_frame(table: pd.DataFrame, records, suite: str = "pretrain") -> pd.DataFrame:
    """Success per paradigm x planning set x size on `suite`, with the trainable parameter count of each size
    (records' resolved_config["parameters"]; the same in every seed)."""
    rows = _rows(table, "size", suite)
    parameters = {r.config_hash: r.resolved_config.get("parameters") for r in records}
    rows = rows.assign(parameters=rows["config_hash"].map(parameters))
    frame = success_summary(rows, VARIANT + ["size"])
    counts = rows.groupby(VARIANT + ["size"])["parameters"].first().rename("parameters").reset_index()
    frame = frame.merge(counts, on=VARIANT + ["size"])
    frame["size_rank"] = frame["size"].map(SIZES.index)
    return frame.sort_values(VARIANT + ["size_rank"]).drop(columns="size_rank").reset_index(drop=True)


def scaling_figure(frame: pd.DataFrame, x: str, title: str) -> plt.Figure:
    """Success (%) against `x` ("data_fraction" or "parameters", log scale), one line per variant with 95%
    whiskers (none with one seed)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for line, ((paradigm, plans), rows) in enumerate(frame.groupby(VARIANT, sort=False)):
        color = COLORS.get(paradigm)
        whiskers(ax, rows[x], rows, marker="o", color=color, label=variant_label(paradigm, plans))
        if x == "parameters":   # size names in the line's colour, stacked per line: points at one rate overlap
            for _, row in rows.iterrows():
                ax.annotate(row["size"], (row["parameters"], 100 * row["rate"]), textcoords="offset points",
                            xytext=(4, 4 + 8 * line), fontsize=7, color=color)
    if x == "parameters":
        ax.set_xscale("log")
        ax.set_xlabel("trainable parameters")
    else:
        ax.set_xlabel("share of each task's demonstrations")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def demos_kept(path, fractions, seed: int = 0) -> pd.DataFrame:
    """Per task and fraction, how many of its demonstrations a run with that data_fraction and seed trains on."""
    rows = []
    for fraction in fractions:
        chosen = select_demos(path, DatasetConfig(data_fraction=fraction, seed=seed))
        for task in sorted({task for _, _, task, _ in chosen}):
            rows.append({"task": task, "data_fraction": fraction,
                         "demos": sum(1 for _, _, t, _ in chosen if t == task)})
    return pd.DataFrame(rows).pivot(index="task", columns="data_fraction", values="demos")


def demos_kept_figure(path, fractions, seed: int = 0) -> plt.Figure:
    """For each task (row block) and fraction (row), the demonstrations kept (filled) and dropped (empty)."""
    everything = select_demos(path, DatasetConfig(seed=seed))
    tasks = sorted({task for _, _, task, _ in everything})
    names = {task: [name for _, name, t, _ in everything if t == task] for task in tasks}
    width = max(len(v) for v in names.values())
    grid = np.full((len(tasks) * len(fractions), width), np.nan)
    for f, fraction in enumerate(fractions):
        kept = {name for _, name, _, _ in select_demos(path, DatasetConfig(data_fraction=fraction, seed=seed))}
        for t, task in enumerate(tasks):
            grid[t * len(fractions) + f, :len(names[task])] = [name in kept for name in names[task]]
    fig, ax = plt.subplots(figsize=(max(6.4, min(12, 0.18 * width + 3.5)), 0.3 * len(grid) + 1.2))
    ax.imshow(np.ma.masked_invalid(grid), cmap="Greens", vmin=-0.3, vmax=1, aspect="auto")
    ax.set_yticks(range(len(grid)), [f"{task.split('/')[-1][:28]}  {fraction:g}" if f == 0 else f"{fraction:g}"
                                     for task in tasks for f, fraction in enumerate(fractions)], fontsize=7)
    ax.set_xlabel("demonstration (in file order); dark: trained on at that fraction", fontsize=8)
    ax.set_title(f"What a data fraction keeps (seed {seed}); every task keeps at least one demo", fontsize=9)
    fig.tight_layout()
    return fig
