"""Notebook 05's tables and figures: Tables 5-6 (FWT / NBT / AUC) and the success matrices behind them.

    frame = continual_table(table)              # one row per paradigm x plans x method, seed means [95% CI]
    fig = matrices_figure(records)              # M[i, j]: success on task j after learning task i, per variant
    fig = forgetting_figure(records, task=0)    # the first task's success at every evaluation point

A continual record carries its success matrix c[i, j, e] in resolved_config["continual"] (experiment/continual.py)
and its metrics as run-level columns (fwt, nbt, nbt_libero, auc, replay). Method "Sequential" is the paper's
sequential fine-tuning, "ER" the experience-replay rows the paper does not have.
"""
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from vlaos_core.evaluate.continual import continual_metrics
from vlaos_core.report.findings import MAIN, select, sequential
from vlaos_core.report.paper_numbers import PAPER
from vlaos_core.report.plots import variant_label
from vlaos_core.report.stats import seed_interval
from vlaos_core.report.viz import panels
from vlaos_core.spec import plans_label

METRICS = ("fwt", "nbt", "nbt_libero", "auc")
VARIANT = ["paradigm", "plans", "method", "replay"]


def continual_runs(table: pd.DataFrame) -> pd.DataFrame:
    """One row per continual run of the main condition (no perturbation or planning pretraining, all the data):
    its variant (with its replay buffer size), seed and metrics."""
    rows = sequential(select(table, **{**MAIN, "protocol": "continual"}))
    if rows.empty:
        raise ValueError("no continual runs in the table (protocol='continual'); run profile.continual_specs first")
    rows = rows.assign(method=np.where(rows["replay"] > 0, "ER", "Sequential"))
    return rows.drop_duplicates("config_hash")[VARIANT + ["seed", *METRICS]].reset_index(drop=True)


TABLE5_ROWS = {("A", "none"): "A", ("I-I", "L+V+IF"): "I", ("H", "L+V+IF"): "H"}   # variant -> the paper's row
TABLE6_VARIANTS = {("I-I", plans) for plans in PAPER["table6"]}                      # Table 6: I-I per plan set


def paper_row(paradigm: str, plans: str, replay: float = 0.0) -> dict:
    """The paper's FWT / NBT / AUC for this variant (Table 5 or 6), or {} where it has none (every ER row)."""
    if replay:
        return {}
    if (paradigm, plans) in TABLE5_ROWS:
        return PAPER["table5"][TABLE5_ROWS[paradigm, plans]]
    return PAPER["table6"].get(plans, {}) if (paradigm, plans) in TABLE6_VARIANTS else {}


def continual_table(table: pd.DataFrame) -> pd.DataFrame:
    """Tables 5-6: per variant, each metric's mean over seeds with its 95% t interval, the paper's beside it."""
    runs = continual_runs(table)
    out = []
    for key, group in runs.groupby(VARIANT, sort=False):
        row = {**dict(zip(VARIANT, key)), "seeds": len(group)}
        for metric in METRICS:
            values = group[metric].to_numpy(dtype=float)
            mean, low, high = (float(x) for x in seed_interval(values[:, None], np.zeros((len(values), 1))))
            finite = np.isfinite(low)   # one seed: no interval (seed_interval's infinite bounds)
            row |= {metric: mean, f"{metric}_low": low if finite else np.nan,
                    f"{metric}_high": high if finite else np.nan}
        row |= {f"paper_{m}": v for m, v in paper_row(row["paradigm"], row["plans"], row["replay"]).items()}
        out.append(row)
    return pd.DataFrame(out)


def _matrices(records) -> dict[str, list[np.ndarray]]:
    """Variant label -> the per-seed c[i, j, e] arrays of its continual records."""
    out: dict[str, list[np.ndarray]] = {}
    for record in records:
        if record.spec.protocol != "continual":
            continue
        replay = (record.spec.extra.continual.replay if record.spec.extra.continual else None) or 0
        label = variant_label(record.spec.paradigm,
                              plans_label(record.spec.plans)) + (f" ER {replay}" if replay else "")
        c = np.array(record.resolved_config["continual"]["matrix"], dtype=float)
        out.setdefault(label, []).append(c)
    if not out:
        raise ValueError("no continual records given")
    return out


def matrices_figure(records) -> plt.Figure:
    """Per variant, the success matrix M[i, j] (task j after learning task i, at task i's best point; the
    seeds' mean): the diagonal is what each task learned, the columns below it what later tasks left."""
    matrices = _matrices(records)
    fig, axes = panels(len(matrices), 4, (2.8, 2.9), (0.8, 0.0))
    for ax, (label, seeds) in zip(axes, matrices.items()):
        m = np.mean([continual_metrics(c)["matrix"] for c in seeds], axis=0)
        image = ax.imshow(np.ma.masked_invalid(m), vmin=0, vmax=1, cmap="viridis")
        for (i, j), value in np.ndenumerate(m):
            if np.isfinite(value):
                ax.text(j, i, f"{value:.2f}", ha="center", va="center", fontsize=7,
                        color="black" if value > 0.5 else "white")
        k = len(m)
        ax.set_xticks(range(k), [f"{j + 1}" for j in range(k)], fontsize=8)
        ax.set_yticks(range(k), [f"{i + 1}" for i in range(k)], fontsize=8)
        ax.set_title(f"{label} ({len(seeds)} seed{'s' if len(seeds) > 1 else ''})", fontsize=9)
        ax.set_xlabel("evaluated on task j", fontsize=8)
        if ax.get_subplotspec().is_first_col():   # one per row: beside a panel it runs into its ticks
            ax.set_ylabel("after learning task i", fontsize=8)
    fig.colorbar(image, ax=axes, shrink=0.8, label="success")
    return fig


def forgetting_figure(records, task: int = 0) -> plt.Figure:
    """Success on task `task` at every evaluation point of the sequence, from the moment it is learned: it
    rises while its own task trains and, without replay, falls as later tasks overwrite it."""
    matrices = _matrices(records)
    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    for label, seeds in matrices.items():
        curve = np.mean([c[task:, task, :].reshape(-1) for c in seeds], axis=0)
        ax.plot(np.arange(len(curve)), curve, marker="o", markersize=3, label=label)
    k, points = next(iter(matrices.values()))[0].shape[1:]   # every variant runs the same tasks and points
    for boundary in range(1, k - task):
        ax.axvline(boundary * points - 0.5, color="grey", lw=0.6, ls=":")
    ax.set_xticks([i * points for i in range(k - task)], [f"task {task + i + 1}" for i in range(k - task)], fontsize=8)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel(f"success on task {task + 1}")
    ax.set_title(f"Task {task + 1} while the sequence goes on (points within a task: e = 0 ... end)", fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    return fig
